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


def factor_gram(basis, K, noise):
    """Factor G for the frames ``basis``, the signal kernel matrix K (N x N)
    and the noise variance s_i^2 of every point (N,).

    Raises
    ------
    numpy.linalg.LinAlgError
        G is not positive definite.
    """
    if basis.kronecker:
        G = K.copy()
        G[np.diag_indices_from(G)] += noise
        return KroneckerGram(_cholesky(G), basis.uniform_dim, basis.columns[: basis.uniform_dim])
    G = basis.gram(K)
    G[np.diag_indices_from(G)] += noise[basis.owner]
    return DenseGram(_cholesky(G))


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
        return self._apply(lambda B: solve_triangular(self.L, B, lower=True, check_finite=False), R)

    def solve(self, R):
        """G^-1 R for reduced vectors R of shape (R, ...)."""
        return self._apply(lambda B: cho_solve((self.L, True), B, check_finite=False), R)

    def logdet(self):
        """log det G."""
        return 2.0 * self.copies * np.log(np.diag(self.L)).sum()

    def factor_inverse(self, consume=False, full=True):
        """The inverse of the matrix L factors: G^-1, or (K + S)^-1 when Kronecker.

        ``consume`` computes it in the memory of L, which is then gone
        (``self.L`` is None): no copy of an R x R matrix. Without ``full``
        only its lower triangle is right (Fortran order, as LAPACK leaves it).
        """
        if self.L.shape[0] == 0:
            return np.zeros((0, 0))
        inverse, info = lapack.dpotri(self.L, lower=True, overwrite_c=consume)
        if consume:
            self.L = None
        if info != 0:
            raise np.linalg.LinAlgError(f"dpotri failed with info={info}")
        return _symmetric_from_lower(inverse) if full else inverse

    def expand(self, factor_inverse):
        """G^-1 as a dense (R x R) matrix from :meth:`factor_inverse`."""
        return factor_inverse

    def inverse(self):
        """G^-1 as a dense (R x R) matrix."""
        return self.expand(self.factor_inverse())

    def gradient_weights(self, alpha, basis, inverse):
        """(S, t): d log N(z | 0, G) = 1/2 sum(S * dK) + 1/2 t ds^2 for a change dK
        of the signal kernel matrix and ds^2 of every noise variance.

        With W = alpha alpha^T - G^-1 (``inverse`` = :meth:`factor_inverse`,
        whose lower triangle suffices when :meth:`needs_full_inverse` is
        False), S is the adjoint of the Gram map applied to W and t = tr W.
        The map is linear and alpha alpha^T has rank one: its part is g g^T
        with the pullback g_i = C_i^T alpha_i, so no second R x R matrix is
        formed.
        """
        g = basis.pullback(alpha)
        # the transpose of LAPACK's Fortran output is C-ordered, and its upper
        # triangle (the lower one of G^-1) is what the contraction reads
        S = basis.contract(inverse.T)
        S *= -1.0
        S += g @ g.T
        return S, alpha @ alpha - np.trace(inverse)

    @staticmethod
    def needs_full_inverse(basis):
        """Whether :meth:`gradient_weights` reads both triangles of the inverse."""
        return basis.uniform_dim is None

    def scalar_cross(self, basis):
        """None: with differing training frames the cross-covariance has no scalar form."""
        return None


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

    def expand(self, factor_inverse):
        """G^-1 = (K + S)^-1 (x) I_m from the inverse of the factored matrix."""
        return np.kron(factor_inverse, np.eye(self.copies))

    @staticmethod
    def needs_full_inverse(basis):
        return True

    def gradient_weights(self, alpha, basis, inverse):
        a = alpha.reshape(len(inverse), self.copies)  # also m = 0, D_q = {0}
        W = a @ a.T
        W -= self.copies * inverse  # tr over the m copies of (K + S)^-1
        return W, np.trace(W)

    def scalar_cross(self, basis):
        """T = U'^T U when the query frames ``basis`` are one orthonormal U' for all points.

        Then Cov(h', z) = k(X', X) (x) T and the posterior of the query's
        reduced coordinates is (K'' - lam V^T V) along the eigenvectors of
        T T^T (eigenvalues lam in [0, 1]), V = L^-1 k(X, X'). Else None.
        """
        if not basis.kronecker:
            return None
        query_frame = basis.columns[: basis.uniform_dim]
        if self.frame is None:  # the prior's empty Gram: T T^T = I
            return query_frame
        return query_frame @ self.frame.T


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
