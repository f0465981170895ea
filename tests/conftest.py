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
