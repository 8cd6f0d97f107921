"""Accuracy of the output covariance inside K_NH, against the standard GPs.

For every system, over ``--seeds`` data seeds, the field error (mean over
the test trajectory's states) and the rollout error (mean planar distance of
the rolled-out test trajectory) of:

* the independent standard GPs, one scikit-learn GaussianProcessRegressor
  per output (each its own hyperparameters);
* the standard vector GP (constraint=None) with the output covariance
  shared (W = I) and with each learned output covariance;
* the NH GP (the true constraint) with W = I, and with each learned output
  covariance.

All models use C * k + WhiteKernel and normalize_y=True: the squared
exponential with a length scale per coordinate (the periodic torus kernel on
the disk's two angles, as in the paper's reproduction), and for commanded
systems the control-affine kernel on [q, u]. It prints, per system, each
model's mean error and its ratio to the best standard GP, and the NH GP with
the recommended output covariance against that best.

With ``--sparse M`` the sparse NH GP (M inducing points, k-means) joins, with
every structure asked for.

With ``--angles-kept`` the NH GPs use Gauss' principle's metric with 1e3 on
the system's angles (the constraint corrects the positions' rates, not an
angle's; see bench_metric.py).

Usage: python benchmarks/bench_accuracy.py [--seeds 10] [--jobs 2]
[--structures shared diagonal full lmc2 independent pooled] [--sparse M]
[--angles-kept]
"""

import argparse
import time
import warnings

import numpy as np
from joblib import Parallel, delayed
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.multioutput import MultiOutputRegressor

from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor, rollout
from sknhgp.constraints import DiagonalMetric
from sknhgp.kernels import ActiveDims, control_affine_kernel, torus_kernel
from sknhgp.metrics import evaluate_on_test_trajectory, field_error
from sknhgp.systems import (
    ChaplyginSleigh,
    CommandedCar,
    CommandedUnicycle,
    KinematicCar,
    OmnidirectionalRobot,
    Unicycle,
    VerticalRollingDisk,
)

STRUCTURES = {
    "shared": "shared",
    "diagonal": "diagonal",
    "full": "full",
    "lmc2": ["full", "full"],
    "independent": "independent",
    "pooled": "pooled",
}


def systems():
    """name -> (system, kernel factory)."""

    def rbf(n):
        return lambda: C(1.0) * RBF([1.0] * n, (1e-2, 1e3)) + WhiteKernel(1e-2)

    def torus():
        return C(1.0) * torus_kernel([2, 3]) + WhiteKernel(1e-2)

    def commanded(robot):
        n = len(robot.coordinates)
        inputs = list(range(n, n + len(robot.inputs)))
        state = C(1.0) * ActiveDims(RBF([1.0] * n, (1e-2, 1e3)), list(range(n)))
        return lambda: control_affine_kernel(state, inputs) + WhiteKernel(1e-2)

    unicycle, car = CommandedUnicycle(), CommandedCar()
    return {
        "disk, 10 s": (VerticalRollingDisk(), torus),
        "disk, 25 s": (VerticalRollingDisk(train_horizon=25.0), torus),
        "unicycle": (Unicycle(), rbf(3)),
        "sleigh": (ChaplyginSleigh(), rbf(3)),
        "car": (KinematicCar(), rbf(4)),
        "omnidirectional": (OmnidirectionalRobot(), rbf(3)),
        "commanded unicycle": (unicycle, commanded(unicycle)),
        "commanded car": (car, commanded(car)),
    }


def angles_kept(system):
    """Gauss' principle's metric with 1e3 on the system's angles, 1 on the rest:
    the constraint corrects the positions' rates, never an angle's."""
    weights = np.ones(len(system.coordinates))
    weights[list(system.angles)] = 1e3
    return DiagonalMetric(weights)


def models(system, kernel, structures, n_inducing=None, seed=0, keep_angles=False):
    """name -> estimator (with ``n_inducing``, the sparse NH GP too; with
    ``keep_angles`` the NH GPs' metric is :func:`angles_kept`)."""
    metric = angles_kept(system) if keep_angles else None
    out = {
        "independent GPs": MultiOutputRegressor(
            GaussianProcessRegressor(kernel(), normalize_y=True)
        )
    }
    for name in structures:
        spec = STRUCTURES[name]
        out[f"standard, {name}"] = NonholonomicGPRegressor(
            kernel(), normalize_y=True, output_covariance=spec
        )
    for name in structures:
        spec = STRUCTURES[name]
        out[f"NH, {name}"] = NonholonomicGPRegressor(
            kernel(),
            constraint=system.constraint,
            metric=metric,
            normalize_y=True,
            output_covariance=spec,
        )
    for name in structures if n_inducing else ():
        out[f"sparse NH, {name}"] = SparseNonholonomicGPRegressor(
            kernel(),
            constraint=system.constraint,
            metric=metric,
            normalize_y=True,
            output_covariance=STRUCTURES[name],
            n_inducing=n_inducing,
            random_state=seed,
        )
    return out


def errors(system, predict):
    """(field error, rollout error) on the system's test trajectory."""
    if hasattr(system, "inputs"):  # commanded: X = [q, u]
        t, u, truth = system.test_trajectory()
        X = np.hstack([truth, u])
        field = float(np.mean(field_error(predict(X), system.field(X))))
        learned = rollout(predict, truth[0], t, control=u)
        planar = float(np.mean(np.linalg.norm(learned[:, :2] - truth[:, :2], axis=1)))
        return field, planar
    metrics, _ = evaluate_on_test_trajectory(system, predict)
    return metrics["mean field error"], metrics["mean planar error"]


def run(name, seed, structures, n_inducing=None, keep_angles=False):
    system, kernel = systems()[name]
    X, y = system.training_data(random_state=seed)
    out = {}
    candidates = models(system, kernel, structures, n_inducing, seed, keep_angles)
    for model_name, model in candidates.items():
        start = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model.fit(X, y)
            out[model_name] = errors(system, model.predict) + (time.perf_counter() - start,)
    return name, seed, out


def _paired(results, model, reference, k):
    """mean(model) / mean(reference) of error k over the seeds, and the standard
    error of the seeds' paired differences over mean(reference): how far the
    ratio is from 1 in units of the seeds' spread."""
    a, b = (np.array([seed[k] for seed in results[m]]) for m in (model, reference))
    spread = np.std(a - b, ddof=1) / np.sqrt(len(a)) if len(a) > 1 else np.nan
    return a.mean() / b.mean(), spread / b.mean()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--systems", nargs="*", default=list(systems()))
    parser.add_argument("--structures", nargs="*", default=list(STRUCTURES))
    parser.add_argument("--recommended", default="independent")
    parser.add_argument(
        "--sparse",
        type=int,
        default=None,
        metavar="M",
        help="also the sparse NH GP with M inducing points",
    )
    parser.add_argument(
        "--angles-kept",
        action="store_true",
        help="the NH GPs with Gauss' principle's metric, 1e3 on the angles",
    )
    args = parser.parse_args()
    started = time.perf_counter()
    tasks = [(name, seed) for name in args.systems for seed in range(args.seeds)]
    results = Parallel(n_jobs=args.jobs, verbose=0)(
        delayed(run)(name, seed, args.structures, args.sparse, args.angles_kept)
        for name, seed in tasks
    )
    table = {}
    for name, _, out in results:
        for model, values in out.items():
            table.setdefault(name, {}).setdefault(model, []).append(values)
    verdicts = []
    for name in args.systems:
        rows = {m: np.mean(v, axis=0) for m, v in table[name].items()}
        standard = [m for m in rows if not m.startswith(("NH", "sparse NH"))]
        best_field = min(rows[m][0] for m in standard)
        best_rollout = min(rows[m][1] for m in standard)
        best = [min(standard, key=lambda m, k=k: rows[m][k]) for k in (0, 1)]
        print(
            f"\n{name} ({args.seeds} seeds): field error, rollout error, ratios to the best standard GP"
        )
        for model, (field, planar, seconds) in rows.items():
            print(
                f"  {model:24s} {field:8.4f} {planar:8.4f}   x{field / best_field:5.2f} "
                f"x{planar / best_rollout:5.2f}   ({seconds:.1f} s per fit)"
            )
        recommended = f"NH, {args.recommended}"
        if recommended in rows:
            verdicts.append(
                (name, *(_paired(table[name], recommended, best[k], k) for k in (0, 1)))
            )
    print(
        f"\nNH GP with output_covariance={args.recommended!r} / best standard GP "
        "(+- the standard error of the seeds' paired differences, over the best's mean):"
    )
    for name, (field, field_se), (planar, planar_se) in verdicts:
        mark = "" if field <= 1.0 and planar <= 1.0 else "   <- above 1.0"
        print(
            f"  {name:20s} field x{field:.2f} +- {field_se:.2f}  "
            f"rollout x{planar:.2f} +- {planar_se:.2f}{mark}"
        )
    recommended = f"NH, {args.recommended}"
    if recommended != "NH, shared" and "shared" in args.structures:
        print(
            f"\nSeeds where the NH GP with {args.recommended!r} has the lower error than NH, shared:"
        )
        for name in args.systems:
            ours, shared = (np.array(table[name][m]) for m in (recommended, "NH, shared"))
            lower = (ours[:, :2] < shared[:, :2]).sum(axis=0)
            print(f"  {name:20s} field {lower[0]}/{len(ours)}, rollout {lower[1]}/{len(ours)}")
    print(f"\n{time.perf_counter() - started:.0f} s in all")


if __name__ == "__main__":
    main()
