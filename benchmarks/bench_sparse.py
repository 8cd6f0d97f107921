"""The sparse GP's bound and gradient against GPJax and against the GEMM floor.

One evaluation of Titsias' collapsed bound and its gradient in the kernel's
hyperparameters and the noise (best of 5), float64, the inducing inputs given
(not differentiated):

1. **Unconstrained, one output** (``constraint=None``): RBF with ARD on 4
   inputs plus Gaussian noise, at (N, M) = (2e4, 64), (1e5, 64), (1e5, 256).
   GPJax (the ``benchmark`` extra) computes the same bound, jit-compiled on
   CPU: ``jax.value_and_grad`` of ``gpjax.objectives.collapsed_elbo``; the
   two bounds are printed side by side. The floor is one GEMM of the same
   N M^2 multiply-adds, (M x N)(N x M), on the same machine.
2. **The rolling disk** (4 outputs, k = 2): the NH bound with
   C * ActiveDims(RBF, angles) + WhiteKernel. Its dominant product is the
   gradient's (r M x M)(M x N), r = 5 being the independent functions of the
   disk's projector (1, cos, sin, cos 2 phi, sin 2 phi; its r weighted Grams,
   symmetric products of nonnegative weights, are half as many multiply-adds);
   its floor is one GEMM of that size, (r M x N)(N x M). Then
   the same bound with a learned diagonal and full output covariance W, as a
   ratio to the shared W's time: W enters after the pass over the rows; and
   with sums of kernels, two full terms (LMC) and one kernel per output
   (``"independent"``, 4 terms): R terms stack R M rows on the cross kernel,
   so the pass's products grow as R^2.

Each evaluation is timed as the optimiser makes it, inside the model's
``optimising()`` context, where the blocks' arrays are reused from one
evaluation to the next. Times are measured in this process, side by side, so
their ratios hold on a shared machine; the absolute times do not.

``--threads T`` limits both libraries to T threads (OpenBLAS through
threadpoolctl, XLA through its flags): on a loaded machine, BLAS threads that
wait for each other dominate the default run.

Usage: python benchmarks/bench_sparse.py [--sizes 2e4:64,1e5:64,1e5:256] [--disk 1e5:64]
       [--threads T]
"""

import argparse
import os
import time

import numpy as np
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import SparseNonholonomicGPRegressor
from sknhgp.kernels import ActiveDims
from sknhgp.systems import VerticalRollingDisk

REPEATS = 5
LENGTH_SCALES = np.array([0.8, 1.0, 1.3, 1.7])
NOISE = 0.01


def best(function, repeats=REPEATS):
    """The least wall time of ``repeats`` calls, s, and the last result."""
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - started)
    return min(times), result


def gemm_floor(rows, N, M, rng):
    """One (rows x N)(N x M) GEMM: the bound's dominant product at its floor."""
    A, B = rng.normal(size=(rows, N)), rng.normal(size=(N, M))
    return best(lambda: A @ B)[0]


def problem(N, M, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2, 2, (N, 4))
    y = np.sin(X @ np.array([1.0, -0.5, 0.3, 0.8])) + np.sqrt(NOISE) * rng.normal(size=N)
    Z = X[rng.choice(N, M, replace=False)]
    return X, y, Z


def sknhgp_time(X, y, Z):
    """(best time, bound) of sknhgp's bound and gradient at the kernel's theta."""
    kernel = C(1.0) * RBF(LENGTH_SCALES.copy()) + WhiteKernel(NOISE)
    gp = SparseNonholonomicGPRegressor(
        kernel, constraint=None, inducing_points=Z, optimizer=None
    ).fit(X, y)
    with gp._model.optimising():  # as the optimiser evaluates it: into the same arrays
        seconds, (value, _) = best(
            lambda: gp.log_marginal_likelihood(gp.kernel_.theta, eval_gradient=True)
        )
    return seconds, value


def gpjax_timer():
    """A function (X, y, Z) -> (best time, bound) for GPJax, or None if it is not installed."""
    try:
        import equinox as eqx
        import gpjax as gpx
        import jax
    except ImportError:
        return None
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    def timed(X, y, Z):
        data = gpx.Dataset(X=jnp.asarray(X), y=jnp.asarray(y[:, None]))
        kernel = gpx.kernels.RBF(lengthscale=jnp.asarray(LENGTH_SCALES), variance=1.0)
        prior = gpx.gps.Prior(mean_function=gpx.mean_functions.Zero(), kernel=kernel)
        posterior = prior * gpx.likelihoods.Gaussian(obs_stddev=np.sqrt(NOISE))
        family = gpx.variational_families.CollapsedVariationalGaussian(
            model=posterior, inducing_inputs=jnp.asarray(Z)
        )
        params, static = eqx.partition(family, eqx.is_array)

        def bound(params):  # the inducing inputs given: no gradient in them
            params = eqx.tree_at(
                lambda m: m.inducing_inputs,
                params,
                replace_fn=lambda z: jax.tree_util.tree_map(jax.lax.stop_gradient, z),
            )
            return gpx.objectives.collapsed_elbo(eqx.combine(params, static), data)

        evaluate = jax.jit(jax.value_and_grad(bound))
        jax.block_until_ready(evaluate(params))  # compile
        seconds, (value, _) = best(lambda: jax.block_until_ready(evaluate(params)))
        return seconds, float(value)

    return timed


def unconstrained(sizes, rng):
    gpjax = gpjax_timer()
    print(
        "1. unconstrained, one output: RBF ARD on 4 inputs + noise, bound and gradient, "
        f"best of {REPEATS}"
    )
    if gpjax is None:
        print("   GPJax is not installed (pip install -e '.[benchmark]'): its column is left out")
    for N, M in sizes:
        X, y, Z = problem(N, M)
        floor = gemm_floor(M, N, M, rng)
        ours, value = sknhgp_time(X, y, Z)
        line = (
            f"   N = {N:>6}, M = {M:>3}: sknhgp {1e3 * ours:7.1f} ms = {ours / floor:4.2f}x the "
            f"GEMM floor ({M} x {N})({N} x {M}) of {1e3 * floor:6.1f} ms"
        )
        if gpjax is not None:
            theirs, their_value = gpjax(X, y, Z)
            line += (
                f"; GPJax {1e3 * theirs:7.1f} ms = {theirs / floor:4.2f}x; sknhgp / GPJax = "
                f"{ours / theirs:4.2f}; bounds {value:.8g} / {their_value:.8g}"
            )
        print(line, flush=True)


def disk(sizes, rng):
    system = VerticalRollingDisk()
    kernel = C(0.8) * ActiveDims(RBF([1.2, 1.4]), [2, 3]) + WhiteKernel(9e-4)
    print("\n2. the rolling disk (4 outputs, k = 2), NH bound and gradient")
    for N, M in sizes:
        data_rng = np.random.default_rng(1)
        X = data_rng.uniform(-3, 3, (N, 4))
        y = system.true_field(X) + 0.03 * data_rng.normal(size=(N, 4))
        Z = X[data_rng.choice(N, M, replace=False)]
        gp = SparseNonholonomicGPRegressor(
            kernel, constraint=system.constraint, inducing_points=Z, optimizer=None
        ).fit(X, y)
        r = gp._model.rows.rows.functions.shape[0]
        floor = gemm_floor(r * M, N, M, rng)
        with gp._model.optimising():
            ours, _ = best(lambda gp=gp: gp.log_marginal_likelihood(gp.kernel_.theta, True))
        print(
            f"   N = {N:>6}, M = {M:>3}: sknhgp {1e3 * ours:7.1f} ms = {ours / floor:4.2f}x the "
            f"GEMM floor ({r * M} x {N})({N} x {M}) of {1e3 * floor:6.1f} ms (r = {r})",
            flush=True,
        )
        # W enters after the pass over the rows; each further kernel (a sum of
        # terms) stacks M more rows on the cross kernel the pass reads
        for structure in ("diagonal", "full", ["full", "full"], "independent"):
            learned = SparseNonholonomicGPRegressor(
                kernel,
                constraint=system.constraint,
                inducing_points=Z,
                optimizer=None,
                output_covariance=structure,
            ).fit(X, y)
            vector = learned._packing.vector()
            with learned._model.optimising():
                seconds, _ = best(lambda gp=learned, v=vector: gp.log_marginal_likelihood(v, True))
            print(
                f"      with output_covariance={structure!r}: {1e3 * seconds:7.1f} ms = "
                f"{seconds / ours:4.2f}x the shared W's",
                flush=True,
            )


def sizes(text):
    return [tuple(int(float(v)) for v in pair.split(":")) for pair in text.split(",")]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=sizes, default=sizes("2e4:64,1e5:64,1e5:256"))
    parser.add_argument("--disk", type=sizes, default=sizes("1e5:64"))
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    if args.threads is None:
        unconstrained(args.sizes, rng)
        disk(args.disk, rng)
        return
    from threadpoolctl import threadpool_limits  # a dependency of scikit-learn

    os.environ["XLA_FLAGS"] = (  # read when jax is first imported, in gpjax_timer
        f"--xla_cpu_multi_thread_eigen={'true' if args.threads > 1 else 'false'} "
        f"intra_op_parallelism_threads={args.threads}"
    )
    print(f"{args.threads} thread(s) for BLAS and XLA")
    with threadpool_limits(args.threads):
        unconstrained(args.sizes, rng)
        disk(args.disk, rng)


if __name__ == "__main__":
    main()
