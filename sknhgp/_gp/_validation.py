"""The estimators' checks of their input, each with its one message.

Both the in-process fit (:mod:`._shell`) and the distributed one
(:mod:`._distributed`) raise these, and the normalisation of either
(:mod:`._normalisation`) checks its scale here.
"""

import copy

import joblib
import numpy as np
from sklearn.gaussian_process.kernels import Kernel

# What partial_fit may find changed since the fit: how later refits run, and
# alpha (the noise floor of the batch it adds), not the model.
BATCH_SETTINGS = frozenset(
    {
        "alpha",
        "optimizer",
        "n_restarts_optimizer",
        "random_state",
        "verbose",
        "refit_every",
        "copy_X_train",
        "optimize_inducing",
        "exact_start",
    }
)

# The normalised targets' scale must square to a normal float (noise variances).
SCALE_RANGE = (np.sqrt(np.finfo(float).tiny) * 1e3, np.sqrt(np.finfo(float).max) * 1e-3)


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


def check_finite(values, name):
    """A ValueError, in scikit-learn's words, where ``values`` (X or y) are not all finite."""
    if not np.all(np.isfinite(values)):
        raise ValueError(f"Input {name} contains NaN or infinity.")


def check_n_targets(n_targets, n_outputs):
    """A ValueError, in scikit-learn's words, where y's ``n_outputs`` is not ``n_targets``."""
    if n_targets is not None and n_outputs != n_targets:
        raise ValueError(
            "The number of targets seen in `y` is different from the parameter "
            f"`n_targets`. Got {n_outputs} != {n_targets}."
        )


def check_alpha_shape(shape, n_samples, scalar_shapes=((), (1,))):
    """A ValueError unless an alpha of this ``shape`` is one of ``scalar_shapes``
    (one value for all samples) or has one entry per sample."""
    if tuple(shape) not in (*scalar_shapes, (n_samples,)):
        raise ValueError(
            "alpha must be a scalar or an array with one entry per sample "
            f"({n_samples}); got shape {shape}"
        )


def check_alpha_values(alpha):
    """A ValueError unless every entry of ``alpha`` is finite and non-negative."""
    if not np.all(np.isfinite(alpha)) or np.any(alpha < 0):
        raise ValueError("alpha must be finite and non-negative")


def check_target_peak(estimator, peak):
    """A ValueError where targets of magnitude ``peak`` square past float64 and
    ``estimator`` does not bring them to unit scale first (``normalize_y``)."""
    if peak > SCALE_RANGE[1] and not estimator._normalises_any_scale():
        raise ValueError(
            f"y has entries of magnitude {peak:.3g}, whose squares overflow float64: "
            + ("set normalize_y=True or " if estimator._normalize_y_rescales else "")
            + "rescale y."
        )


def checked_rms(rms):
    """``rms``, or a ValueError when its square is not a normal float."""
    low, high = SCALE_RANGE
    if not low <= rms <= high and rms != 0:
        raise ValueError(
            f"normalize_y=True: the targets' RMS is {rms:.3g}, whose square (a noise "
            f"variance) is not a normal float64; rescale y to within [{low:.1g}, "
            f"{high:.1g}] first."
        )
    return rms


def fit_settings(estimator):
    """The parameters of the model a fit makes, for :func:`check_unchanged_since_fit`,
    copied: a kernel, an array (a fixed W, the inducing points), a list or any
    object with parameters changed in place or by a nested ``set_params`` is seen
    too (what cannot be copied is kept as it is)."""
    return {
        name: _copied(value)
        for name, value in estimator.get_params(deep=False).items()
        if name not in BATCH_SETTINGS
    }


def _copied(value):
    """A copy of what can change in place and be compared (arrays, objects with
    parameters, containers of them); anything else, e.g. a callable compared by
    identity, as it is."""
    if isinstance(value, list | tuple):
        return type(value)(_copied(item) for item in value)
    if isinstance(value, np.ndarray) or hasattr(value, "get_params"):
        try:
            return copy.deepcopy(value)
        except Exception:  # e.g. an object holding a lock or a connection
            return value
    return value


def _same(a, b):
    if a is b:
        return True
    if hasattr(a, "get_params") and not isinstance(a, Kernel):  # equal if their parameters are
        if type(a) is not type(b):
            return False
        params_a, params_b = a.get_params(deep=False), b.get_params(deep=False)
        return params_a.keys() == params_b.keys() and all(
            _same(params_a[name], params_b[name]) for name in params_a
        )
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return type(a) is type(b) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.shape(a) == np.shape(b) and bool(np.array_equal(a, b))
    try:
        if bool(a == b):
            return True
    except (TypeError, ValueError):  # e.g. a list holding arrays: not known to be equal
        return False
    # a copy (made with its owner's parameters) of a partial, a callable instance or
    # a bound method: not == to its original, the same if it pickles the same
    if type(a) is not type(b) or not callable(a):
        return False
    try:
        return joblib.hash(a) == joblib.hash(b)
    except Exception:  # e.g. a lambda: not known to be the same
        return False


def check_unchanged_since_fit(estimator):
    """A ValueError naming the model's parameters that set_params changed since
    the fit: partial_fit adds samples to the fitted model, it cannot change it."""
    settings = estimator.__dict__.get("_fit_settings", {})
    changed = [
        name for name, value in settings.items() if not _same(value, getattr(estimator, name))
    ]
    if changed:
        allowed = ", ".join(sorted(BATCH_SETTINGS & set(estimator.get_params(deep=False))))
        raise ValueError(
            f"partial_fit adds samples to the fitted model, but {', '.join(changed)} "
            f"changed since the fit (set_params). Call fit to start from the new "
            f"parameters; between partial_fit calls only {allowed} may change."
        )


def check_kernel(kernel, optimised):
    """A clear error for a kernel a fit cannot start from: a part that is not a
    kernel (``ActiveDims(None, ...)``), or, if ``optimised``, a free
    hyperparameter that is not a positive number (the optimiser moves its log,
    theta, which is then NaN or infinite; fixed at 0, a DotProduct's sigma_0 is
    the user's choice)."""
    try:
        theta = kernel.theta
        free = [h for h in kernel.hyperparameters if not h.fixed]
    except (AttributeError, TypeError) as exc:
        raise TypeError(f"kernel {kernel!r} is not a valid scikit-learn kernel: {exc}") from exc
    names = [h.name for h in free for _ in range(h.n_elements)]
    bad = np.flatnonzero(~np.isfinite(theta)) if optimised else np.zeros(0, dtype=int)
    if bad.size and len(names) == theta.size:
        name = names[bad[0]]
        value = kernel.get_params().get(name)
        raise ValueError(
            f"kernel: the hyperparameter {name} = {value!r} must be positive and finite "
            "(the optimiser moves its log)"
        )
    if bad.size:
        raise ValueError(f"kernel {kernel!r} has hyperparameters whose log (theta) is not finite")
