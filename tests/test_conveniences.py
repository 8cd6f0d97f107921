"""What a GP user expects beyond fit/predict: predict_y, verbose, hyperparameters_,
structure-aware scorers, readable reprs, and n_targets for every estimator."""

import pickle

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.model_selection import GridSearchCV

from _reference import (
    AffineConstraint,
    assert_same_optimum,
    converged,
    unicycle_constraint,
    violation,
)
from sknhgp import (
    AdaptedCoordinatesGPRegressor,
    NonholonomicGPRegressor,
    SparseNonholonomicGPRegressor,
)
from sknhgp.metrics import ConstraintViolationScorer, field_error, field_error_scorer
from sknhgp.systems import Unicycle

# its module-scoped fixture is computed once: the whole module on one xdist worker
pytestmark = pytest.mark.xdist_group("test_conveniences")

UNICYCLE = Unicycle()
KERNEL = C(1.0) * RBF([1.0, 1.0, 1.0]) + WhiteKernel(1e-2)


@pytest.fixture(scope="module")
def data():
    X, y = UNICYCLE.training_data(random_state=0)
    return X[:60], y[:60], X[60:70]


def estimators():
    return {
        "exact": NonholonomicGPRegressor(KERNEL, constraint=UNICYCLE.constraint, normalize_y=True),
        "sparse": SparseNonholonomicGPRegressor(
            KERNEL, constraint=UNICYCLE.constraint, n_inducing=30, random_state=0
        ),
        "adapted": AdaptedCoordinatesGPRegressor(KERNEL, basis=UNICYCLE.basis, normalize_y=True),
        "standard": NonholonomicGPRegressor(KERNEL, normalize_y=True),
    }


@pytest.mark.parametrize("name", list(estimators()))
def test_predict_y_adds_the_observation_noise(data, name):
    X, y, X_test = data
    gp = estimators()[name].fit(X, y)
    noise = np.broadcast_to(gp.noise_variance_, (3,))
    assert np.all(noise > 1e-4)  # sigma = 0.03: a WhiteKernel was learned
    mean, latent = gp.predict(X_test, return_std=True)
    mean_y, observed = gp.predict_y(X_test, return_std=True)
    np.testing.assert_array_equal(mean_y, mean)
    np.testing.assert_allclose(observed**2, latent**2 + noise, rtol=1e-12)
    _, cov = gp.predict(X_test, return_cov=True)
    _, cov_y = gp.predict_y(X_test, return_cov=True)
    N = len(X_test)
    if cov.ndim == 3:  # independent outputs
        np.testing.assert_allclose(cov_y - cov, np.eye(N)[:, :, None] * noise, atol=1e-15)
    else:
        expected = np.einsum("ij,ab->iajb", np.eye(N), np.diag(noise))
        np.testing.assert_allclose(cov_y - cov, expected, atol=1e-15)
    # the latent covariance is admissible, a noisy observation is not
    A = UNICYCLE.constraint(X_test)
    if name != "standard":
        assert violation(A, cov) < 1e-10
    assert violation(A, np.moveaxis(cov_y, 1, 2) if cov_y.ndim == 3 else cov_y) > 1e-3


def test_predict_y_is_scikit_learns_predict_with_a_white_kernel(data):
    X, y, X_test = data
    params = dict(normalize_y=True, random_state=0, optimizer=converged)
    ours = NonholonomicGPRegressor(KERNEL, **params).fit(X, y)
    theirs = GaussianProcessRegressor(KERNEL, **params).fit(X, y)
    assert_same_optimum(theirs, ours)
    # at one theta, the same std to rounding (at scipy's default stopping rule the
    # two fits' hyperparameters differ by up to 1e-5, their std by as much)
    ours = NonholonomicGPRegressor(theirs.kernel_, **dict(params, optimizer=None)).fit(X, y)
    _, std = ours.predict_y(X_test, return_std=True)
    _, std_ref = theirs.predict(X_test, return_std=True)  # includes the WhiteKernel
    np.testing.assert_allclose(std, std_ref, rtol=1e-10)


def test_predict_y_of_the_prior_adds_the_kernels_noise():
    X = np.random.default_rng(0).normal(size=(4, 2))
    prior = NonholonomicGPRegressor(C(2.0) * RBF(1.0) + WhiteKernel(0.3))
    _, latent = prior.predict(X, return_std=True)
    _, observed = prior.predict_y(X, return_std=True)
    np.testing.assert_allclose(latent**2, 2.0)
    np.testing.assert_allclose(observed**2, 2.3)


def test_verbose_reports_every_optimiser_run(data, capsys):
    X, y, _ = data
    NonholonomicGPRegressor(
        KERNEL, constraint=UNICYCLE.constraint, n_restarts_optimizer=2, random_state=0
    ).fit(X, y)
    assert capsys.readouterr().out == ""
    NonholonomicGPRegressor(
        KERNEL, constraint=UNICYCLE.constraint, n_restarts_optimizer=2, random_state=0, verbose=1
    ).fit(X, y)
    out = capsys.readouterr().out
    assert [f"optimiser run {i}/3" in out for i in (1, 2, 3)] == [True] * 3
    assert "log marginal likelihood" in out and "evaluation 1:" not in out
    SparseNonholonomicGPRegressor(
        KERNEL, constraint=UNICYCLE.constraint, n_inducing=20, verbose=2
    ).fit(X, y)
    out = capsys.readouterr().out
    assert "evaluation 1:" in out and "optimiser run 1/1" in out
    AdaptedCoordinatesGPRegressor(KERNEL, basis=UNICYCLE.basis, verbose=1).fit(X, y)
    out = capsys.readouterr().out
    assert "coordinate 1/2" in out and "coordinate 2/2" in out


def test_hyperparameters_are_the_fitted_ones_in_natural_units(data):
    X, y, _ = data
    gp = NonholonomicGPRegressor(KERNEL, constraint=UNICYCLE.constraint, normalize_y=True).fit(X, y)
    summary = gp.hyperparameters_
    np.testing.assert_allclose(summary["k1__k1__constant_value"], gp.kernel_.k1.k1.constant_value)
    np.testing.assert_allclose(summary["k1__k2__length_scale"], gp.kernel_.k1.k2.length_scale)
    assert summary["noise_variance"] == gp.noise_variance_
    scale = summary["target_scale"]
    assert summary["k2__noise_level"] * scale**2 == pytest.approx(gp.noise_variance_)
    assert summary["noise_variance"] == pytest.approx(0.03**2, rel=0.4)  # the data's sigma
    adapted = AdaptedCoordinatesGPRegressor(KERNEL, basis=UNICYCLE.basis).fit(X, y)
    assert adapted.hyperparameters_["nu2__k2__noise_level"] == pytest.approx(
        adapted.kernels_[1].k2.noise_level
    )


def test_scorers_measure_the_field_and_the_constraint(data):
    X, y, X_test = data
    nh = NonholonomicGPRegressor(KERNEL, constraint=UNICYCLE.constraint).fit(X, y)
    standard = NonholonomicGPRegressor(KERNEL).fit(X, y)
    truth = UNICYCLE.true_field(X_test)
    for gp in (nh, standard):
        assert field_error_scorer(gp, X_test, truth) == pytest.approx(
            -field_error(gp.predict(X_test), truth).mean()
        )
    scorer = ConstraintViolationScorer(UNICYCLE.constraint)
    assert scorer(nh, X_test) > -1e-12
    assert scorer(standard, X_test) < -1e-3
    # y of another shape is not reshaped into the predictions' (transposed: scrambled)
    for wrong in (truth.T, truth.ravel(), truth[:-1], truth[:, :2], truth[None]):
        with pytest.raises(ValueError, match=r"y must have the shape of the predictions"):
            field_error_scorer(nh, X_test, wrong)
    one = NonholonomicGPRegressor(KERNEL).fit(X, y[:, 0])
    for column in (truth[:, 0], truth[:, :1]):  # (n,) and (n, 1): one output
        assert field_error_scorer(one, X_test, column) == pytest.approx(
            -np.abs(one.predict(X_test) - truth[:, 0]).mean()
        )
    # affine constraints score |A f - b|
    affine = AffineConstraint(unicycle_constraint, 3)
    fitted = NonholonomicGPRegressor(KERNEL, constraint=affine).fit(X, y)
    assert ConstraintViolationScorer(affine)(fitted, X_test) > -1e-10
    assert ConstraintViolationScorer(unicycle_constraint)(fitted, X_test) < -1e-3


def test_scorers_work_in_a_parallel_grid_search(data):
    X, y, _ = data
    grid = GridSearchCV(
        NonholonomicGPRegressor(KERNEL, constraint=UNICYCLE.constraint, optimizer=None),
        {"kernel__k1__k2__length_scale": [0.5, 3.0]},
        cv=3,
        n_jobs=2,
        refit="field",
        scoring={
            "field": field_error_scorer,
            "violation": ConstraintViolationScorer(UNICYCLE.constraint),
        },
    ).fit(X, y)
    assert np.all(grid.cv_results_["mean_test_violation"] > -1e-12)
    assert np.all(grid.cv_results_["mean_test_field"] < 0)
    pickle.loads(pickle.dumps(ConstraintViolationScorer(UNICYCLE.constraint)))


def test_reprs_name_the_callables():
    gp = NonholonomicGPRegressor(constraint=UNICYCLE.constraint, prior_mean=UNICYCLE.nominal_field)
    text = repr(gp)
    assert "constraint=Unicycle.constraint" in text and "prior_mean=Unicycle.nominal_field" in text
    assert "0x" not in text
    html = gp._repr_html_()
    assert "Unicycle.constraint" in html and "bound method" not in html
    assert "basis=Unicycle.basis" in repr(AdaptedCoordinatesGPRegressor(basis=UNICYCLE.basis))
    assert repr(ConstraintViolationScorer(unicycle_constraint)) == (
        "ConstraintViolationScorer(unicycle_constraint)"
    )
    # only the display changes: the parameter is the callable itself
    assert clone(gp).constraint.__func__ is type(UNICYCLE).constraint
    assert gp.get_params()["constraint"] == UNICYCLE.constraint


@pytest.mark.parametrize("name", ["exact", "sparse", "adapted"])
def test_n_targets_for_every_estimator(data, name):
    X, y, X_test = data
    prior = clone(estimators()[name]).set_params(n_targets=3)
    assert prior.predict(X_test).shape == (10, 3)
    assert prior.sample_y(X_test, 2).shape == (10, 3, 2)
    assert prior.predict(X_test, return_cov=True)[1].shape == (10, 3, 10, 3)
    with pytest.raises(ValueError, match="n_targets"):
        clone(prior).set_params(n_targets=2).fit(X, y)
    with pytest.raises(ValueError):  # the constraint's n is 3
        clone(prior).set_params(n_targets=2).predict(X_test)


def test_the_violation_scorer_refuses_what_it_cannot_score(data):
    X, y, X_test = data
    gp = NonholonomicGPRegressor(KERNEL).fit(X, y)

    def nan_constraint(Z):
        return np.full((len(Z), 1, 3), np.nan)

    def narrow(Z):
        return np.ones((len(Z), 1, 2))

    with pytest.raises(ValueError, match="NaN"):
        ConstraintViolationScorer(nan_constraint)(gp, X_test)
    with pytest.raises(ValueError, match="must return A of shape"):
        ConstraintViolationScorer(narrow)(gp, X_test)

    class Failing:  # a model whose prediction failed at one point
        def predict(self, Z):
            F = gp.predict(Z)
            F[3, 0] = np.nan
            return F

    with pytest.raises(ValueError, match=r"predict\(X\) has 1 NaN"):
        ConstraintViolationScorer(UNICYCLE.constraint)(Failing(), X_test)
