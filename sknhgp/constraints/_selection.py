"""The choice of the rows and of k by the NH GP's marginal likelihood (less BIC's cost)."""

import numpy as np

from ._evidence import inexact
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
