"""The optimiser loop: the maximum of an objective over runs from several starts."""

import time

import numpy as np
import scipy.optimize
from sklearn.exceptions import ConvergenceWarning

from .._core._warn import warn


def maximise(objective, parameters, optimizer, n_restarts, rng, verbose=0, name="fit"):
    """The vector of the highest objective over the optimiser runs from the
    current vector and ``n_restarts`` random starts.

    ``objective(vector, eval_gradient)`` returns the value (and gradient) and
    raises :class:`numpy.linalg.LinAlgError` where it is undefined, which the
    optimiser sees as +inf. ``verbose`` 1 prints each run's result, 2 also
    every evaluation.
    """
    evaluations = 0

    def obj_func(vector, eval_gradient=True):
        nonlocal evaluations
        evaluations += 1
        try:
            value = objective(np.asarray(vector, dtype=np.float64), eval_gradient)
        except np.linalg.LinAlgError:
            value = None
        if verbose >= 2:
            shown = (
                "undefined" if value is None else f"{(value[0] if eval_gradient else value):.6g}"
            )
            print(
                f"[{name}]   evaluation {evaluations}: log marginal likelihood {shown}",
                flush=True,
            )
        if value is None:
            return (np.inf, np.zeros_like(vector)) if eval_gradient else np.inf
        if eval_gradient:
            return -value[0], -value[1]
        return -value

    bounds = parameters.bounds()
    starts = [parameters.vector()]
    starts += [parameters.restart(rng) for _ in range(n_restarts)]
    optima = []
    for run, start in enumerate(starts, 1):
        evaluations = 0
        started = time.perf_counter()
        if callable(optimizer):
            vector, value = optimizer(obj_func, start, bounds=bounds)
        else:
            result = scipy.optimize.minimize(
                obj_func, start, method="L-BFGS-B", jac=True, bounds=bounds
            )
            if not result.success:
                warn(
                    "L-BFGS-B did not converge while fitting the kernel hyperparameters: "
                    f"{result.message}",
                    ConvergenceWarning,
                )
            vector, value = result.x, result.fun
        vector = np.asarray(vector, dtype=np.float64)
        if vector.shape != start.shape or not np.all(np.isfinite(vector)):
            raise ValueError(
                f"The optimizer returned parameters {vector!r}; expected a finite array "
                f"of shape {start.shape}: check the 'optimizer' callable."
            )
        optima.append((float(value), vector))
        if verbose:
            print(
                f"[{name}] optimiser run {run}/{len(starts)}"
                + (" (from the initial hyperparameters)" if run == 1 else " (random start)")
                + f": log marginal likelihood {-float(value):.6g} after {evaluations} "
                f"evaluations, {time.perf_counter() - started:.1f} s",
                flush=True,
            )
    finite = [optimum for optimum in optima if np.isfinite(optimum[0])]
    if not finite:
        raise np.linalg.LinAlgError(
            "the objective is undefined (Gram matrix not positive definite) at every optimum"
        )
    return min(finite, key=lambda optimum: optimum[0])[1]
