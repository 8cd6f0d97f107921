"""Checks of a system's settings (its data protocol), so a bad one is named, not broadcast.

The systems store their settings as given (like estimators); these checks run
where the settings are used (``training_data``, ``logs``, ``test_trajectory``,
the fields), and name the setting, what is wrong and the fix.
"""

import functools
import inspect
import math
from numbers import Integral, Real

import numpy as np

from .._core._checks import non_negative, positive


def vector(value, length, name, what):
    """``value`` as a finite float vector of ``length`` entries (one per ``what``)."""
    array = np.asarray(value, dtype=float) if _numeric(value) else None
    if array is None or array.shape != (length,) or not np.isfinite(array).all():
        raise ValueError(f"{name} must be {length} finite number(s), one per {what}; got {value!r}")
    return array


def starts(value, width, name):
    """``value`` as finite start states of ``width`` coordinates, one or a row each,
    or a ValueError naming the setting ``name``."""
    array = np.asarray(value, dtype=float) if _numeric(value) else None
    if array is None or array.ndim not in (1, 2) or array.shape[-1] != width or not array.size:
        raise ValueError(
            f"{name} must hold at least one state of {width} coordinates (one, or one "
            f"per row); got {value!r}"
        )
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite; got {value!r}")
    return array


def _numeric(value):
    try:
        np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return True


# the types of settings checked without an abstract-class test (the fields run
# the check at every call)
_PLAIN = (float, int, np.float64)


@functools.cache
def _numeric_settings(cls):
    """The settings of ``cls`` whose default is a number (read once per class)."""
    return tuple(
        name
        for name, parameter in inspect.signature(cls.__init__).parameters.items()
        if isinstance(parameter.default, Real) and not isinstance(parameter.default, bool)
    )


def check_constants(system):
    """Every setting whose default is a number is one, finite (a radius of NaN, a
    mass given as a list); those the class names in ``_positive`` are above 0
    (a mass of 0 or -1). Run by the fields too, at every call: the settings are
    public attributes, and set_params changes them."""
    for name in _numeric_settings(type(system)):
        value = getattr(system, name, 0.0)
        numeric = type(value) in _PLAIN or (isinstance(value, Real) and not isinstance(value, bool))
        if not (numeric and math.isfinite(value)):
            raise ValueError(f"{name} must be a finite number; got {value!r}")
    for name in system._positive:
        value = getattr(system, name)
        if not (type(value) in _PLAIN and 0 < value < math.inf):
            positive(value, name)


def check_protocol(system, horizon, *noises):
    """The constants (:func:`check_constants`), ``dt``, the horizon named
    ``horizon`` and the noise stds named ``noises``."""
    check_constants(system)
    positive(system.dt, "dt")
    if positive(getattr(system, horizon), horizon) < system.dt:
        raise ValueError(
            f"{horizon} = {getattr(system, horizon)!r} is shorter than dt = {system.dt!r}: "
            "a trajectory needs at least one step"
        )
    for noise in noises:
        non_negative(getattr(system, noise), noise)


def draw_rows(rng, pool, n_train):
    """``n_train`` rows of ``pool`` drawn without replacement."""
    if isinstance(n_train, bool) or not isinstance(n_train, Integral) or n_train < 1:
        raise ValueError(f"n_train must be a positive integer; got {n_train!r}")
    if n_train > len(pool):
        raise ValueError(
            f"n_train = {n_train} is above the {len(pool)} sampled states the training "
            "trajectories give (drawn without replacement): lower n_train, or lengthen "
            "train_horizon, shorten dt or add initial_conditions"
        )
    return pool[rng.choice(len(pool), n_train, replace=False)]


def missing(system, method):
    """The NotImplementedError of a subclass that does not define ``method``."""
    return NotImplementedError(
        f"{type(system).__name__} must define {method}: a subclass of "
        f"{_base_name(system)} provides it (see the class's example)"
    )


def _base_name(system):
    """The public base of the package ``system`` derives from (the shared private one is not it)."""
    bases = [
        c.__name__
        for c in type(system).__mro__
        if c.__module__.startswith("sknhgp") and not c.__name__.startswith("_")
    ]
    return bases[-1] if bases else type(system).__name__
