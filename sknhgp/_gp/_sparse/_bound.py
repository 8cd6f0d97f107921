"""Titsias' collapsed bound of the sparse NH GP and its gradient, from sums over rows."""

from dataclasses import dataclass
from functools import partial

import numpy as np
from scipy.linalg import cholesky
from scipy.linalg.blas import dtrmm
from scipy.linalg.lapack import dtrtri

from ..._linalg._cross_gradient import (
    cross_kernel,
    cross_kernel_input_gradient,
    diag_kernel_gradient,
)
from ..._linalg._kernel_gradient import contract, contract_inputs
from ..._linalg._likelihood import LOG_2PI, off_distribution_term
from ..._linalg._noise import signal_kernel, white_noise
from .._guards import off_distribution_statistic
from ._sigma import BoundSums, Whitening, whitened_solution

# Added to K_uu, relative to its largest entry: the smallest of these that factors.
_JITTERS = (1e-10, 1e-8, 1e-6)
# The cross kernels the bound's pass keeps for the gradient's, at most (bytes).
_KEPT_BYTES = 2**28
# The gradient's products W'_r a_i are combined by chunks of columns of this
# many entries (2 MB), which the combination reads back from cache.
_CHUNK_ENTRIES = 2**18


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
    L_sigma: np.ndarray  # Cholesky of Sigma, (M_u rho) x (M_u rho)
    beta: np.ndarray  # Sigma^{-1} c, shape (M_u, rho): the inducing values of h (g = L h)
    log_likelihood: float
    gradient: np.ndarray | None  # in the kernel's theta (and Z)
    off_distribution: tuple  # (statistic, dof) of check_off_distribution
    at: "Whitening | None" = None  # the kernel, Z and L_uu^-1 the sums were taken with
    sums: "BoundSums | None" = None  # the rows' sums, to which more rows add
    factor_gradient: np.ndarray | None = None  # d bound / d L, (n, rho), with a factor L


def whitened_cross(rows, at, whitened=None, kernel=None):
    """The block's cross kernel K_uf = k(Z, X) and Kw = L_uu^{-1} K_uf (columns a_i).

    Kw is one triangular product (half a general one), by the transposes so
    that BLAS reads K_uf in place. ``whitened`` and ``kernel`` are arrays of
    their shape to fill; given Kw's alone, K_uf is made in it and overwritten
    (None is returned for it).
    """
    if whitened is None:
        K = cross_kernel(at.kernel, at.Z, rows.X, out=kernel)
        return K, dtrmm(1.0, at.L_inv, K.T, side=1, lower=1, trans_a=1).T
    if kernel is None:
        K = None
        cross_kernel(at.kernel, at.Z, rows.X, out=whitened)
    else:
        K = cross_kernel(at.kernel, at.Z, rows.X, out=kernel)
        np.copyto(whitened, K)
    dtrmm(1.0, at.L_inv, whitened.T, side=1, lower=1, trans_a=1, overwrite_b=1)
    return K, whitened


def unwhitened(at, adj_Kw):
    """L_uu^-T adj_Kw: the adjoint of K_uf from that of Kw (``adj_Kw`` C-ordered,
    overwritten). One triangular product, by the transposes, as in :func:`whitened_cross`."""
    return dtrmm(1.0, at.L_inv, adj_Kw.T, side=1, lower=1, overwrite_b=1).T


def weighted_grams(A, weights, half=None):
    """A diag(w_r) A^T for every row w_r of ``weights``, shape (r, M, M).

    A row of one sign is a symmetric product (B^T B, B = A sqrt|w_r|: half the
    multiply-adds, B in ``half`` if given, an array of A's shape); the rows
    that change sign are one stacked product.
    """
    grams = np.empty((len(weights), len(A), len(A)))
    positive, negative = np.all(weights >= 0, axis=1), np.all(weights <= 0, axis=1)
    for r in np.flatnonzero(positive | negative):
        # one weight (to rounding: the trace of P at constant rank): A A^T, scaled
        if np.ptp(weights[r]) <= 1e-14 * np.abs(weights[r, 0]):
            grams[r] = weights[r].mean() * (A @ A.T)
            continue
        half = np.multiply(A, np.sqrt(np.abs(weights[r])), out=half)
        grams[r] = half @ half.T if positive[r] else -(half @ half.T)
    mixed = ~(positive | negative)
    if mixed.any():
        stacked = (weights[mixed][:, None, :] * A).reshape(-1, A.shape[1])
        grams[mixed] = (stacked @ A.T).reshape(-1, len(A), len(A))
    return grams


class Arena:
    """Arrays reused by name: a fresh array of tens of MB costs its page faults
    at every use, so the blocks of a pass, and inside
    :meth:`~._rows.InMemoryRows.reusing` the optimiser's evaluations, fill the
    same memory."""

    def __init__(self):
        self.held = {}

    def __call__(self, name, shape):
        """An uninitialised C-ordered array of ``shape`` in the memory of ``name``."""
        size = int(np.prod(shape))
        if name not in self.held or self.held[name].size < size:
            self.held[name] = np.empty(size)
        return self.held[name][:size].reshape(shape)


class Kept:
    """Each block's Kw and K_uf from the bound's pass, for the gradient's, while
    they fit in ``budget`` bytes: the gradient's pass then evaluates neither
    the whitening nor the kernel again (the data are read once). Kw is kept
    first, for as many blocks as fit, then K_uf: evaluating the kernel again
    costs O(M_u d) a row, the whitening O(M_u^2). ``widths`` are the blocks'
    numbers of rows."""

    def __init__(self, widths, arena, budget=None):
        self.widths, self.arena = widths, arena
        self.budget = _KEPT_BYTES if budget is None else budget
        self.blocks, self.n_kept = [None] * len(widths), None

    def _plan(self, n_inducing):
        """(blocks that keep Kw, blocks that keep K_uf too): leading ones."""
        sizes = np.cumsum([8 * n_inducing * width for width in self.widths])
        n_whitened = int(np.searchsorted(sizes, self.budget, side="right"))
        spare = self.budget - (sizes[n_whitened - 1] if n_whitened else 0)
        return n_whitened, int(np.searchsorted(sizes, spare, side="right"))

    def room(self, block, n_inducing):
        """Arrays for the ``block``-th block's Kw and K_uf (None: not kept; for Kw
        then a scratch array the next block reuses)."""
        if self.n_kept is None:
            self.n_kept = self._plan(n_inducing)
        shape = (n_inducing, self.widths[block])
        if block >= self.n_kept[0]:
            return self.arena("Kw", shape), None
        kernel = self.arena(("K", block), shape) if block < self.n_kept[1] else None
        return self.arena(("Kw", block), shape), kernel

    def keep(self, block, K, Kw):
        if block < self.n_kept[0]:
            self.blocks[block] = (K if block < self.n_kept[1] else None, Kw)

    def take(self, block):
        """The (K_uf or None, Kw) of the ``block``-th block (None if not kept), released."""
        arrays, self.blocks[block] = self.blocks[block], None
        return arrays


def bound_statistics(rows, at, keep=None, block=None):
    """One block's sums of the bound: the whitened Sigma's parts, c_w and the
    scalars; ``keep`` (a :class:`Kept`) receives the ``block``-th block's cross kernel."""
    noise = at.noise_var + rows.noise_floor
    D = 1.0 / noise
    K, Kw = whitened_cross(rows, at, *(() if keep is None else keep.room(block, len(at.Z))))
    half = None
    if keep is not None:
        keep.keep(block, K, Kw)
        half = keep.arena("half", Kw.shape)
    off_value, off_weight = off_distribution_term(rows.rank, noise, rows.off_energy)
    k_diag = at.kernel.diag(rows.X) if at.stationary_diag is None else at.stationary_diag[0]
    prior = D * (k_diag - at.noise_var)  # D_i k(q_i, q_i)
    return {
        "parts": weighted_grams(Kw, rows.functions * D, half),  # sum_i D_i f_r(i) a_i a_i^T
        "c_w": Kw @ (D[:, None] * rows.V),
        "prior_functions": rows.functions @ prior,  # sum_i D_i k(q_i, q_i) functions[r, i]
        "data": np.sum(D * rows.z_energy),
        "log_noise": np.sum(rows.m * np.log(noise)),
        "n_reduced": np.sum(rows.m),
        "off_value": off_value,
        "off_weight": off_weight,
        "off_distribution": np.array(off_distribution_statistic(rows.rank, rows.off_energy, noise)),
    }


def _whitened_adjoint(adjoint, Kw, rows, D, arena):
    """adj_Kw[:, i] = D_i (beta_w v_i + 2 W'(i) a_i), W'(i) = sum_r f_r(i) W'_r,
    for every column a_i of Kw, and a_i^T (beta_w v_i + W'(i) a_i), which the
    adjoint of D_i reads.

    By chunks of columns, each one GEMM of [W'_1 ... W'_r beta_w] with the
    chunk's a_i 2 D_i f_r(i), stacked over r, and D_i v_i: the r products are
    combined inside the GEMM, and the chunk is dotted with a_i while it is in
    cache.
    """
    functions, (n_u, width) = rows.functions, Kw.shape
    n_functions, n = len(functions), rows.V.shape[1]
    adj = arena("adj_Kw", Kw.shape)
    weights = 2.0 * D * functions  # (r, B)
    DV = (D[:, None] * rows.V).T  # (n, B)
    dotted = np.empty(width)  # a_i^T adj_i / D_i = a_i^T beta_w v_i + 2 a_i^T W'(i) a_i
    projected = np.empty(width)  # a_i^T beta_w v_i
    step = max(1, _CHUNK_ENTRIES // ((n_functions + 1) * n_u + n))
    for start in range(0, width, step):
        columns = slice(start, min(start + step, width))
        a = Kw[:, columns]
        stacked = arena("stacked", (n_functions * n_u + n, columns.stop - columns.start))
        for r, weight in enumerate(weights[:, columns]):
            np.multiply(a, weight, out=stacked[r * n_u : (r + 1) * n_u])
        stacked[n_functions * n_u :] = DV[:, columns]
        total = np.matmul(adjoint.combination, stacked, out=adj[:, columns])
        dotted[columns] = np.einsum("pi,pi->i", a, total)
        projected[columns] = np.einsum("ji,ij->i", adjoint.beta_w.T @ a, rows.V[columns])
    return adj, 0.5 * (dotted / D + projected)


def _row_traces(rows, adjoint):
    """tr(C_i W C_i^T) of each row: the reduced prior variance per unit of k
    (``rows.traces`` exactly, for W = I)."""
    if adjoint.at.factor is None:
        return rows.traces
    return adjoint.trace_weights @ rows.functions


def _diag_gradient(at, X):
    """k(x_i, x_i) and its gradient in theta, shapes (B,) and (B, p) (for a
    stationary kernel the one point's of ``at``, the same at every x)."""
    if at.stationary_diag is None:
        return diag_kernel_gradient(at.kernel, X)
    k, dk = at.stationary_diag
    return np.broadcast_to(k, (len(X),)), np.broadcast_to(dk, (len(X), dk.shape[1]))


def gradient_statistics(rows, solution, kept=None, arena=None):
    """One block's sums of the gradient (see :func:`_bound_gradient`), given the
    :class:`WhitenedSolution` of the first pass (and the block's ``kept``
    (K_uf or None, Kw) from it, and an :class:`Arena` for its products, if at hand).

    The bound's adjoint of Kw is adj_Kw[:, i] = D_i (beta_w v_i + 2 W'(i) a_i),
    W'(i) = sum_r f_r(i) W'_r: one GEMM by chunk of the block (see
    :func:`_whitened_adjoint`). The
    kernel's parameters see adj_uf = L^-T adj_Kw, one triangular product,
    contracted in closed form with the kernel's derivatives
    (:func:`~sknhgp._linalg._kernel_gradient.contract`), never a (M_u, B, p) tensor.

    Everything up to adj_Kw stays whitened: the adjoint of D_i takes
    v_i^T beta_w^T a_i and a_i^T W'(i) a_i from whitened factors. Unwhitened
    (L^-T W'_r and L^-T beta_w contracted with k_i = L a_i) they are the same
    numbers with a rounding cond(L_uu) times larger (5e4 at cond(K_uu) = 2e9),
    and so is the kernel's term, its adjoint formed as sum_r f_r (L^-T W'_r) Kw:
    near the optimum of the disk's 2e4 points with 32 inducing points, such a
    gradient moved by 8e-5 with the split of the rows into blocks or dask
    chunks, the whitened one by 2e-7. A product with L^-T [W'_1 ... W'_r beta_w]
    formed first (the noise's term then from the first pass's sums) saves the
    triangular product, but its gradient differed from the whitened one by
    2.3e-4 there (by 5e-6 of a gradient of 3e5 at cond(K_uu) = 1e3).
    """
    adjoint = solution.adjoint
    at = adjoint.at
    arena = Arena() if arena is None else arena
    shape = (len(at.Z), len(rows.X))
    if kept is None:
        K, Kw = whitened_cross(rows, at, arena("Kw", shape), arena("K", shape))
    else:
        K, Kw = kept
        K = cross_kernel(at.kernel, at.Z, rows.X, out=arena("K", shape)) if K is None else K
    D = 1.0 / (at.noise_var + rows.noise_floor)
    traces = _row_traces(rows, adjoint)
    k_diag, dk_diag = _diag_gradient(at, rows.X)
    k_diag, dk_diag = k_diag - at.noise_var, dk_diag - at.noise_grad
    adj_Kw, quadratic = _whitened_adjoint(adjoint, Kw, rows, D, arena)
    adj_D = quadratic - 0.5 * rows.z_energy + 0.5 * rows.m / D - 0.5 * traces * k_diag
    adj_uf = unwhitened(at, adj_Kw)
    sums = {
        "kernel": contract(at.kernel, at.Z, adj_uf, K, rows.X) - 0.5 * (D * traces) @ dk_diag,
        "noise": -np.sum(adj_D * D * D),  # dD/ds^2 = -D^2 (D**2 would overflow first)
    }
    if adjoint.inducing:  # k(z_p, x_i) moves with z_p
        sums["Z"] = contract_inputs(at.kernel, at.Z, rows.X, adj_uf, K)
    return sums


def sparse_bound(rows, kernel, Z, eval_gradient=False, inducing_gradient=False, factor=None):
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
        ``inducing_gradient``, in Z (raveled) after them; with a ``factor``,
        d bound / d factor in the fit's ``factor_gradient``.
    factor : ndarray of shape (n, rho), default=None
        L of a learned output covariance W = L L^T: g = L h, h ~ GP(0, k I_rho).
        The rows' sums do not depend on it: it enters Sigma_w by the
        congruence (I (x) L)^T S (I (x) L) (see :func:`solved`).
    """
    noise_var, noise_grad = white_noise(kernel)
    if noise_var + rows.min_noise_floor <= 0:
        raise np.linalg.LinAlgError("the sparse bound needs a positive noise variance")
    K_uu, dK_uu = signal_kernel(kernel, Z, eval_gradient)
    L_uu, dK_uu, jitter = _factor_inducing(K_uu, dK_uu)
    at = Whitening(kernel, Z, _inverse_factor(L_uu), noise_var, noise_grad, factor)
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
        - 0.5 * solution.trace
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
        solution.factor_gradient,
    )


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
