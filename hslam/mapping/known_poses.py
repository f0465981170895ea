"""Occupancy grid mapping with known poses (Thrun, Burgard and Fox 2005, ch. 9; Wang 2004, eqs. 3.12-3.13).

Every scan is inserted at the log's given (corrected) laser pose into one
growing grid. Scans stream through: none is kept after its insertion.
"""

from __future__ import annotations

from typing import Iterable

from ..errors import HslamError
from ..preprocess import PreprocessConfig, scan_points
from ..types import Scan
from .grid import GridConfig, OccupancyGrid
from .inserter import insert_scan

INITIAL_SIZE_M = 20.0  # side of the first grid around the first pose; it grows as needed


def build_map(scans: Iterable[Scan], grid_cfg: GridConfig, prep_cfg: PreprocessConfig) -> OccupancyGrid:
    """Insert every scan at ``scan.pose`` (the world pose of the laser); return the grid cropped to what it saw."""
    grid, reach = None, 0.0
    for scan in scans:
        if scan.pose is None:
            raise HslamError(f"scan {scan.index} (stamp {scan.stamp}) has no given pose: mapping with known poses "
                             f"needs a log with a corrected path (e.g. the FLASER pose fields of a corrected CARMEN log)")
        if grid is None:
            grid = OccupancyGrid.around(grid_cfg, scan.pose[:2], INITIAL_SIZE_M, growable=True)
        pts = scan_points(scan, prep_cfg, reach)  # no free space beyond the laser's reach
        reach = pts.reach
        insert_scan(grid, scan.pose, pts.hits, pts.misses)
    if grid is None:
        raise HslamError("the log holds no scans to map")
    if not grid.observed.any():
        raise HslamError("no scan marked any cell (every reading was invalid)")
    return grid.crop()
