"""
Second-order dynamics: Gauss' principle and learned constants
=============================================================

The rolling disk and the unicycle at the acceleration level. The state is
X = (q, q'), the output the acceleration q'', and differentiating the
velocity constraint A(q) q' = 0 gives the affine constraint
A(q) q'' = b(q, q') = -A'(q) q'. The true accelerations follow Gauss' principle
with the system's mass matrix M and include friction that the nominal model
(actuation only) lacks. We compare, over several seeds,

* a standard vector GP (kernel k I, no constraint);
* the NH GP with the Euclidean projector P = I - A^+ A;
* the NH GP with Gauss' principle: ``metric=system.mass_matrix``, the
  M-orthogonal projector P_M;
* the Gauss NH GP with wrong constants (the disk's radius and inertia, the
  unicycle's wheel alignment), as a user who guessed them would have it;
* the same, with the constraint's constant learned by the marginal likelihood
  from the wrong guess (a :class:`sknhgp.constraints.Parametric` constraint).

The inertia ratio I / m of the disk is a constant of the metric and can be
learned the same way (``disk.parametric_metric()``), but accelerations alone
hardly determine it: the learned free acceleration g absorbs any change of
P_M that keeps its range D_q, so the likelihood is nearly flat in it (it drifts
towards its bound even on noise-free data). It stays at its guess here.

Every model has the same kernel, a squared exponential on (angles,
velocities) plus a WhiteKernel, and as prior mean the frictionless
acceleration of its own nominal model (with the guessed constants for the last
two), and no data centring (``normalize_y=False``: the prior mean already
centres the targets, and centring on a constant fitted to the data does worse
here). Metrics on the test trajectory: the RMS acceleration error, the largest
violation ``|A q'' - b|`` of the true constraint, and the position error of a
second-order rollout of the learned model. Run
``python examples/plot_second_order.py --help`` for the options.
"""

import argparse
import time
from pathlib import Path

import numpy as np
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import NonholonomicGPRegressor, rollout_second_order
from sknhgp.kernels import ActiveDims
from sknhgp.systems import SecondOrderRollingDisk, SecondOrderUnicycle

# %%
# The systems, and the constants a user would guess
# -------------------------------------------------

# The wrong constants a user starts from (the truth: R = 1, I / m = 0.5, skew 0).
DISK_GUESS = {"radius": 0.8, "axle_inertia": 0.3}
UNICYCLE_GUESS = {"skew": 0.15}


def systems(n_train=60):
    """The true systems and the nominal ones with the guessed constants."""
    disk = SecondOrderRollingDisk(n_train=n_train)
    unicycle = SecondOrderUnicycle(n_train=n_train)
    return {
        "rolling disk": (disk, SecondOrderRollingDisk(n_train=n_train, **DISK_GUESS)),
        "unicycle": (unicycle, SecondOrderUnicycle(n_train=n_train, **UNICYCLE_GUESS)),
    }


# %%
# The models
# ----------
# One kernel for all, on the angles and velocities; the prior mean is each
# model's nominal acceleration.


def _kernel(system):
    """RBF on everything but the positions (the dynamics are translation invariant)."""
    n = system.n_coordinates
    dims = list(range(2, 2 * n))
    return C(1.0) * ActiveDims(RBF([1.0] * len(dims), (1e-2, 1e3)), dims) + WhiteKernel(
        1e-2, (1e-8, 1.0)
    )


def make_models(system, guess):
    """The compared estimators, by name."""
    kernel = _kernel(system)
    known = {"prior_mean": system.nominal_acceleration, "normalize_y": False}
    guessed = {"prior_mean": guess.nominal_acceleration, "normalize_y": False}
    fixed = {name + "_bounds": "fixed" for name in guess.parametric_constraint().learnable}
    # The inertia ratios stay at their guesses: the GP's free acceleration g absorbs
    # any change of P_M within D_q, so the likelihood is nearly flat in them.
    fixed_metric = {name + "_bounds": "fixed" for name in guess.parametric_metric().learnable}
    return {
        "standard GP": NonholonomicGPRegressor(kernel, **known),
        "NH GP, Euclidean": NonholonomicGPRegressor(kernel, constraint=system.constraint, **known),
        "NH GP, Gauss": NonholonomicGPRegressor(
            kernel, constraint=system.constraint, metric=system.mass_matrix, **known
        ),
        "NH GP, Gauss, guessed constants": NonholonomicGPRegressor(
            kernel,
            constraint=guess.parametric_constraint(**fixed),
            metric=guess.parametric_metric(**fixed_metric),
            **guessed,
        ),
        "NH GP, Gauss, learned constants": NonholonomicGPRegressor(
            kernel,
            constraint=guess.parametric_constraint(),
            metric=guess.parametric_metric(**fixed_metric),
            **guessed,
        ),
    }


# %%
# Metrics on the test trajectory
# ------------------------------


def true_constants(system):
    """The constants the learned models should find, keyed as constraint_params_."""
    constraint, metric = system.parametric_constraint(), system.parametric_metric()
    params = {f"constraint__{name}": getattr(constraint, name) for name in constraint.learnable}
    params.update({f"metric__{name}": getattr(metric, name) for name in metric.learnable})
    return params


def evaluate(model, system, t, truth):
    """Acceleration error, true-constraint violation and rollout error on the test trajectory."""
    n = system.n_coordinates
    predicted = model.predict(truth)
    A, b = system.constraint(truth)
    error = np.sqrt(np.mean(np.sum((predicted - system.acceleration(truth)) ** 2, axis=1)))
    violation = np.abs(np.einsum("ikn,in->ik", A, predicted) - b).max()
    states = rollout_second_order(model.predict, truth[0], t, rtol=1e-6, atol=1e-8)
    distance = np.linalg.norm(states[:, :2] - truth[:, :2], axis=1)
    return {
        "acceleration error": error,
        "max violation": violation,
        "mean rollout error": distance.mean(),
        "final rollout error": distance[-1],
    }, states[:, :n]


def compare(seeds, n_train=60, horizon=10.0, verbose=True):
    """Fit every model on every system and seed: metrics, learned constants, rollouts."""
    results = {}
    for system_name, (system, guess) in systems(n_train).items():
        system.test_horizon = horizon
        t, truth = system.test_trajectory()
        runs = results[system_name] = {
            "truth": truth,
            "metrics": {},
            "constants": {},
            "paths": {},
            "true constants": true_constants(system),
        }
        for seed in seeds:
            X, y = system.training_data(random_state=seed)
            for name, model in make_models(system, guess).items():
                start = time.perf_counter()
                model.fit(X, y)
                metrics, path = evaluate(model, system, t, truth)
                runs["metrics"].setdefault(name, []).append(metrics)
                runs["paths"].setdefault(name, path)  # the first seed's
                if model.constraint_params_ and "learned" in name:
                    runs["constants"].setdefault(name, []).append(model.constraint_params_)
                if verbose:
                    print(
                        f"{system_name}, seed {seed}, {name}: error "
                        f"{metrics['acceleration error']:.4f}, violation "
                        f"{metrics['max violation']:.1e} ({time.perf_counter() - start:.1f} s)",
                        flush=True,
                    )
    return results


def table(results):
    """Markdown tables of the mean metrics and of the learned constants."""
    lines = []
    for system_name, runs in results.items():
        keys = list(next(iter(runs["metrics"].values()))[0])
        lines += [
            f"**{system_name}** (mean over {len(next(iter(runs['metrics'].values())))} seeds)",
            "",
            "| model | " + " | ".join(keys) + " |",
            "|---" * (len(keys) + 1) + "|",
        ]
        for name, values in runs["metrics"].items():
            means = [np.mean([v[key] for v in values]) for key in keys]
            lines.append(f"| {name} | " + " | ".join(f"{m:.3g}" for m in means) + " |")
        for values in runs["constants"].values():
            for key, truth in runs["true constants"].items():
                learned = [v[key] for v in values if key in v]
                if learned:
                    lines.append("")
                    lines.append(
                        f"learned {key}: {np.mean(learned):.4f} +- {np.std(learned):.4f} "
                        f"(true {truth:.4f}, guessed start in the table's 4th row)"
                    )
        lines.append("")
    return "\n".join(lines)


def plot(results, directory="figures"):
    """The rollouts of the first seed against the truth, one panel per system."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5.5 * len(results), 4.5))
    for ax, (system_name, runs) in zip(np.atleast_1d(axes), results.items()):
        ax.plot(runs["truth"][:, 0], runs["truth"][:, 1], "k", lw=2.5, label="truth")
        for name, path in runs["paths"].items():
            ax.plot(path[:, 0], path[:, 1], lw=1.2, label=name)
        ax.set(
            title=f"{system_name}: rollouts from the test start",
            xlabel="x",
            ylabel="y",
            aspect="equal",
        )
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.tight_layout()
    path = Path(directory) / "second_order_rollouts.png"
    fig.savefig(path, dpi=110)
    return path


# %%
# Options: the number of seeds and of training samples (the defaults in a
# notebook, where the command line is the kernel's).


def options():
    parser = argparse.ArgumentParser(
        description="Second-order NH GPs: Gauss and learned constants."
    )
    parser.add_argument("--seeds", type=int, default=5, help="number of seeds (default 5)")
    parser.add_argument("--n-train", type=int, default=60, help="training samples (default 60)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument(
        "--output-dir", type=Path, default=Path("figures"), help="where the figure is saved"
    )
    return parser.parse_known_args()[0]


args = options()

# %%
# Fit every model on every system and seed
# -----------------------------------------

results = compare(list(range(args.seeds)), args.n_train, verbose=not args.quiet)
print(table(results))

# %%
# The rollouts of the first seed
# ------------------------------

try:
    args.output_dir.mkdir(parents=True, exist_ok=True)
    print(f"saved {plot(results, args.output_dir).name} in {args.output_dir.name}/")
except ImportError:
    print("matplotlib is not installed: no figure")
