"""The sparse GP with an output covariance: K = P(q) k(q, q') W P(q'), W = L L^T.

With the inducing inputs at the training inputs Titsias' bound is the exact
log marginal likelihood, and the sparse posterior the exact one, up to the
jitter the bound adds to K_uu (1e-10 of its largest entry, eps below): both
differ from the exact GP's by O(N n eps / noise) in the bound and O(eps /
noise) in the posterior. So the exact estimator with the same W, itself
checked against the naive ambient formula (test_output_covariance.py), is the
reference here.
"""

import warnings

import numpy as np
import pytest
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from _reference import (
    central_differences,
    relative_error,
    rolling_disk_constraint,
    rolling_disk_field,
    violation,
)
from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor

NOISE = 0.1
KERNEL = C(1.0) * RBF([1.0] * 4) + WhiteKernel(NOISE)
# the jitter's effect, N n eps / noise with N n = 100, eps = 1e-10: 1e-7, with a margin
CLOSE = 1e-6
ADMISSIBLE = 1e-10


def problem(seed=3, N=25):
    """The rolling disk's field, its turn rate scaled down (admissible still), with noise."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2, 2, size=(N, 4))
    return X, rolling_disk_field(X) * [1.0, 1.0, 0.3, 1.0] + 0.1 * rng.normal(size=(N, 4))


def pair(structure, constraint, **params):
    """The exact GP and the sparse one with every training input inducing."""
    X, Y = problem()
    common = dict(constraint=constraint, output_covariance=structure, optimizer=None, **params)
    exact = NonholonomicGPRegressor(KERNEL, **common).fit(X, Y)
    sparse = SparseNonholonomicGPRegressor(KERNEL, inducing_points=X, **common).fit(X, Y)
    return X, exact, sparse


def random_w(n=4, seed=0):
    B = np.random.default_rng(seed).normal(size=(n, n))
    return B @ B.T + 0.1 * np.eye(n)


@pytest.mark.parametrize("structure", ["diagonal", "full", 2], ids=str)
@pytest.mark.parametrize("constraint", [rolling_disk_constraint, None], ids=["disk", "none"])
def test_the_bound_at_the_data_is_the_exact_likelihood_and_gradient(structure, constraint):
    _, exact, sparse = pair(structure, constraint)
    theta = exact._packing.vector()
    theta = theta + 0.3 * np.random.default_rng(1).normal(size=theta.size)
    value, gradient = exact.log_marginal_likelihood(theta, eval_gradient=True)
    bound, bound_gradient = sparse.log_marginal_likelihood(theta, eval_gradient=True)
    assert bound <= value + CLOSE  # a lower bound
    assert abs(bound - value) < CLOSE * max(1.0, abs(value))
    np.testing.assert_allclose(bound_gradient, gradient, atol=CLOSE * np.abs(gradient).max())


@pytest.mark.parametrize("structure", ["diagonal", "full", 1], ids=str)
def test_the_gradient_in_w_and_the_inducing_inputs_matches_finite_differences(structure):
    X, Y = problem()
    gp = SparseNonholonomicGPRegressor(
        KERNEL,
        constraint=rolling_disk_constraint,
        output_covariance=structure,
        n_inducing=8,
        optimize_inducing=True,
        optimizer=None,
        random_state=0,
    ).fit(X, Y)
    rng = np.random.default_rng(2)
    theta = gp._packing.vector()  # theta, W's parameters, then Z
    theta[: gp._packing.n_kernel] += 0.3 * rng.normal(size=gp._packing.n_kernel)
    _, gradient = gp.log_marginal_likelihood(theta, eval_gradient=True)
    numeric = central_differences(gp.log_marginal_likelihood, theta, 1e-6)
    # central differences: O(h^2) truncation and O(eps |bound| / h) rounding
    np.testing.assert_allclose(gradient, numeric, atol=1e-5 * np.abs(gradient).max())


@pytest.mark.parametrize("constraint", [rolling_disk_constraint, None], ids=["disk", "none"])
def test_the_posterior_with_a_w_is_the_exact_one_and_admissible(constraint):
    X_test = np.random.default_rng(5).uniform(-2, 2, size=(6, 4))
    _, exact, sparse = pair(random_w(), constraint)
    mean, cov = exact.predict(X_test, return_cov=True)
    sparse_mean, sparse_cov = sparse.predict(X_test, return_cov=True)
    assert relative_error(sparse_mean, mean) < CLOSE
    assert relative_error(sparse_cov, cov) < CLOSE
    _, std = exact.predict(X_test, return_std=True)
    _, sparse_std = sparse.predict(X_test, return_std=True)
    assert relative_error(sparse_std, std) < CLOSE
    if constraint is not None:
        A = constraint(X_test)
        assert violation(A, sparse_mean) < ADMISSIBLE
        n = sparse_mean.shape[1]
        assert violation(A, sparse_cov.reshape(len(X_test), n, -1)) < ADMISSIBLE
        assert violation(A, sparse.sample_y(X_test, 3, random_state=0)) < ADMISSIBLE
        path = sparse.sample_path(random_state=0)
        assert violation(A, path(X_test)) < ADMISSIBLE


def test_a_learned_w_is_fitted_described_and_grows_with_partial_fit():
    X, Y = problem(N=60)
    params = dict(
        constraint=rolling_disk_constraint,
        output_covariance="diagonal",
        n_inducing=20,
        random_state=0,
    )
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        gp = SparseNonholonomicGPRegressor(KERNEL, **params).fit(X, Y)
        start = SparseNonholonomicGPRegressor(KERNEL, **{**params, "optimizer": None}).fit(X, Y)
    assert not [w for w in record if "explains y as noise" in str(w.message)]
    # the optimiser starts at W = I and the initial kernel, and never ends below its start
    assert gp.log_marginal_likelihood_value_ >= start.log_marginal_likelihood_value_
    assert gp.kernel_.k2.noise_level < 0.1  # the data's noise is 0.1^2: a signal is learned
    scales = gp.hyperparameters_["output_scales"]
    assert scales.shape == (4,) and np.all(scales > 0)
    assert not np.allclose(scales, scales[0])
    # partial_fit at the learned hyperparameters equals a fit of all the samples there
    fixed = dict(
        params,
        optimizer=None,
        inducing_points=gp.inducing_points_,
        output_covariance=gp.output_covariance_,
    )
    online = SparseNonholonomicGPRegressor(gp.kernel_, **fixed)
    online.partial_fit(X[:40], Y[:40]).partial_fit(X[40:], Y[40:])
    refit = SparseNonholonomicGPRegressor(gp.kernel_, **fixed).fit(X, Y)
    X_test = np.random.default_rng(4).uniform(-2, 2, size=(5, 4))
    assert relative_error(online.predict(X_test), refit.predict(X_test)) < 1e-10


@pytest.mark.parametrize("structure", ["independent", ["full", "diagonal"]], ids=str)
def test_sums_of_kernels_are_the_exact_estimators_and_say_so(structure):
    X, Y = problem()
    gp = SparseNonholonomicGPRegressor(KERNEL, output_covariance=structure, n_inducing=5)
    with pytest.raises(ValueError, match="a sum of .* kernels.*NonholonomicGPRegressor"):
        gp.fit(X, Y)
    assert not hasattr(gp, "kernel_")


@pytest.mark.parametrize("structure", ["diagonal", "full"])
def test_a_w_on_dask_arrays_is_the_in_process_bound_and_gradient(structure):
    da = pytest.importorskip("dask.array")
    dask = pytest.importorskip("dask")
    X, Y = problem(N=150)
    params = dict(
        constraint=rolling_disk_constraint,
        output_covariance=structure,
        n_inducing=10,
        random_state=0,
        optimizer=None,
    )
    local = SparseNonholonomicGPRegressor(KERNEL, **params).fit(X, Y)
    with dask.config.set(scheduler="synchronous"):
        spread = SparseNonholonomicGPRegressor(KERNEL, **params).fit(
            da.from_array(X, chunks=(40, 4)), da.from_array(Y, chunks=(40, 4))
        )
        theta = local._packing.vector()
        theta = theta + 0.3 * np.random.default_rng(6).normal(size=theta.size)
        value, gradient = local.log_marginal_likelihood(theta, eval_gradient=True)
        spread_value, spread_gradient = spread.log_marginal_likelihood(theta, eval_gradient=True)
        X_test = X[:5]
        np.testing.assert_allclose(spread.predict(X_test), local.predict(X_test), rtol=1e-10)
    # sums in another order: rounding of the sums, as test_distributed's in-process checks
    assert spread_value == pytest.approx(value, rel=1e-12)
    np.testing.assert_allclose(spread_gradient, gradient, rtol=1e-9, atol=1e-9 * abs(value))
