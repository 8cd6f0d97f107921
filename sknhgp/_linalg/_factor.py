"""A Cholesky factor that grows by rows without copying what it had.

Adding b rows to an n x n factor L, [[L, 0], [B^T, L22]], would copy L into
a new (n + b)^2 array: a pass over memory that costs more than the update's
own work (one triangular solve with b right-hand sides). A
:class:`GrownFactor` keeps the factor of the fit as it is and the new row
blocks beside it, and solves block by block with the same flops. Its blocks
are never written once made, so the factor before an update stays valid. When
the appended rows reach a quarter of the base, they are merged into a new
dense base: the copies cost O(1) amortised passes per added row block.
"""

import numpy as np
from scipy.linalg import solve_triangular

# Merge the row blocks into one dense base once they have this fraction of its rows...
_MERGE_FRACTION = 0.25
# ... or once there are this many (each solve loops over them in Python).
_MERGE_BLOCKS = 64


def _lower(L, B):
    return solve_triangular(L, B, lower=True, check_finite=False)


def _upper(L, B):
    return solve_triangular(L, B, lower=True, trans="T", check_finite=False)


class GrownFactor:
    """L = [[base, 0, ...], [B_1^T, L_1, 0, ...], [B_2^T, L_2, ...]] (lower triangular).

    Parameters
    ----------
    base : ndarray of shape (n0, n0)
        The dense lower factor of the first rows.
    rows : tuple of (ndarray of shape (b_k, n_k), ndarray of shape (b_k, b_k))
        Each appended row block: its part left of the diagonal (B_k^T, n_k
        the rows before it) and its lower diagonal block L_k.
    """

    def __init__(self, base, rows=()):
        self.base, self.rows = base, tuple(rows)

    @property
    def shape(self):
        n = self.base.shape[0] + sum(diagonal.shape[0] for _, diagonal in self.rows)
        return (n, n)

    def diagonal(self):
        return np.concatenate([np.diag(self.base)] + [np.diag(d) for _, d in self.rows])

    def whiten(self, R):
        """L^-1 R for R of shape (n, ...), by forward substitution over the blocks."""
        n0 = self.base.shape[0]
        out = np.empty(R.shape)
        out[:n0] = _lower(self.base, R[:n0])
        start = n0
        for left, diagonal in self.rows:
            stop = start + diagonal.shape[0]
            out[start:stop] = _lower(diagonal, R[start:stop] - left @ out[:start])
            start = stop
        return out

    def unwhiten(self, R):
        """L^-T R, by backward substitution over the blocks."""
        out = np.array(R, dtype=float)  # updated in place from the last block up
        stop = out.shape[0]
        for left, diagonal in reversed(self.rows):
            start = stop - diagonal.shape[0]
            out[start:stop] = _upper(diagonal, out[start:stop])
            out[:start] -= left.T @ out[start:stop]
            stop = start
        out[:stop] = _upper(self.base, out[:stop])
        return out

    def dense(self):
        """L as one (n, n) lower triangular array (Fortran order, as LAPACK's)."""
        if not self.rows:
            return self.base
        n, n0 = self.shape[0], self.base.shape[0]
        L = np.zeros((n, n), order="F")
        L[:n0, :n0] = self.base
        start = n0
        for left, diagonal in self.rows:
            stop = start + diagonal.shape[0]
            L[start:stop, :start] = left
            L[start:stop, start:stop] = diagonal
            start = stop
        return L

    def append(self, cross, corner, factor, solution, rhs):
        """The factor with b rows more, and the solution of the grown system.

        ``cross`` is the new rows' block with the rows so far (n, b),
        ``corner`` theirs among themselves (b, b); ``factor`` is the Cholesky
        of a matrix (raising LinAlgError where it is not positive definite).
        ``solution`` is x = (L L^T)^-1 z of the rows so far (n, k), ``rhs``
        the new rows' z (b, k): by the block inverse the grown solution is
        [x - L^-T (B y), y] with y = S^-1 (rhs - cross^T x), S = L22 L22^T the
        Schur complement, so that z is never solved with from scratch.

        ``self`` is not changed: the result shares its blocks.
        """
        B = self.whiten(cross)
        schur = corner - B.T @ B
        if not np.all(np.isfinite(schur)):
            raise np.linalg.LinAlgError("the Schur complement of the new rows is not finite")
        L22 = factor(schur)
        y = _upper(L22, _lower(L22, rhs - cross.T @ solution))
        grown_solution = np.concatenate([solution - self.unwhiten(B @ y), y])
        grown = GrownFactor(self.base, self.rows + ((np.ascontiguousarray(B.T), L22),))
        appended = grown.shape[0] - self.base.shape[0]
        if appended > _MERGE_FRACTION * self.base.shape[0] or len(grown.rows) > _MERGE_BLOCKS:
            grown = GrownFactor(grown.dense())
        return grown, grown_solution
