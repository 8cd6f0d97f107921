"""The MuJoCo-simulated systems: deterministic, the kinematic systems' interface, small slip."""

import pickle
import subprocess
import sys

import numpy as np
import pytest
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.gaussian_process.kernels import DotProduct, WhiteKernel
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import FunctionTransformer

from sknhgp import AdaptedCoordinatesGPRegressor
from sknhgp.kernels import ActiveDims
from sknhgp.systems import CommandedUnicycle, PhysicsDifferentialDrive, PhysicsRollingDisk, _physics

pytest.importorskip("mujoco")

SHORT = dict(train_horizon=2.0, n_train=30, test_horizon=3.0)


def disk(**options):
    return PhysicsRollingDisk(**{**SHORT, **options})


def robot(**options):
    return PhysicsDifferentialDrive(**{**SHORT, **options})


def test_importing_sknhgp_does_not_import_mujoco():
    code = "import sys, sknhgp.systems; assert 'mujoco' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_without_mujoco_the_error_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco raises ImportError
    with pytest.raises(ImportError, match=r"pip install sknhgp\[physics\]"):
        disk().test_trajectory()


@pytest.mark.parametrize("make", [disk, robot])
def test_deterministic_given_a_seed(make):
    X, y = make().training_data(random_state=3)
    X_again, y_again = make().training_data(random_state=3)
    np.testing.assert_array_equal(X, X_again)
    np.testing.assert_array_equal(y, y_again)
    assert not np.array_equal(y, make().training_data(random_state=4)[1])


def test_disk_has_the_kinematic_disks_interface():
    system = disk()
    X, y = system.training_data(random_state=0)
    assert X.shape == y.shape == (30, 4)
    t, q = system.test_trajectory()
    assert t.shape == (61,) and q.shape == (61, 4)
    assert system.test_velocities().shape == (61, 4)
    assert system.constraint(q).shape == (61, 2, 4) and system.basis(q).shape == (61, 4, 2)
    assert system.nominal_field(q).shape == (61, 4)
    t_logs, trajectories = system.logs()
    assert len(trajectories) == 3 and trajectories[0][0].shape == (len(t_logs), 4)


def test_robot_has_the_commanded_systems_interface():
    system, kinematic = robot(), CommandedUnicycle(train_horizon=2.0, test_horizon=3.0)
    X, y = system.training_data(random_state=0)
    assert X.shape == (30, 5) and y.shape == (30, 3)
    (t, u, q), (t_k, u_k, q_k) = system.test_trajectory(), kinematic.test_trajectory()
    assert (t.shape, u.shape, q.shape) == (t_k.shape, u_k.shape, q_k.shape)
    assert system.coordinates == kinematic.coordinates and system.angles == kinematic.angles
    t_logs, trajectories = system.logs(random_state=0)
    q_log, u_log = trajectories[0]
    assert q_log.shape == (len(t_logs), 3) and u_log.shape == (len(t_logs), 2)
    # the training samples are rows of the logged trajectories
    pool = np.vstack([np.hstack(pair) for pair in trajectories])
    assert all(np.any(np.all(pool == row, axis=1)) for row in X)


def test_previous_command_is_the_command_one_sample_earlier():
    t, u, _ = robot(previous_command=True).test_trajectory()
    assert u.shape == (len(t), 4)
    np.testing.assert_array_equal(u[1:, 2:], u[:-1, :2])
    np.testing.assert_array_equal(u[:, :2], robot().test_trajectory()[1])


@pytest.mark.parametrize("make, measured", [(disk, 0.0078), (robot, 0.0058)])
def test_slip_is_small_but_not_zero(make, measured):
    """Rolling is friction, not a formula: |A q'| stays near the measured max
    (docs/user_guide.rst), a few mm/s at speeds near 1 m/s."""
    system = make(test_horizon=10.0)
    _, *_, q = system.test_trajectory()
    slip = system.slip(q, system.test_velocities())
    assert 1e-4 < slip.max() < 3 * measured


@pytest.mark.parametrize("make", [disk, robot])
def test_slip_grows_when_friction_cannot_hold_rolling(make):
    system = make(friction=0.02, test_horizon=10.0)
    _, *_, q = system.test_trajectory()
    assert system.slip(q, system.test_velocities()).max() > 0.05


def test_robot_follows_its_kinematic_model_closely():
    system = robot(test_horizon=10.0)
    t, u, q = system.test_trajectory()
    error = np.linalg.norm(
        system.test_velocities() - system.nominal_field(np.hstack([q, u])), axis=1
    )
    assert 1e-3 < error.mean() < 0.1


def test_dt_must_be_a_multiple_of_the_timestep():
    with pytest.raises(ValueError, match="dt must be a positive multiple of timestep"):
        _physics._steps_per_sample(0.05, 0.003)


def test_actuator_features_are_the_command_rates_and_the_commanded_v_w():
    system = robot(previous_command=True)
    X, _ = system.training_data(random_state=0)
    features = system.actuator_features(X)
    assert features.shape == (30, 10)
    np.testing.assert_array_equal(features[:, :7], X)
    np.testing.assert_allclose(features[:, 7:9], (X[:, 3:5] - X[:, 5:7]) / system.dt, rtol=1e-14)
    r, b = system.wheel_radius, system.track
    v, turn = r * (X[:, 3] + X[:, 4]) / 2, r * (X[:, 4] - X[:, 3]) / b
    np.testing.assert_allclose(features[:, 9], v * turn, rtol=1e-14)


def test_actuator_features_need_the_previous_command():
    system = robot()
    X, _ = system.training_data(random_state=0)
    with pytest.raises(ValueError, match=r"7 columns \[q, u, u\(t - dt\)\].*shape \(30, 5\)"):
        system.actuator_features(X)


def _actuator_model(system):
    """The user guide's model of the robot: linear in the actuator features, in its frame."""

    def linear(columns):
        return C(1e-2, (1e-8, 1e3)) * ActiveDims(DotProduct(0.0, "fixed"), columns)

    kernel = linear([7, 8]) + linear([9]) + WhiteKernel(1e-3)
    return make_pipeline(
        FunctionTransformer(system.actuator_features),
        AdaptedCoordinatesGPRegressor(kernel, basis=system.basis, prior_mean=system.nominal_field),
    )


def test_a_model_linear_in_the_actuator_features_learns_what_the_kinematic_model_misses():
    """The robot's kinematic error is the servos' lag and the load of turning
    (docs/user_guide.rst): from nearly noise-free samples, the NH GP on the
    prior linear in the actuator features has a small fraction of the prior's
    velocity error along the test trajectory (0.09 to 0.11 of it for seeds 0
    to 3), and its field is admissible."""
    system = robot(previous_command=True, train_horizon=4.0, n_train=120, noise=1e-3)
    X, y = system.training_data(random_state=0)
    model = pickle.loads(pickle.dumps(_actuator_model(system).fit(X, y)))
    t, u, q = system.test_trajectory()
    X_test, velocity = np.hstack([q, u]), system.test_velocities()
    mean = model.predict(X_test)
    learned = np.linalg.norm(mean - velocity, axis=1).mean()
    prior = np.linalg.norm(system.nominal_field(X_test) - velocity, axis=1).mean()
    assert learned < 0.3 * prior
    violation = np.einsum("ikn,in->ik", system.constraint(X_test), mean)
    assert np.abs(violation).max() < 1e-12


@pytest.mark.parametrize(
    "system, settings, call, match",
    [
        (PhysicsDifferentialDrive, dict(n_train=0), "training_data", "n_train must be a positive"),
        (PhysicsRollingDisk, dict(n_train=10**6), "training_data", "is above the"),
        (PhysicsDifferentialDrive, dict(noise=np.nan), "training_data", "noise must be"),
        (PhysicsRollingDisk, dict(noise=np.nan), "training_data", "noise must be"),
        (PhysicsDifferentialDrive, dict(train_horizon=-1.0), "training_data", "train_horizon"),
        (PhysicsRollingDisk, dict(test_horizon=np.nan), "test_trajectory", "test_horizon must"),
        (PhysicsDifferentialDrive, dict(timestep=0.0), "model", "timestep must be"),
        (PhysicsDifferentialDrive, dict(track=0.0), "model", "track must be"),
        (PhysicsRollingDisk, dict(friction=-1.0), "model", "friction must be"),
        (PhysicsRollingDisk, dict(radius=0.0), "model", "radius must be"),
        (PhysicsRollingDisk, dict(train_horizon=-1.0), "logs", "train_horizon must be"),
        (PhysicsDifferentialDrive, dict(train_horizon=0.01), "logs", "train_horizon = 0.01"),
        (PhysicsRollingDisk, dict(initial_conditions=[(0, 0, 0)]), "logs", "initial_conditions"),
        (PhysicsDifferentialDrive, dict(initial_conditions=[0, 0]), "logs", "initial_conditions"),
        # no start at all (probe 13b: an UnboundLocalError, an unpacking error, no logs)
        (PhysicsRollingDisk, dict(initial_conditions=np.zeros((0, 4))), "logs", "at least one"),
        (
            PhysicsDifferentialDrive,
            dict(initial_conditions=np.zeros((0, 3))),
            "training_data",
            "initial_conditions must hold at least one",
        ),
        (
            PhysicsDifferentialDrive,
            dict(test_initial_condition=(0, 0, 0, 0)),
            "test_trajectory",
            "test_initial_condition",
        ),
        (
            PhysicsRollingDisk,
            dict(test_initial_condition=(0, 0)),
            "test_velocities",
            "test_initial_condition",
        ),
        (
            PhysicsDifferentialDrive,
            dict(previous_command="no"),
            "training_data",
            "previous_command must be True or False",
        ),
        (
            PhysicsRollingDisk,
            dict(dt=0.5, test_horizon=1.7),
            "test_trajectory",
            "test_horizon = 1.7 must be a multiple of dt",
        ),
        (
            PhysicsDifferentialDrive,
            dict(dt=0.5, train_horizon=1.7),
            "logs",
            "train_horizon = 1.7 must be a multiple of dt",
        ),
    ],
    ids=lambda value: value.__name__ if isinstance(value, type) else str(value),
)
def test_bad_settings_of_a_physics_system_are_named(system, settings, call, match):
    """As for the kinematic systems: a bad setting is named where it is read, not
    simulated into an empty, NaN or numpy-error result."""
    with pytest.raises(ValueError, match=match):
        getattr(system(**settings), call)()


def test_bad_arguments_of_a_physics_system_are_named():
    drive = PhysicsDifferentialDrive()
    with pytest.raises(ValueError, match=r"X must be \[q, u\]"):
        drive.nominal_field(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="start must be 3 finite"):
        drive.simulate([0.0, 0.0], 1.0)
    with pytest.raises(ValueError, match="start must be 4 finite"):
        PhysicsRollingDisk().simulate([0.0, 0.0, 0.0], 1.0)
    with pytest.raises(ValueError, match="horizon must be"):
        drive.simulate([0.0, 0.0, 0.0], -1.0)
    with pytest.raises(ValueError, match="dt must be"):
        PhysicsDifferentialDrive(dt=0.0, previous_command=True).actuator_features(np.zeros((2, 7)))


@pytest.mark.parametrize("make", [disk, robot])
def test_the_times_are_those_of_the_simulated_states(make):
    """MuJoCo steps by dt: the sample times are multiples of dt, and a horizon that is
    not one is refused rather than given a grid whose step is not the simulation's."""
    system = make(dt=0.1)
    t = system.test_trajectory().t
    np.testing.assert_allclose(np.diff(t), 0.1, rtol=1e-12)
    assert t[-1] == pytest.approx(3.0)
    with pytest.raises(ValueError, match="horizon = 0.25 must be a multiple of dt"):
        system.simulate(np.zeros(system.n_coordinates), 0.25)


@pytest.mark.parametrize("make", [disk, robot])
def test_a_diverged_simulation_is_refused(make):
    """A servo too stiff for the time step blows the simulation up (slip of the order
    of the speed); that is no rolling robot's data."""
    with pytest.raises(ValueError, match="simulation diverged.*servo_gain"):
        make(servo_gain=1e9).test_trajectory()


@pytest.mark.parametrize("make, gain", [(disk, 1e6), (robot, 200.0), (robot, 500.0)])
def test_a_servo_that_oscillates_is_refused(make, gain):
    """Short of blowing up: the disk at servo_gain 1e6 skids at rates 6 times the
    commanded ones, the robot at 200 turns at 3.7 times (at 500: 2.8 rad/s where 0.28
    is commanded). They passed a check against ten times (outside probe 13b); a low
    friction's skid (the test above) stays below the commanded rates."""
    with pytest.raises(ValueError, match="simulation diverged.*servo_gain"):
        make(servo_gain=gain).test_trajectory()
