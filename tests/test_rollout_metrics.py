"""Rollouts against closed forms; metrics against hand-computed cases; clear errors."""

import re

import numpy as np
import pytest

from sknhgp import NonholonomicGPRegressor, rollout, rollout_second_order
from sknhgp.metrics import (
    constraint_violation,
    evaluate_on_test_trajectory,
    field_error,
    paper_metrics,
    planar_error,
)
from sknhgp.systems import CommandedUnicycle, SecondOrderUnicycle, Unicycle, VerticalRollingDisk


def rotation(X):
    return np.stack([-X[:, 1], X[:, 0]], axis=1)


def test_rollout_matches_the_closed_form():
    t = np.linspace(0, 3, 31)
    q = rollout(rotation, [1.0, 0.0], t)
    np.testing.assert_allclose(q, np.stack([np.cos(t), np.sin(t)], 1), atol=1e-7)


def test_several_initial_conditions_share_one_call_per_evaluation():
    calls = []

    def counted(X):
        calls.append(X.shape)
        return rotation(X)

    t = np.linspace(0, 2, 11)
    starts = np.array([[1.0, 0.0], [0.0, 2.0], [-1.0, -1.0]])
    q = rollout(counted, starts, t)
    assert q.shape == (3, 11, 2)
    assert all(shape == (3, 2) for shape in calls)  # one batched call, all trajectories
    for start, trajectory in zip(starts, q):
        np.testing.assert_allclose(trajectory, rollout(rotation, start, t), atol=1e-7)


def test_implicit_methods_batch_the_jacobian_columns():
    calls = []

    def counted(X):
        calls.append(X.shape[0])
        return -X

    q = rollout(counted, [[1.0, 2.0]], np.linspace(0, 1, 5), method="Radau")
    np.testing.assert_allclose(q[0, -1], np.exp(-1) * np.array([1.0, 2.0]), rtol=1e-6)
    assert max(calls) > 1  # finite-difference Jacobian columns in one call


def test_rolling_out_a_fitted_estimator_stays_admissible():
    system = Unicycle()
    X, y = system.training_data(random_state=0)
    gp = NonholonomicGPRegressor(constraint=system.constraint, alpha=1e-3).fit(X, y)
    t = np.linspace(0, 2, 201)
    q = rollout(gp.predict, system.test_initial_condition, t)
    velocity = gp.predict(q)
    # the trajectory follows the learned field (central differences, O(dt^2))...
    np.testing.assert_allclose(np.gradient(q, t, axis=0)[1:-1], velocity[1:-1], atol=1e-3)
    # ... which never slips sideways
    assert np.abs(np.einsum("ikn,in->ik", system.constraint(q), velocity)).max() < 1e-12


def test_metrics_by_hand():
    np.testing.assert_allclose(field_error([[1.0, 2.0, 2.0]], [[0.0, 0.0, 0.0]]), [3.0])
    A = np.array([[[1.0, 0.0], [0.0, 2.0]]])
    np.testing.assert_allclose(constraint_violation(A, [[3.0, 2.0]]), [5.0])
    pred = np.array([[0.0, 0.0, 5.0], [3.0, 4.0, 5.0], [6.0, 8.0, 5.0]])
    true = np.zeros((3, 3))
    np.testing.assert_allclose(planar_error(pred, true), [0.0, 5.0, 10.0])
    np.testing.assert_allclose(
        planar_error(pred, true, dims=(2, 0)), [5.0, np.hypot(5, 3), np.hypot(5, 6)]
    )
    summary = paper_metrics([1.0, 3.0], [0.0, 0.5, 0.1], [0.0, 5.0, 10.0])
    assert summary == {
        "mean field error": 2.0,
        "mean constraint violation": pytest.approx(0.2),
        "max constraint violation": 0.5,
        "mean planar error": 5.0,
        "final planar error": 10.0,
    }
    assert np.isnan(paper_metrics()["mean field error"])


def test_true_field_has_no_violation_and_no_error():
    disk = VerticalRollingDisk()
    t, q = disk.test_trajectory()
    F = disk.true_field(q)
    assert constraint_violation(disk.constraint(q), F).max() < 1e-14
    assert field_error(F, F).max() == 0
    assert planar_error(q, q).max() == 0


# --- rollout: a field that fails, malformed inputs, a field that writes into X


def nan_beyond(angle, bad=np.nan):
    """The rotation field, NaN (or inf) once the polar angle of q exceeds ``angle``."""

    def field(X):
        F = rotation(X)
        F[np.arctan2(X[:, 1], X[:, 0]) > angle] = bad
        return F

    return field


@pytest.mark.parametrize("method", ["RK45", "DOP853", "Radau", "LSODA"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_field_returning_nan_stops_the_rollout_at_a_named_time(method, bad):
    # from (1, 0) the angle is t: the field breaks for t > 0.5, not at the start
    with pytest.raises(ValueError, match=r"field\(X\) returned NaN or inf at t = ") as error:
        rollout(nan_beyond(0.5, bad), [1.0, 0.0], np.linspace(0, 2, 21), method=method)
    t = float(re.search(r"at t = ([0-9.e+-]+)", str(error.value)).group(1))
    assert 0.3 < t < 0.7
    assert "trajectory 0" in str(error.value)


def test_the_error_names_the_trajectory_whose_field_failed():
    field = nan_beyond(0.5)
    starts = np.array([[1.0, 0.0], [np.cos(0.4), np.sin(0.4)]])  # the second breaks first
    with pytest.raises(ValueError, match="of trajectory 1"):
        rollout(field, starts, np.linspace(0, 2, 5))


def test_an_acceleration_returning_nan_stops_the_second_order_rollout():
    def acceleration(X):
        a = -X[:, :1].copy()
        a[X[:, 0] < 0.5] = np.nan  # q = cos t drops below 0.5 at t = pi / 3
        return a

    with pytest.raises(ValueError, match=r"acceleration\(X\) returned NaN or inf at t = 1"):
        rollout_second_order(acceleration, [1.0, 0.0], np.linspace(0, 3, 7))


@pytest.mark.parametrize(
    "output, got",
    [
        (lambda X: np.hstack([X, X[:, :1]]), r"got shape \(1, 3\)$"),
        (lambda X: X[:, 0], r"got shape \(1,\)$"),  # (n_points,) is for n == 1 only
        (lambda X: X.T, r"got shape \(2, 1\)$"),
        (lambda X: None, r"got shape \(\) from a NoneType$"),
        (lambda X: "velocity", "got str"),
        (lambda X: {"v": 1.0}, "got dict"),
        (lambda X: X * 1j, "got complex values"),
    ],
    ids=["n + 1 columns", "1-D", "transposed", "None", "text", "dict", "complex"],
)
def test_a_field_of_the_wrong_shape_or_kind_is_named(output, got):
    with pytest.raises(ValueError, match=r"^field\(X\) must return .*\(1, 2\).*" + got):
        rollout(output, [1.0, 0.0], [0.0, 1.0])


def test_a_single_output_field_may_return_shape_n_points():
    t = np.linspace(0, 1, 5)
    q = rollout(lambda X: -X[:, 0], [2.0], t)
    np.testing.assert_allclose(q[:, 0], 2 * np.exp(-t), rtol=1e-7)
    # a 1-D single-output model predicts shape (n_points,)
    X = np.linspace(-2, 2, 15)[:, None]
    gp = NonholonomicGPRegressor(alpha=1e-6).fit(X, -X[:, 0])
    assert gp.predict(X[:3]).shape == (3,)
    q = rollout(gp.predict, [[1.0], [-1.0]], t)
    np.testing.assert_allclose(q[:, :, 0], np.exp(-t) * np.array([[1.0], [-1.0]]), atol=1e-3)


def test_an_acceleration_of_the_wrong_shape_is_named():
    with pytest.raises(ValueError, match=r"acceleration\(X\) must return .*\(1, 1\).*\(1, 2\)"):
        rollout_second_order(lambda X: -X, [1.0, 0.0], [0.0, 1.0])


@pytest.mark.parametrize(
    "t_eval",
    [
        [],
        [0.0],
        [0.0, 1.0, 1.0],
        [1.0, 0.0],
        [0.0, np.nan],
        [0.0, np.inf],
        [[0.0, 1.0], [2.0, 3.0]],
        1.0,
        ["a", "b"],
    ],
    ids=["empty", "one time", "repeated", "decreasing", "nan", "inf", "2-D", "scalar", "text"],
)
def test_t_eval_must_be_finite_increasing_and_hold_two_times(t_eval):
    with pytest.raises(ValueError, match="^t_eval must"):
        rollout(rotation, [1.0, 0.0], t_eval)


@pytest.mark.parametrize(
    "q0",
    [[np.nan, 0.0], [1.0, np.inf], [], [[]], [[[1.0, 0.0]]], "ab"],
    ids=["nan", "inf", "empty", "no columns", "3-D", "text"],
)
def test_q0_must_be_finite_and_of_shape_n_or_trajectories_by_n(q0):
    with pytest.raises(ValueError, match="^q0 must"):
        rollout(rotation, q0, [0.0, 1.0])
    with pytest.raises(ValueError, match="^X0 must"):
        rollout_second_order(lambda X: -X[:, :1], q0, [0.0, 1.0])


@pytest.mark.parametrize("starts", [[1.0, 0.0], [[1.0, 0.0], [0.0, 2.0]]], ids=["one", "two"])
def test_a_field_writing_into_its_input_cannot_corrupt_the_state(starts):
    def vandal(X):
        F = rotation(X)
        X[:] = 123.0  # a careless in-place normalisation, say
        return F

    t = np.linspace(0, 3, 31)
    np.testing.assert_allclose(rollout(vandal, starts, t), rollout(rotation, starts, t))


def test_an_acceleration_writing_into_its_input_cannot_corrupt_the_velocity():
    def vandal(X):
        a = -X[:, :1].copy()
        X[:] = 0.0
        return a

    t = np.linspace(0, np.pi, 5)
    X = rollout_second_order(vandal, [1.0, 0.0], t)
    np.testing.assert_allclose(X, np.stack([np.cos(t), -np.sin(t)], axis=1), atol=1e-7)


# --- metrics: empty and mismatched inputs


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: field_error(np.zeros((0, 2)), np.zeros((0, 2))), "F_pred"),
        (lambda: field_error([[1.0, 2.0]], np.zeros((0, 2))), "F_true"),
        (lambda: constraint_violation(np.zeros((0, 1, 2)), np.zeros((0, 2))), "A"),
        (lambda: constraint_violation(np.ones((1, 1, 2)), np.zeros((0, 2))), "F"),
        (lambda: planar_error(np.zeros((0, 3)), np.zeros((0, 3))), "states_pred"),
        (lambda: paper_metrics(field_errors=[]), "field_errors"),
        (lambda: paper_metrics(violations=[]), "violations"),
        (lambda: paper_metrics(planar_errors=[]), "planar_errors"),
        (lambda: paper_metrics([1.0], [0.0], np.array([])), "planar_errors"),
    ],
    ids=[
        "F_pred",
        "F_true",
        "A",
        "F",
        "states",
        "field_errors",
        "violations",
        "planar_errors",
        "planar_errors with the others",
    ],
)
def test_empty_inputs_are_named_rather_than_giving_nan(call, name):
    with pytest.raises(ValueError, match=rf"^{name} is empty"):
        call()


@pytest.mark.parametrize(
    "call, message",
    [
        (
            lambda: field_error([[1.0, np.nan]], [[1.0, 2.0]]),
            r"^F_pred has 1 NaN .* index \[0, 1\]",
        ),
        (lambda: field_error([[1.0, 2.0]], [[np.inf, 2.0]]), r"^F_true has 1 NaN"),
        (lambda: constraint_violation(np.full((1, 1, 2), np.nan), [[1.0, 2.0]]), r"^A has 2 NaN"),
        (lambda: planar_error([[0, 0], [np.nan, 0]], [[0, 0], [0, 0]]), r"^states_pred has 1"),
        (lambda: paper_metrics(field_errors=np.nan), r"^field_errors has 1 NaN .* index \[\]"),
        (lambda: paper_metrics(planar_errors=[0.0, 1.0, np.inf]), r"^planar_errors.* index \[2\]"),
    ],
)
def test_nan_inputs_are_named_rather_than_summarised_as_nan(call, message):
    with pytest.raises(ValueError, match=message):
        call()


Z, O = np.zeros, np.ones


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: field_error(Z(3), Z((3, 1))), r"F_pred and F_true .*\(3,\) and \(3, 1\)"),
        (lambda: field_error(Z((2, 3)), Z((3, 3))), "F_pred and F_true"),
        (lambda: constraint_violation(O((2, 1, 3)), O((2, 2))), r"F must have shape .*\(2, 3\)"),
        (lambda: constraint_violation(O((2, 1, 3)), O((3, 3))), r"F must have shape .*\(2, 3\)"),
        (lambda: constraint_violation(O((2, 3)), O((2, 3))), r"A must have shape \(n_points, k"),
        (lambda: planar_error(Z((4, 3)), Z((5, 3))), "states_pred and states_true"),
        (lambda: planar_error(Z((4, 3)), Z((4, 3)), dims=(0, 3)), "dims .* 3 columns"),
        (lambda: planar_error(Z((4, 3)), Z((4, 3)), dims=()), "dims must be a non-empty"),
        (lambda: paper_metrics(planar_errors=Z((2, 3))), "planar_errors must be 1-D"),
        (lambda: paper_metrics(field_errors=["a"]), "field_errors must be a numeric array"),
        (lambda: field_error([[1.0], [2.0, 3.0]], [[0.0]]), "F_pred must be a numeric array"),
    ],
    ids=[
        "field 1-D against 2-D",
        "field rows",
        "violation columns",
        "violation rows",
        "violation A 2-D",
        "planar times",
        "planar dims range",
        "planar dims empty",
        "summary planar 2-D",
        "summary text",
        "field ragged",
    ],
)
def test_mismatched_or_malformed_inputs_are_named(call, message):
    with pytest.raises(ValueError, match=message):
        call()


@pytest.mark.parametrize(
    "dims", [(True, False), (0.0, 1.0), ("x", "y")], ids=["bool", "float", "str"]
)
def test_planar_dims_must_be_integers(dims):
    with pytest.raises(TypeError, match="dims must hold integers"):
        planar_error(np.zeros((4, 3)), np.ones((4, 3)), dims=dims)


def test_metrics_accept_their_documented_variants():
    # a single-output model predicts shape (n_points,)
    violations = constraint_violation(2 * np.ones((2, 1, 1)), [1.0, -3.0])
    np.testing.assert_allclose(violations, [2.0, 6.0])
    np.testing.assert_array_equal(field_error([1.0, -2.0, 2.0], [0.0, 0.0, 1.0]), [1.0, 2.0, 1.0])
    # negative columns, NumPy integers, several trajectories at once
    states = np.arange(24.0).reshape(2, 4, 3)
    np.testing.assert_allclose(
        planar_error(states, 0 * states, dims=np.array([-1, 0])),
        planar_error(states, 0 * states, dims=(2, 0)),
    )
    assert planar_error(states, 0 * states).shape == (2, 4)
    assert paper_metrics(field_errors=0.5)["mean field error"] == 0.5


def test_no_constraint_as_k_zero_is_measured_as_no_violation():
    """A of shape (N, 0, n) is accepted by the estimators: the metrics take it too."""
    from sknhgp.metrics import ConstraintViolationScorer

    X = np.random.default_rng(0).normal(size=(12, 2))
    none = lambda X: np.zeros((len(X), 0, 2))  # noqa: E731
    np.testing.assert_array_equal(constraint_violation(none(X), X), np.zeros(12))
    gp = NonholonomicGPRegressor(alpha=1e-2, constraint=none, optimizer=None).fit(X, X)
    assert ConstraintViolationScorer(none)(gp, X) == 0.0
    pair = ConstraintViolationScorer(lambda X: (none(X), np.zeros((len(X), 0))))
    assert pair(gp, X) == 0.0
    for empty in (np.zeros((0, 1, 2)), np.zeros((12, 1, 0)), np.zeros((12, 0, 0))):
        with pytest.raises(ValueError, match="A is empty"):
            constraint_violation(empty, X)


@pytest.mark.parametrize(
    "system", [SecondOrderUnicycle(), CommandedUnicycle()], ids=lambda s: type(s).__name__
)
def test_evaluate_on_test_trajectory_names_the_systems_it_does_not_take(system):
    """It rolls out a first-order field without inputs; a second-order or a
    commanded system is named, not unpacked into a shape error."""
    with pytest.raises(TypeError, match=f"not {type(system).__name__}: roll its model out"):
        evaluate_on_test_trajectory(system, lambda X: np.zeros_like(X))


def test_atol_may_be_one_per_state_component():
    """solve_ivp's per-component atol, the same for every trajectory."""
    t = np.linspace(0.0, 1.0, 5)
    starts = np.array([[1.0, 0.5], [2.0, -1.0]])
    tight = rollout(lambda X: -X, starts, t, atol=[1e-12, 1e-12], rtol=1e-10)
    np.testing.assert_allclose(tight, starts[:, None, :] * np.exp(-t)[None, :, None], rtol=1e-8)
    with pytest.raises(ValueError, match=r"atol must be .* shape \(n,\) = \(2,\)"):
        rollout(lambda X: -X, starts, t, atol=[1e-8, 1e-8, 1e-8])
    with pytest.raises(ValueError, match="atol"):
        rollout(lambda X: -X, starts, t, atol=[1e-8, -1.0])


def test_evaluate_on_test_trajectory_keeps_its_reference_from_the_field():
    """A field that writes into its argument, or reuses the array it returns
    (rollout calls it again), changes neither the reference states nor F."""
    system = Unicycle(test_horizon=2.0)
    buffer = {}

    def writing(X):
        F = system.true_field(X.copy())
        X[:, 2] += 1.0
        return F

    def reusing(X):
        out = buffer.setdefault(X.shape, np.empty(X.shape))
        out[...] = system.true_field(X)
        return out

    truth = system.test_trajectory().states
    for field in (writing, reusing):
        metrics, curves = evaluate_on_test_trajectory(system, field)
        np.testing.assert_array_equal(curves["true_trajectory"], truth)
        assert metrics["mean field error"] < 1e-12
        assert metrics["max constraint violation"] < 1e-12
        assert metrics["mean planar error"] < 1e-6  # the true field, rolled out


def test_a_field_of_the_wrong_width_with_inputs_names_the_x_it_was_given():
    with pytest.raises(
        ValueError, match=r"\(1, 2\), n the 2 state\(s\) of q0, for X of shape \(1, 4\)"
    ):
        rollout(lambda X: X[:, :3], [1.0, 0.0], [0.0, 1.0], control=np.zeros((2, 2)))
