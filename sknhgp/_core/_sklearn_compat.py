"""The private scikit-learn APIs sknhgp relies on, in one place.

scikit-learn may move or change these between releases without deprecation
(as imbalanced-learn's ``_sklearn_compat.py`` tracks them). Everything else in
sknhgp uses scikit-learn's public API; ``tests/test_compliance.py`` and the
minimum-versions CI run (scikit-learn 1.6) check these still work.
"""

import numpy as np
from sklearn.base import _fit_context
from sklearn.utils._param_validation import HasMethods, Interval, StrOptions
from sklearn.utils.validation import _num_samples


def gpr_mean(gp, X):
    """``gp.predict(X)`` of a fitted GaussianProcessRegressor, for an X already
    validated (a float64 matrix of its width): scikit-learn's arithmetic in its
    order, without validating X again (which is most of a one-point predict).

    Reads the fitted ``kernel_``, ``X_train_``, ``alpha_``, ``_y_train_std`` and
    ``_y_train_mean``; ``tests/test_compliance.py`` checks it equals ``predict``
    bit for bit.
    """
    y_mean = gp.kernel_(X, gp.X_train_) @ gp.alpha_
    y_mean = gp._y_train_std * y_mean + gp._y_train_mean
    if y_mean.ndim > 1 and y_mean.shape[1] == 1:
        y_mean = np.squeeze(y_mean, axis=1)
    return y_mean


__all__ = [
    "HasMethods",
    "Interval",
    "StrOptions",
    "_fit_context",
    "_num_samples",
    "gpr_mean",
]
