"""The paper's metrics of a learned vector field (section V, Table 2)."""

from typing import Any

import numpy as np

from ._core._callables import readable, real_array
from ._core._typing import Array, ArrayLike, Constraint, Field
from ._rollout import rollout

__all__ = [
    "field_error",
    "constraint_violation",
    "planar_error",
    "paper_metrics",
    "evaluate_on_test_trajectory",
    "field_error_scorer",
    "ConstraintViolationScorer",
    "RolloutErrorScorer",
]


def _as_values(value: Any, name: str, min_ndim: int = 1, constraints_axis: int = -1) -> Array:
    """``value`` as a non-empty float array of at least ``min_ndim`` axes, or a clear error.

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
    F_pred, F_true : array-like of shape (n_points, n)
        Predicted and true field values at the same points.

    Returns
    -------
    errors : ndarray of shape (n_points,)
        The Euclidean norm of the difference over the last axis.

    Raises
    ------
    ValueError
        If an input is empty or not numeric, or if their shapes differ
        (no broadcasting: (n_points,) against (n_points, 1) is an error).

    Examples
    --------
    >>> from sknhgp.metrics import field_error
    >>> field_error([[3.0, 4.0]], [[0.0, 0.0]])
    array([5.])
    """
    F_pred, F_true = _as_values(F_pred, "F_pred"), _as_values(F_true, "F_true")
    _same_shape(F_pred, F_true, "F_pred", "F_true")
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
        If an input is empty or not numeric, or if the shapes of A and F do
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
        If a trajectory is empty or not numeric, if their shapes differ, or if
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
        If a given input is empty or not numeric, or if ``planar_errors`` is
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


class FieldErrorScorer:
    """Scorer of the mean field error: ``-mean_i ||f_hat(x_i) - y_i||``.

    A callable ``scorer(estimator, X, y)``, as ``GridSearchCV(scoring=...)``
    and ``cross_validate`` take it (greater is better, hence the sign). Unlike
    R^2, which scores each output on its own scale and averages, it measures
    the error of the vector, in the units of y: the paper's e_f.
    Use the instance :data:`field_error_scorer`.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp import NonholonomicGPRegressor
    >>> from sknhgp.metrics import field_error_scorer
    >>> X = np.linspace(0, 1, 10)[:, None]
    >>> y = np.c_[X, -X]
    >>> gp = NonholonomicGPRegressor(alpha=1e-6).fit(X, y)
    >>> bool(-1e-3 < field_error_scorer(gp, X, y) <= 0)
    True
    """

    def __call__(self, estimator: Any, X: ArrayLike, y: ArrayLike) -> float:
        F = np.asarray(estimator.predict(X))
        targets = np.asarray(real_array(y, "y must be", ValueError))
        if F.ndim == 1:
            F = F[:, None]
        return -float(np.mean(field_error(F, targets.reshape(F.shape[0], -1))))

    def __repr__(self):
        return "field_error_scorer"


field_error_scorer = FieldErrorScorer()


class ConstraintViolationScorer:
    """Scorer of the mean constraint violation ``-mean_i ||A(x_i) f_hat(x_i) - b(x_i)||``.

    ``constraint`` is any constraint the estimators take (A, or the pair
    (A, b)); it is evaluated on the X the scorer is given, so in a Pipeline it
    sees the raw inputs. An NH GP scores 0 up to rounding; a standard GP
    pays for the constraint it does not know. Use it beside an accuracy
    score in ``GridSearchCV(scoring={...}, refit=...)``.

    Parameters
    ----------
    constraint : callable
        ``constraint(X) -> A`` of shape (n_samples, k, n), or ``(A, b)``.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp import NonholonomicGPRegressor
    >>> from sknhgp.metrics import ConstraintViolationScorer
    >>> def equal_outputs(X):
    ...     return np.tile([[[1.0, -1.0]]], (len(X), 1, 1))
    >>> X = np.linspace(0, 1, 10)[:, None]
    >>> y = np.c_[X, X + 0.1]
    >>> scorer = ConstraintViolationScorer(equal_outputs)
    >>> standard = NonholonomicGPRegressor(alpha=1e-4).fit(X, y)
    >>> nh = NonholonomicGPRegressor(alpha=1e-2, constraint=equal_outputs).fit(X, y)
    >>> bool(scorer(standard, X, y) < -0.05), bool(scorer(nh, X, y) > -1e-12)
    (True, True)
    """

    def __init__(self, constraint: Constraint) -> None:
        self.constraint = constraint

    def __call__(self, estimator: Any, X: ArrayLike, y: ArrayLike | None = None) -> float:
        F = np.asarray(estimator.predict(X))
        if F.ndim == 1:
            F = F[:, None]
        value = self.constraint(np.array(X, dtype=float))
        A = _as_values(value[0] if isinstance(value, tuple) else value, "constraint(X)", 3, 1)
        b = _as_values(value[1], "b of constraint(X)", 1, 1) if isinstance(value, tuple) else None
        b = np.zeros(A.shape[:2]) if b is None else b
        if A.shape[0::2] != F.shape or b.shape != A.shape[:2]:
            raise ValueError(
                f"constraint(X) must return A of shape {(F.shape[0], 'k', F.shape[1])} (and b "
                f"of shape (n_samples, k)) for predictions of shape {F.shape}; got A of "
                f"shape {A.shape} and b of shape {b.shape}"
            )
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise ValueError("constraint(X) returned NaN or inf: the violation is undefined")
        residual = np.einsum("ikn,in->ik", A, F) - b
        return -float(np.mean(np.linalg.norm(residual, axis=-1)))

    def __repr__(self):
        return f"ConstraintViolationScorer({readable(self.constraint)!r})"


def _is_int(value):
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


class RolloutErrorScorer:
    """Scorer of the rollout error on logged trajectories: ``-mean_t Delta(t)``.

    A callable ``scorer(estimator, X, y)`` for ``GridSearchCV(scoring=...)``
    and ``cross_validate`` (greater is better, hence the sign). The rows of X
    are a log sampled every ``dt``, in time order: the state q in the first
    ``n_states`` columns, the inputs u (if any) in the rest. X is cut into
    consecutive windows of ``window`` rows; from the first state of each, the
    estimator's field is rolled out (:func:`~sknhgp.rollout`, the logged
    inputs replayed, linear in between) and compared with the logged states
    by :func:`planar_error`; the score is minus the mean over the windows'
    times. y is not read: the reference is the logged states, not the
    velocities. A field can fit the velocities well and roll out badly;
    this is the score that sees it.

    Cross-validate over whole trajectories, ``GroupKFold`` with the trajectory
    ids as ``groups`` (shuffled samples would score the rollout on scattered
    rows), and choose ``window`` to divide the length of every trajectory so
    that no window straddles two of them (the scorer cannot see where a
    trajectory ends). The rows must stay in time order: no shuffling split.

    Parameters
    ----------
    dt : float
        Sample period of the rows of X.
    n_states : int, default=None
        Number of state columns; ``None``: all columns (no inputs).
    window : int, default=None
        Rows per rollout, at least 2; ``None``: one rollout over all the rows.
        A last window of fewer rows is rolled out too if it has two or more.
    dims : pair of int, default=(0, 1)
        State columns of the planar position.
    rtol, atol : float, default=1e-6, 1e-8
        Tolerances of the integration.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.metrics import RolloutErrorScorer
    >>> class Drift:  # q' = u, whatever q
    ...     def predict(self, X):
    ...         return X[:, 2:]
    >>> t = np.linspace(0, 1, 11)
    >>> X = np.c_[t, 2 * t, np.ones_like(t), 2 * np.ones_like(t)]  # q = (t, 2t), u = (1, 2)
    >>> scorer = RolloutErrorScorer(dt=0.1, n_states=2, window=5)
    >>> bool(-1e-6 < scorer(Drift(), X) <= 0)
    True
    """

    def __init__(
        self,
        dt: float,
        n_states: int | None = None,
        window: int | None = None,
        dims: tuple[int, int] = (0, 1),
        rtol: float = 1e-6,
        atol: float = 1e-8,
    ) -> None:
        self.dt = dt
        self.n_states = n_states
        self.window = window
        self.dims = dims
        self.rtol = rtol
        self.atol = atol

    def __call__(self, estimator: Any, X: ArrayLike, y: ArrayLike | None = None) -> float:
        X = _as_values(X, "X", min_ndim=2)
        n_states, window = self._check(X)
        full = len(X) // window * window
        batches = [X[:full].reshape(-1, window, X.shape[1]), X[None, full:]]
        # the full windows in one rollout call (one predict per stage for all)
        errors = [
            self._errors(estimator, batch, n_states).ravel()
            for batch in batches
            if len(batch) and batch.shape[1] >= 2
        ]
        return -float(np.mean(np.concatenate(errors)))

    def _check(self, X: Array) -> tuple[int, int]:
        """(n_states, window) checked against X, or a clear error."""
        dt = self.dt  # rollout checks rtol and atol
        if not (isinstance(dt, (int, float, np.number)) and not isinstance(dt, bool)) or not (
            np.isfinite(dt) and dt > 0
        ):
            raise ValueError(f"dt must be a positive number of seconds; got {dt!r}")
        if len(X) < 2:
            raise ValueError(f"X must hold at least 2 rows to roll out; got {len(X)}")
        if (bad := ~np.isfinite(X).all(axis=1)).any():
            raise ValueError(
                f"X has NaN or inf in {bad.sum()} of {len(X)} rows (first at row "
                f"{np.flatnonzero(bad)[0]}): they are the rollout's reference; drop or fill them"
            )
        n_states = X.shape[1] if self.n_states is None else self.n_states
        if not _is_int(n_states) or not 1 <= n_states <= X.shape[1]:
            raise ValueError(
                f"n_states must be an integer from 1 to the {X.shape[1]} columns of X; "
                f"got {self.n_states!r}"
            )
        window = len(X) if self.window is None else self.window
        if not _is_int(window) or window < 2:
            raise ValueError(f"window must be an integer of at least 2 rows; got {self.window!r}")
        return int(n_states), int(window)

    def _errors(self, estimator: Any, logs: Array, n_states: int) -> Array:
        """Delta(t) of the rollouts from the first state of each log of ``logs``
        (n_logs, n_times, n_columns), shape (n_logs, n_times)."""
        t = self.dt * np.arange(logs.shape[1])
        inputs = logs[:, :, n_states:] if n_states < logs.shape[2] else None
        states = rollout(
            estimator.predict,
            logs[:, 0, :n_states],
            t,
            control=inputs,
            rtol=self.rtol,
            atol=self.atol,
        )
        return planar_error(states, logs[:, :, :n_states], self.dims)

    def __repr__(self):
        return (
            f"RolloutErrorScorer(dt={self.dt!r}, n_states={self.n_states!r}, "
            f"window={self.window!r}, dims={self.dims!r})"
        )
