"""ROS1 and ROS2 bags through ``rosbags`` (no ROS installation needed).

Reads ``sensor_msgs/LaserScan`` on one topic, odometry from
``nav_msgs/Odometry`` or ``/tf`` (``odom -> base``), and the laser mounting
offset from ``/tf_static``: each scan's ``header.frame_id`` is looked up in the
tree of static transforms (chained, edges walked either way, composed in 3D)
from ``reader.base_frame``; a scan frame not connected to it gets offset zero
and a warning (an error in strict mode). A laser mounted upside down has its
beam angles negated; a tilted one warns, a vertical one is refused. A header
stamp of 0 (a driver that never sets it) takes the bag's receive time. Only the connections needed are deserialised;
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

from .. import se2
from ..errors import LogFormatError
from ..types import Scan
from . import ros1
from .base import AngleCache, LogReader, OdomSync, ReadStats, ScanGuard
from .tftree import StaticTree, chain_text, compose, frame_name, planar, transform

SCAN_TYPES = ("sensor_msgs/msg/LaserScan", "sensor_msgs/LaserScan")
ODOM_TYPES = ("nav_msgs/msg/Odometry", "nav_msgs/Odometry")
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf2_msgs/TFMessage", "tf/tfMessage")
BASE_FRAMES = ("base_link", "base_footprint")  # /tf odometry children taken as the base when not in the tree
TILT_NOTE_DEG = 5.0    # a scan plane further than this from the base's horizontal plane is warned about
TILT_MAX_DEG = 45.0    # ... and further than this is no floor-plane laser: refused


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


class ReversingCheck:
    """Warns about nav_msgs/Odometry whose pose moves forward while the message's own twist says the robot
    backs up (``twist.linear.x`` below ``-MIN_SPEED``): a driver that integrates the speed's magnitude.
    fr079's odometry does so in all 320 of its messages below -0.05 m/s, and local SLAM, searching around
    the odometry, then follows it part of the way (a 0.2-0.3 m, 3-4 deg inconsistency inside the submap
    where it happens). The pose is kept as given: taking those steps backward fixes fr079's odometry
    (relations <= 10 s, 0.056 -> 0.037 m) but its loop closing then went wrong elsewhere (all relations,
    laser frame, 0.045 -> 0.141 m), so it is not done until that is understood. Messages whose twist is all zero (most
    logs fill only the pose) are never flagged."""

    MIN_SPEED = 0.05  # m/s: below this backward the twist is noise about a standstill

    def __init__(self, reader: LogReader):
        self.reader = reader
        self._last = None  # the last pose

    def check(self, p, msg, where: str) -> None:
        twist = getattr(msg, "twist", None)
        speed = float(twist.twist.linear.x) if twist is not None else 0.0
        last, self._last = self._last, p
        if last is None or not speed < -self.MIN_SPEED:
            return
        forward = se2.between(np.asarray(last, float), np.asarray(p, float))[0]
        if forward > 0.0:
            self.reader.note(where, "odometry drives forward while reversing",
                             f"odometry pose moves {forward:.3f} m forward while its twist says {speed:.2f} m/s "
                             "(backing up): the pose integrates the speed's magnitude; local SLAM follows it "
                             "part of the way there")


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
                if isinstance(e, AnyReaderError) and _starts_ros1(self.path) else ""
            raise LogFormatError(self.path, None, f"cannot open bag: {type(e).__name__}: {e}{hint}") from None
        try:
            yield from self._stream(reader)
        finally:
            reader.close()

    def _stream(self, reader) -> Iterator[Scan]:
        scan_c, odom_c, tf_c, static_c, every_tf_c = self._connections(reader)
        self._tree = self._static_tree(reader, static_c)
        self._tf_tree = self._first_tf_tree(reader, every_tf_c)
        self._odom_frame = self._tf_odometry_frame() if tf_c else None  # None: odometry from a topic
        self._offsets: dict[str, dict] = {}   # scan frame -> its offset entry (see _offset)
        self._odom_frames: dict[str, np.ndarray | None] = {}  # odometry child frame -> T_child_base
        self._limits: set = set()             # the messages' (range_min, range_max)
        self._reversing = ReversingCheck(self)  # nav_msgs/Odometry driving forward while the twist backs up
        sync = OdomSync(self.config.odom_time_offset, self.config.max_pending)
        angles, guard, i = AngleCache(self.config), ScanGuard(self), -1
        wanted = {c.id for c in scan_c}
        messages = reader.messages(connections=scan_c + odom_c + tf_c)
        # scans and odometry of a ROS1 bag decoded here, the rest by rosbags
        fast = {} if reader.is2 else {c.id: ros1.decoder(c) for c in scan_c + odom_c}
        while True:
            try:
                i += 1
                conn, bag_ns, raw = next(messages)
            except StopIteration:
                break
            except Exception as e:  # rosbags raises many kinds on cut/corrupt chunks
                self.bad(f"message {i}", "bag data", f"cut or corrupt bag data ({type(e).__name__}: {e})")
                break
            try:
                decode = fast.get(conn.id)
                msg = decode(raw) if decode is not None else reader.deserialize(raw, conn.msgtype)
            except Exception as e:
                self.bad(f"message {i}", conn.topic, f"cannot deserialise {conn.msgtype} ({e})")
                continue
            if conn.id in wanted:
                stamp = self._header_stamp(msg.header, bag_ns, conn.topic, f"message {i}")
                kwargs = self._scan_kwargs(msg, angles, self._offset(msg.header.frame_id), stamp)
                item = (kwargs, f"message {i}")
                released = sync.add_scan(stamp, item) if odom_c or tf_c else [(item, None)]
            else:
                released = self._odometry(msg, sync, f"message {i}", bag_ns, conn.topic)
            for (kwargs, where), odom in released:
                yield from guard.push(kwargs, odom, where)
        for (kwargs, where), odom in sync.flush():
            yield from guard.push(kwargs, odom, where)
        sync.note_stale(self)
        yield from guard.flush()
        if guard.count == 0:
            bad = ", ".join(f"{v} bad {k}" for k, v in sorted(self.stats.bad.items())) or "none read"
            raise LogFormatError(self.path, None, f"no usable LaserScan messages on {scan_c[0].topic} ({bad})")
        self.extra = {"scan_topic": scan_c[0].topic, "odom_topics": sorted({c.topic for c in odom_c + tf_c}),
                      "laser_offset": [{k: v for k, v in e.items() if k != "T"} for e in self._offsets.values()],
                      "message_range_limits": [list(v) for v in sorted(self._limits)]}

    def _connections(self, reader):
        """Split the bag's connections into scan, odometry, /tf (as odometry) and /tf_static, and every /tf
        (static transforms published there); count the rest skipped."""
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
        odom = self._odometry_topic([c for c in cons if c.msgtype in ODOM_TYPES])
        every_tf = tf = [c for c in cons if c.msgtype in TF_TYPES and c.topic == "/tf"]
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
        return scans, odom, tf, static, every_tf

    def _odometry_topic(self, conns) -> list:
        """The connections of one nav_msgs/Odometry topic (see ``reader.odom_topic``): merging several would
        give the prior poses that jump between their frames (robot_localization's /odometry/filtered beside
        the wheels' /odom)."""
        topics = sorted({c.topic for c in conns})
        want = self.config.odom_topic
        if want is not None:
            if want not in topics:
                raise LogFormatError(self.path, None, f"no nav_msgs/Odometry topic {want} (reader.odom_topic); "
                                                      f"Odometry topics: {', '.join(topics) or 'none'}")
            return [c for c in conns if c.topic == want]
        if len(topics) <= 1:
            return conns
        odom = [t for t in topics if frame_name(t) == "odom"]
        if len(odom) != 1:
            raise LogFormatError(self.path, None, f"several nav_msgs/Odometry topics ({', '.join(topics)}) and none "
                                                  "is /odom: set reader.odom_topic")
        self.note(None, "odometry topics", f"several nav_msgs/Odometry topics ({', '.join(topics)}): {odom[0]} is "
                                           "used, the others are skipped (reader.odom_topic chooses another)")
        return [c for c in conns if c.topic == odom[0]]

    TF_STATIC_ON_TF_S = 10.0  # how much of /tf, from the bag's start, is read for transforms /tf_static lacks

    def _first_tf_tree(self, reader, tf_c) -> StaticTree:
        """The first transform of each pair of frames on /tf in the bag's first ``TF_STATIC_ON_TF_S``: a tf1
        ``static_transform_publisher`` (or a bag recorded without /tf_static) puts the laser's mounting there."""
        tree, seen = StaticTree(), set()
        if not tf_c:
            return tree
        try:
            stop = reader.start_time + int(self.TF_STATIC_ON_TF_S * 1e9)
            for parent, child, T in self._transforms(reader, tf_c, stop):
                key = (frame_name(parent), frame_name(child))
                if key not in seen and not isinstance(T, ValueError):  # a bad one: the odometry's reading says so
                    seen.add(key)
                    tree.add(*key, T)
        except Exception:  # a cut or corrupt bag: the stream reports it
            pass
        return tree

    @staticmethod
    def _transforms(reader, conns, stop=None):
        """``(parent, child, T_parent_child)`` of each transform in the tf2 messages of ``conns`` (up to bag
        time ``stop``, ns), ``T`` the ``ValueError`` of one that is no rigid transform."""
        for conn, _, raw in reader.messages(connections=conns, stop=stop):
            for tf in reader.deserialize(raw, conn.msgtype).transforms:
                t, q = tf.transform.translation, tf.transform.rotation
                try:
                    T = transform((t.x, t.y, t.z), (q.x, q.y, q.z, q.w))
                except ValueError as e:
                    T = e
                yield tf.header.frame_id, tf.child_frame_id, T

    def _tf_odometry_frame(self) -> str:
        """The parent frame of the /tf odometry: ``reader.odom_frame``; ``auto`` is odom, or where /tf has no
        transform from odom, the one frame whose /tf transform moves the base (or a frame fixed to it in
        /tf_static), with a warning: robot_pose_ekf publishes odom_combined -> base_footprint, and its
        odometry was dropped (the run went lidar-only)."""
        auto = self.config.odom_frame == "auto"
        want = "odom" if auto else frame_name(self.config.odom_frame)
        edges = self._tf_tree.edges
        if not auto or not edges or any(p == want for p, _ in edges):
            return want
        base = frame_name(self.config.base_frame)
        parents = sorted({p for p, c in edges
                          if c == base or c in BASE_FRAMES or self._tree.lookup(c, base) is not None})
        if len(parents) != 1:
            return want
        self.note("/tf", "odometry frame",
                  f"/tf has no transform from '{want}' (reader.odom_frame: auto); {parents[0]} -> base is read as the "
                  f"odometry (set reader.odom_frame: {parents[0]} to say so)")
        return parents[0]

    def _static_tree(self, reader, static_c) -> StaticTree:
        """Every transform on /tf_static (a bag may hold several messages, each several transforms)."""
        tree = StaticTree()
        try:
            for parent, child, T in self._transforms(reader, static_c) if static_c else ():
                if isinstance(T, ValueError):
                    self.bad("/tf_static", "/tf_static", f"{parent} -> {child}: {T}")
                    continue
                tree.add(parent, child, T)
        except Exception as e:  # a cut or corrupt bag
            self.bad("/tf_static", "/tf_static", f"cannot read /tf_static ({type(e).__name__}: {e})",
                     action="the static transforms read so far are used")
        return tree

    def _offset(self, frame: str) -> dict:
        """The mounting of scans in ``frame``: ``T`` (T_base_laser, planar) and ``upside_down`` (beam
        angles negated), from reader.laser_offset, else ``frame`` looked up in the /tf_static tree from
        reader.base_frame (zero and a warning when they are not connected)."""
        entry = self._offsets.get(frame)
        if entry is None:
            entry = self._offsets[frame] = self._lookup_offset(frame)
        return entry

    def _lookup_offset(self, frame: str) -> dict:
        base, name = frame_name(self.config.base_frame), frame_name(frame)
        if self.config.laser_offset is not None:
            T, source, chain = np.asarray(self.config.laser_offset, dtype=float), "reader.laser_offset", None
            mirrored = False
        else:
            found = self._tree.lookup(base, name) if name else None
            on_tf = self._tf_tree.lookup(base, name) if name and found is None else None
            if found is not None or on_tf is not None:
                mount = planar((found or on_tf)[0])
                T, mirrored, chain = mount.pose, mount.mirrored, chain_text((found or on_tf)[1])
                source = "/tf_static" if found is not None else "/tf"
                self._check_tilt(name, chain, mount.tilt_deg)
                if on_tf is not None:
                    self.note("/tf", "laser offset on /tf",
                              f"scan frame '{name}' is connected to base frame '{base}' on /tf only, not /tf_static "
                              f"({chain}: a tf1 static_transform_publisher, or /tf_static not recorded): its first "
                              f"transform there is used, x {T[0]:.3f} m, y {T[1]:.3f} m, theta "
                              f"{math.degrees(T[2]):.2f} deg (reader.laser_offset sets it)")
            else:
                T, mirrored, source, chain = np.zeros(3), False, "none", None
                if not name:
                    what = "LaserScan messages carry no header.frame_id"
                elif not len(self._tree):
                    what = f"scan frame '{name}' is not connected to base frame '{base}': the bag has no /tf_static"
                else:
                    what = (f"scan frame '{name}' is not connected to base frame '{base}' in /tf_static "
                            f"(frames there: {', '.join(self._tree.frames)})")
                self.bad("/tf_static", "laser offset", f"{what}; set reader.base_frame or reader.laser_offset",
                         action="laser offset taken as zero")
        T.flags.writeable = False
        return {"T": T, "frame": name, "base_frame": base, "x": float(T[0]), "y": float(T[1]),
                "theta_deg": math.degrees(float(T[2])), "source": source, "chain": chain,
                "upside_down": mirrored}

    def _check_tilt(self, frame: str, chain: str, tilt: float) -> None:
        """A scan plane ``tilt`` degrees from the base's horizontal plane (either way up)."""
        where = f"scan frame '{frame}' ({chain} in /tf_static)"
        if tilt > TILT_MAX_DEG:
            raise LogFormatError(self.path, "/tf_static",
                                 f"{where} scans a plane {tilt:.0f} deg from the horizontal: not a floor-plane "
                                 "laser for 2D SLAM (choose another reader.scan_topic, or set reader.laser_offset "
                                 "if the transform is wrong)")
        if tilt > TILT_NOTE_DEG:
            self.note("/tf_static", "tilted laser", f"{where} scans a plane {tilt:.1f} deg from the horizontal; "
                      "its ranges are used as if horizontal")

    def _header_stamp(self, header, bag_ns: int, topic: str, where: str) -> float:
        """``header.stamp``, or the bag's receive time where a driver left the stamp at 0."""
        if header.stamp.sec or header.stamp.nanosec:
            return _stamp(header)
        self.note(where, f"zero stamp on {topic}",
                  f"{topic}: header.stamp is 0; the bag's receive time {bag_ns * 1e-9:.6f} is used")
        return bag_ns * 1e-9

    def _scan_kwargs(self, msg, angles: AngleCache, mount: dict, stamp: float) -> dict:
        ranges = np.asarray(msg.ranges, dtype=np.float64)
        rmax = min(float(msg.range_max), self.config.no_return_range) if msg.range_max > 0 \
            else self.config.no_return_range
        rmin = float(msg.range_min) if math.isfinite(msg.range_min) else 0.0
        self._limits.add((float(msg.range_min), float(msg.range_max)))
        kwargs = dict(stamp=stamp, ranges=ranges, range_max=rmax, range_min=rmin,
                      angles=angles.get(ranges.shape[0], float(msg.angle_min), float(msg.angle_increment),
                                        mirrored=mount["upside_down"]),
                      T_base_laser=mount["T"])
        return kwargs

    def _odometry(self, msg, sync: OdomSync, where: str, bag_ns: int, topic: str) -> list:
        """Odometry of reader.base_frame: a child frame linked to it in /tf_static is moved onto it."""
        if hasattr(msg, "transforms"):
            odom_frame = self._odom_frame
            for tf in msg.transforms:
                if frame_name(tf.header.frame_id) == odom_frame:
                    T = self._child_to_base(tf.child_frame_id)
                    if T is not None:
                        p = _xyyaw(tf.transform)
                        p = compose(p, T) if T.any() else p
                        t = self._header_stamp(tf.header, bag_ns, topic, where)
                        return self._add_odom(sync, where, t, p[0], p[1], p[2])
            return []
        pose = msg.pose.pose
        p = (pose.position.x, pose.position.y, _yaw(pose.orientation))
        self._reversing.check(p, msg, where)
        T = self._child_to_base(msg.child_frame_id, tf=False)
        if T is not None and T.any():
            p = compose(p, T)
        t = self._header_stamp(msg.header, bag_ns, topic, where)
        return self._add_odom(sync, where, t, p[0], p[1], p[2])

    def _child_to_base(self, child: str, tf: bool = True) -> np.ndarray | None:
        """T_child_base for odometry of frame ``child``; None: not the base (a /tf transform to skip).
        Odometry messages of a frame outside the tree, and /tf children named base_link or
        base_footprint, are taken as the base itself (zero)."""
        child = frame_name(child)
        if child not in self._odom_frames:
            found = self._tree.lookup(child, self.config.base_frame) if child else None
            if found is not None:
                self._odom_frames[child] = planar(found[0]).pose
            else:
                self._odom_frames[child] = None if tf and child not in BASE_FRAMES else np.zeros(3)
        return self._odom_frames[child]

    def _add_odom(self, sync: OdomSync, where: str, t, x, y, yaw) -> list:
        if not all(math.isfinite(v) for v in (t, x, y, yaw)):
            self.bad(where, "odometry", f"odometry not finite (t={t}, x={x}, y={y}, yaw={yaw})")
            return []
        out = sync.add_odom(t, float(x), float(y), yaw)
        if out is None:
            self.stats.skipped["odometry out of order"] += 1
            return []
        return out


def _starts_ros1(path) -> bool:
    """The file begins as a ROS1 bag does (so a failure to open it is a cut or corrupt bag)."""
    from . import _ROS1_MAGIC

    try:
        with open(path, "rb") as f:
            return f.read(len(_ROS1_MAGIC)) == _ROS1_MAGIC
    except OSError:  # a ROS2 bag directory
        return False
