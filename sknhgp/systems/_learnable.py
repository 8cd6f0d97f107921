r"""The second-order systems' constraints and mass matrices with constants to learn.

Each is a :class:`~sknhgp._geometry._parametric.Parametric`: the pair (A, b)
or the metric M / m of :mod:`._second_order_disk` and
:mod:`._second_order_unicycle`, with analytic derivatives in its learnable
constants (a radius, a skew, ratios of inertia to mass), as
``NonholonomicGPRegressor(constraint=..., metric=...)`` takes them.
"""

import numpy as np

from .._geometry._parametric import Parametric


def _constant_diagonal(X, diagonal):
    """diag(diagonal) repeated for each of the len(X) samples."""
    d = len(diagonal)
    return np.broadcast_to(np.diag(np.asarray(diagonal, dtype=float)), (len(X), d, d)).copy()


def _learnable_index(estimator, name):
    if name not in estimator.learnable:
        raise ValueError(
            f"{type(estimator).__name__} has no learnable constant {name!r}; "
            f"it has {estimator.learnable}"
        )
    return estimator.learnable.index(name)


def _rolling_disk_constraint(X, radius):
    """(A, b) of the rolling disk at states X = (x, y, phi, theta, x', y', phi', theta')."""
    phi, phi_dot, theta_dot = X[:, 2], X[:, 6], X[:, 7]
    A = np.zeros((len(X), 2, 4))
    A[:, 0, 0] = A[:, 1, 1] = 1.0
    A[:, 0, 3] = -radius * np.cos(phi)
    A[:, 1, 3] = -radius * np.sin(phi)
    b = radius * (phi_dot * theta_dot)[:, None] * np.stack([-np.sin(phi), np.cos(phi)], axis=1)
    return A, b


def _unicycle_constraint(X, skew):
    """(A, b) of the unicycle rolling along phi + skew, at X = (x, y, phi, x', y', phi')."""
    psi = X[:, 2] + skew
    c, s = np.cos(psi), np.sin(psi)
    A = np.stack([s, -c, np.zeros_like(psi)], axis=1)[:, None, :]
    b = -(X[:, 5] * (c * X[:, 3] + s * X[:, 4]))[:, None]
    return A, b


class RollingDiskConstraint(Parametric):
    r"""The rolling disk's (A, b) with a radius to learn.

    :math:`A = [[1, 0, 0, -R\cos\varphi], [0, 1, 0, -R\sin\varphi]]`,
    :math:`b = R \dot\varphi \dot\theta (-\sin\varphi, \cos\varphi)` at states
    X = (x, y, phi, theta, x', y', phi', theta'), as
    :meth:`SecondOrderRollingDisk.constraint`. Both are linear in R, and
    :meth:`derivative` is the analytic dA/dR, db/dR.

    Parameters
    ----------
    radius : float, default=1.0
        Disk radius R.
    radius_bounds : pair of float or "fixed", default=(0.05, 20.0)
        Bounds of R for the marginal likelihood; "fixed" keeps it.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.systems import RollingDiskConstraint
    >>> X = np.array([[0.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.5, 1.0]])
    >>> A, b = RollingDiskConstraint(radius=2.0)(X)
    >>> A[0] + 0.0
    array([[ 1.,  0.,  0., -2.],
           [ 0.,  1.,  0.,  0.]])
    >>> b + 0.0
    array([[0., 1.]])
    """

    learnable = ("radius",)

    def __init__(self, radius=1.0, radius_bounds=(0.05, 20.0)):
        self.radius = radius
        self.radius_bounds = radius_bounds

    def __call__(self, X):
        return _rolling_disk_constraint(np.asarray(X, dtype=float), float(self.radius))

    def derivative(self, X, name):
        """(dA/dR, db/dR) at X: A(1) - A(0) and b(1), exactly, A and b being linear in R."""
        _learnable_index(self, name)
        X = np.asarray(X, dtype=float)
        A1, b1 = _rolling_disk_constraint(X, 1.0)
        A0, _ = _rolling_disk_constraint(X, 0.0)
        return A1 - A0, b1


class UnicycleConstraint(Parametric):
    r"""The unicycle's (A, b) with the wheel's skew angle delta to learn.

    :math:`A = [\sin\psi, -\cos\psi, 0]`,
    :math:`b = -\dot\varphi (\cos\psi\, \dot x + \sin\psi\, \dot y)`,
    :math:`\psi = \varphi + \delta`, at X = (x, y, phi, x', y', phi'), as
    :meth:`SecondOrderUnicycle.constraint`. The derivative in delta is
    analytic: A and b rotate with psi, so d/d delta is the value at
    psi + pi / 2.

    Parameters
    ----------
    skew : float, default=0.0
        Angle delta of the rolling direction from the heading phi.
    skew_bounds : pair of float or "fixed", default=(-0.5, 0.5)
        Bounds of delta for the marginal likelihood; "fixed" keeps it.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.systems import UnicycleConstraint
    >>> X = np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.5]])
    >>> A, b = UnicycleConstraint()(X)
    >>> A + 0.0, b
    (array([[[ 0., -1.,  0.]]]), array([[-0.5]]))
    """

    learnable = ("skew",)

    def __init__(self, skew=0.0, skew_bounds=(-0.5, 0.5)):
        self.skew = skew
        self.skew_bounds = skew_bounds

    def __call__(self, X):
        return _unicycle_constraint(np.asarray(X, dtype=float), float(self.skew))

    def derivative(self, X, name):
        """(dA/d delta, db/d delta) at X: the value at psi + pi / 2."""
        _learnable_index(self, name)
        return _unicycle_constraint(np.asarray(X, dtype=float), float(self.skew) + np.pi / 2)


class _DiagonalMassMatrix(Parametric):
    """M / m = diag(1, 1, *ratios), constant, the ratios named in ``learnable``."""

    def __call__(self, X):
        ratios = [float(getattr(self, name)) for name in self.learnable]
        return _constant_diagonal(np.asarray(X), [1.0, 1.0, *ratios])

    def derivative(self, X, name):
        """dM / d ``name``: one at that ratio's diagonal entry, zero elsewhere."""
        index = 2 + _learnable_index(self, name)
        dM = np.zeros((len(X), 2 + len(self.learnable), 2 + len(self.learnable)))
        dM[:, index, index] = 1.0
        return dM


class RollingDiskMassMatrix(_DiagonalMassMatrix):
    r"""The rolling disk's mass matrix over its mass, M / m = diag(1, 1, J / m, I / m).

    Gauss' principle needs M only up to scale, hence the two ratios. Only
    I / m (``axle_ratio``) changes the M-orthogonal projection onto the
    constraints: the constraint forces :math:`A^T \lambda` have no heading
    component, so J / m (``vertical_ratio``) is not identifiable from it.

    Parameters
    ----------
    vertical_ratio : float, default=0.25
        J / m, the inertia about the vertical over the mass (R^2 / 4 for a
        uniform disk).
    axle_ratio : float, default=0.5
        I / m, the inertia about the axle over the mass (R^2 / 2 for a
        uniform disk).
    vertical_ratio_bounds, axle_ratio_bounds : pair of float or "fixed", default=(1e-3, 1e2)
        Bounds of the ratios for the marginal likelihood; "fixed" keeps one.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.systems import RollingDiskMassMatrix
    >>> RollingDiskMassMatrix()(np.zeros((1, 8)))[0]
    array([[1.  , 0.  , 0.  , 0.  ],
           [0.  , 1.  , 0.  , 0.  ],
           [0.  , 0.  , 0.25, 0.  ],
           [0.  , 0.  , 0.  , 0.5 ]])
    """

    learnable = ("vertical_ratio", "axle_ratio")

    def __init__(
        self,
        vertical_ratio=0.25,
        axle_ratio=0.5,
        vertical_ratio_bounds=(1e-3, 1e2),
        axle_ratio_bounds=(1e-3, 1e2),
    ):
        self.vertical_ratio = vertical_ratio
        self.axle_ratio = axle_ratio
        self.vertical_ratio_bounds = vertical_ratio_bounds
        self.axle_ratio_bounds = axle_ratio_bounds


class UnicycleMassMatrix(_DiagonalMassMatrix):
    r"""The unicycle's mass matrix over its mass, M / m = diag(1, 1, J / m).

    The constraint force has no heading component, so J / m does not change
    the M-orthogonal projection (it is the Euclidean one); it is a parameter
    for the estimators that model the free acceleration with M.

    Parameters
    ----------
    inertia_ratio : float, default=0.25
        J / m.
    inertia_ratio_bounds : pair of float or "fixed", default=(1e-3, 1e2)
        Bounds of J / m for the marginal likelihood; "fixed" keeps it.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.systems import UnicycleMassMatrix
    >>> UnicycleMassMatrix(inertia_ratio=0.5).derivative(np.zeros((1, 6)), "inertia_ratio")[0]
    array([[0., 0., 0.],
           [0., 0., 0.],
           [0., 0., 1.]])
    """

    learnable = ("inertia_ratio",)

    def __init__(self, inertia_ratio=0.25, inertia_ratio_bounds=(1e-3, 1e2)):
        self.inertia_ratio = inertia_ratio
        self.inertia_ratio_bounds = inertia_ratio_bounds
