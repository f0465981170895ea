#!/usr/bin/env python3
"""Score a run's moving-object layer against a simulated run's truth (Wang 2004, Figure 3.25).

    python tools/score_moving.py SIMDIR RUNDIR [--baseline RUNDIR0] [--band 2] [--tol 0.1] [--align scan|global] [--json FILE]

SIMDIR is ``hslam sim ... --moving-objects -o SIMDIR`` (log.clf.gz, ground_truth.tum,
moving_objects.csv, world_segments.csv); RUNDIR is ``hslam run SIMDIR/log.clf.gz -o RUNDIR``
with the layer on (it reads RUNDIR/submaps/*.npz and trajectory.tum). Prints the precision
and recall of the cells marked moving (``hslam.eval.moving.score_run``, definitions in its
module) and the aligned ATE of RUNDIR and, with ``--baseline``, of a run without the layer.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's hslam

from hslam.eval.moving import ate_of, score_run  # noqa: E402
from hslam.io.trajectory import read_tum  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("simdir", type=Path)
    ap.add_argument("rundir", type=Path)
    ap.add_argument("--baseline", type=Path, help="a run of the same log without the layer (for its ATE)")
    ap.add_argument("--band", type=int, default=2, help="cells near a static wall left out (default 2)")
    ap.add_argument("--tol", type=float, default=0.1, help="object footprints inflated by this (m)")
    ap.add_argument("--align", choices=("scan", "global"), default="scan",
                    help="truth into the estimate's frame per scan (default) or by one SE(2) for the run")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    r = score_run(args.simdir, args.rundir, args.band, args.tol, args.align)
    if args.baseline:
        r["ate_rmse_baseline"] = ate_of(args.baseline, read_tum(args.simdir / "ground_truth.tum"))
    print(f"moving cells: precision {r['precision']:.3f} ({r['true_marked']}/{r['marked']}), "
          f"recall {r['recall']:.3f} ({r['seen_marked']}/{r['seen']}); ATE {r['ate_rmse']:.4f} m"
          + (f" (without the layer {r['ate_rmse_baseline']:.4f} m)" if args.baseline else ""))
    if args.json:
        args.json.write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
