r"""The second-order unicycle (knife edge), possibly skewed: :class:`SecondOrderUnicycle`."""

import numpy as np

from .._core._parameters import store_parameters
from ._learnable import (
    UnicycleConstraint,
    UnicycleMassMatrix,
    _constant_diagonal,
    _unicycle_constraint,
)
from ._second_order import SecondOrderSystem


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
        Keyword only, the settings of :class:`SecondOrderSystem`, sampled as
        :class:`SecondOrderRollingDisk`'s by default; three training
        trajectories and the test trajectory (0, 0, 0.7) start with zero speed
        (admissible for any skew).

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

    _positive = ("mass", "inertia")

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
        store_parameters(self, locals())

    def constraint(self, X):
        X = self._rows(X, 2 * self.n_coordinates)
        return _unicycle_constraint(X, self.skew)

    def basis(self, q):
        q = self._rows(q, self.n_coordinates, "q")
        psi, zero = q[:, 2] + self.skew, np.zeros(len(q))
        roll = np.stack([np.cos(psi), np.sin(psi), zero], 1)
        return np.stack([roll, np.stack([zero, zero, zero + 1], 1)], axis=2)

    def mass_matrix(self, X):
        X = self._rows(X, self.n_coordinates)
        return _constant_diagonal(X, (self.mass, self.mass, self.inertia))

    def actuation(self, X):
        X = self._rows(X, 2 * self.n_coordinates)
        phi, v = X[:, 2], X[:, 3:6]
        psi = phi + self.skew
        speed = np.cos(psi) * v[:, 0] + np.sin(psi) * v[:, 1]
        u1 = self.gain * (self.speed * (1 + 0.2 * np.cos(2 * phi)) - speed)
        u2 = self.gain * (self.omega * (1 + 0.4 * np.cos(2 * phi)) - v[:, 2])
        return np.stack([u1 * np.cos(phi), u1 * np.sin(phi), u2], axis=1)

    def friction(self, X):
        X = self._rows(X, 2 * self.n_coordinates)
        return -X[:, 3:6] * np.array([self.drag, self.drag, self.turn_damping])

    def parametric_constraint(self, **params):
        """:class:`UnicycleConstraint` at this skew (``params`` override)."""
        return UnicycleConstraint(**{"skew": self.skew, **params})

    def parametric_metric(self, **params):
        """:class:`UnicycleMassMatrix` at J / m (``params`` override)."""
        return UnicycleMassMatrix(**{"inertia_ratio": self.inertia / self.mass, **params})
