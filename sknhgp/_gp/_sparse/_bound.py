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
from ._axes import (
    AxisAdjoint,
    axis_grams,
    axis_mix,
    axis_whitened_adjoint,
    whitened_solution_of,
)
from ._sigma import BoundSums, Whitening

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

    L_uus: list  # Cholesky of every term's K_uu + jitter
    L_sigma: np.ndarray  # Cholesky of Sigma, sum_r M_u rho_r square
    betas: list  # Sigma^{-1} c, (M_u, rho_r) per term: h_r's inducing values (g = sum_r L_r h_r)
    log_likelihood: float
    gradient: np.ndarray | None  # in the kernels' thetas (and Z)
    off_distribution: tuple  # (statistic, dof) of check_off_distribution
    at: "Whitening | None" = None  # the kernels, Z and L_uu^-1 the sums were taken with
    sums: "BoundSums | None" = None  # the rows' sums, to which more rows add
    factor_gradients: list | None = None  # d bound / d L_r, (n, rho_r), per term (None: W_r = I)

    def is_finite(self):
        """The bound and every posterior weight are finite numbers."""
        return bool(
            np.isfinite(self.log_likelihood) and all(np.isfinite(b).all() for b in self.betas)
        )


def whitened_cross(rows, at, whitened=None, kernel=None):
    """The block's cross kernel K_uf = k(Z, X) and Kw = L_uu^{-1} K_uf (columns a_i),
    each term's k_r(Z, X) in its rows (see :class:`~._sigma.Whitening`).

    Kw is one triangular product per term (half a general one), by the
    transposes so that BLAS reads K_uf in place. ``whitened`` and ``kernel``
    are arrays of their shape to fill; given Kw's alone, K_uf is made in it and
    overwritten (None is returned for it).
    """
    if whitened is None:
        whitened, kernel = np.empty((2, at.n_stacked, len(rows.X)))
    for k_r, L_inv, term in zip(at.kernels, at.L_invs, at.term_rows()):
        if kernel is None:
            cross_kernel(k_r, at.Z, rows.X, out=whitened[term])
        else:
            cross_kernel(k_r, at.Z, rows.X, out=kernel[term])
            np.copyto(whitened[term], kernel[term])
        dtrmm(1.0, L_inv, whitened[term].T, side=1, lower=1, trans_a=1, overwrite_b=1)
    return kernel, whitened


def unwhitened(at, adj_Kw):
    """L_uu^-T adj_Kw: the adjoint of K_uf from that of Kw (``adj_Kw`` C-ordered,
    overwritten). One triangular product per term, by the transposes, as in
    :func:`whitened_cross`."""
    for L_inv, term in zip(at.L_invs, at.term_rows()):
        dtrmm(1.0, L_inv, adj_Kw[term].T, side=1, lower=1, overwrite_b=1)
    return adj_Kw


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


def bound_statistics(rows, at, pairs, keep=None, block=None):
    """One block's sums of the bound: the whitened Sigma's parts, c_w and the
    scalars; ``keep`` (a :class:`Kept`) receives the ``block``-th block's cross
    kernel. With terms of one output each (``at.axes``) the parts are the
    Grams of :func:`~._axes.axis_grams`, P_i[a_r, a_s] from ``pairs``' mix."""
    noise = at.noise_var + rows.noise_floor
    D = 1.0 / noise
    K, Kw = whitened_cross(rows, at, *(() if keep is None else keep.room(block, at.n_stacked)))
    half = None
    if keep is not None:
        keep.keep(block, K, Kw)
        half = keep.arena("half", Kw.shape)
    off_value, off_weight = off_distribution_term(rows.rank, noise, rows.off_energy)
    # D_i k_r(q_i, q_i) of every term (the first's without the noise)
    priors = [
        D * (kernel.diag(rows.X) if diag is None else diag[0])
        for kernel, diag in zip(at.kernels, at.stationary_diags)
    ]
    priors[0] -= D * at.noise_var
    if at.axes is None:
        parts = weighted_grams(Kw, rows.functions * D, half)  # sum_i D_i f_r(i) a_i a_i^T
    else:
        parts = axis_grams(Kw, (axis_mix(pairs, at.axes) @ rows.functions) * D, half)
    return {
        "parts": parts,
        "c_w": Kw @ (D[:, None] * rows.V),
        # sum_i D_i k_t(q_i, q_i) functions[r, i] of every term t, (R, r)
        "prior_functions": np.stack([rows.functions @ prior for prior in priors]),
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
    """tr(C_i W_r C_i^T) of each row and term, (R, B): the reduced prior
    variance per unit of k_r (``rows.traces`` exactly, for W_r = I)."""
    return np.stack(
        [
            rows.traces if L is None else weights @ rows.functions
            for L, weights in zip(adjoint.at.factors, adjoint.trace_weights)
        ]
    )


def _diag_gradient(kernel, stationary, X):
    """k(x_i, x_i) and its gradient in theta, shapes (B,) and (B, p) (for a
    stationary kernel ``stationary``, the one point's, the same at every x)."""
    if stationary is None:
        return diag_kernel_gradient(kernel, X)
    k, dk = stationary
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
    shape = (at.n_stacked, len(rows.X))
    if kept is None:
        K, Kw = whitened_cross(rows, at, arena("Kw", shape), arena("K", shape))
    else:
        K, Kw = kept
        if K is None:
            K = arena("K", shape)
            for kernel, term in zip(at.kernels, at.term_rows()):
                cross_kernel(kernel, at.Z, rows.X, out=K[term])
    D = 1.0 / (at.noise_var + rows.noise_floor)
    traces = _row_traces(rows, adjoint)  # (R, B)
    diagonals = [
        _diag_gradient(kernel, stationary, rows.X)
        for kernel, stationary in zip(at.kernels, at.stationary_diags)
    ]
    k_first, dk_first = diagonals[0]  # the noise is the first term's
    diagonals[0] = (k_first - at.noise_var, dk_first - at.noise_grad)
    H = None
    if isinstance(adjoint, AxisAdjoint):
        adj_Kw, quadratic, H = axis_whitened_adjoint(adjoint, Kw, rows, D, arena)
    else:
        adj_Kw, quadratic = _whitened_adjoint(adjoint, Kw, rows, D, arena)
    prior = sum(trace * k for trace, (k, _) in zip(traces, diagonals))
    adj_D = quadratic - 0.5 * rows.z_energy + 0.5 * rows.m / D - 0.5 * prior
    adj_uf = unwhitened(at, adj_Kw)
    terms = list(zip(at.kernels, at.term_rows(), traces, diagonals))
    sums = {
        "kernel": np.concatenate(
            [
                contract(kernel, at.Z, adj_uf[term], K[term], rows.X) - 0.5 * (D * trace) @ dk
                for kernel, term, trace, (_, dk) in terms
            ]
        ),
        "noise": -np.sum(adj_D * D * D),  # dD/ds^2 = -D^2 (D**2 would overflow first)
    }
    if H is not None:  # H's diagonal blocks, where the first pass's sums do not give them
        sums["H"] = H
    if adjoint.inducing:  # k_r(z_p, x_i) moves with z_p
        sums["Z"] = sum(
            contract_inputs(kernel, at.Z, rows.X, adj_uf[term], K[term])
            for kernel, term, _, _ in terms
        )
    return sums


def sparse_bound(rows, terms, Z, eval_gradient=False, inducing_gradient=False):
    """Collapsed evidence lower bound of the sparse NH GP and its gradient.

    Parameters
    ----------
    rows : InMemoryRows or a distributed equivalent
        The training points: ``rows.total(statistics)`` sums a function of
        :class:`BoundRows` over all of them, and ``rows.min_noise_floor`` is
        the smallest alpha.
    terms : list of (Kernel, ndarray of shape (n, rho_r) or None)
        The prior's terms (k_r, L_r): g = sum_r L_r h_r, h_r ~ GP(0, k_r I)
        (None: L_r = I); the first kernel carries the WhiteKernel noise. The
        rows' sums do not depend on the L_r: they enter Sigma_w by a
        congruence of its blocks (see :func:`solved`).
    Z : ndarray of shape (M_u, d)
        The inducing inputs, shared by the terms.
    eval_gradient : bool
        Also the gradient in the kernels' log-hyperparameters (concatenated)
        and, with ``inducing_gradient``, in Z (raveled) after them; and
        d bound / d L_r in the fit's ``factor_gradients``.
    """
    kernels, factors = zip(*terms)
    noise_var, noise_grad = white_noise(kernels[0])
    if noise_var + rows.min_noise_floor <= 0:
        raise np.linalg.LinAlgError("the sparse bound needs a positive noise variance")
    factored = [_factor_inducing(*signal_kernel(kernel, Z, eval_gradient)) for kernel in kernels]
    L_uus, dK_uus, jitters = (list(part) for part in zip(*factored))
    L_invs = tuple(_inverse_factor(L_uu) for L_uu in L_uus)
    at = Whitening(kernels, Z, L_invs, noise_var, noise_grad, factors)
    first = partial(bound_statistics, at=at, pairs=rows.pairs)
    solve = partial(
        whitened_solution_of,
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
            gradient_sums, solution.adjoint, dK_uus, jitters if inducing_gradient else None
        )
        gradient[: len(noise_grad)] += noise_grad * sums["off_weight"]
    return finished_fit(L_uus, at, solution, gradient)


def finished_fit(L_uus, at, solution, gradient=None):
    """The :class:`SparseFit` of a :class:`WhitenedSolution`: the bound from its
    sums, and Sigma's factor and beta unwhitened."""
    sums, layout = solution.sums, solution.layout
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
    # L_Sigma = (blockdiag_r L_uu,r (x) I_rho_r) L_w: for each term one product of
    # L_uu,r with its rows of L_w grouped by inducing point, a factor rho_r fewer
    # flops than with the Kronecker product itself
    L_sigma = np.empty_like(solution.L_w)
    for L_uu, rows in zip(L_uus, layout.h):
        part = solution.L_w[rows]
        L_sigma[rows] = (L_uu @ part.reshape(layout.n_u, -1)).reshape(part.shape)
    betas = [L_inv.T @ beta for L_inv, beta in zip(at.L_invs, layout.split(solution.beta_w))]
    return SparseFit(
        L_uus,
        L_sigma,
        betas,
        float(bound),
        gradient,
        (float(statistic), int(dof)),
        at,
        sums,
        solution.factor_gradients,
    )


def _bound_gradient(sums, adjoint, dK_uus, jitters=None):
    """Gradient of the bound (without the off-distribution term), in whitened form.

    The bound depends on K_uf and K_uu only through the whitened cross kernel
    Kw = L_uu^{-1} K_uf (columns a_i), and its
    adjoint adj_Kw involves only Sigma_w^{-1} (Sigma_w >= I). A hyperparameter
    moves Kw by dKw = L^{-1} dK_uf - Phi(L^{-1} dK_uu L^-T) Kw, Phi taking the lower
    triangle with half the diagonal (the derivative of a Cholesky factor), so
    the gradient is sum((L^-T adj_Kw) * dK_uf) - sum(Phi(L^-1 dK_uu L^-T) * adj_Kw Kw^T).
    Through K_uu^{-1} instead (the textbook adjoint of K_uu), the second term
    loses its digits once K_uu is nearly singular: 10% error at cond 1e14.
    ``sums`` are the blocks' :func:`gradient_statistics`. With several terms
    K_uu is block diagonal: each term's theta sees its own block of H.

    Returns the gradient in the kernels' log-hyperparameters, followed, given
    the ``jitters`` of every term's K_uu, by the one in the inducing inputs Z,
    which needs the adjoint of K_uu itself, -L^-T Phi(adj_Kw Kw^T) L^-1
    (symmetrised): moving one z_p is a large step in whitened coordinates when
    K_uu is nearly singular, and this part stays a difference of large terms.
    """
    at = adjoint.at
    grad = sums["kernel"].copy()
    grad[: len(at.noise_grad)] += sums["noise"] * at.noise_grad
    inducing = None if jitters is None else sums["Z"].copy()
    start = 0
    terms = zip(at.kernels, at.L_invs, dK_uus, at.term_rows())
    for r, (kernel, L_inv, dK_uu, term) in enumerate(terms):
        H = sums["H"][r] if adjoint.H is None else adjoint.H[term, term]
        # Kw moves with K_uu through L_uu: d bound = -sum(Phi(L^-1 dK_uu L^-T) * H)
        H_lower = np.tril(H, -1) + 0.5 * np.diag(np.diag(H))
        for k in range(dK_uu.shape[2]):
            grad[start + k] -= np.sum((L_inv @ dK_uu[:, :, k] @ L_inv.T) * H_lower)
        start += dK_uu.shape[2]
        if inducing is None:
            continue
        adj_uu = -L_inv.T @ H_lower @ L_inv
        adj_uu = 0.5 * (adj_uu + adj_uu.T)
        # K_uu[p, q] moves with z_p and z_q; the jitter with k(z_l, z_l), l its largest
        dK_zz = cross_kernel_input_gradient(kernel, at.Z, at.Z)  # d k(z_p, z_q) / d z_p
        inducing += np.einsum("pq,pqd->pd", adj_uu + adj_uu.T, dK_zz)
        factor, largest = jitters[r]
        inducing[largest] += factor * np.trace(adj_uu) * 2 * dK_zz[largest, largest]
    return grad if inducing is None else np.concatenate([grad, inducing.ravel()])
