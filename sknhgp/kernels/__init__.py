"""Scalar kernels on configuration spaces, built from scikit-learn's kernels.

:func:`nonholonomic_gram` evaluates the paper's matrix-valued nonholonomic
kernel K_NH(q, q') = P(q) k(q, q') P(q') on sets of points, as a plain
(N n) x (N' n) matrix, for reference.

A configuration q often mixes positions and angles, and a vector field often
depends on only some coordinates (the rolling disk's field depends on
(phi, theta), not on (x, y)). :class:`ActiveDims` applies any scikit-learn
kernel to chosen columns; :func:`circle_kernel` and :func:`torus_kernel` give
kernels that see an angle as a point of the circle S^1, so that q and
q + 2 pi give the same prediction.
"""

from collections.abc import Sequence

import numpy as np
from sklearn.base import clone
from sklearn.gaussian_process.kernels import (
    ConstantKernel,
    DotProduct,
    Exponentiation,
    ExpSineSquared,
    Hyperparameter,
    Kernel,
    KernelOperator,
    WhiteKernel,
)
from sklearn.utils import check_array

from .._core._callables import evaluate_constraint, evaluate_metric
from .._core._typing import Array, ArrayLike, Constraint, Field
from .._core._warn import warn

__all__ = [
    "ActiveDims",
    "circle_kernel",
    "torus_kernel",
    "control_affine_kernel",
    "nonholonomic_gram",
]


class ActiveDims(Kernel):
    """Apply ``kernel`` to the columns ``active_dims`` of X.

    The wrapped kernel's hyperparameters are this kernel's, under the prefix
    ``kernel__``: they appear in ``theta`` and ``bounds`` (so the estimator
    optimises them), their gradient is the wrapped kernel's, and nested
    parameter names such as ``kernel__k1__kernel__length_scale`` reach them
    from ``GridSearchCV``.

    Parameters
    ----------
    kernel : sklearn.gaussian_process.kernels.Kernel
        The kernel to apply.
    active_dims : sequence of int
        Columns of X that ``kernel`` sees, in that order: a non-empty 1-D
        sequence of non-negative integers (Python or NumPy) below
        ``X.shape[1]``. As in scikit-learn, it is stored as given and checked
        when the kernel is evaluated.

    Raises
    ------
    TypeError
        At evaluation, if ``active_dims`` is not a sequence (a bare int, a
        bool) or holds something else than integers (a float such as 2.7 or
        2.0, a bool).
    ValueError
        At evaluation, if ``active_dims`` is empty, not 1-D, or holds a
        negative index or one that is not a column of X.

    Examples
    --------
    The rolling disk's field depends on (phi, theta), columns 2 and 3 of q:

    >>> import numpy as np
    >>> from sklearn.gaussian_process.kernels import RBF
    >>> from sknhgp.kernels import ActiveDims
    >>> k = ActiveDims(RBF([1.0, 2.0]), active_dims=[2, 3])
    >>> k
    ActiveDims(RBF(length_scale=[1, 2]), active_dims=[2, 3])
    >>> q = np.array([[0.0, 0.0, 0.1, 0.2], [5.0, -3.0, 0.1, 0.2]])
    >>> k(q)  # (x, y) do not matter
    array([[1., 1.],
           [1., 1.]])
    >>> k.theta.shape
    (2,)
    """

    def __init__(self, kernel: Kernel, active_dims: Sequence[int]) -> None:
        self.kernel = kernel
        self.active_dims = active_dims

    def _select(self, X):
        if X is None:
            return None
        X = np.asarray(X)
        if X.ndim != 2:
            raise ValueError(
                f"ActiveDims selects columns of X of shape (n_samples, n_features); "
                f"got X of shape {X.shape}"
            )
        # an index array, not a slice: indexing gives another memory layout (the
        # columns' order in memory), which sums over the selection would round differently
        return X[:, self._kept_columns(X.shape[1])]

    def _kept_columns(self, n_features):
        """``_checked_dims(n_features)``, kept for the list (or tuple) of ints and
        the width it was checked for: the kernel is called at every step of a
        rollout, with the same ones. Any other ``active_dims`` is checked at
        every call."""
        dims = self.active_dims
        if type(dims) not in (list, tuple) or not all(type(d) is int for d in dims):
            return self._checked_dims(n_features)
        key = (tuple(dims), n_features)
        kept = self.__dict__.get("_columns")
        if kept is None or kept[0] != key:
            kept = self.__dict__["_columns"] = (key, self._checked_dims(n_features))
        return kept[1]

    def _checked_dims(self, n_features):
        """``active_dims`` as an int array of columns of an X of width n_features."""
        dims = self.active_dims
        # the usual list of in-range ints, checked in 1 us (the full check costs
        # 30 us, paid at every kernel call: a rollout calls predict at each step)
        if (
            type(dims) in (list, tuple)
            and dims
            and all(type(d) is int for d in dims)
            and 0 <= min(dims)
            and max(dims) < n_features
        ):
            return np.array(dims, dtype=np.intp)
        return self._validated_dims(n_features)

    def _validated_dims(self, n_features):
        """``_checked_dims`` for any ``active_dims``: the errors that name what is wrong."""
        dims = self.active_dims
        values = np.asarray(dims, dtype=object)
        if values.ndim == 0:
            integral = isinstance(dims, (int, np.integer)) and not isinstance(dims, bool)
            raise TypeError(
                "active_dims must be a 1-D sequence of column indices"
                + (f", e.g. [{dims}]" if integral else "")
                + f"; got the {type(dims).__name__} {dims!r}"
            )
        if values.ndim != 1:
            raise ValueError(
                f"active_dims must be a 1-D sequence of column indices; got shape {values.shape}"
            )
        if values.size == 0:
            raise ValueError("active_dims is empty: give at least one column of X")
        # a bool would select column 0 or 1, a float be truncated (2.7 -> 2): refuse both
        for d in values:
            if isinstance(d, (bool, np.bool_)) or not isinstance(d, (int, np.integer)):
                raise TypeError(
                    f"active_dims must hold integer column indices; got {d!r} "
                    f"({type(d).__name__}) in {dims!r}"
                )
        values = values.astype(np.intp)
        if np.any(values < 0):
            raise ValueError(
                f"active_dims must hold non-negative column indices; got {values.tolist()} "
                f"(write column n_features - j instead of -j: X has {n_features} columns)"
            )
        if np.any(values >= n_features):
            raise ValueError(
                f"active_dims {values.tolist()} holds column {values.max()}, but X has "
                f"{n_features} column(s) (indices 0 to {n_features - 1})"
            )
        return values

    def get_params(self, deep=True):
        params = dict(kernel=self.kernel, active_dims=self.active_dims)
        if deep:
            params.update(("kernel__" + k, v) for k, v in self.kernel.get_params().items())
        return params

    @property
    def hyperparameters(self):
        return [
            Hyperparameter("kernel__" + h.name, h.value_type, h.bounds, h.n_elements)
            for h in self.kernel.hyperparameters
        ]

    @property
    def theta(self):
        return self.kernel.theta

    @theta.setter
    def theta(self, theta):
        self.kernel.theta = theta

    @property
    def bounds(self):
        return self.kernel.bounds

    def __call__(self, X, Y=None, eval_gradient=False):
        return self.kernel(self._select(X), self._select(Y), eval_gradient=eval_gradient)

    def diag(self, X):
        return self.kernel.diag(self._select(X))

    def is_stationary(self):
        return self.kernel.is_stationary()

    @property
    def requires_vector_input(self):
        return True

    def __eq__(self, other):
        return (
            type(self) is type(other)
            and self.kernel == other.kernel
            and list(np.atleast_1d(self.active_dims)) == list(np.atleast_1d(other.active_dims))
        )

    def __repr__(self):
        # never raise, even for active_dims that evaluation would refuse
        try:
            shown = np.asarray(self.active_dims).tolist()
        except Exception:  # a ragged sequence: show it as given
            shown = self.active_dims
        return f"ActiveDims({self.kernel!r}, active_dims={shown!r})"


def circle_kernel(
    dim: int,
    length_scale: float = 1.0,
    length_scale_bounds: tuple[float, float] | str = (1e-2, 1e3),
) -> Kernel:
    """Kernel on the angle in column ``dim``, a point of S^1.

    scikit-learn's ``ExpSineSquared`` with its period fixed to 2 pi:
    k(a, a') = exp(-2 sin^2((a - a') / 2) / length_scale^2), which is the
    squared-exponential kernel of the chord between the two points on the unit
    circle, so it is positive definite on S^1 for every length scale.

    Parameters
    ----------
    dim : int
        Column of X holding the angle, in radians.
    length_scale : float, default=1.0
        Length scale, in radians for small angle differences.
    length_scale_bounds : pair of floats or "fixed", default=(1e-2, 1e3)
        Bounds for the optimiser.

    Returns
    -------
    kernel : ActiveDims
        ``ActiveDims(ExpSineSquared(length_scale, periodicity=2 pi), [dim])``.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.kernels import circle_kernel
    >>> k = circle_kernel(0)
    >>> a = np.array([[0.3], [0.3 + 2 * np.pi]])
    >>> bool(np.allclose(k(a), 1.0))
    True
    """
    periodic = ExpSineSquared(
        length_scale,
        2 * np.pi,
        length_scale_bounds=length_scale_bounds,
        periodicity_bounds="fixed",
    )
    return ActiveDims(periodic, [dim])


def torus_kernel(
    dims: Sequence[int],
    length_scales: float | Sequence[float] = 1.0,
    length_scale_bounds: tuple[float, float] | str = (1e-2, 1e3),
) -> Kernel:
    """Kernel on the torus S^1 x ... x S^1 of the angles in columns ``dims``.

    The product of :func:`circle_kernel` over the angles, each with its own
    length scale (the periodic counterpart of an ARD RBF kernel).
    scikit-learn's ``ExpSineSquared`` on several columns at once is not
    periodic in each angle separately: it uses the Euclidean distance of all
    of them.

    Parameters
    ----------
    dims : sequence of int
        Columns of X holding angles.
    length_scales : float or sequence of float, default=1.0
        One length scale per angle (or one for all).
    length_scale_bounds : pair of floats or "fixed", default=(1e-2, 1e3)
        Bounds for the optimiser.

    Returns
    -------
    kernel : Kernel
        A product of ``len(dims)`` circle kernels.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.kernels import torus_kernel
    >>> k = torus_kernel([2, 3], [1.0, 2.0])
    >>> q = np.array([[0.0, 0.0, 0.1, 0.2], [0.0, 0.0, 0.1 + 2 * np.pi, 0.2 - 4 * np.pi]])
    >>> bool(np.allclose(k(q), 1.0))
    True
    """
    scales = np.broadcast_to(length_scales, (len(dims),))
    kernel = circle_kernel(dims[0], scales[0], length_scale_bounds)
    for dim, scale in zip(dims[1:], scales[1:]):
        kernel = kernel * circle_kernel(dim, scale, length_scale_bounds)
    return kernel


def control_affine_kernel(kernel: Kernel, input_dims: Sequence[int]) -> Kernel:
    r"""A kernel on X = [q, u] whose GP is control-affine: f(q, u) = g_0(q) + sum_j u_j g_j(q).

    .. math::
        k((q, u), (q', u')) = k_0(q, q') + \sum_j u_j u'_j \, k_j(q, q'),

    with k_0, k_1, ... independent copies of ``kernel`` (each with its own
    hyperparameters, learned by the marginal likelihood), so the drift g_0
    and every input vector field g_j are GPs of their own. Under a constraint
    that reads q only, the NH GP's field is admissible for every input u,
    and so is each g_j. Use it for a system driven by commands that enter
    linearly (a unicycle's speed and turn rate, a car's speed, torques at the
    acceleration level); a general kernel on [q, u] is for inputs that enter
    otherwise (a steering angle inside a sine).

    Parameters
    ----------
    kernel : Kernel
        The kernel of each g_j on the state columns of X: built of
        :class:`ActiveDims` terms (and constants), none of which reads an
        input column, so that the model is affine in u.
    input_dims : sequence of int
        The distinct columns of X holding the inputs u_1, u_2, ...

    Returns
    -------
    kernel : Kernel
        ``k_0 + sum_j ActiveDims(DotProduct(0), [u_j]) * k_j``, a scikit-learn
        kernel (its ``DotProduct`` terms are u_j u'_j, with no free parameter).

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.gaussian_process.kernels import RBF
    >>> from sknhgp.kernels import ActiveDims, control_affine_kernel
    >>> k = control_affine_kernel(ActiveDims(RBF(1.0), [0, 1, 2]), input_dims=[3, 4])
    >>> X = np.array([[0.0, 0.0, 0.1, 1.0, 0.2]])  # q = (x, y, phi), u = (v, w)
    >>> float(k(X)[0, 0])  # 1 + v^2 + w^2
    2.04
    """
    if not isinstance(kernel, Kernel):
        raise TypeError(
            "kernel must be a scikit-learn Kernel on the state columns, e.g. "
            f"ActiveDims(RBF(), [0, 1, 2]); got {type(kernel).__name__}"
        )
    input_dims = _input_columns(input_dims)
    read = _columns_read(kernel)
    if read is None:
        raise ValueError(
            f"kernel {kernel} reads every column of X, the inputs {input_dims} too, so the "
            "model would not be affine in u: wrap it in ActiveDims(kernel, state columns)"
        )
    if read & set(input_dims):
        raise ValueError(
            f"kernel reads the input column(s) {sorted(read & set(input_dims))} of input_dims "
            f"(it reads {sorted(read)}): the model would not be affine in u; give kernel "
            "the state columns only"
        )
    total = clone(kernel)
    for dim in input_dims:
        gain = ActiveDims(DotProduct(sigma_0=0.0, sigma_0_bounds="fixed"), [dim])
        total = total + gain * clone(kernel)
    return total


def _input_columns(input_dims):
    """``input_dims`` as a list of distinct non-negative ints, or an error naming it."""
    if isinstance(input_dims, (int, np.integer)) and not isinstance(input_dims, bool):
        raise TypeError(f"input_dims must be a sequence of columns, e.g. [{input_dims}]")
    dims = list(input_dims) if isinstance(input_dims, Sequence | np.ndarray) else None
    if dims is None or any(
        isinstance(d, (bool, np.bool_)) or not isinstance(d, (int, np.integer)) for d in dims
    ):
        raise TypeError(
            f"input_dims must be a sequence of integer columns of X; got {input_dims!r}"
        )
    if not dims:
        raise ValueError("input_dims must name at least one column of X")
    if min(dims) < 0 or len(set(dims)) != len(dims):
        raise ValueError(
            f"input_dims must be distinct non-negative columns of X (one per input); got {dims}"
        )
    return [int(d) for d in dims]


def _columns_read(kernel):
    """The columns of X a kernel can depend on, or None for all of them.

    Sums, products and powers read the union of their parts; ActiveDims its
    columns; a constant or white kernel none. Any other kernel may read all.
    """
    if isinstance(kernel, ActiveDims):
        return set(kernel._checked_dims(np.iinfo(np.intp).max).tolist())
    if isinstance(kernel, (ConstantKernel, WhiteKernel)):
        return set()
    if isinstance(kernel, KernelOperator):
        parts = _columns_read(kernel.k1), _columns_read(kernel.k2)
        return None if None in parts else parts[0] | parts[1]
    if isinstance(kernel, Exponentiation):
        return _columns_read(kernel.kernel)
    return None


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
    X = np.asarray(check_array(X, input_name="X"))
    if Y is not None:
        Y = np.asarray(check_array(Y, input_name="Y"))
        if Y.shape[1] != X.shape[1]:
            raise ValueError(
                f"X and Y must have the same number of features; got X of shape "
                f"{X.shape} and Y of shape {Y.shape}"
            )
    points_Y = X if Y is None else Y
    K = np.asarray(kernel(X) if Y is None else kernel(X, Y), dtype=float)
    if K.shape != (X.shape[0], points_Y.shape[0]):
        raise ValueError(
            f"kernel(X{'' if Y is None else ', Y'}) must return a matrix of shape "
            f"{(X.shape[0], points_Y.shape[0])}; got shape {K.shape}"
        )

    if constraint is None:
        n = _check_n_outputs(n_outputs)
        if metric is not None:
            warn("metric is ignored without a constraint: D_q = R^n and P_M = I.")
        P_X, P_Y = (np.broadcast_to(np.eye(n), (len(Z), n, n)) for Z in (X, points_Y))
    else:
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

    # block (i, j) is k(x_i, y_j) P(x_i) P(y_j)^T, eq. (NHK): the products of the
    # stacked projectors, each block scaled by its kernel value
    products = P_X.reshape(-1, n) @ P_Y.reshape(-1, n).T
    N_X, N_Y = X.shape[0], points_Y.shape[0]
    gram = (products.reshape(N_X, n, N_Y, n) * K[:, None, :, None]).reshape(N_X * n, N_Y * n)
    if Y is None:
        # exactly symmetric, as a Gram matrix is (the product is so up to rounding)
        gram = 0.5 * (gram + gram.T)
    return gram
