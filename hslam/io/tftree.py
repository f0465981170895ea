"""A tf tree of static transforms: chained lookups in either direction.

Frames are nodes, each ``/tf_static`` transform ``parent -> child`` an edge
(``T_parent_child``, a 4 x 4 rigid transform: rotations are kept in 3D until
the chain is composed, so a laser mounted upside down is seen as one).
:meth:`StaticTree.lookup` finds the path between two frames (breadth-first, so
the shortest one) and composes the transforms along it, inverting the edges
walked from child to parent; :func:`planar` reduces the result to the plane.
Frame names are compared without a leading ``/`` (tf1 wrote ``/laser``, tf2
writes ``laser``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np


def frame_name(name: str) -> str:
    """A frame id as tf2 spells it (no leading slash)."""
    return (name or "").lstrip("/")


def compose(a, b) -> np.ndarray:
    """``a (+) b`` for planar poses ``(x, y, theta)``."""
    c, s = math.cos(a[2]), math.sin(a[2])
    th = math.remainder(a[2] + b[2], 2.0 * math.pi)
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], th])


def transform(translation, quaternion) -> np.ndarray:
    """The 4 x 4 rigid transform of a tf ``translation (x, y, z)`` and ``rotation (x, y, z, w)``
    (normalised here: a bag's quaternions are often a few 1e-4 off unit length)."""
    x, y, z, w = (float(v) for v in quaternion)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not (n > 1e-9 and math.isfinite(n)):
        raise ValueError(f"rotation ({x}, {y}, {z}, {w}) is no quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    T = np.eye(4)
    T[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                 [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                 [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    T[:3, 3] = [float(v) for v in translation]
    return T


def planar_transform(pose) -> np.ndarray:
    """The 4 x 4 transform of a planar pose ``(x, y, theta)``."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = pose[:2]
    return T


def rigid_inverse(T) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


@dataclass(frozen=True)
class Planar:
    """A 3D transform seen from above: ``pose`` (x, y, yaw of the child's x axis), whether the
    child's z axis points down (``mirrored``: a laser mounted upside down sweeps its angles the
    other way round, so a beam at angle a looks along yaw - a) and how far its z axis is from
    vertical (``tilt_deg``, 0 or near it for a usable 2D laser, whichever way up)."""

    pose: np.ndarray
    mirrored: bool
    tilt_deg: float


def planar(T) -> Planar:
    R = np.asarray(T)[:3, :3]
    yaw = math.atan2(R[1, 0], R[0, 0])
    tilt = math.degrees(math.acos(min(1.0, abs(float(R[2, 2])))))
    return Planar(np.array([T[0, 3], T[1, 3], yaw]), bool(R[2, 2] < 0.0), tilt)


class StaticTree:
    """Static transforms by frame; a later transform between the same two frames replaces the earlier."""

    def __init__(self):
        self._edges: dict[tuple[str, str], np.ndarray] = {}  # (parent, child) -> T_parent_child, 4 x 4

    def add(self, parent: str, child: str, T_parent_child) -> None:
        """Add ``T_parent_child``: a 4 x 4 transform (:func:`transform`) or a planar pose (x, y, theta)."""
        parent, child = frame_name(parent), frame_name(child)
        if parent == child:
            return
        T = np.asarray(T_parent_child, dtype=float)
        self._edges.pop((child, parent), None)  # the same link published the other way round
        self._edges[(parent, child)] = T if T.shape == (4, 4) else planar_transform(T)

    @property
    def edges(self) -> list[tuple[str, str]]:
        """The ``(parent, child)`` pairs held."""
        return list(self._edges)

    @property
    def frames(self) -> list[str]:
        return sorted({f for e in self._edges for f in e})

    def __len__(self) -> int:
        return len(self._edges)

    def lookup(self, target: str, source: str) -> tuple[np.ndarray, list[str]] | None:
        """``(T_target_source, chain)``: the pose of frame ``source`` in frame ``target`` (4 x 4), and the
        frames along the path from ``target`` to ``source`` written ``"a -> b"`` (parent to child)
        or ``"a <- b"`` (an edge walked against its direction). None when they are not connected."""
        target, source = frame_name(target), frame_name(source)
        if target == source:
            return np.eye(4), [target]
        adj: dict[str, list] = {}
        for (p, c), T in self._edges.items():
            adj.setdefault(p, []).append((c, T, "->"))
            adj.setdefault(c, []).append((p, None, "<-"))
        if target not in adj or source not in adj:
            return None
        back = {target: None}
        queue = deque([target])
        while queue:
            f = queue.popleft()
            if f == source:
                break
            for g, _, arrow in adj[f]:
                if g not in back:
                    back[g] = (f, arrow)
                    queue.append(g)
        if source not in back:
            return None
        path = [source]
        while back[path[-1]] is not None:
            path.append(back[path[-1]][0])
        path.reverse()
        T = np.eye(4)
        chain = [path[0]]
        for a, b in zip(path, path[1:]):
            arrow = back[b][1]
            T = T @ (self._edges[(a, b)] if arrow == "->" else rigid_inverse(self._edges[(b, a)]))
            chain += [arrow, b]
        return T, chain


def chain_text(chain: list[str]) -> str:
    """``["base_link", "->", "laser"]`` as ``"base_link -> laser"``."""
    return " ".join(chain)
