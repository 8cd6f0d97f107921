"""ActiveDims: a scikit-learn kernel applied to chosen columns of X, its
hyperparameters exposed as its own (so the estimators optimise them and
GridSearchCV reaches them by nested names)."""

from collections.abc import Sequence

import numpy as np
from sklearn.gaussian_process.kernels import Hyperparameter, Kernel


class ActiveDims(Kernel):
    """Apply ``kernel`` to the columns ``active_dims`` of X.

    The wrapped kernel's hyperparameters are this kernel's, under the prefix
    ``kernel__``: they appear in ``theta`` and ``bounds`` (so the estimator
    optimises them), their gradient is the wrapped kernel's, and nested
    parameter names such as ``kernel__k1__kernel__length_scale`` reach them
    from ``GridSearchCV``.

    Parameters
    ----------
    kernel : sklearn.gaussian_process.kernels.Kernel
        The kernel to apply.
    active_dims : sequence of int
        Columns of X that ``kernel`` sees, in that order: a non-empty 1-D
        sequence of non-negative integers (Python or NumPy) below
        ``X.shape[1]``. As in scikit-learn, it is stored as given and checked
        when the kernel is evaluated.

    Raises
    ------
    TypeError
        At evaluation, if ``active_dims`` is not a sequence (a bare int, a
        bool) or holds something else than integers (a float such as 2.7 or
        2.0, a bool).
    ValueError
        At evaluation, if ``active_dims`` is empty, not 1-D, or holds a
        negative index or one that is not a column of X.

    Examples
    --------
    The rolling disk's field depends on (phi, theta), columns 2 and 3 of q:

    >>> import numpy as np
    >>> from sklearn.gaussian_process.kernels import RBF
    >>> from sknhgp.kernels import ActiveDims
    >>> k = ActiveDims(RBF([1.0, 2.0]), active_dims=[2, 3])
    >>> k
    ActiveDims(RBF(length_scale=[1, 2]), active_dims=[2, 3])
    >>> q = np.array([[0.0, 0.0, 0.1, 0.2], [5.0, -3.0, 0.1, 0.2]])
    >>> k(q)  # (x, y) do not matter
    array([[1., 1.],
           [1., 1.]])
    >>> k.theta.shape
    (2,)
    """

    def __init__(self, kernel: Kernel, active_dims: Sequence[int]) -> None:
        self.kernel = kernel
        self.active_dims = active_dims

    def _select(self, X):
        if X is None:
            return None
        X = np.asarray(X)
        if X.ndim != 2:
            raise ValueError(
                f"ActiveDims selects columns of X of shape (n_samples, n_features); "
                f"got X of shape {X.shape}"
            )
        # an index array, not a slice: indexing gives another memory layout (the
        # columns' order in memory), which sums over the selection would round differently
        return X[:, self._kept_columns(X.shape[1])]

    def _kept_columns(self, n_features):
        """``_checked_dims(n_features)``, kept for the list (or tuple) of ints and
        the width it was checked for: the kernel is called at every step of a
        rollout, with the same ones. Any other ``active_dims`` is checked at
        every call."""
        dims = self.active_dims
        if type(dims) not in (list, tuple) or not all(type(d) is int for d in dims):
            return self._checked_dims(n_features)
        key = (tuple(dims), n_features)
        kept = self.__dict__.get("_columns")
        if kept is None or kept[0] != key:
            kept = self.__dict__["_columns"] = (key, self._checked_dims(n_features))
        return kept[1]

    def _checked_dims(self, n_features):
        """``active_dims`` as an int array of columns of an X of width n_features."""
        dims = self.active_dims
        # the usual list of in-range ints, checked in 1 us (the full check costs
        # 30 us, paid at every kernel call: a rollout calls predict at each step)
        if (
            type(dims) in (list, tuple)
            and dims
            and all(type(d) is int for d in dims)
            and 0 <= min(dims)
            and max(dims) < n_features
        ):
            return np.array(dims, dtype=np.intp)
        return self._validated_dims(n_features)

    def _validated_dims(self, n_features):
        """``_checked_dims`` for any ``active_dims``: the errors that name what is wrong."""
        dims = self.active_dims
        values = np.asarray(dims, dtype=object)
        if values.ndim == 0:
            integral = isinstance(dims, (int, np.integer)) and not isinstance(dims, bool)
            raise TypeError(
                "active_dims must be a 1-D sequence of column indices"
                + (f", e.g. [{dims}]" if integral else "")
                + f"; got the {type(dims).__name__} {dims!r}"
            )
        if values.ndim != 1:
            raise ValueError(
                f"active_dims must be a 1-D sequence of column indices; got shape {values.shape}"
            )
        if values.size == 0:
            raise ValueError("active_dims is empty: give at least one column of X")
        # a bool would select column 0 or 1, a float be truncated (2.7 -> 2): refuse both
        for d in values:
            if isinstance(d, (bool, np.bool_)) or not isinstance(d, (int, np.integer)):
                raise TypeError(
                    f"active_dims must hold integer column indices; got {d!r} "
                    f"({type(d).__name__}) in {dims!r}"
                )
        values = values.astype(np.intp)
        if np.any(values < 0):
            raise ValueError(
                f"active_dims must hold non-negative column indices; got {values.tolist()} "
                f"(write column n_features - j instead of -j: X has {n_features} columns)"
            )
        if np.any(values >= n_features):
            raise ValueError(
                f"active_dims {values.tolist()} holds column {values.max()}, but X has "
                f"{n_features} column(s) (indices 0 to {n_features - 1})"
            )
        return values

    @property
    def _inner(self):
        """The wrapped kernel, or a TypeError that says it must be one."""
        if not isinstance(self.kernel, Kernel):
            raise TypeError(
                f"ActiveDims needs a scikit-learn Kernel as kernel; got {self.kernel!r}"
            )
        return self.kernel

    def get_params(self, deep=True):
        params = dict(kernel=self.kernel, active_dims=self.active_dims)
        if deep:
            params.update(("kernel__" + k, v) for k, v in self._inner.get_params().items())
        return params

    @property
    def hyperparameters(self):
        return [
            Hyperparameter("kernel__" + h.name, h.value_type, h.bounds, h.n_elements)
            for h in self._inner.hyperparameters
        ]

    @property
    def theta(self):
        return self._inner.theta

    @theta.setter
    def theta(self, theta):
        self._inner.theta = theta

    @property
    def bounds(self):
        return self._inner.bounds

    def __call__(self, X, Y=None, eval_gradient=False):
        return self._inner(self._select(X), self._select(Y), eval_gradient=eval_gradient)

    def diag(self, X):
        return self._inner.diag(self._select(X))

    def is_stationary(self):
        return self.kernel.is_stationary()

    @property
    def requires_vector_input(self):
        return True

    def __eq__(self, other):
        return (
            type(self) is type(other)
            and self.kernel == other.kernel
            and list(np.atleast_1d(self.active_dims)) == list(np.atleast_1d(other.active_dims))
        )

    def __repr__(self):
        # never raise, even for active_dims that evaluation would refuse
        try:
            shown = np.asarray(self.active_dims).tolist()
        except Exception:  # a ragged sequence: show it as given
            shown = self.active_dims
        return f"ActiveDims({self.kernel!r}, active_dims={shown!r})"
