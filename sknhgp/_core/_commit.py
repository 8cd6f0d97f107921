"""The all-or-nothing fit: a fit computes its attributes, then commits them at once."""

from collections.abc import Callable
from typing import Any, TypeVar

_Estimator = TypeVar("_Estimator")


def all_or_nothing(estimator: _Estimator, step: Callable[..., dict[str, Any]], *args) -> _Estimator:
    """Set on ``estimator`` the attributes ``step(*args)`` returns, or on any
    exception (an interrupt included) leave it exactly as it was.

    ``step`` must not change the estimator but for what scikit-learn's
    ``validate_data`` sets (``n_features_in_``), which the restore undoes.
    """
    previous = dict(estimator.__dict__)
    try:
        fitted = step(*args)
    except BaseException:
        estimator.__dict__.clear()
        estimator.__dict__.update(previous)
        raise
    estimator.__dict__.update(fitted)  # commit: nothing of the new state is visible before
    return estimator
