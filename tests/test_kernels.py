"""ActiveDims and the angle kernels: values, gradients, nesting, clone, pickle."""

import pickle

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.gaussian_process.kernels import RBF, ExpSineSquared, Matern, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.model_selection import GridSearchCV

from _reference import rolling_disk_constraint, rolling_disk_field
from sknhgp import NonholonomicGPRegressor
from sknhgp._noise import white_noise
from sknhgp.kernels import ActiveDims, circle_kernel, torus_kernel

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
    assert gp.log_marginal_likelihood_value_ > NonholonomicGPRegressor(
        kernel, constraint=rolling_disk_constraint, optimizer=None
    ).fit(X, Y).log_marginal_likelihood_value_


def test_grid_search_reaches_wrapped_parameters():
    X, Y = paper_like_data()
    gp = NonholonomicGPRegressor(
        C(1.0) * ActiveDims(RBF(1.0), [2, 3]), constraint=rolling_disk_constraint,
        alpha=1e-3, optimizer=None,
    )
    grid = {"kernel__k2__kernel__length_scale": [0.05, 2.0]}
    search = GridSearchCV(gp, grid, cv=3).fit(X, Y)
    assert search.best_params_ == {"kernel__k2__kernel__length_scale": 2.0}
    assert search.best_estimator_.kernel_.k2.kernel.length_scale == 2.0
