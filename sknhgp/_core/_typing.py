"""Type aliases of the public API."""

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]
# constraint(X) -> A of shape (n, k, d), or the pair (A, b) of an affine constraint
Constraint = Callable[[Array], ArrayLike | tuple[ArrayLike, ArrayLike]]
# a field, a prior mean, a basis or a metric: X -> an array
Field = Callable[[Array], ArrayLike]
RandomState = int | np.random.RandomState | None
Optimizer = str | Callable[..., Any] | None

__all__ = ["Array", "ArrayLike", "Constraint", "Field", "Optimizer", "RandomState"]
