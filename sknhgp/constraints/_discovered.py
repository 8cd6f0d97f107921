"""What a discovery makes: the constraint and the basis of D_q whose rows and
vectors are coefficients @ library(q), as picklable and cloneable callables."""

from typing import Any

import numpy as np
from sklearn.base import BaseEstimator

from .._core._callables import _call
from .._core._parameters import store_parameters
from .._core._typing import Array, ArrayLike
from .._geometry._parametric import Parametric


def _library_terms(owner, X):
    """library(X) restricted to ``owner.columns`` (a DiscoveredConstraint or a
    DiscoveredBasis), with errors that name the argument and the fix."""
    name = type(owner).__name__
    if np.ndim(owner.coefficients) != 3:
        raise ValueError(
            f"{name}: coefficients must have shape (rows, n, L), L library coefficients per "
            f"output for each relation or basis vector; got shape {np.shape(owner.coefficients)}"
        )
    L = np.shape(owner.coefficients)[-1]
    columns = np.asarray(owner.columns)
    if columns.ndim != 1 or len(columns) != L or not np.issubdtype(columns.dtype, np.integer):
        raise ValueError(
            f"{name}: columns must be {L} integers, one library function per coefficient "
            f"(coefficients has shape {np.shape(owner.coefficients)}); got {owner.columns!r}. "
            "Give the columns of the library that the coefficients were discovered on "
            "(ConstraintDiscovery's constraint_ and basis_ carry them)"
        )
    X = np.asarray(X, dtype=float)
    if owner.n_features is not None and (X.ndim != 2 or X.shape[1] != owner.n_features):
        raise ValueError(
            f"{name}: X must have the {owner.n_features} columns it was discovered on "
            f"(shape (n_samples, {owner.n_features})); got shape {X.shape}"
        )
    theta = _call(owner.library, "library", X)
    if theta.ndim != 2 or not np.all((-theta.shape[1] <= columns) & (columns < theta.shape[1])):
        raise ValueError(
            f"{name}: columns {columns.tolist()} must index the functions of library(X), "
            f"which has shape {theta.shape}; give the library the coefficients were "
            "discovered with"
        )
    return theta[:, columns]


class _LibraryCombination:
    """What a discovered constraint and basis keep: coefficients of the functions
    ``columns`` of ``library``, the equations they read as and the width of X
    (see :class:`DiscoveredConstraint`'s parameters)."""

    def __init__(
        self,
        coefficients: ArrayLike,
        library: Any,
        columns: Any,
        equations: Any = (),
        n_features: int | None = None,
    ) -> None:
        store_parameters(self, locals())


class DiscoveredConstraint(_LibraryCombination, Parametric):
    """The constraint A(q) whose rows are coefficients @ library(q).

    Made by :class:`ConstraintDiscovery` (its ``constraint_``): a picklable and
    cloneable callable that keeps what was discovered, so it can be given to
    estimators that are cloned (GridSearchCV, Pipeline). Its coefficients can
    be refined with the kernel by the marginal likelihood, as any
    :class:`Parametric` constant: :meth:`with_free_coefficients` names the
    fitted ones ``c1, c2, ...`` (each row's largest coefficient, 1, and the
    coefficients the discovery fixed at +-1 stay fixed).

    Parameters
    ----------
    coefficients : array-like of shape (k, n, L')
        Row r is a_r(q)_j = sum_l coefficients[r, j, l] theta_l(q).
    library : callable
        theta(X) of shape (n_samples, L).
    columns : array-like of int of shape (L',)
        The library functions the rows use (the others were dropped as
        dependent on the data).
    equations : list of str, default=()
        The rows as readable equations.
    n_features : int, default=None
        The number of columns of X it was discovered on (X of another width is
        refused); None accepts any X the library reads.
    **constants
        ``c<i>`` and ``c<i>_bounds``: coefficients to learn (see
        :meth:`with_free_coefficients`), in the order of the nonzero entries
        of ``coefficients`` that are neither a row's largest nor +-1.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.constraints import DiscoveredConstraint, TrigonometricLibrary
    >>> rows = np.array([[[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [0.0, 0.0, 0.0]]])
    >>> unicycle = DiscoveredConstraint(rows, TrigonometricLibrary(angles=[2]), [0, 1, 2])
    >>> unicycle(np.array([[0.0, 0.0, 0.5]])).round(3)  # (sin phi, -cos phi, 0)
    array([[[ 0.479, -0.878,  0.   ]]])
    >>> unicycle.with_free_coefficients().free_parameters()  # +-1 stays fixed
    []
    >>> rows[0, 1, 1] = -0.9  # a fitted coefficient
    >>> DiscoveredConstraint(rows, unicycle.library, [0, 1, 2]).with_free_coefficients().c1
    -0.9
    """

    def __init__(
        self,
        coefficients: ArrayLike,
        library: Any,
        columns: Any,
        equations: Any = (),
        n_features: int | None = None,
        **constants: Any,
    ) -> None:
        super().__init__(coefficients, library, columns, equations, n_features)
        for name, value in constants.items():
            setattr(self, name, value)
        self._constants = list(constants)

    @property
    def learnable(self) -> tuple[str, ...]:  # type: ignore[override]
        return tuple(name for name in self._constants if not name.endswith("_bounds"))

    def get_params(self, deep: bool = True) -> dict:
        params = super().get_params(deep)
        params.update({name: getattr(self, name) for name in self._constants})
        return params

    def set_params(self, **params: Any) -> "DiscoveredConstraint":
        # scikit-learn's message lists the signature's parameters, not c1, c2, ...
        valid = self.get_params(deep=False)
        for name in params:
            if name.partition("__")[0] not in valid:
                raise ValueError(
                    f"Invalid parameter {name!r} for {self!r}. Valid parameters are: "
                    f"{sorted(valid)}."
                )
        return super().set_params(**params)

    def _free_entries(self):
        """The (row, output, function) entries the constants c1, c2, ... stand for:
        the fitted ones (neither a row's largest, 1 by normalisation, nor +-1,
        which the discovery fixes where the data cannot tell them apart)."""
        coefficients = np.asarray(self.coefficients, dtype=float)
        entries = []
        for r, row in enumerate(coefficients):
            largest = np.unravel_index(np.argmax(np.abs(row)), row.shape)
            entries += [
                (r, *e) for e in zip(*np.nonzero(row)) if tuple(e) != largest and abs(row[e]) != 1.0
            ]
        return entries

    def _values(self):
        coefficients = np.array(self.coefficients, dtype=float)
        for name, entry in zip(self.learnable, self._free_entries()):
            coefficients[entry] = float(getattr(self, name))
        return coefficients

    def with_free_coefficients(self, spread: float = 2.0) -> "DiscoveredConstraint":
        """A copy whose fitted coefficients (all but each row's largest and the
        +-1) are constants to learn, within a factor ``spread`` of their
        discovered values."""
        constants: dict[str, Any] = {}
        for i, entry in enumerate(self._free_entries(), start=1):
            value = float(np.asarray(self.coefficients, dtype=float)[entry])
            low, high = sorted((value / spread, value * spread))
            constants[f"c{i}"], constants[f"c{i}_bounds"] = value, (low, high)
        return DiscoveredConstraint(
            self.coefficients,
            self.library,
            self.columns,
            self.equations,
            self.n_features,
            **constants,
        )

    def _theta(self, X):
        return _library_terms(self, X)

    def __call__(self, X: ArrayLike) -> Array:
        coefficients = self._values()
        theta = self._theta(X)
        k, n, _ = coefficients.shape
        if k == 0:  # no constraint: one zero row, D_q = R^n
            return np.zeros((theta.shape[0], 1, n))
        return np.einsum("rjl,il->irj", coefficients, theta)

    def derivative(self, X: ArrayLike, name: str) -> Array:
        """dA / d``name``: the library function of that coefficient, in its place."""
        pattern = np.zeros(np.shape(self.coefficients))
        pattern[self._free_entries()[self.learnable.index(name)]] = 1.0
        return np.einsum("rjl,il->irj", pattern, self._theta(X))

    def __repr__(self, N_CHAR_MAX: int = 700) -> str:
        free = f", free={list(self.learnable)}" if self.learnable else ""
        return f"DiscoveredConstraint({list(self.equations)}{free})"


class DiscoveredBasis(_LibraryCombination, BaseEstimator):
    """A basis B(q) of the discovered D_q whose vectors are coefficients @ library(q).

    Made by :class:`ConstraintDiscovery` (its ``basis_``): sparse vector fields
    of the library that every discovered row annihilates, of full rank at every
    sample and as well conditioned as the library allows, for the
    adapted-coordinates GP (:class:`~sknhgp.AdaptedCoordinatesGPRegressor`),
    whose independent GPs on the coordinates nu of f = B nu have their own
    hyperparameters. Picklable and cloneable.

    Parameters
    ----------
    coefficients : array-like of shape (m, n, L')
        Vector s is b_s(q)_j = sum_l coefficients[s, j, l] theta_l(q).
    library, columns, equations, n_features
        As :class:`DiscoveredConstraint`'s, for vectors instead of rows: the
        library theta, the functions the vectors use, the vectors readable and
        the width of X it was discovered on.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.constraints import DiscoveredBasis, TrigonometricLibrary
    >>> vectors = np.zeros((2, 3, 3))
    >>> vectors[0, 0, 1] = vectors[0, 1, 2] = vectors[1, 2, 0] = 1.0  # heading, turn
    >>> unicycle = DiscoveredBasis(vectors, TrigonometricLibrary(angles=[2]), [0, 1, 2])
    >>> unicycle(np.array([[0.0, 0.0, 0.5]])).round(3)[0]  # columns b_1, b_2
    array([[0.878, 0.   ],
           [0.479, 0.   ],
           [0.   , 1.   ]])
    """

    def __call__(self, X: ArrayLike) -> Array:
        theta = _library_terms(self, X)
        return np.einsum("sjl,il->ijs", np.asarray(self.coefficients, dtype=float), theta)

    def __repr__(self) -> str:
        return f"DiscoveredBasis({list(self.equations)})"
