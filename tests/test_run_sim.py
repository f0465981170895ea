"""``hslam run`` end to end on a short simulated office log: every output is
written and reads back, one pose per scan, the report's figures, accuracy
against ground truth (SLAM beats odometry by a clear factor), ``--no-loops``,
``--ground-truth`` errors, and every shipped config loads (unknown keys rejected).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from hslam import se2
from hslam.cli import main
from hslam.config import load_config
from hslam.errors import ConfigError
from hslam.eval.metrics import ate
from hslam.io import open_log
from hslam.io.mapfile import read_map_server
from hslam.io.trajectory import read_kitti, read_tum
from hslam.types import Trajectory

REPO = Path(__file__).resolve().parents[1]
SCANS = 800  # about one lap of the west block: the first loops close near scan 600

# Measured on office --scans 800 --seed 0 (pytest -s prints the ATE figures):
# SLAM 0.032 m aligned ATE, open loop 0.045 m, wheel odometry 0.74 m; occupied mosaic
# cells 0.023 m (median) / 0.065 m (95 %) from the true walls.
ATE_MAX = 0.08
ODOMETRY_FACTOR = 5.0


@pytest.fixture(scope="module")
def office(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("office")
    assert main(["sim", "office", "-o", str(d), "--seed", "0", "--scans", str(SCANS),
                 "--format", "carmen", "--no-progress"]) == 0
    return d


@pytest.fixture(scope="module")
def run(office, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run")
    assert main(["run", str(office / "log.clf.gz"), "-o", str(out), "--quiet",
                 "--ground-truth", str(office / "ground_truth.tum")]) == 0
    return out


@pytest.fixture(scope="module")
def report(run) -> dict:
    return json.loads((run / "report.json").read_text())


@pytest.fixture(scope="module")
def scan_stamps(office) -> np.ndarray:
    return np.array([s.stamp for s in open_log(office / "log.clf.gz").scans()])


def test_writes_every_output(run, report):
    expected = {"config.yaml", "trajectory.tum", "trajectory_open_loop.tum", "trajectory.kitti", "loops.csv",
                "graph.g2o", "map.pgm", "map.yaml", "map.png", "submaps.png", "loop_closing.png", "report.json"}
    for name in expected:
        assert (run / name).is_file() and (run / name).stat().st_size > 0, name
    assert (run / "submaps").is_dir()
    assert len(list((run / "submaps").glob("*.npz"))) == report["submaps"]
    assert not [p for p in run.iterdir() if p.name.startswith(".")], "temporary files left behind"
    load_config(run / "config.yaml")  # the resolved config is a valid config


def test_one_pose_per_scan(run, scan_stamps):
    for name in ("trajectory.tum", "trajectory_open_loop.tum"):
        traj = read_tum(run / name)
        assert len(traj) == SCANS == scan_stamps.size
        np.testing.assert_allclose(traj.stamps, scan_stamps, rtol=0, atol=1e-6)
    kitti = read_kitti(run / "trajectory.kitti", stamps=scan_stamps)
    np.testing.assert_allclose(kitti.poses[:, :2], read_tum(run / "trajectory.tum").poses[:, :2], atol=1e-5)


def test_map_reads_back_and_lies_on_the_walls(run, office):
    m = read_map_server(run / "map.yaml")
    cfg = load_config(run / "config.yaml")
    assert m.resolution == pytest.approx(cfg.output.mosaic_resolution or cfg.grid.resolution)
    occ = m.occupancy()
    assert (occ == 100).sum() > 1000 and (occ == 0).sum() > 10 * (occ == 100).sum()
    # occupied cell centres, moved into the world frame by the trajectory's alignment, sit on real walls
    iy, ix = np.nonzero(occ == 100)
    xy = m.origin[:2] + (np.stack([ix, iy], axis=1) + 0.5) * m.resolution
    T_gt_est = ate(read_tum(run / "trajectory.tum"), read_tum(office / "ground_truth.tum")).T_gt_est
    d = _distance_to_segments(se2.transform_points(T_gt_est, xy), _segments(office / "world_segments.csv"))
    assert np.median(d) < 0.05 and np.quantile(d, 0.95) < 0.12, (np.median(d), np.quantile(d, 0.95))


def _segments(path: Path) -> np.ndarray:
    return np.loadtxt(path, delimiter=",", skiprows=1).reshape(-1, 4)


def _distance_to_segments(pts: np.ndarray, seg: np.ndarray) -> np.ndarray:
    a, b = seg[None, :, :2], seg[None, :, 2:]
    ab = b - a
    t = np.clip(((pts[:, None, :] - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(a + t[..., None] * ab - pts[:, None, :], axis=-1).min(axis=1)


def test_report_counts_timings_memory(report, run):
    assert report["scans"] == SCANS and report["loops_enabled"] is True
    assert report["submaps"] >= 5
    assert report["loops_accepted"] >= 1
    rows = (run / "loops.csv").read_text().splitlines()
    assert len(rows) - 1 == report["loops_accepted"] + report["loops_rejected"]
    assert sum(r.split(",")[-2] == "1" for r in rows[1:]) == report["loops_accepted"]
    for key in ("slam_s", "wall_s", "scans_per_s", "peak_rss_mb"):
        assert np.isfinite(report[key]) and report[key] > 0, key
    assert report["wall_s"] >= report["slam_s"]
    assert report["scans_per_s"] == pytest.approx(SCANS / report["slam_s"], rel=1e-6)
    assert set(report["files"]) >= {"trajectory.tum", "map.pgm", "loops.csv"}


def test_slam_beats_odometry(run, office, report):
    gt = read_tum(office / "ground_truth.tum")
    scans = list(open_log(office / "log.clf.gz").scans())
    odom = Trajectory(np.array([s.stamp for s in scans]), np.array([s.odom for s in scans]))
    e_odom = ate(odom, gt).rmse
    e_slam = ate(read_tum(run / "trajectory.tum"), gt).rmse
    e_open = ate(read_tum(run / "trajectory_open_loop.tum"), gt).rmse
    print(f"office {SCANS} scans: ATE aligned odometry {e_odom:.3f} m, open loop {e_open:.3f} m, SLAM {e_slam:.3f} m")
    assert e_slam < ATE_MAX
    assert e_slam * ODOMETRY_FACTOR < e_odom
    assert e_slam < e_open, "loop closing made the trajectory worse"
    g = report["ground_truth"]  # the --ground-truth block agrees with the metric computed here
    assert g["ate_closed"]["rmse_aligned"] == pytest.approx(e_slam, abs=1e-5)
    assert g["ate_open_loop"]["rmse_aligned"] == pytest.approx(e_open, abs=1e-5)
    assert g["loops"]["false_accepted"] == 0 and g["loops"]["accepted"] == report["loops_accepted"]
    assert g["nees"]["submaps"] == report["submaps"] - 1


def test_no_loops(office, run, tmp_path):
    assert main(["run", str(office / "log.clf.gz"), "-o", str(tmp_path), "--quiet", "--no-loops"]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["loops_enabled"] is False and report["loops_accepted"] == report["loops_rejected"] == 0
    assert len((tmp_path / "loops.csv").read_text().splitlines()) == 1
    assert read_map_server(tmp_path / "map.yaml").image.size > 0
    # loop closing never feeds back into local SLAM: the open-loop chain is the same with or without it
    assert (tmp_path / "trajectory.tum").read_bytes() == (run / "trajectory_open_loop.tum").read_bytes()
    assert (tmp_path / "trajectory.tum").read_bytes() == (tmp_path / "trajectory_open_loop.tum").read_bytes()


def test_ground_truth_errors_are_one_line(office, tmp_path, capsys):
    bad = tmp_path / "bad.tum"
    bad.write_text("1.0 2.0 3.0\n")
    assert main(["run", str(office / "log.clf.gz"), "-o", str(tmp_path / "a"), "--quiet",
                 "--ground-truth", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hslam: error:") and "bad.tum:1" in err and "\n" not in err
    assert not (tmp_path / "a").exists(), "a malformed ground truth must fail before the run"
    far = tmp_path / "far.tum"
    far.write_text("5.0 0 0 0 0 0 0 1\n6.0 1 0 0 0 0 0 1\n")  # stamps nowhere near the log's
    assert main(["run", str(office / "log.clf.gz"), "-o", str(tmp_path / "b"), "--quiet",
                 "--ground-truth", str(far)]) == 2
    err = capsys.readouterr().err.strip()
    assert "far.tum" in err and "before the log's first scan" in err and "\n" not in err
    assert not (tmp_path / "b").exists(), "a ground truth that ends before the log begins must fail before the run"


def test_a_reference_that_fits_no_pose_leaves_a_complete_run(office, tmp_path, capsys, caplog):
    """A ground truth (or relations) of another log, found only once the run has its stamps: the run's
    outputs stay complete, report.json says why the scoring is missing (strict JSON, no NaN), a warning
    names the file, and the exit status is 0."""
    late = tmp_path / "late.tum"
    late.write_text("5e9 0 0 0 0 0 0 1\n5.1e9 1 0 0 0 0 0 1\n")  # after the log's last scan
    rel = tmp_path / "other.relations"
    rel.write_text("5e9 5.1e9 1 0 0 0 0 0\n")
    out = tmp_path / "c"
    assert main(["run", str(office / "log.clf.gz"), "-o", str(out), "--quiet", "--ground-truth", str(late),
                 "--relations", str(rel)]) == 0
    text = (out / "report.json").read_text()
    report = json.loads(text, parse_constant=lambda c: pytest.fail(f"report.json holds {c}"))
    assert "late.tum" in report["ground_truth"]["error"] and "other.relations" in report["relations"]["error"]
    assert not (out / ".incomplete").exists() and (out / "trajectory.tum").is_file()
    warned = " ".join(r.getMessage() for r in caplog.records)
    assert "late.tum: not scored" in warned and "other.relations: not scored" in warned
    assert "not scored" in capsys.readouterr().out


# --------------------------------------------------------------- configs

CONFIGS = sorted((REPO / "configs").glob("*.yaml"))


@pytest.mark.parametrize("path", CONFIGS, ids=[p.name for p in CONFIGS])
def test_shipped_config_loads_and_rejects_unknown_keys(path, tmp_path):
    load_config(path)
    data = yaml.safe_load(path.read_text()) or {}
    probes = [((), "no_such_key")] + [((s,), "no_such_key") for s, v in data.items() if isinstance(v, dict)]
    for where, key in probes:
        doc = yaml.safe_load(path.read_text()) or {}
        node = doc
        for k in where:
            node = node[k]
        node[key] = 1
        bad = tmp_path / f"{'_'.join(where) or 'top'}.yaml"
        bad.write_text(yaml.safe_dump(doc))
        with pytest.raises(ConfigError, match=".".join((*where, key)).replace(".", r"\.")):
            load_config(bad)


def test_unknown_nested_key_names_its_path(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("loops:\n  min_score: 0.6\n  min_scroe: 0.7\n")
    with pytest.raises(ConfigError, match=r"loops\.min_scroe"):
        load_config(p)
    p.write_text("grid:\n  resolution: 0.05\nsubmap:\n  width: 30\n")
    with pytest.raises(ConfigError, match=r"unknown config key submap\b"):
        load_config(p)


@pytest.mark.parametrize("text, message", [
    ("matcher:\n  smoothing_sigma: 0.05\n  linear_window: 0.3\n",
     r"old\.yaml: config key matcher\.linear_window was renamed matcher\.covariance_window_xy"),
    ("preprocess:\n  no_return: 20.0\n", r"config key preprocess\.no_return was merged into reader\.no_return_range"),
    ("matcher:\n  min_score: 0.5\n", r"config key matcher\.min_score was removed: .*loops\.min_score"),
])
def test_a_renamed_key_names_its_replacement(tmp_path, text, message):
    """A config written for an earlier version gets one ConfigError naming the old key and what replaced it."""
    p = tmp_path / "old.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_config(p)


def test_every_renamed_key_is_gone_and_names_keys_that_exist():
    """Each section's RENAMED table: its old keys are no longer fields, every key its messages name is one."""
    import dataclasses
    import re

    from hslam.config import Config
    from hslam.options import describe, from_dict

    keys = {k for k, _, _ in describe(Config)}
    sections = {f.name: type(getattr(Config(), f.name)) for f in dataclasses.fields(Config)}
    tables = {name: cls.RENAMED for name, cls in sections.items() if getattr(cls, "RENAMED", None)}
    assert {"matcher", "preprocess"} <= set(tables)
    for section, table in tables.items():
        for old, why in table.items():
            assert f"{section}.{old}" not in keys
            named = [k for k in re.findall(r"\b[a-z_]+\.[a-z_]+\b", why) if k.split(".")[0] in sections]
            assert named and set(named) <= keys, (section, old, named)
            with pytest.raises(ConfigError, match=rf"^config key {section}\.{old} was "):
                from_dict(Config, {section: {old: 1.0}})


def test_default_config_documents_every_key():
    """configs/default.yaml is the documented default: every key, every value the code's own."""
    from hslam.config import documented_yaml

    shipped = yaml.safe_load((REPO / "configs" / "default.yaml").read_text())
    assert shipped == yaml.safe_load(documented_yaml())


@pytest.mark.parametrize("text, where, problem", [
    ("grid:\n  resolution: [0.05\n", ":3:1: ", "expected ',' or ']'"),
    ("grid:\n resolution: 0.05\n  p_hit: 0.7\n", ":3:8: ", "mapping values are not allowed here"),
])
def test_a_config_that_is_not_yaml_is_one_line_naming_file_line_and_column(tmp_path, text, where, problem):
    """PyYAML's own message spans seven lines and names "<unicode string>" instead of the file."""
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}{where}not valid YAML: ") and problem in msg and "\n" not in msg
    assert "<unicode string>" not in msg
