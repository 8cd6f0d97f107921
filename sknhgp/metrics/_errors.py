"""The paper's metrics of a learned vector field (section V, Table 2) as functions."""

from typing import Any

import numpy as np

from .._core._callables import _call, real_array
from .._core._typing import Array, ArrayLike, Field
from .._rollout import rollout


def _as_values(
    value: Any, name: str, min_ndim: int = 1, constraints_axis: int = -1, finite: bool = True
) -> Array:
    """``value`` as a non-empty float array of at least ``min_ndim`` axes (finite
    unless ``finite=False``: the caller checks that itself), or a clear error.

    Only the axis ``constraints_axis`` may be of length 0: k = 0 constraints
    (A of shape (N, 0, n), b of shape (N, 0)) is a valid constraint, met by every field.
    """
    array = real_array(value, f"{name} must be", ValueError)
    if array.ndim < min_ndim:
        raise ValueError(f"{name} must have at least {min_ndim} axis(es); got shape {array.shape}")
    shape = list(array.shape)
    if 0 <= constraints_axis < array.ndim:
        del shape[constraints_axis]
    if array.size == 0 and (0 in shape or not 0 <= constraints_axis < array.ndim):
        # a mean over nothing is NaN with a RuntimeWarning: say so instead
        raise ValueError(f"{name} is empty (shape {array.shape}); it needs at least one value")
    if finite and not np.all(np.isfinite(array)):  # else a NaN score, not a failure reported
        bad = ~np.isfinite(array)
        raise ValueError(
            f"{name} has {int(bad.sum())} NaN or infinite value(s) of {array.size} (the first "
            f"at index {np.argwhere(bad)[0].tolist()}): a prediction or rollout that failed "
            "there has no error to summarise"
        )
    return array


def _same_shape(a, b, name_a, name_b):
    if a.shape != b.shape:
        raise ValueError(
            f"{name_a} and {name_b} must have the same shape; got {a.shape} and {b.shape}"
        )


def field_error(F_pred: ArrayLike, F_true: ArrayLike) -> Array:
    """e_f(q) = ||f_hat(q) - f*(q)|| at every point, shape (n_points,).

    Parameters
    ----------
    F_pred, F_true : array-like of shape (n_points, n) or (n_points,)
        Predicted and true field values at the same points; 1-D arrays are one
        output (a 1-D single-output model's prediction).

    Returns
    -------
    errors : ndarray of shape (n_points,)
        The Euclidean norm of the difference over the last axis.

    Raises
    ------
    ValueError
        If an input is empty, not numeric or not finite, or if their shapes differ
        (no broadcasting: (n_points,) against (n_points, 1) is an error).

    Examples
    --------
    >>> from sknhgp.metrics import field_error
    >>> field_error([[3.0, 4.0]], [[0.0, 0.0]])
    array([5.])
    """
    F_pred, F_true = _as_values(F_pred, "F_pred"), _as_values(F_true, "F_true")
    _same_shape(F_pred, F_true, "F_pred", "F_true")
    if F_pred.ndim == 1:  # one output: not the norm over the points
        return np.abs(F_pred - F_true)
    return np.linalg.norm(F_pred - F_true, axis=-1)


def constraint_violation(A: ArrayLike, F: ArrayLike) -> Array:
    """e_nh(q) = ||A(q) f_hat(q)|| at every point, shape (n_points,).

    Parameters
    ----------
    A : array-like of shape (n_points, k, n)
        Constraint matrices; k = 0 (no constraint) gives zero violations.
    F : array-like of shape (n_points, n)
        Vector field values; shape (n_points,) is accepted when n == 1 (a 1-D
        single-output model's prediction).

    Returns
    -------
    violations : ndarray of shape (n_points,)
        The Euclidean norm of A(q_i) f_i at every point.

    Raises
    ------
    ValueError
        If an input is empty, not numeric or not finite, or if the shapes of A and F do
        not match.

    Examples
    --------
    >>> from sknhgp.metrics import constraint_violation
    >>> constraint_violation([[[1.0, 0.0]]], [[0.5, 2.0]])
    array([0.5])
    """
    A, F = _as_values(A, "A", constraints_axis=1), _as_values(F, "F")
    if A.ndim != 3:
        raise ValueError(f"A must have shape (n_points, k, n); got shape {A.shape}")
    if F.ndim == 1 and A.shape[2] == 1:
        F = F[:, None]
    if F.shape != (A.shape[0], A.shape[2]):
        raise ValueError(
            f"F must have shape (n_points, n) = {(A.shape[0], A.shape[2])} to match A of "
            f"shape {A.shape}; got shape {F.shape}"
        )
    return np.linalg.norm(np.einsum("ikn,in->ik", A, F), axis=-1)


def planar_error(
    states_pred: ArrayLike, states_true: ArrayLike, dims: tuple[int, int] = (0, 1)
) -> Array:
    """Delta(t) = ||(x, y)_hat(t) - (x, y)*(t)||, shape (n_times,).

    Parameters
    ----------
    states_pred, states_true : array-like of shape (n_times, n)
        Trajectories on the same time grid.
    dims : pair of int, default=(0, 1)
        Columns of the planar position (negative ones count from the end).

    Returns
    -------
    errors : ndarray of shape (n_times,)
        The planar distance at every time.

    Raises
    ------
    ValueError
        If a trajectory is empty, not numeric or not finite, if their shapes differ, or if
        ``dims`` is not a non-empty sequence of column indices in range.
    TypeError
        If ``dims`` holds something else than integers.

    Examples
    --------
    >>> from sknhgp.metrics import planar_error
    >>> planar_error([[0.0, 0.0, 9.0], [1.0, 1.0, 9.0]], [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    array([0.        , 1.41421356])
    """
    states_pred = _as_values(states_pred, "states_pred")
    states_true = _as_values(states_true, "states_true")
    _same_shape(states_pred, states_true, "states_pred", "states_true")
    dims = _columns(dims, states_pred.shape[-1])
    difference = states_pred[..., dims] - states_true[..., dims]
    return np.linalg.norm(difference, axis=-1)


def _columns(dims: Any, n: int) -> Any:
    """``dims`` as a list of column indices of a width-n array, or a clear error."""
    values = np.asarray(dims, dtype=object)
    if values.ndim != 1 or values.size == 0:
        raise ValueError(
            f"dims must be a non-empty sequence of column indices, e.g. (0, 1); got {dims!r}"
        )
    # bools would index as a mask, floats would be refused by numpy with less context
    bad = [
        d for d in values if isinstance(d, (bool, np.bool_)) or not isinstance(d, (int, np.integer))
    ]
    if bad:
        raise TypeError(f"dims must hold integers; got {bad[0]!r} in {dims!r}")
    dims = [int(d) for d in values]
    if any(not -n <= d < n for d in dims):
        raise ValueError(f"dims must be column indices of states with {n} columns; got {dims}")
    return dims


def paper_metrics(
    field_errors: ArrayLike | None = None,
    violations: ArrayLike | None = None,
    planar_errors: ArrayLike | None = None,
) -> dict[str, float]:
    """The summaries of the paper's Table 2, as a dict (missing inputs give NaN).

    Parameters
    ----------
    field_errors : array-like, optional
        e_f over the test set.
    violations : array-like, optional
        e_nh over the test set.
    planar_errors : array-like, optional
        Delta(t) over the test horizon.

    Returns
    -------
    metrics : dict
        ``mean field error``, ``mean constraint violation``,
        ``max constraint violation``, ``mean planar error``, ``final planar error``.

    Raises
    ------
    ValueError
        If a given input is empty, not numeric or not finite, or if ``planar_errors`` is
        not 1-D (its last value is the final time's).

    Examples
    --------
    >>> from sknhgp.metrics import paper_metrics
    >>> paper_metrics(planar_errors=[0.0, 1.0, 2.0])["final planar error"]
    2.0
    """
    given = {"field_errors": field_errors, "violations": violations, "planar_errors": planar_errors}
    field_errors, violations, planar_errors = (
        None if value is None else _as_values(value, name, min_ndim=0)
        for name, value in given.items()
    )
    if planar_errors is not None and planar_errors.ndim != 1:
        raise ValueError(
            "planar_errors must be 1-D, Delta(t) of one trajectory over time; got "
            f"shape {planar_errors.shape}"
        )

    def stat(values, reduce):
        return float("nan") if values is None else float(reduce(values))

    return {
        "mean field error": stat(field_errors, np.mean),
        "mean constraint violation": stat(violations, np.mean),
        "max constraint violation": stat(violations, np.max),
        "mean planar error": stat(planar_errors, np.mean),
        "final planar error": stat(planar_errors, lambda v: v[-1]),
    }


def evaluate_on_test_trajectory(
    system: Any, field: Field, dims: tuple[int, int] = (0, 1)
) -> tuple[dict[str, float], dict[str, Array]]:
    """Table 2's metrics of ``field`` on a system's test trajectory, and the curves.

    The test set is the true trajectory from ``system.test_initial_condition``
    on the system's time grid; e_f and e_nh are evaluated on its states, and
    Delta(t) compares the rollout of ``field`` from the same start with it.

    Parameters
    ----------
    system : sknhgp.systems.NonholonomicSystem
        Provides ``test_trajectory``, ``true_field`` and ``constraint``.
    field : callable
        ``field(X) -> F``: a fitted estimator's ``predict`` or a system's field.
    dims : pair of int, default=(0, 1)
        Columns of the planar position, for Delta(t).

    Returns
    -------
    metrics : dict
        As :func:`paper_metrics`.
    curves : dict
        ``t``, ``e_f``, ``e_nh``, ``Delta`` (each over time), the rolled-out
        ``trajectory`` and the ``true_trajectory``.

    Examples
    --------
    >>> from sknhgp.metrics import evaluate_on_test_trajectory
    >>> from sknhgp.systems import Unicycle
    >>> system = Unicycle(test_horizon=2.0)
    >>> metrics, _ = evaluate_on_test_trajectory(system, system.nominal_field)
    >>> metrics["max constraint violation"] < 1e-12
    True
    """
    trajectory = system.test_trajectory()
    if not hasattr(system, "true_field") or trajectory.commands is not None:
        raise TypeError(
            "evaluate_on_test_trajectory takes a first-order system without inputs, not "
            f"{type(system).__name__}: roll its model out with rollout(control=...) or "
            "rollout_second_order and compare with its test_trajectory()"
        )
    t, q_true = trajectory
    # the field sees a copy of the reference and its output is ours: it may write
    # into its argument or reuse the array it returns (rollout calls it again)
    F = _call(field, "field", q_true)
    q_hat = rollout(field, q_true[0], t)
    curves = {
        "t": t,
        "e_f": field_error(F, system.true_field(q_true)),
        "e_nh": constraint_violation(system.constraint(q_true), F),
        "Delta": planar_error(q_hat, q_true, dims),
        "trajectory": q_hat,
        "true_trajectory": q_true,
    }
    return paper_metrics(curves["e_f"], curves["e_nh"], curves["Delta"]), curves
