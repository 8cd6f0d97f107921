"""Orthonormal frames adapted to the constraint distribution D_q = ker A(q).

At every point q_i the SVD A(q_i) = S diag(s) V^T gives an orthogonal matrix V^T
whose first r_i rows span the constrained directions (row space of A) and whose
last m_i = n - r_i rows are an orthonormal basis U(q_i)^T of D_q. Rotating a
vector by V^T splits it into its off-distribution part (first r_i coordinates)
and its reduced coordinates in D_q (last m_i coordinates); the projector of the
paper is P(q) = I - A(q)^+ A(q) = U(q) U(q)^T.

With a metric M(q) (a mass matrix: Gauss' principle of least constraint) the
projector onto D_q is the M-orthogonal one,

    P_M(q) = I - M^-1 A^T (A M^-1 A^T)^+ A = U (U^T M U)^-1 U^T M = U C,

whose range is still D_q. The rows of the coupling C(q) = (U^T M U)^-1 U^T M
give the reduced coordinates nu = C g of a projected field P_M g = U nu (C = U^T
without a metric), so the reduced Gram matrix has blocks k(q_i, q_j) C_i C_j^T.
"""

import numpy as np
from scipy import sparse

from .._core._callables import evaluate_constraint, evaluate_metric
from .._linalg._gram import _symmetric_from_lower


def _symmetric_from_upper(a):
    """Fill the lower triangle of ``a`` from its upper one, in place."""
    _symmetric_from_lower(a.T)
    return a


_PANEL = 128  # points per panel of rows in gram
_TILE_ROWS, _TILE_ENTRIES = 64, 1 << 17  # points per row of tiles, entries per tile in contract
_EPS = np.finfo(float).eps


def gen_batches(n, batch_size):
    """Slices of ``batch_size`` consecutive indices of range(n), the last one
    shorter: scikit-learn's ``gen_batches`` without its parameter validation,
    which costs 40 us a call (a rollout predicts hundreds of times)."""
    for start in range(0, n, batch_size):
        yield slice(start, min(start + batch_size, n))


def rank_tolerance(singular_values, shape):
    """Singular values at or below this are treated as zero.

    The tolerance is the one of :func:`numpy.linalg.matrix_rank`:
    ``max(k, n) * eps * s_max`` for each k x n matrix A(q_i). Relative, so that
    a constraint is as well resolved whatever the units of A as a whole; but a
    row (a direction of the row space) below that tolerance of the largest
    counts as zero: rows in units 1e16 apart are not resolved, nor are rows
    that vanish only to rounding mistaken for constraints.
    """
    k, n = shape
    s_max = singular_values.max(axis=-1, initial=0.0)
    return max(k, n) * _EPS * s_max


def inverse_singular_values(s, shape):
    """1 / s where s is above :func:`rank_tolerance`, 0 elsewhere: the SVD of A^+."""
    kept = s > rank_tolerance(s, shape)[:, None]
    return np.where(kept, 1.0 / np.where(kept, s, 1.0), 0.0)


def pseudo_inverse(A):
    """Batched A^+ of A (n_points, k, n), with the rank the frames use."""
    u, s, vt = np.linalg.svd(A, full_matrices=False)
    return np.einsum("ikn,ik,ijk->inj", vt, inverse_singular_values(s, A.shape[1:]), u)


class Frames:
    """Orthonormal bases of D_q at a set of points, in sample-major order.

    Parameters
    ----------
    rotation : ndarray of shape (n_points, n, n)
        V(q_i)^T for every point (a broadcast view when every point shares one).
    rank : ndarray of shape (n_points,)
        r_i = rank A(q_i).
    shared : bool
        Every point has the same frame (and coupling), so the reduced Gram
        matrix is a Kronecker product K (x) C C^T.
    particular : ndarray of shape (n_points, n), optional
        A particular solution f_p of affine constraints A f = b (zeros).
    coupling : ndarray of shape (n_points, n, r), optional
        C(q_i) in the rows of the rotated frame that lie in D_q, zeros in the
        others (r = n, or r columns of C L for an output covariance L L^T);
        ``None`` is the Euclidean C = U^T.
    """

    def __init__(self, rotation, rank, shared, particular=None, coupling=None):
        self.rotation = rotation
        self.rank = rank
        self.shared = shared
        self.particular = np.zeros(rotation.shape[:2]) if particular is None else particular
        n = rotation.shape[1]
        # in_distribution[i, j]: coordinate j of the rotated frame at q_i lies in D_q.
        self.in_distribution = np.arange(n)[None, :] >= rank[:, None]
        self.owner = np.nonzero(self.in_distribution)[0]
        self.columns = self.rotation[self.in_distribution]  # (M, n): U(q_i)^T rows
        self.weighted = coupling is not None
        self.coupling_frames = (
            coupling if self.weighted else self.rotation * self.in_distribution[:, :, None]
        )
        self.coupling = self.coupling_frames[self.in_distribution]  # (M, n): C(q_i) rows
        self.unmixed = self  # the frames before an output covariance (see mixed)

    @classmethod
    def from_constraint(cls, A, b=None, M=None):
        """Frames of ker A(q_i) from A of shape (n_points, k, n).

        With b of shape (n_points, k) (affine constraints A f = b) the frames
        also carry a particular solution: the minimum-norm A^+ b, which lies in
        the row space of A (the least-squares solution where b is not in the
        range of A), or with a metric M (n_points, n, n) the one Gauss'
        principle picks, (I - P_M) A^+ b = M^-1 A^T (A M^-1 A^T)^+ b.
        """
        n_points, k, n = A.shape
        # one point (a rollout's step) shares its frame with itself: no comparison
        shared = n_points == 1 or (n_points > 0 and bool(np.all(A == A[:1])))
        if M is not None and n_points > 1:
            shared = shared and bool(np.all(M == M[:1]))
        # each point's (A, b) and M over their largest entry: the same D_q, particular
        # solution and P_M, and no reciprocal of a subnormal singular value (A of 1e-310)
        A, b = _scaled(A, b)
        M = None if M is None else _scaled(M)[0]
        u, s, vt = np.linalg.svd(A[:1] if shared else A, full_matrices=True)
        rank = np.sum(s > rank_tolerance(s, (k, n))[:, None], axis=1)
        particular = None
        if b is not None:
            coefficients = np.einsum(
                "ikj,ik->ij", u[:, :, : s.shape[1]], b
            ) * inverse_singular_values(s, (k, n))
            particular = np.einsum("ij,ijn->in", coefficients, vt[:, : s.shape[1]])
        coupling = None
        if M is not None:
            coupling = _coupling(vt, rank, M[:1] if shared else M)
            if particular is not None:  # minus P_M A^+ b = U C A^+ b
                projected = np.einsum(
                    "ijk,ij->ik", vt, np.einsum("ijk,ik->ij", coupling, particular)
                )
                particular = particular - projected
        if shared and n_points > 1:  # one point: the arrays have its shape already
            vt, coupling, particular = (
                None if a is None else np.broadcast_to(a, (n_points,) + a.shape[1:])
                for a in (vt, coupling, particular)
            )
            rank = np.broadcast_to(rank, (n_points,))
        return cls(vt, rank, shared, particular, coupling)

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
        """Every point has the same frame and C C^T = I: the reduced Gram matrix is K (x) I_m."""
        return self.shared and self.uniform_dim is not None and not self.weighted

    def mixed(self, L):
        """These frames with the coupling C(q_i) L, L of shape (n, r): the reduced
        coordinates C L g of a field P L g (see :mod:`._output`); ``self`` for None (L = I)."""
        if L is None:
            return self
        if L.shape[0] != self.n_outputs:
            raise ValueError(
                f"output_covariance: W is {L.shape[0]} x {L.shape[0]}, but the field has "
                f"{self.n_outputs} outputs; give an (n_outputs, n_outputs) W."
            )
        mixed = Frames(
            self.rotation, self.rank, self.shared, self.particular, self.coupling_frames @ L
        )
        mixed.unmixed = self
        return mixed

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

    def lift_energy(self, H):
        """sum_j lift(H)[:, :, j]**2 for H of shape (M, J), shape (n_points, n).

        That is the diagonal of U_i (H_i H_i^T) U_i^T: with a uniform dimension
        m it goes through the m x m matrices H_i H_i^T, m^2 instead of n^2
        products per column of H (the disk's std: 16x less work).
        """
        m = self.uniform_dim
        if m is None:
            return np.sum(self.lift(H) ** 2, axis=2)
        per_point = H.reshape(self.n_points, m, H.shape[1])
        gram = np.matmul(per_point, per_point.transpose(0, 2, 1))
        frames = self.rotation[self.in_distribution].reshape(self.n_points, m, self.n_outputs)
        return np.einsum("iac,iab,ibc->ic", frames, gram, frames)

    def couple(self, G):
        """Reduced coordinates C(q_i) g_i of the projected P(q_i) g_i, shape (M,)."""
        return np.einsum("bk,bk->b", self.coupling, G[self.owner])

    def pullback(self, H):
        """C(q_i)^T h_i for reduced coordinates H of shape (M, ...), the adjoint of couple.

        Returns shape (n_points, n, ...).
        """
        full = np.zeros((self.n_points, self.n_outputs) + H.shape[1:])
        full[self.in_distribution] = H
        return np.einsum("ijk,ij...->ik...", self.coupling_frames, full)

    def project(self, Y):
        """P(q_i) y_i (P_M(q_i) y_i with a metric) for Y of shape (n_points, n)."""
        return self.lift(self.couple(Y))

    def projector(self):
        """P(q_i) = U(q_i) C(q_i) at every point, shape (n_points, n, n)."""
        return np.einsum("ijk,ijl->ikl", self.rotation, self.coupling_frames)

    def projector_diagonal(self):
        """diag P(q_i) P(q_i)^T for each point, shape (n_points, n): prior variance of f / k."""
        if not self.weighted:  # P P^T = P = U U^T
            return np.sum(self.rotation**2 * self.in_distribution[:, :, None], axis=1)
        return np.sum(self.projector() ** 2, axis=2)

    def coupling_gram(self, rows=slice(None)):
        """C(q_i)^T C(q_i) (P(q_i) without a metric) for the points ``rows``."""
        frames = self.coupling_frames[rows]
        return np.einsum("iak,ial->ikl", frames, frames)

    def gram(self, K, other=None):
        """Reduced Gram matrix with blocks k(q_i, q'_j) C(q_i) C(q'_j)^T.

        ``K`` is the scalar kernel matrix between the points of ``self`` and of
        ``other`` (default: ``self``); the result has shape (M, M').
        """
        other = self if other is None else other
        m, m_other = self.uniform_dim, other.uniform_dim
        if self.shared and other.shared and m is not None and m_other is not None:
            # One m x m' block U^T U' for every pair: a Kronecker product.
            inner = self.coupling[:m] @ other.coupling[:m_other].T
            gram = K[:, None, :, None] * inner[None, :, None, :]
            return gram.reshape(self.n_reduced, other.n_reduced)
        if m is None or m_other is None:
            inner = self.coupling @ other.coupling.T
            inner *= K[np.ix_(self.owner, other.owner)]
            return inner
        gram = np.empty((self.n_reduced, other.n_reduced))
        for rows, _, panel in self._coupling_panels(other, out=gram):
            count = rows.stop - rows.start
            panel.reshape(count, m, other.n_points, m_other)[...] *= K[rows, None, :, None]
        return gram

    def _coupling_panels(self, other, out=None):
        """C C'^T in panels of rows (written into ``out`` if given), with the
        points and reduced rows each covers, for uniform dimensions.

        Each panel is used while it is in cache: in gram and contract this
        halves the time of a pass for the product and another for its use.
        """
        m = self.uniform_dim
        for rows in gen_batches(self.n_points, _PANEL):
            reduced = slice(rows.start * m, rows.stop * m)
            target = None if out is None else out[reduced]
            yield rows, reduced, np.matmul(self.coupling[reduced], other.coupling.T, out=target)

    def contract(self, W, g):
        """Adjoint of :meth:`gram` at a a^T - W: the N x N matrix S with
        sum(S * K) = sum((a a^T - W) * gram(K)) for every K.

        ``g`` is the pullback of a (:meth:`pullback`, shape (N, n)): the
        adjoint of the rank-one part is g g^T, so that a a^T - W, the
        likelihood's weights, is never formed. W is symmetric there, and so is
        S: with a uniform dimension only the entries of W on and above its
        diagonal are read (half the work), so that the transpose of a lower
        triangle from LAPACK serves as W. S is made tile by tile in one
        reused buffer of about 1 MB: no R x R or N x N temporary, each tile's
        product and sums done while it is in cache.
        """
        m = self.uniform_dim
        if m is None:
            weighted = W * (self.coupling @ self.coupling.T)
            members = sparse.csr_array(
                (np.ones(self.n_reduced), (self.owner, np.arange(self.n_reduced))),
                shape=(self.n_points, self.n_reduced),
            )
            S = g @ g.T
            S -= members @ (members @ weighted).T
            return S
        N, C = self.n_points, self.coupling
        rows_per_tile = min(N, _TILE_ROWS)
        columns_per_tile = max(rows_per_tile, _TILE_ENTRIES // (rows_per_tile * max(m, 1) ** 2))
        S = np.empty((N, N))
        buffer = np.empty(rows_per_tile * m * columns_per_tile * m)
        for rows in gen_batches(N, rows_per_tile):
            first, count = rows.start * m, (rows.stop - rows.start) * m
            coupling = C[first : first + count]
            # this row panel's diagonal block and the blocks right of it, by tiles
            for columns in gen_batches(N - rows.start, columns_per_tile):
                columns = slice(rows.start + columns.start, rows.start + columns.stop)
                left, width = columns.start * m, (columns.stop - columns.start) * m
                tile = buffer[: count * width].reshape(count, width)
                np.matmul(coupling, C[left : left + width].T, out=tile)
                weights = W[first : first + count, left : left + width]
                if columns.start == rows.start:  # the diagonal block: its upper triangle mirrored
                    square = weights[:, :count]
                    tile[:, :count] *= np.triu(square) + np.triu(square, 1).T
                    tile[:, count:] *= weights[:, count:]
                else:
                    tile *= weights
                total = S[rows, columns]
                np.matmul(g[rows], g[columns].T, out=total)
                blocks = tile.reshape(rows.stop - rows.start, m, columns.stop - columns.start, m)
                # differences of strided slices: far faster than a reduction over axes (1, 3)
                for a in range(m):
                    for b in range(m):
                        total -= blocks[:, a, :, b]
        return _symmetric_from_upper(S)

    def contract_outputs(self, W, K):
        """The n x n matrix sum_bc W_bc K(b, c) c_b^T c_c, c_b the coupling rows.

        The adjoint of :meth:`mixed` in the Gram: for G(L) = gram_L(K) the
        derivative of sum(W * G) along dL is 2 <contract_outputs(W, K) L, dL>.
        ``W`` is a symmetric (M, M) matrix (both triangles are read), ``K`` the
        (N, N) kernel matrix; computed in panels of rows, never an M x M temporary.
        """
        n = self.coupling.shape[1]
        total = np.zeros((n, n))
        for rows in gen_batches(self.n_reduced, _PANEL * 4):
            weighted = W[rows] * K[np.ix_(self.owner[rows], self.owner)]
            total += self.coupling[rows].T @ (weighted @ self.coupling)
        return total


def concatenate_frames(first, second):
    """The frames of the points of ``first`` followed by those of ``second``."""
    coupling = None
    if first.weighted or second.weighted:
        coupling = np.concatenate([first.coupling_frames, second.coupling_frames])
    return Frames(
        *(
            np.concatenate([a, b])
            for a, b in ((first.rotation, second.rotation), (first.rank, second.rank))
        ),
        shared=False,
        particular=np.concatenate([first.particular, second.particular]),
        coupling=coupling,
    )


def _scaled(A, b=None):
    """(A_i / a_i, b_i / a_i), point by point, a_i the least power of 2 above
    max |A_i| (1 where A_i = 0): exact divisions, the largest entry in [1/2, 1)."""
    scale = np.ldexp(1.0, np.frexp(np.max(np.abs(A), axis=(1, 2), initial=0.0))[1])
    return A / scale[:, None, None], None if b is None else b / scale[:, None]


def _coupling(rotation, rank, M):
    """C = (U^T M U)^-1 U^T M in the D_q rows of each rotated frame, zeros elsewhere.

    In the rotated frame R = V^T the metric is R M R^T; its D_q block is
    inverted by solving with that block padded by the identity elsewhere, so
    points of any rank are done in one batched solve.
    """
    n = rotation.shape[1]
    inside = np.arange(n)[None, :] >= rank[:, None]
    rotated = rotation @ M @ rotation.transpose(0, 2, 1)
    block = np.where(inside[:, :, None] & inside[:, None, :], rotated, 0.0)
    block += np.eye(n) * ~inside[:, :, None]
    return np.linalg.solve(block, rotated * inside[:, :, None]) @ rotation


def frames_at(X, n_outputs, constraint, metric):
    """The frames of D_q at the rows of X for ``constraint`` and ``metric``, and
    the values (A, b, M) they were built from (Nones without a constraint).

    ``n_outputs`` is checked against the constraint's; without a constraint it
    must be given (D_q = R^n).
    """
    if constraint is None:
        return Frames.unconstrained(X.shape[0], n_outputs), (None, None, None)
    A, b = evaluate_constraint(constraint, X, n_outputs)
    M = None if metric is None else evaluate_metric(metric, X, A.shape[2])
    return Frames.from_constraint(A, b, M), (A, b, M)
