"""
The vertical rolling disk: the paper's experiment, reproduced
=============================================================

A disk rolls upright on the plane without slipping. Its configuration is
q = (x, y, phi, theta): contact point, heading and rolling angle, and rolling
without slipping means A(q) q' = 0 with

    A(q) = [[1, 0, 0, -R cos phi],
            [0, 1, 0, -R sin phi]].

Section V of Beckers, Bloch and Colombo learns the disk's vector field from
120 noisy samples and compares a standard vector GP (kernel k(q, q') I, one GP
per output with its own hyperparameters) with the nonholonomic GP (kernel
P(q) k(q, q') P(q')). We run the same protocol over several seeds with:

* the nominal model f_nom (no learning);
* the paper's standard GP: scikit-learn's GaussianProcessRegressor per output;
* ``NonholonomicGPRegressor(constraint=None)``: the standard vector GP with
  hyperparameters shared by the outputs;
* ``NonholonomicGPRegressor(constraint=disk.constraint)``: the NH GP, kernel in
  ambient coordinates, ambient noise model;
* ``AdaptedCoordinatesGPRegressor(basis=disk.basis)``: the NH GP as the paper
  trains it, independent GPs on nu = B(q)^+ y mapped back through B(q).

Every model uses the paper's kernel: a squared exponential on (phi, theta) with
one length scale per angle, plus a WhiteKernel for the observation noise, and
learns the whole field (the paper's signal variances, about 1, say so) from
centred and scaled targets.
Run ``python examples/plot_rolling_disk.py --help`` for the options.
"""

import argparse
import time
from pathlib import Path

import numpy as np
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.multioutput import MultiOutputRegressor

from sknhgp import AdaptedCoordinatesGPRegressor, NonholonomicGPRegressor
from sknhgp.kernels import ActiveDims
from sknhgp.metrics import evaluate_on_test_trajectory, field_error
from sknhgp.systems import VerticalRollingDisk

# The paper's Table 2, for comparison.
PAPER = {
    "nominal": [np.nan, np.nan, np.nan, 0.449343, 1.302615],
    "standard GP (per output)": [0.067409, 5.873109e-2, 2.722539e-1, 0.373659, 0.868002],
    "NH GP, adapted coordinates": [0.035205, 0, 0, 0.148855, 0.194430],
}


def make_models(disk):
    """The models compared, by name (None stands for the nominal model)."""
    kernel = C(1.0) * ActiveDims(RBF([1.0, 1.0], (1e-2, 1e3)), [2, 3]) + WhiteKernel(1e-2)
    # Every model centres and scales its targets (each in its own admissible way).
    return {
        "nominal": None,
        "standard GP (per output)": MultiOutputRegressor(
            GaussianProcessRegressor(kernel, normalize_y=True)
        ),
        "standard GP (shared)": NonholonomicGPRegressor(kernel, normalize_y=True),
        "NH GP": NonholonomicGPRegressor(kernel, constraint=disk.constraint, normalize_y=True),
        "NH GP, adapted coordinates": AdaptedCoordinatesGPRegressor(
            kernel, basis=disk.basis, normalize_y=True
        ),
    }


def evaluate(disk, field):
    """Table 2's metrics of a vector field on the test trajectory, and its curves."""
    metrics, curves = evaluate_on_test_trajectory(disk, field)
    q_true = curves["true_trajectory"]
    F, F_true = field(q_true), disk.true_field(q_true)
    # Where the planar error comes from: the heading rate phi' drives it, and the
    # constraint says nothing about phi'; it ties (x', y') to theta'.
    metrics["mean heading-rate error"] = float(np.mean(np.abs(F[:, 2] - F_true[:, 2])))
    metrics["mean planar-velocity error"] = float(np.mean(field_error(F[:, :2], F_true[:, :2])))
    return metrics, curves


def compare(seeds, disk=None, verbose=True):
    """Fit every model on every seed's data.

    Returns metrics (model -> list over seeds) and curves (model -> the first
    seed's curves, with ``Delta_all``, Delta(t) of every seed).
    """
    disk = VerticalRollingDisk() if disk is None else disk
    metrics, curves = {}, {}
    for seed in seeds:
        X, y = disk.training_data(random_state=seed)
        for name, model in make_models(disk).items():
            start = time.perf_counter()
            field = disk.nominal_field if model is None else model.fit(X, y).predict
            values, seed_curves = evaluate(disk, field)
            metrics.setdefault(name, []).append(values)
            if seed == seeds[0]:
                curves[name] = dict(seed_curves, Delta_all=[])
            curves[name]["Delta_all"].append(seed_curves["Delta"])
            if verbose:
                print(f"  seed {seed}  {name:28s} mean e_f {values['mean field error']:.4f}"
                      f"  max e_nh {values['max constraint violation']:.1e}"
                      f"  mean Delta {values['mean planar error']:.3f}"
                      f"  ({time.perf_counter() - start:.1f} s)", flush=True)
    return metrics, curves


def table(metrics):
    """Mean and spread over seeds of each metric, with the paper's numbers."""
    names = list(next(iter(metrics.values()))[0])
    lines = ["| model | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for model, runs in metrics.items():
        values = np.array([[run[n] for n in names] for run in runs])
        cells = [f"{m:.3g} ± {s:.2g}" for m, s in zip(values.mean(0), values.std(0))]
        lines.append(f"| {model} | " + " | ".join(cells) + " |")
    for model, values in PAPER.items():
        values = values + [np.nan] * (len(names) - len(values))
        cells = ["—" if np.isnan(v) else f"{v:.3g}" for v in values]
        lines.append(f"| paper: {model} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(curves, output_dir):
    """The paper's four figures, saved as PNG files in output_dir."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    output_dir.mkdir(parents=True, exist_ok=True)
    shown = ["nominal", "standard GP (per output)", "NH GP", "NH GP, adapted coordinates"]
    t, q_true = curves["nominal"]["t"], curves["nominal"]["true_trajectory"]
    paths = []

    def save(fig, name):  # figures stay open, for the documentation's gallery
        path = output_dir / f"rolling_disk_{name}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        paths.append(path)

    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(q_true[:, 0], q_true[:, 1], "k", lw=2.5, label="true")
    for name in shown:
        q = curves[name]["trajectory"]
        ax.plot(q[:, 0], q[:, 1], label=name)
    ax.set(xlabel="x", ylabel="y", title="Trajectories in the plane (first seed)", aspect="equal")
    ax.legend(fontsize=7, loc="lower left", framealpha=0.9)
    save(fig, "trajectories")

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name in shown:
        runs = np.array(curves[name]["Delta_all"])
        (line,) = ax.plot(t, runs.mean(axis=0), label=name)
        ax.fill_between(t, runs.min(axis=0), runs.max(axis=0), color=line.get_color(), alpha=0.12)
    ax.set(xlabel="t", ylabel=r"$\Delta(t)$",
           title=f"Planar tracking error: mean and range over {len(runs)} seeds")
    ax.legend(fontsize=8)
    save(fig, "planar_error")

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name in shown[1:]:
        # exact zeros (the adapted variant) cannot be drawn on a log axis
        ax.semilogy(t, np.maximum(curves[name]["e_nh"], 1e-18), label=name)
    ax.set(xlabel="t (along the test trajectory)", ylabel=r"$\|A(q)\hat f(q)\|$",
           title="Constraint violation (values below 1e-18 drawn at 1e-18)")
    ax.legend(fontsize=8)
    save(fig, "constraint_violation")

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name in shown:
        ax.plot(t, curves[name]["e_f"], label=name)
    ax.set(xlabel="t (along the test trajectory)", ylabel=r"$\|\hat f(q) - f^\star(q)\|$",
           title="Field error (first seed)")
    ax.legend(fontsize=8)
    save(fig, "field_error")
    return paths


def main():
    parser = argparse.ArgumentParser(description="The paper's rolling-disk experiment.")
    parser.add_argument("--seeds", type=int, default=10, help="number of data seeds")
    parser.add_argument("--output-dir", type=Path, default=Path("figures"))
    parser.add_argument("--no-plots", action="store_true")
    args = parser.parse_args()
    start = time.perf_counter()
    print(f"Vertical rolling disk, paper protocol, {args.seeds} seeds")
    metrics, curves = compare(list(range(args.seeds)))
    print("\nTable 2 (mean ± std over seeds; the paper's single run below):\n")
    print(table(metrics))
    if not args.no_plots:
        for path in plot(curves, args.output_dir):
            print(f"saved {path}")
    print(f"\ntotal time {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
