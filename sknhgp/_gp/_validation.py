"""The estimators' checks of their input, each with its one message.

Both the in-process fit (:mod:`._shell`) and the distributed one
(:mod:`._distributed`) raise these.
"""

import numpy as np


def _passes_as_it_is(estimator, X):
    """Whether ``validate_data(estimator, X, reset=False, dtype=np.float64)`` would
    return X itself, silently: a plain finite float64 matrix of the fitted
    width, for an estimator fitted without feature names.

    Then the validation is this check (a few microseconds), not scikit-learn's
    (about 130: a rollout predicts at one point per step, hundreds of times).
    Anything else (lists, DataFrames, other dtypes, NaN, a wrong width, an
    unfitted estimator) goes through validate_data, with its conversions,
    warnings and errors.
    """
    state = estimator.__dict__
    return (
        type(X) is np.ndarray
        and X.dtype == np.float64
        and X.ndim == 2
        and X.shape[0] > 0
        and X.shape[1] == state.get("n_features_in_", -1)
        and "feature_names_in_" not in state
        and bool(np.isfinite(X).all())
    )
