r"""A sparse nonholonomic GP: Titsias' collapsed bound with inducing points.

The latent field is f = P g with g ~ GP(0, k I_n) (P_M with a metric). Inducing variables are the
values u = g(Z) at M_u inducing inputs Z in configuration space, so
Cov(u) = K_uu (x) I_n and Cov(u, z_i) = k(Z, q_i) C_i^T (C_i = U_i^T without a
metric, see _basis). The Nystrom
approximation of the reduced Gram matrix is then the exact one with the scalar
kernel replaced by Q = K_fu K_uu^{-1} K_uf, and the collapsed bound (Titsias,
2009; GPflow's SGPR) is

    F = log N(z | 0, Q_NH + S) - 1/2 sum_i tr(C_i C_i^T) (k(q_i, q_i) - Q_ii) / s_i^2
        + (the exact off-distribution term),

computed through the (M_u n) x (M_u n) matrix

    Sigma = K_uu (x) I_n + sum_i s_i^-2 (k_i k_i^T) (x) C_i^T C_i,    k_i = k(Z, q_i),

in blocks of training points: O(N r M_u^2) time, where r <= n (n + 1) / 2 is the
number of independent functions among the entries of P(q) (see _pair_weights),
and O(M_u^2 n^2 + r M_u B) memory (factored in whitened form, see sparse_bound).
The posterior mean of g is k(x, Z) beta with beta = Sigma^{-1} c,
c = sum_i s_i^-2 k_i (C_i^T z_i)^T, and predictions are projected at the query
points, so they are admissible whatever the approximation.
"""

from dataclasses import dataclass, fields
from functools import partial, reduce
from numbers import Integral

import numpy as np
from scipy.linalg import cholesky, solve_triangular
from scipy.linalg.blas import dtrmm
from scipy.linalg.lapack import dtrtri
from sklearn.cluster import KMeans
from sklearn.gaussian_process.kernels import Kernel
from sklearn.utils import check_random_state, gen_batches

from .._core._dask import check_not_dask_frame, is_dask_array
from .._core._sklearn_compat import Interval, StrOptions, _fit_context
from .._core._typing import ArrayLike, Constraint, Field, Optimizer, RandomState
from .._linalg._cross_gradient import (
    cross_kernel,
    cross_kernel_input_gradient,
    diag_kernel_gradient,
)
from .._linalg._gram import DenseGram
from .._linalg._kernel_gradient import contract, contract_inputs
from .._linalg._likelihood import LOG_2PI, off_distribution_term
from .._linalg._noise import signal_kernel, white_noise
from .._linalg._output import OutputPrior, describe_structure
from ._guards import off_distribution_statistic
from ._model import Model
from ._parameters import Parameters
from ._posterior import SparsePosterior
from ._projected import BaseProjectedGP

# Added to K_uu, relative to its largest entry: the smallest of these that factors.
_JITTERS = (1e-10, 1e-8, 1e-6)
# The cross kernels the bound's pass keeps for the gradient's, at most (bytes).
_KEPT_BYTES = 2**28


def block_rows(n_inducing):
    """Rows per block: a block's cross kernel is about 8 MB (2^20 entries), so that
    its products are large enough for BLAS (and few: each is a synchronisation
    of BLAS's threads, costly on a loaded machine), and at least 1024 rows."""
    return max(1024, 2**20 // max(n_inducing, 1))


def _factor_inducing(K_uu, dK_uu):
    """Cholesky of K_uu + jitter * max(diag K_uu) I, the gradient of that matrix,
    and (jitter, index of the largest diagonal entry)."""
    largest = int(np.argmax(np.diag(K_uu)))
    scale = max(K_uu[largest, largest], 1e-300)
    for jitter in _JITTERS:
        try:
            L = cholesky(K_uu + jitter * scale * np.eye(len(K_uu)), lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            continue
        if dK_uu is not None:  # the jitter follows the prior variance
            dK_uu = dK_uu + jitter * np.eye(len(K_uu))[:, :, None] * dK_uu[largest, largest]
        return L, dK_uu, (jitter, largest)
    raise np.linalg.LinAlgError("K_uu is not positive definite: use fewer inducing points")


def pair_entries(basis):
    """The entries P_i[a, b] (C_i^T C_i with a metric), a <= b, shape (pairs, N)."""
    first, second = np.triu_indices(basis.n_outputs)
    return basis.coupling_gram()[:, first, second].T


def pair_mix(R, rtol=1e-13):
    """An orthonormal (pairs, r) basis of the row space of the pairs' entries,
    from the R factor of any QR of ``pair_entries(basis).T`` (of all points, or
    stacked from blocks: a tall-skinny QR); the dropped singular values are
    below ``rtol`` of the largest."""
    _, s, Vt = np.linalg.svd(R)
    rank = int(np.sum(s > rtol * s[0])) if s.size and s[0] > 0 else 0
    return Vt[:rank].T


def _pair_weights(basis):
    """The entries of P_i as mix @ functions: (first, second, mix, functions).

    ``functions`` has one row per independent function of i among the
    n (n + 1) / 2 pairs (a, b) = (first, second), a <= b, and ``mix`` is
    orthonormal: the rolling disk's P(q) has 7 nonzero pairs spanned by 5
    functions of phi (1, cos, sin, cos 2phi, sin 2phi). Each row costs one
    (M_u x N)(N x M_u) product, the bound's dominant cost, so this is the
    fewest products that give sum_i D_i (a_i a_i^T) P_i[a, b] for every pair.
    """
    first, second = np.triu_indices(basis.n_outputs)
    entries = pair_entries(basis)
    mix = pair_mix(np.linalg.qr(entries.T, mode="r"))
    return first, second, mix, mix.T @ entries


def _inverse_factor(L):
    """L^{-1} for the lower triangular L: one product with it whitens a block
    of the cross kernel far faster than a triangular solve with many right-hand
    sides, at the same accuracy (both err by about eps * cond(L))."""
    inverse, info = dtrtri(L, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError("K_uu is singular: use fewer inducing points")
    return inverse


@dataclass
class SparseFit:
    """What the bound at one theta leaves for prediction (and for adding rows)."""

    L_uu: np.ndarray  # Cholesky of K_uu + jitter
    L_sigma: np.ndarray  # Cholesky of Sigma, (M_u n) x (M_u n)
    beta: np.ndarray  # Sigma^{-1} c, shape (M_u, n)
    log_likelihood: float
    gradient: np.ndarray | None
    off_distribution: tuple  # (statistic, dof) of check_off_distribution
    at: "Whitening | None" = None  # the kernel, Z and L_uu^-1 the sums were taken with
    sums: "BoundSums | None" = None  # the rows' sums, to which more rows add


@dataclass
class BoundRows:
    """Training points as the bound reads them, per point, in normalised units.

    The bound and its gradient are sums over training points of terms in
    these arrays and in the kernel between the points and Z, so each block of
    rows, in this process or on a dask worker, contributes on its own.
    """

    X: np.ndarray  # (B, d)
    noise_floor: np.ndarray  # alpha_i, (B,)
    m: np.ndarray  # dim D_q, (B,)
    rank: np.ndarray  # rank A(q_i), (B,)
    traces: np.ndarray  # tr C_i C_i^T: the reduced prior variance per unit of k, (B,)
    V: np.ndarray  # C_i^T z_i, ambient (B, n)
    z_energy: np.ndarray  # |z_i|^2, (B,)
    off_energy: np.ndarray  # |(I - P_i) r_i|^2, (B,)
    functions: np.ndarray  # the independent functions of the entries of P_i, (r, B)

    @classmethod
    def of(cls, X, training, noise_floor, functions):
        """The rows of X and its :class:`~sknhgp._gp._training.Training`, with the
        ``functions`` of the entries of P_i there (see :func:`_pair_weights`)."""
        basis, z = training.basis, training.targets
        return cls(
            X,
            noise_floor,
            basis.n_outputs - basis.rank,
            basis.rank,
            np.sum(basis.coupling_frames**2, axis=(1, 2)),
            basis.pullback(z),
            np.bincount(basis.owner, z**2, minlength=basis.n_points),
            training.off_energy,
            functions,
        )

    def __getitem__(self, rows):
        return BoundRows(
            *(getattr(self, f.name)[rows] for f in fields(self) if f.name != "functions"),
            self.functions[:, rows],
        )


def add(first, second):
    """The sum of two dicts of statistics, key by key."""
    return {key: first[key] + second[key] for key in first}


class InMemoryRows:
    """The training rows of this process, summed over in blocks of ``block`` rows;
    ``pairs`` is (first, second, mix) of :func:`_pair_weights`."""

    def __init__(self, rows, pairs, block=1024):
        self.rows, self.pairs, self.block = rows, pairs, block

    @classmethod
    def of(cls, X, training, noise_floor, block=1024):
        first, second, mix, functions = _pair_weights(training.basis)
        return cls(BoundRows.of(X, training, noise_floor, functions), (first, second, mix), block)

    @property
    def min_noise_floor(self):
        return float(np.min(self.rows.noise_floor, initial=np.inf))

    def total(self, statistics):
        """sum over blocks of rows of ``statistics(rows)`` (a dict of arrays)."""
        blocks = gen_batches(len(self.rows.X), self.block)
        return reduce(add, (statistics(self.rows[rows]) for rows in blocks))

    def total_then(self, first, solve, second):
        """(sums of ``first``, ``solve(those sums)``, sums of ``second(rows, solved)``);
        what ``first`` keeps of a block (see :class:`Kept`) goes to ``second``."""
        blocks = list(gen_batches(len(self.rows.X), self.block))
        kept = Kept()
        sums = reduce(add, (first(self.rows[rows], keep=kept) for rows in blocks))
        solved = solve(sums)
        seconds = (
            second(self.rows[rows], solution=solved, kept=kept.take(index))
            for index, rows in enumerate(blocks)
        )
        return sums, solved, reduce(add, seconds)


@dataclass(frozen=True)
class Whitening:
    """What every block needs at one theta: the kernel, Z, L_uu^{-1} and the noise."""

    kernel: Kernel
    Z: np.ndarray
    L_inv: np.ndarray
    noise_var: float
    noise_grad: np.ndarray


def whitened_cross(rows, at):
    """The block's cross kernel K_uf = k(Z, X) and Kw = L_uu^{-1} K_uf (columns a_i).

    Kw is one triangular product (half a general one), by the transposes so
    that BLAS reads K_uf in place.
    """
    K = cross_kernel(at.kernel, at.Z, rows.X)
    return K, dtrmm(1.0, at.L_inv, K.T, side=1, lower=1, trans_a=1).T


def unwhitened(at, adj_Kw):
    """L_uu^-T adj_Kw: the adjoint of K_uf from that of Kw (``adj_Kw`` C-ordered,
    overwritten). One triangular product, by the transposes, as in :func:`whitened_cross`."""
    return dtrmm(1.0, at.L_inv, adj_Kw.T, side=1, lower=1, overwrite_b=1).T


def weighted_grams(A, weights):
    """A diag(w_r) A^T for every row w_r of ``weights``, shape (r, M, M).

    A row of one sign is a symmetric product (B^T B, B = A sqrt|w_r|: half the
    multiply-adds); the rows that change sign are one stacked product.
    """
    grams = np.empty((len(weights), len(A), len(A)))
    positive, negative = np.all(weights >= 0, axis=1), np.all(weights <= 0, axis=1)
    for r in np.flatnonzero(positive | negative):
        if np.all(weights[r] == weights[r, 0]):  # one weight: A A^T, scaled
            grams[r] = weights[r, 0] * (A @ A.T)
            continue
        half = A * np.sqrt(np.abs(weights[r]))
        grams[r] = half @ half.T if positive[r] else -(half @ half.T)
    mixed = ~(positive | negative)
    if mixed.any():
        stacked = (weights[mixed][:, None, :] * A).reshape(-1, A.shape[1])
        grams[mixed] = (stacked @ A.T).reshape(-1, len(A), len(A))
    return grams


class Kept:
    """Each block's (K_uf, Kw) from the bound's pass, for the gradient's, while
    they fit in ``budget`` bytes: the gradient's pass then evaluates neither
    the kernel nor the whitening again (the data are read once)."""

    def __init__(self, budget=None):
        self.budget, self.blocks = _KEPT_BYTES if budget is None else budget, []

    def keep(self, *arrays):
        size = sum(a.nbytes for a in arrays)
        fits = size <= self.budget
        self.budget -= size if fits else 0
        self.blocks.append(arrays if fits else None)

    def take(self, block):
        """The arrays of the ``block``-th block (None if not kept), released."""
        arrays, self.blocks[block] = self.blocks[block], None
        return arrays


def bound_statistics(rows, at, keep=None):
    """One block's sums of the bound: the whitened Sigma's parts, c_w and the
    scalars; ``keep`` (a :class:`Kept`) receives the block's cross kernel."""
    noise = at.noise_var + rows.noise_floor
    D = 1.0 / noise
    K, Kw = whitened_cross(rows, at)
    if keep is not None:
        keep.keep(K, Kw)
    off_value, off_weight = off_distribution_term(rows.rank, noise, rows.off_energy)
    return {
        "parts": weighted_grams(Kw, rows.functions * D),  # sum_i D_i a_i a_i^T functions[r, i]
        "c_w": (Kw * D) @ rows.V,
        "prior_trace": np.sum(D * rows.traces * (at.kernel.diag(rows.X) - at.noise_var)),
        "data": np.sum(D * rows.z_energy),
        "log_noise": np.sum(rows.m * np.log(noise)),
        "n_reduced": np.sum(rows.m),
        "off_value": off_value,
        "off_weight": off_weight,
        "off_distribution": np.array(off_distribution_statistic(rows.rank, rows.off_energy, noise)),
    }


def _combined(products, functions):
    """sum_r functions[r] * products[r] (columns scaled), in place in ``products``."""
    if len(products) == 0:  # D_q = {0} everywhere: no function of P, nothing to sum
        return np.zeros(products.shape[1:])
    total = products[0]
    total *= functions[0] if np.ptp(functions[0]) else functions[0, 0]
    for product, function in zip(products[1:], functions[1:]):
        product *= function
        total += product
    return total


@dataclass(frozen=True)
class Adjoint:
    """What every block needs for the gradient: the bound's adjoint of the whitened
    Sigma, in the forms that take one product per block (see :func:`gradient_statistics`)."""

    at: Whitening
    W_stacked: np.ndarray  # W'_r stacked, (r M_u, M_u)
    beta_w: np.ndarray  # Sigma_w^{-1} c_w, (M_u, n)
    H: np.ndarray  # sum_i adj_Kw[:, i] a_i^T, (M_u, M_u), from the first pass's sums
    inducing: bool  # also d bound / d Z


def gradient_statistics(rows, solution, kept=None):
    """One block's sums of the gradient (see :func:`_bound_gradient`), given the
    :class:`WhitenedSolution` of the first pass (and the block's ``kept``
    (K_uf, Kw) from it, if at hand).

    The bound's adjoint of Kw is adj_Kw[:, i] = D_i (beta_w v_i + 2 W'(i) a_i),
    W'(i) = sum_r f_r(i) W'_r: one stacked product of the block. The
    kernel's parameters see adj_uf = L^-T adj_Kw, one triangular product,
    contracted in closed form with the kernel's derivatives
    (:func:`~._kernel_gradient.contract`), never a (M_u, B, p) tensor.

    Everything up to adj_Kw stays whitened: the adjoint of D_i takes
    v_i^T beta_w^T a_i and a_i^T W'(i) a_i from whitened factors. Unwhitened
    (L^-T W'_r and L^-T beta_w contracted with k_i = L a_i) they are the same
    numbers with a rounding cond(L_uu) times larger (5e4 at cond(K_uu) = 2e9),
    and so is the kernel's term, its adjoint formed as sum_r f_r (L^-T W'_r) Kw:
    near the optimum of the disk's 2e4 points with 32 inducing points, such a
    gradient moved by 8e-5 with the split of the rows into blocks or dask
    chunks, the whitened one by 2e-7.
    """
    adjoint = solution.adjoint
    at = adjoint.at
    K, Kw = kept if kept is not None else whitened_cross(rows, at)
    D = 1.0 / (at.noise_var + rows.noise_floor)
    products = (adjoint.W_stacked @ Kw).reshape(len(rows.functions), len(at.Z), len(D))
    g = _combined(products, rows.functions)  # W'(i) a_i, column by column
    k_diag, dk_diag = diag_kernel_gradient(at.kernel, rows.X)
    k_diag, dk_diag = k_diag - at.noise_var, dk_diag - at.noise_grad
    # the adjoint of D_i
    adj_D = (
        np.sum((Kw.T @ adjoint.beta_w) * rows.V, axis=1)
        + np.einsum("pi,pi->i", g, Kw)
        - 0.5 * rows.z_energy
        + 0.5 * rows.m / D
        - 0.5 * rows.traces * k_diag
    )
    adj_Kw = adjoint.beta_w @ rows.V.T
    adj_Kw += 2.0 * g
    adj_Kw *= D
    adj_uf = unwhitened(at, adj_Kw)
    sums = {
        "kernel": contract(at.kernel, at.Z, adj_uf, K, rows.X) - 0.5 * (D * rows.traces) @ dk_diag,
        "noise": -np.sum(adj_D * D**2),  # dD/ds^2 = -D^2
    }
    if adjoint.inducing:  # k(z_p, x_i) moves with z_p
        sums["Z"] = contract_inputs(at.kernel, at.Z, rows.X, adj_uf, K)
    return sums


def sparse_bound(rows, kernel, Z, eval_gradient=False, inducing_gradient=False):
    """Collapsed evidence lower bound of the sparse NH GP and its gradient.

    Parameters
    ----------
    rows : InMemoryRows or a distributed equivalent
        The training points: ``rows.total(statistics)`` sums a function of
        :class:`BoundRows` over all of them, and ``rows.min_noise_floor`` is
        the smallest alpha.
    kernel : Kernel
        The scalar kernel, with its WhiteKernel noise.
    Z : ndarray of shape (M_u, d)
        The inducing inputs.
    eval_gradient : bool
        Also the gradient in the kernel's log-hyperparameters and, with
        ``inducing_gradient``, in Z (raveled) after them.
    """
    noise_var, noise_grad = white_noise(kernel)
    if noise_var + rows.min_noise_floor <= 0:
        raise np.linalg.LinAlgError("the sparse bound needs a positive noise variance")
    K_uu, dK_uu = signal_kernel(kernel, Z, eval_gradient)
    L_uu, dK_uu, jitter = _factor_inducing(K_uu, dK_uu)
    at = Whitening(kernel, Z, _inverse_factor(L_uu), noise_var, noise_grad)
    first = partial(bound_statistics, at=at)
    solve = partial(
        whitened_solution,
        at=at,
        pairs=rows.pairs,
        inducing=inducing_gradient if eval_gradient else None,
    )
    if eval_gradient:  # the gradient's pass needs the adjoint of the first pass's Sigma
        sums, solution, gradient_sums = rows.total_then(first, solve, gradient_statistics)
    else:
        sums = rows.total(first)
        solution = solve(sums)
    gradient = None
    if eval_gradient:
        gradient = _bound_gradient(
            gradient_sums, solution.adjoint, dK_uu, jitter if inducing_gradient else None
        )
        gradient[: len(noise_grad)] += noise_grad * sums["off_weight"]
    return finished_fit(L_uu, at, solution, gradient)


def finished_fit(L_uu, at, solution, gradient=None):
    """The :class:`SparseFit` of a :class:`WhitenedSolution`: the bound from its
    sums, and Sigma's factor and beta unwhitened."""
    sums = solution.sums
    bound = (
        -0.5 * sums.data
        + 0.5 * np.sum(solution.whitened**2)
        - np.log(np.diag(solution.L_w)).sum()
        - 0.5 * sums.log_noise
        - 0.5 * sums.trace
        - 0.5 * sums.n_reduced * LOG_2PI
        + sums.off_value
    )
    statistic, dof = sums.off_distribution
    n_u, n = solution.beta_w.shape
    # L_Sigma = (L_uu (x) I_n) L_w: one product of L_uu with L_w's rows grouped by
    # inducing point, a factor n fewer flops than with the Kronecker product itself
    L_sigma = (L_uu @ solution.L_w.reshape(n_u, -1)).reshape(solution.L_w.shape)
    return SparseFit(
        L_uu,
        L_sigma,
        at.L_inv.T @ solution.beta_w,
        float(bound),
        gradient,
        (float(statistic), int(dof)),
        at,
        sums,
    )


@dataclass(frozen=True)
class BoundSums:
    """The sums over training rows the bound is made of, at one theta and Z, in a
    form that any rows add to: Sigma_w's part of the rows itself, where a pass
    sums its parts in the functions of the rows' P (whose mix is of the rows at
    hand, see :func:`_pair_weights`). ``a + b`` is the sums of both rows."""

    sigma: np.ndarray  # sum_i D_i (a_i a_i^T) (x) P_i, (M_u n, M_u n): Sigma_w - I
    c_w: np.ndarray  # sum_i D_i a_i v_i^T, (M_u, n)
    trace: float  # sum_i D_i tr(C_i C_i^T) (k(q_i, q_i) - |a_i|^2)
    data: float  # sum_i D_i |z_i|^2
    log_noise: float  # sum_i m_i log s_i^2
    n_reduced: float  # sum_i m_i
    off_value: float  # the off-distribution term
    off_distribution: np.ndarray  # (statistic, dof) of check_off_distribution

    @classmethod
    def of(cls, sums, pairs):
        """The :class:`BoundSums` of a pass's ``sums`` (:func:`bound_statistics`)."""
        first, second, mix = pairs
        n_u, n = sums["c_w"].shape
        terms = np.einsum("kr,rpq->kpq", mix, sums["parts"])  # sum_i D_i a_i a_i^T P_i[a, b]
        diagonal = first == second
        # sum_i D_i tr(C_i C_i^T) |a_i|^2: the trace of the diagonal pairs' terms
        trace = sums["prior_trace"] - np.trace(terms[diagonal], axis1=1, axis2=2).sum()
        sigma = np.zeros((n_u, n, n_u, n))
        off = ~diagonal
        sigma[:, first, :, second] += terms
        sigma[:, second[off], :, first[off]] += terms[off]
        return cls(
            sigma.reshape(n_u * n, n_u * n),
            sums["c_w"],
            float(trace),
            *(float(sums[key]) for key in ("data", "log_noise", "n_reduced", "off_value")),
            np.asarray(sums["off_distribution"]),
        )

    def __add__(self, other):
        return BoundSums(*(getattr(self, f.name) + getattr(other, f.name) for f in fields(self)))


@dataclass
class WhitenedSolution:
    """Sigma_w factored, and what the bound and its gradient take from it."""

    L_w: np.ndarray  # Cholesky of Sigma_w, (M_u n) x (M_u n)
    whitened: np.ndarray  # L_w^{-1} c_w
    beta_w: np.ndarray  # Sigma_w^{-1} c_w, (M_u, n)
    sums: BoundSums  # of every row
    adjoint: Adjoint | None  # for the gradient's pass


def solved(sums):
    """The :class:`WhitenedSolution` (without the adjoint) of :class:`BoundSums`."""
    size = sums.sigma.shape[0]
    sigma_w = sums.sigma + np.eye(size)
    L_w = cholesky(sigma_w, lower=True, check_finite=False)
    whitened = solve_triangular(L_w, sums.c_w.ravel(), lower=True, check_finite=False)
    beta_w = solve_triangular(L_w, whitened, lower=True, trans="T", check_finite=False)
    return WhitenedSolution(L_w, whitened, beta_w.reshape(sums.c_w.shape), sums, None)


def whitened_solution(sums, at, pairs, inducing=None):
    """Sigma_w from the first pass's ``sums``, factored and solved; with ``inducing``
    (a bool: also the gradient in Z) the adjoint the gradient's pass needs.

    Whitened: Sigma = (L_uu (x) I) Sigma_w (L_uu (x) I)^T with
    Sigma_w = I + sum_i D_i (a_i a_i^T) (x) P_i, a_i = L_uu^{-1} k_i, which stays
    well conditioned when K_uu is nearly singular or the noise is tiny.
    """
    solution = solved(BoundSums.of(sums, pairs))
    if inducing is not None:
        solution.adjoint = _adjoint(at, solution.L_w, solution.beta_w, sums, pairs, inducing)
    return solution


def _adjoint(at, L_w, beta_w, sums, pairs, inducing):
    """The :class:`Adjoint` of the whitened solution.

    W'_r = W_r + t_r I / 2 carries the trace term D_i tr(C_i C_i^T) a_i, since
    tr(C_i C_i^T) = sum_r t_r f_r(i) with t_r the sum of ``mix`` over the
    diagonal pairs; and H = sum_i adj_Kw[:, i] a_i^T = beta_w c_w^T +
    2 sum_r W'_r parts_r is a sum of the first pass, not of another pass.
    """
    first, second, mix = pairs
    W_functions = _functions_adjoint(L_w, beta_w, pairs)
    W_functions += 0.5 * mix[first == second].sum(axis=0)[:, None, None] * np.eye(len(beta_w))
    H = beta_w @ sums["c_w"].T + 2.0 * np.einsum("rpq,rqs->ps", W_functions, sums["parts"])
    return Adjoint(at, W_functions.reshape(-1, len(beta_w)), beta_w, H, inducing)


def _functions_adjoint(L_w, beta_w, pairs):
    """W = -1/2 (beta_w beta_w^T + Sigma_w^{-1}), the bound's adjoint of Sigma_w,
    contracted with the pairs (a, b) of P_i, then with their functions:
    W_functions[r] = sum_{a <= b} mix[(a, b), r] (W[:, a, :, b] + W[:, b, :, a] off the diagonal)."""
    n_u, n = beta_w.shape
    sigma_w_inv = DenseGram(L_w).factor_inverse()
    W = (-0.5 * (np.outer(beta_w.ravel(), beta_w.ravel()) + sigma_w_inv)).reshape(n_u, n, n_u, n)
    first, second, mix = pairs
    W_pairs = W[:, first, :, second] + np.where(
        (first != second)[:, None, None], W[:, second, :, first], 0.0
    )  # (pairs, p, q)
    return np.einsum("kr,kpq->rpq", mix, W_pairs)


def _bound_gradient(sums, adjoint, dK_uu, jitter=None):
    """Gradient of the bound (without the off-distribution term), in whitened form.

    The bound depends on K_uf and K_uu only through the whitened cross kernel
    Kw = L_uu^{-1} K_uf (columns a_i), and its
    adjoint adj_Kw involves only Sigma_w^{-1} (Sigma_w >= I). A hyperparameter
    moves Kw by dKw = L^{-1} dK_uf - Phi(L^{-1} dK_uu L^-T) Kw, Phi taking the lower
    triangle with half the diagonal (the derivative of a Cholesky factor), so
    the gradient is sum((L^-T adj_Kw) * dK_uf) - sum(Phi(L^-1 dK_uu L^-T) * adj_Kw Kw^T).
    Through K_uu^{-1} instead (the textbook adjoint of K_uu), the second term
    loses its digits once K_uu is nearly singular: 10% error at cond 1e14.
    ``sums`` are the blocks' :func:`gradient_statistics`.

    Returns the gradient in the kernel's log-hyperparameters, followed, given
    the ``jitter`` of K_uu, by the one in the inducing inputs Z, which
    needs the adjoint of K_uu itself, -L^-T Phi(adj_Kw Kw^T) L^-1 (symmetrised):
    moving one z_p is a large step in whitened coordinates when K_uu is nearly
    singular, and this part stays a difference of large terms.
    """
    at = adjoint.at
    L_inv, H = at.L_inv, adjoint.H
    grad = sums["kernel"] + sums["noise"] * at.noise_grad
    # Kw moves with K_uu through L_uu: d bound = -sum(Phi(L^-1 dK_uu L^-T) * H)
    H_lower = np.tril(H, -1) + 0.5 * np.diag(np.diag(H))
    for k in range(dK_uu.shape[2]):
        grad[k] -= np.sum((L_inv @ dK_uu[:, :, k] @ L_inv.T) * H_lower)
    if jitter is None:
        return grad
    inducing = sums["Z"]
    adj_uu = -L_inv.T @ H_lower @ L_inv
    adj_uu = 0.5 * (adj_uu + adj_uu.T)
    # K_uu[p, q] moves with z_p and z_q; the jitter with k(z_l, z_l), l its largest
    dK_zz = cross_kernel_input_gradient(at.kernel, at.Z, at.Z)  # d k(z_p, z_q) / d z_p
    inducing += np.einsum("pq,pqd->pd", adj_uu + adj_uu.T, dK_zz)
    factor, largest = jitter
    inducing[largest] += factor * np.trace(adj_uu) * 2 * dK_zz[largest, largest]
    return np.concatenate([grad, inducing.ravel()])


class SparseModel(Model):
    """Titsias' bound of ``data`` as a function of the packed parameter vector.

    Parameters
    ----------
    data : TrainingData
    parameters : Parameters
        The packing: kernel theta, then (with ``optimize_inducing``) the
        inducing inputs; no constants.
    """

    def __init__(self, data, parameters):
        super().__init__(data, parameters)
        self.rows = InMemoryRows.of(
            data.X, self.training, data.noise_floor, block_rows(len(parameters.inducing))
        )

    def _bound(self, vector, eval_gradient):
        point = self.parameters.unpack(vector)
        fit = sparse_bound(
            self.rows,
            point.kernel,
            point.inducing,
            eval_gradient,
            inducing_gradient=eval_gradient and self.parameters.includes_inducing(vector),
        )
        return point, fit

    def objective(self, vector, eval_gradient=False):
        """The bound at ``vector`` (and its gradient)."""
        _, fit = self._bound(vector, eval_gradient)
        return (fit.log_likelihood, fit.gradient) if eval_gradient else fit.log_likelihood

    def infer(self, vector):
        """The sparse posterior at ``vector``: (point, latent, bound, off-distribution
        statistic, attributes)."""
        point, fit = self._bound(vector, False)
        if not (np.isfinite(fit.log_likelihood) and np.all(np.isfinite(fit.beta))):
            raise np.linalg.LinAlgError("the bound or the posterior weights are not finite")
        latent = SparsePosterior(point.kernel, point.inducing, fit.L_uu, fit.L_sigma, fit.beta)
        return (
            point,
            latent,
            fit.log_likelihood,
            fit.off_distribution,
            {"inducing_points_": point.inducing, "_bound_sums": (fit.at, fit.sums)},
        )


class SparseNonholonomicGPRegressor(BaseProjectedGP):
    r"""Sparse nonholonomic GP regression with inducing points (Titsias' bound).

    The same model as :class:`NonholonomicGPRegressor` (constraint, kernel,
    prior mean, ambient noise, normalisation), with the exact marginal
    likelihood replaced by the collapsed variational bound of Titsias (2009)
    for inducing values u = g(Z) of the unprojected latent g at M_u inducing
    inputs Z. Fitting costs O(N r M_u^2) time and O(n^2 M_u^2 + r M_u B) memory
    (B training points per block), linear in N; r <= n (n + 1) / 2 is the
    number of independent functions among the entries of P(q) (5 for the
    rolling disk). Predictions are projected at
    the query points, so the mean, the std and every sample are exactly
    admissible whatever the approximation. With Z = X the bound is the exact
    log marginal likelihood, up to a jitter on K_uu (1e-10 of its largest
    entry, raised to 1e-8 or 1e-6 only if K_uu does not factor).

    Parameters
    ----------
    kernel, constraint, metric, prior_mean, alpha, optimizer
        As in :class:`NonholonomicGPRegressor`. ``optimizer`` maximises the
        bound over the kernel's hyperparameters with its analytic gradient.
        Constants of a :class:`~sknhgp.constraints.Parametric` constraint or
        metric are not learned here (fit raises unless their bounds are
        ``"fixed"``): learn them with the exact estimator on a subset.
    n_inducing : int, default=256
        Number M_u of inducing inputs (all training points if fewer); ignored
        when ``inducing_points`` is an array.
    inducing_points : {"kmeans", "subset"} or array-like, default="kmeans"
        How to choose Z: k-means centres of the training inputs (of a random
        subset of 40 per centre on large data; seeded by ``random_state``), a
        random subset of them, or the given array of
        shape (n_inducing, n_features). This is where the optimisation of the
        inducing inputs starts.
    optimize_inducing : bool, default=False
        Also move the inducing inputs to maximise the bound, with the kernel's
        hyperparameters and the analytic gradient in Z (analytic kernel
        derivatives for sums, products, ConstantKernel, RBF, WhiteKernel and
        ActiveDims; a central difference of the cross kernel for others). They
        stay within the range of the training inputs widened by its width on
        each side. An optimiser step then cost 1.2 to 1.8 times as much (N =
        2e4, 128 inducing points) and the problem has M_u n_features more
        parameters: worth it when few inducing points must cover the data.
    n_restarts_optimizer, normalize_y, copy_X_train, random_state, verbose
        As in :class:`NonholonomicGPRegressor`; ``random_state`` also seeds
        the choice of the inducing inputs.
    output_covariance : "shared", default="shared"
        Only the paper's W = I for now: a learned output covariance is the
        exact estimator's (fit raises a ValueError for any other value).
    refit_every : int, default=None
        In :meth:`partial_fit`, re-optimise the hyperparameters (from their
        current values and the current inducing inputs, on all the samples so
        far: the cost of a fit, O(N)) once this many samples have been added
        since the last optimisation; ``None`` keeps the hyperparameters and
        inducing inputs of the first fit and only adds the new samples' sums.
        Ignored with ``optimizer=None``.

    Notes
    -----
    X and y may be dask arrays chunked by rows (the ``cluster`` extra):
    the bound's sums are then computed where the chunks live and reduced by
    dask, on the default distributed client if there is one, and no process
    holds the training rows; ``predict`` of a dask array returns dask arrays.
    See the user guide, "Past one machine".

    Attributes
    ----------
    inducing_points_ : ndarray of shape (M_u, n_features)
        The inducing inputs Z.
    log_marginal_likelihood_value_ : float
        The bound at ``kernel_.theta``.
    kernel_, noise_variance_, X_train_, y_train_, n_outputs_, n_features_in_
        As in :class:`NonholonomicGPRegressor` (and ``feature_names_in_``);
        ``X_train_`` and ``y_train_`` are the dask arrays themselves after a
        fit on dask arrays. After :meth:`partial_fit` the samples are kept as
        the batches they came in, and ``X_train_`` and ``y_train_`` are
        joined when first read.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.gaussian_process.kernels import RBF, WhiteKernel
    >>> from sknhgp import SparseNonholonomicGPRegressor
    >>> from sknhgp.systems import Unicycle
    >>> system = Unicycle(n_train=400)
    >>> X, y = system.training_data(random_state=0)
    >>> gp = SparseNonholonomicGPRegressor(
    ...     1.0 * RBF([1.0] * 3) + WhiteKernel(1e-2), constraint=system.constraint,
    ...     n_inducing=40, random_state=0).fit(X, y)
    >>> gp.inducing_points_.shape
    (40, 3)
    >>> mean = gp.predict(X[:5])
    >>> bool(np.abs(np.einsum("ikn,in->ik", system.constraint(X[:5]), mean)).max() < 1e-12)
    True
    """

    _parameter_constraints: dict = {
        **BaseProjectedGP._parameter_constraints,
        "n_inducing": [Interval(Integral, 1, None, closed="left")],
        "inducing_points": [StrOptions({"kmeans", "subset"}), "array-like"],
        "optimize_inducing": ["boolean"],
        "refit_every": [Interval(Integral, 1, None, closed="left"), None],
    }

    def __init__(
        self,
        kernel: Kernel | None = None,
        *,
        constraint: Constraint | None = None,
        metric: Field | None = None,
        prior_mean: Field | None = None,
        n_inducing: int = 256,
        inducing_points: str | ArrayLike = "kmeans",
        optimize_inducing: bool = False,
        alpha: float | ArrayLike = 1e-10,
        optimizer: Optimizer = "fmin_l_bfgs_b",
        n_restarts_optimizer: int = 0,
        normalize_y: bool = False,
        copy_X_train: bool = True,
        n_targets: int | None = None,
        random_state: RandomState = None,
        verbose: int = 0,
        output_covariance: str = "shared",
        refit_every: int | None = None,
    ) -> None:
        super().__init__(
            kernel,
            constraint=constraint,
            metric=metric,
            prior_mean=prior_mean,
            alpha=alpha,
            optimizer=optimizer,
            n_restarts_optimizer=n_restarts_optimizer,
            normalize_y=normalize_y,
            copy_X_train=copy_X_train,
            n_targets=n_targets,
            random_state=random_state,
            verbose=verbose,
            output_covariance=output_covariance,
        )
        self.n_inducing = n_inducing
        self.inducing_points = inducing_points
        self.optimize_inducing = optimize_inducing
        self.refit_every = refit_every

    def _reads_X_as_numbers(self):
        return True  # the inducing inputs live in the space of X

    def _fit(self, X, y):
        """In process, or on dask arrays of rows (see :mod:`._distributed`)."""
        from ._distributed import DistributedSparseModel, prepare  # it builds on this module

        for name, value in (("X", X), ("y", y)):
            check_not_dask_frame(value, name)
        if not (is_dask_array(X) or is_dask_array(y)):
            return super()._fit(X, y)
        kernel, constraint, metric = self._initial_objects()
        data = prepare(self, X, y, constraint, metric)
        parameters = self._make_parameters(data, kernel, constraint, metric)
        model = DistributedSparseModel(data, parameters)
        posterior, attributes = self._infer(model, data, parameters, data.spec.one_dimensional)
        self.__dict__.pop("feature_names_in_", None)  # as validate_data for unnamed columns
        return {
            "X_train_": data.X,
            "y_train_": data.Y[:, 0] if data.spec.one_dimensional else data.Y,
            "n_outputs_": data.n_outputs,
            "n_features_in_": data.X.shape[1],
            "_posterior": posterior,
            **attributes,
        }

    def _inducing_inputs(self, X):
        """Z: given, all of X, a random subset or k-means centres."""
        if not isinstance(self.inducing_points, str):
            Z = np.asarray(self.inducing_points, dtype=np.float64)
            if Z.ndim != 2 or Z.shape[1] != X.shape[1] or not np.all(np.isfinite(Z)):
                raise ValueError(
                    f"inducing_points must be a finite array of shape (n, {X.shape[1]}); "
                    f"got shape {Z.shape}"
                )
            return Z.copy()
        # np.asarray: X may be a dask array, of which only these rows are computed
        if self.n_inducing >= X.shape[0]:
            return np.array(X, dtype=np.float64)
        rng = check_random_state(self.random_state)
        if self.inducing_points == "subset":
            chosen = np.sort(rng.choice(X.shape[0], self.n_inducing, replace=False))
            return np.asarray(X[chosen], dtype=np.float64)
        # k-means on at most 40 points per centre: the centres barely move beyond
        sample = (
            X
            if X.shape[0] <= 40 * self.n_inducing
            else X[rng.choice(X.shape[0], 40 * self.n_inducing, replace=False)]
        )
        sample = np.asarray(sample, dtype=np.float64)
        seed = rng.randint(np.iinfo(np.int32).max)
        return KMeans(self.n_inducing, n_init=1, random_state=seed).fit(sample).cluster_centers_

    def _make_parameters(self, data, kernel, constraint, metric):
        if not (isinstance(self.output_covariance, str) and self.output_covariance == "shared"):
            raise ValueError(
                f"{type(self).__name__} supports output_covariance='shared' only; got "
                f"{describe_structure(self.output_covariance)}. Use NonholonomicGPRegressor (exact) for "
                "a learned output covariance."
            )
        prior = OutputPrior.initial("shared", kernel, data.n_outputs)
        parameters = Parameters(prior, constraint, metric, self._inducing_inputs(data.X))
        if parameters.constants:
            raise ValueError(
                f"{type(self).__name__} does not learn constants of the constraint or "
                f"metric ({', '.join(name for _, name, _ in parameters.constants)}): set "
                "their bounds to 'fixed', or learn them with NonholonomicGPRegressor on a "
                "subset."
            )
        if self.optimize_inducing:  # within the data's range widened by its width
            low, high = (np.asarray(v) for v in (data.X.min(axis=0), data.X.max(axis=0)))
            width = np.maximum(high - low, 1e-12)
            parameters.inducing_bounds = np.stack([low - width, high + width], axis=1)
        return parameters

    def _make_model(self, data, parameters):
        return SparseModel(data, parameters)

    @_fit_context(prefer_skip_nested_validation=True)
    def partial_fit(self, X: ArrayLike, y: ArrayLike) -> "SparseNonholonomicGPRegressor":
        """Add samples to the model, updating the bound's sums rather than refitting.

        The first call (on an unfitted estimator) is :meth:`fit`. Later calls
        add the samples at the current hyperparameters and inducing inputs:
        Titsias' bound and the posterior of the inducing values are sums over
        the samples, which a fit keeps, so b new samples add their own terms,
        O(b r M_u^2) for the cross kernel's products, and the
        (M_u n) x (M_u n) matrix Sigma is factored again, O((M_u n)^3): the
        cost does not grow with N, and the old samples are not read. The
        result is the model that :meth:`fit` with ``optimizer=None``, the
        same kernel and ``inducing_points=inducing_points_`` gives on all the
        samples, to rounding. With ``refit_every`` the hyperparameters (and,
        with ``optimize_inducing``, the inducing inputs) are re-optimised
        every so many samples, on all of them. With ``normalize_y`` the
        normalisation (offset and scale) is the one of the first fit, kept:
        later samples are centred and scaled as the first batch was.

        Like :meth:`fit` the call is all-or-nothing: if it raises (bad input,
        an exception in a callable, a matrix that does not factor) the
        estimator is left exactly as it was. A model fitted on dask arrays
        takes no partial_fit.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            New configurations, of the fitted number of features.
        y : array-like of shape (n_samples, n_outputs) or (n_samples,)
            Their observations, of the fitted shape.

        Returns
        -------
        self : object
            The updated estimator.

        Examples
        --------
        >>> import numpy as np
        >>> from sklearn.gaussian_process.kernels import RBF, WhiteKernel
        >>> from sknhgp import SparseNonholonomicGPRegressor
        >>> rng = np.random.default_rng(0)
        >>> X = rng.uniform(-2, 2, size=(400, 1))
        >>> y = np.sin(X[:, 0]) + 0.1 * rng.normal(size=400)
        >>> params = dict(kernel=RBF() + WhiteKernel(1e-2), n_inducing=20, optimizer=None)
        >>> gp = SparseNonholonomicGPRegressor(**params, random_state=0)
        >>> gp = gp.partial_fit(X[:300], y[:300]).partial_fit(X[300:], y[300:])
        >>> refit = SparseNonholonomicGPRegressor(
        ...     **params, inducing_points=gp.inducing_points_).fit(X, y)
        >>> bool(np.allclose(gp.predict(X), refit.predict(X), rtol=1e-10, atol=0))
        True
        """
        from ._sparse_online import GrownSparseModel, sparse_partial_fit_attributes

        if "_posterior" not in self.__dict__:
            return self._all_or_nothing(self._fit, X, y)
        self._all_or_nothing(sparse_partial_fit_attributes, self, X, y)
        if isinstance(self._model, GrownSparseModel):  # the samples are the model's batches
            self.__dict__.pop("X_train_", None)
            self.__dict__.pop("y_train_", None)
        return self

    def __getattr__(self, name):
        # X_train_ and y_train_ of a model grown by partial_fit: joined from its
        # batches on first access (see _sparse_online)
        from ._sparse_online import GrownSparseModel

        model = self.__dict__.get("_model")
        if name not in ("X_train_", "y_train_") or not isinstance(model, GrownSparseModel):
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        X_train, y_train, _ = model.joined
        return X_train if name == "X_train_" else y_train
