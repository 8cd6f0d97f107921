"""The fitted attributes that describe a model: hyperparameters in natural units,
noise, normalisation."""

import numpy as np

from .._linalg._noise import signal_diag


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


def output_description(prior, scale, X):
    """``hyperparameters_``'s entries of an output covariance: each output's prior
    std (before the projection; sqrt(k_r(x, x) W_aa) in the units of y, at the
    first training input, which a stationary kernel does not depend on) and W
    as a correlation matrix, per term. W's scale and a ConstantKernel's trade
    off; their product, which these read, is what the data determine.
    ``"independent"`` reads as one std per output; ``"pooled"`` as the
    outputs' stds of both parts together, and each part's (``shared_scales``,
    ``own_scales``)."""
    covariances = prior.covariances
    scale = np.broadcast_to(np.asarray(scale, dtype=float), (covariances[0].n,))
    described = []
    for kernel, W in zip(prior.kernels, prior.matrices()):
        variance = float(signal_diag(kernel, X[:1])[0]) if len(X) else 1.0
        std = np.sqrt(np.diag(W))
        safe = np.where(std > 0, std, 1.0)
        described.append((std * np.sqrt(max(variance, 0.0)) * scale, W / np.outer(safe, safe)))
    if len(described) == 1:
        return {"output_scales": described[0][0], "output_correlation": described[0][1]}
    axes = [(s[c.axis], c) for (s, _), c in zip(described, covariances) if c.kind == "axis"]
    own = np.array([s for s, _ in axes])
    if len(axes) == len(covariances):  # "independent": term a is output a
        return {"output_scales": own, "output_correlation": np.eye(own.size)}
    if len(axes) == len(covariances) - 1 and covariances[0].kind == "diagonal":  # "pooled"
        shared = described[0][0]
        return {
            "output_scales": np.hypot(shared, own),
            "output_correlation": np.eye(own.size),
            "shared_scales": shared,
            "own_scales": own,
        }
    return {
        "output_scales": [s for s, _ in described],
        "output_correlation": [c for _, c in described],
    }
