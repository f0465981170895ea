"""Every command as a user runs it: in a terminal. Each test forks ``python -m hslam`` with
stdin, stdout and stderr on a pseudo-terminal (a 100 x 30 window, as a real terminal has),
reads everything it prints, and fails on a traceback or an unexpected exit status; where the
command reads a log, the progress bar must be drawn (and have a total where the log tells one).

The logs are a short simulated office run made in a temporary folder (CARMEN and bag), plus a
copy of it whose FLASER pose fields carry the simulator's truth (a "corrected" log for
``hslam map``). One test reads a shared real bag (``realdata``).
"""

from __future__ import annotations

import fcntl
import os
import pty
import re
import select
import signal
import struct
import sys
import termios
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from hslam.io import open_log
from hslam.io.carmen import write_carmen_flaser
from hslam.io.trajectory import read_tum

SCANS = 150
TIMEOUT_S = 240.0
BAR = re.compile(r"\d+%\|")  # tqdm's "NN%|" (a bar with a total)


@dataclass
class Tty:
    status: int
    output: str  # everything written to the terminal (stdout and stderr interleaved, \r\n line ends)

    @property
    def text(self) -> str:
        return self.output.replace("\r\n", "\n")


def run_tty(*args: str, cwd: Path | None = None, timeout: float = TIMEOUT_S) -> Tty:
    """Run ``python -m hslam ARGS`` on a pseudo-terminal; its exit status and all it printed."""
    pid, fd = pty.fork()
    if pid == 0:  # the child: stdin, stdout and stderr are the terminal
        try:
            if cwd is not None:
                os.chdir(cwd)
            os.execv(sys.executable, [sys.executable, "-m", "hslam", *args])
        finally:
            os._exit(127)
    fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 100, 0, 0))
    chunks, deadline = [], time.monotonic() + timeout
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                pytest.fail(f"hslam {' '.join(args)}: no exit within {timeout} s; printed:\n"
                            + b"".join(chunks).decode(errors="replace")[-3000:])
            ready, _, _ = select.select([fd], [], [], min(left, 1.0))
            if not ready:
                continue
            try:
                data = os.read(fd, 65536)
            except OSError:  # EIO: the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        _, status = os.waitpid(pid, 0)
    finally:
        os.close(fd)
    return Tty(os.waitstatus_to_exitcode(status), b"".join(chunks).decode("utf-8", errors="replace"))


def check(r: Tty, status: int = 0, bar: bool = True) -> Tty:
    assert "Traceback" not in r.output, r.text
    assert r.status == status, f"exit {r.status}, expected {status}:\n{r.text[-3000:]}"
    if bar:
        assert BAR.search(r.output), f"no progress bar drawn:\n{r.text[-3000:]}"
    return r


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> Path:
    """``hslam sim office --scans 150`` (CARMEN and bag), itself run on a terminal."""
    d = tmp_path_factory.mktemp("tty_sim")
    check(run_tty("sim", "office", "-o", str(d), "--scans", str(SCANS), "--seed", "1"))
    assert (d / "log.clf.gz").is_file() and (d / "log.bag").is_file()
    return d


@pytest.fixture(scope="module")
def corrected(sim) -> Path:
    """The sim log with the true laser poses in FLASER's pose fields (a log with given poses)."""
    truth = read_tum(sim / "ground_truth.tum")
    scans = list(open_log(sim / "log.clf.gz").scans())
    assert np.allclose([s.stamp for s in scans], truth.stamps)
    path = sim / "corrected.log"
    with open(path, "w", encoding="ascii") as f:
        write_carmen_flaser(f, [replace(s, pose=p) for s, p in zip(scans, truth.poses)])
    return path


@pytest.fixture(scope="module")
def run_out(sim, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("tty_run") / "run"
    r = check(run_tty("run", str(sim / "log.clf.gz"), "-o", str(out), "--ground-truth",
                      str(sim / "ground_truth.tum")))
    assert f"{SCANS} scans" in r.output  # the CARMEN bar counts bytes, with the scans beside them
    assert (out / "report.json").is_file()
    return out


def test_sim_draws_a_bar(sim):
    pass  # the fixture ran it on a terminal and checked it


def test_run_carmen(run_out):
    assert (run_out / "trajectory.tum").is_file()


def test_a_run_leaves_no_colour_code_behind(sim, tmp_path):
    """numba's error colouring (colorama) wrote a colour reset, ESC[0m, to the terminal at every exit:
    a stray line after the results."""
    os.environ.pop("NUMBA_DISABLE_ERROR_MESSAGE_HIGHLIGHTING", None)  # the child sees the user's environment
    r = check(run_tty("run", str(sim / "log.clf.gz"), "-o", str(tmp_path / "out"), "--no-loops", "--quiet"),
              bar=False)
    assert "\x1b[0m" not in r.output and r.text.rstrip().splitlines()[-1].startswith("output")


def test_run_bag_bar_has_the_scan_total(sim, tmp_path):
    r = check(run_tty("run", str(sim / "log.bag"), "-o", str(tmp_path / "out"), "--no-loops"))
    assert f"{SCANS}/{SCANS}" in r.output
    assert "writing outputs" in r.output  # the bar says what the seconds after the last scan are


def test_run_quiet_draws_no_bar(sim, tmp_path):
    r = check(run_tty("run", str(sim / "log.clf.gz"), "-o", str(tmp_path / "out"), "--no-loops", "--quiet"),
              bar=False)
    assert not BAR.search(r.output)


def test_run_missing_log_is_one_line(tmp_path):
    r = check(run_tty("run", str(tmp_path / "nothing.bag"), "-o", str(tmp_path / "out")), status=2, bar=False)
    assert r.text.strip().splitlines() == [f"hslam: error: {tmp_path / 'nothing.bag'}: no such file"]


def test_run_resume(sim, tmp_path):
    out = tmp_path / "out"
    check(run_tty("run", str(sim / "log.clf.gz"), "-o", str(out), "--no-loops", "--checkpoint-every", "50"))
    check(run_tty("run", "--resume", str(out)), status=2, bar=False)  # finished: no checkpoint left


def test_map(corrected, tmp_path):
    r = check(run_tty("map", str(corrected), "-o", str(tmp_path / "map")))
    assert f"map: {SCANS} scans" in r.output and (tmp_path / "map" / "map.pgm").is_file()


def test_info(sim):
    r = check(run_tty("info", str(sim / "log.bag")))
    assert f"{SCANS}/{SCANS}" in r.output and re.search(rf"scans\s+{SCANS}", r.text)
    r = check(run_tty("info", str(sim / "log.clf.gz"), "--json"))
    assert f'"scans": {SCANS}' in r.text


def test_eval(run_out, sim, tmp_path):
    r = check(run_tty("eval", str(run_out / "trajectory.tum"), "--ground-truth", str(sim / "ground_truth.tum"),
                      "--plot", str(tmp_path / "eval.png")), bar=False)
    assert "ATE" in r.output and (tmp_path / "eval.png").is_file()


def test_batch(sim, tmp_path):
    manifest = tmp_path / "m.yaml"
    manifest.write_text(yaml.safe_dump({"logs": [{"path": str(sim / "log.clf.gz"), "name": "office"}],
                                        "loops": False}), encoding="utf-8")
    r = check(run_tty("batch", str(manifest), "-o", str(tmp_path / "batch"), "--workers", "1"))
    assert "1 ok" in r.output


def test_help_and_bad_arguments():
    check(run_tty("--help"), bar=False)
    r = check(run_tty("run", "--no-such-option"), status=2, bar=False)
    assert "usage:" in r.output


@pytest.mark.realdata
def test_info_real_bag(datasets):
    r = check(run_tty("info", str(datasets / "freiburg" / "mit-csail.bag")))
    assert "1988/1988" in r.output


def test_demo(tmp_path):
    r = check(run_tty("demo", "-o", str(tmp_path / "demo"), "--scans", "200"))
    assert "SLAM, loops closed" in r.output and (tmp_path / "demo" / "loop_closing.png").is_file()
