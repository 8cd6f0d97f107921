"""Control inputs: a control-affine kernel on X = [q, u], and rollouts driven by inputs."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from _reference import violation
from sknhgp import NonholonomicGPRegressor, rollout, rollout_samples, rollout_second_order
from sknhgp.kernels import ActiveDims, control_affine_kernel
from sknhgp.systems import CommandedCar, CommandedUnicycle, TorqueDrivenRollingDisk, Unicycle

# its module-scoped fixture is computed once: the whole module on one xdist worker
pytestmark = pytest.mark.xdist_group("test_control")

UNICYCLE = Unicycle()
GAINS = np.array([0.8, 1.3])  # the actuators' unknown gains


def on_states(X):
    """The unicycle's constraint, reading the state columns of X = [q, u]."""
    return UNICYCLE.constraint(X[:, :3])


def commanded_field(X):
    """q' = B(q) (gains * u + drift(q)): speed and turn-rate commands, and a drift."""
    q, u = X[:, :3], X[:, 3:]
    drift = 0.1 * np.stack([np.cos(q[:, 2]), np.sin(q[:, 0])], axis=1)
    return np.einsum("inm,im->in", UNICYCLE.basis(q), GAINS * u + drift)


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(0)
    X = np.hstack(
        [
            rng.uniform(-2, 2, (150, 2)),
            rng.uniform(-np.pi, np.pi, (150, 1)),
            rng.uniform(-1, 1, (150, 2)),
        ]
    )
    y = commanded_field(X) + 0.01 * rng.normal(size=(150, 3))
    kernel = control_affine_kernel(C(1.0) * ActiveDims(RBF([1.0] * 3), [0, 1, 2]), [3, 4])
    gp = NonholonomicGPRegressor(
        kernel + WhiteKernel(1e-3), constraint=on_states, normalize_y=True
    ).fit(X, y)
    return gp, rng


def test_the_model_is_control_affine_and_admissible_for_every_input(fitted):
    gp, rng = fitted
    q = np.hstack([rng.uniform(-2, 2, (20, 2)), rng.uniform(-np.pi, np.pi, (20, 1))])
    u1, u2 = rng.uniform(-3, 3, (20, 2)), rng.uniform(-3, 3, (20, 2))  # beyond the data too

    def f(u):
        return gp.predict(np.hstack([q, u]))

    np.testing.assert_allclose(f(u1) + f(u2) - f(0 * u1), f(u1 + u2), atol=1e-9)
    for u in (u1, u2, 10 * u1):
        assert violation(UNICYCLE.constraint(q), f(u)) < 1e-10
    # the learned input fields are the true ones: f(q, e_j) - f(q, 0) = B(q) gain_j e_j
    for j in range(2):
        e = np.zeros_like(u1)
        e[:, j] = 1.0
        truth = commanded_field(np.hstack([q, e])) - commanded_field(np.hstack([q, 0 * e]))
        assert np.abs(f(e) - f(0 * e) - truth).max() < 0.1 * GAINS[j]


def test_rollout_with_an_input_sequence_and_with_a_policy():
    def integrator(X):  # q' = u
        return X[:, 2:]

    t = np.linspace(0, 2.0, 41)
    sequence = np.stack([np.cos(t), np.sin(t)], axis=1)
    q = rollout(integrator, [0.0, 0.0], t, control=sequence)
    exact = np.stack([np.sin(t), 1 - np.cos(t)], axis=1)
    assert np.abs(q - exact).max() < 5e-4  # linear between the 41 samples of u
    policy = rollout(integrator, [[1.0, 0.0], [0.0, 2.0]], t, control=lambda t, Q: -Q)
    np.testing.assert_allclose(
        policy[:, -1], [[np.exp(-2.0), 0], [0, 2 * np.exp(-2.0)]], rtol=1e-6, atol=1e-9
    )
    per_trajectory = rollout(
        integrator, [[0.0, 0.0], [0.0, 0.0]], t, control=np.stack([sequence, -sequence])
    )
    np.testing.assert_allclose(per_trajectory[1], -per_trajectory[0], atol=1e-12)


def test_learned_model_rolls_out_with_commands(fitted):
    gp, _ = fitted
    t = np.linspace(0, 4.0, 81)
    commands = np.stack([0.8 + 0.2 * np.sin(t), 0.5 * np.cos(t)], axis=1)
    truth = rollout(commanded_field, [0.0, 0.0, 0.3], t, control=commands)
    model = rollout(gp.predict, [0.0, 0.0, 0.3], t, control=commands)
    assert np.linalg.norm(model[:, :2] - truth[:, :2], axis=1).max() < 0.1


def test_a_commanded_unicycle_learned_from_its_log_tracks_the_test_commands():
    robot = CommandedUnicycle()
    X, y = robot.training_data(random_state=0)
    assert X.shape == (120, 5) and y.shape == (120, 3)
    assert violation(robot.constraint(X), robot.field(X)) < 1e-12
    kernel = control_affine_kernel(C(1.0) * ActiveDims(RBF([1.0] * 3), [0, 1, 2]), [3, 4])
    gp = NonholonomicGPRegressor(
        kernel + WhiteKernel(1e-3), constraint=robot.constraint, normalize_y=True
    ).fit(X, y)
    t, u, truth = robot.test_trajectory()
    q0 = truth[0]
    learned = rollout(gp.predict, q0, t, control=u)
    nominal = rollout(robot.nominal_field, q0, t, control=u)
    assert planar_error(learned, truth) < 0.5 * planar_error(nominal, truth)
    assert violation(robot.constraint(learned), gp.predict(np.hstack([learned, u]))) < 1e-10


def test_bad_controls_are_named():
    def integrator(X):
        return X[:, 2:]

    t = np.linspace(0, 1.0, 11)
    with pytest.raises(ValueError, match="input sequence of shape"):
        rollout(integrator, [0.0, 0.0], t, control=np.zeros((5, 2)))
    with pytest.raises(ValueError, match="NaN"):
        rollout(integrator, [0.0, 0.0], t, control=np.full((11, 2), np.nan))
    with pytest.raises(ValueError, match="control"):
        rollout(integrator, [0.0, 0.0], t, control=lambda t, Q: np.zeros(3))
    with pytest.raises(ValueError, match="input_dims"):
        control_affine_kernel(RBF(), [])


def planar_error(q, truth):
    """Mean distance of the planar positions (the first two columns) to the truth."""
    return np.linalg.norm(q[:, :2] - truth[:, :2], axis=1).mean()


def affine_and_admissible(predict, states, constraint, n_inputs=2, seed=1):
    """The model is affine in u at fixed states, and A f = b for every u."""
    rng = np.random.default_rng(seed)
    inputs_a, inputs_b = (rng.normal(size=(len(states), n_inputs)) for _ in range(2))

    def f(u):
        return predict(np.hstack([states, u]))

    np.testing.assert_allclose(
        f(inputs_a) + f(inputs_b) - f(0 * inputs_a), f(inputs_a + inputs_b), atol=1e-9
    )
    for u in (inputs_a, inputs_b, 10 * inputs_a):
        value = constraint(np.hstack([states, u]))
        A, b = value if isinstance(value, tuple) else (value, 0.0)
        residual = np.einsum("ikn,in->ik", A, f(u)) - b
        assert np.abs(residual).max() < 1e-9 * (1 + np.abs(f(u)).max())


def test_a_commanded_car_learned_from_its_log_tracks_the_test_commands():
    car = CommandedCar()
    X, y = car.training_data(random_state=0)
    assert X.shape == (150, 6) and y.shape == (150, 4)
    assert violation(car.constraint(X), car.field(X)) < 1e-12
    kernel = control_affine_kernel(C(1.0) * ActiveDims(RBF([1.0] * 4), [0, 1, 2, 3]), [4, 5])
    gp = NonholonomicGPRegressor(
        kernel + WhiteKernel(1e-3), constraint=car.constraint, normalize_y=True
    ).fit(X, y)
    affine_and_admissible(gp.predict, X[:20, :4], car.constraint)
    t, u, truth = car.test_trajectory()
    learned = rollout(gp.predict, truth[0], t, control=u)
    nominal = rollout(car.nominal_field, truth[0], t, control=u)
    # measured 0.165 against 0.503
    assert planar_error(learned, truth) < 0.5 * planar_error(nominal, truth)


def test_a_torque_driven_disk_is_learned_at_the_acceleration_level():
    disk = TorqueDrivenRollingDisk()
    X, y = disk.training_data(random_state=0)
    assert X.shape == (120, 10) and y.shape == (120, 4)
    A, b = disk.constraint(X)
    np.testing.assert_allclose(np.einsum("ikn,in->ik", A, disk.acceleration(X)), b, atol=1e-12)
    # q'' = a_0(q, v) + sum_j u_j a_j(q): the drift reads phi and v, the inputs' fields phi
    kernel = control_affine_kernel(C(1.0) * ActiveDims(RBF([1.0] * 5), [2, 4, 5, 6, 7]), [8, 9])
    gp = NonholonomicGPRegressor(
        kernel + WhiteKernel(1e-3),
        constraint=disk.constraint,
        metric=disk.mass_matrix,
        prior_mean=disk.nominal_acceleration,
    ).fit(X, y)
    affine_and_admissible(gp.predict, X[:20, :8], disk.constraint)
    t, u, truth = disk.test_trajectory()
    learned = rollout_second_order(gp.predict, truth[0], t, control=u)
    nominal = rollout_second_order(disk.nominal_acceleration, truth[0], t, control=u)
    # measured 0.62 against 4.35
    assert planar_error(learned, truth) < 0.5 * planar_error(nominal, truth)


def test_rollout_second_order_with_a_force_policy():
    # a unit mass pushed by u = -q - v (a damped oscillator): q'' = u
    push = lambda X: X[:, 2:]  # noqa: E731  X = [q, v, u]
    t = np.linspace(0, 5, 51)
    X = rollout_second_order(push, [1.0, 0.0], t, control=lambda t, X: -X[:, :1] - X[:, 1:])
    reference = rollout_second_order(lambda X: -X[:, :1] - X[:, 1:], [1.0, 0.0], t)
    np.testing.assert_allclose(X, reference, atol=1e-8)


def test_posterior_draws_are_admissible_for_every_input(fitted):
    gp, rng = fitted
    q = np.hstack([rng.uniform(-2, 2, (10, 2)), rng.uniform(-np.pi, np.pi, (10, 1))])
    A = UNICYCLE.constraint(q)
    path = gp.sample_path(0)
    for u in (rng.uniform(-1, 1, (10, 2)), rng.uniform(-5, 5, (10, 2))):
        X = np.hstack([q, u])
        assert violation(A, path(X)) < 1e-12
        draws = gp.sample_y(X, n_samples=4, random_state=0)
        assert max(violation(A, draws[:, :, s]) for s in range(4)) < 1e-12


STATE_KERNEL = C(1.0) * ActiveDims(RBF([1.0] * 3), [0, 1, 2])


@pytest.mark.parametrize(
    "kernel, input_dims, error, match",
    [
        (STATE_KERNEL, [3, 3], ValueError, "input_dims must be distinct"),
        (STATE_KERNEL, [3, -1], ValueError, "input_dims must be distinct non-negative"),
        (STATE_KERNEL, [2, 3], ValueError, r"kernel reads the input column\(s\) \[2\]"),
        (STATE_KERNEL + ActiveDims(RBF(), [4]), [3, 4], ValueError, r"column\(s\) \[4\]"),
        (RBF(), [3], ValueError, "kernel RBF.* reads every column of X"),
        (C(1.0) * RBF(), [3], ValueError, "reads every column of X"),
        (STATE_KERNEL, [3.5], TypeError, "input_dims must be a sequence of integer columns"),
        (STATE_KERNEL, [True], TypeError, "input_dims must be a sequence of integer columns"),
        (STATE_KERNEL, 3, TypeError, r"input_dims must be a sequence of columns, e.g. \[3\]"),
        ("rbf", [3], TypeError, "kernel must be a scikit-learn Kernel"),
        (ActiveDims(RBF(), [0.5]), [3], TypeError, "active_dims must hold integer"),
        (STATE_KERNEL + WhiteKernel(), [3], ValueError, "holds a WhiteKernel.*add it to the"),
        (ActiveDims(WhiteKernel(), [0]), [3], ValueError, "holds a WhiteKernel"),
    ],
)
def test_a_control_affine_kernel_refuses_what_would_not_be_affine_in_u(
    kernel, input_dims, error, match
):
    with pytest.raises(error, match=match):
        control_affine_kernel(kernel, input_dims)


def test_a_control_affine_kernel_accepts_constants_and_powers_of_state_terms():
    kernel = control_affine_kernel((C(2.0) * ActiveDims(RBF(), [0, 1])) ** 2, [3, 4])
    X = np.array([[0.0, 0.0, 5.0, 1.0, 2.0]])
    assert kernel(X)[0, 0] == pytest.approx(4.0 * (1 + 1 + 4))  # k0 (1 + u1^2 + u2^2)


@pytest.mark.parametrize("p", [1, 3])
def test_a_policy_giving_the_wrong_number_of_inputs_is_named(fitted, p):
    gp, _ = fitted
    t = np.linspace(0, 0.5, 3)

    def policy(t, Q):
        return np.zeros((len(Q), p))

    for field in (gp.predict, CommandedUnicycle().field):
        with pytest.raises(ValueError, match=f"3 state and {p} input column.*from control"):
            rollout(field, np.zeros(3), t, control=policy)
    with pytest.raises(ValueError, match=f"sample path.*{p} input column.*from control"):
        rollout_samples(gp, np.zeros(3), t, 2, control=policy)
    with pytest.raises(ValueError, match=f"{p} input column.*control must give them"):
        rollout(gp.predict, np.zeros(3), t, control=np.zeros((3, p)))


@settings(max_examples=30, deadline=None)
@given(
    pulses=st.lists(st.tuples(st.integers(0, 99), st.floats(-2, 2)), min_size=1, max_size=4),
    drift=st.sampled_from([0.0, 0.02]),
    spacing=st.sampled_from(["uniform", "irregular"]),
)
def test_an_input_sequence_is_integrated_sample_by_sample(pulses, drift, spacing):
    # q' = u with u at rest (or a constant drift) but for short pulses: the
    # integrator's error estimate is zero on the constant stretches, and in one
    # integration its step grew past a pulse of one sample (q(10) = 0, not 0.1)
    rng = np.random.default_rng(len(pulses))
    steps = np.full(100, 0.1) if spacing == "uniform" else rng.uniform(0.02, 0.2, 100)
    t = np.concatenate([[0.0], np.cumsum(steps)])
    u = np.full((101, 1), drift)
    for sample, value in pulses:
        u[sample + 1] = value
    q = rollout(lambda X: X[:, 1:], [0.0], t, control=u)
    # the exact integral of the piecewise linear input: the trapezoid rule
    exact = np.concatenate([[0.0], np.cumsum(0.5 * (u[1:, 0] + u[:-1, 0]) * np.diff(t))])
    np.testing.assert_allclose(q[:, 0], exact, rtol=0, atol=1e-9 * (1 + np.abs(u).sum()))
