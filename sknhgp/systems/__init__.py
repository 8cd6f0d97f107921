r"""Nonholonomic systems with known constraints, true and nominal fields, and data.

Every system is kinematic: q' = f(q), with f(q) = B(q) \nu(q) in the
distribution D_q = ker A(q). Following section V of the paper, the true field
is a nominal one plus a smooth disturbance in adapted coordinates,

    f_nom(q) = B(q) nu_nom(q),    f*(q) = B(q) (nu_nom(q) + delta(q)),

so both are admissible by construction. ``training_data`` samples states along
true trajectories, perturbs them, and observes y = f*(q) + eta with ambient
noise eta ~ N(0, noise^2 I).

Each system offers ``coordinates`` (names), ``angles`` (columns that are
angles), ``constraint(X)`` (A, batched), ``basis(X)`` (B, batched),
``true_field``, ``nominal_field``, ``training_data`` and ``test_trajectory``.
Its bound methods pickle with it, so ``constraint=system.constraint`` survives
``clone``, ``pickle`` and ``joblib``.

The second-order systems (:class:`SecondOrderSystem` and its subclasses) are
mechanical instead: the state is X = (q, q'), the output the acceleration q'',
and ``constraint(X)`` returns the pair (A, b) of the differentiated constraints
A(q) q'' = b(q, q'), with ``mass_matrix(X)`` for Gauss' principle.
"""

import pickle

import numpy as np
from sklearn.utils import check_random_state

from .._core._typing import Array, ArrayLike, RandomState
from .._rollout import rollout, time_grid
from ._mechanics import (
    RollingDiskConstraint,
    RollingDiskMassMatrix,
    SecondOrderRollingDisk,
    SecondOrderSystem,
    SecondOrderUnicycle,
    TorqueDrivenRollingDisk,
    UnicycleConstraint,
    UnicycleMassMatrix,
    smooth_commands,
)
from ._physics import PhysicsDifferentialDrive, PhysicsRollingDisk  # simulated by MuJoCo
from ._settings import check_protocol, draw_rows, missing, non_negative, positive, vector

__all__ = [
    "NonholonomicSystem",
    "VerticalRollingDisk",
    "Unicycle",
    "ChaplyginSleigh",
    "KinematicCar",
    "NonholonomicIntegrator",
    "OmnidirectionalRobot",
    "CommandedSystem",
    "CommandedUnicycle",
    "CommandedCar",
    "SecondOrderSystem",
    "SecondOrderRollingDisk",
    "TorqueDrivenRollingDisk",
    "SecondOrderUnicycle",
    "RollingDiskConstraint",
    "RollingDiskMassMatrix",
    "UnicycleConstraint",
    "UnicycleMassMatrix",
    "PhysicsRollingDisk",
    "PhysicsDifferentialDrive",
]


def _columns(*columns):
    """Stack per-sample columns (each (N, n)) into B of shape (N, n, m)."""
    return np.stack(columns, axis=2)


def _no_side_slip(phi):
    """A(q) = [sin phi, -cos phi, 0] of a unicycle, shape (n_samples, 1, 3)."""
    return np.stack([np.sin(phi), -np.cos(phi), np.zeros_like(phi)], 1)[:, None, :]


def _drive_and_turn(phi):
    """B(q) of a unicycle, shape (n_samples, 3, 2): along the heading, and turning in place."""
    zero = np.zeros_like(phi)
    return _columns(
        np.stack([np.cos(phi), np.sin(phi), zero], 1), np.stack([zero, zero, zero + 1], 1)
    )


_TEST_TRAJECTORY = "_test_trajectory"  # the attribute that keeps it


def _state_key(system, kept):
    """The class and pickled attributes of ``system`` (but ``kept``), which
    determine what its methods compute; None when they do not pickle (a lambda
    attribute), and then nothing is kept."""
    state = {name: value for name, value in vars(system).items() if name != kept}
    try:
        return type(system), pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # anything that does not pickle: compute every time
        return None


class NonholonomicSystem:
    """Base class: a kinematic system q' = B(q) nu(q) under A(q) q' = 0.

    Parameters
    ----------
    initial_conditions : array-like of shape (n_trajectories, n)
        Starts of the true trajectories along which training states are sampled.
    dt : float
        Time step of the sampled trajectories.
    train_horizon : float
        Length of each training trajectory.
    n_train : int
        Number of training states, drawn without replacement from all sampled
        states of all training trajectories.
    state_noise : float
        Std of the Gaussian perturbation added to the perturbed coordinates
        (``perturbed``) of every training state.
    noise : float
        Std of the ambient observation noise on y.
    observe_at_perturbed : bool
        y is f*(q) at the perturbed state (True) or at the sampled one.
    test_initial_condition : array-like of shape (n,)
        Start of the test trajectory.
    test_horizon : float
        Length of the test trajectory.

    Examples
    --------
    A new system provides A, B and the two velocity fields in adapted
    coordinates; data and fields come with the base class:

    >>> import numpy as np
    >>> from sknhgp.systems import NonholonomicSystem
    >>> class Skate(NonholonomicSystem):
    ...     coordinates, angles, perturbed = ("x", "y", "phi"), (2,), (2,)
    ...     def constraint(self, X):
    ...         phi = X[:, 2]
    ...         return np.stack([np.sin(phi), -np.cos(phi), 0 * phi], 1)[:, None, :]
    ...     def basis(self, X):
    ...         c, s, z = np.cos(X[:, 2]), np.sin(X[:, 2]), 0 * X[:, 2]
    ...         return np.stack([np.stack([c, s, z], 1), np.stack([z, z, z + 1], 1)], 2)
    ...     def nominal_velocity(self, X):
    ...         return np.ones((len(X), 2))
    ...     def disturbance(self, X):
    ...         return 0.1 * np.sin(X[:, :2])
    >>> skate = Skate([(0, 0, 0)], 0.1, 5.0, 20, 0.05, 0.01, True, (0, 0, 1), 5.0)
    >>> X, y = skate.training_data(random_state=0)
    >>> X.shape
    (20, 3)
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
        noise,
        observe_at_perturbed,
        test_initial_condition,
        test_horizon,
    ):
        self.initial_conditions = initial_conditions
        self.dt = dt
        self.train_horizon = train_horizon
        self.n_train = n_train
        self.state_noise = state_noise
        self.noise = noise
        self.observe_at_perturbed = observe_at_perturbed
        self.test_initial_condition = test_initial_condition
        self.test_horizon = test_horizon

    # -- to be provided by each system
    def constraint(self, X: Array) -> Array:
        """A(q) of shape (n_samples, k, n)."""
        raise missing(self, "constraint(X)")

    def basis(self, X: Array) -> Array:
        """B(q) of shape (n_samples, n, m), columns spanning D_q."""
        raise missing(self, "basis(X)")

    def nominal_velocity(self, X):
        """nu_nom(q), shape (n_samples, m)."""
        raise missing(self, "nominal_velocity(X)")

    def disturbance(self, X):
        """delta(q), shape (n_samples, m)."""
        raise missing(self, "disturbance(X)")

    # -- derived
    @property
    def n_coordinates(self):
        return len(self.coordinates)

    def nominal_field(self, X: ArrayLike) -> Array:
        """f_nom(q) = B(q) nu_nom(q), shape (n_samples, n)."""
        X = np.atleast_2d(X)
        return np.einsum("inm,im->in", self.basis(X), self.nominal_velocity(X))

    def true_field(self, X: ArrayLike) -> Array:
        """f*(q) = B(q) (nu_nom(q) + delta(q)), shape (n_samples, n)."""
        X = np.atleast_2d(X)
        nu = self.nominal_velocity(X) + self.disturbance(X)
        return np.einsum("inm,im->in", self.basis(X), nu)

    def time_grid(self, horizon: float) -> Array:
        return time_grid(horizon, self.dt)

    def training_data(self, random_state: RandomState = None) -> tuple[Array, Array]:
        """Noisy observations of f* at perturbed states along true trajectories.

        Parameters
        ----------
        random_state : int, RandomState instance or None
            Seeds the subsampling, the state perturbation and the noise.

        Returns
        -------
        X : ndarray of shape (n_train, n)
            Training states (perturbed).
        y : ndarray of shape (n_train, n)
            Observations y_i = f*(q_i) + eta_i.
        """
        check_protocol(self, "train_horizon", "state_noise", "noise")
        rng = check_random_state(random_state)
        t = self.time_grid(self.train_horizon)
        states = rollout(self.true_field, np.asarray(self.initial_conditions, float), t)
        states = states.reshape(-1, self.n_coordinates)
        sampled = draw_rows(rng, states, self.n_train)
        perturbed = sampled.copy()
        dims = list(self.perturbed)
        perturbed[:, dims] += self.state_noise * rng.standard_normal((self.n_train, len(dims)))
        at = perturbed if self.observe_at_perturbed else sampled
        y = self.true_field(at) + self.noise * rng.standard_normal(at.shape)
        return perturbed, y

    def test_trajectory(self) -> tuple[Array, Array]:
        """The true trajectory from ``test_initial_condition``: (t, states).

        It is integrated once and kept (in the instance, so a pickled copy
        sent to a worker has it too) until an attribute of the system
        changes; every call returns fresh copies.
        """
        check_protocol(self, "test_horizon")
        key = _state_key(self, _TEST_TRAJECTORY)
        kept = self.__dict__.get(_TEST_TRAJECTORY)
        if key is None or kept is None or kept[0] != key:
            t = self.time_grid(self.test_horizon)
            states = rollout(self.true_field, np.asarray(self.test_initial_condition, float), t)
            kept = (key, t, states)
            if key is not None:
                self.__dict__[_TEST_TRAJECTORY] = kept
        return kept[1].copy(), kept[2].copy()


class VerticalRollingDisk(NonholonomicSystem):
    r"""The vertical rolling disk of section V of the paper.

    q = (x, y, phi, theta): contact point, heading and rolling angle. Rolling
    without slipping, x' = R cos(phi) theta', y' = R sin(phi) theta':

    .. math::
        A(q) = \begin{bmatrix} 1 & 0 & 0 & -R\cos\varphi \\
                               0 & 1 & 0 & -R\sin\varphi \end{bmatrix},
        \quad B(q) = \begin{bmatrix} R\cos\varphi & 0 \\ R\sin\varphi & 0 \\
                               0 & 1 \\ 1 & 0 \end{bmatrix}.

    nu_nom = (Omega + 0.10 sin phi + 0.06 cos theta,
    omega + 0.08 cos phi - 0.05 sin theta) and
    delta = epsilon (0.60 sin(phi - theta) + 0.25 cos 2 theta,
    0.50 cos(phi + theta) - 0.20 sin 2 phi), as in the paper.

    The protocol's defaults are the paper's where its numbers pin them down.
    The test trajectory starts at the first training start (0, 0, 0.2, 0.1):
    from there the nominal model's mean and final planar errors over T = 25
    are Table 2's nominal row to six digits (0.449343, 1.302615). The
    training trajectories are 10 s long (``train_horizon=10``): Table 1's
    learned noise variances, in normalised units, give back sigma = 0.03 at
    that horizon, and its x' and y' noise levels match it (a 25 s horizon
    gives values outside Table 1's). Where the paper is silent: the 120
    training states are drawn at random without replacement from the
    3 x 201 states of the three trajectories, and y is observed at the
    perturbed state (``observe_at_perturbed=True``).

    Parameters
    ----------
    radius : float, default=1.0
        Disk radius R.
    Omega, omega : float, default=1.0, 0.35
        Nominal rolling and turning rates.
    epsilon : float, default=0.18
        Amplitude of the disturbance delta.
    **protocol
        ``initial_conditions``, ``dt``, ``train_horizon``, ``n_train``,
        ``state_noise``, ``noise``, ``observe_at_perturbed``,
        ``test_initial_condition``, ``test_horizon``: see
        :class:`NonholonomicSystem`; the defaults are the paper's protocol.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.systems import VerticalRollingDisk
    >>> disk = VerticalRollingDisk()
    >>> X, y = disk.training_data(random_state=0)
    >>> X.shape, y.shape
    ((120, 4), (120, 4))
    >>> bool(np.allclose(np.einsum("ikn,in->ik", disk.constraint(X), disk.true_field(X)), 0))
    True
    """

    coordinates = ("x", "y", "phi", "theta")
    angles = (2, 3)
    perturbed = (2, 3)

    def __init__(
        self,
        radius=1.0,
        Omega=1.0,
        omega=0.35,
        epsilon=0.18,
        *,
        initial_conditions=((0, 0, 0.2, 0.1), (0, 0, -0.6, 0.4), (0, 0, 0.8, -0.5)),
        dt=0.05,
        train_horizon=10.0,
        n_train=120,
        state_noise=0.05,
        noise=0.03,
        observe_at_perturbed=True,
        test_initial_condition=(0, 0, 0.2, 0.1),
        test_horizon=25.0,
    ):
        self.radius = radius
        self.Omega = Omega
        self.omega = omega
        self.epsilon = epsilon
        super().__init__(
            initial_conditions,
            dt,
            train_horizon,
            n_train,
            state_noise,
            noise,
            observe_at_perturbed,
            test_initial_condition,
            test_horizon,
        )

    def constraint(self, X):
        phi = X[:, 2]
        A = np.zeros((X.shape[0], 2, 4))
        A[:, 0, 0] = A[:, 1, 1] = 1.0
        A[:, 0, 3] = -self.radius * np.cos(phi)
        A[:, 1, 3] = -self.radius * np.sin(phi)
        return A

    def basis(self, X):
        # columns roll = (R cos phi, R sin phi, 0, 1) and turn = (0, 0, 1, 0), written
        # into zeros: a quarter of the time of stacking them (true_field, and the
        # adapted GP's predict, ask for B at every step of a rollout)
        phi = X[:, 2]
        B = np.zeros((X.shape[0], 4, 2))
        B[:, 0, 0] = self.radius * np.cos(phi)
        B[:, 1, 0] = self.radius * np.sin(phi)
        B[:, 3, 0] = B[:, 2, 1] = 1.0
        return B

    def nominal_velocity(self, X):
        phi, theta = X[:, 2], X[:, 3]
        return np.stack(
            [
                self.Omega + 0.10 * np.sin(phi) + 0.06 * np.cos(theta),
                self.omega + 0.08 * np.cos(phi) - 0.05 * np.sin(theta),
            ],
            axis=1,
        )

    def disturbance(self, X):
        phi, theta = X[:, 2], X[:, 3]
        return self.epsilon * np.stack(
            [
                0.60 * np.sin(phi - theta) + 0.25 * np.cos(2 * theta),
                0.50 * np.cos(phi + theta) - 0.20 * np.sin(2 * phi),
            ],
            axis=1,
        )


class _Planar(NonholonomicSystem):
    """Shared defaults of the planar examples: three starts, a 20 s test."""

    def __init__(self, initial_conditions, test_initial_condition, **protocol):
        defaults = dict(
            dt=0.05,
            train_horizon=20.0,
            n_train=120,
            state_noise=0.05,
            noise=0.03,
            observe_at_perturbed=True,
            test_horizon=20.0,
        )
        defaults.update(protocol)
        super().__init__(
            initial_conditions=initial_conditions,
            test_initial_condition=test_initial_condition,
            **defaults,
        )


class _PlanarRobot(_Planar):
    """A planar robot q = (x, y, phi) with the unicycle's protocol: three starts,
    a disturbance of size ``epsilon``, a test from (0, 0, 0.7)."""

    coordinates = ("x", "y", "phi")
    angles = (2,)
    perturbed = (0, 1, 2)

    def __init__(
        self,
        epsilon=0.2,
        *,
        initial_conditions=((0, 0, 0), (0.5, -0.5, 1.5), (-0.5, 0.5, -1.5)),
        test_initial_condition=(0, 0, 0.7),
        **protocol,
    ):
        self.epsilon = epsilon
        super().__init__(initial_conditions, test_initial_condition, **protocol)


class Unicycle(_PlanarRobot):
    r"""The unicycle (knife edge): q = (x, y, phi), no sideways slip (k = 1).

    A(q) = [sin phi, -cos phi, 0]; B(q) = [(cos phi, sin phi, 0), (0, 0, 1)]
    (drive and turn). nu_nom = (1 + 0.1 cos phi, 0.4 + 0.1 sin phi), and a
    disturbance of size ``epsilon`` that depends on the position too.

    Examples
    --------
    >>> from sknhgp.systems import Unicycle
    >>> Unicycle().constraint(np.zeros((2, 3))).shape
    (2, 1, 3)
    """

    def constraint(self, X):
        return _no_side_slip(X[:, 2])

    def basis(self, X):
        return _drive_and_turn(X[:, 2])

    def nominal_velocity(self, X):
        phi = X[:, 2]
        return np.stack([1 + 0.1 * np.cos(phi), 0.4 + 0.1 * np.sin(phi)], 1)

    def disturbance(self, X):
        x, y, phi = X.T
        return self.epsilon * np.stack(
            [np.sin(0.8 * x) * np.cos(phi), 0.5 * np.cos(0.6 * y) + 0.3 * np.sin(2 * phi)], 1
        )


class ChaplyginSleigh(_Planar):
    r"""The Chaplygin sleigh: q = (x, y, theta), the knife edge at distance ``a``.

    The blade at (x, y) - a (cos theta, sin theta), a behind the point (x, y)
    along the heading, cannot move sideways:
    A(q) = [-sin theta, cos theta, -a] (k = 1, the constraint couples
    translation and rotation, unlike the unicycle's);
    B(q) = [(cos theta, sin theta, 0), (-a sin theta, a cos theta, 1)].

    Examples
    --------
    >>> from sknhgp.systems import ChaplyginSleigh
    >>> s = ChaplyginSleigh()
    >>> q = np.array([[0.0, 0.0, 0.3]])
    >>> bool(np.allclose(s.constraint(q)[0] @ s.basis(q)[0], 0))
    True
    """

    coordinates = ("x", "y", "theta")
    angles = (2,)
    perturbed = (0, 1, 2)

    def __init__(
        self,
        a=0.5,
        epsilon=0.2,
        *,
        initial_conditions=((0, 0, 0), (1, 0, 2), (0, 1, -2)),
        test_initial_condition=(0.5, 0.5, 0.5),
        **protocol,
    ):
        self.a = a
        self.epsilon = epsilon
        super().__init__(initial_conditions, test_initial_condition, **protocol)

    def constraint(self, X):
        theta = X[:, 2]
        return np.stack([-np.sin(theta), np.cos(theta), np.full_like(theta, -self.a)], 1)[
            :, None, :
        ]

    def basis(self, X):
        theta, zero = X[:, 2], np.zeros(len(X))
        return _columns(
            np.stack([np.cos(theta), np.sin(theta), zero], 1),
            np.stack([-self.a * np.sin(theta), self.a * np.cos(theta), zero + 1], 1),
        )

    def nominal_velocity(self, X):
        theta = X[:, 2]
        return np.stack([0.8 + 0.1 * np.sin(theta), 0.3 * np.cos(theta)], 1)

    def disturbance(self, X):
        x, y, theta = X.T
        return self.epsilon * np.stack([np.cos(0.5 * x + theta), 0.5 * np.sin(0.7 * y - theta)], 1)


class KinematicCar(_Planar):
    r"""A kinematic car: q = (x, y, theta, psi), heading theta, steering psi (k = 2).

    Neither the rear wheel (at (x, y)) nor the front wheel (a wheelbase
    ``length`` ahead, turned by psi) slips sideways:

    A(q) = [[sin theta, -cos theta, 0, 0],
    [sin(theta + psi), -cos(theta + psi), -L cos psi, 0]];
    B(q) = [(L cos psi cos theta, L cos psi sin theta, sin psi, 0), (0, 0, 0, 1)]
    (drive, smooth at every steering angle, and steer).

    Examples
    --------
    >>> from sknhgp.systems import KinematicCar
    >>> car = KinematicCar()
    >>> q = np.array([[0.0, 0.0, 0.3, 0.2]])
    >>> bool(np.allclose(car.constraint(q)[0] @ car.basis(q)[0], 0))
    True
    """

    coordinates = ("x", "y", "theta", "psi")
    angles = (2, 3)
    perturbed = (2, 3)

    def __init__(
        self,
        length=1.0,
        epsilon=0.2,
        *,
        initial_conditions=((0, 0, 0, 0), (0, 0, 1, 0.3), (0, 0, -1, -0.3)),
        test_initial_condition=(0, 0, 0.5, 0.1),
        **protocol,
    ):
        self.length = length
        self.epsilon = epsilon
        super().__init__(initial_conditions, test_initial_condition, **protocol)

    def constraint(self, X):
        theta, psi = X[:, 2], X[:, 3]
        A = np.zeros((X.shape[0], 2, 4))
        A[:, 0, 0], A[:, 0, 1] = np.sin(theta), -np.cos(theta)
        A[:, 1, 0], A[:, 1, 1] = np.sin(theta + psi), -np.cos(theta + psi)
        A[:, 1, 2] = -self._wheelbase() * np.cos(psi)
        return A

    def _wheelbase(self):
        # at L = 0 both wheels are one: A loses rank where psi = 0, B's drive vanishes
        return positive(self.length, "length")

    def basis(self, X):
        theta, psi, zero = X[:, 2], X[:, 3], np.zeros(len(X))
        L = self._wheelbase()
        drive = np.stack(
            [L * np.cos(psi) * np.cos(theta), L * np.cos(psi) * np.sin(theta), np.sin(psi), zero], 1
        )
        return _columns(drive, np.stack([zero, zero, zero, zero + 1], 1))

    def nominal_velocity(self, X):
        theta, psi = X[:, 2], X[:, 3]
        return np.stack([1.0 + 0.1 * np.cos(theta), -0.5 * psi + 0.2 * np.sin(theta)], 1)

    def disturbance(self, X):
        theta, psi = X[:, 2], X[:, 3]
        return self.epsilon * np.stack(
            [0.5 * np.sin(theta + 2 * psi), 0.4 * np.cos(theta) - 0.3 * np.sin(3 * psi)], 1
        )


class NonholonomicIntegrator(_Planar):
    r"""Brockett's nonholonomic integrator: q = (x, y, z), z' = x y' - y x'.

    A(q) = [y, -x, 1] (k = 1, depending on the position, not on an angle);
    B(q) = [(1, 0, -y), (0, 1, x)].

    Examples
    --------
    >>> from sknhgp.systems import NonholonomicIntegrator
    >>> s = NonholonomicIntegrator()
    >>> q = np.array([[0.4, -0.2, 1.0]])
    >>> bool(np.allclose(s.constraint(q)[0] @ s.basis(q)[0], 0))
    True
    """

    coordinates = ("x", "y", "z")
    angles = ()
    perturbed = (0, 1)

    def __init__(
        self,
        epsilon=0.2,
        *,
        initial_conditions=((1, 0, 0), (0, 1, 0), (-1, -1, 0)),
        test_initial_condition=(0.5, 0.5, 0),
        **protocol,
    ):
        self.epsilon = epsilon
        protocol.setdefault("train_horizon", 10.0)
        protocol.setdefault("test_horizon", 10.0)
        super().__init__(initial_conditions, test_initial_condition, **protocol)

    def constraint(self, X):
        x, y = X[:, 0], X[:, 1]
        return np.stack([y, -x, np.ones_like(x)], 1)[:, None, :]

    def basis(self, X):
        x, y, zero = X[:, 0], X[:, 1], np.zeros(len(X))
        return _columns(np.stack([zero + 1, zero, -y], 1), np.stack([zero, zero + 1, x], 1))

    def nominal_velocity(self, X):
        x, y = X[:, 0], X[:, 1]
        return np.stack([-y, x], 1) * 0.8  # a rotation in the plane

    def disturbance(self, X):
        x, y = X[:, 0], X[:, 1]
        return self.epsilon * np.stack([np.sin(y) - 0.3 * x, np.cos(x) * 0.5 - 0.3 * y], 1)


class OmnidirectionalRobot(_PlanarRobot):
    r"""A robot on mecanum (omni) wheels: q = (x, y, phi) and no constraint (k = 0).

    It moves in every direction: D_q = R^3, the standard GP's model. Its
    velocity in the body frame, nu = (forward, sideways, turn), is rotated by
    the heading: B(q) = [[cos phi, -sin phi, 0], [sin phi, cos phi, 0],
    [0, 0, 1]]. nu_nom = (0.8 + 0.1 cos phi, 0.3 sin phi, 0.4), and a
    disturbance of size ``epsilon``. ``constraint`` returns one zero row:
    nothing is excluded. It is the free system against which constraint
    discovery must find k = 0.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.systems import OmnidirectionalRobot
    >>> robot = OmnidirectionalRobot()
    >>> robot.constraint(np.zeros((2, 3)))
    array([[[0., 0., 0.]],
    <BLANKLINE>
           [[0., 0., 0.]]])
    """

    def constraint(self, X):
        return np.zeros((len(X), 1, 3))

    def basis(self, X):
        c, s = np.cos(X[:, 2]), np.sin(X[:, 2])
        zero, one = np.zeros_like(c), np.ones_like(c)
        return _columns(
            np.stack([c, s, zero], 1), np.stack([-s, c, zero], 1), np.stack([zero, zero, one], 1)
        )

    def nominal_velocity(self, X):
        phi = X[:, 2]
        return np.stack([0.8 + 0.1 * np.cos(phi), 0.3 * np.sin(phi), 0.4 + 0 * phi], 1)

    def disturbance(self, X):
        x, y, phi = X.T
        return self.epsilon * np.stack(
            [0.5 * np.sin(0.7 * y), 0.4 * np.cos(0.5 * x + phi), 0.3 * np.sin(x - 0.5 * y)], 1
        )


class CommandedSystem:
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
    initial_conditions : array-like of shape (n_trajectories, n)
        Starts of the training trajectories.
    dt, train_horizon, n_train, noise
        Time step, length of each training trajectory, number of training
        samples (drawn without replacement from all sampled states), std of
        the observation noise on q'.
    test_initial_condition, test_horizon
        Start and length of the test trajectory.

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

    coordinates: tuple[str, ...] = ()
    inputs: tuple[str, ...] = ()
    angles: tuple[int, ...] = ()
    command_centre: tuple[float, ...] = ()
    command_amplitude: tuple[float, ...] = ()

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
        self.gains = gains
        self.epsilon = epsilon
        self.initial_conditions = initial_conditions
        self.dt = dt
        self.train_horizon = train_horizon
        self.n_train = n_train
        self.noise = noise
        self.test_initial_condition = test_initial_condition
        self.test_horizon = test_horizon

    @property
    def n_coordinates(self) -> int:
        return len(self.coordinates)

    def _states(self, X):
        return np.atleast_2d(np.asarray(X, dtype=float))[:, : self.n_coordinates]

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

    def time_grid(self, horizon: float) -> Array:
        return time_grid(horizon, self.dt)

    def commands(self, t: ArrayLike, random_state: RandomState = None) -> Array:
        """Smooth random commands on the times t, shape (n_times, p): each input a
        mean of three sinusoids about ``command_centre``, within ``command_amplitude``."""
        return smooth_commands(t, self.command_centre, self.command_amplitude, random_state)

    def training_data(self, random_state: RandomState = None) -> tuple[Array, Array]:
        """Noisy observations of f at states and commands along driven trajectories.

        Returns
        -------
        X : ndarray of shape (n_train, n + p)
            States and the commands applied there, [q, u].
        y : ndarray of shape (n_train, n)
            Observed velocities f(q, u) + noise.
        """
        noise = non_negative(self.noise, "noise")
        rng = check_random_state(random_state)
        _, trajectories = self.logs(random_state=rng)
        pool = np.concatenate([np.hstack([q, u]) for q, u in trajectories])
        X = draw_rows(rng, pool, self.n_train)
        return X, self.field(X) + noise * rng.standard_normal((len(X), self.n_coordinates))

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
        t = self.time_grid(self.train_horizon)
        trajectories = []
        for start in np.atleast_2d(np.asarray(self.initial_conditions, dtype=float)):
            u = self.commands(t, rng)
            trajectories.append((rollout(self.field, start, t, control=u), u))
        return t, trajectories

    def test_trajectory(self) -> tuple[Array, Array, Array]:
        """The true trajectory under fixed test commands: (t, commands, states)."""
        self._check_design()
        check_protocol(self, "test_horizon")
        t = self.time_grid(self.test_horizon)
        u = self.commands(t, random_state=12345)
        q = rollout(self.field, np.asarray(self.test_initial_condition, float), t, control=u)
        return t, u, q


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
        initial_conditions=((0, 0, 0), (0.5, -0.5, 1.5), (-0.5, 0.5, -1.5)),
        dt=0.05,
        train_horizon=10.0,
        n_train=120,
        noise=0.03,
        test_initial_condition=(0, 0, 0.3),
        test_horizon=10.0,
    ):
        super().__init__(
            gains,
            epsilon,
            initial_conditions,
            dt,
            train_horizon,
            n_train,
            noise,
            test_initial_condition,
            test_horizon,
        )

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
        self.length = length
        super().__init__(
            gains,
            epsilon,
            initial_conditions,
            dt,
            train_horizon,
            n_train,
            noise,
            test_initial_condition,
            test_horizon,
        )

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
