"""The paper's metrics of a learned vector field (section V, Table 2)."""

import numpy as np

from ._rollout import rollout

__all__ = [
    "field_error",
    "constraint_violation",
    "planar_error",
    "paper_metrics",
    "evaluate_on_test_trajectory",
]


def field_error(F_pred, F_true):
    """e_f(q) = ||f_hat(q) - f*(q)|| at every point, shape (n_points,).

    Examples
    --------
    >>> from sknhgp.metrics import field_error
    >>> field_error([[3.0, 4.0]], [[0.0, 0.0]])
    array([5.])
    """
    return np.linalg.norm(np.asarray(F_pred) - np.asarray(F_true), axis=-1)


def constraint_violation(A, F):
    """e_nh(q) = ||A(q) f_hat(q)|| at every point, shape (n_points,).

    Parameters
    ----------
    A : array-like of shape (n_points, k, n)
        Constraint matrices.
    F : array-like of shape (n_points, n)
        Vector field values.

    Examples
    --------
    >>> from sknhgp.metrics import constraint_violation
    >>> constraint_violation([[[1.0, 0.0]]], [[0.5, 2.0]])
    array([0.5])
    """
    return np.linalg.norm(np.einsum("ikn,in->ik", np.asarray(A), np.asarray(F)), axis=-1)


def planar_error(states_pred, states_true, dims=(0, 1)):
    """Delta(t) = ||(x, y)_hat(t) - (x, y)*(t)||, shape (n_times,).

    Parameters
    ----------
    states_pred, states_true : array-like of shape (n_times, n)
        Trajectories on the same time grid.
    dims : pair of int, default=(0, 1)
        Columns of the planar position.

    Examples
    --------
    >>> from sknhgp.metrics import planar_error
    >>> planar_error([[0.0, 0.0, 9.0], [1.0, 1.0, 9.0]], [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    array([0.        , 1.41421356])
    """
    dims = list(dims)
    difference = np.asarray(states_pred)[..., dims] - np.asarray(states_true)[..., dims]
    return np.linalg.norm(difference, axis=-1)


def paper_metrics(field_errors=None, violations=None, planar_errors=None):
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

    Examples
    --------
    >>> from sknhgp.metrics import paper_metrics
    >>> paper_metrics(planar_errors=[0.0, 1.0, 2.0])["final planar error"]
    2.0
    """
    def stat(values, reduce):
        return float("nan") if values is None else float(reduce(np.asarray(values)))

    return {
        "mean field error": stat(field_errors, np.mean),
        "mean constraint violation": stat(violations, np.mean),
        "max constraint violation": stat(violations, np.max),
        "mean planar error": stat(planar_errors, np.mean),
        "final planar error": stat(planar_errors, lambda v: v[-1]),
    }


def evaluate_on_test_trajectory(system, field, dims=(0, 1)):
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
    t, q_true = system.test_trajectory()
    F = np.asarray(field(q_true))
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
