"""Cross-kernel gradients equal the off-diagonal block of the stacked kernel's."""

import numpy as np
import pytest
from sklearn.gaussian_process.kernels import RBF, ExpSineSquared, Matern, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp._linalg._cross_gradient import (
    cross_kernel,
    cross_kernel_gradient,
    cross_kernel_input_gradient,
    diag_kernel_gradient,
)
from sknhgp.kernels import ActiveDims, torus_kernel

KERNELS = [
    C(1.3) * RBF([0.7, 1.1, 2.0]) + WhiteKernel(0.1),
    C(2.0) * ActiveDims(RBF([0.5, 1.5]), [0, 2]),
    RBF(0.9) + C(0.5, "fixed") * Matern(1.2, nu=1.5),
    C(0.7) * torus_kernel([1, 2], [1.0, 0.5]),
    ExpSineSquared(1.0, 3.0) * RBF(2.0, "fixed"),
    RBF([1.0, 2.0, 3.0], "fixed"),
]


@pytest.mark.parametrize("kernel", KERNELS, ids=repr)
def test_cross_and_diagonal_gradients(kernel):
    rng = np.random.default_rng(0)
    X, Y = rng.normal(size=(5, 3)), rng.normal(size=(7, 3))
    K_s, G_s = kernel(np.vstack([X, Y]), eval_gradient=True)
    K, G = cross_kernel_gradient(kernel, X, Y)
    np.testing.assert_allclose(K, K_s[:5, 5:], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(cross_kernel(kernel, X, Y), K_s[:5, 5:], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(G, G_s[:5, 5:], rtol=1e-10, atol=1e-14)
    d, g = diag_kernel_gradient(kernel, Y)
    index = np.arange(5, 12)
    np.testing.assert_allclose(d, K_s[index, index], rtol=1e-12)
    np.testing.assert_allclose(g, G_s[index, index], rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("kernel", KERNELS + [ActiveDims(RBF(0.8), [1, 1])], ids=repr)
def test_input_gradient_matches_a_central_difference(kernel):
    rng = np.random.default_rng(1)
    X, Y = rng.normal(size=(4, 3)), rng.normal(size=(6, 3))
    gradient = cross_kernel_input_gradient(kernel, X, Y)
    h = 1e-6
    for d in range(3):
        shift = np.zeros(3)
        shift[d] = h
        numeric = (kernel(X + shift, Y) - kernel(X - shift, Y)) / (2 * h)
        np.testing.assert_allclose(gradient[:, :, d], numeric, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize(
    "shift, length_scale",
    [(0.0, [0.7, 1.1, 2.0]), (40.0, 1.0), (0.0, 0.05), (1e6, 0.3)],
    ids=[
        "product",
        "far from the origin: centred",
        "short scales: differences",
        "far, short: differences",
    ],
)
def test_rbf_cross_kernel_keeps_the_relative_accuracy_of_the_differences(shift, length_scale):
    """k(Z, X) as a product of augmented inputs where its rounding is bounded, by
    differences where it is not: k to a relative 1e-13 wherever it is above 1e-30
    (the difference of two sets of inputs many length scales from the origin, or
    from each other, is the case the expansion alone would lose)."""
    rng = np.random.default_rng(2)
    X = shift + rng.uniform(-2, 2, (300, 3))
    Z = np.vstack([X[:20] + 1e-9, X[20:25]])  # near and on training inputs
    kernel = RBF(length_scale)
    expected = np.exp(
        -0.5 * np.sum(((Z[:, None, :] - X[None, :, :]) / np.asarray(length_scale)) ** 2, axis=2)
    )
    K = cross_kernel(kernel, Z, X)
    shown = expected > 1e-30
    assert shown.sum() >= 25
    np.testing.assert_allclose(K[shown], expected[shown], rtol=1e-13)
    np.testing.assert_array_less(K, 1.0 + 1e-13)
