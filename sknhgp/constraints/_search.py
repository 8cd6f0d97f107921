"""The support search: the relations with the fewest terms under a threshold of energy.

A relation is a vector v over n L terms theta_l(q) q'_j of least energy
v^T G v / v^T F v on its support. Every support of up to ``max_terms`` terms
is tried, smallest first, as batches of small generalised eigenproblems
(:func:`_sparsest`); the discovery runs it on the data for the rows
(:func:`_unit_coefficients` then fixes the coefficients the data cannot tell
from +-1), and on the rows for a basis of D_q (:func:`_basis`).
"""

from itertools import combinations, islice
from math import comb

import numpy as np
from scipy.linalg import eigh
from scipy.optimize import minimize

_MAX_SUPPORTS = 5_000_000  # about a minute of small eigenproblems
_MAX_BASIS_CANDIDATES = 500  # the sparsest null vectors a basis is chosen from


def check_supports(p, max_terms):
    """Refuse a search over more than ``_MAX_SUPPORTS`` supports of up to
    ``max_terms`` of p terms."""
    count = sum(comb(p, s) for s in range(1, max_terms + 1))
    if count > _MAX_SUPPORTS:
        raise ValueError(
            f"max_terms={max_terms} over n L = {p} terms is {count:.3g} supports "
            f"to try (at most {_MAX_SUPPORTS:.0e}); lower max_terms or use a smaller library"
        )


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


def relations(y, theta, sigma, degree, max_terms, max_candidates, notes):
    """(spectrum, edge, candidates) of the velocities y on the library's values
    theta: the generalised eigenvalues of (D^T D, sigma^2 I (x) Theta^T Theta),
    the energies along the rows in units of the noise; the pure-noise band's
    edge; and the sparsest relations under it (:func:`_candidates`), noted in
    ``notes`` where there are none."""
    N, n, L = len(y), y.shape[1], theta.shape[1]
    D = (y[:, :, None] * theta[:, None, :]).reshape(N, n * L)
    floor = sigma**2 * np.kron(np.eye(n), theta.T @ theta)
    spectrum = eigh(D.T @ D, floor, eigvals_only=True)
    edge = (1 + np.sqrt(n * L / N)) ** 2
    candidates = _candidates(D, floor, edge, degree, max_terms, max_candidates)
    if not candidates and spectrum[0] < edge:
        notes.append(
            f"no relation of at most max_terms={max_terms} terms reaches the noise "
            f"floor, but one with more does (the smallest energy along a row is "
            f"{spectrum[0]:.3g} times the noise's, under {edge:.3g}): raise max_terms"
        )
    elif not candidates:
        notes.append(
            f"no relation reaches the noise floor: the smallest energy along a row is "
            f"{spectrum[0]:.3g} times the noise's (pure noise stays below {edge:.3g}); if a "
            "constraint is expected, the library cannot represent it"
        )
    return spectrum, edge, candidates


def _candidates(D, floor, edge, degree, max_terms, max_candidates):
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
    found = _sparsest(gram, floor, active, max_terms, edge)
    # fewest terms, then the lowest degrees (a constraint rather than its
    # product with a library function, which vanishes where that does)
    found.sort(key=lambda f: (np.count_nonzero(f[0]), degree[f[0] != 0].sum(), f[1]))
    return [_unit_coefficients(v, gram, floor, len(D)) for v, _ in found[:max_candidates]]
