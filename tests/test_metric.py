"""Gauss' principle: the M-orthogonal projector P_M and the estimator that uses it."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.optimize import approx_fprime
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from _reference import (
    AffineConstraint,
    MetricField,
    Nominal,
    SmoothConstraint,
    constant_constraint,
    constraint_fields,
    naive_posterior,
    particular_solutions,
    projectors,
    sample_major,
)
from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor
from sknhgp._geometry._frames import Frames


@st.composite
def metric_problems(draw, affine=False):
    """A random constraint field (affine or not), metric field and data."""
    homogeneous, d = draw(constraint_fields())
    n = homogeneous.coefficients.shape[2]
    constraint = (
        AffineConstraint(homogeneous, n, seed=draw(st.integers(0, 99))) if affine else homogeneous
    )
    metric = MetricField(draw(st.integers(0, 2**32 - 1)), d, n)
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    N = draw(st.integers(2, 10))
    return (
        constraint,
        metric,
        rng.normal(size=(N, d)),
        rng.normal(size=(N, n)),
        rng.normal(size=(4, d)),
    )


@given(metric_problems(affine=True))
def test_projector_is_m_orthogonal_idempotent_and_annihilated_by_A(problem):
    constraint, metric, X, _, _ = problem
    (A, b), M = constraint(X), metric(X)
    basis = Frames.from_constraint(A, b, M)
    P = basis.projector()
    scale = 1 + np.abs(P).max()
    np.testing.assert_allclose(P @ P, P, atol=1e-10 * scale**2)  # idempotent
    assert np.abs(A @ P).max() <= 1e-10 * np.linalg.norm(A, axis=(1, 2)).max() * scale
    MP = M @ P  # M-orthogonal: <P u, (I - P) v>_M = 0, i.e. M P symmetric
    np.testing.assert_allclose(MP, MP.transpose(0, 2, 1), atol=1e-10 * np.abs(MP).max())
    np.testing.assert_allclose(P, projectors(A, M), atol=1e-8 * scale)
    np.testing.assert_allclose(
        basis.particular, particular_solutions(A, b, M), atol=1e-8 * (1 + np.abs(b).max())
    )
    # the range is still D_q: P_M P = P and P P_M = P_M
    P_euclid = projectors(A)
    np.testing.assert_allclose(P @ P_euclid, P_euclid, atol=1e-8 * scale)
    np.testing.assert_allclose(P_euclid @ P, P, atol=1e-8 * scale)


def test_projector_minimises_the_kinetic_metric():
    """P_M y is the point of D_q nearest to y in the M-norm (Gauss' principle)."""
    rng = np.random.default_rng(0)
    A = rng.normal(size=(1, 2, 5))
    M = MetricField(1, 1, 5)(np.zeros((1, 1)))
    y = rng.normal(size=5)
    P = Frames.from_constraint(A, None, M).projector()[0]
    U = np.linalg.svd(A[0])[2][2:].T  # basis of ker A
    best = U @ np.linalg.solve(U.T @ M[0] @ U, U.T @ M[0] @ y)  # argmin ||U c - y||_M
    np.testing.assert_allclose(P @ y, best, atol=1e-12)


@given(metric_problems(affine=True), st.booleans())
def test_equals_the_naive_ambient_reference(problem, with_mean):
    constraint, metric, X, Y, X_test = problem
    n = Y.shape[1]
    prior_mean = Nominal(n) if with_mean else None
    signal = C(1.3) * RBF(0.9)
    gp = NonholonomicGPRegressor(
        signal,
        constraint=constraint,
        metric=metric,
        prior_mean=prior_mean,
        alpha=0.05,
        optimizer=None,
    ).fit(X, Y)
    mean_ref, cov_ref, lml_ref = naive_posterior(
        signal, constraint, X, Y, X_test, 0.05, prior_mean, metric
    )
    mean, cov = gp.predict(X_test, return_cov=True)
    cov = sample_major(cov, mean)
    scale = 1 + np.abs(mean_ref).max()
    np.testing.assert_allclose(mean, mean_ref, atol=1e-8 * scale)
    np.testing.assert_allclose(cov, cov_ref, atol=1e-8 * (1 + np.abs(cov_ref).max()))
    std = gp.predict(X_test, return_std=True)[1]
    np.testing.assert_allclose(
        std**2, np.diag(cov_ref).reshape(-1, n), atol=1e-8 * (1 + np.abs(cov_ref).max())
    )
    np.testing.assert_allclose(gp.log_marginal_likelihood_value_, lml_ref, rtol=1e-8, atol=1e-8)


@given(metric_problems(affine=True))
def test_mean_samples_and_covariance_are_admissible(problem):
    constraint, metric, X, Y, X_test = problem
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF(1.0), constraint=constraint, metric=metric, alpha=0.05
    ).fit(X, Y)
    A, b = constraint(X_test)
    mean, cov = gp.predict(X_test, return_cov=True)
    cov = sample_major(cov, mean)
    size = np.linalg.norm(A, axis=(1, 2)).max()
    assert np.abs(np.einsum("ikn,in->ik", A, mean) - b).max() <= 1e-10 * size * np.abs(mean).max()
    samples = gp.sample_y(X_test, 4, random_state=0)
    residual = np.einsum("ikn,ins->iks", A, samples) - b[..., None]
    assert np.abs(residual).max() <= 1e-10 * size * np.abs(samples).max()
    N, n = mean.shape
    A_cov = np.einsum("ikn,injm->ikjm", A, cov.reshape(N, n, N, n))
    assert np.abs(A_cov).max() <= 1e-10 * size * max(np.abs(cov).max(), 1e-300)


def _data(n_samples=40, seed=0):
    rng = np.random.default_rng(seed)
    constraint = SmoothConstraint(3, 2, 4, 2, 2)
    metric = MetricField(4, 2, 4)
    X = rng.normal(size=(n_samples, 2))
    Y = np.sin(X @ rng.normal(size=(2, 4))) + 0.05 * rng.normal(size=(n_samples, 4))
    return constraint, metric, X, Y


@pytest.mark.parametrize("estimator", ["exact", "sparse"])
def test_likelihood_gradient_matches_finite_differences(estimator):
    constraint, metric, X, Y = _data()
    kernel = C(1.0) * RBF([1.0, 1.5]) + WhiteKernel(0.01)
    if estimator == "exact":
        gp = NonholonomicGPRegressor(kernel, constraint=constraint, metric=metric, optimizer=None)
    else:
        gp = SparseNonholonomicGPRegressor(
            kernel,
            constraint=constraint,
            metric=metric,
            n_inducing=15,
            optimizer=None,
            random_state=0,
        )
    gp.fit(X, Y)
    theta = gp.kernel_.theta + 0.1
    _, gradient = gp.log_marginal_likelihood(theta, eval_gradient=True)
    numeric = approx_fprime(theta, gp.log_marginal_likelihood, 1e-6)
    np.testing.assert_allclose(gradient, numeric, rtol=1e-5, atol=1e-5)


def test_sparse_with_all_points_inducing_is_exact():
    constraint, metric, X, Y = _data(25)
    kernel = C(1.0) * RBF([1.0, 1.5]) + WhiteKernel(0.01)
    settings = {"constraint": constraint, "metric": metric, "optimizer": None}
    exact = NonholonomicGPRegressor(kernel, **settings).fit(X, Y)
    sparse = SparseNonholonomicGPRegressor(kernel, inducing_points=X, **settings).fit(X, Y)
    np.testing.assert_allclose(
        sparse.log_marginal_likelihood_value_, exact.log_marginal_likelihood_value_, rtol=1e-6
    )
    X_test = X[:5] + 0.1
    np.testing.assert_allclose(sparse.predict(X_test), exact.predict(X_test), atol=1e-6)
    np.testing.assert_allclose(
        sparse.predict(X_test, return_std=True)[1],
        exact.predict(X_test, return_std=True)[1],
        atol=1e-5,
    )


def test_only_the_direction_of_the_metric_matters():
    constraint, metric, X, Y = _data()
    kernel = C(1.0) * RBF([1.0, 1.5]) + WhiteKernel(0.01)
    fits = [
        NonholonomicGPRegressor(kernel, constraint=constraint, metric=m, optimizer=None).fit(X, Y)
        for m in (metric, lambda X: 7.0 * metric(X))
    ]
    np.testing.assert_allclose(fits[0].predict(X), fits[1].predict(X), atol=1e-10)
    # the identity metric is the Euclidean projector
    euclid = NonholonomicGPRegressor(kernel, constraint=constraint, optimizer=None).fit(X, Y)
    identity = NonholonomicGPRegressor(
        kernel,
        constraint=constraint,
        optimizer=None,
        metric=lambda X: np.broadcast_to(2 * np.eye(4), (len(X), 4, 4)),
    ).fit(X, Y)
    np.testing.assert_allclose(identity.predict(X), euclid.predict(X), atol=1e-10)
    assert not np.allclose(fits[0].predict(X), euclid.predict(X), atol=1e-3)


def test_constant_metric_and_constraint():
    """One frame and one coupling for all points (the shared path), against the reference."""
    rng = np.random.default_rng(1)
    M = MetricField(0, 1, 4)(np.zeros((1, 1)))[0]
    metric = lambda X: np.broadcast_to(M, (len(X), 4, 4))
    X, Y, X_test = rng.normal(size=(12, 2)), rng.normal(size=(12, 4)), rng.normal(size=(3, 2))
    signal = C(1.0) * RBF(1.0)
    gp = NonholonomicGPRegressor(
        signal, constraint=constant_constraint, metric=metric, alpha=0.1, optimizer=None
    ).fit(X, Y)
    basis = gp._model.training.frames
    assert basis.shared and not basis.kronecker
    mean_ref, cov_ref, lml_ref = naive_posterior(
        signal, constant_constraint, X, Y, X_test, 0.1, metric=metric
    )
    mean, cov = gp.predict(X_test, return_cov=True)
    cov = sample_major(cov, mean)
    np.testing.assert_allclose(mean, mean_ref, atol=1e-10)
    np.testing.assert_allclose(cov, cov_ref, atol=1e-10)
    np.testing.assert_allclose(gp.log_marginal_likelihood_value_, lml_ref, rtol=1e-10)


def _bad_metrics():
    good = MetricField(0, 2, 4)
    nan = lambda X: np.where(np.arange(len(X))[:, None, None] == 1, np.nan, good(X))
    return {
        "shape": (lambda X: good(X)[:, :3, :3], "shape"),
        "asymmetric": (lambda X: good(X) + np.triu(np.ones((4, 4)), 1), "symmetric"),
        "indefinite": (lambda X: good(X) - 100 * np.eye(4), "positive definite"),
        "nan": (nan, "NaN"),
        "raises": (lambda X: 1 / 0, "ZeroDivisionError"),
    }


@pytest.mark.parametrize("case", sorted(_bad_metrics()))
def test_bad_metric_is_a_clear_error(case):
    constraint, _, X, Y = _data(10)
    metric, message = _bad_metrics()[case]
    gp = NonholonomicGPRegressor(constraint=constraint, metric=metric)
    with pytest.raises(ValueError, match=f"metric.*{message}|{message}.*metric"):
        gp.fit(X, Y)


def test_a_diagonal_metric_keeps_its_heavy_output_and_survives_clone_and_pickle():
    """P_M = I - M^-1 A^T (A M^-1 A^T)^-1 A: an output of large weight keeps its
    latent value, the others take the correction (the sleigh's A couples all three)."""
    import pickle

    from sklearn.base import clone

    from sknhgp.constraints import DiagonalMetric
    from sknhgp.systems import ChaplyginSleigh

    sleigh = ChaplyginSleigh()
    X = np.random.default_rng(0).normal(size=(5, 3))
    metric = DiagonalMetric([1.0, 1.0, 1e6])
    A, M = sleigh.constraint(X), metric(X)
    P = Frames.from_constraint(A, None, M).projector()
    M_inv = np.linalg.inv(M)
    inner = np.linalg.inv(A @ M_inv @ A.transpose(0, 2, 1))
    reference = np.eye(3) - M_inv @ A.transpose(0, 2, 1) @ inner @ A
    np.testing.assert_allclose(P, reference, atol=1e-12)
    np.testing.assert_allclose(P[:, 2], [[0.0, 0.0, 1.0]] * 5, atol=1e-5)  # theta' kept
    for copy in (clone(metric), pickle.loads(pickle.dumps(metric))):
        np.testing.assert_array_equal(copy(X), M)
    with pytest.raises(ValueError, match="weights must be positive finite numbers"):
        DiagonalMetric([1.0, -1.0, 1.0])(X)
