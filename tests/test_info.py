"""``hslam info``: JSON keys, real-data counts, and one clean error line in strict mode."""

from __future__ import annotations

import io
import json
import subprocess
import sys

import numpy as np
import pytest

from hslam.io.carmen import write_carmen_flaser
from hslam.types import Scan

REPO = __import__("pathlib").Path(__file__).resolve().parents[1]


def _hslam(*args):
    return subprocess.run([sys.executable, "-m", "hslam", "info", *map(str, args)],
                          capture_output=True, text=True, cwd=REPO, timeout=60)


def _log(path, n=6, cut_line=None):
    rng = np.random.default_rng(0)
    scans = [Scan(index=i, stamp=float(i), ranges=rng.uniform(1, 5, 180), angles=np.zeros(180),
                  range_max=80.0, odom=np.array([0.1 * i, 0.0, 0.0])) for i in range(n)]
    buf = io.StringIO()
    write_carmen_flaser(buf, scans)
    lines = buf.getvalue().splitlines(keepends=True)
    if cut_line is not None:
        lines[cut_line - 1] = lines[cut_line - 1][:200] + "\n"
    path.write_text("".join(lines))
    return path


def test_info_json_keys(tmp_path):
    r = _hslam("--json", _log(tmp_path / "ok.log"))
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    for key in ("format", "scans", "beams", "duration_s", "has_odometry", "has_poses", "skipped"):
        assert key in info
    assert (info["format"], info["scans"], info["beams"], info["has_poses"]) == ("carmen", 6, 180, False)
    table = _hslam(tmp_path / "ok.log")
    assert table.returncode == 0 and "scans" in table.stdout and "180" in table.stdout


def test_strict_truncated_line_is_one_clean_error(tmp_path):
    path = _log(tmp_path / "cut.log", cut_line=9)
    assert path.read_text().splitlines()[8].startswith("FLASER")
    r = _hslam("--strict", path)
    assert r.returncode != 0
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and f"{path}:9:" in err[0] and "Traceback" not in r.stderr
    lenient = _hslam("--json", path)
    assert lenient.returncode == 0 and json.loads(lenient.stdout)["skipped"]["bad FLASER"] == 1
    assert "cut.log:9" in lenient.stderr  # the warning


def test_missing_and_unknown_files(tmp_path):
    r = _hslam(tmp_path / "nope.log")
    assert r.returncode == 2 and "nope.log" in r.stderr and "Traceback" not in r.stderr
    (tmp_path / "x.bin").write_bytes(bytes(range(256)) * 4)
    r = _hslam(tmp_path / "x.bin")
    assert r.returncode == 2 and "unknown log format" in r.stderr


@pytest.mark.parametrize("name, scans", [("freiburg/intel.bag", 13631), ("freiburg/fr079.bag", 4934),
                                         ("freiburg/mit-csail.bag", 1988), ("freiburg/mit-csail.clf.gz", 1988),
                                         ("corrected/intel-corrected.log.gz", 910),
                                         ("corrected/freiburg-079-corrected.log.gz", 4791)])
def test_info_real_logs(datasets, name, scans):
    r = _hslam("--json", datasets / name)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["scans"] == scans and info["has_odometry"]
    assert info["has_poses"] == name.startswith("corrected/")


def test_kept_records_are_not_listed_as_skipped(datasets):
    """fr-clinic's alternating 180/181-beam scans and its time gaps are kept (with a warning): the table
    listed them under "skipped" as "note beam count 3445"."""
    r = _hslam(datasets / "freiburg" / "fr-clinic.bag")
    assert r.returncode == 0, r.stderr
    table = r.stdout.splitlines()
    skipped, kept = table.index("skipped"), table.index("kept, with a warning")
    assert skipped < kept and not any("note" in ln for ln in table)
    assert table[kept + 1].split() == ["beam", "count", "3445"] and table[kept + 2].split() == ["time", "gap", "10"]
    assert "/tf" in table[skipped + 1]
