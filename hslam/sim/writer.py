"""Streaming writers for simulated runs: CARMEN text, ROS1 bag, TUM truth, moving objects.

Each writer takes one :class:`hslam.sim.scenario.SimFrame` at a time and keeps
none (the CARMEN lines are ``hslam.io.carmen``'s, the truth rows
``hslam.io.trajectory.TumWriter``'s), and every file is atomic: written beside its target and renamed into
place only when the whole run succeeded (:class:`SimOutputs`).

CARMEN: one ``ODOM`` line then one laser line per scan. The laser line is
``FLASER`` (pose fields = the odometry, as raw robot logs carry it) when the
beam angles follow the CARMEN convention readers assume for FLASER (180/181
beams 1 deg apart or 360/361 beams 0.5 deg apart, from -90 deg), otherwise
``ROBOTLASER1``, which carries the real start angle, fov and resolution.
"""

from __future__ import annotations

import contextlib
import gzip
import io
import os
import tempfile
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_open
from ..io.carmen import carmen_stamps, flaser_line, odom_line, pose_text, ranges_text
from ..io.trajectory import TumWriter
from ..se2 import quaternion_from_yaw

HOST = "hslam-sim"
CARMEN_NAME = "log.clf.gz"  # the CARMEN log's default name (--carmen-name)
# Every other file ``hslam sim`` (either mode) writes into its output folder.
OUTPUT_FILES = ("log.bag", "ground_truth.tum", "moving_objects.csv", "world_segments.csv", "scenario.yaml")


@contextlib.contextmanager
def open_text(path):
    """An atomic text file; gzip-compressed (reproducibly: no name, mtime 0) if the name ends in ``.gz``."""
    path = Path(path)
    if path.suffix != ".gz":
        with atomic_open(path, "w", encoding="ascii", newline="\n") as f:
            yield f
        return
    with atomic_open(path, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0,
                                                       compresslevel=6) as gz, \
            io.TextIOWrapper(gz, encoding="ascii", newline="\n") as f:
        yield f


def carmen_name_problem(name: str) -> str | None:
    """Why ``name`` cannot name the CARMEN log in the output folder, or None."""
    from ..io.atomic import INCOMPLETE_NAME, LOCK_NAME

    if name in ("", ".", "..") or "\0" in name:
        return "not a file name"
    if os.sep in name or (os.altsep and os.altsep in name):
        return "a file name, not a path (the log goes into -o DIR)"
    if name in (*OUTPUT_FILES, LOCK_NAME, INCOMPLETE_NAME):
        return f"hslam sim writes another file of that name into -o DIR; choose another name (default {CARMEN_NAME})"
    return None


def carmen_flaser_ok(angles: np.ndarray) -> bool:
    """Whether ``angles`` are what a reader assumes for a FLASER line with this many beams."""
    step = {180: 1.0, 181: 1.0, 360: 0.5, 361: 0.5}.get(len(angles))
    return step is not None and np.allclose(angles, np.radians(-90.0 + step * np.arange(len(angles))), atol=1e-9)


class CarmenWriter:
    """CARMEN log lines: ``ODOM`` and ``FLASER`` or ``ROBOTLASER1`` per scan."""

    def __init__(self, f, angles: np.ndarray, max_range: float, start_stamp: float, header: str = ""):
        self.f = f
        self.flaser = carmen_flaser_ok(angles)
        self.t0 = start_stamp
        res = float(angles[1] - angles[0])
        self.rl1 = (f"ROBOTLASER1 0 {angles[0]:.12f} {res * (len(angles) - 1):.12f} {res:.12f} "
                    f"{max_range:.3f} 0.01 0")
        for line in header.splitlines():
            f.write(f"# {line}\n")
        f.write(f"# {'FLASER' if self.flaser else 'ROBOTLASER1'} lines; pose fields = wheel odometry; "
                "laser at the base origin\n")
        f.write(f"PARAM robot_frontlaser_offset 0.000000 {HOST} 0.000000\n")

    def write(self, frame) -> None:
        tail = carmen_stamps(frame.stamp, HOST, frame.stamp - self.t0)
        self.f.write(odom_line(frame.odom, tail, frame.velocity))
        if self.flaser:
            self.f.write(flaser_line(frame.ranges, frame.odom, frame.odom, tail))
        else:
            v, w = frame.velocity
            pose = pose_text(frame.odom)
            self.f.write(f"{self.rl1} {len(frame.ranges)} {ranges_text(frame.ranges)} 0 {pose} {pose} "
                         f"{v:.6f} {w:.6f} 0 0 0 {tail}\n")


class ObjectsWriter:
    """``moving_objects.csv``: one row per object and scan, with its size and the beams that hit it."""

    COLUMNS = "stamp,id,shape,x,y,theta,radius,length,width,beams_hit"

    def __init__(self, f, objects):
        self.f = f
        self.shapes = {o.cfg.id: o.cfg for o in objects}
        f.write(self.COLUMNS + "\n")

    def write(self, frame) -> None:
        for oid, x, y, th, hits in frame.objects:
            c = self.shapes[int(oid)]
            size = f"{c.radius:.3f},0,0" if c.shape == "circle" else f"0,{c.size[0]:.3f},{c.size[1]:.3f}"
            self.f.write(f"{frame.stamp:.6f},{int(oid)},{c.shape},{x:.4f},{y:.4f},{th:.5f},{size},{int(hits)}\n")


class BagWriter:
    """ROS1 bag (noetic types): ``/scan`` LaserScan, ``/odom`` Odometry, ``/tf_static`` base_link -> laser."""

    def __init__(self, path, angles: np.ndarray, max_range: float, rate_hz: float):
        from rosbags.rosbag1 import Writer
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.ts = get_typestore(Stores.ROS1_NOETIC)
        self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
        self.T = self.ts.types
        self.path = Path(path)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        os.close(fd)
        os.unlink(tmp)  # the rosbags writer insists on creating the file itself
        self.tmp = Path(tmp)
        self.writer = Writer(self.tmp)
        self.writer.open()
        add = self.writer.add_connection
        self.c_scan = add("/scan", "sensor_msgs/msg/LaserScan", typestore=self.ts)
        self.c_odom = add("/odom", "nav_msgs/msg/Odometry", typestore=self.ts)
        self.c_tf = add("/tf_static", "tf2_msgs/msg/TFMessage", typestore=self.ts, latching=1)
        self.scan_fields = dict(angle_min=float(angles[0]), angle_max=float(angles[-1]),
                                angle_increment=float(angles[1] - angles[0]), time_increment=0.0,
                                scan_time=1.0 / rate_hz, range_min=0.0, range_max=float(max_range),
                                intensities=np.zeros(0, dtype=np.float32))
        self.seq = 0

    def _header(self, stamp: float, frame_id: str):
        ns = round(stamp * 1e9)
        t = self.T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        return self.T["std_msgs/msg/Header"](seq=self.seq, stamp=t, frame_id=frame_id), ns

    def _put(self, conn, msg, ns):
        self.writer.write(conn, ns, self.ts.serialize_ros1(msg, conn.msgtype))

    def _pose(self, x, y, th):
        g = self.T
        _, _, qz, qw = quaternion_from_yaw(th)
        q = g["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=float(qz), w=float(qw))
        return g["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0), q

    def write(self, frame) -> None:
        g = self.T
        if self.seq == 0:
            header, ns = self._header(frame.stamp, "base_link")
            p, q = self._pose(0.0, 0.0, 0.0)
            tr = g["geometry_msgs/msg/Transform"](translation=g["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                                  rotation=q)
            tf = g["geometry_msgs/msg/TransformStamped"](header=header, child_frame_id="laser", transform=tr)
            self._put(self.c_tf, g["tf2_msgs/msg/TFMessage"](transforms=[tf]), ns)
        header, ns = self._header(frame.stamp, "odom")
        p, q = self._pose(*frame.odom)
        cov = np.zeros(36)
        pose = g["geometry_msgs/msg/PoseWithCovariance"](pose=g["geometry_msgs/msg/Pose"](position=p, orientation=q),
                                                          covariance=cov)
        v3 = g["geometry_msgs/msg/Vector3"]
        twist = g["geometry_msgs/msg/TwistWithCovariance"](
            twist=g["geometry_msgs/msg/Twist"](linear=v3(x=frame.velocity[0], y=0.0, z=0.0),
                                               angular=v3(x=0.0, y=0.0, z=frame.velocity[1])), covariance=cov)
        self._put(self.c_odom, g["nav_msgs/msg/Odometry"](header=header, child_frame_id="base_link",
                                                          pose=pose, twist=twist), ns)
        header, ns = self._header(frame.stamp, "laser")
        scan = g["sensor_msgs/msg/LaserScan"](header=header, ranges=frame.ranges.astype(np.float32),
                                              **self.scan_fields)
        self._put(self.c_scan, scan, ns)
        self.seq += 1

    def close(self, ok: bool) -> None:
        """Finish the bag and rename it into place (``ok``) or delete it."""
        try:
            self.writer.close()
        finally:
            if ok:
                os.replace(self.tmp, self.path)
            else:
                self.tmp.unlink(missing_ok=True)


def write_segments(path, segments: np.ndarray) -> None:
    """The world's walls as CSV ``x0,y0,x1,y1`` (for plots and scoring)."""
    with open_text(path) as f:
        f.write("x0,y0,x1,y1\n")
        for s in segments:
            f.write(",".join(f"{v:.4f}" for v in s) + "\n")


class SimOutputs:
    """All files of one run under ``out_dir``, opened together and committed together.

    ``formats`` holds ``carmen`` and/or ``bag``; ``carmen_name`` decides plain or gzip.
    """

    def __init__(self, out_dir, formats, sim, header: str = "", carmen_name: str = CARMEN_NAME):
        self.dir = Path(out_dir)
        self.formats, self.sim, self.header, self.carmen_name = set(formats), sim, header, carmen_name
        self.paths: dict[str, Path] = {}
        self.count = 0

    def __enter__(self):
        self.stack = contextlib.ExitStack()
        self.writers = []
        sim, laser = self.sim, self.sim.scenario.laser
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            if "carmen" in self.formats:
                f = self._text("carmen", self.carmen_name)
                self.writers.append(CarmenWriter(f, sim.angles, laser.max_range, sim.scenario.start_stamp,
                                                 self.header).write)
            if "bag" in self.formats:
                bag = BagWriter(self._path("bag", "log.bag"), sim.angles, laser.max_range, laser.rate_hz)
                self.stack.callback(lambda: bag.close(self.ok))
                self.writers.append(bag.write)
            tum = TumWriter(self._text("truth", "ground_truth.tum"))
            self.writers.append(lambda fr: tum.write(fr.stamp, fr.truth))
            if sim.objects:
                self.writers.append(ObjectsWriter(self._text("objects", "moving_objects.csv"), sim.objects).write)
        except BaseException:
            self.ok = False
            self.stack.__exit__(None, None, None)
            raise
        self.ok = False
        return self

    def _path(self, key: str, name: str) -> Path:
        self.paths[key] = self.dir / name
        return self.paths[key]

    def _text(self, key: str, name: str):
        return self.stack.enter_context(open_text(self._path(key, name)))

    def write(self, frame) -> None:
        for w in self.writers:
            w(frame)
        self.count += 1

    def __exit__(self, exc_type, exc, tb):
        self.ok = exc_type is None
        return self.stack.__exit__(exc_type, exc, tb)
