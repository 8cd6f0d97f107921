r"""Nonholonomic systems simulated by a physics engine (MuJoCo), not by their formula.

In the kinematic systems of :mod:`sknhgp.systems` the constraint holds exactly
and the velocity is a function of the state. A real robot is not like that:
rolling comes from contact friction (it slips a little), its actuators are
servos with a lag, and its velocity depends on its history. The systems here
are simulated by MuJoCo (the ``mujoco`` package, ``pip install sknhgp[physics]``)
from models written here (no download), with the interface of the
kinematic ones: ``constraint``, ``basis``, ``nominal_field`` (the kinematic
model a user has), ``training_data``, ``logs`` and ``test_trajectory``, plus
``test_velocities`` (the simulated q' along the test trajectory: there is no
``true_field`` to evaluate at an arbitrary state) and ``slip`` (|A(q) q'|).
A simulation is deterministic: the same seed gives the same data.

This module holds what they share (MuJoCo, the floor, the base
:class:`_Simulated`) and :class:`PhysicsRollingDisk`; the differential drive
is :mod:`._physics_drive`'s. Importing them does not import ``mujoco``;
simulating does.
"""

import math

import numpy as np
from sklearn.utils import check_random_state

from .._core._parameters import store_parameters
from .._core._typing import Array, ArrayLike, RandomState
from ._base import Trajectory, _System
from ._first_order import PAPER_DISK_STARTS, VerticalRollingDisk
from ._settings import draw_rows, positive, starts, vector

# one floor for both: sliding friction mu, MuJoCo's default torsional and rolling terms
_FLOOR = '<geom name="floor" type="plane" size="0 0 1" friction="{friction} 0.005 0.0001"/>'


def _mujoco():
    """The ``mujoco`` module, or an ImportError that says how to install it."""
    try:
        import mujoco
    except ImportError as error:
        raise ImportError(
            "the physics systems simulate with MuJoCo, which is not installed: "
            "pip install sknhgp[physics] (or pip install mujoco)"
        ) from error
    return mujoco


def _mjcf(model, timestep, friction, body, height, parts, servos):
    """The MJCF of a ``body`` at ``height`` on the floor, moving on x, y, z slides and
    a vertical hinge phi, with ``parts`` (its MJCF lines) inside it and velocity
    servos ``servos``, (name, joint, kv) each."""
    actuators = "\n".join(
        f'    <velocity name="{n}" joint="{j}" kv="{kv}"/>' for n, j, kv in servos
    )
    return f"""<mujoco model="{model}">
  <option timestep="{timestep}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <worldbody>
    {_FLOOR.format(friction=friction)}
    <body name="{body}" pos="0 0 {height}">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="phi" type="hinge" axis="0 0 1"/>
{parts}
    </body>
  </worldbody>
  <actuator>
{actuators}
  </actuator>
</mujoco>"""


def _steps_per_sample(dt, timestep):
    """How many physics steps make one sample period; dt must be a multiple of timestep."""
    steps = int(round(dt / timestep))
    if steps < 1 or not np.isclose(steps * timestep, dt, rtol=1e-9, atol=0.0):
        raise ValueError(
            f"dt must be a positive multiple of timestep; got dt={dt} and timestep={timestep}"
        )
    return steps


class _Simulated(_System):
    """What both physics systems share: the model, the sampling and the slip.

    They simulate their trajectories (``simulate``) instead of integrating
    a field, so they give their own ``training_data`` and ``test_trajectory``.
    """

    servo_gain: float  # with the shared settings, stored by each system's __init__
    friction: float
    timestep: float
    # the settings of the model that must be positive: each system's geometry and these
    _positive: tuple[str, ...] = ("servo_gain", "friction", "timestep")

    def model(self):
        """The compiled ``mujoco.MjModel`` of this system."""
        for name in self._positive:
            positive(getattr(self, name), name)
        return _mujoco().MjModel.from_xml_string(self.xml())

    def xml(self) -> str:
        raise NotImplementedError

    def constraint(self, X: ArrayLike) -> Array:
        raise NotImplementedError

    def slip(self, X: ArrayLike, velocity: ArrayLike) -> Array:
        """The slip ``|A(q) q'|`` at every sample (the state columns of X), shape (n_samples,)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        velocity = np.atleast_2d(np.asarray(velocity, dtype=float))
        return np.linalg.norm(np.einsum("ikn,in->ik", self.constraint(X), velocity), axis=-1)

    def _check_training(self):
        super()._check_training()
        self.time_grid(self.train_horizon, "train_horizon")
        self._starts()

    def _check_test(self):
        super()._check_test()
        self.time_grid(self.test_horizon, "test_horizon")
        self._test_start()

    def _new_simulation(self, horizon):
        """(mujoco, model, data) of a fresh simulation, the sample times up to
        ``horizon`` and the physics steps in one sample period."""
        mujoco = _mujoco()
        model = self.model()
        t = self.time_grid(horizon)
        steps = _steps_per_sample(self.dt, self.timestep)
        return mujoco, model, mujoco.MjData(model), t, steps

    def _checked(self, q: Array, velocity: Array, commanded: Array) -> tuple[Array, Array]:
        """(q, velocity), refused where the simulation diverged: servos track the
        ``commanded`` velocities (along q), so no rate exceeds twice the largest of
        them (measured: 1.0 times, also when low friction makes the contact skid;
        a servo too stiff for the time step oscillates to 3.7 times and more)."""
        scale, largest = np.max(np.abs(commanded)), np.max(np.abs(velocity))
        if np.all(np.isfinite(q)) and largest <= 2 * scale:
            return q, velocity
        raise ValueError(
            f"the MuJoCo simulation diverged (rates up to {largest:.3g}, commanded up to "
            f"{scale:.3g}): lower servo_gain = {self.servo_gain!r} or timestep = "
            f"{self.timestep!r}"
        )

    def _starts(self):
        """The training trajectories' starts, one a row."""
        return np.atleast_2d(
            starts(self.initial_conditions, self.n_coordinates, "initial_conditions")
        )

    def _sample(self, pool_X, pool_velocity, rng):
        """``n_train`` rows of the pool, drawn without replacement, with noisy velocities."""
        rows = draw_rows(rng, np.arange(len(pool_X)), self.n_train)
        noise = self.noise * rng.standard_normal((self.n_train, self.n_coordinates))
        return pool_X[rows], pool_velocity[rows] + noise


class PhysicsRollingDisk(_Simulated):
    r"""The paper's vertical rolling disk, rolling by contact friction in MuJoCo.

    A disk (a cylinder of radius R, 0.1 thick, 1 kg) stands on a plane, held
    vertical by its joints: x, y, z slides, a vertical hinge (the heading phi)
    and the axle (the rolling angle theta); q = (x, y, phi, theta) as in
    :class:`~sknhgp.systems.VerticalRollingDisk`. Nothing enforces rolling but
    the friction of the contact. Two velocity servos (``servo_gain``, torque
    kv (target - rate)) on the axle and the heading are asked, at every
    physics step, for the rates nu(q) = nu_nom(q) + delta(q) of the kinematic
    disk (``commanded_field``): the disk follows them with a lag and a little
    slip. ``nominal_field`` is the kinematic nominal model B(q) nu_nom(q).

    Parameters
    ----------
    radius, Omega, omega, epsilon : float, default=1.0, 1.0, 0.35, 0.18
        As in :class:`~sknhgp.systems.VerticalRollingDisk`.
    servo_gain : float, default=20.0
        kv of the velocity servos (N m s).
    friction : float, default=1.0
        Sliding friction coefficient of the contact.
    timestep : float, default=0.002
        MuJoCo's time step; ``dt`` must be a multiple of it.
    initial_conditions, dt, train_horizon, n_train, noise, test_initial_condition, test_horizon
        Keyword only, the kinematic disk's protocol (three 10 s trajectories
        sampled at dt = 0.05, 120 samples with noise 0.03, a 25 s test from
        (0, 0, 0.2, 0.1)). Every trajectory starts rolling at the commanded
        rates. The training states are simulated ones, not perturbed, and the
        disk's motion has nothing random: the test starts where the first
        training trajectory does, so its first ``train_horizon`` seconds are
        that trajectory's states (the paper's protocol extrapolates past them).

    Examples
    --------
    >>> from sknhgp.systems import PhysicsRollingDisk
    >>> disk = PhysicsRollingDisk(train_horizon=2.0, n_train=20)
    >>> X, y = disk.training_data(random_state=0)
    >>> X.shape, y.shape
    ((20, 4), (20, 4))
    >>> t, q = disk.test_trajectory()
    >>> bool(disk.slip(q, disk.test_velocities()).max() < 0.02)  # rolls, slipping a little
    True
    """

    coordinates = ("x", "y", "phi", "theta")
    angles = (2, 3)
    radius: float  # the settings the typed methods read, as __init__ stores them
    servo_gain: float

    def __init__(
        self,
        radius=1.0,
        Omega=1.0,
        omega=0.35,
        epsilon=0.18,
        servo_gain=20.0,
        friction=1.0,
        timestep=0.002,
        *,
        initial_conditions=PAPER_DISK_STARTS,
        dt=0.05,
        train_horizon=10.0,
        n_train=120,
        noise=0.03,
        test_initial_condition=PAPER_DISK_STARTS[0],
        test_horizon=25.0,
    ):
        store_parameters(self, locals())

    _positive = ("radius", *_Simulated._positive)

    @property
    def kinematic(self):
        """The :class:`~sknhgp.systems.VerticalRollingDisk` whose rates the servos track."""
        return VerticalRollingDisk(self.radius, self.Omega, self.omega, self.epsilon)

    def xml(self) -> str:
        """The MJCF model."""
        R, kv = self.radius, self.servo_gain
        parts = f"""      <inertial pos="0 0 0" mass="0.1" diaginertia="0.01 0.01 0.01"/>
      <body name="disk">
        <joint name="theta" type="hinge" axis="0 1 0"/>
        <geom type="cylinder" size="{R} 0.05" euler="90 0 0" mass="1"
              friction="{self.friction} 0.005 0.0001"/>
      </body>"""
        servos = (("roll", "theta", kv), ("turn", "phi", kv))
        return _mjcf("rolling disk", self.timestep, self.friction, "frame", R, parts, servos)

    def constraint(self, X: ArrayLike) -> Array:
        """A(q) of the rolling disk, shape (n_samples, 2, 4)."""
        return self.kinematic.constraint(X)  # which reads X as rows, checked

    def basis(self, X: ArrayLike) -> Array:
        """B(q) of the rolling disk, shape (n_samples, 4, 2)."""
        return self.kinematic.basis(X)  # which reads X as rows, checked

    def nominal_field(self, X: ArrayLike) -> Array:
        """The kinematic nominal model B(q) nu_nom(q), shape (n_samples, 4)."""
        return self.kinematic.nominal_field(X)

    def commanded_field(self, X: ArrayLike) -> Array:
        """B(q) nu(q): the kinematic field the servos are asked to realise."""
        return self.kinematic.true_field(X)

    def simulate(self, start: ArrayLike, horizon: float) -> tuple[Array, Array, Array]:
        """One simulated trajectory from ``start`` = (x, y, phi, theta).

        Returns
        -------
        t : ndarray of shape (n_times,)
            The time grid, step ``dt``.
        q : ndarray of shape (n_times, 4)
            The configurations.
        velocity : ndarray of shape (n_times, 4)
            Their simulated time derivative q'.
        """
        mujoco, model, data, t, steps = self._new_simulation(horizon)
        x, y, phi, theta = vector(start, 4, "start", "coordinate (x, y, phi, theta)")
        data.qpos[:] = (x, y, 0.0, phi, theta)
        f = self.kinematic.true_field([[x, y, phi, theta]])[0]
        data.qvel[:] = (f[0], f[1], 0.0, f[2], f[3])  # rolling at the commanded rates
        q, velocity = np.empty((len(t), 4)), np.empty((len(t), 4))
        for k in range(len(t)):
            q[k], velocity[k] = data.qpos[[0, 1, 3, 4]], data.qvel[[0, 1, 3, 4]]
            for _ in range(steps):
                data.ctrl[:] = self._rates(float(data.qpos[3]), float(data.qpos[4]))
                mujoco.mj_step(model, data)
        q, velocity = self._checked(q, velocity, self.commanded_field(q))
        return t, q, velocity

    def _rates(self, phi, theta):
        """nu(q) = nu_nom + delta of the kinematic disk, in scalars (it runs every step)."""
        e, sin, cos = self.epsilon, math.sin, math.cos
        roll = self.Omega + 0.10 * sin(phi) + 0.06 * cos(theta)
        roll += e * (0.60 * sin(phi - theta) + 0.25 * cos(2 * theta))
        turn = self.omega + 0.08 * cos(phi) - 0.05 * sin(theta)
        turn += e * (0.50 * cos(phi + theta) - 0.20 * sin(2 * phi))
        return roll, turn

    def logs(self, random_state: RandomState = None) -> tuple[Array, list]:
        """The simulated training trajectories: (t, [(q, velocity), ...]).

        ``random_state`` is accepted for the interface: the disk's rates are a
        function of its state, so its trajectories have nothing random.
        """
        self._check_training()
        t = self.time_grid(self.train_horizon, "train_horizon")
        return t, [self.simulate(start, self.train_horizon)[1:] for start in self._starts()]

    def training_data(self, random_state: RandomState = None) -> tuple[Array, Array]:
        """``n_train`` simulated states and their velocities plus noise.

        Returns
        -------
        X : ndarray of shape (n_train, 4)
        y : ndarray of shape (n_train, 4)
            q' + eta, eta ~ N(0, noise^2 I).
        """
        rng = check_random_state(random_state)
        _, trajectories = self.logs()
        pool_q, pool_velocity = (np.concatenate(part) for part in zip(*trajectories))
        return self._sample(pool_q, pool_velocity, rng)

    def test_trajectory(self) -> Trajectory:
        """The simulated trajectory from ``test_initial_condition``.

        Returns
        -------
        Trajectory
            Its times ``t`` and ``states`` q (n_times, 4); ``commands`` is
            None. It unpacks as ``t, states``.
        """
        self._check_test()
        t, q, _ = self.simulate(self.test_initial_condition, self.test_horizon)
        return Trajectory(t, q)

    def test_velocities(self) -> Array:
        """The simulated q' along :meth:`test_trajectory`, shape (n_times, 4)."""
        self._check_test()
        return self.simulate(self.test_initial_condition, self.test_horizon)[2]
