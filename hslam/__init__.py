"""hslam: hierarchical submap SLAM for 2D laser scanners.

Data flow (one subpackage or module per stage):
``io`` (log readers) -> ``preprocess`` -> ``matching`` (correlative scan
matcher) -> ``mapping`` (log-odds grids, submaps) -> ``estimation`` (global
EKF over submap poses, loop detection) -> ``mapping.mosaic`` -> outputs.
"""

__version__ = "0.1.0"
