"""The library of functions theta(q) that the discovered rows are combinations of.

:class:`TrigonometricLibrary` is the one given; a user library is any callable
``library(X) -> Theta`` (with ``names`` and ``degrees`` optional, read here).
On the data, functions that depend linearly on the others are dropped
(:func:`independent_columns`).
"""

from itertools import combinations_with_replacement
from typing import Any

import numpy as np
from scipy.linalg import qr

from .._core._typing import Array, ArrayLike

# A library function within this (relative) distance of the span of the others
# on the data is dropped: kept, it leaves Theta^T Theta near singular (cond
# 1e8 and more: negative "energies") and its near-null vectors, of energy
# below the basis's 1e-10, would pass for exact ones.
_DEPENDENT = 1e-4


class TrigonometricLibrary:
    """Candidate functions theta(q) for the rows of a constraint.

    The constant, the coordinates ``polynomial`` (positions), cos and sin of
    the coordinates ``angles``, and the products of up to ``degree`` of
    these. A user library is any callable ``library(X) -> Theta`` of shape
    (n_samples, L), with a ``names(coordinates)`` method for readable
    equations.

    Parameters
    ----------
    angles : sequence of int, default=()
        Columns of X that are angles.
    polynomial : sequence of int, default=()
        Columns of X that enter as themselves (positions).
    degree : int, default=1
        Largest number of factors in a product (1: no products).

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.constraints import TrigonometricLibrary
    >>> library = TrigonometricLibrary(angles=[2])
    >>> library.names(["x", "y", "phi"])
    ['1', 'cos(phi)', 'sin(phi)']
    >>> library(np.array([[0.0, 0.0, 0.0]]))
    array([[1., 1., 0.]])
    """

    def __init__(self, angles: Any = (), polynomial: Any = (), degree: int = 1) -> None:
        self.angles = angles
        self.polynomial = polynomial
        self.degree = degree

    def _factors(self, X):
        columns, names = [], []
        for p in self.polynomial:
            columns.append(lambda X, p=p: X[:, p])
            names.append(lambda c, p=p: c[p])
        for a in self.angles:
            columns += [lambda X, a=a: np.cos(X[:, a]), lambda X, a=a: np.sin(X[:, a])]
            names += [lambda c, a=a: f"cos({c[a]})", lambda c, a=a: f"sin({c[a]})"]
        return columns, names

    def _products(self):
        count = len(self.polynomial) + 2 * len(self.angles)
        terms = [()]
        for d in range(1, int(self.degree) + 1):
            terms += list(combinations_with_replacement(range(count), d))
        return terms

    def __call__(self, X: ArrayLike) -> Array:
        X = np.asarray(X, dtype=float)
        factors, _ = self._factors(X)
        values = [f(X) for f in factors]
        return np.stack(
            [
                np.prod([values[i] for i in term], axis=0) * np.ones(len(X))
                for term in self._products()
            ],
            axis=1,
        )

    def degrees(self) -> list[int]:
        """The number of factors of every function (0 for the constant)."""
        return [len(term) for term in self._products()]

    def names(self, coordinates: Any) -> list[str]:
        """The name of every function, from the coordinates' names."""
        _, names = self._factors(None)
        return ["*".join(names[i](coordinates) for i in term) or "1" for term in self._products()]

    def __repr__(self) -> str:
        return (
            f"TrigonometricLibrary(angles={tuple(self.angles)}, "
            f"polynomial={tuple(self.polynomial)}, degree={self.degree})"
        )


def _degrees(library, L):
    if not hasattr(library, "degrees"):
        return np.zeros(L, dtype=int)
    degrees = np.asarray(library.degrees(), dtype=int)
    if degrees.shape != (L,):
        raise ValueError(
            f"library.degrees() must give one degree per function of library(X) ({L}); got "
            f"shape {degrees.shape}"
        )
    return degrees


def _names(library, coordinates, L):
    if not hasattr(library, "names"):
        return [f"theta_{i}" for i in range(L)]
    names = list(library.names(coordinates))
    if len(names) != L:
        raise ValueError(
            f"library.names(coordinates) must give one name per function of library(X) "
            f"({L}); got {len(names)}"
        )
    return names


def independent_columns(theta, degrees):
    """Columns of theta that are linearly independent on the data, the lowest
    degrees first (1 is kept and sin^2 dropped, not the other way round): the
    distance of each column to the span of those before it (QR, unit columns)
    is above ``_DEPENDENT``."""
    norms = np.linalg.norm(theta, axis=0)
    usable = np.flatnonzero(norms > 0)
    usable = usable[np.argsort(degrees[usable], kind="stable")]
    if usable.size == 0:
        return usable
    R = qr(theta[:, usable] / norms[usable], mode="r")[0]
    return np.sort(usable[np.abs(np.diag(R)) > _DEPENDENT])
