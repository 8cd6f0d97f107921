"""Constraint discovery: rows a(q) = Xi theta(q) that annihilate the observed velocities.

A linear velocity constraint a(q) . q' = 0 whose row lies in the span of a
library of functions theta_l(q) is a vector Xi (n x L) with
sum_{j,l} Xi_jl theta_l(q_i) y_ij = eta-noise for every sample: the data matrix
D with rows kron(y_i, theta(q_i)) annihilates vec(Xi) up to the noise. The
noise gives each candidate row a floor: E ||D vec(Xi)||^2 = sigma^2
sum_i ||a(q_i)||^2, so the generalised eigenvalues lambda of
(D^T D, sigma^2 I (x) Theta^T Theta) are the energies of the velocity along
the rows, in units of the noise; pure noise spreads them over the
Marchenko-Pastur band, up to (1 + sqrt(p / N))^2 for p = n L unknowns.

Relations under the band's edge are found with the fewest terms the data
allow, by trying every small support (best-subset selection, as in implicit
SINDy, but exhaustive rather than thresholded). Not every relation the data obey is a
constraint: products of a constraint with library functions are relations
too, and data from one vector field obey relations of that field (at each q
every covector orthogonal to f(q) annihilates it). The number of constraints
k and the rows are therefore chosen by the marginal likelihood of the NH GP
on the data: among sets of candidate rows of pointwise rank k (a beam search),
and among k.

Fitted coefficients tilt D_q by as much as the noise allows, so a coefficient
the data cannot tell from +-1 (geometry: a wheel's sin(theta) x' - cos(theta) y')
is fixed at +-1, and each coefficient left fitted costs log N / 2 of the
marginal likelihood (BIC), in the choice of the rows and of k.
"""

import warnings
from itertools import combinations, combinations_with_replacement, islice
from math import comb
from numbers import Integral, Real
from typing import Any

import numpy as np
from scipy.linalg import eigh, qr
from scipy.optimize import minimize
from sklearn.base import BaseEstimator
from sklearn.exceptions import NotFittedError
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.utils.validation import validate_data

from .._core._callables import _call
from .._core._sklearn_compat import Interval
from .._core._typing import Array, ArrayLike
from .._core._warn import warn
from .._geometry._frames import frames
from .._geometry._parametric import LiveConstraint, Parametric
from .._gp._exact import NonholonomicGPRegressor
from .._linalg._likelihood import exact_likelihood
from .._linalg._noise import signal_kernel, white_noise
from ._evidence import _RANK_MARGIN, domain_points, inexact, keeping_rank, rank_margin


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


def _library_terms(owner, X):
    """library(X) restricted to ``owner.columns`` (a DiscoveredConstraint or a
    DiscoveredBasis), with errors that name the argument and the fix."""
    L = np.shape(owner.coefficients)[-1]
    columns = np.asarray(owner.columns)
    name = type(owner).__name__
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


class DiscoveredConstraint(Parametric):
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
        self.coefficients = coefficients
        self.library = library
        self.columns = columns
        self.equations = equations
        self.n_features = n_features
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


class DiscoveredBasis(BaseEstimator):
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
    library : callable
        theta(X) of shape (n_samples, L).
    columns : array-like of int of shape (L',)
        The library functions the vectors use.
    equations : list of str, default=()
        The vectors, readable.
    n_features : int, default=None
        The number of columns of X it was discovered on (X of another width is
        refused); None accepts any X the library reads.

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

    def __init__(
        self,
        coefficients: ArrayLike,
        library: Any,
        columns: Any,
        equations: Any = (),
        n_features: int | None = None,
    ) -> None:
        self.coefficients = coefficients
        self.library = library
        self.columns = columns
        self.equations = equations
        self.n_features = n_features

    def __call__(self, X: ArrayLike) -> Array:
        theta = _library_terms(self, X)
        return np.einsum("sjl,il->ijs", np.asarray(self.coefficients, dtype=float), theta)

    def __repr__(self) -> str:
        return f"DiscoveredBasis({list(self.equations)})"


def _combination(terms, digits=3):
    """ "x' - 0.769 cos(phi)*theta'" from (coefficient, term) pairs, the term "" being 1.

    A coefficient is left out only when it is +-1 (to rounding): the discovery
    fixes those, and a fitted 0.998 stays visible."""
    parts = []
    for c, term in terms:
        magnitude = "" if np.isclose(abs(c), 1.0, rtol=1e-9, atol=0) else f"{abs(c):.{digits}g}"
        parts.append(
            ("- " if c < 0 else "+ ") + (" ".join(p for p in (magnitude, term) if p) or "1")
        )
    text = " ".join(parts)
    return "0" if not parts else text[2:] if text.startswith("+ ") else "-" + text[2:]


def _format_vector(vector, term_names):
    """'(cos(phi), sin(phi), 0)' from the coefficients (n, L) of a vector field."""
    components = [
        _combination(
            (c[i], "" if term_names[i] == "1" else term_names[i]) for i in np.flatnonzero(c)
        )
        for c in vector
    ]
    return "(" + ", ".join(components) + ")"


def _format(row, velocity_names, term_names):
    """ "x' - 0.769 cos(phi)*theta' = 0" from a row of coefficients (n, L)."""
    nonzero = zip(*np.nonzero(np.abs(row) > 1e-12 * np.abs(row).max()))
    terms = [
        (
            row[j, i],
            velocity_names[j] if term_names[i] == "1" else f"{term_names[i]}*{velocity_names[j]}",
        )
        for j, i in nonzero
    ]
    return _combination(terms) + " = 0"


def _smallest_energies(gram, metric, supports):
    """For each support (M, s): the least energy v^T G v / v^T F v of a vector on
    it and that vector (M, s), batched: the smallest generalised eigenpair of
    the s x s blocks."""
    G = gram[supports[:, :, None], supports[:, None, :]]
    F = metric[supports[:, :, None], supports[:, None, :]]
    root = np.linalg.cholesky(F)
    # F = R R^T: the eigenvalues of R^-1 G R^-T
    half = np.linalg.solve(root, G)
    whitened = np.linalg.solve(root, half.transpose(0, 2, 1))
    values, vectors = np.linalg.eigh((whitened + whitened.transpose(0, 2, 1)) / 2)
    coefficients = np.linalg.solve(root.transpose(0, 2, 1), vectors[:, :, :1])[:, :, 0]
    return values[:, 0], coefficients


def _energy(v, gram, metric):
    return float(v @ gram @ v / (v @ metric @ v))


def _unit_coefficients(v, gram, metric, N):
    """(v, energy, free): v with the coefficients the data cannot tell from +-1 set to +-1.

    A relation's coefficients are fitted, and a fitted 0.99 where the truth is
    1 (a rear wheel's sin(theta) x' - cos(theta) y') tilts D_q by as much as the
    noise allows. Each coefficient fixed is one parameter less, so the subset
    to fix is chosen by BIC: N times the energy (the residuals' chi^2 in units
    of the noise) plus log N per coefficient left free (each row's largest is
    1 by normalisation, not fitted). The coefficients left free are refitted.
    """
    largest = np.argmax(np.abs(v))
    others = [i for i in np.flatnonzero(v) if i != largest]
    near = [i for i in others if 0.5 < abs(v[i]) < 2.0]  # farther ones cannot win

    def refitted(fixed):
        if not fixed:
            return v, _energy(v, gram, metric), len(others)
        u = v.copy()
        u[fixed] = np.sign(v[fixed])
        free = [i for i in others if i not in fixed]
        if free:

            def energy(w):
                u[free] = w
                return _energy(u, gram, metric)

            u[free] = minimize(energy, v[free], method="Nelder-Mead").x
        return u, _energy(u, gram, metric), len(free)

    options = [
        refitted(list(fixed)) for size in range(len(near) + 1) for fixed in combinations(near, size)
    ]
    return min(options, key=lambda o: N * o[1] + o[2] * np.log(N))


_MAX_SUPPORTS = 5_000_000  # about a minute of small eigenproblems
# A library function within this (relative) distance of the span of the others
# on the data is dropped: kept, it leaves Theta^T Theta near singular (cond
# 1e8 and more: negative "energies") and its near-null vectors, of energy
# below the basis's 1e-10, would pass for exact ones.
_DEPENDENT = 1e-4
_MAX_BASIS_CANDIDATES = 500  # the sparsest null vectors a basis is chosen from
_BEAM = 5  # sets of each size extended to the next
_CLOSE = 2.0  # log likelihoods closer than this: the data cannot tell the sets apart


def _batches(columns, size, batch=1 << 15):
    """All supports of ``size`` of the columns, as int arrays of at most ``batch`` rows."""
    supports = combinations(columns, size)
    while chunk := list(islice(supports, batch)):
        yield np.array(chunk, dtype=int).reshape(-1, size)


def _sparsest(gram, metric, columns, max_terms, threshold):
    """(v, energy) of least energy v^T G v / v^T F v on every support of up to
    ``max_terms`` of the columns whose least energy is under ``threshold`` and
    none of whose subsets was kept: the relations with the fewest terms.
    Smallest supports first, each size a batch of s x s eigenproblems; v has
    largest coefficient 1."""
    p = gram.shape[0]
    found, kept = [], []
    for size in range(1, min(max_terms, len(columns)) + 1):
        new = []
        for supports in _batches(columns, size):
            members = np.zeros((len(supports), p), dtype=bool)
            np.put_along_axis(members, supports, True, axis=1)
            minimal = np.ones(len(supports), dtype=bool)
            for support in kept:  # no superset of a relation already found
                minimal &= ~members[:, support].all(axis=1)
            supports = supports[minimal]
            if len(supports) == 0:
                continue
            energies, coefficients = _smallest_energies(gram, metric, supports)
            for i in np.flatnonzero(energies < threshold):
                v = np.zeros(p)
                v[supports[i]] = coefficients[i]
                found.append((v / v[np.argmax(np.abs(v))], float(energies[i])))
                new.append(supports[i])
        kept += new
    return found


def _pointwise_rank(rows, theta, tolerance=0.1):
    """The median over samples of the rank of the rows a_r(q_i), each normalised."""
    if not rows:
        return 0
    A = np.einsum("rjl,il->irj", np.array(rows), theta)
    A /= np.maximum(np.linalg.norm(A, axis=2, keepdims=True), 1e-300)
    s = np.linalg.svd(A, compute_uv=False)
    return int(np.median(np.sum(s > tolerance, axis=1)))


def _clear_k(k, lml, best, candidates, theta, notes, velocity_names, names):
    """The largest k whose evidence is clear: it beats every smaller k by more than
    ``_CLOSE`` and each of its rows is exact (its energy not above the lowest
    one's by more than exact rows allow). A k with thin evidence is said to be
    undecided, and the smaller k kept."""
    n = len(velocity_names)
    lowest = min(
        ((energy, v.reshape(n, -1)) for v, energy, _ in candidates),
        key=lambda c: c[0],
        default=None,
    )
    while k > 0:
        smaller = max((j for j in lml if j < k), key=lml.get, default=None)
        if smaller is None:
            return k
        reasons = []
        if lml[k] - lml[smaller] <= _CLOSE:
            reasons.append(f"its log marginal likelihood is within {_CLOSE:g} of k = {smaller}'s")
        for i in best[k][0][1]:
            v, energy, _ = candidates[i]
            ratio, bad = inexact(v.reshape(n, -1), energy, lowest, theta)
            if bad:
                reasons.append(
                    f"{_format(v.reshape(n, -1), velocity_names, names)} holds only "
                    f"approximately (its energy is {ratio:.3g} times the lowest relation's, "
                    "more than exact rows spread): a relation of the one observed field, "
                    "not shown to be a constraint"
                )
        if not reasons:
            return k
        notes.append(
            f"k is undecided between {smaller} and {k}: k = {k} is more likely "
            f"({lml[k]:.1f} against {lml[smaller]:.1f}), but {'; and '.join(reasons)}. The "
            f"smaller k = {smaller} is kept; more samples, or logs with varied commands "
            f"(X = [q, u]), settle it; n_constraints={k} imposes the larger"
        )
        k = smaller
    return k


def _basis(rows, theta, max_terms, degree):
    """m = n - k sparse vector fields b = Xi theta(q) that the rows annihilate at
    every sample, of full rank at every sample and as well conditioned as the
    library allows; None if the library has none with at most ``max_terms``
    terms.

    A(q_i) b(q_i) = (A_i (x) theta_i^T) vec(Xi): the Gram matrix
    sum_i A_i^T A_i (x) theta_i theta_i^T, against I (x) Theta^T Theta, has
    exact zeros (the rows are library functions, not data), and the supports
    are searched as for the rows, fewest terms and lowest degrees first.
    """
    k, n, L = rows.shape
    A = np.einsum("rjl,il->irj", rows, theta)
    # ||A b||^2 / ||b||^2 is of the order of ||A||^2 off the null space, rounding on it
    tolerance = 1e-10 * max(float(np.mean(np.sum(A**2, axis=(1, 2)))), 1.0)
    gram = np.einsum("irj,irk,il,im->jlkm", A, A, theta, theta).reshape(n * L, n * L)
    metric = np.kron(np.eye(n), theta.T @ theta)
    found = [v for v, _ in _sparsest(gram, metric, np.arange(n * L), max_terms, tolerance)]
    found.sort(key=lambda v: (np.count_nonzero(v), degree[v != 0].sum()))
    candidates = [v.reshape(n, L) for v in found[:_MAX_BASIS_CANDIDATES]]

    def conditioning(vectors):
        """Worst smallest singular value over the samples, each vector in units
        of its RMS: 1 for orthogonal vectors of constant length, 0 where one
        vanishes (cos(theta) e_psi at pi / 2) or two become parallel."""
        B = np.einsum("sjl,il->ijs", np.array(vectors), theta)
        B /= np.sqrt(np.mean(np.sum(B**2, axis=1), axis=0))
        return float(np.linalg.svd(B, compute_uv=False)[:, -1].min())

    # greedily, the sparsest vector whose frame is within 1% of the best
    # conditioned: a basis that is orthogonal where the library allows it
    # (the sleigh's (cos, sin, 0) and (-a sin, a cos, 1), not (-a, 0, sin)
    # and (0, a, cos)), for the adapted GP's coordinates nu
    chosen: list = []
    for _ in range(n - k):
        scores = [conditioning([*chosen, v]) for v in candidates]
        best = max(scores, default=0.0)
        if best <= 0.1:  # no vector keeps the frame of full rank at every sample
            return None
        chosen.append(candidates[next(i for i, c in enumerate(scores) if c >= 0.99 * best)])
    return np.array(chosen).reshape(n - k, n, L)


class ConstraintDiscovery(LiveConstraint, BaseEstimator):
    r"""Discover linear velocity constraints A(q) q' = 0 from states and velocities.

    Candidate rows are a(q) = Xi theta(q) over a ``library`` of functions of
    q. Relations that the data obey up to the noise are found with the
    fewest terms the data allow, so they are sparse and readable. The
    number of constraints k and the rows are chosen by the marginal
    likelihood of the nonholonomic GP on the same data, less log N / 2 per
    fitted coefficient (BIC; coefficients the data cannot tell from +-1 are
    fixed there, by BIC on the relation's residuals), among sets of
    candidate rows of pointwise rank k (a beam search) and among
    k = 0 ... n - 1: a product of
    a constraint with a library function is a relation too, and data from one
    vector field obey relations of that field. The relations are judged
    against the noise: the generalised eigenvalues of
    (D^T D, sigma^2 I (x) Theta^T Theta) (``spectrum_``) are the energies of
    the velocities along candidate rows in units of the noise, and pure noise
    puts them in the Marchenko-Pastur band below ``noise_floor_``.

    The rows must keep rank k where the data did not go too (the box of the
    data, the library's angles over the whole circle): among the sets the
    data cannot tell apart, one that does is taken, and ``identifiability_``
    (and a warning) says where none does. A larger k is kept only on clear
    evidence (a gain above 2, and every row as exact as the lowest relation,
    by an F test of their energies); otherwise k is reported undecided and the
    smaller kept.

    After ``fit`` the estimator is the discovered constraint: ``discovery(X)``
    returns A(X), and ``constraint_`` is the same callable frozen, to give to
    estimators that are cloned.

    Parameters
    ----------
    library : callable, default=None
        ``library(X) -> Theta`` of shape (n_samples, L), for instance a
        :class:`TrigonometricLibrary`; None is the constant alone. Functions
        that are linearly dependent on the data (cos^2 + sin^2 = 1) are
        dropped and reported.
    noise : float, default=None
        Std sigma of the velocity noise. None estimates it by a standard GP
        (``kernel``) on the data.
    n_constraints : int, default=None
        Impose k instead of choosing it by the marginal likelihood.
    max_terms : int, default=4
        The most terms theta_l(q) q'_j a candidate row, and a vector of the
        basis ``basis_``, may have. Every support of up to ``max_terms`` terms
        is tried (sum_s C(n L, s) small eigenproblems), and the relations kept
        are those with the fewest terms the data allow.
    max_candidates : int, default=30
        The candidate relations kept for the search (lowest energy first).
    kernel : Kernel, default=None
        Kernel of the GPs that estimate the noise and judge the candidate
        sets; None is ``C * RBF(ARD) + WhiteKernel``.
    coordinates : sequence of str, default=None
        Names of the coordinates for the equations; None is q0, q1, ...

    Attributes
    ----------
    constraint_ : DiscoveredConstraint
        The discovered constraint, frozen.
    n_constraints_ : int
        k.
    equations_ : list of str
        The k rows as equations, e.g. ``"sin(phi)*x' - cos(phi)*y' = 0"``.
    coefficients_ : ndarray of shape (k, n, L')
        The rows' coefficients over the kept library functions.
    library_names_ : list of str
        The kept library functions.
    spectrum_ : ndarray of shape (n L',)
        Generalised eigenvalues, in units of the noise floor (ascending).
    noise_floor_ : float
        The upper edge (1 + sqrt(p / N))^2 of the pure-noise band.
    noise_ : float
        sigma, given or estimated.
    candidates_ : list of (str, float)
        The relations under the floor and their energies.
    log_marginal_likelihoods_ : dict
        For each size k, the NH GP's log marginal likelihood of the best set
        of k rows, less log(N) / 2 per fitted coefficient of the rows (BIC);
        k is the size of the largest.
    basis_ : DiscoveredBasis or None
        n - k vector fields of the library that the discovered rows annihilate,
        of full rank at every sample (the sparsest of the best conditioned), for
        :class:`~sknhgp.AdaptedCoordinatesGPRegressor`; None if the library
        has none with at most ``max_terms`` terms (said in
        ``identifiability_``).
    basis_equations_ : list of str
        The basis vectors, e.g. ``"(cos(phi), sin(phi), 0)"``.
    identifiability_ : list of str
        What the data cannot decide: dropped library functions, velocity
        components within the noise, other sets of rows nearly as likely,
        a k undecided (a larger k whose evidence is thin: a gain within 2, or
        a row that holds only approximately), rows that lose rank k off the
        data (the box of the data, the library's angles on the whole circle;
        also warned), a library that cannot represent a constraint, or no
        basis of D_q.
    n_features_in_ : int
        Number of features seen during fit.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.constraints import ConstraintDiscovery, TrigonometricLibrary
    >>> from sknhgp.systems import Unicycle
    >>> X, y = Unicycle().training_data(random_state=0)
    >>> discovery = ConstraintDiscovery(
    ...     TrigonometricLibrary(angles=[2]), coordinates=["x", "y", "phi"]
    ... ).fit(X, y)
    >>> discovery.n_constraints_
    1
    >>> discovery.equations_
    ["sin(phi)*x' - cos(phi)*y' = 0"]
    >>> discovery.basis_equations_
    ['(0, 0, 1)', '(cos(phi), sin(phi), 0)']
    """

    _parameter_constraints: dict = {
        "library": [callable, None],
        "noise": [Interval(Real, 0, None, closed="neither"), None],
        "n_constraints": [Interval(Integral, 0, None, closed="left"), None],
        "max_terms": [Interval(Integral, 1, None, closed="left")],
        "max_candidates": [Interval(Integral, 1, None, closed="left")],
        "kernel": "no_validation",
        "coordinates": "no_validation",
    }

    def __init__(
        self,
        library: Any = None,
        *,
        noise: float | None = None,
        n_constraints: int | None = None,
        max_terms: int = 4,
        max_candidates: int = 30,
        kernel: Any = None,
        coordinates: Any = None,
    ) -> None:
        self.library = library
        self.noise = noise
        self.n_constraints = n_constraints
        self.max_terms = max_terms
        self.max_candidates = max_candidates
        self.kernel = kernel
        self.coordinates = coordinates

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.target_tags.required = True
        tags.target_tags.multi_output = True
        return tags

    # ------------------------------------------------------------------ fit
    def fit(self, X: ArrayLike, y: ArrayLike) -> "ConstraintDiscovery":
        """Discover the constraints that states X and velocities y obey.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            States (or states and inputs; the library reads the columns it needs).
        y : array-like of shape (n_samples, n)
            Velocities, n >= 2.

        Returns
        -------
        self : ConstraintDiscovery
        """
        state = dict(self.__dict__)
        try:
            return self._fit(X, y)
        except BaseException:  # a failed fit leaves the estimator as it was
            self.__dict__.clear()
            self.__dict__.update(state)
            raise

    def _fit(self, X, y):
        self._validate_params()
        X, y = validate_data(self, X, y, multi_output=True, y_numeric=True, dtype=np.float64)
        if y.ndim != 2 or y.shape[1] < 2:
            raise ValueError(
                f"y must hold velocities of shape (n_samples, n) with n >= 2; got shape {y.shape}"
            )
        N, n = y.shape
        if n > X.shape[1]:
            raise ValueError(
                f"y has {n} velocity columns but X only {X.shape[1]} columns: y must hold the "
                f"velocities of the first n columns of X (the coordinates q of X = [q] or "
                f"X = [q, u]); pass X with every coordinate, or y of the coordinates in X"
            )
        if self.coordinates is not None and len(self.coordinates) != X.shape[1]:
            raise ValueError(
                f"coordinates must name every column of X ({X.shape[1]}: the coordinates "
                f"whose velocities are y's {n} columns, then any inputs); got "
                f"{len(self.coordinates)} names"
            )
        library = self._library()
        theta = _call(library, "library", X)  # a copy of X; its errors named
        if theta.ndim != 2 or theta.shape[0] != N:
            raise ValueError(
                f"library(X) must return an array of shape (n_samples, L) = ({N}, L); "
                f"got shape {theta.shape}"
            )
        if not np.all(np.isfinite(theta)):
            raise ValueError("library(X) returned NaN or inf")
        names = _names(library, self._coordinates(X.shape[1]), theta.shape[1])
        names_all = names
        notes = []
        columns = self._independent(theta, _degrees(library, theta.shape[1]))
        dropped = [names[i] for i in range(theta.shape[1]) if i not in set(columns)]
        if dropped:
            notes.append(
                "library functions that are linear combinations of the others on these data "
                f"(to {_DEPENDENT:g} of their norm) were dropped: {', '.join(dropped)}"
            )
        theta, names = theta[:, columns], [names[i] for i in columns]
        L = theta.shape[1]
        if L == 0:
            raise ValueError(
                "every function of library(X) is zero on these X: the library cannot "
                "express a constraint on them (give a library with the constant, or X "
                "where its functions vary)"
            )
        if self.n_constraints is not None and self.n_constraints >= n:
            raise ValueError(
                f"n_constraints must be less than n = {n}, the number of velocity "
                f"components (k = n leaves no motion); got {self.n_constraints}"
            )
        if N < 2 * n * L:
            raise ValueError(
                f"too few samples for the library: {N} samples for n L = {n} x {L} = {n * L} "
                f"unknown coefficients; at least 2 n L = {2 * n * L} are needed. Use a smaller "
                "library (fewer angles, a lower degree) or more data."
            )
        count = sum(comb(n * L, s) for s in range(1, self.max_terms + 1))
        if count > _MAX_SUPPORTS:
            raise ValueError(
                f"max_terms={self.max_terms} over n L = {n * L} terms is {count:.3g} supports "
                f"to try (at most {_MAX_SUPPORTS:.0e}); lower max_terms or use a smaller library"
            )
        base = self._base_gp(X, y)
        sigma = float(self.noise) if self.noise is not None else np.sqrt(base.noise_variance_)
        if not sigma > 0:
            raise ValueError(
                "the estimated noise is 0: the velocities are interpolated exactly; give the "
                "noise level with noise="
            )
        velocity_names = [f"{c}'" for c in self._coordinates(X.shape[1])[:n]]
        for j in np.flatnonzero(np.sqrt(np.mean(y**2, axis=0)) < 2 * sigma):
            notes.append(
                f"{velocity_names[j]} stays within the noise (RMS below 2 sigma): relations "
                "involving it cannot be told from its not being excited"
            )

        D = (y[:, :, None] * theta[:, None, :]).reshape(N, n * L)
        floor = sigma**2 * np.kron(np.eye(n), theta.T @ theta)
        spectrum = eigh(D.T @ D, floor, eigvals_only=True)
        edge = (1 + np.sqrt(n * L / N)) ** 2
        degree = np.tile(_degrees(library, len(names_all))[columns], n)
        candidates = self._candidates(D, floor, edge, degree)
        if not candidates and spectrum[0] < edge:
            notes.append(
                f"no relation of at most max_terms={self.max_terms} terms reaches the noise "
                f"floor, but one with more does (the smallest energy along a row is "
                f"{spectrum[0]:.3g} times the noise's, under {edge:.3g}): raise max_terms"
            )
        elif not candidates:
            notes.append(
                f"no relation reaches the noise floor: the smallest energy along a row is "
                f"{spectrum[0]:.3g} times the noise's (pure noise stays below {edge:.3g}); if a "
                "constraint is expected, the library cannot represent it"
            )

        def constraint(rows):
            return DiscoveredConstraint(np.array(rows).reshape(-1, n, L), library, columns)

        domain = domain_points(X, library)
        theta_domain = _call(library, "library", domain)[:, columns]
        rows, lml = self._select(
            X, y, base, candidates, (theta, theta_domain), constraint, notes, velocity_names, names
        )
        self._say_where_rank_drops(rows, theta, theta_domain, domain, notes)
        self.coefficients_ = np.array(rows).reshape(len(rows), n, L)  # (k, n, L')
        self.equations_ = [_format(r, velocity_names, names) for r in self.coefficients_]
        self.constraint_ = DiscoveredConstraint(
            self.coefficients_, library, np.asarray(columns), list(self.equations_), X.shape[1]
        )
        self.n_constraints_ = len(rows)
        self.library_names_ = names
        self.spectrum_ = spectrum
        self.noise_floor_ = edge
        self.noise_ = sigma
        self.candidates_ = [
            (_format(v.reshape(n, L), velocity_names, names), float(energy))
            for v, energy, _ in candidates
        ]
        self.log_marginal_likelihoods_ = lml
        vectors = _basis(self.coefficients_, theta, self.max_terms, degree)
        if vectors is None:
            self.basis_, self.basis_equations_ = None, []
            notes.append(
                f"the library has no basis of D_q (n - k vector fields of at most "
                f"max_terms={self.max_terms} terms that the rows annihilate, of full rank at "
                "every sample): AdaptedCoordinatesGPRegressor needs one given"
            )
        else:
            self.basis_equations_ = [_format_vector(v, names) for v in vectors]
            self.basis_ = DiscoveredBasis(
                vectors, library, np.asarray(columns), list(self.basis_equations_), X.shape[1]
            )
        self.identifiability_ = notes
        return self

    def _library(self):
        return self.library if self.library is not None else TrigonometricLibrary()

    def _coordinates(self, count):
        if self.coordinates is not None:
            return list(self.coordinates)
        return [f"q{i}" for i in range(count)]

    @staticmethod
    def _independent(theta, degrees):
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

    def _kernel(self, d):
        if self.kernel is not None:
            return self.kernel
        return C(1.0) * RBF(np.ones(d), (1e-2, 1e3)) + WhiteKernel(1e-3, (1e-8, 1e1))

    def _gp(self, kernel, constraint, optimizer="fmin_l_bfgs_b"):
        # no centring nor scaling: likelihoods under different constraints compare
        return NonholonomicGPRegressor(
            kernel, constraint=constraint, normalize_y=False, optimizer=optimizer
        )

    def _base_gp(self, X, y):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return self._gp(self._kernel(X.shape[1]), None).fit(X, y)

    def _candidates(self, D, floor, edge, degree):
        """The sparsest relations v (largest coefficient 1) with energy below the edge.

        Every support of up to ``max_terms`` terms is tried, smallest first (a
        batched s x s eigenproblem each), and a support is kept when its least
        energy is under the edge and none of its subsets was kept: each
        relation with as few terms as the data allow. Returns (v, energy,
        number of fitted coefficients) of the ``max_candidates`` first, their
        coefficients fixed at +-1 where BIC prefers (:func:`_unit_coefficients`).
        """
        gram = D.T @ D
        active = np.flatnonzero(np.diag(gram) > 0)
        found = _sparsest(gram, floor, active, self.max_terms, edge)
        # fewest terms, then the lowest degrees (a constraint rather than its
        # product with a library function, which vanishes where that does)
        found.sort(key=lambda f: (np.count_nonzero(f[0]), degree[f[0] != 0].sum(), f[1]))
        return [_unit_coefficients(v, gram, floor, len(D)) for v, _ in found[: self.max_candidates]]

    def _select(self, X, y, base, candidates, thetas, constraint, notes, velocity_names, names):
        """The set of candidate rows (and k) of largest NH GP marginal likelihood,
        less log N / 2 per fitted coefficient of the rows (BIC).

        Sets are grown by a beam search: the best sets of k - 1 rows, each
        extended by every candidate, keeping those of pointwise rank k. Each is
        scored at the base GP's hyperparameters (one Cholesky); the best of each
        size is refitted with its own, and k is the size of largest score.
        """
        N, n = y.shape
        theta, theta_domain = thetas
        fixed = base.kernel_
        vectors = [v.reshape(n, -1) for v, _, _ in candidates]
        # BIC: log N / 2 per fitted coefficient of the rows
        cost = [0.5 * np.log(N) * free for _, _, free in candidates]
        # the likelihood at the base hyperparameters, as the estimator's fit computes
        # it (no centring, alpha = 1e-10), from one kernel matrix for every set
        K = signal_kernel(fixed, X)[0]
        noise = np.full(N, white_noise(fixed)[0] + base.alpha)

        def score(rows):
            basis = frames(X, n, constraint(rows), None)[0]
            energy = basis.off_distribution_energy(y)
            try:
                return exact_likelihood([(basis, K)], noise, basis.reduce(y), energy).log_likelihood
            except np.linalg.LinAlgError:
                return -np.inf

        largest = min(n - 1, len(vectors)) if self.n_constraints is None else self.n_constraints
        if largest > len(vectors):
            raise ValueError(
                f"n_constraints={largest}, but only {len(vectors)} candidate relations reach "
                "the noise floor"
            )
        beam, best, lml = [()], {}, {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for k in range(1, largest + 1):
                scored, seen = [], set()
                for previous in beam:
                    for i in range(len(vectors)):
                        subset = tuple(sorted({*previous, i}))
                        if len(subset) != k or subset in seen:
                            continue
                        seen.add(subset)
                        rows = [vectors[j] for j in subset]
                        if _pointwise_rank(rows, theta) != k:
                            continue
                        scored.append((score(rows) - sum(cost[j] for j in subset), subset))
                if not scored:
                    break
                scored.sort(reverse=True)
                beam = [s for _, s in scored[:_BEAM]]
                best[k] = keeping_rank(scored, vectors, theta, theta_domain, _CLOSE)
                rows = [vectors[j] for j in best[k][0][1]]
                lml[k] = float(
                    self._gp(fixed, constraint(rows)).fit(X, y).log_marginal_likelihood_value_
                ) - sum(cost[j] for j in best[k][0][1])
        if self.n_constraints is None:
            best[0], lml[0] = [(0.0, ())], float(base.log_marginal_likelihood_value_)
        elif self.n_constraints == 0:
            best[0], lml = [(0.0, ())], {0: float(base.log_marginal_likelihood_value_)}
        else:
            lml = {k: v for k, v in lml.items() if k == self.n_constraints}
        if not lml:
            raise ValueError(
                f"no set of {self.n_constraints} candidate relations has pointwise rank "
                f"{self.n_constraints}"
            )
        lml = {size: float(value) for size, value in sorted(lml.items())}
        k = max(lml, key=lml.get)
        if self.n_constraints is None:
            k = _clear_k(k, lml, best, candidates, theta, notes, velocity_names, names)
        scored = best[k]
        close = [s for value, s in scored[1:] if value > scored[0][0] - _CLOSE]
        for subset in close[:3]:
            rows = [_format(vectors[i], velocity_names, names) for i in subset]
            notes.append(
                "another set of rows is nearly as likely (log marginal likelihood less "
                f"log N / 2 per fitted coefficient within 2, at the base hyperparameters): {rows}"
            )
        return [vectors[i] for i in scored[0][1]], lml

    def _say_where_rank_drops(self, rows, theta, theta_domain, domain, notes):
        """A note and a warning if the rows lose rank k somewhere on the domain."""
        if not rows:
            return
        margin, worst = rank_margin(rows, theta, theta_domain)
        if margin > _RANK_MARGIN:
            return
        where = ", ".join(
            f"{name}={value:.3g}"
            for name, value in zip(self._coordinates(domain.shape[1]), domain[worst])
        )
        message = (
            f"the discovered rows lose rank {len(rows)} off the data, at {where} (their "
            f"k-th singular value (k = {len(rows)}), in units of their RMS on the data, is "
            f"{margin:.2g}): there the NH GP on them does not enforce the constraint, and no "
            "set of candidate rows as likely keeps the rank on the domain (the box of the "
            "data, the library's angles on the whole circle). Raise max_terms, or work "
            "only where the data went"
        )
        notes.append(message)
        warn(message)

    # ------------------------------------------------------- the constraint
    def discovered(self) -> DiscoveredConstraint:
        """``constraint_``, the discovered constraint frozen (what an estimator
        given this discovery is fitted with: a refit of the discovery leaves it).

        Returns
        -------
        constraint : DiscoveredConstraint

        Raises
        ------
        NotFittedError
            Before ``fit``.
        """
        if "constraint_" not in self.__dict__:
            raise NotFittedError(
                "This ConstraintDiscovery is not fitted yet: call fit(X, y) first. An "
                "estimator that clones its constraint (GridSearchCV, clone) needs the "
                "fitted constraint_ instead."
            )
        return self.constraint_

    def __call__(self, X: ArrayLike) -> Array:
        """A(X) of the discovered constraint, shape (n_samples, k, n)."""
        constraint = self.discovered()
        width = np.shape(X)[1] if np.ndim(X) == 2 else None
        if width != self.n_features_in_:
            raise ValueError(
                f"X must have the {self.n_features_in_} columns the discovery was fitted on "
                f"(shape (n_samples, {self.n_features_in_})); got shape {np.shape(X)}"
            )
        return constraint(X)

    def report(self) -> str:
        """The discovered equations, the spectrum against the floor, and what is undecided."""
        self.discovered()  # NotFittedError before fit
        lines = [f"{self.n_constraints_} constraint(s), noise sigma = {self.noise_:.3g}:"]
        lines += [f"  {e}" for e in self.equations_] or ["  (none)"]
        if self.basis_equations_:
            lines.append("a basis of D_q (for AdaptedCoordinatesGPRegressor):")
            lines += [f"  b{i} = {b}" for i, b in enumerate(self.basis_equations_, 1)]
        lines.append(
            f"energies along candidate rows, in units of the noise (pure noise < "
            f"{self.noise_floor_:.3g}): " + " ".join(f"{s:.3g}" for s in self.spectrum_[:8])
        )
        lines.append(
            "log marginal likelihood less log N / 2 per fitted coefficient, by k: "
            + ", ".join(f"{k}: {v:.1f}" for k, v in sorted(self.log_marginal_likelihoods_.items()))
        )
        lines += [f"note: {note}" for note in self.identifiability_]
        return "\n".join(lines)
