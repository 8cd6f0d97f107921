"""AccelerationConstraint: A(q) q'' = b(q, q'), the acceleration level of a velocity constraint."""

from typing import Any

import numpy as np

from .._core._callables import _check_finite, owned, readable, real_array
from .._core._typing import Array, ArrayLike, Field


class AccelerationConstraint:
    r"""The acceleration-level constraint of a velocity constraint: A(q) q'' = b(q, q').

    Differentiating :math:`A(q)\dot q = 0` along a motion gives
    :math:`A(q)\ddot q = -\dot A(q, \dot q)\,\dot q` with
    :math:`\dot A = \sum_j \partial A / \partial q_j \, \dot q_j`, the
    derivative of A along the velocity. Called on states X = (q, q') of width
    2n it returns the pair (A(q), b): the affine constraint a second-order
    estimator takes, with no hand derivation. :math:`\dot A` is ``derivative(q,
    v)`` when given, else a central difference of A along v, accurate to about
    1e-10 relative for an A that varies on a scale of 1 in q, as in an angle
    (its step is fixed in q's units: on a scale of 0.01 or 1e4 the error is
    about 5e-8; give ``derivative`` there). It pickles and clones whenever its
    callables do.

    To learn a constant of the constraint (a wheel radius) it must be a
    :class:`Parametric` itself; see :class:`sknhgp.systems.RollingDiskConstraint`.

    Parameters
    ----------
    velocity_constraint : callable
        ``velocity_constraint(q) -> A`` of shape (n_samples, k, n), the
        constraint A(q) q' = 0 (e.g. a first-order system's ``constraint``).
    derivative : callable, default=None
        ``derivative(q, v) -> dA`` of shape (n_samples, k, n), the derivative
        of A(q) along the velocity v; None differentiates numerically.

    Examples
    --------
    The unicycle's no-side-slip constraint, at the acceleration level:

    >>> import numpy as np
    >>> from sknhgp.constraints import AccelerationConstraint
    >>> def no_side_slip(q):
    ...     phi = q[:, 2]
    ...     return np.stack([np.sin(phi), -np.cos(phi), 0 * phi], 1)[:, None, :]
    >>> X = np.array([[0.0, 0.0, 0.3, np.cos(0.3), np.sin(0.3), 0.5]])  # rolling, turning
    >>> A, b = AccelerationConstraint(no_side_slip)(X)
    >>> A.shape, b.shape
    ((1, 1, 3), (1, 1))
    >>> phi, (vx, vy, w) = 0.3, X[0, 3:]
    >>> bool(np.isclose(b[0, 0], -w * (np.cos(phi) * vx + np.sin(phi) * vy)))  # -dA/dt q'
    True
    """

    def __init__(self, velocity_constraint: Field, derivative: Any = None) -> None:
        self.velocity_constraint = velocity_constraint
        self.derivative = derivative

    def __call__(self, X: ArrayLike) -> tuple[Array, Array]:
        states = np.asarray(real_array(X, "X must be", ValueError))
        if states.ndim != 2 or states.shape[1] % 2:
            raise ValueError(
                f"AccelerationConstraint needs states X = (q, q') of even width 2n; got "
                f"shape {states.shape}"
            )
        if not np.all(np.isfinite(states)):
            raise ValueError("AccelerationConstraint needs finite states X; X holds NaN or inf")
        n = states.shape[1] // 2
        q, v = states[:, :n], states[:, n:]
        A = self._matrix(q)
        if self.derivative is not None:
            raw = self.derivative(q.copy(), v.copy())
            dA = real_array(raw, "derivative(q, v) must return", ValueError, shape=A.shape)
            if dA.shape != A.shape:
                raise ValueError(
                    f"derivative(q, v) must return the shape of A, {A.shape}; got {dA.shape}"
                )
            _check_finite(dA, "derivative", "(q, v)")
        else:
            dA = np.einsum("jikn,ij->ikn", self._partials(q), v)
        return A, -np.einsum("ikn,in->ik", dA, v)

    def _partials(self, q):
        """dA / dq_j at every sample, shape (n, N, k, n), by central differences of
        a step cbrt(eps) in each coordinate (A taken to vary on a scale of 1, as
        it does in an angle: a step growing with |q_j| lost digits on an unwrapped
        heading of 1e4, 6e-4 relative), widened to 1e5 ulp(q_j) where |q_j| is so
        large that the step's own rounding would show; one step along v would be
        sized by the largest coordinate. All 2 n shifted copies in one call."""
        N, n = q.shape
        eps = np.finfo(float).eps
        h = np.maximum(np.cbrt(eps), 1e5 * eps * np.abs(q))
        steps = np.eye(n)[:, None, :] * h[None]  # (n, N, n): h_ij e_j
        plus, minus = q[None] + steps, q[None] - steps
        actual = np.einsum("jij->ji", plus - minus)  # the steps as rounded, (n, N)
        values = self._matrix(np.concatenate([plus, minus]).reshape(-1, n))
        values = values.reshape((2, n, N) + values.shape[1:])
        return (values[0] - values[1]) / actual[:, :, None, None]

    def _matrix(self, q):
        try:
            raw = self.velocity_constraint(q.copy())
        except (ValueError, IndexError) as exc:  # q too narrow: X was not (q, q')
            raise ValueError(
                f"AccelerationConstraint reads X as states (q, q'), q its first half (here "
                f"{q.shape[1]} of {2 * q.shape[1]} columns), and velocity_constraint(q) "
                f"raised on it: is X the states, of width 2n? ({exc})"
            ) from exc
        A = owned(real_array(raw, "velocity_constraint(q) must return", ValueError), raw)
        if A.ndim != 3 or A.shape[0] != q.shape[0] or A.shape[2] != q.shape[1]:
            raise ValueError(
                f"velocity_constraint(q) must return A of shape (n_samples, k, {q.shape[1]}) "
                f"for q of shape {q.shape}; got {A.shape}"
            )
        _check_finite(A, "velocity_constraint", "(q)")
        return A

    def __eq__(self, other):
        return (
            type(self) is type(other)
            and self.velocity_constraint == other.velocity_constraint
            and self.derivative == other.derivative
        )

    def __repr__(self):
        extra = "" if self.derivative is None else f", derivative={readable(self.derivative)!r}"
        return f"AccelerationConstraint({readable(self.velocity_constraint)!r}{extra})"
