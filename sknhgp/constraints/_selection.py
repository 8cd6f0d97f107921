"""The choice of the rows and of k by the NH GP's marginal likelihood (less BIC's cost).

Sets of candidate rows are grown by a beam search (:func:`beam_search`) and
scored by the likelihood at fixed hyperparameters (:func:`likelihood_at`); a
larger k is kept only on clear evidence (:func:`_clear_k`), and the sets the
data cannot tell from the chosen one are noted (:func:`close_sets`).
"""

import numpy as np

from .._geometry._frames import frames_at
from .._linalg._likelihood import exact_likelihood
from .._linalg._noise import signal_kernel, white_noise
from ._evidence import inexact, keeping_rank
from ._formatting import _format

_BEAM = 5  # sets of each size extended to the next
_CLOSE = 2.0  # log likelihoods closer than this: the data cannot tell the sets apart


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


def likelihood_at(kernel, alpha, X, y, constraint):
    """score(rows): the NH GP's log marginal likelihood under ``constraint(rows)``
    at the fixed hyperparameters ``kernel``, as the estimator's fit computes it
    (no centring, its ``alpha``), from one kernel matrix for every set; -inf
    where the factorisation fails."""
    n = y.shape[1]
    K = signal_kernel(kernel, X)[0]
    noise = np.full(len(y), white_noise(kernel)[0] + alpha)

    def score(rows):
        frames = frames_at(X, n, constraint(rows), None)[0]
        energy = frames.off_distribution_energy(y)
        try:
            return exact_likelihood([(frames, K)], noise, frames.reduce(y), energy).log_likelihood
        except np.linalg.LinAlgError:
            return -np.inf

    return score


def _extensions(beam, count, k):
    """The distinct sets of k of ``count`` candidates that add one to a set of the beam."""
    seen = set()
    for previous in beam:
        for i in range(count):
            subset = tuple(sorted({*previous, i}))
            if len(subset) == k and subset not in seen:
                seen.add(subset)
                yield subset


def beam_search(vectors, cost, largest, score, refitted, theta, theta_domain):
    """(best, lml) for each k up to ``largest``: the sets of k rows, (score, subset)
    best first, and the ``refitted`` log marginal likelihood of the first, each
    less the ``cost`` of its rows.

    The best ``_BEAM`` sets of k - 1 rows are each extended by every
    candidate, keeping those of pointwise rank k, scored by ``score`` (the
    likelihood at fixed hyperparameters, less the cost); among the sets within
    ``_CLOSE`` of the best, one that keeps rank k on the domain comes first
    (:func:`~._evidence.keeping_rank`). The search stops at a k with no set.
    """
    beam, best, lml = [()], {}, {}
    for k in range(1, largest + 1):
        scored = []
        for subset in _extensions(beam, len(vectors), k):
            rows = [vectors[j] for j in subset]
            if _pointwise_rank(rows, theta) == k:
                scored.append((score(rows) - sum(cost[j] for j in subset), subset))
        if not scored:
            break
        scored.sort(reverse=True)
        beam = [s for _, s in scored[:_BEAM]]
        best[k] = keeping_rank(scored, vectors, theta, theta_domain, _CLOSE)
        chosen = best[k][0][1]
        lml[k] = refitted([vectors[j] for j in chosen]) - sum(cost[j] for j in chosen)
    return best, lml


def close_sets(scored, vectors, equation):
    """Notes on the (at most 3) other sets of rows within ``_CLOSE`` of the first."""
    close = [s for value, s in scored[1:] if value > scored[0][0] - _CLOSE]
    return [
        "another set of rows is nearly as likely (log marginal likelihood less "
        f"log N / 2 per fitted coefficient within 2, at the base hyperparameters): "
        f"{[equation(vectors[i]) for i in subset]}"
        for subset in close[:3]
    ]


def by_size(best, lml, unconstrained, n_constraints):
    """The log marginal likelihoods by k: of every size tried, with k = 0 the
    ``unconstrained`` one (added to ``best``), or of ``n_constraints`` alone."""
    if n_constraints is None:
        best[0], lml[0] = [(0.0, ())], unconstrained
    elif n_constraints == 0:
        best[0], lml = [(0.0, ())], {0: unconstrained}
    else:
        lml = {k: v for k, v in lml.items() if k == n_constraints}
    if not lml:
        raise ValueError(
            f"no set of {n_constraints} candidate relations has pointwise rank {n_constraints}"
        )
    return {size: float(value) for size, value in sorted(lml.items())}
