"""Prediction in blocks: time and peak memory against the number of query points.

Fits the exact NH GP and the sparse one (256 inducing points) on the rolling
disk (N training points), then each predicts the mean at 10^4 ... 10^6 points,
and mean and std at 10^4 ... --max-std-points (the std costs O(M^2) per
point), and prints, for each size, the time, the
time per point relative to the smallest size (goal: flat, i.e. linear time) and
the peak memory that numpy allocated during the call beyond the returned
arrays (tracemalloc; goal: independent of the number of points).

Usage: python benchmarks/bench_predict.py [--n-train 500] [--max-points 1000000]
       [--max-std-points 100000]
"""

import argparse
import time
import tracemalloc

import numpy as np
from sklearn.gaussian_process.kernels import RBF
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor
from sknhgp.systems import VerticalRollingDisk


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-train", type=int, default=500)
    parser.add_argument("--max-points", type=int, default=1_000_000)
    parser.add_argument("--max-std-points", type=int, default=100_000)
    args = parser.parse_args()
    disk = VerticalRollingDisk(n_train=args.n_train)
    X, y = disk.training_data(random_state=0)
    common = dict(constraint=disk.constraint, alpha=1e-3, optimizer=None)
    kernel = C(1.0) * RBF([1e3, 1e3, 1.0, 1.0])
    for gp in (
        NonholonomicGPRegressor(kernel, **common),
        SparseNonholonomicGPRegressor(kernel, n_inducing=256, random_state=0, **common),
    ):
        gp.fit(X, y)
        print(
            f"\n{type(gp).__name__}, N_train = {args.n_train}, block of {gp._block_size()} points"
        )
        report(gp, args)


def report(gp, args):
    rng = np.random.default_rng(0)
    print(
        f"{'predict':>14} {'points':>9} {'time s':>8} {'time/point vs first':>20} "
        f"{'peak MiB beyond output':>24}"
    )
    for return_std, largest in ((False, args.max_points), (True, args.max_std_points)):
        first = None
        for size in [10**k for k in range(4, 7) if 10**k <= largest]:
            Q = rng.uniform(-3, 3, size=(size, 4))
            tracemalloc.start()
            start = time.perf_counter()
            result = gp.predict(Q, return_std=return_std)
            elapsed = time.perf_counter() - start
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            output = sum(a.nbytes for a in (result if return_std else (result,)))
            per_point = elapsed / size
            first = first or per_point
            print(
                f"{'mean and std' if return_std else 'mean':>14} {size:>9} {elapsed:>8.2f} "
                f"{per_point / first:>20.2f} {(peak - output) / 2**20:>24.1f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
