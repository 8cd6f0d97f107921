"""The reference Gram matrix of the nonholonomic kernel K_NH = P k P^T, written
straight from the paper's formulas (the estimators work in reduced coordinates
instead), and the projectors P(q) it is built of."""

import numpy as np
from sklearn.gaussian_process.kernels import Kernel
from sklearn.utils import check_array

from .._core._callables import evaluate_constraint, evaluate_metric
from .._core._typing import Array, ArrayLike, Constraint, Field
from .._core._warn import warn


def _pinv(A):
    """A^+ of every matrix of a stack, with :func:`numpy.linalg.matrix_rank`'s tolerance.

    The estimators decide the rank of A(q) with the same tolerance,
    ``max(k, n) * eps * s_max``, so that they and this reference agree on it.
    """
    return np.linalg.pinv(A, rcond=max(A.shape[-2:], default=1) * np.finfo(float).eps)


def _projectors(A, M=None):
    """P(q_i) = I - A^+ A, or with a metric P_M = I - M^-1 A^T (A M^-1 A^T)^+ A."""
    identity = np.eye(A.shape[2])
    if M is None:
        return identity - _pinv(A) @ A  # eq. (projector)
    M_inv_At = np.linalg.solve(M, A.transpose(0, 2, 1))
    return identity - M_inv_At @ _pinv(A @ M_inv_At) @ A


def _check_n_outputs(n_outputs):
    if n_outputs is None:
        raise ValueError(
            "n_outputs is required when constraint is None: the kernel is then "
            "k(q, q') I_n and n cannot be read from a constraint; pass n_outputs=n"
        )
    if isinstance(n_outputs, (bool, np.bool_)) or not isinstance(n_outputs, (int, np.integer)):
        raise TypeError(f"n_outputs must be a positive integer; got {n_outputs!r}")
    if n_outputs < 1:
        raise ValueError(f"n_outputs must be a positive integer; got {n_outputs}")
    return int(n_outputs)


def nonholonomic_gram(
    kernel: Kernel,
    constraint: Constraint | None,
    X: ArrayLike,
    Y: ArrayLike | None = None,
    metric: Field | None = None,
    *,
    n_outputs: int | None = None,
) -> Array:
    """The ambient Gram matrix of the nonholonomic kernel K_NH (paper, section III).

    The paper's nonholonomic kernel, eq. (NHK), is

        K_NH(q, q') = P(q) k(q, q') P(q'),    P(q) = I - A(q)^+ A(q),

    with P(q) the orthogonal projector onto D_q = ker A(q) of eq. (projector)
    and k a scalar kernel. This function evaluates it on the points of X and
    Y, written straight from the two formulas with
    :func:`numpy.linalg.pinv`: an (N n) x (N' n) matrix, sample-major, whose
    entry ``[i * n + a, j * n + b]`` is ``(P(x_i) k(x_i, y_j) P(y_j)^T)[a, b]``
    (P is symmetric, so P^T = P here). It costs O((N n)^2) memory and
    O((N n)^2 n) time, where the estimators work in reduced coordinates: it is
    for reference, teaching and tests. For a signal kernel (no
    ``WhiteKernel``) it is the prior covariance of the latent field of
    :class:`~sknhgp.NonholonomicGPRegressor` with the same kernel, constraint
    and metric.

    With a metric M(q) (a mass matrix: Gauss' principle of least constraint)
    the projector is the M-orthogonal one,

        P_M(q) = I - M^-1 A^T (A M^-1 A^T)^+ A,

    which still maps onto D_q but is in general not symmetric, and the Gram
    matrix, the covariance of P_M g for g ~ GP(0, k I), is
    P_M(q) k(q, q') P_M(q')^T.

    Parameters
    ----------
    kernel : sklearn.gaussian_process.kernels.Kernel
        The scalar kernel k, evaluated as is: ``kernel(X)`` when Y is None,
        else ``kernel(X, Y)``. Pass the signal kernel. A ``WhiteKernel`` in
        it adds its noise to the diagonal of ``kernel(X)``, which then enters
        projected, P sigma^2 P^T: neither the estimators' ambient observation
        noise sigma^2 I nor part of the latent prior.
    constraint : callable or None
        ``constraint(X) -> A`` of shape (n_samples, n_constraints, n), or
        ``(A, b)`` for affine constraints A f = b (only A enters the kernel:
        b shifts the mean, not the covariance). None means no constraint,
        P = I, and needs ``n_outputs``.
    X : array-like of shape (n_samples_X, n_features)
        Points q_i, finite.
    Y : array-like of shape (n_samples_Y, n_features), default=None
        Points q'_j, finite; None means Y = X.
    metric : callable, default=None
        ``metric(X) -> M`` of shape (n_samples, n, n), symmetric positive
        definite: use P_M instead of P. Ignored, with a warning, without a
        constraint (then P_M = I).
    n_outputs : int, default=None
        n, the dimension of the field, when ``constraint`` is None (else it
        is read from A, and if given must agree with it).

    Returns
    -------
    K : ndarray of shape (n_samples_X * n, n_samples_Y * n)
        The Gram matrix; symmetric positive semi-definite when Y is None.

    Raises
    ------
    ValueError
        If X or Y is not a finite 2-D numeric array or they have different
        numbers of features, if ``constraint`` or ``metric`` returns an array
        of the wrong shape, NaN or inf (or a metric that is not symmetric
        positive definite), if ``kernel`` returns a matrix of the wrong shape,
        or if ``n_outputs`` is missing without a constraint or disagrees with
        the constraint.
    TypeError
        If ``kernel`` is not callable or ``n_outputs`` is not an integer.

    See Also
    --------
    sknhgp.NonholonomicGPRegressor : the estimator built on this kernel.

    Examples
    --------
    The unicycle, q = (x, y, phi), may not slip sideways:
    A(q) = [sin phi, -cos phi, 0].

    >>> import numpy as np
    >>> from sklearn.gaussian_process.kernels import RBF
    >>> from sknhgp.kernels import nonholonomic_gram
    >>> def no_side_slip(X):
    ...     phi = X[:, 2]
    ...     return np.stack([np.sin(phi), -np.cos(phi), 0 * phi], axis=1)[:, None, :]
    >>> X = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, np.pi / 2]])
    >>> K = nonholonomic_gram(RBF(1.0), no_side_slip, X)
    >>> K.shape
    (6, 6)

    At phi = 0 the admissible velocities are (x', 0, phi'): the first diagonal
    block is P(q_0) k(q_0, q_0) P(q_0) = diag(1, 0, 1).

    >>> np.round(K[:3, :3], 12) + 0.0
    array([[1., 0., 0.],
           [0., 0., 0.],
           [0., 0., 1.]])

    Every block is admissible, A(q_i) K_ij = 0, and K is positive semi-definite:

    >>> A = no_side_slip(X)
    >>> bool(np.allclose(A[0] @ K[:3], 0) and np.allclose(A[1] @ K[3:], 0))
    True
    >>> bool(np.linalg.eigvalsh(K).min() > -1e-12)
    True
    """
    if not callable(kernel):
        raise TypeError(
            "kernel must be a scikit-learn kernel (a callable k(X, Y)); got "
            f"{type(kernel).__name__}"
        )
    X, Y = _checked_points(X, Y)
    K = _scalar_gram(kernel, X, Y)
    if constraint is None:
        P_X, P_Y = _identities(X, Y, metric, n_outputs)
    else:
        P_X, P_Y = _projector_stacks(constraint, X, Y, metric, n_outputs)
    return _blocks(K, P_X, P_Y, symmetric=Y is None)


def _checked_points(X, Y):
    """X and Y (None for Y = X) as finite 2-D arrays of the same width."""
    X = np.asarray(check_array(X, input_name="X"))
    if Y is not None:
        Y = np.asarray(check_array(Y, input_name="Y"))
        if Y.shape[1] != X.shape[1]:
            raise ValueError(
                f"X and Y must have the same number of features; got X of shape "
                f"{X.shape} and Y of shape {Y.shape}"
            )
    return X, Y


def _scalar_gram(kernel, X, Y):
    """k(x_i, y_j): ``kernel(X)`` when Y is None, else ``kernel(X, Y)``, of its shape."""
    points_Y = X if Y is None else Y
    K = np.asarray(kernel(X) if Y is None else kernel(X, Y), dtype=float)
    if K.shape != (X.shape[0], points_Y.shape[0]):
        raise ValueError(
            f"kernel(X{'' if Y is None else ', Y'}) must return a matrix of shape "
            f"{(X.shape[0], points_Y.shape[0])}; got shape {K.shape}"
        )
    return K


def _identities(X, Y, metric, n_outputs):
    """P = I_n at the points of X and Y: no constraint, so D_q = R^n, whatever the metric."""
    n = _check_n_outputs(n_outputs)
    if metric is not None:
        warn("metric is ignored without a constraint: D_q = R^n and P_M = I.")
    points_Y = X if Y is None else Y
    P_X, P_Y = (np.broadcast_to(np.eye(n), (len(Z), n, n)) for Z in (X, points_Y))
    return P_X, P_Y


def _projector_stacks(constraint, X, Y, metric, n_outputs):
    """P(x_i) and P(y_j) onto ker A (M-orthogonal with a metric), n read from A."""
    # b of affine constraints (A, b) shifts the mean only: the kernel needs A
    A_X = evaluate_constraint(constraint, X)[0]
    n = A_X.shape[2]
    if n_outputs is not None and _check_n_outputs(n_outputs) != n:
        raise ValueError(
            f"n_outputs={n_outputs} disagrees with constraint(X), which returned A "
            f"of shape {A_X.shape} for fields with {n} outputs; drop n_outputs"
        )
    A_Y = A_X if Y is None else evaluate_constraint(constraint, Y)[0]
    if A_Y.shape[2] != n:
        raise ValueError(
            f"constraint returned A of shape {A_X.shape} on X but {A_Y.shape} on Y: "
            "the last axis, the number of outputs, must agree"
        )
    M_X = M_Y = None
    if metric is not None:
        M_X = evaluate_metric(metric, X, n)
        M_Y = M_X if Y is None else evaluate_metric(metric, Y, n)
    P_X = _projectors(A_X, M_X)
    P_Y = P_X if Y is None else _projectors(A_Y, M_Y)
    return P_X, P_Y


def _blocks(K, P_X, P_Y, symmetric):
    """The (N n) x (N' n) matrix of blocks k(x_i, y_j) P(x_i) P(y_j)^T, eq. (NHK)."""
    n = P_X.shape[2]
    # the products of the stacked projectors, each block scaled by its kernel value
    products = P_X.reshape(-1, n) @ P_Y.reshape(-1, n).T
    N_X, N_Y = K.shape
    gram = (products.reshape(N_X, n, N_Y, n) * K[:, None, :, None]).reshape(N_X * n, N_Y * n)
    if symmetric:
        # exactly symmetric, as a Gram matrix is (the product is so up to rounding)
        gram = 0.5 * (gram + gram.T)
    return gram
