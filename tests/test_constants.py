"""Learned constants of the constraint and the metric (a wheel radius, an inertia ratio)."""

import pickle

import numpy as np
import pytest
from scipy.optimize import approx_fprime
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.model_selection import GridSearchCV

from _reference import (
    MetricField,
    SmoothConstraint,
    rolling_disk_constraint,
    rolling_disk_field,
)
from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor
from sknhgp.constraints import Parametric


class DiskRadius(Parametric):
    """The rolling disk's constraint with its radius to learn (analytic derivative)."""

    learnable = ("radius",)

    def __init__(self, radius=1.0, radius_bounds=(0.3, 3.0)):
        self.radius = radius
        self.radius_bounds = radius_bounds

    def __call__(self, X):
        return rolling_disk_constraint(X, self.radius)

    def derivative(self, X, name):
        return rolling_disk_constraint(X, 1.0) - rolling_disk_constraint(X, 0.0)


class ScaledField(Parametric):
    """A random constraint field, skewed by a learned angle; affine with ``shift``.

    No analytic derivative: the base class's central difference is used.
    """

    learnable = ("angle", "shift")

    def __init__(
        self,
        angle=0.0,
        shift=0.5,
        angle_bounds=(-1.0, 1.0),
        shift_bounds="fixed",
        rank=2,
        affine=False,
    ):
        self.angle = angle
        self.shift = shift
        self.angle_bounds = angle_bounds
        self.shift_bounds = shift_bounds
        self.rank = rank
        self.affine = affine

    def __call__(self, X):
        A = SmoothConstraint(7, 2, 4, 2, self.rank)(X)
        c, s = np.cos(self.angle), np.sin(self.angle)
        rotation = np.eye(4)
        rotation[:2, :2] = [[c, -s], [s, c]]
        A = A @ rotation
        if not self.affine:
            return A
        return A, self.shift * np.sin(X[:, :1] + np.arange(2)) * (1 + self.angle)


class InertiaRatio(Parametric):
    """A random metric with one diagonal entry scaled by a learned ratio."""

    learnable = ("ratio",)

    def __init__(self, ratio=1.0, ratio_bounds=(0.1, 10.0)):
        self.ratio = ratio
        self.ratio_bounds = ratio_bounds

    def __call__(self, X):
        M = MetricField(3, X.shape[1], 4)(X)
        M[:, 3, 3] += self.ratio
        return M

    def derivative(self, X, name):
        dM = np.zeros((X.shape[0], 4, 4))
        dM[:, 3, 3] = 1.0
        return dM


def _smooth_data(n_samples=30, seed=0, d=2):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n_samples, d))
    Y = np.sin(X @ rng.normal(size=(d, 4))) + 0.1 * rng.normal(size=(n_samples, 4))
    return X, Y


CASES = {
    "disk radius": {"constraint": DiskRadius(1.2)},
    "skew": {"constraint": ScaledField(0.3)},
    "skew, rank-deficient": {"constraint": ScaledField(0.3, rank=1)},
    "skew, affine": {"constraint": ScaledField(0.3, affine=True, shift_bounds=(0.0, 2.0))},
    "skew with metric": {"constraint": ScaledField(0.3), "metric": MetricField(5, 2, 4)},
    "skew, affine, metric": {
        "constraint": ScaledField(0.3, affine=True, shift_bounds=(0.0, 2.0)),
        "metric": MetricField(5, 2, 4),
    },
    "inertia ratio": {
        "constraint": ScaledField(0.3, angle_bounds="fixed"),
        "metric": InertiaRatio(2.0),
    },
    "skew and inertia ratio": {
        "constraint": ScaledField(0.3, affine=True),
        "metric": InertiaRatio(2.0),
    },
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("normalize_y", [False, True])
def test_gradient_matches_finite_differences(case, normalize_y):
    X, Y = _smooth_data(d=4 if case == "disk radius" else 2)
    kernel = C(1.0) * RBF(1.5) + WhiteKernel(0.05)
    gp = NonholonomicGPRegressor(
        kernel, optimizer=None, normalize_y=normalize_y, prior_mean=None, **CASES[case]
    ).fit(X, Y)
    n_constants = len(gp.constraint_params_)
    assert n_constants >= 1
    point = gp._packing.vector() + np.r_[0.1, -0.2, 0.3, np.full(n_constants, 0.05)]
    value, gradient = gp.log_marginal_likelihood(point, eval_gradient=True)
    assert value == gp.log_marginal_likelihood(point)
    numeric = approx_fprime(point, gp.log_marginal_likelihood, 1e-6)
    np.testing.assert_allclose(
        gradient, numeric, rtol=2e-5, atol=2e-5 * (1 + np.abs(numeric).max())
    )


@pytest.mark.parametrize("case", ["disk radius", "skew, affine, metric", "inertia ratio"])
@pytest.mark.parametrize("output_covariance", ["diagonal", "full", 1, "independent"])
def test_gradient_with_a_learned_output_covariance(case, output_covariance):
    """K_NH = P [sum_r k_r W_r] P: a constant moves P, and each term contributes
    through its W_r. The gradient in the constants, the kernels and W at once
    equals the likelihood's finite differences."""
    X, Y = _smooth_data(d=4 if case == "disk radius" else 2)
    kernel = C(1.0) * RBF(1.5) + WhiteKernel(0.05)
    gp = NonholonomicGPRegressor(
        kernel, optimizer=None, output_covariance=output_covariance, **CASES[case]
    ).fit(X, Y)
    vector = gp._packing.vector()
    point = vector + 0.05 * np.random.default_rng(0).uniform(-1, 1, vector.size)
    value, gradient = gp.log_marginal_likelihood(point, eval_gradient=True)
    assert value == gp.log_marginal_likelihood(point)
    numeric = approx_fprime(point, gp.log_marginal_likelihood, 1e-6)
    np.testing.assert_allclose(
        gradient, numeric, rtol=2e-5, atol=2e-5 * (1 + np.abs(numeric).max())
    )


def test_evaluating_the_likelihood_leaves_the_model_alone():
    X, Y = _smooth_data()
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF(1.5) + WhiteKernel(0.05), constraint=ScaledField(0.3), optimizer=None
    ).fit(X, Y)
    before = gp.predict(X[:4])
    gp.log_marginal_likelihood(gp._packing.vector() + 0.3, eval_gradient=True)
    assert gp.constraint_.angle == 0.3
    np.testing.assert_array_equal(gp.predict(X[:4]), before)
    with pytest.raises(
        ValueError,
        match="theta must have the kernels' 3 log-hyperparameters.*optionally followed by 1",
    ):
        gp.log_marginal_likelihood(np.zeros(5))


def _disk_data(radius, n_samples=120, noise=1e-4, seed=0):
    """The paper's field with a wheel of another radius: x' = R cos(phi) theta'."""
    rng = np.random.default_rng(seed)
    X = rng.uniform([-2, -2, -np.pi, -np.pi], [2, 2, np.pi, np.pi], size=(n_samples, 4))
    F = rolling_disk_field(X)
    F[:, :2] *= radius
    return X, F + noise * rng.normal(size=F.shape)


@pytest.mark.parametrize(
    "output_covariance", ["shared", "diagonal", "independent", ["diagonal", "full"]]
)
def test_recovers_the_wheel_radius_from_noise_free_data(output_covariance):
    X, y = _disk_data(radius=1.3)
    kernel = C(1.0) * RBF([1.0] * 4, (1e-2, 1e3)) + WhiteKernel(1e-6, (1e-10, 1))
    constraint = DiskRadius(radius=1.0, radius_bounds=(0.5, 2.0))
    gp = NonholonomicGPRegressor(
        kernel, constraint=constraint, output_covariance=output_covariance
    ).fit(X, y)
    assert abs(gp.constraint_params_["constraint__radius"] / 1.3 - 1) < 0.01
    assert constraint.radius == 1.0  # the user's object is not changed
    assert gp.constraint_.radius == gp.constraint_params_["constraint__radius"]
    # predictions satisfy the learned constraint, and the model survives pickling
    X_test = X[:5] + 0.05
    A = gp.constraint_(X_test)
    assert np.abs(np.einsum("ikn,in->ik", A, gp.predict(X_test))).max() < 1e-12
    restored = pickle.loads(pickle.dumps(gp))
    np.testing.assert_array_equal(restored.predict(X_test), gp.predict(X_test))
    assert clone(gp).constraint.radius == 1.0


def test_recovers_an_inertia_ratio_from_noise_free_data():
    """Data from Gauss' principle with a metric whose one entry is unknown."""
    rng = np.random.default_rng(3)
    constraint = ScaledField(0.0, angle_bounds="fixed", affine=True)
    truth = InertiaRatio(ratio=3.0)
    X = rng.normal(size=(150, 2))
    free = np.stack([np.sin(X[:, 0]), np.cos(X[:, 1]), X[:, 0] * X[:, 1], np.sin(X.sum(1))], 1)
    from sknhgp._geometry._frames import Frames

    basis = Frames.from_constraint(*constraint(X), truth(X))
    y = basis.particular + basis.project(free) + 1e-5 * rng.normal(size=free.shape)
    kernel = C(1.0) * RBF([1.0, 1.0], (1e-2, 1e3)) + WhiteKernel(1e-6, (1e-12, 1))
    gp = NonholonomicGPRegressor(
        kernel,
        constraint=constraint,
        metric=InertiaRatio(1.0),
        n_restarts_optimizer=2,
        random_state=0,
    ).fit(X, y)
    assert abs(gp.constraint_params_["metric__ratio"] / 3.0 - 1) < 0.01


def test_grid_search_tunes_a_fixed_constant_as_a_nested_parameter():
    X, y = _disk_data(radius=1.3, n_samples=80, noise=1e-3)
    kernel = C(1.0) * RBF([1.0] * 4) + WhiteKernel(1e-4)
    gp = NonholonomicGPRegressor(kernel, constraint=DiskRadius(radius_bounds="fixed"))
    assert "constraint__radius" in gp.get_params()
    search = GridSearchCV(gp, {"constraint__radius": [0.9, 1.1, 1.3, 1.5]}, cv=3).fit(X, y)
    assert search.best_params_ == {"constraint__radius": 1.3}
    assert search.best_estimator_.constraint_params_ == {}


def test_sparse_estimator_says_it_does_not_learn_constants():
    X, y = _disk_data(radius=1.3, n_samples=30)
    gp = SparseNonholonomicGPRegressor(constraint=DiskRadius(), n_inducing=10)
    with pytest.raises(ValueError, match="does not learn constants.*radius.*'fixed'"):
        gp.fit(X, y)
    gp.set_params(constraint__radius_bounds="fixed").fit(X, y)


@pytest.mark.parametrize(
    "bounds, message",
    [
        ((2.0, 1.0), "low < high"),
        ((0.0, np.inf), "finite"),
        ("free", "'fixed'"),
    ],
)
def test_bad_bounds_are_a_clear_error(bounds, message):
    X, y = _disk_data(radius=1.3, n_samples=10)
    with pytest.raises(ValueError, match=f"radius_bounds.*{message}"):
        NonholonomicGPRegressor(constraint=DiskRadius(radius_bounds=bounds)).fit(X, y)


def test_a_metric_without_a_constraint_is_ignored_with_a_warning():
    X, Y = _smooth_data()
    with pytest.warns(UserWarning, match="metric is ignored without a constraint"):
        gp = NonholonomicGPRegressor(metric=InertiaRatio()).fit(X, Y)
    assert gp.constraint_params_ == {} and gp.metric_ is None


def test_constants_are_learned_with_a_fixed_kernel():
    X, y = _disk_data(radius=1.3, n_samples=60)
    kernel = C(1.0, "fixed") * RBF([1.0] * 4, "fixed") + WhiteKernel(1e-4, "fixed")
    gp = NonholonomicGPRegressor(kernel, constraint=DiskRadius(radius_bounds=(0.5, 2.0))).fit(X, y)
    assert gp.constraint_params_["constraint__radius"] == pytest.approx(1.3, rel=0.02)


class HalfConstrained(Parametric):
    """A = [1, c, 0, 0] where x_0 < 0 and A = 0 (D_q = R^n) elsewhere."""

    learnable = ("c",)

    def __init__(self, c=0.5, c_bounds=(-2.0, 2.0)):
        self.c = c
        self.c_bounds = c_bounds

    def __call__(self, X):
        A = np.zeros((len(X), 1, 4))
        A[:, 0, 0] = X[:, 0] < 0
        A[:, 0, 1] = self.c * (X[:, 0] < 0)
        return A


def test_gradient_where_unconstrained_points_have_no_noise():
    X, Y = _smooth_data()
    alpha = np.where(X[:, 0] < 0, 1e-2, 0.0)  # noise only where there is a residual to explain
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF(1.0), constraint=HalfConstrained(), alpha=alpha, optimizer=None
    ).fit(X, Y)
    point = gp._packing.vector() + 0.05
    gradient = gp.log_marginal_likelihood(point, eval_gradient=True)[1]
    numeric = approx_fprime(point, gp.log_marginal_likelihood, 1e-6)
    np.testing.assert_allclose(gradient, numeric, rtol=1e-5, atol=1e-5 * np.abs(numeric).max())


def test_a_constant_at_its_bound_is_warned_of():
    X, y = _disk_data(radius=1.3, n_samples=60)
    kernel = C(1.0) * RBF([1.0] * 4) + WhiteKernel(1e-4)
    gp = NonholonomicGPRegressor(kernel, constraint=DiskRadius(1.0, radius_bounds=(0.5, 1.1)))
    with pytest.warns(ConvergenceWarning, match=r"constraint__radius is at a bound"):
        gp.fit(X, y)
    assert gp.constraint_params_["constraint__radius"] == pytest.approx(1.1)


class Broken(DiskRadius):
    def derivative(self, X, name):
        raise KeyError(name)


def test_a_derivative_that_raises_is_a_clear_error():
    X, y = _disk_data(radius=1.3, n_samples=20)
    with pytest.raises(ValueError, match=r"constraint.derivative\(X, 'radius'\) raised KeyError"):
        NonholonomicGPRegressor(constraint=Broken()).fit(X, y)


class RootConstraint(Parametric):
    """A = [1, c^1.5, 0]: undefined for c < 0, its lower bound."""

    learnable = ("c",)

    def __init__(self, c=0.0, c_bounds=(0.0, 4.0)):
        self.c = c
        self.c_bounds = c_bounds

    def __call__(self, X):
        A = np.zeros((len(X), 1, 3))
        A[:, 0, 0] = 1.0
        A[:, 0, 1] = self.c**1.5 if self.c >= 0 else np.nan
        return A


def test_the_finite_difference_stays_inside_the_bounds():
    X = np.zeros((2, 1))
    at_bound = RootConstraint(c=0.0).derivative(X, "c")
    assert np.all(np.isfinite(at_bound)) and abs(at_bound[0, 0, 1]) < 1e-2
    inside = RootConstraint(c=1.0).derivative(X, "c")
    assert inside[0, 0, 1] == pytest.approx(1.5, rel=1e-8)
    # beyond a bound (optimizer=None, or a theta given to log_marginal_likelihood) the
    # difference stays on the value's side: before, a secant from the bound (3.0 here)
    beyond = RootConstraint(c=4.5).derivative(X, "c")
    assert beyond[0, 0, 1] == pytest.approx(1.5 * 4.5**0.5, rel=1e-4)  # one-sided: O(step)


def test_an_optimised_constant_must_start_within_its_bounds():
    X, y = _disk_data(radius=1.3, n_samples=10)
    outside = DiskRadius(radius=0.1, radius_bounds=(0.3, 3.0))
    with pytest.raises(ValueError, match=r"constraint.radius = 0.1 is outside radius_bounds"):
        NonholonomicGPRegressor(constraint=outside).fit(X, y)
    NonholonomicGPRegressor(constraint=outside, optimizer=None).fit(X, y)  # bounds unused


class BufferedRadius(DiskRadius):
    """DiskRadius writing A into one buffer it keeps and returns: the next call
    overwrites what it returned before."""

    def __call__(self, X):
        A = super().__call__(X)
        if getattr(self, "_buffer", None) is None or self._buffer.shape != A.shape:
            self._buffer = np.empty_like(A)
        self._buffer[...] = A
        return self._buffer


def test_a_constraint_reusing_its_buffer_has_the_derivative_of_a_fresh_one():
    # the central difference kept the first call's value: it became 0, and a
    # learned constant stayed at its start
    X = np.random.default_rng(0).uniform(-2, 2, (20, 4))
    exact = DiskRadius(0.8).derivative(X, "radius")  # A is linear in the radius
    central = Parametric.derivative(BufferedRadius(0.8), X, "radius")  # the default one
    np.testing.assert_allclose(central, exact, rtol=0, atol=1e-9)
    assert np.abs(exact).max() > 0.1


def test_bounds_that_are_not_a_pair_are_named():
    with pytest.raises(ValueError, match=r"radius_bounds must be \(low, high\) or 'fixed'"):
        DiskRadius(1.0, radius_bounds=(0.3, 1.0, 3.0)).free_parameters()


class CountedMetric:
    """A constant diagonal metric that counts its deep copies (class attribute)."""

    copies = 0

    def __call__(self, X):
        return np.broadcast_to(np.diag([1.0, 1.0, 2.0, 0.5]), (len(X), 4, 4)).copy()

    def __deepcopy__(self, memo):
        CountedMetric.copies += 1
        return CountedMetric()


def test_the_likelihood_copies_only_the_callable_whose_constants_it_sets():
    """With the constraint's constants learned, every evaluation copied the metric
    too (447 copies of a 32 MB metric in one fit; outside review): it is copied
    once, by the fit, and the constraint at each evaluation."""
    X, y = _disk_data(radius=1.3, n_samples=30)
    CountedMetric.copies = 0
    kernel = C(1.0) * RBF([1.0] * 4) + WhiteKernel(1e-4)
    NonholonomicGPRegressor(kernel, constraint=DiskRadius(), metric=CountedMetric()).fit(X, y)
    assert CountedMetric.copies == 1
