"""What the paper proves, checked on random constraint fields and data.

Prop. 2: the Gram matrices are PSD. Prop. 3: the posterior mean is admissible,
A(q) f(q) = 0 at every point; so are posterior samples and the covariance.
And the estimator equals a naive ambient (N n) x (N n) reference of the formula.
"""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from _reference import (
    Nominal,
    constraint_fields,
    naive_posterior,
    nh_gram,
    projectors,
    relative_error,
    sample_major,
    violation,
)
from sknhgp import NonholonomicGPRegressor

ADMISSIBLE = 1e-10  # ||A f|| relative to ||A|| ||f||
EQUAL = 1e-8  # relative agreement with the naive reference


@st.composite
def problems(draw):
    constraint, d = draw(constraint_fields())
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    N, N_test = draw(st.integers(2, 10)), draw(st.integers(1, 5))
    X, X_test = rng.normal(size=(N, d)), rng.normal(size=(N_test, d))
    Y = rng.normal(size=(N, constraint.coefficients.shape[2]))
    signal = C(draw(st.floats(0.3, 3.0))) * RBF(draw(st.floats(0.3, 3.0)))
    noise = draw(st.floats(1e-2, 1.0))
    return constraint, X, Y, X_test, signal, noise


@given(problems(), st.booleans())
def test_estimator_equals_naive_ambient_reference(problem, white):
    constraint, X, Y, X_test, signal, noise = problem
    nominal = Nominal(Y.shape[1])  # not admissible, so its projection matters
    # the noise enters once through alpha and once as a WhiteKernel: same model
    kernel = signal + WhiteKernel(noise, "fixed") if white else signal
    gp = NonholonomicGPRegressor(
        kernel,
        constraint=constraint,
        prior_mean=nominal,
        alpha=0.0 if white else noise,
        optimizer=None,
    ).fit(X, Y)
    mean_ref, cov_ref, lml_ref = naive_posterior(
        signal, constraint, X, Y, X_test, noise, prior_mean=nominal
    )
    mean, cov = gp.predict(X_test, return_cov=True)
    cov = sample_major(cov, mean)
    _, std = gp.predict(X_test, return_std=True)
    assert relative_error(mean, mean_ref) < EQUAL
    assert relative_error(cov, cov_ref) < EQUAL
    std_ref = np.sqrt(np.maximum(np.diag(cov_ref), 0)).reshape(std.shape)
    assert np.abs(std - std_ref).max() < 1e-6 * np.sqrt(np.abs(cov_ref).max())
    assert abs(gp.log_marginal_likelihood_value_ - lml_ref) < EQUAL * max(abs(lml_ref), 1)


@given(problems())
def test_mean_samples_and_covariance_are_admissible(problem):
    constraint, X, Y, X_test, signal, noise = problem
    gp = NonholonomicGPRegressor(signal, constraint=constraint, alpha=noise).fit(X, Y)
    A = constraint(X_test)
    mean, cov = gp.predict(X_test, return_cov=True)
    cov = sample_major(cov, mean)
    assert violation(A, mean) < ADMISSIBLE
    samples = gp.sample_y(X_test, n_samples=4, random_state=1)
    assert samples.shape == (X_test.shape[0], Y.shape[1], 4)
    assert violation(A, samples) < ADMISSIBLE
    N, n = mean.shape
    blocks = cov.reshape(N, n, N, n)
    assert violation(A, blocks) < ADMISSIBLE  # A Sigma = 0 ...
    assert violation(A, blocks.transpose(2, 3, 0, 1)) < ADMISSIBLE  # ... and Sigma A^T = 0
    # the sample covariance of many draws approaches the predicted one
    many = gp.sample_y(X_test, n_samples=4000, random_state=2).reshape(N * n, -1)
    assert np.abs(np.cov(many) - cov).max() < 0.15 * max(np.abs(cov).max(), 1e-12)


@given(problems())
def test_prior_gram_matrix_is_the_psd_nonholonomic_kernel(problem):
    constraint, X, _, _, signal, _ = problem
    unfitted = NonholonomicGPRegressor(signal, constraint=constraint)
    mean, cov = unfitted.predict(X, return_cov=True)
    cov = sample_major(cov, mean)
    P = projectors(constraint(X))
    reference = nh_gram(signal(X), P, P)
    assert np.abs(cov - reference).max() < 1e-12 * np.abs(reference).max()
    assert np.linalg.eigvalsh(cov).min() >= -1e-12 * np.abs(cov).max()
    np.testing.assert_array_equal(mean, 0)


@given(problems(), st.booleans())
def test_log_marginal_likelihood_gradient_matches_finite_differences(problem, white):
    constraint, X, Y, _, signal, noise = problem
    kernel = signal + WhiteKernel(noise) if white else signal
    gp = NonholonomicGPRegressor(kernel, constraint=constraint, alpha=1e-2, optimizer=None).fit(
        X, Y
    )
    theta = gp.kernel_.theta
    _, gradient = gp.log_marginal_likelihood(theta, eval_gradient=True)
    step = 1e-6
    for p in range(theta.size):
        e = np.zeros_like(theta)
        e[p] = step
        fd = (gp.log_marginal_likelihood(theta + e) - gp.log_marginal_likelihood(theta - e)) / (
            2 * step
        )
        assert abs(gradient[p] - fd) <= 1e-5 * max(abs(fd), 1.0)
