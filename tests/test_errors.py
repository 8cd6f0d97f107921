"""Bad input gets a ValueError or TypeError that names the argument and the fault."""

import numpy as np
import pytest
from sklearn.gaussian_process.kernels import RBF
from sklearn.gaussian_process.kernels import ConstantKernel as C

from _reference import unicycle_constraint
from sknhgp import NonholonomicGPRegressor


@pytest.fixture
def data():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, size=(10, 3))
    return X, rng.normal(size=(10, 3))


@pytest.mark.parametrize("where", ["X", "y"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nan_and_inf_in_data(data, where, bad):
    X, Y = data
    (X if where == "X" else Y)[3, 1] = bad
    with pytest.raises(ValueError, match=f"Input {where} contains|{where} contains"):
        NonholonomicGPRegressor(constraint=unicycle_constraint).fit(X, Y)


@pytest.mark.parametrize("where", ["X", "y"])
@pytest.mark.parametrize("sparse", [False, True], ids=["exact", "sparse"])
def test_nan_let_through_by_assume_finite_is_named_where_the_fit_fails(data, where, sparse):
    """scikit-learn's assume_finite=True skips the finiteness check, the user's
    choice; the Gram matrix then does not factor, and the error names the NaN,
    not the kernel (it advised a WhiteKernel to a kernel that had one); the
    optimiser's warning says the likelihood was undefined wherever it looked
    (it quoted scipy's "NORM OF PROJECTED GRADIENT <= PGTOL", a convergence)."""
    from sklearn import config_context
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.gaussian_process.kernels import WhiteKernel

    from sknhgp import SparseNonholonomicGPRegressor

    X, Y = data
    (X if where == "X" else Y)[3, 1] = np.nan
    estimator = SparseNonholonomicGPRegressor if sparse else NonholonomicGPRegressor
    gp = estimator(C(1.0) * RBF(1.0) + WhiteKernel(1e-3), constraint=unicycle_constraint)
    with (
        config_context(assume_finite=True),
        pytest.warns(ConvergenceWarning, match="undefined .* at every point it evaluated"),
        pytest.raises(
            np.linalg.LinAlgError, match="contains NaN or inf, which scikit-learn's assume_finite"
        ),
    ):
        gp.fit(X, Y)


def test_y_width_must_match_the_constraint(data):
    X, Y = data
    with pytest.raises(ValueError, match=r"has 2 output\(s\) \(the columns of y.*last axis"):
        NonholonomicGPRegressor(constraint=unicycle_constraint).fit(X, Y[:, :2])


@pytest.mark.parametrize(
    "constraint, message",
    [
        (lambda X: np.zeros((len(X), 3)), r"must return A of shape"),
        (lambda X: np.zeros((len(X) - 1, 1, 3)), r"must return A of shape"),
        (lambda X: np.full((len(X), 1, 3), np.nan), r"constraint\(X\) returned NaN or inf"),
        (lambda X: 1 / 0, r"constraint\(X\) raised ZeroDivisionError"),
    ],
    ids=["2-d", "rows", "nan", "raises"],
)
def test_broken_constraints(data, constraint, message):
    X, Y = data
    with pytest.raises(ValueError, match=message):
        NonholonomicGPRegressor(constraint=constraint).fit(X, Y)


def test_constraint_returning_non_numbers(data):
    X, Y = data
    with pytest.raises(TypeError, match=r"constraint\(X\) must return a numeric array"):
        NonholonomicGPRegressor(constraint=lambda X: "A").fit(X, Y)


def test_constraint_is_checked_at_prediction_too(data):
    X, Y = data
    flaky = lambda Z: (
        unicycle_constraint(Z) if len(Z) == len(X) else np.nan * unicycle_constraint(Z)
    )  # noqa: E731
    gp = NonholonomicGPRegressor(constraint=flaky).fit(X, Y)
    with pytest.raises(ValueError, match="NaN or inf"):
        gp.predict(X[:3])


@pytest.mark.parametrize("param", ["constraint", "prior_mean"])
def test_non_callables(data, param):
    X, Y = data
    with pytest.raises((TypeError, ValueError), match=f"'{param}' parameter.*callable"):
        NonholonomicGPRegressor(**{param: np.eye(3)}).fit(X, Y)


@pytest.mark.parametrize(
    "prior_mean, message",
    [
        (
            lambda X: np.zeros((len(X), 2)),
            r"prior_mean\(X\) must return an array of shape \(10, 3\)",
        ),
        (lambda X: np.full((len(X), 3), np.inf), r"prior_mean\(X\) returned NaN or inf"),
    ],
)
def test_broken_prior_mean(data, prior_mean, message):
    X, Y = data
    with pytest.raises(ValueError, match=message):
        NonholonomicGPRegressor(constraint=unicycle_constraint, prior_mean=prior_mean).fit(X, Y)


def test_alpha_shape(data):
    X, Y = data
    with pytest.raises(ValueError, match="alpha must be a scalar or an array"):
        NonholonomicGPRegressor(alpha=np.ones(4)).fit(X, Y)


def test_unfactorable_gram_matrix_says_what_to_change(data):
    X, Y = data
    X[1] = X[0]  # duplicate inputs with different targets and no noise
    gp = NonholonomicGPRegressor(C(1.0) * RBF(1.0), alpha=0.0, optimizer=None)
    with pytest.raises(np.linalg.LinAlgError, match="Raise the 'alpha'.*WhiteKernel"):
        gp.fit(X, Y)


def test_off_distribution_residual_needs_noise(data):
    X, Y = data
    gp = NonholonomicGPRegressor(constraint=unicycle_constraint, alpha=0.0, optimizer=None)
    with pytest.raises(ValueError, match="alpha.*WhiteKernel"):
        gp.fit(X, Y)


def test_predict_rejects_wrong_width_and_both_outputs(data):
    X, Y = data
    gp = NonholonomicGPRegressor(constraint=unicycle_constraint).fit(X, Y)
    with pytest.raises(ValueError, match="features"):
        gp.predict(X[:, :2])
    with pytest.raises(RuntimeError, match="At most one"):
        gp.predict(X, return_std=True, return_cov=True)


@pytest.mark.parametrize("estimator", ["exact", "sparse"])
@pytest.mark.parametrize("constraint", [unicycle_constraint, None])
def test_a_joint_covariance_too_large_says_so(data, monkeypatch, constraint, estimator):
    # numpy's bare MemoryError is what a few 1e5 query points give; simulated here,
    # since on a machine that overcommits memory the real one may come much later
    from sknhgp import SparseNonholonomicGPRegressor
    from sknhgp._gp._posterior import FieldPosterior

    X, Y = data
    make = NonholonomicGPRegressor if estimator == "exact" else SparseNonholonomicGPRegressor
    gp = make(constraint=constraint, optimizer=None).fit(X, Y)

    def too_large(*args, **kwargs):
        raise MemoryError("Unable to allocate")

    for name in ("covariance", "covariance_per_output", "draws"):
        monkeypatch.setattr(FieldPosterior, name, too_large)
    message = r"joint covariance of 10 query points and 3 outputs.*return_std=True"
    with pytest.raises(MemoryError, match=message):
        gp.predict(X, return_cov=True)
    with pytest.raises(MemoryError, match=message):
        gp.sample_y(X)


@pytest.mark.parametrize("sparse", [False, True], ids=["exact", "sparse"])
def test_nan_let_through_by_assume_finite_is_named_in_partial_fit_too(data, sparse):
    """The same for a batch: partial_fit's error named the kernel, and the model
    stays as it was."""
    from sklearn import config_context
    from sklearn.gaussian_process.kernels import WhiteKernel

    from sknhgp import SparseNonholonomicGPRegressor

    X, Y = data
    estimator = SparseNonholonomicGPRegressor if sparse else NonholonomicGPRegressor
    gp = estimator(
        C(1.0) * RBF(1.0) + WhiteKernel(1e-3), constraint=unicycle_constraint, optimizer=None
    ).fit(X[:6], Y[:6])
    before = gp.predict(X)
    batch = Y[6:].copy()
    batch[1, 0] = np.nan
    with (
        config_context(assume_finite=True),
        pytest.raises(np.linalg.LinAlgError, match=r"partial_fit contains NaN or inf"),
    ):
        gp.partial_fit(X[6:], batch)
    np.testing.assert_array_equal(gp.predict(X), before)
