"""The optimiser loop: the maximum of an objective over runs from several starts."""

import time

import numpy as np
import scipy.optimize
from sklearn.exceptions import ConvergenceWarning

from .._core._warn import warn


def maximise(
    objective,
    parameters,
    optimizer,
    n_restarts,
    rng,
    verbose=0,
    name="fit",
    extra_starts=(),
):
    """The vector of the highest objective over the optimiser runs from the
    current vector, from each of ``extra_starts`` ((vector, what it is) pairs,
    for ``verbose``) and from ``n_restarts`` random starts.

    ``objective(vector, eval_gradient)`` returns the value (and gradient) and
    raises :class:`numpy.linalg.LinAlgError` where it is undefined, which the
    optimiser sees as +inf. ``verbose`` 1 prints each run's result, 2 also
    every evaluation.
    """
    evaluations, worst = 0, None

    def obj_func(vector, eval_gradient=True):
        nonlocal evaluations, worst
        evaluations += 1
        try:
            value = objective(np.asarray(vector, dtype=np.float64), eval_gradient)
        except np.linalg.LinAlgError:
            value = None
        if verbose >= 2:
            _print_evaluation(name, evaluations, value, eval_gradient)
        if value is None:
            # above every value of the run, not +inf: L-BFGS-B's line search
            # interpolates between its points, and from +inf it gives up at the
            # start (where a first trial step into the bounds' corner does not factor)
            penalty = np.inf if worst is None else worst + abs(worst) + 1.0
            return (penalty, np.zeros_like(vector)) if eval_gradient else penalty
        found = -(value[0] if eval_gradient else value)
        worst = found if worst is None else max(worst, found)
        if eval_gradient:
            return -value[0], -value[1]
        return -value

    bounds = parameters.bounds()
    starts = [(parameters.vector(), "from the initial hyperparameters"), *extra_starts]
    starts += [(parameters.restart(rng), "random start") for _ in range(n_restarts)]
    optima = []
    for run, (start, start_name) in enumerate(starts, 1):
        evaluations, worst = 0, None
        started = time.perf_counter()
        vector, value = _minimise(obj_func, start, optimizer, bounds)
        optima.append(_checked(vector, value, start.shape))
        if verbose:
            _print_run(name, run, len(starts), value, evaluations, started, start_name)
    return _best(optima)


def _print_evaluation(name, evaluations, value, eval_gradient):
    """Shows one evaluation of the objective, for ``verbose`` 2."""
    shown = "undefined" if value is None else f"{(value[0] if eval_gradient else value):.6g}"
    print(
        f"[{name}]   evaluation {evaluations}: log marginal likelihood {shown}",
        flush=True,
    )


def _minimise(obj_func, start, optimizer, bounds):
    """One run of the user's optimizer, or of L-BFGS-B warning where it does not converge."""
    if callable(optimizer):
        return optimizer(obj_func, start, bounds=bounds)
    result = scipy.optimize.minimize(obj_func, start, method="L-BFGS-B", jac=True, bounds=bounds)
    if not result.success:
        warn(
            f"L-BFGS-B did not converge while fitting the kernel hyperparameters: {result.message}",
            ConvergenceWarning,
        )
    return result.x, result.fun


def _checked(vector, value, shape):
    """The run's (minimum, vector) as floats, refused unless the vector is finite
    and of the start's shape and the minimum a number (+inf: undefined there)."""
    vector = np.asarray(vector, dtype=np.float64)
    if vector.shape != shape or not np.all(np.isfinite(vector)):
        raise ValueError(
            f"The optimizer returned parameters {vector!r}; expected a finite array "
            f"of shape {shape}: check the 'optimizer' callable."
        )
    try:
        value = float(value)
    except (TypeError, ValueError):
        value = np.nan
    if np.isnan(value):  # the objective itself is never NaN (undefined is +inf)
        raise ValueError(
            "The optimizer returned a minimum of the objective that is not a number "
            "(func_min of the (theta_opt, func_min) pair): check the 'optimizer' callable."
        )
    return value, vector


def _print_run(name, run, n_runs, value, evaluations, started, start_name):
    """Shows one optimiser run's result, for ``verbose`` 1 and more."""
    print(
        f"[{name}] optimiser run {run}/{n_runs} ({start_name})"
        + f": log marginal likelihood {-float(value):.6g} after {evaluations} "
        f"evaluations, {time.perf_counter() - started:.1f} s",
        flush=True,
    )


def _best(optima):
    """The vector of the lowest finite minimum: the fit fails if no run found one."""
    finite = [optimum for optimum in optima if np.isfinite(optimum[0])]
    if not finite:
        raise np.linalg.LinAlgError(
            "the objective is undefined (Gram matrix not positive definite) at every optimum"
        )
    return min(finite, key=lambda optimum: optimum[0])[1]
