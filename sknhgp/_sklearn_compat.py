"""The private scikit-learn APIs sknhgp relies on, in one place.

scikit-learn may move or change these between releases without deprecation
(as imbalanced-learn's ``_sklearn_compat.py`` tracks them). Everything else in
sknhgp uses scikit-learn's public API; ``tests/test_compliance.py`` and the
minimum-versions CI run (scikit-learn 1.6) check these still work.
"""

from sklearn.base import _fit_context
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import _num_samples


def check_kernel_bounds(kernel):
    """Warn of hyperparameters close to their bounds, as scikit-learn's fit does."""
    kernel._check_bounds_params()


__all__ = ["Interval", "StrOptions", "_fit_context", "_num_samples", "check_kernel_bounds"]
