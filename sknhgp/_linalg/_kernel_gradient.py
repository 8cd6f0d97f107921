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
* ExpSineSquared on one column with a fixed period p (the circle kernel):
  d K / d log l = K 4 sin^2(pi (x - x') / p) / l^2 = K 2 (1 - cos(w x - w x')) / l^2,
  w = 2 pi / p, a sum of products of cos and sin of the two arguments;
* DotProduct sigma_0^2 + x . x': d K / d log sigma_0 = 2 sigma_0^2;
* a sum: the terms of its parts; a product k1 k2: those of k1 with weights
  S * K2 and of k2 with S * K1;
* ActiveDims: its kernel on the selected columns;
* a WhiteKernel is noise, not signal: no term (its gradient is the noise's).

Any other kernel (Matern, ExpSineSquared on several columns or with a free
period, ...) falls back to its own gradient tensor, which is then as large as
that kernel alone needs. The terms come in the order of ``kernel.theta``.

The same holds for a cross kernel k(X, Y) (the sparse bound's k(Z, X)), and
:func:`contract_inputs` gives sum_j S_ij d k(x_i, y_j) / d x_i, the gradient
in the inducing inputs, in the same closed forms.
"""

import numpy as np
from sklearn.gaussian_process.kernels import (
    RBF,
    ConstantKernel,
    DotProduct,
    ExpSineSquared,
    Product,
    Sum,
    WhiteKernel,
)

from ..kernels import ActiveDims
from ._cross_gradient import cross_kernel_gradient, cross_kernel_input_gradient
from ._noise import is_noise, signal_kernel

_BLOCK_ENTRIES = 1 << 20  # entries of S * K made at once (8 MB): a sparse block in one


def _free(kernel, name):
    """Whether the hyperparameter ``name`` of ``kernel`` is in its theta."""
    return not any(h.fixed for h in kernel.hyperparameters if h.name == name)


def _matrix(kernel, X, Y):
    """The signal kernel's matrix: k(X) less its WhiteKernel part, or k(X, Y)
    (to which a WhiteKernel adds nothing)."""
    return signal_kernel(kernel, X)[0] if Y is None else kernel(X, Y)


def contract(kernel, X, S, K=None, Y=None):
    """sum_ij S_ij d K_signal,ij / d theta for every entry of ``kernel.theta``.

    Parameters
    ----------
    kernel : Kernel
    X : ndarray of shape (N, d)
    S : ndarray of shape (N, N), or (N, N') with Y
        The weights.
    K : ndarray of the shape of S, optional
        ``signal_kernel(kernel, X)[0]`` (without the WhiteKernel part), or
        ``kernel(X, Y)`` with Y, if at hand.
    Y : ndarray of shape (N', d), optional
        The second argument of a cross kernel k(X, Y); None means k(X, X).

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
            return np.concatenate([contract(kernel.k1, X, S, K, Y), np.zeros(kernel.k2.theta.size)])
        if is_noise(kernel.k1):
            return np.concatenate([np.zeros(kernel.k1.theta.size), contract(kernel.k2, X, S, K, Y)])
        return np.concatenate([contract(kernel.k1, X, S, Y=Y), contract(kernel.k2, X, S, Y=Y)])
    if isinstance(kernel, Product):
        scaled = _scaled(kernel, X, S, K, Y)
        if scaled is not None:
            return scaled
        K1, K2 = _matrix(kernel.k1, X, Y), _matrix(kernel.k2, X, Y)
        return np.concatenate(
            [contract(kernel.k1, X, S * K2, K1, Y), contract(kernel.k2, X, S * K1, K2, Y)]
        )
    if isinstance(kernel, ActiveDims):
        return contract(kernel.kernel, kernel._select(X), S, K, kernel._select(Y))
    if isinstance(kernel, ConstantKernel):
        K = _matrix(kernel, X, Y) if K is None else K
        return np.array([np.einsum("ij,ij->", S, K)])
    if type(kernel) is RBF:
        K = _matrix(kernel, X, Y) if K is None else K
        return _rbf_terms(kernel, X, S, K, Y)[1]
    if isinstance(kernel, DotProduct):  # its only parameter is sigma_0
        return np.array([2.0 * kernel.sigma_0**2 * S.sum()])
    if _is_circle(kernel, X) and not _free(kernel, "periodicity"):
        K = _matrix(kernel, X, Y) if K is None else K
        cos, sin = _angles(kernel, X)
        cos_y, sin_y = (cos, sin) if Y is None else _angles(kernel, Y)
        # sum M (1 - cos(w x - w y)), M = S * K, cos(a - b) = cos a cos b + sin a sin b
        at_cos, at_sin, rows = hadamard_product(
            S, K, np.stack([cos_y, sin_y, np.ones_like(cos_y)], 1)
        ).T
        same = rows.sum() - cos @ at_cos - sin @ at_sin
        return np.array([2.0 * same / kernel.length_scale**2])
    # any other kernel: its own gradient tensor, contracted
    if Y is None:
        _, gradient = kernel(X, eval_gradient=True)
    else:
        _, gradient = cross_kernel_gradient(kernel, X, Y)
    return np.einsum("ij,ijp->p", S, gradient)


def contract_inputs(kernel, X, Y, S, K=None):
    """sum_j S_ij d k(x_i, y_j) / d x_i: the weights' gradient in X, shape (N, d).

    K is ``kernel(X, Y)`` if at hand. A kernel without a closed form falls back
    to :func:`~._cross_gradient.cross_kernel_input_gradient` (analytic, or a
    central difference), contracted.
    """
    if isinstance(kernel, Sum):
        return contract_inputs(kernel.k1, X, Y, S) + contract_inputs(kernel.k2, X, Y, S)
    if isinstance(kernel, Product):
        K1, K2 = kernel.k1(X, Y), kernel.k2(X, Y)
        return contract_inputs(kernel.k1, X, Y, S * K2, K1) + contract_inputs(
            kernel.k2, X, Y, S * K1, K2
        )
    if isinstance(kernel, ActiveDims):
        gradient = np.zeros(X.shape)
        columns = kernel._checked_dims(X.shape[1])
        inner = contract_inputs(kernel.kernel, kernel._select(X), kernel._select(Y), S, K)
        np.add.at(gradient, (slice(None), columns), inner)  # a column may repeat
        return gradient
    if isinstance(kernel, (ConstantKernel, WhiteKernel)):  # constant in x away from y
        return np.zeros(X.shape)
    if type(kernel) is RBF:  # d k / d x_i = -k (x_i - y_j) / l^2
        K = kernel(X, Y) if K is None else K
        moments = hadamard_product(S, K, np.hstack([Y, np.ones((len(Y), 1))]))  # M [Y, 1]
        scales = np.broadcast_to(np.asarray(kernel.length_scale, dtype=float), (X.shape[1],))
        return (moments[:, :-1] - moments[:, -1:] * X) / scales**2
    if isinstance(kernel, DotProduct):  # d (sigma_0^2 + x . y) / d x = y
        return S @ Y
    if _is_circle(kernel, X):  # d k / d x = -k w sin(w x - w y) / l^2, w = 2 pi / p
        K = kernel(X, Y) if K is None else K
        cos, sin = _angles(kernel, X)
        cos_y, sin_y = _angles(kernel, Y)
        at_cos, at_sin = hadamard_product(S, K, np.stack([cos_y, sin_y], 1)).T  # M = S * K
        sines = sin * at_cos - cos * at_sin  # sum_j M_ij sin(w x_i - w y_j)
        w = 2.0 * np.pi / kernel.periodicity
        return (-w / kernel.length_scale**2 * sines)[:, None]
    return np.einsum("ij,ijd->id", S, cross_kernel_input_gradient(kernel, X, Y))


def _is_circle(kernel, X):
    """ExpSineSquared on one column: a kernel on the circle."""
    return type(kernel) is ExpSineSquared and X.shape[1] == 1


def _angles(kernel, X):
    """cos and sin of w x, w = 2 pi / period, for the single column of X."""
    angle = (2.0 * np.pi / kernel.periodicity) * X[:, 0]
    return np.cos(angle), np.sin(angle)


def _rbf_terms(kernel, X, S, K, Y=None):
    """sum(S * K) and the RBF's terms, from the weights S and K = K_rbf (or c K_rbf
    with the weights S / c)."""
    scales = np.broadcast_to(np.asarray(kernel.length_scale, dtype=float), (X.shape[1],))
    total, squares = _squared_differences(S, K, X, Y)
    terms = squares / scales**2
    if np.ndim(kernel.length_scale) == 0 or len(np.atleast_1d(kernel.length_scale)) == 1:
        return total, np.array([terms.sum()])  # isotropic: one length scale for all columns
    return total, terms


def _scaled(product, X, S, K, Y=None):
    """The terms of c * k (or k * c) from K = c K_k alone, or None.

    d K / d log c = K, so c's term is sum(S * K); k's weights are c S and its
    matrix K / c, whose product S * K an RBF uses as it is: neither factor's
    matrix is formed, nor the product's kernel evaluated again.
    """
    if K is None:
        return None
    for constant, other, first in ((product.k1, product.k2, True), (product.k2, product.k1, False)):
        if isinstance(constant, ConstantKernel) and constant.constant_value > 0:
            rbf, X_rbf, Y_rbf = _as_rbf(other, X, Y)
            if rbf is not None:  # the moments of S * K once, for both
                total, rest = _rbf_terms(rbf, X_rbf, S, K, Y_rbf)
                own = np.array([total]) if constant.theta.size else np.zeros(0)
                rest = rest if rbf.theta.size else np.zeros(0)
            else:
                own = np.array([np.einsum("ij,ij->", S, K)]) if constant.theta.size else np.zeros(0)
                c = float(constant.constant_value)
                rest = contract(other, X, c * S, K / c, Y)
            return np.concatenate([own, rest] if first else [rest, own])
    return None


def _as_rbf(kernel, X, Y):
    """(the RBF, X, Y) of an RBF or of ActiveDims around one, on its columns;
    (None, X, Y) for any other kernel."""
    if isinstance(kernel, ActiveDims) and type(kernel.kernel) is RBF:
        return kernel.kernel, kernel._select(X), kernel._select(Y)
    return (kernel if type(kernel) is RBF else None), X, Y


def hadamard_product(S, K, H):
    """(S * K) @ H, by blocks of rows of at most 8 MB in one reused buffer: the
    N x N' product S * K, a temporary as large as the weights, is never made."""
    out = np.empty((S.shape[0], H.shape[1]))
    rows = max(1, _BLOCK_ENTRIES // max(S.shape[1], 1))
    buffer = np.empty(min(rows, S.shape[0]) * S.shape[1])
    for start in range(0, S.shape[0], rows):
        block = slice(start, min(start + rows, S.shape[0]))
        count = block.stop - block.start
        M = buffer[: count * S.shape[1]].reshape(count, S.shape[1])
        np.multiply(S[block], K[block], out=M)
        np.matmul(M, H, out=out[block])
    return out


def _squared_differences(S, K, X, Y=None):
    """sum(M) and sum_ij M_ij (x_id - y_jd)^2 for every column d, M = S * K, in
    O(N N' d), without the matrices of differences: x_d^2 . M 1 + 1^T M y_d^2 -
    2 x_d^T M y_d (Y = X when None), all from one product M [Y, Y^2, 1], made by
    blocks of rows (M is never formed whole).

    The columns are centred first, both by the same shift: the sums depend on
    differences only, and centring keeps the expansion from cancelling.
    """
    Y = X if Y is None else Y
    shift = Y.mean(axis=0)
    X, Y = X - shift, Y - shift
    d = X.shape[1]
    moments = hadamard_product(S, K, np.hstack([Y, Y**2, np.ones((len(Y), 1))]))
    rows = moments[:, -1]  # M 1
    squares = rows @ X**2 + moments[:, d:-1].sum(axis=0)
    return rows.sum(), squares - 2.0 * np.einsum("id,id->d", X, moments[:, :d])
