"""The output covariance inside K_NH: K = P(q) [sum_r k_r(q, q') W_r] P(q').

Checked against a naive ambient reference written from that formula
(tests/_reference.py), by finite differences for the gradient in W's
parameters, for admissibility of means, samples and covariances on random
constraint fields and random W, and for scikit-learn's contracts.
"""

import pickle
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.model_selection import GridSearchCV

from _reference import (
    coregional_problems,
    fixed_terms,
    naive_coregional_posterior,
    relative_error,
    rolling_disk_constraint,
    sample_major,
    unicycle_constraint,
    violation,
)
from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor
from sknhgp._linalg._output import OutputCovariance
from sknhgp.kernels import torus_kernel

ADMISSIBLE = 1e-10  # ||A f|| relative to ||A|| ||f||
EQUAL = 1e-8  # relative agreement with the naive reference


@settings(deadline=None)
@given(coregional_problems(), st.booleans())
def test_equals_the_naive_ambient_reference(problem, with_constraint):
    constraint, X, Y, X_test, terms, noise = problem
    constraint = constraint if with_constraint else None
    kernel, spec = fixed_terms(terms, noise)
    gp = NonholonomicGPRegressor(
        kernel, constraint=constraint, output_covariance=spec, alpha=0.0, optimizer=None
    ).fit(X, Y)
    mean_ref, cov_ref, lml_ref = naive_coregional_posterior(terms, constraint, X, Y, X_test, noise)
    mean, cov = gp.predict(X_test, return_cov=True)
    mean = mean.reshape(mean_ref.shape)
    assert relative_error(mean, mean_ref) < EQUAL
    assert relative_error(sample_major(cov, mean), cov_ref) < EQUAL
    assert abs(gp.log_marginal_likelihood_value_ - lml_ref) < EQUAL * max(abs(lml_ref), 1.0)
    _, std = gp.predict(X_test, return_std=True)
    expected = np.sqrt(np.maximum(np.diag(cov_ref), 0)).reshape(mean_ref.shape)
    np.testing.assert_allclose(std.reshape(expected.shape), expected, atol=1e-7)


@settings(deadline=None, max_examples=20)
@given(coregional_problems())
def test_means_samples_covariances_and_paths_are_admissible(problem):
    constraint, X, Y, X_test, terms, noise = problem
    kernel, spec = fixed_terms(terms, noise)
    gp = NonholonomicGPRegressor(
        kernel, constraint=constraint, output_covariance=spec, optimizer=None
    ).fit(X, Y)
    A = constraint(X_test)
    mean, cov = gp.predict(X_test, return_cov=True)
    assert violation(A, mean) < ADMISSIBLE
    n = mean.shape[1]
    blocks = cov.reshape(len(X_test), n, len(X_test) * n)
    assert violation(A, blocks) < ADMISSIBLE
    assert violation(A, gp.sample_y(X_test, 3, random_state=0)) < ADMISSIBLE
    path = gp.sample_path(random_state=0)
    assert violation(A, path(X_test)) < ADMISSIBLE
    # a path's values carry a nugget of std 1e-5 of the largest prior std
    scale = max(np.max(k.diag(X_test)) * np.max(np.diag(W)) for k, W in terms)
    np.testing.assert_allclose(path(X_test[:1]), path(X_test)[:1], atol=1e-4 * np.sqrt(scale))


def assert_gradient_matches_finite_differences(gp, rng):
    """The likelihood's gradient at a random point near the fitted one."""
    theta = gp._packing.vector() + 0.3 * rng.normal(size=gp._packing.vector().size)
    _, gradient = gp.log_marginal_likelihood(theta, eval_gradient=True)
    h = 1e-6
    numeric = [
        (gp.log_marginal_likelihood(theta + h * e) - gp.log_marginal_likelihood(theta - h * e))
        / (2 * h)
        for e in np.eye(theta.size)
    ]
    # central differences: O(h^2) truncation and O(eps |lml| / h) rounding
    np.testing.assert_allclose(gradient, numeric, atol=1e-5 * np.abs(gradient).max())


STRUCTURES = [
    "diagonal",
    "full",
    2,
    ["full", ("diagonal", 2.0 * RBF(0.7))],
    "independent",
    "pooled",
]


@pytest.mark.parametrize("structure", STRUCTURES, ids=str)
@pytest.mark.parametrize("constrained", [True, False])
def test_the_gradient_in_every_parameter_matches_finite_differences(structure, constrained):
    rng = np.random.default_rng(3)
    X = rng.uniform(-2, 2, size=(25, 4))
    Y = rng.normal(size=(25, 4))
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF([1.0] * 4) + WhiteKernel(1e-1),
        constraint=rolling_disk_constraint if constrained else None,
        output_covariance=structure,
        optimizer=None,
    ).fit(X, Y)
    assert_gradient_matches_finite_differences(gp, rng)


@pytest.mark.parametrize("structure", [["diagonal", "full"], "pooled"], ids=str)
def test_terms_of_a_kernel_with_scalar_length_scales_keep_them_scalar(structure):
    # a later term's copy of the kernel has its length scales times 3; a scalar
    # one came back as shape (1,), and the periodic kernel's closed-form
    # gradient then had a row too many: every list failed on the disk's torus kernel
    rng = np.random.default_rng(4)
    X = rng.uniform(-3, 3, size=(25, 4))
    Y = rng.normal(size=(25, 4))
    gp = NonholonomicGPRegressor(
        C(1.0) * torus_kernel([2, 3], length_scales=0.8) + WhiteKernel(1e-1),
        constraint=rolling_disk_constraint,
        output_covariance=structure,
        optimizer=None,
    ).fit(X, Y)
    for kernel in gp.kernels_[1:]:
        for name, value in kernel.get_params().items():
            if name.endswith("length_scale"):
                assert np.ndim(value) == 0
    assert_gradient_matches_finite_differences(gp, rng)


def test_an_identity_w_is_the_paper_kernel():
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(30, 3))
    Y = rng.normal(size=(30, 3))
    kernel = C(1.3) * RBF([0.8, 1.1, 0.9]) + WhiteKernel(0.1)
    shared = NonholonomicGPRegressor(kernel, constraint=unicycle_constraint, optimizer=None)
    fixed = clone(shared).set_params(output_covariance=np.eye(3))
    shared.fit(X, Y), fixed.fit(X, Y)
    for a, b in zip(shared.predict(X[:7], return_std=True), fixed.predict(X[:7], return_std=True)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
    assert abs(shared.log_marginal_likelihood_value_ - fixed.log_marginal_likelihood_value_) < 1e-9


def test_a_diagonal_w_without_a_constraint_is_one_gp_per_output_with_its_scale():
    rng = np.random.default_rng(1)
    X = rng.uniform(-2, 2, size=(40, 2))
    Y = np.stack([np.sin(X[:, 0]), 0.1 * np.cos(X[:, 1]), X[:, 0] * X[:, 1]], axis=1)
    w = np.array([2.0, 0.05, 0.7])
    gp = NonholonomicGPRegressor(
        RBF([1.0, 0.7]) + WhiteKernel(1e-3, "fixed"),
        output_covariance=np.diag(w),
        optimizer=None,
    ).fit(X, Y)
    # one frame everywhere: factored direction by direction, never as (N n)^2
    assert type(gp._posterior.latent.gram).__name__ == "RotatedKroneckerGram"
    mean, cov = gp.predict(X[:5], return_cov=True)
    assert cov.shape == (5, 5, 3)  # independent outputs: scikit-learn's layout
    for a in range(3):
        reference = GaussianProcessRegressor(
            w[a] * RBF([1.0, 0.7]) + WhiteKernel(1e-3), optimizer=None
        ).fit(X, Y[:, a])
        ref_mean, ref_cov = reference.predict(X[:5], return_cov=True)
        np.testing.assert_allclose(mean[:, a], ref_mean, rtol=1e-8, atol=1e-10)
        # scikit-learn's covariance includes the WhiteKernel's noise; ours is the latent's
        np.testing.assert_allclose(cov[:, :, a] + 1e-3 * np.eye(5), ref_cov, atol=1e-8)


def test_a_correlating_w_without_a_constraint_couples_the_outputs():
    rng = np.random.default_rng(2)
    X = rng.uniform(-2, 2, size=(30, 1))
    F = np.sin(2 * X[:, 0])
    Y = np.stack([F, -F], axis=1) + 0.01 * rng.normal(size=(30, 2))
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF(1.0) + WhiteKernel(1e-2), output_covariance="full", random_state=0
    ).fit(X, Y)
    correlation = gp.hyperparameters_["output_correlation"]
    assert correlation[0, 1] < -0.9  # the data say the outputs are opposite
    _, cov = gp.predict(X[:3], return_cov=True)
    assert cov.shape == (3, 2, 3, 2)
    assert cov[0, 0, 0, 1] < 0


def test_a_learned_output_covariance_is_a_fitted_attribute_and_readable():
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(40, 3))
    Y = np.stack([np.cos(X[:, 2]), np.sin(X[:, 2]), 0.3 * X[:, 0]], axis=1)
    Y += 0.01 * rng.normal(size=Y.shape)
    kernel = C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-3)
    gp = NonholonomicGPRegressor(
        kernel, constraint=unicycle_constraint, output_covariance="full", normalize_y=True
    ).fit(X, Y)
    W = gp.output_covariance_
    assert W.shape == (3, 3) and np.allclose(W, W.T)
    assert np.linalg.eigvalsh(W).min() > 0
    scales = gp.hyperparameters_["output_scales"]
    signal = gp.kernel_.k1.k1.constant_value  # C * RBF: k(x, x) = C
    expected = np.sqrt(signal * np.diag(W)) * gp._y_train_std
    np.testing.assert_allclose(scales, expected, rtol=1e-12)
    np.testing.assert_allclose(np.diag(gp.hyperparameters_["output_correlation"]), 1.0)
    lmc = clone(gp).set_params(output_covariance=["full", "diagonal"]).fit(X, Y)
    assert lmc.output_covariance_.shape == (2, 3, 3) and len(lmc.kernels_) == 2
    assert any(name.startswith("term_1__") for name in lmc.hyperparameters_)
    assert violation(unicycle_constraint(X), lmc.predict(X)) < ADMISSIBLE


def test_learning_w_raises_the_likelihood_where_the_outputs_differ_in_scale():
    rng = np.random.default_rng(4)
    X = rng.uniform(-2, 2, size=(60, 3))
    Y = np.stack([np.cos(X[:, 2]), np.sin(X[:, 2]), 0.05 * np.sin(X[:, 0])], axis=1)
    Y += 0.01 * rng.normal(size=Y.shape)
    kernel = C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-3)
    values = {
        structure: NonholonomicGPRegressor(
            kernel, constraint=unicycle_constraint, output_covariance=structure
        )
        .fit(X, Y)
        .log_marginal_likelihood_value_
        for structure in ("shared", "diagonal")
    }
    # the shared kernel is the diagonal W = I: the optimum can only be higher
    assert values["diagonal"] > values["shared"]


def test_an_output_covariance_survives_clone_pickle_and_a_grid_search():
    rng = np.random.default_rng(5)
    X = rng.uniform(-2, 2, size=(36, 3))
    Y = np.stack([np.cos(X[:, 2]), np.sin(X[:, 2]), 0.3 * X[:, 0]], axis=1)
    estimator = NonholonomicGPRegressor(
        C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2), constraint=unicycle_constraint
    )
    grid = {
        "output_covariance": [
            "shared",
            "diagonal",
            "full",
            ["full", "full"],
            "independent",
            "pooled",
        ]
    }
    search = GridSearchCV(estimator, grid, cv=2).fit(X, Y)
    assert search.best_params_["output_covariance"] in grid["output_covariance"]
    assert len(search.cv_results_["params"]) == len(grid["output_covariance"])
    fitted = clone(estimator).set_params(output_covariance=["full", "full"]).fit(X, Y)
    assert clone(fitted).get_params()["output_covariance"] == ["full", "full"]
    restored = pickle.loads(pickle.dumps(fitted))
    np.testing.assert_array_equal(restored.predict(X[:4]), fitted.predict(X[:4]))


def test_normalize_y_makes_the_model_equivariant_to_the_units_of_y():
    rng = np.random.default_rng(6)
    X = rng.uniform(-2, 2, size=(30, 3))
    Y = np.stack([np.cos(X[:, 2]), np.sin(X[:, 2]), 0.3 * X[:, 0]], axis=1)
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2),
        constraint=unicycle_constraint,
        output_covariance=np.diag([1.0, 2.0, 0.5]),
        normalize_y=True,
        optimizer=None,
    )
    small = clone(gp).fit(X, Y).predict(X[:5], return_std=True)
    large = clone(gp).fit(X, 1e3 * Y).predict(X[:5], return_std=True)
    for a, b in zip(small, large):
        np.testing.assert_allclose(1e3 * a, b, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(
    "structure, error, match",
    [
        (np.eye(3), ValueError, r"shape \(n_outputs, n_outputs\) = \(4, 4\)"),
        (5, ValueError, "between 1 and the number of outputs, 4"),
        (0, ValueError, "output_covariance"),
        ("ful", ValueError, "output_covariance"),
        (np.diag([1.0, -1.0, 1.0, 1.0]), ValueError, "not positive semidefinite"),
        (np.full((4, 4), np.nan), ValueError, "NaN"),
        (np.triu(np.ones((4, 4))), ValueError, "not symmetric"),
        ([], ValueError, "empty list"),
        ([("full", "not a kernel")], TypeError, r"output_covariance\[0\]"),
        (["full", ("full", RBF() + WhiteKernel())], ValueError, "first term's kernel only"),
        ([["full"]], ValueError, r"output_covariance\[0\] must be"),
        # a list's bad term is named by its index
        (["full", np.eye(3)], ValueError, r"output_covariance\[1\]: a fixed W must have shape"),
        (["full", "diagonal", 5], ValueError, r"output_covariance\[2\]=5: a rank must be"),
        (["full", np.diag([1.0, -1.0, 1.0, 1.0])], ValueError, r"\[1\]: the fixed W is not pos"),
        (["full", "independent"], ValueError, r"output_covariance\[1\]: 'independent' is a sum"),
        (["pooled"], ValueError, r"output_covariance\[0\]: 'pooled' is a sum"),
        ([("diagonal", RBF())], ValueError, r"output_covariance\[0\] has a kernel of its own"),
        (("full", RBF([2.0] * 4)), ValueError, "'output_covariance' parameter"),  # not a list
        (np.eye(4) + 0.5j * (np.eye(4, k=1) - np.eye(4, k=-1)), ValueError, "real array"),
    ],
    ids=str,
)
def test_bad_output_covariances_are_named(structure, error, match):
    rng = np.random.default_rng(0)
    X, Y = rng.normal(size=(10, 4)), rng.normal(size=(10, 4))
    gp = NonholonomicGPRegressor(
        RBF() + WhiteKernel(), constraint=rolling_disk_constraint, output_covariance=structure
    )
    with pytest.raises(error, match=match):
        gp.fit(X, Y)
    assert not hasattr(gp, "kernel_")  # the failed fit left nothing behind


@pytest.mark.parametrize("constrained", [True, False])
def test_a_fixed_w_beside_learned_terms_and_kernels_is_optimised(constrained):
    """Fixed W's (one per output: separate independent GPs inside the
    projection) with the kernels' hyperparameters learned; a fixed W stays as given."""
    rng = np.random.default_rng(7)
    X = rng.uniform(-2, 2, size=(30, 3))
    Y = np.stack([np.cos(X[:, 2]), np.sin(X[:, 2]), 0.3 * X[:, 0]], axis=1)
    Y += 0.01 * rng.normal(size=Y.shape)
    separate = [np.diag(e) for e in np.eye(3)]
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2),
        constraint=unicycle_constraint if constrained else None,
        output_covariance=[separate[0], (separate[1], RBF([1.0] * 3)), ("diagonal", RBF())],
    ).fit(X, Y)
    np.testing.assert_array_equal(gp.output_covariance_[0], separate[0])
    np.testing.assert_array_equal(gp.output_covariance_[1], separate[1])
    assert len(gp.kernels_) == 3
    if constrained:
        assert violation(unicycle_constraint(X), gp.predict(X)) < ADMISSIBLE


def test_the_unfitted_prior_uses_a_fixed_w():
    W = np.array([[2.0, 0.5], [0.5, 1.0]])
    gp = NonholonomicGPRegressor(RBF(), n_targets=2, output_covariance=W)
    X = np.linspace(0, 1, 3)[:, None]
    _, cov = gp.predict(X, return_cov=True)
    np.testing.assert_allclose(cov[:, 0, :, 1], RBF()(X) * 0.5, atol=1e-12)
    np.testing.assert_allclose(cov[:, 0, :, 0], RBF()(X) * 2.0, atol=1e-12)


def _no_side_slip(X):
    phi = X[:, 2]
    return np.stack([np.sin(phi), -np.cos(phi), 0 * phi], axis=1)[:, None, :]


@pytest.mark.parametrize(
    "structure, match",
    [
        ("diagnal", "output_covariance"),
        (0, "output_covariance"),
        (None, "output_covariance"),
        (2.5, "output_covariance"),
        (True, "output_covariance"),
        (np.ones(3), r"shape \(n_outputs, n_outputs\)"),
        (np.eye(3)[None], r"shape \(n_outputs, n_outputs\)"),
        (np.eye(2), r"\(n_outputs, n_outputs\) = \(3, 3\); got \(2, 2\)"),
        (["full", np.eye(4)], r"\(n_outputs, n_outputs\) = \(3, 3\); got \(4, 4\)"),
        (4, "a rank must be between 1 and the number of outputs, 3"),
        (["full", 5], "a rank must be between 1 and the number of outputs, 3"),
        (["full", "diagnal"], r"output_covariance\[1\] must be"),
    ],
    ids=repr,
)
def test_the_unfitted_prior_checks_its_output_covariance(structure, match):
    """The unfitted estimator predicts with its prior: a bad output covariance is
    an error there as in a fit, not the shared prior (W = I) in silence."""
    X = np.random.default_rng(0).uniform(-2, 2, size=(3, 3))
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2),
        constraint=_no_side_slip,
        output_covariance=structure,
    )
    calls = (lambda: gp.predict(X), lambda: gp.predict(X, return_std=True), lambda: gp.sample_y(X))
    for call in calls:  # the mean too, though the prior's is 0 whatever W is
        with pytest.raises(ValueError, match=match):
            call()


def test_a_learned_w_at_a_bound_is_warned_of():
    """A rank-2 W on 20 samples of three outputs ends with W[0, 0] at its lower bound
    (its factor's log-diagonal at log 1e-5 / 2): a ConvergenceWarning names the
    parameter, as scikit-learn does for a kernel's; a 'full' W on the same data is
    inside its bounds and is not warned of."""
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(40, 3))
    speed = 1.0 + 0.3 * np.sin(X[:, 0])
    y = np.stack([speed * np.cos(X[:, 2]), speed * np.sin(X[:, 2]), 0.3 * X[:, 0]], axis=1)
    y += 0.01 * rng.normal(size=y.shape)
    kernel = 1.0 * RBF([1.0] * 3) + WhiteKernel(1e-2)
    params = dict(constraint=_no_side_slip, random_state=0)
    with pytest.warns(ConvergenceWarning, match=r"W is at a bound: log L\[0, 0\]"):
        gp = NonholonomicGPRegressor(kernel, output_covariance=2, **params).fit(X[:20], y[:20])
    assert gp.output_covariance_[0, 0] == pytest.approx(1e-5, rel=1e-4)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message="The learned output covariance")
        NonholonomicGPRegressor(kernel, output_covariance="full", **params).fit(X[:20], y[:20])


def _three_outputs(seed, N=40):
    """Outputs of different scales and smoothness: the turn rate slow, the speed fast."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2, 2, size=(N, 3))
    speed = 1.0 + 0.5 * np.sin(3 * X[:, 0])
    Y = np.stack([speed * np.cos(X[:, 2]), speed * np.sin(X[:, 2]), 0.2 * X[:, 1]], axis=1)
    return X, Y + 0.01 * rng.normal(size=Y.shape)


def test_independent_outputs_without_a_constraint_are_one_sklearn_gp_per_output():
    """'independent': term a is (w_a e_a e_a^T, k_a), so without a constraint output a
    is scikit-learn's GP with the kernel w_a k_a and the shared noise."""
    X, Y = _three_outputs(8)
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2), output_covariance="independent"
    ).fit(X, Y)
    assert len(gp.kernels_) == 3 and gp.output_covariance_.shape == (3, 3, 3)
    for a, W in enumerate(gp.output_covariance_):  # rank one, on output a
        np.testing.assert_array_equal(np.flatnonzero(W), [a * 3 + a])
    noise = float(gp.noise_variance_)  # one noise, in the units of y (no normalize_y)
    mean, std = gp.predict(X[:6], return_std=True)
    for a in range(3):
        signal = gp.kernels_[a].k1 if a == 0 else gp.kernels_[a]
        reference = GaussianProcessRegressor(
            C(gp.output_covariance_[a][a, a], "fixed") * signal + WhiteKernel(noise),
            optimizer=None,
        ).fit(X, Y[:, a])
        ref_mean, ref_cov = reference.predict(X[:6], return_cov=True)
        np.testing.assert_allclose(mean[:, a], ref_mean, rtol=1e-8, atol=1e-10)
        latent = np.sqrt(np.clip(np.diag(ref_cov) - noise, 0.0, None))  # ours: no noise
        np.testing.assert_allclose(std[:, a], latent, rtol=1e-6, atol=1e-8)
    # each output has its own length scales: they were learned apart
    scales = [np.asarray(k.get_params()["k2__length_scale"]) for k in gp.kernels_[1:]]
    assert not np.allclose(scales[0], scales[1], rtol=1e-3)


def test_independent_outputs_with_a_constraint_are_admissible_and_described():
    X, Y = _three_outputs(9)  # (v cos phi, v sin phi, omega): in D_q but for the noise
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2),
        constraint=unicycle_constraint,
        output_covariance="independent",
        normalize_y=True,
        random_state=0,
    ).fit(X, Y)
    X_test = np.random.default_rng(1).uniform(-2, 2, size=(5, 3))
    A = unicycle_constraint(X_test)
    mean, cov = gp.predict(X_test, return_cov=True)
    assert violation(A, mean) < ADMISSIBLE
    for i in range(5):  # A_i Cov(f_i, f_j) = 0
        for j in range(5):
            assert np.abs(A[i] @ cov[i, :, j, :]).max() < ADMISSIBLE * np.abs(cov).max()
    assert violation(A, gp.sample_y(X_test, 4, random_state=0)) < ADMISSIBLE
    scales = gp.hyperparameters_["output_scales"]
    assert scales.shape == (3,) and np.all(scales > 0)
    np.testing.assert_array_equal(gp.hyperparameters_["output_correlation"], np.eye(3))
    assert {f"term_{r}__k2__length_scale" for r in (1, 2)} <= set(gp.hyperparameters_)


def test_the_unfitted_independent_prior_is_the_shared_prior():
    X = np.random.default_rng(2).uniform(-2, 2, size=(4, 3))
    kernel = C(1.5) * RBF([1.0] * 3)
    shared = NonholonomicGPRegressor(kernel, constraint=unicycle_constraint, n_targets=3)
    independent = clone(shared).set_params(output_covariance="independent")
    np.testing.assert_array_equal(
        independent.predict(X, return_cov=True)[1], shared.predict(X, return_cov=True)[1]
    )


class _LowFirstRun:
    """L-BFGS-B, except that the run from the given hyperparameters stops at its
    start: a first run that ends below the shared model's optimum."""

    def __init__(self):
        self.calls = 0

    def __call__(self, obj_func, initial_theta, bounds):
        import scipy.optimize

        self.calls += 1
        if self.calls == 2:  # the per-output model's run from the given copies
            return initial_theta, obj_func(initial_theta, eval_gradient=False)
        result = scipy.optimize.minimize(
            obj_func, initial_theta, method="L-BFGS-B", jac=True, bounds=bounds
        )
        return result.x, result.fun


@pytest.mark.parametrize("constraint", [None, _no_side_slip])
def test_independent_outputs_end_no_lower_than_the_shared_model(constraint, capsys):
    """'independent' also starts from the shared model's optimum (its point of the
    per-output model): its optimum's likelihood is at least the shared model's,
    even where the run from the given kernel's copies ends lower (here one that
    stops at its start); verbose says which run is which."""
    X, Y = _three_outputs(0, N=30)
    kernel = C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2)
    shared = NonholonomicGPRegressor(kernel, constraint=constraint).fit(X, Y)
    optimizer = _LowFirstRun()
    gp = NonholonomicGPRegressor(
        kernel, constraint=constraint, output_covariance="independent", optimizer=optimizer
    )
    gp.set_params(verbose=1).fit(X, Y)
    assert optimizer.calls == 3  # the shared model, then the two runs
    stopped = NonholonomicGPRegressor(
        kernel, constraint=constraint, output_covariance="independent", optimizer=None
    ).fit(X, Y)
    assert stopped.log_marginal_likelihood_value_ < shared.log_marginal_likelihood_value_
    # the stopping rule of two L-BFGS-B runs (shared alone, and inside the fit) apart
    assert gp.log_marginal_likelihood_value_ >= shared.log_marginal_likelihood_value_ - 1e-6
    out = capsys.readouterr().out
    assert "the shared model] optimiser run 1/1" in out
    assert "run 2/2 (from the optimum of the shared model)" in out


def test_independent_outputs_of_a_fixed_kernel_learn_their_scales():
    """A kernel with every hyperparameter fixed leaves the shared model nothing to
    optimise: the per-output scales are still learned (scipy refused the empty start)."""
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(30, 3))
    y = np.c_[np.cos(X[:, 2]), np.sin(X[:, 2]), 0.1 * X[:, 1]]
    kernel = C(1.0, "fixed") * RBF([1.0] * 3, "fixed") + WhiteKernel(1e-2, "fixed")
    gp = NonholonomicGPRegressor(kernel, output_covariance="independent").fit(X, y)
    scales = gp.hyperparameters_["output_scales"]
    assert scales[2] < 0.5 * min(scales[:2])  # the small third output has the small scale


@pytest.mark.parametrize("structure", ["diagonal", "full", 2])
def test_the_likelihood_takes_scikit_learns_kernel_theta(structure):
    """gp.log_marginal_likelihood(gp.kernel_.theta): W keeps its fitted value, as
    the learned constants do when theta leaves them out."""
    rng = np.random.default_rng(1)
    X, y = rng.normal(size=(25, 4)), rng.normal(size=(25, 4))
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF([1.0] * 4) + WhiteKernel(1e-1),
        constraint=rolling_disk_constraint,
        output_covariance=structure,
    ).fit(X, y)
    value, gradient = gp.log_marginal_likelihood(gp.kernel_.theta, eval_gradient=True)
    assert value == pytest.approx(gp.log_marginal_likelihood_value_, rel=1e-12)
    assert gradient.shape == gp.kernel_.theta.shape
    with pytest.raises(ValueError, match="kernels' 6 log-hyperparameters.*followed by W's"):
        gp.log_marginal_likelihood(gp.kernel_.theta[:-1])


def _oblique_problem():
    """One row of A and a metric, both smooth in q, n = 4 (outside probe 13c)."""
    rng = np.random.default_rng(0)
    F, c = rng.normal(size=(3, 1, 4, 2)), rng.normal(size=(3, 1, 4))
    B = np.random.default_rng(1).normal(size=(4, 4))

    def constraint(X):
        return (
            c[0]
            + np.sin(np.einsum("knd,Nd->Nkn", F[0], X)) * c[1]
            + np.cos(np.einsum("knd,Nd->Nkn", F[1], X)) * c[2]
        )

    def metric(X):
        L = B[None] * (1 + 0.5 * np.sin(1.3 * X[:, :1] + X[:, 1:2]))[:, :, None]
        return np.einsum("iab,icb->iac", L, L) + 0.3 * np.eye(4)

    rng = np.random.default_rng(1)
    X = rng.uniform(-1.5, 1.5, size=(25, 2))
    A, M = constraint(X), metric(X)
    M_inv = np.linalg.inv(M)
    P = (
        np.eye(4)
        - M_inv @ A.transpose(0, 2, 1) @ np.linalg.pinv(A @ M_inv @ A.transpose(0, 2, 1)) @ A
    )
    g = np.stack([np.sin(X @ rng.normal(size=2) + j) * (j + 1) + 1.5 * j for j in range(4)], 1)
    Y = np.einsum("iab,ib->ia", P, g) + 0.05 * rng.normal(size=(25, 4))
    return X, Y, constraint, metric


def test_a_first_step_where_the_gram_does_not_factor_does_not_end_the_run():
    """L-BFGS-B's first trial step here goes to the corner of the bounds, where the
    Gram matrix does not factor. Seen as +inf there, the run stopped at its start
    (3 evaluations, |gradient| 95, log likelihood -81.8) while W = I at the shared
    model's optimum gives 38.8: the undefined point must only make it step back."""
    X, Y, constraint, metric = _oblique_problem()
    kernel = C(1.0) * RBF([1.0, 1.0]) + WhiteKernel(0.05)
    common = dict(constraint=constraint, metric=metric)
    shared = NonholonomicGPRegressor(kernel, **common).fit(X, Y)
    diagonal = NonholonomicGPRegressor(kernel, output_covariance="diagonal", **common).fit(X, Y)
    # the diagonal model contains the shared optimum (W = I): its optimum is at least there
    assert diagonal.log_marginal_likelihood_value_ >= shared.log_marginal_likelihood_value_
    lml, gradient = diagonal.log_marginal_likelihood(diagonal._packing.vector(), eval_gradient=True)
    assert np.linalg.norm(gradient) < 1e-2 * (1 + abs(lml))  # a stationary point, not the start


def _locked(X):
    """Every velocity forbidden: A = I, D_q = {0} at every point."""
    return np.tile(np.eye(3), (len(X), 1, 1))


@pytest.mark.parametrize("estimator", [NonholonomicGPRegressor, SparseNonholonomicGPRegressor])
@pytest.mark.parametrize("structure", ["shared", "diagonal", "full", "independent", "pooled"])
def test_where_nothing_can_move_every_structure_predicts_the_zero_field(estimator, structure):
    """D_q = {0} at every training point: the only admissible field is f = 0, with
    no uncertainty; a learned W has nothing to act on (it reshaped an empty
    array into its rotated directions and raised numpy's error)."""
    rng = np.random.default_rng(0)
    X, Y = rng.uniform(-2, 2, (10, 3)), rng.normal(size=(10, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # y is all outside D_q, and nothing to optimise
        gp = estimator(
            C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2),
            constraint=_locked,
            output_covariance=structure,
        ).fit(X, Y)
    mean, std = gp.predict(X[:4], return_std=True)
    np.testing.assert_array_equal(mean, 0.0)
    np.testing.assert_array_equal(std, 0.0)


@pytest.mark.parametrize("structure", ["diagonal", "full", 1, 2])
def test_a_faint_term_is_its_start_scaled(structure):
    """OutputCovariance.faint(s): the packed W of s times the start's W (a list's
    extra terms start there from the first term's optimum)."""
    covariance = OutputCovariance(structure, 3)
    start = covariance.factor(covariance.initial())
    faint = covariance.factor(covariance.faint(1e-2))
    np.testing.assert_allclose(faint @ faint.T, 1e-2 * (start @ start.T), rtol=1e-12)
    assert np.all(covariance.bounds()[:, 0] <= covariance.faint(1e-2))


def test_a_term_that_is_not_learned_has_no_faint_start():
    assert OutputCovariance("shared", 3).faint(1e-2) is None
    assert OutputCovariance(np.eye(3), 3).faint(1e-2) is None


@pytest.mark.parametrize("estimator", [NonholonomicGPRegressor, SparseNonholonomicGPRegressor])
@pytest.mark.parametrize(
    "structure, joint",
    [
        ("diagonal", False),
        ("independent", False),
        (np.diag([1.0, 2.0, 3.0]), False),
        ("full", True),
        (["full", "diagonal"], True),
        (2, True),
    ],
    ids=["diagonal", "independent", "fixed diagonal", "full", "lmc", "rank 2"],
)
def test_without_a_constraint_the_layouts_follow_the_structure_not_the_fit(
    estimator, structure, joint
):
    """A learned full W starts at I, so optimizer=None ends diagonal: its layout was
    scikit-learn's (N, N, n) there and (N, n, N, n) after an optimiser run."""
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(25, 2))
    Y = np.c_[np.sin(X[:, 0]), np.cos(X[:, 1]), np.sin(X[:, 0]) + 0.1 * X[:, 1]]
    Y = Y + 0.05 * rng.normal(size=Y.shape)
    extra = {"n_inducing": 10} if estimator is SparseNonholonomicGPRegressor else {}
    X_test = rng.uniform(-2, 2, size=(5, 2))
    for optimizer in (None, "fmin_l_bfgs_b"):
        gp = estimator(
            C(1.0) * RBF([1.0] * 2) + WhiteKernel(0.05),
            output_covariance=structure,
            optimizer=optimizer,
            random_state=0,
            **extra,
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gp.fit(X, Y)
        _, cov = gp.predict(X_test, return_cov=True)
        assert cov.shape == ((5, 3, 5, 3) if joint else (5, 5, 3))


def test_clone_kernel_false_sets_every_terms_kernel():
    rng = np.random.default_rng(0)
    X, Y = rng.uniform(-2, 2, size=(30, 3)), rng.normal(size=(30, 3))
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF([1.0] * 3) + WhiteKernel(0.05),
        constraint=unicycle_constraint,
        output_covariance=["full", (1, C(0.5) * RBF(2.0))],
        optimizer=None,
    ).fit(X, Y)
    sizes = [kernel.theta.size for kernel in gp.kernels_]
    theta = np.concatenate([kernel.theta for kernel in gp.kernels_]) + 0.5
    gp.log_marginal_likelihood(theta, clone_kernel=False)
    np.testing.assert_array_equal(gp.kernel_.theta, theta[: sizes[0]])
    np.testing.assert_array_equal(gp.kernels_[1].theta, theta[sizes[0] :])


def test_the_unfitted_pooled_prior_is_twice_the_shared_prior():
    """'pooled' starts with W = I on its shared term and w_a = 1 on each own term:
    k I + sum_a k e_a e_a^T = 2 k I."""
    X = np.random.default_rng(2).uniform(-2, 2, size=(4, 3))
    kernel = C(1.5) * RBF([1.0] * 3)
    pooled = NonholonomicGPRegressor(
        kernel, constraint=unicycle_constraint, n_targets=3, output_covariance="pooled"
    )
    shared = clone(pooled).set_params(kernel=C(3.0) * RBF([1.0] * 3), output_covariance="shared")
    np.testing.assert_allclose(
        pooled.predict(X, return_cov=True)[1], shared.predict(X, return_cov=True)[1], rtol=1e-12
    )


def test_pooled_outputs_end_no_lower_than_their_faint_start_and_are_described():
    """'pooled' = a shared term (diagonal W) and one term of its own per output;
    the optimiser also runs from the shared term's optimum, the own terms faint
    (w_a = 1e-2, copies of its kernel): it ends no lower than that point."""
    X, Y = _three_outputs(9)
    kernel = C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2)
    common = dict(constraint=unicycle_constraint, normalize_y=True)
    gp = NonholonomicGPRegressor(kernel, output_covariance="pooled", **common).fit(X, Y)
    first = NonholonomicGPRegressor(kernel, output_covariance="diagonal", **common).fit(X, Y)
    signal = first.kernel_.k1  # C * RBF, without the noise
    faint = [first.output_covariance_] + [
        (np.diag(np.eye(3)[a]) * 1e-2, clone(signal)) for a in range(3)
    ]
    start = NonholonomicGPRegressor(
        first.kernel_, output_covariance=faint, optimizer=None, **common
    ).fit(X, Y)
    # the same point (its W's factored otherwise here): equal but for rounding
    rounding = 1e-10 * abs(start.log_marginal_likelihood_value_)
    assert gp.log_marginal_likelihood_value_ >= start.log_marginal_likelihood_value_ - rounding
    assert len(gp.kernels_) == 4 and gp.output_covariance_.shape == (4, 3, 3)
    for a, W in enumerate(gp.output_covariance_[1:]):  # each own term on its output
        np.testing.assert_array_equal(np.flatnonzero(W), [4 * a])
    # each output's prior std, of both parts together and of each
    described = gp.hyperparameters_
    shared, own = described["shared_scales"], described["own_scales"]
    assert shared.shape == own.shape == (3,) and np.all(own > 0)
    np.testing.assert_allclose(described["output_scales"] ** 2, shared**2 + own**2, rtol=1e-12)
    X_test = np.random.default_rng(1).uniform(-2, 2, size=(5, 3))
    assert violation(unicycle_constraint(X_test), gp.predict(X_test)) < ADMISSIBLE
