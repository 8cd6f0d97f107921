"""The sparse GP on dask arrays: the in-process fit, summed chunk by chunk elsewhere."""

import pickle
import sys
import types

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from _reference import (
    AffineConstraint,
    MetricField,
    Nominal,
    SmoothConstraint,
    assert_same_optimum,
    constant_constraint,
    converged,
    rolling_disk_constraint,
    rolling_disk_field,
    violation,
)
from sknhgp import (
    AdaptedCoordinatesGPRegressor,
    NonholonomicGPRegressor,
    SparseNonholonomicGPRegressor,
)
from sknhgp.kernels import ActiveDims

# the test data are not admissible: their off-distribution part is signal, not noise
pytestmark = pytest.mark.filterwarnings("ignore:The part of y outside D_q")

da = pytest.importorskip("dask.array")
dask = pytest.importorskip("dask")

KERNEL = C(1.3) * RBF(1.5) + WhiteKernel(0.05)
# The disk's field depends on its angles only: no flat direction, a well-posed optimum.
DISK_KERNEL = C(1.0) * ActiveDims(RBF([1.0, 1.0]), [2, 3]) + WhiteKernel(1e-2)

CASES = {
    "varying rank": dict(constraint=SmoothConstraint(1, 2, 4, 2, 2, drop=True)),
    "constant": dict(constraint=constant_constraint),
    "none": dict(constraint=None),
    "affine, metric, prior mean, normalised": dict(
        constraint=AffineConstraint(SmoothConstraint(2, 2, 4, 2, 2), 4),
        metric=MetricField(0, 2, 4),
        prior_mean=Nominal(4),
        normalize_y=True,
    ),
    "normalised, one frame": dict(constraint=constant_constraint, normalize_y=True),
    "normalised, no constraint": dict(constraint=None, normalize_y=True),
}


@pytest.fixture(autouse=True)
def synchronous():
    """The quick tests run the graph in this process (the cluster tests are slow)."""
    with dask.config.set(scheduler="synchronous"):
        yield


def problem(seed=0, N=300):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(N, 2))
    Y = np.column_stack([np.sin(X[:, 0]), np.cos(X[:, 1]), X[:, 0] * X[:, 1], X[:, 1]])
    return X, 3.0 * Y + 0.1 * rng.normal(size=Y.shape) + 2.0


def chunked(*arrays, rows=70):  # uneven chunks: 70, 70, ..., the rest
    return [da.from_array(a, chunks=(rows,) + a.shape[1:]) for a in arrays]


def disk_problem(N, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-3, 3, (N, 4))
    return X, rolling_disk_field(X) + 0.03 * rng.normal(size=(N, 4))


@pytest.mark.parametrize("name", CASES)
def test_the_bound_and_its_gradient_are_the_in_process_ones(name):
    X, Y = problem()
    params = dict(n_inducing=12, random_state=0, optimizer=None, alpha=1e-3, **CASES[name])
    local = SparseNonholonomicGPRegressor(KERNEL, **params).fit(X, Y)
    spread = SparseNonholonomicGPRegressor(KERNEL, **params).fit(*chunked(X, Y))
    np.testing.assert_array_equal(spread.inducing_points_, local.inducing_points_)
    for attribute in ("_y_train_mean", "_y_train_std"):
        np.testing.assert_allclose(
            getattr(spread, attribute), getattr(local, attribute), rtol=1e-12, atol=1e-14
        )
    theta = local.kernel_.theta + 0.3
    value, gradient = local.log_marginal_likelihood(theta, eval_gradient=True)
    spread_value, spread_gradient = spread.log_marginal_likelihood(theta, eval_gradient=True)
    assert spread_value == pytest.approx(value, rel=1e-12)
    np.testing.assert_allclose(spread_gradient, gradient, rtol=1e-9, atol=1e-9 * abs(value))


@pytest.mark.parametrize("name", CASES)
def test_partial_fit_of_a_fit_on_dask_arrays_is_the_in_process_one(name):
    # in-memory batches become row chunks: the model equals the in-process
    # partial_fit (whose equality with fit tests/test_sparse_online.py shows)
    X, Y = problem(N=180)
    X_test = problem(seed=1, N=9)[0]
    params = dict(n_inducing=12, random_state=0, optimizer=None, alpha=1e-3, **CASES[name])
    local = SparseNonholonomicGPRegressor(KERNEL, **params).fit(X[:120], Y[:120])
    spread = SparseNonholonomicGPRegressor(KERNEL, **params).fit(*chunked(X[:120], Y[:120]))
    for start, stop in ((120, 150), (150, 151), (151, 180)):
        local.partial_fit(X[start:stop], Y[start:stop])
        assert spread.partial_fit(X[start:stop], Y[start:stop]) is spread
    assert isinstance(spread.X_train_, da.Array) and isinstance(spread.y_train_, da.Array)
    np.testing.assert_array_equal(spread.X_train_.compute(), X)
    np.testing.assert_array_equal(spread.y_train_.compute(), Y)
    # sums over the rows in another order: the rounding of the fits' comparison
    for got, expected in zip(spread.predict(X_test, return_std=True), local.predict(X_test, True)):
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12 * np.abs(expected).max())
    assert spread.log_marginal_likelihood_value_ == pytest.approx(
        local.log_marginal_likelihood_value_, rel=1e-12
    )
    theta = local.kernel_.theta + 0.3  # the bound of every sample, at other hyperparameters
    value, gradient = local.log_marginal_likelihood(theta, eval_gradient=True)
    spread_value, spread_gradient = spread.log_marginal_likelihood(theta, eval_gradient=True)
    assert spread_value == pytest.approx(value, rel=1e-12)
    np.testing.assert_allclose(spread_gradient, gradient, rtol=1e-9, atol=1e-9 * abs(value))


def test_partial_fit_of_a_fit_on_dask_arrays_refuses_changed_parameters():
    X, Y = problem(N=100)
    gp = SparseNonholonomicGPRegressor(KERNEL, n_inducing=8, random_state=0, optimizer=None)
    gp.fit(*chunked(X[:80], Y[:80]))
    before = gp.predict(X[:5])
    gp.set_params(constraint=constant_constraint)
    with pytest.raises(ValueError, match="constraint changed since the fit"):
        gp.partial_fit(X[80:], Y[80:])
    np.testing.assert_array_equal(gp.predict(X[:5]), before)
    gp.set_params(constraint=None, alpha=1e-3)  # the new samples' noise floor may change
    gp.partial_fit(X[80:], Y[80:])
    assert gp.X_train_.shape == (100, 2)


def test_refit_every_of_a_fit_on_dask_arrays_refits_on_dask():
    X, Y = problem(N=160)
    params = dict(n_inducing=12, random_state=0, alpha=1e-3, refit_every=20, optimizer=converged)
    local = SparseNonholonomicGPRegressor(KERNEL, **params).fit(X[:120], Y[:120])
    spread = SparseNonholonomicGPRegressor(KERNEL, **params).fit(*chunked(X[:120], Y[:120]))
    for batch in (slice(120, 130), slice(130, 160)):  # 10 added: kept; 40: re-optimised
        local.partial_fit(X[batch], Y[batch])
        spread.partial_fit(X[batch], Y[batch])
        assert spread._added_since_optimised == local._added_since_optimised
    assert spread._added_since_optimised == 0 and isinstance(spread.X_train_, da.Array)
    # both re-optimised on all 160 from the same point, the inducing inputs kept
    np.testing.assert_array_equal(spread.inducing_points_, local.inducing_points_)
    assert_same_optimum(local, spread)


def test_an_optimiser_evaluation_of_the_bound_and_gradient_is_one_graph():
    # the gradient's pass needs Sigma of the first: a worker solves it inside the
    # same graph, so the client submits one computation per evaluation
    from dask.callbacks import Callback

    X, Y = problem()
    gp = SparseNonholonomicGPRegressor(KERNEL, n_inducing=6, random_state=0, optimizer=None)
    gp.fit(*chunked(X, Y))
    theta = gp.kernel_.theta + 0.2
    streamed = gp.log_marginal_likelihood(theta, eval_gradient=True)
    graphs = []
    with gp._model.optimising():  # the rows kept, as while the optimiser runs
        with Callback(start=lambda dsk: graphs.append(len(dsk))):
            kept = gp.log_marginal_likelihood(theta, eval_gradient=True)
    assert len(graphs) == 1
    assert kept[0] == pytest.approx(streamed[0], rel=1e-13)
    np.testing.assert_allclose(kept[1], streamed[1], rtol=1e-10)


def test_the_gradient_in_the_inducing_inputs_is_the_in_process_one():
    X, Y = problem(1)
    params = dict(n_inducing=8, random_state=0, optimizer=None, optimize_inducing=True)
    params["constraint"] = CASES["varying rank"]["constraint"]
    local = SparseNonholonomicGPRegressor(KERNEL, **params).fit(X, Y)
    spread = SparseNonholonomicGPRegressor(KERNEL, **params).fit(*chunked(X, Y))
    point = np.concatenate([local.kernel_.theta, local.inducing_points_.ravel() + 0.05])
    value, gradient = local.log_marginal_likelihood(point, eval_gradient=True)
    spread_value, spread_gradient = spread.log_marginal_likelihood(point, eval_gradient=True)
    assert spread_value == pytest.approx(value, rel=1e-12)
    np.testing.assert_allclose(spread_gradient, gradient, rtol=1e-9, atol=1e-9 * abs(value))


@pytest.mark.parametrize("choice", ["kmeans", "subset"])
def test_a_fit_on_dask_arrays_is_the_in_process_fit(choice):
    X, Y = disk_problem(2000)
    params = dict(
        constraint=rolling_disk_constraint,
        n_inducing=25,
        inducing_points=choice,
        random_state=3,
    )
    # optimised: scipy's default stopping rule (ftol 2.2e-9 of the bound) lets two
    # fits whose sums differ in the last bits stop 1e-6 apart in theta, 1.3e-8 in
    # the mean; run to convergence, the optima agree to the gradients' rounding
    local = SparseNonholonomicGPRegressor(DISK_KERNEL, optimizer=converged, **params).fit(X, Y)
    spread = SparseNonholonomicGPRegressor(DISK_KERNEL, optimizer=converged, **params)
    spread.fit(*chunked(X, Y, rows=300))
    np.testing.assert_array_equal(spread.inducing_points_, local.inducing_points_)
    assert_same_optimum(local, spread)
    # at one theta, the same posterior to rounding (sums over the rows in chunks, in
    # another order: 3e-12 measured)
    local = SparseNonholonomicGPRegressor(local.kernel_, optimizer=None, **params).fit(X, Y)
    spread = SparseNonholonomicGPRegressor(local.kernel, optimizer=None, **params)
    spread.fit(*chunked(X, Y, rows=300))
    X_test = np.random.default_rng(1).uniform(-3, 3, (50, 4))
    mean, std = spread.predict(X_test, return_std=True)
    local_mean, local_std = local.predict(X_test, return_std=True)
    np.testing.assert_allclose(mean, local_mean, rtol=0, atol=1e-10)
    np.testing.assert_allclose(std, local_std, rtol=0, atol=1e-10)
    assert violation(rolling_disk_constraint(X_test), mean) < 1e-12
    # the fitted estimator keeps the dask arrays, not a copy of the rows
    assert isinstance(spread.X_train_, da.Array) and spread.n_features_in_ == 4
    again = pickle.loads(pickle.dumps(spread))
    np.testing.assert_array_equal(again.predict(X_test), spread.predict(X_test))


def test_a_fit_at_fixed_hyperparameters_is_the_in_process_fit():
    # optimizer=None: the same bound, posterior and predictions to rounding (two
    # optimiser runs would agree only to the stopping rule)
    X, Y = disk_problem(3000)
    params = dict(constraint=rolling_disk_constraint, n_inducing=30, random_state=0)
    local = SparseNonholonomicGPRegressor(DISK_KERNEL, optimizer=None, **params).fit(X, Y)
    spread = SparseNonholonomicGPRegressor(DISK_KERNEL, optimizer=None, **params)
    spread.fit(*chunked(X, Y, rows=700))
    assert spread.log_marginal_likelihood_value_ == pytest.approx(
        local.log_marginal_likelihood_value_, rel=1e-12
    )
    X_test = np.random.default_rng(1).uniform(-3, 3, (50, 4))
    mean, std = spread.predict(X_test, return_std=True)
    local_mean, local_std = local.predict(X_test, return_std=True)
    np.testing.assert_allclose(mean, local_mean, rtol=0, atol=1e-10)
    np.testing.assert_allclose(std, local_std, rtol=0, atol=1e-10)


def test_the_gradient_near_an_ill_conditioned_optimum_is_the_in_process_one():
    # 32 inducing points on the disk's 2e4 points: cond(K_uu) = 2e9. In process
    # the rows are one block, on dask eight chunks; the gradient agrees to 2e-7
    # (8e-5 when its adjoint was pulled back through L_uu^-1 before the
    # whitened parts were combined: a rounding cond(L_uu) = 5e4 times larger)
    X, Y = disk_problem(20000)
    params = dict(constraint=rolling_disk_constraint, n_inducing=32, random_state=0, optimizer=None)
    theta = np.array([-2.0978, 0.9579, 0.7538, -6.9937])  # near the bound's optimum
    local = SparseNonholonomicGPRegressor(DISK_KERNEL, **params).fit(X, Y)
    spread = SparseNonholonomicGPRegressor(DISK_KERNEL, **params).fit(*chunked(X, Y, rows=2500))
    value, gradient = local.log_marginal_likelihood(theta, eval_gradient=True)
    spread_value, spread_gradient = spread.log_marginal_likelihood(theta, eval_gradient=True)
    assert spread_value == pytest.approx(value, rel=1e-12)
    np.testing.assert_allclose(spread_gradient, gradient, rtol=0, atol=1e-6)


def test_one_dimensional_y_and_per_sample_alpha():
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, (400, 1))
    y = np.sin(2 * X[:, 0]) + 0.1 * rng.normal(size=400)
    alpha = rng.uniform(1e-3, 1e-2, 400)
    params = dict(n_inducing=10, random_state=0, alpha=alpha, optimizer=converged)
    local = SparseNonholonomicGPRegressor(KERNEL, **params).fit(X, y)
    spread = SparseNonholonomicGPRegressor(KERNEL, **params).fit(*chunked(X, y, rows=90))
    assert_same_optimum(local, spread)
    assert spread.predict(X[:5]).shape == (5,)
    # at one theta, the same posterior to rounding (scipy's default stopping rule
    # would leave the optimised fits 1e-6 apart in theta)
    params["optimizer"] = None
    local = SparseNonholonomicGPRegressor(local.kernel_, **params).fit(X, y)
    spread = SparseNonholonomicGPRegressor(local.kernel, **params).fit(*chunked(X, y, rows=90))
    np.testing.assert_allclose(spread.predict(X[:5]), local.predict(X[:5]), atol=1e-10)
    # alpha itself as a dask array of the samples' chunks
    params["alpha"] = da.from_array(alpha, chunks=90)
    spread_alpha = SparseNonholonomicGPRegressor(local.kernel, **params).fit(
        *chunked(X, y, rows=90)
    )
    np.testing.assert_allclose(spread_alpha.predict(X[:5]), local.predict(X[:5]), atol=1e-10)
    assert spread_alpha.log_marginal_likelihood_value_ == pytest.approx(
        local.log_marginal_likelihood_value_, rel=1e-12
    )


def fitted_estimators():
    X, Y = disk_problem(120)
    common = dict(optimizer=None)
    return [
        NonholonomicGPRegressor(KERNEL, constraint=rolling_disk_constraint, **common).fit(X, Y),
        SparseNonholonomicGPRegressor(
            KERNEL, constraint=rolling_disk_constraint, n_inducing=30, random_state=0, **common
        ).fit(X, Y),
        AdaptedCoordinatesGPRegressor(KERNEL, basis=_disk_basis, **common).fit(X, Y),
        NonholonomicGPRegressor(KERNEL, constraint=rolling_disk_constraint),  # the prior
    ]


def _disk_basis(X):
    phi = X[:, 2]
    B = np.zeros((X.shape[0], 4, 2))
    B[:, 0, 0], B[:, 1, 0], B[:, 3, 0], B[:, 2, 1] = np.cos(phi), np.sin(phi), 1.0, 1.0
    return B


@pytest.mark.parametrize(
    "estimator", fitted_estimators(), ids=["exact", "sparse", "adapted", "prior"]
)
def test_predicting_a_dask_array_gives_dask_arrays_of_the_same_values(estimator):
    X_test = np.random.default_rng(2).uniform(-3, 3, (257, 4))
    (lazy,) = chunked(X_test, rows=64)
    mean, std = estimator.predict(lazy, return_std=True)
    assert isinstance(mean, da.Array) and isinstance(std, da.Array)
    assert mean.chunks[0] == lazy.chunks[0]
    expected_mean, expected_std = estimator.predict(X_test, return_std=True)
    np.testing.assert_allclose(mean.compute(), expected_mean, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(std.compute(), expected_std, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(estimator.predict(lazy).compute(), expected_mean, atol=1e-15)
    observed = estimator.predict_y(lazy, return_std=True)[1]
    np.testing.assert_allclose(
        observed.compute(), estimator.predict_y(X_test, return_std=True)[1], atol=1e-15
    )


def test_bad_dask_input_gets_clear_errors_and_the_estimator_is_unchanged():
    X, Y = problem()
    gp = SparseNonholonomicGPRegressor(KERNEL, n_inducing=5, random_state=0, optimizer=None)
    gp.fit(X, Y)
    before = pickle.dumps(gp)
    bad_X = X.copy()
    bad_X[250, 1] = np.nan
    lazy_X, lazy_Y = chunked(X, Y)
    cases = [
        ((chunked(bad_X)[0], lazy_Y), "Input X contains NaN"),
        ((lazy_X, lazy_Y[:-1]), r"y must have shape .* n_samples = 300"),
        ((lazy_X[lazy_X[:, 0] > 0], lazy_Y), "unknown chunk sizes"),
        ((lazy_X, lazy_Y.astype(complex)), "real numeric array"),
    ]
    for (X_fit, Y_fit), message in cases:
        with pytest.raises(ValueError, match=message):
            gp.fit(X_fit, Y_fit)
        assert pickle.dumps(gp) == before
    with pytest.raises(ValueError, match="constraint"):
        clone(gp).set_params(constraint=_raising).fit(lazy_X, lazy_Y)
    with pytest.raises(ValueError, match="The number of targets"):
        clone(gp).set_params(n_targets=3).fit(lazy_X, lazy_Y)
    no_noise = clone(gp).set_params(kernel=C(1.0) * RBF(1.0), alpha=0.0)
    with pytest.raises(ValueError, match="alpha=0 and the kernel has no WhiteKernel"):
        no_noise.set_params(constraint=constant_constraint).fit(lazy_X, lazy_Y)
    with pytest.raises(ValueError, match="return_cov=True is not available for a dask array"):
        gp.predict(lazy_X, return_cov=True)
    # as documented: they gathered every chunk (found by an outside probe)
    with pytest.raises(ValueError, match="sample_y is not available for a dask array X"):
        gp.sample_y(lazy_X)
    with pytest.raises(ValueError, match="a sample path is not available for a dask array X"):
        gp.sample_path(random_state=0)(lazy_X)
    with pytest.raises(ValueError, match="X has 3 features"):
        gp.predict(da.zeros((10, 3), chunks=5))
    with pytest.raises(ValueError, match=r"real numeric array .*\(Complex data not supported\)"):
        gp.predict(lazy_X.astype(complex) + 1j, return_std=True)  # not its real part
    nan_query = gp.predict(chunked(bad_X)[0])  # lazy: the error comes with the values
    with pytest.raises(ValueError, match="Input X contains NaN"):
        nan_query.compute()


def test_a_dask_dataframe_is_refused_rather_than_computed(monkeypatch):
    # dask.dataframe needs pyarrow, which the test extra leaves out: a stand-in module
    frames = types.ModuleType("dask.dataframe")
    frames.DataFrame = type("DataFrame", (), {})
    frames.Series = type("Series", (), {})
    monkeypatch.setitem(sys.modules, "dask.dataframe", frames)
    X, Y = problem()
    gp = SparseNonholonomicGPRegressor(KERNEL, n_inducing=5, optimizer=None)
    with pytest.raises(TypeError, match=r"X is a dask DataFrame: .*to_dask_array\(lengths=True\)"):
        gp.fit(frames.DataFrame(), Y)
    with pytest.raises(TypeError, match="y is a dask Series"):
        gp.fit(X, frames.Series())
    assert not hasattr(gp, "kernel_")


def _raising(X):
    raise RuntimeError("no contact model here")


@pytest.mark.slow
def test_a_local_cluster_gives_the_in_process_fit():
    distributed = pytest.importorskip("distributed")
    X, Y = disk_problem(20000)
    # 32 inducing points: K_uu's condition number (1.7e9 here) bounds how well the
    # gradient, hence where the optimiser stops, is known (48 points: 1e11, 6e-6;
    # the centres of random_state=0, at 3.9e10, let the optima lie 1.5e-6 apart)
    params = dict(
        constraint=rolling_disk_constraint, n_inducing=32, random_state=1, optimizer=converged
    )
    local = SparseNonholonomicGPRegressor(DISK_KERNEL, **params).fit(X, Y)
    fixed = dict(params, optimizer=None)
    X_test = np.random.default_rng(1).uniform(-3, 3, (3000, 4))
    with (
        dask.config.set(scheduler=None),
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster),
    ):
        spread = SparseNonholonomicGPRegressor(DISK_KERNEL, **params).fit(*chunked(X, Y, rows=2500))
        assert_same_optimum(local, spread)
        # at one theta, the same posterior to rounding
        spread = SparseNonholonomicGPRegressor(local.kernel_, **fixed)
        spread.fit(*chunked(X, Y, rows=2500))
        mean, std = spread.predict(chunked(X_test, rows=1000)[0], return_std=True)
        mean, std = mean.compute(), std.compute()
    local = SparseNonholonomicGPRegressor(local.kernel_, **fixed).fit(X, Y)
    local_mean, local_std = local.predict(X_test, return_std=True)
    np.testing.assert_allclose(mean, local_mean, rtol=0, atol=1e-10)
    np.testing.assert_allclose(std, local_std, rtol=0, atol=1e-10)


@pytest.mark.parametrize("name", ["varying rank", "normalised, one frame"])
def test_empty_chunks_of_a_boolean_filter_add_nothing(name):
    """A boolean filter, then compute_chunk_sizes(), leaves chunks of no rows: the
    fit is the in-process fit of the rows kept (fixed hyperparameters: the bound
    and its gradient, not two optimiser runs)."""
    X, Y = problem()
    keep = np.ones(len(X), bool)
    keep[70:140] = False  # the second chunk, whole
    keep[280:] = False  # the last chunk, whole
    lazy_X, lazy_Y, lazy_keep = chunked(X, Y, keep)
    lazy_X, lazy_Y = lazy_X[lazy_keep], lazy_Y[lazy_keep]
    lazy_X.compute_chunk_sizes()
    lazy_Y.compute_chunk_sizes()
    assert 0 in lazy_X.chunks[0]
    params = dict(n_inducing=12, random_state=0, optimizer=None, alpha=1e-3, **CASES[name])
    local = SparseNonholonomicGPRegressor(KERNEL, **params).fit(X[keep], Y[keep])
    spread = SparseNonholonomicGPRegressor(KERNEL, **params).fit(lazy_X, lazy_Y)
    theta = local.kernel_.theta + 0.3
    value, gradient = local.log_marginal_likelihood(theta, eval_gradient=True)
    spread_value, spread_gradient = spread.log_marginal_likelihood(theta, eval_gradient=True)
    assert spread_value == pytest.approx(value, rel=1e-12)
    np.testing.assert_allclose(spread_gradient, gradient, rtol=1e-9, atol=1e-9 * abs(value))
    mean = spread.predict(lazy_X)  # and a prediction on the filtered rows
    np.testing.assert_allclose(mean.compute(), local.predict(X[keep]), rtol=1e-9, atol=1e-12)


def _no_direction(X):
    return np.tile(np.eye(4), (len(X), 1, 1))


def test_a_constraint_that_leaves_no_direction_anywhere_is_warned_of():
    X, Y = disk_problem(150)
    gp = SparseNonholonomicGPRegressor(KERNEL, constraint=_no_direction, n_inducing=8)
    with pytest.warns(UserWarning, match="no admissible direction at any training sample"):
        gp.fit(*chunked(X, Y))


def _transposed(block):
    return np.ascontiguousarray(block.T)


def test_a_chunk_not_of_its_declared_shape_is_refused_not_reshaped():
    # its last block of y computes transposed, (4, 25) for (25, 4): reshaped into
    # place, it gave a wrong model (found by an outside probe); dask refuses it too
    X, Y = disk_problem(100)
    parts = [da.from_array(Y[:75], chunks=25)]
    late = dask.delayed(_transposed)(Y[75:])
    parts.append(da.from_delayed(late, shape=(25, 4), dtype=float))
    lazy_Y = da.concatenate(parts)
    gp = SparseNonholonomicGPRegressor(
        KERNEL, constraint=rolling_disk_constraint, n_inducing=8, optimizer=None
    )
    with pytest.raises(ValueError, match=r"a chunk of y computed to shape \(4, 25\) beside 25"):
        gp.fit(da.from_array(X, chunks=25), lazy_Y)


_READS = []


def _counted(block, block_info=None):
    """The block, its reading recorded when it is the last chunk (one per pass)."""
    if block_info[None]["chunk-location"][0] == block_info[None]["num-chunks"][0] - 1:
        _READS.append(1)
    return block


def test_the_inducing_inputs_bounds_cost_one_pass_over_the_data():
    # X's minimum and maximum were two passes (found by an outside probe)
    X, Y = disk_problem(100)
    lazy_X = da.from_array(X, chunks=25).map_blocks(_counted, dtype=float)
    passes = {}
    for optimize_inducing in (False, True):
        _READS.clear()
        with dask.config.set(scheduler="synchronous"):
            SparseNonholonomicGPRegressor(
                KERNEL,
                constraint=rolling_disk_constraint,
                inducing_points=X[:8],
                optimize_inducing=optimize_inducing,
                optimizer=None,
            ).fit(lazy_X, da.from_array(Y, chunks=25))
        passes[optimize_inducing] = len(_READS)
    assert passes[True] == passes[False] + 1
