"""Small ROS 1 bags and ROS 2 bag folders written with rosbags, for tests (real bag
files, made on the fly)."""
from __future__ import annotations

import re
import sqlite3
from pathlib import Path

import numpy as np

TF_MSG = "geometry_msgs/TransformStamped[] transforms"   # tf2_msgs/TFMessage, absent from rosbags' ROS 1 store


def write_bag(path: Path, *, scans=(), odom=(), strings=(), topic="/scan", extra_topic=None,
              frame="laser", extra_frame=None, tf=(), tf_static=(), odom_child="base_link",
              ros2=False, definitions=True) -> Path:
    """scans: (bag_ns, header_stamp_s, ranges, angle_min, angle_increment), on `topic` in
    `frame` (and on `extra_topic` in `extra_frame`); odom: (bag_ns, stamp_s, x, y, yaw) of
    `odom_child` on /odom; tf, tf_static: (bag_ns, stamp_s, parent, child, (x, y, z),
    (qx, qy, qz, qw)) on /tf and /tf_static; strings: (bag_ns, text).
    `ros2`: a ROS 2 bag folder (sqlite3) at `path`; without `definitions` it carries no
    message definitions, as rosbag2 wrote them before Iron."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    if not ros2:
        ts.register(get_types_from_msg(TF_MSG, "tf2_msgs/msg/TFMessage"))
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    LaserScan = T["sensor_msgs/msg/LaserScan"]
    serialize = ts.serialize_cdr if ros2 else ts.serialize_ros1

    def header(stamp, frame_id):
        sec = int(stamp)
        t = Time(sec=sec, nanosec=int(round((stamp - sec) * 1e9)))
        return Header(stamp=t, frame_id=frame_id) if ros2 else Header(seq=0, stamp=t, frame_id=frame_id)

    def vec(x, y, z):
        return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    def quat(q):
        return T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])

    messages = []          # (topic, msgtype, bag_ns, message)
    topics = [topic] + ([extra_topic] if extra_topic else [])
    frames = {topic: frame, extra_topic: extra_frame or frame}
    for t_ns, stamp, ranges, amin, ainc in scans:
        r = np.asarray(ranges, np.float32)
        for t in topics:
            messages.append((t, LaserScan.__msgtype__, t_ns, LaserScan(
                header=header(stamp, frames[t]), angle_min=amin, angle_max=amin + ainc * (r.size - 1),
                angle_increment=ainc, time_increment=0.0, scan_time=0.1, range_min=0.02,
                range_max=10.0, ranges=r, intensities=np.zeros(0, np.float32))))
    Odometry = T["nav_msgs/msg/Odometry"]
    for t_ns, stamp, x, y, yaw in odom:
        pose = T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                            orientation=quat((0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)))),
            covariance=np.zeros(36))
        twist = T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=vec(0.0, 0.0, 0.0), angular=vec(0.0, 0.0, 0.0)),
            covariance=np.zeros(36))
        messages.append(("/odom", Odometry.__msgtype__, t_ns,
                         Odometry(header=header(stamp, "odom"), child_frame_id=odom_child, pose=pose, twist=twist)))
    TFMessage, Stamped = T["tf2_msgs/msg/TFMessage"], T["geometry_msgs/msg/TransformStamped"]
    for tf_topic, rows in (("/tf", tf), ("/tf_static", tf_static)):
        for t_ns, stamp, parent, child, xyz, q in rows:
            tr = T["geometry_msgs/msg/Transform"](translation=vec(*xyz), rotation=quat(q))
            messages.append((tf_topic, TFMessage.__msgtype__, t_ns, TFMessage(
                transforms=[Stamped(header=header(stamp, parent), child_frame_id=child, transform=tr)])))
    String = T["std_msgs/msg/String"]
    for t_ns, text in strings:
        messages.append(("/chatter", String.__msgtype__, t_ns, String(data=text)))

    if ros2:
        from rosbags.rosbag2 import Writer
        writer = Writer(path, version=8)
    else:
        from rosbags.rosbag1 import Writer
        writer = Writer(path)
    with writer as w:
        conns = {}
        for t, msgtype, t_ns, msg in messages:
            if t not in conns:
                conns[t] = w.add_connection(t, msgtype, typestore=ts)
            w.write(conns[t], t_ns, serialize(msg, msgtype))
    if ros2 and not definitions:
        _strip_definitions(path)
    return path


def _strip_definitions(folder: Path) -> None:
    """A ROS 2 bag folder as rosbag2 wrote them before Iron: no message definitions, no type hashes."""
    for db in folder.glob("*.db3"):
        con = sqlite3.connect(db)
        con.execute("DELETE FROM message_definitions")
        con.commit()
        con.close()
    meta = folder / "metadata.yaml"
    meta.write_text(re.sub(r"type_description_hash: .*\n(\s+RIHS01_\w+\n)?", "type_description_hash: ''\n",
                           meta.read_text()))
