r"""The planar first-order examples: unicycle, Chaplygin sleigh, car, Brockett's integrator, omni robot.

Each is a :class:`~sknhgp.systems.NonholonomicSystem` with the planar
protocol's defaults (three starts, a 20 s test). The unicycle's A(q) and B(q)
are shared with the commanded and simulated robots.
"""

import numpy as np

from ._first_order import NonholonomicSystem
from ._settings import positive

# The starts (x, y, phi) of the three training trajectories of the planar, commanded and
# simulated unicycle-like robots.
UNICYCLE_STARTS = ((0, 0, 0), (0.5, -0.5, 1.5), (-0.5, 0.5, -1.5))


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


# The planar examples' protocol defaults but their starts (which each example gives).
_PLANAR_PROTOCOL = {
    "dt": 0.05,
    "train_horizon": 20.0,
    "n_train": 120,
    "state_noise": 0.05,
    "noise": 0.03,
    "observe_at_perturbed": True,
    "test_horizon": 20.0,
}


class _Planar(NonholonomicSystem):
    """Shared defaults of the planar examples: three starts, a 20 s test."""

    def __init__(self, initial_conditions, test_initial_condition, **protocol):
        super().__init__(
            initial_conditions=initial_conditions,
            test_initial_condition=test_initial_condition,
            **{**_PLANAR_PROTOCOL, **protocol},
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
        initial_conditions=UNICYCLE_STARTS,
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
        X = self._states(X)
        return _no_side_slip(X[:, 2])

    def basis(self, X):
        X = self._states(X)
        return _drive_and_turn(X[:, 2])

    def nominal_velocity(self, X):
        X = self._states(X)
        phi = X[:, 2]
        return np.stack([1 + 0.1 * np.cos(phi), 0.4 + 0.1 * np.sin(phi)], 1)

    def disturbance(self, X):
        X = self._states(X)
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
        X = self._states(X)
        theta = X[:, 2]
        return np.stack([-np.sin(theta), np.cos(theta), np.full_like(theta, -self.a)], 1)[
            :, None, :
        ]

    def basis(self, X):
        X = self._states(X)
        theta, zero = X[:, 2], np.zeros(len(X))
        return _columns(
            np.stack([np.cos(theta), np.sin(theta), zero], 1),
            np.stack([-self.a * np.sin(theta), self.a * np.cos(theta), zero + 1], 1),
        )

    def nominal_velocity(self, X):
        X = self._states(X)
        theta = X[:, 2]
        return np.stack([0.8 + 0.1 * np.sin(theta), 0.3 * np.cos(theta)], 1)

    def disturbance(self, X):
        X = self._states(X)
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

    _positive = ("length",)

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
        X = self._states(X)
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
        X = self._states(X)
        theta, psi, zero = X[:, 2], X[:, 3], np.zeros(len(X))
        L = self._wheelbase()
        drive = np.stack(
            [L * np.cos(psi) * np.cos(theta), L * np.cos(psi) * np.sin(theta), np.sin(psi), zero], 1
        )
        return _columns(drive, np.stack([zero, zero, zero, zero + 1], 1))

    def nominal_velocity(self, X):
        X = self._states(X)
        theta, psi = X[:, 2], X[:, 3]
        return np.stack([1.0 + 0.1 * np.cos(theta), -0.5 * psi + 0.2 * np.sin(theta)], 1)

    def disturbance(self, X):
        X = self._states(X)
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
        X = self._states(X)
        x, y = X[:, 0], X[:, 1]
        return np.stack([y, -x, np.ones_like(x)], 1)[:, None, :]

    def basis(self, X):
        X = self._states(X)
        x, y, zero = X[:, 0], X[:, 1], np.zeros(len(X))
        return _columns(np.stack([zero + 1, zero, -y], 1), np.stack([zero, zero + 1, x], 1))

    def nominal_velocity(self, X):
        X = self._states(X)
        x, y = X[:, 0], X[:, 1]
        return np.stack([-y, x], 1) * 0.8  # a rotation in the plane

    def disturbance(self, X):
        X = self._states(X)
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
        X = self._states(X)
        return np.zeros((len(X), 1, 3))

    def basis(self, X):
        X = self._states(X)
        c, s = np.cos(X[:, 2]), np.sin(X[:, 2])
        zero, one = np.zeros_like(c), np.ones_like(c)
        return _columns(
            np.stack([c, s, zero], 1), np.stack([-s, c, zero], 1), np.stack([zero, zero, one], 1)
        )

    def nominal_velocity(self, X):
        X = self._states(X)
        phi = X[:, 2]
        return np.stack([0.8 + 0.1 * np.cos(phi), 0.3 * np.sin(phi), 0.4 + 0 * phi], 1)

    def disturbance(self, X):
        X = self._states(X)
        x, y, phi = X.T
        return self.epsilon * np.stack(
            [0.5 * np.sin(0.7 * y), 0.4 * np.cos(0.5 * x + phi), 0.3 * np.sin(x - 0.5 * y)], 1
        )
