"""
From a robot's log to a controller: learn a commanded unicycle, then track a path
=================================================================================

A unicycle robot is driven by speed and turn-rate commands u = (v, w) through
actuators whose gains it does not know (0.8 and 1.3), and it drifts. Its log
holds what a real one would: time stamps, positions and headings measured by
motion capture (noise 0.01, heading wrapped to (-pi, pi]), and the commands
sent. No velocities.

We turn the log into training pairs with
:func:`sknhgp.data.velocities_from_positions`, and learn q' = f(q, u) with a
control-affine kernel, f = g_0(q) + v g_1(q) + w g_2(q). We do this with the
nonholonomic GP and with the standard GP, and again from the true velocities
to see what the smoothing costs. Then each model closes the loop: a
feedback-linearising controller through the learned g_j makes a point ahead
of the wheel track a figure eight on the *true* robot. The nominal model
(unit gains, no drift) is the baseline.

For every model we measure

* the field error on the test commands, and the planar error of the open-loop
  rollout under them;
* the tracking error of its controller on the true robot;
* the constraint violation, the norm of A(q) f(q, u), along the closed loop
  the model itself predicts: zero to rounding for the NH GP, whatever its
  errors.

Run ``python examples/plot_log_to_controller.py --seeds 5`` (the default) to
print the table; ``--output-dir`` says where the figure goes.
"""

import argparse
import time
import warnings
from pathlib import Path

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import NonholonomicGPRegressor, rollout
from sknhgp.data import velocities_from_positions
from sknhgp.kernels import ActiveDims, circle_kernel, control_affine_kernel
from sknhgp.systems import CommandedUnicycle

parser = argparse.ArgumentParser(description="From a log to a controller.")
parser.add_argument("--seeds", type=int, default=5)
parser.add_argument("--output-dir", type=Path, default=Path("figures"))
options = parser.parse_known_args()[0]  # the defaults in a notebook

# four 10 s logs, headings starting a quarter turn apart: a figure eight turns
# through every heading, and a model is only as good as its data there
robot = CommandedUnicycle(
    initial_conditions=((0, 0, 0), (0.5, -0.5, 1.5), (-0.5, 0.5, -1.5), (0, 0, 3.0))
)
POSITION_NOISE = 0.01
EVERY = 4  # training pairs: every 4th smoothed sample of the log (192 pairs)

# %%
# The log and its training pairs
# ------------------------------
# Four 10 s trajectories under smooth random commands, sampled at 20 Hz.
# The spline's derivative is least accurate at the ends of a log: 5 samples
# are trimmed there.


def training_pairs(seed):
    """(X, y) from the noisy, wrapped positions, and from the true velocities."""
    rng = np.random.default_rng(seed)
    t, trajectories = robot.logs(random_state=seed)
    smoothed, true = [], []
    for q, u in trajectories:
        measured = q + POSITION_NOISE * rng.standard_normal(q.shape)
        measured[:, 2] = np.angle(np.exp(1j * measured[:, 2]))  # wrapped, as logged
        q_hat, velocity, _ = velocities_from_positions(t, measured, angles=[2], trim=5)
        keep = slice(0, None, EVERY)
        smoothed.append((np.hstack([q_hat, u[5:-5]])[keep], velocity[keep]))
        X = np.hstack([q, u])[5:-5][keep]
        true.append((X, robot.field(X)))
    return [tuple(np.vstack(part) for part in zip(*pairs)) for pairs in (smoothed, true)]


# each field is periodic in the heading: a circle kernel on phi, an RBF on (x, y)
state_kernel = C(1.0) * ActiveDims(RBF([1.0, 1.0]), [0, 1]) * circle_kernel(2)
kernel = control_affine_kernel(state_kernel, [3, 4]) + WhiteKernel(1e-3)


def fit(X, y, constrained):
    constraint = robot.constraint if constrained else None
    gp = NonholonomicGPRegressor(kernel, constraint=constraint, normalize_y=True)
    with warnings.catch_warnings():
        # ARD at work: the length scales of the coordinates an input field does
        # not depend on (g_1 and g_2 ignore x and y) go to their upper bound
        warnings.filterwarnings("ignore", "The optimal value found", ConvergenceWarning)
        return gp.fit(X, y)


# %%
# The controller
# --------------
# The point p = (x + l cos phi, y + l sin phi) ahead of the wheel moves with
# p' = T(q) q' = T (g_0 + G u), and T G is invertible for l > 0. The
# controller asks for p' = p_ref' + k (p_ref - p) through the model's g_0 and
# G = [g_1, g_2], learned or nominal: u = (T G)^-1 (p' - T g_0), clipped to
# what the actuators accept, and held for a control period of 0.05 s.
AHEAD, GAIN = 0.3, 1.5
LIMITS = np.array([1.5, 3.0])  # |v|, |w| the actuators accept
t_track = np.linspace(0.0, 20.0, 201)


def reference(t):
    """A figure eight of size 1.5 run in 20 s, and its velocity."""
    w = 2 * np.pi / 20
    p = 1.5 * np.stack([np.sin(w * t), np.sin(w * t) * np.cos(w * t)], axis=-1)
    dp = 1.5 * w * np.stack([np.cos(w * t), np.cos(2 * w * t)], axis=-1)
    return p, dp


class FeedbackLinearising:
    """u(t, Q) tracking the reference with a model f(X = [q, u]), picklable."""

    def __init__(self, field):
        self.field = field

    def __call__(self, t, Q):
        N = len(Q)
        inputs = np.zeros((3 * N, 2))
        inputs[N : 2 * N, 0] = inputs[2 * N :, 1] = 1.0
        F = self.field(np.hstack([np.tile(Q, (3, 1)), inputs])).reshape(3, N, 3)
        g0, G = F[0], np.stack([F[1] - F[0], F[2] - F[0]], axis=2)
        c, s = np.cos(Q[:, 2]), np.sin(Q[:, 2])
        T = np.zeros((N, 2, 3))
        T[:, 0, 0] = T[:, 1, 1] = 1.0
        T[:, 0, 2], T[:, 1, 2] = -AHEAD * s, AHEAD * c
        p = Q[:, :2] + AHEAD * np.stack([c, s], axis=1)
        p_ref, dp_ref = reference(t)
        wanted = dp_ref + GAIN * (p_ref - p) - np.einsum("ikn,in->ik", T, g0)
        u = np.linalg.solve(T @ G, wanted[..., None])[..., 0]
        return np.clip(u, -LIMITS, LIMITS)


# the robot starts with p on the reference, heading along it
start_state = np.array([-AHEAD * np.cos(np.pi / 4), -AHEAD * np.sin(np.pi / 4), np.pi / 4])


def ahead(Q):
    return Q[:, :2] + AHEAD * np.stack([np.cos(Q[:, 2]), np.sin(Q[:, 2])], axis=1)


def sampled_loop(plant, policy):
    """States and inputs of ``plant`` under ``policy`` run as a digital controller at
    20 Hz: u held between samples, as on a robot (and no chattering of the clip)."""
    states, inputs = [start_state], []
    for t0, t1 in zip(t_track[:-1], t_track[1:]):
        u = policy(t0, states[-1][None])[0]
        step = rollout(plant, states[-1], [t0, t1], control=[u, u], rtol=1e-6, atol=1e-8)
        states.append(step[-1])
        inputs.append(u)
    return np.array(states), np.array(inputs)


def closed_loop(field):
    """The tracked point on the true robot under the model's controller, its
    distance to the reference, and the violation along the loop the model predicts."""
    policy = FeedbackLinearising(field)
    actual, _ = sampled_loop(robot.field, policy)
    predicted, u = sampled_loop(field, policy)
    tracking = np.linalg.norm(ahead(actual) - reference(t_track)[0], axis=1)
    f = field(np.hstack([predicted[:-1], u]))
    violation = np.abs(np.einsum("ikn,in->ik", robot.constraint(predicted[:-1]), f)).mean()
    return ahead(actual), tracking, violation


# %%
# Learning and tracking, seed by seed
# -----------------------------------
t_test, u_test, q_test = robot.test_trajectory()
X_test = np.hstack([q_test, u_test])
f_test = robot.field(X_test)
names = [
    "nominal",
    "standard GP, true velocities",
    "NH GP, true velocities",
    "standard GP, from positions",
    "NH GP, from positions",
]
rows = {name: [] for name in names}
loops = {}
start = time.perf_counter()
for seed in range(options.seeds):
    from_positions, from_velocities = training_pairs(seed)
    fields = {"nominal": robot.nominal_field}
    for source, (X, y) in (
        ("true velocities", from_velocities),
        ("from positions", from_positions),
    ):
        for label, constrained in (("standard GP", False), ("NH GP", True)):
            fields[f"{label}, {source}"] = fit(X, y, constrained).predict
    for name, field in fields.items():
        field_error = np.linalg.norm(field(X_test) - f_test, axis=1).mean()
        open_loop = rollout(field, q_test[0], t_test, control=u_test)
        planar = np.linalg.norm(open_loop[:, :2] - q_test[:, :2], axis=1).mean()
        actual, tracking, violation = closed_loop(field)
        rows[name].append((field_error, planar, tracking.mean(), violation))
        if seed == 0:
            loops[name] = (actual, tracking)
    print(f"seed {seed} done ({time.perf_counter() - start:.0f} s)", flush=True)

# %%
# The table: means over the seeds (std in brackets).
header = f"{'model':30s} {'field error':>16s} {'rollout error':>16s} {'tracking error':>16s} {'mean |A f|':>10s}"
print(header)
for name, values in rows.items():
    values = np.array(values)
    mean, spread = values.mean(axis=0), values.std(axis=0)
    cells = [f"{m:.3f} ({s:.3f})" for m, s in zip(mean[:3], spread[:3])]
    print(f"{name:30s} " + " ".join(f"{c:>16s}" for c in cells) + f" {mean[3]:10.1e}")

# %%
# The figure: seed 0's closed loops on the true robot (the point p ahead of
# the wheel, which the controllers steer), and their tracking error.
try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:  # plotting is an optional extra
    plt = None
if plt is not None:
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.5))
    p_ref = reference(t_track)[0]
    left.plot(p_ref[:, 0], p_ref[:, 1], "k--", lw=2, label="reference")
    for i, (name, (actual, tracking)) in enumerate(loops.items()):
        left.plot(actual[:, 0], actual[:, 1], color=f"C{i}", lw=1, label=name)
        right.plot(t_track, tracking, color=f"C{i}", label=name)
    left.set(xlabel="x", ylabel="y", aspect="equal", title="the tracked point on the true robot")
    right.set(xlabel="t", ylabel="distance to the reference", title="tracking error")
    left.legend(fontsize=7)
    fig.tight_layout()
    options.output_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(options.output_dir / "log_to_controller.png", dpi=110)
    print(f"saved log_to_controller.png in {options.output_dir.name}/")
