"""Poses and velocity commands out of ROS 1 and ROS 2 bags, as (q, u, t).

Built on ``rosbags`` (pure Python; ``pip install sknhgp[ros]``), imported
only when a bag is read, so that ``import sknhgp`` does not need it. One
reader serves the three formats: ROS 1 ``.bag`` files and ROS 2 bag
directories in SQLite or MCAP storage.
"""

from operator import attrgetter
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from .._core._typing import Array

__all__ = ["read_rosbag"]

# message type -> where its pose (position and orientation) is
POSE_TYPES = {
    "nav_msgs/Odometry": "pose.pose",
    "geometry_msgs/PoseStamped": "pose",
    "geometry_msgs/PoseWithCovarianceStamped": "pose.pose",
}
# message type -> where its twist (linear and angular velocity) is
COMMAND_TYPES = {"geometry_msgs/Twist": None, "geometry_msgs/TwistStamped": "twist"}
TWIST_FIELDS = tuple(f"{part}.{axis}" for part in ("linear", "angular") for axis in "xyz")


def _rosbags():
    """rosbags' reader and the type store of bags without message definitions."""
    try:
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.typesys import Stores, get_typestore
    except ImportError as error:
        raise ImportError(
            "reading ROS bags needs the rosbags package: pip install sknhgp[ros] "
            "(or pip install rosbags)"
        ) from error
    # ROS 1 bags always carry their message definitions; ROS 2 bags older than
    # format 8 do not, and these types are the same in every ROS 2 release
    return AnyReader, AnyReaderError, get_typestore(Stores.ROS2_HUMBLE)


def _short(msgtype: str | None) -> str:
    """'nav_msgs/msg/Odometry' (ROS 2 and rosbags' spelling) as 'nav_msgs/Odometry'."""
    return "several types" if msgtype is None else msgtype.replace("/msg/", "/")


def _listing(topics: dict[str, Any]) -> str:
    if not topics:
        return "the bag has no topics"
    return "the bag's topics: " + ", ".join(
        f"{name} ({_short(info.msgtype)}, {info.msgcount} messages)"
        for name, info in sorted(topics.items())
    )


def _choose(topics: dict[str, Any], topic: str | None, types: dict, argument: str) -> str:
    """The topic to read: the one named, checked, or the only one of the types."""
    wanted = " or ".join(types)
    if topic is None:
        candidates = sorted(name for name, info in topics.items() if _short(info.msgtype) in types)
        if len(candidates) == 1:
            return candidates[0]
        if not candidates:
            raise ValueError(f"the bag has no topic of type {wanted}; {_listing(topics)}")
        raise ValueError(
            f"the bag has several topics of type {wanted} (several robots or sources?): "
            f"{', '.join(candidates)}; name the one to read with {argument}='{candidates[0]}'"
        )
    if topic not in topics:
        raise ValueError(f"{argument}={topic!r} is not a topic of the bag; {_listing(topics)}")
    found = _short(topics[topic].msgtype)
    if found not in types:
        raise ValueError(
            f"{argument}={topic!r} is of type {found}, not {wanted}; {_listing(topics)}"
        )
    return topic


def _read(reader: Any, topic: str, stamps: str) -> tuple[Array, list]:
    """Time stamps (int nanoseconds) and messages of one topic, in the bag's order."""
    connections = [c for c in reader.connections if c.topic == topic]
    publishers = {str(c.ext.callerid) for c in connections if getattr(c.ext, "callerid", None)}
    if len(publishers) > 1:
        raise ValueError(
            f"topic {topic!r} has {len(publishers)} publishers ({', '.join(sorted(publishers))}): "
            "their messages would be read as one robot's; record or filter one source"
        )
    times, messages = [], []
    for connection, received, raw in reader.messages(connections=connections):
        message = reader.deserialize(raw, connection.msgtype)
        header = getattr(message, "header", None)
        if stamps == "header" and header is not None:
            times.append(header.stamp.sec * 1_000_000_000 + header.stamp.nanosec)
        else:
            times.append(received)
        messages.append(message)
    if not messages:
        raise ValueError(f"topic {topic!r} has no messages")
    return np.array(times, dtype=np.int64), messages


def _check_stamps(times: Array, topic: str, stamps: str, has_header: bool) -> None:
    steps = np.diff(times)
    if np.all(steps > 0):
        return
    k = int(np.flatnonzero(steps <= 0)[0]) + 1
    used = "header stamps" if stamps == "header" and has_header else "receive times"
    if used == "receive times":
        hint = "sort the messages and drop repeated ones"
    elif times[k] == 0 or times[k - 1] == 0:
        hint = "unset header stamps are 0: read the receive times with stamps='receive'"
    else:
        hint = (
            "a clock that jumped, or several sources? stamps='receive' reads the "
            "recorder's clock instead; a message received late is not sorted into place "
            "either, as a jump would scramble the trajectory: reorder the bag by header "
            "stamp if that is what happened"
        )
    raise ValueError(
        f"the {used} of {topic!r} are not strictly increasing: message {k} at "
        f"{times[k]} ns follows message {k - 1} at {times[k - 1]} ns ({hint})"
    )


def _check_finite(values: Array, times: Array, topic: str, what: str) -> None:
    bad = np.flatnonzero(~np.all(np.isfinite(values), axis=1))
    if bad.size:
        raise ValueError(
            f"{topic!r} has NaN or inf {what} in {bad.size} of {len(values)} messages "
            f"(first: message {bad[0]}, at {times[bad[0]]} ns); drop or interpolate them"
        )


def _check_frames(messages: list, topic: str) -> None:
    """One frame for every pose of the topic (and one body, for odometry): poses in
    several frames are several sources, e.g. two robots' odometry on one topic."""
    frames = {(m.header.frame_id, getattr(m, "child_frame_id", None)): None for m in messages}
    if len(frames) > 1:
        listed = ", ".join(
            repr(frame) if child is None else f"{frame!r} -> {child!r}" for frame, child in frames
        )
        raise ValueError(
            f"the poses of {topic!r} are in {len(frames)} frames ({listed}): their messages "
            "would be read as one robot's trajectory; record or filter one source"
        )


def _planar_poses(messages: list, path: str, topic: str, times: Array) -> Array:
    """(x, y, heading) of each pose, the heading from the quaternion, unwrapped."""
    poses = [attrgetter(path)(m) for m in messages]
    position = np.array([(p.position.x, p.position.y) for p in poses], dtype=float)
    x, y, z, w = np.array(
        [(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w) for p in poses],
        dtype=float,
    ).T
    _check_finite(np.c_[position, x, y, z, w], times, topic, "poses")
    largest = np.max(np.abs([x, y, z, w]), axis=0)
    zero = np.flatnonzero(largest == 0)
    if zero.size:
        raise ValueError(
            f"{topic!r} has an all-zero orientation quaternion (heading undefined) in "
            f"{zero.size} messages (first: message {zero[0]}, at {times[zero[0]]} ns)"
        )
    # the yaw of the rotation; this form needs no unit quaternion, and the
    # quaternion over its largest component neither overflows nor underflows
    x, y, z, w = (part / largest for part in (x, y, z, w))
    heading = np.arctan2(2 * (w * z + x * y), w * w + x * x - y * y - z * z)
    return np.c_[position, np.unwrap(heading)]


def _commands(messages: list, path: str | None, fields: tuple, topic: str, times: Array) -> Array:
    twists = [m if path is None else attrgetter(path)(m) for m in messages]
    values = np.array([[attrgetter(f)(t) for f in fields] for t in twists], dtype=float)
    _check_finite(values, times, topic, "commands")
    return values


def _held(
    pose_times: Array, command_times: Array, pose_topic: str, command_topic: str
) -> np.ndarray:
    """For each pose, the last command at or before it (zero-order hold), -1 if none."""
    latest = np.searchsorted(command_times, pose_times, side="right") - 1
    if np.all(latest < 0):
        raise ValueError(
            f"every pose of {pose_topic!r} (up to {pose_times[-1]} ns) precedes the first "
            f"command of {command_topic!r} (at {command_times[0]} ns): are both topics "
            "stamped on one clock? Try stamps='receive'"
        )
    if len(command_times) > 1 and command_times[-1] < pose_times[0]:
        # every pose would hold the last command: the others are lost
        raise ValueError(
            f"every command of {command_topic!r} (up to {command_times[-1]} ns) precedes "
            f"the first pose of {pose_topic!r} (at {pose_times[0]} ns), so every pose "
            "would hold the last one: are both topics stamped on one clock? Try "
            "stamps='receive'"
        )
    return latest


def _check_options(stamps: Any, command_fields: Any) -> tuple:
    if stamps not in ("header", "receive"):
        raise ValueError(f"stamps must be 'header' or 'receive'; got {stamps!r}")
    if isinstance(command_fields, str):
        fields = (command_fields,)
    else:
        try:
            fields = tuple(command_fields)
        except TypeError:
            raise TypeError(
                "command_fields must be a sequence of twist components such as "
                f"('linear.x', 'angular.z'); got {command_fields!r}"
            ) from None
    if not fields or any(f not in TWIST_FIELDS for f in fields):
        raise ValueError(
            f"command_fields must be a non-empty sequence of {', '.join(TWIST_FIELDS)}; "
            f"got {command_fields!r}"
        )
    return fields


def read_rosbag(
    path: str | PathLike,
    pose_topic: str | None = None,
    command_topic: str | None = None,
    *,
    stamps: str = "header",
    command_fields: Any = ("linear.x", "angular.z"),
) -> tuple[Array, Array, Array]:
    """The planar poses of a robot and the commands it applied, from a ROS bag.

    Reads ROS 1 bags (a ``.bag`` file) and ROS 2 bags (a directory, SQLite or
    MCAP storage) with ``rosbags`` (``pip install sknhgp[ros]``). Poses come
    from ``nav_msgs/Odometry``, ``geometry_msgs/PoseStamped`` or
    ``geometry_msgs/PoseWithCovarianceStamped``: the position (x, y) and the
    heading, the yaw of the orientation quaternion, unwrapped (continuous;
    it assumes the heading turns by less than pi between two poses).
    Commands come from ``geometry_msgs/Twist`` or ``TwistStamped`` (such as
    ``cmd_vel``) and are held onto the pose times as a robot applies them: at
    each pose, the last command stamped at or before it (a zero-order hold).
    Poses before the first command are dropped (their command is unknown);
    the last command is held to the end of the log.

    Parameters
    ----------
    path : str or path-like
        A ROS 1 ``.bag`` file, or a ROS 2 bag directory (with its
        ``metadata.yaml``).
    pose_topic, command_topic : str, default=None
        The topics to read. ``None`` picks the bag's only topic of a pose
        (command) type; a bag with several (several robots, or odometry and
        a localisation) must name one, and the error lists the candidates.
    stamps : {'header', 'receive'}, default='header'
        Which time stamps the messages (each topic's must increase strictly)
        and aligns the commands to the poses. ``'header'``: the
        ``header.stamp`` of messages that have one (the time the pose was
        measured or the command issued), the receive time for plain
        ``Twist``, which has no header. ``'receive'``: the time the recorder
        received each message, for every topic (one clock for all; use it
        when header stamps are unset or come from another clock).
    command_fields : sequence of str, default=('linear.x', 'angular.z')
        The components of the twist that are the inputs u, in order, among
        ``linear.x``, ``linear.y``, ``linear.z``, ``angular.x``, ``angular.y``,
        ``angular.z``. The default is a unicycle's (speed, turn rate); an
        omnidirectional base uses ``('linear.x', 'linear.y', 'angular.z')``.

    Returns
    -------
    q : ndarray of shape (n_times, 3)
        The poses (x, y, heading), heading unwrapped.
    u : ndarray of shape (n_times, len(command_fields))
        The command applied at each pose.
    t : ndarray of shape (n_times,)
        The pose times in seconds since the first pose kept, strictly
        increasing; computed from integer nanoseconds, so exact to 1 ns.

    Raises
    ------
    ValueError
        If the bag cannot be read, has no messages, lacks the topic (or has
        another type there, or several candidates), or if a topic's stamps
        are not strictly increasing, a pose or command is NaN or inf, an
        orientation quaternion is zero, the pose topic has several publishers or frames
        (several sources on one topic), or every pose precedes every command, or every
        command (more than one) precedes every pose: the clocks of the topics disagree.
        The message lists the bag's topics and types.
    ImportError
        If ``rosbags`` is not installed.

    See Also
    --------
    training_pairs_from_rosbag : the training pairs (X, y) of a bag in one call.
    velocities_from_positions : the velocities of (t, q).

    Examples
    --------
    A ROS 2 bag (MCAP storage) written with ``rosbags``: poses at 20 Hz of a
    robot turning in place, a command every 0.1 s.

    >>> import tempfile
    >>> from pathlib import Path
    >>> import numpy as np
    >>> from rosbags.rosbag2 import StoragePlugin, Writer
    >>> from rosbags.typesys import Stores, get_typestore
    >>> from sknhgp.data import read_rosbag
    >>> store = get_typestore(Stores.ROS2_HUMBLE)
    >>> T = store.types
    >>> def pose(ns, heading):
    ...     stamp = T["builtin_interfaces/msg/Time"](ns // 10**9, ns % 10**9)
    ...     where = T["geometry_msgs/msg/Pose"](
    ...         T["geometry_msgs/msg/Point"](1.0, 2.0, 0.0),
    ...         T["geometry_msgs/msg/Quaternion"](0.0, 0.0, np.sin(heading / 2), np.cos(heading / 2)),
    ...     )
    ...     return T["geometry_msgs/msg/PoseStamped"](T["std_msgs/msg/Header"](stamp, "map"), where)
    >>> def turn(rate):
    ...     vector = T["geometry_msgs/msg/Vector3"]
    ...     return T["geometry_msgs/msg/Twist"](vector(0.0, 0.0, 0.0), vector(0.0, 0.0, rate))
    >>> bag = Path(tempfile.mkdtemp()) / "turning"
    >>> with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
    ...     poses = writer.add_connection("/pose", "geometry_msgs/msg/PoseStamped", typestore=store)
    ...     cmd = writer.add_connection("/cmd_vel", "geometry_msgs/msg/Twist", typestore=store)
    ...     for k in range(40):  # 2 s at 2 rad/s: the heading passes pi
    ...         ns = 50_000_000 * k
    ...         if k % 2 == 0:
    ...             writer.write(cmd, ns, store.serialize_cdr(turn(2.0), cmd.msgtype))
    ...         writer.write(poses, ns, store.serialize_cdr(pose(ns, 2.0 * ns / 1e9), poses.msgtype))
    >>> q, u, t = read_rosbag(bag)
    >>> q.shape, u.shape, float(t[-1])
    ((40, 3), (40, 2), 1.95)
    >>> bool(np.allclose(q[:, 2], 2.0 * t)), bool(np.all(u == [0.0, 2.0]))  # unwrapped
    (True, True)
    """
    fields = _check_options(stamps, command_fields)
    AnyReader, AnyReaderError, default_types = _rosbags()
    if not isinstance(path, str | PathLike):
        raise TypeError(f"path must be a str or path-like (a ROS bag); got {path!r}")
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"path {str(path)!r} does not exist (a ROS bag file or directory)")
    try:
        with AnyReader([path], default_typestore=default_types) as reader:
            topics = reader.topics
            if reader.message_count == 0:
                raise ValueError(f"the bag {str(path)!r} holds no messages; {_listing(topics)}")
            pose_topic = _choose(topics, pose_topic, POSE_TYPES, "pose_topic")
            command_topic = _choose(topics, command_topic, COMMAND_TYPES, "command_topic")
            pose_times, poses = _read(reader, pose_topic, stamps)
            command_times, commands = _read(reader, command_topic, stamps)
    except (AnyReaderError, FileNotFoundError) as error:
        # a directory without metadata.yaml is not a ROS 2 bag: rosbags says FileNotFoundError
        raise ValueError(f"rosbags cannot read {str(path)!r} as a ROS bag: {error}") from error
    pose_type = _short(topics[pose_topic].msgtype)
    command_type = _short(topics[command_topic].msgtype)
    _check_stamps(pose_times, pose_topic, stamps, True)
    _check_stamps(command_times, command_topic, stamps, command_type.endswith("Stamped"))
    _check_frames(poses, pose_topic)
    q = _planar_poses(poses, POSE_TYPES[pose_type], pose_topic, pose_times)
    u = _commands(commands, COMMAND_TYPES[command_type], fields, command_topic, command_times)
    latest = _held(pose_times, command_times, pose_topic, command_topic)
    kept = latest >= 0
    # the heading is unwrapped over the whole log, then the leading poses dropped
    q, u, times = q[kept], u[latest[kept]], pose_times[kept]
    return q, u, (times - times[0]) / 1e9
