"""Integrate a (learned or true) vector field with scipy.integrate.solve_ivp."""

import numpy as np
from scipy.integrate import solve_ivp


def rollout(field, q0, t_eval, *, method="RK45", rtol=1e-8, atol=1e-10):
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
    method, rtol, atol
        Passed to :func:`scipy.integrate.solve_ivp`.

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
        rtol=rtol, atol=atol, vectorized=True,
    )
    if not solution.success:
        raise RuntimeError(f"solve_ivp failed: {solution.message}")
    states = solution.y.reshape(n_traj, n, -1).transpose(0, 2, 1)
    return states[0] if q0.ndim == 1 else states
