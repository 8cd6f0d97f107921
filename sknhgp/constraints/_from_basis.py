"""FromBasis: the constraint A(q) whose kernel is the span of a given basis B(q) of D_q."""

import numpy as np

from .._core._callables import evaluate_basis, readable
from .._core._typing import Array, ArrayLike, Field
from .._geometry._frames import rank_tolerance


class FromBasis:
    """The constraint A(q) with ker A(q) = span of the columns of ``basis(q)``.

    A(q) is an orthonormal basis of the orthogonal complement of span B(q),
    from an SVD of B(q). Where the rank of B(q) is below the largest, A(q) has
    as many more rows (padded with zero rows where the rank is higher), so
    ker A(q) = span B(q) at every point. It pickles and clones whenever
    ``basis`` does (a module-level function, a partial, a bound method of a
    picklable object).

    Parameters
    ----------
    basis : callable
        ``basis(X) -> B`` of shape (n_samples, n, m): m vectors spanning D_q,
        not necessarily orthonormal nor independent.

    Examples
    --------
    The unicycle moves along its heading or turns in place:

    >>> import numpy as np
    >>> from sknhgp.constraints import FromBasis
    >>> def unicycle_basis(X):
    ...     c, s, z, o = np.cos(X[:, 2]), np.sin(X[:, 2]), 0 * X[:, 2], 1 + 0 * X[:, 2]
    ...     return np.stack([np.stack([c, s, z], 1), np.stack([z, z, o], 1)], axis=2)
    >>> q = np.array([[0.0, 0.0, 0.5]])
    >>> A = FromBasis(unicycle_basis)(q)
    >>> A.shape
    (1, 1, 3)
    >>> bool(np.allclose(A[0] @ unicycle_basis(q)[0], 0))
    True
    """

    def __init__(self, basis: Field) -> None:
        self.basis = basis

    def __call__(self, X: ArrayLike) -> Array:
        B = evaluate_basis(self.basis, X)
        u, s, _ = np.linalg.svd(B, full_matrices=True)
        rank = np.sum(s > rank_tolerance(s, B.shape[1:])[:, None], axis=1)
        n = B.shape[1]
        n_rows = n - rank.min(initial=n)
        # Columns rank_i.. of u span the complement of span B(q_i); keep the last n_rows.
        complement = u[:, :, n - n_rows :].transpose(0, 2, 1).copy()
        padding = np.arange(n - n_rows, n)[None, :] < rank[:, None]
        complement[padding] = 0.0
        return complement

    def __eq__(self, other):
        return type(self) is type(other) and self.basis == other.basis

    def __repr__(self):
        return f"FromBasis({readable(self.basis)!r})"
