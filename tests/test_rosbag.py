"""Reading ROS 1 and ROS 2 bags (SQLite, MCAP): real bags written by rosbags' own
writers from a simulated commanded robot, read back. No mocks."""

import subprocess
import sys
import tempfile
import warnings
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

# its module-scoped fixture is computed once: the whole module on one xdist worker
pytestmark = pytest.mark.xdist_group("test_rosbag")

pytest.importorskip("rosbags")

from _bags import (  # noqa: E402
    FORMATS,
    ODOMETRY,
    POSE_STAMPED,
    POSE_WITH_COVARIANCE,
    TWIST,
    TWIST_STAMPED,
    Messages,
    robot_topics,
    write_bag,
)
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402

from sknhgp import NonholonomicGPRegressor, rollout  # noqa: E402
from sknhgp.data import (  # noqa: E402
    command_rates,
    read_rosbag,
    training_pairs_from_rosbag,
    velocities_from_positions,
)
from sknhgp.kernels import ActiveDims, circle_kernel, control_affine_kernel  # noqa: E402
from sknhgp.systems import CommandedUnicycle  # noqa: E402

START_NS = 1_700_000_000_123_456_789  # an absolute ROS time: poses are stamped in it
POSE_NS = 50_000_000  # poses at 20 Hz
PER_COMMAND = 2  # a command every second pose: 10 Hz, held in between
N_COMMANDS = 60
ROBOT = CommandedUnicycle()


def drive(start, random_state):
    """The robot under commands held for 0.1 s each: its states at the pose times
    (one more than 2 per command: the last pose follows the last command)."""
    u = ROBOT.commands(np.arange(N_COMMANDS) * 0.1, random_state=random_state)
    states = [np.asarray(start, dtype=float)]
    segment = np.linspace(0.0, 0.1, PER_COMMAND + 1)
    for command in u:
        held = np.tile(command, (PER_COMMAND + 1, 1))
        states.extend(rollout(ROBOT.field, states[-1], segment, control=held)[1:])
    q = np.array(states)
    t_ns = START_NS + POSE_NS * np.arange(len(q))
    return t_ns, q, t_ns[::PER_COMMAND][:N_COMMANDS], u


@pytest.fixture(scope="module")
def log():
    # starts near -pi, so that the heading leaves (-pi, pi] on the way
    t_ns, q, command_ns, u = drive((0.3, -0.2, -2.8), random_state=1)
    assert np.abs(q[:, 2]).max() > np.pi + 0.3
    return t_ns, q, command_ns, u


def held_by_hand(pose_ns, command_ns, u):
    """The command applied at each pose: the last one stamped at or before it."""
    rows, kept = [], []
    for k, ns in enumerate(pose_ns):
        earlier = [j for j, c in enumerate(command_ns) if c <= ns]
        if earlier:
            rows.append(u[earlier[-1]])
            kept.append(k)
    return np.array(rows), np.array(kept)


def bag_of(tmp_path, fmt, log, **options):
    return write_bag(tmp_path, fmt, robot_topics(fmt, *log, **options))


# --- round trips ------------------------------------------------------------


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("pose_type", [ODOMETRY, POSE_STAMPED, POSE_WITH_COVARIANCE])
def test_poses_commands_and_times_round_trip(tmp_path, fmt, pose_type, log):
    t_ns, q_true, command_ns, u_true = log
    q, u, t = read_rosbag(bag_of(tmp_path, fmt, log, pose_type=pose_type))
    assert q.shape == q_true.shape and u.shape == (len(q_true), 2)
    np.testing.assert_array_equal(q[:, :2], q_true[:, :2])  # float64 in, float64 out
    # the heading through sin and cos of its half: a few ulp of |phi| < 5
    np.testing.assert_allclose(q[:, 2], q_true[:, 2], rtol=0, atol=1e-14)
    # commands are held: pose k applies command k // 2 (the last one to the end)
    expected = u_true[np.minimum(np.arange(len(q_true)) // PER_COMMAND, N_COMMANDS - 1)]
    np.testing.assert_array_equal(u, expected)
    np.testing.assert_array_equal(t, (t_ns - t_ns[0]) / 1e9)


@pytest.mark.parametrize("fmt", FORMATS)
def test_stamped_commands_round_trip(tmp_path, fmt, log):
    _, q_true, _, u_true = log
    q, u, _ = read_rosbag(bag_of(tmp_path, fmt, log, command_type=TWIST_STAMPED))
    np.testing.assert_array_equal(q[:, :2], q_true[:, :2])
    expected = u_true[np.minimum(np.arange(len(q_true)) // PER_COMMAND, N_COMMANDS - 1)]
    np.testing.assert_array_equal(u, expected)


@pytest.mark.parametrize("fmt", FORMATS)
def test_a_model_learned_from_the_bag_is_the_model_learned_from_the_arrays(tmp_path, fmt, log):
    """The bag's training pairs are the arrays' pairs: the log read back is the
    log written to rounding (the round-trip tests), and from it the pairs are
    velocities_from_positions' to the last bit. (The pairs of the written
    arrays themselves agree only to about 1e-9: the spline's smoothing weight
    is a minimum that scipy's scalar search finds to its tolerance, and
    rounding in the input moves it.)"""
    t_ns, q_true, command_ns, u_true = log
    bag = bag_of(tmp_path, fmt, log)
    X_bag, y_bag = training_pairs_from_rosbag(bag, trim=3)
    q_read, u_read, t_read = read_rosbag(bag)
    np.testing.assert_allclose(q_read[:, :2], q_true[:, :2], rtol=0, atol=1e-12)
    u_held = u_true[np.minimum(np.arange(len(q_true)) // PER_COMMAND, N_COMMANDS - 1)]
    np.testing.assert_array_equal(u_read, u_held)
    q_hat, velocity, _ = velocities_from_positions(t_read, q_read, angles=[2], trim=3)
    X, y = np.hstack([q_hat, u_read[3:-3]]), velocity
    np.testing.assert_array_equal(X_bag, X)
    np.testing.assert_array_equal(y_bag, y)
    X_rates, _ = training_pairs_from_rosbag(bag, trim=3, rates=True)
    np.testing.assert_array_equal(X_rates[:, :5], X)
    np.testing.assert_array_equal(X_rates[:, 5:], command_rates(t_read, u_read)[3:-3])
    state_kernel = C(1.0) * ActiveDims(RBF([1.0, 1.0]), [0, 1]) * circle_kernel(2)
    kernel = control_affine_kernel(state_kernel, [3, 4]) + WhiteKernel(1e-4)
    fitted = [
        NonholonomicGPRegressor(kernel, constraint=ROBOT.constraint, optimizer=None).fit(*data)
        for data in ((X_bag, y_bag), (X, y))
    ]
    X_test = X[::7] + 0.05
    mean_bag, std_bag = fitted[0].predict(X_test, return_std=True)
    mean, std = fitted[1].predict(X_test, return_std=True)
    # inputs equal to rounding, a Gram of condition below 1e5: equal to 1e-9
    np.testing.assert_allclose(mean_bag, mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(std_bag, std, rtol=1e-9, atol=1e-12)
    assert fitted[0].log_marginal_likelihood_value_ == pytest.approx(
        fitted[1].log_marginal_likelihood_value_, rel=1e-9
    )


@pytest.mark.slow
def test_a_fitted_model_learns_the_robot_from_its_bag(tmp_path, log):
    """The bag's pairs, with hyperparameters learned, predict the true field."""
    X, y = training_pairs_from_rosbag(bag_of(tmp_path, "mcap", log), trim=5)
    state_kernel = C(1.0) * ActiveDims(RBF([1.0, 1.0]), [0, 1]) * circle_kernel(2)
    kernel = control_affine_kernel(state_kernel, [3, 4]) + WhiteKernel(1e-4)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "The optimal value found", ConvergenceWarning)
        gp = NonholonomicGPRegressor(kernel, constraint=ROBOT.constraint).fit(X[::2], y[::2])
    error = np.linalg.norm(gp.predict(X[1::2]) - ROBOT.field(X[1::2]), axis=1).mean()
    speed = np.linalg.norm(ROBOT.field(X[1::2]), axis=1).mean()
    assert error < 0.05 * speed


# --- time stamps ------------------------------------------------------------

LATE = 70_000_000  # commands received 70 ms after they were stamped (1.4 pose periods)


@pytest.mark.parametrize("fmt", FORMATS)
def test_header_stamps_or_receive_times(tmp_path, fmt, log):
    """TwistStamped commands received late: 'header' holds command j from pose 2j on,
    'receive' from pose 2j + 2 on (and drops the two poses before the first)."""
    t_ns, q_true, command_ns, u_true = log
    topics = robot_topics(fmt, *log, command_type=TWIST_STAMPED)
    messages = Messages(fmt)
    topics["/cmd_vel"] = (
        TWIST_STAMPED,
        [
            (ns + LATE, messages.command_message(TWIST_STAMPED, ns, v, w))
            for ns, (v, w) in zip(command_ns, u_true)
        ],
    )
    bag = write_bag(tmp_path, fmt, topics)
    _, u_header, _ = read_rosbag(bag)
    q, u_receive, t = read_rosbag(bag, stamps="receive")
    k = np.arange(len(q_true))
    np.testing.assert_array_equal(u_header, u_true[np.minimum(k // 2, N_COMMANDS - 1)])
    assert q.shape == (len(q_true) - 2, 3)
    np.testing.assert_array_equal(q[:, :2], q_true[2:, :2])
    np.testing.assert_array_equal(u_receive, u_true[np.minimum((k[2:] - 2) // 2, N_COMMANDS - 1)])
    np.testing.assert_array_equal(t, (t_ns[2:] - t_ns[2]) / 1e9)


def test_plain_twist_uses_the_receive_time(tmp_path, log):
    """Twist has no header: its receive time orders it, whatever ``stamps`` says."""
    t_ns, q_true, command_ns, u_true = log
    topics = robot_topics("mcap", *log)
    messages = Messages("mcap")
    topics["/cmd_vel"] = (
        TWIST,
        [(ns + LATE, messages.twist(v, w)) for ns, (v, w) in zip(command_ns, u_true)],
    )
    _, u, _ = read_rosbag(write_bag(tmp_path, "mcap", topics), stamps="header")
    k = np.arange(2, len(q_true))
    np.testing.assert_array_equal(u, u_true[np.minimum((k - 2) // 2, N_COMMANDS - 1)])


@given(
    pose_steps=st.lists(st.integers(1, 10**8), min_size=2, max_size=30),
    command_steps=st.lists(st.integers(1, 10**8), min_size=1, max_size=30),
    offset=st.integers(-(10**9), 10**9),
)
def test_the_command_at_each_pose_is_the_last_one_stamped_before(pose_steps, command_steps, offset):
    pose_ns = START_NS + np.cumsum(pose_steps)
    command_ns = START_NS + offset + np.cumsum(command_steps)
    q = np.c_[np.arange(len(pose_ns)), np.zeros((len(pose_ns), 2))].astype(float)
    u = np.c_[np.arange(len(command_ns)), -np.arange(len(command_ns))].astype(float)
    expected, kept = held_by_hand(pose_ns, command_ns, u)
    with tempfile.TemporaryDirectory() as directory:
        topics = robot_topics("mcap", pose_ns, q, command_ns, u, command_type=TWIST_STAMPED)
        bag = write_bag(directory, "mcap", topics)
        if kept.size == 0:
            with pytest.raises(ValueError, match="precedes the first command"):
                read_rosbag(bag)
            return
        if len(command_ns) > 1 and command_ns[-1] < pose_ns[0]:  # all held the last one
            with pytest.raises(ValueError, match="precedes the first pose"):
                read_rosbag(bag)
            return
        q_read, u_read, t = read_rosbag(bag)
    np.testing.assert_array_equal(q_read, q[kept])
    np.testing.assert_array_equal(u_read, expected)
    np.testing.assert_array_equal(t, (pose_ns[kept] - pose_ns[kept[0]]) / 1e9)


# --- headings ---------------------------------------------------------------


def single_pose_bag(tmp_path, quaternion):
    messages = Messages("mcap")
    poses = [
        (ns, messages.pose_message(POSE_STAMPED, ns, 0.0, 0.0, 0.0, quaternion))
        for ns in (0, POSE_NS)
    ]
    commands = [(0, messages.twist(0.0, 0.0))]
    return write_bag(tmp_path, "mcap", {"/pose": (POSE_STAMPED, poses), "/cmd": (TWIST, commands)})


@pytest.mark.parametrize(
    "yaw, pitch, roll, scale",
    [(np.pi / 2, 0.0, 0.0, 1.0), (0.7, 0.2, -0.1, 1.0), (-2.5, -0.3, 0.4, 3.0), (3.0, 0, 0, 1e-3)]
    + [(-1.2, 0.1, 0.2, scale) for scale in (1e-170, 1e-160, 1e160)],  # squares under/overflow
)
def test_the_heading_is_the_yaw_of_the_quaternion(tmp_path, yaw, pitch, roll, scale):
    """scipy's intrinsic z-y'-x'' rotation: its first angle is the heading, and a
    quaternion need not be a unit one."""
    quaternion = scale * Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()  # x, y, z, w
    q, _, _ = read_rosbag(single_pose_bag(tmp_path, quaternion))
    np.testing.assert_allclose(q[:, 2], yaw, rtol=0, atol=1e-14)


def test_a_zero_quaternion_is_refused(tmp_path):
    with pytest.raises(ValueError, match="all-zero orientation quaternion .* message 0"):
        read_rosbag(single_pose_bag(tmp_path, (0.0, 0.0, 0.0, 0.0)))


# --- errors -----------------------------------------------------------------


@pytest.fixture
def mcap_bag(tmp_path, log):
    return bag_of(tmp_path, "mcap", log)


def test_a_missing_topic_lists_the_topics_and_types(mcap_bag):
    listing = r"/cmd_vel \(geometry_msgs/Twist, 60 messages\), /odom \(nav_msgs/Odometry, 121"
    with pytest.raises(ValueError, match=r"pose_topic='/robot1/odom' is not a topic.*" + listing):
        read_rosbag(mcap_bag, pose_topic="/robot1/odom")
    with pytest.raises(ValueError, match=r"command_topic='/cmd' is not a topic.*" + listing):
        read_rosbag(mcap_bag, command_topic="/cmd")


def test_a_topic_of_another_type_is_refused(mcap_bag):
    with pytest.raises(
        ValueError,
        match=r"pose_topic='/cmd_vel' is of type geometry_msgs/Twist, not nav_msgs/Odometry "
        r"or geometry_msgs/PoseStamped or geometry_msgs/PoseWithCovarianceStamped; the bag's",
    ):
        read_rosbag(mcap_bag, pose_topic="/cmd_vel")
    with pytest.raises(ValueError, match="command_topic='/odom' is of type nav_msgs/Odometry"):
        read_rosbag(mcap_bag, command_topic="/odom")


@pytest.mark.parametrize("fmt", FORMATS)
def test_an_empty_bag_is_refused(tmp_path, fmt):
    with pytest.raises(ValueError, match="holds no messages; the bag has no topics"):
        read_rosbag(write_bag(tmp_path, fmt, {}, name="none"))
    silent = {"/odom": (ODOMETRY, []), "/cmd_vel": (TWIST, [])}
    with pytest.raises(ValueError, match=r"holds no messages.*/odom \(nav_msgs/Odometry, 0"):
        read_rosbag(write_bag(tmp_path, fmt, silent, name="silent"))


def test_a_topic_without_messages_is_refused(tmp_path, log):
    topics = robot_topics("mcap", *log)
    topics["/cmd_vel"] = (TWIST, [])
    with pytest.raises(ValueError, match="topic '/cmd_vel' has no messages"):
        read_rosbag(write_bag(tmp_path, "mcap", topics))


def test_a_bag_without_commands_names_what_it_needs(tmp_path, log):
    topics = robot_topics("mcap", *log)
    del topics["/cmd_vel"]
    with pytest.raises(
        ValueError,
        match=r"no topic of type geometry_msgs/Twist or geometry_msgs/TwistStamped; "
        r"the bag's topics: /odom \(nav_msgs/Odometry",
    ):
        read_rosbag(write_bag(tmp_path, "mcap", topics))


@pytest.mark.parametrize("fmt", FORMATS)
def test_several_robots_must_be_named(tmp_path, fmt, log):
    other = drive((1.0, 1.0, -1.0), random_state=1)
    topics = {}
    for name, robot in (("robot1", log), ("robot2", other)):
        for topic, content in robot_topics(fmt, *robot).items():
            topics[f"/{name}{topic}"] = content
    bag = write_bag(tmp_path, fmt, topics)
    with pytest.raises(
        ValueError,
        match=r"several topics of type nav_msgs/Odometry.*: /robot1/odom, /robot2/odom; "
        r"name the one to read with pose_topic='/robot1/odom'",
    ):
        read_rosbag(bag)
    with pytest.raises(ValueError, match=r"/robot1/cmd_vel, /robot2/cmd_vel; .*command_topic="):
        read_rosbag(bag, pose_topic="/robot2/odom")
    q, u, _ = read_rosbag(bag, "/robot2/odom", "/robot2/cmd_vel")
    np.testing.assert_array_equal(q[:, :2], other[1][:, :2])
    np.testing.assert_array_equal(u[:-1:2], other[3])


def test_non_monotone_header_stamps_are_refused(tmp_path, log):
    t_ns, q, command_ns, u = log
    shuffled = t_ns.copy()
    shuffled[[5, 6]] = shuffled[[6, 5]]  # stamped out of order, received in order
    topics = robot_topics("sqlite3", shuffled, q, command_ns, u)
    messages = Messages("sqlite3")
    topics["/odom"] = (
        ODOMETRY,
        [
            (received, messages.pose_message(ODOMETRY, stamp, *pose))
            for received, stamp, pose in zip(t_ns, shuffled, q)
        ],
    )
    bag = write_bag(tmp_path, "sqlite3", topics)
    with pytest.raises(
        ValueError,
        match=rf"header stamps of '/odom' are not strictly increasing: message 6 at "
        rf"{t_ns[5]} ns follows message 5 at {t_ns[6]} ns \(a clock that jumped, or several "
        r"sources\? stamps='receive'",
    ):
        read_rosbag(bag)
    q_read, _, _ = read_rosbag(bag, stamps="receive")  # the receive times are in order
    np.testing.assert_array_equal(q_read[:, :2], q[:, :2])


def test_unset_command_stamps_are_refused_and_receive_times_read(tmp_path, log):
    t_ns, q, command_ns, u = log
    messages = Messages("ros1")
    topics = robot_topics("ros1", *log)
    topics["/cmd_vel"] = (
        TWIST_STAMPED,
        [
            (ns, messages.command_message(TWIST_STAMPED, 0, v, w))
            for ns, (v, w) in zip(command_ns, u)
        ],
    )
    bag = write_bag(tmp_path, "ros1", topics)
    with pytest.raises(ValueError, match=r"header stamps of '/cmd_vel' .* message 1 at 0 ns"):
        read_rosbag(bag)
    _, u_read, _ = read_rosbag(bag, stamps="receive")
    np.testing.assert_array_equal(u_read[:-1:2], u)


@pytest.mark.parametrize("column", [0, 1, 2])
def test_nan_poses_are_refused(tmp_path, log, column):
    t_ns, q, command_ns, u = log
    q = q.copy()
    q[7, column] = np.nan
    with pytest.raises(ValueError, match=r"'/odom' has NaN or inf poses in 1 of 121 .*message 7"):
        read_rosbag(bag_of(tmp_path, "mcap", (t_ns, q, command_ns, u)))


def test_nan_commands_are_refused(tmp_path, log):
    t_ns, q, command_ns, u = log
    u = u.copy()
    u[[3, 9], 1] = np.inf
    with pytest.raises(ValueError, match=r"'/cmd_vel' has NaN or inf commands in 2 of 60 .*3"):
        read_rosbag(bag_of(tmp_path, "mcap", (t_ns, q, command_ns, u)))


def test_commands_after_every_pose_are_refused(tmp_path, log):
    t_ns, q, command_ns, u = log
    late = command_ns + (t_ns[-1] - t_ns[0]) + 1
    with pytest.raises(ValueError, match=r"every pose of '/odom' .* precedes the first command"):
        read_rosbag(bag_of(tmp_path, "mcap", (t_ns, q, late, u)))


def test_commands_before_every_pose_are_refused(tmp_path, log):
    """A pose clock ahead of the command clock: every pose would hold the last
    command, the others lost; refused as the mirror case is."""
    t_ns, q, command_ns, u = log
    early = command_ns - (command_ns[-1] - t_ns[0]) - 1
    with pytest.raises(ValueError, match=r"every command of '/cmd_vel' .* precedes the first pose"):
        read_rosbag(bag_of(tmp_path, "mcap", (t_ns, q, early, u)))


def test_poses_before_the_first_command_are_dropped(tmp_path, log):
    t_ns, q, command_ns, u = log
    q_read, u_read, t = read_rosbag(bag_of(tmp_path, "mcap", (t_ns, q, command_ns[3:], u[3:])))
    np.testing.assert_array_equal(q_read[:, :2], q[6:, :2])
    np.testing.assert_array_equal(u_read[0], u[3])
    assert t[0] == 0.0


def test_other_command_components(mcap_bag, log):
    _, u, _ = read_rosbag(mcap_bag, command_fields=("linear.x", "linear.y", "angular.z"))
    np.testing.assert_array_equal(u[:-1:2, [0, 2]], log[3])
    np.testing.assert_array_equal(u[:, 1], 0.0)
    _, turn, _ = read_rosbag(mcap_bag, command_fields="angular.z")
    np.testing.assert_array_equal(turn[:, 0], u[:, 2])


@pytest.mark.parametrize("fmt", FORMATS)
def test_two_sources_on_one_pose_topic_are_refused(tmp_path, fmt, log):
    """Two robots' odometry on one topic (frames, or in ROS 1 publishers, that
    differ) would be read as one zig-zagging trajectory."""
    t_ns, q, command_ns, u = log
    messages = Messages(fmt)
    topics = robot_topics(fmt, t_ns, q, command_ns, u)
    poses = topics["/odom"][1]
    for k in range(1, len(poses), 2):  # every other pose from a second robot
        ns, pose = poses[k]
        other = replace(messages.pose_message(ODOMETRY, ns, 100.0, 0.0, 0.0))
        poses[k] = (ns, replace(other, child_frame_id="robot2/base_link"))
    bag = write_bag(tmp_path, fmt, topics)
    with pytest.raises(
        ValueError, match=r"'/odom' are in 2 frames \('odom' -> 'base_link', 'odom' -> 'robot2"
    ):
        read_rosbag(bag)
    if fmt == "ros1":
        path = tmp_path / "publishers.bag"
        with Writer1(path) as writer:
            first, second = (
                writer.add_connection("/odom", ODOMETRY, typestore=messages.store, callerid=name)
                for name in ("/robot1", "/robot2")
            )
            command = writer.add_connection("/cmd_vel", TWIST, typestore=messages.store)
            writer.write(command, 0, messages.serialize(messages.twist(1.0, 0.0), TWIST))
            for k, ns in enumerate(t_ns[:10]):
                pose = messages.pose_message(ODOMETRY, ns, *q[k])
                writer.write((first, second)[k % 2], int(ns), messages.serialize(pose, ODOMETRY))
        with pytest.raises(ValueError, match=r"'/odom' has 2 publishers \(/robot1, /robot2\)"):
            read_rosbag(path)


@pytest.mark.parametrize(
    "options, message",
    [
        ({"stamps": "recorded"}, "stamps must be 'header' or 'receive'; got 'recorded'"),
        ({"command_fields": ()}, "command_fields must be a non-empty sequence of linear.x"),
        ({"command_fields": ("linear.x", "yaw")}, r"got \('linear.x', 'yaw'\)"),
    ],
)
def test_bad_options_are_refused(mcap_bag, options, message):
    with pytest.raises(ValueError, match=message):
        read_rosbag(mcap_bag, **options)


def test_options_of_the_wrong_type_are_named(mcap_bag):
    with pytest.raises(TypeError, match="command_fields must be a sequence .* got 5"):
        read_rosbag(mcap_bag, command_fields=5)
    with pytest.raises(TypeError, match="path must be a str or path-like .* got None"):
        read_rosbag(None)


def test_paths_that_are_not_bags(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        read_rosbag(tmp_path / "missing.bag")
    (tmp_path / "notes.bag").write_text("not a bag")
    with pytest.raises(ValueError, match="rosbags cannot read .*notes.bag.* as a ROS bag"):
        read_rosbag(tmp_path / "notes.bag")
    (tmp_path / "folder").mkdir()
    with pytest.raises(ValueError, match="rosbags cannot read .*folder.* as a ROS bag"):
        read_rosbag(tmp_path / "folder")


def test_too_short_a_log_for_velocities(tmp_path, log):
    t_ns, q, command_ns, u = log
    with pytest.raises(ValueError, match="the bag has 4 poses from the first command on"):
        training_pairs_from_rosbag(
            bag_of(tmp_path, "mcap", (t_ns[:6], q[:6], command_ns[1:], u[1:]))
        )


# --- the optional dependency --------------------------------------------------


def test_importing_sknhgp_does_not_import_rosbags():
    code = "import sys, sknhgp, sknhgp.data; print('rosbags' in sys.modules)"
    printed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert printed.stdout.strip() == "False", printed.stderr


def test_without_rosbags_the_error_says_what_to_install(monkeypatch, mcap_bag):
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)  # as if not installed
    with pytest.raises(ImportError, match=r"pip install sknhgp\[ros\]"):
        read_rosbag(mcap_bag)
