"""Affine constraints A(q) f(q) = b(q): a particular solution plus the projected GP."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from _reference import AffineConstraint, constraint_fields, naive_posterior, sample_major
from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor


def affine_violation(A, b, F):
    """max |A f - b| relative to max ||A|| max |f|."""
    residual = np.einsum("ikn,in...->ik...", A, F) - (b if F.ndim == 2 else b[..., None])
    worst = np.abs(residual).max()
    if worst == 0:
        return 0.0
    return worst / (np.linalg.norm(A, axis=(1, 2)).max() * max(np.abs(F).max(), 1e-300))


@st.composite
def affine_problems(draw):
    homogeneous, d = draw(constraint_fields())
    n = homogeneous.coefficients.shape[2]
    constraint = AffineConstraint(homogeneous, n, seed=draw(st.integers(0, 1000)))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    N = draw(st.integers(2, 10))
    return constraint, rng.normal(size=(N, d)), rng.normal(size=(N, n)), rng.normal(size=(4, d))


@given(affine_problems())
def test_mean_samples_and_covariance_satisfy_the_affine_constraint(problem):
    constraint, X, Y, X_test = problem
    gp = NonholonomicGPRegressor(C(1.0) * RBF(1.0), constraint=constraint, alpha=0.05).fit(X, Y)
    A, b = constraint(X_test)
    mean, cov = gp.predict(X_test, return_cov=True)
    cov = sample_major(cov, mean)
    assert affine_violation(A, b, mean) < 1e-10
    assert affine_violation(A, b, gp.sample_y(X_test, 5, random_state=0)) < 1e-10
    N, n = mean.shape
    A_cov = np.einsum("ikn,injm->ikjm", A, cov.reshape(N, n, N, n))
    bound = 1e-10 * np.linalg.norm(A, axis=(1, 2)).max() * max(np.abs(cov).max(), 1e-300)
    assert np.abs(A_cov).max() <= bound


@given(affine_problems())
def test_equals_the_naive_ambient_reference(problem):
    constraint, X, Y, X_test = problem
    signal = C(1.3) * RBF(0.9)
    gp = NonholonomicGPRegressor(
        signal + WhiteKernel(0.05, "fixed"),
        constraint=constraint,
        alpha=0.0,
        optimizer=None,
    ).fit(X, Y)
    mean_ref, cov_ref, lml_ref = naive_posterior(signal, constraint, X, Y, X_test, 0.05)
    mean, cov = gp.predict(X_test, return_cov=True)
    cov = sample_major(cov, mean)
    scale = max(np.abs(mean_ref).max(), 1.0)
    assert np.abs(mean - mean_ref).max() < 1e-8 * scale
    assert np.abs(cov - cov_ref).max() < 1e-8 * max(np.abs(cov_ref).max(), 1e-12)
    assert abs(gp.log_marginal_likelihood_value_ - lml_ref) < 1e-8 * max(abs(lml_ref), 1.0)


def test_far_from_data_the_prediction_is_the_particular_solution():
    def heading(X):  # planar velocity has unit component along the heading phi
        phi = X[:, 2]
        A = np.stack([np.cos(phi), np.sin(phi), 0 * phi], axis=1)[:, None, :]
        return A, np.ones((len(X), 1))

    rng = np.random.default_rng(0)
    X, Y = rng.uniform(-1, 1, size=(20, 3)), rng.normal(size=(20, 3))
    for estimator in (NonholonomicGPRegressor, SparseNonholonomicGPRegressor):
        gp = estimator(C(1.0) * RBF(0.3), constraint=heading, alpha=1e-2, optimizer=None).fit(X, Y)
        far = rng.uniform(50, 60, size=(5, 3))
        expected = np.stack([np.cos(far[:, 2]), np.sin(far[:, 2]), 0 * far[:, 2]], axis=1)
        np.testing.assert_allclose(gp.predict(far), expected, atol=1e-12)


class ConstantAffine:
    """A constant A (the Kronecker path) with b varying in q."""

    def __call__(self, X):
        A = np.tile(np.array([[1.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 2.0]]), (len(X), 1, 1))
        return A, np.column_stack([np.sin(X[:, 0]), np.cos(X[:, 1])])


def test_constant_matrix_with_varying_offset_uses_one_small_cholesky():
    rng = np.random.default_rng(0)
    X, Y, X_test = rng.normal(size=(12, 2)), rng.normal(size=(12, 4)), rng.normal(size=(5, 2))
    signal = C(1.0) * RBF(1.0)
    gp = NonholonomicGPRegressor(signal, constraint=ConstantAffine(), alpha=0.05, optimizer=None)
    gp.fit(X, Y)
    assert gp.L_.shape == (12, 12)
    mean_ref, cov_ref, lml_ref = naive_posterior(signal, ConstantAffine(), X, Y, X_test, 0.05)
    mean, cov = gp.predict(X_test, return_cov=True)
    cov = sample_major(cov, mean)
    np.testing.assert_allclose(mean, mean_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cov, cov_ref, rtol=1e-9, atol=1e-12)
    assert abs(gp.log_marginal_likelihood_value_ - lml_ref) < 1e-9 * abs(lml_ref)
    A, b = ConstantAffine()(X_test)
    assert affine_violation(A, b, gp.sample_y(X_test, 3)) < 1e-10


def test_fully_determined_fields_have_no_posterior_spread():
    """A(x) of full rank fixes f = A^{-1} b: zero std, zero covariance, exact samples."""

    def determined(X):
        c, s = np.cos(X[:, 0]), np.sin(X[:, 0])
        A = np.stack([np.stack([c, -s], 1), np.stack([s, c], 1)], 1)
        return A, np.ones((len(X), 2))

    rng = np.random.default_rng(0)
    X, Y, X_test = rng.normal(size=(8, 1)), rng.normal(size=(8, 2)), rng.normal(size=(3, 1))
    for estimator in (NonholonomicGPRegressor, SparseNonholonomicGPRegressor):
        gp = estimator(C(1.0) * RBF(1.0) + WhiteKernel(0.1), constraint=determined).fit(X, Y)
        A, b = determined(X_test)
        expected = np.linalg.solve(A, b[:, :, None])[:, :, 0]
        mean, cov = gp.predict(X_test, return_cov=True)
        cov = sample_major(cov, mean)
        np.testing.assert_allclose(mean, expected, atol=1e-12)
        np.testing.assert_array_equal(cov, 0)
        np.testing.assert_allclose(
            gp.sample_y(X_test, 2), np.repeat(expected[:, :, None], 2, 2), atol=1e-12
        )
