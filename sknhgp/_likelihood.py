"""Gaussian likelihood of vector observations in reduced coordinates.

Observation model: y_i = f(q_i) + eta_i with f(q_i) in D_{q_i} and ambient noise
eta_i ~ N(0, s_i^2 I_n). Rotating y_i into the adapted frame [W_i U_i] of q_i is
orthogonal, so the likelihood splits exactly into

* the reduced part z_i = U_i^T (y_i - mean_i): jointly Gaussian with covariance
  G = [k(q_i, q_j) U_i^T U_j] + diag(s_i^2), an (M x M) matrix, M = sum_i m_i;
* the off-distribution part w_i = W_i^T y_i: pure noise, N(0, s_i^2 I_{r_i}).

This is the ambient (N n) x (N n) likelihood of the paper's kernel
K_NH = P(q) k(q, q') P(q') plus noise, computed with one Cholesky of G. When all
points share one frame (no constraint, or A constant in q) G = (K + S) (x) I_m
and the Cholesky is of the N x N matrix K + S alone.
"""

from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_solve, cholesky, lapack, solve_triangular

LOG_2PI = np.log(2 * np.pi)


class ReducedCholesky:
    """Lower Cholesky factor of G, stored as L (x) I_m when G = (K + S) (x) I_m.

    Parameters
    ----------
    L : ndarray of shape (rows, rows)
        Lower factor of G (``n_copies == 1``) or of K + S (Kronecker case).
    n_copies : int
        m in the Kronecker case, else 1. Reduced vectors are sample-major, so a
        vector of length rows * n_copies reshapes to (rows, n_copies).
    """

    def __init__(self, L, n_copies):
        self.L = L
        self.n_copies = n_copies

    def _apply(self, func, R):
        rows = self.L.shape[0]
        if rows == 0:  # D_q = {0} at every training point: nothing to solve
            return np.zeros(R.shape)
        stacked = R.reshape(rows, -1)  # Kronecker: (N, m * c); else (M, c)
        return func(stacked).reshape(R.shape)

    def whiten(self, R):
        """L^{-1} R for R of shape (M, ...)."""
        return self._apply(
            lambda B: solve_triangular(self.L, B, lower=True, check_finite=False), R
        )

    def solve(self, R):
        """G^{-1} R for R of shape (M, ...)."""
        return self._apply(
            lambda B: cho_solve((self.L, True), B, check_finite=False), R
        )

    def inverse(self):
        """(K + S)^{-1} or G^{-1} (the matrix that L factors), symmetric."""
        if self.L.shape[0] == 0:
            return np.zeros((0, 0))
        inv, info = lapack.dpotri(self.L, lower=True)
        if info != 0:
            raise np.linalg.LinAlgError(f"dpotri failed with info={info}")
        return _symmetric_from_lower(inv)


def _symmetric_from_lower(a, block=512):
    """Fill the upper triangle of ``a`` from its lower one, in place.

    In panels of ``block`` rows: np.tril on the whole matrix would allocate
    two more n x n arrays and an n x n mask, which costs more than the copy.
    """
    n = a.shape[0]
    for start in range(0, n, block):
        stop = min(start + block, n)
        diagonal = a[start:stop, start:stop]
        diagonal[...] = np.tril(diagonal) + np.tril(diagonal, -1).T
        a[start:stop, stop:] = a[stop:, start:stop].T
    return a


@dataclass
class ReducedFit:
    """Factorisation, dual weights and log marginal likelihood at one theta."""

    factor: ReducedCholesky
    alpha: np.ndarray  # G^{-1} z, shape (M,)
    log_likelihood: float
    gradient: np.ndarray | None
    inverse: np.ndarray | None = None  # G^-1 (of K + S when Kronecker), with the gradient
    kernel_matrix: np.ndarray | None = None  # the signal K it was computed from


def fit_reduced(basis, K, noise, z, off_energy, K_gradient=None, noise_gradient=None):
    """Factor the reduced Gram matrix and evaluate the log marginal likelihood.

    Parameters
    ----------
    basis : DistributionBasis
        Frames at the training points.
    K : ndarray of shape (N, N)
        Signal part of the scalar kernel matrix (without WhiteKernel noise).
    noise : ndarray of shape (N,)
        Ambient noise variance s_i^2 of every observation.
    z : ndarray of shape (M,)
        Reduced targets U_i^T (y_i - mean_i).
    off_energy : ndarray of shape (N,)
        ||W_i^T y_i||^2, the off-distribution residual.
    K_gradient : ndarray of shape (N, N, p), optional
        d K / d theta; with ``noise_gradient`` (shape (p,), d s_i^2 / d theta,
        the same for every i) the gradient of the likelihood is returned too.

    Raises
    ------
    numpy.linalg.LinAlgError
        G is not positive definite, or an off-distribution residual has no noise.
    """
    n_points = basis.n_points
    m = basis.uniform_dim
    kron = basis.kronecker
    if kron:
        G = K.copy()
        G[np.diag_indices_from(G)] += noise
        targets = z.reshape(n_points, m)
    else:
        G = basis.gram(K)
        G[np.diag_indices_from(G)] += noise[basis.owner]
        targets = z[:, None]
    constrained = basis.rank > 0
    if np.any(noise[constrained] <= 0):
        raise np.linalg.LinAlgError("zero noise variance on off-distribution residual")
    # G is symmetric: its transpose is the same matrix in Fortran order, which
    # LAPACK factors in place without a copy.
    L = cholesky(G.T, lower=True, check_finite=False, overwrite_a=True)
    factor = ReducedCholesky(L, targets.shape[1])
    alpha = cho_solve((L, True), targets, check_finite=False)

    rank, s2, energy = basis.rank[constrained], noise[constrained], off_energy[constrained]
    lml = (
        -0.5 * np.sum(targets * alpha)
        - factor.n_copies * np.log(np.diag(L)).sum()
        - 0.5 * basis.n_reduced * LOG_2PI
        - 0.5 * np.sum(energy / s2 + rank * (LOG_2PI + np.log(s2)))
    )
    gradient = inverse = None
    if K_gradient is not None:
        # d lml = 1/2 tr((alpha alpha^T - G^{-1}) dG) + off-distribution term
        inverse = factor.inverse()
        W = alpha @ alpha.T - factor.n_copies * inverse
        S = W if kron else basis.contract(W)
        gradient = 0.5 * np.einsum("ij,ijp->p", S, K_gradient)
        noise_weight = 0.5 * np.trace(W) + 0.5 * np.sum(energy / s2**2 - rank / s2)
        gradient += noise_weight * noise_gradient
    return ReducedFit(factor, alpha.ravel(), float(lml), gradient, inverse, K)
