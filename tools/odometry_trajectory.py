#!/usr/bin/env python3
"""Write a log's raw odometry at each scan's stamp as a TUM trajectory.

    python tools/odometry_trajectory.py LOG -o OUT.tum [--laser]

The odometry baseline for ``hslam eval``: it is what "no SLAM at all" scores
(``hslam.io.odometry.odometry_trajectory``). ``--laser`` writes the laser's pose
(odometry composed with the mounting offset ``T_base_laser``) instead of the
robot base's.
"""

from __future__ import annotations

import argparse
import sys

from hslam.errors import HslamError
from hslam.io.odometry import odometry_trajectory
from hslam.io.trajectory import write_tum


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("log", metavar="LOG", help="CARMEN log (maybe gzipped) or ROS bag")
    p.add_argument("-o", "--output", required=True, metavar="OUT.tum", help="TUM trajectory to write")
    p.add_argument("--laser", action="store_true", help="write the laser pose (odom (+) T_base_laser)")
    args = p.parse_args(argv)
    try:
        traj, without = odometry_trajectory(args.log, laser=args.laser)
        if len(traj) == 0:
            raise HslamError(f"{args.log}: no scan has odometry")
        write_tum(args.output, traj)
    except HslamError as e:
        print(f"odometry_trajectory: error: {e}", file=sys.stderr)
        return 2
    if without:
        print(f"odometry_trajectory: {without} scans without odometry left out", file=sys.stderr)
    print(f"{args.output}: {len(traj)} poses")
    return 0


if __name__ == "__main__":
    sys.exit(main())
