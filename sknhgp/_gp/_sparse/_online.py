"""Online learning of the sparse GP: the new rows' sums added to the bound's.

Titsias' bound, its Sigma_w and c_w are sums over the training rows (see
:mod:`._bound`). A fit keeps them at its hyperparameters and inducing inputs
(:class:`~._bound.BoundSums`: Sigma_w's part of the rows in full, as many
numbers as its factor, and a few scalars), with L_uu^-1. b new rows add their
own sums, computed from them alone: the cross kernel k(Z, X_b) whitened by
L_uu^-1 and its weighted products, O(b r M_u^2) (r <= n (n + 1) / 2 functions
of P, see :func:`~._rows._pair_weights`). Sigma_w = I + (the sum) is then
factored again, O((M_u n)^3 / 3): independent of N and of b, and faster than
b m rank-one updates of the factor would be at these sizes. The old rows are
not read.

What the estimator keeps of the samples: ``X_train_`` and ``y_train_``, and
the model of ``log_marginal_likelihood(theta)`` (the bound at other
hyperparameters, which needs every row), as the batches they came in
(:class:`GrownSparseModel`), joined when first read, so that an update copies
nothing of size N. ``refit_every`` joins them and refits: O(N), as a fit.

On a model fitted on dask arrays, a batch (in memory) becomes one more row
chunk of its dask arrays: X_train_ and y_train_ stay dask arrays and the bound
at other hyperparameters (and ``refit_every``'s fit) runs on dask, as the fit did.

The targets' normalisation is the one of the first fit, kept, as in
:mod:`._online`.
"""

from dataclasses import replace
from functools import cached_property, partial

import numpy as np

from ..._core._dask import dask_modules, is_dask_array
from ..._linalg._noise import _contains_white
from .._exact_online import _check_explained, batch_data, joined
from .._guards import check_off_distribution, factor_error
from .._parameters import Parameters
from .._posterior import SparsePosterior
from ._axes import bound_sums, solve
from ._bound import bound_statistics, finished_fit
from ._distributed import (
    DistributedData,
    DistributedSparseModel,
    combine_surveys,
    survey_chunk,
)
from ._model import SparseModel
from ._rows import InMemoryRows, block_rows


class Batches:
    """A sequence of batches that grows without copying what it had: appending
    shares the batches so far, so the sequence before an append stays valid."""

    def __init__(self, last, previous=None):
        self.last, self.previous = last, previous

    def appended(self, batch):
        return Batches(batch, self)

    def __iter__(self):
        items, node = [], self
        while node is not None:  # a loop, not a recursion: there may be many
            items.append(node.last)
            node = node.previous
        return reversed(items)

    def __reduce__(self):  # pickled flat: a deep chain would exhaust pickle's recursion
        return _batches_of, (list(self),)


def _batches_of(items):
    batches = Batches(items[0])
    for item in items[1:]:
        batches = batches.appended(item)
    return batches


class GrownSparseModel:
    """The samples of a sparse model grown by ``partial_fit``: the batches of (X, y
    as validated, :class:`~._training.TrainingData` in the first fit's
    normalisation) they came in, joined only when read (``X_train_``,
    ``y_train_``, the bound at other hyperparameters)."""

    def __init__(self, batches, parameters):
        self.batches, self.parameters = batches, parameters

    @classmethod
    def of(cls, estimator):
        """The model of a fitted estimator's samples (a fit's: its one batch)."""
        model = estimator._model
        if isinstance(model, cls):
            return model
        return cls(Batches((estimator.X_train_, estimator.y_train_, model.data)), model.parameters)

    def appended(self, X, y, data):
        """The model with one more batch; ``self`` is not changed."""
        # joined already (X_train_ was read): start from the joined arrays
        start = Batches(self.__dict__["joined"]) if "joined" in self.__dict__ else self.batches
        return GrownSparseModel(start.appended((X, y, data)), self.parameters)

    @cached_property
    def joined(self):
        """(X_train, y_train, TrainingData) of every sample."""
        Xs, ys, datas = zip(*self.batches)
        return np.concatenate(Xs), np.concatenate(ys), joined(*datas)

    @property
    def data(self):
        return self.joined[2]

    @cached_property
    def model(self):
        """The :class:`~._model.SparseModel` of every sample (their frames
        computed again, once)."""
        return SparseModel(self.data, self.parameters)

    def objective(self, vector, eval_gradient=False):
        return self.model.objective(vector, eval_gradient)


def added_rows(estimator, batch):
    """The attributes of ``estimator`` (fitted, sparse) with the rows of ``batch``
    added at its hyperparameters and inducing inputs; ``estimator`` is not changed."""
    at, sums = estimator._bound_sums
    new = batch.in_frames(estimator.constraint_, estimator.metric_)
    _check_explained(estimator._packing.kernel, batch, new)
    if at.noise_var + np.min(batch.noise_floor) <= 0:
        raise np.linalg.LinAlgError("the sparse bound needs a positive noise variance")
    rows = InMemoryRows.of(batch.X, new, batch.noise_floor, block_rows(at.n_stacked))
    new_sums = rows.total(partial(bound_statistics, at=at, pairs=rows.pairs))
    grown = sums + bound_sums(new_sums, rows.pairs, at)
    fit = finished_fit(estimator._posterior.latent.L_uus, at, solve(grown, at.factors))
    if not fit.is_finite():
        raise np.linalg.LinAlgError("the updated bound or posterior weights are not finite")
    check_off_distribution(*fit.off_distribution, _contains_white(estimator._packing.kernel))
    return {
        "_posterior": replace(estimator._posterior, latent=SparsePosterior.of(fit)),
        "log_marginal_likelihood_value_": np.float64(fit.log_likelihood),
        "_bound_sums": (at, grown),
    }


def on_dask_arrays(estimator, batch):
    """The model of a fit on dask arrays with ``batch`` as one more row chunk, and
    its X_train_ and y_train_ (dask arrays): nothing of the old rows is computed.
    The survey that the bound at other hyperparameters reads (the functions of P,
    the noise floors) is the fit's combined with the batch's."""
    _, da = dask_modules()
    data = estimator._model.data
    chunk = (batch.X, batch.Y, batch.noise_floor)
    survey = combine_surveys(data.survey, survey_chunk(data.spec, *chunk))
    X = da.concatenate([data.X, da.from_array(batch.X, chunks=batch.X.shape)])
    Y = da.concatenate([data.Y, da.from_array(batch.Y, chunks=batch.Y.shape)])
    grown = DistributedData(X, Y, data.spec, [*data.chunks, chunk], survey)
    model = DistributedSparseModel(grown, estimator._model.parameters)
    return model, X, Y[:, 0] if data.spec.one_dimensional else Y


def sparse_partial_fit_attributes(estimator, X, y):
    """Everything :meth:`SparseNonholonomicGPRegressor.partial_fit` sets, as a dict;
    in memory ``X_train_`` and ``y_train_`` are left to the model, but after a refit."""
    if is_dask_array(X) or is_dask_array(y):
        raise TypeError(
            "partial_fit takes in-memory batches (arrays, lists, data frames), also on a "
            "model fitted on dask arrays: compute a dask batch first, or fit on all the "
            "dask arrays."
        )
    X, y, batch = batch_data(estimator, X, y)
    distributed = isinstance(estimator._model, DistributedSparseModel)
    if distributed:
        model, X_train, y_train = on_dask_arrays(estimator, batch)
    else:
        model = GrownSparseModel.of(estimator).appended(X, y, batch)
    added = estimator.__dict__.get("_added_since_optimised", 0) + len(y)
    every = estimator.refit_every
    if every is not None and added >= every and estimator.optimizer is not None:
        if not distributed:
            X_train, y_train, _ = model.joined
        # from the current hyperparameters and inducing inputs; optimize_inducing as set now
        fitted = estimator._packing
        packing = Parameters(
            fitted.prior,
            fitted.constraint,
            fitted.metric,
            fitted.inducing,
            estimator._inducing_bounds(model.data.X),
        )
        one_dimensional = estimator._posterior.one_dimensional
        refit = (DistributedSparseModel if distributed else SparseModel)(model.data, packing)
        refit.warm = True
        posterior, attributes = estimator._infer(refit, model.data, packing, one_dimensional)
        return {
            "_posterior": posterior,
            **attributes,
            "X_train_": X_train,
            "y_train_": y_train,
            "_added_since_optimised": 0,
        }
    try:
        attributes = added_rows(estimator, batch)
    except np.linalg.LinAlgError as exc:
        kernel = estimator._packing.kernel
        raise np.linalg.LinAlgError(factor_error(estimator, kernel, batch, "partial_fit")) from exc
    # in memory the model joins the batches when X_train_ is read (see _add_samples)
    samples = {"X_train_": X_train, "y_train_": y_train} if distributed else {}
    return {**attributes, **samples, "_model": model, "_added_since_optimised": added}
