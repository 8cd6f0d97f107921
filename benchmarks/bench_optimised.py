"""Fit with hyperparameter optimisation (the default): sparse at N = 1e5 vs exact at N = 4000.

The scaling issue's goal "N = 10^5 rolling-disk samples fit faster than the
exact estimator at N = 4000" read with ``fit``'s default, maximising the
marginal likelihood (or the bound) from the same initial kernel. Runs the two
one after the other (about 8 minutes on 2 cores) and prints their times,
numbers of likelihood evaluations and ratio.

Usage: python benchmarks/bench_optimised.py [--n-sparse 100000] [--n-exact 4000]
"""

import argparse
import time

import scipy.optimize
from bench_scaling import DISK, data
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor
from sknhgp.kernels import ActiveDims


def counting_lbfgs(counter):
    """scikit-learn's default optimiser, counting objective evaluations."""

    def optimizer(obj_func, initial_theta, bounds):
        def counted(theta):
            counter[0] += 1
            return obj_func(theta)

        result = scipy.optimize.minimize(
            counted, initial_theta, method="L-BFGS-B", jac=True, bounds=bounds
        )
        return result.x, result.fun

    return optimizer


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-sparse", type=int, default=100_000)
    parser.add_argument("--n-exact", type=int, default=4000)
    args = parser.parse_args()
    kernel = C(1.0) * ActiveDims(RBF([1.0, 1.0]), [2, 3]) + WhiteKernel(1e-2)
    times = {}
    for name, N, estimator in [
        ("exact", args.n_exact, NonholonomicGPRegressor),
        ("sparse (256)", args.n_sparse, SparseNonholonomicGPRegressor),
    ]:
        X, y = data(N)
        counter = [0]
        extra = (
            {"n_inducing": 256, "random_state": 0}
            if estimator is SparseNonholonomicGPRegressor
            else {}
        )
        gp = estimator(
            kernel, constraint=DISK.constraint, optimizer=counting_lbfgs(counter), **extra
        )
        start = time.perf_counter()
        gp.fit(X, y)
        times[name] = time.perf_counter() - start
        print(
            f"{name:13s} N = {N:6d}: {times[name]:7.1f} s, {counter[0]} evaluations, "
            f"{times[name] / counter[0]:.2f} s each; {gp.kernel_}",
            flush=True,
        )
    print(
        f"\nsparse at N = {args.n_sparse} / exact at N = {args.n_exact}: "
        f"{times['sparse (256)'] / times['exact']:.2f}   (goal < 1)"
    )


if __name__ == "__main__":
    main()
