"""Orthonormal frames adapted to the constraint distribution D_q = ker A(q).

At every point q_i the SVD A(q_i) = S diag(s) V^T gives an orthogonal matrix V^T
whose first r_i rows span the constrained directions (row space of A) and whose
last m_i = n - r_i rows are an orthonormal basis U(q_i)^T of D_q. Rotating a
vector by V^T splits it into its off-distribution part (first r_i coordinates)
and its reduced coordinates in D_q (last m_i coordinates); the projector of the
paper is P(q) = I - A(q)^+ A(q) = U(q) U(q)^T.
"""

import numpy as np
from scipy import sparse


def rank_tolerance(singular_values, shape):
    """Singular values at or below this are treated as zero.

    The tolerance is the one of :func:`numpy.linalg.matrix_rank`:
    ``max(k, n) * eps * s_max`` for each k x n matrix A(q_i). Relative, so that
    a constraint is as well resolved whatever the units of its rows.
    """
    k, n = shape
    s_max = singular_values.max(axis=-1, initial=0.0)
    return max(k, n) * np.finfo(float).eps * s_max


class DistributionBasis:
    """Orthonormal bases of D_q at a set of points, in sample-major order.

    Parameters
    ----------
    rotation : ndarray of shape (n_points, n, n)
        V(q_i)^T for every point (a broadcast view when every point shares one).
    rank : ndarray of shape (n_points,)
        r_i = rank A(q_i).
    shared : bool
        Every point has the same frame, so the reduced Gram matrix is a
        Kronecker product K (x) I_m.
    """

    def __init__(self, rotation, rank, shared, particular=None):
        self.rotation = rotation
        self.rank = rank
        self.shared = shared
        # f_p(q_i) = A(q_i)^+ b(q_i): A f_p = b for affine constraints, 0 otherwise
        self.particular = (
            np.zeros(rotation.shape[:2]) if particular is None else particular
        )
        n_points, n = rotation.shape[:2]
        # in_distribution[i, j]: coordinate j of the rotated frame at q_i lies in D_q.
        self.in_distribution = np.arange(n)[None, :] >= rank[:, None]
        self.owner = np.nonzero(self.in_distribution)[0]
        self.columns = self.rotation[self.in_distribution]  # (M, n): U(q_i)^T rows

    @classmethod
    def from_constraint(cls, A, b=None):
        """Frames of ker A(q_i) from A of shape (n_points, k, n).

        With b of shape (n_points, k) (affine constraints A f = b) the frames
        also carry the minimum-norm particular solution A^+ b, which lies in
        the row space of A: the least-squares solution where b is not in the
        range of A.
        """
        n_points, k, n = A.shape
        shared = n_points > 0 and bool(np.all(A == A[:1]))
        u, s, vt = np.linalg.svd(A[:1] if shared else A, full_matrices=True)
        rank = np.sum(s > rank_tolerance(s, (k, n))[:, None], axis=1)
        particular = None
        if b is not None:
            kept = np.arange(s.shape[1])[None, :] < rank[:, None]
            inverse = np.where(kept, 1.0 / np.where(kept, s, 1.0), 0.0)
            coefficients = np.einsum("ikj,ik->ij", u[:, :, : s.shape[1]], b) * inverse
            particular = np.einsum("ij,ijn->in", coefficients, vt[:, : s.shape[1]])
        if shared:
            vt = np.broadcast_to(vt, (n_points, n, n))
            rank = np.broadcast_to(rank, (n_points,))
        return cls(vt, rank, shared, particular)

    @classmethod
    def unconstrained(cls, n_points, n):
        """D_q = R^n everywhere: the frame is the identity."""
        eye = np.broadcast_to(np.eye(n), (n_points, n, n))
        return cls(eye, np.zeros(n_points, dtype=int), shared=True)

    @property
    def n_points(self):
        return self.rotation.shape[0]

    @property
    def n_outputs(self):
        return self.rotation.shape[1]

    @property
    def n_reduced(self):
        """M = sum_i m_i, the size of the reduced coordinates."""
        return self.owner.shape[0]

    @property
    def uniform_dim(self):
        """m where dim D_q is the same at every point, else None."""
        if self.n_points == 0 or np.any(self.rank != self.rank[0]):
            return None
        return self.n_outputs - int(self.rank[0])

    @property
    def kronecker(self):
        """Every point has the same frame: the reduced Gram matrix is K (x) I_m."""
        return self.shared and self.uniform_dim is not None

    def rotate(self, Y):
        """Coordinates of Y (n_points, n) in the adapted frames V(q_i)^T y_i."""
        return np.einsum("ijk,ik->ij", self.rotation, Y)

    def reduce(self, Y):
        """Reduced coordinates U(q_i)^T y_i, stacked into shape (M,)."""
        return self.rotate(Y)[self.in_distribution]

    def off_distribution_energy(self, Y):
        """||(I - P(q_i)) y_i||^2 for each point, computed without cancellation."""
        rotated = self.rotate(Y)
        return np.sum(np.where(self.in_distribution, 0.0, rotated) ** 2, axis=1)

    def lift(self, H):
        """Ambient vectors sum_b U_b h_b from reduced coordinates H of shape (M, ...).

        Returns an array of shape (n_points, n, ...): f_i = U(q_i) h_i lies in D_q
        up to rounding, whatever H is.
        """
        full = np.zeros((self.n_points, self.n_outputs) + H.shape[1:])
        full[self.in_distribution] = H
        return np.einsum("ijk,ij...->ik...", self.rotation, full)

    def project(self, Y):
        """P(q_i) y_i for Y of shape (n_points, n)."""
        return self.lift(self.reduce(Y))

    def projector_diagonal(self):
        """diag P(q_i) for each point, shape (n_points, n)."""
        squares = self.rotation**2 * self.in_distribution[:, :, None]
        return squares.sum(axis=1)

    def gram(self, K, other=None):
        """Reduced Gram matrix with blocks k(q_i, q'_j) U(q_i)^T U(q'_j).

        ``K`` is the scalar kernel matrix between the points of ``self`` and of
        ``other`` (default: ``self``); the result has shape (M, M').
        """
        other = self if other is None else other
        m, m_other = self.uniform_dim, other.uniform_dim
        if self.shared and other.shared and m is not None and m_other is not None:
            # One m x m' block U^T U' for every pair: a Kronecker product.
            inner = self.columns[:m] @ other.columns[:m_other].T
            gram = K[:, None, :, None] * inner[None, :, None, :]
            return gram.reshape(self.n_reduced, other.n_reduced)
        inner = self.columns @ other.columns.T
        if m is not None and m_other is not None:
            blocks = inner.reshape(self.n_points, m, other.n_points, m_other)
            blocks *= K[:, None, :, None]
        else:
            inner *= K[np.ix_(self.owner, other.owner)]
        return inner

    def contract(self, W):
        """Adjoint of :meth:`gram`: the N x N matrix S with sum(S * K) = sum(W * gram(K)).

        Used for the likelihood gradient, which is linear in the kernel matrix.
        """
        weighted = W * (self.columns @ self.columns.T)
        m = self.uniform_dim
        if m is not None:
            return weighted.reshape(self.n_points, m, self.n_points, m).sum(axis=(1, 3))
        members = sparse.csr_array(
            (np.ones(self.n_reduced), (self.owner, np.arange(self.n_reduced))),
            shape=(self.n_points, self.n_reduced),
        )
        return members @ (members @ weighted).T
