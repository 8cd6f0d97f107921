"""
The vertical rolling disk: the paper's experiment, reproduced
=============================================================

A disk rolls upright on the plane without slipping. Its configuration is
q = (x, y, phi, theta): contact point, heading and rolling angle. Rolling
without slipping is A(q) q' = 0 with

    A(q) = [[1, 0, 0, -R cos phi],
            [0, 1, 0, -R sin phi]],

so the contact point moves at R theta' along the heading and never sideways.
Section V of Beckers, Bloch and Colombo learns the disk's vector field from 120
noisy samples and compares a standard vector GP (kernel k(q, q') I, one GP per
output) with the nonholonomic GP (kernel P(q) k(q, q') P(q'), trained in the
adapted coordinates nu = B(q)^+ y). We run that protocol over 10 data seeds
and compare six models:

* the nominal model f_nom (no learning);
* the paper's standard GP: scikit-learn's GaussianProcessRegressor per output;
* ``NonholonomicGPRegressor(constraint=None)``: the standard vector GP with
  hyperparameters shared by the outputs;
* ``NonholonomicGPRegressor(constraint=disk.constraint)``: the NH GP, kernel in
  ambient coordinates;
* the same with ``output_covariance="pooled"``, the package's recommendation: a
  kernel the outputs share (with a learned scale per output) plus a kernel of
  each output's own, K_NH = P(q) [k(q, q') W + sum_a k_a(q, q') w_a e_a e_a^T] P(q')
  (user guide, "Output covariance");
* ``AdaptedCoordinatesGPRegressor(basis=disk.basis)``: the NH GP as the paper
  trains it, one GP per adapted coordinate, mapped back through B(q).

From the command line, ``python examples/plot_rolling_disk.py --help`` lists
the options (number of seeds, where the figures go).
"""

# %%
# The protocol, as the paper's numbers pin it down
# ------------------------------------------------
# The paper leaves two choices unstated that its own tables identify, and
# :class:`~sknhgp.systems.VerticalRollingDisk` follows them:
#
# * **The test trajectory starts at the first training start (0, 0, 0.2, 0.1).**
#   From there the nominal model's mean and final planar errors over T = 25 are
#   Table 2's nominal row to six digits (printed below; from (0, 0, 0, 0) they
#   would be 0.402 and 1.22).
# * **The training trajectories are 10 s long.** Table 1's noise variances are
#   in normalised units: times each target's variance they give back
#   sigma^2 = 9e-4, so the fits saw sigma = 0.03 as stated, and the x' and y'
#   noise levels (0.00198, 0.00409) are those of a 10 s horizon.
#
# The test trajectory then runs 15 s past the training data. That is where the
# kernel matters: the squared exponential in the chart (phi, theta) extrapolates
# the standard GP to a mean field error of 0.57 (the paper has 0.067), while the
# periodic kernel on the torus S^1 x S^1, which the paper names as the intrinsic
# choice, reproduces the paper's standard-GP row. Every model uses it, with a
# length scale per angle, a signal variance and a WhiteKernel for the noise,
# and centres and scales its targets (``normalize_y=True``).

import argparse
import time
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.multioutput import MultiOutputRegressor

from sknhgp import AdaptedCoordinatesGPRegressor, NonholonomicGPRegressor, rollout
from sknhgp.kernels import ActiveDims, torus_kernel
from sknhgp.metrics import evaluate_on_test_trajectory, field_error, planar_error
from sknhgp.systems import VerticalRollingDisk

disk = VerticalRollingDisk()
nominal, _ = evaluate_on_test_trajectory(disk, disk.nominal_field)
print(
    f"nominal model from {disk.test_initial_condition}: mean planar error "
    f"{nominal['mean planar error']:.6f}, final {nominal['final planar error']:.6f} "
    "(paper: 0.449343, 1.302615)"
)
origin = VerticalRollingDisk(test_initial_condition=(0.0, 0.0, 0.0, 0.0))
elsewhere, _ = evaluate_on_test_trajectory(origin, origin.nominal_field)
print(
    f"from (0, 0, 0, 0) instead: {elsewhere['mean planar error']:.3f}, final "
    f"{elsewhere['final planar error']:.3f}"
)

# %%
# The models
# ----------
# One fixed colour per model, in every figure. The paper's NH GP is the
# adapted-coordinates one; its Table 2 is kept for comparison.

PAPER = {  # Table 2 of the paper: field err., mean / max violation, mean / final planar err.
    "nominal": [np.nan, np.nan, np.nan, 0.449343, 1.302615],
    "standard GP (per output)": [0.067409, 5.873109e-2, 2.722539e-1, 0.373659, 0.868002],
    "NH GP, adapted coordinates": [0.035205, 0, 0, 0.148855, 0.194430],
}
TABLE = [
    "mean field error",
    "mean constraint violation",
    "max constraint violation",
    "mean planar error",
    "final planar error",
]
COLOURS = {
    "nominal": "tab:gray",
    "standard GP (per output)": "tab:orange",
    "standard GP (shared)": "tab:brown",
    "NH GP": "tab:blue",
    "NH GP, pooled": "tab:purple",
    "NH GP, adapted coordinates": "tab:green",
}


def periodic_kernel():
    """Signal variance times a periodic kernel on (phi, theta), plus noise."""
    return C(1.0) * torus_kernel([2, 3]) + WhiteKernel(1e-2)


def chart_kernel():
    """The paper's squared exponential in the chart (phi, theta), plus noise."""
    return C(1.0) * ActiveDims(RBF([1.0, 1.0], (1e-2, 1e3)), [2, 3]) + WhiteKernel(1e-2)


def make_models(disk, kernel):
    """The compared models, by name (None stands for the nominal model)."""
    return {
        "nominal": None,
        "standard GP (per output)": MultiOutputRegressor(
            GaussianProcessRegressor(kernel, normalize_y=True)
        ),
        "standard GP (shared)": NonholonomicGPRegressor(kernel, normalize_y=True),
        "NH GP": NonholonomicGPRegressor(kernel, constraint=disk.constraint, normalize_y=True),
        "NH GP, pooled": NonholonomicGPRegressor(
            kernel, constraint=disk.constraint, normalize_y=True, output_covariance="pooled"
        ),
        "NH GP, adapted coordinates": AdaptedCoordinatesGPRegressor(
            kernel, basis=disk.basis, normalize_y=True
        ),
    }


# %%
# Metrics, and what drives the planar error
# -----------------------------------------
# Table 2's metrics are computed on the true test trajectory. The planar error
# Delta(t) is driven by the heading: a bias b in the heading rate phi' turns
# the predicted path away from the true one by b t, and the rolling constraint
# says nothing about phi' (it ties x' and y' to theta'). So besides Table 2 we
# record the size of the *signed* mean heading-rate error (a bias, which
# integrates to a heading drift, where a zero-mean error would average out)
# and two hybrid rollouts: the
# model with the true heading rate, and the true field with the model's heading
# rate. They split the planar error into its two causes.


def with_heading(base, heading):
    """The field ``base`` with the heading rate phi' of the field ``heading``."""

    def hybrid(Q):
        F = np.array(base(Q))
        F[:, 2] = heading(Q)[:, 2]
        return F

    return hybrid


def evaluate(disk, field, hybrids=True):
    """Table 2's metrics of a field on the test trajectory, the heading
    diagnostic, and the curves."""
    metrics, curves = evaluate_on_test_trajectory(disk, field)
    t, q_true = curves["t"], curves["true_trajectory"]
    F, F_true = field(q_true), disk.true_field(q_true)
    metrics["heading-rate bias"] = float(abs(np.mean(F[:, 2] - F_true[:, 2])))
    metrics["planar-velocity error"] = float(np.mean(field_error(F[:, :2], F_true[:, :2])))
    if hybrids:
        for name, hybrid in (
            ("planar error, true phi'", with_heading(field, disk.true_field)),
            ("planar error, only phi' learned", with_heading(disk.true_field, field)),
        ):
            metrics[name] = float(np.mean(planar_error(rollout(hybrid, q_true[0], t), q_true)))
    return metrics, curves


def fit_and_evaluate(disk, kernel, seed, hybrids):
    """Every model fitted on one seed's data and evaluated: (name, metrics,
    curves, seconds) per model."""
    X, y = disk.training_data(random_state=seed)
    results = []
    for name, model in make_models(disk, kernel).items():
        start = time.perf_counter()
        field = disk.nominal_field if model is None else model.fit(X, y).predict
        values, curves = evaluate(disk, field, hybrids and model is not None)
        results.append((name, values, dict(curves, X=X), time.perf_counter() - start))
    return results


def compare(disk, kernel, seeds, hybrids=True, verbose=True, n_jobs=-1):
    """Fit every model on every seed's data, the seeds in parallel: metrics
    (model -> list over seeds) and curves (model -> list over seeds)."""
    metrics, curves = {}, {}
    jobs = (delayed(fit_and_evaluate)(disk, kernel, seed, hybrids) for seed in seeds)
    # the seeds' results in order, each as soon as it is ready
    for seed, results in zip(seeds, Parallel(n_jobs, return_as="generator")(jobs)):
        for name, values, seed_curves, seconds in results:
            metrics.setdefault(name, []).append(values)
            curves.setdefault(name, []).append(seed_curves)
            if verbose:
                print(
                    f"  seed {seed}  {name:28s} field error {values['mean field error']:.4f}"
                    f"  max violation {values['max constraint violation']:.1e}"
                    f"  planar error {values['mean planar error']:.3f}"
                    f"  ({seconds:.1f} s)",
                    flush=True,
                )
    return metrics, curves


def summary(metrics, names):
    """Mean and std over seeds: model -> {metric: (mean, std)}."""
    return {
        model: {
            n: (np.mean([r[n] for r in runs]), np.std([r[n] for r in runs]))
            for n in names
            if n in runs[0]
        }
        for model, runs in metrics.items()
    }


def table(metrics, names=TABLE, paper=True):
    """A markdown table: mean ± std over seeds, and the paper's single run."""
    lines = ["| model | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for model, values in summary(metrics, names).items():
        cells = [f"{values[n][0]:.3g} ± {values[n][1]:.2g}" if n in values else "—" for n in names]
        lines.append(f"| {model} | " + " | ".join(cells) + " |")
    for model, values in PAPER.items() if paper else ():
        cells = ["—" if np.isnan(v) else f"{v:.3g}" for v in values]
        lines.append(f"| *paper:* {model} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def median_seed(metrics, model="NH GP"):
    """The seed (index) whose mean planar error for ``model`` is the median one."""
    errors = np.array([run["mean planar error"] for run in metrics[model]])
    return int(np.argsort(errors)[(len(errors) - 1) // 2])


# %%
# Table 1 identifies the training horizon
# ---------------------------------------
# The paper's standard GP is one scikit-learn GP per output with its kernel
# and normalised targets. The noise variances it learns (in normalised units)
# at a 10 s horizon are Table 1's, output by output; at 25 s the x' and y'
# ones are not. The check fits those GPs on 10 seeds for each horizon.

TABLE_1_NOISE = [0.00198, 0.00409, 0.0939, 0.0583]


def noise_levels(disk, seed):
    """One seed's learned WhiteKernel level of each output (normalised)."""
    X, y = disk.training_data(random_state=seed)
    return [
        GaussianProcessRegressor(chart_kernel(), normalize_y=True)
        .fit(X, y[:, j])
        .kernel_.k2.noise_level
        for j in range(y.shape[1])
    ]


def learned_noise(disk, seeds, n_jobs=-1):
    """Median over seeds of each output's learned WhiteKernel level (normalised)."""
    levels = Parallel(n_jobs)(delayed(noise_levels)(disk, seed) for seed in seeds)
    return np.median(levels, axis=0)


print("learned noise variances, per output (x', y', phi', theta'), median of 10 seeds:")
print(f"  {'the paper, Table 1':18s} {np.array(TABLE_1_NOISE)}")
for horizon in (10.0, 25.0):
    noise = learned_noise(VerticalRollingDisk(train_horizon=horizon), range(10))
    print(f"  {f'{horizon:g} s horizon':18s} {np.round(noise, 5)}")

# %%
# Options: the number of seeds and where the figures go (the defaults in a
# notebook, where the command line is the kernel's).


def options():
    parser = argparse.ArgumentParser(description="The paper's rolling-disk experiment.")
    parser.add_argument("--seeds", type=int, default=10, help="number of data seeds")
    parser.add_argument(
        "--output-dir", type=Path, default=Path("figures"), help="where the figures are saved"
    )
    parser.add_argument("--no-plots", action="store_true", help="save no figures")
    parser.add_argument(
        "--n-jobs", type=int, default=-1, help="seeds fitted in parallel (-1: one per core)"
    )
    return parser.parse_known_args()[0]


args = options()
seeds = list(range(args.seeds))
clock = time.perf_counter()

# %%
# The headline table: the paper's protocol
# ----------------------------------------

print(
    f"Paper protocol: {disk.train_horizon:g} s training horizon, test from "
    f"{disk.test_initial_condition} for T = {disk.test_horizon:g}, periodic kernel, "
    f"{len(seeds)} seeds"
)
headline, headline_curves = compare(disk, periodic_kernel(), seeds, n_jobs=args.n_jobs)
print("\nTable 2 (mean ± std over seeds; the paper's single run below):\n")
print(table(headline))
standard_planar = np.mean(
    [run["mean planar error"] for run in headline["standard GP (per output)"]]
)
for model in ("NH GP", "NH GP, pooled", "NH GP, adapted coordinates"):
    planar = np.mean([run["mean planar error"] for run in headline[model]])
    print(
        f"{model} / standard GP (per output), mean planar error: "
        f"{planar / standard_planar:.2f} (the paper: 0.40)"
    )

# %%
# What drives the planar error
# ----------------------------
# The field error halves, as in the paper, but the planar error gains less.
# The diagnostic shows why. Given the true heading rate, the NH GPs track the
# path several times better than the standard GP: that is what the constraint
# buys, the rolling speed. Given only their learned heading rate (the rest
# true), the NH GPs keep almost their whole planar error. In adapted
# coordinates nu_2 = phi' exactly, so the adapted NH GP's heading model *is*
# the standard GP's output 3 (the same GP on the same targets; the paper's
# Table 1 lists the same hyperparameters for both). Its planar gain can only
# come from the rolling speed.

DIAGNOSTIC = [
    "heading-rate bias",
    "planar-velocity error",
    "mean planar error",
    "planar error, true phi'",
    "planar error, only phi' learned",
]
learned = {name: runs for name, runs in headline.items() if name != "nominal"}
print("\nWhat drives the planar error (heading-rate bias: |mean phi' error| on the test)\n")
print(table(learned, DIAGNOSTIC, paper=False))
for model, runs in learned.items():
    planar, bias = ([run[key] for run in runs] for key in ("mean planar error", DIAGNOSTIC[0]))
    print(
        f"{model}: correlation over seeds of the planar error with |heading-rate bias| "
        f"{np.corrcoef(planar, bias)[0, 1]:.2f}"
    )

# %%
# The paper's squared exponential at 10 s
# ---------------------------------------
# The same protocol with the squared exponential in the chart (phi, theta): the
# test trajectory runs 15 s past the data, and this kernel extrapolates worse.

print(f"\n10 s training horizon, squared exponential in the chart, {len(seeds)} seeds\n")
chart, _ = compare(disk, chart_kernel(), seeds, hybrids=False, verbose=False, n_jobs=args.n_jobs)
print(table(chart, paper=False))

# %%
# A 25 s training horizon
# -----------------------
# With training trajectories as long as the test one the data cover every
# angle the test visits, nothing is extrapolated, and the squared exponential
# in the chart does as well as the periodic kernel. The NH GPs still halve the
# field error; their planar gain is within the seed-to-seed spread.

long_disk = VerticalRollingDisk(train_horizon=25.0)
print(f"\n25 s training horizon, squared exponential in the chart, {len(seeds)} seeds\n")
long, long_curves = compare(
    long_disk, chart_kernel(), seeds, hybrids=False, verbose=False, n_jobs=args.n_jobs
)
print(table(long, paper=False))

# %%
# Figures
# -------
# The trajectories and the error along the test trajectory are drawn for the
# seed whose NH GP planar error is the median one; the planar error for every
# seed; the summary chart beside the paper's values.


def plot(metrics, curves, disk, output_dir):
    """The paper's four figures and a summary chart, saved as PNG in output_dir."""
    import matplotlib.pyplot as plt

    output_dir.mkdir(parents=True, exist_ok=True)
    seed = median_seed(metrics)
    learned = [name for name in metrics if name != "nominal"]
    reference = curves["nominal"][seed]
    t, q_true = reference["t"], reference["true_trajectory"]
    end = disk.train_horizon
    paths = []

    def save(fig, name, rect=(0, 0, 1, 1)):  # figures stay open, for the gallery
        path = output_dir / f"rolling_disk_{name}.png"
        fig.tight_layout(rect=rect)
        fig.savefig(path, dpi=120)
        paths.append(path)

    def training_end(ax):
        ax.axvline(end, color="k", ls=":", lw=1)
        ax.annotate(
            "training data end",
            (end, 1),
            xycoords=("data", "axes fraction"),
            xytext=(3, -12),
            textcoords="offset points",
            fontsize=7,
        )

    fig, ax = plt.subplots(figsize=(8, 5.5))
    X = reference["X"]
    ax.plot(X[:, 0], X[:, 1], ".", color="0.75", ms=4, label="training states")
    ax.plot(q_true[:, 0], q_true[:, 1], "k", lw=2.5, label="true")
    ax.plot(*q_true[np.searchsorted(t, end), :2], "k|", ms=14, mew=2)
    for name in metrics:
        q = curves[name][seed]["trajectory"]
        ax.plot(q[:, 0], q[:, 1], color=COLOURS[name], label=name)
    ax.set(
        xlabel="x",
        ylabel="y",
        aspect="equal",
        title=f"Trajectories in the plane (seed {seed}, the median NH GP)",
    )
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1))
    save(fig, "trajectories")

    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    for name in metrics:
        runs = np.array([c["Delta"] for c in curves[name]])
        ax.plot(t, runs.mean(axis=0), color=COLOURS[name], label=name)
        ax.fill_between(
            t,
            np.percentile(runs, 25, axis=0),
            np.percentile(runs, 75, axis=0),
            color=COLOURS[name],
            alpha=0.15,
        )
    training_end(ax)
    ax.set(
        xlabel="t",
        ylabel=r"$\Delta(t)$",
        title=f"Planar error: mean and interquartile band over {len(runs)} seeds",
    )
    ax.legend(fontsize=7)
    save(fig, "planar_error")

    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    for name in learned:  # exact zeros cannot be drawn on a log axis
        ax.semilogy(
            t, np.maximum(curves[name][seed]["e_nh"], 1e-18), color=COLOURS[name], label=name
        )
    training_end(ax)
    ax.set(
        xlabel="t (along the test trajectory)",
        ylabel=r"$\|A(q)\hat f(q)\|$",
        title=f"Constraint violation (seed {seed}; below 1e-18 drawn at 1e-18)",
    )
    ax.legend(fontsize=7)
    save(fig, "constraint_violation")

    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    for name in learned:
        ax.plot(t, curves[name][seed]["e_f"], color=COLOURS[name], label=name)
    training_end(ax)
    ax.set(
        xlabel="t (along the test trajectory)",
        ylabel=r"$\|\hat f(q) - f^\star(q)\|$",
        title=f"Field error (seed {seed})",
    )
    ax.legend(fontsize=7)
    save(fig, "field_error")

    shown = [
        "mean field error",
        "max constraint violation",
        "mean planar error",
        "final planar error",
    ]
    stats = summary(metrics, shown)
    fig, axes = plt.subplots(1, len(shown), figsize=(11, 3.8))
    names = list(metrics)
    for ax, metric in zip(axes, shown):
        for i, name in enumerate(names):
            mean, std = stats[name][metric]
            ax.bar(i, mean, yerr=std, color=COLOURS[name], capsize=3, label=name)
            paper = PAPER.get(name, [np.nan] * len(TABLE))[TABLE.index(metric)]
            if np.isfinite(paper):
                ax.plot(i, paper, "kD", ms=6, label="the paper" if i == 0 else None)
        ax.set_xticks([])
        ax.set_title(metric, fontsize=9)
    handles, labels = axes[-1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=7)
    fig.suptitle(
        f"Table 2: mean ± std over {len(curves['nominal'])} seeds, beside the paper's single run",
        fontsize=9,
    )
    save(fig, "summary", rect=(0, 0.08, 1, 1))
    return paths


if not args.no_plots:
    for path in plot(headline, headline_curves, disk, args.output_dir):
        print(f"saved {path.name} in {args.output_dir.name}/")
print(f"\ntotal time {time.perf_counter() - clock:.0f} s")
