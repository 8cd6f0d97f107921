"""Sigma_w: the bound's sums over the rows assembled, factored and solved, and the
bound's adjoints of them that the gradient's pass reads.

The rows' sums are those of g; with output covariances W_r = L_r L_r^T
(g = sum_r L_r h_r) Sigma_w, c_w and the trace term are those of h, by a
congruence of the sums' blocks (:func:`solved`): no L_r ever enters a pass
over the rows.
"""

from dataclasses import dataclass, fields
from functools import cached_property

import numpy as np
from scipy.linalg import cholesky, solve_triangular

from ..._linalg._cross_gradient import diag_kernel_gradient
from ..._linalg._gram import DenseGram


@dataclass(frozen=True)
class Whitening:
    """What every block needs at one theta: the terms' kernels, Z, L_uu^{-1} of
    each term and the noise.

    With several terms, g = sum_r L_r h_r with independent h_r ~ GP(0, k_r I),
    the inducing variables are every h_r(Z): K_uu is block diagonal, and a block
    of rows' cross kernel is the terms' k_r(Z, X) stacked, (R M_u, B), whitened
    term by term. The rows' sums are then those of one term with R M_u inducing
    features (:attr:`n_stacked`), and each L_r enters by a congruence of their
    blocks (:func:`solved`).
    """

    kernels: tuple  # k_r of every term; the first carries the noise (its WhiteKernel)
    Z: np.ndarray
    L_invs: tuple  # L_uu^{-1} of every term's K_uu = k_r(Z, Z) (+ jitter)
    noise_var: float
    noise_grad: np.ndarray  # in the first kernel's theta
    factors: tuple  # L_r of every term's W_r = L_r L_r^T (None: W_r = I)

    @property
    def kernel(self):
        """The first term's kernel: it carries the observation noise."""
        return self.kernels[0]

    @property
    def n_stacked(self):
        """Rows of the stacked cross kernel: R M_u."""
        return len(self.kernels) * len(self.Z)

    def term_rows(self):
        """The slice of every term's rows in the stacked cross kernel."""
        return term_slices(len(self.Z), len(self.kernels))

    @cached_property
    def axes(self):
        """(a_r, s_r) of every term when each W_r = s_r^2 e_a e_a^T (``"independent"``'s
        terms; see :mod:`._axes`), else None."""
        return axes_of(self.factors)

    @cached_property
    def stationary_diags(self):
        """(k_r(x, x), its gradient in theta_r) of one point, shapes (1,) and (1, p_r),
        per term: the same at every x for a stationary kernel, None for any other."""
        return tuple(
            diag_kernel_gradient(kernel, self.Z[:1]) if kernel.is_stationary() else None
            for kernel in self.kernels
        )


def term_slices(n_u, n_terms):
    """The rows of each of ``n_terms`` terms of ``n_u`` stacked rows each."""
    return [slice(r * n_u, (r + 1) * n_u) for r in range(n_terms)]


def axes_of(factors):
    """(axis, scale) of every factor L_r = s_r e_a (one nonzero entry) of two or
    more terms, else None: the sums of :mod:`._axes` then apply."""
    if len(factors) < 2:
        return None
    axes = []
    for L in factors:
        if L is None or L.shape[1] != 1 or np.count_nonzero(L) != 1:
            return None
        axis = int(np.flatnonzero(L[:, 0])[0])
        axes.append((axis, float(L[axis, 0])))
    return tuple(axes)


class TermLayout:
    """Where each term sits in g's stacked coordinates, (R M_u) x n (the rows'
    sums), and in h's, M_u rho_r entries for term r (rho_r columns of L_r),
    after one another."""

    def __init__(self, n_u, n, factors):
        self.n_u, self.n, self.factors = n_u, n, factors
        self.identity = all(L is None for L in factors)  # every W_r = I: h is g
        self.matrices = [np.eye(n) if L is None else L for L in factors]
        ends = np.cumsum([0] + [n_u * L.shape[1] for L in self.matrices])
        self.h = [slice(int(a), int(b)) for a, b in zip(ends[:-1], ends[1:])]
        self.g = term_slices(n_u, len(factors))

    @classmethod
    def of(cls, c_w, factors):
        """The layout of sums whose c_w is (R M_u, n)."""
        return cls(c_w.shape[0] // len(factors), c_w.shape[1], factors)

    def blocks(self):
        """(r, s, F_r, F_s) of every pair of terms, F the factor (I for W = I)."""
        for r, F_r in enumerate(self.matrices):
            for s, F_s in enumerate(self.matrices):
                yield r, s, F_r, F_s

    def split(self, h):
        """h's coordinates (flat) as one (M_u, rho_r) array per term."""
        return [h[rows].reshape(self.n_u, -1) for rows in self.h]


@dataclass(frozen=True)
class Adjoint:
    """What every block needs for the gradient: the bound's adjoint of the whitened
    Sigma, in the forms that take one product per block (see :func:`~._bound.gradient_statistics`)."""

    at: Whitening
    combination: np.ndarray  # [W'_1 ... W'_r beta_w], (M_u, r M_u + n)
    beta_w: np.ndarray  # the adjoint of c_w: Sigma_w^{-1} c_w (L^T from h's coordinates), (M_u, n)
    H: np.ndarray  # sum_i adj_Kw[:, i] a_i^T, (R M_u, R M_u), from the first pass's sums
    inducing: bool  # also d bound / d Z
    trace_weights: np.ndarray  # tr(W_r P_i) = trace_weights[r] @ functions[:, i], (R, r)


@dataclass(frozen=True)
class BoundSums:
    """The sums over training rows the bound is made of, at one theta and Z, in a
    form that any rows add to: Sigma_w's part of the rows itself, where a pass
    sums its parts in the functions of the rows' P (whose mix is of the rows at
    hand, see :func:`~._rows._pair_weights`). ``a + b`` is the sums of both rows."""

    sigma: np.ndarray  # sum_i D_i (a_i a_i^T) (x) P_i, (R M_u n, R M_u n): Sigma_w - I
    c_w: np.ndarray  # sum_i D_i a_i v_i^T, (R M_u, n)
    # sum_i D_i P_i (k_r(q_i, q_i) - |a^r_i|^2) of every term, (R, n, n): trace sum_r tr(W_r it)
    trace_matrix: np.ndarray
    data: float  # sum_i D_i |z_i|^2
    log_noise: float  # sum_i m_i log s_i^2
    n_reduced: float  # sum_i m_i
    off_value: float  # the off-distribution term
    off_distribution: np.ndarray  # (statistic, dof) of check_off_distribution

    @classmethod
    def of(cls, sums, pairs):
        """The :class:`BoundSums` of a pass's ``sums`` (:func:`~._bound.bound_statistics`)."""
        first, second, mix = pairs
        n_u, n = sums["c_w"].shape  # R M_u stacked rows
        priors = sums["prior_functions"]  # (R, r)
        terms = np.einsum("kr,rpq->kpq", mix, sums["parts"])  # sum_i D_i a_i a_i^T P_i[a, b]
        diagonal = first == second
        # sum_i D_i (k_t(q_i, q_i) - |a^t_i|^2) P_i[a, b] per term t, |a^t_i|^2 the
        # trace of the term's block of a pair's term
        trace_matrix = np.zeros((len(priors), n, n))
        block = n_u // len(priors)
        for t, prior in enumerate(priors):
            rows = slice(t * block, (t + 1) * block)
            pair_traces = mix @ prior - np.trace(terms[:, rows, rows], axis1=1, axis2=2)
            trace_matrix[t, first, second] = trace_matrix[t, second, first] = pair_traces
        sigma = np.zeros((n_u, n, n_u, n))
        off = ~diagonal
        sigma[:, first, :, second] += terms
        sigma[:, second[off], :, first[off]] += terms[off]
        return cls(
            sigma.reshape(n_u * n, n_u * n),
            sums["c_w"],
            trace_matrix,
            *(float(sums[key]) for key in ("data", "log_noise", "n_reduced", "off_value")),
            np.asarray(sums["off_distribution"]),
        )

    def __add__(self, other):
        return BoundSums(*(getattr(self, f.name) + getattr(other, f.name) for f in fields(self)))


@dataclass
class WhitenedSolution:
    """Sigma_w factored, and what the bound and its gradient take from it.

    With output covariances W_r = L_r L_r^T (g = sum_r L_r h_r) Sigma_w, c_w
    and the trace are those of h: blocks F_r^T S_rs F_s (F_r = L_r, or I for
    W_r = I, acting on each inducing point's n outputs) + I, c_w F_r and
    sum_r tr(F_r^T T_r F_r), of size sum_r M_u rho_r (see :class:`TermLayout`).
    """

    L_w: np.ndarray  # Cholesky of Sigma_w, sum_r M_u rho_r square
    whitened: np.ndarray  # L_w^{-1} c_w
    beta_w: np.ndarray  # Sigma_w^{-1} c_w, flat in h's coordinates
    sums: BoundSums  # of every row
    trace: float  # the trace term: sum_i D_i sum_r tr(C_i W_r C_i^T) (k_r(q_i, q_i) - |a^r_i|^2)
    layout: TermLayout
    adjoint: Adjoint | None = None  # for the gradient's pass
    factor_gradients: list | None = None  # d bound / d L_r of every term (None for W_r = I)


def solved(sums, factors):
    """The :class:`WhitenedSolution` (without the adjoint) of :class:`BoundSums`,
    for the output covariances W_r = L_r L_r^T of ``factors`` (None: W_r = I)."""
    layout = TermLayout.of(sums.c_w, factors)
    sigma, c_w = sums.sigma, sums.c_w
    if not layout.identity:  # the sums are of g = sum_r L_r h_r: those of h by congruence
        n_stacked, n = c_w.shape
        S = sigma.reshape(n_stacked, n, n_stacked, n)
        sigma = np.empty((layout.h[-1].stop,) * 2)
        for r, s, F_r, F_s in layout.blocks():
            block = np.einsum("ca,pcqd,db->paqb", F_r, S[layout.g[r], :, layout.g[s], :], F_s)
            sigma[layout.h[r], layout.h[s]] = block.reshape(sigma[layout.h[r], layout.h[s]].shape)
        c_w = np.concatenate([(c_w[g] @ F).ravel() for g, F in zip(layout.g, layout.matrices)])
    trace = sum(float(np.sum(T * (F @ F.T))) for T, F in zip(sums.trace_matrix, layout.matrices))
    sigma_w = sigma + np.eye(sigma.shape[0])
    L_w = cholesky(sigma_w, lower=True, check_finite=False)
    whitened = solve_triangular(L_w, c_w.ravel(), lower=True, check_finite=False)
    beta_w = solve_triangular(L_w, whitened, lower=True, trans="T", check_finite=False)
    return WhitenedSolution(L_w, whitened, beta_w, sums, trace, layout)


def whitened_solution(sums, at, pairs, inducing=None):
    """Sigma_w from the first pass's ``sums``, factored and solved; with ``inducing``
    (a bool: also the gradient in Z) the adjoint the gradient's pass needs.

    Whitened: Sigma = (L_uu (x) I) Sigma_w (L_uu (x) I)^T with
    Sigma_w = I + sum_i D_i (a_i a_i^T) (x) P_i, a_i = L_uu^{-1} k_i, which stays
    well conditioned when K_uu is nearly singular or the noise is tiny.
    """
    bound_sums = BoundSums.of(sums, pairs)
    solution = solved(bound_sums, at.factors)
    if inducing is None:
        return solution
    layout = solution.layout
    W = _sigma_adjoint(solution.L_w, solution.beta_w)  # of h's Sigma_w
    n_stacked, n = bound_sums.c_w.shape
    if layout.identity:
        W, beta = W.reshape(n_stacked, n, n_stacked, n), solution.beta_w.reshape(n_stacked, n)
        solution.factor_gradients = [None] * len(at.factors)
    else:  # the adjoints of g's sums, and d bound / d L_r
        W, beta, solution.factor_gradients = _adjoints_of_g(layout, W, solution.beta_w, bound_sums)
    solution.adjoint = _adjoint(at, W, beta, sums, pairs, inducing)
    return solution


def _adjoints_of_g(layout, W_h, beta_h, sums):
    """The bound's adjoints of g's sums, (R M_u, n, R M_u, n) and (R M_u, n), from
    h's (``W_h`` of Sigma_w, ``beta_h`` of c_w), and d bound / d L_r of every
    term (None for W_r = I): sigma_h[r, s] = F_r^T S_rs F_s moves with L_r from
    both sides, 2 sum_s W_h[r, s] S_rs F_s by the symmetry of both."""
    n_stacked, n = sums.c_w.shape
    S = sums.sigma.reshape(n_stacked, n, n_stacked, n)
    W = np.empty_like(S)
    sides = [0.0] * len(layout.matrices)  # sum_s W_h[r, s] S_rs F_s, (n, rho_r)
    for r, s, F_r, F_s in layout.blocks():
        block = W_h[layout.h[r], layout.h[s]].reshape(layout.n_u, F_r.shape[1], layout.n_u, -1)
        S_rs = S[layout.g[r], :, layout.g[s], :]
        W[layout.g[r], :, layout.g[s], :] = np.einsum("ca,paqb,db->pcqd", F_r, block, F_s)
        sides[r] = sides[r] + np.einsum("paqb,pcqd,db->ca", block, S_rs, F_s)
    betas = layout.split(beta_h)
    gradients = [
        None if L is None else 2.0 * side + sums.c_w[g].T @ beta - T @ L
        for L, side, g, beta, T in zip(layout.factors, sides, layout.g, betas, sums.trace_matrix)
    ]
    beta = np.vstack([b @ F.T for b, F in zip(betas, layout.matrices)])
    return W, beta, gradients


def _sigma_adjoint(L_w, beta_w):
    """W = -1/2 (beta_w beta_w^T + Sigma_w^{-1}), the bound's adjoint of Sigma_w
    (of the flat ``beta_w``), square."""
    sigma_w_inv = DenseGram(L_w).factor_inverse()
    return -0.5 * (np.outer(beta_w, beta_w) + sigma_w_inv)


def _trace_weights(mix, first, second, W):
    """t_r with tr(W P_i) = sum_r t_r functions[r, i]: the mix of the pairs
    weighted by W's entries (twice off the diagonal)."""
    return mix.T @ (W[first, second] * np.where(first == second, 1.0, 2.0))


def _adjoint(at, W, beta_w, sums, pairs, inducing):
    """The :class:`Adjoint` of the whitened solution, from the bound's adjoints
    ``W`` of Sigma_w's sums (M_u, n, M_u, n) and ``beta_w`` of c_w (M_u, n).

    W'_r = W_r + t_r I / 2 carries the trace term D_i tr(C_i W C_i^T) a_i,
    since tr(C_i W C_i^T) = sum_r t_r f_r(i) (:func:`_trace_weights`; with
    W = I, t_r is the sum of ``mix`` over the diagonal pairs; with several
    terms, each term's W on its own block of rows); and H = sum_i
    adj_Kw[:, i] a_i^T = beta_w c_w^T + 2 sum_r W'_r parts_r is a sum of the
    first pass, not of another pass.
    """
    first, second, mix = pairs
    W_functions = _functions_adjoint(W, pairs)
    n = beta_w.shape[1]  # the outputs of g
    trace_weights = np.stack(
        [
            _trace_weights(mix, first, second, np.eye(n) if L is None else L @ L.T)
            for L in at.factors
        ]
    )
    identity = np.eye(len(at.Z))
    for rows, weights in zip(at.term_rows(), trace_weights):  # term r's W'_r: its t_r
        W_functions[:, rows, rows] += 0.5 * weights[:, None, None] * identity
    H = beta_w @ sums["c_w"].T + 2.0 * np.einsum("rpq,rqs->ps", W_functions, sums["parts"])
    side_by_side = W_functions.transpose(1, 0, 2).reshape(len(beta_w), -1)
    combination = np.hstack([side_by_side, beta_w])
    return Adjoint(at, combination, beta_w, H, inducing, trace_weights)


def _functions_adjoint(W, pairs):
    """The bound's adjoint ``W`` of Sigma_w's sums (M_u, n, M_u, n) contracted with
    the pairs (a, b) of P_i, then with their functions: W_functions[r] =
    sum_{a <= b} mix[(a, b), r] (W[:, a, :, b] + W[:, b, :, a] off the diagonal)."""
    first, second, mix = pairs
    W_pairs = W[:, first, :, second] + np.where(
        (first != second)[:, None, None], W[:, second, :, first], 0.0
    )  # (pairs, p, q)
    return np.einsum("kr,kpq->rpq", mix, W_pairs)
