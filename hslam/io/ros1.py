"""Decoders of the two ROS1 messages a bag holds by the ten thousand: ``sensor_msgs/LaserScan``
and ``nav_msgs/Odometry``, straight from their serialised bytes (little endian, strings and
arrays prefixed by a uint32 length; ROS1 wiki, "Serialization"), for connections declaring
the standard definitions (their md5 sums). They give the fields the
bag reader uses, under the names ``rosbags`` gives them, in a tenth of the time its generic
deserialiser takes; a message whose size does not add up raises ``ValueError`` as a cut
message does there. Every other message, and every ROS2 message, goes through ``rosbags``.
"""

from __future__ import annotations

import struct
from types import SimpleNamespace

import numpy as np

_U32 = struct.Struct("<I")
_HEADER = struct.Struct("<III")       # seq, stamp sec, stamp nsec
_SCAN = struct.Struct("<7fI")         # angle_min .. range_max, len(ranges)
_POSE = struct.Struct("<7d")          # position x y z, orientation x y z w
_COVARIANCE = 36 * 8
_TWIST = struct.Struct("<6d")         # linear x y z, angular x y z


def _string(b: bytes, o: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(b, o)
    o += 4
    if o + n > len(b):
        raise ValueError(f"a string of {n} bytes runs past the message's {len(b)}")
    return b[o:o + n].decode("utf-8"), o + n


def _header(b: bytes) -> tuple[SimpleNamespace, int]:
    _, sec, nsec = _HEADER.unpack_from(b, 0)
    frame, o = _string(b, _HEADER.size)
    return SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nsec), frame_id=frame), o


def _end(b: bytes, o: int, what: str) -> None:
    if o != len(b):
        raise ValueError(f"ROS1 message size mismatch for {what}: {len(b)} bytes, the fields take {o}")


def laser_scan(b: bytes) -> SimpleNamespace:
    """A ROS1 ``sensor_msgs/LaserScan``: header, angle_min/max/increment, time_increment, scan_time,
    range_min/max, ranges (float32 array) and intensities."""
    header, o = _header(b)
    amin, amax, ainc, tinc, scan_time, rmin, rmax, n = _SCAN.unpack_from(b, o)
    o += _SCAN.size
    ranges = np.frombuffer(b, "<f4", n, o)
    o += 4 * n
    (m,) = _U32.unpack_from(b, o)
    intensities = np.frombuffer(b, "<f4", m, o + 4)
    _end(b, o + 4 + 4 * m, "sensor_msgs/LaserScan")
    return SimpleNamespace(header=header, angle_min=amin, angle_max=amax, angle_increment=ainc,
                           time_increment=tinc, scan_time=scan_time, range_min=rmin, range_max=rmax,
                           ranges=ranges, intensities=intensities)


def odometry(b: bytes) -> SimpleNamespace:
    """A ROS1 ``nav_msgs/Odometry``: header, child_frame_id, pose.pose (position, orientation) and
    twist.twist (linear, angular); the covariances are skipped, their size checked."""
    header, o = _header(b)
    child, o = _string(b, o)
    px, py, pz, qx, qy, qz, qw = _POSE.unpack_from(b, o)
    o += _POSE.size + _COVARIANCE
    _end(b, o + _TWIST.size + _COVARIANCE, "nav_msgs/Odometry")
    vx, vy, vz, wx, wy, wz = _TWIST.unpack_from(b, o)
    pose = SimpleNamespace(position=SimpleNamespace(x=px, y=py, z=pz),
                           orientation=SimpleNamespace(x=qx, y=qy, z=qz, w=qw))
    twist = SimpleNamespace(linear=SimpleNamespace(x=vx, y=vy, z=vz), angular=SimpleNamespace(x=wx, y=wy, z=wz))
    return SimpleNamespace(header=header, child_frame_id=child, pose=SimpleNamespace(pose=pose),
                           twist=SimpleNamespace(twist=twist))


# by the md5 sum of the message definition a ROS1 connection declares: a bag recorded with another
# definition under the same name goes through rosbags
DECODERS = {"90c7ef2dc6895d81024acba2ac42f369": laser_scan,  # sensor_msgs/LaserScan
            "cd5e73d190d741a2f92e81eda573aca7": odometry}   # nav_msgs/Odometry


def decoder(connection):
    """The fast decoder of a ROS1 connection's messages, or None (rosbags decodes them)."""
    return DECODERS.get(getattr(connection, "digest", None))
