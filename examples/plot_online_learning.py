"""
A robot that learns as it drives: online learning with ``partial_fit``
======================================================================

A unicycle robot (:class:`sknhgp.systems.CommandedUnicycle`: actuator gains
0.8 and 1.3 it does not know, and a drift) drives four 10 s runs one after
the other under smooth random commands, and measures its velocity (noise
0.03) ten times a second. Every second a batch of 10 samples (q, u, q')
arrives, and the model takes it with ``partial_fit``: the first call, after
5 s (50 samples), is a fit that optimises the hyperparameters; every later
call adds the batch at those hyperparameters, without a refit.

The model is a nonholonomic GP on top of the nominal kinematic model
(``prior_mean``: unit gains, no drift), with a control-affine kernel,
f = g_0(q) + v g_1(q) + w g_2(q). Two estimators learn the same stream at the
same hyperparameters: the exact one, whose factor grows by a block Cholesky
update, and the sparse one, which adds the batch's sums to its bound's
(64 inducing inputs spread over the arena and the command range, fixed in
advance), at a cost that does not grow with the samples it has.

After every 5 s of driving both are scored on a held-out test drive (10 s
of other commands, :meth:`~sknhgp.systems.CommandedSystem.test_trajectory`):
the field error along it, and the rollout error over 2 s windows
(:class:`~sknhgp.metrics.RolloutErrorScorer`: each window rolled out from its
logged start with the logged commands). The nominal model is the baseline.

What it shows: the first fit, on 5 s of data, is no better than the nominal
model on the test drive; by 15 s (the first run and a half, whose headings
the test drive turns through) the field error is a third of the nominal
model's and the 2 s rollout error a sixth; the later runs go elsewhere in the
arena and the errors stay within 0.07 and 0.035, at the hyperparameters of
the first fit (``refit_every=k`` would re-optimise them every k samples, at
the cost of a fit). The sparse model follows the exact one to three digits:
at these hyperparameters the field is nearly flat in x and y, and 64
inducing inputs span it. An update takes milliseconds, and the sparse
model's does not grow with the samples it has (``benchmarks/bench_online.py``).

Run ``python examples/plot_online_learning.py``; ``--output-dir`` says where
the figure goes.
"""

import argparse
import time
import warnings
from pathlib import Path

import numpy as np
from sklearn.cluster import KMeans
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor, rollout
from sknhgp.kernels import ActiveDims, circle_kernel, control_affine_kernel
from sknhgp.metrics import RolloutErrorScorer
from sknhgp.systems import CommandedUnicycle

parser = argparse.ArgumentParser(description="A robot that learns as it drives.")
parser.add_argument("--output-dir", type=Path, default=Path("figures"))
options = parser.parse_known_args()[0]  # the defaults in a notebook
start_time = time.perf_counter()

# four 10 s runs, headings starting a quarter turn apart
robot = CommandedUnicycle(
    initial_conditions=((0, 0, 0), (0.5, -0.5, 1.5), (-0.5, 0.5, -1.5), (0, 0, 3.0))
)
VELOCITY_NOISE = 0.03
EVERY = 2  # the velocity is measured at 10 Hz: every 2nd state of the 20 Hz log
BATCH = 10  # samples per second: one batch
FIRST = 50  # the first fit, after 5 s
SCORE_EVERY = 50  # score the models after every 5 s of driving

# %%
# The drive
# ---------
# The runs one after the other: 404 samples in the order the robot records
# them.
_, runs = robot.logs(random_state=0)
rng = np.random.default_rng(0)
X_stream = np.vstack([np.hstack([q, u])[::EVERY] for q, u in runs])
y_stream = robot.field(X_stream) + VELOCITY_NOISE * rng.standard_normal((len(X_stream), 3))

t_test, u_test, q_test = robot.test_trajectory()
X_test = np.hstack([q_test, u_test])
f_test = robot.field(X_test)
# windows of 40 rows of the 20 Hz test drive: 2 s each
scorer = RolloutErrorScorer(dt=robot.dt, n_states=3, window=40, rtol=1e-4, atol=1e-6)


class Nominal:
    """The nominal model as an estimator (the scorer calls ``predict``)."""

    predict = staticmethod(robot.nominal_field)


def scores(model):
    """(field error, 2 s rollout error) of ``model`` on the test drive."""
    field_error = np.linalg.norm(model.predict(X_test) - f_test, axis=1).mean()
    return field_error, -scorer(model, X_test)


# %%
# The models
# ----------
# Each g_j is a GP on the state, an RBF on (x, y) times a circle kernel on the
# heading. Five seconds of data cannot tell a length scale shorter than 1 (a
# metre, a radian) from noise, so the first fit may not go below it.
state_kernel = C(1.0) * ActiveDims(RBF([2.0, 2.0], (1.0, 1e3)), [0, 1])
state_kernel = state_kernel * circle_kernel(2, 1.0, (1.0, 1e3))
kernel = control_affine_kernel(state_kernel, [3, 4]) + WhiteKernel(1e-3)
common = dict(constraint=robot.constraint, prior_mean=robot.nominal_field, normalize_y=True)
exact = NonholonomicGPRegressor(kernel, **common)
started = time.perf_counter()
with warnings.catch_warnings():  # length scales at their upper bound: flat in x and y
    warnings.filterwarnings("ignore", "The optimal value found", ConvergenceWarning)
    exact.partial_fit(X_stream[:FIRST], y_stream[:FIRST])
first_fit_time = time.perf_counter() - started

# the arena (x in [-4, 6], y in [-2, 4]), every heading and the command range:
# k-means centres of uniform draws from it
centre, amplitude = np.array(robot.command_centre), np.array(robot.command_amplitude)
low = np.r_[-4.0, -2.0, -np.pi, centre - amplitude]
high = np.r_[6.0, 4.0, np.pi, centre + amplitude]
draws = rng.uniform(low, high, size=(5000, 5))
inducing = KMeans(64, n_init=1, random_state=0).fit(draws).cluster_centers_
sparse = SparseNonholonomicGPRegressor(
    exact.kernel_, **common, optimizer=None, inducing_points=inducing
).partial_fit(X_stream[:FIRST], y_stream[:FIRST])
print(f"first fit on {FIRST} samples ({FIRST / 10:.0f} s of driving): {first_fit_time:.1f} s")

# %%
# Learning as it drives
# ---------------------
# One ``partial_fit`` per second of driving; the models are scored every 5 s.
nominal = scores(Nominal())
history = {"samples": [FIRST], "exact": [scores(exact)], "sparse": [scores(sparse)]}
update_times = {"exact": [], "sparse": []}
for start in range(FIRST, len(X_stream), BATCH):
    X_batch, y_batch = X_stream[start : start + BATCH], y_stream[start : start + BATCH]
    for name, model in (("exact", exact), ("sparse", sparse)):
        started = time.perf_counter()
        model.partial_fit(X_batch, y_batch)
        update_times[name].append(time.perf_counter() - started)
    stop = start + len(X_batch)
    if stop % SCORE_EVERY == 0 or stop == len(X_stream):
        history["samples"].append(stop)
        history["exact"].append(scores(exact))
        history["sparse"].append(scores(sparse))

print(f"\n{'samples':>8} {'driven':>7}   field error (exact, sparse)   2 s rollout error")
print(f"{'nominal':>16}   {nominal[0]:14.3f}                 {nominal[1]:10.3f}")
for i, n_samples in enumerate(history["samples"]):
    (field_e, rollout_e), (field_s, rollout_s) = history["exact"][i], history["sparse"][i]
    print(
        f"{n_samples:>8} {n_samples / 10:>6.1f}s   {field_e:14.3f} {field_s:7.3f}"
        f"           {rollout_e:10.3f} {rollout_s:7.3f}"
    )
for name, times in update_times.items():
    print(
        f"{name}: {len(times)} updates, median {1e3 * np.median(times):.1f} ms "
        f"(at most {1e3 * max(times):.1f} ms)"
    )
violation = np.abs(np.einsum("ikn,in->ik", robot.constraint(X_test), sparse.predict(X_test)))
print(f"max |A f| of the sparse model on the test drive: {violation.max():.1e}")

# %%
# The figure: the errors against the data, and what the rollout error
# measures: the test drive cut into 2 s windows, each rolled out from its
# logged start by the final model and by the nominal one.
try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:  # plotting is an optional extra
    plt = None
if plt is not None:
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    seconds = np.array(history["samples"]) / 10
    for ax, k, label in zip(axes[:2], (0, 1), ("field error", "rollout error, 2 s windows")):
        ax.axhline(nominal[k], color="k", ls="--", label="nominal model")
        for name, style in (("exact", "o-"), ("sparse", "x:")):
            ax.plot(seconds, [row[k] for row in history[name]], style, label=f"NH GP, {name}")
        ax.set(xlabel="seconds driven (10 samples a second)", ylabel=label, ylim=(0, None))
        ax.set_title(f"{label} on the test drive")
    axes[0].legend()
    arena = axes[2]
    for i, (q, _) in enumerate(runs):
        arena.plot(q[:, 0], q[:, 1], color="0.8", lw=1, label="the drive" if i == 0 else None)
    arena.plot(q_test[:, 0], q_test[:, 1], "k", lw=2, label="test drive")
    fields = (("nominal model", robot.nominal_field, "C3--"), ("NH GP, exact", exact.predict, "C0"))
    for first in range(0, len(t_test) - 1, 40):  # the scorer's windows of 40 rows
        window = slice(first, first + 40)
        for name, field, style in fields:
            path = rollout(
                field, q_test[first], t_test[window], control=u_test[window], rtol=1e-4, atol=1e-6
            )
            arena.plot(path[:, 0], path[:, 1], style, label=name if first == 0 else None)
    arena.set(xlabel="x", ylabel="y", aspect="equal", title="2 s rollouts along the test drive")
    arena.legend(fontsize=7)
    fig.tight_layout()
    options.output_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(options.output_dir / "online_learning.png", dpi=110)
    print(f"saved online_learning.png in {options.output_dir.name}/")
print(f"done in {time.perf_counter() - start_time:.0f} s")
