"""The kernel term of the likelihood gradient, contracted without the (N, N, p) tensor."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.gaussian_process.kernels import (
    RBF,
    DotProduct,
    ExpSineSquared,
    Matern,
    WhiteKernel,
)
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp._linalg import _kernel_gradient
from sknhgp._linalg._kernel_gradient import contract, hadamard_product
from sknhgp._linalg._noise import signal_kernel
from sknhgp.kernels import ActiveDims, control_affine_kernel, torus_kernel


@st.composite
def signal_kernels(draw, d, depth=2):
    """Random trees of the kernels the contraction knows and some it does not."""
    leaves = [
        lambda: C(draw(st.floats(0.1, 3.0))),
        lambda: C(draw(st.floats(0.1, 3.0)), "fixed"),
        lambda: RBF(draw(st.floats(0.3, 3.0))),
        lambda: RBF(draw(st.lists(st.floats(0.3, 3.0), min_size=d, max_size=d))),
        lambda: RBF(1.0, "fixed"),
        lambda: Matern(draw(st.floats(0.3, 3.0)), nu=1.5),
        lambda: ExpSineSquared(draw(st.floats(0.5, 2.0)), 3.0),
        lambda: DotProduct(draw(st.floats(0.1, 2.0))),
        lambda: ActiveDims(RBF([1.0, 2.0]), [0, d - 1]),
    ]
    if depth == 0 or draw(st.booleans()):
        return leaves[draw(st.integers(0, len(leaves) - 1))]()
    left = draw(signal_kernels(d, depth - 1))
    right = draw(signal_kernels(d, depth - 1))
    return left + right if draw(st.booleans()) else left * right


def reference(kernel, X, S):
    """The contraction with scikit-learn's gradient tensor (WhiteKernel part removed)."""
    _, gradient = signal_kernel(kernel, X, eval_gradient=True)
    return np.einsum("ij,ijp->p", S, gradient)


@settings(max_examples=150, deadline=None)
@given(data=st.data(), seed=st.integers(0, 2**16), noisy=st.booleans())
def test_the_contraction_is_scikit_learns_gradient_contracted(data, seed, noisy):
    rng = np.random.default_rng(seed)
    d = data.draw(st.integers(2, 3))
    kernel = data.draw(signal_kernels(d))
    if noisy:
        kernel = kernel + WhiteKernel(0.1)
    X = rng.normal(size=(12, d)) + 100.0 * rng.normal(size=d)  # far from 0: no cancellation
    S = rng.normal(size=(12, 12))
    expected = reference(kernel, X, S)
    assert expected.shape == kernel.theta.shape
    np.testing.assert_allclose(
        contract(kernel, X, S), expected, rtol=1e-9, atol=1e-9 * np.abs(S).sum()
    )
    K, _ = signal_kernel(kernel, X)
    # with the signal matrix given, as the likelihood passes it
    np.testing.assert_allclose(
        contract(kernel, X, S, K), expected, rtol=1e-9, atol=1e-9 * np.abs(S).sum()
    )


@pytest.mark.parametrize("block", [1 << 20, 40])  # S * K in one block; in ragged ones of 2 rows
def test_the_package_kernels(monkeypatch, block):
    monkeypatch.setattr(_kernel_gradient, "_BLOCK_ENTRIES", block)
    rng = np.random.default_rng(0)
    X = rng.normal(size=(15, 5))
    S = rng.normal(size=(15, 15))
    for kernel in (
        C(1.0) * ActiveDims(RBF([1.0, 2.0]), [2, 3]) + WhiteKernel(1e-2),
        C(1.0) * torus_kernel([2, 3], [1.0, 0.5]),
        control_affine_kernel(C(1.0) * ActiveDims(RBF([1.0] * 3), [0, 1, 2]), [3, 4]),
        C(2.0) * (WhiteKernel(0.3) + C(1.0) * RBF(1.0)),
    ):
        expected = reference(kernel, X, S)
        np.testing.assert_allclose(contract(kernel, X, S), expected, rtol=1e-10)
        K, _ = signal_kernel(kernel, X)
        np.testing.assert_allclose(contract(kernel, X, S, K), expected, rtol=1e-10)


@pytest.mark.parametrize("shape", [(7, 5), (1, 9), (40, 3), (0, 4), (3, 0)])
def test_the_blocked_hadamard_product_is_the_product(monkeypatch, shape):
    monkeypatch.setattr(_kernel_gradient, "_BLOCK_ENTRIES", 12)  # blocks of 12 // columns rows
    rng = np.random.default_rng(1)
    S, K, H = rng.normal(size=shape), rng.normal(size=shape), rng.normal(size=(shape[1], 3))
    np.testing.assert_allclose(hadamard_product(S, K, H), (S * K) @ H, rtol=1e-12, atol=1e-12)
