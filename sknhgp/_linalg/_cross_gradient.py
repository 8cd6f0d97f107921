"""k(X, Y) and its gradient with respect to the kernel's log-hyperparameters.

scikit-learn kernels return a gradient only for k(X, X). The sparse bound needs
it for the cross kernel k(Z, X) between inducing and training inputs. This
module computes it for the kernels a configuration-space model is built from
(sums, products, ConstantKernel, RBF, WhiteKernel, ActiveDims) and falls back
to the gradient of k([X; Y]), which costs (|X| + |Y|)^2 instead of |X| |Y|,
for any other kernel.

For optimising the inducing inputs it also gives the derivative of k(z, y)
with respect to its first argument, analytic for the same kernels and by a
central difference of the cross kernel (all rows of Z moved at once) for any
other.
"""

import numpy as np
from scipy.spatial.distance import cdist
from sklearn.gaussian_process.kernels import (
    RBF,
    ConstantKernel,
    Product,
    Sum,
    WhiteKernel,
)

from ..kernels import ActiveDims
from ._noise import writable_matrix

# The rounding of the RBF's exponent as a product of augmented inputs, in eps,
# up to which it replaces the pairwise differences (see _rbf_exponent).
_EXPANSION_ROUNDING = 512.0


def cross_kernel(kernel, X, Y, out=None):
    """k(X, Y), as ``kernel(X, Y)``, with fewer temporaries for the common kernels:
    a WhiteKernel term is skipped (zero between distinct argument sets), a
    constant factor scales in place, ActiveDims passes its columns on, and an
    RBF is exponentiated in place; in ``out`` (C-ordered, of its shape) if given."""
    if isinstance(kernel, Sum):
        if isinstance(kernel.k2, WhiteKernel):
            return cross_kernel(kernel.k1, X, Y, out)
        if isinstance(kernel.k1, WhiteKernel):
            return cross_kernel(kernel.k2, X, Y, out)
    if isinstance(kernel, Product):
        for constant, other in ((kernel.k1, kernel.k2), (kernel.k2, kernel.k1)):
            if isinstance(constant, ConstantKernel):
                K = cross_kernel(other, X, Y, out)
                K *= constant.constant_value
                return K
    if isinstance(kernel, ActiveDims):
        return cross_kernel(kernel.kernel, kernel._select(X), kernel._select(Y), out)
    if type(kernel) is RBF:
        K = _rbf_exponent(X, Y, np.asarray(kernel.length_scale, dtype=float), out)
        return np.exp(K, out=K)
    values = kernel(X, Y)
    if np.shape(values) != (len(X), len(Y)):  # nor broadcast into out
        raise ValueError(
            f"the kernel {kernel!r} returned shape {np.shape(values)} for k(X, Y) of "
            f"{len(X)} and {len(Y)} points; expected {(len(X), len(Y))}"
        )
    if out is None:  # scaled in place by a constant factor above
        return writable_matrix(kernel, values)
    out[...] = values
    return out


def _rbf_exponent(X, Y, scale, out=None):
    """-|x - y|^2 / 2 of the scaled inputs x / l, y / l, for every pair.

    As one product of the inputs, centred on X's mean and augmented by two
    columns, x . y - |x|^2 / 2 - |y|^2 / 2 (a GEMM, several times faster than
    cdist's loop over pairs), where that product's rounding, at most
    (d + 2) eps (|x|^2 + |y|^2), stays below ``_EXPANSION_ROUNDING`` eps: a
    relative error of k as small as cdist's own. Past it (inputs many length
    scales from the centre), cdist's differences.
    """
    shift = X.mean(axis=0)
    X, Y = (X - shift) / scale, (Y - shift) / scale
    x2, y2 = np.einsum("ij,ij->i", X, X), np.einsum("ij,ij->i", Y, Y)
    if (X.shape[1] + 2) * (x2.max(initial=0.0) + y2.max(initial=0.0)) > _EXPANSION_ROUNDING:
        E = cdist(X, Y, metric="sqeuclidean", out=out)
        E *= -0.5
        return E
    left = np.hstack([X, -0.5 * x2[:, None], np.ones((len(X), 1))])
    right = np.hstack([Y, np.ones((len(Y), 1)), -0.5 * y2[:, None]])
    return np.matmul(left, right.T, out=out)


def cross_kernel_gradient(kernel, X, Y):
    """k(X, Y) of shape (|X|, |Y|) and its gradient, shape (|X|, |Y|, n_theta)."""
    if isinstance(kernel, Sum):
        K1, G1 = cross_kernel_gradient(kernel.k1, X, Y)
        K2, G2 = cross_kernel_gradient(kernel.k2, X, Y)
        return K1 + K2, np.concatenate([G1, G2], axis=2)
    if isinstance(kernel, Product):
        K1, G1 = cross_kernel_gradient(kernel.k1, X, Y)
        K2, G2 = cross_kernel_gradient(kernel.k2, X, Y)
        return K1 * K2, np.concatenate([G1 * K2[:, :, None], K1[:, :, None] * G2], axis=2)
    if isinstance(kernel, ActiveDims):
        return cross_kernel_gradient(kernel.kernel, kernel._select(X), kernel._select(Y))
    n_theta = kernel.theta.shape[0]
    if isinstance(kernel, ConstantKernel):
        K = np.full((X.shape[0], Y.shape[0]), kernel.constant_value)
        return K, np.repeat(K[:, :, None], n_theta, axis=2)  # d c / d log c = c
    if isinstance(kernel, WhiteKernel):  # zero between distinct argument sets
        return np.zeros((X.shape[0], Y.shape[0])), np.zeros((X.shape[0], Y.shape[0], n_theta))
    if type(kernel) is RBF:  # not its subclass Matern
        scale = np.broadcast_to(np.asarray(kernel.length_scale, float), (X.shape[1],))
        scaled = (X[:, None, :] - Y[None, :, :]) / scale
        K = np.exp(-0.5 * np.sum(scaled**2, axis=2))
        if n_theta == 0:
            return K, np.zeros(K.shape + (0,))
        if np.ndim(kernel.length_scale) == 0 or len(np.atleast_1d(kernel.length_scale)) == 1:
            return K, (K * np.sum(scaled**2, axis=2))[:, :, None]
        return K, K[:, :, None] * scaled**2  # d K / d log l_d = K (x_d - y_d)^2 / l_d^2
    # any other kernel: the off-diagonal block of the stacked kernel's gradient
    K, G = kernel(np.vstack([X, Y]), eval_gradient=True)
    return K[: X.shape[0], X.shape[0] :], G[: X.shape[0], X.shape[0] :]


def diag_kernel_gradient(kernel, X):
    """k(x_i, x_i) of shape (|X|,) and its gradient, shape (|X|, n_theta)."""
    if isinstance(kernel, Sum):
        d1, g1 = diag_kernel_gradient(kernel.k1, X)
        d2, g2 = diag_kernel_gradient(kernel.k2, X)
        return d1 + d2, np.concatenate([g1, g2], axis=1)
    if isinstance(kernel, Product):
        d1, g1 = diag_kernel_gradient(kernel.k1, X)
        d2, g2 = diag_kernel_gradient(kernel.k2, X)
        return d1 * d2, np.concatenate([g1 * d2[:, None], d1[:, None] * g2], axis=1)
    if isinstance(kernel, ActiveDims):
        return diag_kernel_gradient(kernel.kernel, kernel._select(X))
    n_theta = kernel.theta.shape[0]
    if isinstance(kernel, (ConstantKernel, WhiteKernel)):
        value = kernel.diag(X)  # c, or the noise level: d value / d log value = value
        return value, np.repeat(value[:, None], n_theta, axis=1)
    if type(kernel) is RBF:  # not its subclass Matern
        return np.ones(X.shape[0]), np.zeros((X.shape[0], n_theta))
    K, G = kernel(X, eval_gradient=True)
    index = np.arange(X.shape[0])
    return K[index, index], G[index, index]


def cross_kernel_input_gradient(kernel, X, Y):
    """d k(x_p, y_i) / d x_p: shape (|X|, |Y|, n_features)."""
    if isinstance(kernel, Sum):
        return cross_kernel_input_gradient(kernel.k1, X, Y) + cross_kernel_input_gradient(
            kernel.k2, X, Y
        )
    if isinstance(kernel, Product):
        return cross_kernel_input_gradient(kernel.k1, X, Y) * kernel.k2(X, Y)[
            :, :, None
        ] + kernel.k1(X, Y)[:, :, None] * cross_kernel_input_gradient(kernel.k2, X, Y)
    if isinstance(kernel, ActiveDims):
        gradient = np.zeros((X.shape[0], Y.shape[0], X.shape[1]))
        columns = np.asarray(kernel.active_dims, dtype=int)
        inner = cross_kernel_input_gradient(kernel.kernel, kernel._select(X), kernel._select(Y))
        np.add.at(gradient, (slice(None), slice(None), columns), inner)  # a column may repeat
        return gradient
    if isinstance(kernel, (ConstantKernel, WhiteKernel)):  # constant in x away from y
        return np.zeros((X.shape[0], Y.shape[0], X.shape[1]))
    if type(kernel) is RBF:
        scale = np.broadcast_to(np.asarray(kernel.length_scale, float), (X.shape[1],))
        difference = X[:, None, :] - Y[None, :, :]
        K = np.exp(-0.5 * np.sum((difference / scale) ** 2, axis=2))
        return -K[:, :, None] * difference / scale**2
    # any other kernel: row p of k(X + h e_d, Y) moves with x_p only
    gradient = np.empty((X.shape[0], Y.shape[0], X.shape[1]))
    for d in range(X.shape[1]):
        step = 1e-6 * max(1.0, float(np.abs(X[:, d]).max(initial=0.0)))
        shift = np.zeros(X.shape[1])
        shift[d] = step
        gradient[:, :, d] = (kernel(X + shift, Y) - kernel(X - shift, Y)) / (2 * step)
    return gradient
