"""Kernels on angles: :func:`circle_kernel` sees an angle as a point of S^1,
:func:`torus_kernel` several angles as a point of the torus, so that q and
q + 2 pi give the same prediction."""

from collections.abc import Sequence

import numpy as np
from sklearn.gaussian_process.kernels import ExpSineSquared, Kernel

from .._core._checks import is_integer
from ._active_dims import ActiveDims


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
    if not is_integer(dim) or dim < 0:
        raise ValueError(f"dim must be a column index (an integer >= 0); got {dim!r}")
    if not (np.ndim(length_scale) == 0 and np.isfinite(length_scale) and length_scale > 0):
        raise ValueError(f"length_scale must be a positive number; got {length_scale!r}")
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
    if (
        isinstance(dims, (str, bytes))
        or not isinstance(dims, Sequence | np.ndarray)
        or not len(dims)
    ):
        raise ValueError(f"dims must be a non-empty sequence of columns; got {dims!r}")
    if np.ndim(length_scales) not in (0, 1) or np.size(length_scales) not in (1, len(dims)):
        raise ValueError(
            f"length_scales must be one number or one per angle ({len(dims)}); got {length_scales!r}"
        )
    scales = np.broadcast_to(length_scales, (len(dims),))
    kernel = circle_kernel(dims[0], scales[0], length_scale_bounds)
    for dim, scale in zip(dims[1:], scales[1:]):
        kernel = kernel * circle_kernel(dim, scale, length_scale_bounds)
    return kernel
