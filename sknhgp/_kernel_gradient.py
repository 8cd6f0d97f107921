"""The likelihood gradient's kernel term, sum_ij S_ij dK_ij / dtheta, without dK.

scikit-learn's ``kernel(X, eval_gradient=True)`` returns the (N, N, p) tensor
dK / dtheta (at N = 4000 with five hyperparameters, 640 MB, assembled by
``np.dstack`` for every sum and product). The gradient only needs its
contraction with the weight matrix S of the likelihood, which for the common
kernels has a closed form in O(N^2) memory:

* ConstantKernel c: d K / d log c = K, so the term is sum(S * K);
* RBF (isotropic or ARD), K = exp(-|x - x'|^2_l / 2): d K / d log l_d =
  K (x_d - x'_d)^2 / l_d^2, and with M = S * K / l_d^2,
  sum_ij M_ij (x_id - x_jd)^2 = x_d^2 . (M 1 + M^T 1) - 2 x_d^T M x_d;
* a sum: the terms of its parts; a product k1 k2: those of k1 with weights
  S * K2 and of k2 with S * K1;
* ActiveDims: its kernel on the selected columns;
* a WhiteKernel is noise, not signal: no term (its gradient is the noise's).

Any other kernel (Matern, ExpSineSquared, ...) falls back to its own gradient
tensor, which is then as large as that kernel alone needs. The terms come in
the order of ``kernel.theta``.
"""

import numpy as np
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Product, Sum, WhiteKernel

from ._noise import is_noise, signal_kernel
from .kernels import ActiveDims


def _free(kernel, name):
    """Whether the hyperparameter ``name`` of ``kernel`` is in its theta."""
    return not any(h.fixed for h in kernel.hyperparameters if h.name == name)


def contract(kernel, X, S, K=None):
    """sum_ij S_ij d K_signal,ij / d theta for every entry of ``kernel.theta``.

    Parameters
    ----------
    kernel : Kernel
    X : ndarray of shape (N, d)
    S : ndarray of shape (N, N)
        The weights.
    K : ndarray of shape (N, N), optional
        ``signal_kernel(kernel, X)[0]`` (without the WhiteKernel part), if at hand.

    Returns
    -------
    terms : ndarray of shape (len(kernel.theta),)
    """
    if kernel.theta.size == 0:
        return np.zeros(0)
    if isinstance(kernel, WhiteKernel):
        return np.zeros(kernel.theta.size)
    if isinstance(kernel, Sum):
        # C * RBF + WhiteKernel: the signal part's matrix is K itself
        if is_noise(kernel.k2):
            return np.concatenate([contract(kernel.k1, X, S, K), np.zeros(kernel.k2.theta.size)])
        if is_noise(kernel.k1):
            return np.concatenate([np.zeros(kernel.k1.theta.size), contract(kernel.k2, X, S, K)])
        return np.concatenate([contract(kernel.k1, X, S), contract(kernel.k2, X, S)])
    if isinstance(kernel, Product):
        scaled = _scaled(kernel, X, S, K)
        if scaled is not None:
            return scaled
        K1, K2 = signal_kernel(kernel.k1, X)[0], signal_kernel(kernel.k2, X)[0]
        return np.concatenate(
            [contract(kernel.k1, X, S * K2, K1), contract(kernel.k2, X, S * K1, K2)]
        )
    if isinstance(kernel, ActiveDims):
        return contract(kernel.kernel, kernel._select(X), S, K)
    if isinstance(kernel, ConstantKernel):
        K = signal_kernel(kernel, X)[0] if K is None else K
        return np.array([np.einsum("ij,ij->", S, K)])
    if type(kernel) is RBF:
        K = signal_kernel(kernel, X)[0] if K is None else K
        return _rbf_terms(kernel, X, S * K)
    # any other kernel: its own gradient tensor, contracted
    _, gradient = kernel(X, eval_gradient=True)
    return np.einsum("ij,ijp->p", S, gradient)


def _rbf_terms(kernel, X, M):
    """The RBF's terms from M = weights * K_rbf."""
    scales = np.broadcast_to(np.asarray(kernel.length_scale, dtype=float), (X.shape[1],))
    terms = _squared_differences(M, X) / scales**2
    if np.ndim(kernel.length_scale) == 0 or len(np.atleast_1d(kernel.length_scale)) == 1:
        return np.array([terms.sum()])  # isotropic: one length scale for all columns
    return terms


def _scaled(product, X, S, K):
    """The terms of c * k (or k * c) from K = c K_k alone, or None.

    d K / d log c = K, so c's term is sum(S * K); k's weights are c S and its
    matrix K / c, whose product S * K an RBF uses as it is: neither factor's
    matrix is formed, nor the product's kernel evaluated again.
    """
    if K is None:
        return None
    for constant, other, first in ((product.k1, product.k2, True), (product.k2, product.k1, False)):
        if isinstance(constant, ConstantKernel) and constant.constant_value > 0:
            c = float(constant.constant_value)
            if constant.theta.size:
                own = np.array([np.einsum("ij,ij->", S, K)])
            else:
                own = np.zeros(0)
            if type(other) is RBF:
                rest = _rbf_terms(other, X, S * K) if other.theta.size else np.zeros(0)
            else:
                rest = contract(other, X, c * S, K / c)
            return np.concatenate([own, rest] if first else [rest, own])
    return None


def _squared_differences(M, X):
    """sum_ij M_ij (x_id - x_jd)^2 for every column d, in O(N^2 d), without the
    matrices of differences: x_d^2 . (M 1 + M^T 1) - 2 x_d^T M x_d.

    The columns are centred first: the sums depend on differences only, and
    centring keeps the expansion from cancelling.
    """
    X = X - X.mean(axis=0)
    weights = M.sum(axis=1) + M.sum(axis=0)
    return weights @ X**2 - 2.0 * np.einsum("id,id->d", X, M @ X)
