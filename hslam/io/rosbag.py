"""ROS1 and ROS2 bags through ``rosbags`` (no ROS installation needed).

Reads ``sensor_msgs/LaserScan`` on one topic, odometry from
``nav_msgs/Odometry`` or ``/tf`` (``odom -> base``), and the laser mounting
offset from ``/tf_static``. Only the connections needed are deserialised;
messages stream in bag time order and each scan waits (bounded) in an
``OdomSync`` until odometry past its stamp arrives, then gets the odometry
interpolated at ``header.stamp + odom_time_offset``. Scans before the first
odometry wait for it and get the first odometry.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import LogFormatError
from ..types import Scan
from .base import AngleCache, LogReader, OdomSync, ReadStats, ScanGuard

SCAN_TYPES = ("sensor_msgs/msg/LaserScan", "sensor_msgs/LaserScan")
ODOM_TYPES = ("nav_msgs/msg/Odometry", "nav_msgs/Odometry")
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf2_msgs/TFMessage", "tf/tfMessage")
ODOM_FRAME = "odom"
BASE_FRAMES = ("base_link", "base_footprint")


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _stamp(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _xyyaw(tf) -> np.ndarray:
    return np.array([tf.translation.x, tf.translation.y, _yaw(tf.rotation)])


def _open_anyreader(path: Path):
    """An unopened ``AnyReader``; ROS1 bags default to the Noetic types, ROS2 to Humble."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as e:  # pragma: no cover - rosbags is a declared dependency
        raise LogFormatError(path, None, f"reading bags needs rosbags (pip install rosbags): {e}") from None
    is_ros1 = False
    if path.is_file():
        with open(path, "rb") as f:
            is_ros1 = f.read(12) == b"#ROSBAG V2.0"
    if is_ros1 and path.suffix != ".bag":
        raise LogFormatError(path, None, "a ROS1 bag must be named *.bag (rosbags tells ROS1 from ROS2 by suffix)")
    store = Stores.ROS1_NOETIC if is_ros1 else Stores.ROS2_HUMBLE
    return AnyReader([path], default_typestore=get_typestore(store))


class BagReader(LogReader):
    """Streams the LaserScan topic of a ROS1/ROS2 bag as ``Scan``s."""

    format = "rosbag"
    interpolates_odometry = True

    def scans(self) -> Iterator[Scan]:
        from rosbags.highlevel import AnyReaderError

        self.stats = ReadStats()
        try:
            reader = _open_anyreader(self.path)
            reader.open()
        except LogFormatError:
            raise
        except Exception as e:  # rosbags raises many kinds on cut or corrupt bags
            hint = " (a cut ROS1 bag has lost its index: `rosbag reindex` may recover it)" \
                if isinstance(e, AnyReaderError) else ""
            raise LogFormatError(self.path, None, f"cannot open bag: {type(e).__name__}: {e}{hint}") from None
        try:
            yield from self._stream(reader)
        finally:
            reader.close()

    def _stream(self, reader) -> Iterator[Scan]:
        scan_c, odom_c, tf_c, static_c = self._connections(reader)
        T_base_laser = self._static_offset(reader, static_c)
        sync = OdomSync(self.config.odom_time_offset, self.config.max_pending)
        angles, guard, i = AngleCache(self.config), ScanGuard(self), -1
        wanted = {c.id for c in scan_c}
        messages = reader.messages(connections=scan_c + odom_c + tf_c)
        while True:
            try:
                i += 1
                conn, _, raw = next(messages)
            except StopIteration:
                break
            except Exception as e:  # rosbags raises many kinds on cut/corrupt chunks
                self.bad(f"message {i}", "bag data", f"cut or corrupt bag data ({type(e).__name__}: {e})")
                break
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as e:
                self.bad(f"message {i}", conn.topic, f"cannot deserialise {conn.msgtype} ({e})")
                continue
            if conn.id in wanted:
                stamp, kwargs = self._scan_kwargs(msg, angles, T_base_laser)
                item = (kwargs, f"message {i}")
                released = sync.add_scan(stamp, item) if odom_c or tf_c else [(item, None)]
            else:
                released = self._odometry(msg, sync, f"message {i}")
            for (kwargs, where), odom in released:
                yield from guard.push(kwargs, odom, where)
        for (kwargs, where), odom in sync.flush():
            yield from guard.push(kwargs, odom, where)
        sync.note_stale(self)
        yield from guard.flush()
        if guard.count == 0:
            bad = ", ".join(f"{v} bad {k}" for k, v in sorted(self.stats.bad.items())) or "none read"
            raise LogFormatError(self.path, None, f"no usable LaserScan messages on {scan_c[0].topic} ({bad})")
        self.extra = {"scan_topic": scan_c[0].topic, "odom_topics": sorted({c.topic for c in odom_c + tf_c})}

    def _connections(self, reader):
        """Split the bag's connections into scan, odometry, /tf and /tf_static; count the rest skipped."""
        cons = reader.connections
        scans = [c for c in cons if c.msgtype in SCAN_TYPES]
        topics = sorted({c.topic for c in scans})
        if not topics:
            present = ", ".join(f"{c.topic} ({c.msgtype})" for c in cons) or "none"
            raise LogFormatError(self.path, None, f"no sensor_msgs/LaserScan topic; topics present: {present}")
        topic = self.config.scan_topic
        if topic is None and len(topics) > 1:
            raise LogFormatError(self.path, None, f"several LaserScan topics ({', '.join(topics)}): set scan_topic")
        topic = topic or topics[0]
        if topic not in topics:
            raise LogFormatError(self.path, None, f"no LaserScan topic {topic}; LaserScan topics: {', '.join(topics)}")
        scans = [c for c in scans if c.topic == topic]
        odom = [c for c in cons if c.msgtype in ODOM_TYPES]
        tf = [c for c in cons if c.msgtype in TF_TYPES and c.topic == "/tf"]
        source = self.config.odom_source
        if source == "odom" or (source == "auto" and odom):
            tf = []
        else:
            odom = []
        static = [c for c in cons if c.msgtype in TF_TYPES and c.topic == "/tf_static"]
        used = {c.id for c in scans + odom + tf + static}
        for c in cons:
            if c.id not in used:
                self.stats.skipped[f"{c.topic} ({c.msgtype})"] += c.msgcount
        return scans, odom, tf, static

    def _static_offset(self, reader, static_c) -> np.ndarray:
        """T_base_laser from the config or the first base -> laser transform in /tf_static."""
        if self.config.laser_offset is not None:
            return np.asarray(self.config.laser_offset, dtype=float)
        try:
            for conn, _, raw in reader.messages(connections=static_c) if static_c else ():
                for tf in reader.deserialize(raw, conn.msgtype).transforms:
                    if tf.header.frame_id in BASE_FRAMES:
                        return _xyyaw(tf.transform)
        except Exception as e:  # a cut or corrupt bag
            self.bad("/tf_static", "/tf_static", f"cannot read the laser offset ({type(e).__name__}: {e})",
                     action="laser offset taken as zero")
        return np.zeros(3)

    def _scan_kwargs(self, msg, angles: AngleCache, T_base_laser) -> tuple[float, dict]:
        stamp = _stamp(msg.header)
        ranges = np.asarray(msg.ranges, dtype=np.float64)
        rmax = min(float(msg.range_max), self.config.no_return_range) if msg.range_max > 0 \
            else self.config.no_return_range
        rmin = float(msg.range_min) if math.isfinite(msg.range_min) else 0.0
        kwargs = dict(stamp=stamp, ranges=ranges, range_max=rmax, range_min=rmin,
                      angles=angles.get(ranges.shape[0], float(msg.angle_min), float(msg.angle_increment)),
                      T_base_laser=T_base_laser)
        return stamp, kwargs

    def _odometry(self, msg, sync: OdomSync, where: str) -> list:
        if hasattr(msg, "transforms"):
            for tf in msg.transforms:
                if tf.header.frame_id == ODOM_FRAME and tf.child_frame_id in BASE_FRAMES:
                    p = _xyyaw(tf.transform)
                    return self._add_odom(sync, where, _stamp(tf.header), p[0], p[1], p[2])
            return []
        pose = msg.pose.pose
        return self._add_odom(sync, where, _stamp(msg.header), pose.position.x, pose.position.y,
                              _yaw(pose.orientation))

    def _add_odom(self, sync: OdomSync, where: str, t, x, y, yaw) -> list:
        if not all(math.isfinite(v) for v in (t, x, y, yaw)):
            self.bad(where, "odometry", f"odometry not finite (t={t}, x={x}, y={y}, yaw={yaw})")
            return []
        out = sync.add_odom(t, float(x), float(y), yaw)
        if out is None:
            self.stats.skipped["odometry out of order"] += 1
            return []
        return out

