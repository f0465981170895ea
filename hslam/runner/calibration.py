"""Odometry time-offset estimation from the first scans of a log.

Odometry often lags or leads the laser stamps (measured: about 0.12 s in
fr079), which biases the motion prior exactly when the robot turns. Local SLAM
over the first scans gives heading increments that do not depend on the
odometry's clock; the offset ``tau`` that best explains them by the odometry's
heading, read at ``stamp + tau`` (linear interpolation between the scans'
odometry samples), is the estimate:

    tau* = argmin_tau  mean_k ( dyaw_odom(t_k + tau) - dyaw_slam(k) )^2

It is used only when it is robust: the stretch is cut into disjoint windows,
each must prefer (nearly) the same offset and explain its increments clearly
better than no offset; otherwise the estimate is "unknown" and 0 is used.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging

import numpy as np

log = logging.getLogger(__name__)


def offset_cost(stamps, slam_yaw, odom_yaw, taus) -> np.ndarray:
    """Mean squared mismatch of heading increments for each candidate offset."""
    t = np.asarray(stamps, float)
    ys, yo = np.unwrap(slam_yaw), np.unwrap(odom_yaw)
    dys = np.diff(ys)
    inner = slice(10, -10) if t.size > 40 else slice(None)
    return np.array([np.mean((np.diff(np.interp(t + tau, t, yo)) - dys)[inner] ** 2) for tau in taus])


def best_offset(stamps, slam_yaw, odom_yaw, max_offset: float, step: float = 0.01,
                min_gain: float = 0.9) -> tuple[float, float]:
    """``(tau, cost ratio against tau = 0)``; ``tau = 0`` unless the best beats it by ``min_gain``."""
    taus = np.round(np.arange(-max_offset, max_offset + step / 2, step), 6)
    cost = offset_cost(stamps, slam_yaw, odom_yaw, taus)
    zero = cost[int(np.argmin(np.abs(taus)))]
    k = int(np.argmin(cost))
    ratio = float(cost[k] / zero) if zero > 0 else 1.0
    if ratio > min_gain or k in (0, taus.size - 1):
        return 0.0, ratio
    return float(taus[k]), ratio


def robust_offset(stamps, slam_yaw, odom_yaw, max_offset: float, windows: int = 3, agree: float = 0.03,
                  min_gain: float = 0.9) -> tuple[float, float]:
    """``(tau, cost ratio)`` over the whole stretch, but ``tau = 0`` unless each of ``windows`` disjoint
    windows finds an offset within ``agree`` seconds of it and better than no offset by ``min_gain``."""
    tau, ratio = best_offset(stamps, slam_yaw, odom_yaw, max_offset, min_gain=min_gain)
    if tau == 0.0:
        return 0.0, ratio
    for part in np.array_split(np.arange(len(stamps)), windows):
        if part.size < 50:
            return 0.0, ratio
        t_w, r_w = best_offset(np.asarray(stamps)[part], np.asarray(slam_yaw)[part], np.asarray(odom_yaw)[part],
                               max_offset, min_gain=min_gain)
        if r_w > min_gain or abs(t_w - tau) > agree:
            log.info("odometry time offset %.2f s rejected: a window of the stretch prefers %.2f s "
                     "(heading mismatch %.2f of the zero-offset one)", tau, t_w, r_w)
            return 0.0, ratio
    return tau, ratio


class _Head:
    """The scans of a reader's first ``seconds``, remembering each scan's odometry heading."""

    def __init__(self, reader, seconds: float, scans):
        self.reader, self.seconds, self._scans = reader, seconds, scans
        self.path, self.format = reader.path, reader.format
        self.odom_yaw: list[float] = []
        self.missing_odometry = False

    @property
    def stats(self):
        return self.reader.stats

    @property
    def config(self):
        return self.reader.config

    def scans(self):
        start = None
        for scan in self._scans:
            start = scan.stamp if start is None else start
            if scan.stamp - start > self.seconds:
                return
            if scan.odom is None:
                self.missing_odometry = True
                return
            self.odom_yaw.append(float(scan.odom[2]))
            yield scan


def estimate_time_offset(reader, cfg, seconds: float, max_offset: float) -> tuple[float, float] | None:
    """Run local SLAM (no loops) over the log's first ``seconds`` and estimate the offset.

    Returns ``(tau, cost ratio)``, or None when the log has no interpolated odometry
    (the offset would change nothing) or too few scans.
    """
    from ..io import open_log
    from ..pipeline import Pipeline

    probe = open_log(reader.path, dataclasses.replace(reader.config, odom_time_offset=0.0))
    probe.quiet = True  # the run's own pass warns about the log's bad records, once
    scans = iter(probe.scans())
    first = next(scans, None)
    if first is None or first.odom is None:
        return None  # no wheel odometry to calibrate (a laser-only log runs lidar-only)
    if not probe.interpolates_odometry:
        return None  # odometry inside each laser record (CARMEN FLASER): no offset to apply
    head = _Head(probe, seconds, itertools.chain([first], scans))
    plain = dataclasses.replace(cfg, odometry=dataclasses.replace(cfg.odometry, estimate_time_offset=False))
    result = Pipeline(plain, loops=False).run(head)
    if head.missing_odometry or not probe.interpolates_odometry or len(result.stamps) < 150:
        return None
    tau, ratio = robust_offset(result.stamps, result.world_poses(open_loop=True)[:, 2],
                             np.asarray(head.odom_yaw), max_offset)
    log.info("odometry time offset %.2f s (heading mismatch %.2f of the zero-offset one)", tau, ratio)
    return tau, ratio
