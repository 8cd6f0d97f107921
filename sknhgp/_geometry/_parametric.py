"""The base classes of constraint callables that change: constants to learn, or a live discovery."""

from typing import Any

import numpy as np
from sklearn.base import BaseEstimator

from .._core._typing import ArrayLike


class Parametric(BaseEstimator):
    """Base class for constraint or metric callables with constants to learn.

    A subclass names its constants in the class attribute ``learnable``, takes
    each of them and a ``<name>_bounds`` as ``__init__`` parameters (stored
    unchanged, as every scikit-learn estimator does) and computes its value in
    ``__call__(X)`` from the current constants: A, the pair (A, b), or the
    metric M. Bounds ``(low, high)`` let
    :class:`~sknhgp.NonholonomicGPRegressor` learn the constant by maximising
    the marginal likelihood together with the kernel's hyperparameters, with
    L-BFGS-B on the constant itself (not its log); ``"fixed"`` keeps it, which
    is how GridSearchCV tunes it by cross-validation instead.

    The likelihood gradient needs the derivative of the value with respect to
    each learned constant: :meth:`derivative` takes a central difference
    (error about 1e-10 relative for smooth constraints); override it with the
    analytic one where it is at hand.

    Examples
    --------
    A unicycle whose rolling direction is offset by an unknown angle ``delta``:

    >>> import numpy as np
    >>> from sknhgp.constraints import Parametric
    >>> class SkewedWheel(Parametric):
    ...     learnable = ("delta",)
    ...     def __init__(self, delta=0.0, delta_bounds=(-1.0, 1.0)):
    ...         self.delta = delta
    ...         self.delta_bounds = delta_bounds
    ...     def __call__(self, X):
    ...         phi = X[:, 2] + self.delta
    ...         return np.stack([np.sin(phi), -np.cos(phi), 0 * phi], 1)[:, None, :]
    >>> wheel = SkewedWheel()
    >>> wheel.free_parameters()
    [('delta', (-1.0, 1.0))]
    >>> X = np.zeros((1, 3))
    >>> bool(np.allclose(wheel.derivative(X, "delta"), [[[1.0, 0.0, 0.0]]]))
    True
    """

    learnable: tuple[str, ...] = ()

    def free_parameters(self) -> list[tuple[str, tuple[float, float]]]:
        """The constants to learn, as (name, (low, high)) pairs, in ``learnable`` order."""
        free = []
        for name in self.learnable:
            bounds = getattr(self, f"{name}_bounds")
            if isinstance(bounds, str):
                if bounds != "fixed":
                    raise ValueError(
                        f"{name}_bounds must be (low, high) or 'fixed'; got {bounds!r}"
                    )
                continue
            if np.shape(bounds) != (2,):
                raise ValueError(f"{name}_bounds must be (low, high) or 'fixed'; got {bounds!r}")
            low, high = (float(b) for b in bounds)
            if not (np.isfinite(low) and np.isfinite(high) and low < high):
                raise ValueError(f"{name}_bounds must be finite with low < high; got {bounds!r}")
            free.append((name, (low, high)))
        return free

    def derivative(self, X: ArrayLike, name: str) -> Any:
        """d value / d ``name`` at X, by a central difference (one-sided at a bound,
        and beyond one, on the value's own side).

        Returns an array of the shape of ``self(X)``, or a pair of arrays when
        ``self(X)`` is the pair (A, b).
        """
        value = float(getattr(self, name))
        step = 1e-5 * max(1.0, abs(value))
        bounds = getattr(self, f"{name}_bounds")
        low, high = (-np.inf, np.inf) if isinstance(bounds, str) else bounds
        # stay inside the bounds, where the value may be undefined beyond them (a
        # value already beyond one is differenced on its own side, one-sided at it)
        upper, lower = min(value + step, max(high, value)), max(value - step, min(low, value))
        try:  # each call on its own X, its value copied: the next call may reuse a buffer
            plus = _copied(self.set_params(**{name: upper})(np.array(X, copy=True)))
            minus = _copied(self.set_params(**{name: lower})(np.array(X, copy=True)))
        finally:
            self.set_params(**{name: value})
        if isinstance(plus, tuple):
            return tuple((p - m) / (upper - lower) for p, m in zip(plus, minus))
        return (plus - minus) / (upper - lower)


class LiveConstraint:
    """Base class of a constraint callable that a fit of its own may change.

    :class:`~sknhgp.constraints.ConstraintDiscovery` is one: refitting it
    changes the constraint it computes. An estimator given one fits with the
    constraint it has discovered at that moment (:meth:`discovered`), so that
    refitting the discovery does not change an estimator already fitted.
    """

    def discovered(self) -> Any:
        """The constraint found so far, frozen."""
        raise NotImplementedError(f"{type(self).__name__} must define discovered()")


def _copied(value):
    """A constraint's value (A, or the pair (A, b)) as arrays of our own."""
    if isinstance(value, tuple):
        return tuple(np.array(part, dtype=float, copy=True) for part in value)
    return np.array(value, dtype=float, copy=True)
