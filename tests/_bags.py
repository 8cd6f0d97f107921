"""Real ROS bags, written with rosbags' own writers, for the tests of the reader.

Written independently of ``sknhgp.data._rosbag``: the messages are built here from
the ROS message definitions (the quaternion of a heading phi about z is
(x, y, z, w) = (0, 0, sin(phi / 2), cos(phi / 2))).
"""

from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

FORMATS = ("ros1", "sqlite3", "mcap")
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_WITH_COVARIANCE = "geometry_msgs/msg/PoseWithCovarianceStamped"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"


class Messages:
    """Messages of one bag format (ROS 1 headers have a sequence number)."""

    def __init__(self, fmt):
        self.fmt = fmt
        self.store = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
        self.T = self.store.types

    def header(self, ns, frame="odom"):
        ns = int(ns)  # rosbags writes Python integers
        stamp = self.T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        extra = {"seq": 0} if self.fmt == "ros1" else {}
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame, **extra)

    def vector(self, x=0.0, y=0.0, z=0.0):
        return self.T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    def pose(self, x, y, heading, quaternion=None):
        if quaternion is None:
            quaternion = (0.0, 0.0, np.sin(heading / 2), np.cos(heading / 2))
        return self.T["geometry_msgs/msg/Pose"](
            position=self.T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=self.T["geometry_msgs/msg/Quaternion"](*map(float, quaternion)),
        )

    def twist(self, v, w):
        return self.T[TWIST](linear=self.vector(x=v), angular=self.vector(z=w))

    def pose_message(self, msgtype, ns, x, y, heading, quaternion=None):
        pose = self.pose(x, y, heading, quaternion)
        if msgtype == POSE_STAMPED:
            return self.T[msgtype](header=self.header(ns), pose=pose)
        covariant = self.T["geometry_msgs/msg/PoseWithCovariance"](pose, np.zeros(36))
        if msgtype == POSE_WITH_COVARIANCE:
            return self.T[msgtype](header=self.header(ns), pose=covariant)
        twist = self.T["geometry_msgs/msg/TwistWithCovariance"](self.twist(0.0, 0.0), np.zeros(36))
        return self.T[ODOMETRY](self.header(ns), "base_link", covariant, twist)

    def command_message(self, msgtype, ns, v, w):
        if msgtype == TWIST:
            return self.twist(v, w)
        return self.T[TWIST_STAMPED](header=self.header(ns, "base_link"), twist=self.twist(v, w))

    def serialize(self, message, msgtype):
        if self.fmt == "ros1":
            return self.store.serialize_ros1(message, msgtype)
        return self.store.serialize_cdr(message, msgtype)


def write_bag(directory, fmt, topics, name="log"):
    """A bag of ``fmt`` in ``directory``; ``topics`` maps a topic name to
    (msgtype, [(receive time in ns, message), ...]). Returns its path."""
    messages = Messages(fmt)
    if fmt == "ros1":
        path, writer = Path(directory) / f"{name}.bag", Writer1(Path(directory) / f"{name}.bag")
    else:
        storage = StoragePlugin.SQLITE3 if fmt == "sqlite3" else StoragePlugin.MCAP
        path = Path(directory) / name
        writer = Writer2(path, version=9, storage_plugin=storage)
    with writer:
        records = []
        for topic, (msgtype, stamped) in topics.items():
            connection = writer.add_connection(topic, msgtype, typestore=messages.store)
            records += [(ns, connection, messages.serialize(m, msgtype)) for ns, m in stamped]
        for ns, connection, data in sorted(records, key=lambda r: r[0]):
            writer.write(connection, int(ns), data)
    return path


def robot_topics(fmt, t_ns, q, command_ns, u, pose_type=ODOMETRY, command_type=TWIST, latency=0):
    """The topics of one robot: poses q at t_ns, commands u at command_ns, each
    received ``latency`` ns after its stamp."""
    messages = Messages(fmt)
    poses = [
        (ns + latency, messages.pose_message(pose_type, ns, x, y, phi))
        for ns, (x, y, phi) in zip(t_ns, q)
    ]
    commands = [
        (ns + latency, messages.command_message(command_type, ns, v, w))
        for ns, (v, w) in zip(command_ns, u)
    ]
    return {"/odom": (pose_type, poses), "/cmd_vel": (command_type, commands)}
