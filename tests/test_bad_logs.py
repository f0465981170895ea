"""Bad logs through ``hslam info`` and ``hslam run`` (subprocesses with a timeout, so a hang fails).

A simulated office log (200 scans) is corrupted one way per case. Recoverable
problems exit 0 with a warning naming the file and line (skip mode) and a run
writes a map that matches the clean run; fatal ones exit 2 with the single line
``hslam: error: FILE[:LINE]: what`` and a failed run leaves no map or
trajectory behind. Nothing may print a traceback.
"""

from __future__ import annotations

import gzip
import re
import subprocess
import sys

import numpy as np
import pytest

from hslam.io.trajectory import read_tum

REPO = __import__("pathlib").Path(__file__).resolve().parents[1]
TIMEOUT = 120
N_SCANS = 200


def _hslam(*args, timeout=TIMEOUT):
    r = subprocess.run([sys.executable, "-m", "hslam", *map(str, args)], capture_output=True, text=True,
                       cwd=REPO, timeout=timeout)
    assert "Traceback" not in r.stderr, r.stderr
    assert r.returncode in (0, 2), (r.returncode, r.stderr)
    return r


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """The clean log (CARMEN lines, gzip bytes, bag), a fast run config and the clean run's trajectory."""
    d = tmp_path_factory.mktemp("sim")
    _hslam("sim", "office", "--scans", N_SCANS, "-o", d / "sim", "--no-progress")
    gz = (d / "sim" / "log.clf.gz").read_bytes()
    config = d / "fast.yaml"
    config.write_text("output: {figures: false, write_submaps: false}\n")
    clean = d / "clean.log"
    clean.write_bytes(gzip.decompress(gz))
    r = _hslam("run", clean, "-c", config, "-o", d / "clean", "--quiet")
    assert r.returncode == 0, r.stderr
    return {"lines": gzip.decompress(gz).decode().splitlines(keepends=True), "gz": gz,
            "bag": d / "sim" / "log.bag", "config": config, "truth": read_tum(d / "clean" / "trajectory.tum")}


def _flaser(lines):
    return [i for i, ln in enumerate(lines) if ln.startswith("FLASER")]


def _set_fields(line, values: dict) -> str:
    """``line`` with fields (index counted from the end when negative) replaced."""
    f = line.split()
    for k, v in values.items():
        f[k] = v
    return " ".join(f) + "\n"


# --- the corruptions: each returns (bytes of the bad log, what `hslam info` must report) ----------
def truncated_last_line(sim):
    text = "".join(sim["lines"])
    return text[:len(text) - 900].encode(), {"scans": N_SCANS - 1, "warn": f":{len(sim['lines'])}:.*cut"}


def garbage_lines(sim):
    lines = list(sim["lines"])
    for at, junk in [(40, "\x00\x01\xfe\xff garbage\n"), (90, "lorem ipsum 1 2 3\n"), (150, "FLASER 180 1 2 3\n"),
                     (210, "ODOM a b c 0 0 0 1 h 1\n"), (300, "12.5 13.1 x\n")]:
        lines.insert(at, junk)
    return "".join(lines).encode("latin-1"), {"scans": N_SCANS, "warn": r":151: FLASER declares 180"}


def bad_ranges(sim):
    lines, rng = list(sim["lines"]), np.random.default_rng(1)
    idx = _flaser(lines)
    for i in idx[20:60]:
        f = lines[i].split()
        for k in rng.choice(np.arange(2, 182), 30, replace=False):
            f[k] = str(rng.choice(["nan", "inf", "-inf", "-1.0", "0", "-0.000", "1e308"]))
        lines[i] = " ".join(f) + "\n"
    lines[idx[70]] = _set_fields(lines[idx[70]], {k: "nan" for k in range(2, 182)})
    return "".join(lines).encode(), {"scans": N_SCANS, "warn": None}


def non_finite_pose(sim):
    lines = list(sim["lines"])
    idx = _flaser(lines)
    for i, k in [(idx[30], -6), (idx[31], -4), (idx[32], -9)]:
        lines[i] = _set_fields(lines[i], {k: "nan"})
    lines[idx[40] - 1] = _set_fields(lines[idx[40] - 1], {2: "inf"})  # an ODOM line
    return "".join(lines).encode(), {"scans": N_SCANS - 3, "warn": rf":{idx[30] + 1}: odometry .* not finite"}


def beam_count_change(sim):
    lines = list(sim["lines"])
    for i in _flaser(lines)[100:]:
        f = lines[i].split()
        lines[i] = " ".join(["FLASER", "90", *f[2:182:2], *f[182:]]) + "\n"
    return "".join(lines).encode(), {"scans": N_SCANS, "beams": [90, 180], "warn": "90 beams, the scan before had 180",
                                     "note": True}


def bad_stamps(sim):
    lines = list(sim["lines"])
    idx = _flaser(lines)
    lines[idx[50]], lines[idx[51]] = lines[idx[51]], lines[idx[50]]       # swapped: re-sorted
    moved = lines[idx[120]]                                                # 12 scans early: skipped
    for i in (idx[150], idx[100], idx[60]):
        lines.insert(i + 1, _set_fields(lines[i], {2: "7.5"}))             # its stamp, other readings: skipped
    lines.insert(idx[160] + 3, _set_fields(lines[idx[10]], {}))            # far back: skipped
    lines.remove(moved)
    lines.insert(idx[108], moved)
    return "".join(lines).encode(), {"scans": N_SCANS - 1, "warn": "repeats a stamp"}


def duplicate_scans(sim):
    """Scans written twice, each copy right after its original (a driver, a merge of two bags)."""
    lines = list(sim["lines"])
    for i in reversed(_flaser(lines)[::3]):
        lines.insert(i + 1, lines[i])
    return "".join(lines).encode(), {"scans": N_SCANS, "warn": "the same readings as the scan with that stamp",
                                     "note": True}


def odometry_jump(sim):
    """From scan 100 on the odometry is 50 m further east (ODOM lines and FLASER pose and odom fields)."""
    lines = list(sim["lines"])
    start = _flaser(lines)[100] - 1
    for i in range(start, len(lines)):
        f = lines[i].split()
        if f[0] == "ODOM":
            lines[i] = _set_fields(lines[i], {1: f"{float(f[1]) + 50:.6f}"})
        elif f[0] == "FLASER":
            lines[i] = _set_fields(lines[i], {-9: f"{float(f[-9]) + 50:.6f}", -6: f"{float(f[-6]) + 50:.6f}"})
    return "".join(lines).encode(), {"scans": N_SCANS, "warn": rf":{start + 2}: odometry jumps 50\.\d\d m"}


def time_gap(sim):
    """Forty scans (10 s, 6 m of travel) missing: a gap (noted), not a jump."""
    lines = list(sim["lines"])
    idx = _flaser(lines)
    del lines[idx[80] - 1:idx[120] - 1]
    return "".join(lines).encode(), {"scans": N_SCANS - 40, "warn": r"no scan for 10\.25 s", "note": True}


def empty_scans(sim):
    lines = list(sim["lines"])
    for i in _flaser(lines)[50:60]:
        lines[i] = " ".join(["FLASER", "0", *lines[i].split()[182:]]) + "\n"
    return "".join(lines).encode(), {"scans": N_SCANS - 10, "warn": r"empty scan \(0 readings\)"}


def cut_gzip(sim):
    return sim["gz"][:len(sim["gz"]) // 2], {"scans": (40, N_SCANS - 1), "warn": "gzip stream is cut"}


RECOVERABLE = [truncated_last_line, garbage_lines, bad_ranges, non_finite_pose, beam_count_change, bad_stamps,
               duplicate_scans, odometry_jump, time_gap, empty_scans, cut_gzip]


def all_empty_scans(sim):
    lines = [" ".join(["FLASER", "0", *ln.split()[182:]]) + "\n" if ln.startswith("FLASER") else ln
             for ln in sim["lines"]]
    return "".join(lines).encode(), r"no FLASER/ROBOTLASER1/RAWLASER1 laser messages .*200 bad empty scan"


def empty_file(sim):
    return b"", "empty file"


def random_bytes(sim):
    return np.random.default_rng(7).integers(0, 256, 20000, dtype=np.uint8).tobytes(), "unknown log format"


def cut_bag(sim):
    data = sim["bag"].read_bytes()
    return data[:len(data) * 3 // 5], "cannot open bag"


def bag_without_laserscan(sim):
    from rosbags.rosbag1 import Reader, Writer
    from rosbags.typesys import Stores, get_typestore

    out = sim["bag"].with_name("odom_only.bag")
    if not out.exists():
        ts = get_typestore(Stores.ROS1_NOETIC)
        with Reader(sim["bag"]) as r, Writer(out) as w:
            conns = [c for c in r.connections if c.topic == "/odom"]
            wc = w.add_connection("/odom", conns[0].msgtype, typestore=ts)
            for _, t, raw in r.messages(connections=conns):
                w.write(wc, t, raw)
    return out.read_bytes(), r"no sensor_msgs/LaserScan topic; topics present: /odom \(nav_msgs"


FATAL = [all_empty_scans, empty_file, random_bytes, cut_bag, bag_without_laserscan]


def _write(tmp_path, case, data: bytes):
    bag = case.__name__.startswith(("cut_bag", "bag_"))
    suffix = ".bag" if bag else ".clf.gz" if data[:2] == b"\x1f\x8b" else ".log"
    path = tmp_path / f"{case.__name__}{suffix}"
    path.write_bytes(data)
    return path


def _info(path, *extra):
    import json

    r = _hslam("info", "--json", path, *extra)
    return r, (json.loads(r.stdout) if r.returncode == 0 else None)


def _assert_one_error_line(r, path, pattern):
    assert r.returncode == 2, r.stderr
    err = [ln for ln in r.stderr.strip().splitlines() if not ln.startswith("hslam: WARNING: ")]
    assert len(err) == 1, r.stderr  # warnings may come first, then exactly one error line
    assert err[0].startswith(f"hslam: error: {path}"), err[0]
    assert re.search(pattern, err[0]), err[0]


@pytest.mark.parametrize("case", RECOVERABLE, ids=lambda c: c.__name__)
def test_recoverable(tmp_path, sim, case):
    data, want = case(sim)
    path = _write(tmp_path, case, data)
    r, info = _info(path)
    assert r.returncode == 0, r.stderr
    lo, hi = want["scans"] if isinstance(want["scans"], tuple) else (want["scans"], want["scans"])
    assert lo <= info["scans"] <= hi, info
    assert info["beams"] == want.get("beams", 180)
    if want["warn"]:
        assert re.search(rf"hslam: WARNING: {re.escape(str(path))}.*{want['warn']}", r.stderr), r.stderr
        strict = _hslam("info", "--strict", path)
        if want.get("note"):  # odd but usable: not an error even in strict mode
            assert strict.returncode == 0, strict.stderr
        else:
            _assert_one_error_line(strict, path, r":\d+: ")
    else:
        assert "WARNING" not in r.stderr and not any(k.startswith("bad") for k in info["skipped"]), r.stderr
    run = _hslam("run", path, "-c", sim["config"], "-o", tmp_path / "out", "--quiet")
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "out" / "map.yaml").is_file()
    _assert_like_clean(read_tum(tmp_path / "out" / "trajectory.tum"), sim["truth"], info["scans"])


def _assert_like_clean(traj, clean, n):
    """Strictly increasing stamps, one pose per scan, and at the clean run's stamps its poses (0.3 m)."""
    assert len(traj) == n and np.all(np.diff(traj.stamps) > 0)
    common, i, j = np.intersect1d(np.round(traj.stamps, 6), np.round(clean.stamps, 6), return_indices=True)
    assert common.size >= min(n, 100)
    err = np.hypot(*(traj.poses[i, :2] - clean.poses[j, :2]).T)
    assert err.max() < 0.3, f"max {err.max():.2f} m off the clean run at scan {np.argmax(err)}"


@pytest.mark.parametrize("case", FATAL, ids=lambda c: c.__name__)
def test_fatal(tmp_path, sim, case):
    data, pattern = case(sim)
    path = _write(tmp_path, case, data)
    r, _ = _info(path)
    _assert_one_error_line(r, path, pattern)
    out = tmp_path / "out"
    run = _hslam("run", path, "-c", sim["config"], "-o", out, "--quiet")
    _assert_one_error_line(run, path, pattern)
    assert not (out / "map.yaml").exists() and not (out / "trajectory.tum").exists()


def test_random_bytes_read_as_carmen(tmp_path, sim):
    path = _write(tmp_path, random_bytes, random_bytes(sim)[0])
    for cmd in (["info"], ["run", "-c", sim["config"], "-o", tmp_path / "out", "--quiet"]):
        r = _hslam(*cmd, path, "--format", "carmen")
        _assert_one_error_line(r, path, r"no FLASER/ROBOTLASER1/RAWLASER1 laser messages \(record types found: ")
        assert len(r.stderr) < 2000  # garbage is counted, not listed line by line
    assert not (tmp_path / "out" / "map.yaml").exists()


def test_a_log_without_any_reading_is_one_clear_error(sim, tmp_path):
    """Every range zero: no hit and no no-return anywhere. Was ``ValueError: cannot crop a grid that observed nothing``."""
    lines = list(sim["lines"])
    for i in _flaser(lines):
        f = lines[i].split()
        n = int(f[1])
        f[2:2 + n] = ["0.0"] * n
        lines[i] = " ".join(f) + "\n"
    log = tmp_path / "zeros.log"
    log.write_text("".join(lines))
    r = _hslam("run", log, "-c", sim["config"], "-o", tmp_path / "out", "--quiet")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].startswith("hslam: error: ") and "zeros.log" in r.stderr
    assert "usable reading" in r.stderr
    assert not (tmp_path / "out" / "report.json").exists()


def test_a_laser_only_bag_runs_lidar_only_with_a_warning(tmp_path):
    """No odometry topic at all: the default config falls back to lidar-only and says so.
    Was "the log has no scans" (the time-offset pre-pass stopped at the first scan without odometry)."""
    from test_rosbag import _write_bag

    bag, _ = _write_bag(tmp_path / "laser_only.bag", odom="no-odometry", n_scans=40)
    r = _hslam("run", bag, "-o", tmp_path / "out", "--quiet", "--no-loops")
    assert r.returncode == 0, r.stderr
    assert "no wheel odometry: lidar-only" in r.stderr
    report = __import__("json").loads((tmp_path / "out" / "report.json").read_text())
    assert report["scans"] == 40


def test_a_format_the_file_plainly_is_not_is_named(tmp_path, sim):
    """--format carmen on a bag listed the bag's binary fragments as record types; --format rosbag on a
    CARMEN log hinted at `rosbag reindex`. Both are now one line saying what the file is."""
    log = tmp_path / "office.log"
    log.write_text("".join(sim["lines"]))
    for path, forced, pattern in ((sim["bag"], "carmen", "the file is a ROS bag: give --format auto"),
                                  (log, "rosbag", "the file is a CARMEN text log: give --format auto")):
        for cmd in (["info"], ["run", "-c", sim["config"], "-o", tmp_path / "out", "--quiet"]):
            _assert_one_error_line(_hslam(*cmd, path, "--format", forced), path, pattern)
    garbage = _write(tmp_path, random_bytes, random_bytes(sim)[0])
    r = _hslam("info", garbage, "--format", "rosbag")
    _assert_one_error_line(r, garbage, "cannot open bag")
    assert "reindex" not in r.stderr  # the hint is for a cut ROS1 bag, not for any file that is no bag
