"""Second-order systems: Gauss' principle, A q'' = b, parametric forms, rollouts, data."""

import pickle

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from sklearn.base import clone
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import NonholonomicGPRegressor, rollout_second_order
from sknhgp._rollout import _SecondOrderField
from sknhgp.constraints import Parametric
from sknhgp.systems import (
    RollingDiskConstraint,
    RollingDiskMassMatrix,
    SecondOrderRollingDisk,
    SecondOrderUnicycle,
    UnicycleConstraint,
    UnicycleMassMatrix,
)

SYSTEMS = {
    "disk": SecondOrderRollingDisk(),
    "disk, other constants": SecondOrderRollingDisk(
        radius=0.6, mass=2.0, vertical_inertia=0.3, axle_inertia=0.45, drag=0.5
    ),
    "unicycle": SecondOrderUnicycle(),
    "unicycle, skewed": SecondOrderUnicycle(skew=0.3, mass=1.5, inertia=0.4),
}
RANKS = {"disk": 2, "disk, other constants": 2, "unicycle": 1, "unicycle, skewed": 1}


def admissible_states(system, n=40, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-3, 3, size=(n, system.n_coordinates))
    nu = rng.normal(size=(n, system.basis(q).shape[2]))
    return system.admissible_state(q, nu)


def velocity_violation(system, states):
    """max |A(q) v| over the states (q, v)."""
    n = system.n_coordinates
    A = system.constraint_matrix(states[:, :n])
    return np.abs(np.einsum("ikn,in->ik", A, states[:, n:])).max()


def constraint_residual(system, X, accelerations):
    A, b = system.constraint(X)
    return np.einsum("ikn,in->ik", A, accelerations) - b


@pytest.mark.parametrize("name", SYSTEMS)
def test_accelerations_satisfy_the_constraints_and_M_is_spd(name):
    system, k = SYSTEMS[name], RANKS[name]
    n = system.n_coordinates
    X = admissible_states(system)
    A, b = system.constraint(X)
    B = system.basis(X[:, :n])
    assert A.shape == (40, k, n) and b.shape == (40, k) and B.shape == (40, n, n - k)
    assert np.abs(np.einsum("ikn,inm->ikm", A, B)).max() < 1e-14
    assert all(np.linalg.matrix_rank(a) == k for a in A)
    np.testing.assert_array_equal(system.constraint_matrix(X[:, :n]), A)
    assert velocity_violation(system, X) < 1e-14
    for field in (system.acceleration, system.nominal_acceleration):
        assert field(X).shape == (40, n)
        assert np.abs(constraint_residual(system, X, field(X))).max() < 1e-10
    # the friction matters, and one state (N = 1) works too
    assert np.abs(system.acceleration(X) - system.nominal_acceleration(X)).max() > 1e-2
    np.testing.assert_allclose(system.acceleration(X[:1]), system.acceleration(X)[:1])
    M = system.mass_matrix(X)
    np.testing.assert_array_equal(M, M.transpose(0, 2, 1))
    assert np.linalg.eigvalsh(M).min() > 0


def gauss_cost(a, a_free, M):
    return (a - a_free) @ M @ (a - a_free)


@pytest.mark.parametrize("name", SYSTEMS)
def test_gauss_principle_is_the_kkt_solution(name):
    """q'' minimises (a - a_free)^T M (a - a_free) subject to A a = b."""
    system = SYSTEMS[name]
    X = admissible_states(system, n=10, seed=1)
    (A, b), M = system.constraint(X), system.mass_matrix(X)
    rng = np.random.default_rng(2)
    for friction, field in ((True, system.acceleration), (False, system.nominal_acceleration)):
        a_free = system.free_acceleration(X, friction=friction)
        for i, a in enumerate(field(X)):
            k, n = A[i].shape
            kkt = np.block([[M[i], A[i].T], [A[i], np.zeros((k, k))]])
            solution = np.linalg.solve(kkt, np.concatenate([M[i] @ a_free[i], b[i]]))
            np.testing.assert_allclose(a, solution[:n], rtol=1e-10, atol=1e-12)
            # every other admissible acceleration costs more
            null = np.linalg.svd(A[i])[2][k:]
            for z in rng.normal(size=(5, n - k)) @ null:
                assert gauss_cost(a + 1e-3 * z, a_free[i], M[i]) > gauss_cost(a, a_free[i], M[i])
    np.testing.assert_allclose(
        system.nominal_free_acceleration(X),
        np.linalg.solve(M, (system.actuation(X) - system.coriolis(X))[..., None])[..., 0],
    )


@pytest.mark.parametrize("name", SYSTEMS)
def test_b_is_minus_the_time_derivative_of_A_times_v(name):
    system = SYSTEMS[name]
    n = system.n_coordinates
    X = admissible_states(system, seed=3)
    q, v = X[:, :n], X[:, n:]
    h = 1e-5
    A_dot = (system.constraint_matrix(q + h * v) - system.constraint_matrix(q - h * v)) / (2 * h)
    np.testing.assert_allclose(
        system.constraint(X)[1], -np.einsum("ikn,in->ik", A_dot, v), rtol=1e-8, atol=1e-8
    )


def test_rolling_disk_reduced_equations():
    """(m R^2 + I) theta'' and J phi'' from the forces; x'', y'' from rolling."""
    disk = SYSTEMS["disk, other constants"]
    X = admissible_states(disk, seed=4)
    m, R, J, I_axle = disk.mass, disk.radius, disk.vertical_inertia, disk.axle_inertia
    phi, phi_dot, theta_dot = X[:, 2], X[:, 6], X[:, 7]
    c, s = np.cos(phi), np.sin(phi)
    force = disk.actuation(X) + disk.friction(X)
    theta_dd = (force[:, 3] + R * (c * force[:, 0] + s * force[:, 1])) / (m * R**2 + I_axle)
    expected = np.stack(
        [
            R * (c * theta_dd - s * phi_dot * theta_dot),
            R * (s * theta_dd + c * phi_dot * theta_dot),
            force[:, 2] / J,
            theta_dd,
        ],
        axis=1,
    )
    np.testing.assert_allclose(disk.acceleration(X), expected, rtol=1e-10, atol=1e-12)
    # the forces of the docstring
    x0 = np.array([[0.0, 0.0, 0.3, 0.7, 0.1, -0.2, 0.4, 0.9]])
    np.testing.assert_allclose(
        disk.actuation(x0)[0],
        [
            0,
            0,
            disk.omega * (1 + 0.5 * np.sin(0.7)) - 0.4,
            disk.Omega - 0.9,
        ],
    )
    np.testing.assert_allclose(
        disk.friction(x0)[0],
        [
            -0.5 * 0.1,
            0.5 * 0.2,
            -0.1 * 0.4,
            -0.1 * np.tanh(0.9 / 0.2),
        ],
    )
    np.testing.assert_allclose(disk.mass_matrix(x0)[0], np.diag([m, m, J, I_axle]))


@pytest.mark.parametrize("name", ["unicycle", "unicycle, skewed"])
def test_unicycle_reduced_equations(name):
    """m s' = the forces along the wheel, J phi'' = the torque; nothing across the wheel."""
    unicycle = SYSTEMS[name]
    X = admissible_states(unicycle, seed=5)
    m, J = unicycle.mass, unicycle.inertia
    psi, v = X[:, 2] + unicycle.skew, X[:, 3:]
    c, s = np.cos(psi), np.sin(psi)
    speed = c * v[:, 0] + s * v[:, 1]
    force = unicycle.actuation(X) + unicycle.friction(X)
    speed_dot = (c * force[:, 0] + s * force[:, 1]) / m
    expected = np.stack(
        [
            c * speed_dot - s * speed * v[:, 2],
            s * speed_dot + c * speed * v[:, 2],
            force[:, 2] / J,
        ],
        axis=1,
    )
    np.testing.assert_allclose(unicycle.acceleration(X), expected, rtol=1e-10, atol=1e-12)
    x0 = np.array([[0.0, 0.0, 0.3, 0.5, 0.2, 0.4]])
    phi, fwd = 0.3, np.cos(0.3 + unicycle.skew) * 0.5 + np.sin(0.3 + unicycle.skew) * 0.2
    u1 = unicycle.speed * (1 + 0.2 * np.cos(2 * phi)) - fwd
    u2 = unicycle.omega * (1 + 0.4 * np.cos(2 * phi)) - 0.4
    np.testing.assert_allclose(unicycle.actuation(x0)[0], [u1 * np.cos(phi), u1 * np.sin(phi), u2])
    np.testing.assert_allclose(unicycle.friction(x0)[0], [-0.2 * 0.5, -0.2 * 0.2, -0.1 * 0.4])


@pytest.mark.parametrize("name", SYSTEMS)
def test_parametric_forms_compute_the_systems_constraint_and_metric(name):
    system = SYSTEMS[name]
    X = admissible_states(system, seed=6)
    A, b = system.constraint(X)
    A_p, b_p = system.parametric_constraint()(X)
    np.testing.assert_allclose(A_p, A, atol=1e-15)
    np.testing.assert_allclose(b_p, b, atol=1e-15)
    np.testing.assert_allclose(system.mass * system.parametric_metric()(X), system.mass_matrix(X))
    # kwargs override the constants
    moved = system.parametric_constraint(**{system.parametric_constraint().learnable[0]: 0.1})
    assert not np.allclose(moved(X)[0], A)


PARAMETRIC = {
    "disk constraint": RollingDiskConstraint(radius=1.3),
    "unicycle constraint": UnicycleConstraint(skew=0.2),
    "disk metric": RollingDiskMassMatrix(vertical_ratio=0.3, axle_ratio=0.7),
    "unicycle metric": UnicycleMassMatrix(inertia_ratio=0.4),
}
STATE_WIDTH = {
    "disk constraint": 8,
    "unicycle constraint": 6,
    "disk metric": 8,
    "unicycle metric": 6,
}


@pytest.mark.parametrize("name", PARAMETRIC)
def test_analytic_derivative_matches_the_finite_difference(name):
    obj = PARAMETRIC[name]
    X = np.random.default_rng(7).normal(size=(25, STATE_WIDTH[name])) * 2
    for constant in obj.learnable:
        before = obj.get_params()
        analytic, numeric = obj.derivative(X, constant), Parametric.derivative(obj, X, constant)
        assert obj.get_params() == before
        pairs = zip(analytic, numeric) if isinstance(analytic, tuple) else [(analytic, numeric)]
        for a, f in pairs:
            assert a.shape == f.shape and np.abs(a).max() > 0.1
            np.testing.assert_allclose(a, f, rtol=1e-6, atol=1e-6 * np.abs(f).max())
    with pytest.raises(ValueError, match="no learnable constant"):
        obj.derivative(X, "mass")


@pytest.mark.parametrize("name", PARAMETRIC)
def test_parametric_forms_pickle_clone_and_list_their_constants(name):
    obj = PARAMETRIC[name]
    X = np.random.default_rng(8).normal(size=(5, STATE_WIDTH[name]))
    params = obj.get_params()
    for constant in obj.learnable:
        assert constant in params and f"{constant}_bounds" in params
    assert [c for c, _ in obj.free_parameters()] == list(obj.learnable)
    for copy in (pickle.loads(pickle.dumps(obj)), clone(obj)):
        assert type(copy) is type(obj) and copy.get_params() == params
        value, copied = obj(X), copy(X)
        for a, b in zip(*(v if isinstance(v, tuple) else (v,) for v in (copied, value))):
            np.testing.assert_array_equal(a, b)
    fixed = clone(obj).set_params(**{f"{obj.learnable[0]}_bounds": "fixed"})
    assert obj.learnable[0] not in [c for c, _ in fixed.free_parameters()]


def independent_solution(system, start, t):
    def rhs(_, state):
        X = state[None, :]
        return np.concatenate([state[system.n_coordinates :], system.acceleration(X)[0]])

    solution = solve_ivp(
        rhs, (t[0], t[-1]), start, t_eval=t, method="DOP853", rtol=1e-11, atol=1e-12
    )
    return solution.y.T


@pytest.mark.parametrize("name", ["disk", "unicycle, skewed"])
def test_rollout_keeps_the_constraint_and_matches_solve_ivp(name):
    system = SYSTEMS[name]
    n = system.n_coordinates
    starts = np.asarray(system.initial_conditions, dtype=float)
    t = np.linspace(0.0, 10.0, 101)
    states = rollout_second_order(system.acceleration, starts, t)
    assert states.shape == (len(starts), len(t), 2 * n)
    for start, trajectory in zip(starts, states):
        assert velocity_violation(system, trajectory) < 1e-6
        np.testing.assert_allclose(trajectory, independent_solution(system, start, t), atol=1e-6)
    # one start, and options through to solve_ivp
    single = rollout_second_order(system.acceleration, starts[1], t, method="DOP853", max_step=0.5)
    assert single.shape == (len(t), 2 * n)
    np.testing.assert_allclose(single, states[1], atol=1e-6)
    with pytest.raises(ValueError, match="even width"):
        rollout_second_order(system.acceleration, starts[:, :-1], t)


def test_rollout_field_pickles():
    system = SYSTEMS["unicycle"]
    field = _SecondOrderField(system.acceleration, 3)
    X = admissible_states(system, n=5)
    copy = pickle.loads(pickle.dumps(field))
    np.testing.assert_array_equal(copy(X), field(X))
    np.testing.assert_array_equal(field(X), np.hstack([X[:, 3:], system.acceleration(X)]))


@pytest.mark.parametrize("name", SYSTEMS)
def test_training_data_is_admissible_and_has_the_noise(name):
    system = SYSTEMS[name]
    n = system.n_coordinates
    X, y = system.training_data(random_state=0)
    assert X.shape == (system.n_train, 2 * n) and y.shape == (system.n_train, n)
    assert velocity_violation(system, X) < 1e-10
    residual = y - system.acceleration(X)
    assert 0.8 * system.noise < residual.std() < 1.2 * system.noise
    assert np.abs(residual.mean()) < 0.2 * system.noise
    X_again, y_again = system.training_data(random_state=0)
    np.testing.assert_array_equal(X_again, X)
    np.testing.assert_array_equal(y_again, y)
    # the velocities are spread, not only the ones of the trajectories' steady state
    assert X[:, n:].std(axis=0).min() > 0.05


def test_training_data_noise_levels():
    disk = SecondOrderRollingDisk(n_train=600, noise=0.1, state_noise=0.0, velocity_noise=0.0)
    X, y = disk.training_data(random_state=1)
    np.testing.assert_allclose((y - disk.acceleration(X)).std(axis=0), 0.1, rtol=0.15)
    # without perturbation the states lie on the true trajectories
    t = disk.time_grid(disk.train_horizon)
    states = rollout_second_order(disk.acceleration, np.asarray(disk.initial_conditions, float), t)

    def distance(X):
        return np.abs(X[:, None, :] - states.reshape(1, -1, 8)).max(axis=2).min(axis=1)

    assert distance(X).max() < 1e-7
    # with either perturbation they do not
    for perturbation in ("state_noise", "velocity_noise"):
        noise = {"state_noise": 0.0, "velocity_noise": 0.0, perturbation: 0.05}
        perturbed = SecondOrderRollingDisk(n_train=100, **noise)
        assert np.median(distance(perturbed.training_data(random_state=1)[0])) > 0.01
    noiseless = SecondOrderRollingDisk(noise=0.0, state_noise=0.2, velocity_noise=0.2)
    X, y = noiseless.training_data(random_state=2)
    np.testing.assert_allclose(y, noiseless.acceleration(X), atol=1e-14)


@pytest.mark.parametrize("name", ["disk", "unicycle"])
def test_test_trajectory_is_admissible(name):
    system = SYSTEMS[name]
    n = system.n_coordinates
    t, states = system.test_trajectory()
    assert states.shape == (len(t), 2 * n) and t[-1] == system.test_horizon
    np.testing.assert_array_equal(states[0], system.test_initial_condition)
    assert velocity_violation(system, states) < 1e-6
    assert np.ptp(states[:, 0]) > 1.0  # it moves, and stays in a bounded region
    assert np.abs(states[:, :2]).max() < 10


def test_inadmissible_starts_are_refused():
    disk = SecondOrderRollingDisk(test_initial_condition=(0, 0, 0, 0, 1.0, 0, 0, 0))
    with pytest.raises(ValueError, match="admissible"):
        disk.test_trajectory()
    with pytest.raises(ValueError, match="width 2n = 8"):
        SecondOrderRollingDisk(initial_conditions=[(0, 0, 0, 0)]).training_data()


def test_estimator_learns_from_a_second_order_system():
    """The (A, b) pair and the mass matrix plug into the estimator; its rollout stays admissible."""
    disk = SecondOrderRollingDisk(n_train=60)
    X, y = disk.training_data(random_state=0)
    kernel = C(1.0) * RBF(np.ones(8) * 2.0) + WhiteKernel(disk.noise**2, "fixed")
    model = NonholonomicGPRegressor(
        kernel,
        constraint=disk.constraint,
        metric=disk.mass_matrix,
        prior_mean=disk.nominal_acceleration,
        optimizer=None,
    ).fit(X, y)
    t, states = disk.test_trajectory()
    prediction = model.predict(states)
    assert np.abs(constraint_residual(disk, states, prediction)).max() < 1e-8
    rolled = rollout_second_order(model.predict, states[0], t[:21])
    assert velocity_violation(disk, rolled) < 1e-6


@pytest.mark.parametrize(
    "system, start, learned",
    [
        (SecondOrderRollingDisk(n_train=40), {"radius": 1.3}, ("constraint__radius", 1.0)),
        (SecondOrderUnicycle(skew=0.3, n_train=40), {"skew": 0.0}, ("constraint__skew", 0.3)),
    ],
    ids=["disk", "unicycle"],
)
def test_estimator_learns_the_constant_of_the_parametric_constraint(system, start, learned):
    X, y = system.training_data(random_state=0)
    n = system.n_coordinates
    kernel = C(0.1) * RBF(np.ones(2 * n) * 2.0, "fixed") + WhiteKernel(system.noise**2, "fixed")
    model = NonholonomicGPRegressor(
        kernel,
        constraint=system.parametric_constraint(**start),
        metric=system.mass_matrix,
        prior_mean=system.nominal_acceleration,
    ).fit(X, y)
    key, true_value = learned
    assert abs(model.constraint_params_[key] - true_value) < 0.05
    # the predictions obey the learned constraint
    A, b = model.constraint_(X)
    assert np.abs(np.einsum("ikn,in->ik", A, model.predict(X)) - b).max() < 1e-8


def test_admissible_state_names_nu_of_the_wrong_width():
    system = SecondOrderUnicycle()
    with pytest.raises(ValueError, match="nu must hold 2 coordinates of D_q"):
        system.admissible_state([0.0, 0.0, 0.0], np.ones(5))


@pytest.mark.parametrize("name", list(SYSTEMS))
def test_an_admissible_state_from_a_state_replaces_its_velocity(name):
    """admissible_state takes q, or a state (q, v) as basis does: from a state it
    gave 3n columns, whose first 2n, the old velocity, the fields read (found by
    an outside probe)."""
    system = SYSTEMS[name]
    X = admissible_states(system, n=5, seed=4)
    X[:, system.n_coordinates :] += 0.3  # a velocity off D_q
    nu = np.random.default_rng(5).normal(size=(5, system.basis(X).shape[2]))
    state = system.admissible_state(X, nu)
    np.testing.assert_array_equal(state, system.admissible_state(X[:, : system.n_coordinates], nu))
    assert state.shape == X.shape and velocity_violation(system, state) < 1e-12
