#!/usr/bin/env python3
"""Is a relations file rounded to a grid? Its lattice signature against raw odometry.

    python tools/reference_resolution.py [--datasets DIR] [--cell 0.05] [--max-span 10]
                                         [--estimate NAME=TRAJ.tum ...]

For each Freiburg log with a relations file (default ``../shared/datasets/freiburg``)
prints: relations compared, the share whose translation equals the odometry's
exactly (< 0.1 mm), the share on the ``cell`` lattice lengths
``cell * sqrt(a^2 + b^2)``, and, for a quantised reference, the error floor a
perfect estimator would score (``hslam.eval.reference``: rounded random-walk
model fitted to the share of exact zeros). ``--estimate mit-csail=T.tum``
also splits that trajectory's relations error into the relations where the
reference equals odometry and the ones where it jumps by a cell or more.

``--simulate`` shows the effect where the truth is known: it simulates the
corridor scenario, runs ``hslam run --no-loops`` on it, builds a reference by
rounding the true correction of the odometry to the ``cell`` lattice, and
scores the truth, hslam and the odometry against both the truth and that
rounded reference.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from hslam import se2
from hslam.eval.metrics import nearest_index, relations_error
from hslam.eval.reference import lattice_report, odometry_residuals
from hslam.io.odometry import odometry_trajectory
from hslam.io.relations import read_relations
from hslam.io.trajectory import read_tum
from hslam.types import Relations

DEFAULT = Path(__file__).resolve().parents[1].parent / "shared" / "datasets" / "freiburg"
LOGS = {"intel": "intel.bag", "fr079": "fr079.bag", "mit-csail": "mit-csail.bag"}


def simulate(cell: float, scans: int = 1500) -> None:
    """Truth, hslam and odometry scored against the truth and against a lattice-rounded reference."""
    with tempfile.TemporaryDirectory() as tmp:
        sim, run = Path(tmp) / "sim", Path(tmp) / "run"
        hslam = [sys.executable, "-m", "hslam"]
        subprocess.run(hslam + ["sim", "corridor", "-o", str(sim), "--scans", str(scans), "--no-progress"],
                       check=True, capture_output=True)
        subprocess.run(hslam + ["run", str(sim / "log.clf.gz"), "-o", str(run), "--no-loops"],
                       check=True, capture_output=True)
        truth, est = read_tum(sim / "ground_truth.tum"), read_tum(run / "trajectory.tum")
        odom, _ = odometry_trajectory(sim / "log.clf.gz")
    i, _ = nearest_index(odom.stamps, truth.stamps, 1e-3)
    rounded = truth.poses.copy()
    rounded[:, :2] = odom.poses[i, :2] + np.round((truth.poses[:, :2] - odom.poses[i, :2]) / cell) * cell
    k = np.arange(len(truth) - 1)

    def relations(poses):
        return Relations(truth.stamps[k], truth.stamps[k + 1], se2.between(poses[k], poses[k + 1]))

    exact, coarse = relations(truth.poses), relations(rounded)
    print(f"simulated corridor, {scans} scans, consecutive relations; reference = odometry + true correction "
          f"rounded to {cell:g} m")
    print("| trajectory | against the truth | against the rounded reference |")
    print("|---|---|---|")
    for name, traj in (("truth", truth), ("hslam --no-loops", est), ("odometry", odom)):
        print(f"| {name} | {relations_error(traj, exact).trans_abs_mean:.4f} m "
              f"| {relations_error(traj, coarse).trans_abs_mean:.4f} m |")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--datasets", type=Path, default=DEFAULT, help="folder with the logs and .relations files")
    p.add_argument("--cell", type=float, default=0.05, help="lattice cell to test (m)")
    p.add_argument("--max-span", type=float, default=10.0, help="relations at most this many seconds apart")
    p.add_argument("--estimate", action="append", default=[], metavar="NAME=TRAJ.tum",
                   help="split this trajectory's error by whether the reference equals odometry")
    p.add_argument("--simulate", action="store_true", help="also show the effect on a simulated log")
    args = p.parse_args(argv)
    if args.simulate:
        simulate(args.cell)
    estimates = dict(e.split("=", 1) for e in args.estimate)
    print(f"| dataset | relations | = odometry | on {args.cell:g} m lattice | quantised | fitted step std | floor |")
    print("|---|---|---|---|---|---|---|")
    for name, log in LOGS.items():
        rel_path = args.datasets / f"{name}.relations"
        if not rel_path.exists():
            print(f"| {name} | missing {rel_path} |")
            continue
        relations = read_relations(rel_path)
        odom, _ = odometry_trajectory(args.datasets / log)
        residuals = odometry_residuals(odom, relations, max_span=args.max_span)
        r = lattice_report(residuals, cell=args.cell)
        sigma = "-" if r.step_sigma is None else f"{r.step_sigma:.4f} m"
        floor = "-" if r.floor is None else f"{r.floor:.4f} m"
        print(f"| {name} | {r.n} | {r.exact_zero:.3f} | {r.on_lattice:.3f} | {r.quantised} | {sigma} | {floor} |")
        if name in estimates:
            est = relations_error(read_tum(estimates[name]), relations, max_span=args.max_span)
            agree = residuals < 1e-4
            if agree.shape != est.trans_errors.shape:
                print(f"  {name}: the estimate misses poses; split skipped")
                continue
            e = est.trans_errors
            print(f"  {name} estimate: all {e.mean():.4f} m (n={e.size}); where the reference = odometry "
                  f"{e[agree].mean():.4f} m (n={agree.sum()}); where it jumps {e[~agree].mean():.4f} m "
                  f"(n={(~agree).sum()}, reference jump mean {residuals[~agree].mean():.4f} m)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
