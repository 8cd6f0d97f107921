"""Test helpers: constraint fields and a naive reference from the paper's formula.

The reference works in full ambient coordinates, with the (N n) x (N n) Gram
matrix of K_NH(q, q') = P(q) k(q, q') P(q') and P(q) = I - A(q)^+ A(q). It shares
no code with sknhgp.
"""

import numpy as np
import scipy.optimize
from hypothesis import strategies as st
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C


def rolling_disk_constraint(X, radius=1.0):
    """A(q) of the vertical rolling disk, q = (x, y, phi, theta) (paper eq. (5))."""
    phi = X[:, 2]
    A = np.zeros((X.shape[0], 2, 4))
    A[:, 0, 0] = 1.0
    A[:, 1, 1] = 1.0
    A[:, 0, 3] = -radius * np.cos(phi)
    A[:, 1, 3] = -radius * np.sin(phi)
    return A


def rolling_disk_field(X):
    """The paper's true field f* = B(q) (nu_nom + delta), section V."""
    phi, theta = X[:, 2], X[:, 3]
    eps = 0.18
    nu1 = 1.0 + 0.10 * np.sin(phi) + 0.06 * np.cos(theta)
    nu1 += eps * (0.60 * np.sin(phi - theta) + 0.25 * np.cos(2 * theta))
    nu2 = 0.35 + 0.08 * np.cos(phi) - 0.05 * np.sin(theta)
    nu2 += eps * (0.50 * np.cos(phi + theta) - 0.20 * np.sin(2 * phi))
    return np.stack([np.cos(phi) * nu1, np.sin(phi) * nu1, nu2, nu1], axis=1)


def unicycle_constraint(X):
    """No side slip: A(q) = [sin phi, -cos phi, 0], q = (x, y, phi)."""
    phi = X[:, 2]
    return np.stack([np.sin(phi), -np.cos(phi), np.zeros_like(phi)], axis=1)[:, None, :]


def constant_constraint(X, n=4):
    """A constant constraint: the first two outputs are equal, the third vanishes."""
    A = np.zeros((X.shape[0], 2, n))
    A[:, 0, 0], A[:, 0, 1], A[:, 1, 2] = 1.0, -1.0, 1.0
    return A


class SmoothConstraint:
    """A random smooth constraint field A(q) of shape (k, n) and rank <= ``rank``.

    A(q) = mix @ (C0 + C1 sin(w1 . q) + C2 cos(w2 . q)), mix of shape (k, rank).
    With ``drop``, the first row of the rank-``rank`` factor vanishes where
    q_0 > 0, so the rank of A(q) changes with q.
    """

    def __init__(self, seed, n_features, n, k, rank, drop=False):
        rng = np.random.default_rng(seed)
        self.coefficients = rng.normal(size=(3, rank, n))
        self.frequencies = rng.normal(size=(2, n_features))
        self.mix = np.eye(k) if rank == k else rng.normal(size=(k, rank))
        self.drop = drop

    def __call__(self, X):
        c0, c1, c2 = self.coefficients
        s = np.sin(X @ self.frequencies[0])[:, None, None]
        c = np.cos(X @ self.frequencies[1])[:, None, None]
        A0 = c0 + c1 * s + c2 * c
        if self.drop:
            A0[X[:, 0] > 0, 0, :] = 0.0
        return np.einsum("kr,irn->ikn", self.mix, A0)


@st.composite
def constraint_fields(draw):
    """Random smooth fields: n from 2 to 7, k from 1 to n-1, rank-deficient ones too.

    Returns the constraint and the number of features it reads.
    """
    n = draw(st.integers(2, 7))
    k = draw(st.integers(1, n - 1))
    rank = draw(st.integers(1, k))
    d = draw(st.integers(1, 3))
    seed = draw(st.integers(0, 2**32 - 1))
    return SmoothConstraint(seed, d, n, k, rank, drop=draw(st.booleans())), d


@st.composite
def covariances(draw, n):
    """A random PSD W of size n, of random rank (a low rank makes it singular)."""
    rank = draw(st.integers(1, n))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    B = rng.normal(size=(n, rank))
    return B @ B.T


@st.composite
def coregional_problems(draw):
    """A random constraint field, data, query points, 1 or 2 terms (k_r, W_r) and a noise."""
    constraint, d = draw(constraint_fields())
    n = constraint.coefficients.shape[2]
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    N, N_test = draw(st.integers(2, 8)), draw(st.integers(1, 4))
    X, X_test = rng.normal(size=(N, d)), rng.normal(size=(N_test, d))
    Y = rng.normal(size=(N, n))
    n_terms = draw(st.integers(1, 2))
    terms = [
        (C(draw(st.floats(0.3, 3.0))) * RBF(draw(st.floats(0.3, 3.0))), draw(covariances(n)))
        for _ in range(n_terms)
    ]
    noise = draw(st.floats(1e-2, 1.0))
    return constraint, X, Y, X_test, terms, noise


def fixed_terms(terms, noise):
    """The estimator of the terms (k_r, W_r) with fixed hyperparameters."""
    kernel = terms[0][0] + WhiteKernel(noise, "fixed")
    spec = [terms[0][1]] + [(W, k) for k, W in terms[1:]]
    return kernel, spec if len(terms) > 1 else terms[0][1]


class Nominal:
    """A smooth prior mean with n outputs that is not admissible."""

    def __init__(self, n):
        self.n = n

    def __call__(self, X):
        return np.stack([np.sin(X[:, 0] + j) for j in range(self.n)], axis=1)


class AffineConstraint:
    """A(q) f = b(q) with b = A(q) h(q) for a smooth h: consistent even where A is
    rank-deficient."""

    def __init__(self, homogeneous, n, seed=0):
        self.homogeneous = homogeneous
        self.weights = np.random.default_rng(seed).normal(size=n)

    def __call__(self, X):
        A = self.homogeneous(X)
        h = np.sin(X[:, :1] + self.weights[None, :])
        return A, np.einsum("ikn,in->ik", A, h)


def split(value):
    """(A, b) from what a constraint returns (b = 0 for homogeneous ones)."""
    return value if isinstance(value, tuple) else (value, np.zeros(value.shape[:2]))


class MetricField:
    """A smooth random SPD metric M(q) = L(q) L(q)^T + 0.2 I of size n x n."""

    def __init__(self, seed, n_features, n):
        rng = np.random.default_rng(seed)
        self.coefficients = rng.normal(size=(2, n, n))
        self.frequencies = rng.normal(size=n_features)

    def __call__(self, X):
        s = np.sin(X @ self.frequencies)[:, None, None]
        L = self.coefficients[0] + s * self.coefficients[1]
        return L @ L.transpose(0, 2, 1) + 0.2 * np.eye(L.shape[1])


def _pinv(A):
    """A^+ with numpy.linalg.matrix_rank's tolerance."""
    return np.linalg.pinv(A, rcond=max(A.shape[-2:]) * np.finfo(float).eps)


def projectors(A, M=None):
    """P(q_i) = I - A^+ A, or with a metric P_M = I - M^-1 A^T (A M^-1 A^T)^+ A."""
    n = A.shape[2]
    if M is None:
        return np.eye(n) - _pinv(A) @ A
    M_inv_At = np.linalg.solve(M, A.transpose(0, 2, 1))
    return np.eye(n) - M_inv_At @ _pinv(A @ M_inv_At) @ A


def particular_solutions(A, b, M=None):
    """A^+ b, or with a metric M^-1 A^T (A M^-1 A^T)^+ b (Gauss' principle)."""
    if M is None:
        return np.einsum("ink,ik->in", _pinv(A), b)
    M_inv_At = np.linalg.solve(M, A.transpose(0, 2, 1))
    return np.einsum("ink,ik->in", M_inv_At @ _pinv(A @ M_inv_At), b)


def nh_gram(K, P_left, P_right):
    """Ambient Gram matrix [P_i k_ij P_j^T], shape (N n, N' n)."""
    blocks = np.einsum("iab,ij,jcb->iajc", P_left, K, P_right)
    return blocks.reshape(P_left.shape[0] * P_left.shape[1], -1)


def naive_posterior(kernel, constraint, X, Y, X_test, noise, prior_mean=None, metric=None):
    """Posterior mean, covariance and log marginal likelihood in ambient coordinates.

    ``kernel`` is the signal kernel; observations carry ambient noise of variance
    ``noise`` (a float, or one per observation). Returns mean (N_test, n), cov
    (N_test n, N_test n) and the LML. With ``metric`` the projector is P_M.
    """
    n = Y.shape[1]
    (A, b), (A_test, b_test) = split(constraint(X)), split(constraint(X_test))
    M, M_test = (None, None) if metric is None else (metric(X), metric(X_test))
    P, P_test = projectors(A, M), projectors(A_test, M_test)
    mu = np.zeros_like(Y) if prior_mean is None else prior_mean(X)
    mu_test = np.zeros((X_test.shape[0], n)) if prior_mean is None else prior_mean(X_test)
    # the mean of f: the particular solution plus the projected nominal model
    mu = np.einsum("iab,ib->ia", P, mu) + particular_solutions(A, b, M)
    mu_test = np.einsum("iab,ib->ia", P_test, mu_test) + particular_solutions(
        A_test, b_test, M_test
    )

    K_yy = nh_gram(kernel(X), P, P) + np.diag(np.repeat(np.broadcast_to(noise, len(X)), n))
    K_sy = nh_gram(kernel(X_test, X), P_test, P)
    K_ss = nh_gram(kernel(X_test), P_test, P_test)
    r = (Y - mu).ravel()
    mean = mu_test.ravel() + K_sy @ np.linalg.solve(K_yy, r)
    cov = K_ss - K_sy @ np.linalg.solve(K_yy, K_sy.T)
    _, logdet = np.linalg.slogdet(K_yy)
    lml = -0.5 * r @ np.linalg.solve(K_yy, r) - 0.5 * logdet - 0.5 * r.size * np.log(2 * np.pi)
    return mean.reshape(-1, n), cov, lml


def relative_error(a, b):
    """max |a - b| relative to max |b|."""
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)


def violation(A, F):
    """max |A(q_i) f_i| / (max ||A(q_i)|| max |f|): admissibility, relative to size."""
    worst = np.abs(np.einsum("ikn,in...->ik...", A, F)).max()
    if worst == 0:
        return 0.0
    # the floor keeps subnormal values (far from all data) from counting as large
    size = max(np.abs(F).max(), 1e-300)
    return worst / (np.linalg.norm(A, axis=(1, 2)).max() * size)


def sample_major(cov, mean):
    """An estimator's joint covariance as the sample-major (N n, N n) matrix:
    from (N, N) for one output, (N, N, n) for independent outputs (block
    diagonal in the outputs) or (N, n, N, n); ``mean`` gives N and n."""
    n_points, n = mean.shape[0], 1 if mean.ndim == 1 else mean.shape[1]
    if cov.ndim == 2:
        return cov
    if cov.ndim == 3:
        full = np.zeros((n_points, n, n_points, n))
        for a in range(n):
            full[:, a, :, a] = cov[:, :, a]
        cov = full
    return cov.reshape(n_points * n, n_points * n)


def coregional_gram(terms, X, Y, P_left, P_right):
    """Ambient Gram [P_i (sum_r k_r(x_i, y_j) W_r) P_j^T] of the multi-output
    kernel, shape (N n, N' n); ``terms`` are pairs (scalar kernel, W)."""
    blocks = sum(
        np.einsum("iab,ij,bc,jdc->iajd", P_left, kernel(X, Y), W, P_right) for kernel, W in terms
    )
    return blocks.reshape(P_left.shape[0] * P_left.shape[1], -1)


def naive_coregional_posterior(terms, constraint, X, Y, X_test, noise):
    """Posterior mean (N_test, n), covariance (N_test n, N_test n) and LML of
    K_NH = P(q) [sum_r k_r(q, q') W_r] P(q') plus ambient noise, in ambient
    coordinates; ``constraint`` None is P = I."""
    n = Y.shape[1]

    def P(Z):
        if constraint is None:
            return np.broadcast_to(np.eye(n), (len(Z), n, n))
        return projectors(constraint(Z))

    P_train, P_test = P(X), P(X_test)
    K_yy = coregional_gram(terms, X, X, P_train, P_train) + noise * np.eye(Y.size)
    K_sy = coregional_gram(terms, X_test, X, P_test, P_train)
    K_ss = coregional_gram(terms, X_test, X_test, P_test, P_test)
    r = Y.ravel()
    mean = K_sy @ np.linalg.solve(K_yy, r)
    cov = K_ss - K_sy @ np.linalg.solve(K_yy, K_sy.T)
    _, logdet = np.linalg.slogdet(K_yy)
    lml = -0.5 * r @ np.linalg.solve(K_yy, r) - 0.5 * logdet - 0.5 * r.size * np.log(2 * np.pi)
    return mean.reshape(-1, n), cov, lml


def central_differences(function, point, h):
    """(f(x + h e_k) - f(x - h e_k)) / 2h for every coordinate k of ``point``."""
    return np.array(
        [(function(point + h * e) - function(point - h * e)) / (2 * h) for e in np.eye(point.size)]
    )


def converged(obj_func, initial_theta, bounds):
    """An optimiser run to the optimum: L-BFGS-B, then Newton steps on the gradient.

    scikit-learn's L-BFGS-B stops once the objective changes by less than
    ftol = 2.2e-9 of its value or the projected gradient is below 1e-5: two
    fits whose sums differ in the last bits stop at different points, 1e-6
    to 1e-5 apart in theta. Newton's steps take theta to where the gradient
    is its rounding; they use the gradient only (near the optimum the
    objective's rounding exceeds what a line search resolves), with the
    Hessian from forward differences of it (step 1e-5: Newton converges at a
    rate of about 1e-5). Hyperparameters on a bound stay there, and a run that stopped far from
    an optimum (a Newton step above 1e-3) is left as it is. The polish of
    benchmarks/bench_distributed.py's ``converged``.
    """
    result = scipy.optimize.minimize(
        obj_func, initial_theta, method="L-BFGS-B", jac=True, bounds=bounds
    )
    theta, lower, upper = result.x, bounds[:, 0], bounds[:, 1]
    free = (theta > lower + 1e-6) & (theta < upper - 1e-6)
    steps = 1e-5 * np.eye(theta.size)[free]
    for _ in range(4):
        gradient = obj_func(theta)[1]
        hessian = np.array([(obj_func(theta + h)[1] - gradient)[free] / 1e-5 for h in steps])
        try:
            step = np.linalg.solve((hessian + hessian.T) / 2, -gradient[free])
        except np.linalg.LinAlgError:
            break  # a flat direction: a restart that stopped away from an optimum
        if np.max(np.abs(step), initial=0.0) > 1e-3:
            break  # not near an optimum (a restart stopped elsewhere): no Newton there
        theta[free] = np.clip(theta[free] + step, lower[free], upper[free])
        if np.max(np.abs(step), initial=0.0) < 1e-10:
            break
    return theta, obj_func(theta)[0]


def optimum_shift_bound(objective, theta, other, other_theta, free=None, step=1e-5):
    """How far apart the converged optima of two objectives that agree to rounding can lie.

    ``objective(t) -> (value, gradient)`` has its optimum at ``theta``, ``other``
    at ``other_theta``, both run to convergence (see :func:`converged`): their
    gradients there, r and r', are rounding. Near ``theta`` the other's gradient
    is g(theta) + dg + H (t - theta), with dg the two gradients' difference at
    ``theta`` and H the Hessian; at ``other_theta`` it is r', so
    other_theta - theta = H^-1 (r' - r - dg), of norm at most
    ||H^-1|| (|r| + |r'| + |dg|). Twice that covers the second-order terms.
    H is a forward difference of the gradient (a relative error of about step).
    Only the ``free`` entries count (those not held on a bound).
    """
    free = np.ones(theta.size, bool) if free is None else free
    gradient = objective(theta)[1]
    residuals = np.linalg.norm(gradient[free]) + np.linalg.norm(other(other_theta)[1][free])
    difference = np.linalg.norm((other(theta)[1] - gradient)[free])
    steps = step * np.eye(theta.size)[free]
    hessian = np.array([(objective(theta + h)[1] - gradient)[free] for h in steps])
    hessian = (hessian + hessian.T) / (2 * step)
    return 2 * (residuals + difference) / np.min(np.abs(np.linalg.eigvalsh(hessian)))


def assert_same_optimum(gp, other, tight=1e-6):
    """Two fitted GPs' hyperparameters, each run to convergence, agree as far as
    their likelihoods' rounding lets optima agree (:func:`optimum_shift_bound`),
    and that is within ``tight``; those on a bound are on the same one."""
    theta, other_theta, bounds = gp.kernel_.theta, other.kernel_.theta, gp.kernel_.bounds
    free = (theta > bounds[:, 0] + 1e-6) & (theta < bounds[:, 1] - 1e-6)
    np.testing.assert_array_equal(other_theta[~free], theta[~free])  # the same bounds held
    bound = optimum_shift_bound(
        lambda t: gp.log_marginal_likelihood(t, eval_gradient=True),
        theta,
        lambda t: other.log_marginal_likelihood(t, eval_gradient=True),
        other_theta,
        free,
    )
    assert bound < tight
    assert np.linalg.norm(other_theta - theta) <= bound


def parametrize_with_checks(estimators, **kwargs):
    """scikit-learn's ``parametrize_with_checks`` with its checks in a list:
    scikit-learn 1.6 (our minimum) gives pytest a generator, which pytest 9.2
    deprecates and pytest 10 refuses; later versions give a list already."""
    import pytest
    from sklearn.utils import estimator_checks

    mark = estimator_checks.parametrize_with_checks(estimators, **kwargs)
    names, values = mark.args
    return pytest.mark.parametrize(names, list(values), **mark.kwargs)


# scikit-learn's estimator checks that fit y of one column (or 1-D y): a model of
# a field with two or more outputs, or discovery on velocities, cannot take it
# and says so. Each test module adds the checks of its own kind of estimator.
CHECKS_THAT_FIT_ONE_COLUMN = [
    "check_dict_unchanged",
    "check_dont_overwrite_parameters",
    "check_dtype_object",
    "check_estimators_dtypes",
    "check_estimators_fit_returns_self",
    "check_estimators_nan_inf",
    "check_estimators_overwrite_params",
    "check_estimators_pickle",
    "check_f_contiguous_array_estimator",
    "check_fit2d_1feature",
    "check_fit2d_1sample",
    "check_fit2d_predict1d",
    "check_fit_check_is_fitted",
    "check_fit_idempotent",
    "check_fit_score_takes_y",
    "check_methods_sample_order_invariance",
    "check_methods_subset_invariance",
    "check_n_features_in",
    "check_n_features_in_after_fitting",
    "check_pipeline_consistency",
    "check_positive_only_tag_during_fit",
    "check_readonly_memmap_input",
]
