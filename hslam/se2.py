"""SE(2) algebra on poses ``(x, y, theta)``.

All functions broadcast over leading dimensions: a pose is an array whose last
axis has length 3. Composition reads left to right in frames:
``compose(T_a_b, T_b_c) == T_a_c`` and ``between(T_w_a, T_w_b) == T_a_b``.
"""

from __future__ import annotations

import math

import numpy as np

_PI = math.pi
_TWO_PI = 2.0 * math.pi


def _one_pose(a, b) -> bool:
    """Whether ``a`` and ``b`` are single float64 poses ``(3,)`` with a finite heading of ``a``: the
    per-scan case, which :func:`compose` and :func:`between` compute in Python floats (the same IEEE
    operations in the same order as the array path, bit for bit, at a tenth of NumPy's per-call
    overhead on 0-d arrays; an inf or nan heading takes the array path, which gives nan and a warning)."""
    return (type(a) is np.ndarray and a.shape == (3,) and a.dtype == np.float64 and math.isfinite(a[2])
            and type(b) is np.ndarray and b.shape == (3,) and b.dtype == np.float64)


def _wrap_float(t: float) -> float:
    """:func:`wrap` of one Python float (``%`` is NumPy's ``mod``: fmod, then the sign fix-up)."""
    w = (t + _PI) % _TWO_PI - _PI
    return _PI if w == -_PI else w


def wrap(theta):
    """Wrap angles to (-pi, pi]."""
    if type(theta) is float or type(theta) is np.float64:
        return _wrap_float(float(theta))
    t = np.asarray(theta, dtype=float)
    w = np.mod(t + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w) if w.ndim else (np.pi if w == -np.pi else float(w))


def compose(a, b):
    """``a (+) b``: the pose ``b`` (given in frame ``a``) expressed in ``a``'s parent frame."""
    if _one_pose(a, b):
        ax, ay, at = a.tolist()
        bx, by, bt = b.tolist()
        c, s = math.cos(at), math.sin(at)
        return np.array([ax + c * bx - s * by, ay + s * bx + c * by, _wrap_float(at + bt)])
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap(a[..., 2] + b[..., 2])], axis=-1)


def inverse(a):
    """``(-) a``: the inverse transform, so that ``compose(a, inverse(a)) == 0``."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return np.stack([x, y, wrap(-a[..., 2])], axis=-1)


def between(a, b):
    """``(-) a (+) b``: pose ``b`` in the frame of pose ``a`` (both in one common frame)."""
    if _one_pose(a, b):
        ax, ay, at = a.tolist()
        bx, by, bt = b.tolist()
        c, s = math.cos(at), math.sin(at)
        dx, dy = bx - ax, by - ay
        return np.array([c * dx + s * dy, -s * dx + c * dy, _wrap_float(bt - at)])
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx = b[..., 0] - a[..., 0]
    dy = b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap(b[..., 2] - a[..., 2])], axis=-1)


def transform_points(pose, pts):
    """Apply pose ``(x, y, theta)`` to an ``(n, 2)`` array of points."""
    pose = np.asarray(pose, dtype=float)
    pts = np.asarray(pts, dtype=float)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    out = np.empty_like(pts)
    out[:, 0] = pose[0] + c * pts[:, 0] - s * pts[:, 1]
    out[:, 1] = pose[1] + s * pts[:, 0] + c * pts[:, 1]
    return out


def compose_jacobians(a, b):
    """Jacobians ``(J_a, J_b)`` of ``compose(a, b)`` with respect to ``a`` and ``b`` (3x3 each)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[2]), np.sin(a[2])
    ja = np.array([[1.0, 0.0, -s * b[0] - c * b[1]],
                   [0.0, 1.0, c * b[0] - s * b[1]],
                   [0.0, 0.0, 1.0]])
    jb = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return ja, jb


def between_jacobians(a, b):
    """Jacobians ``(J_a, J_b)`` of ``between(a, b)`` with respect to ``a`` and ``b`` (3x3 each)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[2]), np.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    ja = np.array([[-c, -s, -s * dx + c * dy],
                   [s, -c, -c * dx - s * dy],
                   [0.0, 0.0, -1.0]])
    jb = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return ja, jb


def yaw_from_quaternion(qx, qy, qz, qw):
    """Yaw (rotation about z) of a unit quaternion."""
    return np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def quaternion_from_yaw(theta):
    """``(qx, qy, qz, qw)`` arrays of a rotation by ``theta`` about z."""
    theta = np.asarray(theta, dtype=float)
    z = np.zeros_like(theta)
    return z, z, np.sin(theta / 2.0), np.cos(theta / 2.0)
