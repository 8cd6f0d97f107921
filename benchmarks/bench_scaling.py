"""Fit and predict time against N: exact, sparse, scikit-learn and naive, side by side.

For each N the candidates that fit in memory and time are run in the same
process, interleaved, on the same rolling-disk data (n = 4, k = 2) with the same
fixed hyperparameters, so the ratios are meaningful on a noisy machine:

* exact NH GP (``NonholonomicGPRegressor``), up to N = 4000;
* sparse NH GP (``SparseNonholonomicGPRegressor``, 256 inducing points);
* scikit-learn's GaussianProcessRegressor (standard GP, ambient), up to 4000;
* the naive (N n) x (N n) formulation of K_NH, up to 2000.

Prints a table, the goals of the scaling issue as ratios, and saves a log-log
plot (needs matplotlib) to ``--plot``.

Usage: python benchmarks/bench_scaling.py [--max-n 100000] [--plot scaling.png]
"""

import argparse
import time

import numpy as np
from bench_fit import naive_fit
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor
from sknhgp.kernels import ActiveDims
from sknhgp.metrics import field_error
from sknhgp.systems import VerticalRollingDisk

DISK = VerticalRollingDisk()
KERNEL = C(0.8) * ActiveDims(RBF([1.2, 1.4]), [2, 3]) + WhiteKernel(9e-4)
LIMITS = {
    "exact NH GP": 4000,
    "sparse NH GP (256)": 10**6,
    "sklearn GPR": 4000,
    "naive (N n)": 2000,
}


def data(N, seed=0):
    rng = np.random.default_rng(seed)
    X = np.column_stack(
        [rng.uniform(-5, 5, (N, 2)), rng.uniform(-1, 9, (N, 1)), rng.uniform(0, 25, (N, 1))]
    )
    return X, DISK.true_field(X) + 0.03 * rng.normal(size=(N, 4))


def models():
    fixed = dict(optimizer=None)
    return {
        "exact NH GP": NonholonomicGPRegressor(KERNEL, constraint=DISK.constraint, **fixed),
        "sparse NH GP (256)": SparseNonholonomicGPRegressor(
            KERNEL, constraint=DISK.constraint, n_inducing=256, random_state=0, **fixed
        ),
        "sklearn GPR": GaussianProcessRegressor(KERNEL, **fixed),
        "naive (N n)": None,
    }


def timed(func, *args):
    start = time.perf_counter()
    result = func(*args)
    return time.perf_counter() - start, result


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-n", type=int, default=100_000)
    parser.add_argument("--plot", default="scaling.png")
    args = parser.parse_args()
    sizes = [n for n in (100, 300, 1000, 2000, 4000, 10_000, 30_000, 100_000) if n <= args.max_n]
    X_test, _ = data(1000, seed=1)
    F_test = DISK.true_field(X_test)
    fit_t, pred_t, errors = {}, {}, {}
    print(f"{'N':>7} " + " ".join(f"{name:>22}" for name in LIMITS) + "   (fit s / predict s)")
    for N in sizes:
        X, y = data(N)
        row = []
        for name, model in models().items():
            if N > LIMITS[name]:
                row.append(f"{'—':>22}")
                continue
            if model is None:
                t_fit, _ = timed(naive_fit, KERNEL.k1, X, y, 9e-4)
                t_pred = np.nan
            else:
                t_fit, _ = timed(model.fit, X, y)
                t_pred, mean = timed(model.predict, X_test)
                errors[name, N] = field_error(mean, F_test).mean()
            fit_t[name, N], pred_t[name, N] = t_fit, t_pred
            row.append(f"{t_fit:>12.3f} / {t_pred:>7.3f}")
        print(f"{N:>7} " + " ".join(row), flush=True)

    print("\ngoal                                                      measured   goal")
    exact, sparse = "exact NH GP", "sparse NH GP (256)"
    if ("naive (N n)", 2000) in fit_t:
        print(
            f"  naive (N n) fit / exact NH fit, N = 2000              "
            f"{fit_t['naive (N n)', 2000] / fit_t[exact, 2000]:8.2f}   >= 3"
        )
    if (sparse, 100_000) in fit_t and (sparse, 10_000) in fit_t:
        slope = np.log(fit_t[sparse, 100_000] / fit_t[sparse, 10_000]) / np.log(10)
        print(f"  sparse fit slope d log t / d log N, 1e4 -> 1e5         {slope:8.2f}   <= 1.1")
        print(
            f"  sparse fit at N = 1e5 / exact fit at N = 4000          "
            f"{fit_t[sparse, 100_000] / fit_t[exact, 4000]:8.2f}   < 1"
        )
    if (sparse, 4000) in errors:
        print(
            f"  sparse / exact mean field error at N = 4000            "
            f"{errors[sparse, 4000] / errors[exact, 4000]:8.3f}   <= 1.1"
        )
    for name in ("sklearn GPR",):
        if (name, 4000) in fit_t:
            print(
                f"  exact NH fit / sklearn GPR fit, N = 4000               "
                f"{fit_t[exact, 4000] / fit_t[name, 4000]:8.2f}   (report)"
            )

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    for name in LIMITS:
        ns = [n for n in sizes if (name, n) in fit_t]
        left.loglog(ns, [fit_t[name, n] for n in ns], "o-", label=name)
        if name != "naive (N n)":
            right.loglog(ns, [pred_t[name, n] for n in ns], "o-", label=name)
    left.set(xlabel="N", ylabel="fit time, s (fixed hyperparameters)", title="Fit")
    right.set(xlabel="N", ylabel="predict time, s (1000 points)", title="Predict")
    left.legend()
    fig.tight_layout()
    fig.savefig(args.plot, dpi=110)
    print(f"\nsaved {args.plot}")


if __name__ == "__main__":
    main()
