"""Scorers for GridSearchCV and cross_validate built on the metrics: callables
``scorer(estimator, X, y)``, larger is better."""

from typing import Any

import numpy as np

from .._core._callables import evaluate_constraint, readable, real_array
from .._core._checks import is_integer, positive
from .._core._typing import Array, ArrayLike, Constraint
from .._rollout import _absolute_tolerance, _check_velocity, _rollout
from ._errors import _as_values, field_error, planar_error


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
    >>> from sklearn.gaussian_process.kernels import RBF
    >>> from sknhgp import NonholonomicGPRegressor
    >>> from sknhgp.metrics import field_error_scorer
    >>> X = np.linspace(0, 1, 10)[:, None]
    >>> y = np.c_[np.sin(3 * X), np.cos(3 * X)]
    >>> gp = NonholonomicGPRegressor(RBF(0.5), alpha=1e-6).fit(X, y)
    >>> bool(-1e-3 < field_error_scorer(gp, X, y) <= 0)
    True
    """

    def __call__(self, estimator: Any, X: ArrayLike, y: ArrayLike) -> float:
        F = np.asarray(estimator.predict(X))
        targets = np.asarray(real_array(y, "y must be", ValueError))
        F = F.reshape(len(F), -1)
        # (n,) and (n, 1) are one output; nothing else is reshaped (a transposed y
        # would be scrambled)
        if targets.ndim not in (1, 2) or targets.reshape(len(targets), -1).shape != F.shape:
            raise ValueError(
                f"y must have the shape of the predictions, (n_samples, n_outputs) = "
                f"{F.shape} (or (n_samples,) for one output); got shape {targets.shape}"
            )
        return -float(np.mean(field_error(F, targets.reshape(F.shape))))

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
        if not callable(self.constraint):
            raise TypeError(
                "constraint must be callable, X -> A or (A, b); got "
                f"{type(self.constraint).__name__}"
            )
        F = _as_values(estimator.predict(X), "estimator.predict(X)")
        if F.ndim == 1:
            F = F[:, None]
        X = _as_values(X, "X", min_ndim=2, finite=False)
        # the estimators' own check: a copy of X, (A, b) only as a pair, a raise named
        A, b = evaluate_constraint(self.constraint, X)
        b = np.zeros(A.shape[:2]) if b is None else b
        if A.shape[0::2] != F.shape:
            raise ValueError(
                f"constraint(X) must return A of shape {(F.shape[0], 'k', F.shape[1])} for "
                f"predictions of shape {F.shape}; got A of shape {A.shape}"
            )
        residual = np.einsum("ikn,in->ik", A, F) - b
        return -float(np.mean(np.linalg.norm(residual, axis=-1)))

    def __repr__(self):
        return f"ConstraintViolationScorer({readable(self.constraint)!r})"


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

    Cross-validate over whole trajectories, with the trajectory ids as
    ``groups`` (shuffled samples would score the rollout on scattered rows).
    The scorer cannot see where a trajectory ends: with ``window=None`` hold
    out one trajectory per fold (``LeaveOneGroupOut``, or ``GroupKFold`` with
    as many splits as trajectories), or choose ``window`` to divide the
    length of every trajectory, so that no rollout runs from one log into the
    next. The rows must stay in time order (no shuffling split), one every
    ``dt``: resample a log with dropped or repeated samples first. Inputs are
    replayed linear between the rows, and integrated from one row to the next.
    With ``GridSearchCV``, ``error_score="raise"`` makes a fold that cannot be
    scored (a trajectory of one row) an error rather than a NaN for every
    candidate.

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
        Tolerances of the integration. The full windows are integrated as one
        system (one ``predict`` per stage for all of them), so the step size
        and the error control are shared: a window's integration error depends
        on which others are scored with it (an outside probe: the true field,
        whose error is 0, scored 2e-4 on one log alone and 2e-5 among three,
        against 1e-2 for learned models).
        Lower them where scores must agree across folds to that level.
    method : str, default="RK45"
        The integrator of :func:`scipy.integrate.solve_ivp`: an implicit one
        ("Radau", "BDF", "LSODA") for a stiff field, which an explicit one
        would crawl through (an outside probe: q' = -1e6 (q - 1) over 1 s
        took 27 s with RK45).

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
        method: str = "RK45",
    ) -> None:
        self.dt = dt
        self.n_states = n_states
        self.window = window
        self.dims = dims
        self.rtol = rtol
        self.atol = atol
        self.method = method

    def __call__(self, estimator: Any, X: ArrayLike, y: ArrayLike | None = None) -> float:
        predict = _predict_as_fitted(estimator, X)
        X = _as_values(X, "X", min_ndim=2, finite=False)  # _check names the rows
        n_states, window = self._check(X)
        # once at the rows themselves: the rollout asks one state per window, and
        # where the windows are as many as the states a transposed output fits
        _check_velocity(predict(X.copy()), "estimator.predict", X, n_states, "X[:, :n_states]")
        full = len(X) // window * window
        batches = [X[:full].reshape(-1, window, X.shape[1]), X[None, full:]]
        # the full windows in one rollout call (one predict per stage for all)
        errors = [
            self._errors(predict, batch, n_states).ravel()
            for batch in batches
            if len(batch) and batch.shape[1] >= 2
        ]
        return -float(np.mean(np.concatenate(errors)))

    def _check(self, X: Array) -> tuple[int, int]:
        """(n_states, window) checked against X, or a clear error."""
        positive(self.dt, "dt")  # the sample period, s
        if len(X) < 2:
            raise ValueError(f"X must hold at least 2 rows to roll out; got {len(X)}")
        if (bad := ~np.isfinite(X).all(axis=1)).any():
            raise ValueError(
                f"X has NaN or inf in {bad.sum()} of {len(X)} rows (first at row "
                f"{np.flatnonzero(bad)[0]}): they are the rollout's reference; drop or fill them"
            )
        n_states = X.shape[1] if self.n_states is None else self.n_states
        if not is_integer(n_states) or not 1 <= n_states <= X.shape[1]:
            raise ValueError(
                f"n_states must be an integer from 1 to the {X.shape[1]} columns of X; "
                f"got {self.n_states!r}"
            )
        window = len(X) if self.window is None else self.window
        if not is_integer(window) or window < 2:
            raise ValueError(f"window must be an integer of at least 2 rows; got {self.window!r}")
        positive(self.rtol, "rtol")
        _absolute_tolerance(self.atol, int(n_states), 1)
        return int(n_states), int(window)

    def _errors(self, predict: Any, logs: Array, n_states: int) -> Array:
        """Delta(t) of the rollouts from the first state of each log of ``logs``
        (n_logs, n_times, n_columns), shape (n_logs, n_times)."""
        t = self.dt * np.arange(logs.shape[1])
        inputs = logs[:, :, n_states:] if n_states < logs.shape[2] else None
        states = _rollout(
            predict,
            logs[:, 0, :n_states],
            t,
            name="estimator.predict",
            start_name="X[:, :n_states]",
            control=inputs,
            rtol=self.rtol,
            atol=self.atol,
            method=self.method,
        )
        return planar_error(states, logs[:, :, :n_states], self.dims)

    def __repr__(self):
        return (
            f"RolloutErrorScorer(dt={self.dt!r}, n_states={self.n_states!r}, "
            f"window={self.window!r}, dims={self.dims!r}, rtol={self.rtol!r}, atol={self.atol!r}, "
            f"method={self.method!r})"
        )


def _predict_as_fitted(estimator, X):
    """``estimator.predict``, given DataFrames with X's columns where X is one: the
    rollout's states are arrays, and a Pipeline may select its columns by name."""
    columns = getattr(X, "columns", None)
    if columns is None or not hasattr(X, "iloc"):  # a pandas DataFrame
        return estimator.predict
    frame = type(X)

    def predict(states):
        return estimator.predict(frame(states, columns=columns[: states.shape[1]]))

    return predict
