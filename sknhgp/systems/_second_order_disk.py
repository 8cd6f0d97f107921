r"""The second-order rolling disks: :class:`SecondOrderRollingDisk` and its torque-driven form.

The vertical rolling disk at the acceleration level (state X = (q, v)), held
on a wobbling circle by feedback torques, and :class:`TorqueDrivenRollingDisk`,
the same disk driven by commanded torques, X = [q, v, u].
"""

import numpy as np

from .._core._parameters import store_parameters
from .._rollout import rollout_second_order
from ._base import smooth_commands
from ._first_order import _DiskLayout
from ._learnable import (
    RollingDiskConstraint,
    RollingDiskMassMatrix,
    _constant_diagonal,
    _rolling_disk_constraint,
)
from ._second_order import SecondOrderSystem
from ._settings import check_protocol, vector

# Velocity scale of the smoothed Coulomb friction c tanh(v / scale).
_COULOMB_SCALE = 0.2


class SecondOrderRollingDisk(_DiskLayout, SecondOrderSystem):
    r"""The vertical rolling disk, driven and steered, at the acceleration level.

    The configuration q = (x, y, phi, theta) and the rolling constraint
    A(q) are those of :class:`~sknhgp.systems.VerticalRollingDisk`;
    differentiated, they give

    .. math::
        b(q, v) = R\, \dot\varphi\, \dot\theta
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
        Keyword only, the settings of :class:`SecondOrderSystem`. The defaults
        start three training trajectories and the test trajectory (0, 0, 0, 0)
        not rolling (theta' = 0, admissible for any R) and sample them for 20 s
        at dt = 0.05; ``n_train=120``, ``state_noise=velocity_noise=0.05``,
        ``noise=0.03``.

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

    _positive = ("radius", "mass", "vertical_inertia", "axle_inertia")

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
        store_parameters(self, locals())

    def constraint(self, X):
        X = self._rows(X, 2 * self.n_coordinates)
        return _rolling_disk_constraint(X, self.radius)

    def basis(self, q):
        q = self._rows(q, self.n_coordinates, "q")
        phi, zero, one = q[:, 2], np.zeros(len(q)), np.ones(len(q))
        roll = np.stack([self.radius * np.cos(phi), self.radius * np.sin(phi), zero, one], 1)
        turn = np.stack([zero, zero, one, zero], 1)
        return np.stack([roll, turn], axis=2)

    def mass_matrix(self, X):
        X = self._rows(X, self.n_coordinates)
        m = self.mass
        return _constant_diagonal(X, (m, m, self.vertical_inertia, self.axle_inertia))

    def actuation(self, X):
        X = self._rows(X, 2 * self.n_coordinates)
        theta, phi_dot, theta_dot = X[:, 3], X[:, 6], X[:, 7]
        zero = np.zeros(len(X))
        steer = self.gain * (self.omega * (1 + 0.5 * np.sin(theta)) - phi_dot)
        drive = self.gain * (self.Omega - theta_dot)
        return np.stack([zero, zero, steer, drive], axis=1)

    def friction(self, X):
        X = self._rows(X, 2 * self.n_coordinates)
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
        X = self._rows(X, 2 * self.n_coordinates)
        return self._torques(X, self.gains)

    def nominal_free_acceleration(self, X):
        X = np.atleast_2d(np.asarray(X, dtype=float))
        return np.linalg.solve(self.mass_matrix(X), self._torques(X, (1.0, 1.0))[..., None])[..., 0]

    def commands(self, t, random_state=None):
        """Smooth random torques on the times t, shape (n_times, 2): steering about
        0 within 0.1, drive about 0.3 within 0.3 (see :func:`smooth_commands`)."""
        return smooth_commands(t, self.command_centre, self.command_amplitude, random_state)

    # -- the steps of the shared training_data and test_trajectory: driven by
    # random torques, the states are those the torques drove (not perturbed)
    def _check_training(self):
        check_protocol(self, "train_horizon", "noise")

    def _run(self, start, t, random_state):
        u = self.commands(t, random_state)
        return rollout_second_order(self.acceleration, start, t, control=u), u

    def _training_pool(self, rng):
        t = self.time_grid(self.train_horizon, "train_horizon")
        return np.concatenate([np.hstack(self._run(start, t, rng)) for start in self._starts()])

    def _observe(self, sampled, rng):
        """y = q''(X) + noise at the drawn X = [q, v, u]."""
        noise = self.noise * rng.standard_normal((self.n_train, self.n_coordinates))
        return sampled, self.acceleration(sampled) + noise
