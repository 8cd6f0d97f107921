r"""Second-order (acceleration-level) nonholonomic systems: true dynamics and data.

The configuration is q in R^n, the velocity v = q', the state X = (q, v) of
width 2n (the estimator's input) and the output y = q'' (width n). The
velocity constraints A(q) v = 0, differentiated along the motion, are the
affine acceleration constraints

    A(q) q'' = b(q, v),    b = -(dA/dt) v = -(sum_l dA/dq_l v_l) v.

With the mass matrix M(q), a known actuation tau(X), an unknown friction F(X)
(what a GP learns) and the Coriolis and centrifugal forces c(q, v), the free
acceleration is a_free = M^{-1} (tau + F - c) and, by the Lagrange-d'Alembert
principle (Gauss' principle of least constraint),

    q'' = a_free - M^{-1} A^T (A M^{-1} A^T)^{-1} (A a_free - b),

the acceleration closest to a_free in the M norm among those with A q'' = b.
``constraint(X)`` returns the pair (A, b) and ``mass_matrix(X)`` returns M, as
``NonholonomicGPRegressor(constraint=..., metric=...)`` takes them.
"""

import numpy as np
from sklearn.utils import check_random_state

from .._geometry._parametric import Parametric
from .._rollout import rollout_second_order, time_grid
from ._settings import check_protocol, draw_rows, missing, vector

__all__ = [
    "SecondOrderSystem",
    "SecondOrderRollingDisk",
    "SecondOrderUnicycle",
    "RollingDiskConstraint",
    "RollingDiskMassMatrix",
    "UnicycleConstraint",
    "UnicycleMassMatrix",
]

# Velocity scale of the smoothed Coulomb friction c tanh(v / scale).
_COULOMB_SCALE = 0.2


def _matvec(A, x):
    """A x for stacks: A (N, r, c), x (N, c) -> (N, r)."""
    return np.einsum("irc,ic->ir", A, x)


def _constant_diagonal(X, diagonal):
    """diag(diagonal) repeated for each of the len(X) samples."""
    d = len(diagonal)
    return np.broadcast_to(np.diag(np.asarray(diagonal, dtype=float)), (len(X), d, d)).copy()


def _learnable_index(estimator, name):
    if name not in estimator.learnable:
        raise ValueError(
            f"{type(estimator).__name__} has no learnable constant {name!r}; "
            f"it has {estimator.learnable}"
        )
    return estimator.learnable.index(name)


def smooth_commands(t, centre, amplitude, random_state=None):
    """Smooth random inputs on the times t, shape (n_times, p): each input the
    mean of three sinusoids of random frequency in (0.2, 1.5) and phase, about
    ``centre`` and within ``amplitude``."""
    rng = check_random_state(random_state)
    t = np.asarray(t, dtype=float)[:, None]
    p = len(centre)
    frequencies = rng.uniform(0.2, 1.5, (3, p))
    phases = rng.uniform(0, 2 * np.pi, (3, p))
    waves = np.sin(t[:, :, None] * frequencies.T[None] + phases.T[None]).mean(axis=2)
    return np.asarray(centre) + np.asarray(amplitude) * waves


def _rolling_disk_constraint(X, radius):
    """(A, b) of the rolling disk at states X = (x, y, phi, theta, x', y', phi', theta')."""
    phi, phi_dot, theta_dot = X[:, 2], X[:, 6], X[:, 7]
    A = np.zeros((len(X), 2, 4))
    A[:, 0, 0] = A[:, 1, 1] = 1.0
    A[:, 0, 3] = -radius * np.cos(phi)
    A[:, 1, 3] = -radius * np.sin(phi)
    b = radius * (phi_dot * theta_dot)[:, None] * np.stack([-np.sin(phi), np.cos(phi)], axis=1)
    return A, b


def _unicycle_constraint(X, skew):
    """(A, b) of the unicycle rolling along phi + skew, at X = (x, y, phi, x', y', phi')."""
    psi = X[:, 2] + skew
    c, s = np.cos(psi), np.sin(psi)
    A = np.stack([s, -c, np.zeros_like(psi)], axis=1)[:, None, :]
    b = -(X[:, 5] * (c * X[:, 3] + s * X[:, 4]))[:, None]
    return A, b


class SecondOrderSystem:
    r"""Base class: a mechanical system q'' under the constraints A(q) q' = 0.

    The state is X = (q, v), v = q', of width 2n. The velocity constraints
    A(q) v = 0 hold along every motion, so the accelerations obey their
    derivative :math:`A(q)\, q'' = b(q, v) = -\dot A(q)\, v`. With the mass
    matrix M, the actuation :math:`\tau`, the friction F and the Coriolis and
    centrifugal forces c, the free acceleration is
    :math:`a_{free} = M^{-1} (\tau + F - c)` and

    .. math::
        q'' = a_{free} - M^{-1} A^T (A M^{-1} A^T)^{-1} (A\, a_{free} - b)
            = P_M\, a_{free} + M^{-1} A^T (A M^{-1} A^T)^{-1} b,

    with :math:`P_M = I - M^{-1} A^T (A M^{-1} A^T)^{-1} A`: the acceleration
    closest to :math:`a_{free}` in the M norm among those with A q'' = b
    (Gauss' principle of least constraint). ``acceleration`` is the true q''
    (with F), ``nominal_acceleration`` the model's without F; both satisfy
    A q'' = b to rounding.

    A subclass gives ``coordinates``, ``angles`` (indices into q),
    ``perturbed`` (indices into q perturbed in the training data) and the
    methods ``constraint``, ``basis``, ``mass_matrix``, ``actuation`` and
    ``friction``; ``coriolis`` is zero unless overridden (right for a
    constant M). Every method is batched over the rows of X (or q), any
    number of them.

    Parameters
    ----------
    initial_conditions : array-like of shape (n_trajectories, 2n)
        Admissible states (q, v), A(q) v = 0, from which the true training
        trajectories start (:meth:`admissible_state` builds them).
    dt : float
        Time step of the sampled trajectories.
    train_horizon : float
        Length of each training trajectory.
    n_train : int
        Number of training states, drawn without replacement from all sampled
        states of all training trajectories.
    state_noise : float
        Std of the Gaussian perturbation of the coordinates ``perturbed`` of
        q of every training state.
    velocity_noise : float
        Std of the Gaussian perturbation of the velocity's coordinates nu in
        the basis B(q) of ker A(q): the training velocity is
        v = B(q) (nu + noise) at the perturbed q, admissible by construction.
    noise : float
        Std of the ambient observation noise on y = q''.
    test_initial_condition : array-like of shape (2n,)
        Admissible start of the test trajectory.
    test_horizon : float
        Length of the test trajectory.

    Examples
    --------
    A skate (a knife edge) coasting against a viscous drag:

    >>> import numpy as np
    >>> from sknhgp.systems import SecondOrderSystem
    >>> class Skate(SecondOrderSystem):
    ...     coordinates, angles, perturbed = ("x", "y", "phi"), (2,), (2,)
    ...     def constraint(self, X):
    ...         c, s, v = np.cos(X[:, 2]), np.sin(X[:, 2]), X[:, 3:]
    ...         A = np.stack([s, -c, 0 * c], 1)[:, None, :]
    ...         return A, -(v[:, 2] * (c * v[:, 0] + s * v[:, 1]))[:, None]
    ...     def basis(self, q):
    ...         c, s, z = np.cos(q[:, 2]), np.sin(q[:, 2]), 0 * q[:, 2]
    ...         return np.stack([np.stack([c, s, z], 1), np.stack([z, z, z + 1], 1)], 2)
    ...     def mass_matrix(self, X):
    ...         return np.broadcast_to(np.diag([1.0, 1.0, 0.5]), (len(X), 3, 3))
    ...     def actuation(self, X):
    ...         return np.zeros((len(X), 3))
    ...     def friction(self, X):
    ...         return -0.1 * X[:, 3:]
    >>> start = (0, 0, 0, 1, 0, 0.5)
    >>> skate = Skate([start], 0.1, 5.0, 20, 0.05, 0.05, 0.01, start, 5.0)
    >>> X, y = skate.training_data(random_state=0)
    >>> X.shape, y.shape
    ((20, 6), (20, 3))
    >>> A, b = skate.constraint(X)
    >>> bool(np.allclose(np.einsum("ikn,in->ik", A, skate.acceleration(X)), b))
    True
    """

    coordinates: tuple[str, ...] = ()
    angles: tuple[int, ...] = ()
    perturbed: tuple[int, ...] = ()

    def __init__(
        self,
        initial_conditions,
        dt,
        train_horizon,
        n_train,
        state_noise,
        velocity_noise,
        noise,
        test_initial_condition,
        test_horizon,
    ):
        self.initial_conditions = initial_conditions
        self.dt = dt
        self.train_horizon = train_horizon
        self.n_train = n_train
        self.state_noise = state_noise
        self.velocity_noise = velocity_noise
        self.noise = noise
        self.test_initial_condition = test_initial_condition
        self.test_horizon = test_horizon

    # -- to be provided by each system
    def constraint(self, X):
        """The pair (A, b): A(q) of shape (N, k, n) and b(q, v) of shape (N, k)."""
        raise missing(self, "constraint(X)")

    def basis(self, q):
        """B(q) of shape (N, n, m), columns spanning ker A(q); q of width n (or 2n)."""
        raise missing(self, "basis(q)")

    def mass_matrix(self, X):
        """M(q) of shape (N, n, n), symmetric positive definite."""
        raise missing(self, "mass_matrix(X)")

    def actuation(self, X):
        """The known generalised forces tau(X), shape (N, n)."""
        raise missing(self, "actuation(X)")

    def friction(self, X):
        """The unknown generalised friction forces F(X), shape (N, n)."""
        raise missing(self, "friction(X)")

    def coriolis(self, X):
        """Coriolis and centrifugal forces c(q, v), shape (N, n): zero for a constant M."""
        return np.zeros((len(X), self.n_coordinates))

    def parametric_constraint(self, **params):
        """A :class:`~sknhgp.constraints.Parametric` computing ``constraint``."""
        raise missing(self, "parametric_constraint(**params)")

    def parametric_metric(self, **params):
        """A :class:`~sknhgp.constraints.Parametric` computing M / m."""
        raise missing(self, "parametric_metric(**params)")

    # -- derived
    @property
    def n_coordinates(self):
        return len(self.coordinates)

    def constraint_matrix(self, q):
        """A(q) of shape (N, k, n); q of width n (or 2n: the velocities are ignored)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))[:, : self.n_coordinates]
        return self.constraint(np.hstack([q, np.zeros_like(q)]))[0]

    def admissible_state(self, q, nu):
        """The state X = (q, B(q) nu), shape (N, 2n): admissible for any nu (N, m)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        nu = np.atleast_2d(np.asarray(nu, dtype=float))
        return np.hstack([q, _matvec(self.basis(q), nu)])

    def free_acceleration(self, X, friction=True):
        """a_free = M^{-1} (tau + F - c), shape (N, n); without F if not ``friction``."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        forces = self.actuation(X) - self.coriolis(X)
        if friction:
            forces = forces + self.friction(X)
        return np.linalg.solve(self.mass_matrix(X), forces[..., None])[..., 0]

    def nominal_free_acceleration(self, X):
        """a_free of the model without friction, M^{-1} (tau - c), shape (N, n)."""
        return self.free_acceleration(X, friction=False)

    def constrained_acceleration(self, X, a_free):
        """Gauss' principle: the q'' with A q'' = b closest to ``a_free`` in the M norm."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        A, b = self.constraint(X)
        MinvAT = np.linalg.solve(self.mass_matrix(X), A.transpose(0, 2, 1))
        residual = _matvec(A, a_free) - b
        multipliers = np.linalg.solve(A @ MinvAT, residual[..., None])[..., 0]
        return a_free - _matvec(MinvAT, multipliers)

    def acceleration(self, X):
        """The true q'' (with friction), shape (N, n)."""
        return self.constrained_acceleration(X, self.free_acceleration(X))

    def nominal_acceleration(self, X):
        """q'' of the model without friction, shape (N, n)."""
        return self.constrained_acceleration(X, self.nominal_free_acceleration(X))

    def time_grid(self, horizon):
        return time_grid(horizon, self.dt)

    def _admissible(self, states, name):
        """``states`` as a float array of admissible states (q, v), or a ValueError."""
        states = np.asarray(states, dtype=float)
        rows = np.atleast_2d(states)
        n = self.n_coordinates
        if rows.ndim != 2 or rows.shape[1] != 2 * n:
            raise ValueError(
                f"{name} must hold states (q, v) of width 2n = {2 * n}; got shape {states.shape}"
            )
        violation = np.abs(_matvec(self.constraint_matrix(rows[:, :n]), rows[:, n:])).max()
        if violation > 1e-8 * (1.0 + np.abs(rows[:, n:]).max()):
            raise ValueError(
                f"{name} must be admissible, A(q) v = 0; |A(q) v| reaches {violation:.3g}. "
                "Build them with admissible_state(q, nu)."
            )
        return states

    def training_data(self, random_state=None):
        """Noisy observations of the true q'' at perturbed admissible states.

        States are sampled along true trajectories from ``initial_conditions``;
        q is perturbed in the coordinates ``perturbed`` and the velocity,
        written v = B(q) nu in the basis of ker A(q), becomes
        B(q') (nu + noise) at the perturbed q', so A(q') v' = 0 to rounding.

        Parameters
        ----------
        random_state : int, RandomState instance or None
            Seeds the subsampling, the perturbation and the noise.

        Returns
        -------
        X : ndarray of shape (n_train, 2n)
            Training states (q, v).
        y : ndarray of shape (n_train, n)
            Observations y_i = q''(X_i) + eta_i, eta_i ~ N(0, noise^2 I).
        """
        check_protocol(self, "train_horizon", "state_noise", "velocity_noise", "noise")
        rng = check_random_state(random_state)
        n = self.n_coordinates
        starts = self._admissible(np.atleast_2d(self.initial_conditions), "initial_conditions")
        t = self.time_grid(self.train_horizon)
        states = rollout_second_order(self.acceleration, starts, t).reshape(-1, 2 * n)
        sampled = draw_rows(rng, states, self.n_train)
        B = self.basis(sampled[:, :n])
        BT = B.transpose(0, 2, 1)
        nu = np.linalg.solve(BT @ B, _matvec(BT, sampled[:, n:])[..., None])[..., 0]
        q = sampled[:, :n].copy()
        dims = list(self.perturbed)
        q[:, dims] += self.state_noise * rng.standard_normal((self.n_train, len(dims)))
        nu += self.velocity_noise * rng.standard_normal(nu.shape)
        X = self.admissible_state(q, nu)
        y = self.acceleration(X) + self.noise * rng.standard_normal((self.n_train, n))
        return X, y

    def test_trajectory(self):
        """The true trajectory from ``test_initial_condition``: (t, states (n_times, 2n))."""
        check_protocol(self, "test_horizon")
        start = self._admissible(self.test_initial_condition, "test_initial_condition")
        t = self.time_grid(self.test_horizon)
        return t, rollout_second_order(self.acceleration, start, t)


class SecondOrderRollingDisk(SecondOrderSystem):
    r"""The vertical rolling disk, driven and steered, at the acceleration level.

    q = (x, y, phi, theta): contact point, heading and rolling angle. Rolling
    without slipping, x' = R cos(phi) theta', y' = R sin(phi) theta':

    .. math::
        A(q) = \begin{bmatrix} 1 & 0 & 0 & -R\cos\varphi \\
                               0 & 1 & 0 & -R\sin\varphi \end{bmatrix},
        \quad b(q, v) = R\, \dot\varphi\, \dot\theta
               \begin{bmatrix} -\sin\varphi \\ \cos\varphi \end{bmatrix},

    so that :math:`\ddot x = R (\cos\varphi\, \ddot\theta - \sin\varphi\,
    \dot\varphi\, \dot\theta)`. The mass matrix is constant,
    M = diag(m, m, J, I) (J about the vertical, I about the axle; a uniform
    disk has J = m R^2 / 4, I = m R^2 / 2), so c = 0. A drive torque holds the
    rolling rate near :math:`\Omega` and a steering torque the turning rate
    near a rate that oscillates with the rolling angle:

    .. math::
        \tau = \bigl(0,\ 0,\ k\,(\omega\,(1 + \tfrac12 \sin\theta) - \dot\varphi),\
               k\,(\Omega - \dot\theta)\bigr).

    The friction, which the GP learns, is a viscous drag on the contact
    point, a turning damping and a smoothed Coulomb rolling resistance:

    .. math::
        F = -\bigl(c_v \dot x,\ c_v \dot y,\ c_\varphi \dot\varphi,\
               c_\theta \tanh(\dot\theta / 0.2)\bigr).

    In reduced coordinates this is
    :math:`(m R^2 + I)\, \ddot\theta = \tau_\theta + F_\theta + R (\cos\varphi
    F_x + \sin\varphi F_y)` and :math:`J \ddot\varphi = \tau_\varphi +
    F_\varphi`. The disk circles with a wobble and stays in a bounded region.

    Parameters
    ----------
    radius : float, default=1.0
        Disk radius R.
    mass : float, default=1.0
        Mass m.
    vertical_inertia : float, default=0.25
        J, the moment of inertia about the vertical (m R^2 / 4).
    axle_inertia : float, default=0.5
        I, the moment of inertia about the axle (m R^2 / 2).
    drag : float, default=0.2
        c_v, viscous drag on (x', y').
    turn_damping : float, default=0.1
        c_phi, viscous damping of the turning rate.
    rolling_resistance : float, default=0.1
        c_theta, the smoothed Coulomb rolling resistance.
    Omega : float, default=1.0
        Target rolling rate of the drive.
    omega : float, default=0.35
        Mean target turning rate of the steering.
    gain : float, default=1.0
        Feedback gain k of both torques.
    **protocol
        Keyword only; the defaults start three training trajectories and the
        test trajectory (0, 0, 0, 0) not rolling (theta' = 0, admissible for
        any R) and sample them for 20 s at dt = 0.05; ``n_train=120``,
        ``state_noise=velocity_noise=0.05``, ``noise=0.03``.
        ``initial_conditions``, ``dt``, ``train_horizon``, ``n_train``,
        ``state_noise``, ``velocity_noise``, ``noise``,
        ``test_initial_condition``, ``test_horizon``: see
        :class:`SecondOrderSystem`.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.systems import SecondOrderRollingDisk
    >>> disk = SecondOrderRollingDisk()
    >>> X, y = disk.training_data(random_state=0)
    >>> X.shape, y.shape
    ((120, 8), (120, 4))
    >>> A, b = disk.constraint(X)
    >>> bool(np.allclose(np.einsum("ikn,in->ik", A, disk.acceleration(X)), b))
    True

    An estimator takes the constraint and the metric as they are:
    ``NonholonomicGPRegressor(constraint=disk.constraint,
    metric=disk.mass_matrix)``, or their parametric forms
    ``disk.parametric_constraint()`` and ``disk.parametric_metric()`` to learn
    R and I / m.
    """

    coordinates = ("x", "y", "phi", "theta")
    angles = (2, 3)
    perturbed = (2, 3)

    def __init__(
        self,
        radius=1.0,
        mass=1.0,
        vertical_inertia=0.25,
        axle_inertia=0.5,
        drag=0.2,
        turn_damping=0.1,
        rolling_resistance=0.1,
        Omega=1.0,
        omega=0.35,
        gain=1.0,
        *,
        initial_conditions=(
            (0, 0, 0.2, 0.1, 0, 0, 0.3, 0),
            (1, 0, -0.6, 0.4, 0, 0, -0.2, 0),
            (0, 1, 0.8, -0.5, 0, 0, 0.5, 0),
        ),
        dt=0.05,
        train_horizon=20.0,
        n_train=120,
        state_noise=0.05,
        velocity_noise=0.05,
        noise=0.03,
        test_initial_condition=(0, 0, 0, 0, 0, 0, 0.35, 0),
        test_horizon=20.0,
    ):
        self.radius = radius
        self.mass = mass
        self.vertical_inertia = vertical_inertia
        self.axle_inertia = axle_inertia
        self.drag = drag
        self.turn_damping = turn_damping
        self.rolling_resistance = rolling_resistance
        self.Omega = Omega
        self.omega = omega
        self.gain = gain
        super().__init__(
            initial_conditions,
            dt,
            train_horizon,
            n_train,
            state_noise,
            velocity_noise,
            noise,
            test_initial_condition,
            test_horizon,
        )

    def constraint(self, X):
        return _rolling_disk_constraint(X, self.radius)

    def basis(self, q):
        phi, zero, one = q[:, 2], np.zeros(len(q)), np.ones(len(q))
        roll = np.stack([self.radius * np.cos(phi), self.radius * np.sin(phi), zero, one], 1)
        turn = np.stack([zero, zero, one, zero], 1)
        return np.stack([roll, turn], axis=2)

    def mass_matrix(self, X):
        m = self.mass
        return _constant_diagonal(X, (m, m, self.vertical_inertia, self.axle_inertia))

    def actuation(self, X):
        theta, phi_dot, theta_dot = X[:, 3], X[:, 6], X[:, 7]
        zero = np.zeros(len(X))
        steer = self.gain * (self.omega * (1 + 0.5 * np.sin(theta)) - phi_dot)
        drive = self.gain * (self.Omega - theta_dot)
        return np.stack([zero, zero, steer, drive], axis=1)

    def friction(self, X):
        return -np.stack(
            [
                self.drag * X[:, 4],
                self.drag * X[:, 5],
                self.turn_damping * X[:, 6],
                self.rolling_resistance * np.tanh(X[:, 7] / _COULOMB_SCALE),
            ],
            axis=1,
        )

    def parametric_constraint(self, **params):
        """:class:`RollingDiskConstraint` at this radius (``params`` override)."""
        return RollingDiskConstraint(**{"radius": self.radius, **params})

    def parametric_metric(self, **params):
        """:class:`RollingDiskMassMatrix` at J / m and I / m (``params`` override)."""
        ratios = {
            "vertical_ratio": self.vertical_inertia / self.mass,
            "axle_ratio": self.axle_inertia / self.mass,
        }
        return RollingDiskMassMatrix(**{**ratios, **params})


class TorqueDrivenRollingDisk(SecondOrderRollingDisk):
    r"""The vertical rolling disk driven by steering and drive torques it is commanded.

    The inputs are the commanded torques u = (tau_phi, tau_theta), applied
    through actuators of unknown gains, and the model of the disk is
    X = [q, v, u] -> q'' (width 10):

    .. math::
        \tau = (0,\ 0,\ g_\varphi u_\varphi,\ g_\theta u_\theta),

    with the friction F of :class:`SecondOrderRollingDisk`, which the nominal
    model (unit gains, no friction) lacks. The acceleration is affine in u
    for fixed (q, v): q'' = a_0(q, v) + sum_j u_j a_j(q), each a_j = P_M M^-1
    g_j e_j admissible for the acceleration constraint A q'' = 0 (the part b
    of the constraint lies in a_0). ``constraint``, ``mass_matrix`` and
    ``basis`` read the state columns, so they apply to X = [q, v, u].
    Training and test trajectories are driven by smooth random torques.

    Parameters
    ----------
    gains : pair of float, default=(0.8, 1.2)
        Gains of the steering and drive actuators.
    radius, mass, vertical_inertia, axle_inertia, drag, turn_damping, rolling_resistance
        As :class:`SecondOrderRollingDisk`.
    **protocol
        Keyword only, as :class:`SecondOrderRollingDisk` (state and velocity
        perturbations are not used: the states are those the commands drove);
        the defaults sample three 20 s trajectories at rest starts.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.systems import TorqueDrivenRollingDisk
    >>> disk = TorqueDrivenRollingDisk()
    >>> X, y = disk.training_data(random_state=0)
    >>> X.shape, y.shape  # X = [q, v, tau_phi, tau_theta]
    ((120, 10), (120, 4))
    >>> A, b = disk.constraint(X)
    >>> bool(np.allclose(np.einsum("ikn,in->ik", A, disk.acceleration(X)), b))
    True
    """

    inputs = ("tau_phi", "tau_theta")
    command_centre = (0.0, 0.3)
    command_amplitude = (0.1, 0.3)

    def __init__(
        self,
        gains=(0.8, 1.2),
        radius=1.0,
        mass=1.0,
        vertical_inertia=0.25,
        axle_inertia=0.5,
        drag=0.2,
        turn_damping=0.1,
        rolling_resistance=0.1,
        **protocol,
    ):
        self.gains = gains
        protocol.setdefault(
            "initial_conditions",
            (
                (0, 0, 0.2, 0.1, 0, 0, 0, 0),
                (1, 0, -0.6, 0.4, 0, 0, 0, 0),
                (0, 1, 0.8, -0.5, 0, 0, 0, 0),
            ),
        )
        protocol.setdefault("test_initial_condition", (0, 0, 0, 0, 0, 0, 0, 0))
        super().__init__(
            radius,
            mass,
            vertical_inertia,
            axle_inertia,
            drag,
            turn_damping,
            rolling_resistance,
            **protocol,
        )

    def _torques(self, X, gains):
        gains = vector(gains, 2, "gains", "torque (steering, drive)")
        u = np.asarray(X, dtype=float)[:, 2 * self.n_coordinates :]
        if u.shape[1] != 2:
            raise ValueError(
                f"X must be [q, v, u] with 2 torque columns after the {2 * self.n_coordinates} "
                f"of the state; got shape {np.shape(X)}"
            )
        zero = np.zeros(len(u))
        return np.stack([zero, zero, gains[0] * u[:, 0], gains[1] * u[:, 1]], axis=1)

    def actuation(self, X):
        return self._torques(X, self.gains)

    def nominal_free_acceleration(self, X):
        X = np.atleast_2d(np.asarray(X, dtype=float))
        return np.linalg.solve(self.mass_matrix(X), self._torques(X, (1.0, 1.0))[..., None])[..., 0]

    def commands(self, t, random_state=None):
        """Smooth random torques on the times t, shape (n_times, 2): steering about
        0 within 0.1, drive about 0.3 within 0.3 (see :func:`smooth_commands`)."""
        return smooth_commands(t, self.command_centre, self.command_amplitude, random_state)

    def _driven(self, start, t, rng):
        u = self.commands(t, rng)
        return rollout_second_order(self.acceleration, start, t, control=u), u

    def training_data(self, random_state=None):
        """Noisy q'' at states and torques along trajectories driven by random torques.

        Returns
        -------
        X : ndarray of shape (n_train, 2n + 2)
            States and the torques commanded there, [q, v, u].
        y : ndarray of shape (n_train, n)
            Observed accelerations q''(X) + noise.
        """
        check_protocol(self, "train_horizon", "noise")
        rng = check_random_state(random_state)
        starts = self._admissible(np.atleast_2d(self.initial_conditions), "initial_conditions")
        t = self.time_grid(self.train_horizon)
        pool = np.concatenate([np.hstack(self._driven(start, t, rng)) for start in starts])
        X = draw_rows(rng, pool, self.n_train)
        noise = self.noise * rng.standard_normal((self.n_train, self.n_coordinates))
        return X, self.acceleration(X) + noise

    def test_trajectory(self):
        """The true trajectory under fixed test torques: (t, torques, states (n_times, 2n))."""
        check_protocol(self, "test_horizon")
        start = self._admissible(self.test_initial_condition, "test_initial_condition")
        t = self.time_grid(self.test_horizon)
        states, u = self._driven(start, t, check_random_state(12345))
        return t, u, states


class SecondOrderUnicycle(SecondOrderSystem):
    r"""The unicycle (knife edge) at the acceleration level: q = (x, y, phi).

    The wheel rolls along :math:`\psi = \varphi + \delta` (``skew`` delta,
    zero for an aligned wheel) and cannot slip sideways:

    .. math::
        A(q) = \begin{bmatrix} \sin\psi & -\cos\psi & 0 \end{bmatrix},
        \quad b(q, v) = -\dot\varphi\, (\cos\psi\, \dot x + \sin\psi\, \dot y),

    with the basis B(q) = [(cos psi, sin psi, 0), (0, 0, 1)] of ker A(q). The
    mass matrix is M = diag(m, m, J), so c = 0. A drive force
    :math:`u_1` along the heading (cos phi, sin phi, 0) and a torque
    :math:`u_2` hold the speed :math:`s = \cos\psi\, \dot x + \sin\psi\, \dot
    y` and the turning rate near targets that vary with the heading:

    .. math::
        u_1 = k\,(V (1 + 0.2 \cos 2\varphi) - s), \quad
        u_2 = k\,(\omega (1 + 0.4 \cos 2\varphi) - \dot\varphi),

    (the even harmonics keep the path bounded). The friction is an ambient
    viscous drag and a turning damping,
    :math:`F = -(c_v \dot x,\ c_v \dot y,\ c_\varphi \dot\varphi)`; the part of
    the forces across the wheel (all of the drive force's
    :math:`\sin\delta\, u_1` when skewed) is cancelled by the constraint
    force. In reduced coordinates,
    :math:`m \dot s = (\cos\psi, \sin\psi) \cdot (\tau + F)_{xy}` and
    :math:`J \ddot\varphi = u_2 + F_\varphi`.

    Parameters
    ----------
    mass : float, default=1.0
        Mass m.
    inertia : float, default=0.25
        J, the moment of inertia about the vertical.
    skew : float, default=0.0
        Angle delta of the wheel's rolling direction from the heading.
    drag : float, default=0.2
        c_v, viscous drag on (x', y').
    turn_damping : float, default=0.1
        c_phi, viscous damping of the turning rate.
    speed : float, default=1.0
        Mean target speed V.
    omega : float, default=0.5
        Mean target turning rate.
    gain : float, default=1.0
        Feedback gain k of both inputs.
    **protocol
        Keyword only; the defaults start three training trajectories and the
        test trajectory (0, 0, 0.7) with zero speed (admissible for any skew)
        and sample them for 20 s at dt = 0.05; ``n_train=120``,
        ``state_noise=velocity_noise=0.05``, ``noise=0.03``.
        ``initial_conditions``, ``dt``, ``train_horizon``, ``n_train``,
        ``state_noise``, ``velocity_noise``, ``noise``,
        ``test_initial_condition``, ``test_horizon``: see
        :class:`SecondOrderSystem`.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.systems import SecondOrderUnicycle
    >>> unicycle = SecondOrderUnicycle()
    >>> t, states = unicycle.test_trajectory()
    >>> states.shape
    (401, 6)
    >>> A = unicycle.constraint_matrix(states)
    >>> bool(np.abs(np.einsum("ikn,in->ik", A, states[:, 3:])).max() < 1e-6)
    True
    """

    coordinates = ("x", "y", "phi")
    angles = (2,)
    perturbed = (0, 1, 2)

    def __init__(
        self,
        mass=1.0,
        inertia=0.25,
        skew=0.0,
        drag=0.2,
        turn_damping=0.1,
        speed=1.0,
        omega=0.5,
        gain=1.0,
        *,
        initial_conditions=(
            (0, 0, 0, 0, 0, 0.5),
            (0.5, -0.5, 1.5, 0, 0, -0.3),
            (-0.5, 0.5, -1.5, 0, 0, 0.2),
        ),
        dt=0.05,
        train_horizon=20.0,
        n_train=120,
        state_noise=0.05,
        velocity_noise=0.05,
        noise=0.03,
        test_initial_condition=(0, 0, 0.7, 0, 0, 0.5),
        test_horizon=20.0,
    ):
        self.mass = mass
        self.inertia = inertia
        self.skew = skew
        self.drag = drag
        self.turn_damping = turn_damping
        self.speed = speed
        self.omega = omega
        self.gain = gain
        super().__init__(
            initial_conditions,
            dt,
            train_horizon,
            n_train,
            state_noise,
            velocity_noise,
            noise,
            test_initial_condition,
            test_horizon,
        )

    def constraint(self, X):
        return _unicycle_constraint(X, self.skew)

    def basis(self, q):
        psi, zero = q[:, 2] + self.skew, np.zeros(len(q))
        roll = np.stack([np.cos(psi), np.sin(psi), zero], 1)
        return np.stack([roll, np.stack([zero, zero, zero + 1], 1)], axis=2)

    def mass_matrix(self, X):
        return _constant_diagonal(X, (self.mass, self.mass, self.inertia))

    def actuation(self, X):
        phi, v = X[:, 2], X[:, 3:]
        psi = phi + self.skew
        speed = np.cos(psi) * v[:, 0] + np.sin(psi) * v[:, 1]
        u1 = self.gain * (self.speed * (1 + 0.2 * np.cos(2 * phi)) - speed)
        u2 = self.gain * (self.omega * (1 + 0.4 * np.cos(2 * phi)) - v[:, 2])
        return np.stack([u1 * np.cos(phi), u1 * np.sin(phi), u2], axis=1)

    def friction(self, X):
        return -X[:, 3:] * np.array([self.drag, self.drag, self.turn_damping])

    def parametric_constraint(self, **params):
        """:class:`UnicycleConstraint` at this skew (``params`` override)."""
        return UnicycleConstraint(**{"skew": self.skew, **params})

    def parametric_metric(self, **params):
        """:class:`UnicycleMassMatrix` at J / m (``params`` override)."""
        return UnicycleMassMatrix(**{"inertia_ratio": self.inertia / self.mass, **params})


class RollingDiskConstraint(Parametric):
    r"""The rolling disk's (A, b) with a radius to learn.

    :math:`A = [[1, 0, 0, -R\cos\varphi], [0, 1, 0, -R\sin\varphi]]`,
    :math:`b = R \dot\varphi \dot\theta (-\sin\varphi, \cos\varphi)` at states
    X = (x, y, phi, theta, x', y', phi', theta'), as
    :meth:`SecondOrderRollingDisk.constraint`. Both are linear in R, and
    :meth:`derivative` is the analytic dA/dR, db/dR.

    Parameters
    ----------
    radius : float, default=1.0
        Disk radius R.
    radius_bounds : pair of float or "fixed", default=(0.05, 20.0)
        Bounds of R for the marginal likelihood; "fixed" keeps it.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.systems import RollingDiskConstraint
    >>> X = np.array([[0.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.5, 1.0]])
    >>> A, b = RollingDiskConstraint(radius=2.0)(X)
    >>> A[0] + 0.0
    array([[ 1.,  0.,  0., -2.],
           [ 0.,  1.,  0.,  0.]])
    >>> b + 0.0
    array([[0., 1.]])
    """

    learnable = ("radius",)

    def __init__(self, radius=1.0, radius_bounds=(0.05, 20.0)):
        self.radius = radius
        self.radius_bounds = radius_bounds

    def __call__(self, X):
        return _rolling_disk_constraint(np.asarray(X, dtype=float), float(self.radius))

    def derivative(self, X, name):
        """(dA/dR, db/dR) at X: A(1) - A(0) and b(1), exactly, A and b being linear in R."""
        _learnable_index(self, name)
        X = np.asarray(X, dtype=float)
        A1, b1 = _rolling_disk_constraint(X, 1.0)
        A0, _ = _rolling_disk_constraint(X, 0.0)
        return A1 - A0, b1


class UnicycleConstraint(Parametric):
    r"""The unicycle's (A, b) with the wheel's skew angle delta to learn.

    :math:`A = [\sin\psi, -\cos\psi, 0]`,
    :math:`b = -\dot\varphi (\cos\psi\, \dot x + \sin\psi\, \dot y)`,
    :math:`\psi = \varphi + \delta`, at X = (x, y, phi, x', y', phi'), as
    :meth:`SecondOrderUnicycle.constraint`. The derivative in delta is
    analytic: A and b rotate with psi, so d/d delta is the value at
    psi + pi / 2.

    Parameters
    ----------
    skew : float, default=0.0
        Angle delta of the rolling direction from the heading phi.
    skew_bounds : pair of float or "fixed", default=(-0.5, 0.5)
        Bounds of delta for the marginal likelihood; "fixed" keeps it.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.systems import UnicycleConstraint
    >>> X = np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.5]])
    >>> A, b = UnicycleConstraint()(X)
    >>> A + 0.0, b
    (array([[[ 0., -1.,  0.]]]), array([[-0.5]]))
    """

    learnable = ("skew",)

    def __init__(self, skew=0.0, skew_bounds=(-0.5, 0.5)):
        self.skew = skew
        self.skew_bounds = skew_bounds

    def __call__(self, X):
        return _unicycle_constraint(np.asarray(X, dtype=float), float(self.skew))

    def derivative(self, X, name):
        """(dA/d delta, db/d delta) at X: the value at psi + pi / 2."""
        _learnable_index(self, name)
        return _unicycle_constraint(np.asarray(X, dtype=float), float(self.skew) + np.pi / 2)


class _DiagonalMassMatrix(Parametric):
    """M / m = diag(1, 1, *ratios), constant, the ratios named in ``learnable``."""

    def __call__(self, X):
        ratios = [float(getattr(self, name)) for name in self.learnable]
        return _constant_diagonal(np.asarray(X), [1.0, 1.0, *ratios])

    def derivative(self, X, name):
        """dM / d ``name``: one at that ratio's diagonal entry, zero elsewhere."""
        index = 2 + _learnable_index(self, name)
        dM = np.zeros((len(X), 2 + len(self.learnable), 2 + len(self.learnable)))
        dM[:, index, index] = 1.0
        return dM


class RollingDiskMassMatrix(_DiagonalMassMatrix):
    r"""The rolling disk's mass matrix over its mass, M / m = diag(1, 1, J / m, I / m).

    Gauss' principle needs M only up to scale, hence the two ratios. Only
    I / m (``axle_ratio``) changes the M-orthogonal projection onto the
    constraints: the constraint forces :math:`A^T \lambda` have no heading
    component, so J / m (``vertical_ratio``) is not identifiable from it.

    Parameters
    ----------
    vertical_ratio : float, default=0.25
        J / m, the inertia about the vertical over the mass (R^2 / 4 for a
        uniform disk).
    axle_ratio : float, default=0.5
        I / m, the inertia about the axle over the mass (R^2 / 2 for a
        uniform disk).
    vertical_ratio_bounds, axle_ratio_bounds : pair of float or "fixed", default=(1e-3, 1e2)
        Bounds of the ratios for the marginal likelihood; "fixed" keeps one.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.systems import RollingDiskMassMatrix
    >>> RollingDiskMassMatrix()(np.zeros((1, 8)))[0]
    array([[1.  , 0.  , 0.  , 0.  ],
           [0.  , 1.  , 0.  , 0.  ],
           [0.  , 0.  , 0.25, 0.  ],
           [0.  , 0.  , 0.  , 0.5 ]])
    """

    learnable = ("vertical_ratio", "axle_ratio")

    def __init__(
        self,
        vertical_ratio=0.25,
        axle_ratio=0.5,
        vertical_ratio_bounds=(1e-3, 1e2),
        axle_ratio_bounds=(1e-3, 1e2),
    ):
        self.vertical_ratio = vertical_ratio
        self.axle_ratio = axle_ratio
        self.vertical_ratio_bounds = vertical_ratio_bounds
        self.axle_ratio_bounds = axle_ratio_bounds


class UnicycleMassMatrix(_DiagonalMassMatrix):
    r"""The unicycle's mass matrix over its mass, M / m = diag(1, 1, J / m).

    The constraint force has no heading component, so J / m does not change
    the M-orthogonal projection (it is the Euclidean one); it is a parameter
    for the estimators that model the free acceleration with M.

    Parameters
    ----------
    inertia_ratio : float, default=0.25
        J / m.
    inertia_ratio_bounds : pair of float or "fixed", default=(1e-3, 1e2)
        Bounds of J / m for the marginal likelihood; "fixed" keeps it.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.systems import UnicycleMassMatrix
    >>> UnicycleMassMatrix(inertia_ratio=0.5).derivative(np.zeros((1, 6)), "inertia_ratio")[0]
    array([[0., 0., 0.],
           [0., 0., 0.],
           [0., 0., 1.]])
    """

    learnable = ("inertia_ratio",)

    def __init__(self, inertia_ratio=0.25, inertia_ratio_bounds=(1e-3, 1e2)):
        self.inertia_ratio = inertia_ratio
        self.inertia_ratio_bounds = inertia_ratio_bounds
