"""Rollouts against closed forms; metrics against hand-computed cases."""

import numpy as np
import pytest

from sknhgp import NonholonomicGPRegressor, rollout
from sknhgp.metrics import constraint_violation, field_error, paper_metrics, planar_error
from sknhgp.systems import Unicycle, VerticalRollingDisk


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
    np.testing.assert_allclose(planar_error(pred, true, dims=(2, 0)), [5.0, np.hypot(5, 3), np.hypot(5, 6)])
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
