"""Online learning of the exact GP: new samples at the current hyperparameters.

The reduced Gram matrix of the old and the new samples is
[[G11, G12], [G21, G22]]; with G11 = L L^T already factored, its factor is
[[L, 0], [B^T, L22]] with B = L^-1 G12 and L22 = chol(G22 - B^T B) (see
:func:`~sknhgp._linalg._gram.appended_factor`): O(R^2 b) for b new rows, where a
refit costs O(R^3). Every structure of G grows so: the dense factor, the
N x N factor of K + S when G = (K + S) (x) I_m, and each direction's factor
of a learned output covariance with one frame everywhere. The old factor is
not copied (see :class:`~sknhgp._linalg._factor.GrownFactor`), alpha = G^-1 z follows
from the block inverse with one triangular solve, and the old samples' frames
and reduced targets are reused: only the new samples' are computed.

The targets' normalisation is the one of the first fit, kept: the new
samples are centred and scaled as the first batch was.
"""

from dataclasses import replace

import numpy as np

from .._geometry._frames import Frames, concatenate_frames
from .._linalg._gram import KroneckerGram, RotatedKroneckerGram, dense_gram
from .._linalg._likelihood import log_likelihood, unexplained
from .._linalg._noise import _contains_white, signal_kernel, white_noise
from ._guards import check_off_distribution, factor_error, off_distribution_statistic
from ._posterior import ExactPosterior, _cross
from ._training import Training


def batch_data(estimator, X, y):
    """(X, y, TrainingData) of a new batch in the normalisation of the fitted model
    (read from its posterior: neither the model nor the samples so far are read)."""
    fitted = estimator._posterior
    given = np.shape(y)  # before the prior mean is evaluated at y's outputs
    if len(given) in (1, 2):
        outputs = given[1] if len(given) == 2 else 1
        if outputs != fitted.n_outputs or (len(given) == 1) != fitted.one_dimensional:
            shape = () if fitted.one_dimensional else (fitted.n_outputs,)
            raise ValueError(
                f"y has {outputs} output(s) of shape {given[1:]}, but the model was fitted "
                f"on y of shape {shape}: give partial_fit targets of the fitted shape."
            )
    X, y, raw = estimator._training_data(X, y, reset=False)
    return X, y, replace(raw, offset=fitted.offset, scale=fitted.scale)


def joined(data, *batches):
    """The samples of ``data`` followed by those of the ``batches``, in ``data``'s
    normalisation."""
    parts = (data, *batches)
    return replace(
        data,
        **{
            name: np.concatenate([getattr(part, name) for part in parts])
            for name in ("X", "Y", "mu", "noise_floor")
        },
    )


def joined_frames(first, second):
    """The frames of ``first``'s points followed by ``second``'s; one shared frame
    stays shared (a Kronecker Gram matrix stays one)."""
    same = (
        first.shared
        and second.shared
        and first.weighted == second.weighted
        and np.array_equal(first.rank[:1], second.rank[:1])
        and np.array_equal(first.coupling_frames[:1], second.coupling_frames[:1])
        and np.array_equal(first.rotation[:1], second.rotation[:1])
    )
    if not same:
        return concatenate_frames(first, second)
    n = first.n_points + second.n_points
    return Frames(
        np.broadcast_to(first.rotation[:1], (n,) + first.rotation.shape[1:]),
        np.broadcast_to(first.rank[:1], (n,)),
        True,
        np.concatenate([first.particular, second.particular]),
        np.broadcast_to(first.coupling_frames[:1], (n,) + first.coupling_frames.shape[1:])
        if first.weighted
        else None,
    )


def joined_training(first, second):
    """The targets in frames of ``first``'s samples followed by ``second``'s."""
    arrays = ("targets", "off_energy", "energy", "residual", "mean")
    return Training(
        joined_frames(first.frames, second.frames),
        *(np.concatenate([getattr(first, name), getattr(second, name)]) for name in arrays),
        tuple(
            None if a is None else np.concatenate([a, b])
            for a, b in zip(first.values, second.values)
        ),
    )


def grown_gram(latent, X_new, new, all_frames, noise_new, noise_old):
    """The factored Gram matrix of ``latent``'s samples followed by the new ones,
    and its alpha: (gram, G^-1 z).

    ``new`` is the new samples' :class:`~sknhgp._gp._training.Training`,
    ``all_frames`` the frames of every sample; ``noise_*`` the noise variance of
    every sample (N,).
    """
    gram, X_old, alpha = latent.gram, latent.support, latent.alpha
    scalar = isinstance(gram, KroneckerGram | RotatedKroneckerGram)
    if scalar and all_frames.kronecker:  # one frame still: the N x N factors grow
        kernel = latent.kernel
        cross = _cross(kernel, X_old, X_new)
        corner = signal_kernel(kernel, X_new)[0]
        _check_finite(cross, corner)
        return gram.append(cross, corner, noise_new, alpha, new.targets)
    if isinstance(gram, KroneckerGram):  # the new frames differ: exactly L (x) I_m
        gram = gram.dense()
    elif isinstance(gram, RotatedKroneckerGram):  # no dense factor to read off: once, refactor
        terms = [
            (latent.frames.mixed(L), signal_kernel(kernel, X_old)[0]) for kernel, L in latent.terms
        ]
        gram = dense_gram(terms, noise_old)
    new_frames = new.frames
    cross = latent.prior_gram(X_old, latent.frames, X_new, new_frames)
    corner = latent.prior_gram(X_new, new_frames, X_new, new_frames)
    _check_finite(cross, corner)
    return gram.append(cross, corner, noise_new[new_frames.owner], alpha, new.targets)


def _check_finite(*blocks):
    if not all(np.all(np.isfinite(block)) for block in blocks):
        raise np.linalg.LinAlgError("the kernel matrix has NaN or inf entries")


def _check_explained(kernel, batch, new):
    """The ValueError of fit where a new sample's off-distribution residual has no noise."""
    if _contains_white(kernel):
        return
    bad = unexplained(new.frames, batch.noise_floor, new.off_energy, new.energy)
    if np.any(bad):
        raise ValueError(
            f"{np.count_nonzero(bad)} of {bad.size} new samples have a part of y outside "
            "D_q, which only noise can explain, but alpha=0 and the kernel has no "
            "WhiteKernel: raise 'alpha' or add a WhiteKernel to the kernel."
        )


def added_samples(estimator, batch, data, one_dimensional):
    """The attributes of ``estimator`` (fitted, exact) with the samples of ``batch``
    added at its hyperparameters (``data``: all the samples); ``estimator`` is not changed."""
    model, posterior = estimator._model, estimator._posterior
    latent = posterior.latent
    kernel = estimator._packing.kernel  # the posterior's (kernel_ is the user's copy)
    constraint, metric = estimator.constraint_, estimator.metric_
    new = batch.in_frames(constraint, metric)
    _check_explained(kernel, batch, new)
    learned = bool(model.parameters.constants)  # the model's frames are the initial constants'
    old = model.data.in_frames(constraint, metric) if learned else model.training
    training = joined_training(old, new)
    noise = white_noise(kernel)[0] + data.noise_floor
    n_old = model.data.X.shape[0]
    gram, alpha = grown_gram(latent, batch.X, new, training.frames, noise[n_old:], noise[:n_old])
    z = training.targets
    lml, _ = log_likelihood(gram, alpha, z, training.frames, noise, training.off_energy)
    grown = ExactPosterior(latent.terms, data.X, training.frames, gram, alpha)
    if not np.isfinite(lml) or not all(np.all(np.isfinite(w)) for w in grown.weights):
        raise np.linalg.LinAlgError("the updated posterior is not finite")
    statistic = off_distribution_statistic(training.frames.rank, training.off_energy, noise)
    check_off_distribution(*statistic, _contains_white(kernel))
    initial = model.parameters
    model_training = (
        joined_training(model.training, batch.in_frames(initial.constraint, initial.metric))
        if learned
        else training
    )
    if constraint is None:  # scikit-learn's layout: one column per output
        alpha = alpha.reshape(data.Y.shape)
        if one_dimensional:
            alpha = alpha[:, 0]
    return {
        "_posterior": replace(posterior, latent=grown),
        "_model": type(model)(data, initial, model_training),
        "log_marginal_likelihood_value_": np.float64(lml),
        "alpha_": alpha,
    }


def refitted(estimator, data):
    """The attributes of a fit of ``data`` from the current hyperparameters
    (normalisation kept)."""
    packing = estimator._packing
    model = type(estimator._model)(data, packing)
    model.warm = True
    one_dimensional = estimator._posterior.one_dimensional
    posterior, attributes = estimator._infer(model, data, packing, one_dimensional)
    return {"_posterior": posterior, **attributes}


def partial_fit_attributes(estimator, X, y):
    """Everything :meth:`NonholonomicGPRegressor.partial_fit` sets, as a dict."""
    X, y, batch = batch_data(estimator, X, y)
    data = joined(estimator._model.data, batch)
    added = estimator.__dict__.get("_added_since_optimised", 0) + len(y)
    every = estimator.refit_every
    if every is not None and added >= every and estimator.optimizer is not None:
        attributes, added = refitted(estimator, data), 0
    else:
        try:
            attributes = added_samples(estimator, batch, data, y.ndim == 1)
        except np.linalg.LinAlgError as exc:
            kernel = estimator._packing.kernel
            raise np.linalg.LinAlgError(
                factor_error(estimator, kernel, batch, "partial_fit")
            ) from exc
    return {
        **attributes,
        "X_train_": data.X,
        "y_train_": np.concatenate([estimator.y_train_, y]),
        "_added_since_optimised": added,
    }
