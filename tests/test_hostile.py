"""Issue 13: hostile files, bad configs and faults end in one clear line (exit 2), never a
traceback, a hang or unbounded memory. Each case runs the CLI in a subprocess with a timeout."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hslam.runner.checkpoint import VERSION
from hslam.errors import ConfigError, HslamError

LOG_LINE = "FLASER 3 1.0 1.0 1.0 0 0 0 0 0 0 1.0 h 1.0\n"


def hslam(*args, timeout: float = 60, cwd=None) -> tuple[int, str]:
    """Run ``python -m hslam ARGS``; (exit status, stderr). Without ``cwd`` it runs in an empty
    folder with an empty ``TMPDIR``, and both must be empty afterwards: a failing command touches
    nothing outside the paths it was given."""
    if cwd is not None:
        proc = subprocess.run([sys.executable, "-m", "hslam", *map(str, args)], capture_output=True, text=True,
                              timeout=timeout, cwd=cwd)
        return proc.returncode, proc.stderr
    with tempfile.TemporaryDirectory() as box, tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run([sys.executable, "-m", "hslam", *map(str, args)], capture_output=True, text=True,
                              timeout=timeout, cwd=box, env={**os.environ, "TMPDIR": tmp})
        left = sorted(os.listdir(box)) + sorted(os.listdir(tmp))
        assert not left, f"hslam {' '.join(map(str, args))} left {left} behind in its working or temporary folder"
    return proc.returncode, proc.stderr


def one_error(rc: int, err: str, *needles: str) -> str:
    """Exit 2 with a single ``hslam: error:`` line holding every needle; no traceback."""
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(lines) == 1 and lines[0].startswith("hslam: error: "), err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.fixture
def log(tmp_path) -> Path:
    path = tmp_path / "x.clf"
    path.write_text(LOG_LINE)
    return path


# -- item 2: hangs -------------------------------------------------------------------------------

def test_fifo_as_log_is_refused_at_once(tmp_path):
    fifo = tmp_path / "f.clf"
    os.mkfifo(fifo)
    t0 = time.monotonic()
    one_error(*hslam("info", fifo, timeout=30), "f.clf", "FIFO")
    one_error(*hslam("run", fifo, "-o", tmp_path / "out", "--quiet", timeout=30), "FIFO")
    assert time.monotonic() - t0 < 30
    assert not (tmp_path / "out").exists()


def test_character_device_is_refused_even_with_a_format():
    one_error(*hslam("info", "/dev/zero", "--format", "carmen", timeout=30), "/dev/zero", "character device")


def _alias_bomb(levels: int = 9) -> str:
    names = "abcdefghijklmnop"[:levels]
    text = f"{names[0]}: &{names[0]} [" + ",".join(['"lol"'] * 9) + "]\n"
    for prev, name in zip(names, names[1:]):
        text += f"{name}: &{name} [" + ",".join([f"*{prev}"] * 9) + "]\n"
    return text


def test_yaml_alias_bomb_is_refused(tmp_path, log):
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(_alias_bomb())
    assert len(bomb.read_bytes()) < 400
    one_error(*hslam("run", log, "-c", bomb, "-o", tmp_path / "o", "--quiet", timeout=30), "bomb.yaml",
              "expands to more than")
    # the same bomb as a value: refused before any message could expand it
    inner = tmp_path / "inner.yaml"
    inner.write_text(_alias_bomb().replace("i: &i", "grid: {resolution: ") .rstrip() + "}\n")
    one_error(*hslam("run", log, "-c", inner, "-o", tmp_path / "o", "--quiet", timeout=30), "inner.yaml")


def test_small_aliases_still_work_and_recursive_ones_are_refused(tmp_path):
    from hslam.options import read_yaml

    ok = tmp_path / "ok.yaml"
    ok.write_text("a: &r {resolution: 0.1}\nb: *r\n")
    assert read_yaml(ok) == {"a": {"resolution": 0.1}, "b": {"resolution": 0.1}}
    rec = tmp_path / "rec.yaml"
    rec.write_text("grid: &a {p0: *a}\n")
    with pytest.raises(ConfigError, match="recursive alias"):
        read_yaml(rec)


def test_long_values_are_shortened_in_messages(tmp_path, log):
    cfg = tmp_path / "long.yaml"
    cfg.write_text("grid: {resolution: [" + ",".join(["123456789"] * 5000) + "]}\n")
    line = one_error(*hslam("run", log, "-c", cfg, "-o", tmp_path / "o", "--quiet", timeout=30), "grid.resolution")
    assert len(line) < 250


class _Server:
    """A TCP server on 127.0.0.1 that accepts and either stays silent or sends ``reply``."""

    def __init__(self, reply: bytes | None):
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.reply, self.conns = reply, []
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self):
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.conns.append(conn)
            if self.reply is not None:
                conn.sendall(self.reply)

    def close(self):
        for c in self.conns:
            c.close()
        self.sock.close()


def _manifest(tmp_path, log) -> Path:
    path = tmp_path / "m.yaml"
    path.write_text(f"logs:\n  - path: {log}\n")
    return path


def test_scheduler_that_speaks_http_gives_one_error(tmp_path, log):
    server = _Server(b"HTTP/1.0 400 Bad Request\r\n\r\n")
    try:
        one_error(*hslam("batch", _manifest(tmp_path, log), "-o", tmp_path / "b", "--scheduler",
                         f"tcp://127.0.0.1:{server.port}", timeout=30), "not a Dask scheduler")
    finally:
        server.close()


def test_silent_scheduler_times_out():
    from hslam.cli.batch import probe_scheduler

    server = _Server(None)  # like http.server: waits for a request line that never comes
    try:
        t0 = time.monotonic()
        with pytest.raises(HslamError, match="nothing answered like a Dask scheduler"):
            probe_scheduler(f"tcp://127.0.0.1:{server.port}", timeout=0.5)
        assert time.monotonic() - t0 < 5
    finally:
        server.close()


def test_refused_and_malformed_scheduler_addresses(tmp_path, log):
    s = socket.create_server(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    m = _manifest(tmp_path, log)
    one_error(*hslam("batch", m, "-o", tmp_path / "b", "--scheduler", f"tcp://127.0.0.1:{port}", timeout=30),
              "cannot connect")
    one_error(*hslam("batch", m, "-o", tmp_path / "b", "--scheduler", "notaurl", timeout=30),
              "notaurl", "not a scheduler address")
    one_error(*hslam("batch", m, "-o", tmp_path / "b", "--scheduler", "http://h:80", timeout=30), "scheme")


# -- item 3: unbounded memory --------------------------------------------------------------------

def test_gzip_bomb_line_is_capped(tmp_path):
    import gzip

    from hslam.io.carmen import MAX_LINE

    bomb = tmp_path / "bomb.clf.gz"
    with gzip.open(bomb, "wb", compresslevel=9) as f:
        f.write(LOG_LINE.encode())
        zeros = b"\0" * (1 << 20)
        for _ in range((MAX_LINE >> 20) + 2):  # 18 MiB of NULs, no newline
            f.write(zeros)
    assert bomb.stat().st_size < 4 << 20
    line = one_error(*hslam("info", bomb, timeout=60), "bomb.clf.gz:2", "longer than 16 MiB")
    assert len(line) - len(str(bomb)) < 200  # the line's head only, however long the temporary path
    one_error(*hslam("info", bomb, "--format", "carmen", timeout=60), "bomb.clf.gz:2")


def test_lines_below_the_cap_are_read(tmp_path):
    from hslam.io import open_log

    path = tmp_path / "ok.clf"
    path.write_text(LOG_LINE + "# " + "x" * (1 << 20) + "\n" + LOG_LINE.replace(" 1.0 h 1.0", " 2.0 h 2.0"))
    assert len(list(open_log(path).scans())) == 2


# -- item 4: config values (the generic checks of hslam.options) ---------------------------------

def _nested(key: str, value) -> dict:
    out = value
    for part in reversed(key.split(".")):
        out = {part: out}
    return out


def _keys():
    from hslam.config import Config
    from hslam.options import describe

    return [k for k, _, _ in describe(Config)]


def _accepts_inf(key: str) -> bool:
    import dataclasses

    from hslam.config import Config
    from hslam.options import accepts_inf

    cls, parts = Config, key.split(".")
    for part in parts[:-1]:
        cls = type(getattr(cls(), part))
    return accepts_inf(next(f for f in dataclasses.fields(cls) if f.name == parts[-1]))


@pytest.mark.parametrize("key", _keys())
def test_nan_and_inf_are_refused_for_every_key(key):
    from hslam.config import Config
    from hslam.options import from_dict

    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        from_dict(Config, _nested(key, float("nan")))
    for inf in (float("inf"), float("-inf")):
        if _accepts_inf(key):
            continue
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            from_dict(Config, _nested(key, inf))


def test_inf_is_accepted_where_an_option_says_so():
    from dataclasses import dataclass

    from hslam.options import from_dict, opt

    @dataclass(frozen=True)
    class Section:
        cap: float = opt(1.0, "a cap; .inf = no cap")
        limit: float = opt(1.0, "a limit", allow_inf=True)
        plain: float = opt(1.0, "information only")  # "information" does not name inf

    s = from_dict(Section, {"cap": float("inf"), "limit": float("inf")})
    assert s.cap == s.limit == float("inf")
    with pytest.raises(ConfigError, match="plain"):
        from_dict(Section, {"plain": float("inf")})
    with pytest.raises(ConfigError, match="cap"):
        from_dict(Section, {"cap": float("nan")})


def test_config_nan_and_inf_through_the_cli(tmp_path, log):
    for name, text, needle in (("nan.yaml", "grid: {resolution: .nan}\n", "grid.resolution"),
                               ("inf.yaml", "preprocess: {free_cap: .inf}\n", "preprocess.free_cap"),
                               ("off.yaml", "reader: {laser_offset: [0, 0, -.inf]}\n", "reader.laser_offset[2]")):
        (tmp_path / name).write_text(text)
        one_error(*hslam("run", log, "-c", tmp_path / name, "-o", tmp_path / "o", "--quiet", timeout=30),
                  name, needle, "finite")
    assert not (tmp_path / "o").exists()
    one_error(*hslam("map", log, "-o", tmp_path / "m", "--resolution", "nan", timeout=30), "grid.resolution")


def test_duplicate_keys_name_their_path(tmp_path):
    from hslam.options import read_yaml

    cfg = tmp_path / "dup.yaml"
    cfg.write_text("grid:\n  resolution: 0.1\n  p0: 0.5\n  resolution: 0.2\n")
    with pytest.raises(ConfigError, match=r"dup.yaml:4: duplicate key grid.resolution \(first on line 2\)"):
        read_yaml(cfg)
    cfg.write_text("logs:\n  - path: a\n    path: b\n")
    with pytest.raises(ConfigError, match=r"duplicate key logs\[0\].path"):
        read_yaml(cfg)
    cfg.write_text("base: &b {x: 1}\nsec:\n  <<: *b\n  x: 2\n")  # a merge key overridden: not a duplicate
    assert read_yaml(cfg)["sec"] == {"x": 2}


def test_deep_nesting_is_a_config_error(tmp_path, log):
    from hslam.options import from_dict, read_yaml
    from hslam.config import Config

    deep = tmp_path / "deep.yaml"
    deep.write_text("grid: " + "[" * 5000 + "]" * 5000 + "\n")
    one_error(*hslam("run", log, "-c", deep, "-o", tmp_path / "o", "--quiet", timeout=30), "deep.yaml",
              "nested deeper than")
    deep.write_text("".join("  " * i + f"k{i}:\n" for i in range(3000)))
    with pytest.raises(ConfigError, match="nested deeper than"):
        read_yaml(deep)
    value = []
    for _ in range(100_000):  # not from YAML (e.g. a job file): still no RecursionError
        value = [value]
    with pytest.raises(ConfigError, match="reader.laser_offset"):
        from_dict(Config, {"reader": {"laser_offset": value}})


def test_every_key_takes_hostile_values_with_a_clear_error_or_a_valid_config():
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    from hslam.config import Config
    from hslam.options import from_dict

    leaves = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**400, 10**400),
                       st.booleans(), st.none(), st.text(max_size=5),
                       st.sampled_from([float("nan"), float("inf"), -1e308, 1e308, -1, 0, 10**30]))
    values = st.recursive(leaves, lambda inner: st.lists(inner, max_size=4) |
                          st.dictionaries(st.text(max_size=3), inner, max_size=3), max_leaves=8)

    @settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
    @given(key=st.sampled_from(_keys()), value=values)
    def check(key, value):
        try:
            cfg = from_dict(Config, _nested(key, value))
        except ConfigError as e:
            assert "\n" not in str(e) and len(str(e)) < 400
            return
        import math

        def finite(v):
            if isinstance(v, float):
                return not math.isnan(v) and (not math.isinf(v) or _accepts_inf(key))
            if isinstance(v, (list, tuple)):
                return all(finite(x) for x in v)
            return True
        got = cfg
        for part in key.split("."):
            got = getattr(got, part)
        assert finite(got), (key, got)

    check()


# -- item 8: eval --------------------------------------------------------------------------------

def _tum(path: Path, n: int) -> Path:
    path.write_text("".join(f"{i + 1}.0 {i} 0 0 0 0 0 1\n" for i in range(n)))
    return path


def test_eval_binary_files_are_one_error(tmp_path):
    good = _tum(tmp_path / "good.tum", 3)
    binary = tmp_path / "bin.tum"
    binary.write_bytes(bytes(range(128, 256)) * 20)
    nul = tmp_path / "nul.tum"
    nul.write_bytes(b"1.0 0 0 0 0 0 0 1\n" + b"\0" * 100)
    one_error(*hslam("eval", binary, "--ground-truth", good, timeout=30), "bin.tum:1", "not UTF-8")
    one_error(*hslam("eval", good, "--ground-truth", binary, timeout=30), "bin.tum:1")
    one_error(*hslam("eval", good, "--relations", binary, timeout=30), "bin.tum:1")
    one_error(*hslam("eval", good, "--ground-truth", nul, timeout=30), "nul.tum:2", "NUL")
    fifo = tmp_path / "f.tum"
    os.mkfifo(fifo)
    one_error(*hslam("eval", fifo, "--ground-truth", good, timeout=30), "f.tum", "not a regular file")


def test_eval_one_pose_is_an_error_not_ate_zero(tmp_path):
    one, three = _tum(tmp_path / "one.tum", 1), _tum(tmp_path / "three.tum", 3)
    one_error(*hslam("eval", one, "--ground-truth", three, timeout=30), "one.tum", "only 1 pose")
    one_error(*hslam("eval", three, "--ground-truth", one, timeout=30), "three.tum", "only 1 pose", "one.tum")
    one_error(*hslam("eval", one, "--relations", three, timeout=30), "one.tum", "only 1 pose")
    rc, err = hslam("eval", three, "--ground-truth", three, "--delta", "50", timeout=30)
    assert rc == 0 and "RPE is undefined" in err and "Traceback" not in err


def test_eval_empty_relations_file_is_named(tmp_path):
    three = _tum(tmp_path / "three.tum", 3)
    for name, text in (("empty.rel", ""), ("comments.rel", "# t1 t2 x y z roll pitch yaw\n\n")):
        (tmp_path / name).write_text(text)
        line = one_error(*hslam("eval", three, "--relations", tmp_path / name, timeout=30), name, "no relations")
        assert "three.tum" not in line
    (tmp_path / "empty.tum").write_text("")
    one_error(*hslam("eval", tmp_path / "empty.tum", "--ground-truth", three, timeout=30), "empty.tum", "no poses")


# -- item 6: output faults (-o unwritable, partial outputs, two runs into one folder) -------------

def _office_log(tmp_path_factory, seed: int, scans: int) -> Path:
    """A short simulated office log (CARMEN)."""
    from hslam.cli import main

    d = tmp_path_factory.mktemp(f"office-{scans}")
    assert main(["sim", "office", "-o", str(d), "--seed", str(seed), "--scans", str(scans), "--format", "carmen",
                 "--no-progress"]) == 0
    return d / "log.clf.gz"


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory) -> Path:
    return _office_log(tmp_path_factory, 0, 30)


def test_finished_run_leaves_neither_lock_nor_marker(sim_log, tmp_path):
    out = tmp_path / "out"
    rc, err = hslam("run", sim_log, "-o", out, "--quiet", timeout=120)
    assert rc == 0, err
    assert (out / "report.json").is_file()
    assert not (out / ".incomplete").exists() and not (out / ".lock").exists()


def test_second_run_into_a_locked_folder_is_refused(sim_log, tmp_path):
    from hslam.io.atomic import FolderLock

    out = tmp_path / "out"
    with FolderLock(out):  # as a run in progress holds it
        for extra in ((), ("--overwrite",)):
            one_error(*hslam("run", sim_log, "-o", out, "--quiet", *extra, timeout=60),
                      str(out), "another hslam run is writing into this folder", f"pid {os.getpid()}")
        assert sorted(p.name for p in out.iterdir()) == [".lock"]
    assert list(out.iterdir()) == []  # released and removed
    # a stale lock file (its run was killed: the kernel dropped the lock) does not block
    (out / ".lock").write_text("999999\n")
    rc, err = hslam("run", sim_log, "-o", out, "--quiet", "--overwrite", timeout=120)
    assert rc == 0, err
    assert not (out / ".lock").exists()


def test_unwritable_output_folder_is_one_line_before_any_work(sim_log, tmp_path, monkeypatch, capsys):
    import errno

    from hslam.runner import job
    from hslam.cli import main
    from hslam.io import atomic

    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o555)
    try:
        if not os.access(out, os.W_OK):  # not root: the real thing
            one_error(*hslam("run", sim_log, "-o", out, "--quiet", timeout=60), str(out), "not writable")
        real_open = os.open

        def read_only(path, *a, **k):
            if Path(path).parent == out:
                raise OSError(errno.EROFS, "Read-only file system", str(path))
            return real_open(path, *a, **k)

        monkeypatch.setattr(atomic.os, "open", read_only)
        worked = []
        monkeypatch.setattr(job, "open_log", lambda *a, **k: worked.append(1))
        assert main(["run", str(sim_log), "-o", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert err == f"hslam: error: -o {out}: cannot write there (Read-only file system)", err
        assert not worked, "the log was opened before -o was found unwritable"
    finally:
        out.chmod(0o755)


def test_failed_output_write_is_one_line_and_stays_marked_incomplete(sim_log, tmp_path, monkeypatch, capsys):
    import errno

    from hslam.runner import job
    from hslam.cli import main

    def full(out, *a, **k):
        (Path(out) / "trajectory.tum").write_text("partial")
        raise OSError(errno.ENOSPC, "No space left on device", str(Path(out) / "map.pgm"))

    monkeypatch.setattr(job, "write_all", full)
    out = tmp_path / "full"
    assert main(["run", str(sim_log), "-o", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"hslam: error: -o {out}: writing the outputs failed: No space left on device")
    assert "\n" not in err and "Traceback" not in err
    assert (out / ".incomplete").is_file() and not (out / "report.json").exists()
    assert not (out / ".lock").exists()


def test_marker_goes_only_after_the_report(sim_log, tmp_path, monkeypatch):
    from hslam.runner import job

    seen = []
    real = job.write_report

    def spy(out, report):
        seen.append((Path(out) / ".incomplete").exists())
        real(out, report)

    monkeypatch.setattr(job, "write_report", spy)
    out = tmp_path / "o"
    job.run_job(sim_log, job.Config(), out)
    assert seen == [True] and (out / "report.json").is_file() and not (out / ".incomplete").exists()


def test_a_failure_before_any_output_leaves_no_trace(sim_log, tmp_path):
    bad = tmp_path / "bad.tum"
    bad.write_text("1 2 3\n")
    out = tmp_path / "o"
    one_error(*hslam("run", sim_log, "-o", out, "--quiet", "--ground-truth", bad, timeout=60), "bad.tum:1")
    assert not out.exists()
    out.mkdir()
    one_error(*hslam("run", sim_log, "-o", out, "--quiet", "--ground-truth", bad, timeout=60), "bad.tum:1")
    assert list(out.iterdir()) == []


def test_a_log_that_fails_to_read_leaves_the_folder_and_an_earlier_run_alone(sim_log, tmp_path):
    """The readers stream, so a log forced to the wrong format (or cut at its first record) failed only
    once SLAM had begun, and left ``out/.incomplete`` behind, or with --overwrite had already deleted
    the earlier run's outputs. Nothing is touched until SLAM has read the log through."""
    out = tmp_path / "o"
    one_error(*hslam("run", sim_log, "--format", "rosbag", "-o", out, "--quiet", timeout=60),
              "format rosbag was asked for")
    assert not out.exists()
    rc, err = hslam("run", sim_log, "-o", out, "--quiet", timeout=120)
    assert rc == 0, err
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    one_error(*hslam("run", sim_log, "--format", "rosbag", "-o", out, "--overwrite", "--quiet", timeout=60),
              "format rosbag was asked for")
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before


def test_a_run_on_mostly_bad_records_says_so_at_the_end(tmp_path):
    """Six records with one stamp (and readings that differ): five are skipped, each of the first few with a
    warning, and the run ends with a one-scan map. The end of the run says how little of the log the outputs
    cover. Six copies of one record are one scan written six times: nothing is lost, and the end says nothing."""
    copies = tmp_path / "copies.clf"
    copies.write_text("FLASER 3 1.0 1.0 1.0 0 0 0 0 0 0 1.0 h 1.0\n" * 6)
    rc, err = hslam("run", copies, "-o", tmp_path / "c", "--quiet", timeout=120, cwd=tmp_path)
    assert rc == 0 and "the same readings as the scan with that stamp; skipped" in err, err
    assert "records were bad" not in err, err
    log = tmp_path / "same.clf"
    log.write_text("".join(f"FLASER 3 1.0 1.0 {1.0 + 0.1 * i:.1f} 0 0 0 0 0 0 1.0 h 1.0\n" for i in range(6)))
    rc, err = hslam("run", log, "-o", tmp_path / "o", "--quiet", timeout=120, cwd=tmp_path)
    assert rc == 0, err
    assert "only 1 scans were used and 5 records were bad (5 stamp)" in err.splitlines()[-1], err
    good = tmp_path / "good.clf"
    good.write_text("".join(f"FLASER 3 1.0 1.0 1.0 {0.1 * i} 0 0 {0.1 * i} 0 0 {i}.0 h {i}.0\n" for i in range(6))
                    + "FLASER 3 1.0 1.0 1.0 0 0 0 0 0 0 5.0 h 5.0\n")
    rc, err = hslam("run", good, "-o", tmp_path / "g", "--quiet", timeout=120, cwd=tmp_path)
    assert rc == 0 and "repeats a stamp" in err and "records were bad" not in err, err


def test_batch_does_not_skip_a_job_marked_incomplete(tmp_path):
    import yaml

    from hslam.runner.batch import finished_report, job_dir, load_manifest, run_job_task  # noqa: F401

    m = tmp_path / "m.yaml"
    m.write_text(yaml.safe_dump({"logs": [{"path": "x.clf"}]}))
    (job,) = load_manifest(m).jobs
    d = job_dir(tmp_path / "b", job)
    d.mkdir(parents=True)
    (d / "job_config.yaml").write_text(job.config_text(d))
    (d / "report.json").write_text('{"wall_s": 1.0}')
    assert finished_report(job, tmp_path / "b") is not None
    (d / ".incomplete").write_text("")
    assert finished_report(job, tmp_path / "b") is None


def test_config_fifo_device_and_oversized_files_are_refused(tmp_path, log):
    fifo = tmp_path / "c.yaml"
    os.mkfifo(fifo)
    one_error(*hslam("run", log, "-c", fifo, "-o", tmp_path / "o", "--quiet", timeout=30), "c.yaml",
              "not a regular file")
    one_error(*hslam("run", log, "-c", "/dev/zero", "-o", tmp_path / "o", "--quiet", timeout=30), "/dev/zero")
    from hslam import options

    big = tmp_path / "big.yaml"
    big.write_text("# padding\n" * 200)
    old, options.MAX_YAML_BYTES = options.MAX_YAML_BYTES, 1000
    try:
        with pytest.raises(ConfigError, match="larger than"):
            options.read_yaml(big)
    finally:
        options.MAX_YAML_BYTES = old


# -- item 1: checkpoints are data only -----------------------------------------------------------

class _Stop(BaseException):
    pass


def _checkpointed(sim_log, out: Path, monkeypatch, at: int = 25, every: int = 10) -> Path:
    """``hslam run --checkpoint-every 10`` into ``out``, stopped ``at`` scans in as by a kill."""
    from hslam.runner import job
    from hslam.pipeline import Pipeline

    real = Pipeline._step

    def step(state, scan):
        if state.store.persistent and len(state.stamps) == at:
            raise _Stop
        real(state, scan)

    import dataclasses

    cfg = job.Config()
    cfg = dataclasses.replace(cfg, submaps=dataclasses.replace(cfg.submaps, max_path=0.5))  # a few finished ones
    with monkeypatch.context() as m:
        m.setattr(Pipeline, "_step", staticmethod(step))
        with pytest.raises(_Stop):
            job.run_job(sim_log, cfg, out, checkpoint_every=every)
    assert (out / "checkpoint" / "state.json").is_file() and (out / "checkpoint" / "submaps" / "00000.npz").is_file()
    return out / "checkpoint"


def _evil(marker: Path):
    class Evil:
        def __reduce__(self):
            return os.system, (f"touch {marker}",)
    return Evil()


def test_planted_checkpoints_execute_nothing(sim_log, tmp_path, monkeypatch):
    """A pickle under the old name, a pickle under the npz's name, an npz holding an object array:
    each is one error naming the file, and the payload (it would create a file) never runs."""
    import json
    import pickle
    import shutil

    import numpy as np

    ckpt = _checkpointed(sim_log, tmp_path / "good", monkeypatch)
    head = json.loads((ckpt / "state.json").read_text())
    npz = ckpt / head["arrays"]
    marker = tmp_path / "pwned"

    def planted(name: str) -> Path:
        out = tmp_path / name
        shutil.copytree(tmp_path / "good", out)
        return out

    old = planted("old")
    (old / "checkpoint" / "state.json").unlink()
    (old / "checkpoint" / "state.pkl").write_bytes(pickle.dumps({"version": 1, "state": _evil(marker)}))
    one_error(*hslam("run", "--resume", old, "--quiet", timeout=60), "state.pkl", "older hslam",
              "rerun without --resume")

    renamed = planted("renamed")
    (renamed / "checkpoint" / npz.name).write_bytes(pickle.dumps(_evil(marker)))
    one_error(*hslam("run", "--resume", renamed, "--quiet", timeout=60), npz.name, "pickled data", "refused unread")

    objects = planted("objects")
    with np.load(npz) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["ekf.P"] = np.array([_evil(marker)], dtype=object)
    with open(objects / "checkpoint" / npz.name, "wb") as f:
        np.savez(f, **arrays)
    one_error(*hslam("run", "--resume", objects, "--quiet", timeout=60), npz.name, "pickled data")
    assert not marker.exists(), "a planted checkpoint ran code"
    for out in (old, renamed, objects):
        assert not (out / "trajectory.tum").exists()


def test_malformed_checkpoints_are_one_error_naming_file_and_key(sim_log, tmp_path, monkeypatch):
    import json
    import shutil

    import numpy as np

    ckpt = _checkpointed(sim_log, tmp_path / "good", monkeypatch)
    text = (ckpt / "state.json").read_text()
    head = json.loads(text)
    npz = ckpt / head["arrays"]
    with np.load(npz) as z:
        arrays = {k: z[k] for k in z.files}

    def case(name: str, state_json: str | None = None, **changed) -> Path:
        out = tmp_path / name
        shutil.copytree(tmp_path / "good", out)
        if state_json is not None:
            (out / "checkpoint" / "state.json").write_text(state_json)
        if changed:
            with open(out / "checkpoint" / npz.name, "wb") as f:
                np.savez(f, **{**arrays, **changed})
        return out

    truncated = case("truncated")
    (truncated / "checkpoint" / npz.name).write_bytes(npz.read_bytes()[: npz.stat().st_size // 2])
    cases = [
        (truncated, (npz.name, "unreadable checkpoint arrays")),
        (case("json", state_json=text[: len(text) // 2]), ("state.json", "unreadable checkpoint")),
        (case("version", state_json=text.replace(f'"version": {VERSION}', f'"version": {VERSION + 5}')),
         (f"format version {VERSION + 5}",)),
        (case("foreign", state_json='{"format": "x"}'), ("state.json", "not an hslam checkpoint")),
        (case("escape", state_json=text.replace(npz.name, "../../etc/passwd")), ("'arrays' does not name",)),
        (case("nan", **{"ekf.P": np.full_like(arrays["ekf.P"], np.nan)}), ("ekf.P", "NaN")),
        (case("shape", **{"local.pose": np.zeros(4)}), ("local.pose", "shape (4,), expected (3)")),
        (case("dtype", **{"stamps": arrays["stamps"].astype(np.float32)}), ("stamps", "dtype float32")),
        (case("index", **{"ids": arrays["ids"] + 1000}), ("ids", "submap index")),
        (case("missing", state_json=text.replace('"slam_s"', '"slam_z"')), ("slam_s", "missing")),
    ]
    for out, needles in cases:
        one_error(*hslam("run", "--resume", out, "--quiet", timeout=60), *needles)
        assert not (out / "trajectory.tum").exists(), out
    gone = case("gone")
    (gone / "checkpoint" / "submaps" / "00000.npz").unlink()
    one_error(*hslam("run", "--resume", gone, "--quiet", timeout=60), "submap 0 is not in")
    damaged = case("damaged")
    (damaged / "checkpoint" / "submaps" / "00000.npz").write_bytes(b"PK\x03\x04garbage")
    # read again when a loop candidate or the outputs need it (the mosaic always does)
    one_error(*hslam("run", "--resume", damaged, "--quiet", timeout=120), "00000.npz", "unreadable submap")
    rc, err = hslam("run", "--resume", tmp_path / "good", "--quiet", timeout=120)
    assert rc == 0 and "Traceback" not in err, err
    assert not (tmp_path / "good" / "checkpoint").exists()


# -- item 6: only what hslam wrote is removed; spill folders are per run --------------------------

def test_checkpoint_folder_keeps_a_users_file(sim_log, tmp_path, monkeypatch):
    out = tmp_path / "o"
    (out / "checkpoint").mkdir(parents=True)
    (out / "checkpoint" / "notes.txt").write_text("mine")
    rc, err = hslam("run", sim_log, "-o", out, "--overwrite", "--checkpoint-every", "10", "--quiet", timeout=120)
    assert rc == 0, err
    assert [p.name for p in (out / "checkpoint").iterdir()] == ["notes.txt"]
    # an interrupted run's checkpoint beside a user's file: --overwrite removes the run's files only
    out2 = tmp_path / "o2"
    ckpt = _checkpointed(sim_log, out2, monkeypatch)
    (ckpt / "notes.txt").write_text("mine")
    (ckpt / "submaps" / "keep.npz").write_text("mine too")
    rc, err = hslam("run", sim_log, "-o", out2, "--overwrite", "--quiet", timeout=120)
    assert rc == 0, err
    assert sorted(str(p.relative_to(ckpt)) for p in ckpt.rglob("*")) == ["notes.txt", "submaps", "submaps/keep.npz"]


def test_shared_spill_dir_is_per_run_and_cleaned(sim_log, tmp_path):
    spill = tmp_path / "spill"
    (tmp_path / "c.yaml").write_text(f"store: {{budget_mb: 0.0, spill_dir: {spill}}}\nsubmaps: {{max_path: 0.5}}\n")
    (tmp_path / "alone.yaml").write_text("store: {budget_mb: 0.0}\nsubmaps: {max_path: 0.5}\n")
    procs = [subprocess.Popen([sys.executable, "-m", "hslam", "run", str(sim_log), "-c", str(tmp_path / "c.yaml"),
                               "-o", str(tmp_path / name), "--quiet"], stderr=subprocess.PIPE, text=True)
             for name in ("a", "b")]
    for p in procs:
        assert p.wait(timeout=180) == 0, p.stderr.read()
    rc, err = hslam("run", sim_log, "-c", tmp_path / "alone.yaml", "-o", tmp_path / "alone", "--quiet", timeout=120)
    assert rc == 0, err
    for name in ("a", "b"):
        assert (tmp_path / name / "trajectory.tum").read_bytes() == (tmp_path / "alone" / "trajectory.tum").read_bytes()
        assert (tmp_path / name / "map.pgm").read_bytes() == (tmp_path / "alone" / "map.pgm").read_bytes()
        assert json_report(tmp_path / name)["submaps_spilled"] > 0
    assert list(spill.iterdir()) == [], "a run left its spill folder behind"


def json_report(out: Path) -> dict:
    import json

    return json.loads((out / "report.json").read_text())


# -- item 4: every key of every section, hostile values: a clear error or a run that works ---------

@pytest.fixture(scope="module")
def tiny_log(tmp_path_factory) -> Path:
    return _office_log(tmp_path_factory, 1, 12)


HOSTILE = [float("nan"), float("inf"), float("-inf"), -1, -1e-3, 0, 0.0, 1e-300, 1e308, 10**30, -10**30,
           True, False, None, "", "x", [], [1.0, 2.0], {"a": 1}]


def test_every_key_of_every_section_with_a_run(tiny_log, tmp_path):
    """Draws (NaN, infinities, negatives, zero, tiny, huge, strings, lists, bools, null) for every key of
    every section: the config is refused with one line naming the key, or it loads and a 12-scan run
    and its outputs (the figures for output.* keys) complete without any exception."""
    import dataclasses
    import itertools

    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    from hslam.config import Config
    from hslam.io import open_log
    from hslam.options import from_dict
    from hslam.runner.outputs import write_all
    from hslam.runner.slam import run_slam

    counter = itertools.count()
    values = st.one_of(st.sampled_from(HOSTILE), st.floats(-1e6, 1e6), st.integers(-100, 10**6))

    # derandomize: the same 400 draws every run, so CI's time does not depend on its luck (a random draw of
    # matcher.smoothing_sigma 29 m at 0.05 m cells ran the 12-scan log for over 20 minutes)
    @settings(max_examples=400, deadline=None, suppress_health_check=list(HealthCheck), database=None,
              derandomize=True)
    @given(key=st.sampled_from(_keys()), value=values)
    def check(key, value):
        section, name = key.rsplit(".", 1)
        try:
            cfg = from_dict(Config, _nested(key, value))
        except ConfigError as e:
            msg = str(e)
            assert "\n" not in msg and len(msg) < 400, msg
            assert key in msg or (section in msg and name in msg), (key, value, msg)
            return
        if not key.startswith("output."):
            cfg = dataclasses.replace(cfg, output=dataclasses.replace(cfg.output, figures=False))
        if cfg.odometry.source == "kiss_icp":
            return  # a separate optional dependency, run by its own tests
        out = tmp_path / str(next(counter))
        try:
            result = run_slam(open_log(tiny_log, cfg.reader), cfg)
            write_all(out, result, cfg)
        except HslamError as e:  # a config the log cannot satisfy: still one line that names the key
            assert key in str(e) or name in str(e), (key, value, str(e))
        else:
            assert (out / "trajectory.tum").is_file()

    check()


@pytest.mark.parametrize("key, value, refused", [("grid.l_max", 1e-300, False), ("grid.l_min", -1e-300, False),
                                                  ("grid.l_max", 1e308, True), ("grid.l_min", -1e308, True),
                                                  ("grid.l_max", 1e5, True), ("dynamic.occupied_above", 1e308, True),
                                                  ("dynamic.free_below", -1e308, True),
                                                  ("dynamic.moving_max", 1e5, True)])
def test_log_odds_clamps_at_the_edges_of_float(tiny_log, tmp_path, key, value, refused):
    """Clamps a hair from l0 (the legend's shade has no span to divide) run and draw without one
    RuntimeWarning; log-odds clamps and moving-layer thresholds beyond float16, the stored submaps'
    storage, are refused naming the key."""
    import warnings

    from hslam.config import Config
    from hslam.io import open_log
    from hslam.options import from_dict
    from hslam.runner.outputs import write_all
    from hslam.runner.slam import run_slam

    if refused:
        with pytest.raises(ConfigError, match=key.replace(".", r"\.") + ".*float16"):
            from_dict(Config, _nested(key, value))
        return
    cfg = from_dict(Config, _nested(key, value))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        write_all(tmp_path / "o", run_slam(open_log(tiny_log, cfg.reader), cfg), cfg)
    assert (tmp_path / "o" / "map.png").is_file()


def test_section_values_through_the_cli(tmp_path, log):
    for name, text, needles in (
            ("range.yaml", "local: {match_range: -1}\n", ("local.match_range", "(0, 1e+09]", "-1")),
            ("score.yaml", "loops: {min_score: 1.5}\n", ("loops.min_score", "[0, 1]", "1.5")),
            ("mosaic.yaml", "output: {mosaic_resolution: -0.1}\n", ("output.mosaic_resolution", "-0.1")),
            ("window.yaml", "local: {min_window_deg: 20, max_window_deg: 10}\n", ("local.min_window_deg",)),
            ("spill.yaml", "store: {spill_dir: ''}\n", ("store.spill_dir",))):
        (tmp_path / name).write_text(text)
        one_error(*hslam("run", log, "-c", tmp_path / name, "-o", tmp_path / "o", "--quiet", timeout=30),
                  name, *needles)
    assert not (tmp_path / "o").exists()


def test_a_grid_larger_than_the_machine_is_refused_before_allocating(tmp_path, log):
    """The estimate comes first: no 58 TiB allocation (and no MemoryError) is ever tried."""
    big = tmp_path / "big.yaml"
    big.write_text("grid: {resolution: 1.0e-5}\nsubmaps: {width: 2000, height: 2000, margin: 100}\n")
    line = one_error(*hslam("run", log, "-c", big, "-o", tmp_path / "o", "--quiet", timeout=30), "big.yaml",
                     "a 2000 x 2000 m grid at 1e-05 m needs", "PiB", "this machine has")
    assert "grid.resolution" in line
    one_error(*hslam("map", log, "-o", tmp_path / "m", "--resolution", "0.00001", timeout=30),
              "--resolution 1e-05", "a 20 x 20 m grid at 1e-05 m needs 29.1 TiB")
    assert not (tmp_path / "o").exists() and not (tmp_path / "m").exists()
    mosaic = tmp_path / "mosaic.yaml"
    mosaic.write_text("output: {mosaic_resolution: 1.0e-5}\n")
    one_error(*hslam("run", log, "-c", mosaic, "-o", tmp_path / "o", "--quiet", timeout=30),
              "output.mosaic_resolution", "needs")


def test_a_blur_of_tens_of_cells_is_refused_before_running(tmp_path, log):
    """matcher.smoothing_sigma 29 m at 0.05 m cells ran a 12-scan log for over 20 minutes: refused up front,
    naming the key, its size in cells and the bound, and the memory check keeps its place for a grid too fine."""
    wide = tmp_path / "wide.yaml"
    wide.write_text("matcher: {smoothing_sigma: 29.0}\n")
    line = one_error(*hslam("run", log, "-c", wide, "-o", tmp_path / "o", "--quiet", timeout=30), "wide.yaml",
                     "matcher.smoothing_sigma 29 m is 580 cells of grid.resolution 0.05 m", "at most 20 cells")
    assert "at most 1 m" in line and len(line) < 400
    assert not (tmp_path / "o").exists()
    edge = tmp_path / "edge.yaml"  # exactly the bound runs; a hair above it does not
    edge.write_text("grid: {resolution: 0.01}\nmatcher: {smoothing_sigma: 0.2}\n")
    from hslam.config import load_config
    load_config(edge)
    edge.write_text("grid: {resolution: 0.01}\nmatcher: {smoothing_sigma: 0.2001}\n")
    with pytest.raises(ConfigError, match="smoothing_sigma"):
        load_config(edge)


def test_map_and_demo_hold_their_folder_as_run_does(tmp_path, monkeypatch, capsys):
    from hslam.runner import job
    from hslam.cli import main
    from hslam.io.atomic import FolderLock

    posed = tmp_path / "posed.clf"
    posed.write_text("".join(f"FLASER 3 1.0 1.0 1.0 {0.1 * i} 0 0 {0.1 * i} 0 0 {i}.0 h {i}.0\n" for i in range(5)))
    for cmd in (["map", posed, "--poses", "odometry"], ["demo", "--scans", "2"]):
        out = tmp_path / cmd[0]
        with FolderLock(out):
            one_error(*hslam(*cmd, "-o", out, timeout=60), str(out), "another hslam run is writing into this folder")
        rc, err = hslam(*cmd, "-o", out, "--quiet" if cmd[0] == "demo" else "--overwrite", timeout=300)
        assert rc == 0 and "Traceback" not in err, err
        assert not (out / ".incomplete").exists() and not (out / ".lock").exists()
    # a map whose write fails stays marked incomplete; a demo whose run fails too
    import errno

    from hslam.io import mapfile

    def full(grid, out, *a, **k):
        (Path(out) / "map.pgm").write_text("partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(mapfile, "write_map_server", full)
    out = tmp_path / "map-full"
    assert main(["map", str(posed), "--poses", "odometry", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "No space left on device" in err and (out / ".incomplete").is_file() and not (out / ".lock").exists()
    monkeypatch.setattr(job, "write_all", lambda out, *a, **k: (_ for _ in ()).throw(
        OSError(errno.ENOSPC, "No space left on device")))
    out = tmp_path / "demo-full"
    assert main(["demo", "--scans", "2", "-o", str(out), "--quiet"]) == 2
    assert (out / ".incomplete").is_file() and not (out / ".lock").exists()


@pytest.mark.parametrize("key", ["matcher.bnb_depth", "loops.max_candidates", "submaps.max_scans"])
def test_an_integer_beyond_int64_is_refused_in_one_short_line(key):
    """CI's random draw found bnb_depth = a 360-digit integer echoed whole in its range error."""
    from hslam.config import Config
    from hslam.options import from_dict

    for value in (10 ** 400, -(2 ** 63) - 1, 2 ** 63):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.") + ".*too large for an integer") as e:
            from_dict(Config, _nested(key, value))
        assert "\n" not in str(e.value) and len(str(e.value)) < 200



def test_negative_seeds_counts_and_drift_flags_are_one_line(tmp_path):
    """A stranger's ``--seed -1`` reached numpy's SeedSequence and ended in its traceback; a negative noise
    std or ``--scale -2`` wrote a log whose odometry meant nothing; ``--checkpoint-every -5`` ran without
    checkpoints. Each is refused before anything is written, naming the flag and the value."""
    posed = tmp_path / "posed.clf"
    posed.write_text("".join(f"FLASER 3 1.0 1.0 1.0 {0.1 * i} 0 0 {0.1 * i + 0.5} 0 0 {i}.0 h {i}.0\n"
                             for i in range(5)))  # pose fields (given) differ from the odometry
    out = tmp_path / "o"
    for args, needles in (
            (["sim", "office", "--seed", "-1"], ("--seed -1", "at least 0")),
            (["sim", "perturb", posed, "--seed", "-3"], ("--seed -3", "at least 0")),
            (["demo", "--seed", "-2", "--quiet"], ("--seed -2", "at least 0")),
            (["sim", "perturb", posed, "--trans", "-1"], ("--trans -1.0", ">= 0")),
            (["sim", "perturb", posed, "--walk-deg", "nan"], ("--walk-deg nan", "finite")),
            (["sim", "perturb", posed, "--scale", "-1"], ("--scale -1.0", "> -1")),
            (["run", posed, "--checkpoint-every", "-5", "--quiet"], ("--checkpoint-every -5", "at least 0"))):
        one_error(*hslam(*args, "-o", out, timeout=60), *needles)
        assert not out.exists(), args
    for text, needles in (("seed: -4\n", ("bad.yaml", "seed: -4", "at least 0")),
                          ("scans: 0\n", ("bad.yaml", "scans: 0", "at least 1"))):
        (tmp_path / "bad.yaml").write_text(text)
        one_error(*hslam("sim", tmp_path / "bad.yaml", "-o", out, timeout=60), *needles)
        assert not out.exists()
    rc, err = hslam("sim", "perturb", posed, "--trans", "0", "--scale", "-0.5", "-o", out, timeout=60)
    assert rc == 0, err  # the edges that mean something still run


def test_drift_model_refuses_what_the_flags_refuse():
    from hslam.sim.perturb import DriftModel
    from hslam.sim.scenario import check_seed

    for field, value in (("rot", -0.1), ("xy_per_rad", float("inf")), ("scale", -1.0), ("bias_deg", float("nan"))):
        with pytest.raises(ConfigError, match=field):
            DriftModel(**{field: value})
    DriftModel(bias_deg=-0.3, scale=-0.2)  # a bias and a scale may be negative
    for bad in (-1, 1.5, True, "3"):
        with pytest.raises(ConfigError, match="seed"):
            check_seed(bad)
    assert check_seed(np.int64(7)) == 7


def test_closed_stdout_ends_quietly(tmp_path):
    """``hslam info LOG | head -1``: the pipe closes under the printout; a BrokenPipeError traceback was
    the answer. Now: no traceback, the status a shell gives a SIGPIPE'd tool."""
    posed = tmp_path / "posed.clf"
    posed.write_text("".join(f"FLASER 3 1.0 1.0 1.0 {0.1 * i} 0 0 {0.1 * i} 0 0 {i}.0 h {i}.0\n" for i in range(5)))
    proc = subprocess.Popen([sys.executable, "-m", "hslam", "info", str(posed)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()  # closed before hslam writes a byte
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err
