"""The whole configuration: one section per package stage.

``load_config(path)`` reads a YAML file whose top-level keys are the sections
below; unknown keys are rejected at every level, with the key's full path.
Missing keys take the defaults, which are meant to work on indoor logs hslam
has never seen (beam angles and ranges come from the log itself).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import yaml

from .errors import ConfigError
from .estimation.loops import LoopConfig
from .io.reader_config import ReaderConfig
from .local_slam import LocalConfig
from .mapping.dynamic import DynamicConfig
from .mapping.grid import GridConfig
from .mapping.store import StoreConfig
from .mapping.submaps import SubmapConfig
from .matching.search import MatcherConfig
from .odometry import OdometryConfig
from .options import from_dict, opt, read_yaml, short, to_dict
from .preprocess import PreprocessConfig


@dataclass(frozen=True)
class OutputConfig:
    mosaic_resolution: float | None = opt(None, "cell size of the mosaic (m); null = the submaps' cell size")
    write_submaps: bool = opt(True, "write every submap (log-odds crop and world pose) to DIR/submaps/")
    figures: bool = opt(True, "write the figures (submap boundaries, before/after loop closing, open-loop map)")
    figure_format: Literal["png", "pdf", "svg"] = opt(
        "png", "file format of submaps.* and loop_closing.* (hslam run --figure-format); maps stay PNG")
    progress: bool = opt(True, "show a progress bar on a terminal")


@dataclass(frozen=True)
class Config:
    reader: ReaderConfig = opt(ReaderConfig(), "log readers")
    preprocess: PreprocessConfig = opt(PreprocessConfig(), "ranges to points")
    grid: GridConfig = opt(GridConfig(), "log-odds occupancy grids (Wang 2004, eqs. 3.12-3.13, after Elfes)")
    matcher: MatcherConfig = opt(MatcherConfig(), "correlative scan matcher")
    local: LocalConfig = opt(LocalConfig(), "local SLAM: search windows, match acceptance")
    submaps: SubmapConfig = opt(SubmapConfig(), "submap extent and lifecycle")
    dynamic: DynamicConfig = opt(DynamicConfig(), "moving-object layer (Wang 2004, sec. 3.5, Figure 3.25)")
    odometry: OdometryConfig = opt(OdometryConfig(), "motion prior")
    loops: LoopConfig = opt(LoopConfig(), "loop detection and the global EKF")
    store: StoreConfig = opt(StoreConfig(), "finished submaps: memory budget and spilling")
    output: OutputConfig = opt(OutputConfig(), "what hslam run writes")

    def validate(self) -> None:
        check_bounds(self)
        check_memory(self)
        check_blur(self)


# Bounds of the sections whose classes take them as given (local, loops, odometry, store, output):
# key -> (low, high, low included, high included); ``BIG`` bounds what no robot needs, so a huge value
# is an error here instead of an overflow or an allocation later.
BIG = 1e9
_POS, _NONNEG, _UNIT, _INT1 = (0, BIG, False, True), (0, BIG, True, True), (0, 1, True, True), (1, BIG, True, True)
_DEG = (0, 180, True, True)
BOUNDS: dict[str, tuple] = {
    "local.window_sigmas": _POS, "local.min_window_xy": _NONNEG, "local.max_window_xy": (0, 50, False, True),
    "local.min_window_deg": _DEG, "local.max_window_deg": (0, 180, False, True), "local.match_range": _POS,
    "local.refresh_distance": _NONNEG, "local.refresh_angle_deg": _NONNEG, "local.min_points": _INT1,
    "local.reach_margin": _NONNEG,
    "local.min_score": _UNIT, "local.skip_first_scans": _NONNEG, "local.still_trans": _NONNEG,
    "local.still_rot_deg": _DEG, "local.lidar_heading_window_deg": _DEG,
    "local.lidar_hypothesis_margin": _UNIT, "local.lidar_back_path": _NONNEG, "local.lidar_search_range": _NONNEG,
    "local.lidar_fill_gap": _NONNEG, "local.lidar_reach": _NONNEG, "local.lidar_max_speed": _POS,
    "local.lidar_reach_saliency": _UNIT, "local.lidar_fill_turn_deg": _DEG,
    "local.lidar_fill_incidence_deg": (0, 90, True, True),
    "local.lidar_heading_step": _POS,
    "local.lidar_back_turn_deg": _DEG, "local.edge_fraction": (0, 1, False, True), "local.edge_searches": (0, 100, True, True),
    "local.disagreement_path": _POS, "local.edge_min_disagreement": _NONNEG,
    "loops.every_path": _NONNEG, "loops.every_angle_deg": _NONNEG, "loops.min_submap_gap": _INT1,
    "loops.cloud_path": _POS, "loops.max_candidates": _INT1, "loops.min_overlap": _UNIT, "loops.reach": _NONNEG,
    "loops.window_sigmas": _POS, "loops.min_window_xy": _POS, "loops.min_window_deg": (0, 180, False, True),
    "loops.confirm_xy": _NONNEG, "loops.confirm_deg": _NONNEG, "loops.confirm_within": _NONNEG,
    "loops.min_score": _UNIT, "loops.min_score_wide": _UNIT, "loops.min_saliency": _UNIT, "loops.gate_probability": (0, 1, False, False),
    "loops.sigma_xy": _POS, "loops.sigma_deg": _POS, "loops.drift_weight": _NONNEG,
    "loops.pair_cooldown_path": _NONNEG, "loops.origin_sigma": _POS, "loops.angular_step_deg": (1e-3, 90, True, True),
    "loops.cloud_subsample": _NONNEG, "loops.max_cached": _INT1, "loops.wide_confirmations": _INT1,
    "odometry.trans_noise_per_m": _NONNEG, "odometry.rot_noise_per_rad": _NONNEG, "odometry.rot_noise_per_m": _NONNEG,
    "odometry.min_trans_sigma": _POS, "odometry.min_rot_sigma_deg": _POS, "odometry.calibration_s": _POS,
    "odometry.max_time_offset": _NONNEG, "odometry.kiss_voxel_size": _POS, "odometry.kiss_max_range": _POS,
    "odometry.velocity_smoothing_s": _NONNEG, "odometry.scale_warning": _NONNEG,
    "dynamic.noise_radius": (0, 10, True, True), "dynamic.noise_angle_deg": (0, 10, True, True),
    "preprocess.free_cap": (0, 1000, False, True),  # a beam traced this far, cell by cell
    # the matcher's search volume and numerics: windows a robot can move in one scan, sigmas above a micrometre
    "matcher.covariance_window_xy": (0, 50, False, True), "matcher.covariance_window_deg": _DEG,
    "matcher.angular_step_deg": (0, 90, True, True),  # and 0 or >= 1e-3 (below)
    "matcher.min_angular_step_deg": (1e-3, 90, True, True),
    "matcher.smoothing_sigma": (1e-6, 100, True, True), "matcher.prior_sigma_xy": (1e-6, BIG, True, True),
    "matcher.prior_sigma_theta_deg": (1e-6, BIG, True, True), "matcher.temperature": (1e-6, BIG, True, True),
    "matcher.covariance_floor": (1e-6, BIG, True, True), "matcher.refine_levels": (0, 30, True, True),
    "matcher.saliency_distance": _POS, "matcher.saliency_angle_deg": (0, 180, False, True),
    "matcher.saliency_margin": (0, 1, False, True),
    "store.budget_mb": _NONNEG, "output.mosaic_resolution": (1e-6, BIG, True, True),
    "grid.resolution": (1e-6, BIG, True, True), "grid.grow_chunk": _POS,
    "submaps.width": _POS, "submaps.height": _POS,
    "submaps.margin": _NONNEG, "submaps.max_distance": _POS, "submaps.max_scans": _INT1, "submaps.max_path": _NONNEG,
    "submaps.seed_path": _NONNEG, "submaps.drift_trans_per_sqrt_m": _NONNEG, "submaps.drift_rot_deg_per_sqrt_m": _NONNEG,
    "submaps.drift_rot_deg_per_rad": _NONNEG, "submaps.drift_floor": _POS,
}


def _interval(low, high, low_in, high_in) -> str:
    return f"{'[' if low_in else '('}{low:g}, {high:g}{']' if high_in else ')'}"


def check_bounds(cfg: "Config") -> None:
    """``ConfigError`` naming the first key of :data:`BOUNDS` outside its interval, and its value."""
    for key, (low, high, low_in, high_in) in BOUNDS.items():
        section, name = key.split(".")
        value = getattr(getattr(cfg, section), name)
        if value is None:
            continue
        inside = (low <= value if low_in else low < value) and (value <= high if high_in else value < high)
        if not inside:
            raise ConfigError(f"{key} must be in {_interval(low, high, low_in, high_in)}, got {short(value)}")
    for sec, lo, hi in (("local", "min_window_xy", "max_window_xy"), ("local", "min_window_deg", "max_window_deg")):
        a, b = getattr(getattr(cfg, sec), lo), getattr(getattr(cfg, sec), hi)
        if a > b:
            raise ConfigError(f"{sec}.{lo} {a:g} is larger than {sec}.{hi} {b:g}")
    if 0 < cfg.matcher.angular_step_deg < 1e-3:
        raise ConfigError(f"matcher.angular_step_deg must be 0 (automatic) or at least 0.001, "
                          f"got {short(cfg.matcher.angular_step_deg)}")
    if cfg.store.spill_dir is not None and not cfg.store.spill_dir.strip():
        raise ConfigError("store.spill_dir must name a folder or be null, got an empty string")


def check_memory(cfg: "Config") -> None:
    """Refuse, before any work, a submap grid (or the smallest mosaic, one submap's extent) that needs
    more memory than the machine has."""
    from .mapping.grid import BYTES_PER_CELL, check_grid_memory

    sub, per_cell = cfg.submaps, BYTES_PER_CELL + (4 if cfg.dynamic.enabled else 0)
    check_grid_memory(sub.width, sub.height, cfg.grid.resolution, "submaps.width x height at grid.resolution",
                      "raise grid.resolution or shrink submaps.width and submaps.height", per_cell)
    if cfg.output.mosaic_resolution is not None:
        check_grid_memory(sub.width, sub.height, cfg.output.mosaic_resolution,
                          "output.mosaic_resolution (a mosaic covers one submap at least)",
                          "raise output.mosaic_resolution", per_cell)


# The widest likelihood blur a run accepts, in grid cells of sigma: its kernel splats
# (2 splat_radius + 1)^2 cells per obstacle on every refresh (20 cells: 14641 per obstacle, 300 times the
# default's 49), so a blur of tens of cells runs for hours on a log of seconds.
MAX_BLUR_CELLS = 20.0


def check_blur(cfg: "Config") -> None:
    """Refuse, before any work, a likelihood blur (``matcher.smoothing_sigma``) so wide in cells of
    ``grid.resolution`` that every grid refresh would splat tens of thousands of cells per obstacle.
    Checked after :func:`check_memory`: a grid too fine for the machine is named as that first."""
    from .matching.likelihood import splat_radius

    sigma, res = cfg.matcher.smoothing_sigma, cfg.grid.resolution
    cells = sigma / res
    if cells > MAX_BLUR_CELLS:
        splat = (2 * splat_radius(res, sigma) + 1) ** 2
        most = (2 * splat_radius(1.0, MAX_BLUR_CELLS) + 1) ** 2
        raise ConfigError(
            f"matcher.smoothing_sigma {sigma:g} m is {cells:.3g} cells of grid.resolution {res:g} m: its blur "
            f"would splat {splat:,} cells per obstacle on every grid refresh (at most {MAX_BLUR_CELLS:g} cells, "
            f"{most:,}); lower matcher.smoothing_sigma to at most {MAX_BLUR_CELLS * res:g} m or raise "
            f"grid.resolution")


def load_config(path: str | Path | None = None) -> Config:
    """The config in ``path`` (YAML), or the defaults when ``path`` is None."""
    if path is None:
        return Config()
    data = read_yaml(path, "config file")
    try:
        return from_dict(Config, data or {})
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


def dump_config(cfg: Config) -> str:
    """The resolved config as YAML (what a run actually used)."""
    return yaml.safe_dump(to_dict(cfg), sort_keys=False)


def documented_yaml(cfg: Config | None = None) -> str:
    """The config as YAML with every key's one-line description as a comment."""
    from dataclasses import fields, is_dataclass

    cfg = cfg or Config()
    lines = []

    def emit(obj, indent: str) -> None:
        for f in fields(obj):
            value = getattr(obj, f.name)
            doc = f.metadata.get("doc", "")
            if is_dataclass(value):
                lines.append(f"{indent}{f.name}:  # {doc}")
                emit(value, indent + "  ")
            else:
                text = yaml.safe_dump(value, default_flow_style=True).strip()
                text = text[:-4].strip() if text.endswith("\n...") else text.replace("\n...", "")
                lines.append(f"{indent}{f.name}: {text}  # {doc}")

    emit(cfg, "")
    return "\n".join(lines) + "\n"
