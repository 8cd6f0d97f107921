"""Warnings that point at the user's code, however deep in sknhgp or scikit-learn they arise."""

import os
import sys
import threading
import warnings
from contextlib import contextmanager

import joblib
import scipy
import sklearn

# joblib: GridSearchCV's and cross_validate's fits run in its Parallel, in process
_INTERNAL = tuple(
    os.path.dirname(str(module.__file__)) + os.sep
    for module in (sys.modules[__name__.partition(".")[0]], sklearn, scipy, joblib)
)


def warn(message, category=UserWarning):
    """``warnings.warn`` with the stacklevel of the first frame outside sknhgp,
    scikit-learn, scipy and joblib.

    A fixed stacklevel is wrong as soon as the call comes through a Pipeline,
    GridSearchCV or a helper of ours: the warning must name the user's line.
    """
    frame, level = sys._getframe(1), 2  # 2: the caller of warn
    while frame is not None and frame.f_code.co_filename.startswith(_INTERNAL):
        frame, level = frame.f_back, level + 1
    warnings.warn(message, category, stacklevel=level)


# warnings.catch_warnings swaps the process's filters and showwarning, and two
# threads inside it at once restore each other's (before Python 3.14): a
# threaded grid search left an "always" filter and a showwarning writing to a
# dead list, every later warning lost. The package's captures take turns.
_CAPTURE = threading.RLock()


@contextmanager
def captured(action="always"):
    """The warnings raised meanwhile, as ``warnings.catch_warnings(record=True)``
    with ``action`` for all of them, one thread at a time."""
    with _CAPTURE, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter(action)
        yield caught
