"""The same log and config give byte-identical outputs: twice in one process
(no state leaks between runs through caches or module globals) and once in a
fresh process with another hash seed (no dependence on set/dict hash order).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from hslam.cli import main

FILES = ("trajectory.tum", "trajectory_open_loop.tum", "trajectory.kitti", "loops.csv", "graph.g2o", "map.pgm",
         "map.yaml")


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("office")
    assert main(["sim", "office", "-o", str(d), "--seed", "3", "--scans", "750", "--format", "carmen",
                 "--no-progress"]) == 0
    return d / "log.clf.gz"


@pytest.fixture(scope="module")
def runs(log, tmp_path_factory) -> list[Path]:
    outs = [tmp_path_factory.mktemp(f"run{k}") for k in range(3)]
    for out in outs[:2]:
        assert main(["run", str(log), "-o", str(out), "--quiet"]) == 0
    env = dict(os.environ, PYTHONHASHSEED="12345")
    subprocess.run([sys.executable, "-m", "hslam", "run", str(log), "-o", str(outs[2]), "--quiet"],
                   check=True, env=env, capture_output=True)
    return outs


def test_runs_are_not_trivial(runs):
    rows = (runs[0] / "loops.csv").read_text().splitlines()
    assert sum(r.split(",")[-2] == "1" for r in rows[1:]) >= 1, "no loop accepted: the test would prove little"
    assert (runs[0] / "map.pgm").stat().st_size > 10_000


@pytest.mark.parametrize("name", FILES)
def test_byte_identical(runs, name):
    first = (runs[0] / name).read_bytes()
    for other in runs[1:]:
        assert (other / name).read_bytes() == first, f"{other / name} differs from {runs[0] / name}"
