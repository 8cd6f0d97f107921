"""Sigma_w: the bound's sums over the rows assembled, factored and solved, and the
bound's adjoints of them that the gradient's pass reads.

The rows' sums are those of g; with an output covariance W = L L^T (g = L h)
Sigma_w, c_w and the trace term are those of h, by a congruence of the sums
(:func:`solved`): L never enters a pass over the rows.
"""

from dataclasses import dataclass, fields
from functools import cached_property

import numpy as np
from scipy.linalg import cholesky, solve_triangular
from sklearn.gaussian_process.kernels import Kernel

from ..._linalg._cross_gradient import diag_kernel_gradient
from ..._linalg._gram import DenseGram


@dataclass(frozen=True)
class Whitening:
    """What every block needs at one theta: the kernel, Z, L_uu^{-1} and the noise."""

    kernel: Kernel
    Z: np.ndarray
    L_inv: np.ndarray
    noise_var: float
    noise_grad: np.ndarray
    factor: np.ndarray | None = None  # L of the output covariance W = L L^T (None: W = I)

    @cached_property
    def stationary_diag(self):
        """(k(x, x), its gradient in theta) of one point, shapes (1,) and (1, p), for
        a stationary kernel, the same at every x; None for any other."""
        return (
            diag_kernel_gradient(self.kernel, self.Z[:1]) if self.kernel.is_stationary() else None
        )


@dataclass(frozen=True)
class Adjoint:
    """What every block needs for the gradient: the bound's adjoint of the whitened
    Sigma, in the forms that take one product per block (see :func:`~._bound.gradient_statistics`)."""

    at: Whitening
    combination: np.ndarray  # [W'_1 ... W'_r beta_w], (M_u, r M_u + n)
    beta_w: np.ndarray  # the adjoint of c_w: Sigma_w^{-1} c_w (L^T from h's coordinates), (M_u, n)
    H: np.ndarray  # sum_i adj_Kw[:, i] a_i^T, (M_u, M_u), from the first pass's sums
    inducing: bool  # also d bound / d Z
    trace_weights: np.ndarray  # tr(W P_i) = trace_weights @ functions[:, i]


@dataclass(frozen=True)
class BoundSums:
    """The sums over training rows the bound is made of, at one theta and Z, in a
    form that any rows add to: Sigma_w's part of the rows itself, where a pass
    sums its parts in the functions of the rows' P (whose mix is of the rows at
    hand, see :func:`~._rows._pair_weights`). ``a + b`` is the sums of both rows."""

    sigma: np.ndarray  # sum_i D_i (a_i a_i^T) (x) P_i, (M_u n, M_u n): Sigma_w - I
    c_w: np.ndarray  # sum_i D_i a_i v_i^T, (M_u, n)
    trace_matrix: np.ndarray  # sum_i D_i P_i (k(q_i, q_i) - |a_i|^2), (n, n): trace tr(W it)
    data: float  # sum_i D_i |z_i|^2
    log_noise: float  # sum_i m_i log s_i^2
    n_reduced: float  # sum_i m_i
    off_value: float  # the off-distribution term
    off_distribution: np.ndarray  # (statistic, dof) of check_off_distribution

    @classmethod
    def of(cls, sums, pairs):
        """The :class:`BoundSums` of a pass's ``sums`` (:func:`~._bound.bound_statistics`)."""
        first, second, mix = pairs
        n_u, n = sums["c_w"].shape
        terms = np.einsum("kr,rpq->kpq", mix, sums["parts"])  # sum_i D_i a_i a_i^T P_i[a, b]
        diagonal = first == second
        # sum_i D_i (k(q_i, q_i) - |a_i|^2) P_i[a, b], |a_i|^2 the trace of a pair's term
        pair_traces = mix @ sums["prior_functions"] - np.trace(terms, axis1=1, axis2=2)
        trace_matrix = np.zeros((n, n))
        trace_matrix[first, second] = trace_matrix[second, first] = pair_traces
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

    With a factor L of the output covariance (g = L h) Sigma_w, c_w and the
    trace are those of h: (I (x) L)^T S (I (x) L) + I, c_w L and tr(L^T T L),
    of size M_u rho.
    """

    L_w: np.ndarray  # Cholesky of Sigma_w, (M_u rho) x (M_u rho)
    whitened: np.ndarray  # L_w^{-1} c_w
    beta_w: np.ndarray  # Sigma_w^{-1} c_w, (M_u, rho)
    sums: BoundSums  # of every row
    trace: float  # the trace term: sum_i D_i tr(C_i W C_i^T) (k(q_i, q_i) - |a_i|^2)
    factor: np.ndarray | None = None  # L, (n, rho)
    adjoint: Adjoint | None = None  # for the gradient's pass
    factor_gradient: np.ndarray | None = None  # d bound / d L


def solved(sums, factor=None):
    """The :class:`WhitenedSolution` (without the adjoint) of :class:`BoundSums`,
    for the output covariance W = L L^T of ``factor`` (None: W = I)."""
    sigma, c_w = sums.sigma, sums.c_w
    trace = float(np.trace(sums.trace_matrix))
    if factor is not None:  # the sums are of g = L h: the same sums of h by congruence
        n_u, n = c_w.shape
        S = sigma.reshape(n_u, n, n_u, n)
        sigma = np.einsum("ca,pcqd,db->paqb", factor, S, factor).reshape(n_u * factor.shape[1], -1)
        c_w = c_w @ factor
        trace = float(np.sum(sums.trace_matrix * (factor @ factor.T)))
    sigma_w = sigma + np.eye(sigma.shape[0])
    L_w = cholesky(sigma_w, lower=True, check_finite=False)
    whitened = solve_triangular(L_w, c_w.ravel(), lower=True, check_finite=False)
    beta_w = solve_triangular(L_w, whitened, lower=True, trans="T", check_finite=False)
    return WhitenedSolution(L_w, whitened, beta_w.reshape(c_w.shape), sums, trace, factor)


def whitened_solution(sums, at, pairs, inducing=None):
    """Sigma_w from the first pass's ``sums``, factored and solved; with ``inducing``
    (a bool: also the gradient in Z) the adjoint the gradient's pass needs.

    Whitened: Sigma = (L_uu (x) I) Sigma_w (L_uu (x) I)^T with
    Sigma_w = I + sum_i D_i (a_i a_i^T) (x) P_i, a_i = L_uu^{-1} k_i, which stays
    well conditioned when K_uu is nearly singular or the noise is tiny.
    """
    bound_sums = BoundSums.of(sums, pairs)
    solution = solved(bound_sums, at.factor)
    if inducing is None:
        return solution
    W = _sigma_adjoint(solution.L_w, solution.beta_w)  # of h's Sigma_w, (M_u, rho, M_u, rho)
    beta = solution.beta_w
    L = at.factor
    if L is not None:  # the adjoints of g's sums, and d bound / d L
        n_u, n = bound_sums.c_w.shape
        S = bound_sums.sigma.reshape(n_u, n, n_u, n)
        solution.factor_gradient = (
            2.0 * np.einsum("paqb,pcqd,db->ca", W, S, L)
            + bound_sums.c_w.T @ beta
            - bound_sums.trace_matrix @ L
        )
        W = np.einsum("ca,paqb,db->pcqd", L, W, L)
        beta = beta @ L.T
    solution.adjoint = _adjoint(at, W, beta, sums, pairs, inducing)
    return solution


def _sigma_adjoint(L_w, beta_w):
    """W = -1/2 (beta_w beta_w^T + Sigma_w^{-1}), the bound's adjoint of Sigma_w,
    shape (M_u, rho, M_u, rho)."""
    n_u, n = beta_w.shape
    sigma_w_inv = DenseGram(L_w).factor_inverse()
    return (-0.5 * (np.outer(beta_w.ravel(), beta_w.ravel()) + sigma_w_inv)).reshape(n_u, n, n_u, n)


def _trace_weights(mix, first, second, W):
    """t_r with tr(W P_i) = sum_r t_r functions[r, i]: the mix of the pairs
    weighted by W's entries (twice off the diagonal)."""
    return mix.T @ (W[first, second] * np.where(first == second, 1.0, 2.0))


def _adjoint(at, W, beta_w, sums, pairs, inducing):
    """The :class:`Adjoint` of the whitened solution, from the bound's adjoints
    ``W`` of Sigma_w's sums (M_u, n, M_u, n) and ``beta_w`` of c_w (M_u, n).

    W'_r = W_r + t_r I / 2 carries the trace term D_i tr(C_i W C_i^T) a_i,
    since tr(C_i W C_i^T) = sum_r t_r f_r(i) (:func:`_trace_weights`; with
    W = I, t_r is the sum of ``mix`` over the diagonal pairs); and H = sum_i
    adj_Kw[:, i] a_i^T = beta_w c_w^T + 2 sum_r W'_r parts_r is a sum of the
    first pass, not of another pass.
    """
    first, second, mix = pairs
    W_functions = _functions_adjoint(W, pairs)
    n = beta_w.shape[1]  # the outputs of g
    output_covariance = np.eye(n) if at.factor is None else at.factor @ at.factor.T
    trace_weights = _trace_weights(mix, first, second, output_covariance)
    W_functions += 0.5 * trace_weights[:, None, None] * np.eye(len(beta_w))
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
