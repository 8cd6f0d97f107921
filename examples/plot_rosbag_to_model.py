"""
From a ROS bag to a model: learn a robot from what it recorded, then roll it out
================================================================================

A unicycle robot (:class:`sknhgp.systems.CommandedUnicycle`: actuator gains
0.8 and 1.3 it does not know, and a drift) drives three runs of 10 s. As on a real
ROS 2 robot, a planner publishes speed and turn-rate commands on ``/cmd_vel``
(``geometry_msgs/Twist``) at 10 Hz; the base applies each one the moment it
receives it, 20 ms after it was sent, and holds it until the next. A motion
capture system publishes the pose on ``/odom`` (``nav_msgs/Odometry``) at
20 Hz, stamped with the time of measurement, with noise 0.01. ``ros2 bag
record`` stores both in an MCAP bag per run; here ``rosbags`` writes the same
bags.

:func:`sknhgp.data.training_pairs_from_rosbag` turns a bag into training
pairs in one call: poses (the heading from the quaternion, unwrapped), each
pose's command held from its receive time (``Twist`` has no header), and the
velocities of the smoothed poses. A nonholonomic GP learns q' = f(q, u) from
them, and rolls out held-out commands against the true robot and the nominal
model (unit gains, no drift).

Needs ``pip install sknhgp[ros]`` (rosbags). Run
``python examples/plot_rosbag_to_model.py``; ``--output-dir`` says where the
figure goes.
"""

import argparse
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import NonholonomicGPRegressor, rollout
from sknhgp.data import read_rosbag, training_pairs_from_rosbag
from sknhgp.kernels import ActiveDims, circle_kernel, control_affine_kernel
from sknhgp.systems import CommandedUnicycle

parser = argparse.ArgumentParser(description="From a ROS bag to a model.")
parser.add_argument("--output-dir", type=Path, default=Path("figures"))
options = parser.parse_known_args()[0]  # the defaults in a notebook
start_time = time.perf_counter()

robot = CommandedUnicycle()
POSE_NS, COMMAND_NS, LATENCY_NS = 50_000_000, 100_000_000, 20_000_000  # 20 Hz, 10 Hz, 20 ms
START_NS = 1_700_000_000_000_000_000  # the robot's clock when the recording starts
DURATION_NS = 10_000_000_000
POSITION_NOISE = 0.01

# %%
# The robot drives
# ----------------
# Three runs of 10 s from the starts of :class:`~sknhgp.systems.CommandedUnicycle`,
# one bag each. Between two command arrivals the robot moves under the command
# it last received; a pose is measured every 50 ms.


def drive(start, seed):
    """Pose times, measured poses, command arrival times and commands of one run."""
    pose_ns = np.arange(0, DURATION_NS + 1, POSE_NS)
    sent_ns = np.arange(0, DURATION_NS, COMMAND_NS)
    commands = robot.commands(sent_ns / 1e9, random_state=seed)
    applied_ns = sent_ns + LATENCY_NS
    # at rest until the first command arrives, then command j from its arrival on
    edges = np.r_[0, applied_ns, DURATION_NS + 1]
    held = np.vstack([np.zeros(2), commands])
    q_true, state = np.empty((len(pose_ns), 3)), np.asarray(start, dtype=float)
    for u, begin, end in zip(held, edges[:-1], edges[1:]):
        inside = (pose_ns >= begin) & (pose_ns < end)  # the poses measured under u
        times = np.unique(np.r_[begin, pose_ns[inside], end])
        path = rollout(robot.field, state, times / 1e9, control=[u] * len(times))
        q_true[inside], state = path[np.searchsorted(times, pose_ns[inside])], path[-1]
    rng = np.random.default_rng(seed)
    return (
        pose_ns,
        q_true + POSITION_NOISE * rng.standard_normal(q_true.shape),
        applied_ns,
        commands,
    )


# %%
# The bags
# --------
# The messages a ROS 2 robot publishes, serialised by ``rosbags`` into an MCAP
# bag: each record carries the time the recorder received it.
store = get_typestore(Stores.ROS2_HUMBLE)
T = store.types


def vector(x=0.0, y=0.0, z=0.0):
    return T["geometry_msgs/msg/Vector3"](x, y, z)


def odometry(ns, x, y, heading):
    stamp = T["builtin_interfaces/msg/Time"](ns // 10**9, ns % 10**9)
    quaternion = T["geometry_msgs/msg/Quaternion"](
        0.0, 0.0, np.sin(heading / 2), np.cos(heading / 2)
    )
    pose = T["geometry_msgs/msg/Pose"](T["geometry_msgs/msg/Point"](x, y, 0.0), quaternion)
    twist = T["geometry_msgs/msg/Twist"](vector(), vector())  # not used by the reader
    return T["nav_msgs/msg/Odometry"](
        T["std_msgs/msg/Header"](stamp, "odom"),
        "base_link",
        T["geometry_msgs/msg/PoseWithCovariance"](pose, np.zeros(36)),
        T["geometry_msgs/msg/TwistWithCovariance"](twist, np.zeros(36)),
    )


def record(bag, pose_ns, poses, applied_ns, commands):
    """What ``ros2 bag record -s mcap /odom /cmd_vel`` stores."""
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        odom = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
        cmd_vel = writer.add_connection("/cmd_vel", "geometry_msgs/msg/Twist", typestore=store)
        records = [
            (START_NS + int(ns), odom, odometry(START_NS + int(ns), *pose))
            for ns, pose in zip(pose_ns, poses)
        ] + [
            (START_NS + int(ns), cmd_vel, T["geometry_msgs/msg/Twist"](vector(x=v), vector(z=w)))
            for ns, (v, w) in zip(applied_ns, commands)
        ]
        for ns, connection, message in sorted(records, key=lambda record: record[0]):
            writer.write(connection, ns, store.serialize_cdr(message, connection.msgtype))


folder = Path(tempfile.mkdtemp())
runs = [drive(start, seed) for seed, start in enumerate(robot.initial_conditions)]
bags = [folder / f"run_{i}" for i in range(len(runs))]
for bag, run in zip(bags, runs):
    record(bag, *run)

# %%
# From each bag to training pairs, in one call
# --------------------------------------------
# The poses before the first command are dropped (their command is unknown);
# 5 smoothed samples are trimmed at each end, where the spline's derivative
# is least accurate; every 3rd pair is kept.
pairs = [training_pairs_from_rosbag(bag, "/odom", "/cmd_vel", trim=5) for bag in bags]
X, y = (np.vstack([part[::3] for part in parts]) for parts in zip(*pairs))
q, u, t = read_rosbag(bags[0], "/odom", "/cmd_vel")
pose_ns, _, applied_ns, commands = runs[0]
applied = np.searchsorted(applied_ns, pose_ns, side="right") - 1
print(f"{len(bags)} bags, {len(X)} training pairs; commands held as applied: ", end="")
print(bool(np.array_equal(u, commands[applied[applied >= 0]])))

# %%
# The model
# ---------
# Each field is periodic in the heading: a circle kernel on phi, an RBF on
# (x, y), affine in the commands.
state_kernel = C(1.0) * ActiveDims(RBF([1.0, 1.0]), [0, 1]) * circle_kernel(2)
kernel = control_affine_kernel(state_kernel, [3, 4]) + WhiteKernel(1e-3)
with warnings.catch_warnings():
    # the length scales of coordinates an input field ignores run to their bound
    warnings.filterwarnings("ignore", "The optimal value found", ConvergenceWarning)
    gp = NonholonomicGPRegressor(kernel, constraint=robot.constraint, normalize_y=True).fit(X, y)

# %%
# Rollouts on held-out commands
# -----------------------------
# 10 s of test commands the log never saw, from (0, 0, 0.3): the true robot,
# the nominal model and the model learned from the bag.
t_test, u_test, q_test = robot.test_trajectory()
paths = {"true robot": q_test}
for name, field in (("nominal model", robot.nominal_field), ("NH GP from the bag", gp.predict)):
    paths[name] = rollout(field, q_test[0], t_test, control=u_test)
    planar = np.linalg.norm(paths[name][:, :2] - q_test[:, :2], axis=1)
    print(f"{name:20s} mean planar error {planar.mean():.3f}   final {planar[-1]:.3f}")
X_test = np.hstack([paths["NH GP from the bag"], u_test])
violation = np.abs(np.einsum("ikn,in->ik", robot.constraint(X_test), gp.predict(X_test))).max()
print(f"NH GP from the bag: max |A f| along its rollout {violation:.1e}")
print(f"done in {time.perf_counter() - start_time:.1f} s")

# %%
# The figure: the log as the bag holds it (path, and the commands held onto
# the pose times), and the rollouts.
try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:  # plotting is an optional extra
    plt = None
if plt is not None:
    fig, (path_ax, command_ax, rollout_ax) = plt.subplots(1, 3, figsize=(14, 4.2))
    for i, bag in enumerate(bags):
        poses = read_rosbag(bag, "/odom", "/cmd_vel")[0]
        path_ax.plot(poses[:, 0], poses[:, 1], ".", ms=2, color=f"C{i}", label=bag.name)
    path_ax.set(xlabel="x", ylabel="y", aspect="equal", title="/odom in the three bags")
    path_ax.legend(fontsize=8, markerscale=4)
    for i, name in enumerate(("speed v", "turn rate w")):
        command_ax.step(t, u[:, i], where="post", color=f"C{i}", lw=1)
        command_ax.plot(t, u[:, i], ".", ms=4, color=f"C{i}", label=f"{name} at the poses")
    command_ax.set(xlabel="t (s since the first pose kept)", title="/cmd_vel of run_0, held")
    command_ax.set_xlim(0, 2)
    command_ax.legend(fontsize=8)
    for i, (name, path) in enumerate(paths.items()):
        style = "k--" if name == "true robot" else f"C{i}"
        rollout_ax.plot(path[:, 0], path[:, 1], style, label=name)
    rollout_ax.set(xlabel="x", ylabel="y", aspect="equal", title="rollouts on test commands")
    rollout_ax.legend(fontsize=8)
    fig.tight_layout()
    options.output_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(options.output_dir / "rosbag_to_model.png", dpi=110)
    print(f"saved rosbag_to_model.png in {options.output_dir.name}/")
