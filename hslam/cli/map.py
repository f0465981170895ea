"""``hslam map LOG -o DIR``: occupancy grid mapping with the log's given (corrected) poses."""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser("map", help="build an occupancy grid map from a log with corrected poses",
                              description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("log", help="log file (CARMEN text, maybe gzipped, or a ROS bag) whose scans carry poses")
    p.add_argument("-o", "--output", required=True, help="output directory for map.pgm, map.yaml, map.png")
    p.add_argument("--resolution", type=float, default=None, help="cell size in metres (default 0.05)")
    p.add_argument("--format", default="auto", choices=["auto", "carmen", "rosbag"],
                   help="log format (default: auto, from the content)")
    p.add_argument("--free-cap", type=float, default=None,
                   help="free space marked along no-return beams, m (default 10, preprocess.free_cap)")
    p.add_argument("--poses", choices=["given", "odometry"], default="given",
                   help="given: the log's corrected poses (a log without them is an error); odometry: map at the "
                        "raw odometry (drifts: for a raw log, hslam run makes the better map) (default: %(default)s)")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty DIR (its map.* are replaced)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from ..io import ReaderConfig, open_log
    from ..errors import HslamError
    from ..io.atomic import INCOMPLETE_NAME, check_unlocked, held_output
    from ..io.mapfile import write_map_server
    from ..mapping.grid import GridConfig, check_grid_memory
    from ..mapping.known_poses import INITIAL_SIZE_M, build_map
    from ..mapping.render import render_png
    from ..options import from_dict
    from ..runner.outputs import check_output_dir
    from ..preprocess import PreprocessConfig
    from .progress import LogProgress, wanted

    grid_cfg = from_dict(GridConfig, {} if args.resolution is None else {"resolution": args.resolution}, "grid")
    # the first grid around the first pose, before the log is even opened
    check_grid_memory(INITIAL_SIZE_M, INITIAL_SIZE_M, grid_cfg.resolution, f"--resolution {grid_cfg.resolution:g}",
                      "raise --resolution")
    prep_cfg = from_dict(PreprocessConfig, {} if args.free_cap is None else {"free_cap": args.free_cap}, "preprocess")
    out = Path(args.output)
    check_unlocked(out)
    check_output_dir(out, args.overwrite, keep=[args.log])
    reader_cfg = ReaderConfig(format=args.format)
    with held_output(out, "hslam map") as started:  # .lock throughout, .incomplete until the last file
        reader = open_log(args.log, reader_cfg)
        t0 = time.perf_counter()
        with LogProgress(reader.path, reader_cfg, enabled=wanted(args.quiet)) as bar:
            counted = _Counter(_posed(reader, args.poses), bar.callback)
            grid = build_map(counted, grid_cfg, prep_cfg)
        started()
        try:
            write_map_server(grid, out)
            render_png(grid, out / "map.png", scale_bar=True)
        except OSError as e:
            raise HslamError(f"-o {out}: writing the map failed: {e.strerror or e}; the folder holds partial "
                             f"outputs ({out / INCOMPLETE_NAME} marks them)") from None
    ny, nx = grid.shape
    print(f"map: {counted.n} scans -> {out}/map.{{pgm,yaml,png}}: {nx} x {ny} cells of {grid.resolution} m "
          f"({nx * grid.resolution:.1f} x {ny * grid.resolution:.1f} m, origin {grid.origin[0]:.2f} "
          f"{grid.origin[1]:.2f}), {(grid.probability() > 0.65).sum()} occupied cells, {time.perf_counter() - t0:.1f} s")
    return 0


def _posed(reader, poses: str):
    """The reader's scans with ``scan.pose`` the laser pose to map at; a log without given poses
    (when ``poses`` is "given") is an error, found by the time the last scan has been read."""
    import dataclasses

    from .. import se2
    from ..errors import HslamError

    hint = ("hslam map needs a log with a corrected path (e.g. a corrected CARMEN log); for a raw log, "
            "hslam run LOG builds the map with SLAM, or --poses odometry maps the raw odometry anyway")
    for scan in reader.scans():
        if poses == "odometry":
            if scan.odom is None:
                raise HslamError(f"{reader.path}: scan {scan.index} has no odometry to map at (--poses odometry)")
            scan = dataclasses.replace(scan, pose=se2.compose(scan.odom, scan.T_base_laser))
        elif scan.pose is None:
            raise HslamError(f"{reader.path}: the log has no given (corrected) poses ({reader.format}): {hint}")
        yield scan
    if poses == "given" and not reader.has_given_poses:  # known once the whole log has been read
        raise HslamError(f"{reader.path}: the log has no given (corrected) poses (its FLASER pose fields equal "
                         f"the odometry and it has no NEFF records): mapping them would map the raw odometry; {hint}")


class _Counter:
    """Pass scans through, counting them (and telling ``progress``, when given, of each)."""

    def __init__(self, it, progress=None):
        self.it, self.n, self.progress = it, 0, progress

    def __iter__(self):
        for s in self.it:
            self.n += 1
            if self.progress is not None:
                self.progress(1)
            yield s
