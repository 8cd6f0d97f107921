"""Evaluate the user's constraint and prior-mean callables, with clear errors."""

import functools
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator


def _call(func, name, X, as_array=True):
    """func(X) on a copy of X, so that a callable writing into its argument
    cannot corrupt the training inputs or the caller's array."""
    try:
        value = func(np.array(X, copy=True))
    except Exception as exc:
        raise ValueError(
            f"{name}(X) raised {type(exc).__name__} on X of shape {X.shape}: {exc}"
        ) from exc
    return _as_array(value, name) if as_array else value


def real_array(value: Any, requirement: str, error: type = TypeError, shape: Any = None) -> Any:
    """``value`` as a float64 array, or ``error("<requirement> a numeric array ...")``.

    Complex values are refused: casting them would drop the imaginary part with
    only a warning. ``shape``, if given, is named in the message.
    """
    wanted = f"{requirement} a {{}} array" + ("" if shape is None else f" of shape {shape}")
    try:
        array = np.asarray(value)
        if not np.iscomplexobj(array):
            return array.astype(np.float64, copy=False)
    except (TypeError, ValueError) as exc:
        raise error(f"{wanted.format('numeric')}, got {type(value).__name__} ({exc})") from None
    raise error(
        f"{wanted.format('real')}, got complex values (dtype {array.dtype}). Complex "
        "data not supported: return the real part if it is meant"
    )


def owned(array, value):
    """``array`` (converted from a callable's output ``value``) as one of our own:
    copied if the callable may still hold it (its buffer, or a view of it), so
    that its next call cannot change what we keep."""
    return array.copy() if array is value or array.base is not None else array


def _as_array(value, name):
    return owned(real_array(value, f"{name}(X) must return"), value)


def _check_finite(value, name, arguments="(X)"):
    if value.size == 0:  # no samples: nothing to check (and no rows to reshape into)
        return
    bad = ~np.isfinite(value.reshape(value.shape[0], -1)).all(axis=1)
    if np.any(bad):
        rows = np.flatnonzero(bad)
        raise ValueError(
            f"{name}{arguments} returned NaN or inf at {rows.size} of {value.shape[0]} "
            f"samples (first at row {rows[0]})"
        )


def evaluate_constraint(constraint, X, n_outputs=None):
    """A = constraint(X), or (A, b) for affine constraints A f = b, checked.

    Returns (A, b): A of shape (n_samples, n_constraints, n_outputs) and b of
    shape (n_samples, n_constraints), None for homogeneous constraints.
    """
    value = _call(constraint, "constraint", X, as_array=False)
    A, b = value if isinstance(value, tuple) and len(value) == 2 else (value, None)
    A = _as_array(A, "constraint")
    if A.ndim != 3 or A.shape[0] != X.shape[0]:
        raise ValueError(
            "constraint(X) must return A of shape (n_samples, n_constraints, "
            f"n_outputs) with n_samples={X.shape[0]}; got shape {A.shape}"
        )
    if n_outputs is not None and A.shape[2] != n_outputs:
        raise ValueError(
            f"the model has {n_outputs} output(s) (the columns of y, or n_targets before a "
            f"fit) but constraint(X) returned A of shape {A.shape}, whose last axis must "
            "equal the number of outputs"
        )
    _check_finite(A, "constraint")
    if b is not None:
        b = _as_array(b, "constraint")
        if b.shape != A.shape[:2]:
            raise ValueError(
                f"constraint(X) returned (A, b) with A of shape {A.shape}: b must have "
                f"shape (n_samples, n_constraints) = {A.shape[:2]}; got {b.shape}"
            )
        _check_finite(b, "constraint")
    return A, b


def evaluate_prior_mean(prior_mean, X, n_outputs):
    """mu = prior_mean(X), checked to have shape (n_samples, n_outputs); zeros for None."""
    if prior_mean is None:
        return np.zeros((X.shape[0], n_outputs))
    mean = _call(prior_mean, "prior_mean", X)
    expected = (X.shape[0], n_outputs)
    if n_outputs == 1 and mean.shape == (X.shape[0],):  # y of shape (n,) or (n, 1)
        mean = mean[:, None]
    if mean.shape != expected:
        raise ValueError(
            f"prior_mean(X) must return an array of shape {expected}; got shape {mean.shape}"
        )
    _check_finite(mean, "prior_mean")
    return mean


def evaluate_basis(basis, X, n_outputs=None):
    """B = basis(X), checked to have shape (n_samples, n_outputs, m) and be finite."""
    B = _call(basis, "basis", X)
    if B.ndim != 3 or B.shape[0] != X.shape[0] or (n_outputs and B.shape[1] != n_outputs):
        raise ValueError(
            "basis(X) must return B of shape (n_samples, n_outputs, m) with "
            f"n_samples={X.shape[0]}"
            + (f", n_outputs={n_outputs}" if n_outputs else "")
            + f"; got shape {B.shape}"
        )
    if B.shape[2] == 0:
        raise ValueError(
            f"basis(X) returned B of shape {B.shape} with no columns: D_q must have at "
            "least one direction (a system with none has no motion to learn)"
        )
    _check_finite(B, "basis")
    return B


def evaluate_metric(metric, X, n_outputs):
    """M = metric(X), checked to be (n_samples, n_outputs, n_outputs), symmetric, positive definite."""
    M = _call(metric, "metric", X)
    expected = (X.shape[0], n_outputs, n_outputs)
    if M.shape != expected:
        raise ValueError(f"metric(X) must return M of shape {expected}; got shape {M.shape}")
    _check_finite(M, "metric")
    scale = np.abs(M).max(axis=(1, 2), initial=0.0)
    asymmetric = np.abs(M - M.transpose(0, 2, 1)).max(axis=(1, 2), initial=0.0) > 1e-10 * scale
    if np.any(asymmetric):
        raise ValueError(
            f"metric(X) must be symmetric; it is not at {np.count_nonzero(asymmetric)} "
            f"of {X.shape[0]} samples (first at row {np.flatnonzero(asymmetric)[0]})"
        )
    try:
        np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        eigenvalues = np.linalg.eigvalsh(M)
        bad = np.flatnonzero(eigenvalues[:, 0] <= 0)
        raise ValueError(
            f"metric(X) must be positive definite; it is not at {bad.size} of "
            f"{X.shape[0]} samples (first at row {bad[0]}, smallest eigenvalue "
            f"{eigenvalues[bad[0], 0]:.3g})"
        ) from None
    return M


class _Named:
    """Shows a callable by its name in reprs."""

    def __init__(self, text):
        self.text = text

    def __repr__(self):
        return self.text


def readable(value):
    """A callable parameter as a readable name; anything else as it is.

    Functions by qualified name, bound methods as ``Class.method``, partials
    with their arguments, callable objects by their repr unless it is the
    default one (which only says where the object lives).
    """
    if isinstance(value, (BaseEstimator, type)) or not callable(value):
        return value
    if isinstance(value, functools.partial):
        arguments = [repr(readable(value.func))] + [repr(a) for a in value.args]
        arguments += [f"{k}={v!r}" for k, v in value.keywords.items()]
        return _Named(f"partial({', '.join(arguments)})")
    owner = getattr(value, "__self__", None)
    if owner is not None and hasattr(value, "__name__"):
        return _Named(f"{type(owner).__name__}.{value.__name__}")
    if hasattr(value, "__qualname__"):
        return _Named(value.__qualname__)
    text = repr(value)
    if " at 0x" in text and text.startswith("<"):
        return _Named(f"{type(value).__name__}()")
    return value
