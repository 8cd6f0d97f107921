"""The observation model, the prior mean, normalisation and the Kronecker path."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from _reference import (
    constant_constraint,
    naive_posterior,
    rolling_disk_constraint,
    rolling_disk_field,
    sample_major,
    unicycle_constraint,
    violation,
)
from sknhgp import NonholonomicGPRegressor


def paper_rolling_disk_data(seed):
    """Section V: states along three true trajectories, perturbed, noisy y."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, 10, 0.05)
    states = []
    for q0 in ([0, 0, 0.2, 0.1], [0, 0, -0.6, 0.4], [0, 0, 0.8, -0.5]):
        sol = solve_ivp(
            lambda _, q: rolling_disk_field(q[None])[0],
            (0, t[-1]),
            q0,
            t_eval=t,
            rtol=1e-9,
            atol=1e-9,
        )
        states.append(sol.y.T)
    states = np.concatenate(states)
    X = states[rng.choice(len(states), 120, replace=False)]
    X[:, 2:] += 0.05 * rng.normal(size=(120, 2))
    Y = rolling_disk_field(X) + 0.03 * rng.normal(size=(120, 4))
    return X, Y


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_learned_noise_is_the_ambient_noise_of_the_paper(seed):
    X, Y = paper_rolling_disk_data(seed)
    kernel = C(1.0) * RBF([1.0] * 4, length_scale_bounds=(1e-2, 1e4)) + WhiteKernel(1e-2)
    gp = NonholonomicGPRegressor(kernel, constraint=rolling_disk_constraint).fit(X, Y)
    # 480 noisy numbers (240 of them off the distribution): sd of the estimate ~7%
    assert gp.noise_variance_ == pytest.approx(0.03**2, rel=0.25)
    X_test, _ = paper_rolling_disk_data(seed + 100)
    mean = gp.predict(X_test)
    assert violation(rolling_disk_constraint(X_test), mean) < 1e-10
    assert np.sqrt(np.mean(np.sum((mean - rolling_disk_field(X_test)) ** 2, 1))) < 0.1


def test_off_distribution_residual_informs_the_noise():
    """Off-distribution noise alone fixes sigma^2, even where f is never seen."""
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(200, 3))
    Y = 0.1 * rng.normal(size=(200, 3))  # f = 0: pure ambient noise
    kernel = C(1.0, "fixed") * RBF(1.0, "fixed") + WhiteKernel(1.0)
    gp = NonholonomicGPRegressor(kernel, constraint=unicycle_constraint).fit(X, Y)
    off = np.mean(np.sum((np.einsum("ikn,in->ik", unicycle_constraint(X), Y)) ** 2, 1))
    assert off == pytest.approx(0.01, rel=0.3)
    assert gp.noise_variance_ == pytest.approx(0.01, rel=0.2)


def nominal(X):
    return np.column_stack([np.ones(len(X)), X[:, 0], np.sin(X[:, 2])])


def test_prior_mean_is_projected_far_from_the_data():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, size=(20, 3))
    Y = rng.normal(size=(20, 3))
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF(0.3),
        constraint=unicycle_constraint,
        prior_mean=nominal,
        alpha=1e-2,
        optimizer=None,
    ).fit(X, Y)
    far = rng.uniform(50, 60, size=(5, 3))
    A = unicycle_constraint(far)
    projected = nominal(far) - np.einsum("ikn,ik->in", A, np.einsum("ikn,in->ik", A, nominal(far)))
    np.testing.assert_allclose(gp.predict(far), projected, atol=1e-12)
    assert violation(A, nominal(far)) > 1e-2  # the nominal model itself is not admissible


@pytest.mark.parametrize("constraint", [unicycle_constraint, None])
def test_normalize_y_is_scale_equivariant_and_admissible(constraint):
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(30, 3))
    Y = np.column_stack([np.cos(X[:, 2]), np.sin(X[:, 2]), X[:, 0]]) + 0.01 * rng.normal(
        size=(30, 3)
    )
    X_test = rng.uniform(-2, 2, size=(8, 3))
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF(1.0), constraint=constraint, normalize_y=True, alpha=1e-3, optimizer=None
    )
    mean, std = gp.fit(X, Y).predict(X_test, return_std=True)
    big_mean, big_std = gp.fit(X, 1e3 * Y).predict(X_test, return_std=True)
    np.testing.assert_allclose(big_mean, 1e3 * mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(big_std, 1e3 * std, rtol=1e-9)
    if constraint is not None:
        assert violation(constraint(X_test), big_mean) < 1e-10
        samples = gp.sample_y(X_test, 3)
        assert violation(constraint(X_test), samples) < 1e-10


def switching(X):
    """Constant on x_0 < 5 (the training data), a different constant beyond."""
    A = constant_constraint(X)
    A[X[:, 0] >= 5, 1, :] = [0.0, 0.0, 1.0, 1.0]
    return A


@pytest.mark.parametrize("constraint", [constant_constraint, switching])
@pytest.mark.parametrize("per_sample_alpha", [False, True])
def test_kronecker_path_equals_the_naive_reference(constraint, per_sample_alpha):
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(15, 2))
    Y = rng.normal(size=(15, 4))
    X_test = np.vstack([rng.uniform(-2, 2, size=(4, 2)), rng.uniform(5, 6, size=(3, 2))])
    noise = rng.uniform(0.01, 0.1, size=15) if per_sample_alpha else 0.05
    signal = C(1.3) * RBF(0.8)
    gp = NonholonomicGPRegressor(signal, constraint=constraint, alpha=noise, optimizer=None)
    gp.fit(X, Y)
    assert gp.L_.shape == (15, 15)  # one N x N Cholesky for all outputs
    mean_ref, cov_ref, lml_ref = naive_posterior(signal, constraint, X, Y, X_test, noise)
    mean, cov = gp.predict(X_test, return_cov=True)
    cov = sample_major(cov, mean)
    np.testing.assert_allclose(mean, mean_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cov, cov_ref, rtol=1e-9, atol=1e-12)
    _, std = gp.predict(X_test, return_std=True)
    np.testing.assert_allclose(std**2, np.diag(cov_ref).reshape(std.shape), atol=1e-12)
    assert gp.log_marginal_likelihood_value_ == pytest.approx(lml_ref, rel=1e-10)
    assert violation(constraint(X_test), gp.sample_y(X_test, 3)) < 1e-10


def test_user_optimizer_and_restarts_are_used():
    rng = np.random.default_rng(0)
    X, Y = rng.uniform(-2, 2, size=(25, 3)), rng.normal(size=(25, 3))
    calls = []

    def optimizer(obj_func, initial_theta, bounds):
        value, gradient = obj_func(initial_theta)
        calls.append((initial_theta.copy(), gradient.shape))
        return initial_theta, value

    gp = NonholonomicGPRegressor(
        constraint=unicycle_constraint,
        optimizer=optimizer,
        n_restarts_optimizer=2,
        random_state=0,
        alpha=1e-2,
    ).fit(X, Y)
    assert len(calls) == 3 and all(shape == (2,) for _, shape in calls)
    best = min(calls, key=lambda c: -gp.log_marginal_likelihood(c[0]))[0]
    np.testing.assert_allclose(gp.kernel_.theta, best)
    fixed = NonholonomicGPRegressor(C(2.0) * RBF(0.5), optimizer=None).fit(X, Y)
    assert fixed.kernel_.k1.constant_value == 2.0 and fixed.kernel_.k2.length_scale == 0.5


def test_normalisation_ignores_the_off_distribution_part_of_the_nominal_model():
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(30, 3))
    Y = np.column_stack([np.cos(X[:, 2]), np.sin(X[:, 2]), 0.3 * X[:, 0]])
    Y += 0.01 * rng.normal(size=Y.shape)
    sideways = unicycle_constraint(X)[:, 0, :]  # unit normal to D_q

    def admissible_nominal(Z):
        return np.column_stack([np.cos(Z[:, 2]), np.sin(Z[:, 2]), np.zeros(len(Z))])

    def offset_nominal(Z):
        return admissible_nominal(Z) + 50 * unicycle_constraint(Z)[:, 0, :]

    assert np.abs(offset_nominal(X) - admissible_nominal(X) - 50 * sideways).max() < 1e-12
    fits = [
        NonholonomicGPRegressor(
            C(1.0) * RBF(1.0) + WhiteKernel(1e-3),
            constraint=unicycle_constraint,
            prior_mean=nominal_model,
            normalize_y=True,
            optimizer=None,
        ).fit(X, Y)
        for nominal_model in (admissible_nominal, offset_nominal)
    ]
    assert fits[0]._posterior.scale == pytest.approx(fits[1]._posterior.scale, rel=1e-12)
    assert fits[0].log_marginal_likelihood_value_ == pytest.approx(
        fits[1].log_marginal_likelihood_value_, rel=1e-10
    )
    X_test = rng.uniform(-2, 2, size=(5, 3))
    np.testing.assert_allclose(fits[0].predict(X_test), fits[1].predict(X_test), atol=1e-12)


class Rotations:
    """A(q) an invertible 2 x 2 rotation: D_q = {0} at every q."""

    def __call__(self, X):
        c, s = np.cos(X[:, 0]), np.sin(X[:, 0])
        return np.stack([np.stack([c, -s], 1), np.stack([s, c], 1)], 1)


def test_no_admissible_direction_anywhere():
    rng = np.random.default_rng(0)
    X, Y = rng.normal(size=(6, 1)), rng.normal(size=(6, 2))
    kernel = C(1.0) * RBF(1.0) + WhiteKernel(0.5)
    gp = NonholonomicGPRegressor(kernel, constraint=Rotations()).fit(X, Y)
    assert gp.noise_variance_ == pytest.approx(np.mean(Y**2), rel=1e-4)  # all noise
    mean, std = gp.predict(X, return_std=True)
    np.testing.assert_array_equal(mean, 0)
    np.testing.assert_allclose(std, 0, atol=1e-12)
    assert gp.sample_y(X, 2).shape == (6, 2, 2)


def test_a_failed_refit_leaves_the_model_as_it_was():
    rng = np.random.default_rng(0)
    X, Y = rng.normal(size=(8, 3)), rng.normal(size=(8, 3))
    gp = NonholonomicGPRegressor(C(1.0) * RBF(1.0), alpha=1e-2, optimizer=None).fit(X, Y)
    X_dup = X.copy()
    X_dup[1] = X_dup[0]
    gp.set_params(alpha=0.0)
    before = gp.predict(X[:2])
    with pytest.raises(np.linalg.LinAlgError):
        gp.fit(X_dup, Y)
    np.testing.assert_array_equal(gp.predict(X[:2]), before)  # not the prior, not broken
    assert np.abs(before).max() > 0


@pytest.mark.parametrize("n", [1, 7, 512, 513, 1100])
def test_inverse_from_the_cholesky_factor_is_symmetric_and_exact(n):
    """Blocked symmetrisation across panel edges; the upper triangle of L is never read."""
    from scipy.linalg import cholesky

    from sknhgp._linalg._gram import DenseGram

    rng = np.random.default_rng(n)
    A = rng.normal(size=(n, n))
    G = A @ A.T + n * np.eye(n)
    L = cholesky(G, lower=True)
    L[np.triu_indices(n, 1)] = rng.normal(size=n * (n - 1) // 2)  # garbage above the diagonal
    inverse = DenseGram(L).factor_inverse()
    np.testing.assert_array_equal(inverse, inverse.T)
    np.testing.assert_allclose(inverse @ G, np.eye(n), atol=1e-10)
