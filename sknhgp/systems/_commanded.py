r"""Commanded (first-order) systems: q' = f(q, u), the model X = [q, u] -> q' of a real robot.

The base :class:`CommandedSystem` and its two robots, a unicycle and a
car, driven by smooth random commands (:func:`~._base.smooth_commands`).
"""

import numpy as np
from sklearn.utils import check_random_state

from .._core._parameters import store_parameters
from .._core._typing import Array, ArrayLike, RandomState
from .._rollout import rollout
from ._base import _System, smooth_commands
from ._planar import UNICYCLE_STARTS, KinematicCar, _drive_and_turn, _no_side_slip
from ._settings import check_protocol, missing, non_negative, positive, starts, vector


class CommandedSystem(_System):
    r"""Base class: a kinematic system driven by commands, q' = f(q, u).

    The model of a real robot is X = [q, u] -> q', with actuators of unknown
    gains and a drift the nominal model lacks:

    .. math::
        f(q, u) = B(q) \big(\mathrm{gains} \odot u + \varepsilon\, d(q)\big),

    admissible for every u since B(q) spans D_q. The nominal model has unit
    gains and no drift. ``constraint(X)`` and ``basis(X)`` read the state
    columns, so they apply to X = [q, u] (or to q alone). Training data come
    from trajectories driven by smooth random commands (a sum of sinusoids
    per input about ``command_centre``, within ``command_amplitude``),
    sampled at random.

    A subclass gives ``coordinates``, ``inputs``, ``angles``,
    ``command_centre``, ``command_amplitude`` and the methods ``constraint``,
    ``basis`` and ``drift``, each reading the state columns of X.

    Parameters
    ----------
    gains : sequence of float
        Gains of the actuators, one per input.
    epsilon : float
        Size of the drift.
    initial_conditions, dt, train_horizon, n_train, noise, test_initial_condition, test_horizon
        The data protocol's settings, those of :class:`~sknhgp.systems._base._System`
        (the noise is on q').

    Examples
    --------
    Brockett's integrator driven by two velocity commands, with a drift:

    >>> import numpy as np
    >>> from sknhgp.systems import CommandedSystem
    >>> class Brockett(CommandedSystem):
    ...     coordinates, inputs, angles = ("x", "y", "z"), ("u1", "u2"), ()
    ...     command_centre, command_amplitude = (0.0, 0.0), (1.0, 1.0)
    ...     def constraint(self, X):
    ...         x, y = self._states(X)[:, 0], self._states(X)[:, 1]
    ...         return np.stack([y, -x, np.ones_like(x)], 1)[:, None, :]
    ...     def basis(self, X):
    ...         x, y = self._states(X)[:, 0], self._states(X)[:, 1]
    ...         one, zero = np.ones_like(x), np.zeros_like(x)
    ...         return np.stack([np.stack([one, zero, -y], 1), np.stack([zero, one, x], 1)], 2)
    ...     def drift(self, q):
    ...         return 0.2 * np.stack([np.cos(q[:, 2]), np.sin(q[:, 2])], 1)
    >>> robot = Brockett((1.1, 0.9), 0.1, [(0, 0, 0)], 0.05, 5.0, 50, 0.01, (0, 0, 0), 5.0)
    >>> X, y = robot.training_data(random_state=0)
    >>> X.shape, y.shape
    ((50, 5), (50, 3))
    """

    inputs: tuple[str, ...] = ()
    command_centre: tuple[float, ...] = ()
    command_amplitude: tuple[float, ...] = ()
    gains: ArrayLike
    epsilon: float

    def __init__(
        self,
        gains,
        epsilon,
        initial_conditions,
        dt,
        train_horizon,
        n_train,
        noise,
        test_initial_condition,
        test_horizon,
    ):
        store_parameters(self, locals())

    def constraint(self, X: ArrayLike) -> Array:
        """A(q) of shape (n_samples, k, n), from the state columns of X."""
        raise missing(self, "constraint(X)")

    def basis(self, X: ArrayLike) -> Array:
        """B(q) of shape (n_samples, n, m), from the state columns of X."""
        raise missing(self, "basis(X)")

    def drift(self, q: Array) -> Array:
        """d(q) of shape (n_samples, m), the drift in the coordinates of B."""
        raise missing(self, "drift(q)")

    def _check_design(self):
        """The subclass's names and command ranges: one centre and amplitude per input."""
        if not self.coordinates or not self.inputs:
            raise ValueError(
                f"{type(self).__name__} must name its coordinates and inputs (class "
                f"attributes); got coordinates={self.coordinates!r}, inputs={self.inputs!r}"
            )
        p = len(self.inputs)
        vector(self.command_centre, p, "command_centre", "input")
        if np.any(vector(self.command_amplitude, p, "command_amplitude", "input") < 0):
            raise ValueError(f"command_amplitude must be >= 0; got {self.command_amplitude!r}")

    def _velocity(self, X, gains, epsilon):
        X = np.atleast_2d(np.asarray(X, dtype=float))
        n, p = self.n_coordinates, len(self.inputs)
        if X.ndim != 2 or X.shape[1] != n + p:
            raise ValueError(
                f"X must be [q, u], {n} state and {p} input columns ({self.coordinates + self.inputs}); "
                f"got shape {X.shape}"
            )
        gains = vector(gains, p, "gains", f"input {self.inputs}")
        epsilon = float(np.asarray(epsilon))
        if not np.isfinite(epsilon):
            raise ValueError(f"epsilon must be finite; got {epsilon!r}")
        q, u = X[:, :n], X[:, n:]
        nu = gains * u + epsilon * self.drift(q)
        return np.einsum("inm,im->in", self.basis(q), nu)

    def field(self, X: ArrayLike) -> Array:
        """The true f(q, u) at X = [q, u], shape (n_samples, n)."""
        return self._velocity(X, self.gains, self.epsilon)

    def nominal_field(self, X: ArrayLike) -> Array:
        """The nominal model: unit gains, no drift."""
        return self._velocity(X, np.ones(len(self.inputs)), 0.0)

    def commands(self, t: ArrayLike, random_state: RandomState = None) -> Array:
        """Smooth random commands on the times t, shape (n_times, p): each input a
        mean of three sinusoids about ``command_centre``, within ``command_amplitude``."""
        return smooth_commands(t, self.command_centre, self.command_amplitude, random_state)

    def logs(self, random_state: RandomState = None) -> tuple[Array, list]:
        """The true training trajectories under random commands, as a robot logs them.

        Returns
        -------
        t : ndarray of shape (n_times,)
            The time grid of every trajectory.
        trajectories : list of (q, u)
            For each start, the states q (n_times, n) and the commands u
            (n_times, p) applied.
        """
        self._check_design()
        check_protocol(self, "train_horizon")
        rng = check_random_state(random_state)
        t = self.time_grid(self.train_horizon, "train_horizon")
        rows = starts(self.initial_conditions, self.n_coordinates, "initial_conditions")
        return t, [self._run(start, t, rng) for start in np.atleast_2d(rows)]

    # -- the steps of the shared training_data and test_trajectory
    def _check_training(self):
        # the noise first; logs (the pool) checks the design and the protocol
        non_negative(self.noise, "noise")

    def _check_test(self):
        self._check_design()
        super()._check_test()

    def _run(self, start, t, random_state):
        u = self.commands(t, random_state)
        return rollout(self.field, start, t, control=u), u

    def _training_pool(self, rng):
        _, trajectories = self.logs(random_state=rng)
        return np.concatenate([np.hstack([q, u]) for q, u in trajectories])

    def _observe(self, sampled, rng):
        """y = f(q, u) + noise at the drawn [q, u]."""
        eta = rng.standard_normal((len(sampled), self.n_coordinates))
        return sampled, self.field(sampled) + non_negative(self.noise, "noise") * eta


class CommandedUnicycle(CommandedSystem):
    r"""A unicycle driven by speed and turn-rate commands: q' = f(q, u).

    The state is q = (x, y, phi), the input u = (v, w):

    .. math::
        f(q, u) = B(q) \big(\mathrm{gains} \odot u + \varepsilon\,
        (\cos\varphi, \sin x)\big), \quad
        B(q) = \begin{bmatrix} \cos\varphi & 0 \\ \sin\varphi & 0 \\
        0 & 1 \end{bmatrix}.

    Commands: speed in (0.2, 1.2), turn rate in (-1, 1). See
    :class:`CommandedSystem`.

    Parameters
    ----------
    gains : pair of float, default=(0.8, 1.3)
        Gains of the speed and turn-rate actuators.
    epsilon : float, default=0.1
        Size of the drift.
    initial_conditions, dt, train_horizon, n_train, noise, test_initial_condition, test_horizon
        Keyword only: three 10 s training trajectories at dt = 0.05, 120
        samples with noise 0.03, and a 10 s test from (0, 0, 0.3). See
        :class:`CommandedSystem`.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.systems import CommandedUnicycle
    >>> robot = CommandedUnicycle()
    >>> X, y = robot.training_data(random_state=0)
    >>> X.shape, y.shape  # X = [x, y, phi, v, w]
    ((120, 5), (120, 3))
    >>> bool(np.abs(np.einsum("ikn,in->ik", robot.constraint(X), robot.field(X))).max() < 1e-12)
    True
    """

    coordinates = ("x", "y", "phi")
    inputs = ("v", "w")
    angles = (2,)
    command_centre = (0.7, 0.0)
    command_amplitude = (0.5, 1.0)

    def __init__(
        self,
        gains=(0.8, 1.3),
        epsilon=0.1,
        *,
        initial_conditions=UNICYCLE_STARTS,
        dt=0.05,
        train_horizon=10.0,
        n_train=120,
        noise=0.03,
        test_initial_condition=(0, 0, 0.3),
        test_horizon=10.0,
    ):
        store_parameters(self, locals())

    def constraint(self, X: ArrayLike) -> Array:
        """A(q) = [sin phi, -cos phi, 0] of shape (n_samples, 1, 3), from the state columns."""
        return _no_side_slip(self._states(X)[:, 2])

    def basis(self, X: ArrayLike) -> Array:
        """B(q) of shape (n_samples, 3, 2): drive along the heading, turn in place."""
        return _drive_and_turn(self._states(X)[:, 2])

    def drift(self, q: Array) -> Array:
        return np.stack([np.cos(q[:, 2]), np.sin(q[:, 0])], axis=1)


class CommandedCar(CommandedSystem):
    r"""A front-wheel-drive kinematic car driven by speed and steering-rate commands.

    The state is q = (x, y, theta, psi) (rear axle, heading, steering angle)
    of :class:`KinematicCar`, the input u = (v, w): v the front wheel's speed,
    w the steering rate. Neither wheel slips sideways (k = 2), and

    .. math::
        f(q, u) = B(q) \big(\mathrm{gains} \odot u + \varepsilon\,
        (\cos\theta, -\psi)\big), \quad
        B(q) = \begin{bmatrix} L\cos\psi\cos\theta & 0 \\
        L\cos\psi\sin\theta & 0 \\ \sin\psi & 0 \\ 0 & 1 \end{bmatrix}
        \Big/ L\ \text{(drive column)},

    the drive column being the motion of a unit front-wheel speed. The drift
    is a speed bias along the heading and a self-centring steering. Commands:
    speed in (0.2, 1.2), steering rate in (-0.6, 0.6).

    Parameters
    ----------
    gains : pair of float, default=(0.85, 1.25)
        Gains of the speed and steering actuators.
    epsilon : float, default=0.15
        Size of the drift.
    length : float, default=1.0
        Wheelbase L.
    initial_conditions, dt, train_horizon, n_train, noise, test_initial_condition, test_horizon
        Keyword only: three 10 s training trajectories at dt = 0.05, 150
        samples with noise 0.03, and a 10 s test from (0, 0, 0.3, 0). See
        :class:`CommandedSystem`.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.systems import CommandedCar
    >>> car = CommandedCar()
    >>> X, y = car.training_data(random_state=0)
    >>> X.shape, y.shape  # X = [x, y, theta, psi, v, w]
    ((150, 6), (150, 4))
    >>> bool(np.abs(np.einsum("ikn,in->ik", car.constraint(X), car.field(X))).max() < 1e-12)
    True
    """

    coordinates = ("x", "y", "theta", "psi")
    inputs = ("v", "w")
    angles = (2, 3)
    command_centre = (0.7, 0.0)
    command_amplitude = (0.5, 0.6)
    length: float  # the setting the typed methods read, as __init__ stores it

    def __init__(
        self,
        gains=(0.85, 1.25),
        epsilon=0.15,
        length=1.0,
        *,
        initial_conditions=((0, 0, 0, 0), (0.5, -0.5, 1.5, 0.2), (-0.5, 0.5, -1.5, -0.2)),
        dt=0.05,
        train_horizon=10.0,
        n_train=150,
        noise=0.03,
        test_initial_condition=(0, 0, 0.3, 0),
        test_horizon=10.0,
    ):
        store_parameters(self, locals())

    def _car(self):
        return KinematicCar(length=positive(self.length, "length"))

    def constraint(self, X: ArrayLike) -> Array:
        """A(q) of :class:`KinematicCar`, shape (n_samples, 2, 4), from the state columns."""
        return self._car().constraint(self._states(X))

    def basis(self, X: ArrayLike) -> Array:
        """B(q) of shape (n_samples, 4, 2): a unit front-wheel speed, and steering."""
        B = self._car().basis(self._states(X))
        B[:, :, 0] /= positive(self.length, "length")
        return B

    def drift(self, q: Array) -> Array:
        return np.stack([np.cos(q[:, 2]), -q[:, 3]], axis=1)
