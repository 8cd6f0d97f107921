"""scikit-learn compliance: estimator checks, clone/pickle/joblib, pipelines, search."""

import functools
import io
import pickle

import joblib
import numpy as np
import pytest
from sklearn.base import BaseEstimator, clone
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.model_selection import GridSearchCV, KFold, cross_val_score
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import FunctionTransformer
from sklearn.utils.estimator_checks import check_param_validation

from _reference import (
    CHECKS_THAT_FIT_ONE_COLUMN,
    SmoothConstraint,
    parametrize_with_checks,
    unicycle_constraint,
    violation,
)
from sknhgp import (
    AdaptedCoordinatesGPRegressor,
    NonholonomicGPRegressor,
    SparseNonholonomicGPRegressor,
)


class PlanarHeading:
    """A(x) = [sin x_0, -cos x_0]: a field on R^2 that moves along heading x_0."""

    def __call__(self, X):
        return np.stack([np.sin(X[:, 0]), -np.cos(X[:, 0])], axis=1)[:, None, :]


# Every one of these checks fits 1-D y (or y with 5 outputs): a field with two
# outputs cannot be learned from it, and the estimator says so (ValueError naming
# y and the constraint's last axis). The properties they check are tested below
# with two-output data instead.
_NEEDS_TWO_OUTPUTS = "fits y with one (or five) outputs; the constraint has two"
CONSTRAINED_EXPECTED_FAILURES = dict.fromkeys(
    CHECKS_THAT_FIT_ONE_COLUMN
    + [
        "check_estimators_partial_fit_n_features",
        "check_regressor_data_not_an_array",
        "check_regressor_multioutput",
        "check_regressors_int",
        "check_regressors_no_decision_function",
        "check_regressors_train",
        "check_supervised_y_2d",
    ],
    _NEEDS_TWO_OUTPUTS,
)


def _expected_failures(estimator):
    return {} if estimator.constraint is None else CONSTRAINED_EXPECTED_FAILURES


@parametrize_with_checks(
    [NonholonomicGPRegressor(), NonholonomicGPRegressor(constraint=PlanarHeading())],
    expected_failed_checks=_expected_failures,
)
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


def test_param_validation():
    check_param_validation("NonholonomicGPRegressor", NonholonomicGPRegressor())


# ----------------------------------------------------------- two-output versions
@pytest.fixture
def unicycle():
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(40, 3))
    phi = X[:, 2]
    speed, turn = 1 + 0.3 * np.sin(X[:, 0]), 0.5 * np.cos(X[:, 1])
    Y = np.stack([speed * np.cos(phi), speed * np.sin(phi), turn], axis=1)
    return X, Y + 0.01 * rng.normal(size=Y.shape), rng.uniform(-2, 2, size=(12, 3))


def shifted_unicycle(X, shift):
    return unicycle_constraint(X - shift)


CONSTRAINTS = {
    "function": unicycle_constraint,
    "partial": functools.partial(shifted_unicycle, shift=0.0),
    "callable class": SmoothConstraint(0, 3, 3, 1, 1),
}


def _model(constraint):
    kernel = C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-3)
    return NonholonomicGPRegressor(kernel, constraint=constraint, random_state=0)


@pytest.mark.parametrize("name", CONSTRAINTS)
def test_clone_pickle_joblib_round_trips(unicycle, name):
    X, Y, X_test = unicycle
    gp = _model(CONSTRAINTS[name]).fit(X, Y)
    mean, std = gp.predict(X_test, return_std=True)
    buffer = io.BytesIO()
    joblib.dump(gp, buffer)
    buffer.seek(0)
    for copy in (pickle.loads(pickle.dumps(gp)), joblib.load(buffer)):
        m, s = copy.predict(X_test, return_std=True)
        np.testing.assert_array_equal(m, mean)
        np.testing.assert_array_equal(s, std)
    refit = clone(gp).fit(X, Y)
    np.testing.assert_array_equal(refit.predict(X_test), mean)
    assert not hasattr(clone(gp), "kernel_")


def test_fit_idempotent_order_and_subset_invariant(unicycle):
    X, Y, X_test = unicycle
    gp = _model(unicycle_constraint).fit(X, Y)
    mean = gp.predict(X_test)
    np.testing.assert_allclose(gp.fit(X, Y).predict(X_test), mean, rtol=1e-12, atol=1e-14)
    order = np.random.default_rng(1).permutation(len(X_test))
    np.testing.assert_allclose(gp.predict(X_test[order]), mean[order], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(gp.predict(X_test[:4]), mean[:4], rtol=1e-12, atol=1e-14)


def test_dtypes_memmap_and_dataframes(unicycle, tmp_path):
    X, Y, X_test = unicycle
    gp = _model(unicycle_constraint).fit(X, Y)
    mean = gp.predict(X_test)
    np.testing.assert_allclose(
        _model(unicycle_constraint).fit(X.astype(np.float32), Y).predict(X_test),
        mean,
        rtol=1e-4,
        atol=1e-5,
    )
    path = tmp_path / "X.npy"
    np.save(path, X)
    readonly = np.load(path, mmap_mode="r")
    np.testing.assert_allclose(_model(unicycle_constraint).fit(readonly, Y).predict(X_test), mean)
    pd = pytest.importorskip("pandas")
    frame = pd.DataFrame(X, columns=["x", "y", "phi"])
    fitted = _model(unicycle_constraint).fit(frame, Y)
    assert list(fitted.feature_names_in_) == ["x", "y", "phi"]
    assert fitted.n_features_in_ == 3
    np.testing.assert_allclose(fitted.predict(pd.DataFrame(X_test, columns=frame.columns)), mean)


def test_score_is_r2_over_all_outputs(unicycle):
    X, Y, X_test = unicycle
    gp = _model(unicycle_constraint).fit(X, Y)
    assert gp.score(X, Y) > 0.95


def test_pipeline_and_cross_validation(unicycle):
    X, Y, _ = unicycle
    # A transformer in front changes what the constraint sees: here it only
    # scales x and y, and the constraint reads the heading in column 2.
    scale_xy = FunctionTransformer(lambda Z: Z * np.array([0.5, 0.5, 1.0]))
    pipe = make_pipeline(scale_xy, _model(unicycle_constraint))
    scores = cross_val_score(pipe, X, Y, cv=KFold(4, shuffle=True, random_state=0))
    assert scores.shape == (4,) and np.all(scores > 0.8)
    pipe.fit(X, Y)
    assert violation(unicycle_constraint(X), pipe.predict(X)) < 1e-10


def test_grid_search_over_nested_kernel_parameters_serial_and_parallel(unicycle):
    X, Y, X_test = unicycle
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF(1.0), constraint=unicycle_constraint, alpha=1e-4, optimizer=None
    )
    grid = {"kernel__k2__length_scale": [0.1, 1.0, 3.0]}
    serial = GridSearchCV(gp, grid, cv=3).fit(X, Y)
    parallel = GridSearchCV(gp, grid, cv=3, n_jobs=2).fit(X, Y)
    np.testing.assert_allclose(
        serial.cv_results_["mean_test_score"], parallel.cv_results_["mean_test_score"]
    )
    best = parallel.best_params_["kernel__k2__length_scale"]
    assert best != 0.1  # far too short for this smooth field
    assert parallel.best_estimator_.kernel_.k2.length_scale == best
    assert violation(unicycle_constraint(X_test), parallel.predict(X_test)) < 1e-10


def test_prediction_in_blocks_equals_prediction_at_once(unicycle, monkeypatch):
    import sknhgp._gp._shell as base

    X, Y, X_test = unicycle
    for constraint in (unicycle_constraint, None):
        gp = _model(constraint).fit(X, Y)
        mean, std = gp.predict(X_test, return_std=True)
        monkeypatch.setattr(base, "BLOCK_BYTES", 1)  # one point per block
        assert gp._block_size() == 1
        block_mean, block_std = gp.predict(X_test, return_std=True)
        # each entry sums O(max |mean|) terms: rounding is relative to the largest
        atol = 1e-13 * np.abs(mean).max()
        np.testing.assert_allclose(block_mean, mean, rtol=1e-12, atol=atol)
        # var = k - |L^-1 k_*|^2 carries eps * k of rounding, whatever the block size
        prior = gp.kernel_.diag(X_test).max()
        np.testing.assert_allclose(block_std**2, std**2, rtol=0, atol=1e-14 * prior)
        np.testing.assert_allclose(gp.predict(X_test), mean, rtol=1e-12, atol=atol)
        monkeypatch.undo()


# ------------------------------------------------- the fast validation of predict
def _sklearn_validated(gp, X):
    from sklearn.utils.validation import validate_data

    return validate_data(gp, X, reset=False, dtype=np.float64)


def test_a_plain_matrix_passes_as_it_is_exactly_when_validate_data_returns_it(unicycle):
    import warnings

    from sknhgp._gp._validation import _passes_as_it_is

    X, Y, X_test = unicycle
    gp = _model(unicycle_constraint).fit(X, Y)
    plain = [X_test, X_test[:1], np.asfortranarray(X_test), X_test[::2], X_test.copy()]
    for Z in plain:
        assert _passes_as_it_is(gp, Z)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert _sklearn_validated(gp, Z) is Z  # scikit-learn too returns it, silently
    others = [
        X_test.tolist(),
        X_test.astype(np.float32),
        X_test.astype(">f8"),
        X_test[:, :2],
        X_test[0],
        X_test[:0],
        np.where(X_test > 1.5, np.nan, X_test),
        np.where(X_test > 1.5, np.inf, X_test),
        X_test[None],
    ]
    for Z in others:
        assert not _passes_as_it_is(gp, Z)
    assert not _passes_as_it_is(_model(unicycle_constraint), X_test)  # unfitted


@pytest.mark.parametrize(
    "bad",
    ["nan", "inf", "width", "one-dimensional", "empty", "three-dimensional"],
)
def test_predict_refuses_bad_arrays_as_validate_data_does(unicycle, bad):
    X, Y, X_test = unicycle
    Z = {
        "nan": np.where(X_test > 1.5, np.nan, X_test),
        "inf": np.where(X_test > 1.5, np.inf, X_test),
        "width": X_test[:, :2],
        "one-dimensional": X_test[0],
        "empty": X_test[:0],
        "three-dimensional": X_test[None],
    }[bad]
    for constraint in (unicycle_constraint, None):
        gp = _model(constraint).fit(X, Y)
        with pytest.raises(ValueError) as expected:
            _sklearn_validated(gp, Z)
        with pytest.raises(ValueError) as raised:
            gp.predict(Z)
        assert str(raised.value) == str(expected.value)


def test_predict_on_a_plain_matrix_equals_predict_on_other_inputs(unicycle):
    X, Y, X_test = unicycle
    for constraint in (unicycle_constraint, None):
        gp = _model(constraint).fit(X, Y)
        mean, std = gp.predict(X_test, return_std=True)
        for Z in (X_test.tolist(), np.asfortranarray(X_test), X_test.astype(">f8")):
            m, s = gp.predict(Z, return_std=True)
            np.testing.assert_array_equal(m, mean)
            np.testing.assert_array_equal(s, std)
        one = gp.predict(X_test[:1])
        np.testing.assert_array_equal(one, gp.predict(X_test[:1].tolist()))
        one[...] = np.nan  # a fresh array: the next prediction is not changed
        np.testing.assert_array_equal(gp.predict(X_test[:1]), gp.predict(X_test[:1].tolist()))


def test_predict_on_a_plain_matrix_still_warns_of_missing_feature_names(unicycle):
    pd = pytest.importorskip("pandas")
    X, Y, X_test = unicycle
    gp = _model(unicycle_constraint).fit(pd.DataFrame(X, columns=["x", "y", "phi"]), Y)
    with pytest.warns(UserWarning, match="does not have valid feature names"):
        gp.predict(X_test)


def test_gen_batches_is_scikit_learns():
    from sklearn.utils import gen_batches as sklearn_batches

    from sknhgp._geometry._frames import gen_batches

    for n in range(1, 30):
        for size in range(1, 12):
            assert list(gen_batches(n, size)) == list(sklearn_batches(n, size))


@pytest.mark.parametrize("normalize_y", [False, True])
@pytest.mark.parametrize("outputs", [None, 1, 2])
def test_gpr_mean_is_predict_bit_for_bit(unicycle, normalize_y, outputs):
    from sklearn.gaussian_process import GaussianProcessRegressor

    from sknhgp._core._sklearn_compat import gpr_mean

    X, Y, X_test = unicycle
    y = Y[:, 0] if outputs is None else Y[:, :outputs]
    kernel = C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-3)
    gp = GaussianProcessRegressor(kernel, normalize_y=normalize_y, random_state=0).fit(X, y)
    for Z in (X_test, X_test[:1]):
        expected = gp.predict(Z)
        mean = gpr_mean(gp, Z)
        assert mean.shape == expected.shape
        np.testing.assert_array_equal(mean, expected)


class _Gained(BaseEstimator):
    """A callable with parameters (a nested set_params reaches it): gain * field(X)."""

    def __init__(self, field, gain=1.0):
        self.field, self.gain = field, gain

    def __call__(self, X):
        return self.gain * self.field(X)


def _unicycle_field(X):
    return np.stack([np.cos(X[:, 2]), np.sin(X[:, 2]), 0.3 * X[:, 0]], axis=1)


def _unicycle_basis(X):
    B = np.zeros((len(X), 3, 2))
    B[:, 0, 0], B[:, 1, 0], B[:, 2, 1] = np.cos(X[:, 2]), np.sin(X[:, 2]), 1.0
    return B


@pytest.mark.parametrize("kind", ["exact", "sparse", "adapted"])
def test_set_params_after_fit_leaves_the_fitted_model_as_it_was(unicycle, kind):
    """A nested set_params (prior_mean__gain, constraint__gain, basis__gain) changes
    the estimator's parameter, not the fitted model: the fit keeps copies of the
    callables with parameters, as scikit-learn keeps kernel_ apart from kernel."""
    X, Y, X_test = unicycle
    kernel = C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-3)
    common = dict(prior_mean=_Gained(_unicycle_field, 0.5), optimizer=None)
    if kind == "adapted":
        gp = AdaptedCoordinatesGPRegressor(kernel, basis=_Gained(_unicycle_basis), **common)
        changes = dict(prior_mean__gain=50.0, basis__gain=-3.0)
    else:
        estimator = NonholonomicGPRegressor
        if kind == "sparse":
            estimator = functools.partial(SparseNonholonomicGPRegressor, n_inducing=10)
        gp = estimator(kernel, constraint=_Gained(unicycle_constraint), **common)
        changes = dict(prior_mean__gain=50.0, constraint__gain=-3.0)
    gp.fit(X, Y)
    mean, std = gp.predict(X_test, return_std=True)
    samples = gp.sample_y(X_test, 2, random_state=0)
    for name, value in changes.items():
        gp.set_params(**{name: value})
        after, after_std = gp.predict(X_test, return_std=True)
        np.testing.assert_array_equal(after, mean)
        np.testing.assert_array_equal(after_std, std)
        np.testing.assert_array_equal(gp.sample_y(X_test, 2, random_state=0), samples)
    assert gp.get_params()["prior_mean"].gain == 50.0  # the parameter did change


@pytest.mark.parametrize("kind", ["exact", "sparse", "adapted"])
def test_a_fitted_model_does_not_follow_the_system_it_was_given(kind):
    """``constraint=robot.constraint`` (a bound method, the docs' idiom): changing
    the robot afterwards leaves the fitted model as it was (the fit deep-copies
    the method with its object, as clone does)."""
    from sknhgp.systems import VerticalRollingDisk

    disk = VerticalRollingDisk()
    X, Y = disk.training_data(random_state=0)
    kernel = C(1.0) * RBF([1.0] * 4) + WhiteKernel(1e-3)
    if kind == "adapted":
        gp = AdaptedCoordinatesGPRegressor(kernel, basis=disk.basis, optimizer=None)
    else:
        estimator = NonholonomicGPRegressor
        if kind == "sparse":
            estimator = functools.partial(SparseNonholonomicGPRegressor, n_inducing=10)
        gp = estimator(kernel, constraint=disk.constraint, optimizer=None)
    mean = gp.fit(X, Y).predict(X[:5])
    disk.radius = 2.0
    np.testing.assert_array_equal(gp.predict(X[:5]), mean)
    assert (gp.constraint if kind != "adapted" else gp.basis).__self__ is disk  # the parameter


def test_bound_warnings_are_scikit_learns_and_leave_the_warning_filters_alone():
    """The warnings of hyperparameters at a bound are scikit-learn's words, made
    without catching its warnings: catching swaps the process's filters and
    showwarning, which threads share (before Python 3.14)."""
    import warnings

    from sknhgp._gp._guards import _bound_messages

    kernel = C(1e-5, (1e-5, 1e5)) * RBF([1e5, 1.0], (1e-2, 1e5)) + WhiteKernel(1.0, "fixed")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        kernel._check_bounds_params()
    assert [str(w.message) for w in caught] == _bound_messages(kernel)
    assert len(caught) == 2


def test_fits_in_threads_leave_the_warning_filters_as_they_were():
    """Four ConstraintDiscovery fits in threads left a global 'ignore' filter: two
    threads inside catch_warnings at once restore each other's filters. The
    package's captures take turns now."""
    import warnings
    from concurrent.futures import ThreadPoolExecutor

    from sknhgp.constraints import ConstraintDiscovery, TrigonometricLibrary
    from sknhgp.systems import Unicycle

    system = Unicycle()
    X, y = system.training_data(random_state=0)
    library = TrigonometricLibrary(angles=[2])
    before = list(warnings.filters)

    def fit(seed):
        return ConstraintDiscovery(library, coordinates=system.coordinates).fit(X[:60], y[:60])

    with ThreadPoolExecutor(4) as pool:
        list(pool.map(fit, range(4)))
    assert warnings.filters == before
