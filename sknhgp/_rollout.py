"""Integrate a (learned or true) vector field with scipy.integrate.solve_ivp."""

import numpy as np
from scipy.integrate import solve_ivp


def time_grid(horizon, dt):
    """Times 0, dt, ..., horizon (dt rounded so that the grid ends at horizon)."""
    return np.linspace(0.0, horizon, int(round(horizon / dt)) + 1)


def rollout(field, q0, t_eval, *, method="RK45", rtol=1e-8, atol=1e-10, **options):
    """Trajectories of q' = field(q) from one or several initial conditions.

    All trajectories are integrated as one ODE, so every right-hand-side
    evaluation is a single vectorised call ``field(Q)`` on the current states
    of all of them (and, for implicit methods, of all Jacobian columns): one
    ``predict`` per step stage, no loop over points.

    Parameters
    ----------
    field : callable
        ``field(X) -> F``, X and F of shape (n_points, n): a system's
        ``true_field`` or a fitted estimator's ``predict``.
    q0 : array-like of shape (n,) or (n_trajectories, n)
        Initial conditions.
    t_eval : array-like of shape (n_times,)
        Increasing times, starting at the initial time.
    method, rtol, atol, **options
        Passed to :func:`scipy.integrate.solve_ivp` (not ``t_eval`` nor
        ``vectorized``, which ``rollout`` sets).

    Returns
    -------
    states : ndarray of shape (n_times, n) or (n_trajectories, n_times, n)
        The states at ``t_eval``.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp import rollout
    >>> rotate = lambda X: np.stack([-X[:, 1], X[:, 0]], axis=1)
    >>> q = rollout(rotate, [1.0, 0.0], np.linspace(0, np.pi, 3))
    >>> np.round(q, 6) + 0.0
    array([[ 1.,  0.],
           [ 0.,  1.],
           [-1.,  0.]])
    """
    q0 = np.asarray(q0, dtype=float)
    starts = np.atleast_2d(q0)
    n_traj, n = starts.shape
    t_eval = np.asarray(t_eval, dtype=float)

    def rhs(_, state):
        # state: (n_traj * n,) or, vectorised, (n_traj * n, k) columns
        columns = state.reshape(n_traj, n, -1)
        points = columns.transpose(0, 2, 1).reshape(-1, n)
        velocity = np.asarray(field(points)).reshape(n_traj, -1, n).transpose(0, 2, 1)
        return velocity.reshape(state.shape)

    solution = solve_ivp(
        rhs, (t_eval[0], t_eval[-1]), starts.ravel(), method=method, t_eval=t_eval,
        rtol=rtol, atol=atol, vectorized=True, **options,
    )
    if not solution.success:
        raise RuntimeError(f"solve_ivp failed: {solution.message}")
    states = solution.y.reshape(n_traj, n, -1).transpose(0, 2, 1)
    return states[0] if q0.ndim == 1 else states


class _SecondOrderField:
    """The first-order field X = (q, v) -> (v, acceleration(X)), picklable."""

    def __init__(self, acceleration):
        self.acceleration = acceleration

    def __call__(self, X):
        n = X.shape[1] // 2
        acceleration = np.asarray(self.acceleration(X), dtype=float).reshape(len(X), n)
        return np.hstack([X[:, n:], acceleration])


def rollout_second_order(acceleration, X0, t_eval, **solve_ivp_options):
    """Trajectories of q'' = acceleration(q, q') from one or several states.

    The first-order system q' = v, v' = acceleration(X) on the state
    X = (q, v), integrated by :func:`rollout`: one vectorised call
    ``acceleration(X)`` on the states of all trajectories per evaluation of
    the right-hand side. The field is an instance of a module-level class, so
    it pickles whenever ``acceleration`` does.

    Parameters
    ----------
    acceleration : callable
        ``acceleration(X) -> Y``, X of shape (n_points, 2n) and Y of shape
        (n_points, n): a second-order system's ``acceleration`` or a fitted
        estimator's ``predict`` (trained on states X and accelerations y).
    X0 : array-like of shape (2n,) or (n_trajectories, 2n)
        Initial states (q, v).
    t_eval : array-like of shape (n_times,)
        Increasing times, starting at the initial time.
    **solve_ivp_options
        ``method``, ``rtol``, ``atol`` (defaults "RK45", 1e-8, 1e-10) and
        further options of :func:`scipy.integrate.solve_ivp`, through
        :func:`rollout`.

    Returns
    -------
    states : ndarray of shape (n_times, 2n) or (n_trajectories, n_times, 2n)
        The states (q, v) at ``t_eval``.

    Examples
    --------
    The harmonic oscillator q'' = -q:

    >>> import numpy as np
    >>> from sknhgp import rollout_second_order
    >>> X = rollout_second_order(lambda X: -X[:, :1], [1.0, 0.0], np.linspace(0, np.pi, 3))
    >>> np.round(X, 6) + 0.0
    array([[ 1.,  0.],
           [ 0., -1.],
           [-1.,  0.]])
    """
    X0 = np.asarray(X0, dtype=float)
    if X0.ndim not in (1, 2) or X0.shape[-1] % 2:
        raise ValueError(
            f"X0 must hold states (q, v) of even width 2n; got shape {X0.shape}"
        )
    return rollout(_SecondOrderField(acceleration), X0, t_eval, **solve_ivp_options)
