"""The sparse GP with an output covariance: K = P(q) k(q, q') W P(q'), W = L L^T.

With several terms, K = P(q) [sum_r k_r(q, q') W_r] P(q') (LMC, "independent"),
the inducing values are every term's h_r(Z), W_r = L_r L_r^T.

With the inducing inputs at the training inputs Titsias' bound is the exact
log marginal likelihood, and the sparse posterior the exact one, up to the
jitter the bound adds to K_uu (1e-10 of its largest entry, eps below): both
differ from the exact GP's by O(N n eps / noise) in the bound and O(eps /
noise) in the posterior where the data are spread (clustered data move a
query's cross-covariance by eps times its kriging weights, which can be large:
jitter_on_the_cross_covariance). So the exact estimator with the same W, itself
checked against the naive ambient formula (test_output_covariance.py), is the
reference here.
"""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from _reference import (
    central_differences,
    coregional_problems,
    fixed_terms,
    naive_coregional_posterior,
    relative_error,
    rolling_disk_constraint,
    rolling_disk_field,
    sample_major,
    violation,
)
from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor
from sknhgp.systems import Unicycle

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


def on_the_disk(structure, **params):
    """The sparse GP's parameters on the disk with an output covariance."""
    return dict(
        constraint=rolling_disk_constraint, output_covariance=structure, random_state=0, **params
    )


def random_w(n=4, seed=0):
    B = np.random.default_rng(seed).normal(size=(n, n))
    return B @ B.T + 0.1 * np.eye(n)


# sums of kernels: one per output, two learned terms, a fixed W beside a term of its own kernel
SUMS = ["independent", ["full", "diagonal"], [random_w(seed=1), (1, C(0.5) * RBF(2.0))]]


@pytest.mark.parametrize("structure", ["diagonal", "full", 2, *SUMS], ids=str)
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


@pytest.mark.parametrize("structure", ["diagonal", "full", 1, *SUMS[:2]], ids=str)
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


@pytest.mark.parametrize(
    "structure",
    [random_w(), *SUMS, "pooled"],
    ids=["fixed", "independent", "lmc", "mixed", "pooled"],
)
@pytest.mark.parametrize("constraint", [rolling_disk_constraint, None], ids=["disk", "none"])
def test_the_posterior_with_a_w_is_the_exact_one_and_admissible(structure, constraint):
    X_test = np.random.default_rng(5).uniform(-2, 2, size=(6, 4))
    _, exact, sparse = pair(structure, constraint)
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
    params = on_the_disk("diagonal", n_inducing=20)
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


def jitter_on_the_cross_covariance(terms, X, X_test):
    """max over the queries of sum_r eps_r |W_r| |(K_r + eps_r I)^{-1} k_r(X, x*)|:
    with Z = X and K_uu = K_r + eps_r I the sparse cross-covariance to x* is the
    exact one less eps_r k_r(x*, X) (K_r + eps_r I)^{-1} (times P W_r P)."""
    total = np.zeros(len(X_test))
    for k, W in terms:
        K = k(X)
        eps = 1e-10 * np.max(np.diag(K))  # for N <= 8 the first jitter always factors
        weights = np.linalg.solve(K + eps * np.eye(len(X)), k(X, X_test))
        total += eps * np.max(np.linalg.eigvalsh(W)) * np.linalg.norm(weights, axis=0)
    return total.max()


@settings(deadline=None, max_examples=25)
@given(coregional_problems())
def test_sums_of_terms_on_random_constraint_fields_are_the_formula_and_admissible(problem):
    """Inducing inputs at the data: the naive ambient posterior (to the jitter's
    effect); a few of them: every mean, sample, covariance and path admissible."""
    constraint, X, Y, X_test, terms, noise = problem
    kernel, spec = fixed_terms(terms, noise)
    common = dict(constraint=constraint, output_covariance=spec, optimizer=None, alpha=0.0)
    gp = SparseNonholonomicGPRegressor(kernel, inducing_points=X, **common).fit(X, Y)
    mean_ref, cov_ref, lml_ref = naive_coregional_posterior(terms, constraint, X, Y, X_test, noise)
    mean, cov = gp.predict(X_test, return_cov=True)
    mean = mean.reshape(mean_ref.shape)
    # the jitter 1e-10 max k_r(z, z) on each K_uu moves the Gram by 1e-10 of the
    # prior variance: the posterior by O(N n 1e-10 prior / noise) in units of y and prior
    prior = max(np.max(k.diag(X)) * np.max(np.linalg.eigvalsh(W)) for k, W in terms)
    close = 1e-9 * len(X) * Y.shape[1] * max(1.0, prior / noise)
    # and the cross-covariance to the queries by eps_r k_r(x*, Z) (K_r + eps_r)^{-1},
    # the noiseless kriging weights: large where the data cluster (K_r near singular)
    cross = jitter_on_the_cross_covariance(terms, X, X_test)
    mean_close = close * np.abs(Y).max() + 2 * cross * np.linalg.norm(Y) / noise
    assert np.abs(mean - mean_ref).max() < mean_close
    cov_close = close * prior + 4 * cross * np.sqrt(Y.size) * prior / noise
    assert np.abs(sample_major(cov, mean) - cov_ref).max() < cov_close
    lml = gp.log_marginal_likelihood_value_
    assert lml <= lml_ref + close * max(abs(lml_ref), 1.0)  # a lower bound
    assert abs(lml - lml_ref) < close * max(abs(lml_ref), 1.0)
    few = SparseNonholonomicGPRegressor(kernel, inducing_points=X[: max(1, len(X) // 2)], **common)
    few.fit(X, Y)
    A = constraint(X_test)
    mean, cov = few.predict(X_test, return_cov=True)
    n = mean.shape[1]
    assert violation(A, mean) < ADMISSIBLE
    assert violation(A, cov.reshape(len(X_test), n, len(X_test) * n)) < ADMISSIBLE
    assert violation(A, few.sample_y(X_test, 3, random_state=0)) < ADMISSIBLE
    path = few.sample_path(random_state=0)
    assert violation(A, path(X_test)) < ADMISSIBLE
    # a path's values carry a nugget of std 1e-5 of the largest prior std
    scale = max(np.max(k.diag(X_test)) * np.max(np.diag(W)) for k, W in terms)
    np.testing.assert_allclose(path(X_test[:1]), path(X_test)[:1], atol=1e-4 * np.sqrt(scale))


@pytest.mark.parametrize("structure", SUMS[:2], ids=["independent", "lmc"])
def test_a_sum_of_terms_is_learned_described_and_grows_with_partial_fit(structure):
    X, Y = problem(N=60)
    params = on_the_disk(structure, n_inducing=20)
    gp = SparseNonholonomicGPRegressor(KERNEL, **params).fit(X, Y)
    start = SparseNonholonomicGPRegressor(KERNEL, **{**params, "optimizer": None}).fit(X, Y)
    assert gp.log_marginal_likelihood_value_ > start.log_marginal_likelihood_value_
    assert len(gp.kernels_) == (4 if structure == "independent" else 2)
    assert gp.kernels_[0].k2.noise_level < 0.1  # the data's noise is 0.1^2: a signal is learned
    # every term's kernel moved from its start: each has hyperparameters of its own
    for fitted, initial in zip(gp.kernels_, start.kernels_):
        assert not np.allclose(fitted.theta, initial.theta)
    scales = gp.hyperparameters_["output_scales"]
    if structure == "independent":  # one scale per output, each its own
        assert scales.shape == (4,) and np.all(scales > 0) and np.ptp(np.log(scales)) > 1
    else:
        assert len(scales) == 2 and all(s.shape == (4,) for s in scales)
    # partial_fit at the learned hyperparameters equals a fit of all the samples there
    W, kernels = gp.output_covariance_, gp.kernels_
    fixed = dict(params, optimizer=None, inducing_points=gp.inducing_points_)
    fixed["output_covariance"] = [W[0], *zip(W[1:], kernels[1:])]  # the terms, fixed
    online = SparseNonholonomicGPRegressor(kernels[0], **fixed)
    online.partial_fit(X[:40], Y[:40]).partial_fit(X[40:], Y[40:])
    refit = SparseNonholonomicGPRegressor(kernels[0], **fixed).fit(X, Y)
    X_test = np.random.default_rng(4).uniform(-2, 2, size=(5, 4))
    assert relative_error(online.predict(X_test), refit.predict(X_test)) < 1e-10
    # the same model, its W's factored otherwise (eigenvectors for L): equal to rounding
    assert relative_error(refit.predict(X_test), gp.predict(X_test)) < 1e-8


@pytest.mark.parametrize("structure", ["diagonal", "full", "independent"])
def test_a_w_on_dask_arrays_is_the_in_process_bound_and_gradient(structure):
    da = pytest.importorskip("dask.array")
    dask = pytest.importorskip("dask")
    X, Y = problem(N=150)
    params = on_the_disk(structure, n_inducing=10, optimizer=None)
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


def test_a_list_of_terms_ends_no_lower_than_its_first_term_alone():
    """The unicycle's two-term fit [I, (rank 1, own kernel)] ended at a bound of
    -37.8, the noise 16x the first term's fit (159.3), which the model contains
    with its second term off: the optimiser also starts from the first term's
    optimum, the second term at 1e-2 of its start (W = 11^T for rank 1)."""
    system = Unicycle(n_train=60)
    X, Y = system.training_data(random_state=1)
    Y = Y + 0.05 * np.random.default_rng(0).normal(size=Y.shape)
    kernel = C(1.0) * RBF([1.0] * 3) + WhiteKernel(0.05)
    common = dict(constraint=system.constraint, n_inducing=15, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # length scales at their bounds
        one = SparseNonholonomicGPRegressor(kernel, output_covariance=np.eye(3), **common)
        one.fit(X, Y)
        terms = [np.eye(3), (1, C(0.5) * RBF(2.0))]
        two = SparseNonholonomicGPRegressor(kernel, output_covariance=terms, **common).fit(X, Y)
    # the start: the first term's optimum (the same run as ``one``'s), the second faint
    faint = [np.eye(3), (1e-2 * np.ones((3, 3)), C(0.5) * RBF(2.0))]
    start = SparseNonholonomicGPRegressor(
        one.kernel_,
        constraint=system.constraint,
        output_covariance=faint,
        optimizer=None,
        inducing_points=one.inducing_points_,
    ).fit(X, Y)
    assert start.log_marginal_likelihood_value_ > 150  # near the first term's 159
    # L-BFGS-B from there only climbs; ranked by the bound at the runs' ends
    assert two.log_marginal_likelihood_value_ >= start.log_marginal_likelihood_value_
    assert two.noise_variance_ < 2 * one.noise_variance_
