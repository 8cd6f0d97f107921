"""The sparse NH GP: a lower bound, exact when Z = X, admissible, linear in N."""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.gaussian_process.kernels import RBF, Matern, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.utils.estimator_checks import check_param_validation

from _reference import (
    SmoothConstraint,
    central_differences,
    constant_constraint,
    constraint_fields,
    parametrize_with_checks,
    sample_major,
    unicycle_constraint,
    violation,
)
from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor
from sknhgp._geometry._frames import Frames
from sknhgp._gp._sparse._bound import sparse_bound
from sknhgp._gp._sparse._rows import InMemoryRows, _pair_weights
from sknhgp.kernels import ActiveDims
from sknhgp.systems import VerticalRollingDisk

CONSTRAINTS = {
    "varying rank": SmoothConstraint(1, 2, 4, 2, 2, drop=True),
    "rank-deficient": SmoothConstraint(2, 2, 4, 3, 2),
    "constant": constant_constraint,
    "none": None,
}


def problem(seed=0, N=30):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(N, 2)), rng.normal(size=(N, 4)), rng.normal(size=(6, 2))


KERNEL = C(1.3) * RBF(1.5) + WhiteKernel(0.05)


@pytest.mark.parametrize("name", CONSTRAINTS)
def test_with_all_points_inducing_it_is_the_exact_gp(name):
    X, Y, X_test = problem()
    params = dict(constraint=CONSTRAINTS[name], optimizer=None, alpha=1e-3)
    kernel = C(1.3) * RBF(0.5) + WhiteKernel(0.05)  # K(X, X) well enough conditioned
    exact = NonholonomicGPRegressor(kernel, **params).fit(X, Y)
    sparse = SparseNonholonomicGPRegressor(kernel, n_inducing=len(X), **params).fit(X, Y)
    np.testing.assert_array_equal(sparse.inducing_points_, X)
    # agreement up to the 1e-10 jitter on K_uu, amplified by its conditioning
    assert sparse.log_marginal_likelihood_value_ == pytest.approx(
        exact.log_marginal_likelihood_value_, rel=1e-8
    )
    mean, std = exact.predict(X_test, return_std=True)
    sparse_mean, sparse_std = sparse.predict(X_test, return_std=True)
    np.testing.assert_allclose(sparse_mean, mean, atol=1e-7)
    np.testing.assert_allclose(sparse_std, std, atol=1e-7)
    np.testing.assert_allclose(
        sparse.predict(X_test, return_cov=True)[1],
        exact.predict(X_test, return_cov=True)[1],
        atol=1e-7,
    )


@pytest.mark.parametrize("name", CONSTRAINTS)
@pytest.mark.parametrize("n_inducing", [3, 10])
def test_is_a_lower_bound_with_the_right_gradient(name, n_inducing):
    X, Y, _ = problem(1)
    params = dict(constraint=CONSTRAINTS[name], optimizer=None, alpha=1e-3)
    exact = NonholonomicGPRegressor(KERNEL, **params).fit(X, Y)
    sparse = SparseNonholonomicGPRegressor(
        KERNEL, n_inducing=n_inducing, random_state=0, **params
    ).fit(X, Y)
    assert sparse.log_marginal_likelihood_value_ < exact.log_marginal_likelihood_value_
    theta = sparse.kernel_.theta + 0.2
    value, gradient = sparse.log_marginal_likelihood(theta, eval_gradient=True)
    assert value < exact.log_marginal_likelihood(theta)
    step = 1e-4  # K_uu's conditioning makes smaller steps round-off bound
    for p in range(theta.size):
        e = np.zeros_like(theta)
        e[p] = step
        fd = (
            sparse.log_marginal_likelihood(theta + e) - sparse.log_marginal_likelihood(theta - e)
        ) / (2 * step)
        assert gradient[p] == pytest.approx(fd, rel=1e-6, abs=1e-6)


def test_blocks_do_not_change_the_bound():
    X, Y, _ = problem(2, N=50)
    gp = SparseNonholonomicGPRegressor(
        KERNEL,
        constraint=CONSTRAINTS["varying rank"],
        n_inducing=7,
        random_state=0,
        optimizer=None,
    ).fit(X, Y)
    model = gp._model
    whole, blocked = (
        sparse_bound(
            InMemoryRows.of(X, model.training, model.data.noise_floor, block=size),
            [(gp.kernel_, None)],
            gp.inducing_points_,
            True,
        )
        for size in (1024, 7)
    )
    assert blocked.log_likelihood == pytest.approx(whole.log_likelihood, rel=1e-12)
    np.testing.assert_allclose(blocked.gradient, whole.gradient, rtol=1e-10)


def test_pair_functions_span_the_projector_entries():
    # the disk's P(phi) has 7 nonzero entries a <= b, spanned by 1, cos, sin, cos 2phi, sin 2phi
    disk = VerticalRollingDisk()
    X = np.random.default_rng(0).uniform(-3, 3, (200, 4))
    for A, n_functions in ((disk.constraint(X), 5), (CONSTRAINTS["varying rank"](X[:, :2]), 10)):
        basis = Frames.from_constraint(A)
        first, second, mix, functions = _pair_weights(basis)
        entries = basis.coupling_gram()[:, first, second].T
        assert functions.shape == (n_functions, len(X))
        np.testing.assert_allclose(mix @ functions, entries, rtol=0, atol=1e-13)


@settings(max_examples=40, deadline=None)
@given(constraint_fields(), st.integers(0, 2**32 - 1))
def test_pair_functions_are_nonnegative_so_every_gram_is_symmetric(field, seed):
    """The functions of P's entries are the trace (dim D_q) and f_r + 2 tr P, f_r
    of an orthonormal basis: nonnegative at every point, whatever the field, so
    the bound's weighted Grams are all symmetric products; they still give P."""
    constraint, d = field
    X = np.random.default_rng(seed).normal(size=(60, d))
    basis = Frames.from_constraint(constraint(X))
    first, second, mix, functions = _pair_weights(basis)
    entries = basis.coupling_gram()[:, first, second].T
    np.testing.assert_allclose(mix @ functions, entries, rtol=0, atol=1e-12)
    assert np.all(functions >= 0)
    # one of them is tr P_i = dim D_q
    assert np.any(np.all(np.abs(functions - basis.n_outputs + basis.rank) < 1e-12, axis=1))


def test_on_the_rolling_disk_with_all_points_inducing_it_is_the_exact_gp():
    disk = VerticalRollingDisk()
    X = np.random.default_rng(1).uniform(-3, 3, (40, 4))
    y = disk.true_field(X) + 0.05 * np.random.default_rng(2).normal(size=(40, 4))
    params = dict(constraint=disk.constraint, optimizer=None, alpha=1e-3)
    kernel = C(1.3) * RBF(0.7) + WhiteKernel(0.05)
    exact = NonholonomicGPRegressor(kernel, **params).fit(X, y)
    sparse = SparseNonholonomicGPRegressor(kernel, n_inducing=len(X), **params).fit(X, y)
    assert sparse.log_marginal_likelihood_value_ == pytest.approx(
        exact.log_marginal_likelihood_value_, rel=1e-8
    )
    np.testing.assert_allclose(sparse.predict(X[:5]), exact.predict(X[:5]), atol=1e-7)


def test_bound_gradient_is_accurate_when_K_uu_is_nearly_singular():
    # 60 inducing points on a length scale of 3 over [-3, 3]^2: cond(K_uu) ~ 1e14.
    # Through K_uu^{-1} the gradient was 10% off here; in whitened form it is exact.
    disk = VerticalRollingDisk()
    rng = np.random.default_rng(0)
    X = rng.uniform(-3, 3, (300, 4))
    y = disk.true_field(X) + 1e-3 * rng.normal(size=(300, 4))
    kernel = C(1.0) * ActiveDims(RBF([3.0, 3.0]), [2, 3]) + WhiteKernel(1e-6)
    gp = SparseNonholonomicGPRegressor(
        kernel, constraint=disk.constraint, n_inducing=60, random_state=0, optimizer=None
    ).fit(X, y)
    theta = gp.kernel_.theta
    _, gradient = gp.log_marginal_likelihood(theta, eval_gradient=True)
    h = 1e-4
    numeric = np.array(
        [
            (gp.log_marginal_likelihood(theta + h * e) - gp.log_marginal_likelihood(theta - h * e))
            / (2 * h)
            for e in np.eye(len(theta))
        ]
    )
    np.testing.assert_allclose(gradient, numeric, rtol=0, atol=1e-4 * np.abs(numeric).max())


def test_predictions_are_admissible_and_consistent():
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(200, 3))
    Y = np.column_stack([np.cos(X[:, 2]), np.sin(X[:, 2]), 0.3 * X[:, 0]])
    Y += 0.03 * rng.normal(size=Y.shape)
    gp = SparseNonholonomicGPRegressor(
        C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2),
        constraint=unicycle_constraint,
        n_inducing=60,
        random_state=0,
    ).fit(X, Y)
    assert gp.noise_variance_ == pytest.approx(0.03**2, rel=0.3)
    X_test = rng.uniform(-2, 2, size=(15, 3))
    A = unicycle_constraint(X_test)
    mean, std = gp.predict(X_test, return_std=True)
    cov = sample_major(gp.predict(X_test, return_cov=True)[1], mean)
    np.testing.assert_allclose(std**2, np.diag(cov).reshape(std.shape), rtol=1e-8, atol=1e-14)
    assert violation(A, mean) < 1e-10
    assert violation(A, cov.reshape(15, 3, 15, 3)) < 1e-10
    samples = gp.sample_y(X_test, 2000, random_state=0)
    assert violation(A, samples) < 1e-10
    np.testing.assert_allclose(np.cov(samples.reshape(45, -1)), cov, atol=0.1 * np.abs(cov).max())
    assert (
        np.mean(
            np.linalg.norm(
                mean
                - np.column_stack([np.cos(X_test[:, 2]), np.sin(X_test[:, 2]), 0.3 * X_test[:, 0]]),
                axis=1,
            )
        )
        < 0.05
    )


def test_inducing_point_choices():
    X, Y, _ = problem(3, N=40)
    base = dict(constraint=unicycle_constraint, optimizer=None, alpha=1e-2, n_inducing=6)
    X3, Y3 = np.column_stack([X, X[:, 0]]), Y[:, :3]
    subset = SparseNonholonomicGPRegressor(inducing_points="subset", random_state=0, **base)
    Z = subset.fit(X3, Y3).inducing_points_
    assert Z.shape == (6, 3) and all(any(np.array_equal(z, x) for x in X3) for z in Z)
    given = SparseNonholonomicGPRegressor(inducing_points=X3[:4], **base).fit(X3, Y3)
    np.testing.assert_array_equal(given.inducing_points_, X3[:4])
    with pytest.raises(ValueError, match="inducing_points must be a finite array of shape"):
        SparseNonholonomicGPRegressor(inducing_points=np.ones((4, 2)), **base).fit(X3, Y3)


# 50 inducing points for the check's 200 samples of a rough 10-d function: from the
# given kernel alone the bound's optimum explained y as noise (R^2 < 0.5, an expected
# failure of check_regressors_train); exact_start's run from the exact GP's optimum
# on the samples finds the signal.
@parametrize_with_checks([SparseNonholonomicGPRegressor(n_inducing=50)])
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


def test_param_validation():
    check_param_validation("SparseNonholonomicGPRegressor", SparseNonholonomicGPRegressor())


@pytest.mark.parametrize(
    "kernel",
    [
        C(1.0) * RBF([1.0, 1.5]) + WhiteKernel(0.05),
        C(1.0) * ActiveDims(RBF(1.2), [1]) + WhiteKernel(0.05),
        C(1.0) * Matern(1.2, nu=2.5) + WhiteKernel(0.05),  # input gradient by central differences
    ],
    ids=["RBF", "ActiveDims", "Matern"],
)
@pytest.mark.parametrize("name", ["varying rank", "constant"])
def test_bound_gradient_in_the_inducing_inputs_matches_finite_differences(kernel, name):
    X, Y, _ = problem(N=40)
    gp = SparseNonholonomicGPRegressor(
        kernel, constraint=CONSTRAINTS[name], n_inducing=8, optimizer=None, random_state=0
    ).fit(X, Y)
    point = np.concatenate([gp.kernel_.theta + 0.1, (gp.inducing_points_ + 0.05).ravel()])
    value, gradient = gp.log_marginal_likelihood(point, eval_gradient=True)
    assert value == gp.log_marginal_likelihood(point)
    h = 1e-6
    numeric = central_differences(gp.log_marginal_likelihood, point, h)
    np.testing.assert_allclose(gradient, numeric, rtol=1e-5, atol=1e-6 * np.abs(numeric).max())


def test_optimising_the_inducing_inputs_raises_the_bound():
    rng = np.random.default_rng(0)
    X, X_test = rng.uniform(-3, 3, size=(300, 2)), rng.uniform(-3, 3, size=(10, 2))
    Y = np.stack([np.sin(X[:, 0]), np.cos(X[:, 1]), X[:, 0] * 0.3, np.sin(X.sum(1))], 1)
    Y += 0.05 * rng.normal(size=Y.shape)
    # fixed hyperparameters, so that only the inducing inputs move
    kernel = C(1.0, "fixed") * RBF([1.5, 1.5], "fixed") + WhiteKernel(0.0025, "fixed")
    settings = {
        "constraint": CONSTRAINTS["varying rank"],
        "n_inducing": 6,
        "random_state": 0,
        "inducing_points": "subset",
    }
    fixed = SparseNonholonomicGPRegressor(kernel, **settings).fit(X, Y)
    moved = SparseNonholonomicGPRegressor(kernel, optimize_inducing=True, **settings).fit(X, Y)
    assert moved.log_marginal_likelihood_value_ > fixed.log_marginal_likelihood_value_ + 1.0
    assert not np.allclose(moved.inducing_points_, fixed.inducing_points_)
    span = X.max(axis=0) - X.min(axis=0)
    assert np.all(moved.inducing_points_ >= X.min(axis=0) - span - 1e-9)
    assert np.all(moved.inducing_points_ <= X.max(axis=0) + span + 1e-9)
    A = CONSTRAINTS["varying rank"](X_test)
    assert violation(A, moved.predict(X_test)) < 1e-10


@pytest.mark.parametrize(
    "Z, match",
    [
        (np.zeros((0, 2)), r"n >= 1; got shape \(0, 2\)"),
        (np.ones((3, 2)) + 0j, "inducing_points must be a real array"),
        (np.full((3, 2), "a"), "inducing_points must be a numeric array"),
    ],
    ids=["empty", "complex", "strings"],
)
def test_bad_inducing_points_are_named(Z, match):
    X, Y, _ = problem()
    with pytest.raises(ValueError, match=match):
        SparseNonholonomicGPRegressor(KERNEL, inducing_points=Z).fit(X, Y)


def _side_slip(X):
    phi = X[:, 2]
    return np.stack([np.sin(phi), -np.cos(phi), 0 * phi], axis=1)[:, None, :]


def test_the_likelihood_at_kernel_theta_keeps_the_fitted_inducing_inputs():
    """log_marginal_likelihood(kernel_.theta) after optimising the inducing inputs:
    they keep their fitted values, as documented (it used the inputs the fit
    started from: -2158 against the fit's 175; found by an outside probe), and
    after partial_fit too."""
    rng = np.random.default_rng(10)
    X = rng.uniform(-2, 2, (80, 3))
    Y = np.c_[np.cos(X[:, 2]), np.sin(X[:, 2]), np.sin(X[:, 0])] + 0.05 * rng.normal(size=(80, 3))
    start = np.full((4, 3), 1.9) + 0.01 * np.arange(4)[:, None]  # a corner: the fit moves them
    kernel = C(1.0) * RBF([1.0] * 3) + WhiteKernel(0.01)
    gp = SparseNonholonomicGPRegressor(
        kernel, constraint=_side_slip, inducing_points=start, optimize_inducing=True
    ).fit(X, Y)
    assert np.abs(gp.inducing_points_ - start).max() > 1.0
    theta, Z = gp.kernel_.theta, gp.inducing_points_
    value, gradient = gp.log_marginal_likelihood(theta, eval_gradient=True)
    full_value, full_gradient = gp.log_marginal_likelihood(np.r_[theta, Z.ravel()], True)
    assert value == full_value == pytest.approx(gp.log_marginal_likelihood_value_, rel=1e-12)
    np.testing.assert_array_equal(gradient, full_gradient[: theta.size])
    gp.partial_fit(X[:5] + 0.01, Y[:5])
    refit = SparseNonholonomicGPRegressor(
        gp.kernel_, constraint=_side_slip, inducing_points=Z, optimizer=None
    ).fit(np.r_[X, X[:5] + 0.01], np.r_[Y, Y[:5]])
    assert gp.log_marginal_likelihood(theta) == pytest.approx(
        refit.log_marginal_likelihood(theta), rel=1e-10
    )


def _unicycle_region(n_rows=500):
    """The user guide's partial_fit example: a unicycle over [-2, 2]^3, noise 0.01,
    64 inducing inputs over the whole region."""
    from sknhgp.systems import Unicycle

    system = Unicycle()
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(n_rows, 3))
    y = system.true_field(X) + 0.01 * rng.normal(size=(n_rows, 3))
    return system, X, y, rng.uniform(-2, 2, size=(64, 3))


def test_the_exact_start_keeps_the_fit_from_explaining_y_as_noise():
    """From the given kernel alone (length scales 1, noise 1e-3) the bound's trace
    term leads to length scales of 1e5 and y explained as noise (bound -822); the
    exact GP on 256 rows starts the optimiser where the bound is 4525, the bound at
    the exact GP's optimum on all the rows."""
    system, X, y, Z = _unicycle_region()
    kernel = 1.0 * RBF([1.0] * 3) + WhiteKernel(1e-3)
    common = dict(constraint=system.constraint, inducing_points=Z, random_state=0)
    with pytest.warns(UserWarning, match="explains y as noise"):
        alone = SparseNonholonomicGPRegressor(kernel, exact_start=0, **common).fit(X, y)
    gp = SparseNonholonomicGPRegressor(kernel, **common, verbose=1)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*explains y as noise")
        gp.fit(X, y)
    exact = NonholonomicGPRegressor(kernel, constraint=system.constraint).fit(X, y)
    at_exact_optimum = gp.log_marginal_likelihood(exact.kernel_.theta)
    # both are optima of smooth functions: equal to their stopping rules
    assert gp.log_marginal_likelihood_value_ >= at_exact_optimum - 1e-6 * abs(at_exact_optimum)
    assert gp.log_marginal_likelihood_value_ > alone.log_marginal_likelihood_value_ + 1e3
    X_test = np.random.default_rng(1).uniform(-2, 2, size=(200, 3))
    error = np.abs(gp.predict(X_test) - system.true_field(X_test)).mean()
    assert error < 0.1 * np.abs(system.true_field(X_test)).mean()


def test_the_exact_start_is_said_seeded_and_run_only_to_rescue(capsys):
    system, X, y, Z = _unicycle_region(300)
    kernel = 1.0 * RBF([1.0] * 3) + WhiteKernel(1e-3)
    make = lambda kernel, **kw: SparseNonholonomicGPRegressor(  # noqa: E731
        kernel, constraint=system.constraint, inducing_points=Z, random_state=0, **kw
    )
    first = make(kernel, verbose=1, exact_start=50).fit(X, y)  # the run collapses: rescued
    printed = capsys.readouterr().out
    assert "the exact GP on 50 rows" in printed and "(from the exact GP on 50 rows)" in printed
    again = make(kernel, exact_start=50).fit(X, y)
    np.testing.assert_array_equal(again.kernel_.theta, first.kernel_.theta)
    # from the optimum itself the run does not explain y as noise: no exact fit at all
    make(first.kernel_, verbose=1, exact_start=50).fit(X, y)
    printed = capsys.readouterr().out
    assert "no exact start: y is not explained as noise" in printed, printed
    assert "the exact GP on" not in printed


@pytest.mark.parametrize(
    "setting", [dict(constraint=None, random_state=1), dict(inducing_points="subset")]
)
def test_the_exact_start_rescues_a_collapse_whatever_the_bound_at_its_start(setting):
    """The bound at the exact GP's optimum can be below the collapsed run's end (-1044
    against -791, in probe 15a's case) while a run from it ends far above (1256): a
    first version ran from it only where its bound was the higher, and rescued
    neither (probe 15a). Here both collapse at -791 from the kernel's start."""
    from sknhgp.systems import Unicycle

    system = Unicycle(n_train=300)
    X, y = system.training_data(random_state=0)
    kernel = 1.0 * RBF([1.0] * 3) + WhiteKernel(1e-2)
    common = {"constraint": system.constraint, "n_inducing": 20, "random_state": 0, **setting}
    with pytest.warns(UserWarning, match="explains y as noise"):
        alone = SparseNonholonomicGPRegressor(kernel, **{**common, "exact_start": 0}).fit(X, y)
    gp = SparseNonholonomicGPRegressor(kernel, **common).fit(X, y)
    assert gp.log_marginal_likelihood_value_ > alone.log_marginal_likelihood_value_ + 1e3


def test_the_exact_starts_rows_are_a_random_subset_of_all():
    """Not the first rows (a log's first rows are where the robot starts), and no
    permutation of all N rows to draw them (rng.choice's; 400 MB at 5e7 rows)."""
    from sknhgp._gp._sparse._estimator import subset_data
    from sknhgp._gp._training import TrainingData

    N = 10**7
    X = np.arange(N, dtype=float)[:, None]
    data = TrainingData(X, X, np.zeros_like(X), np.zeros(N))
    subset = subset_data(data, 256, np.random.RandomState(0))
    rows = subset.X[:, 0]
    assert len(np.unique(rows)) == 256 and np.all(np.diff(rows) > 0)
    assert rows.max() > N / 2 and rows.min() < N / 2  # spread over all rows
    np.testing.assert_array_equal(subset.Y, subset.X)


def test_kmeans_inducing_inputs_do_not_depend_on_the_units_of_x():
    """Positions in km or in mm, the heading in rad: k-means on raw X clustered
    by the positions in mm and by the heading in km, so the sparse fit changed
    with the units (its bound from -34158 to -7718 at the same model). In units
    of each column's spread the centres are the same, converted."""
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-2, 2, (300, 2)), rng.uniform(-np.pi, np.pi, 300)])
    centres = []
    for unit in (1e-3, 1.0, 1e3):
        scale = np.array([unit, unit, 1.0])
        gp = SparseNonholonomicGPRegressor(n_inducing=12, random_state=0)
        centres.append(gp._inducing_inputs(X * scale) / scale)
    np.testing.assert_allclose(centres[0], centres[1], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(centres[2], centres[1], rtol=1e-10, atol=1e-12)
