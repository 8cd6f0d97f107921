"""
Posterior uncertainty along a trajectory, and samples that stay admissible
==========================================================================

The posterior of the nonholonomic GP is a distribution over admissible
vector fields: its covariance is annihilated by A(q) from both sides and every
posterior sample satisfies A(q) f(q) = 0, not only the mean. We fit the
rolling disk with half of the paper's data, draw the std bands of every output
along the test trajectory, and check the samples. Then we roll out whole
posterior draws of the field: the uncertainty of the trajectory itself.
"""

import argparse
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import NonholonomicGPRegressor, rollout, rollout_samples
from sknhgp.kernels import ActiveDims
from sknhgp.metrics import constraint_violation
from sknhgp.systems import VerticalRollingDisk

disk = VerticalRollingDisk(n_train=60)
X, y = disk.training_data(random_state=0)
t, q = disk.test_trajectory()
t, q = t[::5], q[::5]  # 101 points along the test trajectory

kernel = C(1.0) * ActiveDims(RBF([1.0, 1.0]), [2, 3]) + WhiteKernel(1e-2)
gp = NonholonomicGPRegressor(kernel, constraint=disk.constraint, normalize_y=True).fit(X, y)
mean, std = gp.predict(q, return_std=True)
samples = gp.sample_y(q, n_samples=5, random_state=0)

# %%
# Every sample is an admissible field: ||A(q) f(q)|| stays at rounding level.
A = disk.constraint(q)
worst = max(constraint_violation(A, samples[:, :, s]).max() for s in range(samples.shape[2]))
print(f"largest ||A f|| over 5 posterior samples: {worst:.1e}")
_, cov = gp.predict(q[:20], return_cov=True)  # (20, 4, 20, 4): point, output, point, output
A_cov = np.einsum("ikn,injm->ikjm", A[:20], cov)
print(f"largest |A Sigma| of the joint covariance (20 points): {np.abs(A_cov).max():.1e}")

fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
truth = disk.true_field(q)
for a, (ax, name) in enumerate(zip(axes.ravel(), ["x'", "y'", "phi'", "theta'"])):
    ax.fill_between(
        t, mean[:, a] - 2 * std[:, a], mean[:, a] + 2 * std[:, a], alpha=0.3, label="mean ± 2 std"
    )
    ax.plot(t, samples[:, a, :], lw=0.7, color="C1", alpha=0.7)
    ax.plot(t, truth[:, a], "k", lw=1.5, label="true")
    ax.plot(t, mean[:, a], "C0", label="posterior mean")
    ax.set(ylabel=name)
axes[0, 0].legend(fontsize=8)
for ax in axes[1]:
    ax.set(xlabel="t along the test trajectory")
fig.suptitle("Rolling disk: posterior bands and samples (orange), all admissible")
fig.tight_layout()
figures = {"uncertainty_field.png": fig}

# %%
# Uncertainty of a trajectory
# ---------------------------
# The bands above are pointwise. A trajectory integrates the field, so its
# errors accumulate: the uncertainty of the rollout is that of whole draws of
# the field. ``rollout_samples`` integrates 20 posterior draws, each revealed
# along its own trajectory and conditioned on every value it returned before
# (one consistent function per draw), by fixed Runge-Kutta steps on t.

start = time.perf_counter()
draws = rollout_samples(gp, q[0], t, n_samples=20, random_state=0)
elapsed = time.perf_counter() - start
print(f"20 sampled rollouts of {len(t)} steps in {elapsed:.1f} s")
mean_rollout = rollout(gp.predict, q[0], t)
low, high = np.percentile(draws, [5, 95], axis=0)
inside = np.mean((q >= low) & (q <= high))
print(f"the true trajectory lies inside the 90% band at {100 * inside:.0f}% of (time, coordinate)")

fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
ax = axes[0]
for draw in draws:
    ax.plot(draw[:, 0], draw[:, 1], color="C1", lw=0.6, alpha=0.5)
ax.plot(q[:, 0], q[:, 1], "k", lw=1.5, label="true")
ax.plot(mean_rollout[:, 0], mean_rollout[:, 1], "C0", label="rollout of the mean")
ax.plot([], [], color="C1", label="rollouts of 20 posterior draws")
ax.set(xlabel="x", ylabel="y", aspect="equal", title="the disk's contact point")
ax.legend(fontsize=8)
ax = axes[1]
ax.fill_between(t, low[:, 2], high[:, 2], alpha=0.3, color="C1", label="90% band of the draws")
ax.plot(t, q[:, 2], "k", lw=1.5, label="true")
ax.plot(t, mean_rollout[:, 2], "C0", label="rollout of the mean")
ax.set(xlabel="t", ylabel="heading phi", title="heading along the test trajectory")
ax.legend(fontsize=8)
fig.tight_layout()
figures["uncertainty_rollouts.png"] = fig

parser = argparse.ArgumentParser(description="Posterior uncertainty on the rolling disk.")
parser.add_argument("--output-dir", type=Path, default=Path("figures"))
output_dir = parser.parse_known_args()[0].output_dir  # the defaults in a notebook
output_dir.mkdir(parents=True, exist_ok=True)
for name, figure in figures.items():
    figure.savefig(output_dir / name, dpi=110)
print(f"saved {', '.join(figures)} in {output_dir.name}/")
