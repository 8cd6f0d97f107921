"""
A kinematic car: the same comparison on a system with two wheels that must not slip
===================================================================================

A car with rear axle at (x, y), heading theta and steering angle psi: neither
wheel may slip sideways, two constraints (k = 2) on n = 4 coordinates:

    A(q) = [[sin theta,       -cos theta,       0,          0],
            [sin(theta + psi), -cos(theta + psi), -L cos psi, 0]].

We learn its field from 120 noisy samples along three true trajectories, with
the standard GP and the nonholonomic GP, and compare field error, constraint
violation and the planar error of rolled-out trajectories on a test trajectory.
The kernel acts on the angles (theta, psi) only, as a torus kernel: the field
is 2 pi periodic in both, and so is the prediction.
"""

import argparse
import time
from pathlib import Path

import numpy as np
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.gaussian_process.kernels import WhiteKernel

from sknhgp import NonholonomicGPRegressor
from sknhgp.kernels import torus_kernel
from sknhgp.metrics import evaluate_on_test_trajectory
from sknhgp.systems import KinematicCar

car = KinematicCar()
kernel = C(1.0) * torus_kernel(car.angles, [1.0, 1.0]) + WhiteKernel(1e-2)
models = {
    "nominal": None,
    "standard GP": NonholonomicGPRegressor(kernel, normalize_y=True),
    "NH GP": NonholonomicGPRegressor(kernel, constraint=car.constraint, normalize_y=True),
}

start = time.perf_counter()
results, curves = {name: [] for name in models}, {}
for seed in range(3):
    X, y = car.training_data(random_state=seed)
    for name, model in models.items():
        field = car.nominal_field if model is None else model.fit(X, y).predict
        metrics, seed_curves = evaluate_on_test_trajectory(car, field)
        results[name].append(metrics)
        curves.setdefault(name, seed_curves)
    print(f"seed {seed} done ({time.perf_counter() - start:.1f} s)", flush=True)

# %%
# Mean over the seeds:
for name, runs in results.items():
    mean = {key: np.mean([run[key] for run in runs]) for key in runs[0]}
    print(
        f"{name:12s} mean field error {mean['mean field error']:.4f}   "
        f"max |A f| {mean['max constraint violation']:.1e}   "
        f"mean planar error {mean['mean planar error']:.3f}   "
        f"final planar error {mean['final planar error']:.3f}"
    )

# %%
# The trajectories of the first seed in the plane, and the planar error.
try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:  # plotting is an optional extra
    plt = None
if plt is not None:
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    true = curves["nominal"]["true_trajectory"]
    left.plot(true[:, 0], true[:, 1], "k", lw=2.5, label="true")
    for name, c in curves.items():
        left.plot(c["trajectory"][:, 0], c["trajectory"][:, 1], label=name)
        right.plot(c["t"], c["Delta"], label=name)
    left.set(xlabel="x", ylabel="y", title="Kinematic car: trajectories", aspect="equal")
    right.set(xlabel="t", ylabel=r"$\Delta(t)$", title="Planar tracking error")
    left.legend(fontsize=8)
    fig.tight_layout()
    parser = argparse.ArgumentParser(description="The kinematic car.")
    parser.add_argument("--output-dir", type=Path, default=Path("figures"))
    output_dir = parser.parse_known_args()[0].output_dir  # the defaults in a notebook
    output_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(output_dir / "kinematic_car.png", dpi=110)
    print(f"saved kinematic_car.png in {output_dir.name}/")
