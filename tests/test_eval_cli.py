"""``hslam eval`` end to end, the plots, and the odometry baselines on the real Freiburg data."""

from __future__ import annotations

import gzip
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from PIL import Image

from hslam import cli, se2
from hslam.io.odometry import odometry_trajectory
from hslam.io.trajectory import read_tum, write_tum
from hslam.plotting import save_figure
from hslam.types import Trajectory


@pytest.fixture
def hslam(monkeypatch):
    """``hslam`` through the real dispatcher, with only this subcommand registered."""
    monkeypatch.setattr(cli, "SUBCOMMANDS", {"eval": "hslam.cli.eval"})
    return cli.main


def _flaser_odometry(path) -> Trajectory:
    """Private minimal reader (independent of hslam.io.carmen): the FLASER odometry fields at each scan's stamp."""
    stamps, poses = [], []
    with gzip.open(path, "rt") as f:
        for line in f:
            if line.startswith("FLASER "):
                p = line.split()
                n = int(p[1])
                poses.append([float(v) for v in p[n + 5:n + 8]])  # odom_x odom_y odom_theta
                stamps.append(float(p[n + 8]))                     # ipc_ts
    return Trajectory(np.array(stamps), np.array(poses))


def _path(n=300):
    rng = np.random.default_rng(0)
    poses = [np.zeros(3)]
    for _ in range(n - 1):
        poses.append(se2.compose(poses[-1], [rng.uniform(0, 0.3), 0.0, rng.normal(0, 0.1)]))
    return Trajectory(100.0 + 0.2 * np.arange(n), np.array(poses))


def test_mit_csail_odometry_baseline(datasets, tmp_path, hslam, capsys):
    odom = _flaser_odometry(datasets / "freiburg" / "mit-csail.clf.gz")
    assert len(odom) == 1988
    write_tum(tmp_path / "odom.tum", odom)
    rel = str(datasets / "freiburg" / "mit-csail.relations")
    assert hslam(["eval", str(tmp_path / "odom.tum"), "--relations", rel, "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert (r["n"], r["missing"]) == (1172, 0)
    assert r["trans_abs_mean"] == pytest.approx(1.68, abs=0.005)  # Kuemmerle's raw-odometry figure for this log
    assert 1.0 < r["rot_abs_mean_deg"] < 10.0


def test_ground_truth_against_itself_and_offset(tmp_path, hslam, capsys):
    gt = _path()
    write_tum(tmp_path / "gt.tum", gt)
    write_tum(tmp_path / "off.tum", Trajectory(gt.stamps, gt.poses + [0.3, 0.4, 0.0]))
    assert hslam(["eval", str(tmp_path / "gt.tum"), "--ground-truth", str(tmp_path / "gt.tum"), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["ate"]["rmse"] < 1e-6 and r["ate"]["alignment"] == "none" and r["rpe"]["trans_rmse"] < 1e-6
    assert hslam(["eval", str(tmp_path / "off.tum"), "--ground-truth", str(tmp_path / "gt.tum"), "--align",
                  "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["ate"]["rmse"] < 1e-6 and r["ate"]["alignment"] == "rigid"
    assert hslam(["eval", str(tmp_path / "off.tum"), "--ground-truth", str(tmp_path / "gt.tum"),
                  "--delta", "2", "--plot", str(tmp_path / "ate.png")]) == 0
    out = capsys.readouterr().out
    unaligned = next(line for line in out.splitlines() if line.startswith("ATE unaligned"))
    assert float(unaligned.split()[3]) == pytest.approx(0.5, abs=1e-4)
    assert "RPE/2m [m]" in out
    with Image.open(tmp_path / "ate.png") as im:
        assert im.size[0] > 1000


def test_relations_table_and_plot(tmp_path, hslam, capsys):
    gt = _path()
    write_tum(tmp_path / "gt.tum", gt)
    i = np.arange(0, len(gt) - 5, 3)
    d = se2.between(gt.poses[i], gt.poses[i + 5])
    d[0, 0] += 1.0
    rows = [f"{gt.stamps[a]:.5f} {gt.stamps[a + 5]:.5f} {x} {y} 0 0 0 {t}" for a, (x, y, t) in zip(i, d)]
    (tmp_path / "r.relations").write_text("\n".join(rows) + "\n")
    args = ["eval", str(tmp_path / "gt.tum"), "--relations", str(tmp_path / "r.relations")]
    assert hslam(args + ["--plot", str(tmp_path / "rel.png")]) == 0
    out = capsys.readouterr().out
    assert f"n = {len(i)}, missing = 0" in out
    assert float(out.splitlines()[2].split()[2]) == pytest.approx(1.0 / len(i), abs=1e-4)
    assert (tmp_path / "rel.png").stat().st_size > 10_000


def test_user_errors_are_one_line(tmp_path, hslam, capsys):
    (tmp_path / "bad.tum").write_text("1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n")
    (tmp_path / "r.relations").write_text("500 501 1 0 0 0 0 0\n")
    write_tum(tmp_path / "gt.tum", _path(n=10))
    assert hslam(["eval", str(tmp_path / "bad.tum"), "--relations", str(tmp_path / "r.relations")]) == 2
    err = capsys.readouterr().err.strip()
    assert "bad.tum:2: 7 fields; TUM rows are 8 numbers" in err and "\n" not in err
    assert hslam(["eval", str(tmp_path / "gt.tum"), "--relations", str(tmp_path / "r.relations")]) == 2
    assert "no relation has poses within 0.1 s" in capsys.readouterr().err
    assert hslam(["eval", str(tmp_path / "gt.tum"), "--ground-truth", str(tmp_path / "nope.tum")]) == 2


def test_a_span_or_a_plot_that_cannot_be_is_named_as_such(tmp_path, hslam, capsys):
    """--max-span 0 used to blame the trajectory's stamps; --plot into a missing folder said "no such file"
    after printing the results."""
    gt = _path(n=20)
    write_tum(tmp_path / "gt.tum", gt)
    (tmp_path / "r.relations").write_text(f"{gt.stamps[0]:.5f} {gt.stamps[5]:.5f} 1 0 0 0 0 0\n")
    args = ["eval", str(tmp_path / "gt.tum"), "--relations", str(tmp_path / "r.relations")]
    for span in ("0", "-1"):
        assert hslam(args + ["--max-span", span]) == 2
        assert "--max-span must be positive" in capsys.readouterr().err
    assert hslam(args + ["--max-span", "0.001"]) == 2
    assert "no relation has |t2 - t1| <= 0.001 s (--max-span)" in capsys.readouterr().err
    assert hslam(args + ["--plot", str(tmp_path / "nope" / "p.png")]) == 2
    captured = capsys.readouterr()
    assert "--plot" in captured.err and "cannot write there" in captured.err and captured.out == ""


def test_save_figure_is_atomic(tmp_path):
    fig = Figure()
    fig.subplots().plot([0, 1], [0, 1])
    save_figure(fig, tmp_path / "f.png")
    save_figure(fig, tmp_path / "f.png")
    assert [p.name for p in tmp_path.iterdir()] == ["f.png"]
    with pytest.raises(ValueError):
        save_figure(fig, tmp_path / "f.notaformat")
    assert [p.name for p in tmp_path.iterdir()] == ["f.png"]  # the failed write left no temporary


def _relations_json(hslam, capsys, traj_path, relations, *extra):
    assert hslam(["eval", str(traj_path), "--relations", str(relations), "--json", *extra]) == 0
    return json.loads(capsys.readouterr().out)


def test_odometry_trajectory_mit_csail_agrees_with_private_parser(datasets, tmp_path, hslam, capsys):
    log = datasets / "freiburg" / "mit-csail.clf.gz"
    odom, without = odometry_trajectory(log)
    assert without == 0
    write_tum(tmp_path / "odom.tum", odom)
    r = _relations_json(hslam, capsys, tmp_path / "odom.tum", datasets / "freiburg" / "mit-csail.relations")
    assert (r["n"], r["missing"]) == (1172, 0)
    assert r["trans_abs_mean"] == pytest.approx(1.68, abs=0.005)
    np.testing.assert_allclose(read_tum(tmp_path / "odom.tum").poses, _flaser_odometry(log).poses, atol=1e-6)


def test_intel_bag_odometry_baseline(datasets, tmp_path, hslam, capsys):
    """Through ``tools/odometry_trajectory.py``, the command line around :func:`odometry_trajectory`."""
    tool = Path(__file__).resolve().parents[1] / "tools" / "odometry_trajectory.py"
    out = subprocess.run([sys.executable, str(tool), str(datasets / "freiburg" / "intel.bag"),
                          "-o", str(tmp_path / "odom.tum")], capture_output=True, text=True, timeout=300, check=True)
    assert out.stdout.strip().endswith("poses")
    rel = datasets / "freiburg" / "intel.relations"
    r = _relations_json(hslam, capsys, tmp_path / "odom.tum", rel)
    assert (r["n"], r["missing"]) == (2984, 0)
    assert r["trans_abs_mean"] == pytest.approx(7.38, abs=0.01)
    short = _relations_json(hslam, capsys, tmp_path / "odom.tum", rel, "--max-span", "10")
    assert short["missing"] == 0 and 1000 < short["n"] < 2984
    assert short["trans_abs_mean"] == pytest.approx(0.035, abs=0.002)  # odometry is good over short spans


def test_a_kitti_trajectory_against_a_tum_ground_truth_pairs_by_row(tmp_path, hslam, capsys):
    """hslam run writes trajectory.kitti (evo's other format) beside trajectory.tum. KITTI has no stamps:
    against a TUM ground truth it was given stamps 0, 1, 2, ... and failed with 'no estimated pose has a
    ground-truth pose within 0.1 s'. It is paired row by row (as evo pairs two KITTI files), with a note;
    unequal counts, and relations (which pair by time), are one clear error."""
    from hslam.io.trajectory import write_kitti

    gt = _path()
    write_tum(tmp_path / "gt.tum", gt)
    write_kitti(tmp_path / "off.kitti", Trajectory(gt.stamps, gt.poses + [0.3, 0.4, 0.0]))
    for args in (["off.kitti", "--ground-truth", "gt.tum"], ["gt.tum", "--ground-truth", "off.kitti"]):
        assert hslam(["eval", *(str(tmp_path / a) if "." in a else a for a in args), "--json"]) == 0
        out, err = capsys.readouterr()
        assert json.loads(out)["ate"]["rmse"] == pytest.approx(0.5, abs=1e-6) and "row by row" in err
    write_kitti(tmp_path / "short.kitti", Trajectory(gt.stamps[:-5], gt.poses[:-5]))
    assert hslam(["eval", str(tmp_path / "short.kitti"), "--ground-truth", str(tmp_path / "gt.tum")]) == 2
    assert "295 poses cannot be paired with the 300" in capsys.readouterr().err
    (tmp_path / "r.relations").write_text("100.0 100.2 0.1 0 0 0 0 0\n")
    assert hslam(["eval", str(tmp_path / "off.kitti"), "--relations", str(tmp_path / "r.relations")]) == 2
    assert "relations pair poses by time" in capsys.readouterr().err
    # with --stamps the KITTI file is stamped, and paired by time
    (tmp_path / "times.txt").write_text("".join(f"{t:.6f}\n" for t in gt.stamps))
    assert hslam(["eval", str(tmp_path / "off.kitti"), "--stamps", str(tmp_path / "times.txt"), "--ground-truth",
                  str(tmp_path / "gt.tum"), "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["ate"]["rmse"] == pytest.approx(0.5, abs=1e-6) and "row by row" not in err
