"""The reduced Gram matrix G = [k(q_i, q_j) C_i C_j^T] + diag(s^2), factored once.

G is the covariance of the reduced targets z (see _likelihood). Two structures
are kept apart here, and only here:

* :class:`DenseGram`, any frames: one Cholesky of the (R x R) matrix G,
  R = sum_i m_i;
* :class:`KroneckerGram`, every training point shares one orthonormal frame U
  (no constraint, or A constant in q, and no metric): G = (K + S) (x) I_m, so
  one Cholesky of the N x N matrix K + S serves all m reduced outputs
  (as GPyTorch's KroneckerProductLinearOperator does with I_m).

Both answer ``whiten`` (L^-1 R), ``solve`` (G^-1 R), ``logdet``, ``inverse``
(G^-1, dense) and the weights of the likelihood gradient, for reduced vectors
in sample-major order (the m_i coordinates of point i are adjacent).
"""

import numpy as np
from scipy.linalg import cho_solve, cholesky, lapack, solve_triangular

from ._factor import GrownFactor


def factor_gram(terms, noise):
    """Factor G = sum_r gram_r(K_r) + diag(s^2) for the terms (frames, signal
    kernel matrix K_r (N x N)) and the noise variance s_i^2 of every point (N,).

    A term's frames carry its output covariance in their coupling (see
    :meth:`~sknhgp._geometry._frames.Frames.mixed`); one term of Kronecker
    frames is factored as (K + S) (x) I_m.

    Raises
    ------
    numpy.linalg.LinAlgError
        G is not positive definite.
    """
    frames, K = terms[0]
    if len(terms) == 1 and frames.kronecker:
        G = K.copy()
        G[np.diag_indices_from(G)] += noise
        return KroneckerGram(_cholesky(G), frames.uniform_dim, frames.columns[: frames.uniform_dim])
    if len(terms) == 1 and frames.unmixed.kronecker and frames.uniform_dim:  # D_q != {0}
        return RotatedKroneckerGram.factor(frames, K, noise)
    return dense_gram(terms, noise)


def dense_gram(terms, noise):
    """:func:`factor_gram` as one Cholesky of the whole reduced Gram matrix, whatever the frames."""
    frames, K = terms[0]
    G = frames.gram(K)
    for other, K_other in terms[1:]:
        G += other.gram(K_other)
    G[np.diag_indices_from(G)] += noise[frames.owner]
    return DenseGram(_cholesky(G))


def appended_factor(L, cross, corner, solution, rhs):
    """The Cholesky factor of [[L L^T, cross], [cross^T, corner]] (L is not
    changed), and the solution of the grown system from ``solution`` (of the
    rows so far) and the new right-hand sides ``rhs``.

    The factor is [[L, 0], [B^T, L22]] with B = L^-1 cross and L22 L22^T =
    corner - B^T B (the Schur complement): O(n^2 b) for b new rows, kept as a
    :class:`~sknhgp._linalg._factor.GrownFactor` so that L is not copied (see
    :meth:`~sknhgp._linalg._factor.GrownFactor.append` for the solution).

    Raises
    ------
    numpy.linalg.LinAlgError
        The Schur complement is not positive definite.
    """
    if L.shape[0] == 0:
        L = _cholesky(np.array(corner))
        return L, cho_solve((L, True), rhs, check_finite=False)
    if corner.shape[0] == 0:
        return L, solution
    grown = L if isinstance(L, GrownFactor) else GrownFactor(L)
    return grown.append(cross, corner, _cholesky, solution, rhs)


def dense_factor(L):
    """A factor as one lower triangular array (a :class:`GrownFactor` assembled)."""
    return L.dense() if isinstance(L, GrownFactor) else L


def _lower_solve(L, B):
    """L^-1 B."""
    if isinstance(L, GrownFactor):
        return L.whiten(B)
    return solve_triangular(L, B, lower=True, check_finite=False)


def _factor_solve(L, B):
    """(L L^T)^-1 B."""
    if isinstance(L, GrownFactor):
        return L.unwhiten(L.whiten(B))
    return cho_solve((L, True), B, check_finite=False)


def _log_diagonal(L):
    """sum log diag L."""
    diagonal = L.diagonal() if isinstance(L, GrownFactor) else np.diag(L)
    return np.log(diagonal).sum()


def _inverse_of_factor(L, consume):
    """(L L^T)^-1, its lower triangle (LAPACK's dpotri), in L's memory if ``consume``."""
    if isinstance(L, GrownFactor):
        L, consume = L.dense(), False
    inverse, info = lapack.dpotri(L, lower=True, overwrite_c=consume)
    if info != 0:
        raise np.linalg.LinAlgError(f"dpotri failed with info={info}")
    return inverse


def _with_noise(corner, noise):
    corner = np.array(corner, dtype=float)
    corner[np.diag_indices_from(corner)] += noise
    return corner


def _cholesky(G):
    if G.shape[0] == 0:  # D_q = {0} at every training point: nothing to factor
        return G
    # G is symmetric: its transpose is the same matrix in Fortran order, which
    # LAPACK factors in place without a copy.
    return cholesky(G.T, lower=True, check_finite=False, overwrite_a=True)


class DenseGram:
    """G = L L^T for frames that differ between points.

    Parameters
    ----------
    L : ndarray of shape (R, R)
        Lower Cholesky factor of G.
    """

    copies = 1  # reduced outputs per row of L

    def __init__(self, L):
        self.L = L

    @property
    def size(self):
        """R, the length of the reduced vectors G acts on."""
        return self.L.shape[0] * self.copies

    def _apply(self, func, R):
        rows = self.L.shape[0]
        if rows == 0:
            return np.zeros(R.shape)
        return func(R.reshape(rows, -1)).reshape(R.shape)  # Kronecker: (N, m * columns)

    def whiten(self, R):
        """L^-1 R for reduced vectors R of shape (R, ...)."""
        return self._apply(lambda B: _lower_solve(self.L, B), R)

    def solve(self, R):
        """G^-1 R for reduced vectors R of shape (R, ...)."""
        return self._apply(lambda B: _factor_solve(self.L, B), R)

    def logdet(self):
        """log det G."""
        return 2.0 * self.copies * _log_diagonal(self.L)

    def factor_inverse(self, consume=False, full=True):
        """The inverse of the matrix L factors: G^-1, or (K + S)^-1 when Kronecker.

        ``consume`` computes it in the memory of L, which is then gone
        (``self.L`` is None): no copy of an R x R matrix. Without ``full``
        only its lower triangle is right (Fortran order, as LAPACK leaves it).
        """
        if self.L.shape[0] == 0:
            return np.zeros((0, 0))
        try:
            inverse = _inverse_of_factor(self.L, consume)
        finally:
            if consume:
                self.L = None
        return _symmetric_from_lower(inverse) if full else inverse

    def expand(self, factor_inverse):
        """G^-1 as a dense (R x R) matrix from :meth:`factor_inverse`."""
        return factor_inverse

    def inverse(self):
        """G^-1 as a dense (R x R) matrix."""
        return self.expand(self.factor_inverse())

    def gradient_weights(self, alpha, frames, inverse):
        """(S, t): d log N(z | 0, G) = 1/2 sum(S * dK) + 1/2 t ds^2 for a change dK
        of the signal kernel matrix and ds^2 of every noise variance.

        With W = alpha alpha^T - G^-1 (``inverse`` = :meth:`factor_inverse`,
        whose lower triangle suffices when :meth:`needs_full_inverse` is
        False), S is the adjoint of the Gram map applied to W and t = tr W.
        The map is linear and alpha alpha^T has rank one: its part is g g^T
        with the pullback g_i = C_i^T alpha_i, so no second R x R matrix is
        formed.
        """
        # the transpose of LAPACK's Fortran output is C-ordered, and its upper
        # triangle (the lower one of G^-1) is what the contraction reads
        S = frames.contract(inverse.T, frames.pullback(alpha))
        return S, alpha @ alpha - np.trace(inverse)

    @staticmethod
    def needs_full_inverse(frames):
        """Whether :meth:`gradient_weights` reads both triangles of the inverse."""
        return frames.uniform_dim is None

    def output_weights(self, alpha, frames, inverse, K):
        """Gamma = sum_ij K_ij C_i^T (alpha alpha^T - G^-1)_ij C_j, (n, n), over the
        unmixed couplings C_i of ``frames``: d lml / dL = Gamma L for a term of
        output covariance L L^T (see :mod:`._output`). Its alpha part is
        g^T K g with the pullback g_i = C_i^T alpha_i; ``inverse`` is all of G^-1.
        """
        plain = frames.unmixed
        g = plain.pullback(alpha)
        return g.T @ (K @ g) - plain.contract_outputs(inverse, K)

    def scalar_cross(self, frames):
        """None: with differing training frames the cross-covariance has no scalar form."""
        return None

    def append(self, cross, corner, noise, alpha, z):
        """G with new rows, factored, and G^-1 [z_old; z] from ``alpha`` = G^-1 z_old:
        ``cross`` their Gram blocks with the old rows (R, R'), ``corner`` among
        themselves (R', R'), ``noise`` their noise (R',), ``z`` their targets (R',)."""
        L, solution = appended_factor(self.L, cross, _with_noise(corner, noise), alpha, z)
        return DenseGram(L), solution


class KroneckerGram(DenseGram):
    """G = (K + S) (x) I_m with (K + S) = L L^T, every training point having frame U.

    Parameters
    ----------
    L : ndarray of shape (N, N)
        Lower Cholesky factor of K + S.
    m : int
        dim D_q, the same at every training point.
    frame : ndarray of shape (m, n) or None
        U^T, the orthonormal rows spanning D_q at every training point (None
        for the prior's empty matrix).
    """

    def __init__(self, L, m, frame):
        super().__init__(L)
        self.copies = m
        self.frame = frame

    def append(self, cross, corner, noise, alpha, z):
        """:meth:`DenseGram.append` for the scalar blocks: ``cross`` k(X, X') (N, N'),
        ``corner`` k(X', X') (N', N') without noise, ``noise`` of the new points (N',);
        the m reduced outputs are the columns of one solve."""
        m = self.copies
        L, solution = appended_factor(
            self.L, cross, _with_noise(corner, noise), alpha.reshape(-1, m), z.reshape(-1, m)
        )
        return KroneckerGram(L, m, self.frame), solution.reshape(-1)

    def dense(self):
        """The same G as a :class:`DenseGram`: L (x) I_m is its (sample-major) factor."""
        return DenseGram(np.asfortranarray(np.kron(dense_factor(self.L), np.eye(self.copies))))

    def expand(self, factor_inverse):
        """G^-1 = (K + S)^-1 (x) I_m from the inverse of the factored matrix."""
        return np.kron(factor_inverse, np.eye(self.copies))

    @staticmethod
    def needs_full_inverse(frames):
        return True

    def gradient_weights(self, alpha, frames, inverse):
        a = alpha.reshape(len(inverse), self.copies)  # also m = 0, D_q = {0}
        W = a @ a.T
        W -= self.copies * inverse  # tr over the m copies of (K + S)^-1
        return W, np.trace(W)

    def scalar_cross(self, frames):
        """T = U'^T U when the query frames ``frames`` are one orthonormal U' for all points.

        Then Cov(h', z) = k(X', X) (x) T and the posterior of the query's
        reduced coordinates is (K'' - lam V^T V) along the eigenvectors of
        T T^T (eigenvalues lam in [0, 1]), V = L^-1 k(X, X'). Else None.
        """
        if not frames.kronecker:
            return None
        query_frame = frames.columns[: frames.uniform_dim]
        if self.frame is None:  # the prior's empty Gram: T T^T = I
            return query_frame
        return query_frame @ self.frame.T


class RotatedKroneckerGram(DenseGram):
    """G = K (x) B + S (x) I_m for one frame U at every point and an output
    covariance W: B = U^T W U = Q diag(lam) Q^T, so in the rotated reduced
    coordinates (I (x) Q^T) z the m directions are independent, direction j
    with covariance lam_j K + S: m Choleskys of N x N, never one of (N m)^2.

    Parameters
    ----------
    factors : list of ndarray of shape (N, N)
        Lower Cholesky factors of lam_j K + S.
    Q : ndarray of shape (m, m)
    lam : ndarray of shape (m,)
    """

    def __init__(self, factors, Q, lam):
        self.factors, self.Q, self.lam = factors, Q, lam
        self.L = None  # no single factor (L_ is not set for this structure)

    @classmethod
    def factor(cls, frames, K, noise):
        m = frames.uniform_dim
        frame_mixing = frames.coupling[:m]  # U^T L, the same at every point
        lam, Q = np.linalg.eigh(frame_mixing @ frame_mixing.T)
        lam = np.maximum(lam, 0.0)
        factors, by_value = [], {}
        for value in lam:  # equal eigenvalues share one factor
            if value not in by_value:
                G = value * K
                G[np.diag_indices_from(G)] += noise
                by_value[value] = _cholesky(G)
            factors.append(by_value[value])
        return cls(factors, Q, lam)

    @property
    def size(self):
        return self.factors[0].shape[0] * len(self.lam) if self.factors else 0

    def append(self, cross, corner, noise, alpha, z):
        """:meth:`KroneckerGram.append` direction by direction: lam_j K + S of each
        distinct lam_j grows by its own block update, its directions' columns of
        the rotated alpha and z solved together."""
        m = len(self.lam)
        rotated_alpha, rotated_z = alpha.reshape(-1, m) @ self.Q, z.reshape(-1, m) @ self.Q
        solution = np.empty((rotated_alpha.shape[0] + rotated_z.shape[0], m))
        by_value = {}
        for value, F in zip(self.lam, self.factors):
            if value in by_value:
                continue
            columns = self.lam == value
            by_value[value], solution[:, columns] = appended_factor(
                F,
                value * cross,
                _with_noise(value * corner, noise),
                rotated_alpha[:, columns],
                rotated_z[:, columns],
            )
        factors = [by_value[value] for value in self.lam]
        return RotatedKroneckerGram(factors, self.Q, self.lam), (solution @ self.Q.T).reshape(-1)

    def _rotated(self, R, func):
        """func(j, rows) on each rotated direction j of R (R, ...), stacked as (N, m, ...)."""
        m = len(self.lam)
        blocks = R.reshape(-1, m, *R.shape[1:])
        rotated = np.einsum("am,ia...->im...", self.Q, blocks)
        return np.stack([func(j, rotated[:, j]) for j in range(m)], axis=1)

    def whiten(self, R):
        """An L^-1 R with L L^T = G: the rotated directions, each whitened."""
        out = self._rotated(R, lambda j, B: _lower_solve(self.factors[j], B))
        return out.reshape(R.shape)

    def solve(self, R):
        out = self._rotated(R, lambda j, B: _factor_solve(self.factors[j], B))
        return np.einsum("am,im...->ia...", self.Q, out).reshape(R.shape)

    def logdet(self):
        return 2.0 * sum(_log_diagonal(F) for F in self.factors)

    def factor_inverse(self, consume=False, full=True):
        """The (m, N, N) inverses (lam_j K + S)^-1 of the rotated directions."""
        inverses, by_id = [], {}
        for F in self.factors:
            if id(F) not in by_id:
                by_id[id(F)] = _symmetric_from_lower(_inverse_of_factor(F, False))
            inverses.append(by_id[id(F)])
        return np.array(inverses)

    def expand(self, factor_inverse):
        """G^-1 as a dense (N m x N m) matrix."""
        m = len(self.lam)
        dense = np.einsum("am,mij,bm->iajb", self.Q, factor_inverse, self.Q)
        n_points = factor_inverse.shape[1]
        return dense.reshape(n_points * m, n_points * m)

    @staticmethod
    def needs_full_inverse(frames):
        return True

    def gradient_weights(self, alpha, frames, inverse):
        """(S, t) of :meth:`DenseGram.gradient_weights`: S = A B A^T - sum_j lam_j M_j
        with A the (N, m) reduced alpha and M_j = (lam_j K + S)^-1."""
        A = alpha.reshape(-1, len(self.lam))
        B = (self.Q * self.lam) @ self.Q.T
        S = A @ B @ A.T
        S -= np.einsum("j,jab->ab", self.lam, inverse)
        return S, alpha @ alpha - np.einsum("jaa->", inverse)

    def output_weights(self, alpha, frames, inverse, K):
        """sum_ij K_ij C_i^T (alpha alpha^T - G^-1)_ij C_j, (n, n), C_i = U^T."""
        A = alpha.reshape(-1, len(self.lam))
        inner = A.T @ K @ A
        inner -= (self.Q * np.einsum("ab,jab->j", K, inverse)) @ self.Q.T
        frame = frames.unmixed.columns[: len(self.lam)]  # U^T
        return frame.T @ inner @ frame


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
