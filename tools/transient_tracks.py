#!/usr/bin/env python3
"""What walked through a log, found without the moving-object layer, and how much of it the layer marks.

    python tools/transient_tracks.py LOG RUNDIR [--dt 1.0] [--max-range 40] [--list 10] [--json FILE]

RUNDIR is ``hslam run LOG -o RUNDIR`` with the layer on (its ``trajectory.tum``, ``config.yaml`` and
``submaps/*.npz``). Prints the walking tracks of transient returns (``hslam.eval.transient``: returns whose
place the scans ``--dt`` s before and after both see through, clustered, linked, travelling >= 1 m) and the
share of their cells within a cell of the run's marked-moving cells (the filtered mosaic, as
``map_moving.png`` draws it). A check of the layer on real logs, where no truth of the people exists.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's hslam

from hslam import se2  # noqa: E402
from hslam.config import load_config  # noqa: E402
from hslam.eval.moving import run_mosaic  # noqa: E402
from hslam.eval.transient import TransientConfig, coverage, walking_tracks  # noqa: E402
from hslam.io import open_log  # noqa: E402
from hslam.io.trajectory import read_tum  # noqa: E402
from hslam.mapping.dynamic import moving_cells  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("rundir", type=Path)
    ap.add_argument("--dt", type=float, default=TransientConfig.dt_s, help="seconds to the scans compared")
    ap.add_argument("--max-range", type=float, default=TransientConfig.max_range, help="returns judged (m)")
    ap.add_argument("--list", type=int, default=10, help="print this many of the longest tracks")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    cfg = load_config(args.rundir / "config.yaml")
    est = read_tum(args.rundir / "trajectory.tum")
    at = {round(float(t), 6): k for k, t in enumerate(est.stamps)}
    scans = [s for s in open_log(args.log, cfg.reader).scans() if round(s.stamp, 6) in at]
    if not scans:
        print(f"{args.rundir / 'trajectory.tum'}: no pose at any scan stamp of {args.log}", file=sys.stderr)
        return 1
    laser = np.array([se2.compose(est.poses[at[round(s.stamp, 6)]], s.T_base_laser) for s in scans])
    tcfg = dataclasses.replace(TransientConfig(), dt_s=args.dt, max_range=args.max_range)
    tracks = walking_tracks(scans, laser, tcfg)
    grid = run_mosaic(args.rundir, cfg)
    cov = coverage(tracks, grid, moving_cells(grid, cfg.dynamic))
    print(f"{len(scans)} scans; {cov.tracks} walking tracks of transient returns; their {cov.cells} cells, "
          f"{cov.marked} within a cell of a marked-moving one ({cov.share:.3f})")
    for t in tracks[:args.list]:
        a, b = t[0], t[-1]
        print(f"  scans {scans[a.scan].index}-{scans[b.scan].index} ({b.stamp - a.stamp:.1f} s, {len(t)} clusters): "
              f"({a.center[0]:.1f}, {a.center[1]:.1f}) -> ({b.center[0]:.1f}, {b.center[1]:.1f}) m")
    if args.json:
        args.json.write_text(json.dumps(cov.to_json(), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
