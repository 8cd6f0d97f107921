"""Integrate a (learned or true) vector field with scipy.integrate.solve_ivp."""

from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from ._core._callables import real_array
from ._core._checks import non_negative, positive
from ._core._typing import Array, ArrayLike, Field


def time_grid(horizon: float, dt: float) -> Array:
    """Times 0, dt, ..., horizon (dt rounded so that the grid ends at horizon)."""
    return np.linspace(0.0, horizon, int(round(horizon / dt)) + 1)


def _check_starts(q0: Any, name: str = "q0") -> Array:
    """Initial states as a finite float array of shape (n,) or (n_trajectories, n)."""
    q0 = real_array(q0, f"{name} must be", ValueError)
    if q0.ndim not in (1, 2) or q0.size == 0:
        raise ValueError(
            f"{name} must have shape (n,) or (n_trajectories, n) with n >= 1 and at "
            f"least one trajectory; got shape {q0.shape}"
        )
    if not np.isfinite(q0).all():
        raise ValueError(f"{name} must be finite; it holds NaN or inf")
    return q0


def _check_t_eval(t_eval: Any) -> Array:
    """t_eval as a finite, strictly increasing float array of at least two times."""
    t_eval = real_array(t_eval, "t_eval must be", ValueError)
    if t_eval.ndim != 1 or t_eval.size < 2:
        raise ValueError(
            "t_eval must be a 1-D array of at least two times (the initial time "
            f"and later ones); got shape {t_eval.shape}"
        )
    if not np.isfinite(t_eval).all():
        raise ValueError("t_eval must be finite; it holds NaN or inf")
    steps = np.diff(t_eval)
    if np.any(steps <= 0):
        i = int(np.flatnonzero(steps <= 0)[0])
        raise ValueError(
            f"t_eval must be strictly increasing; t_eval[{i}] = {t_eval[i]:g} is followed by "
            f"t_eval[{i + 1}] = {t_eval[i + 1]:g}"
        )
    return t_eval


def _check_velocity(value, name, X, n, start_name="q0"):
    """``name``'s output at X (the array it was called on) as a float array of
    shape (n_points, n), or a clear error naming where n comes from.

    A 1-D single-output model predicts shape (n_points,): accepted when n == 1.
    """
    expected = (X.shape[0], n)
    velocity = real_array(value, f"{name}(X) must return", ValueError, shape=expected)
    if n == 1 and velocity.shape == expected[:1]:
        velocity = velocity[:, None]
    if velocity.shape != expected:
        raise ValueError(
            f"{name}(X) must return an array of shape (n_points, n) = {expected}, n the "
            f"{n} state(s) of {start_name}, for X of shape {X.shape}; got shape "
            f"{velocity.shape}"
            + ("" if isinstance(value, np.ndarray) else f" from a {type(value).__name__}")
        )
    return velocity


def rollout(
    field: Field,
    q0: ArrayLike,
    t_eval: ArrayLike,
    *,
    control: Any = None,
    method: str = "RK45",
    rtol: float = 1e-8,
    atol: float | ArrayLike = 1e-10,
    **options: Any,
) -> Array:
    """Trajectories of q' = field(q), or q' = field(q, u) with inputs, from one
    or several initial conditions.

    All trajectories are integrated as one ODE, so every right-hand-side
    evaluation is a single vectorised call ``field(Q)`` on the current states
    of all of them (and, for implicit methods, of all Jacobian columns): one
    ``predict`` per step stage, no loop over points. ``Q`` is a fresh array at
    every call, so a field that writes into its input cannot change the
    integrator's state.

    Parameters
    ----------
    field : callable
        ``field(X) -> F``, X and F of shape (n_points, n): a system's
        ``true_field`` or a fitted estimator's ``predict`` (shape (n_points,)
        is accepted when n == 1, as a 1-D single-output model predicts).
    q0 : array-like of shape (n,) or (n_trajectories, n)
        Initial conditions, finite.
    t_eval : array-like of shape (n_times,)
        At least two finite, strictly increasing times, starting at the
        initial time.
    control : callable or array-like, default=None
        The inputs u of a controlled system, appended to the state: ``field``
        is then called on X = [q, u], the layout a model of q' = f(q, u) was
        fitted on. A callable ``control(t, Q) -> U`` of shape (n_points, p) is
        a feedback policy, called with the current states Q of all
        trajectories; an array of shape (n_times, p) (the same for every
        trajectory) or (n_trajectories, n_times, p) is an input sequence on
        ``t_eval``, linear in between, and is integrated from one time of
        ``t_eval`` to the next, so that no step of the integrator passes over
        what the inputs do. The integrator sees a policy only where it calls
        it: where the field is constant (a robot at rest, or driving straight)
        its steps grow long, so give ``max_step`` if a policy acts briefly.
    method, rtol, atol, **options
        Passed to :func:`scipy.integrate.solve_ivp` (not ``t_eval`` nor
        ``vectorized``, which ``rollout`` sets). ``atol`` is a number or one
        per state component, shape (n,) (positions and angles in their own
        units), the same for every trajectory.

    Returns
    -------
    states : ndarray of shape (n_times, n) or (n_trajectories, n_times, n)
        The states at ``t_eval``.

    Raises
    ------
    ValueError
        If ``q0`` or ``t_eval`` is malformed, if ``field`` returns an array of
        the wrong shape or a non-numeric value, or if it returns NaN or inf
        (the message gives the time and state; the integration stops there
        rather than shrinking its step forever).
    RuntimeError
        If :func:`scipy.integrate.solve_ivp` fails otherwise.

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

    With inputs: an integrator q' = u driven by u(t) = (cos t, sin t).

    >>> drive = lambda X: X[:, 2:]  # X = [q, u]
    >>> t = np.linspace(0, np.pi, 3)
    >>> q = rollout(drive, [0.0, 0.0], t, control=lambda t, Q: np.tile([np.cos(t), np.sin(t)], (len(Q), 1)))
    >>> np.round(q[-1], 6) + 0.0  # (sin t, 1 - cos t) at t = pi
    array([0., 2.])
    """
    return _rollout(
        field, q0, t_eval, control=control, method=method, rtol=rtol, atol=atol, **options
    )


def _check_options(options, rtol):
    """The integrator's options: none that rollout sets itself, rtol a number
    above 0 (atol: :func:`_absolute_tolerance`), or a clear error."""
    for reserved in ("t_eval", "vectorized", "t_span", "y0", "args", "events"):
        if reserved in options:
            raise TypeError(
                f"rollout sets {reserved!r} itself (it returns the states at every t_eval, "
                "for all trajectories at once); do not pass it as an option"
            )
    positive(rtol, "rtol")


def _absolute_tolerance(atol, n, n_traj):
    """``atol``, a number or one per state component (shape (n,)), for the
    integrator's state of every trajectory stacked; or a clear error."""
    if np.ndim(atol) == 0:
        return non_negative(atol, "atol")
    atol = real_array(atol, "atol must be a number or an array of shape (n,) of", ValueError)
    if atol.shape != (n,) or not np.all((atol >= 0) & np.isfinite(atol)):
        raise ValueError(
            f"atol must be a finite number >= 0 or such numbers of shape (n,) = ({n},), one "
            f"per state component; got {np.array2string(atol, threshold=10)} of shape {atol.shape}"
        )
    return np.tile(atol, n_traj)


def _rollout(
    field,
    q0,
    t_eval,
    *,
    name="field",
    start_name="q0",
    control=None,
    method="RK45",
    rtol=1e-8,
    atol=1e-10,
    **options,
):
    """:func:`rollout`, its errors naming the user's callable and initial states."""
    if not callable(field):
        raise TypeError(f"{name} must be callable, X -> F; got {type(field).__name__}")
    _check_options(options, rtol)
    q0 = _check_starts(q0, start_name)
    starts = np.atleast_2d(q0)
    n_traj, n = starts.shape
    atol = _absolute_tolerance(atol, n, n_traj)
    t_eval = _check_t_eval(t_eval)
    inputs = _Inputs(control, t_eval, n_traj)

    def rhs(t, state):
        # state: (n_traj * n,) or, vectorised, (n_traj * n, k) columns
        columns = state.reshape(n_traj, n, -1)
        # a fresh copy: the field cannot write into the integrator's state
        points = np.array(columns.transpose(0, 2, 1).reshape(-1, n), copy=True)
        value, X = inputs.evaluate(field, t, points, name)
        velocity = _check_velocity(value, name, X, n, start_name)
        finite = np.isfinite(velocity).all(axis=1)
        if not finite.all():
            # stop here: solve_ivp would shrink its step without end
            row = int(np.flatnonzero(~finite)[0])
            state_at = columns.transpose(0, 2, 1).reshape(-1, n)[row]
            raise ValueError(
                f"{name}(X) returned NaN or inf at t = {t:.6g}, at the state "
                f"{np.array2string(state_at, precision=6)} of trajectory "
                f"{row // columns.shape[2]}; check the {name} there (a model queried "
                "far from its data, a singular configuration) or end t_eval earlier"
            )
        velocity = velocity.reshape(n_traj, -1, n).transpose(0, 2, 1)
        # a copy: solve_ivp keeps it, and the field may reuse the array it returned
        return velocity.reshape(state.shape).copy()

    options = dict(method=method, rtol=rtol, atol=atol, vectorized=True, **options)
    if inputs.sequence is None:
        states = _solve(rhs, t_eval, starts.ravel(), t_eval=t_eval, **options).y
    else:
        states = _solve_by_samples(rhs, t_eval, starts.ravel(), options)
    states = states.reshape(n_traj, n, -1).transpose(0, 2, 1)
    return states[0] if q0.ndim == 1 else states


def _solve(rhs, span, y0, **options):
    """solve_ivp from span[0] to span[-1], or a RuntimeError that says where it failed."""
    solution = solve_ivp(rhs, (span[0], span[-1]), y0, **options)
    if not solution.success:
        raise RuntimeError(
            f"solve_ivp failed between t = {span[0]:.6g} and {span[-1]:.6g}: {solution.message}"
        )
    return solution


def _solve_by_samples(rhs, t_eval, y0, options):
    """The states at t_eval, (len(y0), n_times), integrated from one sample to the next.

    Logged inputs are linear between the samples and kink at them. One
    integration over all of t_eval steps across samples: where the field is
    constant (a robot at rest, or driving straight) its error estimate is zero
    and its step grows past whatever the inputs do meanwhile. Each interval
    on its own is smooth, and its first step tried is the whole interval.
    """
    options = dict(options)
    first_step = options.pop("first_step", None) or np.inf
    states = np.empty((len(y0), len(t_eval)))
    states[:, 0] = y0
    for i in range(1, len(t_eval)):
        span = t_eval[i - 1 : i + 1]
        step = min(first_step, span[1] - span[0])
        states[:, i] = _solve(rhs, span, states[:, i - 1], first_step=step, **options).y[:, -1]
    return states


class _Inputs:
    """The inputs u appended to the states: none, a policy u = control(t, Q), or
    a sequence on t_eval for all trajectories (or each), linear in between."""

    def __init__(self, control, t_eval, n_traj):
        self.control, self.t_eval, self.sequence = control, t_eval, None
        self.evaluated = False  # the field has taken X once: its width is not the problem
        if control is None or callable(control):
            return
        sequence = real_array(control, "control must be callable or", ValueError)
        if sequence.ndim == 2:
            sequence = np.broadcast_to(sequence, (n_traj,) + sequence.shape)
        if sequence.ndim != 3 or sequence.shape[:2] != (n_traj, len(t_eval)):
            raise ValueError(
                "control must be callable, or an input sequence of shape (n_times, p) = "
                f"({len(t_eval)}, p) or (n_trajectories, n_times, p) = ({n_traj}, "
                f"{len(t_eval)}, p); got shape {np.shape(control)}"
            )
        if not np.all(np.isfinite(sequence)):
            raise ValueError("control holds NaN or inf")
        self.sequence = sequence

    def evaluate(self, field, t, points, name):
        """(``field`` at X, X) for X = [points, u(t)]. Its first failure names ``control`` when
        inputs are appended, since their number is the likeliest reason a field
        rejects X; any failure says at which time of the rollout it came."""
        X = self.append(t, points)
        try:
            value = field(X)
        except Exception as exc:
            if self.control is not None and not self.evaluated:
                if isinstance(exc, (ValueError, IndexError)):
                    n, p = points.shape[1], X.shape[1] - points.shape[1]
                    raise ValueError(
                        f"{name}(X) failed on X = [q, u] of {n} state and {p} input column(s), "
                        f"the inputs from control: {str(exc).rstrip('.')}. If {name} expects "
                        "another number of inputs, control must give them (shape "
                        "(n_times, p), or control(t, Q) -> (n_points, p))"
                    ) from exc
            if hasattr(exc, "add_note"):  # Python 3.11: the field's own error, with where
                exc.add_note(f"(raised by {name}(X) at t = {t:.6g} of the rollout)")
            raise
        self.evaluated = True
        return value, X

    def append(self, t, points):
        """X = [points, u(t)] for points (n_traj * k, n) in trajectory-major order."""
        if self.control is None:
            return points
        if self.sequence is None:
            u = real_array(self.control(t, points.copy()), "control(t, Q) must return", ValueError)
            if u.ndim != 2 or u.shape[0] != points.shape[0] or not np.all(np.isfinite(u)):
                raise ValueError(
                    f"control(t, Q) must return finite inputs of shape (n_points, p) = "
                    f"({points.shape[0]}, p); got shape {u.shape} at t = {t:.6g}"
                    + ("" if np.all(np.isfinite(u)) else " with NaN or inf")
                )
        else:
            i = int(
                np.clip(np.searchsorted(self.t_eval, t, side="right") - 1, 0, len(self.t_eval) - 2)
            )
            weight = (t - self.t_eval[i]) / (self.t_eval[i + 1] - self.t_eval[i])
            at_t = (1 - weight) * self.sequence[:, i] + weight * self.sequence[:, i + 1]
            u = np.repeat(at_t, points.shape[0] // self.sequence.shape[0], axis=0)
        return np.hstack([points, u])


class _SecondOrderField:
    """The first-order field X = (q, v[, u]) -> (v, acceleration(X)), picklable."""

    def __init__(self, acceleration, n):
        self.acceleration, self.n = acceleration, n

    def __call__(self, X):
        n = self.n
        # the velocity is read before the acceleration can write into X
        velocity = X[:, n : 2 * n].copy()
        acceleration = _check_velocity(self.acceleration(X), "acceleration", X, n)
        return np.hstack([velocity, acceleration])


def rollout_second_order(
    acceleration: Field,
    X0: ArrayLike,
    t_eval: ArrayLike,
    *,
    control: Any = None,
    **solve_ivp_options: Any,
) -> Array:
    """Trajectories of q'' = acceleration(q, q'), or q'' = acceleration(q, q', u)
    with inputs, from one or several states.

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
        Initial states (q, v), finite. They are integrated as given: a v off
        the velocity constraint (A(q) v != 0) keeps its violation along the
        motion, since an acceleration with A q'' = b preserves A v (a
        system's ``admissible_state(q, nu)`` makes admissible ones).
    t_eval : array-like of shape (n_times,)
        At least two finite, strictly increasing times, starting at the
        initial time.
    control : callable or array-like, default=None
        Inputs u (torques, forces) appended to the state: ``acceleration`` is
        then called on X = [q, v, u]. A policy ``control(t, X) -> U`` of the
        states (q, v), or a sequence on ``t_eval``, as in :func:`rollout`.
    **solve_ivp_options
        ``method``, ``rtol``, ``atol`` (defaults "RK45", 1e-8, 1e-10) and
        further options of :func:`scipy.integrate.solve_ivp`, through
        :func:`rollout`.

    Returns
    -------
    states : ndarray of shape (n_times, 2n) or (n_trajectories, n_times, 2n)
        The states (q, v) at ``t_eval``.

    Raises
    ------
    ValueError
        As :func:`rollout`, naming ``X0`` and ``acceleration``; also if ``X0``
        has an odd width.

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
    X0 = _check_starts(X0, "X0")
    if X0.shape[-1] % 2:
        raise ValueError(f"X0 must hold states (q, v) of even width 2n; got shape {X0.shape}")
    if not callable(acceleration):
        raise TypeError(f"acceleration must be callable, X -> Y; got {type(acceleration).__name__}")
    return _rollout(
        _SecondOrderField(acceleration, X0.shape[-1] // 2),
        X0,
        t_eval,
        name="acceleration",
        start_name="X0",
        control=control,
        **solve_ivp_options,
    )
