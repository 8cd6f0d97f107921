"""Gaussian likelihood of vector observations in reduced coordinates.

Observation model: y_i = f(q_i) + eta_i with f(q_i) in D_{q_i} and ambient noise
eta_i ~ N(0, s_i^2 I_n). Rotating y_i into the adapted frame [W_i U_i] of q_i is
orthogonal, so the likelihood splits exactly into

* the reduced part z_i = U_i^T (y_i - mean_i): jointly Gaussian with covariance
  G = [k(q_i, q_j) U_i^T U_j] + diag(s_i^2), an (R x R) matrix, R = sum_i m_i
  (see _gram for its dense and Kronecker forms);
* the off-distribution part w_i = W_i^T y_i: pure noise, N(0, s_i^2 I_{r_i}).

This is the ambient (N n) x (N n) likelihood of the paper's kernel
K_NH = P(q) k(q, q') P(q') (eq. NHK) plus noise, computed with one Cholesky of G.
"""

from dataclasses import dataclass

import numpy as np

from ._gram import factor_gram

LOG_2PI = np.log(2 * np.pi)

# Off-distribution energy below this fraction of ||y_i||^2 is rounding, not signal.
OFF_TOLERANCE = (1e-12) ** 2


def unexplained(frames, noise, off_energy, energy):
    """Points whose off-distribution residual is more than rounding but has no noise."""
    return (frames.rank > 0) & (noise <= 0) & (off_energy > OFF_TOLERANCE * energy)


def off_distribution_term(rank, noise, off_energy):
    """log N(w | 0, s^2 I) of the off-distribution residuals, and d / d s^2 (same s^2 shift).

    Where s_i^2 = 0 the residual is zero to rounding (checked at fit, see
    :func:`unexplained`) and the directions are known exactly: they add
    nothing, the likelihood being that of the other coordinates.
    """
    noisy = (rank > 0) & (noise > 0)
    rank, s2, energy = rank[noisy], noise[noisy], off_energy[noisy]
    value = -0.5 * np.sum(energy / s2 + rank * (LOG_2PI + np.log(s2)))
    return value, 0.5 * np.sum((energy / s2 - rank) / s2)  # s2**2 would overflow


def log_likelihood(gram, alpha, z, frames, noise, off_energy):
    """log N(z | 0, G) plus the off-distribution term, for the factored ``gram``
    and alpha = G^-1 z; and the off-distribution term's d / d s^2."""
    off_value, off_weight = off_distribution_term(frames.rank, noise, off_energy)
    lml = -0.5 * z @ alpha - 0.5 * gram.logdet() - 0.5 * frames.n_reduced * LOG_2PI + off_value
    return lml, off_weight


@dataclass
class ExactFit:
    """The factored reduced Gram matrix at one theta and what it gives."""

    gram: object  # DenseGram or KroneckerGram
    alpha: np.ndarray  # G^-1 z, shape (R,)
    log_likelihood: float
    gradient: np.ndarray | None
    inverse: np.ndarray | None = None  # G^-1 (of K + S when Kronecker), with the gradient
    # (its lower triangle only unless full_inverse)


def exact_likelihood(
    terms, noise, z, off_energy, kernel_terms=None, noise_gradient=None, full_inverse=False
):
    """Factor the reduced Gram matrix and evaluate the log marginal likelihood.

    Parameters
    ----------
    terms : list of (Frames, ndarray of shape (N, N))
        The prior's terms: the frames at the training points with the term's
        output covariance in their coupling, and the signal part of its
        scalar kernel matrix (without WhiteKernel noise). The paper's kernel
        is one term.
    noise : ndarray of shape (N,)
        Ambient noise variance s_i^2 of every observation.
    z : ndarray of shape (R,)
        Reduced targets U_i^T (y_i - mean_i).
    off_energy : ndarray of shape (N,)
        ||W_i^T y_i||^2, the off-distribution residual.
    kernel_terms : list of callable, optional
        One per term, ``kernel_terms[r](S) -> sum_ij S_ij dK_r,ij / dtheta_r``
        (see :mod:`._kernel_gradient`); with ``noise_gradient`` (d s_i^2 /
        d theta_0, the same for every i, the noise being the first term's) the
        gradient in the kernels' thetas is returned too, one after the other,
        and G^-1 is computed in the memory of the Cholesky factor, which is
        then gone (``fit.gram`` cannot solve).
    full_inverse : bool
        With the gradient, also keep all of G^-1 as ``fit.inverse`` (else
        only what the gradient read of it).

    Raises
    ------
    numpy.linalg.LinAlgError
        G is not positive definite, or a kernel matrix is not finite.
    """
    if not all(np.isfinite(K).all() for _, K in terms):
        raise np.linalg.LinAlgError("the kernel matrix has NaN or inf entries")
    frames = terms[0][0]
    gram = factor_gram(terms, noise)
    alpha = gram.solve(z)
    lml, off_weight = log_likelihood(gram, alpha, z, frames, noise, off_energy)
    gradient = inverse = None
    if kernel_terms is not None:
        # d lml = 1/2 tr((alpha alpha^T - G^{-1}) dG) + the off-distribution term
        full = full_inverse or gram.needs_full_inverse(frames)
        inverse = gram.factor_inverse(consume=True, full=full)
        parts = []
        for (term_frames, _), term in zip(terms, kernel_terms):
            S, trace = gram.gradient_weights(alpha, term_frames, inverse)
            parts.append(0.5 * term(S))
        parts[0] += (0.5 * trace + off_weight) * noise_gradient
        gradient = np.concatenate(parts)
    if not np.isfinite(lml):
        raise np.linalg.LinAlgError("the log marginal likelihood is not finite")
    return ExactFit(gram, alpha, float(lml), gradient, inverse)
