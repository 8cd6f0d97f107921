"""WhiteKernel terms are read as the ambient noise variance, with its gradient."""

import numpy as np
import pytest
from sklearn.gaussian_process.kernels import RBF, Matern, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp._linalg._noise import white_noise

KERNELS = [
    C(2.0) * RBF(1.5),
    C(2.0) * RBF([1.0, 2.0]) + WhiteKernel(0.3),
    WhiteKernel(0.3) + Matern(0.7) + WhiteKernel(0.1),
    C(0.5) * (RBF(1.0) + WhiteKernel(0.2)),
    (RBF(1.0) + WhiteKernel(0.2)) * C(0.5),
    C(2.0, "fixed") * RBF(1.0) + WhiteKernel(0.3),
]


@pytest.mark.parametrize("kernel", KERNELS, ids=repr)
def test_noise_is_what_the_kernel_adds_to_the_diagonal(kernel):
    X = np.random.default_rng(0).normal(size=(5, 2))
    variance, _ = white_noise(kernel)
    # k(X) - k(X, X): only WhiteKernel depends on whether Y is given
    np.testing.assert_allclose(kernel(X) - kernel(X, X.copy()), variance * np.eye(5))


@pytest.mark.parametrize("kernel", KERNELS, ids=repr)
def test_noise_gradient_matches_finite_differences(kernel):
    _, gradient = white_noise(kernel)
    theta, step = kernel.theta, 1e-6
    for p in range(theta.size):
        e = np.zeros_like(theta)
        e[p] = step
        up = white_noise(kernel.clone_with_theta(theta + e))[0]
        down = white_noise(kernel.clone_with_theta(theta - e))[0]
        assert gradient[p] == pytest.approx((up - down) / (2 * step), rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("kernel", [RBF(1.0) * WhiteKernel(0.1), WhiteKernel(0.1) ** 2])
def test_white_noise_in_other_positions_is_refused(kernel):
    with pytest.raises(ValueError, match="WhiteKernel may only appear"):
        white_noise(kernel)
