"""A constant diagonal metric: Gauss' principle's weights of the outputs."""

from typing import Any

import numpy as np
from sklearn.base import BaseEstimator

from .._core._callables import real_array
from .._core._typing import Array, ArrayLike


class DiagonalMetric(BaseEstimator):
    r"""M(q) = diag(weights) at every q: which outputs the constraint corrects.

    The NH GP projects its latent field g onto D_q with
    :math:`P_M = I - M^{-1} A^\top (A M^{-1} A^\top)^{-1} A`: the correction
    that makes :math:`A f = 0` is the least in M's norm, so an output of large
    weight keeps its latent value and those of small weight absorb the
    correction. With ``weights`` of 1e3 on a robot's heading the constraint
    corrects the positions' rates from the heading rate, never the other way
    round (the user guide's "Output covariance" measures it). Only the ratios
    of the weights matter.

    Parameters
    ----------
    weights : array-like of shape (n_outputs,)
        Positive, finite weights, one per output.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.constraints import DiagonalMetric
    >>> DiagonalMetric([1.0, 1.0, 1e3])(np.zeros((2, 3))).shape
    (2, 3, 3)
    """

    def __init__(self, weights: Any) -> None:
        self.weights = weights

    def __call__(self, X: ArrayLike) -> Array:
        weights = real_array(self.weights, "weights must be", ValueError)
        if weights.ndim != 1 or not np.all(np.isfinite(weights) & (weights > 0)):
            raise ValueError(
                f"weights must be positive finite numbers, one per output; got {self.weights!r}"
            )
        return np.broadcast_to(np.diag(weights), (np.shape(X)[0],) + 2 * weights.shape).copy()
