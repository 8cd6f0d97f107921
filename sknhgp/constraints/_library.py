"""The library of functions theta(q) that the discovered rows are combinations of.

:class:`TrigonometricLibrary` is the one given; a user library is any callable
``library(X) -> Theta`` (with ``names`` and ``degrees`` optional, read here).
On the data, functions that depend linearly on the others are dropped
(:func:`independent_columns`).
"""

from itertools import combinations_with_replacement
from typing import Any, NamedTuple

import numpy as np
from scipy.linalg import qr

from .._core._callables import _call
from .._core._checks import columns as checked_columns
from .._core._checks import is_integer
from .._core._typing import Array, ArrayLike
from ._discovered import DiscoveredConstraint
from ._formatting import _format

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
        for p in checked_columns(self.polynomial, "polynomial"):
            columns.append(lambda X, p=p: X[:, p])
            names.append(lambda c, p=p: c[p])
        for a in checked_columns(self.angles, "angles"):
            columns += [lambda X, a=a: np.cos(X[:, a]), lambda X, a=a: np.sin(X[:, a])]
            names += [lambda c, a=a: f"cos({c[a]})", lambda c, a=a: f"sin({c[a]})"]
        return columns, names

    def _products(self):
        degree = self.degree
        if not is_integer(degree) or degree < 0:
            raise ValueError(
                f"degree must be an integer >= 0 (factors per product); got {degree!r}"
            )
        count = len(self._factors(None)[0])  # the factors' columns, checked there
        terms = [()]
        for d in range(1, int(degree) + 1):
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
        angles, polynomial = (_shown(v) for v in (self.angles, self.polynomial))
        return f"TrigonometricLibrary(angles={angles}, polynomial={polynomial}, degree={self.degree!r})"


def _shown(value):
    """A sequence of columns as a tuple, anything else as it is (a repr never raises)."""
    try:
        return tuple(value)
    except TypeError:
        return repr(value)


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
    # with fewer samples than columns R has fewer rows: the columns past them depend
    independent = np.zeros(usable.size, dtype=bool)
    independent[: min(R.shape)] = np.abs(np.diag(R)) > _DEPENDENT
    return np.sort(usable[independent])


class LibraryTerms(NamedTuple):
    """The terms theta_l(q) q'_j that a discovery's rows combine, on its data.

    The library, the columns of library(X) kept (the others depend linearly
    on them there), their values theta on the data and their names, the
    velocities' names, the degree of each of the n L' terms (in the order of
    vec(Xi)), and the width of X.
    """

    library: Any
    columns: Array
    theta: Array
    names: list[str]
    velocity_names: list[str]
    degree: Array
    n_features: int

    @property
    def shape(self) -> tuple[int, int]:
        """(n, L'): the shape of a row's coefficients."""
        return len(self.velocity_names), self.theta.shape[1]

    def constraint(self, rows: Any) -> DiscoveredConstraint:
        """The constraint of candidate rows (vectors of n L' coefficients), to score them."""
        return DiscoveredConstraint(
            np.array(rows).reshape(-1, *self.shape), self.library, self.columns
        )

    def equation(self, row: Any) -> str:
        """The row of coefficients (n, L') as an equation, "sin(phi)*x' - ... = 0"."""
        return _format(row, self.velocity_names, self.names)

    def discovered(self, kind: Any, coefficients: Any, equations: list[str]) -> Any:
        """``kind`` (DiscoveredConstraint or DiscoveredBasis) of these coefficients,
        frozen for the estimators: it refuses an X of another width."""
        columns = np.asarray(self.columns)
        return kind(coefficients, self.library, columns, list(equations), self.n_features)


def library_terms(library, X, n, coordinates, notes):
    """The library on X, less the functions that depend linearly on the others
    there (noted in ``notes``), as the terms of rows of n velocities.
    ``coordinates(count)`` names the columns of X."""
    theta = _call(library, "library", X)  # a copy of X; its errors named
    if theta.ndim != 2 or theta.shape[0] != len(X):
        raise ValueError(
            f"library(X) must return an array of shape (n_samples, L) = ({len(X)}, L); "
            f"got shape {theta.shape}"
        )
    if not np.all(np.isfinite(theta)):
        raise ValueError("library(X) returned NaN or inf")
    coordinates = coordinates(X.shape[1])
    names = _names(library, coordinates, theta.shape[1])
    degrees = _degrees(library, theta.shape[1])
    columns = independent_columns(theta, degrees)
    dropped = [names[i] for i in range(theta.shape[1]) if i not in set(columns)]
    if dropped:
        notes.append(
            "library functions that are linear combinations of the others on these data "
            f"(to {_DEPENDENT:g} of their norm) were dropped: {', '.join(dropped)}"
        )
    if len(columns) == 0:
        raise ValueError(
            "every function of library(X) is zero on these X: the library cannot "
            "express a constraint on them (give a library with the constant, or X "
            "where its functions vary)"
        )
    return LibraryTerms(
        library,
        columns,
        theta[:, columns],
        [names[i] for i in columns],
        [f"{c}'" for c in coordinates[:n]],
        np.tile(degrees[columns], n),
        X.shape[1],
    )
