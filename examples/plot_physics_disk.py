"""
A rolling disk in a physics engine: learning on top of a kinematic model
========================================================================

The paper's rolling disk, simulated by MuJoCo
(:class:`sknhgp.systems.PhysicsRollingDisk`, the ``physics`` extra): rolling
without slipping is enforced only by contact friction, so the disk slips a
little, and velocity servos realise the rates nu(q) with a lag. The user has
the kinematic model (the disk's radius and the nominal rates, with no
disturbance) as a prior, :meth:`~sknhgp.systems.PhysicsRollingDisk.nominal_field`,
and wants the GP to learn what it misses.

From the three simulated 25 s training runs the example draws the system's
training samples (velocities with noise 0.03) and fits, with the torus
kernel on the disk's two angles (the disk is translation invariant):

* the kinematic prior alone;
* the standard GP on top of the prior (``prior_mean``, no constraint);
* the nonholonomic GP on top of the prior (``prior_mean`` and the rolling
  constraint A(q) q' = 0);
* the nonholonomic GP alone (``normalize_y=True``, no prior).

Each is scored on the held-out 25 s test run: the field error along it and
the mean planar error of its 25 s rollout from the test run's start. The
constraint holds in the simulated data only up to the slip (max 0.0078,
mean 0.0039 along the test run), and the NH GP's field is admissible to
rounding all the same. What it shows, over the training seeds 0 to 3
(``--seed``): every GP rolls out closer to the simulated disk than the
kinematic prior alone (planar error 0.30 to 0.84 against 1.46); the NH GPs'
field error is 0.030 to 0.038, against 0.050 to 0.057 for the standard GP on
the prior; in rollout the NH GP on the prior is better than the standard one
on seeds 0 and 3 (0.334 against 0.365, 0.587 against 0.667) and within 2% of
it on seeds 1 and 2 (0.795 against 0.788, 0.838 against 0.822).

Run ``python examples/plot_physics_disk.py`` (needs ``pip install
sknhgp[physics]``; a few seconds); ``--seed`` draws other training samples and
``--output-dir`` says where the figure goes.
"""

import argparse
import time
import warnings
from pathlib import Path

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.gaussian_process.kernels import WhiteKernel

from sknhgp import NonholonomicGPRegressor, rollout
from sknhgp.kernels import torus_kernel
from sknhgp.systems import PhysicsRollingDisk

parser = argparse.ArgumentParser(description="A rolling disk in a physics engine.")
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--output-dir", type=Path, default=Path("figures"))
options = parser.parse_known_args()[0]  # the defaults in a notebook

started = time.perf_counter()
system = PhysicsRollingDisk()
X, y = system.training_data(random_state=options.seed)
t, truth = system.test_trajectory()
velocity = system.test_velocities()
print(
    f"{len(X)} training samples from MuJoCo; slip |A(q) q'| along the test run: "
    f"max {system.slip(truth, velocity).max():.4f}, mean {system.slip(truth, velocity).mean():.4f}"
)


class Prior:
    """The kinematic model alone, as a model with predict."""

    def predict(self, X):
        return system.nominal_field(X)


def kernel():
    return C(1.0, (1e-8, 1e3)) * torus_kernel([2, 3]) + WhiteKernel(1e-3)


on_prior = {"prior_mean": system.nominal_field}
models = {
    "kinematic prior alone": Prior(),
    "standard GP on the prior": NonholonomicGPRegressor(kernel(), **on_prior),
    "NH GP on the prior": NonholonomicGPRegressor(
        kernel(), constraint=system.constraint, **on_prior
    ),
    "NH GP alone": NonholonomicGPRegressor(
        kernel(),
        constraint=system.constraint,
        normalize_y=True,
        n_restarts_optimizer=2,
        random_state=0,
    ),
}
paths, rows = {}, []
for name, model in models.items():
    if hasattr(model, "fit"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            model.fit(X, y)
    field = np.linalg.norm(model.predict(truth) - velocity, axis=1).mean()
    paths[name] = rollout(model.predict, truth[0], t, rtol=1e-6, atol=1e-8)
    planar = np.linalg.norm(paths[name][:, :2] - truth[:, :2], axis=1).mean()
    rows.append((name, field, planar))

print(f"\n{'model':28s} {'field error':>12s} {'planar error':>13s}")
for name, field, planar in rows:
    print(f"{name:28s} {field:12.4f} {planar:13.3f}")
nh = models["NH GP on the prior"]
violation = np.abs(np.einsum("ikn,in->ik", system.constraint(truth), nh.predict(truth))).max()
print(f"max |A f| of the NH GP on the prior along the test run: {violation:.1e}")
print(f"({time.perf_counter() - started:.0f} s)")

try:
    import matplotlib
except ImportError:  # the examples extra
    print("matplotlib is not installed: no figure (pip install sknhgp[examples])")
else:
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    axes[0].plot(truth[:, 0], truth[:, 1], "k", lw=2.5, label="MuJoCo (test run)")
    for (name, _, _), style in zip(rows, ["--", ":", "-", "-."]):
        axes[0].plot(paths[name][:, 0], paths[name][:, 1], style, label=name)
    axes[0].set(xlabel="x", ylabel="y", title="25 s rollouts from the test run's start")
    axes[0].set_aspect("equal", "datalim")
    axes[0].legend(fontsize=8)
    for (name, _, _), style in zip(rows, ["--", ":", "-", "-."]):
        error = np.linalg.norm(paths[name][:, :2] - truth[:, :2], axis=1)
        axes[1].plot(t, error, style, label=name)
    axes[1].set(xlabel="t [s]", ylabel="planar error", title="distance to the simulated disk")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    options.output_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(options.output_dir / "physics_disk.png", dpi=110)
    print(f"saved physics_disk.png in {options.output_dir.name}/")
