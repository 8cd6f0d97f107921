"""With constraint=None the estimator is scikit-learn's GaussianProcessRegressor."""

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, Matern, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import NonholonomicGPRegressor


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
@pytest.mark.parametrize("targets", ["1d", "2d"])
@pytest.mark.parametrize("normalize_y", [False, True])
def test_matches_gaussian_process_regressor(data, name, targets, normalize_y):
    X, Y, X_test = data
    y = Y[:, 0] if targets == "1d" else Y
    if normalize_y and targets == "2d":
        pytest.skip("per-output scaling differs by design: see test_isotropic_normalisation")
    params = dict(alpha=1e-2, n_restarts_optimizer=2, random_state=0, normalize_y=normalize_y)
    ours = NonholonomicGPRegressor(KERNELS[name], **params).fit(X, y)
    theirs = GaussianProcessRegressor(KERNELS[name], **params).fit(X, y)

    np.testing.assert_allclose(ours.kernel_.theta, theirs.kernel_.theta, rtol=1e-6, atol=1e-8)
    assert ours.log_marginal_likelihood_value_ == pytest.approx(
        theirs.log_marginal_likelihood_value_, rel=1e-10
    )
    theta = ours.kernel_.theta + 0.1
    lml, grad = ours.log_marginal_likelihood(theta, eval_gradient=True)
    lml_ref, grad_ref = theirs.log_marginal_likelihood(theta, eval_gradient=True)
    assert lml == pytest.approx(lml_ref, rel=1e-10)
    np.testing.assert_allclose(grad, grad_ref, rtol=1e-8, atol=1e-10)

    mean, std = ours.predict(X_test, return_std=True)
    mean_ref, std_ref = theirs.predict(X_test, return_std=True)
    np.testing.assert_allclose(mean, mean_ref, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(std, std_ref, rtol=1e-7, atol=1e-9)

    _, cov = ours.predict(X_test, return_cov=True)
    _, cov_ref = theirs.predict(X_test, return_cov=True)
    if targets == "1d":
        np.testing.assert_allclose(cov, cov_ref, rtol=1e-7, atol=1e-10)
    else:  # ours carries the (zero) cross-output covariance too
        n = Y.shape[1]
        blocks = cov.reshape(len(X_test), n, len(X_test), n)
        for a in range(n):
            np.testing.assert_allclose(blocks[:, a, :, a], cov_ref[..., a], rtol=1e-7, atol=1e-10)
        off = blocks.copy()
        off[:, np.arange(n), :, np.arange(n)] = 0
        assert np.abs(off).max() == 0


def test_latent_std_excludes_white_noise(data):
    X, Y, X_test = data
    kernel = C(1.0) * RBF([1.0, 1.0]) + WhiteKernel(1e-2)
    ours = NonholonomicGPRegressor(kernel, random_state=0).fit(X, Y)
    theirs = GaussianProcessRegressor(kernel, random_state=0).fit(X, Y)
    np.testing.assert_allclose(ours.kernel_.theta, theirs.kernel_.theta, rtol=1e-6)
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


def test_isotropic_normalisation(data):
    """normalize_y on 2-D y: centre each output, one scale for all outputs."""
    X, Y, X_test = data
    mean, scale = Y.mean(axis=0), np.sqrt(np.mean((Y - Y.mean(axis=0)) ** 2))
    kernel = C(1.0) * RBF([1.0, 1.0])
    ours = NonholonomicGPRegressor(kernel, alpha=1e-2, normalize_y=True).fit(X, Y)
    theirs = GaussianProcessRegressor(kernel, alpha=1e-2).fit(X, (Y - mean) / scale)
    np.testing.assert_allclose(ours.kernel_.theta, theirs.kernel_.theta, rtol=1e-6)
    pred, std = ours.predict(X_test, return_std=True)
    pred_ref, std_ref = theirs.predict(X_test, return_std=True)
    np.testing.assert_allclose(pred, pred_ref * scale + mean, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(std, std_ref * scale, rtol=1e-7)
