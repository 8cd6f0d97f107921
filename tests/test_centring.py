"""normalize_y centres on the constant whose projection best explains the data.

The model of the targets is y = f_p + P (mu + c) + scale * P g + noise, and
c = argmin sum_i ||y_i - f_p,i - P_i mu_i - P_i c||^2: the least-squares
solution of (sum_i P_i^T P_i) c = sum_i P_i^T r_i. Checked against that formula
written with the naive projectors, and the whole posterior against the naive
ambient reference with the centred prior mean and the scaled kernel.
"""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from sklearn.gaussian_process.kernels import RBF
from sklearn.gaussian_process.kernels import ConstantKernel as C

from _reference import (
    AffineConstraint,
    MetricField,
    Nominal,
    constraint_fields,
    naive_posterior,
    particular_solutions,
    projectors,
    rolling_disk_constraint,
    sample_major,
    split,
)
from sknhgp import (
    AdaptedCoordinatesGPRegressor,
    NonholonomicGPRegressor,
    SparseNonholonomicGPRegressor,
)
from sknhgp.systems import VerticalRollingDisk

# random targets are not admissible: the off-distribution warning is expected
pytestmark = pytest.mark.filterwarnings("ignore:The part of y outside D_q")


def reference_centring(constraint, X, Y, prior_mean=None, metric=None):
    """c and scale from their formulas, with the naive projectors."""
    A, b = split(constraint(X))
    M = None if metric is None else metric(X)
    P = projectors(A, M)
    mu = np.zeros_like(Y) if prior_mean is None else prior_mean(X)
    residual = Y - particular_solutions(A, b, M) - np.einsum("iab,ib->ia", P, mu)
    normal = np.einsum("ikn,ikl->nl", P, P)
    c = np.linalg.lstsq(normal, np.einsum("ikn,ik->n", P, residual), rcond=None)[0]
    centred = residual - np.einsum("iab,b->ia", P, c)
    scale = np.sqrt(np.mean(centred**2))
    dims = sum(A.shape[2] - np.linalg.matrix_rank(a) for a in A)  # of D_q, summed
    if np.linalg.matrix_rank(normal) >= dims:
        scale = 1.0  # the offset explains every sample's part in D_q: no spread there
    return c, scale, P, residual


@st.composite
def centring_problems(draw):
    constraint, d = draw(constraint_fields())
    n = constraint.coefficients.shape[2]
    if draw(st.booleans()):
        constraint = AffineConstraint(constraint, n, seed=draw(st.integers(0, 100)))
    metric = MetricField(draw(st.integers(0, 100)), d, n) if draw(st.booleans()) else None
    prior_mean = Nominal(n) if draw(st.booleans()) else None
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    N = draw(st.integers(3, 12))
    X, X_test = rng.normal(size=(N, d)), rng.normal(size=(4, d))
    Y = rng.normal(size=(N, n)) + rng.normal(size=n)  # a common offset to find
    return constraint, metric, prior_mean, X, Y, X_test


@given(centring_problems())
def test_offset_and_scale_are_the_least_squares_ones(problem):
    constraint, metric, prior_mean, X, Y, _ = problem
    c_ref, scale_ref, P, residual = reference_centring(constraint, X, Y, prior_mean, metric)

    def misfit(c):
        return np.sum((residual - np.einsum("iab,b->ia", P, c)) ** 2)

    for estimator in (NonholonomicGPRegressor, SparseNonholonomicGPRegressor):
        extra = {"n_inducing": len(X)} if estimator is SparseNonholonomicGPRegressor else {}
        gp = estimator(
            C(1.0) * RBF(1.0),
            constraint=constraint,
            metric=metric,
            prior_mean=prior_mean,
            alpha=0.1,
            normalize_y=True,
            optimizer=None,
            **extra,
        ).fit(X, Y)
        offset, scale = gp._posterior.offset, gp._posterior.scale
        # c is unique only up to the directions no P_i sees, and ill-conditioned
        # near them: compare what it is chosen for, the misfit, and the scale.
        assert misfit(offset) <= misfit(c_ref) * (1 + 1e-9) + 1e-12
        assert scale == pytest.approx(scale_ref, rel=1e-6)


@given(centring_problems())
def test_centred_posterior_equals_the_naive_reference(problem):
    constraint, metric, prior_mean, X, Y, X_test = problem
    signal, noise = C(1.3) * RBF(0.9), 0.05
    gp = NonholonomicGPRegressor(
        signal,
        constraint=constraint,
        metric=metric,
        prior_mean=prior_mean,
        alpha=noise,
        normalize_y=True,
        optimizer=None,
    ).fit(X, Y)
    # the centre itself is checked above; here, the model built on it
    c_ref, scale = gp._posterior.offset, gp._posterior.scale

    def centred_mean(Z):
        base = np.zeros((len(Z), Y.shape[1])) if prior_mean is None else prior_mean(Z)
        return base + c_ref

    mean_ref, cov_ref, lml_ref = naive_posterior(
        scale**2 * signal, constraint, X, Y, X_test, scale**2 * noise, centred_mean, metric
    )
    mean, cov = gp.predict(X_test, return_cov=True)
    cov = sample_major(cov, mean)
    size = max(1.0, np.abs(mean_ref).max())
    np.testing.assert_allclose(mean, mean_ref, atol=1e-8 * size)
    np.testing.assert_allclose(cov, cov_ref, atol=1e-8 * max(1.0, np.abs(cov_ref).max()))
    # the normalised likelihood is the ambient one in units of the scale
    assert gp.log_marginal_likelihood_value_ - Y.size * np.log(scale) == pytest.approx(
        lml_ref, rel=1e-8, abs=1e-8
    )


class Constant:
    """The same matrix at every q, moved by ``nudge`` at the first (a constant
    constraint or metric: one frame at every point, or all but one)."""

    def __init__(self, matrix, nudge=0.0):
        self.matrix, self.nudge = matrix, nudge

    def __call__(self, X):
        field = np.broadcast_to(self.matrix, (len(X),) + self.matrix.shape).copy()
        field[0] += self.nudge
        return field


@given(
    st.integers(0, 2**32 - 1), st.integers(2, 5), st.integers(1, 12), st.booleans(), st.booleans()
)
def test_one_frame_everywhere_centres_on_the_minimum_norm_least_squares_constant(
    seed, n, N, with_metric, biased
):
    """With one frame P the normal equations are P^T P c = P^T mean(r): mean(r) is
    a solution only for an orthogonal P, and never the minimum-norm one outside
    D; an oblique P_M (a constant metric) is solved by neither. A frame moved by
    1e-12 at one point (the equations summed over points) changes nothing."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(rng.integers(1, n), n))
    L = rng.normal(size=(n, n))
    metric = L @ L.T + 0.2 * np.eye(n) if with_metric else None
    X = rng.normal(size=(N, 1))
    Y = rng.normal(size=(N, n)) + 3.0 * biased * rng.normal(size=n)
    c_ref = reference_centring(
        Constant(A), X, Y, metric=None if metric is None else Constant(metric)
    )[0]
    for nudge in (0.0, 1e-12):
        for estimator in (NonholonomicGPRegressor, SparseNonholonomicGPRegressor):
            extra = {"n_inducing": N} if estimator is SparseNonholonomicGPRegressor else {}
            gp = estimator(
                C(1.0) * RBF(1.0),
                constraint=Constant(A, nudge),
                metric=None if metric is None else Constant(metric),
                alpha=0.1,
                normalize_y=True,
                optimizer=None,
                **extra,
            ).fit(X, Y)
            # P^T P has singular values 0 and >= 1 (P_M is a projector): the
            # minimum-norm solution is well-conditioned
            np.testing.assert_allclose(
                gp._posterior.offset, c_ref, atol=1e-9 * max(1.0, np.abs(c_ref).max())
            )


def test_without_a_constraint_the_centring_is_the_mean():
    rng = np.random.default_rng(0)
    X, Y = rng.normal(size=(20, 2)), rng.normal(size=(20, 3)) + [1.0, -2.0, 3.0]
    gp = NonholonomicGPRegressor(normalize_y=True, optimizer=None).fit(X, Y)
    np.testing.assert_array_equal(gp._posterior.offset, Y.mean(axis=0))


def test_the_disk_prior_rolls_at_the_data_rate():
    """Where the frames turn with phi the mean of y is no admissible centre:
    P(q) mean(y) halves the disk's rolling rate, P(q) c keeps it."""
    disk = VerticalRollingDisk()
    X, y = disk.training_data(random_state=0)
    gp = NonholonomicGPRegressor(
        constraint=disk.constraint, alpha=1e-2, normalize_y=True, optimizer=None
    ).fit(X, y)
    far = np.array([[0.0, 0.0, phi, 0.0] for phi in np.linspace(-np.pi, np.pi, 7)]) + [0, 0, 0, 50]
    P = projectors(rolling_disk_constraint(far))
    prior_rolling = np.einsum("iab,b->ia", P, gp._posterior.offset)[:, 3]
    data_rolling = y[:, 3].mean()
    np.testing.assert_allclose(
        prior_rolling, data_rolling, rtol=0.15
    )  # c is one vector for all phi
    naive = np.einsum("iab,b->ia", P, y.mean(axis=0))[:, 3]
    assert naive.mean() < 0.6 * data_rolling  # what centring on mean(y) gives
    # and the least-squares centre explains the data better than the mean does
    P_train = projectors(rolling_disk_constraint(X))

    def misfit(centre):
        return np.sum((y - np.einsum("iab,b->ia", P_train, centre)) ** 2)

    assert misfit(gp._posterior.offset) < 0.5 * misfit(y.mean(axis=0))


def test_adapted_coordinates_centre_each_coordinate_on_its_mean():
    """The adapted estimator's GPs centre nu = B^+ y on its mean: the least-squares
    constant in its own coordinates, so far from data f = B(q) mean(nu)."""
    disk = VerticalRollingDisk()
    X, y = disk.training_data(random_state=0)
    gp = AdaptedCoordinatesGPRegressor(
        C(1.0) * RBF(0.2), basis=disk.basis, alpha=1e-2, normalize_y=True, optimizer=None
    ).fit(X, y)
    far = np.array([[0.0, 0.0, 0.7, 0.0], [1.0, 2.0, -2.0, 0.0]]) + [0, 0, 0, 50]
    nu = np.einsum("imn,in->im", np.linalg.pinv(disk.basis(X)), y).mean(axis=0)
    np.testing.assert_allclose(
        gp.predict(far), np.einsum("inm,m->in", disk.basis(far), nu), atol=1e-10
    )


def _constant_metric(q):
    return np.repeat(np.diag([1.0, 2.0, 0.5])[None], len(q), axis=0)


@pytest.mark.parametrize("estimator", [NonholonomicGPRegressor, SparseNonholonomicGPRegressor])
@pytest.mark.parametrize("case", ["unicycle", "disk", "unicycle with a metric"])
def test_a_spread_all_outside_the_distribution_sets_no_scale(estimator, case):
    """Where the offset explains every sample's part in D_q (one sample), the
    centred residual is the noise outside D_q: a scale from it made the prior
    std that of the noise (2.8e-7 for a field of size 1.3, with 1e-6 of noise).
    The scale is 1, as for exactly admissible targets, and the prior far away
    has the kernel's std."""
    from sknhgp.systems import Unicycle

    rng = np.random.default_rng(0)
    metric = None
    if case.startswith("disk"):
        system = VerticalRollingDisk()
        X = np.array([[0.3, -0.2, 0.7, 0.1]])
    else:
        system, X = Unicycle(), np.array([[0.3, -0.2, 0.7]])
        metric = _constant_metric if case.endswith("metric") else None
    Y = system.true_field(X) + 1e-6 * rng.normal(size=X.shape)
    gp = estimator(
        C(1.0) * RBF(1.0),
        constraint=system.constraint,
        metric=metric,
        alpha=1e-2,
        normalize_y=True,
        optimizer=None,
    ).fit(X, Y)
    assert gp._posterior.scale == 1.0
    far = np.full((1, X.shape[1]), 50.0)
    _, std = gp.predict(far, return_std=True)
    assert std.max() == pytest.approx(1.0, rel=1e-6)
