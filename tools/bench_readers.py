"""Read logs end to end and print scans, wall time and scans/s per file.

    python tools/bench_readers.py [LOG ...]   (default: the shared Freiburg and corrected logs)
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DATASETS = Path(os.environ.get("HSLAM_DATASETS", REPO.parent / "shared" / "datasets"))
DEFAULT = ["freiburg/intel.bag", "freiburg/fr079.bag", "freiburg/mit-csail.bag", "freiburg/mit-csail.clf.gz",
           "corrected/intel-corrected.log.gz", "corrected/freiburg-079-corrected.log.gz"]


def bench(path: Path) -> tuple[str, int, float]:
    from hslam.io import open_log

    reader = open_log(path)
    t0 = time.perf_counter()
    n = sum(1 for _ in reader.scans())
    return reader.format, n, time.perf_counter() - t0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("logs", nargs="*", type=Path, help="logs to read (default: the shared datasets)")
    args = p.parse_args(argv)
    logs = args.logs or [DATASETS / d for d in DEFAULT]
    print(f"{'file':<40} {'format':<7} {'scans':>7} {'wall s':>8} {'scans/s':>9}")
    for path in logs:
        fmt, n, dt = bench(path)
        print(f"{path.name:<40} {fmt:<7} {n:>7} {dt:>8.2f} {n / dt:>9.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
