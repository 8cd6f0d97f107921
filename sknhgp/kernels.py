"""Scalar kernels on configuration spaces, built from scikit-learn's kernels.

A configuration q often mixes positions and angles, and a vector field often
depends on only some coordinates (the rolling disk's field depends on
(phi, theta), not on (x, y)). :class:`ActiveDims` applies any scikit-learn
kernel to chosen columns; :func:`circle_kernel` and :func:`torus_kernel` give
kernels that see an angle as a point of the circle S^1, so that q and
q + 2 pi give the same prediction.
"""

import numpy as np
from sklearn.gaussian_process.kernels import ExpSineSquared, Hyperparameter, Kernel

__all__ = ["ActiveDims", "circle_kernel", "torus_kernel"]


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
        Columns of X that ``kernel`` sees, in that order.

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

    def __init__(self, kernel, active_dims):
        self.kernel = kernel
        self.active_dims = active_dims

    def _select(self, X):
        return None if X is None else np.asarray(X)[:, np.asarray(self.active_dims, dtype=int)]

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
        return f"ActiveDims({self.kernel!r}, active_dims={list(self.active_dims)})"


def circle_kernel(dim, length_scale=1.0, length_scale_bounds=(1e-2, 1e3)):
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
        length_scale, 2 * np.pi, length_scale_bounds=length_scale_bounds,
        periodicity_bounds="fixed",
    )
    return ActiveDims(periodic, [dim])


def torus_kernel(dims, length_scales=1.0, length_scale_bounds=(1e-2, 1e3)):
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
