"""The sparse NH GP on data that never sits in one process: dask arrays chunked by rows.

Titsias' bound is a sum over training points (see :mod:`._bound`): each chunk
of rows gives the M_u-sized sums of :func:`~._bound.bound_statistics` and
:func:`~._bound.gradient_statistics` where it lives, dask adds them up in a
tree, and the client finishes the bound from them, as the in-process fit does
from its blocks. Only matrices of the inducing points' size travel. Each chunk
builds its rows (frames, reduced targets: the constraint, metric and prior
mean run on the worker). While the optimiser runs they are kept on the
workers (:meth:`DistributedRows.kept`); otherwise, with fixed
hyperparameters, each pass rebuilds them from the chunks, and no worker holds
more than the chunks it works on.

An evaluation of the bound and its gradient by the optimiser is one graph of
two chained reductions: the gradient of every chunk needs the adjoint of
Sigma, which needs the sum of all chunks' Sigma parts first; a worker factors
Sigma and hands the adjoint to the second pass, and the client waits once.
Shipping each chunk's derivatives of its parts instead (a single pass) would
cost a factor of the number of hyperparameters more products on the workers.

dask is imported only when a dask array is given (the ``cluster`` extra).
"""

from contextlib import contextmanager
from dataclasses import dataclass, replace
from functools import partial, reduce

import numpy as np

from ..._core._callables import evaluate_prior_mean
from ..._core._dask import as_dask, dask_modules, is_dask_array, known_chunks
from ..._linalg._likelihood import unexplained
from .._normalisation import normalisation, offset_sums, one_frame, same_frame, square_sums
from .._training import TrainingData
from .._validation import (
    check_alpha_shape,
    check_alpha_values,
    check_finite,
    check_n_targets,
    check_target_peak,
)
from ._model import SparseModel
from ._rows import (
    BoundRows,
    InMemoryRows,
    add_statistics,
    pair_entries,
    pair_functions,
    pair_mix,
)

# Chunks' sums are added this many at a time (a tree: no task holds them all).
_FAN_IN = 8


def _tree(tasks, combine):
    """One delayed task: ``combine`` folded over ``tasks`` in a tree of fan-in 8."""
    dask, _ = dask_modules()
    while len(tasks) > 1:
        tasks = [
            dask.delayed(_fold)(combine, *tasks[start : start + _FAN_IN])
            for start in range(0, len(tasks), _FAN_IN)
        ]
    return tasks[0]


def _broadcast(value):
    """``value`` sent once to every worker of the default distributed client (a
    future), rather than inside each chunk's task (dask warns of graphs past
    10 MB: Sigma's adjoint for 512 inducing points); itself without a client."""
    try:
        from distributed import default_client

        client = default_client()
    except (ImportError, ValueError):  # no distributed, or no client: threads share it
        return value
    return client.scatter(value, broadcast=True, hash=False)


def _apply(function, *arguments):
    return function(*arguments)


def _fold(combine, *values):
    return reduce(combine, values)


@dataclass(frozen=True)
class ChunkSpec:
    """How a worker turns one chunk of (X, y, alpha) into training rows: the
    callables and the normalisation, all picklable; never a dask collection."""

    constraint: object
    metric: object
    prior_mean: object
    n_outputs: int
    one_dimensional: bool
    offset: np.ndarray | float = 0.0
    scale: np.ndarray | float = 1.0

    def arrays(self, x, y, alpha):
        """The chunk as float64 arrays, checked finite (errors name X or y)."""
        X = np.asarray(x, dtype=np.float64)
        Y = np.asarray(y, dtype=np.float64)
        if Y.ndim not in (1, 2) or len(Y) != len(X):  # a chunk not of its declared shape
            raise ValueError(
                f"a chunk of y computed to shape {Y.shape} beside {len(X)} rows of X: each "
                "chunk of y must hold the rows of X's chunk, as its dask array declares"
            )
        Y = Y.reshape(X.shape[0], -1)
        check_finite(X, "X")
        check_finite(Y, "y")
        floor = np.broadcast_to(np.asarray(alpha, dtype=np.float64), (X.shape[0],))
        check_alpha_values(floor)
        return X, Y, np.array(floor)

    def training(self, X, Y, floor):
        mean = evaluate_prior_mean(self.prior_mean, X, self.n_outputs)
        data = TrainingData(X, Y, mean, floor, self.offset, self.scale)
        return data.in_frames(self.constraint, self.metric)


def _rows_of_chunk(spec, mix, x, y, alpha):
    X, Y, floor = spec.arrays(x, y, alpha)
    training = spec.training(X, Y, floor)
    return BoundRows.from_training(
        X, training, floor, pair_functions(mix, pair_entries(training.frames))
    )


def _chunk_total(statistics, block, rows):
    """One chunk's sum of ``statistics`` over its blocks of rows."""
    return InMemoryRows(rows, None, block).total(statistics)


def _streamed_total(statistics, spec, mix, block, x, y, alpha):
    return _chunk_total(statistics, block, _rows_of_chunk(spec, mix, x, y, alpha))


class DistributedRows:
    """The training rows as dask chunks: the row source of :func:`~._bound.sparse_bound`.

    Each reduction rebuilds every chunk's rows from (x, y, alpha), so that no
    worker holds more than the chunks it works on; inside :meth:`kept` they
    are built once and kept on the workers (about 150 bytes per row for the
    disk; dask spills them to disk beyond a worker's memory limit).
    """

    def __init__(self, chunks, spec, pairs, min_noise_floor, block=1024):
        self.chunks, self.spec, self.pairs = chunks, spec, pairs
        self.min_noise_floor, self.block = min_noise_floor, block
        self._kept = None  # persisted BoundRows per chunk, inside kept()

    def total(self, statistics):
        """sum over all chunks of ``statistics(rows)``: one distributed reduction."""
        return self._total(statistics).compute()

    def total_then(self, first, solve, second):
        """The sums of ``first``, ``solve`` of them, and the sums of
        ``second(rows, solution=solved)``.

        With the rows kept (the optimiser's evaluations) this is one graph,
        computed at once: the solution is computed on a worker and goes from
        there to the second pass's tasks, so the client waits once. Streamed,
        it is two: in one graph dask would hold every chunk of X and y from
        the first pass until the second had read it, all the data at once.
        """
        dask, _ = dask_modules()
        if self._kept is None:
            sums = self.total(first)
            solved = solve(sums)
            return sums, solved, self.total(partial(second, solution=solved))
        sums = self._total(first)
        solved = dask.delayed(solve)(sums)
        seconds = self._total(dask.delayed(partial)(second, solution=solved))
        return dask.compute(sums, solved, seconds)

    def _total(self, statistics):
        """The delayed sum of ``statistics`` over the chunks. A callable is
        broadcast to the workers; a delayed one (computed in the same graph)
        is one task that each worker fetches once."""
        dask, _ = dask_modules()
        if self._kept is not None:
            chunk, data = partial(_chunk_total, statistics, self.block), [(r,) for r in self._kept]
        else:
            chunk = partial(_streamed_total, statistics, self.spec, self.pairs[2], self.block)
            data = self.chunks
        if dask.is_dask_collection(statistics):
            chunk = dask.delayed(partial)(chunk.func, *chunk.args)
        else:
            chunk = _broadcast(chunk)
        return _tree(
            [dask.delayed(_apply)(chunk, *arguments) for arguments in data], add_statistics
        )

    @contextmanager
    def kept(self):
        """The rows built once and kept on the workers while the optimiser runs."""
        dask, _ = dask_modules()
        build = partial(_rows_of_chunk, self.spec, self.pairs[2])
        self._kept = dask.persist(*(dask.delayed(build)(*chunk) for chunk in self.chunks))
        try:
            yield
        finally:
            self._kept = None  # the futures go, and with them the rows on the workers


# ------------------------------------------------------------------ the survey
def survey_chunk(spec, x, y, alpha):
    """What the fit needs to know of one chunk before the optimiser starts."""
    X, Y, floor = spec.arrays(x, y, alpha)
    training = spec.training(X, Y, floor)
    frames = training.frames
    bad = unexplained(frames, floor, training.off_energy, training.energy)
    return {
        "R": np.linalg.qr(pair_entries(frames).T, mode="r"),
        "n_unexplained": int(np.count_nonzero(bad)),
        "n_reduced": int(frames.n_reduced),
        "particular": bool(np.any(frames.particular)),
        "min_noise_floor": float(np.min(floor, initial=np.inf)),
        "noise_floor_sum": float(np.sum(floor)),
        "peak": float(np.max(np.abs(Y), initial=0.0)),
        "residual_peak": float(np.max(np.abs(training.residual), initial=0.0)),
        "frame": one_frame(frames),
    }


def combine_surveys(first, second):
    return {
        "R": np.linalg.qr(np.vstack([first["R"], second["R"]]), mode="r"),
        "n_unexplained": first["n_unexplained"] + second["n_unexplained"],
        "n_reduced": first["n_reduced"] + second["n_reduced"],
        "particular": first["particular"] or second["particular"],
        "min_noise_floor": min(first["min_noise_floor"], second["min_noise_floor"]),
        "noise_floor_sum": first["noise_floor_sum"] + second["noise_floor_sum"],
        "peak": max(first["peak"], second["peak"]),
        "residual_peak": max(first["residual_peak"], second["residual_peak"]),
        "frame": same_frame(first["frame"], second["frame"]),
    }


# ------------------------------------------------------------- normalisation
def _offset_chunk(spec, unit, shared, x, y, alpha):
    X, Y, floor = spec.arrays(x, y, alpha)
    training = spec.training(X, Y, floor)
    return offset_sums(training.frames, training.residual, unit, shared)


def _square_chunk(spec, unit, x, y, alpha):
    """The chunk's :func:`square_sums`, centred by ``spec``'s offset."""
    X, Y, floor = spec.arrays(x, y, alpha)
    return {"squares": square_sums(spec.training(X, Y, floor).residual, unit)}


def _reduce_chunks(chunks, function, combine=add_statistics):
    """``function(x, y, alpha)`` of every chunk, combined: one distributed reduction."""
    dask, _ = dask_modules()
    shared = dask.delayed(function)
    return _tree([shared(x, y, a) for x, y, a in chunks], combine).compute()


def _normalised(spec, chunks, survey, n_samples):
    """``spec`` with the offset and scale of :mod:`._normalisation`, summed over the chunks."""

    def squares(offset, unit):
        centred = replace(spec, offset=offset)
        return _reduce_chunks(chunks, partial(_square_chunk, centred, unit))["squares"]

    offset, scale = normalisation(
        survey["residual_peak"],
        survey["frame"],
        n_samples,
        lambda unit, shared: _reduce_chunks(chunks, partial(_offset_chunk, spec, unit, shared)),
        squares,
        per_output=spec.constraint is None,
    )
    return replace(spec, offset=offset, scale=scale)


# ------------------------------------------------------------------- the data
@dataclass
class DistributedData:
    """Training data as dask arrays, with what the shell reads of data."""

    X: object  # dask array (N, d), one chunk of columns
    Y: object  # dask array (N, n), X's row chunks
    spec: ChunkSpec
    chunks: list  # delayed (x, y, alpha) per row chunk
    survey: dict

    @property
    def n_outputs(self):
        return self.spec.n_outputs

    @property
    def offset(self):
        return self.spec.offset

    @property
    def scale(self):
        return self.spec.scale

    @property
    def mean_noise_floor(self):
        return self.survey["noise_floor_sum"] / max(self.X.shape[0], 1)


def _alpha_chunks(alpha, X):
    """alpha for each row chunk of X: the chunks of a dask array or of a 1-D array
    of several entries (one per sample), else the one value, repeated."""
    if is_dask_array(alpha) or np.ndim(alpha) == 1 and np.size(alpha) > 1:
        check_alpha_shape(np.shape(alpha), X.shape[0], scalar_shapes=())
        return list(as_dask(alpha, X.chunks[0], "alpha").to_delayed().ravel())
    alpha = float(np.asarray(alpha, dtype=float).reshape(-1)[0])
    check_alpha_values(alpha)
    return [alpha] * len(X.chunks[0])


def distributed_data(estimator, X, y):
    """X and Y (2-D) as dask arrays of the same row chunks, the (x, y, alpha)
    delayed chunks and whether y was 1-D; nothing is computed."""
    if not is_dask_array(X):  # y is: X takes its row chunks
        X = as_dask(X, known_chunks(y, "y").chunks[0], "X")
    X = known_chunks(X, "X")
    if X.ndim != 2:
        raise ValueError(f"Expected a 2-D dask array for X; got {X.ndim} dimensions")
    X = X.rechunk({1: -1})
    y = as_dask(y, X.chunks[0], "y")
    for name, values in (("X", X), ("y", y)):
        if values.dtype.kind not in "biuf":
            raise ValueError(
                f"{name} must be a real numeric array for a distributed fit; got dtype "
                f"{values.dtype}"
            )
    if y.ndim not in (1, 2) or y.shape[0] != X.shape[0]:
        raise ValueError(
            f"y must have shape (n_samples,) or (n_samples, n_outputs) with n_samples = "
            f"{X.shape[0]} (X's rows); got shape {y.shape}"
        )
    if X.shape[0] < 1 or X.shape[1] < 1:
        raise ValueError(f"X of shape {X.shape} has no samples or no features")
    Y = y.reshape(y.shape[0], -1) if y.ndim == 1 else y
    check_n_targets(estimator.n_targets, Y.shape[1])
    alpha_chunks = _alpha_chunks(estimator.alpha, X)
    chunks = zip(X.to_delayed().ravel(), Y.to_delayed().ravel(), alpha_chunks)
    # an empty chunk (a boolean filter's) adds nothing to any sum: leave it out
    chunks = [chunk for chunk, rows in zip(chunks, X.chunks[0]) if rows]
    return X, Y, chunks, y.ndim == 1


def prepare(estimator, X, y, constraint, metric):
    """The validated, surveyed (and, with ``normalize_y``, normalised) dask data."""
    X, Y, chunks, one_dimensional = distributed_data(estimator, X, y)
    spec = ChunkSpec(constraint, metric, estimator.prior_mean, Y.shape[1], one_dimensional)
    survey = _reduce_chunks(chunks, partial(survey_chunk, spec), combine_surveys)
    check_target_peak(estimator, survey["peak"])
    if estimator.normalize_y:
        spec = _normalised(spec, chunks, survey, X.shape[0])
    return DistributedData(X, Y, spec, chunks, survey)


def distributed_rows(data, block=1024):
    """The row source of ``data`` for :func:`~._bound.sparse_bound`."""
    n = data.n_outputs
    first, second = np.triu_indices(n)
    mix = pair_mix(data.survey["R"], first == second)
    return DistributedRows(
        data.chunks, data.spec, (first, second, mix), data.survey["min_noise_floor"], block
    )


class DistributedSparseModel(SparseModel):
    """Titsias' bound of :class:`DistributedData` (see :class:`~._model.SparseModel`).

    Constructed as every model is; only where its frames and rows come from differ.
    """

    def _frames(self):
        """None: each chunk's frames are computed on a worker, never held here."""
        return None

    def _rows(self, block):
        """The rows as dask chunks, built on the workers."""
        return distributed_rows(self.data, block)

    def n_unexplained(self):
        """The survey's count: no process holds every sample's frames."""
        return self.data.survey["n_unexplained"], self.data.X.shape[0]

    def constrained_to_zero(self):
        survey = self.data.survey
        return survey["n_reduced"] == 0 and not survey["particular"]

    def optimising(self):
        """The optimiser evaluates the bound many times: keep the rows meanwhile."""
        return self.rows.kept()
