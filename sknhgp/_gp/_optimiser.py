"""The optimiser loop: the maximum of an objective over runs from several starts."""

import threading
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
    fallback_starts=None,
):
    """The vector of the highest objective over the optimiser runs from the
    current vector, from each of ``extra_starts`` ((vector, what it is) pairs,
    for ``verbose``), from ``n_restarts`` random starts and then from each of
    ``fallback_starts(best)``, a callable of the best vector of those runs
    returning such pairs: starts that only rescue runs that ended poorly.

    ``objective(vector, eval_gradient)`` returns the value (and gradient) and
    raises :class:`numpy.linalg.LinAlgError` where it is undefined (so is a
    value or gradient that is not finite); the optimiser sees it as
    :class:`_Minimised`. Runs are ranked by the objective at the vector each
    returns, evaluated again unless L-BFGS-B converged: neither L-BFGS-B
    ending abnormally nor a user's callable is trusted to return the value of
    its vector. ``verbose`` 1 prints each run's result, 2 also every evaluation.
    """
    obj_func = _Minimised(objective, name, verbose)
    bounds = parameters.bounds()
    starts = [(parameters.vector(), "from the initial hyperparameters"), *extra_starts]
    starts += [(parameters.restart(rng), "random start") for _ in range(n_restarts)]
    optima = []

    def run_from(start, label, run, n_runs):
        obj_func.evaluations, obj_func.worst = 0, None
        started = time.perf_counter()
        vector, value = _minimise(obj_func, start, optimizer, bounds, name)
        vector = _checked(vector, start.shape, bounds)
        if value is None:  # not to be trusted: evaluated again at the vector
            value = _defined(objective, vector, False)
        optima.append((np.inf if value is None else -value, vector))
        if verbose:
            _print_run(name, run, n_runs, value, obj_func.evaluations, started, label)

    for run, (start, label) in enumerate(starts, 1):
        run_from(start, label, run, len(starts))
    fallbacks = fallback_starts(_best(optima)) if fallback_starts else ()
    for start, label in fallbacks:
        run_from(start, label, len(optima) + 1, len(optima) + 1)
    return _best(optima)


class _Minimised:
    """The function the optimiser minimises: minus ``objective``. Where the
    objective is undefined, a value above every one of the run so far, with a
    zero gradient, not +inf: L-BFGS-B's line search interpolates between its
    points, and from +inf it gives up at the start (where a first trial step
    into the bounds' corner does not factor). Thread-safe: an optimizer may
    evaluate from several threads."""

    def __init__(self, objective, name, verbose):
        self.objective, self.name, self.verbose = objective, name, verbose
        self.evaluations, self.worst = 0, None  # of the current run
        self._lock = threading.Lock()

    def __call__(self, vector, eval_gradient=True):
        value = _defined(self.objective, vector, eval_gradient)
        with self._lock:
            self.evaluations += 1
            if value is not None:
                found = -(value[0] if eval_gradient else value)
                self.worst = found if self.worst is None else max(self.worst, found)
            penalty = np.inf if self.worst is None else self.worst + abs(self.worst) + 1.0
            count = self.evaluations
        if self.verbose >= 2:
            _print_evaluation(self.name, count, value, eval_gradient)
        if value is None:
            return (penalty, np.zeros_like(vector)) if eval_gradient else penalty
        return (-value[0], -value[1]) if eval_gradient else -value


def _defined(objective, vector, eval_gradient):
    """``objective`` at ``vector``, or None where it is undefined: it raises
    LinAlgError, or its value or gradient is not finite."""
    try:
        value = objective(np.asarray(vector, dtype=np.float64), eval_gradient)
    except np.linalg.LinAlgError:
        return None
    parts = value if eval_gradient else (value,)
    return value if all(np.all(np.isfinite(part)) for part in parts) else None


def _print_evaluation(name, evaluations, value, eval_gradient):
    """Shows one evaluation of the objective, for ``verbose`` 2."""
    shown = "undefined" if value is None else f"{(value[0] if eval_gradient else value):.6g}"
    print(
        f"[{name}]   evaluation {evaluations}: log marginal likelihood {shown}",
        flush=True,
    )


def _minimise(obj_func, start, optimizer, bounds, name):
    """(vector, objective there) of one run of the user's optimizer or of L-BFGS-B,
    the objective None unless L-BFGS-B converged (then its minimum is at its
    vector): a callable's returned minimum is not used, and L-BFGS-B ending
    abnormally may return the value of another point (a penalty). Warns where
    L-BFGS-B does not converge, naming the run's model (``name``)."""
    if callable(optimizer):
        result = optimizer(obj_func, start, bounds=bounds)
        try:
            vector, _ = result
        except (TypeError, ValueError):
            raise ValueError(
                "The optimizer must return the pair (theta_opt, func_min); got "
                f"{type(result).__name__}: check the 'optimizer' callable."
            ) from None
        return vector, None
    result = scipy.optimize.minimize(obj_func, start, method="L-BFGS-B", jac=True, bounds=bounds)
    if result.success and np.isfinite(result.fun):
        return result.x, -float(result.fun)
    if not np.isfinite(result.fun):  # scipy's message would say it converged
        problem = (
            "the log marginal likelihood was undefined (a Gram matrix that does not "
            "factor, or a value that is not finite) at every point it evaluated"
        )
    else:
        problem = str(result.message)
    warn(
        f"L-BFGS-B did not converge while fitting the kernel hyperparameters of {name}: {problem}",
        ConvergenceWarning,
    )
    return result.x, None


def _checked(vector, shape, bounds):
    """The run's vector as floats, refused unless finite and of the start's shape
    (a callable's returned minimum is not used: the objective is evaluated again
    there); a ConvergenceWarning where it is outside the bounds. A copy: the
    callable may reuse its array, which the fitted model must not share."""
    vector = np.array(vector, dtype=np.float64)
    if vector.shape != shape or not np.all(np.isfinite(vector)):
        raise ValueError(
            f"The optimizer returned parameters {vector!r}; expected a finite array "
            f"of shape {shape}: check the 'optimizer' callable."
        )
    outside = (vector < bounds[:, 0]) | (vector > bounds[:, 1])
    if np.any(outside):
        warn(
            f"The optimizer returned {int(outside.sum())} of {vector.size} parameters "
            "outside their bounds (the kernel's, in log space, and the learned "
            "constants'): the fit keeps them; check the 'optimizer' callable.",
            ConvergenceWarning,
        )
    return vector


def _print_run(name, run, n_runs, value, evaluations, started, start_name):
    """Shows one optimiser run's result, for ``verbose`` 1 and more."""
    shown = "undefined" if value is None else f"{float(value):.6g}"
    print(
        f"[{name}] optimiser run {run}/{n_runs} ({start_name})"
        + f": log marginal likelihood {shown} at its end, after {evaluations} "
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
