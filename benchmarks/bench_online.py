"""Adding samples to an exact model: partial_fit against a refit at fixed hyperparameters.

An exact model of N samples gets b more (goal: N = 2000, b = 10, at least 20x
faster than a refit). The refit is ``fit`` on all N + b samples with
``optimizer=None`` and the fitted kernel: one Cholesky of the reduced Gram
matrix, O(R^3); the update is the block Cholesky update, O(R^2 b), plus what is
linear in N. Both run side by side in this one run (interleaved repeats,
median reported), and are given as a ratio: absolute times on shared machines
are noise. Each update is undone before the next repeat (the estimator's
attributes restored), so every repeat adds the same b samples to the same model.

Two structures: the vertical rolling disk (n = 4, m = 2: a dense (2N)^2 factor)
and the unconstrained field (n = 4: G = (K + S) (x) I_4, an N^2 factor).

Usage: OPENBLAS_NUM_THREADS=1 python benchmarks/bench_online.py [--n-samples 2000]
[--batch 10] [--repeats 5]
"""

import argparse
import statistics
import time

import numpy as np
from bench_fit import data, rolling_disk_constraint  # the rolling disk's data and A(q)
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import NonholonomicGPRegressor


def timed(func):
    started = time.perf_counter()
    func()
    return time.perf_counter() - started


def compare(name, constraint, n_samples, batch, repeats):
    X, Y = data(n_samples + batch)
    kernel = C(1.0) * RBF([2.0] * 4) + WhiteKernel(1e-3)
    gp = NonholonomicGPRegressor(kernel, constraint=constraint, optimizer=None)
    gp.fit(X[:n_samples], Y[:n_samples])
    fitted = dict(gp.__dict__)
    refit = NonholonomicGPRegressor(kernel, constraint=constraint, optimizer=None)

    def update():
        gp.partial_fit(X[n_samples:], Y[n_samples:])

    def undo():
        gp.__dict__.clear()
        gp.__dict__.update(fitted)

    update_times, refit_times = [], []
    for _ in range(repeats):
        update_times.append(timed(update))
        mean_online = gp.predict(X[:50])
        undo()
        refit_times.append(timed(lambda: refit.fit(X, Y)))
    difference = np.abs(mean_online - refit.predict(X[:50])).max() / np.abs(mean_online).max()
    t_update, t_refit = statistics.median(update_times), statistics.median(refit_times)
    print(
        f"{name:<14} N = {n_samples}, b = {batch}: partial_fit {t_update * 1e3:8.1f} ms, "
        f"refit {t_refit * 1e3:8.1f} ms, ratio {t_refit / t_update:6.1f}x "
        f"(goal >= 20x); means agree to {difference:.1e} relative"
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-samples", type=int, default=2000)
    parser.add_argument("--batch", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    compare("rolling disk", rolling_disk_constraint, args.n_samples, args.batch, args.repeats)
    compare("unconstrained", None, args.n_samples, args.batch, args.repeats)


if __name__ == "__main__":
    main()
