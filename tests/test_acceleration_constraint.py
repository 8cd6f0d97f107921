"""AccelerationConstraint derives A q'' = -A' q' from a velocity constraint."""

import pickle

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.gaussian_process.kernels import RBF, WhiteKernel

from sknhgp import NonholonomicGPRegressor
from sknhgp.constraints import AccelerationConstraint
from sknhgp.systems import (
    SecondOrderRollingDisk,
    SecondOrderUnicycle,
    Unicycle,
    VerticalRollingDisk,
)

PAIRS = {
    "rolling disk": (VerticalRollingDisk(), SecondOrderRollingDisk()),
    "unicycle": (Unicycle(), SecondOrderUnicycle()),
}


@pytest.mark.parametrize("name", PAIRS)
def test_equals_the_hand_derived_constraint(name):
    first, second = PAIRS[name]
    X, _ = second.training_data(random_state=0)
    A, b = second.constraint(X)
    A_derived, b_derived = AccelerationConstraint(first.constraint)(X)
    np.testing.assert_array_equal(A_derived, A)
    np.testing.assert_allclose(b_derived, b, rtol=0, atol=1e-8 * np.abs(b).max())


@pytest.mark.parametrize("name", PAIRS)
@pytest.mark.parametrize("offset", [1e3, 1e5, 5e6])
def test_positions_far_from_the_origin_keep_the_derivative_accurate(name, offset):
    """A map frame's positions (1e5 m) beside an angle: each coordinate has its
    own step, so b is as accurate as at the origin (one step along q' sized by
    |q| was 1.7e-2 wrong at 1e5 and 100% at 5e6)."""
    first, second = PAIRS[name]
    X, _ = second.training_data(random_state=0)
    X[:, :2] += offset  # both systems' x, y: the constraint does not read them
    _, b = second.constraint(X)
    _, b_derived = AccelerationConstraint(first.constraint)(X)
    np.testing.assert_allclose(b_derived, b, rtol=0, atol=1e-8 * np.abs(b).max())


@pytest.mark.parametrize("name", PAIRS)
@pytest.mark.parametrize("turns", [0, 100, 10**4])
def test_an_unwrapped_heading_keeps_the_derivative_accurate(name, turns):
    """A long log's unwrapped heading (1e4 rad and more) varies A on a scale of 1:
    a step growing with |phi| lost digits there (6e-4 relative at 1e4 rad)."""
    first, second = PAIRS[name]
    X, _ = second.training_data(random_state=0)
    X[:, 2] += 2 * np.pi * turns  # the heading: A depends on it periodically
    _, b = second.constraint(X)
    _, b_derived = AccelerationConstraint(first.constraint)(X)
    np.testing.assert_allclose(b_derived, b, rtol=0, atol=1e-8 * np.abs(b).max())


class Buffered:
    """A velocity constraint writing A into one buffer it keeps and returns."""

    def __init__(self, constraint):
        self.constraint, self.buffer = constraint, None

    def __call__(self, q):
        A = self.constraint(q)
        if self.buffer is None or self.buffer.shape[1:] != A.shape[1:]:
            self.buffer = np.empty((10**4,) + A.shape[1:])
        self.buffer[: len(q)] = A
        return self.buffer[: len(q)]


@pytest.mark.parametrize("name", PAIRS)
def test_a_constraint_reusing_its_buffer_gives_the_same_a_and_b(name):
    first, second = PAIRS[name]
    X, _ = second.training_data(random_state=0)
    A, b = AccelerationConstraint(first.constraint)(X)
    A_buffered, b_buffered = AccelerationConstraint(Buffered(first.constraint))(X)
    np.testing.assert_array_equal(A_buffered, A)
    np.testing.assert_array_equal(b_buffered, b)


def test_an_exact_derivative_is_used_as_given():
    def no_side_slip(q):
        phi = q[:, 2]
        return np.stack([np.sin(phi), -np.cos(phi), 0 * phi], 1)[:, None, :]

    def along(q, v):  # dA/dt = phi' (cos phi, sin phi, 0)
        phi, w = q[:, 2], v[:, 2]
        return (w[:, None] * np.stack([np.cos(phi), np.sin(phi), 0 * phi], 1))[:, None, :]

    X = np.random.default_rng(0).normal(size=(20, 6))
    A, b = AccelerationConstraint(no_side_slip, along)(X)
    phi, (vx, vy, w) = X[:, 2], X[:, 3:].T
    np.testing.assert_allclose(b[:, 0], -w * (np.cos(phi) * vx + np.sin(phi) * vy), rtol=1e-14)
    at_rest = np.hstack([X[:, :3], np.zeros((20, 3))])
    assert np.all(AccelerationConstraint(no_side_slip)(at_rest)[1] == 0)


def test_fits_as_the_hand_derived_one_and_survives_clone_and_pickle():
    first, second = PAIRS["rolling disk"]
    X, y = second.training_data(random_state=1)
    derived = AccelerationConstraint(first.constraint)
    kernel = 1.0 * RBF([1.0] * 8) + WhiteKernel(1e-3)
    ours = NonholonomicGPRegressor(kernel, constraint=derived, optimizer=None).fit(X, y)
    hand = NonholonomicGPRegressor(kernel, constraint=second.constraint, optimizer=None).fit(X, y)
    np.testing.assert_allclose(ours.predict(X[:10]), hand.predict(X[:10]), atol=1e-7)
    again = pickle.loads(pickle.dumps(clone(ours).fit(X, y)))
    np.testing.assert_allclose(again.predict(X[:10]), ours.predict(X[:10]), atol=1e-12)
    assert "AccelerationConstraint(VerticalRollingDisk.constraint)" in repr(ours)


def test_bad_states_and_constraints_are_named():
    derived = AccelerationConstraint(Unicycle().constraint)
    with pytest.raises(ValueError, match="even width"):
        derived(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="finite"):
        derived(np.full((3, 6), np.nan))
    with pytest.raises(ValueError, match="velocity_constraint"):
        AccelerationConstraint(lambda q: np.zeros((len(q), 1, 2)))(np.zeros((3, 6)))
    with pytest.raises(ValueError, match="derivative"):
        AccelerationConstraint(Unicycle().constraint, lambda q, v: np.zeros((1, 1, 3)))(
            np.zeros((3, 6))
        )


def test_a_velocity_constraint_or_derivative_returning_nan_is_named():
    q = np.zeros((2, 3))
    X = np.hstack([q, np.ones((2, 3))])

    def nan_constraint(q):
        A = Unicycle().constraint(q)
        A[0] = np.nan
        return A

    with pytest.raises(ValueError, match=r"velocity_constraint\(q\) returned NaN or inf at 1 of"):
        AccelerationConstraint(nan_constraint)(X)
    with pytest.raises(ValueError, match=r"derivative\(q, v\) returned NaN or inf at 2 of 2"):
        AccelerationConstraint(
            Unicycle().constraint, derivative=lambda q, v: np.full((len(q), 1, 3), np.nan)
        )(X)


def test_configurations_given_for_states_are_named_as_such():
    # the disk's q (width 4) taken as states (q, q') of n = 2: its constraint
    # raised on q of width 2, and the message spoke of a shape X did not have
    constraint = AccelerationConstraint(VerticalRollingDisk().constraint)
    q = np.zeros((5, 4))
    with pytest.raises(ValueError, match=r"reads X as states \(q, q'\), q its first half"):
        constraint(q)
