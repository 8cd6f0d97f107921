"""Checks of the settings every layer takes: numbers and columns, each error naming the setting."""

from numbers import Real

import numpy as np


def _is_real(value):
    return isinstance(value, Real) and not isinstance(value, bool)


def is_integer(value):
    """A Python or NumPy integer, not a bool (which would pass for 0 or 1)."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def positive(value, name):
    """``value`` as a positive finite float, or a ValueError naming ``name``."""
    if not _is_real(value) or not 0 < value < np.inf:
        raise ValueError(f"{name} must be a positive finite number; got {value!r}")
    return float(value)


def non_negative(value, name):
    """``value`` as a non-negative finite float, or a ValueError naming ``name``."""
    if not _is_real(value) or not 0 <= value < np.inf:
        raise ValueError(f"{name} must be a finite number >= 0; got {value!r}")
    return float(value)


def columns(value, name, n=None, of="X"):
    """``value`` as a list of column indices of ``of`` (below ``n`` if given), or a
    clear error: a TypeError for a bare int or no sequence, a ValueError for
    other entries."""
    if is_integer(value):
        raise TypeError(
            f"{name} must be a sequence of columns, e.g. [{value}]; got the int {value}"
        )
    try:
        entries = list(value)
    except TypeError:
        raise TypeError(
            f"{name} must be a sequence of columns of {of}, e.g. [2] or () for none; got {value!r}"
        ) from None
    bad = [c for c in entries if not is_integer(c) or c < 0 or (n is not None and c >= n)]
    if bad:
        span = "integers >= 0" if n is None else f"integers 0 to {n - 1}"
        raise ValueError(f"{name} must be columns of {of} ({span}); got {value!r}")
    return [int(c) for c in entries]
