"""The bound's sums for terms of one output each, W_r = s_r^2 e_a e_a^T
(``"independent"``): a pair of terms (r, s) sees one entry of P_i, P_i[a_r, a_s].

g = sum_r s_r e_{a_r} h_r with scalar h_r, so the whitened Sigma of h has the
blocks s_r s_s G_rs + I, G_rs = sum_i D_i P_i[a_r, a_s] a^r_i a^s_i^T, whose
sums do not depend on the scales s_r: R M_u square in place of the general
sums' (R M_u n)^2 (:class:`~._sigma.BoundSums`), and one product per pair of
terms in place of one per pair and function of P's entries.
"""

from dataclasses import dataclass, fields

import numpy as np
from scipy.linalg import cholesky, solve_triangular

from ._sigma import (
    BoundSums,
    TermLayout,
    WhitenedSolution,
    _sigma_adjoint,
    axes_of,
    solved,
    whitened_solution,
)


def axis_mix(pairs, axes):
    """(R, R, r): P_i[a_r, a_s] = axis_mix[r, s] @ functions[:, i] (the pairs' mix)."""
    first, second, mix = pairs
    index = {(int(a), int(b)): k for k, (a, b) in enumerate(zip(first, second))}
    alphas = [a for a, _ in axes]
    return np.array([[mix[index[min(a, b), max(a, b)]] for b in alphas] for a in alphas])


def axis_grams(Kw, entries, half=None):
    """G, (R M_u, R M_u): its (r, s) block sum_i entries[r, s, i] a^r_i a^s_i^T, with
    ``entries`` D_i P_i[a_r, a_s] and a^r_i the columns of term r's rows of ``Kw``.

    A diagonal block is a symmetric product where its weights keep one sign
    (``half``: scratch of one term's rows); the blocks right of it are one
    product with the terms' rows weighted and stacked."""
    n_terms = len(entries)
    n_u = len(Kw) // n_terms
    scratch = None if half is None else half[:n_u]
    G = np.empty((len(Kw), len(Kw)))
    for r in range(n_terms):
        rows = slice(r * n_u, (r + 1) * n_u)
        weights = entries[r, r]
        if np.all(weights >= 0) or np.all(weights <= 0):
            half = np.multiply(Kw[rows], np.sqrt(np.abs(weights)), out=scratch)
            G[rows, rows] = half @ half.T if weights.sum() >= 0 else -(half @ half.T)
        else:
            G[rows, rows] = (Kw[rows] * weights) @ Kw[rows].T
        right = slice((r + 1) * n_u, None)
        if r + 1 < n_terms:
            stacked = Kw[right].reshape(n_terms - r - 1, n_u, -1) * entries[r, r + 1 :, None, :]
            G[rows, right] = Kw[rows] @ stacked.reshape(-1, Kw.shape[1]).T
            G[right, rows] = G[rows, right].T
    return G


@dataclass(frozen=True)
class AxisSums:
    """:class:`~._sigma.BoundSums` for terms of one output each: ``a + b`` is the
    sums of both rows."""

    sigma: np.ndarray  # G: sum_i D_i P_i[a_r, a_s] a^r_i a^s_i^T, (R M_u, R M_u)
    c_w: np.ndarray  # sum_i D_i a_i v_i^T, (R M_u, n)
    traces: np.ndarray  # sum_i D_i P_i[a_r, a_r] (k_r(q_i, q_i) - |a^r_i|^2), (R,)
    data: float
    log_noise: float
    n_reduced: float
    off_value: float
    off_distribution: np.ndarray

    @classmethod
    def of(cls, sums, pairs, axes):
        """The :class:`AxisSums` of a pass's ``sums`` (of rows whose pairs are ``pairs``)."""
        diagonal = np.einsum("rrf->rf", axis_mix(pairs, axes))  # P_i[a_r, a_r]'s mix
        G = sums["parts"]
        n_u = len(G) // len(axes)
        blocks = np.einsum("rprp->r", G.reshape(len(axes), n_u, len(axes), n_u))
        return cls(
            G,
            sums["c_w"],
            np.sum(diagonal * sums["prior_functions"], axis=1) - blocks,
            *(float(sums[key]) for key in ("data", "log_noise", "n_reduced", "off_value")),
            np.asarray(sums["off_distribution"]),
        )

    def __add__(self, other):
        return AxisSums(*(getattr(self, f.name) + getattr(other, f.name) for f in fields(self)))


def _scales(axes, n_u):
    """(s_r repeated over the M_u inducing values of each term, the c_w entries of h)."""
    s = np.repeat([scale for _, scale in axes], n_u)
    columns = np.repeat([axis for axis, _ in axes], n_u)
    return s, columns


def solved_axes(sums, factors):
    """The :class:`~._sigma.WhitenedSolution` of :class:`AxisSums`: Sigma_w =
    diag(s) G diag(s) + I, c_w's entries s_r (c_w)[:, a_r], the trace sum_r s_r^2 T_r."""
    axes = axes_of(factors)
    layout = TermLayout.of(sums.c_w, factors)
    s, columns = _scales(axes, layout.n_u)
    sigma_w = s[:, None] * sums.sigma * s[None, :] + np.eye(len(s))
    c_h = s * sums.c_w[np.arange(len(s)), columns]
    trace = float(sum(scale**2 * T for (_, scale), T in zip(axes, sums.traces)))
    L_w = cholesky(sigma_w, lower=True, check_finite=False)
    whitened = solve_triangular(L_w, c_h, lower=True, check_finite=False)
    beta_w = solve_triangular(L_w, whitened, lower=True, trans="T", check_finite=False)
    return WhitenedSolution(L_w, whitened, beta_w, sums, trace, layout)


@dataclass(frozen=True)
class AxisAdjoint:
    """The bound's adjoint for the gradient's pass (see :func:`~._bound.gradient_statistics`)
    with terms of one output each: adj_Kw of term r's rows at column i is
    D_i (sum_s P_i[a_r, a_s] combination[r, s] a^s_i + beta_w v_i)."""

    at: object  # the Whitening
    combination: np.ndarray  # 2 s_r s_s W_rs + s_r^2 I on the diagonal blocks, (R M_u, R M_u)
    beta_w: np.ndarray  # the adjoint of c_w in g's coordinates, (R M_u, n)
    mix: np.ndarray  # axis_mix of the rows, (R, R, r)
    inducing: bool  # also d bound / d Z
    trace_weights: np.ndarray  # tr(W_r P_i) = trace_weights[r] @ functions[:, i], (R, r)
    H = None  # sum_i adj_Kw[:, i] a_i^T's diagonal blocks come from the gradient's pass


def _axis_adjoint(at, solution, sums, pairs, inducing):
    """(d bound / d L_r of every term, the :class:`AxisAdjoint`), from Sigma_w's
    adjoint W: Sigma_w[r, s] = s_r s_s G_rs moves with s_r by 2 sum_s W_rs G_rs s_s."""
    axes, n_u = at.axes, len(at.Z)
    n_terms, n = len(axes), sums.c_w.shape[1]
    W = _sigma_adjoint(solution.L_w, solution.beta_w)
    s_flat, columns = _scales(axes, n_u)
    s = np.array([scale for _, scale in axes])
    blocks = (n_terms, n_u, n_terms, n_u)
    inner = np.einsum("rpsq,rpsq->rs", W.reshape(blocks), sums.sigma.reshape(blocks))
    beta_h = solution.beta_w
    c_h = sums.c_w[np.arange(len(s_flat)), columns]
    ds = 2.0 * inner @ s + (beta_h * c_h).reshape(n_terms, n_u).sum(axis=1) - sums.traces * s
    gradients = []
    for (axis, _), d in zip(axes, ds):
        dL = np.zeros((n, 1))
        dL[axis, 0] = d
        gradients.append(dL)
    combination = 2.0 * s_flat[:, None] * W * s_flat[None, :]
    combination[np.diag_indices_from(combination)] += s_flat**2  # the trace term
    beta_g = np.zeros((len(s_flat), n))
    beta_g[np.arange(len(s_flat)), columns] = s_flat * beta_h
    mix = axis_mix(pairs, axes)
    trace_weights = s[:, None] ** 2 * np.einsum("rrf->rf", mix)
    return gradients, AxisAdjoint(at, combination, beta_g, mix, inducing, trace_weights)


def axis_whitened_adjoint(adjoint, Kw, rows, D, arena):
    """adj_Kw (see :class:`AxisAdjoint`), a_i^T (beta_w v_i + W'(i) a_i) of every
    column, as :func:`~._bound._whitened_adjoint` returns them, and H's
    diagonal blocks, sum_i adj_Kw[r][:, i] a^r_i^T (R, M_u, M_u)."""
    n_terms = len(adjoint.mix)
    n_u, width = Kw.shape[0] // n_terms, Kw.shape[1]
    entries = (adjoint.mix @ rows.functions) * D  # D_i P_i[a_r, a_s], (R, R, B)
    adj = arena("adj_Kw", Kw.shape)
    stacked = arena("stacked", Kw.shape)
    terms = Kw.reshape(n_terms, n_u, width)
    for r in range(n_terms):
        np.multiply(terms, entries[r][:, None, :], out=stacked.reshape(terms.shape))
        np.matmul(
            adjoint.combination[r * n_u : (r + 1) * n_u], stacked, out=adj[r * n_u : (r + 1) * n_u]
        )
    adj += adjoint.beta_w @ (D[:, None] * rows.V).T
    dotted = np.einsum("pi,pi->i", Kw, adj)
    projected = np.einsum("ji,ij->i", adjoint.beta_w.T @ Kw, rows.V)
    H = np.matmul(adj.reshape(terms.shape), terms.transpose(0, 2, 1))  # R products, BLAS
    return adj, 0.5 * (dotted / D + projected), H


def bound_sums(sums, pairs, at):
    """The rows' sums of a pass as :class:`AxisSums` or :class:`~._sigma.BoundSums`."""
    return BoundSums.of(sums, pairs) if at.axes is None else AxisSums.of(sums, pairs, at.axes)


def solve(sums, factors):
    """The :class:`~._sigma.WhitenedSolution` of either kind of sums."""
    return solved_axes(sums, factors) if isinstance(sums, AxisSums) else solved(sums, factors)


def whitened_solution_of(sums, at, pairs, inducing=None):
    """:func:`~._sigma.whitened_solution` for either kind of terms."""
    if at.axes is None:
        return whitened_solution(sums, at, pairs, inducing)
    axis_sums = AxisSums.of(sums, pairs, at.axes)
    result = solved_axes(axis_sums, at.factors)
    if inducing is not None:
        result.factor_gradients, result.adjoint = _axis_adjoint(
            at, result, axis_sums, pairs, inducing
        )
    return result
