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
from .options import from_dict, opt, read_yaml, to_dict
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
    grid: GridConfig = opt(GridConfig(), "log-odds occupancy grids (seed 001, eqs. 3.12-3.13)")
    matcher: MatcherConfig = opt(MatcherConfig(), "correlative scan matcher")
    local: LocalConfig = opt(LocalConfig(), "local SLAM: search windows, match acceptance")
    submaps: SubmapConfig = opt(SubmapConfig(), "submap extent and lifecycle")
    dynamic: DynamicConfig = opt(DynamicConfig(), "moving-object layer (seed 001, Figure 3.25)")
    odometry: OdometryConfig = opt(OdometryConfig(), "motion prior")
    loops: LoopConfig = opt(LoopConfig(), "loop detection and the global EKF")
    store: StoreConfig = opt(StoreConfig(), "finished submaps: memory budget and spilling")
    output: OutputConfig = opt(OutputConfig(), "what hslam run writes")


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
