"""ActiveDims and the angle kernels: values, gradients, nesting, clone, pickle, errors.

And nonholonomic_gram, the paper's K_NH as a plain matrix: PSD, admissible, the
naive reference's and the estimator's prior covariance.
"""

import pickle

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st
from sklearn.base import clone
from sklearn.gaussian_process.kernels import RBF, ExpSineSquared, Matern, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.model_selection import GridSearchCV

from _reference import (
    AffineConstraint,
    MetricField,
    SmoothConstraint,
    constraint_fields,
    nh_gram,
    projectors,
    rolling_disk_constraint,
    rolling_disk_field,
    sample_major,
    unicycle_constraint,
    violation,
)
from sknhgp import NonholonomicGPRegressor
from sknhgp._linalg._noise import white_noise
from sknhgp.kernels import ActiveDims, circle_kernel, nonholonomic_gram, torus_kernel

X = np.random.default_rng(0).uniform(-3, 3, size=(7, 4))

KERNELS = {
    "rbf": ActiveDims(RBF([0.7, 1.3]), [2, 3]),
    "scaled matern": C(2.0) * ActiveDims(Matern(0.8, nu=2.5), [1]),
    "sum": ActiveDims(RBF(1.0), [0]) + ActiveDims(C(0.5) * RBF([1.0, 2.0]), [3, 1]),
    "torus": C(1.5) * torus_kernel([2, 3], [0.9, 1.4]),
    "circle": circle_kernel(2, 0.6),
}


def finite_difference_gradient(kernel, X, step=1e-6):
    theta = kernel.theta
    columns = []
    for p in range(theta.size):
        e = np.zeros_like(theta)
        e[p] = step
        up, down = kernel.clone_with_theta(theta + e)(X), kernel.clone_with_theta(theta - e)(X)
        columns.append((up - down) / (2 * step))
    return np.stack(columns, axis=-1)


@pytest.mark.parametrize("name", KERNELS)
def test_gradient_matches_finite_differences(name):
    kernel = KERNELS[name]
    K, gradient = kernel(X, eval_gradient=True)
    assert gradient.shape == (7, 7, kernel.theta.size) and kernel.theta.size > 0
    np.testing.assert_allclose(gradient, finite_difference_gradient(kernel, X), atol=1e-7)
    np.testing.assert_allclose(np.diag(K), kernel.diag(X))
    assert np.linalg.eigvalsh(K).min() > -1e-12


def test_values_are_those_of_the_wrapped_kernel_on_the_columns():
    inner = RBF([0.7, 1.3])
    np.testing.assert_allclose(KERNELS["rbf"](X, X[:3]), inner(X[:, 2:], X[:3, 2:]))


@pytest.mark.parametrize("name", KERNELS)
def test_clone_pickle_repr_and_hyperparameters(name):
    kernel = KERNELS[name]
    for copy in (clone(kernel), pickle.loads(pickle.dumps(kernel))):
        assert copy == kernel
        np.testing.assert_array_equal(copy(X), kernel(X))
    assert sum(h.n_elements for h in kernel.hyperparameters if not h.fixed) == kernel.theta.size
    assert kernel.bounds.shape == (kernel.theta.size, 2)
    rebuilt = kernel.clone_with_theta(kernel.theta + 0.1)
    np.testing.assert_allclose(rebuilt.theta, kernel.theta + 0.1)


def test_active_dims_is_stored_as_given():
    dims = (2, 3)
    assert ActiveDims(RBF(), dims).get_params()["active_dims"] is dims


def test_angles_are_periodic():
    shifted = X.copy()
    shifted[:, 2] += 2 * np.pi
    shifted[:, 3] -= 4 * np.pi
    for name in ("torus", "circle"):
        np.testing.assert_allclose(KERNELS[name](X, shifted), KERNELS[name](X), atol=1e-12)


def test_sklearn_exp_sine_squared_on_two_angles_is_not_periodic_per_angle():
    """Why torus_kernel is a product: the point of the docstring, checked."""
    k = ExpSineSquared(1.0, 2 * np.pi)
    a, b = np.array([[0.0, 0.0]]), np.array([[1.0, 2 * np.pi + 0.5]])
    assert not np.isclose(k(a, b), k(a, np.array([[1.0, 0.5]])))


def test_white_noise_inside_active_dims_is_ambient_noise():
    assert white_noise(ActiveDims(WhiteKernel(0.3), [0]) + RBF())[0] == 0.3


def paper_like_data():
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-3, 3, (60, 2)), rng.uniform(-1, 1, (60, 2))])
    return X, rolling_disk_field(X) + 0.03 * rng.normal(size=(60, 4))


def test_estimator_optimises_wrapped_hyperparameters():
    X, Y = paper_like_data()
    kernel = C(1.0) * ActiveDims(RBF([5.0, 5.0]), [2, 3]) + WhiteKernel(1e-2)
    gp = NonholonomicGPRegressor(kernel, constraint=rolling_disk_constraint).fit(X, Y)
    learned = gp.kernel_.k1.k2.kernel.length_scale
    assert not np.allclose(learned, 5.0)  # moved: the optimiser saw them
    assert (
        gp.log_marginal_likelihood_value_
        > NonholonomicGPRegressor(kernel, constraint=rolling_disk_constraint, optimizer=None)
        .fit(X, Y)
        .log_marginal_likelihood_value_
    )


def test_grid_search_reaches_wrapped_parameters():
    X, Y = paper_like_data()
    gp = NonholonomicGPRegressor(
        C(1.0) * ActiveDims(RBF(1.0), [2, 3]),
        constraint=rolling_disk_constraint,
        alpha=1e-3,
        optimizer=None,
    )
    grid = {"kernel__k2__kernel__length_scale": [0.05, 2.0]}
    search = GridSearchCV(gp, grid, cv=3).fit(X, Y)
    assert search.best_params_ == {"kernel__k2__kernel__length_scale": 2.0}
    assert search.best_estimator_.kernel_.k2.kernel.length_scale == 2.0


# --- ActiveDims: active_dims is stored as given and checked when the kernel is called

BAD_ACTIVE_DIMS = {
    "float": (2.7, TypeError, "active_dims must be a 1-D sequence"),
    "float entry": ([2.7], TypeError, r"integer column indices; got 2\.7"),
    "integral float": ([2.0, 3.0], TypeError, "integer column indices"),
    "float array": (np.array([2.0]), TypeError, "integer column indices"),
    "bool": (True, TypeError, "1-D sequence of column indices; got the bool True"),
    "bool entry": ([True, False], TypeError, "integer column indices; got True"),
    "text": (["a"], TypeError, "integer column indices; got 'a'"),
    "out of range": ([2, 4], ValueError, r"column 4, but X has 4 column\(s\)"),
    "negative": ([-1], ValueError, "non-negative"),
    "empty": ([], ValueError, "active_dims is empty"),
    "2-D": ([[2, 3]], ValueError, r"1-D sequence of column indices; got shape \(1, 2\)"),
    "scalar": (2, TypeError, r"1-D sequence of column indices, e\.g\. \[2\]; got the int 2"),
    "ragged": ([[2], [3, 1]], TypeError, r"integer column indices; got \[2\]"),
}


@pytest.mark.parametrize("name", BAD_ACTIVE_DIMS)
def test_bad_active_dims_are_refused_when_the_kernel_is_called(name):
    dims, error, message = BAD_ACTIVE_DIMS[name]
    kernel = ActiveDims(RBF(), dims)  # scikit-learn style: __init__ only stores
    assert kernel.get_params()["active_dims"] is dims
    copy = clone(kernel)
    repr(kernel)
    for call in (
        lambda: kernel(X),
        lambda: kernel(X, X[:2]),
        lambda: kernel.diag(X),
        lambda: kernel(X, eval_gradient=True),
        lambda: copy(X),
        lambda: (C(2.0) * kernel + WhiteKernel())(X),
    ):
        with pytest.raises(error, match="active_dims"):
            call()
        with pytest.raises(error, match=message):
            call()


ENTRIES = st.one_of(
    st.integers(-2, 6), st.booleans(), st.integers(-2, 6).map(np.int64), st.floats(-2, 6)
)


@given(
    entries=st.lists(ENTRIES, max_size=4),
    container=st.sampled_from([list, tuple, np.array]),
    n_features=st.integers(1, 5),
)
def test_the_quick_check_of_active_dims_is_the_full_one(entries, container, n_features):
    """The fast path for a list of in-range ints (a rollout calls the kernel at
    every step) selects what the full check selects, and refuses what it refuses."""
    kernel = ActiveDims(RBF(), container(entries))

    def outcome(check):
        try:
            return check(n_features).tolist()
        except (TypeError, ValueError) as error:
            return type(error), str(error)

    assert outcome(kernel._checked_dims) == outcome(kernel._validated_dims)


def test_active_dims_accepts_numpy_integers_and_repeats():
    expected = RBF([0.7, 1.3])(X[:, [2, 3]])
    for dims in ([2, 3], (2, 3), np.array([2, 3]), [np.int32(2), np.int64(3)], np.arange(2, 4)):
        np.testing.assert_array_equal(ActiveDims(RBF([0.7, 1.3]), dims)(X), expected)
    assert repr(ActiveDims(RBF(), np.array([2, 3]))).endswith("active_dims=[2, 3])")
    repeated = ActiveDims(RBF(1.0), [1, 1])(X)  # allowed: the same column twice
    np.testing.assert_allclose(repeated, RBF(1.0)(np.sqrt(2) * X[:, [1]]))


def test_x_must_be_two_dimensional():
    with pytest.raises(ValueError, match=r"n_samples, n_features.*shape \(4,\)"):
        ActiveDims(RBF(), [0])(X[0])


def test_estimator_reports_bad_active_dims():
    Xd, Y = paper_like_data()
    gp = NonholonomicGPRegressor(
        ActiveDims(RBF(1.0), [2, 4]), constraint=rolling_disk_constraint, optimizer=None
    )
    with pytest.raises(ValueError, match="active_dims"):
        gp.fit(Xd, Y)


# --- nonholonomic_gram: the paper's K_NH = P(q) k(q, q') P(q') as an (N n) x (N' n) matrix

SIGNAL = C(1.7) * RBF(0.8)


@st.composite
def gram_problems(draw):
    constraint, d = draw(constraint_fields())
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    X = rng.normal(size=(draw(st.integers(1, 8)), d))
    Y = rng.normal(size=(draw(st.integers(1, 5)), d))
    kernel = C(draw(st.floats(0.3, 3.0))) * RBF(draw(st.floats(0.3, 3.0)))
    return constraint, X, Y, kernel, draw(st.integers(0, 2**32 - 1))


def blocks(G, N, n, N2=None):
    """G of shape (N n, N' n) as G[i, a, j, b]."""
    return G.reshape(N, n, N if N2 is None else N2, n)


def _max(a):
    return max(np.abs(a).max(), 1e-300)


def condition(A):
    """The largest condition number of the A(q_i), over their nonzero singular values."""
    s = np.linalg.svd(A, compute_uv=False)
    s_max = s.max(axis=1, keepdims=True)
    kept = s > max(A.shape[1:]) * np.finfo(float).eps * s_max
    smallest = np.where(kept, s, np.inf).min(axis=1, keepdims=True)
    return float(np.max(np.where(np.isfinite(smallest), s_max / smallest, 1.0)))


@given(gram_problems())
def test_gram_is_symmetric_psd_admissible_and_the_naive_reference(problem):
    constraint, X, _, kernel, _ = problem
    A = constraint(X)
    N, n = len(X), A.shape[2]
    G = nonholonomic_gram(kernel, constraint, X)
    assert G.shape == (N * n, N * n)
    np.testing.assert_array_equal(G, G.T)
    assert np.linalg.eigvalsh(G).min() >= -1e-10 * _max(G)
    P = projectors(A)
    assert np.abs(G - nh_gram(kernel(X), P, P)).max() <= 1e-12 * _max(G)
    # A(x_i) annihilates block row i from the left (and block column j from the right)
    assert violation(A, blocks(G, N, n)) < 1e-10
    assert violation(A, blocks(G, N, n).transpose(2, 3, 0, 1)) < 1e-10


@given(gram_problems())
def test_cross_gram_is_the_off_diagonal_block_of_the_joint_one(problem):
    constraint, X, Y, kernel, _ = problem
    N, N2, n = len(X), len(Y), constraint(X).shape[2]
    G = nonholonomic_gram(kernel, constraint, X, Y)
    assert G.shape == (N * n, N2 * n)
    joint = nonholonomic_gram(kernel, constraint, np.vstack([X, Y]))
    assert np.abs(G - joint[: N * n, N * n :]).max() <= 1e-12 * _max(joint)
    np.testing.assert_allclose(nonholonomic_gram(kernel, constraint, Y, X), G.T, atol=1e-14)
    reference = nh_gram(kernel(X, Y), projectors(constraint(X)), projectors(constraint(Y)))
    assert np.abs(G - reference).max() <= 1e-12 * _max(G)
    assert violation(constraint(X), blocks(G, N, n, N2)) < 1e-10
    assert violation(constraint(Y), blocks(G, N, n, N2).transpose(2, 3, 0, 1)) < 1e-10


# found by hypothesis: A(q_3) has condition 1.5e3, A M^-1 A^T 2.6e7
_ILL_CONDITIONED = (
    SmoothConstraint(1656495, 3, 6, 5, 5),
    np.array(
        [
            [-0.80418365, -0.58116881, 1.43295582],
            [0.641099, 0.4073666, 1.45892445],
            [1.64666315, -1.28362247, 0.11599777],
            [-0.12219873, -1.43280655, 0.94514516],
        ]
    ),
    np.array([[-0.77884735, 1.20064904, -0.51105365]]),
    C(1.0) * RBF(1.0),
    1,
)


@given(gram_problems())
@example(_ILL_CONDITIONED)
def test_metric_gram_uses_the_m_orthogonal_projector(problem):
    constraint, X, Y, kernel, seed = problem
    A = constraint(X)
    N, n = len(X), A.shape[2]
    metric = MetricField(seed, X.shape[1], n)
    G = nonholonomic_gram(kernel, constraint, X, metric=metric)
    np.testing.assert_array_equal(G, G.T)
    assert np.linalg.eigvalsh(G).min() >= -1e-10 * _max(G)
    P_M = projectors(A, metric(X))
    assert np.abs(G - nh_gram(kernel(X), P_M, P_M)).max() <= 1e-10 * _max(G)
    # P_M is idempotent, so applying it again from either side changes nothing: to
    # rounding times the condition of A M^-1 A^T, which P_M inverts (2.6e7 at a
    # point where A's smallest singular value is 3e-3 of its largest: 3e-10)
    again = np.einsum("iac,icjb->iajb", P_M, blocks(G, N, n))
    M_inv_At = np.linalg.solve(metric(X), A.transpose(0, 2, 1))
    tolerance = 1e-10 + 100 * np.finfo(float).eps * condition(A @ M_inv_At)
    assert np.abs(again - blocks(G, N, n)).max() <= tolerance * _max(G)
    assert violation(A, blocks(G, N, n)) < 1e-10
    # the cross Gram matrix has P_M(y_j)^T on the right
    P_MY = projectors(constraint(Y), metric(Y))
    cross = nonholonomic_gram(kernel, constraint, X, Y, metric=metric)
    assert np.abs(cross - nh_gram(kernel(X, Y), P_M, P_MY)).max() <= 1e-10 * _max(cross)
    # the Euclidean metric is no metric, up to rounding: (A A^T)^+ squares A's condition
    identity = lambda Z: np.tile(np.eye(n), (len(Z), 1, 1))  # noqa: E731
    euclidean = nonholonomic_gram(kernel, constraint, X, metric=identity)
    tolerance = 1e-12 + 100 * np.finfo(float).eps * condition(A) ** 2
    plain = nonholonomic_gram(kernel, constraint, X)
    assert np.abs(euclidean - plain).max() <= tolerance * _max(G)


@given(gram_problems(), st.sampled_from(["plain", "metric", "affine"]))
def test_gram_is_the_prior_covariance_of_the_unfitted_estimator(problem, variant):
    constraint, X, _, kernel, seed = problem
    n = constraint(X).shape[2]
    metric = MetricField(seed, X.shape[1], n) if variant == "metric" else None
    if variant == "affine":
        constraint = AffineConstraint(constraint, n, seed % 1000)
    unfitted = NonholonomicGPRegressor(kernel, constraint=constraint, metric=metric, optimizer=None)
    cov = sample_major(*unfitted.predict(X, return_cov=True)[::-1])
    G = nonholonomic_gram(kernel, constraint, X, metric=metric)
    assert np.abs(cov - G).max() <= 1e-10 * _max(G)


def test_affine_constraints_enter_through_a_only():
    X = np.random.default_rng(1).normal(size=(5, 3))
    affine = AffineConstraint(unicycle_constraint, 3)
    np.testing.assert_array_equal(
        nonholonomic_gram(RBF(), affine, X), nonholonomic_gram(RBF(), unicycle_constraint, X)
    )


def test_no_constraint_is_k_times_the_identity_and_needs_n_outputs():
    X = np.random.default_rng(2).normal(size=(4, 2))
    G = nonholonomic_gram(SIGNAL, None, X, n_outputs=3)
    np.testing.assert_allclose(G, np.kron(SIGNAL(X), np.eye(3)))
    np.testing.assert_allclose(
        nonholonomic_gram(SIGNAL, None, X, X[:2], n_outputs=3),
        np.kron(SIGNAL(X, X[:2]), np.eye(3)),
    )
    with pytest.raises(ValueError, match="n_outputs is required when constraint is None"):
        nonholonomic_gram(SIGNAL, None, X)
    with pytest.warns(UserWarning, match="metric is ignored"):
        nonholonomic_gram(SIGNAL, None, X, metric=lambda Z: None, n_outputs=3)
    for bad, error in [(0, ValueError), (2.0, TypeError), (True, TypeError)]:
        with pytest.raises(error, match="n_outputs must be a positive integer"):
            nonholonomic_gram(SIGNAL, None, X, n_outputs=bad)


def test_a_white_kernel_is_evaluated_as_is():
    """Documented: pass the signal kernel; a WhiteKernel enters projected, P s^2 P^T."""
    X = np.random.default_rng(3).normal(size=(4, 3))
    with_noise = nonholonomic_gram(SIGNAL + WhiteKernel(0.25), unicycle_constraint, X)
    P = projectors(unicycle_constraint(X))
    noise = nh_gram(0.25 * np.eye(4), P, P)
    without = nonholonomic_gram(SIGNAL, unicycle_constraint, X)
    np.testing.assert_allclose(with_noise, without + noise)
    # k(X, Y) of a WhiteKernel is zero off the training set: Y given, no noise
    np.testing.assert_allclose(
        nonholonomic_gram(SIGNAL + WhiteKernel(0.25), unicycle_constraint, X, X[:2]),
        nonholonomic_gram(SIGNAL, unicycle_constraint, X, X[:2]),
    )


def unicycle_gram(X, Y=None, **kwargs):
    kernel = kwargs.pop("kernel", RBF())
    return nonholonomic_gram(kernel, kwargs.pop("constraint", unicycle_constraint), X, Y, **kwargs)


def spd(value, n):
    return lambda Z: value * np.ones((len(Z), n, n))


@pytest.mark.parametrize(
    "call, error, message",
    [
        (lambda X: unicycle_gram(X[:, :2]), ValueError, r"constraint\(X\) raised"),
        (lambda X: unicycle_gram(X[0]), ValueError, "Expected 2D"),
        (lambda X: unicycle_gram(np.where(X > 0, np.nan, X)), ValueError, "X contains NaN"),
        (lambda X: unicycle_gram(X, X[:, :2]), ValueError, "same number of features"),
        (lambda X: unicycle_gram(X, X + np.inf), ValueError, "Y contains infinity"),
        (lambda X: unicycle_gram(X, kernel="rbf"), TypeError, "kernel must be"),
        (
            lambda X: unicycle_gram(X, kernel=lambda A, B=None: np.ones((2, 2))),
            ValueError,
            r"kernel\(X\) must return a matrix of shape \(5, 5\); got shape \(2, 2\)",
        ),
        (
            lambda X: unicycle_gram(X, constraint=lambda Z: np.ones((len(Z), 1, 2)), n_outputs=3),
            ValueError,
            "n_outputs=3 disagrees",
        ),
        (lambda X: unicycle_gram(X, metric=spd(-1.0, 3)), ValueError, "positive definite"),
        (
            lambda X: unicycle_gram(X, metric=spd(1.0, 2)),
            ValueError,
            r"metric\(X\) must return M of shape",
        ),
    ],
    ids=[
        "constraint fails",
        "1-D X",
        "NaN X",
        "Y width",
        "inf Y",
        "kernel not callable",
        "kernel shape",
        "n_outputs disagrees",
        "metric not SPD",
        "metric shape",
    ],
)
def test_gram_errors_name_the_argument(call, error, message):
    X = np.random.default_rng(4).normal(size=(5, 3))
    with pytest.raises(error, match=message):
        call(X)


def test_the_kept_columns_follow_active_dims_and_select_fresh_copies():
    kernel = ActiveDims(RBF(), [2, 3])
    for _ in range(2):  # checked once, then kept: the same selection
        selected = kernel._select(X)
        np.testing.assert_array_equal(selected, X[:, [2, 3]])
        assert selected.strides == X[:, [2, 3]].strides  # the layout of indexing, too
        assert not np.shares_memory(selected, X)
    kernel.active_dims.append(0)  # changed in place
    np.testing.assert_array_equal(kernel._select(X), X[:, [2, 3, 0]])
    kernel.set_params(active_dims=(1,))
    np.testing.assert_array_equal(kernel._select(X), X[:, [1]])
    with pytest.raises(ValueError, match="holds column 3, but X has 3"):
        ActiveDims(RBF(), [3])._select(X[:, :3])
    for dims in ([3, 1], [1, 1], [0, 1, 3], [True], [2.0], np.array([1, 2]), []):
        kernel = ActiveDims(RBF(), dims)
        for width in (4, 3, 4):  # kept for width 4, then checked again for 3, then 4
            Z = X[:, :width]
            try:
                expected = Z[:, kernel._validated_dims(width)]
            except (TypeError, ValueError) as error:
                with pytest.raises(type(error)):
                    kernel._select(Z)
                continue
            np.testing.assert_array_equal(kernel._select(Z), expected)
    copy = pickle.loads(pickle.dumps(ActiveDims(RBF([0.7, 1.3]), [2, 3])))
    np.testing.assert_array_equal(copy(X), RBF([0.7, 1.3])(X[:, [2, 3]]))


@pytest.mark.parametrize(
    "make, error, match",
    [
        (lambda: torus_kernel([]), ValueError, "dims must be a non-empty sequence"),
        (lambda: torus_kernel(2), ValueError, "dims must be a non-empty sequence"),
        (lambda: torus_kernel([2, 3], [1.0, 2.0, 3.0]), ValueError, "one per angle"),
        (lambda: circle_kernel(0, 0.0), ValueError, "length_scale must be a positive"),
        (lambda: circle_kernel(0, -1.0), ValueError, "length_scale must be a positive"),
        (lambda: circle_kernel(-1), ValueError, "dim must be a column index"),
        (lambda: ActiveDims(None, [0]).theta, TypeError, "ActiveDims needs a scikit-learn Kernel"),
    ],
)
def test_bad_arguments_of_the_kernel_helpers_are_named(make, error, match):
    with pytest.raises(error, match=match):
        make()


@pytest.mark.parametrize(
    "kernel, error, match",
    [
        (RBF(-1.0) + WhiteKernel(1e-3), ValueError, "k1__length_scale = -1.0 must be positive"),
        (ActiveDims(None, [0]) + WhiteKernel(1e-3), TypeError, "not a valid scikit-learn kernel"),
    ],
)
def test_a_kernel_a_fit_cannot_start_from_is_named(kernel, error, match):
    # a negative length scale's log is NaN: the optimiser's start, blamed on it before
    X = np.random.default_rng(0).normal(size=(10, 3))
    gp = NonholonomicGPRegressor(kernel)
    with pytest.raises(error, match=match):
        gp.fit(X, X[:, 0])
    assert not hasattr(gp, "kernel_")
