"""A planar tf tree of static transforms: chained lookups in either direction.

Frames are nodes, each ``/tf_static`` transform ``parent -> child`` an edge
(``T_parent_child``, reduced to x, y and yaw). :meth:`StaticTree.lookup`
finds the path between two frames (breadth-first, so the shortest one) and
composes the transforms along it, inverting the edges walked from child to
parent. Frame names are compared without a leading ``/`` (tf1 wrote
``/laser``, tf2 writes ``laser``).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np


def frame_name(name: str) -> str:
    """A frame id as tf2 spells it (no leading slash)."""
    return (name or "").lstrip("/")


def compose(a, b) -> np.ndarray:
    """``a (+) b`` for planar poses ``(x, y, theta)``."""
    c, s = math.cos(a[2]), math.sin(a[2])
    th = math.remainder(a[2] + b[2], 2.0 * math.pi)
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], th])


def inverse(a) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([-c * a[0] - s * a[1], s * a[0] - c * a[1], math.remainder(-a[2], 2.0 * math.pi)])


class StaticTree:
    """Static transforms by frame; a later transform between the same two frames replaces the earlier."""

    def __init__(self):
        self._edges: dict[tuple[str, str], np.ndarray] = {}  # (parent, child) -> T_parent_child

    def add(self, parent: str, child: str, T_parent_child) -> None:
        parent, child = frame_name(parent), frame_name(child)
        if parent == child:
            return
        self._edges.pop((child, parent), None)  # the same link published the other way round
        self._edges[(parent, child)] = np.asarray(T_parent_child, dtype=float)

    @property
    def frames(self) -> list[str]:
        return sorted({f for e in self._edges for f in e})

    def __len__(self) -> int:
        return len(self._edges)

    def lookup(self, target: str, source: str) -> tuple[np.ndarray, list[str]] | None:
        """``(T_target_source, chain)``: the pose of frame ``source`` in frame ``target``, and the
        frames along the path from ``target`` to ``source`` written ``"a -> b"`` (parent to child)
        or ``"a <- b"`` (an edge walked against its direction). None when they are not connected."""
        target, source = frame_name(target), frame_name(source)
        if target == source:
            return np.zeros(3), [target]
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
        T = np.zeros(3)
        chain = [path[0]]
        for a, b in zip(path, path[1:]):
            arrow = back[b][1]
            T = compose(T, self._edges[(a, b)] if arrow == "->" else inverse(self._edges[(b, a)]))
            chain += [arrow, b]
        return T, chain


def chain_text(chain: list[str]) -> str:
    """``["base_link", "->", "laser"]`` as ``"base_link -> laser"``."""
    return " ".join(chain)
