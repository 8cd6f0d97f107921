"""Fit time of the exact estimator against its floor and its alternatives.

Every figure is measured side by side in this one run (interleaved repeats,
median reported), and given as a ratio, because absolute times on shared
machines are noise:

* constrained fit with fixed hyperparameters (vertical rolling disk, n = 4,
  k = 2, m = 2) against one Cholesky of its (N m) x (N m) reduced Gram matrix
  (goal: within 2x at N = 4000), and against a competent naive formulation
  that factors the ambient (N n) x (N n) Gram matrix of K_NH (goal: at least
  3x faster);
* one evaluation of the log marginal likelihood and its gradient against the
  same Cholesky (goal: at most 3.5x at N = 1000 and N = 4000; its floor is
  about 3x: the Cholesky, the inverse from it, an O(N^2 p) contraction);
* the same two with a learned output covariance (output_covariance="full",
  K_NH = P k W P; goals: the fit within 1.5x and the likelihood with its
  gradient in the kernel and in W within 3.5x of the same Cholesky);
* the unconstrained path (constraint=None) against scikit-learn's
  GaussianProcessRegressor on the same data and kernel (goal: within 1.2x),
  with fixed hyperparameters and with hyperparameter optimisation.

Usage: python benchmarks/bench_fit.py [--n-samples 2000] [--repeats 5]
(the likelihood goal: --n-samples 1000 and --n-samples 4000)
"""

import argparse
import statistics
import time

import numpy as np
from scipy.linalg import cho_solve, cholesky
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import NonholonomicGPRegressor
from sknhgp._geometry._frames import Frames


def rolling_disk_constraint(X):
    phi = X[:, 2]
    A = np.zeros((X.shape[0], 2, 4))
    A[:, 0, 0] = A[:, 1, 1] = 1.0
    A[:, 0, 3], A[:, 1, 3] = -np.cos(phi), -np.sin(phi)
    return A


def data(n_samples, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-3, 3, size=(n_samples, 4))
    phi, theta = X[:, 2], X[:, 3]
    nu1, nu2 = 1 + 0.1 * np.sin(phi) + 0.06 * np.cos(theta), 0.35 + 0.08 * np.cos(phi)
    Y = np.stack([np.cos(phi) * nu1, np.sin(phi) * nu1, nu2, nu1], axis=1)
    return X, Y + 0.03 * rng.normal(size=Y.shape)


def naive_fit(kernel, X, Y, noise):
    """The paper's formula in ambient coordinates: K_NH + noise I, (N n) x (N n)."""
    A = rolling_disk_constraint(X)
    P = np.eye(4) - np.linalg.pinv(A) @ A
    K = kernel(X)
    n_all = X.shape[0] * 4
    gram = np.einsum("iab,ij,jbc->iajc", P, K, P, optimize=True).reshape(n_all, n_all)
    gram[np.diag_indices_from(gram)] += noise
    L = cholesky(gram, lower=True, check_finite=False, overwrite_a=True)
    return cho_solve((L, True), Y.ravel(), check_finite=False)


def timed(func):
    start = time.perf_counter()
    func()
    return time.perf_counter() - start


def race(candidates, repeats):
    """Median time of each candidate, the candidates interleaved in every repeat."""
    times = {name: [] for name in candidates}
    for _ in range(repeats):
        for name, func in candidates.items():
            times[name].append(timed(func))
    return {name: statistics.median(values) for name, values in times.items()}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-samples", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    N, noise = args.n_samples, 1e-3
    X, Y = data(N)
    kernel = C(0.8) * RBF([3.0, 3.0, 2.0, 2.0])

    basis = Frames.from_constraint(rolling_disk_constraint(X))
    reduced = basis.gram(kernel(X))
    reduced[np.diag_indices_from(reduced)] += noise

    nh = NonholonomicGPRegressor(
        kernel, constraint=rolling_disk_constraint, alpha=noise, optimizer=None
    )
    std = NonholonomicGPRegressor(kernel, alpha=noise, optimizer=None)
    skl = GaussianProcessRegressor(kernel, alpha=noise, optimizer=None)

    nh_w = NonholonomicGPRegressor(
        kernel,
        constraint=rolling_disk_constraint,
        alpha=noise,
        optimizer=None,
        output_covariance="full",
    )
    theta = nh.fit(X, Y).kernel_.theta
    theta_w = nh_w.fit(X, Y)._packing.vector()
    candidates = {
        "NH GP fit": lambda: nh.fit(X, Y),
        "LML and gradient": lambda: nh.log_marginal_likelihood(theta, eval_gradient=True),
        "NH GP fit, W full": lambda: nh_w.fit(X, Y),
        "LML and gradient, W full": lambda: nh_w.log_marginal_likelihood(
            theta_w, eval_gradient=True
        ),
        # one LAPACK potrf call (Fortran order, so scipy copies nothing but the input)
        "Cholesky of reduced Gram": lambda: cholesky(reduced.T, lower=True, check_finite=False),
        "naive ambient fit": lambda: naive_fit(kernel, X, Y, noise),
        "NH GP, constraint=None": lambda: std.fit(X, Y),
        "sklearn GPR": lambda: skl.fit(X, Y),
    }
    if N > 2000:  # the (4N)^2 ambient matrix and its einsum temporaries: tens of GB
        del candidates["naive ambient fit"]
    t = race(candidates, args.repeats)
    M = reduced.shape[0]
    print(f"fixed hyperparameters, N = {N}, n = 4, k = 2, reduced size N m = {M}")
    for name, value in t.items():
        print(f"  {name:28s} {value * 1e3:9.1f} ms")
    rows = [
        ("NH fit / one Cholesky (N m)", t["NH GP fit"] / t["Cholesky of reduced Gram"], "<= 2"),
        (
            "LML and gradient / one Cholesky (N m)",
            t["LML and gradient"] / t["Cholesky of reduced Gram"],
            "<= 3.5",
        ),
        (
            "NH fit, W / one Cholesky (N m)",
            t["NH GP fit, W full"] / t["Cholesky of reduced Gram"],
            "<= 1.5",
        ),
        (
            "LML and gradient, W / one Cholesky (N m)",
            t["LML and gradient, W full"] / t["Cholesky of reduced Gram"],
            "<= 3.5",
        ),
        (
            "naive (N n) fit / NH fit",
            t.get("naive ambient fit", np.nan) / t["NH GP fit"],
            ">= 3 (N <= 2000 only)",
        ),
        ("constraint=None / sklearn GPR", t["NH GP, constraint=None"] / t["sklearn GPR"], "<= 1.2"),
    ]

    N_opt = min(N, 500)
    X_opt, Y_opt = X[:N_opt], Y[:N_opt]
    kernel_opt = C(1.0) * RBF([1.0] * 4)
    t_opt = race(
        {
            "ours": lambda: NonholonomicGPRegressor(kernel_opt, alpha=noise).fit(X_opt, Y_opt),
            "sklearn": lambda: GaussianProcessRegressor(kernel_opt, alpha=noise).fit(X_opt, Y_opt),
        },
        args.repeats,
    )
    rows.append(
        (f"optimised fit, N = {N_opt}: ours / sklearn", t_opt["ours"] / t_opt["sklearn"], "<= 1.2")
    )
    print("\nratio                                          measured   goal")
    for name, ratio, goal in rows:
        print(f"  {name:44s} {ratio:7.2f}   {goal}")


if __name__ == "__main__":
    main()
