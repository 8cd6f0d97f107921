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

from numbers import Integral, Real
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.exceptions import NotFittedError
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.utils.validation import validate_data

from .._core._callables import _call
from .._core._commit import all_or_nothing
from .._core._parameters import store_parameters
from .._core._sklearn_compat import Interval
from .._core._typing import Array, ArrayLike
from .._core._warn import captured, warn
from .._geometry._parametric import LiveConstraint
from .._gp._exact import NonholonomicGPRegressor
from ._data_checks import warn_quiet_rows, without_repeats
from ._discovered import DiscoveredBasis, DiscoveredConstraint
from ._evidence import domain_points, rank_drop
from ._formatting import _format_vector
from ._library import TrigonometricLibrary, library_terms
from ._search import _basis, check_supports, relations
from ._selection import _clear_k, beam_search, by_size, close_sets, likelihood_at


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
        sets, in the units of y; None is ``C * RBF(ARD) + WhiteKernel`` with
        its signal and noise variances (and their bounds) scaled by y's mean
        square, so that the result does not depend on y's unit (the GPs'
        jitter ``alpha``, 1e-10 of y's mean square, follows it with any kernel).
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
        store_parameters(self, locals())

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.target_tags.required = True
        tags.target_tags.multi_output = True
        tags.target_tags.single_output = False  # velocities of n >= 2 coordinates
        return tags

    # ------------------------------------------------------------------ fit
    def fit(self, X: ArrayLike, y: ArrayLike) -> "ConstraintDiscovery":
        """Discover the constraints that states X and velocities y obey.

        The fit is all-or-nothing: if it raises, the estimator is left exactly
        as it was before the call.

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
        return all_or_nothing(self, self._fit, X, y)

    def _fit(self, X, y):
        """Everything a fit sets, as a dict of attributes; ``self`` is not changed
        (but for validate_data's n_features_in_, restored by fit on failure)."""
        X, y = self._validated(X, y)
        notes: list[str] = []
        X, y = without_repeats(X, y, notes)
        terms = library_terms(self._library(), X, y.shape[1], self._coordinates, notes)
        self._check_size(len(y), *terms.shape)
        base, sigma, quiet = self._noise_model(X, y, terms, notes)
        spectrum, edge, candidates = relations(
            y, terms.theta, sigma, terms.degree, self.max_terms, self.max_candidates, notes
        )
        domain = domain_points(X, terms.library)
        theta_domain = _call(terms.library, "library", domain)[:, terms.columns]
        rows, lml = self._select(X, y, base, candidates, terms, theta_domain, notes)
        where = self._coordinates(X.shape[1])
        rank_note = rank_drop(rows, terms.theta, theta_domain, domain, where)
        if rank_note:  # the NH GP would not enforce the rows there: warned, not only noted
            notes.append(rank_note)
            warn(rank_note)
        coefficients = np.array(rows).reshape(len(rows), *terms.shape)  # (k, n, L')
        warn_quiet_rows(coefficients, quiet, y, sigma, terms.velocity_names)
        equations = [terms.equation(row) for row in coefficients]
        fitted = {
            "coefficients_": coefficients,
            "equations_": equations,
            "constraint_": terms.discovered(DiscoveredConstraint, coefficients, equations),
            "n_constraints_": len(rows),
            "library_names_": terms.names,
            "spectrum_": spectrum,
            "noise_floor_": edge,
            "noise_": sigma,
            "candidates_": [
                (terms.equation(v.reshape(terms.shape)), float(energy))
                for v, energy, _ in candidates
            ],
            "log_marginal_likelihoods_": lml,
        }
        fitted.update(self._basis_of(coefficients, terms, notes))
        return {**fitted, "identifiability_": notes}

    def _validated(self, X, y):
        """X and y as validate_data gives them (which sets n_features_in_), y of
        n >= 2 velocities of the first columns of X, and the coordinates' names."""
        self._validate_params()
        X, y = validate_data(self, X, y, multi_output=True, y_numeric=True, dtype=np.float64)
        if y.ndim != 2 or y.shape[1] < 2:
            raise ValueError(
                f"y must hold velocities of shape (n_samples, n) with n >= 2; got shape {y.shape}"
            )
        n = y.shape[1]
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
        return X, y

    def _check_size(self, N, n, L):
        """The errors of a problem that is not one (k = n) or too large for the
        data (N < 2 n L) or for the support search."""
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
        check_supports(n * L, self.max_terms)

    def _noise_model(self, X, y, terms, notes):
        """(base GP, sigma, quiet): the unconstrained GP on the data, the noise (given
        or its estimate) and the velocity components within it (noted)."""
        base = self._base_gp(X, y)
        sigma = float(self.noise) if self.noise is not None else np.sqrt(base.noise_variance_)
        if not sigma > 0:
            raise ValueError(
                "the estimated noise is 0: the velocities are interpolated exactly; give the "
                "noise level with noise="
            )
        quiet = np.flatnonzero(np.sqrt(np.mean(y**2, axis=0)) < 2 * sigma)
        for j in quiet:
            notes.append(
                f"{terms.velocity_names[j]} stays within the noise (RMS below 2 sigma): "
                "relations involving it cannot be told from its not being excited"
            )
        return base, sigma, quiet

    def _basis_of(self, coefficients, terms, notes):
        """``basis_`` and ``basis_equations_`` of the rows; None (noted) if the library has none."""
        vectors = _basis(coefficients, terms.theta, self.max_terms, terms.degree)
        if vectors is None:
            notes.append(
                f"the library has no basis of D_q (n - k vector fields of at most "
                f"max_terms={self.max_terms} terms that the rows annihilate, of full rank at "
                "every sample): AdaptedCoordinatesGPRegressor needs one given"
            )
            return {"basis_": None, "basis_equations_": []}
        equations = [_format_vector(v, terms.names) for v in vectors]
        return {
            "basis_equations_": equations,
            "basis_": terms.discovered(DiscoveredBasis, vectors, equations),
        }

    def _library(self):
        return self.library if self.library is not None else TrigonometricLibrary()

    def _coordinates(self, count):
        if self.coordinates is not None:
            return list(self.coordinates)
        return [f"q{i}" for i in range(count)]

    def _kernel(self, d, y):
        """The given kernel, or the default one in the units of y: its signal and
        noise start and bounds scale with y's mean square, so that the result
        does not depend on y's unit (m/s or cm/s)."""
        if self.kernel is not None:
            return self.kernel
        v = float(np.mean(y**2)) or 1.0
        signal = C(v, (1e-5 * v, 1e5 * v))
        return signal * RBF(np.ones(d), (1e-2, 1e3)) + WhiteKernel(1e-3 * v, (1e-8 * v, 1e1 * v))

    def _gp(self, kernel, constraint, alpha, optimizer="fmin_l_bfgs_b"):
        # no centring nor scaling: likelihoods under different constraints compare
        return NonholonomicGPRegressor(
            kernel, constraint=constraint, alpha=alpha, normalize_y=False, optimizer=optimizer
        )

    def _base_gp(self, X, y):
        # scikit-learn's jitter 1e-10 in the units of y: a fixed 1e-10 is the noise
        # itself for velocities of 1e-4 (it hid the unicycle's constraint there)
        alpha = 1e-10 * (float(np.mean(y**2)) or 1.0)
        with captured("ignore"):
            return self._gp(self._kernel(X.shape[1], y), None, alpha).fit(X, y)

    def _select(self, X, y, base, candidates, terms, theta_domain, notes):
        """The set of candidate rows (and k) of largest NH GP marginal likelihood,
        less log N / 2 per fitted coefficient of the rows (BIC).

        Sets are grown by a beam search (:func:`beam_search`), scored at the base
        GP's hyperparameters (one Cholesky); the best of each size is refitted
        with its own, and k is the size of largest score, if its evidence is
        clear (:func:`_clear_k`).
        """
        N, n = y.shape
        fixed = base.kernel_
        vectors = [v.reshape(n, -1) for v, _, _ in candidates]
        # BIC: log N / 2 per fitted coefficient of the rows
        cost = [0.5 * np.log(N) * free for _, _, free in candidates]
        score = likelihood_at(fixed, base.alpha, X, y, terms.constraint)
        largest = min(n - 1, len(vectors)) if self.n_constraints is None else self.n_constraints
        if largest > len(vectors):
            raise ValueError(
                f"n_constraints={largest}, but only {len(vectors)} candidate relations reach "
                "the noise floor"
            )

        def refitted(rows):
            gp = self._gp(fixed, terms.constraint(rows), base.alpha).fit(X, y)
            return float(gp.log_marginal_likelihood_value_)

        with captured("ignore"):
            best, lml = beam_search(
                vectors, cost, largest, score, refitted, terms.theta, theta_domain
            )
        lml = by_size(best, lml, float(base.log_marginal_likelihood_value_), self.n_constraints)
        k = max(lml, key=lml.get)
        if self.n_constraints is None:
            k = _clear_k(
                k, lml, best, candidates, terms.theta, notes, terms.velocity_names, terms.names
            )
        notes.extend(close_sets(best[k], vectors, terms.equation))
        return [vectors[i] for i in best[k][0][1]], lml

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
        names = getattr(self, "feature_names_in_", None)
        columns = getattr(X, "columns", None)
        if names is not None and columns is not None and list(columns) != list(names):
            raise ValueError(
                f"X has the columns {list(columns)}, but the discovery was fitted on "
                f"{list(names)}: give them in that order"
            )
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
