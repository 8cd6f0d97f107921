"""partial_fit of the sparse GP: the new rows' sums added to the bound's equal a fit
on all the data.

The reference is ``fit`` on every sample at the same hyperparameters
(``optimizer=None``, the online model's kernel) and inducing inputs
(``inducing_points=inducing_points_``). Both factor the same (M_u n)^2 matrix
Sigma_w = I + sum_i D_i (a_i a_i^T) (x) P_i, summed in another order, so the
mean, std and bound agree to rounding, far below the 1e-10 relative asked.
"""

import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.base import clone
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from test_online import CASES, _data, _fixed_normalisation

from _reference import relative_error, rolling_disk_constraint, unicycle_constraint
from sknhgp import SparseNonholonomicGPRegressor
from sknhgp._gp._sparse._online import Batches, GrownSparseModel
from sknhgp._gp._training import TrainingData

EQUAL = 1e-10  # relative, max-norm: the brief's agreement with a fit on all the data
N_SAMPLES = 60
BATCHES = (0, 25, 38, 60)  # the first fit (which places the inducing inputs) and two updates
SPARSE = dict(n_inducing=12, random_state=0)


def _disk_case():
    return (
        dict(kernel=RBF([1.0] * 4) + WhiteKernel(1e-2), constraint=rolling_disk_constraint),
        4,
        4,
    )


# The exact estimator's cases that the sparse one takes (W = I), and the rolling
# disk, whose P(q) has five independent functions
NAMES = ["unconstrained-1d", "unconstrained", "constant-A", "unicycle", "rank-changes"]
NAMES += ["affine-metric-prior-mean", "rolling-disk"]


def _case(name):
    if name == "rolling-disk":
        return _disk_case()
    params, d, n, _ = CASES[name]
    return params, d, n


def _problem(name, n_samples=N_SAMPLES):
    params, d, n = _case(name)
    X, y = _data(d, n, n_samples, constraint=params.get("constraint"))
    return params, X, y, _data(d, n, 7, seed=1)[0]


def _in_batches(gp, X, y, batches=BATCHES):
    for start, stop in zip(batches[:-1], batches[1:]):
        gp.partial_fit(X[start:stop], y[start:stop])
    return gp


def _reference(online, params, **extra):
    """The sparse GP of ``online``'s hyperparameters and inducing inputs, unfitted."""
    fixed = {
        "kernel": online.kernel_,
        "optimizer": None,
        "inducing_points": online.inducing_points_,
    }
    return SparseNonholonomicGPRegressor(**{**params, **SPARSE, **extra, **fixed})


def _errors(online, refit, X_test):
    """Relative differences of the mean, std, bound, and the bound and its
    gradient at other hyperparameters (the model of every sample)."""
    mean, std = online.predict(X_test, return_std=True)
    mean_ref, std_ref = refit.predict(X_test, return_std=True)
    bound, bound_ref = online.log_marginal_likelihood_value_, refit.log_marginal_likelihood_value_
    theta = refit.kernel_.theta + 0.1
    other, gradient = online.log_marginal_likelihood(theta, eval_gradient=True)
    other_ref, gradient_ref = refit.log_marginal_likelihood(theta, eval_gradient=True)
    return {
        "mean": relative_error(mean, mean_ref),
        "std": relative_error(std, std_ref),
        "bound": abs(bound - bound_ref) / abs(bound_ref),
        "bound elsewhere": abs(other - other_ref) / abs(other_ref),
        "gradient elsewhere": relative_error(gradient, gradient_ref),
    }


def _assert_same_model(online, refit, X_test):
    errors = _errors(online, refit, X_test)
    assert max(errors.values()) < EQUAL, errors
    np.testing.assert_array_equal(online.inducing_points_, refit.inducing_points_)
    np.testing.assert_array_equal(online.X_train_, refit.X_train_)
    np.testing.assert_array_equal(online.y_train_, refit.y_train_)


@pytest.mark.parametrize("name", NAMES)
def test_partial_fit_in_batches_equals_fit_at_fixed_hyperparameters(name):
    params, X, y, X_test = _problem(name)
    online = _in_batches(SparseNonholonomicGPRegressor(**params, **SPARSE, optimizer=None), X, y)
    first = SparseNonholonomicGPRegressor(**params, **SPARSE, optimizer=None)
    first.fit(X[: BATCHES[1]], y[: BATCHES[1]])
    np.testing.assert_array_equal(online.inducing_points_, first.inducing_points_)  # kept
    _assert_same_model(online, _reference(online, params).fit(X, y), X_test)


@pytest.mark.parametrize("name", ["unicycle", "unconstrained", "rolling-disk"])
def test_partial_fit_after_an_optimised_first_fit_keeps_its_hyperparameters(name):
    params, X, y, X_test = _problem(name)
    online = SparseNonholonomicGPRegressor(**params, **SPARSE).partial_fit(X[:30], y[:30])
    first = SparseNonholonomicGPRegressor(**params, **SPARSE).fit(X[:30], y[:30])
    np.testing.assert_array_equal(online.kernel_.theta, first.kernel_.theta)  # first call is fit
    online.partial_fit(X[30:], y[30:])
    np.testing.assert_array_equal(online.kernel_.theta, first.kernel_.theta)
    _assert_same_model(online, _reference(first, params).fit(X, y), X_test)


# the initial noise 1e-2 is in normalised units, 1/3 of the data's: the fit warns so
_UNDER_ESTIMATED_NOISE = "ignore:The part of y outside D_q:UserWarning"


@pytest.mark.filterwarnings(_UNDER_ESTIMATED_NOISE)
@pytest.mark.parametrize("name", ["unconstrained-1d", "unconstrained", "unicycle", "rolling-disk"])
def test_normalisation_is_that_of_the_first_fit(name, monkeypatch):
    params, X, y, X_test = _problem(name)
    settings = dict(**params, **SPARSE, optimizer=None, normalize_y=True)
    online = _in_batches(SparseNonholonomicGPRegressor(**settings), X, y)
    first = SparseNonholonomicGPRegressor(**settings).fit(X[: BATCHES[1]], y[: BATCHES[1]])
    np.testing.assert_array_equal(online._y_train_mean, first._y_train_mean)
    np.testing.assert_array_equal(online._y_train_std, first._y_train_std)
    # a fit on all the data whose normalisation is the first batch's: the same model
    data = first._model.data
    monkeypatch.setattr(TrainingData, "normalised", _fixed_normalisation(data.offset, data.scale))
    refit = _reference(online, params, normalize_y=True).fit(X, y)
    _assert_same_model(online, refit, X_test)
    # and not the model of a normalisation refitted on all the data
    monkeypatch.undo()
    renormalised = _reference(online, params, normalize_y=True).fit(X, y)
    assert relative_error(online.predict(X), renormalised.predict(X)) > 1e-6


@pytest.mark.filterwarnings(_UNDER_ESTIMATED_NOISE)
@settings(max_examples=15)
@given(
    st.sampled_from(["unconstrained", "unicycle", "rank-changes", "rolling-disk"]),
    st.lists(st.integers(1, 15), min_size=1, max_size=6),
    st.integers(13, 30),
    st.booleans(),
)
def test_any_split_into_batches_gives_the_model_of_fit(name, sizes, n_first, normalize):
    params, X, y, X_test = _problem(name)
    stops = np.minimum(n_first + np.cumsum([0, *sizes]), N_SAMPLES)
    batches = tuple(dict.fromkeys([0, *stops.tolist()]))  # the first fit, then the updates
    settings = dict(**params, **SPARSE, optimizer=None, normalize_y=normalize)
    online = _in_batches(SparseNonholonomicGPRegressor(**settings), X, y, batches)
    n = batches[-1]
    if normalize:  # the first batch's normalisation: the reference sees all n samples
        first = SparseNonholonomicGPRegressor(**settings).fit(X[: batches[1]], y[: batches[1]])
        data = first._model.data
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(TrainingData, "normalised", _fixed_normalisation(data.offset, data.scale))
            refit = _reference(online, params, normalize_y=True).fit(X[:n], y[:n])
            errors = _errors(online, refit, X_test)
    else:
        refit = _reference(online, params).fit(X[:n], y[:n])
        errors = _errors(online, refit, X_test)
    assert max(errors.values()) < EQUAL, errors


def test_refit_every_reoptimises_from_the_current_hyperparameters():
    params, X, y, X_test = _problem("unicycle")
    gp = SparseNonholonomicGPRegressor(**params, **SPARSE, refit_every=10)
    gp.partial_fit(X[:30], y[:30])
    theta_first = gp.kernel_.theta.copy()
    gp.partial_fit(X[30:36], y[30:36])  # 6 added: kept
    np.testing.assert_array_equal(gp.kernel_.theta, theta_first)
    gp.partial_fit(X[36:40], y[36:40])  # 10 added: re-optimised on all 40
    first = SparseNonholonomicGPRegressor(**params, **SPARSE).fit(X[:30], y[:30])
    # a fit from the current hyperparameters alone (no exact start), as a refit is
    warm = SparseNonholonomicGPRegressor(
        **{**params, **SPARSE, "kernel": first.kernel_, "inducing_points": first.inducing_points_},
        exact_start=0,
    ).fit(X[:40], y[:40])
    assert not np.allclose(gp.kernel_.theta, theta_first)
    np.testing.assert_allclose(gp.kernel_.theta, warm.kernel_.theta, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(gp.X_train_, X[:40])
    assert "X_train_" in gp.__dict__  # a refit joins the samples
    gp.partial_fit(X[40:48], y[40:48])  # 8 more: kept again
    np.testing.assert_array_equal(gp.kernel_.theta, warm.kernel_.theta)
    _assert_same_model(gp, _reference(warm, params).fit(X[:48], y[:48]), X_test)


@pytest.mark.parametrize("first, later", [(False, True), (True, False)])
def test_a_refit_optimises_the_inducing_inputs_as_set_now(first, later):
    """optimize_inducing may change between partial_fit calls (the docstring says
    so): the refit followed the first fit's setting (outside probe 14a)."""
    params, X, y, _ = _problem("unicycle")
    sizes = []

    def counting(obj_func, initial_theta, bounds):
        sizes.append(len(initial_theta))
        return initial_theta, None

    settings = dict(**params, **SPARSE, refit_every=10, exact_start=0, optimizer=counting)
    gp = SparseNonholonomicGPRegressor(**settings, optimize_inducing=first).fit(X[:30], y[:30])
    fresh = SparseNonholonomicGPRegressor(**settings, optimize_inducing=later)
    fresh.fit(X[:30], y[:30])
    sizes.clear()
    gp.set_params(optimize_inducing=later).partial_fit(X[30:40], y[30:40])
    expected = len(fresh._packing.vector())  # a fit's parameters, with the setting now
    assert sizes == [expected]
    assert (expected > len(gp.kernel_.theta)) == later


def test_a_refit_starts_from_the_fitted_optimum_alone(capsys):
    """refit_every re-optimises from the current hyperparameters: no exact start
    (an exact fit of a subset at every refit; outside review)."""
    params, X, y, _ = _problem("unicycle")
    gp = SparseNonholonomicGPRegressor(**params, **SPARSE, refit_every=10, verbose=1)
    gp.partial_fit(X[:30], y[:30])
    assert "the exact GP on" in capsys.readouterr().out  # the first fit's
    gp.partial_fit(X[30:40], y[30:40])  # a refit
    printed = capsys.readouterr().out
    assert "optimiser run 1/1 (from the initial hyperparameters)" in printed
    assert "exact GP" not in printed


class RowCounting:
    """unicycle_constraint, recording how many rows each call sees (in a class
    attribute: the estimator may copy it)."""

    calls: list = []

    def __call__(self, X):
        RowCounting.calls.append(len(X))
        return unicycle_constraint(X)


def test_an_update_reads_only_the_new_rows_and_copies_nothing_of_size_n():
    params, X, y, _ = _problem("unicycle")
    gp = SparseNonholonomicGPRegressor(
        params["kernel"], constraint=RowCounting(), **SPARSE, optimizer=None
    ).fit(X[:50], y[:50])
    X_fit = gp.X_train_
    RowCounting.calls.clear()
    gp.partial_fit(X[50:55], y[50:55]).partial_fit(X[55:], y[55:])
    assert RowCounting.calls and max(RowCounting.calls) <= 5  # frames of the new rows alone
    assert "X_train_" not in gp.__dict__ and "y_train_" not in gp.__dict__
    assert list(gp._model.batches)[0][0] is X_fit  # the fit's samples, not copied
    np.testing.assert_array_equal(gp.X_train_, X)  # joined when read
    assert gp.X_train_ is gp.X_train_


def test_many_batches_pickle_flat_and_join_once():
    params, X, y, X_test = _problem("unconstrained")
    gp = SparseNonholonomicGPRegressor(**params, **SPARSE, optimizer=None).fit(X[:20], y[:20])
    for i in range(20, N_SAMPLES):  # one sample at a time
        gp.partial_fit(X[i : i + 1], y[i : i + 1])
    deep = Batches(0)
    for i in range(1, 5000):  # deeper than pickle's recursion limit
        deep = deep.appended(i)
    assert list(pickle.loads(pickle.dumps(deep))) == list(range(5000))
    restored = pickle.loads(pickle.dumps(gp))
    np.testing.assert_array_equal(restored.predict(X_test), gp.predict(X_test))
    np.testing.assert_array_equal(restored.y_train_, y)
    assert gp.X_train_.shape == X.shape  # joined: the next update starts from them
    gp.partial_fit(X[:3], y[:3])
    assert len(list(gp._model.batches)) == 2
    np.testing.assert_array_equal(gp.X_train_, np.vstack([X, X[:3]]))
    _assert_same_model(
        gp, _reference(gp, params).fit(np.vstack([X, X[:3]]), np.vstack([y, y[:3]])), X_test
    )


def _snapshot(gp, X_test):
    at, sums = gp._bound_sums
    return dict(gp.__dict__), gp.predict(X_test, return_std=True), sums.sigma.copy()


def _assert_unchanged(gp, snapshot, X_test):
    state, (mean, std), sigma = snapshot
    assert gp.__dict__.keys() == state.keys()
    assert all(gp.__dict__[key] is value for key, value in state.items())
    np.testing.assert_array_equal(gp._bound_sums[1].sigma, sigma)  # not added to in place
    new_mean, new_std = gp.predict(X_test, return_std=True)
    np.testing.assert_array_equal(new_mean, mean)
    np.testing.assert_array_equal(new_std, std)


class FailingAt42:
    """unicycle_constraint, raising ``error`` at a point with q_0 = 42, or
    returning NaN there with ``error=None``."""

    def __init__(self, error=None):
        self.error = error

    def __call__(self, X):
        A = unicycle_constraint(X)
        marked = X[:, 0] == 42.0
        if np.any(marked) and self.error is not None:
            raise self.error
        A[marked] = np.nan
        return A


def _marked(X):
    X = X.copy()
    X[-1, 0] = 42.0
    return X


@pytest.mark.parametrize(
    "bad, failure, error, match",
    [
        (lambda X, y: (X[:, :2], y), None, ValueError, "features"),
        (lambda X, y: (X, y[:, :2]), None, ValueError, "output"),
        (lambda X, y: (X, y[:, 0]), None, ValueError, "output"),
        (lambda X, y: (X, np.where(X > 0, np.nan, y)), None, ValueError, "NaN"),
        (lambda X, y: (X[:3], y[:4]), None, ValueError, "inconsistent"),
        (lambda X, y: (_marked(X), y), None, ValueError, "NaN"),
        (lambda X, y: (_marked(X), y), KeyboardInterrupt(), KeyboardInterrupt, None),
        (lambda X, y: (_marked(X), y), RuntimeError("broke"), ValueError, "raised RuntimeError"),
    ],
    ids=["features", "outputs", "1-d", "nan", "lengths", "nan-A", "interrupt", "raising"],
)
def test_a_rejected_batch_leaves_the_model_as_it_was(bad, failure, error, match):
    params, X, y, X_test = _problem("unicycle")
    constraint = FailingAt42(failure)
    gp = SparseNonholonomicGPRegressor(
        params["kernel"], constraint=constraint, **SPARSE, optimizer=None
    ).partial_fit(X[:30], y[:30])
    gp.partial_fit(X[30:40], y[30:40])  # a grown model
    snapshot = _snapshot(gp, X_test)
    with pytest.raises(error, match=match):
        gp.partial_fit(*bad(X[40:], y[40:]))
    _assert_unchanged(gp, snapshot, X_test)
    gp.partial_fit(X[40:], y[40:])  # and it still takes good data
    refit = _reference(gp, {**params, "constraint": constraint}).fit(X, y)
    _assert_same_model(gp, refit, X_test)


def test_a_batch_that_only_noise_could_explain_without_noise_is_rejected():
    # alpha=0 and no WhiteKernel: the fit's noise is alpha's; a batch with alpha=0
    # whose y leaves D_q has nothing to explain that part
    params, X, y, X_test = _problem("unicycle")
    gp = SparseNonholonomicGPRegressor(RBF([1.0] * 3), constraint=unicycle_constraint, **SPARSE)
    gp.set_params(optimizer=None, alpha=1e-2).partial_fit(X[:30], y[:30])
    gp.set_params(alpha=0.0)
    snapshot = _snapshot(gp, X_test)
    with pytest.raises(ValueError, match="only noise can explain"):
        gp.partial_fit(X[30:] + 0.0, y[30:] + 1.0)
    _assert_unchanged(gp, snapshot, X_test)


def test_partial_fit_returns_self_validates_and_refuses_dask_batches():
    params, X, y, _ = _problem("unconstrained-1d")
    gp = SparseNonholonomicGPRegressor(**params, **SPARSE, optimizer=None)
    assert gp.partial_fit(X[:20], y[:20]) is gp
    assert gp.partial_fit(X[20:], y[20:]) is gp
    with pytest.raises(ValueError, match="refit_every"):
        clone(gp).set_params(refit_every=0).partial_fit(X, y)
    da = pytest.importorskip("dask.array")
    with pytest.raises(TypeError, match="dask"):
        gp.partial_fit(da.from_array(X[:5]), y[:5])
    on_dask = clone(gp).fit(da.from_array(X, chunks=20), da.from_array(y, chunks=20))
    with pytest.raises(TypeError, match="compute a dask batch first"):
        on_dask.partial_fit(X[:5], da.from_array(y[:5]))


def test_partial_fit_checks_feature_names():
    pandas = pytest.importorskip("pandas")
    X, y = _data(2, 3, N_SAMPLES)
    frame = pandas.DataFrame(X, columns=["a", "b"])
    gp = SparseNonholonomicGPRegressor(RBF() + WhiteKernel(1e-2), **SPARSE, optimizer=None)
    gp.partial_fit(frame[:30], y[:30]).partial_fit(frame[30:], y[30:])
    np.testing.assert_array_equal(gp.feature_names_in_, ["a", "b"])
    with pytest.raises(ValueError, match="feature names"):
        gp.partial_fit(frame.rename(columns={"a": "c"}), y)


def test_the_last_step_of_a_fitted_pipeline_takes_partial_fit():
    # scikit-learn's Pipeline has no partial_fit (1.9): transform with the fitted
    # transformers, and partial_fit the estimator itself
    params, X, y, X_test = _problem("unconstrained")
    pipe = make_pipeline(
        StandardScaler(), SparseNonholonomicGPRegressor(**params, **SPARSE, optimizer=None)
    ).fit(X[:30], y[:30])
    pipe[-1].partial_fit(pipe[:-1].transform(X[30:]), y[30:])
    scaled = pipe[:-1].transform(X)
    refit = _reference(pipe[-1], params).fit(scaled, y)
    assert relative_error(pipe.predict(X_test), refit.predict(pipe[:-1].transform(X_test))) < EQUAL
    assert pipe.score(X, y) == pytest.approx(refit.score(scaled, y), rel=1e-10)


def test_a_grown_model_samples_and_gives_the_covariance_of_a_fit():
    params, X, y, X_test = _problem("unicycle")
    online = _in_batches(SparseNonholonomicGPRegressor(**params, **SPARSE, optimizer=None), X, y)
    refit = _reference(online, params).fit(X, y)
    cov = online.predict(X_test, return_cov=True)[1]
    assert relative_error(cov, refit.predict(X_test, return_cov=True)[1]) < EQUAL
    assert isinstance(online._model, GrownSparseModel)
    draws = online.sample_y(X_test, 3, random_state=0)
    assert draws.shape == refit.sample_y(X_test, 3, random_state=0).shape
    assert np.all(np.isfinite(draws))
    assert np.all(np.isfinite(online.sample_path(random_state=0)(X_test)))


def test_inducing_points_changed_in_place_are_a_change_of_the_model():
    params, X, y, _ = _problem("unicycle")
    Z = X[:12].copy()
    gp = SparseNonholonomicGPRegressor(**params, inducing_points=Z, optimizer=None)
    gp.fit(X[:25], y[:25]).partial_fit(X[25:38], y[25:38])  # unchanged: accepted
    Z += 1.0
    with pytest.raises(ValueError, match="inducing_points changed since the fit"):
        gp.partial_fit(X[38:], y[38:])
