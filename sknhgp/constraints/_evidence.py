"""What the discovery checks beyond the data's likelihood: rank off the data, and exactness.

Rank. The data visit part of the state space. A row whose rank drops
elsewhere (a wheel's row times cos(theta), zero at theta = pi / 2, or two rows
that become parallel there) passes every check on the data, and the NH GP on
it does not enforce the constraint there. So rank k is checked on the domain
the user works in: the box of the data for every column of X, and the whole
circle for the library's angles (``library.angles``, as
:class:`TrigonometricLibrary` has; a library without it gets the box alone).

Exactness. A constraint is exact: along each of its rows the velocities are
pure noise, so the energies of all its rows agree up to the spread of a
chi^2. A relation of the one observed field (at each q every covector
orthogonal to f(q) annihilates it) holds only approximately, and few samples
or an overestimated noise let it under the floor. Its energy then stands out
against the lowest one: their ratio is F-distributed for exact rows, whatever
the noise estimate.
"""

import numpy as np
from scipy.stats import f as fisher

_POINTS = 2048  # random states of the domain, with the samples
_RANK_MARGIN = 0.1  # k-th singular value, rows in units of their RMS on the data
_EXACT_LEVEL = 0.99  # an exact row's energy ratio stays under this F quantile


def angle_columns(library, width):
    """The columns of X the library reads as angles: ``library.angles``, if any."""
    angles = [int(a) for a in getattr(library, "angles", ())]
    return [a for a in angles if -width <= a < width]


def domain_points(X, library):
    """The samples and ``_POINTS`` random states of the box of the data, the
    library's angles over the whole circle (a fixed seed: the same check on
    every fit)."""
    rng = np.random.default_rng(0)
    points = rng.uniform(X.min(axis=0), X.max(axis=0), (_POINTS, X.shape[1]))
    for a in angle_columns(library, X.shape[1]):
        points[:, a] = rng.uniform(-np.pi, np.pi, _POINTS)
    return np.vstack([X, points])


def _rows_at(rows, theta):
    return np.einsum("rjl,il->irj", np.asarray(rows), theta)


def rank_margin(rows, theta, theta_domain):
    """(worst k-th singular value of A on the domain, where): each row in units of
    its RMS on the data, so 1 for orthonormal rows of constant length and 0
    where the rank drops."""
    rms = np.sqrt(np.mean(np.sum(_rows_at(rows, theta) ** 2, axis=2), axis=0))
    A = _rows_at(rows, theta_domain) / np.maximum(rms, 1e-300)[None, :, None]
    smallest = np.linalg.svd(A, compute_uv=False)[:, -1]
    worst = int(np.argmin(smallest))
    return float(smallest[worst]), worst


def holds_rank(rows, theta, theta_domain):
    return not rows or rank_margin(rows, theta, theta_domain)[0] > _RANK_MARGIN


def effective_samples(row, theta):
    """The chi^2's degrees of freedom of a row's energy: sum_i w_i chi^2_1 with
    weights w_i = ||a(q_i)||^2 has (sum w)^2 / sum w^2 (N for a row of constant
    length)."""
    w = np.sum(_rows_at([row], theta)[:, 0] ** 2, axis=1)
    return float(np.sum(w) ** 2 / max(np.sum(w**2), 1e-300))


def inexact(row, energy, lowest, theta):
    """F = energy / lowest, and whether it is above what exact rows give (the
    ``_EXACT_LEVEL`` quantile of F on their degrees of freedom)."""
    (low_energy, low_row) = lowest
    ratio = energy / max(low_energy, 1e-300)
    dof = effective_samples(row, theta), effective_samples(low_row, theta)
    return ratio, ratio > fisher.ppf(_EXACT_LEVEL, *dof)


def keeping_rank(scored, vectors, theta, theta_domain, close):
    """``scored`` (score, subset), best first, with the first subset within
    ``close`` of the best score that keeps rank k on the domain moved to the
    front; unchanged if none does (the data cannot tell the sets apart, the
    domain can)."""
    for position, (value, subset) in enumerate(scored):
        if value < scored[0][0] - close:
            break
        if holds_rank([vectors[j] for j in subset], theta, theta_domain):
            return [scored[position], *scored[:position], *scored[position + 1 :]]
    return scored


def rank_drop(rows, theta, theta_domain, domain, coordinates):
    """What to say if the rows lose rank k somewhere on the domain (a point of
    ``domain``, its columns named ``coordinates``), else None."""
    if not rows:
        return None
    margin, worst = rank_margin(rows, theta, theta_domain)
    if margin > _RANK_MARGIN:
        return None
    where = ", ".join(f"{name}={value:.3g}" for name, value in zip(coordinates, domain[worst]))
    return (
        f"the discovered rows lose rank {len(rows)} off the data, at {where} (their "
        f"k-th singular value (k = {len(rows)}), in units of their RMS on the data, is "
        f"{margin:.2g}): there the NH GP on them does not enforce the constraint, and no "
        "set of candidate rows as likely keeps the rank on the domain (the box of the "
        "data, the library's angles on the whole circle). Raise max_terms, or work "
        "only where the data went"
    )
