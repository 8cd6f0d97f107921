r"""Nonholonomic systems simulated by a physics engine (MuJoCo), not by their formula.

In the kinematic systems of :mod:`sknhgp.systems` the constraint holds exactly
and the velocity is a function of the state. A real robot is not like that:
rolling comes from contact friction (it slips a little), its actuators are
servos with a lag, and its velocity depends on its history. The systems here
are simulated by MuJoCo (the ``mujoco`` package, ``pip install sknhgp[physics]``)
from models written in this module (no download), with the interface of the
kinematic ones: ``constraint``, ``basis``, ``nominal_field`` (the kinematic
model a user has), ``training_data``, ``logs`` and ``test_trajectory``, plus
``test_velocities`` (the simulated q' along the test trajectory: there is no
``true_field`` to evaluate at an arbitrary state) and ``slip`` (|A(q) q'|).
A simulation is deterministic: the same seed gives the same data.

Importing this module does not import ``mujoco``; simulating does.
"""

import math

import numpy as np
from sklearn.utils import check_random_state

from .._core._typing import Array, ArrayLike, RandomState
from .._rollout import time_grid
from ._mechanics import smooth_commands

__all__ = ["PhysicsRollingDisk", "PhysicsDifferentialDrive"]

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


def _steps_per_sample(dt, timestep):
    """How many physics steps make one sample period; dt must be a multiple of timestep."""
    steps = int(round(dt / timestep))
    if steps < 1 or not np.isclose(steps * timestep, dt, rtol=1e-9, atol=0.0):
        raise ValueError(
            f"dt must be a positive multiple of timestep; got dt={dt} and timestep={timestep}"
        )
    return steps


def _no_side_slip(phi):
    """A(q) = [sin phi, -cos phi, 0], shape (n_samples, 1, 3)."""
    return np.stack([np.sin(phi), -np.cos(phi), np.zeros_like(phi)], 1)[:, None, :]


class _Simulated:
    """What both physics systems share: the model, the sampling and the slip."""

    coordinates: tuple[str, ...] = ()
    angles: tuple[int, ...] = ()

    def __init__(
        self,
        friction,
        timestep,
        initial_conditions,
        dt,
        train_horizon,
        n_train,
        noise,
        test_initial_condition,
        test_horizon,
    ):
        self.friction = friction
        self.timestep = timestep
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

    def time_grid(self, horizon: float) -> Array:
        return time_grid(horizon, self.dt)

    def model(self):
        """The compiled ``mujoco.MjModel`` of this system."""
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

    def _sample(self, pool_X, pool_velocity, rng):
        """``n_train`` rows of the pool, drawn without replacement, with noisy velocities."""
        rows = rng.choice(len(pool_X), self.n_train, replace=False)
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
        rates. The training states are simulated ones, not perturbed.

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
        initial_conditions=((0, 0, 0.2, 0.1), (0, 0, -0.6, 0.4), (0, 0, 0.8, -0.5)),
        dt=0.05,
        train_horizon=10.0,
        n_train=120,
        noise=0.03,
        test_initial_condition=(0, 0, 0.2, 0.1),
        test_horizon=25.0,
    ):
        self.radius = radius
        self.Omega = Omega
        self.omega = omega
        self.epsilon = epsilon
        self.servo_gain = servo_gain
        super().__init__(
            friction,
            timestep,
            initial_conditions,
            dt,
            train_horizon,
            n_train,
            noise,
            test_initial_condition,
            test_horizon,
        )

    @property
    def kinematic(self):
        """The :class:`~sknhgp.systems.VerticalRollingDisk` whose rates the servos track."""
        from . import VerticalRollingDisk

        return VerticalRollingDisk(self.radius, self.Omega, self.omega, self.epsilon)

    def xml(self) -> str:
        """The MJCF model."""
        R, kv = self.radius, self.servo_gain
        return f"""<mujoco model="rolling disk">
  <option timestep="{self.timestep}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <worldbody>
    {_FLOOR.format(friction=self.friction)}
    <body name="frame" pos="0 0 {R}">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="phi" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="0.1" diaginertia="0.01 0.01 0.01"/>
      <body name="disk">
        <joint name="theta" type="hinge" axis="0 1 0"/>
        <geom type="cylinder" size="{R} 0.05" euler="90 0 0" mass="1"
              friction="{self.friction} 0.005 0.0001"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <velocity name="roll" joint="theta" kv="{kv}"/>
    <velocity name="turn" joint="phi" kv="{kv}"/>
  </actuator>
</mujoco>"""

    def constraint(self, X: ArrayLike) -> Array:
        """A(q) of the rolling disk, shape (n_samples, 2, 4)."""
        return self.kinematic.constraint(np.atleast_2d(np.asarray(X, dtype=float)))

    def basis(self, X: ArrayLike) -> Array:
        """B(q) of the rolling disk, shape (n_samples, 4, 2)."""
        return self.kinematic.basis(np.atleast_2d(np.asarray(X, dtype=float)))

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
        mujoco = _mujoco()
        model = self.model()
        data = mujoco.MjData(model)
        x, y, phi, theta = np.asarray(start, dtype=float)
        data.qpos[:] = (x, y, 0.0, phi, theta)
        f = self.kinematic.true_field([[x, y, phi, theta]])[0]
        data.qvel[:] = (f[0], f[1], 0.0, f[2], f[3])  # rolling at the commanded rates
        t = self.time_grid(horizon)
        steps = _steps_per_sample(self.dt, self.timestep)
        q, velocity = np.empty((len(t), 4)), np.empty((len(t), 4))
        for k in range(len(t)):
            q[k], velocity[k] = data.qpos[[0, 1, 3, 4]], data.qvel[[0, 1, 3, 4]]
            for _ in range(steps):
                data.ctrl[:] = self._rates(float(data.qpos[3]), float(data.qpos[4]))
                mujoco.mj_step(model, data)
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
        t = self.time_grid(self.train_horizon)
        starts = np.atleast_2d(np.asarray(self.initial_conditions, dtype=float))
        return t, [self.simulate(start, self.train_horizon)[1:] for start in starts]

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

    def test_trajectory(self) -> tuple[Array, Array]:
        """The simulated trajectory from ``test_initial_condition``: (t, states)."""
        t, q, _ = self.simulate(self.test_initial_condition, self.test_horizon)
        return t, q

    def test_velocities(self) -> Array:
        """The simulated q' along :meth:`test_trajectory`, shape (n_times, 4)."""
        return self.simulate(self.test_initial_condition, self.test_horizon)[2]


class PhysicsDifferentialDrive(_Simulated):
    r"""A differential-drive robot commanded by wheel rates, simulated by MuJoCo.

    A 4 kg chassis on two driven wheels (radius ``wheel_radius``, ``track``
    apart on one axle, 0.3 kg each) and a frictionless caster ahead. The
    chassis moves on x, y, z slides and a vertical hinge; q = (x, y, phi), the
    axle's midpoint and the heading. The inputs u = (left, right) are the
    commanded wheel rates (rad/s), tracked by velocity servos (torque
    ``servo_gain`` (u - rate), no limit), so the wheels lag the commands; the
    wheels (spheres of radius r: one contact point below the axle, as a thin
    wheel's) roll by friction, so the robot slips a little sideways. The
    kinematic model (``nominal_field``), exact radius and track and no lag, is

    .. math::
        v = r (u_l + u_r) / 2, \quad \omega = r (u_r - u_l) / b, \quad
        q' = (v \cos\varphi, v \sin\varphi, \omega).

    Training data and logs come from trajectories under smooth random
    commands (:meth:`commands`, about 5 rad/s within 4 rad/s: 0.1 to
    0.9 m/s), X = [q, u] with the command u applied at that time, y the
    simulated q' plus noise.

    Parameters
    ----------
    wheel_radius, track : float, default=0.1, 0.4
        r and b, in metres.
    servo_gain : float, default=5.0
        kv of the wheel servos (N m s).
    friction : float, default=1.0
        Sliding friction coefficient of the wheels' contact.
    timestep : float, default=0.002
        MuJoCo's time step; ``dt`` must be a multiple of it.
    initial_conditions, dt, train_horizon, n_train, noise, test_initial_condition, test_horizon
        Keyword only: three 10 s trajectories sampled at dt = 0.05, 150
        samples with noise 0.03, a 10 s test from (0, 0, 0.3) under the
        commands of seed 12345, as :class:`~sknhgp.systems.CommandedUnicycle`.
        Every trajectory starts with the wheels at the first command.
    previous_command : bool, default=False
        Keyword only. Append the command of one sample earlier, u(t - dt), to
        the inputs (X = [q, u, u(t - dt)], and the test commands have four
        columns): the servos lag, so q' depends on how the command changes,
        not only on its value, and a model that sees only u cannot learn it.

    Examples
    --------
    >>> from sknhgp.systems import PhysicsDifferentialDrive
    >>> robot = PhysicsDifferentialDrive(train_horizon=2.0, n_train=20)
    >>> X, y = robot.training_data(random_state=0)
    >>> X.shape, y.shape  # X = [x, y, phi, left, right]
    ((20, 5), (20, 3))
    """

    coordinates = ("x", "y", "phi")
    inputs = ("left", "right")
    angles = (2,)
    command_centre = (5.0, 5.0)
    command_amplitude = (4.0, 4.0)

    def __init__(
        self,
        wheel_radius=0.1,
        track=0.4,
        servo_gain=5.0,
        friction=1.0,
        timestep=0.002,
        *,
        initial_conditions=((0, 0, 0), (0.5, -0.5, 1.5), (-0.5, 0.5, -1.5)),
        dt=0.05,
        train_horizon=10.0,
        n_train=150,
        noise=0.03,
        test_initial_condition=(0, 0, 0.3),
        test_horizon=10.0,
        previous_command=False,
    ):
        self.wheel_radius = wheel_radius
        self.track = track
        self.servo_gain = servo_gain
        super().__init__(
            friction,
            timestep,
            initial_conditions,
            dt,
            train_horizon,
            n_train,
            noise,
            test_initial_condition,
            test_horizon,
        )
        self.previous_command = previous_command

    def xml(self) -> str:
        """The MJCF model."""
        r, half, kv = self.wheel_radius, self.track / 2, self.servo_gain
        wheel = f'type="sphere" size="{r}" mass="0.3" friction="{self.friction} 0.005 0.0001"'
        # the caster's priority makes its contact frictionless (condim 1) whatever the floor's
        return f"""<mujoco model="differential drive">
  <option timestep="{self.timestep}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <worldbody>
    {_FLOOR.format(friction=self.friction)}
    <body name="chassis" pos="0 0 {r}">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="phi" type="hinge" axis="0 0 1"/>
      <geom type="box" size="0.2 0.15 0.04" pos="0.1 0 0.05" mass="4" contype="0" conaffinity="0"/>
      <geom name="caster" type="sphere" size="{r / 2}" pos="0.25 0 {-r / 2}" mass="0.1"
            condim="1" priority="1"/>
      <body name="left" pos="0 {half} 0">
        <joint name="left" type="hinge" axis="0 1 0"/>
        <geom {wheel}/>
      </body>
      <body name="right" pos="0 {-half} 0">
        <joint name="right" type="hinge" axis="0 1 0"/>
        <geom {wheel}/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <velocity name="left" joint="left" kv="{kv}"/>
    <velocity name="right" joint="right" kv="{kv}"/>
  </actuator>
</mujoco>"""

    def _states(self, X):
        return np.atleast_2d(np.asarray(X, dtype=float))[:, : self.n_coordinates]

    def constraint(self, X: ArrayLike) -> Array:
        """A(q) = [sin phi, -cos phi, 0] of shape (n_samples, 1, 3), from the state columns."""
        return _no_side_slip(self._states(X)[:, 2])

    def basis(self, X: ArrayLike) -> Array:
        """B(q) of shape (n_samples, 3, 2): drive along the heading, turn in place."""
        phi = self._states(X)[:, 2]
        zero = np.zeros_like(phi)
        drive = np.stack([np.cos(phi), np.sin(phi), zero], 1)
        return np.stack([drive, np.stack([zero, zero, zero + 1], 1)], axis=2)

    def nominal_field(self, X: ArrayLike) -> Array:
        """The kinematic model at X = [q, u] (exact r and b, no lag, no slip)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        left, right = X[:, 3], X[:, 4]
        v = self.wheel_radius * (left + right) / 2
        turn = self.wheel_radius * (right - left) / self.track
        return np.einsum("inm,im->in", self.basis(X), np.stack([v, turn], axis=1))

    def commands(self, t: ArrayLike, random_state: RandomState = None) -> Array:
        """Smooth random wheel-rate commands on the times t, shape (n_times, 2)."""
        return smooth_commands(t, self.command_centre, self.command_amplitude, random_state)

    def simulate(
        self, start: ArrayLike, horizon: float, random_state: RandomState = None
    ) -> tuple[Array, Array, Array, Array]:
        """One simulated trajectory from ``start`` = (x, y, phi) under the random
        commands of ``random_state`` (evaluated at every physics step).

        Returns
        -------
        t : ndarray of shape (n_times,)
            The time grid, step ``dt``.
        u : ndarray of shape (n_times, 2), or (n_times, 4)
            The commands at those times (and, with ``previous_command``, one
            sample earlier).
        q : ndarray of shape (n_times, 3)
            The configurations.
        velocity : ndarray of shape (n_times, 3)
            Their simulated time derivative q'.
        """
        mujoco = _mujoco()
        model = self.model()
        data = mujoco.MjData(model)
        t = self.time_grid(horizon)
        steps = _steps_per_sample(self.dt, self.timestep)
        fine = np.arange(-steps, len(t) * steps) * self.timestep  # from t = -dt
        u = self.commands(fine, random_state)
        inputs = u[steps::steps]
        if self.previous_command:
            inputs = np.hstack([inputs, u[:-steps:steps]])
        u = u[steps:]
        x, y, phi = np.asarray(start, dtype=float)
        data.qpos[:] = (x, y, 0.0, phi, 0.0, 0.0)
        f = self.nominal_field([[x, y, phi, *u[0]]])[0]
        data.qvel[:] = (f[0], f[1], 0.0, f[2], *u[0])  # rolling at the first command
        q, velocity = np.empty((len(t), 3)), np.empty((len(t), 3))
        for k in range(len(t)):
            q[k], velocity[k] = data.qpos[[0, 1, 3]], data.qvel[[0, 1, 3]]
            for j in range(k * steps, (k + 1) * steps):
                data.ctrl[:] = u[j]
                mujoco.mj_step(model, data)
        return t, inputs, q, velocity

    def _runs(self, rng):
        """The training trajectories: (t, [(q, u, velocity), ...])."""
        runs = []
        for start in np.atleast_2d(np.asarray(self.initial_conditions, dtype=float)):
            t, u, q, velocity = self.simulate(start, self.train_horizon, rng)
            runs.append((q, u, velocity))
        return t, runs

    def logs(self, random_state: RandomState = None) -> tuple[Array, list]:
        """The simulated training trajectories, as a robot logs them.

        Returns
        -------
        t : ndarray of shape (n_times,)
        trajectories : list of (q, u)
            For each start, the states (n_times, 3) and the commands (n_times, 2).
        """
        t, runs = self._runs(check_random_state(random_state))
        return t, [(q, u) for q, u, _ in runs]

    def training_data(self, random_state: RandomState = None) -> tuple[Array, Array]:
        """``n_train`` samples [q, u] of the training trajectories and their q' plus noise.

        Returns
        -------
        X : ndarray of shape (n_train, 5), or (n_train, 7)
            States and the commands applied there, [q, u] (and u(t - dt)
            with ``previous_command``).
        y : ndarray of shape (n_train, 3)
            Simulated velocities plus noise.
        """
        rng = check_random_state(random_state)
        _, runs = self._runs(rng)
        pool_X = np.concatenate([np.hstack([q, u]) for q, u, _ in runs])
        pool_velocity = np.concatenate([velocity for _, _, velocity in runs])
        return self._sample(pool_X, pool_velocity, rng)

    def test_trajectory(self) -> tuple[Array, Array, Array]:
        """The simulated trajectory under fixed test commands: (t, commands, states)."""
        t, u, q, _ = self.simulate(self.test_initial_condition, self.test_horizon, 12345)
        return t, u, q

    def test_velocities(self) -> Array:
        """The simulated q' along :meth:`test_trajectory`, shape (n_times, 3)."""
        return self.simulate(self.test_initial_condition, self.test_horizon, 12345)[3]
