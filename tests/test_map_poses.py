"""``hslam map`` maps given (corrected) poses only: a raw log (FLASER pose fields equal to the
odometry, or a bag) is refused with one clear line unless ``--poses odometry`` is asked for."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hslam import se2
from hslam.cli import main
from hslam.io import open_log
from hslam.io.carmen import write_carmen_flaser
from hslam.io.mapfile import read_map_server
from hslam.io.trajectory import read_tum
from hslam.mapping.grid import GridConfig
from hslam.mapping.known_poses import build_map
from hslam.preprocess import PreprocessConfig

SCANS = 120


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("office")
    assert main(["sim", "office", "-o", str(d), "--seed", "4", "--scans", str(SCANS), "--no-progress"]) == 0
    truth = read_tum(d / "ground_truth.tum")
    scans = list(open_log(d / "log.clf.gz").scans())
    with open(d / "corrected.log", "w", encoding="ascii") as f:  # the true poses in FLASER's pose fields
        write_carmen_flaser(f, [replace(s, pose=p) for s, p in zip(scans, truth.poses)])
    return d


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("hslam: error: ") and "\n" not in err, err
    return err


@pytest.mark.parametrize("log", ["log.clf.gz", "log.bag"])
def test_raw_log_is_refused(sim, tmp_path, capsys, log):
    out = tmp_path / "map"
    assert main(["map", str(sim / log), "-o", str(out), "--quiet"]) == 2
    err = _one_line(capsys)
    assert "no given (corrected) poses" in err and "--poses odometry" in err
    assert not out.exists(), "nothing is written for a refused log"


def test_raw_log_with_poses_odometry_maps_the_odometry(sim, tmp_path):
    out = tmp_path / "map"
    assert main(["map", str(sim / "log.clf.gz"), "-o", str(out), "--quiet", "--poses", "odometry"]) == 0
    scans = [replace(s, pose=se2.compose(s.odom, s.T_base_laser)) for s in open_log(sim / "log.clf.gz").scans()]
    expected = build_map(scans, GridConfig(), PreprocessConfig())
    m = read_map_server(out / "map.yaml")
    assert m.image.shape == expected.shape
    assert np.allclose(m.origin[:2], expected.origin, atol=1e-9)


def test_bag_with_poses_odometry(sim, tmp_path):
    assert main(["map", str(sim / "log.bag"), "-o", str(tmp_path / "m"), "--quiet", "--poses", "odometry"]) == 0
    assert (tmp_path / "m" / "map.pgm").is_file()


def test_corrected_log_maps_without_the_flag(sim, tmp_path, capsys):
    assert main(["map", str(sim / "corrected.log"), "-o", str(tmp_path / "m"), "--quiet"]) == 0
    assert capsys.readouterr().out.startswith(f"map: {SCANS} scans")
    # Mapped at the given (true) poses, not at the drifting odometry: the maps differ.
    assert main(["map", str(sim / "corrected.log"), "-o", str(tmp_path / "o"), "--quiet", "--poses", "odometry"]) == 0
    a = read_map_server(tmp_path / "m" / "map.yaml")
    b = read_map_server(tmp_path / "o" / "map.yaml")
    assert a.image.shape != b.image.shape or not np.array_equal(a.image, b.image)
