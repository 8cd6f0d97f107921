"""The ambient observation noise carried by WhiteKernel terms of a scalar kernel.

scikit-learn's idiom ``C * RBF + WhiteKernel`` puts the noise variance on the
diagonal of k(X). For a nonholonomic GP that noise is the ambient noise
eta ~ N(0, sigma^2 I_n) of every observed vector, not a projected one: it also
governs the off-distribution residual (I - P(q)) y. So the estimator needs
sigma^2 and its gradient apart from the signal part of the kernel.
"""

import numpy as np
from sklearn.gaussian_process.kernels import (
    RBF,
    ConstantKernel,
    DotProduct,
    Exponentiation,
    ExpSineSquared,
    KernelOperator,
    Matern,
    Product,
    RationalQuadratic,
    Sum,
    WhiteKernel,
)

from ..kernels import ActiveDims

# scikit-learn's kernels whose k(X) is a new array each call (of the value's dtype for
# ConstantKernel: an int or float32 constant is converted)
_FRESH = (RBF, Matern, RationalQuadratic, ExpSineSquared, DotProduct, ConstantKernel)


def _contains_white(kernel):
    if isinstance(kernel, WhiteKernel):
        return True
    if isinstance(kernel, KernelOperator):
        return _contains_white(kernel.k1) or _contains_white(kernel.k2)
    if isinstance(kernel, (Exponentiation, ActiveDims)):
        return _contains_white(kernel.kernel)
    return any(
        _contains_white(value)
        for name, value in kernel.get_params(deep=False).items()
        if hasattr(value, "theta") and value is not kernel
    )


def white_noise(kernel):
    """Noise variance of the WhiteKernel terms of ``kernel`` and its gradient.

    Parameters
    ----------
    kernel : sklearn.gaussian_process.kernels.Kernel
        WhiteKernel terms may appear in sums, or scaled by a ConstantKernel.

    Returns
    -------
    variance : float
        sigma^2, the value the WhiteKernel terms add to the diagonal of k(X).
    gradient : ndarray of shape (len(kernel.theta),)
        d sigma^2 / d theta, theta being the kernel's log-hyperparameters.
    """
    # theta only where its size is needed: assembling it (scikit-learn's
    # hyperparameters, by dir()) at every node costs more than the rest
    if isinstance(kernel, WhiteKernel):
        level = kernel.noise_level
        return level, np.full(kernel.theta.shape[0], level)  # d level / d log(level) = level
    if not _contains_white(kernel):
        return 0.0, np.zeros(kernel.theta.shape[0])
    if isinstance(kernel, ActiveDims):  # white noise does not depend on the columns
        return white_noise(kernel.kernel)
    if isinstance(kernel, Sum):
        v1, g1 = white_noise(kernel.k1)
        v2, g2 = white_noise(kernel.k2)
        return v1 + v2, np.concatenate([g1, g2])
    if isinstance(kernel, Product):
        for scale, noisy, scale_first in (
            (kernel.k1, kernel.k2, True),
            (kernel.k2, kernel.k1, False),
        ):
            if isinstance(scale, ConstantKernel):
                c = scale.constant_value
                v, g = white_noise(noisy)
                g_scale = np.full(scale.theta.shape[0], c * v)
                parts = [g_scale, c * g] if scale_first else [c * g, g_scale]
                return c * v, np.concatenate(parts)
    raise ValueError(
        f"kernel={kernel!r}: a WhiteKernel may only appear as a term of a sum or "
        "scaled by a ConstantKernel (e.g. C * RBF + WhiteKernel), because it is "
        "read as the ambient observation noise."
    )


def signal_kernel(kernel, X, eval_gradient=False):
    """k(X) without its WhiteKernel part (and that part's gradient removed too).

    Returns (K, K_gradient); K_gradient is None unless ``eval_gradient``.
    """
    _, noise_grad = white_noise(kernel)  # also: a ValueError for misplaced noise
    K_gradient = None
    if eval_gradient:  # K itself as without the gradient: (k + s^2) - s^2 would lose k
        K_gradient = np.asarray(kernel(X, eval_gradient=True)[1], dtype=float)
        K_gradient[np.diag_indices(X.shape[0])] -= noise_grad
    return _signal_matrix(kernel, X), K_gradient


def writable_matrix(kernel, K):
    """``K = kernel(...)`` as a float64 array that may be written in place: a
    kernel we do not know may return an array it keeps (a precomputed Gram)."""
    return K if type(kernel) in _FRESH and K.dtype == np.float64 else np.array(K, dtype=float)


def _signal_matrix(kernel, X):
    """k(X) without its WhiteKernel part, sums and scalings done in place in the
    array of their first part: scikit-learn's ``kernel(X)`` makes an N x N array
    for every constant, product and sum (for C * RBF + WhiteKernel four beside
    the RBF's), and the noise it adds would only be taken off again."""
    if is_noise(kernel):
        return np.zeros((X.shape[0], X.shape[0]))
    if isinstance(kernel, Sum):
        if is_noise(kernel.k1) or is_noise(kernel.k2):
            return _signal_matrix(kernel.k2 if is_noise(kernel.k1) else kernel.k1, X)
        K = _signal_matrix(kernel.k1, X)
        K += _signal_matrix(kernel.k2, X)
        return K
    if isinstance(kernel, Product):
        for scale, other in ((kernel.k1, kernel.k2), (kernel.k2, kernel.k1)):
            if isinstance(scale, ConstantKernel):
                K = _signal_matrix(other, X)
                K *= scale.constant_value
                return K
        K = _signal_matrix(kernel.k1, X)  # noise in neither factor (white_noise checked)
        K *= _signal_matrix(kernel.k2, X)
        return K
    if isinstance(kernel, ActiveDims):
        return _signal_matrix(kernel._inner, kernel._select(X))
    K = writable_matrix(kernel, kernel(X))
    if _contains_white(kernel):
        K[np.diag_indices(X.shape[0])] -= white_noise(kernel)[0]
    return K


def signal_diag(kernel, X):
    """diag k(X) without its WhiteKernel part: the latent field's prior variance."""
    return kernel.diag(X) - white_noise(kernel)[0]


def signal_part(kernel):
    """``kernel`` without its WhiteKernel terms (C * RBF + WhiteKernel -> C * RBF).

    Raises a ValueError for a kernel that is noise alone.
    """
    if isinstance(kernel, Sum):
        first, second = _contains_white(kernel.k1), _contains_white(kernel.k2)
        if first and second:
            return signal_part(kernel.k1) + signal_part(kernel.k2)
        if first:
            return kernel.k2 if is_noise(kernel.k1) else signal_part(kernel.k1) + kernel.k2
        if second:
            return kernel.k1 if is_noise(kernel.k2) else kernel.k1 + signal_part(kernel.k2)
    if is_noise(kernel):
        raise ValueError(f"kernel={kernel!r} is observation noise alone: it has no signal part.")
    return kernel


def is_noise(kernel):
    """The kernel is white noise alone (WhiteKernel, sums of them, scaled): no signal."""
    if isinstance(kernel, WhiteKernel):
        return True
    if isinstance(kernel, Sum):
        return is_noise(kernel.k1) and is_noise(kernel.k2)
    if isinstance(kernel, Product):
        return any(
            isinstance(a, ConstantKernel) and is_noise(b)
            for a, b in ((kernel.k1, kernel.k2), (kernel.k2, kernel.k1))
        )
    return False
