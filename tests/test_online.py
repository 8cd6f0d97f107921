"""partial_fit of the exact GP: a block Cholesky update equals a fit on all the data.

The reference is ``fit`` on every sample at the same hyperparameters
(``optimizer=None``); the update never refactors. Both are backward stable
Cholesky factorisations of the same matrix, whose condition number is below
~1e4 here (noise variance 1e-2 against a unit signal), so the mean, std and
log marginal likelihood agree to far better than the 1e-10 relative asked.
"""

import functools
import pickle
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.base import BaseEstimator, clone
from sklearn.gaussian_process.kernels import RBF, DotProduct, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from test_constants import DiskRadius

from _reference import (
    AffineConstraint,
    MetricField,
    Nominal,
    SmoothConstraint,
    constant_constraint,
    relative_error,
    split,
    unicycle_constraint,
)
from sknhgp import NonholonomicGPRegressor
from sknhgp._gp._training import TrainingData
from sknhgp._linalg._factor import GrownFactor
from sknhgp._linalg._gram import DenseGram, KroneckerGram, RotatedKroneckerGram

EQUAL = 1e-10  # relative, max-norm: the brief's agreement with a fit on all the data
BATCHES = (0, 9, 13, 20)  # the first fit and two updates


def _unicycle_kernel():
    return C(1.0) * RBF([1.0, 1.0, 1.0]) + WhiteKernel(1e-2)


# name: (estimator parameters, n_features, n_outputs, structure of the fitted Gram)
CASES = {
    "unconstrained-1d": (dict(kernel=RBF() + WhiteKernel(1e-2)), 1, None, KroneckerGram),
    "unconstrained": (dict(kernel=RBF() + WhiteKernel(1e-2)), 2, 3, KroneckerGram),
    "constant-A": (
        dict(kernel=RBF() + WhiteKernel(1e-2), constraint=constant_constraint),
        2,
        4,
        KroneckerGram,
    ),
    "unicycle": (
        dict(kernel=_unicycle_kernel(), constraint=unicycle_constraint),
        3,
        3,
        DenseGram,
    ),
    "rank-changes": (
        dict(
            kernel=RBF() + WhiteKernel(1e-2),
            constraint=SmoothConstraint(3, 2, 4, 2, 2, drop=True),
        ),
        2,
        4,
        DenseGram,
    ),
    "affine-metric-prior-mean": (
        dict(
            kernel=RBF() + WhiteKernel(1e-2),
            constraint=AffineConstraint(SmoothConstraint(4, 2, 3, 1, 1), 3),
            metric=MetricField(5, 2, 3),
            prior_mean=Nominal(3),
        ),
        2,
        3,
        DenseGram,
    ),
    "learned-W": (
        dict(kernel=RBF() + WhiteKernel(1e-2), output_covariance="full"),
        2,
        3,
        RotatedKroneckerGram,
    ),
    "learned-W-constant-A": (
        dict(
            kernel=RBF() + WhiteKernel(1e-2),
            constraint=constant_constraint,
            output_covariance="full",
        ),
        2,
        4,
        RotatedKroneckerGram,
    ),
    "learned-W-unicycle": (
        dict(
            kernel=_unicycle_kernel(),
            constraint=unicycle_constraint,
            output_covariance="full",
        ),
        3,
        3,
        DenseGram,
    ),
    "lmc-unicycle": (
        dict(
            kernel=_unicycle_kernel(),
            constraint=unicycle_constraint,
            output_covariance=["full", "diagonal"],
        ),
        3,
        3,
        DenseGram,
    ),
}


def _data(n_features, n_outputs, n_samples=BATCHES[-1], seed=0, constraint=None):
    """Smooth targets plus noise of std 0.1, admissible for ``constraint`` but for the noise."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2, 2, size=(n_samples, n_features))
    shape = (n_samples,) if n_outputs is None else (n_samples, n_outputs)
    y = np.sin(X.sum(axis=1, keepdims=n_outputs is not None) + np.arange(n_outputs or 1)) + 0.5
    if constraint is not None:
        A, b = split(constraint(X))
        A_plus = np.linalg.pinv(A)
        y = y - np.einsum("ink,ikm,im->in", A_plus, A, y) + np.einsum("ink,ik->in", A_plus, b)
    return X, y.reshape(shape) + 0.1 * rng.normal(size=shape)


def _in_batches(gp, X, y):
    for start, stop in zip(BATCHES[:-1], BATCHES[1:]):
        gp.partial_fit(X[start:stop], y[start:stop])
    return gp


def _fixed(gp):
    """The fitted hyperparameters, held fixed: kernel_ and each term's W."""
    params = {"kernel": gp.kernel_, "optimizer": None}
    if gp.get_params()["output_covariance"] != "shared":
        W = gp.output_covariance_
        params["output_covariance"] = [W] if W.ndim == 2 else list(W)
        kernels = gp.kernels_
        if len(kernels) > 1:
            pytest.skip("an LMC's kernels are not all settable")  # see the LMC test below
    return params


def _assert_same_model(online, refit, X_test):
    mean, std = online.predict(X_test, return_std=True)
    mean_ref, std_ref = refit.predict(X_test, return_std=True)
    assert relative_error(mean, mean_ref) < EQUAL
    assert relative_error(std, std_ref) < EQUAL
    lml, lml_ref = online.log_marginal_likelihood_value_, refit.log_marginal_likelihood_value_
    assert abs(lml - lml_ref) < EQUAL * abs(lml_ref)

    # the model of log_marginal_likelihood(theta) has every sample too
    def at_fitted(gp):  # the kernels' and W's parameters
        return gp.log_marginal_likelihood(gp._packing.vector()[: gp._packing.n_kernel])

    assert abs(at_fitted(online) - at_fitted(refit)) < EQUAL * abs(lml_ref)
    np.testing.assert_array_equal(online.X_train_, refit.X_train_)
    np.testing.assert_array_equal(online.y_train_, refit.y_train_)


@pytest.mark.parametrize("name", CASES)
def test_partial_fit_in_batches_equals_fit_at_fixed_hyperparameters(name):
    params, d, n, structure = CASES[name]
    X, y = _data(d, n, constraint=params.get("constraint"))
    online = _in_batches(NonholonomicGPRegressor(**params, optimizer=None), X, y)
    refit = NonholonomicGPRegressor(**params, optimizer=None).fit(X, y)
    assert isinstance(online._posterior.latent.gram, structure)
    assert isinstance(refit._posterior.latent.gram, structure)
    _assert_same_model(online, refit, _data(d, n, 7, seed=1)[0])
    if structure is not RotatedKroneckerGram:
        assert online.L_.shape == refit.L_.shape
        np.testing.assert_allclose(online.alpha_, refit.alpha_, rtol=0, atol=1e-8)


@pytest.mark.parametrize("name", ["unicycle", "learned-W", "unconstrained"])
def test_partial_fit_after_an_optimised_first_fit_keeps_its_hyperparameters(name):
    params, d, n, _ = CASES[name]
    X, y = _data(d, n, constraint=params.get("constraint"))
    online = NonholonomicGPRegressor(**params).partial_fit(X[:12], y[:12])
    first = NonholonomicGPRegressor(**params).fit(X[:12], y[:12])
    np.testing.assert_array_equal(online.kernel_.theta, first.kernel_.theta)  # first call is fit
    online.partial_fit(X[12:], y[12:])
    np.testing.assert_array_equal(online.kernel_.theta, first.kernel_.theta)
    refit = NonholonomicGPRegressor(**{**params, **_fixed(first)}).fit(X, y)
    _assert_same_model(online, refit, _data(d, n, 7, seed=1)[0])


def test_partial_fit_of_an_lmc_equals_fit_with_its_terms_fixed():
    params, d, n, _ = CASES["lmc-unicycle"]
    X, y = _data(d, n, constraint=params.get("constraint"))
    online = _in_batches(NonholonomicGPRegressor(**params, optimizer=None), X, y)
    refit = NonholonomicGPRegressor(**params, optimizer=None).fit(X, y)
    _assert_same_model(online, refit, _data(d, n, 7, seed=1)[0])


def _fixed_normalisation(offset, scale):
    """TrainingData.normalised replaced by one that returns the given normalisation."""
    return lambda data, constraint, metric: replace(data, offset=offset, scale=scale)


@pytest.mark.parametrize("name", ["unconstrained-1d", "unconstrained", "unicycle", "learned-W"])
def test_normalisation_is_that_of_the_first_fit(name, monkeypatch):
    params, d, n, _ = CASES[name]
    X, y = _data(d, n, constraint=params.get("constraint"))
    online = _in_batches(NonholonomicGPRegressor(**params, optimizer=None, normalize_y=True), X, y)
    first = NonholonomicGPRegressor(**params, optimizer=None, normalize_y=True)
    first.fit(X[: BATCHES[1]], y[: BATCHES[1]])
    np.testing.assert_array_equal(online._y_train_mean, first._y_train_mean)
    np.testing.assert_array_equal(online._y_train_std, first._y_train_std)
    # a fit on all the data whose normalisation is the first batch's: the same model
    data = first._model.data
    monkeypatch.setattr(TrainingData, "normalised", _fixed_normalisation(data.offset, data.scale))
    refit = NonholonomicGPRegressor(**params, optimizer=None, normalize_y=True).fit(X, y)
    _assert_same_model(online, refit, _data(d, n, 7, seed=1)[0])
    # and not the model of a normalisation refitted on all the data
    monkeypatch.undo()
    renormalised = NonholonomicGPRegressor(**params, optimizer=None, normalize_y=True).fit(X, y)
    assert relative_error(online.predict(X), renormalised.predict(X)) > 1e-6


def test_refit_every_reoptimises_from_the_current_hyperparameters():
    params, d, n, _ = CASES["unicycle"]
    X, y = _data(d, n, 30, constraint=params.get("constraint"))
    gp = NonholonomicGPRegressor(**params, refit_every=10).partial_fit(X[:12], y[:12])
    theta_first = gp.kernel_.theta.copy()
    gp.partial_fit(X[12:18], y[12:18])  # 6 added: kept
    np.testing.assert_array_equal(gp.kernel_.theta, theta_first)
    gp.partial_fit(X[18:22], y[18:22])  # 10 added: re-optimised on all 22
    first = NonholonomicGPRegressor(**params).fit(X[:12], y[:12])
    warm = NonholonomicGPRegressor(**{**params, "kernel": first.kernel_}).fit(X[:22], y[:22])
    assert not np.allclose(gp.kernel_.theta, theta_first)
    np.testing.assert_allclose(gp.kernel_.theta, warm.kernel_.theta, rtol=0, atol=1e-8)
    _assert_same_model(gp, warm, X[22:])
    gp.partial_fit(X[22:30], y[22:30])  # 8 more: kept again
    np.testing.assert_array_equal(gp.kernel_.theta, warm.kernel_.theta)


def _snapshot(gp, X_test):
    L = gp.L_.copy()  # first: a grown model assembles (and keeps) L_ when it is read
    return dict(gp.__dict__), gp.predict(X_test, return_std=True), L


def _assert_unchanged(gp, snapshot, X_test):
    state, (mean, std), L = snapshot
    assert gp.__dict__.keys() == state.keys()
    assert all(gp.__dict__[key] is value for key, value in state.items())
    np.testing.assert_array_equal(gp.L_, L)
    new_mean, new_std = gp.predict(X_test, return_std=True)
    np.testing.assert_array_equal(new_mean, mean)
    np.testing.assert_array_equal(new_std, std)


class InterruptedPriorMean:
    """A zero prior mean that raises KeyboardInterrupt at a point with q_0 = 42."""

    def __call__(self, X):
        if np.any(X[:, 0] == 42.0):
            raise KeyboardInterrupt
        return np.zeros((X.shape[0], 3))


@pytest.mark.parametrize(
    "bad, error, match",
    [
        (lambda X, y: (X[:, :2], y), ValueError, "features"),
        (lambda X, y: (X, y[:, :2]), ValueError, "output"),
        (lambda X, y: (X, np.where(X > 0, np.nan, y)), ValueError, "NaN"),
        (lambda X, y: (X[:3], y[:4]), ValueError, "inconsistent"),
    ],
    ids=["features", "outputs", "nan", "lengths"],
)
def test_a_rejected_batch_leaves_the_model_as_it_was(bad, error, match):
    params, d, n, _ = CASES["unicycle"]
    X, y = _data(d, n, constraint=params.get("constraint"))
    gp = NonholonomicGPRegressor(**params, optimizer=None).partial_fit(X[:12], y[:12])
    snapshot = _snapshot(gp, X)
    with pytest.raises(error, match=match):
        gp.partial_fit(*bad(X[12:], y[12:]))
    _assert_unchanged(gp, snapshot, X)


def test_an_interrupt_in_a_callable_leaves_the_model_as_it_was():
    params, d, n, _ = CASES["unicycle"]
    X, y = _data(d, n, constraint=params.get("constraint"))
    gp = NonholonomicGPRegressor(**params, optimizer=None, prior_mean=InterruptedPriorMean())
    gp.partial_fit(X[:12], y[:12])
    snapshot = _snapshot(gp, X)
    X_bad = X[12:].copy()
    X_bad[-1, 0] = 42.0
    with pytest.raises(KeyboardInterrupt):
        gp.partial_fit(X_bad, y[12:])
    _assert_unchanged(gp, snapshot, X)


@pytest.mark.filterwarnings("ignore:divide by zero:RuntimeWarning")  # theta = log(sigma_0 = 0)
def test_a_gram_that_is_no_longer_positive_definite_leaves_the_model_as_it_was():
    # k(x, x') = x x' has rank one: the Schur complement of x = 2 after x = 1 is 4 - 2 * 2 = 0
    gp = NonholonomicGPRegressor(DotProduct(sigma_0=0.0), alpha=0.0, optimizer=None)
    gp.partial_fit([[1.0]], [1.0])
    snapshot = _snapshot(gp, np.array([[0.5]]))
    with pytest.raises(np.linalg.LinAlgError, match="not positive definite"):
        gp.partial_fit([[2.0]], [2.0])
    _assert_unchanged(gp, snapshot, np.array([[0.5]]))


def test_partial_fit_checks_feature_names():
    pandas = pytest.importorskip("pandas")
    X, y = _data(2, 3)
    frame = pandas.DataFrame(X, columns=["a", "b"])
    gp = NonholonomicGPRegressor(RBF() + WhiteKernel(1e-2), optimizer=None)
    gp.partial_fit(frame[:10], y[:10]).partial_fit(frame[10:], y[10:])
    np.testing.assert_array_equal(gp.feature_names_in_, ["a", "b"])
    with pytest.raises(ValueError, match="feature names"):
        gp.partial_fit(frame.rename(columns={"a": "c"}), y)


def test_partial_fit_returns_self_and_validates_refit_every():
    X, y = _data(1, None)
    gp = NonholonomicGPRegressor(RBF() + WhiteKernel(1e-2), optimizer=None)
    assert gp.partial_fit(X[:5], y[:5]) is gp
    assert gp.partial_fit(X[5:], y[5:]) is gp
    with pytest.raises(ValueError, match="refit_every"):
        clone(gp).set_params(refit_every=0).partial_fit(X, y)


def _sine_mean(X):
    return 0.1 * np.sin(X[:, :3])


@pytest.mark.parametrize(
    "change, error, match",
    [
        (dict(refit_every=0), ValueError, "refit_every"),
        (dict(refit_every=1, optimizer="bogus"), ValueError, "optimizer"),
        (dict(refit_every=1, verbose="loud"), ValueError, "verbose"),
        (dict(prior_mean=_sine_mean), ValueError, "prior_mean changed since the fit"),
        (dict(kernel=_unicycle_kernel() * 2.0), ValueError, "kernel changed"),
        (dict(constraint=None), ValueError, "constraint changed"),
        (dict(output_covariance="diagonal"), ValueError, "output_covariance changed"),
        (dict(normalize_y=True), ValueError, "normalize_y changed"),
    ],
    ids=lambda value: "-".join(value) if isinstance(value, dict) else None,
)
def test_parameters_set_after_the_fit_are_checked_by_partial_fit(change, error, match):
    """scikit-learn validates the parameters in a first call only: a later partial_fit
    checks them itself, and refuses a change to the model it would add samples to
    (the kept samples were fitted with the old one); the estimator stays as it was."""
    params, d, n, _ = CASES["unicycle"]
    X, y = _data(d, n, constraint=params.get("constraint"))
    gp = NonholonomicGPRegressor(**params, optimizer=None).fit(X[:12], y[:12])
    snapshot = _snapshot(gp.set_params(**change), X)
    with pytest.raises(error, match=match):
        gp.partial_fit(X[12:], y[12:])
    _assert_unchanged(gp, snapshot, X)


def test_partial_fit_takes_new_refit_settings_and_an_equal_kernel():
    """How later refits run may change between calls, and an equal copy of the
    kernel is no change; a kernel changed in place is one."""
    params, d, n, _ = CASES["unicycle"]
    X, y = _data(d, n, constraint=params.get("constraint"))
    gp = NonholonomicGPRegressor(**params, optimizer=None).fit(X[:12], y[:12])
    gp.set_params(kernel=clone(gp.kernel), refit_every=100, verbose=0, random_state=3)
    gp.partial_fit(X[12:20], y[12:20])
    _assert_same_model(gp, NonholonomicGPRegressor(**params, optimizer=None).fit(X[:20], y[:20]), X)
    gp.kernel.set_params(k2__noise_level=0.5)
    with pytest.raises(ValueError, match="kernel changed"):
        gp.partial_fit(X[20:], y[20:])


class _ScaledSine(BaseEstimator):
    """A prior mean with parameters, that a nested set_params reaches."""

    def __init__(self, gain=0.1):
        self.gain = gain

    def __call__(self, X):
        return self.gain * np.sin(X[:, :3])


def test_partial_fit_sees_a_nested_change_of_a_prior_mean_and_not_an_equal_one():
    params, d, n, _ = CASES["unicycle"]
    X, y = _data(d, n, constraint=params.get("constraint"))
    gp = NonholonomicGPRegressor(**params, prior_mean=_ScaledSine(), optimizer=None)
    gp.fit(X[:8], y[:8]).partial_fit(X[8:12], y[8:12])  # unchanged: accepted
    gp.set_params(prior_mean__gain=0.1).partial_fit(X[12:16], y[12:16])  # equal: accepted
    snapshot = _snapshot(gp.set_params(prior_mean__gain=5.0), X)
    with pytest.raises(ValueError, match="prior_mean changed since the fit"):
        gp.partial_fit(X[16:], y[16:])
    _assert_unchanged(gp, snapshot, X)


class _Offset:
    """A prior mean without parameters: compared by identity, as a function is."""

    def __call__(self, X):
        return np.zeros((len(X), 3))


def test_partial_fit_sees_arrays_and_lists_changed_in_place():
    """A fixed W, or a list of them, changed in place is a change of the model
    (get_params would report one W while the model used another); unchanged, and
    with a callable compared by identity, the samples are added."""
    params, d, n, _ = CASES["unicycle"]
    X, y = _data(d, n, constraint=params.get("constraint"))
    for covariance in (np.eye(3), [np.eye(3), np.diag([1.0, 2.0, 3.0])]):
        gp = NonholonomicGPRegressor(
            **params, output_covariance=covariance, prior_mean=_Offset(), optimizer=None
        )
        gp.fit(X[:8], y[:8]).partial_fit(X[8:12], y[8:12])  # unchanged: accepted
        W = covariance if isinstance(covariance, np.ndarray) else covariance[1]
        W[0, 0] = 5.0
        snapshot = _snapshot(gp, X)
        with pytest.raises(ValueError, match="output_covariance changed since the fit"):
            gp.partial_fit(X[12:], y[12:])
        _assert_unchanged(gp, snapshot, X)


def test_partial_fit_continues_a_model_fitted_with_fit():
    params, d, n, _ = CASES["unicycle"]
    X, y = _data(d, n, constraint=params.get("constraint"))
    fitted = NonholonomicGPRegressor(**params, optimizer=None).fit(X[:12], y[:12])
    fitted.partial_fit(X[12:], y[12:])
    refit = NonholonomicGPRegressor(**params, optimizer=None).fit(X, y)
    _assert_same_model(fitted, refit, X)


def test_a_kronecker_model_whose_new_frames_differ_becomes_dense():
    # A(q) = [sin phi, -cos phi, 0] is the same at one point; a second point turns it
    params, d, n, _ = CASES["unicycle"]
    X, y = _data(d, n, constraint=params.get("constraint"))
    online = NonholonomicGPRegressor(**params, optimizer=None).partial_fit(X[:1], y[:1])
    assert isinstance(online._posterior.latent.gram, KroneckerGram)
    online.partial_fit(X[1:], y[1:])
    assert isinstance(online._posterior.latent.gram, DenseGram)
    _assert_same_model(online, NonholonomicGPRegressor(**params, optimizer=None).fit(X, y), X)


def test_a_rotated_kronecker_model_whose_new_frames_differ_becomes_dense():
    params = dict(_fixed_unicycle_w(), constraint=unicycle_constraint, optimizer=None)
    X, y = _data(3, 3, constraint=unicycle_constraint)
    online = NonholonomicGPRegressor(**params).partial_fit(X[:1], y[:1])
    assert isinstance(online._posterior.latent.gram, RotatedKroneckerGram)
    online.partial_fit(X[1:], y[1:])
    assert isinstance(online._posterior.latent.gram, DenseGram)
    _assert_same_model(online, NonholonomicGPRegressor(**params).fit(X, y), X)


def _fixed_unicycle_w():
    W = np.array([[1.0, 0.3, 0.0], [0.3, 0.8, 0.1], [0.0, 0.1, 0.5]])
    return dict(kernel=_unicycle_kernel(), output_covariance=W)


@settings(max_examples=30)
@given(
    st.integers(1, 12),
    st.lists(st.integers(1, 5), min_size=1, max_size=8),
    st.integers(1, 3),
    st.integers(0, 2**32 - 1),
)
def test_grown_factor_is_the_cholesky_factor_of_the_grown_matrix(n0, blocks, k, seed):
    rng = np.random.default_rng(seed)
    n = n0 + sum(blocks)
    A = rng.normal(size=(n, n + 2))
    G = A @ A.T / n + 0.1 * np.eye(n)  # SPD, condition ~ 1e2
    z = rng.normal(size=(n, k))
    L_full = np.linalg.cholesky(G)
    factor = GrownFactor(np.linalg.cholesky(G[:n0, :n0]))
    solution = np.linalg.solve(G[:n0, :n0], z[:n0])
    start = n0
    for b in blocks:
        stop = start + b
        factor, solution = factor.append(
            G[:start, start:stop],
            G[start:stop, start:stop],
            np.linalg.cholesky,
            solution,
            z[start:stop],
        )
        start = stop
    np.testing.assert_allclose(factor.dense(), L_full, rtol=0, atol=1e-10)
    np.testing.assert_allclose(factor.diagonal(), np.diag(L_full), rtol=0, atol=1e-10)
    np.testing.assert_allclose(solution, np.linalg.solve(G, z), rtol=0, atol=1e-9)
    R = rng.normal(size=(n, 2))
    np.testing.assert_allclose(factor.whiten(R), np.linalg.solve(L_full, R), rtol=0, atol=1e-9)
    np.testing.assert_allclose(factor.unwhiten(R), np.linalg.solve(L_full.T, R), rtol=0, atol=1e-9)


def test_many_small_batches_merge_the_factor_and_still_equal_fit():
    params, d, n, _ = CASES["unicycle"]
    X, y = _data(d, n, 40, constraint=params.get("constraint"))
    online = NonholonomicGPRegressor(**params, optimizer=None).partial_fit(X[:8], y[:8])
    for i in range(8, 40):  # one sample at a time: the blocks are merged on the way
        online.partial_fit(X[i : i + 1], y[i : i + 1])
    refit = NonholonomicGPRegressor(**params, optimizer=None).fit(X, y)
    _assert_same_model(online, refit, _data(d, n, 7, seed=1)[0])
    np.testing.assert_allclose(online.L_, refit.L_, rtol=0, atol=1e-10)
    assert online.L_ is online.L_  # assembled once


def test_partial_fit_with_learned_constants_keeps_them():
    X, y = _data(4, 4, 24, constraint=DiskRadius(1.3))
    kernel = RBF([1.0] * 4) + WhiteKernel(1e-2)
    online = NonholonomicGPRegressor(kernel, constraint=DiskRadius()).partial_fit(X[:14], y[:14])
    radius = online.constraint_params_["constraint__radius"]
    assert abs(radius - 1.3) < 0.2  # learned, not the initial 1.0
    online.partial_fit(X[14:], y[14:])
    assert online.constraint_params_["constraint__radius"] == radius
    fixed = NonholonomicGPRegressor(online.kernel_, constraint=DiskRadius(radius), optimizer=None)
    refit = fixed.fit(X, y)
    mean, mean_ref = online.predict(X), refit.predict(X)
    assert relative_error(mean, mean_ref) < EQUAL
    assert abs(online.log_marginal_likelihood_value_ - refit.log_marginal_likelihood_value_) < (
        EQUAL * abs(refit.log_marginal_likelihood_value_)
    )


@pytest.mark.parametrize("name", ["unicycle", "unconstrained", "learned-W"])
def test_a_grown_model_samples_pickles_and_gives_the_covariance_of_a_fit(name):
    params, d, n, _ = CASES[name]
    X, y = _data(d, n, constraint=params.get("constraint"))
    online = _in_batches(NonholonomicGPRegressor(**params, optimizer=None), X, y)
    refit = NonholonomicGPRegressor(**params, optimizer=None).fit(X, y)
    X_test = _data(d, n, 5, seed=1)[0]
    cov = online.predict(X_test, return_cov=True)[1]
    assert relative_error(cov, refit.predict(X_test, return_cov=True)[1]) < EQUAL
    restored = pickle.loads(pickle.dumps(online))
    np.testing.assert_array_equal(restored.predict(X_test), online.predict(X_test))
    # a draw's square root of the covariance is not unique (its null space): no equality
    draws = online.sample_y(X_test, 3, random_state=0)
    assert draws.shape == refit.sample_y(X_test, 3, random_state=0).shape
    assert np.all(np.isfinite(draws))
    path = online.sample_path(random_state=0)
    assert np.all(np.isfinite(path(X_test)))


def test_a_fit_starts_partial_fits_count_again():
    """fit forgets the samples partial_fit added since the last optimisation: a
    refitted estimator re-optimises when a fresh one does (it did 30 samples early)."""
    params, d, n, _ = CASES["unicycle"]
    X, y = _data(d, n, constraint=params.get("constraint"))
    used = NonholonomicGPRegressor(**params, refit_every=15).fit(X[:5], y[:5])
    used.partial_fit(X[5:15], y[5:15])  # 10 counted
    used.fit(X[:10], y[:10])
    fresh = NonholonomicGPRegressor(**params, refit_every=15).fit(X[:10], y[:10])
    for gp in (used, fresh):
        gp.partial_fit(X[10:20], y[10:20])  # 10 < 15: no re-optimisation for either
    np.testing.assert_array_equal(used.kernel_.theta, fresh.kernel_.theta)
    np.testing.assert_array_equal(used.predict(X), fresh.predict(X))


class _Wrapped:
    """A callable with get_params (a Parametric) holding another callable."""

    def __init__(self, base):
        self.base = base

    def get_params(self, deep=True):
        return {"base": self.base}

    def __call__(self, X):
        return self.base(X)


class _Side:
    def __call__(self, X):
        return unicycle_constraint(X)


@pytest.mark.parametrize(
    "base", [functools.partial(unicycle_constraint), _Side()], ids=["partial", "instance"]
)
def test_partial_fit_right_after_fit_with_a_callable_holding_a_callable(base):
    """The settings' copy of such a constraint copies the callable inside: not == to
    the original, it was read as changed by set_params (outside probe 15a)."""
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, (40, 3))
    y = np.stack([np.cos(X[:, 2]), np.sin(X[:, 2]), 0.3 * X[:, 1]], 1)
    gp = NonholonomicGPRegressor(constraint=_Wrapped(base), optimizer=None, alpha=1e-2)
    gp.fit(X[:20], y[:20]).partial_fit(X[20:], y[20:])
    assert gp.X_train_.shape == (40, 3)


def test_a_batch_of_the_wrong_width_is_named_before_the_prior_mean_is_asked():
    """y that lost a column, with a prior_mean: the error blamed the prior_mean
    (evaluated at y's width first, "must return (20, 2); got (20, 3)")."""
    from sknhgp import SparseNonholonomicGPRegressor
    from sknhgp.systems import Unicycle

    system = Unicycle()
    X, y = system.training_data(random_state=0)
    for estimator in (NonholonomicGPRegressor, SparseNonholonomicGPRegressor):
        gp = estimator(
            C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-3),
            constraint=system.constraint,
            prior_mean=system.true_field,
            optimizer=None,
        ).fit(X[:40], y[:40])
        with pytest.raises(ValueError, match=r"y has 2 output\(s\) .* give partial_fit targets"):
            gp.partial_fit(X[40:60], y[40:60, :2])


def test_the_inducing_inputs_an_optimizer_returns_are_copied():
    """An optimizer that iterates in its own buffer and returns it: the fitted
    model kept that array as its inducing inputs, and the optimizer's next fit
    moved them (the first model's predictions by 1.2)."""
    from sknhgp import SparseNonholonomicGPRegressor
    from sknhgp.systems import Unicycle

    class Buffered:
        def __init__(self):
            self.x = None

        def __call__(self, objective, start, bounds):
            self.x = np.array(start) if self.x is None else self.x
            self.x[...] = start
            return self.x, objective(self.x, eval_gradient=False)

    system = Unicycle()
    X, y = system.training_data(random_state=0)
    optimizer = Buffered()
    common = dict(constraint=system.constraint, n_inducing=10, optimize_inducing=True)
    first = SparseNonholonomicGPRegressor(optimizer=optimizer, random_state=0, **common)
    first.fit(X[:60], y[:60])
    kept = first.inducing_points_.copy()
    SparseNonholonomicGPRegressor(optimizer=optimizer, random_state=1, **common).fit(X[60:], y[60:])
    np.testing.assert_array_equal(first.inducing_points_, kept)
