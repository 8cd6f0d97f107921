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
from math import comb
from numbers import Integral, Real
from typing import Any

import numpy as np
from scipy.linalg import eigh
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
from .._geometry._parametric import LiveConstraint
from .._gp._exact import NonholonomicGPRegressor
from .._linalg._likelihood import exact_likelihood
from .._linalg._noise import signal_kernel, white_noise
from ._discovered import DiscoveredBasis, DiscoveredConstraint
from ._evidence import _RANK_MARGIN, domain_points, keeping_rank, rank_margin
from ._formatting import _format, _format_vector
from ._library import _DEPENDENT, TrigonometricLibrary, _degrees, _names, independent_columns
from ._search import _MAX_SUPPORTS, _basis, _sparsest, _unit_coefficients
from ._selection import _BEAM, _CLOSE, _clear_k, _pointwise_rank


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
        columns = independent_columns(theta, _degrees(library, theta.shape[1]))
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
