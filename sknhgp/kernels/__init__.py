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

# ActiveDims in _active_dims, the periodic kernels in _periodic, the
# control-affine kernel in _control_affine, the reference K_NH in _nonholonomic_gram
from ._active_dims import ActiveDims
from ._control_affine import control_affine_kernel
from ._nonholonomic_gram import nonholonomic_gram
from ._periodic import circle_kernel, torus_kernel

__all__ = [
    "ActiveDims",
    "circle_kernel",
    "torus_kernel",
    "control_affine_kernel",
    "nonholonomic_gram",
]
