"""With constraint=None the estimator is scikit-learn's GaussianProcessRegressor."""

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import (
    RBF,
    GenericKernelMixin,
    Hyperparameter,
    Kernel,
    Matern,
    WhiteKernel,
)
from sklearn.gaussian_process.kernels import ConstantKernel as C

from _reference import assert_same_optimum, converged
from sknhgp import (
    AdaptedCoordinatesGPRegressor,
    NonholonomicGPRegressor,
    SparseNonholonomicGPRegressor,
)


@pytest.fixture
def data():
    rng = np.random.default_rng(0)
    X = rng.uniform(-3, 3, size=(40, 2))
    Y = np.stack([np.sin(X[:, 0]) * X[:, 1], np.cos(X[:, 1]), X[:, 0] ** 2 / 5], axis=1)
    Y += 0.05 * rng.normal(size=Y.shape)
    return X, Y, rng.uniform(-3, 3, size=(15, 2))


KERNELS = {
    "rbf": C(1.0) * RBF([1.0, 1.0]),
    "matern": C(1.0) * Matern(1.0, nu=1.5),
}


@pytest.mark.parametrize("name", KERNELS)
@pytest.mark.parametrize("targets", ["1d", "2d", "2d one column"])
@pytest.mark.parametrize("normalize_y", [False, True])
def test_matches_gaussian_process_regressor(data, name, targets, normalize_y):
    X, Y, X_test = data
    y = {"1d": Y[:, 0], "2d": Y, "2d one column": Y[:, :1]}[targets]
    params = dict(alpha=1e-2, n_restarts_optimizer=2, random_state=0, normalize_y=normalize_y)
    # run to convergence: scipy's default stopping rule (ftol 2.2e-9) lets two
    # likelihoods summed in another order stop 1e-6 apart in theta
    ours = NonholonomicGPRegressor(KERNELS[name], optimizer=converged, **params).fit(X, y)
    theirs = GaussianProcessRegressor(KERNELS[name], optimizer=converged, **params).fit(X, y)
    assert_same_optimum(theirs, ours)
    theta = ours.kernel_.theta + 0.1
    lml, grad = ours.log_marginal_likelihood(theta, eval_gradient=True)
    lml_ref, grad_ref = theirs.log_marginal_likelihood(theta, eval_gradient=True)
    assert lml == pytest.approx(lml_ref, rel=1e-10)
    assert type(lml) is type(lml_ref) is np.float64
    np.testing.assert_allclose(grad, grad_ref, rtol=1e-8, atol=1e-10)

    # at one theta (the optimisers agree to 1e-6 only), every output to rounding
    fixed = dict(params, optimizer=None)
    assert ours.log_marginal_likelihood_value_ == pytest.approx(
        ours.log_marginal_likelihood(theirs.kernel_.theta), rel=1e-10
    )
    ours = NonholonomicGPRegressor(theirs.kernel_, **fixed).fit(X, y)
    theirs = GaussianProcessRegressor(theirs.kernel_, **fixed).fit(X, y)
    for option in ({}, {"return_std": True}, {"return_cov": True}):
        got, expected = ours.predict(X_test, **option), theirs.predict(X_test, **option)
        for a, b in zip(*(((g,) if not isinstance(g, tuple) else g) for g in (got, expected))):
            assert a.shape == b.shape
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * np.abs(b).max())
    # the same draws from the same seed, target by target
    draws, draws_ref = (gp.sample_y(X_test, 3, random_state=7) for gp in (ours, theirs))
    assert draws.shape == draws_ref.shape
    np.testing.assert_allclose(draws, draws_ref, rtol=1e-6, atol=1e-8)
    # the attributes scikit-learn's own tests read
    for attribute in ("alpha_", "L_", "_y_train_mean", "_y_train_std"):
        a, b = getattr(ours, attribute), getattr(theirs, attribute)
        assert np.shape(a) == np.shape(b), attribute
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12, err_msg=attribute)


def test_first_target_draws_what_the_one_target_fit_draws(data):
    X, Y, X_test = data
    kernel = C(1.0) * RBF([1.0, 1.0])
    two = NonholonomicGPRegressor(kernel, alpha=1e-2, optimizer=None).fit(X, Y[:, :2])
    one = NonholonomicGPRegressor(kernel, alpha=1e-2, optimizer=None).fit(X, Y[:, 0])
    np.testing.assert_allclose(
        two.sample_y(X_test, 4, random_state=3)[:, 0],
        one.sample_y(X_test, 4, random_state=3),
        rtol=1e-10,
        atol=1e-12,
    )


def test_n_targets_prior_and_mismatch(data):
    X, Y, X_test = data
    kernel = C(2.0) * RBF(0.7)
    for n_targets in (None, 1, 3):
        ours, theirs = (
            E(kernel, n_targets=n_targets)
            for E in (NonholonomicGPRegressor, GaussianProcessRegressor)
        )
        for option in ({}, {"return_std": True}, {"return_cov": True}):
            got, expected = ours.predict(X_test, **option), theirs.predict(X_test, **option)
            for a, b in zip(*(((g,) if not isinstance(g, tuple) else g) for g in (got, expected))):
                assert a.shape == b.shape
                np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
        assert ours.sample_y(X_test, 2).shape == theirs.sample_y(X_test, 2).shape
    message = "The number of targets seen in `y` is different from the parameter `n_targets`"
    for estimator in (NonholonomicGPRegressor, GaussianProcessRegressor):
        with pytest.raises(ValueError, match=message):
            estimator(kernel, n_targets=2).fit(X, Y)


def test_n_targets_must_agree_with_the_constraint():
    def no_side_slip(X):
        phi = X[:, 2]
        return np.stack([np.sin(phi), -np.cos(phi), 0 * phi], axis=1)[:, None, :]

    X = np.random.default_rng(0).normal(size=(5, 3))
    prior = NonholonomicGPRegressor(constraint=no_side_slip, n_targets=3)
    assert prior.predict(X).shape == (5, 3)
    assert prior.predict(X, return_cov=True)[1].shape == (5, 3, 5, 3)
    with pytest.raises(ValueError, match="3"):
        NonholonomicGPRegressor(constraint=no_side_slip, n_targets=2).predict(X)


class SequenceKernel(GenericKernelMixin, Kernel):
    """scikit-learn's example kernel on strings: similarity of their characters."""

    def __init__(self, baseline_similarity=0.5, baseline_similarity_bounds=(1e-5, 1)):
        self.baseline_similarity = baseline_similarity
        self.baseline_similarity_bounds = baseline_similarity_bounds

    @property
    def hyperparameter_baseline_similarity(self):
        return Hyperparameter("baseline_similarity", "numeric", self.baseline_similarity_bounds)

    def _f(self, s1, s2):
        return sum(1.0 if c1 == c2 else self.baseline_similarity for c1 in s1 for c2 in s2)

    def _g(self, s1, s2):
        return sum(0.0 if c1 == c2 else 1.0 for c1 in s1 for c2 in s2)

    def __call__(self, X, Y=None, eval_gradient=False):
        Y = X if Y is None else Y
        K = np.array([[self._f(x, y) for y in Y] for x in X])
        if eval_gradient:
            return K, np.array([[[self._g(x, y)] for y in Y] for x in X])
        return K

    def diag(self, X):
        return np.array([self._f(x, x) for x in X])

    def is_stationary(self):
        return False

    def clone_with_theta(self, theta):
        cloned = clone(self)
        cloned.theta = theta
        return cloned


def test_non_vector_inputs_without_a_constraint():
    X = np.array(["AGCT", "AGC", "AACT", "TAA", "AAA", "GAACA"])
    y = np.array([1.0, 1.0, 2.0, 2.0, 3.0, 3.0])
    queries = ["AGT", "AAA", "CC"]
    ours = NonholonomicGPRegressor(SequenceKernel(), alpha=1e-2, optimizer=converged).fit(X, y)
    theirs = GaussianProcessRegressor(SequenceKernel(), alpha=1e-2, optimizer=converged).fit(X, y)
    assert_same_optimum(theirs, ours)
    # at one theta, the same posterior to rounding
    ours = NonholonomicGPRegressor(theirs.kernel_, alpha=1e-2, optimizer=None).fit(X, y)
    for a, b in zip(
        ours.predict(queries, return_std=True), theirs.predict(queries, return_std=True)
    ):
        np.testing.assert_allclose(a, b, rtol=1e-8)
    np.testing.assert_allclose(
        ours.sample_y(queries, 2, random_state=0),
        theirs.sample_y(queries, 2, random_state=0),
        rtol=1e-6,
    )

    def constraint(X):
        return np.ones((len(X), 1, 2))

    with pytest.raises(ValueError, match="constraint=None only"):
        NonholonomicGPRegressor(SequenceKernel(), constraint=constraint).fit(X, np.c_[y, y])
    for estimator in (
        SparseNonholonomicGPRegressor(SequenceKernel(), n_inducing=3),
        AdaptedCoordinatesGPRegressor(SequenceKernel(), basis=lambda X: np.ones((len(X), 2, 1))),
    ):
        with pytest.raises(ValueError, match="X must be numeric"):
            estimator.fit(X, np.c_[y, y])


def test_latent_std_excludes_white_noise(data):
    X, Y, X_test = data
    kernel = C(1.0) * RBF([1.0, 1.0]) + WhiteKernel(1e-2)
    ours = NonholonomicGPRegressor(kernel, random_state=0, optimizer=converged).fit(X, Y)
    theirs = GaussianProcessRegressor(kernel, random_state=0, optimizer=converged).fit(X, Y)
    assert_same_optimum(theirs, ours)
    # at one theta, the same std to rounding
    ours = NonholonomicGPRegressor(theirs.kernel_, optimizer=None).fit(X, Y)
    noise = theirs.kernel_.k2.noise_level
    assert ours.noise_variance_ == pytest.approx(noise)
    _, std = ours.predict(X_test, return_std=True)
    _, std_ref = theirs.predict(X_test, return_std=True)  # includes the noise
    np.testing.assert_allclose(std**2 + noise, std_ref**2, rtol=1e-8)


def test_unfitted_prediction_is_the_prior(data):
    _, _, X_test = data
    kernel = C(2.0) * RBF(0.7)
    mean, cov = NonholonomicGPRegressor(kernel).predict(X_test, return_cov=True)
    mean_ref, cov_ref = GaussianProcessRegressor(kernel).predict(X_test, return_cov=True)
    np.testing.assert_array_equal(mean, mean_ref)
    np.testing.assert_allclose(cov, cov_ref)
    samples = NonholonomicGPRegressor(kernel).sample_y(X_test, 3)
    assert samples.shape == (len(X_test), 3)


def test_sample_y_shapes_and_statistics_match(data):
    X, Y, X_test = data
    ours = NonholonomicGPRegressor(C(1.0) * RBF(1.0), alpha=1e-2).fit(X, Y)
    draws = ours.sample_y(X_test, n_samples=5000, random_state=0)
    assert draws.shape == (len(X_test), Y.shape[1], 5000)
    mean, std = ours.predict(X_test, return_std=True)
    assert np.abs(draws.mean(axis=2) - mean).max() < 5 * std.max() / np.sqrt(5000)
    np.testing.assert_allclose(draws.std(axis=2), std, rtol=0.1, atol=1e-3)


def test_normalisation_with_a_constraint_has_one_scale(data):
    """With a constraint normalize_y divides every output by one scale (a scale
    per output would rotate D_q); without, each output has its own, as in
    scikit-learn."""
    X, Y, _ = data

    def constant(X):  # outputs 0 and 1 equal
        return np.tile([[1.0, -1.0, 0.0]], (len(X), 1, 1))

    Y = Y * [1.0, 1.0, 30.0]
    free = NonholonomicGPRegressor(alpha=1e-2, normalize_y=True, optimizer=None).fit(X, Y)
    np.testing.assert_allclose(free._y_train_std, Y.std(axis=0))
    tied = NonholonomicGPRegressor(
        constraint=constant, alpha=1e-2, normalize_y=True, optimizer=None
    ).fit(X, Y)
    assert np.ptp(tied._y_train_std) == 0
    mean = tied.predict(X)
    np.testing.assert_allclose(mean[:, 0], mean[:, 1], atol=1e-12)


@pytest.mark.parametrize("value", [0.7648421872844885, 0.1, 1e6 + 0.3])
def test_a_constant_target_is_scaled_by_one_as_in_scikit_learn(data, value):
    """A constant column's std comes out at a few ulps, not 0: scikit-learn
    treats it as zero (scale 1), and dividing by it would turn that rounding
    into an O(1) signal with a std of 1e-16."""
    X, Y, X_test = data
    Y = np.tile([0.5, value, -2.0], (len(X), 1))  # every output constant
    kernel = C(1.0) * RBF(1.0)  # noise in alpha: the std of f, which both describe
    params = dict(alpha=1e-2, normalize_y=True, optimizer=None)
    ours = NonholonomicGPRegressor(kernel, **params).fit(X, Y)
    theirs = GaussianProcessRegressor(kernel, **params).fit(X, Y)
    assert ours._y_train_std[1] == theirs._y_train_std[1] == 1.0
    mean, std = ours.predict(X_test, return_std=True)
    mean_ref, std_ref = theirs.predict(X_test, return_std=True)
    np.testing.assert_allclose(mean, mean_ref, rtol=1e-9)
    np.testing.assert_allclose(std, std_ref, rtol=1e-9)


def test_a_constant_first_batch_keeps_an_honest_scale_with_a_constraint(data):
    """partial_fit normalises by the first batch: one at rest (every output
    constant) has a residual at the rounding of the offset, and the later
    batches' std must stay at the data's scale, not 1e-20."""
    X, Y, _ = data

    def equal(X):  # outputs 0 and 1 equal
        return np.tile([[1.0, -1.0, 0.0]], (len(X), 1, 1))

    Y = Y.copy()
    Y[:, 1] = Y[:, 0]
    Y[:10] = [0.1, 0.1, 0.3]
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF(1.0) + WhiteKernel(1e-2), constraint=equal, normalize_y=True
    ).partial_fit(X[:10], Y[:10])
    assert gp._y_train_std[0] == 1.0
    gp.partial_fit(X[10:], Y[10:])
    _, std = gp.predict(X[10:], return_std=True)
    assert std.min() > 1e-6
