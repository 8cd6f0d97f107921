r"""A differential-drive robot simulated by MuJoCo: :class:`PhysicsDifferentialDrive`.

Commanded by its wheel rates, as a robot is, with the interface of
:class:`~sknhgp.systems.CommandedUnicycle` (see :mod:`._physics`).
"""

import numpy as np
from sklearn.utils import check_random_state

from .._core._parameters import store_parameters
from .._core._typing import Array, ArrayLike, RandomState
from ._base import TEST_SEED, Trajectory, smooth_commands
from ._physics import _mjcf, _Simulated
from ._planar import UNICYCLE_STARTS, _drive_and_turn, _no_side_slip
from ._settings import positive, vector


class PhysicsDifferentialDrive(_Simulated):
    r"""A differential-drive robot commanded by wheel rates, simulated by MuJoCo.

    A 4 kg chassis on two driven wheels (radius ``wheel_radius``, ``track``
    apart on one axle, 0.3 kg each) and a frictionless caster ahead. The
    chassis moves on x, y, z slides and a vertical hinge; q = (x, y, phi), the
    axle's midpoint and the heading. The inputs u = (left, right) are the
    commanded wheel rates (rad/s), tracked by velocity servos (torque
    ``servo_gain`` (u - rate), no limit); the wheels (spheres of radius r:
    one contact point below the axle, as a thin wheel's) roll by friction, so
    the robot slips a little sideways, and while the commands change the
    chassis lags its wheels: the contact skids, more the stiffer the servo
    (most of the kinematic model's yaw-rate error; the wheels themselves
    follow their commands closely). The kinematic model (``nominal_field``),
    exact radius and track and no lag, is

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
        columns): the chassis lags its wheels while the commands change, so
        q' depends on how the command changes, not only on its value, and a
        model that sees only u cannot learn it.
        :meth:`actuator_features` turns these inputs into the command rates.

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
    wheel_radius: float  # the settings the typed methods read, as __init__ stores them
    track: float
    servo_gain: float
    previous_command: bool

    def __init__(
        self,
        wheel_radius=0.1,
        track=0.4,
        servo_gain=5.0,
        friction=1.0,
        timestep=0.002,
        *,
        initial_conditions=UNICYCLE_STARTS,
        dt=0.05,
        train_horizon=10.0,
        n_train=150,
        noise=0.03,
        test_initial_condition=(0, 0, 0.3),
        test_horizon=10.0,
        previous_command=False,
    ):
        store_parameters(self, locals())

    _positive = ("wheel_radius", "track", *_Simulated._positive)

    def xml(self) -> str:
        """The MJCF model."""
        r, half, kv = self.wheel_radius, self.track / 2, self.servo_gain
        wheel = f'type="sphere" size="{r}" mass="0.3" friction="{self.friction} 0.005 0.0001"'
        # the caster's priority makes its contact frictionless (condim 1) whatever the floor's
        parts = f"""      <geom type="box" size="0.2 0.15 0.04" pos="0.1 0 0.05" mass="4" contype="0" conaffinity="0"/>
      <geom name="caster" type="sphere" size="{r / 2}" pos="0.25 0 {-r / 2}" mass="0.1"
            condim="1" priority="1"/>
      <body name="left" pos="0 {half} 0">
        <joint name="left" type="hinge" axis="0 1 0"/>
        <geom {wheel}/>
      </body>
      <body name="right" pos="0 {-half} 0">
        <joint name="right" type="hinge" axis="0 1 0"/>
        <geom {wheel}/>
      </body>"""
        servos = (("left", "left", kv), ("right", "right", kv))
        return _mjcf(
            "differential drive", self.timestep, self.friction, "chassis", r, parts, servos
        )

    def constraint(self, X: ArrayLike) -> Array:
        """A(q) = [sin phi, -cos phi, 0] of shape (n_samples, 1, 3), from the state columns."""
        return _no_side_slip(self._states(X)[:, 2])

    def basis(self, X: ArrayLike) -> Array:
        """B(q) of shape (n_samples, 3, 2): drive along the heading, turn in place."""
        return _drive_and_turn(self._states(X)[:, 2])

    def nominal_field(self, X: ArrayLike) -> Array:
        """The kinematic model at X = [q, u] (exact r and b, no lag, no slip)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        return np.einsum("inm,im->in", self.basis(X), self._commanded_motion(X))

    def _commanded_motion(self, X):
        """(v, turn rate) of the kinematic model at the commands X[:, 3:5], (n, 2)."""
        if X.ndim != 2 or X.shape[1] < 5:
            raise ValueError(
                "X must be [q, u]: x, y, phi and the wheel rates left, right (and, with "
                f"previous_command, their previous values); got shape {X.shape}"
            )
        positive(self.wheel_radius, "wheel_radius")
        positive(self.track, "track")
        left, right = X[:, 3], X[:, 4]
        v = self.wheel_radius * (left + right) / 2
        return np.stack([v, self.wheel_radius * (right - left) / self.track], axis=1)

    def _lagged(self):
        """``previous_command``, checked: a bool."""
        if not isinstance(self.previous_command, bool | np.bool_):
            raise ValueError(
                f"previous_command must be True or False; got {self.previous_command!r}"
            )
        return bool(self.previous_command)

    def actuator_features(self, X: ArrayLike) -> Array:
        """X = [q, u, u(t - dt)] with what the actuators do to the motion appended.

        While the commands change the chassis lags its wheels, so q' departs
        from the kinematic model by about the command's rate, and turning
        loads the wheels, by about the commanded lateral acceleration v w.
        Both are zero while the robot drives straight at a steady command,
        where the kinematic model is right: a model linear in them (on top of
        ``nominal_field``, without centring: ``normalize_y=False``) cannot bias
        a steady drive. X must be [q, u, u(t - dt)] with u the wheel rates: a
        bag's [x, y, heading, v, w, v', w'] has as many columns and another
        meaning. Use it as the first step of a pipeline (a
        :class:`~sklearn.preprocessing.FunctionTransformer`); see the user
        guide's section on learning a real robot.

        Parameters
        ----------
        X : array-like of shape (n_samples, 7)
            [x, y, phi, left, right, left(t - dt), right(t - dt)], the inputs of
            ``previous_command=True``.

        Returns
        -------
        ndarray of shape (n_samples, 10)
            X followed by the command rates (u - u(t - dt)) / dt (columns 7
            and 8) and v w of the commanded motion (column 9).
        """
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if X.ndim != 2 or X.shape[1] != 7:
            raise ValueError(
                f"X must have the 7 columns [q, u, u(t - dt)] of previous_command=True, "
                f"got shape {X.shape}."
            )
        rates = (X[:, 3:5] - X[:, 5:7]) / positive(self.dt, "dt")
        v, turn = self._commanded_motion(X).T
        return np.hstack([X, rates, (v * turn)[:, None]])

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
        mujoco, model, data, t, steps = self._new_simulation(horizon)
        fine = np.arange(-steps, len(t) * steps) * self.timestep  # from t = -dt
        u = self.commands(fine, random_state)
        inputs = u[steps::steps]
        if self._lagged():
            inputs = np.hstack([inputs, u[:-steps:steps]])
        u = u[steps:]
        x, y, phi = vector(start, 3, "start", "coordinate (x, y, phi)")
        data.qpos[:] = (x, y, 0.0, phi, 0.0, 0.0)
        f = self.nominal_field([[x, y, phi, *u[0]]])[0]
        data.qvel[:] = (f[0], f[1], 0.0, f[2], *u[0])  # rolling at the first command
        q, velocity = np.empty((len(t), 3)), np.empty((len(t), 3))
        for k in range(len(t)):
            q[k], velocity[k] = data.qpos[[0, 1, 3]], data.qvel[[0, 1, 3]]
            for j in range(k * steps, (k + 1) * steps):
                data.ctrl[:] = u[j]
                mujoco.mj_step(model, data)
        commanded = self.nominal_field(np.hstack([q, inputs[:, :2]]))
        q, velocity = self._checked(q, velocity, commanded)
        return t, inputs, q, velocity

    def _runs(self, rng):
        """The training trajectories: (t, [(q, u, velocity), ...])."""
        runs = []
        self._check_training()
        for start in self._starts():
            t, u, q, velocity = self.simulate(start, self.train_horizon, rng)
            runs.append((q, u, velocity))
        return t, runs

    def logs(self, random_state: RandomState = None) -> tuple[Array, list]:
        """The simulated training trajectories, as a robot logs them.

        Returns
        -------
        t : ndarray of shape (n_times,)
        trajectories : list of (q, u)
            For each start, the states (n_times, 3) and the commands (n_times, 2),
            or (n_times, 4) with u(t - dt) appended if ``previous_command``.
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

    def test_trajectory(self) -> Trajectory:
        """The simulated trajectory under fixed test commands.

        Returns
        -------
        Trajectory
            Its times ``t``, ``states`` q (n_times, 3) and ``commands``
            (n_times, 2), or (n_times, 4) with ``previous_command``. It
            unpacks as ``t, commands, states``.
        """
        self._check_test()
        t, u, q, _ = self.simulate(self.test_initial_condition, self.test_horizon, TEST_SEED)
        return Trajectory(t, q, u)

    def test_velocities(self) -> Array:
        """The simulated q' along :meth:`test_trajectory`, shape (n_times, 3)."""
        self._check_test()
        return self.simulate(self.test_initial_condition, self.test_horizon, TEST_SEED)[3]
