"""Shared fixtures. Real-data tests fail (never skip) when ../shared/datasets is missing."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATASETS = Path(os.environ.get("HSLAM_DATASETS", REPO.parent / "shared" / "datasets"))


@pytest.fixture(scope="session")
def datasets() -> Path:
    """The shared real datasets folder; a missing folder is a failure, not a skip."""
    if not (DATASETS / "freiburg").is_dir():
        pytest.fail(f"real datasets not found at {DATASETS} (set HSLAM_DATASETS or place ../shared beside the repo)")
    return DATASETS


def run_without_jit(code: str, timeout: float = 120) -> str:
    """Run ``python -c code`` from the repository root with ``NUMBA_DISABLE_JIT=1`` (the kernels' pure-Python
    bodies); it must exit 0. Returns its standard output."""
    import subprocess
    import sys

    path = os.pathsep.join(filter(None, [str(REPO / "tests"), os.environ.get("PYTHONPATH")]))  # test modules
    r = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=path),
                       cwd=REPO, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr
    return r.stdout
