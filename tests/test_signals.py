"""Ctrl-C and ``kill`` (SIGTERM, as a batch system's time limit sends it) stop a run the same way: one line,
exit status 128 + the signal, and no output folder left that the run created."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from hslam import cli


@pytest.mark.parametrize("sig, status, line", [(signal.SIGINT, 130, "hslam: interrupted"),
                                               (signal.SIGTERM, 143, "hslam: terminated")])
def test_a_signal_mid_run_leaves_no_folder(datasets, tmp_path, sig, status, line):
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "hslam", "run", str(datasets / "freiburg" / "fr079.bag"),
                             "-o", str(out), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    deadline = time.monotonic() + 60
    while not (out / ".lock").exists():  # the run holds its folder: SLAM is under way
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == status, err
    assert err.strip().splitlines()[-1] == line and "Traceback" not in err
    assert not out.exists()


def test_sigterm_unwinds_through_the_command(monkeypatch, capsys):
    """In-process: the handler is the CLI's only while a command runs, and the old one comes back."""
    def func(args):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)  # the handler raises before this ends
        return 0

    monkeypatch.setattr(cli, "SUBCOMMANDS", {"info": "hslam.cli.info"})
    parser = cli.build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    parser.subcommands["info"].set_defaults(func=func)
    before = signal.getsignal(signal.SIGTERM)
    t0 = time.monotonic()
    assert cli.main(["info", "x.log"]) == 143
    assert time.monotonic() - t0 < 4
    assert capsys.readouterr().err.strip() == "hslam: terminated"
    assert signal.getsignal(signal.SIGTERM) is before


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_after_the_command_keeps_its_status(sig):
    """Ctrl-C in the moment between the results and the process's end (its outputs all written) ended it by
    the signal, status -2, with no message; it now ends with the command's own status."""
    code = ("import os, signal, time\n"
            "from hslam import cli\n"
            "cli.main = lambda: 3\n"
            "cli.entry()\n"
            f"os.kill(os.getpid(), {int(sig)})\n"
            "time.sleep(10)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 3 and "Traceback" not in r.stderr, r.stderr
