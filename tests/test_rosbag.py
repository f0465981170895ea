"""Bag reader: ROS1/ROS2 round trips written with rosbags, odometry interpolation, broken bags, real bags."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from hslam.errors import LogFormatError
from hslam.io import ReaderConfig, guess_format, open_log
from hslam.se2 import wrap

TF_MSG = "geometry_msgs/TransformStamped[] transforms\n"
N_BEAMS = 90


def _store(ros1: bool):
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:
        ts.register(get_types_from_msg(TF_MSG, "tf2_msgs/msg/TFMessage"))
    return ts


def _truth(t):
    """The planted odometry: linear in time, yaw crossing pi."""
    return np.array([t, 2.0 * t, wrap(3.0 + 0.5 * t)])


class _Msgs:
    def __init__(self, ts):
        self.ts, self.T = ts, ts.types

    def header(self, t, frame):
        sec = int(np.floor(t))
        stamp = self.T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))
        kw = {"seq": 0} if "seq" in self.T["std_msgs/msg/Header"].__dataclass_fields__ else {}
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame, **kw)

    def quat(self, yaw):
        return self.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=np.sin(yaw / 2), w=np.cos(yaw / 2))

    def scan(self, t, ranges):
        return self.T["sensor_msgs/msg/LaserScan"](
            header=self.header(t, "laser"), angle_min=-1.0, angle_max=1.0, angle_increment=2.0 / (N_BEAMS - 1),
            time_increment=0.0, scan_time=0.1, range_min=0.1, range_max=30.0,
            ranges=ranges.astype(np.float32), intensities=np.zeros(0, np.float32))

    def transform(self, t, parent, child, p):
        """``p`` = planar ``[x, y, theta]``, or ``([x, y, z], [qx, qy, qz, qw])``."""
        T = self.T
        (x, y, z), q = ((p[0], p[1], 0.0), self.quat(p[2])) if len(p) == 3 else \
            (p[0], T["geometry_msgs/msg/Quaternion"](**dict(zip("xyzw", map(float, p[1])))))
        tr = T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z), rotation=q)
        return T["geometry_msgs/msg/TransformStamped"](header=self.header(t, parent), child_frame_id=child,
                                                        transform=tr)

    def tf(self, t, parent, child, p):
        return self.T["tf2_msgs/msg/TFMessage"](transforms=[self.transform(t, parent, child, p)])

    def odom(self, t, p, speed=0.0):
        T = self.T
        pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=0.0),
                                           orientation=self.quat(p[2]))
        twist = T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=speed, y=0.0, z=0.0),
                                             angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0))
        return T["nav_msgs/msg/Odometry"](
            header=self.header(t, "odom"), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))


def _write_bag(path, ros1=True, odom="odom", scan_topics=("/scan",), n_scans=30, seed=1, odom_topics=("/odom",),
               mount_on="/tf_static", tf_parent="odom"):
    """Scans at 10 Hz from t=100.0, odometry at 20 Hz from t=100.12 (so two scans come first). Each of
    ``odom_topics`` after the first carries the poses shifted 5 m in x (another frame, as a filter's output);
    the laser's mounting goes on ``mount_on`` (/tf for a tf1 static_transform_publisher, repeated at 10 Hz)."""
    ts = _store(ros1)
    m = _Msgs(ts)
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    writer = Writer1(path) if ros1 else Writer2(path, version=9)
    events = [(100.0 + 0.1 * i, "scan", i) for i in range(n_scans)]
    events += [(100.12 + 0.05 * j, odom, j) for j in range(2 * n_scans)]
    events.sort()
    ranges = np.random.default_rng(seed).uniform(0.5, 20.0, (n_scans, N_BEAMS))
    with writer:
        conns = {}

        def conn(topic, typ):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, typ, typestore=ts)
            return conns[topic]

        static = m.tf(100.0, "base_link", "laser", [0.2, 0.05, 0.1])
        writer.write(conn(mount_on, "tf2_msgs/msg/TFMessage"), int(99e9),
                     ser(static, "tf2_msgs/msg/TFMessage"))
        for t, kind, i in events:
            ns = int(round(t * 1e9))
            if mount_on == "/tf" and kind == "scan":
                writer.write(conn("/tf", "tf2_msgs/msg/TFMessage"), ns - 1,
                             ser(m.tf(t, "base_link", "laser", [0.2, 0.05, 0.1]), "tf2_msgs/msg/TFMessage"))
            if kind == "scan":
                for topic in scan_topics:
                    writer.write(conn(topic, "sensor_msgs/msg/LaserScan"), ns,
                                 ser(m.scan(t, ranges[i]), "sensor_msgs/msg/LaserScan"))
            elif kind == "odom":
                for k, topic in enumerate(odom_topics):
                    writer.write(conn(topic, "nav_msgs/msg/Odometry"), ns,
                                 ser(m.odom(t, _truth(t - 100.0) + [5.0 * bool(k), 0.0, 0.0]), "nav_msgs/msg/Odometry"))
            elif kind == "tf":
                writer.write(conn("/tf", "tf2_msgs/msg/TFMessage"), ns,
                             ser(m.tf(t, tf_parent, "base_link", _truth(t - 100.0)), "tf2_msgs/msg/TFMessage"))
    return path, ranges


def _check(path, ranges, config=None):
    reader = open_log(path, config)
    got = list(reader.scans())
    assert len(got) == len(ranges)
    for i, s in enumerate(got):
        assert s.index == i and abs(s.stamp - (100.0 + 0.1 * i)) < 1e-6
        np.testing.assert_allclose(s.ranges, ranges[i], rtol=1e-6)
        q = max(s.stamp - 100.0, 0.12)  # before the first odometry: the first one
        d = s.odom - _truth(q)
        d[2] = wrap(d[2])
        np.testing.assert_allclose(d, 0.0, atol=1e-6)
        np.testing.assert_allclose(s.T_base_laser, [0.2, 0.05, 0.1], atol=1e-9)
    np.testing.assert_allclose(got[0].angles[[0, -1]], [-1.0, 1.0], atol=1e-6)
    assert got[0].range_max == 30.0 and got[0].range_min == pytest.approx(0.1) and got[0].pose is None
    return reader


def test_ros1_round_trip(tmp_path):
    path, ranges = _write_bag(tmp_path / "a.bag")
    assert guess_format(path) == "rosbag"
    reader = _check(path, ranges)
    info = reader.info().to_json()
    assert (info["scans"], info["beams"], info["has_odometry"], info["has_poses"]) == (30, N_BEAMS, True, False)
    assert info["duration_s"] == pytest.approx(2.9)


def test_ros1_odometry_from_tf(tmp_path):
    path, ranges = _write_bag(tmp_path / "tf.bag", odom="tf")
    _check(path, ranges)
    _check(path, ranges, ReaderConfig(odom_source="tf"))


def test_ros2_round_trip(tmp_path):
    path, ranges = _write_bag(tmp_path / "ros2", ros1=False)
    assert guess_format(path) == "rosbag"
    _check(path, ranges)
    (db3,) = path.glob("*.db3")
    assert guess_format(db3) == "rosbag"
    _check(db3, ranges)


def test_odom_time_offset_and_angle_modes(tmp_path):
    path, _ = _write_bag(tmp_path / "a.bag")
    s = list(open_log(path, ReaderConfig(odom_time_offset=0.01)).scans())[10]
    np.testing.assert_allclose(s.odom[:2], _truth(1.01)[:2], atol=1e-6)
    carmen = next(open_log(path, ReaderConfig(beam_angles="spread", fov_deg=90.0)).scans()).angles
    np.testing.assert_allclose(carmen[[0, -1]], np.deg2rad([-45.0, 45.0]))


def test_cut_bag(tmp_path):
    path, _ = _write_bag(tmp_path / "a.bag")
    cut = tmp_path / "cut.bag"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    assert guess_format(cut) == "rosbag"
    with pytest.raises(LogFormatError) as e:
        list(open_log(cut).scans())
    assert str(cut) in str(e.value)


def test_corrupt_message_in_bag(tmp_path):
    path, _ = _write_bag(tmp_path / "a.bag")
    data = bytearray(path.read_bytes())
    data[len(data) // 2:len(data) // 2 + 200] = b"\xff" * 200  # the bag is uncompressed: hits one message
    bad = tmp_path / "bad.bag"
    bad.write_bytes(bytes(data))
    with pytest.raises(LogFormatError, match=r"bad\.bag:message \d+: cannot deserialise"):
        list(open_log(bad, ReaderConfig(on_error="strict")).scans())
    reader = open_log(bad)
    assert len(list(reader.scans())) == 29 and sum(reader.stats.bad.values()) == 1


def test_bag_without_laserscan(tmp_path):
    ts = _store(True)
    path = tmp_path / "odom.bag"
    with Writer1(path) as w:
        c = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        w.write(c, 1, ts.serialize_ros1(_Msgs(ts).odom(1.0, [0, 0, 0]), "nav_msgs/msg/Odometry"))
    with pytest.raises(LogFormatError, match=r"no sensor_msgs/LaserScan topic; topics present: /odom \(nav_msgs"):
        list(open_log(path).scans())


def test_several_scan_topics(tmp_path):
    path, ranges = _write_bag(tmp_path / "two.bag", scan_topics=("/scan", "/scan2"))
    with pytest.raises(LogFormatError, match="several LaserScan topics"):
        list(open_log(path).scans())
    reader = _check(path, ranges, ReaderConfig(scan_topic="/scan2"))
    assert reader.stats.skipped["/scan (sensor_msgs/msg/LaserScan)"] == 30


def test_real_bags(datasets):
    for name, n, beams in [("fr079.bag", 4934, 360), ("mit-csail.bag", 1988, 361)]:
        info = open_log(datasets / "freiburg" / name).info()
        assert (info.scans, info.beams, info.has_odometry) == (n, [beams], True)
    first = next(open_log(datasets / "freiburg" / "fr079.bag").scans())
    np.testing.assert_allclose(first.T_base_laser, [0.04, 0.0, 0.0])  # /tf_static base_link -> laser


def test_mit_csail_bag_equals_carmen_text(datasets):
    bag = open_log(datasets / "freiburg" / "mit-csail.bag").scans()
    clf = open_log(datasets / "freiburg" / "mit-csail.clf.gz").scans()
    n = 0
    for a, b in zip(bag, clf, strict=True):
        assert a.n_beams == b.n_beams == 361
        assert np.max(np.abs(a.ranges - b.ranges)) <= 0.01
        assert abs(a.stamp - b.stamp) < 1e-5
        d = a.odom - b.odom
        d[2] = wrap(d[2])
        assert np.max(np.abs(d)) < 1e-4
        n += 1
    assert n == 1988


# --- the laser offset through the /tf_static tree (issue 12 item 4) -------------------------------


def _tf_bag(path, statics, lasers=(("/scan", "laser"),), odom_child="base_link", odom="odom", n_scans=12,
            zero_stamps=False):
    """Scans at 10 Hz on each ``(topic, frame_id)`` of ``lasers``; ``statics`` = ``[(parent, child, p)]``
    on /tf_static (one message each; ``p`` as ``_Msgs.transform`` takes it); odometry of frame
    ``odom_child`` on /odom or /tf. Ranges 3 + 0.02 beam (m): every beam tells where it looks."""
    ts = _store(True)
    m = _Msgs(ts)
    ser = ts.serialize_ros1
    ranges = 3.0 + 0.02 * np.arange(N_BEAMS)
    with Writer1(path) as w:
        c_static = w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts)
        c_scan = {t: w.add_connection(t, "sensor_msgs/msg/LaserScan", typestore=ts) for t, _ in lasers}
        c_odom = w.add_connection("/odom" if odom == "odom" else "/tf",
                                  "nav_msgs/msg/Odometry" if odom == "odom" else "tf2_msgs/msg/TFMessage",
                                  typestore=ts)
        for parent, child, p in statics:
            w.write(c_static, int(99e9), ser(m.tf(99.0, parent, child, p), "tf2_msgs/msg/TFMessage"))
        for i in range(n_scans):
            t = 100.0 + 0.1 * i
            pose = [0.1 * i, 0.0, 0.0]
            if odom == "odom":
                msg = m.odom(t, pose)
                msg.child_frame_id = odom_child
                w.write(c_odom, int(t * 1e9), ser(msg, "nav_msgs/msg/Odometry"))
            else:
                w.write(c_odom, int(t * 1e9), ser(m.tf(t, "odom", odom_child, pose), "tf2_msgs/msg/TFMessage"))
            for topic, frame in lasers:
                scan = m.scan(t, ranges)
                scan.header.frame_id = frame
                if zero_stamps:  # a driver that never sets header.stamp
                    scan.header.stamp = m.T["builtin_interfaces/msg/Time"](sec=0, nanosec=0)
                w.write(c_scan[topic], int(t * 1e9) + 1, ser(scan, "sensor_msgs/msg/LaserScan"))
    return path


def _offset(path, **cfg):
    scans = list(open_log(path, ReaderConfig(**cfg)).scans())
    assert len({tuple(s.T_base_laser) for s in scans}) == 1
    return scans[0].T_base_laser


def test_laser_is_not_the_first_child_of_base(tmp_path):
    """base_link -> imu_link, -> camera_link, -> laser: the laser's own transform, not the first one."""
    path = _tf_bag(tmp_path / "tree.bag", [("base_link", "imu_link", [0.05, 0.0, 0.0]),
                                           ("base_link", "camera_link", [0.3, 0.0, 0.0]),
                                           ("base_link", "laser", [0.2, -0.1, 0.3])])
    np.testing.assert_allclose(_offset(path), [0.2, -0.1, 0.3], atol=1e-9)


def test_chained_static_transforms(tmp_path):
    """base_link -> mast (0.1 m ahead, turned 90 deg) -> laser (0.2 m along the mast's x): composed."""
    path = _tf_bag(tmp_path / "chain.bag", [("base_link", "imu_link", [0.05, 0.0, 0.0]),
                                            ("mast", "laser", [0.2, 0.0, 0.0]),
                                            ("base_link", "mast", [0.1, 0.0, np.pi / 2])])
    np.testing.assert_allclose(_offset(path), [0.1, 0.2, np.pi / 2], atol=1e-9)
    reader = open_log(path)
    info = reader.info().to_json()
    (entry,) = info["laser_offset"]
    assert entry["chain"] == "base_link -> mast -> laser" and entry["source"] == "/tf_static"
    assert entry["x"] == pytest.approx(0.1) and entry["y"] == pytest.approx(0.2)
    assert entry["theta_deg"] == pytest.approx(90.0)


def test_reversed_edge_is_inverted(tmp_path):
    """laser -> base_link published (the laser as parent): the inverse is the offset."""
    T_base_laser = np.array([0.3, 0.1, 0.5])
    c, s = np.cos(0.5), np.sin(0.5)
    T_laser_base = [-c * 0.3 - s * 0.1, s * 0.3 - c * 0.1, -0.5]
    path = _tf_bag(tmp_path / "rev.bag", [("/laser", "/base_link", T_laser_base)],
                   lasers=(("/scan", "/laser"),))
    np.testing.assert_allclose(_offset(path), T_base_laser, atol=1e-9)
    (entry,) = open_log(path).info().to_json()["laser_offset"]
    assert entry["chain"] == "base_link <- laser"


def _endpoints(scan) -> np.ndarray:
    """The scan's returns in the base frame."""
    x, y, th = scan.T_base_laser
    a = th + scan.angles
    return np.column_stack([x + scan.ranges * np.cos(a), y + scan.ranges * np.sin(a)])


def _quat(axis, angle):
    s = np.sin(angle / 2) * np.asarray(axis, float)
    return [s[0], s[1], s[2], np.cos(angle / 2)]


def _mul(q, r):
    (x1, y1, z1, w1), (x2, y2, z2, w2) = q, r
    return [w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2]


@pytest.mark.parametrize("flip", ["roll", "pitch"])
def test_upside_down_laser_sees_the_same_world(tmp_path, flip):
    """A laser mounted upside down (roll or pitch pi in /tf_static, a common Hokuyo mounting) sweeps its
    angles the other way round: read as its yaw alone, its scans were mirrored and SLAM went 7.6 m off
    on the simulated office (0.050 m with the same laser upright). The returns in the base frame must be
    those of an upright laser whose beams are the same rays."""
    yaw = 0.4
    upright = _tf_bag(tmp_path / "up.bag", [("base_link", "laser", [0.2, -0.1, yaw])])
    # upside down: laser angle a looks along yaw - a in the base, so beam i (angle a_i upright) is at -a_i
    q = _mul(_quat([0, 0, 1], yaw if flip == "roll" else yaw + np.pi), _quat([1, 0, 0] if flip == "roll"
                                                                            else [0, 1, 0], np.pi))
    down = _tf_bag(tmp_path / "down.bag", [("base_link", "laser", ([0.2, -0.1, 0.35], q))])
    a, b = list(open_log(upright).scans()), list(open_log(down).scans())
    assert len(a) == len(b) == 12
    # the message's beam i at angle a_i: upright it looks along yaw + a_i, upside down along yaw - a_i
    r, angle = b[3].ranges, a[3].angles
    want = np.column_stack([0.2 + r * np.cos(yaw - angle), -0.1 + r * np.sin(yaw - angle)])
    np.testing.assert_allclose(_endpoints(b[3]), want, atol=1e-9)
    assert not np.allclose(_endpoints(b[3]), _endpoints(a[3]))  # the same ranges, mirrored about the laser's axis
    (entry,) = open_log(down).info().to_json()["laser_offset"]
    assert entry["upside_down"] and entry["theta_deg"] == pytest.approx(np.degrees(yaw))


def test_a_tilted_laser_warns_and_a_vertical_one_is_refused(tmp_path, caplog):
    tilted = _tf_bag(tmp_path / "tilt.bag", [("base_link", "laser", ([0.2, 0.0, 0.3], _quat([0, 1, 0], 0.2)))])
    with caplog.at_level("WARNING", logger="hslam.io"):
        assert len(list(open_log(tilted).scans())) == 12
    assert any("11.5 deg from the horizontal" in r.getMessage() for r in caplog.records), caplog.text
    level = _tf_bag(tmp_path / "level.bag", [("base_link", "laser", ([0.2, 0.0, 0.3], _quat([0, 1, 0], 0.05)))])
    caplog.clear()
    with caplog.at_level("WARNING", logger="hslam.io"):
        list(open_log(level).scans())
    assert not caplog.records, caplog.text  # 3 deg: a laser on a slightly uneven mount
    vertical = _tf_bag(tmp_path / "v.bag", [("base_link", "laser", ([0.2, 0.0, 0.3], _quat([0, 1, 0], np.pi / 2)))])
    with pytest.raises(LogFormatError, match=r"/tf_static.*90 deg from the horizontal: not a floor-plane laser"):
        list(open_log(vertical).scans())


def test_zero_header_stamps_take_the_bags_receive_time(tmp_path, caplog):
    """A LaserScan driver that leaves header.stamp at 0: every scan but the first was skipped as a
    repeated stamp, and hslam run made a map of one scan. The bag's receive times are used instead, with
    a note; in strict mode too (the data are usable)."""
    path = _tf_bag(tmp_path / "z.bag", [("base_link", "laser", [0.2, 0.0, 0.0])], zero_stamps=True)
    with caplog.at_level("WARNING", logger="hslam.io"):
        scans = list(open_log(path).scans())
    assert len(scans) == 12
    np.testing.assert_allclose([s.stamp for s in scans], 100.0 + 0.1 * np.arange(12) + 1e-9, atol=1e-6)
    np.testing.assert_allclose(scans[5].odom, [0.5, 0.0, 0.0], atol=1e-6)  # paired with the odometry at its time
    assert "header.stamp is 0; the bag's receive time" in caplog.text
    assert len(list(open_log(path, ReaderConfig(on_error="strict")).scans())) == 12


def test_disconnected_laser_frame_warns_or_fails_in_strict(tmp_path, caplog):
    path = _tf_bag(tmp_path / "apart.bag", [("base_link", "imu_link", [0.05, 0.0, 0.0])],
                   lasers=(("/scan", "hokuyo_link"),))
    with caplog.at_level("WARNING", logger="hslam.io"):
        np.testing.assert_allclose(_offset(path), 0.0)
    (warning,) = [r.getMessage() for r in caplog.records if "laser offset" in r.getMessage()]
    assert "'hokuyo_link'" in warning and "'base_link'" in warning and "taken as zero" in warning
    with pytest.raises(LogFormatError, match=r"scan frame 'hokuyo_link' is not connected to base frame 'base_link'"):
        list(open_log(path, ReaderConfig(on_error="strict")).scans())
    # an explicit offset needs no tree
    np.testing.assert_allclose(_offset(path, laser_offset=[0.1, 0.0, 0.0], on_error="strict"), [0.1, 0.0, 0.0])


def test_no_tf_static_names_the_frames(tmp_path):
    path = _tf_bag(tmp_path / "bare.bag", [])
    with pytest.raises(LogFormatError, match=r"'laser' is not connected to base frame 'base_link': the bag has no"):
        list(open_log(path, ReaderConfig(on_error="strict")).scans())
    np.testing.assert_allclose(_offset(path, base_frame="laser", on_error="strict"), 0.0)  # scans in the base frame


def test_several_lasers_each_from_its_frame(tmp_path):
    statics = [("base_link", "front_laser", [0.25, 0.0, 0.0]), ("base_link", "rear_mount", [-0.2, 0.0, np.pi]),
               ("rear_mount", "rear_laser", [0.05, 0.0, 0.0])]
    path = _tf_bag(tmp_path / "two.bag", statics, lasers=(("/front/scan", "front_laser"), ("/rear/scan", "rear_laser")))
    np.testing.assert_allclose(_offset(path, scan_topic="/front/scan"), [0.25, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(_offset(path, scan_topic="/rear/scan"), [-0.25, 0.0, np.pi], atol=1e-9)


def test_base_and_odom_frames_configurable(tmp_path):
    """base_footprint -> base_link -> laser; odometry of base_footprint on /tf from 'world'."""
    statics = [("base_footprint", "base_link", [0.1, 0.0, 0.0]), ("base_link", "laser", [0.2, 0.0, 0.0])]
    path = _tf_bag(tmp_path / "fp.bag", statics, odom_child="base_footprint", odom="tf")
    np.testing.assert_allclose(_offset(path), [0.2, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(_offset(path, base_frame="base_footprint"), [0.3, 0.0, 0.0], atol=1e-9)
    # odometry of base_footprint moved onto base_link: 0.1 m ahead of it
    scans = list(open_log(path).scans())
    np.testing.assert_allclose(scans[5].odom, [0.5 + 0.1, 0.0, 0.0], atol=1e-6)
    scans = list(open_log(path, ReaderConfig(base_frame="base_footprint")).scans())
    np.testing.assert_allclose(scans[5].odom, [0.5, 0.0, 0.0], atol=1e-6)
    # the odometry frame is named in /tf: another name finds no odometry
    assert all(s.odom is None for s in open_log(path, ReaderConfig(odom_frame="world")).scans())


def test_frame_options_validated():
    from hslam.errors import ConfigError

    with pytest.raises(ConfigError, match="reader.base_frame"):
        ReaderConfig(base_frame="")


def test_info_prints_offset_rate_and_limits(tmp_path):
    import subprocess
    import sys

    path = _tf_bag(tmp_path / "chain.bag", [("base_link", "mast", [0.1, 0.0, np.pi / 2]),
                                            ("mast", "laser", [0.2, 0.0, 0.0])])
    r = subprocess.run([sys.executable, "-m", "hslam", "info", "--quiet", str(path)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "x 0.100 m, y 0.200 m, theta 90.00 deg (/tf_static base_link -> mast -> laser)" in out
    assert "10.00 Hz (median)" in out
    assert "range_min 0.1 m, range_max 30 m" in out and "no-return at >= 30 m" in out


@pytest.mark.realdata
def test_fr_clinic_laser_ahead_of_base(datasets):
    """The datasets README: fr-clinic's laser sits 0.22 m ahead of base_link (/tf_static)."""
    reader = open_log(datasets / "freiburg" / "fr-clinic.bag")
    first = next(iter(reader.scans()))
    np.testing.assert_allclose(first.T_base_laser, [0.22, 0.0, 0.0], atol=1e-9)


@pytest.mark.parametrize("bag", ["intel", "fr-clinic", "fr079"])
def test_ros1_decoders_equal_rosbags(datasets, bag):
    """hslam's LaserScan and Odometry decoders give what rosbags gives, field for field, on a real bag;
    a cut message raises, and a connection with another definition is left to rosbags."""
    import itertools
    import struct
    from types import SimpleNamespace

    from rosbags.highlevel import AnyReader

    from hslam.io import ros1

    with AnyReader([datasets / "freiburg" / f"{bag}.bag"]) as r:
        cons = [c for c in r.connections if ros1.decoder(c) is not None]
        assert {c.msgtype for c in cons} == {"sensor_msgs/msg/LaserScan", "nav_msgs/msg/Odometry"}
        for c, _, raw in itertools.islice(r.messages(connections=cons), 3000):
            want, got = r.deserialize(raw, c.msgtype), ros1.decoder(c)(raw)
            assert (got.header.stamp.sec, got.header.stamp.nanosec, got.header.frame_id) == \
                (want.header.stamp.sec, want.header.stamp.nanosec, want.header.frame_id)
            if c.msgtype.endswith("LaserScan"):
                for k in ("angle_min", "angle_max", "angle_increment", "time_increment", "scan_time", "range_min",
                          "range_max"):
                    assert getattr(got, k) == getattr(want, k), k
                assert got.ranges.dtype == want.ranges.dtype and np.array_equal(got.ranges, want.ranges)
                assert np.array_equal(got.intensities, want.intensities)
            else:
                assert got.child_frame_id == want.child_frame_id
                for k in "xyz":
                    assert getattr(got.pose.pose.position, k) == getattr(want.pose.pose.position, k)
                for k in "xyzw":
                    assert getattr(got.pose.pose.orientation, k) == getattr(want.pose.pose.orientation, k)
                for part in ("linear", "angular"):
                    for k in "xyz":
                        assert getattr(getattr(got.twist.twist, part), k) == getattr(getattr(want.twist.twist, part), k)
            last = (ros1.decoder(c), raw)
    decode, raw = last
    for cut in (raw[:-1], raw[:10], raw + b"\0"):
        with pytest.raises((ValueError, struct.error)):
            decode(cut)
    assert ros1.decoder(SimpleNamespace(digest="0" * 32)) is None


def _odom_bag(path, ros1, pose, speed, n=40):
    """Odometry at 20 Hz from t = 100 s, ``pose(t)`` and ``speed(t)`` (twist.linear.x) at t since then,
    and a scan every other message."""
    ts = _store(ros1)
    m = _Msgs(ts)
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    with (Writer1(path) if ros1 else Writer2(path, version=9)) as w:
        scan_c = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        odom_c = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        for k in range(n):
            t = 0.05 * k
            w.write(odom_c, int(round((100 + t) * 1e9)), ser(m.odom(100 + t, pose(t), speed(t)),
                                                             "nav_msgs/msg/Odometry"))
            if k % 2 == 1:
                w.write(scan_c, int(round((100 + t) * 1e9)) + 1, ser(m.scan(100 + t, np.full(N_BEAMS, 5.0)),
                                                                     "sensor_msgs/msg/LaserScan"))
    return path


@pytest.mark.parametrize("ros1", [True, False])
def test_odometry_driving_forward_while_reversing_warns(tmp_path, ros1):
    """An Odometry pose that moves forward while its twist says the robot backs up (a driver integrating
    |speed|, as fr079's) is flagged, message by message, and kept as given; a pose that backs up with its
    twist, or a twist barely below zero (standstill noise), is not flagged."""
    # forward at 0.3 m/s for 0.5 s, a twist of -0.01 m/s for 0.5 s, then 1 s reported backing up
    speed = lambda t: 0.3 if t < 0.5 else (-0.01 if t < 1.0 else -0.3)  # noqa: E731
    suffix = ".bag" if ros1 else ""
    cases = {"magnitude": (lambda t: [0.3 * t, 0.0, 0.0], 20),
             "signed": (lambda t: [0.3 * min(t, 0.5) - 0.3 * max(t - 1.0, 0.0), 0.0, 0.0], 0)}
    for name, (pose, flagged) in cases.items():
        reader = open_log(_odom_bag(tmp_path / f"{name}{suffix}", ros1, pose, speed))
        last = list(reader.scans())[-1]
        assert reader.stats.notes["odometry drives forward while reversing"] == flagged, name
        np.testing.assert_allclose(last.odom, pose(last.stamp - 100.0), atol=1e-6)  # kept as given


def test_one_odometry_topic_of_several(tmp_path, caplog):
    """robot_localization's /odometry/filtered beside the wheels' /odom, in another frame: both were merged
    into one stream, the prior jumping between their frames, with no warning."""
    path, ranges = _write_bag(tmp_path / "two.bag", odom_topics=("/odom", "/odometry/filtered"))
    reader = _check(path, ranges)  # the poses are /odom's
    assert "several nav_msgs/Odometry topics (/odom, /odometry/filtered): /odom is used" in caplog.text
    assert reader.stats.skipped["/odometry/filtered (nav_msgs/msg/Odometry)"] == 60
    chosen = list(open_log(path, ReaderConfig(odom_topic="/odometry/filtered")).scans())
    np.testing.assert_allclose(chosen[5].odom[:2], _truth(0.5)[:2] + [5.0, 0.0], atol=1e-6)
    with pytest.raises(LogFormatError, match=r"no nav_msgs/Odometry topic /nope \(reader.odom_topic\); "
                                             r"Odometry topics: /odom, /odometry/filtered"):
        list(open_log(path, ReaderConfig(odom_topic="/nope")).scans())
    other, _ = _write_bag(tmp_path / "none.bag", odom_topics=("/wheel_odom", "/odometry/filtered"))
    with pytest.raises(LogFormatError, match=r"several nav_msgs/Odometry topics \(/odometry/filtered, "
                                             r"/wheel_odom\) and none is /odom: set reader.odom_topic"):
        list(open_log(other).scans())


def test_a_laser_mounting_on_tf_only_is_used(tmp_path, caplog):
    """A tf1 static_transform_publisher (or a bag recorded without /tf_static) puts base_link -> laser on /tf:
    the offset was taken as zero, and the trajectory was the laser's path."""
    path, ranges = _write_bag(tmp_path / "tf1.bag", mount_on="/tf")
    reader = _check(path, ranges)  # T_base_laser = (0.2, 0.05, 0.1)
    assert "scan frame 'laser' is connected to base frame 'base_link' on /tf only, not /tf_static" in caplog.text
    assert reader.extra["laser_offset"][0]["source"] == "/tf"


def test_tf_odometry_under_another_parent_is_found(tmp_path, caplog):
    """robot_pose_ekf's odom_combined -> base on /tf: the odometry was dropped (reader.odom_frame was odom) and
    the run went lidar-only, its warning saying the bag had no wheel odometry."""
    path, ranges = _write_bag(tmp_path / "ekf.bag", odom="tf", tf_parent="odom_combined")
    _check(path, ranges)
    assert "/tf has no transform from 'odom' (reader.odom_frame: auto); odom_combined -> base is read" in caplog.text
    assert all(s.odom is None for s in open_log(path, ReaderConfig(odom_frame="odom")).scans())  # as asked
