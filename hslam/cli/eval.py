"""``hslam eval``: score a trajectory against Freiburg relations or a ground-truth trajectory."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from ..errors import HslamError
from ..io.atomic import json_safe


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "eval", help="score a trajectory (relations metric, or ATE/RPE against ground truth)",
        description="Score a TUM or KITTI trajectory with the Kuemmerle et al. 2009 relations metric, "
                    "or with ATE and RPE against a ground-truth trajectory. ATE as evo_ape: no alignment by "
                    "default, --align (rigid SE(2), no scale) or --align-origin (first poses made equal).")
    p.add_argument("trajectory", metavar="TRAJ", help="estimated trajectory (TUM, or KITTI with --stamps)")
    ref = p.add_mutually_exclusive_group(required=True)
    ref.add_argument("--relations", metavar="FILE", help="Freiburg relations file 't1 t2 x y z roll pitch yaw'")
    ref.add_argument("--ground-truth", metavar="TUM", help="ground-truth trajectory (TUM or KITTI)")
    p.add_argument("--stamps", metavar="FILE", help="stamps file (one a line) for a KITTI trajectory")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--max-span", type=float, metavar="S", help="relations only: keep relations with |t2 - t1| <= S s")
    p.add_argument("--tolerance", type=float, default=0.1, metavar="T",
                   help="largest stamp difference when associating poses, seconds (default 0.1)")
    p.add_argument("--delta", type=float, default=1.0, metavar="D",
                   help="ground truth only: RPE over pose pairs D metres of path apart (default 1.0)")
    align = p.add_mutually_exclusive_group()
    align.add_argument("--align", action="store_true",
                       help="ground truth only: ATE after the rigid SE(2) motion fitting the estimate to the truth "
                            "(Umeyama, no scale; evo's --align)")
    align.add_argument("--align-origin", action="store_true",
                       help="ground truth only: ATE with the estimate moved so its first pose equals the truth's "
                            "(evo's --align_origin)")
    p.add_argument("--plot", metavar="FILE.png", help="save a figure: paths, error over time, histogram")
    p.set_defaults(func=run)


def _by_index(traj, gt, traj_path, gt_path, traj_unstamped: bool):
    """A KITTI file (no stamps) against a TUM one: the KITTI poses take the TUM stamps, row for row, as
    evo pairs two KITTI files; with unequal counts nothing can pair them."""
    from ..types import Trajectory

    kitti, tum = (traj, gt) if traj_unstamped else (gt, traj)
    kitti_path, tum_path = (traj_path, gt_path) if traj_unstamped else (gt_path, traj_path)
    if len(kitti) != len(tum):
        raise HslamError(f"{kitti_path}: a KITTI file has no stamps, and its {len(kitti)} poses cannot be paired "
                         f"with the {len(tum)} of {tum_path}: give --stamps FILE for the trajectory, or compare TUM "
                         "with TUM (hslam run writes trajectory.tum beside trajectory.kitti)")
    print(f"hslam: note: {kitti_path} is KITTI (no stamps): paired with {tum_path} row by row", file=sys.stderr)
    paired = Trajectory(stamps=tum.stamps.copy(), poses=kitti.poses)
    return (paired, gt) if traj_unstamped else (traj, paired)


def run(args) -> int:
    from ..eval import metrics
    from ..io.relations import read_relations
    from ..io.trajectory import read_trajectory, trajectory_format
    from ..types import Trajectory

    if args.tolerance <= 0:
        raise HslamError(f"--tolerance must be positive, got {args.tolerance}")
    if args.max_span is not None and not args.max_span > 0:
        raise HslamError(f"--max-span must be positive (seconds between a relation's two stamps), got {args.max_span}")
    if args.plot:
        _check_writable(Path(args.plot), "--plot")
    if args.relations and (args.align or args.align_origin):
        raise HslamError("--align / --align-origin apply to ATE (--ground-truth); the relations metric is relative")
    traj = read_trajectory(args.trajectory, stamps=args.stamps)
    unstamped = args.stamps is None and trajectory_format(args.trajectory) == "kitti"  # stamps 0, 1, 2, ...
    if unstamped and args.relations:
        raise HslamError(f"{args.trajectory}: a KITTI file has no stamps, and relations pair poses by time: give "
                         "--stamps FILE (one stamp a line), or the TUM trajectory (hslam run writes trajectory.tum "
                         "beside trajectory.kitti)")
    if len(traj) < 2:
        raise HslamError(f"{args.trajectory}: only {len(traj)} pose; a trajectory needs at least 2 poses to be scored "
                         "(one pose is always at its own place)")
    if args.relations:
        result = metrics.relations_error(traj, read_relations(args.relations), args.tolerance, args.max_span)
        if result.n == 0 and result.missing == 0:
            raise HslamError(f"{args.relations}: no relation has |t2 - t1| <= {args.max_span:g} s (--max-span)")
        if result.n == 0:
            raise HslamError(f"{args.trajectory}: no relation has poses within {args.tolerance} s of both "
                             "stamps; the trajectory's stamps must be the log's own")
        report = dict(result.to_json(), tolerance=args.tolerance, max_span=args.max_span)
        text = _relations_table(result)
        gt, series = None, (result.t1, result.trans_errors, "relation error (at t1)", False)
        if result.missing:
            print(f"hslam: warning: {result.missing} relations have no pose within {args.tolerance} s; "
                  "the metric requires missing = 0", file=sys.stderr)
    else:
        gt = read_trajectory(args.ground_truth)
        if unstamped != (trajectory_format(args.ground_truth) == "kitti"):  # one of them is paired by row
            traj, gt = _by_index(traj, gt, args.trajectory, args.ground_truth, unstamped)
        try:
            a = metrics.ate(traj, gt, align=args.align, align_origin=args.align_origin, tolerance=args.tolerance)
            rel = metrics.rpe(traj, gt, args.delta, tolerance=args.tolerance)
        except ValueError as e:
            raise HslamError(f"{args.trajectory}: {e}") from None
        if a.n < 2:
            raise HslamError(f"{args.trajectory}: only {a.n} pose has a ground-truth pose within {args.tolerance} s "
                             f"({args.ground_truth}: {len(gt)} pose{'s' if len(gt) != 1 else ''}); "
                             "ATE needs at least 2 matched poses")
        if rel.n == 0:
            print(f"hslam: warning: no pose pairs {args.delta:g} m of path apart: RPE is undefined (nan); "
                  "a smaller --delta may help", file=sys.stderr)
        report = {"ate": a.to_json(), "rpe": rel.to_json(), "tolerance": args.tolerance}
        text = _ground_truth_table(a, rel)
        series = (a.stamps, a.errors, f"ATE ({_ALIGNMENT_LABEL[a.alignment]})", True)
        traj = Trajectory(a.stamps, a.est_aligned)  # plotted in the ground truth's frame
    print(json.dumps(json_safe(report), indent=2, allow_nan=False) if args.json else text)
    if args.plot:
        _plot(args.plot, Path(args.trajectory).name, traj, gt, *series)
    return 0


def _check_writable(path: Path, flag: str) -> None:
    """Refuse an output file whose folder is missing or cannot be written, before any work."""
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise HslamError(f"{flag} {path}: cannot write there (no folder {folder})")
    if not os.access(folder, os.W_OK):
        raise HslamError(f"{flag} {path}: cannot write there (folder {folder} is not writable)")


def _relations_table(r) -> str:
    return "\n".join([
        f"relations: n = {r.n}, missing = {r.missing}",
        f"{'':16}{'mean':>12}{'std':>12}",
        f"{'trans [m]':16}{r.trans_abs_mean:12.4f}{r.trans_abs_std:12.4f}",
        f"{'rot [deg]':16}{r.rot_abs_mean_deg:12.4f}{r.rot_abs_std_deg:12.4f}",
        f"{'trans^2 [m^2]':16}{r.trans_sq_mean:12.4f}{r.trans_sq_std:12.4f}",
        f"{'rot^2 [deg^2]':16}{r.rot_sq_mean_deg2:12.4f}{r.rot_sq_std_deg2:12.4f}",
    ])


_ALIGNMENT_LABEL = {"none": "unaligned", "origin": "origin-aligned", "rigid": "aligned"}


def _ground_truth_table(a, rel) -> str:
    rows = [f"{'':24}{'rmse':>10}{'mean':>10}{'max':>10}{'n':>8}"]
    rows.append(f"{f'ATE {_ALIGNMENT_LABEL[a.alignment]} [m]':24}{a.rmse:10.4f}{a.mean:10.4f}{a.max:10.4f}{a.n:8d}")
    rows.append(f"{f'RPE/{rel.delta_m:g}m [m]':24}{rel.trans_rmse:10.4f}{rel.trans_mean:10.4f}"
                f"{rel.trans_errors.max(initial=0.0):10.4f}{rel.n:8d}")
    rows.append(f"{f'RPE/{rel.delta_m:g}m [deg]':24}{rel.rot_rmse_deg:10.4f}{rel.rot_mean_deg:10.4f}"
                f"{rel.rot_errors_deg.max(initial=0.0):10.4f}{rel.n:8d}")
    return "\n".join(rows)


def _plot(path, label, traj, gt, stamps, errors, what, connect) -> None:
    from .. import plotting

    plotting.save_figure(plotting.error_figure(label, traj, gt, stamps, errors, what, connect), path)
