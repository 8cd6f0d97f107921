"""Adding samples online: partial_fit against a refit, exact and sparse.

Exact: an exact model of N samples gets b more (goal: N = 2000, b = 10, at
least 20x faster than a refit). The refit is ``fit`` on all N + b samples with
``optimizer=None`` and the fitted kernel: one Cholesky of the reduced Gram
matrix, O(R^3); the update is the block Cholesky update, O(R^2 b), plus what is
linear in N. Both run side by side in this one run (interleaved repeats,
median reported), and are given as a ratio: absolute times on shared machines
are noise. Each update is undone before the next repeat (the estimator's
attributes restored), so every repeat adds the same b samples to the same model.
Two structures: the vertical rolling disk (n = 4, m = 2: a dense (2N)^2 factor)
and the unconstrained field (n = 4: G = (K + S) (x) I_4, an N^2 factor).
Beside each, the update's floor: the two triangular passes over the fit's
factor that any update makes (the new rows whitened, alpha corrected), so
that a refit over it bounds the ratio an update can reach.

Sparse: a sparse model of the rolling disk with M_u = 64 fixed inducing inputs
(the same at every N) and N = 1e4, 1e5, 1e6 samples gets b = 10 more. The
update adds the new rows' sums, O(b r M_u^2) (r = 5 functions of the disk's
P), and factors Sigma_w, (M_u n)^2 = 256^2, again: neither grows with N. Beside
it, in the same run: its two floors, one (M_u x b)(b x M_u) product (the
O(b M_u^2) of the brief) and one Cholesky of Sigma_w (the O((M_u n)^3) that
does not depend on b either), and the fit of the N samples at the same
hyperparameters (one per N, not repeated: what a refit would cost).

Usage: OPENBLAS_NUM_THREADS=1 python benchmarks/bench_online.py [--n-samples 2000]
[--batch 10] [--repeats 5] [--sparse-sizes 1e4 1e5 1e6] [--n-inducing 64]
"""

import argparse
import statistics
import time

import numpy as np
from bench_fit import data, rolling_disk_constraint  # the rolling disk's data and A(q)
from scipy.linalg import cholesky, solve_triangular
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor
from sknhgp._linalg._gram import dense_factor


def timed(func):
    started = time.perf_counter()
    func()
    return time.perf_counter() - started


def undoing(gp, update):
    """``update`` of ``gp``, and ``gp`` put back as it was before it (its attributes)."""
    fitted = dict(gp.__dict__)

    def undo():
        gp.__dict__.clear()
        gp.__dict__.update(fitted)

    return update, undo


def compare(name, constraint, n_samples, batch, repeats):
    X, Y = data(n_samples + batch)
    kernel = C(1.0) * RBF([2.0] * 4) + WhiteKernel(1e-3)
    gp = NonholonomicGPRegressor(kernel, constraint=constraint, optimizer=None)
    gp.fit(X[:n_samples], Y[:n_samples])
    refit = NonholonomicGPRegressor(kernel, constraint=constraint, optimizer=None)
    update, undo = undoing(gp, lambda: gp.partial_fit(X[n_samples:], Y[n_samples:]))
    update_times, refit_times = [], []
    for _ in range(repeats):
        update_times.append(timed(update))
        mean_online = gp.predict(X[:50])
        undo()
        refit_times.append(timed(lambda: refit.fit(X, Y)))
    difference = np.abs(mean_online - refit.predict(X[:50])).max() / np.abs(mean_online).max()
    t_update, t_refit = statistics.median(update_times), statistics.median(refit_times)
    t_floor = statistics.median(update_floor(gp, n_samples, batch) for _ in range(repeats))
    print(
        f"{name:<14} N = {n_samples}, b = {batch}: partial_fit {t_update * 1e3:8.1f} ms, "
        f"refit {t_refit * 1e3:8.1f} ms, ratio {t_refit / t_update:6.1f}x "
        f"(goal >= 20x); means agree to {difference:.1e} relative\n"
        f"{'':<14} the update's floor, two triangular passes over the fit's factor: "
        f"{t_floor * 1e3:.1f} ms (a refit / it = {t_refit / t_floor:.1f}x)"
    )


def update_floor(gp, n_samples, batch):
    """The time of the two passes over the fit's R x R factor any update makes:
    L^-1 of the new rows' cross block (R x b reduced columns) and L^-T of the
    correction to alpha (its columns: the m outputs of a Kronecker factor, else one)."""
    L = dense_factor(gp._posterior.latent.gram.L)
    per_sample = L.shape[0] // n_samples
    columns = gp._posterior.latent.gram.copies if per_sample == 1 else 1
    rng = np.random.default_rng(0)
    cross, correction = (
        rng.normal(size=(L.shape[0], per_sample * batch)),
        rng.normal(size=(L.shape[0], columns)),
    )
    return timed(
        lambda: (
            solve_triangular(L, cross, lower=True, check_finite=False),
            solve_triangular(L, correction, lower=True, trans="T", check_finite=False),
        )
    )


def sparse_row(kernel, Z, X, Y, X_new, Y_new, repeats):
    """Medians of (partial_fit, its b M^2 product, its Cholesky) and the fit's time."""
    gp = SparseNonholonomicGPRegressor(
        kernel, constraint=rolling_disk_constraint, inducing_points=Z, optimizer=None
    )
    t_fit = timed(lambda: gp.fit(X, Y))
    update, undo = undoing(gp, lambda: gp.partial_fit(X_new, Y_new))
    A = np.random.default_rng(2).normal(size=(len(Z), len(X_new)))
    sigma_w = gp._bound_sums[1].sigma + np.eye(len(gp._bound_sums[1].sigma))

    def product():
        return A @ A.T

    def factor():
        return cholesky(sigma_w, lower=True, check_finite=False)

    times = {"update": [], "product": [], "cholesky": []}
    for _ in range(repeats):
        times["update"].append(timed(update))
        undo()
        times["product"].append(timed(product))
        times["cholesky"].append(timed(factor))
    return [statistics.median(t) for t in times.values()] + [t_fit]


def sparse_rows(sizes, batch, n_inducing, repeats):
    """The sparse update's time at each N, beside its floors and a fit of N rows."""
    kernel = C(1.0) * RBF([2.0] * 4) + WhiteKernel(1e-3)
    X_all, Y_all = data(int(max(sizes)) + batch)
    rng = np.random.default_rng(1)
    Z = X_all[rng.choice(int(min(sizes)), n_inducing, replace=False)]  # the same at every N
    X_new, Y_new = X_all[-batch:], Y_all[-batch:]
    print(
        f"sparse, rolling disk, M_u = {n_inducing}, b = {batch}: partial_fit (median of "
        f"{repeats}) against its floors and a fit of N rows at the same hyperparameters"
    )
    print(
        f"{'N':>9} {'partial_fit':>12} {'b M^2 product':>14} {'chol Sigma_w':>13} {'fit of N':>10}"
    )
    for n_samples in map(int, sizes):
        update, product, factor, fit = sparse_row(
            kernel, Z, X_all[:n_samples], Y_all[:n_samples], X_new, Y_new, repeats
        )
        print(
            f"{n_samples:>9.0e} {update * 1e3:>9.2f} ms {product * 1e3:>11.3f} ms "
            f"{factor * 1e3:>10.2f} ms {fit:>8.2f} s",
            flush=True,
        )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-samples", type=int, default=2000)
    parser.add_argument("--batch", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--sparse-sizes", type=float, nargs="*", default=[1e4, 1e5, 1e6])
    parser.add_argument("--n-inducing", type=int, default=64)
    args = parser.parse_args()
    compare("rolling disk", rolling_disk_constraint, args.n_samples, args.batch, args.repeats)
    compare("unconstrained", None, args.n_samples, args.batch, args.repeats)
    if args.sparse_sizes:
        sparse_rows(args.sparse_sizes, args.batch, args.n_inducing, args.repeats)


if __name__ == "__main__":
    main()
