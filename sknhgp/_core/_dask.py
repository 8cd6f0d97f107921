"""Dask arrays in and out: detection, row chunks, and prediction chunk by chunk.

Nothing here imports dask unless a dask array is given (the ``cluster`` extra).
"""

import sys
from functools import partial

import numpy as np


def is_dask_array(value):
    """Whether ``value`` is a dask array (without importing dask)."""
    module = sys.modules.get("dask.array")
    return module is not None and isinstance(value, module.Array)


def check_not_dask_frame(value, name):
    """A TypeError for a dask DataFrame or Series, which would be computed
    into one process: the distributed fit takes dask arrays."""
    module = sys.modules.get("dask.dataframe")
    if module is not None and isinstance(value, (module.DataFrame, module.Series)):
        raise TypeError(
            f"{name} is a dask {type(value).__name__}: convert it to a dask array of rows "
            f"with {name}.to_dask_array(lengths=True) (the columns in the constraint's "
            "order) for a distributed fit"
        )


def check_not_dask(value, what):
    """A ValueError for a dask array given to ``what``, whose draws are joint over
    all its points: computed, it would gather every chunk into this process."""
    if is_dask_array(value):
        raise ValueError(
            f"{what} is not available for a dask array X: its draws are joint over all "
            "the query points, so every chunk would be gathered here. Compute a NumPy "
            "array of the points you need (predict takes dask arrays, with return_std)."
        )


def dask_modules():
    try:
        import dask
        import dask.array as da
    except ImportError as exc:  # pragma: no cover - dask arrays imply dask
        raise ImportError("dask arrays need dask: pip install 'sknhgp[cluster]'") from exc
    return dask, da


def known_chunks(value, name):
    if any(np.isnan(size) for size in value.shape):
        raise ValueError(
            f"{name} has unknown chunk sizes: call {name}.compute_chunk_sizes() first "
            "(or dask.dataframe's to_dask_array(lengths=True))"
        )
    return value


def as_dask(value, row_chunks, name):
    """``value`` as a dask array with these row chunks and one chunk of columns."""
    _, da = dask_modules()
    if not is_dask_array(value):
        value = np.asarray(value)
        if value.ndim == 0 or value.shape[0] != sum(row_chunks):
            return da.from_array(value)  # the caller reports the mismatch of rows
        return da.from_array(value, chunks=(row_chunks,) + value.shape[1:])
    value = known_chunks(value, name)
    if value.shape[0] != sum(row_chunks):
        return value  # the caller reports the mismatch of rows
    return value.rechunk((row_chunks,) + tuple(-1 for _ in value.shape[1:]))


def _predict_chunk(predict, block_size, return_std, x):
    X = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(X)):
        raise ValueError("Input X contains NaN or infinity.")
    outputs = predict(X, return_std, block_size)
    return np.stack(outputs, axis=-1) if return_std else outputs[0]


def predict_distributed(estimator, X, return_std, predict_block):
    """The estimator's prediction at the rows of the dask array X, as dask arrays.

    ``predict_block(points, return_std, block_size)`` is the in-process
    prediction (a list of arrays); it is shipped to each worker once.
    """
    dask, da = dask_modules()
    if X.ndim != 2:
        raise ValueError(f"Expected a 2-D dask array for X; got {X.ndim} dimensions")
    if X.dtype.kind not in "biuf":  # a cast to float64 would drop an imaginary part
        raise ValueError(
            f"X must be a real numeric array for a distributed prediction; got dtype {X.dtype}"
            + (" (Complex data not supported)" if X.dtype.kind == "c" else "")
        )
    expected = getattr(estimator, "n_features_in_", None)
    if expected is not None and X.shape[1] != expected:
        raise ValueError(
            f"X has {X.shape[1]} features, but {type(estimator).__name__} is expecting "
            f"{expected} features as input."
        )
    X = known_chunks(X, "X").rechunk({1: -1})
    if X.shape[0] == 0:
        raise ValueError(
            "Found array with 0 sample(s) (shape=(0, ...)) while a minimum of 1 is required."
        )
    block_size = estimator._block_size()
    probe = predict_block(np.asarray(X[:1], dtype=np.float64), False, block_size)[0]
    tail = probe.shape[1:] + ((2,) if return_std else ())
    shipped = dask.delayed(partial(_predict_chunk, predict_block, block_size, return_std))
    parts = [
        da.from_delayed(shipped(x), shape=(rows,) + tail, dtype=np.float64)
        for x, rows in zip(X.to_delayed().ravel(), X.chunks[0])
    ]
    out = da.concatenate(parts, axis=0) if parts else da.zeros((0,) + tail)
    return (out[..., 0], out[..., 1]) if return_std else out
