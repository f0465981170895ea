"""``hslam batch MANIFEST -o DIR [--workers N] [--scheduler ADDR] [--dry-run]``: many runs on Dask.

Exit status: 0 when every job is ok (or was finished by an earlier batch),
1 when some job failed (the others still run; see DIR/results.csv), 2 on a
bad manifest or an unreachable scheduler.
"""

from __future__ import annotations

import argparse
import contextlib
import re
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("batch", help="run logs x configs (x parameter sweep) from a manifest on Dask",
                       description="Run every job of MANIFEST (see hslam.runner.batch for its keys) with hslam run in a "
                                   "subprocess on a Dask cluster; write DIR/runs/<job id>/, DIR/results.csv, "
                                   "DIR/results.json and DIR/summary.png. Jobs finished by an earlier batch "
                                   "into DIR are skipped. Exit 0: all ok; 1: some job failed; 2: bad manifest.")
    p.add_argument("manifest", type=Path, help="batch manifest (YAML)")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="local cluster: worker processes, one run each at a time (default: %(default)s)")
    p.add_argument("--scheduler", metavar="ADDR", help="existing Dask scheduler (tcp://HOST:PORT) instead of a "
                                                       "local cluster; its workers must see the same files")
    p.add_argument("--dry-run", action="store_true", help="list the jobs and what would run; run nothing")
    p.set_defaults(func=main)


CONNECT_TIMEOUT_S = 5.0   # TCP connect, then the scheduler's first message
MAX_HANDSHAKE = 1 << 20  # a Dask handshake is well below a MiB; a larger length is someone else's bytes
_ADDRESS = re.compile(r"^(?:(?P<scheme>[A-Za-z][A-Za-z0-9+.-]*)://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[^\s:/\[\]]+)"
                      r":(?P<port>\d{1,5})/?$")


def parse_scheduler(address: str) -> tuple[str, str, int]:
    """``(scheme, host, port)`` of ``tcp://HOST:PORT`` (or ``tls://``, or bare ``HOST:PORT``);
    ``ConfigError`` for anything else."""
    from ..errors import ConfigError

    m = _ADDRESS.match(address.strip())
    if m is None:
        raise ConfigError(f"--scheduler {address[:80]}: not a scheduler address (expected tcp://HOST:PORT)")
    scheme = (m["scheme"] or "tcp").lower()
    if scheme not in ("tcp", "tls"):
        raise ConfigError(f"--scheduler {address[:80]}: unsupported scheme {scheme}:// (expected tcp:// or tls://)")
    port = int(m["port"])
    if not 0 < port < 65536:
        raise ConfigError(f"--scheduler {address[:80]}: port {port} is out of range")
    return scheme, m["host"].strip("[]"), port


def probe_scheduler(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """``HslamError`` unless a Dask scheduler answers at ``address`` within ``timeout`` seconds.

    Dask's own client waits for a handshake without a deadline (an HTTP server on
    the port: forever) and trusts its length prefix (someone else's bytes: an
    exabyte allocation). So: connect with a timeout and read the first 8 bytes
    (a Dask scheduler sends its handshake at once, length first) with one too.
    """
    import socket
    import struct

    from ..errors import HslamError

    scheme, host, port = parse_scheduler(address)
    where = f"--scheduler {address[:80]}"
    try:
        sock = socket.create_connection((host, port), timeout=timeout)
    except socket.timeout:
        raise HslamError(f"{where}: no answer within {timeout:g} s (host down or port filtered?)") from None
    except OSError as e:
        raise HslamError(f"{where}: cannot connect ({e.strerror or e})") from None
    if scheme != "tcp":
        sock.close()
        return
    with sock:
        head = b""
        try:
            while len(head) < 8:
                chunk = sock.recv(8 - len(head))
                if not chunk:
                    break
                head += chunk
        except socket.timeout:
            raise HslamError(f"{where}: connected, but nothing answered like a Dask scheduler within {timeout:g} s "
                             "(is it another kind of server?)") from None
        except OSError as e:
            raise HslamError(f"{where}: connection failed ({e.strerror or e})") from None
    if len(head) < 8:
        raise HslamError(f"{where}: the server closed the connection without a Dask handshake")
    (n,) = struct.unpack("<Q", head)
    if not 0 < n <= MAX_HANDSHAKE:
        shown = head.decode("latin-1").encode("unicode_escape").decode("ascii")
        raise HslamError(f"{where}: not a Dask scheduler (it sent {shown!r}...)")


def _connect(args):
    """A context manager yielding a Dask client for ``--scheduler`` or a new local cluster."""
    import logging

    from dask.distributed import Client, LocalCluster

    from ..errors import HslamError

    if not args.verbose:  # distributed logs its cluster's life at INFO
        logging.getLogger("distributed").setLevel(logging.WARNING)

    @contextlib.contextmanager
    def connect():
        if args.scheduler:
            probe_scheduler(args.scheduler)
            try:
                client = Client(args.scheduler, timeout=CONNECT_TIMEOUT_S * 2)
            except HslamError:
                raise
            except Exception as e:  # noqa: BLE001 - whatever distributed raises is one line here
                raise HslamError(f"--scheduler {args.scheduler[:80]}: cannot connect ({type(e).__name__}: "
                                 f"{str(e)[:200]})") from None
            with client:
                yield client
        else:
            with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                              dashboard_address=":0") as cluster, Client(cluster) as client:
                yield client

    return connect


def main(args: argparse.Namespace) -> int:
    import sys
    import time

    from ..runner.batch import finished_report, job_dir, load_manifest, run_batch
    from ..errors import ConfigError

    if args.workers < 1:
        raise ConfigError(f"--workers {args.workers}: must be at least 1")
    if args.scheduler is not None:
        parse_scheduler(args.scheduler)  # a malformed address fails before the manifest is read
    if args.output.exists() and not args.output.is_dir():
        raise ConfigError(f"-o {args.output}: is a file, not a folder (give a folder for the results)")
    manifest = load_manifest(args.manifest)
    missing = manifest.missing()
    if missing and not args.dry_run:
        shown = ", ".join(map(str, missing[:3])) + (f" and {len(missing) - 3} more" if len(missing) > 3 else "")
        if not args.scheduler:  # a typo found now, not after hours of the other runs
            raise ConfigError(f"{args.manifest}: {len(missing)} input file{'s' * (len(missing) > 1)} not found: "
                              f"{shown}; nothing was run (--dry-run lists the jobs)")
        print(f"hslam: warning: {len(missing)} input files not found here ({shown}); running anyway, as the "
              "scheduler's workers may see other files", file=sys.stderr)
    if args.dry_run:
        for job in manifest.jobs:
            state = "done, skip" if finished_report(job, args.output) is not None else "run"
            if any(p in missing for p in job.inputs()):
                state = "missing"
            print(f"{state:<10}  {job.id}  ->  {job_dir(args.output, job)}")
        return 0
    bar = None
    if sys.stderr.isatty():
        from tqdm import tqdm
        todo = sum(finished_report(job, args.output) is None for job in manifest.jobs)
        bar = tqdm(total=todo, unit="job", desc="hslam batch", file=sys.stderr)
    t0 = time.perf_counter()
    try:
        rows = run_batch(manifest, args.output, _connect(args), on_done=(lambda job, o: bar.update(1)) if bar else None)
    finally:
        if bar is not None:
            bar.close()
    _print_table(rows)
    counts = {s: sum(r["status"] == s for r in rows) for s in ("ok", "skipped-done", "failed")}
    print(f"{len(rows)} jobs: {counts['ok']} ok, {counts['skipped-done']} skipped (finished before), "
          f"{counts['failed']} failed; {time.perf_counter() - t0:.1f} s; results in {args.output / 'results.csv'}")
    return 1 if counts["failed"] else 0


def _fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _print_table(rows: list[dict]) -> None:
    header = ("job", "status", "rel all [m]", "rel 10s [m]", "ATE [m]", "loops a/r", "wall [s]", "scans/s", "MB",
              "error")
    table = [header]
    for r in rows:
        loops = "-" if r["loops_accepted"] is None else f"{r['loops_accepted']}/{r['loops_rejected']}"
        table.append((r["id"], r["status"], _fmt(r["rel_all_trans_mean_m"], ".4f"),
                      _fmt(r["rel_span10_trans_mean_m"], ".4f"), _fmt(r["ate_closed_m"], ".3f"), loops,
                      _fmt(r["wall_s"], ".1f"), _fmt(r["scans_per_s"], ".0f"), _fmt(r["peak_rss_mb"], ".0f"),
                      r["error"]))
    widths = [max(len(str(row[i])) for row in table) for i in range(len(header) - 1)]
    for row in table:
        print("  ".join(f"{c:<{w}}" for c, w in zip(row, widths)) + "  " + row[-1])
