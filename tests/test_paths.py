"""Posterior sample paths revealed call by call, and rollouts of them."""

import copy
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from sklearn.base import BaseEstimator
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from _reference import constraint_fields, sample_major, violation
from sknhgp import (
    AdaptedCoordinatesGPRegressor,
    NonholonomicGPRegressor,
    PosteriorSample,
    SparseNonholonomicGPRegressor,
    rollout_samples,
)
from sknhgp._gp._sample_paths import _runge_kutta
from sknhgp._rollout import _Inputs
from sknhgp.kernels import ActiveDims, control_affine_kernel
from sknhgp.systems import CommandedUnicycle, Unicycle

# its module-scoped fixture is computed once: the whole module on one xdist worker
pytestmark = pytest.mark.xdist_group("test_paths")

UNICYCLE = Unicycle()
X, Y = UNICYCLE.training_data(random_state=0)
KERNEL = C(1.0) * RBF(1.0) + WhiteKernel(1e-3)
# well separated query sets, so that the reference's pseudo-inverse is well conditioned
FIRST, SECOND = X[:4] + 0.3, X[40:43] - 0.3

ESTIMATORS = {
    "exact": lambda: NonholonomicGPRegressor(KERNEL, constraint=UNICYCLE.constraint),
    "exact, normalised": lambda: NonholonomicGPRegressor(
        KERNEL, constraint=UNICYCLE.constraint, normalize_y=True
    ),
    "no constraint, normalised": lambda: NonholonomicGPRegressor(KERNEL, normalize_y=True),
    "adapted": lambda: AdaptedCoordinatesGPRegressor(
        KERNEL, basis=UNICYCLE.basis, normalize_y=True
    ),
    # fixed hyperparameters: optimised, the bound makes the posterior variance
    # as small as the nugget, which the reference conditioning does not have
    "sparse": lambda: SparseNonholonomicGPRegressor(
        KERNEL, constraint=UNICYCLE.constraint, n_inducing=20, optimizer=None, random_state=0
    ),
}


@pytest.fixture(scope="module", params=list(ESTIMATORS))
def fitted(request):
    return ESTIMATORS[request.param]().fit(X, Y)


def conditional_reference(estimator, first, second, values):
    """Mean and covariance of f(second) given f(first) = values, from the joint
    posterior that ``predict(return_cov=True)`` gives (Gaussian conditioning)."""
    points = np.vstack([first, second])
    mean, cov = estimator.predict(points, return_cov=True)
    cov = sample_major(cov, mean)
    k = values.size
    gain = cov[k:, :k] @ np.linalg.pinv(cov[:k, :k], rcond=1e-9, hermitian=True)
    conditional_mean = mean.ravel()[k:] + gain @ (values.ravel() - mean.ravel()[:k])
    return conditional_mean, cov[k:, k:] - gain @ cov[:k, k:]


def path_conditional(path, points):
    """The path's own conditional mean and covariance of f(points), before drawing."""
    terms, mean, cov, _, _ = path._conditional(path._posterior.at(points))
    return terms.mean.ravel() + terms.lift @ mean, terms.lift @ cov @ terms.lift.T


def test_each_call_is_conditioned_on_the_data_and_on_the_values_revealed_before(fitted):
    path = fitted.sample_path(0)
    mean, cov = path_conditional(path, FIRST)  # nothing revealed: the posterior
    expected_mean, expected_cov = fitted.predict(FIRST, return_cov=True)
    scale = np.abs(expected_cov).max()
    np.testing.assert_allclose(mean, expected_mean.ravel(), atol=1e-9)
    np.testing.assert_allclose(cov, sample_major(expected_cov, expected_mean), atol=1e-9 * scale)

    values = path(FIRST)
    mean, cov = path_conditional(path, SECOND)
    expected_mean, expected_cov = conditional_reference(fitted, FIRST, SECOND, values)
    np.testing.assert_allclose(mean, expected_mean, atol=1e-6 * np.sqrt(scale))
    np.testing.assert_allclose(cov, expected_cov, atol=1e-6 * scale)
    assert np.abs(cov).max() > 1e-3 * scale  # the second set is not determined by the first


def test_a_path_is_one_function_and_admissible(fitted):
    path = fitted.sample_path(1)
    first = path(FIRST)
    std = fitted.predict(FIRST, return_std=True)[1]
    later = path(np.vstack([SECOND, FIRST]))  # asked again, among new points
    assert path.n_revealed_ == 2 * len(FIRST) + len(SECOND)
    # the same values, to the nugget (1e-5 of the prior std)
    assert np.abs(later[len(SECOND) :] - first).max() < 1e-3 * std.max()
    assert np.abs(later[: len(SECOND)] - fitted.predict(SECOND)).max() > 1e-3 * std.max()
    A = UNICYCLE.constraint(SECOND)
    if isinstance(fitted, NonholonomicGPRegressor) and fitted.constraint is None:
        return
    assert violation(A, later[: len(SECOND)]) < 1e-12


def test_paths_differ_by_seed_and_repeat_with_it(fitted):
    draws = [fitted.sample_path(seed)(FIRST) for seed in (0, 0, 1)]
    np.testing.assert_array_equal(draws[0], draws[1])
    assert np.abs(draws[0] - draws[2]).max() > 0


@settings(max_examples=30, deadline=None)
@given(field=constraint_fields(), seed=st.integers(0, 2**16))
def test_prior_and_posterior_paths_are_admissible_for_random_constraints(field, seed):
    constraint, d = field
    rng = np.random.default_rng(seed)
    n = constraint(np.zeros((1, d))).shape[2]
    gp = NonholonomicGPRegressor(KERNEL, constraint=constraint, n_targets=n)
    points = [rng.normal(size=(5, d)) for _ in range(3)]
    prior_path = gp.sample_path(seed)
    for p in points:
        assert violation(constraint(p), prior_path(p)) < 1e-10
    train = rng.normal(size=(15, d))
    gp.fit(train, rng.normal(size=(15, n)))
    path = gp.sample_path(seed)
    for p in points:
        assert violation(constraint(p), path(p)) < 1e-10


@pytest.mark.parametrize("column", [False, True])
def test_one_output_gives_paths_of_predicts_shape(column):
    """One output, y of shape (n,) or (n, 1): predict's (n_points,), as scikit-learn's."""
    x = np.linspace(0, 1, 12)[:, None]
    y = np.sin(3 * x[:, :1]) if column else np.sin(3 * x[:, 0])
    gp = NonholonomicGPRegressor(KERNEL).fit(x, y)
    assert gp.predict(x[:3]).shape == (3,)
    assert gp.sample_path(0)(x[:3]).shape == (3,)
    assert pickle.loads(pickle.dumps(gp.sample_path(0)))(x[:3]).shape == (3,)


def test_runge_kutta_is_fourth_order():
    rotate = lambda Q: np.stack([-Q[:, 1], Q[:, 0]], axis=1)  # noqa: E731
    t = np.linspace(0, np.pi, 9)
    inputs = _Inputs(None, t, 1)
    truth = np.stack([np.cos(t), np.sin(t)], axis=1)
    errors = [
        np.abs(_runge_kutta(rotate, np.array([[1.0, 0.0]]), t, inputs, s)[0] - truth).max()
        for s in (1, 2)
    ]
    assert 12 < errors[0] / errors[1] < 20  # halving the step: 2^4 less error


def test_sample_rollouts_are_trajectories_of_one_function_each(fitted):
    start = UNICYCLE.test_initial_condition
    t = np.linspace(0, 2, 11)
    Q = rollout_samples(fitted, np.stack([start, start]), t, n_samples=3, random_state=0)
    assert Q.shape == (3, 2, 11, 3)
    np.testing.assert_array_equal(Q[:, :, 0], np.broadcast_to(start, (3, 2, 3)))
    # two trajectories of one draw from one start: the same function, the same trajectory
    np.testing.assert_allclose(Q[:, 0], Q[:, 1], atol=1e-4)
    assert np.abs(Q[0, 0, -1] - Q[1, 0, -1]).max() > 1e-3  # the draws differ
    again = rollout_samples(fitted, start, t, n_samples=3, random_state=0)
    assert again.shape == (3, 11, 3)


def test_sample_rollouts_spread_about_the_mean_rollout_and_cover_the_truth():
    gp = ESTIMATORS["exact, normalised"]().fit(X, Y)
    t = np.linspace(0, 3, 16)
    start = UNICYCLE.test_initial_condition
    Q = rollout_samples(gp, start, t, n_samples=40, random_state=0)
    spread = Q.std(axis=0)
    assert np.ptp(Q[:, 0], axis=0).max() == 0 and np.all(spread[-1] > spread[1])  # it accumulates
    truth = solve_ivp(
        lambda _, q: UNICYCLE.true_field(q[None])[0], (0, 3), start, t_eval=t, rtol=1e-10
    ).y.T
    z = np.abs(truth - Q.mean(axis=0)) / np.maximum(spread, 1e-12)
    assert np.all(z[1:] < 4), z.max()  # the true trajectory lies within the band


def test_sample_rollouts_with_commands_are_admissible():
    robot = CommandedUnicycle()
    kernel = control_affine_kernel(C(1.0) * ActiveDims(RBF([1.0] * 3), [0, 1, 2]), [3, 4])
    gp = NonholonomicGPRegressor(
        kernel + WhiteKernel(1e-3), constraint=robot.constraint, normalize_y=True
    ).fit(*robot.training_data(random_state=0))
    t, u, start = robot.test_trajectory()
    t, u, start = t[:41], u[:41], start[0]  # 2 s
    policy = lambda time, Q: np.tile([0.5, 0.2], (len(Q), 1))  # noqa: E731
    for control, n_samples in ((policy, 2), (u, 3)):
        Q = rollout_samples(gp, start, t, n_samples, control=control, random_state=0)
        assert Q.shape == (n_samples, 41, 3)
        # the no-side-slip constraint holds along every draw: x' sin phi = y' cos phi
        velocity = np.gradient(Q, t, axis=1)
        slip = velocity[..., 0] * np.sin(Q[..., 2]) - velocity[..., 1] * np.cos(Q[..., 2])
        assert np.abs(slip[:, 2:-2]).max() < 1e-3  # finite differences of O(dt^2)
        assert np.ptp(Q[:, -1], axis=0).min() > 1e-3  # and the draws differ


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_samples": 0}, "n_samples must be a positive integer"),
        ({"substeps": 0}, "substeps must be a positive integer"),
        ({"q0": [[np.nan, 0, 0]]}, "q0 must be finite"),
        ({"t_eval": [0.0]}, "t_eval must be a 1-D array of at least two times"),
    ],
)
def test_bad_arguments_are_named(kwargs, match):
    gp = NonholonomicGPRegressor(KERNEL, constraint=UNICYCLE.constraint)
    arguments = {"q0": np.zeros(3), "t_eval": [0.0, 1.0], **kwargs}
    with pytest.raises(ValueError, match=match):
        rollout_samples(gp, **arguments)
    with pytest.raises(TypeError, match="sample_path"):
        rollout_samples(lambda X: X, np.zeros(3), [0.0, 1.0])


def test_a_path_is_stable_where_the_posterior_variance_is_far_below_the_priors():
    """The nugget is relative to the prior variance: the rounding of the posterior
    covariance (the prior's minus what the data explain) is."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (200, 1))
    gp = NonholonomicGPRegressor(
        C(100.0, "fixed") * RBF(1.0, "fixed") + WhiteKernel(1e-8, "fixed")
    ).fit(x, np.sin(3 * x[:, 0]))
    points = np.linspace(-0.5, 0.5, 41)[:, None]
    assert gp.predict(points, return_std=True)[1].max() < 1e-3 * 10  # 1e-3 of the prior std
    path = gp.sample_path(0)
    values = [path(p[None]) for p in points]  # one by one, as an integrator asks
    assert np.abs(np.ravel(values) - gp.predict(points)).max() < 1e-2


@pytest.mark.filterwarnings("ignore:The part of y outside D_q")  # the refit's quality is moot
@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_a_path_made_before_a_refit_stays_a_draw_of_the_old_posterior(name):
    """The path keeps the posterior and the input checks of its making: a refit on
    wider X must neither reject the old inputs nor change the values."""
    estimator = ESTIMATORS[name]().fit(X, Y)
    untouched = copy.deepcopy(estimator)
    path, reference = estimator.sample_path(3), untouched.sample_path(3)
    np.testing.assert_array_equal(path(FIRST), reference(FIRST))
    estimator.set_params(optimizer=None)
    estimator.fit(np.hstack([X, X[:, :1]]), Y)
    np.testing.assert_allclose(path(SECOND), reference(SECOND), rtol=1e-12, atol=1e-12)


def test_a_prior_path_stays_the_prior_after_a_fit_or_a_change_of_kernel():
    gp = NonholonomicGPRegressor(
        C(1.0) * RBF(1.0) + WhiteKernel(1e-2), constraint=UNICYCLE.constraint
    )
    path = gp.sample_path(0)
    reference = NonholonomicGPRegressor(
        C(1.0) * RBF(1.0) + WhiteKernel(1e-2), constraint=UNICYCLE.constraint
    ).sample_path(0)
    np.testing.assert_array_equal(path(FIRST), reference(FIRST))
    gp.set_params(kernel__k1__k2__length_scale=0.01)  # in place, on the kernel object
    np.testing.assert_allclose(path(SECOND), reference(SECOND), rtol=1e-12, atol=1e-12)
    gp.set_params(optimizer=None).fit(np.hstack([X, X]), Y)
    np.testing.assert_allclose(path(FIRST - 0.5), reference(FIRST - 0.5), rtol=1e-12, atol=1e-12)


class _SkewedUnicycle(BaseEstimator):
    """The unicycle's constraint turned by a skew: a parameter a nested set_params reaches."""

    def __init__(self, skew=0.0):
        self.skew = skew

    def __call__(self, Z):
        A = UNICYCLE.constraint(Z)
        A[:, 0, 2] += self.skew
        return A


def test_a_prior_path_keeps_its_constraint_through_a_nested_set_params():
    """The path samples the prior of its making: a nested change of the constraint
    afterwards changed values it had revealed and broke the path's constraint."""
    gp = NonholonomicGPRegressor(KERNEL, constraint=_SkewedUnicycle())
    path = gp.sample_path(0)
    reference = NonholonomicGPRegressor(KERNEL, constraint=_SkewedUnicycle()).sample_path(0)
    np.testing.assert_array_equal(path(FIRST), reference(FIRST))
    gp.set_params(constraint__skew=0.4)
    values = path(SECOND)
    np.testing.assert_allclose(values, reference(SECOND), rtol=1e-12, atol=1e-12)
    assert np.abs(np.einsum("ikn,in->ik", UNICYCLE.constraint(SECOND), values)).max() < 1e-10


def test_the_fitted_posterior_keeps_its_kernel_when_kernel_is_changed():
    """log_marginal_likelihood(theta, clone_kernel=False) sets kernel_.theta; the
    posterior (predict, and a path drawn before) keeps the kernel it was computed
    with instead of mixing the new kernel with the old weights."""
    gp = NonholonomicGPRegressor(KERNEL, constraint=UNICYCLE.constraint).fit(X, Y)
    untouched = copy.deepcopy(gp)
    path, reference = gp.sample_path(5), untouched.sample_path(5)
    np.testing.assert_allclose(path(FIRST), reference(FIRST), rtol=1e-12, atol=1e-12)
    theta = gp.kernel_.theta + 0.4
    gp.log_marginal_likelihood(theta, clone_kernel=False)
    np.testing.assert_allclose(gp.kernel_.theta, theta, rtol=1e-14)  # through exp and log
    # a copy's arrays may take other SIMD paths: equal to rounding, not bitwise
    np.testing.assert_allclose(gp.predict(SECOND), untouched.predict(SECOND), rtol=1e-12)
    np.testing.assert_allclose(path(SECOND), reference(SECOND), rtol=1e-12, atol=1e-12)
    gp.partial_fit(X[:5] + 0.1, Y[:5])  # at the posterior's hyperparameters
    untouched.partial_fit(X[:5] + 0.1, Y[:5])
    np.testing.assert_allclose(gp.predict(SECOND), untouched.predict(SECOND), rtol=1e-12)


def test_a_path_of_something_else_is_named():
    with pytest.raises(TypeError, match="estimator must be an sknhgp estimator"):
        PosteriorSample(object())


def test_a_path_called_from_threads_takes_turns_and_stays_one_function(fitted):
    """Each call reads and grows the path's factor: from 4 threads, calls raised
    numpy's shape errors and left it inconsistent (n_revealed_ 42 with a factor
    of 27 points), broken for every later call. They take turns now, and the
    path answers again what it revealed (to its nugget)."""
    from concurrent.futures import ThreadPoolExecutor

    path = fitted.sample_path(0)
    points = [X[i : i + 3] + 0.01 * i for i in range(0, 40)]
    with ThreadPoolExecutor(4) as pool:
        values = list(pool.map(path, points))
    assert path.n_revealed_ == 120
    assert len(path._L) == len(path._noise)  # the factor and the draws agree
    again = path(points[7])
    np.testing.assert_allclose(again, values[7], atol=1e-3 * np.abs(values[7]).max())
    restored = pickle.loads(pickle.dumps(path))  # the lock is not pickled, but made again
    np.testing.assert_array_equal(restored(points[3]), path(points[3]))


def test_a_path_keeps_its_own_copy_of_the_points_it_was_asked(fitted):
    """The caller may reuse its array: the path's earlier values stay what they were."""
    path = fitted.sample_path(random_state=0)
    query = np.array(FIRST[:2])
    first = path(query)
    query += 0.1  # the caller's buffer, reused
    again = path(FIRST[:2])
    # repeated calls agree to the nugget, std 1e-5 of the prior's (1.0 here)
    np.testing.assert_allclose(again, first, atol=1e-4)
