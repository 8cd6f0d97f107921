"""SparseNonholonomicGPRegressor: the estimator on the bound, in process or on dask arrays."""

from dataclasses import replace
from numbers import Integral

import numpy as np
from sklearn.cluster import KMeans
from sklearn.gaussian_process.kernels import Kernel
from sklearn.utils import check_random_state
from sklearn.utils.random import sample_without_replacement

from ..._core._callables import evaluate_prior_mean, real_array
from ..._core._commit import all_or_nothing
from ..._core._dask import check_not_dask_frame, dask_modules, is_dask_array
from ..._core._parameters import store_parameters
from ..._core._sklearn_compat import HasMethods, Interval, StrOptions
from ..._core._typing import ArrayLike, Constraint, Field, Optimizer, RandomState
from ..._linalg._output import OutputPrior
from .._exact import ExactModel
from .._guards import explains_as_noise
from .._optimiser import maximise
from .._parameters import Parameters
from .._projected import BaseProjectedGP
from .._training import TrainingData
from .._validation import fit_settings
from ._distributed import DistributedSparseModel, prepare
from ._model import SparseModel
from ._online import GrownSparseModel, sparse_partial_fit_attributes

# The exact start's subset holds at most this many observed vector entries
# (rows x outputs): its reduced Gram matrix, at most 1024 x 1024, stays cheap.
_EXACT_START_OUTPUTS = 1024


class SparseNonholonomicGPRegressor(BaseProjectedGP):
    r"""Sparse nonholonomic GP regression with inducing points (Titsias' bound).

    The same model as :class:`NonholonomicGPRegressor` (constraint, kernel,
    prior mean, ambient noise, normalisation), with the exact marginal
    likelihood replaced by the collapsed variational bound of Titsias (2009)
    for inducing values u = g(Z) of the unprojected latent g at M_u inducing
    inputs Z. Fitting costs O(N r M_u^2) time and O(n^2 M_u^2 + r M_u B) memory
    (B training points per block), linear in N; r <= n (n + 1) / 2 is the
    number of independent functions among the entries of P(q) (5 for the
    rolling disk); a sum of R kernels (``output_covariance``) has R M_u
    inducing values per output in place of M_u: O(N r R^2 M_u^2) time and
    O(R^2 n^2 M_u^2) memory. Terms of one output each (``"independent"``,
    fixed W_r = w e_a e_a^T) see one entry of P(q) per pair of terms: O(N R^2
    M_u^2) time and O(R^2 M_u^2) memory. Predictions are projected at
    the query points, so the mean, the std and every sample are exactly
    admissible whatever the approximation. With Z = X the bound is the exact
    log marginal likelihood, up to a jitter on K_uu (1e-10 of its largest
    entry, raised to 1e-8 or 1e-6 only if K_uu does not factor).

    Parameters
    ----------
    kernel, constraint, metric, prior_mean, alpha, optimizer
        As in :class:`NonholonomicGPRegressor`. ``optimizer`` maximises the
        bound over the kernel's hyperparameters with its analytic gradient.
        Constants of a :class:`~sknhgp.constraints.Parametric` constraint or
        metric are not learned here (fit raises unless their bounds are
        ``"fixed"``): learn them with the exact estimator on a subset.
    n_inducing : int, default=256
        Number M_u of inducing inputs (all training points if fewer); ignored
        when ``inducing_points`` is an array.
    inducing_points : {"kmeans", "subset"} or array-like, default="kmeans"
        How to choose Z: k-means centres of the training inputs, each column
        in units of its standard deviation (so the same centres whatever units
        X is in; of a random subset of 40 per centre on large data; seeded by
        ``random_state``), a
        random subset of them, or the given array of
        shape (n_inducing, n_features). This is where the optimisation of the
        inducing inputs starts.
    optimize_inducing : bool, default=False
        Also move the inducing inputs to maximise the bound, with the kernel's
        hyperparameters and the analytic gradient in Z (analytic kernel
        derivatives for sums, products, ConstantKernel, RBF, WhiteKernel and
        ActiveDims; a central difference of the cross kernel for others). They
        stay within the range of the training inputs widened by its width on
        each side. An optimiser step then cost 1.2 to 1.8 times as much (N =
        2e4, 128 inducing points) and the problem has M_u n_features more
        parameters: worth it when few inducing points must cover the data.
    n_restarts_optimizer, normalize_y, copy_X_train, random_state, verbose
        As in :class:`NonholonomicGPRegressor`; ``random_state`` also seeds
        the choice of the inducing inputs.
    output_covariance : {"shared", "diagonal", "full", "independent", "pooled"}, int, ndarray or list, default="shared"
        The covariance of the outputs of the latent field g, as in
        :class:`NonholonomicGPRegressor`:
        :math:`K_{NH}(q, q') = P(q) [\sum_r k_r(q, q') W_r] P(q')`.
        ``"shared"`` is the paper's one kernel with W = I; ``"diagonal"``
        learns a scale per output, ``"full"`` any positive definite W, an int
        r a W of rank r; an (n, n) array is a fixed W; ``"independent"`` one
        kernel of its own per output, ``"pooled"`` those beside a shared one,
        a list one term per entry (LMC). All
        are learned by the bound with its closed-form gradient. With
        W_r = L_r L_r^T the model is g = sum_r L_r h_r,
        h_r ~ GP(0, k_r I): the inducing values are every h_r(Z) (the terms
        share Z), the bound's sums over the training rows do not depend on
        the L_r, which enter the matrix Sigma of size sum_r M_u rho_r by a
        congruence, so a learned W adds no pass over the data (on dask
        arrays too). Each further term stacks M_u more rows on the cross
        kernel: R terms cost about R^2 times one term's pass over the rows.
    exact_start : int, default=256
        Where the optimiser's runs end explaining y as noise (the fitted
        signal variance below 1e-3 of the noise, from a start above it), fit
        the exact GP (the same model: kernel, W, constraint, metric, prior
        mean, normalisation) on a random subset of this many training rows
        (all of them if fewer, and at most 1024 // n_outputs; seeded by
        ``random_state``; with the estimator's ``optimizer``) and run the
        optimiser from its optimum too: the higher bound is kept. The bound's
        trace term, large where the inducing inputs do not yet explain k at
        short length scales, can lead the optimiser from the given kernel to
        that optimum, far below the one a few hundred rows already find. It
        costs nothing where the runs do not end there; not in a
        ``refit_every`` refit, which starts from the fitted optimum alone.
        ``0``: no such start.
    refit_every : int, default=None
        In :meth:`partial_fit`, re-optimise the hyperparameters (from their
        current values and the current inducing inputs, on all the samples so
        far: the cost of a fit, O(N)) once this many samples have been added
        since the last optimisation; ``None`` keeps the hyperparameters and
        inducing inputs of the first fit and only adds the new samples' sums.
        Ignored with ``optimizer=None``.

    Notes
    -----
    X and y may be dask arrays chunked by rows (the ``cluster`` extra):
    the bound's sums are then computed where the chunks live and reduced by
    dask, on the default distributed client if there is one, and no process
    holds the training rows; ``predict`` of a dask array returns dask arrays.
    See the user guide, "Past one machine".

    Attributes
    ----------
    inducing_points_ : ndarray of shape (M_u, n_features)
        The inducing inputs Z.
    log_marginal_likelihood_value_ : float
        The bound at ``kernel_.theta``.
    kernel_, noise_variance_, X_train_, y_train_, n_outputs_, n_features_in_
        As in :class:`NonholonomicGPRegressor` (and ``feature_names_in_``);
        ``X_train_`` and ``y_train_`` are the dask arrays themselves after a
        fit on dask arrays (and after its :meth:`partial_fit`, with the
        batches appended as row chunks). After :meth:`partial_fit` in
        memory the samples are kept as the batches they came in, and
        ``X_train_`` and ``y_train_`` are joined when first read.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.gaussian_process.kernels import RBF, WhiteKernel
    >>> from sknhgp import SparseNonholonomicGPRegressor
    >>> from sknhgp.systems import Unicycle
    >>> system = Unicycle(n_train=400)
    >>> X, y = system.training_data(random_state=0)
    >>> gp = SparseNonholonomicGPRegressor(
    ...     1.0 * RBF([1.0] * 3) + WhiteKernel(1e-2), constraint=system.constraint,
    ...     n_inducing=40, random_state=0).fit(X, y)
    >>> gp.inducing_points_.shape
    (40, 3)
    >>> mean = gp.predict(X[:5])
    >>> bool(np.abs(np.einsum("ikn,in->ik", system.constraint(X[:5]), mean)).max() < 1e-12)
    True
    """

    _parameter_constraints: dict = {
        **BaseProjectedGP._parameter_constraints,
        # a dask array of per-sample alpha, for a fit on dask arrays
        "alpha": [*BaseProjectedGP._parameter_constraints["alpha"], HasMethods(["to_delayed"])],
        "n_inducing": [Interval(Integral, 1, None, closed="left")],
        "inducing_points": [StrOptions({"kmeans", "subset"}), "array-like"],
        "optimize_inducing": ["boolean"],
        "exact_start": [Interval(Integral, 0, None, closed="left")],
    }

    def __init__(
        self,
        kernel: Kernel | None = None,
        *,
        constraint: Constraint | None = None,
        metric: Field | None = None,
        prior_mean: Field | None = None,
        n_inducing: int = 256,
        inducing_points: str | ArrayLike = "kmeans",
        optimize_inducing: bool = False,
        alpha: float | ArrayLike = 1e-10,
        optimizer: Optimizer = "fmin_l_bfgs_b",
        n_restarts_optimizer: int = 0,
        normalize_y: bool = False,
        copy_X_train: bool = True,
        n_targets: int | None = None,
        random_state: RandomState = None,
        verbose: int = 0,
        output_covariance: str | int | ArrayLike = "shared",
        exact_start: int = 256,
        refit_every: int | None = None,
    ) -> None:
        store_parameters(self, locals())

    def _reads_X_as_numbers(self):
        return True  # the inducing inputs live in the space of X

    def _fit(self, X, y):
        """In process, or on dask arrays of rows (see :mod:`._distributed`)."""
        for name, value in (("X", X), ("y", y)):
            check_not_dask_frame(value, name)
        if not (is_dask_array(X) or is_dask_array(y)):
            return super()._fit(X, y)
        kernel, constraint, metric = self._initial_objects()
        data = prepare(self, X, y, constraint, metric)
        parameters = self._make_parameters(data, kernel, constraint, metric)
        model = DistributedSparseModel(data, parameters)
        posterior, attributes = self._infer(model, data, parameters, data.spec.one_dimensional)
        self.__dict__.pop("feature_names_in_", None)  # as validate_data for unnamed columns
        return {
            "X_train_": data.X,
            "y_train_": data.Y[:, 0] if data.spec.one_dimensional else data.Y,
            "n_outputs_": data.n_outputs,
            "n_features_in_": data.X.shape[1],
            "_posterior": posterior,
            "_fit_settings": fit_settings(self),  # what partial_fit checks, as in memory
            "_added_since_optimised": 0,
            **attributes,
        }

    def _inducing_inputs(self, X):
        """Z: given, all of X, a random subset or k-means centres."""
        if not isinstance(self.inducing_points, str):
            Z = np.asarray(real_array(self.inducing_points, "inducing_points must be", ValueError))
            if Z.ndim != 2 or len(Z) == 0 or Z.shape[1] != X.shape[1] or not np.isfinite(Z).all():
                raise ValueError(
                    f"inducing_points must be a finite array of shape (n, {X.shape[1]}), "
                    f"n >= 1; got shape {Z.shape}"
                )
            return Z.copy()
        # np.asarray: X may be a dask array, of which only these rows are computed
        if self.n_inducing >= X.shape[0]:
            return np.array(X, dtype=np.float64)
        rng = check_random_state(self.random_state)
        if self.inducing_points == "subset":
            chosen = np.sort(rng.choice(X.shape[0], self.n_inducing, replace=False))
            return np.asarray(X[chosen], dtype=np.float64)
        # k-means on at most 40 points per centre: the centres barely move beyond
        sample = (
            X
            if X.shape[0] <= 40 * self.n_inducing
            else X[rng.choice(X.shape[0], 40 * self.n_inducing, replace=False)]
        )
        sample = np.asarray(sample, dtype=np.float64)
        seed = rng.randint(np.iinfo(np.int32).max)
        # in units of each column's spread: the same centres whatever units X is in
        spread = sample.std(axis=0)
        spread[spread == 0] = 1.0
        kmeans = KMeans(self.n_inducing, n_init=1, random_state=seed).fit(sample / spread)
        return kmeans.cluster_centers_ * spread

    def _make_parameters(self, data, kernel, constraint, metric):
        prior = OutputPrior.initial(self.output_covariance, kernel, data.n_outputs)
        parameters = Parameters(prior, constraint, metric, self._inducing_inputs(data.X))
        if parameters.constants:
            raise ValueError(
                f"{type(self).__name__} does not learn constants of the constraint or "
                f"metric ({', '.join(name for _, name, _ in parameters.constants)}): set "
                "their bounds to 'fixed', or learn them with NonholonomicGPRegressor on a "
                "subset."
            )
        parameters.inducing_bounds = self._inducing_bounds(data.X)
        return parameters

    def _inducing_bounds(self, X):
        """The inducing inputs' bounds, (d, 2), with ``optimize_inducing`` (else None):
        within the range of X widened by its width."""
        if not self.optimize_inducing:
            return None
        low, high = X.min(axis=0), X.max(axis=0)
        if is_dask_array(X):  # both in one pass over the chunks
            low, high = dask_modules()[0].compute(low, high)
        low, high = np.asarray(low), np.asarray(high)
        width = np.maximum(high - low, 1e-12)
        return np.stack([low - width, high + width], axis=1)

    def _make_model(self, data, parameters):
        return SparseModel(data, parameters)

    def _fallback_starts(self, model, parameters, rng, best):
        """Where the ``best`` run explains y as noise: the optimum of the exact model
        on a random subset of the rows, with the given inducing inputs (see
        ``exact_start``)."""
        exact = Parameters(parameters.prior, parameters.constraint, parameters.metric)
        if not self.exact_start or exact.vector().size == 0:  # nothing of the kernel to learn
            return []
        collapsed = explains_as_noise(
            parameters.prior,
            parameters.unpack(best).prior,
            model.data.X,
            model.data.mean_noise_floor,
        )
        if not collapsed:
            if self.verbose:
                print(f"[{type(self).__name__}] no exact start: y is not explained as noise")
            return []
        size = min(self.exact_start, max(1, _EXACT_START_OUTPUTS // model.data.n_outputs))
        subset = subset_data(model.data, size, rng)
        what = f"the exact GP on {len(subset.X)} rows"
        try:
            optimum = maximise(
                ExactModel(subset, exact).objective,
                exact,
                self.optimizer,
                0,
                rng,
                self.verbose,
                f"{type(self).__name__}, {what}",
            )
        except np.linalg.LinAlgError:  # undefined at its every optimum: no start
            return []
        return [(np.concatenate([optimum, parameters.vector()[len(optimum) :]]), f"from {what}")]

    def _add_samples(self, X, y):
        """partial_fit's step: add the new samples' terms to the bound's sums."""
        all_or_nothing(self, sparse_partial_fit_attributes, self, X, y)
        if isinstance(self._model, GrownSparseModel):  # the samples are the model's batches
            self.__dict__.pop("X_train_", None)
            self.__dict__.pop("y_train_", None)

    def __getattr__(self, name):
        # X_train_ and y_train_ of a model grown by partial_fit: joined from its
        # batches on first access (see ._online)
        model = self.__dict__.get("_model")
        if name not in ("X_train_", "y_train_") or not isinstance(model, GrownSparseModel):
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        X_train, y_train, _ = model.joined
        return X_train if name == "X_train_" else y_train


def subset_data(data, size, rng):
    """``size`` random rows of ``data`` (all if fewer) as in-memory
    :class:`TrainingData`, with its normalisation; of dask arrays, only these rows
    are computed."""
    n_rows = data.X.shape[0]
    rows = slice(None)
    if n_rows > size:  # not rng.choice: it would permute all N rows
        rows = np.sort(sample_without_replacement(n_rows, size, random_state=rng))
    if isinstance(data, TrainingData):
        return replace(
            data,
            X=data.X[rows],
            Y=data.Y[rows],
            mu=data.mu[rows],
            noise_floor=data.noise_floor[rows],
        )
    X, Y = dask_modules()[0].compute(data.X[rows], data.Y[rows])
    # the mean alpha for every row: this model gives a start only
    X, Y, floor = data.spec.arrays(X, Y, data.mean_noise_floor)
    mu = evaluate_prior_mean(data.spec.prior_mean, X, data.n_outputs)
    return TrainingData(X, Y, mu, floor, data.offset, data.scale)
