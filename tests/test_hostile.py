"""Hostile probes of the three estimators, through the public API only.

Every test states the behaviour a demanding scikit-learn user expects:

1. fit is all-or-nothing: a failed (re)fit leaves a fitted estimator
   predicting exactly as before and an unfitted one unfitted;
2. test points whose constraint has another rank than the training points'
   get the posterior of the naive ambient formula, admissible;
3. no fit returns a model that predicts NaN;
4. ``copy_X_train=True`` protects the model from the caller's arrays;
5. callables that write into their X argument corrupt nothing;
6. ``rollout`` of a NaN field raises instead of hanging (or returning NaN);
7. bad input gets a ValueError or TypeError naming the argument;
8. guard-rail warnings, raised once and attributed to the user's line.

No test reads a private attribute. The naive posterior of item 2 shares no
code with sknhgp. An autouse fixture (at the end) fails any test, at
teardown, in which a warning is attributed to a file inside sknhgp/.
"""

import copy
import functools
import inspect
import os
import re
import sys
import threading
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from sklearn.base import BaseEstimator, clone
from sklearn.exceptions import NotFittedError
from sklearn.gaussian_process.kernels import RBF, Kernel, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.utils.validation import check_is_fitted

import sknhgp
from sknhgp import (
    AdaptedCoordinatesGPRegressor,
    NonholonomicGPRegressor,
    SparseNonholonomicGPRegressor,
    rollout,
)
from sknhgp.constraints import Parametric
from sknhgp.kernels import ActiveDims
from sknhgp.metrics import paper_metrics
from sknhgp.systems import Unicycle, VerticalRollingDisk

KINDS = ["exact", "sparse", "adapted"]
PACKAGE_DIR = os.path.dirname(os.path.abspath(sknhgp.__file__))
THIS_FILE = os.path.abspath(__file__)


# --------------------------------------------------------------------------- helpers
@functools.cache
def cached_unicycle_data(n_train=30, noise=0.03, seed=0):
    system = Unicycle(n_train=n_train, noise=noise)
    X, y = system.training_data(random_state=seed)
    return system, X, y


def unicycle_data(n_train=30, noise=0.03, seed=0):
    """A fresh copy of small unicycle data (float64, C-contiguous): system, X, y, X_test."""
    system, X, y = cached_unicycle_data(n_train, noise, seed)
    rng = np.random.default_rng(seed + 1)
    X_test = X[:6] + 0.1 * rng.standard_normal((6, X.shape[1]))
    return system, X.copy(), y.copy(), np.ascontiguousarray(X_test)


@functools.cache
def cached_disk_data(n_train=40, seed=0):
    system = VerticalRollingDisk(n_train=n_train)
    X, y = system.training_data(random_state=seed)
    return system, X, y


def disk_data(n_train=40, seed=0):
    system, X, y = cached_disk_data(n_train, seed)
    return system, X.copy(), y.copy()


def unicycle_kernel():
    return 1.0 * RBF([1.0, 1.0, 1.0]) + WhiteKernel(1e-2)


def make(kind, constraint=None, basis=None, **params):
    """One of the three estimators; the adapted one takes the basis."""
    if kind == "exact":
        params.pop("n_inducing", None)
        return NonholonomicGPRegressor(constraint=constraint, **params)
    if kind == "sparse":
        params.setdefault("n_inducing", 12)
        params.setdefault("random_state", 0)
        return SparseNonholonomicGPRegressor(constraint=constraint, **params)
    assert kind == "adapted"
    params.pop("metric", None)
    params.pop("n_inducing", None)
    return AdaptedCoordinatesGPRegressor(basis=basis, **params)


class Boom(RuntimeError):
    """What a switched-off callable raises."""


class Switchable:
    """A callable (constraint or basis) that raises once ``broken`` is set."""

    def __init__(self, func):
        self.func = func
        self.broken = False

    def __call__(self, X):
        if self.broken:
            raise Boom("this callable was switched off")
        return self.func(X)


def interrupting_optimizer(obj_func, initial_theta, bounds):
    obj_func(initial_theta)  # as a real optimiser would, before the user hits Ctrl-C
    raise KeyboardInterrupt


def nan_optimizer(obj_func, initial_theta, bounds):
    return np.full_like(initial_theta, np.nan), np.nan


def assert_same(a, b, path="value"):
    """Deep, bit-exact comparison of fitted attributes."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a_arr, b_arr = np.asarray(a), np.asarray(b)
        assert a_arr.shape == b_arr.shape, f"{path}: shape {a_arr.shape} != {b_arr.shape}"
        assert a_arr.dtype == b_arr.dtype, f"{path}: dtype {a_arr.dtype} != {b_arr.dtype}"
        np.testing.assert_array_equal(a_arr, b_arr, err_msg=path)
    elif isinstance(a, Kernel):
        assert type(a) is type(b), f"{path}: {type(a)} != {type(b)}"
        assert repr(a) == repr(b), f"{path}: {a!r} != {b!r}"
        np.testing.assert_array_equal(a.theta, b.theta, err_msg=f"{path}.theta")
        for name, value in a.get_params(deep=False).items():
            assert_same(value, b.get_params(deep=False)[name], f"{path}.{name}")
    elif isinstance(a, BaseEstimator):
        assert type(a) is type(b), f"{path}: {type(a)} != {type(b)}"
        assert_same(public_state(a), public_state(b), f"{path}<fitted>")
    elif isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{path}: keys {set(a)} != {set(b)}"
        for key in a:
            assert_same(a[key], b[key], f"{path}[{key!r}]")
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), f"{path}: {a!r} != {b!r}"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, float):
        assert isinstance(b, float) and (a == b or (np.isnan(a) and np.isnan(b))), (
            f"{path}: {a!r} != {b!r}"
        )
    elif inspect.ismethod(a):  # deep copies of a bound method have copies of its owner
        assert inspect.ismethod(b) and a.__func__ is b.__func__, f"{path}: {a!r} != {b!r}"
        assert type(a.__self__) is type(b.__self__), f"{path}: {a!r} != {b!r}"
    elif type(a).__module__ == __name__ and hasattr(a, "__dict__"):  # this file's callables
        assert type(a) is type(b), f"{path}: {type(a)} != {type(b)}"
        assert_same(vars(a), vars(b), f"{path}<vars>")
    else:
        assert a is b or a == b, f"{path}: {a!r} != {b!r}"


def public_state(estimator):
    """The fitted attributes (public names ending in '_'), deep-copied."""
    return copy.deepcopy(
        {k: v for k, v in vars(estimator).items() if k.endswith("_") and not k.startswith("_")}
    )


def predictions(gp, X, y=None):
    """Everything a fitted or unfitted estimator answers at X."""
    out = {
        "mean": gp.predict(X),
        "mean_std": gp.predict(X, return_std=True),
        "mean_cov": gp.predict(X, return_cov=True),
        "samples": gp.sample_y(X, n_samples=3, random_state=0),
    }
    if y is not None:
        out["score"] = float(gp.score(X, y))
    return out


def snapshot(gp, X, y):
    out = predictions(gp, X, y)
    out["attributes"] = public_state(gp)
    out["log_marginal_likelihood_value_"] = gp.log_marginal_likelihood_value_
    return out


def fitted_names(gp):
    """The public fitted attributes of this estimator once fitted.

    ``check_is_fitted(gp)`` alone never raises here: the estimators have the
    tag ``requires_fit=False`` (they predict from the prior), so the check is
    made on the attributes a successful fit sets.
    """
    return sorted(public_state(gp))


def assert_unfitted_like(gp, fresh, X, names):
    with pytest.raises(NotFittedError):
        check_is_fitted(fresh, attributes=names, all_or_any=any)  # the check can fail
    with pytest.raises(NotFittedError):
        check_is_fitted(gp, attributes=names, all_or_any=any)
    assert_same(predictions(gp, X), predictions(fresh, X), "unfitted predictions")


# ------------------------------------------------------------- failure modes (item 1)
def not_pd_kernel():
    # -k + noise: symmetric, but its Gram matrix is not positive (semi)definite
    return C(-1.0, "fixed") * RBF(1.0, "fixed") + WhiteKernel(1e-2, "fixed")


FAILURE_MODES = [
    "y_too_few_columns",
    "y_too_many_columns",
    "nan_in_y",
    "alpha0_duplicates",
    "kernel_not_pd",
    "constraint_raises",
    "optimizer_keyboard_interrupt",
    "fewer_features",
]


def inject(mode, gp, switch, X, y):
    """Prepare a failing refit: returns (X, y, expected exception types, restore)."""
    params = gp.get_params(deep=False)

    def restore():
        switch.broken = False
        gp.set_params(**{k: params[k] for k in ("kernel", "alpha", "optimizer")})

    X, y = X.copy(), y.copy()
    if mode == "y_too_few_columns":
        return X, y[:, :2], (ValueError,), restore
    if mode == "y_too_many_columns":
        return X, np.hstack([y, y[:, :1]]), (ValueError,), restore
    if mode == "nan_in_y":
        y[3, 1] = np.nan
        return X, y, (ValueError,), restore
    if mode == "alpha0_duplicates":
        # the same configuration observed twice with different velocities, no noise
        X = np.vstack([X, X[:5]])
        y = np.vstack([y, y[:5] + 0.5])
        gp.set_params(alpha=0.0, kernel=RBF(1.0), optimizer=None)
        return X, y, (ValueError,), restore  # LinAlgError is a ValueError
    if mode == "kernel_not_pd":
        gp.set_params(kernel=not_pd_kernel(), optimizer=None)
        return X, y, (ValueError,), restore
    if mode == "constraint_raises":
        switch.broken = True
        return X, y, (Boom, ValueError), restore
    if mode == "optimizer_keyboard_interrupt":
        gp.set_params(optimizer=interrupting_optimizer)
        return X, y, (KeyboardInterrupt,), restore
    if mode == "fewer_features":
        return np.ascontiguousarray(X[:, :2]), y, (ValueError, IndexError), restore
    raise AssertionError(mode)


def fitted_estimator(kind):
    system, X, y, X_test = unicycle_data()
    switch = Switchable(system.basis if kind == "adapted" else system.constraint)
    gp = make(kind, constraint=switch, basis=switch, kernel=unicycle_kernel(), optimizer=None)
    return gp.fit(X, y), switch, X, y, X_test, system


@pytest.mark.parametrize("mode", FAILURE_MODES)
@pytest.mark.parametrize("kind", KINDS)
def test_failed_refit_predicts_exactly_as_before(kind, mode):
    gp, switch, X, y, X_test, system = fitted_estimator(kind)
    y_test = system.true_field(X_test)
    before = snapshot(gp, X_test, y_test)
    X_bad, y_bad, expected, restore = inject(mode, gp, switch, X, y)
    with pytest.raises(expected):
        gp.fit(X_bad, y_bad)
    restore()
    check_is_fitted(gp, attributes=sorted(before["attributes"]), all_or_any=all)
    assert_same(snapshot(gp, X_test, y_test), before, "after the failed refit")


@pytest.mark.parametrize("mode", FAILURE_MODES)
@pytest.mark.parametrize("kind", KINDS)
def test_failed_fit_leaves_unfitted_estimator_unfitted(kind, mode):
    system, X, y, X_test = unicycle_data()
    switch = Switchable(system.basis if kind == "adapted" else system.constraint)
    gp = make(kind, constraint=switch, basis=switch, kernel=unicycle_kernel(), optimizer=None)
    fresh = clone(gp)
    names = fitted_names(clone(gp).fit(X, y))
    X_bad, y_bad, expected, restore = inject(mode, gp, switch, X, y)
    with pytest.raises(expected):
        gp.fit(X_bad, y_bad)
    restore()
    assert_unfitted_like(gp, fresh, X_test, names)


@settings(
    max_examples=15,
    deadline=None,
    database=None,
    report_multiple_bugs=False,
    phases=[Phase.explicit, Phase.generate],  # no shrinking: keeps a failing run short
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(
    kind=st.sampled_from(KINDS),
    start_fitted=st.booleans(),
    modes=st.lists(st.sampled_from(FAILURE_MODES), min_size=1, max_size=3),
)
def test_property_random_failed_fits_change_nothing(kind, start_fitted, modes):
    gp, switch, X, y, X_test, system = fitted_estimator(kind)
    y_test = system.true_field(X_test)
    names = fitted_names(gp)
    if start_fitted:
        before = snapshot(gp, X_test, y_test)
    else:
        gp = clone(gp)
        switch = gp.get_params()["basis" if kind == "adapted" else "constraint"]
        fresh = clone(gp)
    for mode in modes:
        X_bad, y_bad, expected, restore = inject(mode, gp, switch, X, y)
        with pytest.raises(expected):
            gp.fit(X_bad, y_bad)
        restore()
        if start_fitted:
            assert_same(snapshot(gp, X_test, y_test), before, f"after a failed refit ({mode})")
        else:
            assert_unfitted_like(gp, fresh, X_test, names)


# ------------------------------------------------------------ rank changes (item 2)
def rank_switching_constraint(X):
    """A = [[1,0,0],[0,0,0]] (rank 1) where x_0 < 0, [[1,0,0],[0,1,0]] (rank 2) where x_0 > 0.

    Both have the identity as the right-singular frame."""
    A = np.zeros((X.shape[0], 2, 3))
    A[:, 0, 0] = 1.0
    A[X[:, 0] > 0, 1, 1] = 1.0
    return A


def rank_switching_basis(X):
    """B = [e2, e3] where x_0 < 0, [0, e3] where x_0 > 0: spans ker A above."""
    B = np.zeros((X.shape[0], 3, 2))
    B[:, 2, 1] = 1.0
    B[X[:, 0] <= 0, 1, 0] = 1.0
    return B


def projector(A):
    """P = I - A^+ A at every point (numpy pinv)."""
    n = A.shape[2]
    return np.stack([np.eye(n) - np.linalg.pinv(a) @ a for a in A])


def naive_posterior(k, X, Y, X_star, constraint, noise):
    """Ambient posterior of K_NH = P(x) k(x, x') P(x')^T with noise s^2 I on the data.

    mean = K_*f (K_ff + s^2 I)^-1 y, cov = K_** - K_*f (K_ff + s^2 I)^-1 K_f*.
    Returns the mean (n_star, n) and the sample-major covariance.
    """
    P, P_star = projector(constraint(X)), projector(constraint(X_star))
    N, n = Y.shape
    M = X_star.shape[0]

    def block(Pa, K, Pb):
        return np.einsum("iab,ij,jcb->iajc", Pa, K, Pb).reshape(Pa.shape[0] * n, Pb.shape[0] * n)

    K_ff = block(P, k(X, X), P) + noise * np.eye(N * n)
    K_sf = block(P_star, k(X_star, X), P)
    K_ss = block(P_star, k(X_star, X_star), P_star)
    mean = K_sf @ np.linalg.solve(K_ff, Y.ravel())
    cov = K_ss - K_sf @ np.linalg.solve(K_ff, K_sf.T)
    return mean.reshape(M, n), cov


RANK_CASES = [
    ("exact", 1, "white"),
    ("exact", 2, "white"),
    ("exact", 1, "alpha"),
    ("exact", 2, "alpha"),
    ("sparse", 1, "white"),
    ("sparse", 2, "white"),
    # The adapted estimator takes B = [e2, e3] on the training side and [0, e3] at the
    # test points (train rank 1 only: with a zero column in the training basis it
    # reads B^+ y = 0 as data, another model). Its noise is given by alpha, because
    # its std and covariance include a WhiteKernel's noise (scikit-learn's GPR).
    ("adapted", 1, "alpha"),
]


@pytest.mark.parametrize("kind, train_rank, noise", RANK_CASES)
def test_test_points_of_another_rank_match_the_naive_posterior(kind, train_rank, noise):
    rng = np.random.default_rng(3)
    sign = -1.0 if train_rank == 1 else 1.0
    X = np.column_stack([sign * rng.uniform(0.05, 1.5, 20), rng.uniform(-1, 1, 20)])
    X_star = np.column_stack([-sign * rng.uniform(0.05, 0.8, 5), rng.uniform(-1, 1, 5)])
    Y = np.column_stack([np.sin(X[:, 1]), np.cos(X[:, 0]), X[:, 0] * X[:, 1]])
    Y += 0.1 * rng.standard_normal(Y.shape)
    level, alpha = (0.01, 1e-10) if noise == "white" else (0.0, 0.01)
    kernel = RBF(1.0) + WhiteKernel(level) if noise == "white" else RBF(1.0)
    gp = make(
        kind,
        constraint=rank_switching_constraint,
        basis=rank_switching_basis,
        kernel=kernel,
        optimizer=None,
        alpha=alpha,
        n_inducing=256,  # sparse only: Z = X, so its bound is the exact likelihood
    )
    # the sparse bound is exact up to its jitter on K_uu (1e-10 of its largest entry)
    rtol, atol = (1e-6, 1e-8) if kind != "sparse" else (1e-4, 1e-5)
    gp.fit(X, Y)
    ref_mean, ref_cov = naive_posterior(
        RBF(1.0), X, Y, X_star, rank_switching_constraint, level + alpha
    )
    test_rank = 3 - train_rank  # the constrained outputs at X_star are the first test_rank
    A_star = rank_switching_constraint(X_star)
    n = 3
    mean, std = gp.predict(X_star, return_std=True)
    mean_c, cov = gp.predict(X_star, return_cov=True)
    cov = cov.reshape(len(X_star) * n, len(X_star) * n)  # from (N, n, N, n)
    samples = gp.sample_y(X_star, n_samples=4000, random_state=0)

    # admissible
    np.testing.assert_allclose(np.einsum("ikn,in->ik", A_star, mean), 0, atol=1e-12)
    assert np.all(std[:, :test_rank] <= 1e-8), f"std of constrained outputs: {std[:, :test_rank]}"
    A_big = np.zeros((len(X_star) * 2, len(X_star) * n))
    for i, a in enumerate(A_star):
        A_big[2 * i : 2 * i + 2, n * i : n * i + n] = a
    np.testing.assert_allclose(A_big @ cov, 0, atol=1e-10)
    np.testing.assert_allclose(np.einsum("ikn,ins->iks", A_star, samples), 0, atol=1e-10)
    # and the naive posterior
    np.testing.assert_allclose(mean, ref_mean, rtol=rtol, atol=atol)
    np.testing.assert_allclose(mean_c, ref_mean, rtol=rtol, atol=atol)
    np.testing.assert_allclose(cov, ref_cov, rtol=rtol, atol=atol)
    np.testing.assert_allclose(
        std, np.sqrt(np.clip(np.diag(ref_cov), 0, None)).reshape(-1, n), rtol=rtol, atol=10 * atol
    )
    draws = samples.reshape(len(X_star) * n, -1)
    np.testing.assert_allclose(draws.mean(axis=1), ref_mean.ravel(), atol=0.05)
    np.testing.assert_allclose(np.cov(draws), ref_cov, atol=0.05 * np.abs(ref_cov).max())


# -------------------------------------------------------------- no NaN models (item 3)
class NaNKernel(RBF):
    """An RBF kernel whose values are all NaN."""

    def __call__(self, X, Y=None, eval_gradient=False):
        out = super().__call__(X, Y, eval_gradient)
        if eval_gradient:
            return np.full_like(out[0], np.nan), np.full_like(out[1], np.nan)
        return np.full_like(out, np.nan)

    def diag(self, X):
        return np.full(np.asarray(X).shape[0], np.nan)


class FarNaNKernel(RBF):
    """An RBF kernel that is NaN at points beyond 50 in any coordinate."""

    def __call__(self, X, Y=None, eval_gradient=False):
        out = super().__call__(X, Y, eval_gradient)
        K = out[0] if eval_gradient else out
        far_X = np.any(np.abs(X) > 50, axis=1)
        far_Y = far_X if Y is None else np.any(np.abs(Y) > 50, axis=1)
        K[far_X[:, None] | far_Y[None, :]] = np.nan
        return out

    def diag(self, X):
        return np.where(np.any(np.abs(X) > 50, axis=1), np.nan, super().diag(X))


def fit_must_raise_or_predict_finite(gp, X, y, X_test, pattern):
    """A fit that raises must name what to change; a fit that returns must predict finite."""
    try:
        gp.fit(X, y)
    except (ValueError, ArithmeticError) as exc:
        assert re.search(pattern, str(exc)), f"unclear error: {exc!r}"
        return None
    mean, std = gp.predict(X_test, return_std=True)
    for name, value in [("mean", mean), ("std", std)]:
        assert np.all(np.isfinite(value)), f"the fitted model predicts a non-finite {name}"
    samples = gp.sample_y(X_test, n_samples=2, random_state=0)
    assert np.all(np.isfinite(samples)), "the fitted model draws non-finite samples"
    return mean, std


@pytest.mark.parametrize("kind", KINDS)
def test_nan_kernel_raises_clear_error(kind):
    system, X, y, X_test = unicycle_data()
    gp = make(
        kind,
        constraint=system.constraint,
        basis=system.basis,
        kernel=NaNKernel(1.0) + WhiteKernel(1e-2),
        optimizer=None,
    )
    with pytest.raises((ValueError, ArithmeticError), match=r"(?i)kernel|nan|finite"):
        gp.fit(X, y)


class OneColumnKernel(RBF):
    """An RBF kernel whose k(X, Y) between two sets is one column wide."""

    def __call__(self, X, Y=None, eval_gradient=False):
        out = super().__call__(X, Y, eval_gradient)
        return out if Y is None else out[:, :1]


@pytest.mark.parametrize("optimizer", [None, "fmin_l_bfgs_b"])
def test_a_kernel_of_the_wrong_shape_between_two_sets_is_named(optimizer):
    # the sparse bound's k(Z, X): never broadcast into the block's array
    system, X, y, _ = unicycle_data()
    gp = make(
        "sparse",
        constraint=system.constraint,
        kernel=OneColumnKernel(1.0) + WhiteKernel(1e-2),
        optimizer=optimizer,
    )
    with pytest.raises(ValueError, match=r"returned shape \(\d+, 1\) for k\(X, Y\)"):
        gp.fit(X, y)


@pytest.mark.parametrize("kind", ["exact", "sparse"])
def test_the_likelihood_at_an_overflowing_theta_is_minus_infinity_not_nan(kind):
    # signal variance e^700 (finite), or a length scale e^-800 (0): the sparse
    # bound's sums overflow to NaN; scikit-learn's answer for a likelihood that
    # cannot be evaluated is -inf, with a zero gradient
    system, X, y, _ = unicycle_data()
    gp = make(kind, constraint=system.constraint, kernel=unicycle_kernel()).fit(X, y)
    theta = gp.kernel_.theta
    for index, value in ((0, 700.0), (1, -800.0)):
        extreme = theta.copy()
        extreme[index] = value
        lml, gradient = gp.log_marginal_likelihood(extreme, eval_gradient=True)
        assert not np.isnan(lml) and np.all(np.isfinite(gradient))
        assert lml == gp.log_marginal_likelihood(extreme)


@pytest.mark.parametrize("kind", KINDS)
def test_optimizer_returning_nan_theta_raises_clear_error(kind):
    system, X, y, X_test = unicycle_data()
    gp = make(
        kind,
        constraint=system.constraint,
        basis=system.basis,
        kernel=unicycle_kernel(),
        optimizer=nan_optimizer,
    )
    with pytest.raises((ValueError, ArithmeticError), match=r"(?i)optimi[sz]er|theta|nan|finite"):
        gp.fit(X, y)


def nan_minimum_optimizer(obj_func, initial_theta, bounds):
    return initial_theta, np.nan  # a fine theta, a minimum that is not a number


def infinite_minimum_optimizer(obj_func, initial_theta, bounds):
    return initial_theta, np.inf  # ... or one that says "undefined"


def array_minimum_optimizer(obj_func, initial_theta, bounds):
    return initial_theta, np.array([obj_func(initial_theta)[0]])  # scikit-learn takes it


@pytest.mark.parametrize(
    "optimizer", [nan_minimum_optimizer, infinite_minimum_optimizer, array_minimum_optimizer]
)
@pytest.mark.parametrize("kind", ["exact", "sparse"])
def test_the_minimum_an_optimizer_returns_is_not_trusted(kind, optimizer):
    """The objective is evaluated again at the returned theta: a NaN minimum was an
    error, an infinite one 'undefined at every optimum' (put down to the Gram
    matrix, with advice to raise alpha), while the kernel and the theta are fine."""
    system, X, y, _ = unicycle_data()
    gp = make(kind, constraint=system.constraint, kernel=unicycle_kernel(), optimizer=optimizer)
    gp.fit(X, y)
    at_start = make(kind, constraint=system.constraint, kernel=unicycle_kernel(), optimizer=None)
    assert gp.log_marginal_likelihood_value_ == at_start.fit(X, y).log_marginal_likelihood_value_


def test_runs_are_ranked_by_the_objective_at_their_vectors():
    """Each run's minimum is evaluated again: L-BFGS-B ending abnormally may return
    the value of another point than its vector (outside probe 14a: a run at 92.2
    reported -16478 and lost to one at -25.6), and so may a callable. Here every run
    but the first claims a minimum far below the truth."""
    returned = []

    def boastful(obj_func, initial_theta, bounds):
        theta = np.clip(initial_theta + 0.5, bounds[:, 0], bounds[:, 1])
        returned.append(theta)
        return theta, obj_func(theta)[0] if len(returned) == 1 else -1e9

    system, X, y, _ = unicycle_data()
    gp = make("exact", constraint=system.constraint, kernel=unicycle_kernel(), optimizer=boastful)
    gp.set_params(n_restarts_optimizer=3, random_state=0).fit(X, y)
    truth = [gp.log_marginal_likelihood(theta) for theta in returned]
    assert gp.log_marginal_likelihood_value_ == max(truth)
    np.testing.assert_array_equal(gp.kernel_.theta, returned[int(np.argmax(truth))])


@pytest.mark.parametrize("kind", KINDS)
def test_normalize_y_overflow_raises_or_is_exact(kind):
    """y ~ 1e300: a clear error naming the fault, or a finite model that scales.

    Ambiguity: the issue asks for an error; a model that normalises without
    overflowing and predicts 1e300 times the O(1) model is accepted as well.
    """
    system, X, y, X_test = unicycle_data()
    kw = dict(
        constraint=system.constraint,
        basis=system.basis,
        kernel=unicycle_kernel(),
        optimizer=None,
        normalize_y=True,
    )
    result = fit_must_raise_or_predict_finite(
        make(kind, **kw),
        X,
        y * 1e300,
        X_test,
        r"(?i)normali[sz]e_y|scale|overflow|large|magnitude|finite|range",
    )
    if result is not None:
        mean_ref, std_ref = make(kind, **kw).fit(X, y).predict(X_test, return_std=True)
        np.testing.assert_allclose(result[0], 1e300 * mean_ref, rtol=1e-6, atol=1e294)
        np.testing.assert_allclose(result[1], 1e300 * std_ref, rtol=1e-6, atol=1e294)


@pytest.mark.parametrize("kind", KINDS)
def test_normalize_y_does_not_switch_off_for_tiny_targets(kind):
    system, X, y, X_test = unicycle_data()
    kw = dict(
        constraint=system.constraint,
        basis=system.basis,
        kernel=unicycle_kernel(),
        optimizer=None,
        normalize_y=True,
    )
    mean, std = make(kind, **kw).fit(X, y).predict(X_test, return_std=True)
    tiny_mean, tiny_std = make(kind, **kw).fit(X, y * 1e-150).predict(X_test, return_std=True)
    assert np.all(np.isfinite(tiny_mean)) and np.all(np.isfinite(tiny_std))
    np.testing.assert_allclose(tiny_mean, 1e-150 * mean, rtol=1e-6, atol=1e-6 * 1e-150)
    np.testing.assert_allclose(tiny_std, 1e-150 * std, rtol=1e-6, atol=1e-6 * 1e-150)


# ----------------------------------------------------------------- copy_X_train (item 4)
@pytest.mark.parametrize("mutate", ["y", "X", "both"])
@pytest.mark.parametrize("kind", KINDS)
def test_copy_X_train_survives_mutation_of_the_callers_arrays(kind, mutate):
    system, X, y, X_test = unicycle_data()
    gp = make(
        kind,
        constraint=system.constraint,
        basis=system.basis,
        kernel=unicycle_kernel(),
        optimizer=None,
        copy_X_train=True,
    ).fit(X, y)
    before = snapshot(gp, X_test, system.true_field(X_test))
    if hasattr(gp, "log_marginal_likelihood"):
        lml = gp.log_marginal_likelihood(gp.kernel_.theta)
        assert lml == gp.log_marginal_likelihood_value_
    if mutate in ("y", "both"):
        y[:] = 123.0
    if mutate in ("X", "both"):
        X += 1.0
    if hasattr(gp, "log_marginal_likelihood"):
        assert gp.log_marginal_likelihood(gp.kernel_.theta) == lml
    assert_same(snapshot(gp, X_test, system.true_field(X_test)), before, "after mutation")


class SkewedWheel(Parametric):
    """The unicycle's constraint with its rolling direction turned by ``delta``."""

    learnable = ("delta",)

    def __init__(self, delta=0.0, delta_bounds=(-1.0, 1.0)):
        self.delta = delta
        self.delta_bounds = delta_bounds

    def __call__(self, X):
        phi = X[:, 2] + self.delta
        return np.stack([np.sin(phi), -np.cos(phi), 0 * phi], axis=1)[:, None, :]


@pytest.mark.parametrize("mutate", ["y", "X", "both"])
def test_copy_X_train_survives_mutation_with_learned_constants(mutate):
    """The likelihood at other constants re-reads the training data: from the copy."""
    system, X, y, X_test = unicycle_data()
    gp = NonholonomicGPRegressor(
        unicycle_kernel(), constraint=SkewedWheel(0.05), optimizer=None, copy_X_train=True
    ).fit(X, y)
    theta = np.r_[gp.kernel_.theta, gp.constraint_params_["constraint__delta"]]
    other = np.r_[gp.kernel_.theta, 0.2]
    lml, lml_other = gp.log_marginal_likelihood(theta), gp.log_marginal_likelihood(other)
    before = snapshot(gp, X_test, system.true_field(X_test))
    if mutate in ("y", "both"):
        y[:] = 123.0
    if mutate in ("X", "both"):
        X += 1.0
    assert gp.log_marginal_likelihood(theta) == lml
    assert gp.log_marginal_likelihood(other) == lml_other
    assert_same(snapshot(gp, X_test, system.true_field(X_test)), before, "after mutation")


# --------------------------------------------------------- callables that write X (item 5)
class Mutating:
    """Computes its value from X, then writes into X."""

    def __init__(self, func, style):
        self.func = func
        self.style = style

    def __call__(self, X):
        value = self.func(X)
        if self.style == "zero":
            X[:] = 0.0
        else:
            X += 1.0
        return value


def identity_metric(X):
    return np.broadcast_to(np.eye(3), (X.shape[0], 3, 3)).copy()


def sine_prior_mean(X):
    return 0.1 * np.sin(X)


ROLES = [
    (kind, role) for kind in ("exact", "sparse") for role in ("constraint", "metric", "prior_mean")
]
ROLES += [("adapted", "basis"), ("adapted", "prior_mean")]


@pytest.mark.parametrize("style", ["zero", "add"])
@pytest.mark.parametrize("kind, role", ROLES)
def test_callable_writing_into_X_corrupts_nothing(kind, role, style):
    system, X, y, X_test = unicycle_data()
    clean = dict(constraint=system.constraint, basis=system.basis, prior_mean=sine_prior_mean)
    if role == "metric":
        clean["metric"] = identity_metric
    hostile = dict(clean)
    hostile[role] = Mutating(clean[role], style)
    common = dict(kernel=unicycle_kernel(), optimizer=None)
    reference = make(kind, **clean, **common).fit(X.copy(), y.copy())
    ref_mean, ref_std = reference.predict(X_test.copy(), return_std=True)

    X0, X_test0 = X.copy(), X_test.copy()
    gp = make(kind, **hostile, **common)
    error, outputs = None, None
    try:
        gp.fit(X, y)
        outputs = [gp.predict(X_test, return_std=True) for _ in range(2)]
    except Exception as exc:  # a clear error is acceptable
        error = exc
    np.testing.assert_array_equal(X, X0, err_msg="the caller's training X was written into")
    np.testing.assert_array_equal(X_test, X_test0, err_msg="the caller's test X was written into")
    if error is not None:
        assert re.search(rf"{role}|read-only|writ", str(error)), f"unclear error: {error!r}"
        return
    if kind == "adapted":
        for estimator in gp.estimators_:
            np.testing.assert_array_equal(estimator.X_train_, X0, err_msg="X_train_ corrupted")
    else:
        np.testing.assert_array_equal(gp.X_train_, X0, err_msg="X_train_ corrupted")
    for mean, std in outputs:
        np.testing.assert_allclose(mean, ref_mean, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(std, ref_std, rtol=1e-10, atol=1e-12)


class Buffered:
    """A callable that writes its output into one buffer it keeps and returns a
    view of it: its next call overwrites what it returned before."""

    def __init__(self, func):
        self.func, self.buffer = func, None

    def __call__(self, X):
        value = np.asarray(self.func(X), dtype=float)
        if self.buffer is None or self.buffer.shape[1:] != value.shape[1:]:
            self.buffer = np.empty((1000,) + value.shape[1:])
        out = self.buffer[: len(X)]
        out[...] = value
        return out


@pytest.mark.parametrize("kind, role", ROLES)
def test_a_callable_reusing_its_output_buffer_corrupts_nothing(kind, role):
    """What a callable returns is copied: its next call (for a new batch, or a
    predict) cannot change the training data the model keeps and refits on."""
    system, X, y, X_test = unicycle_data()
    clean = dict(constraint=system.constraint, basis=system.basis, prior_mean=sine_prior_mean)
    if role == "metric":
        clean["metric"] = identity_metric
    buffered = dict(clean)
    buffered[role] = Buffered(clean[role])
    common = dict(kernel=unicycle_kernel(), optimizer=None)
    if kind != "adapted":  # partial_fit refits from the kept data, its prior means included
        common["refit_every"] = 1
    models = []
    for params in (clean, buffered):
        gp = make(kind, **params, **common).fit(X[:20], y[:20])
        gp.predict(X_test)  # the callable's next call, on other points
        if kind != "adapted":
            gp.partial_fit(X[20:], y[20:])
            gp.predict(X_test[::-1])
        models.append(gp)
    reference, gp = models
    for mean, ref in zip(
        gp.predict(X_test, return_std=True), reference.predict(X_test, return_std=True)
    ):
        np.testing.assert_allclose(mean, ref, rtol=1e-12, atol=1e-14)
    if kind != "adapted":
        theta = reference.kernel_.theta
        assert gp.log_marginal_likelihood(theta) == pytest.approx(
            reference.log_marginal_likelihood(theta), rel=1e-12
        )


# ------------------------------------------------------------------- rollout (item 6)
def run_with_timeout(func, timeout=10.0):
    """Run func in a daemon thread: (finished, outcome). A hung run is stopped
    by its field raising once ``stop`` is set."""
    outcome = {}

    def target():
        try:
            outcome["value"] = func()
        except BaseException as exc:  # noqa: BLE001 - reported to the test
            outcome["error"] = exc

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(timeout)
    return not thread.is_alive(), outcome


class Stopped(Exception):
    pass


@pytest.mark.parametrize(
    "method, q0",
    [
        ("RK45", [0.0, 0.0, 0.0]),
        ("RK45", [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]),
        ("LSODA", [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]),
    ],
    ids=["RK45-one", "RK45-two", "LSODA-two"],
)
def test_rollout_of_nan_field_raises_and_does_not_hang(method, q0):
    stop = threading.Event()

    def nan_field(X):
        if stop.is_set():
            raise Stopped  # frees a hung solver once the test has given up
        return np.full_like(X, np.nan)

    finished, outcome = run_with_timeout(
        lambda: rollout(nan_field, q0, np.linspace(0.0, 1.0, 5), method=method)
    )
    stop.set()
    assert finished, "rollout hangs on a field returning NaN"
    assert "error" in outcome, "rollout returned (NaN states?) for a field returning NaN"
    assert isinstance(outcome["error"], (ValueError, RuntimeError, FloatingPointError)), outcome
    assert not isinstance(outcome["error"], Stopped)
    assert re.search(r"(?i)nan|finite|field", str(outcome["error"])), outcome


# --------------------------------------------------------------- clear errors (item 7)
@pytest.mark.parametrize("dtype", ["U", "object"])
@pytest.mark.parametrize("kind", KINDS)
def test_non_numeric_y_is_a_clear_error(kind, dtype):
    system, X, y, _ = unicycle_data()
    y_text = np.full(y.shape, "fast", dtype=object if dtype == "object" else None)
    gp = make(kind, constraint=system.constraint, basis=system.basis, optimizer=None)
    with pytest.raises((ValueError, TypeError), match=r"(?i)\by\b|target"):
        gp.fit(X, y_text)


@pytest.mark.parametrize("n_samples", [-1, 2.5])
@pytest.mark.parametrize("fitted", [True, False], ids=["fitted", "unfitted"])
@pytest.mark.parametrize("kind", KINDS)
def test_sample_y_rejects_bad_n_samples(kind, fitted, n_samples):
    system, X, y, X_test = unicycle_data()
    gp = make(
        kind,
        constraint=system.constraint,
        basis=system.basis,
        kernel=unicycle_kernel(),
        optimizer=None,
    )
    if fitted:
        gp.fit(X, y)
    with pytest.raises((ValueError, TypeError), match="n_samples"):
        gp.sample_y(X_test, n_samples=n_samples)


@pytest.mark.parametrize("fitted", [True, False], ids=["fit", "unfitted-predict"])
def test_adapted_basis_with_zero_columns_is_a_clear_error(fitted):
    system, X, y, X_test = unicycle_data()
    gp = AdaptedCoordinatesGPRegressor(basis=lambda X: np.zeros((X.shape[0], 3, 0)), optimizer=None)
    with pytest.raises(ValueError, match="basis"):
        if fitted:
            gp.fit(X, y)
        else:
            gp.predict(X_test)


@pytest.mark.parametrize("trigger", ["alpha0_no_noise", "kernel_not_pd"])
def test_sparse_factorisation_error_names_the_sparse_estimator(trigger):
    system, X, y, _ = unicycle_data()
    if trigger == "alpha0_no_noise":
        gp = SparseNonholonomicGPRegressor(
            RBF(1.0), alpha=0.0, optimizer=None, n_inducing=10, random_state=0
        )
    else:
        gp = SparseNonholonomicGPRegressor(
            not_pd_kernel(),
            constraint=system.constraint,
            optimizer=None,
            n_inducing=10,
            random_state=0,
        )
    with pytest.raises(ValueError) as info:  # LinAlgError is a ValueError
        gp.fit(X, y)
    message = str(info.value)
    assert not re.search(r"(?<!Sparse)NonholonomicGPRegressor", message), message
    assert re.search(
        r"SparseNonholonomicGPRegressor|n_inducing|inducing|alpha|WhiteKernel", message
    ), message


@pytest.mark.parametrize(
    "field",
    [lambda X: X.T, lambda X: X[:, :2], lambda X: X[:, 0], lambda X: np.hstack([X, X])],
    ids=["transposed", "too-few-columns", "1-d", "too-many-columns"],
)
def test_rollout_rejects_fields_of_the_wrong_shape(field):
    with pytest.raises(ValueError, match=r"field"):
        rollout(field, [0.1, 0.2, 0.3], np.linspace(0.0, 1.0, 4))


@pytest.mark.parametrize(
    "tolerances, match",
    [
        (dict(rtol=0.0, atol=0.0), "rtol must be a positive finite number"),
        (dict(rtol=np.nan), "rtol must be a positive finite number"),
        (dict(rtol=True), "rtol must be a positive finite number"),
        (dict(atol=-1e-9), "atol must be a finite number >= 0"),
        (dict(atol="small"), "atol must be a finite number >= 0"),
    ],
    ids=str,
)
def test_rollout_rejects_bad_tolerances(tolerances, match):
    # scipy would take rtol = 0 as 100 eps with a warning, and a NaN as a field's failure
    with pytest.raises(ValueError, match=match):
        rollout(lambda X: -X, [0.1, 0.2, 0.3], np.linspace(0, 1, 5), **tolerances)


class SingularBeyond:
    """A field that raises its own error once the state passes 1.5."""

    def __call__(self, X):
        if np.any(X[:, 0] > 1.5):
            raise ValueError("singular configuration")
        return np.ones((len(X), 1))


@pytest.mark.parametrize("control", [None, np.zeros((7, 1))], ids=["no control", "control"])
def test_a_field_failing_mid_rollout_keeps_its_error_and_says_when(control):
    """The field's own error reaches the caller as it is, with a note of the time
    (Python 3.11+); after a first evaluation that took X, the number of inputs is not
    blamed (it was, with control)."""
    with pytest.raises(ValueError, match="^singular configuration") as info:
        rollout(SingularBeyond(), [0.0], np.linspace(0, 3, 7), control=control)
    if sys.version_info >= (3, 11):
        assert any("at t = " in note for note in info.value.__notes__)


@pytest.mark.parametrize("option", ["events", "args"])
def test_rollout_refuses_options_that_would_cut_or_break_it(option):
    # a terminal event returned fewer rows than t_eval (and stopped every trajectory
    # of a batch); args reached rollout's own right-hand side
    value = (lambda t, y: y[0] - 0.5) if option == "events" else (1.0,)
    with pytest.raises(TypeError, match=f"rollout sets '{option}' itself"):
        rollout(lambda X: -X, [1.0, 0.2], np.linspace(0, 2, 7), **{option: value})


def test_log_marginal_likelihood_refuses_theta_it_cannot_use():
    # a NaN theta with clone_kernel=False made every later predict NaN, in silence
    system, X, y, X_test = unicycle_data()
    for kind in ("exact", "sparse"):
        gp = make(kind, constraint=system.constraint, kernel=unicycle_kernel()).fit(X, y)
        theta, before = gp.kernel_.theta, gp.predict(X_test)
        for bad in (np.full_like(theta, np.nan), theta + 1j):
            with pytest.raises(ValueError, match="theta must be"):
                gp.log_marginal_likelihood(bad, clone_kernel=False)
        np.testing.assert_array_equal(gp.kernel_.theta, theta)
        np.testing.assert_array_equal(gp.predict(X_test), before)
        with pytest.raises(NotFittedError):
            make(kind, constraint=system.constraint).log_marginal_likelihood(theta)


@pytest.mark.parametrize("t_eval", [np.array([]), np.array([0.0])], ids=["empty", "one-time"])
def test_rollout_rejects_short_t_eval(t_eval):
    with pytest.raises(ValueError, match="t_eval"):
        rollout(lambda X: -X, [0.1, 0.2, 0.3], t_eval)


@pytest.mark.parametrize("argument", ["field_errors", "violations", "planar_errors"])
def test_paper_metrics_rejects_empty_arrays(argument):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # numpy's "mean of empty slice"
        with pytest.raises(ValueError, match=argument):
            paper_metrics(**{argument: np.array([])})


@pytest.mark.parametrize(
    "active_dims", [[7], [2.7], [0, 4]], ids=["out-of-range", "non-integer", "one-out-of-range"]
)
def test_active_dims_rejects_bad_dims(active_dims):
    X = np.random.default_rng(0).normal(size=(5, 4))
    with pytest.raises((ValueError, TypeError), match="active_dims"):
        ActiveDims(RBF(1.0), active_dims=active_dims)(X)


@pytest.mark.parametrize("kind", KINDS)
def test_complex_constraint_is_a_clear_error(kind):
    system, X, y, _ = unicycle_data()
    gp = make(
        kind,
        constraint=lambda Z: system.constraint(Z) + 1e-3j,
        basis=lambda Z: system.basis(Z) + 1e-3j,
        kernel=unicycle_kernel(),
        optimizer=None,
    )
    name = "basis" if kind == "adapted" else "constraint"
    with pytest.raises((TypeError, ValueError), match=name):
        gp.fit(X, y)


def spread_unicycle_states(n=10, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-3, 3, size=(n, 3))


@pytest.mark.parametrize("kind", ["exact", "adapted"])
def test_alpha0_fits_y_admissible_to_rounding(kind):
    """y = f*(q) + 1e-16 relative off-distribution rounding, alpha=0, no WhiteKernel.

    The sparse estimator is left out: its bound needs a positive noise variance.
    """
    system = Unicycle()
    X = spread_unicycle_states()
    y = system.true_field(X)
    normal = system.constraint(X)[:, 0, :]
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    y = y + 1e-16 * np.linalg.norm(y, axis=1, keepdims=True) * normal
    gp = make(
        kind,
        constraint=system.constraint,
        basis=system.basis,
        kernel=RBF(0.5),
        alpha=0.0,
        optimizer=None,
    )
    gp.fit(X, y)
    mean, std = gp.predict(X, return_std=True)
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(std))
    np.testing.assert_allclose(mean, system.true_field(X), atol=1e-6)


def test_alpha0_still_rejects_off_distribution_y():
    system = Unicycle()
    X = spread_unicycle_states()
    normal = system.constraint(X)[:, 0, :]
    y = system.true_field(X) + 0.1 * normal
    gp = NonholonomicGPRegressor(RBF(0.5), constraint=system.constraint, alpha=0.0, optimizer=None)
    with pytest.raises(ValueError, match=r"alpha|WhiteKernel"):
        gp.fit(X, y)


# --------------------------------------------------------------- guard rails (item 8)
OFF_DISTRIBUTION = r"(?i)outside|off.distribution|D_q|distribution"
INTERPOLATES = r"(?i)interpolat|overfit"


def package_warnings(record):
    return [w for w in record if os.path.abspath(w.filename).startswith(PACKAGE_DIR + os.sep)]


def check_attribution(record, pattern):
    matched = [w for w in record if re.search(pattern, str(w.message))]
    assert matched, "no guard-rail warning"
    for w in matched:
        assert os.path.abspath(w.filename) == THIS_FILE, (
            f"the warning points at {w.filename}:{w.lineno}, not at the caller"
        )
    assert not package_warnings(record), [
        f"{w.filename}:{w.lineno}: {w.message}" for w in package_warnings(record)
    ]
    return matched


@pytest.mark.parametrize("scenario", ["scaled-angles-in-pipeline", "permuted-y-columns"])
@pytest.mark.parametrize("kind", KINDS)
def test_warns_once_when_y_is_far_outside_the_distribution(kind, scenario):
    system, X, y = disk_data()
    gp = make(
        kind,
        constraint=system.constraint,
        basis=system.basis,
        kernel=1.0 * RBF([1.0] * 4) + WhiteKernel(1e-3),
        optimizer=None,
        n_inducing=256,
    )  # sparse only: Z = X
    if scenario == "permuted-y-columns":
        model, y = gp, y[:, ::-1].copy()
    else:
        model = make_pipeline(StandardScaler(), gp)
    with pytest.warns(Warning, match=OFF_DISTRIBUTION) as record:
        model.fit(X, y)
    matched = check_attribution(record.list, OFF_DISTRIBUTION)
    assert len(matched) == 1, [str(w.message) for w in matched]


@pytest.mark.parametrize("kind", KINDS)
def test_no_guard_rail_warning_on_clean_data(kind):
    system, X, y = disk_data()
    gp = make(
        kind,
        constraint=system.constraint,
        basis=system.basis,
        kernel=1.0 * RBF([1.0] * 4) + WhiteKernel(9e-4),
        optimizer=None,
    )
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        gp.fit(X, y)
        gp.predict(X[:5], return_std=True)
    assert not [
        w for w in record if re.search(OFF_DISTRIBUTION + "|" + INTERPOLATES, str(w.message))
    ], [str(w.message) for w in record]


@pytest.mark.parametrize("kind", KINDS)
def test_warns_that_noisy_y_is_interpolated(kind):
    system, X, y, _ = unicycle_data(n_train=40, noise=0.1)
    gp = make(
        kind, constraint=system.constraint, basis=system.basis, n_inducing=256
    )  # all defaults (sparse: Z = X)
    with pytest.warns(Warning, match=INTERPOLATES) as record:
        gp.fit(X, y)
    check_attribution(record.list, INTERPOLATES)


@pytest.mark.parametrize("kind", ["exact", "sparse"])
def test_metric_without_constraint_warning_points_at_the_caller(kind):
    system, X, y, _ = unicycle_data()
    gp = make(kind, metric=identity_metric, kernel=unicycle_kernel(), optimizer=None)
    with pytest.warns(UserWarning, match="metric") as record:
        gp.fit(X, y)
    check_attribution(record.list, "metric")


@pytest.mark.parametrize("kind", KINDS)
def test_warnings_of_a_searchs_fits_point_at_the_search(kind):
    """GridSearchCV's fits run in joblib's Parallel (in process): their warnings
    pointed at joblib/parallel.py, not at the line that called the search."""
    from sklearn.model_selection import GridSearchCV

    system, X, y = disk_data()
    gp = make(kind, constraint=system.constraint, basis=system.basis, optimizer=None)
    with pytest.warns(Warning, match=INTERPOLATES) as record:
        GridSearchCV(gp, {"alpha": [1e-10]}, cv=2).fit(X, y)  # no WhiteKernel: interpolates
    check_attribution(record.list, INTERPOLATES)


# Every warning the package raises in these tests must point at this file.
@pytest.fixture(autouse=True)
def no_warning_is_attributed_to_the_package():
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        yield
    inside = package_warnings(record)
    assert not inside, "warnings attributed to sknhgp instead of the caller: " + "; ".join(
        f"{os.path.relpath(w.filename, PACKAGE_DIR)}:{w.lineno}: {w.category.__name__}: {w.message}"
        for w in inside
    )


# ------------------------------------------------------------- D_q = {0}: the zero field
def full_rank(X):
    """k = n = 2 constraints of full rank everywhere: the only admissible field is 0."""
    c, s = np.cos(X[:, 0]), np.sin(X[:, 0])
    return np.stack([np.stack([c, s], 1), np.stack([-s, c], 1)], 1)


@pytest.mark.parametrize("kind", ["exact", "sparse"])
def test_a_constraint_of_full_rank_gives_the_zero_field_and_the_noise_likelihood(kind):
    rng = np.random.default_rng(0)
    X, y = rng.normal(size=(25, 2)), rng.normal(size=(25, 2))
    kernel = C(1.0) * RBF(1.0) + WhiteKernel(0.3)
    common = dict(constraint=full_rank, optimizer=None)
    if kind == "exact":
        gp = NonholonomicGPRegressor(kernel, **common)
    else:
        gp = SparseNonholonomicGPRegressor(kernel, n_inducing=5, random_state=0, **common)
    prior_draws = gp.sample_y(X[:4], 3)
    gp.fit(X, y)
    X_test = rng.normal(size=(6, 2))
    mean, std = gp.predict(X_test, return_std=True)
    cov = gp.predict(X_test, return_cov=True)[1]
    for value in (prior_draws, mean, std, cov, gp.sample_y(X_test, 3), gp.sample_path(0)(X_test)):
        np.testing.assert_array_equal(value, np.zeros_like(value))
    assert cov.shape == (6, 2, 6, 2)
    # all of y is off the distribution: the likelihood is that of noise alone, N(0, s2 I)
    s2 = 0.3 + gp.alpha
    expected = -0.5 * np.sum(y**2) / s2 - 0.5 * y.size * np.log(2 * np.pi * s2)
    assert gp.log_marginal_likelihood_value_ == pytest.approx(expected, rel=1e-10)


def _no_direction(X):
    """A(q) = I: D_q = {0} at every q, nothing admissible but f = 0."""
    return np.tile(np.eye(3), (len(X), 1, 1))


def _no_direction_with_zero_b(X):
    return _no_direction(X), np.zeros((len(X), 3))


@pytest.mark.parametrize("constraint", [_no_direction, _no_direction_with_zero_b])
@pytest.mark.parametrize("kind", ["exact", "sparse"])
def test_a_constraint_that_leaves_no_direction_anywhere_is_warned_of(kind, constraint):
    """With D_q = {0} at every sample and no b, f = 0 and all of y is noise: exact
    (test_a_constraint_of_full_rank_gives_the_zero_field_and_the_noise_likelihood),
    but it was silent (the off-distribution statistic equals its degrees of freedom
    by construction). A nonzero b fixes a field: test_affine's fully determined
    fields, not warned of."""
    _, X, y, _ = unicycle_data()
    gp = make(kind, constraint=constraint, kernel=unicycle_kernel())
    with pytest.warns(UserWarning, match=r"no admissible direction at any training sample"):
        gp.fit(X, y)
    np.testing.assert_array_equal(gp.predict(X), 0)
    # at some samples only (the rank of A changing with q) is a model
    some = functools.partial(_rank_where_positive, full=_no_direction)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message="constraint.X. leaves no admissible")
        fitted = make(kind, constraint=some, kernel=unicycle_kernel()).fit(X, y)
    assert np.all(np.isfinite(fitted.predict(X)))


def _rank_where_positive(X, full):
    A = full(X)
    A[X[:, 0] <= 0] = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    return A


# ------------------------------------------------ values at the edge of float64 (probe 5)
def _scaled_unicycle(scale_where_negative):
    """The unicycle's constraint (A, b = 0), scaled by a subnormal factor where x < 0:
    the same D_q, an A whose singular values have no finite reciprocal."""

    def constraint(X):
        A = Unicycle().constraint(X)
        return A * np.where(X[:, 0] < 0, scale_where_negative, 1.0)[:, None, None]

    return constraint


@pytest.mark.parametrize("kind", ["exact", "sparse"])
@pytest.mark.parametrize("scale", [1e-310, 1e-300, 1e300])  # subnormal: 13 digits left
def test_a_constraint_of_any_magnitude_gives_the_same_model(kind, scale):
    """Only ker A(q) matters: A and c A give the same model, even where c A is
    subnormal (1 / s overflowed: NaN predictions, or a fit blaming the noise)."""
    system, X, y, X_test = unicycle_data()
    X_test = np.r_[X_test, -np.abs(X_test)]  # query points on both sides
    kw = dict(kernel=unicycle_kernel(), optimizer=None)
    reference = make(kind, constraint=system.constraint, **kw).fit(X, y)
    scaled = make(kind, constraint=_scaled_unicycle(scale), **kw).fit(X, y)
    for a, b in zip(
        reference.predict(X_test, return_std=True), scaled.predict(X_test, return_std=True)
    ):
        np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-12)
    draws = scaled.sample_y(X_test, 3, random_state=0)  # in another frame of D_q: admissible
    assert np.abs(np.einsum("ikn,ins->iks", system.constraint(X_test), draws)).max() < 1e-10


def test_a_metric_of_any_magnitude_gives_the_same_model():
    system, X, y, X_test = unicycle_data()
    X_test = np.r_[X_test, -np.abs(X_test)]

    def metric(scale):
        def M(Z):
            weights = np.diag([1.0, 2.0, 0.5])
            return weights[None] * np.where(Z[:, 0] < 0, scale, 1.0)[:, None, None]

        return M

    kw = dict(constraint=system.constraint, kernel=unicycle_kernel(), optimizer=None)
    reference = NonholonomicGPRegressor(metric=metric(1.0), **kw).fit(X, y)
    tiny = NonholonomicGPRegressor(metric=metric(1e-310), **kw).fit(X, y)
    for a, b in zip(reference.predict(X_test, return_std=True), tiny.predict(X_test, True)):
        np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-12)


def test_an_adapted_basis_whose_coordinates_overflow_is_refused():
    system, X, y, X_test = unicycle_data()

    def basis(Z):
        return system.basis(Z) * np.where(Z[:, 0] < 0, 1e-310, 1.0)[:, None, None]

    gp = make("adapted", basis=basis, kernel=unicycle_kernel(), optimizer=None)
    with pytest.raises(ValueError, match=r"basis\(X\) has no finite pseudo-inverse"):
        gp.fit(np.r_[X, -np.abs(X[:1])], np.r_[y, y[:1]])
    gp.fit(np.abs(X), y)
    with pytest.raises(ValueError, match=r"basis\(X\) has no finite pseudo-inverse"):
        gp.predict(-np.abs(X_test))


def test_adapted_normalize_y_refuses_coordinates_it_would_lose():
    """scikit-learn divides each coordinate by its std: at 1e-160 its square is
    subnormal (a std of exactly 0 came back). The exact estimators refuse too."""
    system, X, y, _ = unicycle_data()
    gp = make("adapted", basis=system.basis, kernel=unicycle_kernel(), normalize_y=True)
    for tiny in (1e-160, 1e-170):  # at 1e-170 np.std itself underflows to 0
        with pytest.raises(ValueError, match="adapted coordinate nu_1 has std"):
            gp.fit(X, y * tiny)


@pytest.mark.parametrize("kind", KINDS)
def test_a_prediction_that_is_not_finite_is_an_error(kind):
    """A kernel that is NaN only away from the data: the fit is sound, the
    prediction there is no result to return."""
    system, X, y, X_test = unicycle_data()
    gp = make(
        kind,
        constraint=system.constraint,
        basis=system.basis,
        kernel=FarNaNKernel(1.0) + WhiteKernel(1e-2),
        optimizer=None,
    ).fit(X, y)
    far = X_test + 100.0
    with pytest.raises(ValueError, match="posterior mean is NaN or inf at 6 of 6"):
        gp.predict(far)
    with pytest.raises(ValueError, match="NaN or inf"):
        gp.sample_y(far)
