"""The fitted attributes that describe a model: hyperparameters in natural units,
noise, normalisation."""

import numpy as np


def kernel_hyperparameters(kernel):
    """The free hyperparameters of a kernel by nested name, in natural units."""
    params = kernel.get_params()
    return {
        h.name: (
            float(params[h.name])
            if np.ndim(params[h.name]) == 0
            else np.asarray(params[h.name], dtype=float)
        )
        for h in kernel.hyperparameters
        if not h.fixed
    }


def _per_output(value):
    """A float, or an array of one value per output where they differ."""
    value = np.asarray(value, dtype=float)
    return float(value.flat[0]) if value.size and np.all(value == value.flat[0]) else value


def _normalisation_attributes(data, scalar):
    """scikit-learn's ``_y_train_mean`` and ``_y_train_std``: the offset and the
    scale of the normalisation, one per output (scalars for normalised 1-D y)."""
    mean = np.array(np.broadcast_to(data.offset, (data.n_outputs,)), dtype=float)
    std = np.array(np.broadcast_to(data.scale, (data.n_outputs,)), dtype=float)
    return {"_y_train_mean": mean[0] if scalar else mean, "_y_train_std": std[0] if scalar else std}
