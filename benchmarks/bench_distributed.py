"""The sparse NH GP on a dask LocalCluster: equality, scaling, memory, 10^7 points.

Everything runs on one ``distributed.LocalCluster`` of 2 single-threaded worker
processes (this machine's 2 cores), on the rolling disk (n = 4, k = 2):

1. **Equality.** The distributed fit (hyperparameters optimised) against the
   in-process fit of the same 10^5 points: largest relative difference of the
   hyperparameters and of the predictions, with scipy's default stopping rule
   and with the optimiser run to convergence.
   A fit in process on the same rows in the opposite order, and the scatter
   of the bound about a smooth curve, show what rounding alone changes.
2. **Scaling.** Time of one evaluation of the bound and its gradient (two
   reductions over the chunks; one graph with the rows kept) against N = 10^5 ... 10^7, on data generated
   chunk by chunk where the tasks run (as if read from storage: no process
   ever holds the data set), and with the chunks' rows kept on the workers
   (as during an optimisation; up to 10^6); log-log slope; and at 10^6 the
   ratio against the in-process evaluation of the same points (the
   cluster's overhead).
3. **10^7 points**: the fit of the largest N (fixed hyperparameters) and its
   field error, predicted as a dask array.

The peak resident memory of every worker process since it started
(``ru_maxrss``) is printed after each part; the chunks have 10^5 rows (3.2 MB
of X). The worker peaks of part 2 include the kept rows of the smaller N.

Usage: python benchmarks/bench_distributed.py [--max-n 10000000] [--n-inducing 64]
       [--equality-only | --scaling-only]
"""

import argparse
import resource
import time

import dask
import dask.array as da
import distributed
import numpy as np
import scipy.optimize
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import SparseNonholonomicGPRegressor
from sknhgp.kernels import ActiveDims
from sknhgp.systems import VerticalRollingDisk

DISK = VerticalRollingDisk()
KERNEL = C(0.8) * ActiveDims(RBF([1.2, 1.4]), [2, 3]) + WhiteKernel(9e-4)
CHUNK = 10**5


def disk_rows(seed, rows):
    """One chunk of the disk's data, [X | y], generated where the task runs."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-3, 3, (rows, 4))
    return np.hstack([X, DISK.true_field(X) + 0.03 * rng.normal(size=(rows, 4))])


def lazy_data(N):
    """X and y as dask arrays of chunks of CHUNK rows, each generated from its seed."""
    sizes = [CHUNK] * (N // CHUNK) + ([N % CHUNK] if N % CHUNK else [])
    blocks = [
        da.from_delayed(dask.delayed(disk_rows)(seed, rows), (rows, 8), dtype=float)
        for seed, rows in enumerate(sizes)
    ]
    rows = da.concatenate(blocks, axis=0)
    return rows[:, :4], rows[:, 4:]


def peak_memory(client):
    """Peak resident memory of each worker process so far, MiB."""
    peaks = client.run(lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    return sorted(peaks.values())


def converged(obj_func, initial_theta, bounds):
    """L-BFGS-B, then Newton steps on the analytic gradient to its rounding.

    scipy's L-BFGS-B stops when the bound changes by less than 2.2e-9 of its
    value: at 10^5 points (bound 8e5) that leaves theta about 1e-5 from the
    optimum, and two fits whose sums differ in the last bits stop at
    different points. Near the optimum the bound's rounding (1e-6) is larger
    than what a line search can resolve, so the polish uses the gradient
    only: the Hessian from central differences of it (step 1e-5).
    """
    result = scipy.optimize.minimize(
        obj_func, initial_theta, method="L-BFGS-B", jac=True, bounds=bounds
    )
    theta, lower, upper = result.x, bounds[:, 0], bounds[:, 1]
    for _ in range(3):
        gradient = obj_func(theta)[1]
        steps = 1e-5 * np.eye(theta.size)
        hessian = np.column_stack(
            [(obj_func(theta + h)[1] - obj_func(theta - h)[1]) / 2e-5 for h in steps]
        )
        step = np.linalg.solve((hessian + hessian.T) / 2, -gradient)
        theta = np.clip(theta + step, lower, upper)
        if np.max(np.abs(step)) < 1e-10:
            break
    return theta, obj_func(theta)[0]


def sparse(n_inducing, **kwargs):
    return SparseNonholonomicGPRegressor(
        KERNEL, constraint=DISK.constraint, n_inducing=n_inducing, random_state=0, **kwargs
    )


def equality(n_inducing):
    X, y = (np.asarray(a) for a in lazy_data(10**5))
    X_test = disk_rows(10**6, 2000)[:, :4]
    print(
        f"1. equality on 10^5 points, {n_inducing} inducing points, hyperparameters "
        "optimised (4 chunks of 25000 rows on the cluster):",
        flush=True,
    )
    for label, optimizer in (
        ("scipy's L-BFGS-B stopping rule (the default)", "fmin_l_bfgs_b"),
        ("optimised to convergence (L-BFGS-B, then Newton on the gradient)", converged),
    ):
        started = time.perf_counter()
        local = sparse(n_inducing, optimizer=optimizer).fit(X, y)
        local_time = time.perf_counter() - started
        started = time.perf_counter()
        spread = sparse(n_inducing, optimizer=optimizer).fit(
            da.from_array(X, CHUNK // 4), da.from_array(y, CHUNK // 4)
        )
        spread_time = time.perf_counter() - started
        # the same rows in the opposite order, in process: what rounding alone changes
        reversed_fit = sparse(
            n_inducing, optimizer=optimizer, inducing_points=local.inducing_points_
        ).fit(X[::-1], y[::-1])
        local_mean, local_std = local.predict(X_test, return_std=True)
        gradient = local.log_marginal_likelihood(local.kernel_.theta, eval_gradient=True)[1]
        print(
            f"   {label}: fit in process {local_time:.1f} s, on the cluster "
            f"{spread_time:.1f} s; largest |gradient| at the optimum "
            f"{np.max(np.abs(gradient)):.1e}",
            flush=True,
        )
        hyper = np.exp(local.kernel_.theta)
        for name, other in (
            ("on the cluster", spread),
            ("in process, rows reversed", reversed_fit),
        ):
            mean, std = other.predict(da.from_array(X_test, 500), return_std=True)
            relative = np.max(np.abs(np.exp(other.kernel_.theta) - hyper) / hyper)
            print(
                f"      fit {name} against in process: hyperparameters {relative:.1e} "
                f"(relative), mean {np.max(np.abs(mean.compute() - local_mean)):.1e}, std "
                f"{np.max(np.abs(std.compute() - local_std)):.1e} (absolute)",
                flush=True,
            )
    theta = local.kernel_.theta + 0.1
    value, gradient = local.log_marginal_likelihood(theta, eval_gradient=True)
    spread_value, spread_gradient = spread.log_marginal_likelihood(theta, eval_gradient=True)
    print(
        f"   at the same theta: bound {value:.10g}, relative difference "
        f"{abs(spread_value - value) / abs(value):.1e}; gradient "
        f"{np.max(np.abs(spread_gradient - gradient)) / np.max(np.abs(gradient)):.1e}",
        flush=True,
    )
    # the bound's own rounding: its scatter about a smooth curve along one hyperparameter
    steps = np.arange(-10, 11) * 1e-6
    direction = np.eye(theta.size)[0]
    along = [local.log_marginal_likelihood(local.kernel_.theta + t * direction) for t in steps]
    scatter = np.std(along - np.polyval(np.polyfit(steps, along, 2), steps))
    print(
        f"   rounding of the bound in process: {scatter:.1e} absolute (scatter about a "
        f"quadratic over 21 steps of 1e-6 in theta[0]); cond(K_uu) of the signal kernel = "
        f"{np.linalg.cond(local.kernel_.k1(local.inducing_points_)):.1e}"
    )
    print(f"   fitted kernel: {local.kernel_}")


def evaluation_time(estimator, theta, repeats):
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        estimator.log_marginal_likelihood(theta, eval_gradient=True)
        times.append(time.perf_counter() - started)
    return min(times)


def scaling(sizes, n_inducing, client):
    theta = KERNEL.theta
    print(
        f"\n2. the bound and its gradient, {n_inducing} inducing points, fixed "
        "hyperparameters, chunks generated on the workers:",
        flush=True,
    )
    timings = []
    for N in sizes:
        X, y = lazy_data(N)
        started = time.perf_counter()
        model = sparse(n_inducing, optimizer=None).fit(X, y)
        fit_time = time.perf_counter() - started
        seconds = evaluation_time(model, theta, 2 if N <= 10**6 else 1)
        streamed_peaks = peak_memory(client)
        timings.append(seconds)
        kept = None
        if N <= 10**6:  # beyond, the kept rows would hide the streaming's peak
            with model._model.rows.kept():  # as while the optimiser runs
                kept = evaluation_time(model, theta, 2)
        print(
            f"   N = {N:>9}: evaluation {seconds:7.2f} s ({1e6 * seconds / N:.2f} us per "
            "point"
            + ("" if kept is None else f"; {kept:.2f} s with the rows kept")
            + f"), fit {fit_time:6.1f} s; worker peaks "
            f"{', '.join(f'{m:.0f}' for m in streamed_peaks)} MiB",
            flush=True,
        )
        if N == 10**6:
            local = sparse(n_inducing, optimizer=None).fit(*(np.asarray(a) for a in (X, y)))
            assert np.array_equal(local.inducing_points_, model.inducing_points_)
            in_process = evaluation_time(local, theta, 2)
            print(
                f"   in process at N = 10^6: {in_process:.2f} s; cluster / in process = "
                f"{seconds / in_process:.2f} streamed, {kept / in_process:.2f} with the rows "
                "kept (2 workers against this process's 2 threads)",
                flush=True,
            )
    slope = np.polyfit(np.log(sizes), np.log(timings), 1)[0]
    print(f"   log-log slope of evaluation time against N: {slope:.3f} (goal <= 1.1)")
    X_test = disk_rows(10**7 + 1, 10**5)[:, :4]
    mean = model.predict(da.from_array(X_test, CHUNK // 10)).compute()
    error = np.sqrt(np.mean(np.sum((mean - DISK.true_field(X_test)) ** 2, axis=1)))
    print(
        f"\n3. the fit of N = {sizes[-1]} took {fit_time:.1f} s; its RMS field error on "
        f"10^5 test points (predicted as a dask array) is {error:.4f}; a chunk of X and "
        f"y is {CHUNK * 8 * 8 / 2**20:.1f} MiB",
        flush=True,
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-n", type=int, default=10**7)
    parser.add_argument("--n-inducing", type=int, default=64)
    parser.add_argument("--equality-inducing", type=int, default=32)
    parser.add_argument("--equality-only", action="store_true")
    parser.add_argument("--scaling-only", action="store_true")
    args = parser.parse_args()
    sizes = [N for N in (10**5, 3 * 10**5, 10**6, 3 * 10**6, 10**7) if N <= args.max_n]
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        print(f"LocalCluster: {len(client.scheduler_info()['workers'])} workers x 1 thread")
        if not args.scaling_only:
            equality(args.equality_inducing)
            print(f"   worker peaks {', '.join(f'{m:.0f}' for m in peak_memory(client))} MiB")
        if not args.equality_only:
            scaling(sizes, args.n_inducing, client)


if __name__ == "__main__":
    main()
