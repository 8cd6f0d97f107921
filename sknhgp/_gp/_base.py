"""The estimator shell shared by the exact, sparse and adapted nonholonomic GPs.

What every estimator does the same way lives here: validation of X and y, the
all-or-nothing fit, the packed parameter vector and the optimiser loop with
restarts, the guard rails on the fitted model, and prediction and sampling
through a :class:`~sknhgp._gp._posterior.FieldPosterior` (the prior when unfitted).
A subclass says only how it infers: ``_build(data, one_dimensional)``
returns the fitted posterior and attributes (as GPflow's GPR and SGPR are siblings of one model
class; scikit-learn's ``_gpr.py`` for the shell).
"""

import contextlib
import copy
import time
import warnings
from dataclasses import dataclass
from functools import partial
from numbers import Integral, Real
from typing import Any, TypeVar

import numpy as np
import scipy.optimize
from scipy.stats import chi2
from sklearn.base import BaseEstimator, MultiOutputMixin, RegressorMixin, clone
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Kernel
from sklearn.utils import check_random_state
from sklearn.utils.validation import validate_data

from .._core._callables import evaluate_prior_mean, readable, real_array
from .._core._dask import is_dask_array, predict_distributed
from .._core._sklearn_compat import (
    Interval,
    StrOptions,
    _fit_context,
    _num_samples,
    check_kernel_bounds,
)
from .._core._typing import Array, ArrayLike, Constraint, Field, Optimizer, RandomState
from .._core._warn import warn
from .._geometry._frames import gen_batches
from .._linalg._likelihood import unexplained
from .._linalg._noise import _contains_white, white_noise
from .._linalg._output import OutputPrior, prior_terms
from ._constant_gradient import fitted_copy, free_constants
from ._normalisation import SCALE_RANGE
from ._posterior import ExactPosterior, FieldPosterior
from ._sample_paths import PosteriorSample
from ._training import TrainingData

_Estimator = TypeVar("_Estimator", bound="BaseNonholonomicGP")

# Working memory of one block of query points in predict (mean and std).
BLOCK_BYTES = 64 * 2**20

# Warn when the off-distribution residual is this unlikely under the fitted noise.
_OFF_DISTRIBUTION_P_VALUE = 1e-6


def default_kernel():
    return ConstantKernel(1.0) * RBF(1.0)


def factor_error(estimator, kernel):
    return (
        f"The reduced Gram matrix of kernel {kernel} is not positive definite, or an "
        f"off-distribution residual has no noise to explain it. Raise the 'alpha' "
        f"parameter of {type(estimator).__name__} or add a WhiteKernel to the kernel "
        "(e.g. C * RBF + WhiteKernel) so that the observation noise is learned."
    )


@dataclass
class Point:
    """One value of the packed parameter vector, unpacked onto fresh objects."""

    prior: OutputPrior
    constraint: object
    metric: object
    inducing: np.ndarray | None

    @property
    def kernel(self):
        """The first term's scalar kernel (the only one of the paper's kernel)."""
        return self.prior.kernel


class Parameters:
    """The vector the optimiser moves: the prior's hyperparameters (the kernels'
    log-hyperparameters, then the parameters of each output covariance W), then
    the learned constants of the constraint and metric, then (optionally) the
    inducing inputs.

    Unpacking never changes the objects it was built from: every point gets
    its own kernels and constraint/metric copies.
    """

    def __init__(self, prior, constraint, metric, inducing=None, inducing_bounds=None):
        self.prior, self.constraint, self.metric = prior, constraint, metric
        self.constants = free_constants(constraint, metric)
        self.inducing, self.inducing_bounds = inducing, inducing_bounds

    @property
    def kernel(self):
        return self.prior.kernel

    @property
    def n_kernel(self):
        """The prior's hyperparameters: kernel thetas and output covariances."""
        return self.prior.n_params

    def vector(self):
        owners = {"constraint": self.constraint, "metric": self.metric}
        constants = [getattr(owners[role], name) for role, name, _ in self.constants]
        parts = [self.prior.vector(), np.asarray(constants, dtype=float)]
        if self.inducing_bounds is not None:
            parts.append(self.inducing.ravel())
        return np.concatenate(parts)

    def bounds(self):
        parts = [
            self.prior.bounds(),
            np.array([b for _, _, b in self.constants], dtype=float).reshape(-1, 2),
        ]
        if self.inducing_bounds is not None:
            parts.append(np.tile(self.inducing_bounds, (self.inducing.shape[0], 1)))
        return np.vstack(parts)

    @property
    def n_fixed_size(self):
        """Kernel hyperparameters and constants: the vector without inducing inputs."""
        return self.n_kernel + len(self.constants)

    def complete(self, theta):
        """The vector from theta: the kernel's part alone (the rest at the
        current values), with the constants, or with the inducing inputs too."""
        theta = np.asarray(theta, dtype=np.float64)
        sizes = [self.n_kernel, self.n_fixed_size]
        if self.inducing is not None:
            sizes.append(self.n_fixed_size + self.inducing.size)
        if theta.ndim != 1 or theta.size not in sizes:
            raise ValueError(
                f"theta must have {self.n_kernel} kernel hyperparameters, optionally "
                f"followed by {len(self.constants)} constants"
                + (
                    f" and {self.inducing.size} inducing inputs"
                    if self.inducing is not None
                    else ""
                )
                + f"; got shape {theta.shape}"
            )
        if theta.size >= self.n_fixed_size:
            return theta
        full = self.vector()[: self.n_fixed_size]
        full[: theta.size] = theta
        return full

    def includes_inducing(self, vector):
        return self.inducing is not None and vector.size == self.n_fixed_size + self.inducing.size

    def unpack(self, vector):
        n_theta, n_constants = self.n_kernel, len(self.constants)
        prior = self.prior.unpack(vector[:n_theta])
        constraint, metric = self.constraint, self.metric
        if self.constants:
            constraint, metric = fitted_copy(constraint), fitted_copy(metric)
            owners = {"constraint": constraint, "metric": metric}
            for (role, name, _), value in zip(
                self.constants, vector[n_theta : n_theta + n_constants]
            ):
                owners[role].set_params(**{name: float(value)})
        inducing = self.inducing
        if self.includes_inducing(vector):
            inducing = vector[n_theta + n_constants :].reshape(self.inducing.shape)
        return Point(prior, constraint, metric, inducing)

    def restart(self, rng):
        """A random start: log-uniform hyperparameters and output scales and
        uniform constants inside their bounds; the inducing inputs start where they are."""
        start = self.vector()
        constants = self.bounds()[self.n_kernel : self.n_fixed_size]
        if not np.isfinite(constants).all():
            raise ValueError(
                "Multiple optimizer restarts (n_restarts_optimizer>0) requires that all "
                "bounds are finite."
            )
        start[: self.n_kernel] = self.prior.restart(rng)
        start[self.n_kernel : self.n_fixed_size] = rng.uniform(constants[:, 0], constants[:, 1])
        return start


class Model:
    """The objective of ``data`` as a function of the packed ``parameters``; the
    targets' frames at the initial constants (all of them without constants)."""

    def __init__(self, data, parameters, training=None):
        self.data, self.parameters = data, parameters
        if training is None:  # else given: the targets in the frames of the initial constants
            training = data.in_frames(parameters.constraint, parameters.metric)
        self.training = training

    def n_unexplained(self):
        """(How many samples have a part of y outside D_q that only noise explains,
        with no noise (alpha = 0 there), of how many); asked without a WhiteKernel."""
        training = self.training
        bad = unexplained(
            training.basis, self.data.noise_floor, training.off_energy, training.energy
        )
        return np.count_nonzero(bad), bad.size

    def optimising(self):
        """A context for the optimiser's many evaluations (a distributed model
        keeps its rows in memory meanwhile)."""
        return contextlib.nullcontext()

    def off_distribution(self, training, kernel):
        """:func:`off_distribution_statistic` of ``training`` under the noise of ``kernel``."""
        noise = white_noise(kernel)[0] + self.data.noise_floor
        return off_distribution_statistic(training.basis.rank, training.off_energy, noise)


def maximise(objective, parameters, optimizer, n_restarts, rng, verbose=0, name="fit"):
    """The vector of the highest objective over the optimiser runs from the
    current vector and ``n_restarts`` random starts.

    ``objective(vector, eval_gradient)`` returns the value (and gradient) and
    raises :class:`numpy.linalg.LinAlgError` where it is undefined, which the
    optimiser sees as +inf. ``verbose`` 1 prints each run's result, 2 also
    every evaluation.
    """
    evaluations = 0

    def obj_func(vector, eval_gradient=True):
        nonlocal evaluations
        evaluations += 1
        try:
            value = objective(np.asarray(vector, dtype=np.float64), eval_gradient)
        except np.linalg.LinAlgError:
            value = None
        if verbose >= 2:
            shown = (
                "undefined" if value is None else f"{(value[0] if eval_gradient else value):.6g}"
            )
            print(
                f"[{name}]   evaluation {evaluations}: log marginal likelihood {shown}",
                flush=True,
            )
        if value is None:
            return (np.inf, np.zeros_like(vector)) if eval_gradient else np.inf
        if eval_gradient:
            return -value[0], -value[1]
        return -value

    bounds = parameters.bounds()
    starts = [parameters.vector()]
    starts += [parameters.restart(rng) for _ in range(n_restarts)]
    optima = []
    for run, start in enumerate(starts, 1):
        evaluations = 0
        started = time.perf_counter()
        if callable(optimizer):
            vector, value = optimizer(obj_func, start, bounds=bounds)
        else:
            result = scipy.optimize.minimize(
                obj_func, start, method="L-BFGS-B", jac=True, bounds=bounds
            )
            if not result.success:
                warn(
                    "L-BFGS-B did not converge while fitting the kernel hyperparameters: "
                    f"{result.message}",
                    ConvergenceWarning,
                )
            vector, value = result.x, result.fun
        vector = np.asarray(vector, dtype=np.float64)
        if vector.shape != start.shape or not np.all(np.isfinite(vector)):
            raise ValueError(
                f"The optimizer returned parameters {vector!r}; expected a finite array "
                f"of shape {start.shape}: check the 'optimizer' callable."
            )
        optima.append((float(value), vector))
        if verbose:
            print(
                f"[{name}] optimiser run {run}/{len(starts)}"
                + (" (from the initial hyperparameters)" if run == 1 else " (random start)")
                + f": log marginal likelihood {-float(value):.6g} after {evaluations} "
                f"evaluations, {time.perf_counter() - started:.1f} s",
                flush=True,
            )
    finite = [optimum for optimum in optima if np.isfinite(optimum[0])]
    if not finite:
        raise np.linalg.LinAlgError(
            "the objective is undefined (Gram matrix not positive definite) at every optimum"
        )
    return min(finite, key=lambda optimum: optimum[0])[1]


def check_bounds(prior, parameters, vector):
    """Warn of hyperparameters and learned constants at a bound (as scikit-learn)."""
    for r, kernel in enumerate(prior.kernels):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_kernel_bounds(kernel)
        # re-issued so that they name the user's line, and the term beyond the first
        term = f" (In kernels_[{r}], the term {r} of output_covariance.)" if r else ""
        for w in caught:
            warn(str(w.message) + term, w.category)
    n_theta = parameters.n_kernel
    for (role, name, (low, high)), value in zip(parameters.constants, vector[n_theta:]):
        if min(value - low, high - value) <= 1e-5 * max(high - low, abs(value)):
            warn(
                f"The learned value {value:.6g} of {role}__{name} is at a bound of "
                f"{name}_bounds = ({low:g}, {high:g}): widen them and fit again, or the "
                "likelihood does not determine it.",
                ConvergenceWarning,
            )


def off_distribution_statistic(rank, off_energy, noise):
    """(sum_i ||w_i||^2 / s_i^2, sum_i rank A(q_i)) over the points with noise:
    under the model a chi-square statistic and its degrees of freedom."""
    noisy = (rank > 0) & (noise > 0)
    return float(np.sum(off_energy[noisy] / noise[noisy])), int(rank[noisy].sum())


def check_off_distribution(statistic, dof, has_white):
    """Warn when y has far more energy outside D_q than the noise explains.

    Under the model the off-distribution residual is pure noise:
    ``statistic`` = sum_i ||w_i||^2 / s_i^2 is chi-square with ``dof`` =
    sum_i rank A(q_i) degrees of freedom (see
    :func:`off_distribution_statistic`). Far above it, either the constraint
    does not hold for these data (a scaler on X in a Pipeline, a transformed
    y, columns in another order) or the noise is under-estimated (no
    WhiteKernel).
    """
    if dof == 0 or chi2.sf(statistic, dof) >= _OFF_DISTRIBUTION_P_VALUE:
        return
    ratio = statistic / dof
    if has_white:
        cause = (
            "Check that the constraint sees X as it expects (no scaler on X before the "
            "estimator in a Pipeline, no transform of y, columns in the constraint's "
            "order): the model explains the difference as noise."
        )
    else:
        cause = (
            "The kernel has no WhiteKernel, so the noise is 'alpha' alone and the model "
            "interpolates the noise: add a WhiteKernel (e.g. C * RBF + WhiteKernel) or "
            "raise 'alpha'; if y is noise-free, the constraint does not hold for it."
        )
    warn(
        f"The part of y outside D_q has {ratio:.3g} times the energy that the noise "
        f"variance explains (chi-square p < {_OFF_DISTRIBUTION_P_VALUE:g} over {dof} "
        f"constrained directions). {cause}",
        UserWarning,
    )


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


class BaseNonholonomicGP(MultiOutputMixin, RegressorMixin, BaseEstimator):
    """The shared shell; see the module docstring. Not for direct use."""

    _parameter_constraints: dict = {
        "kernel": [None, Kernel],
        "prior_mean": [None, callable],
        "alpha": [Interval(Real, 0, None, closed="left"), np.ndarray],
        "optimizer": [StrOptions({"fmin_l_bfgs_b"}), callable, None],
        "n_restarts_optimizer": [Interval(Integral, 0, None, closed="left")],
        "normalize_y": ["boolean"],
        "copy_X_train": ["boolean"],
        "n_targets": [Interval(Integral, 1, None, closed="left"), None],
        "random_state": ["random_state"],
        "verbose": ["verbose"],
    }

    # ----------------------------------------------------------------------- fit
    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self: _Estimator, X: ArrayLike, y: ArrayLike) -> _Estimator:
        """Fit the model, optimising its hyperparameters.

        The fit is all-or-nothing: if it raises (bad input, a factorisation
        that fails, an exception from a callable, an interrupt in the
        optimiser) the estimator is left exactly as it was before the call.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Configurations q_i (or any features the constraint understands).
        y : array-like of shape (n_samples, n_outputs) or (n_samples,)
            Observed vectors y_i = f(q_i) + noise; 1-D for a single output.

        Returns
        -------
        self : object
            The fitted estimator.
        """
        return self._all_or_nothing(self._fit, X, y)

    def _all_or_nothing(self, step, *args):
        """Set the attributes ``step(*args)`` returns, or on any exception leave
        ``self`` exactly as it was."""
        previous = dict(self.__dict__)
        try:
            fitted = step(*args)
        except BaseException:
            self.__dict__.clear()
            self.__dict__.update(previous)
            raise
        self.__dict__.update(fitted)  # commit: nothing of the new state is visible before
        return self

    def _fit(self, X, y):
        """Everything a fit sets, as a dict of attributes; ``self`` is not changed
        (but for validate_data's n_features_in_, restored by fit on failure)."""
        X_train, y, data = self._training_data(X, y)
        posterior, attributes = self._build(data, y.ndim == 1)
        return {
            "X_train_": X_train,
            "y_train_": np.copy(y) if self.copy_X_train else y,
            "n_outputs_": data.n_outputs,
            "_posterior": posterior,
            **attributes,
        }

    def _training_data(self, X, y, reset=True):
        """(X_train, y, TrainingData) of validated X and y, not normalised.

        ``reset=False`` (partial_fit) checks X against the features seen in fit.
        """
        if y is not None:  # converted first, as validate_data's errors do not name y
            y = real_array(y, "y must be", ValueError)
        X, y = self._validate_X(X, y, reset=reset)
        Y = np.array(y.reshape(y.shape[0], -1), dtype=np.float64, copy=True)
        n_samples = Y.shape[0]
        if self.n_targets is not None and Y.shape[1] != self.n_targets:
            raise ValueError(
                "The number of targets seen in `y` is different from the parameter "
                f"`n_targets`. Got {Y.shape[1]} != {self.n_targets}."
            )
        alpha = np.asarray(self.alpha, dtype=np.float64)
        if alpha.ndim > 1 or (alpha.ndim == 1 and alpha.shape[0] not in (1, n_samples)):
            raise ValueError(
                "alpha must be a scalar or an array with one entry per sample "
                f"({n_samples}); got shape {alpha.shape}"
            )
        if not np.all(np.isfinite(alpha)) or np.any(alpha < 0):
            raise ValueError("alpha must be finite and non-negative")
        peak = np.max(np.abs(Y), initial=0.0)
        if peak > SCALE_RANGE[1] and not self._normalises_any_scale():
            raise ValueError(
                f"y has entries of magnitude {peak:.3g}, whose squares overflow float64: "
                + ("set normalize_y=True or " if isinstance(self, BaseProjectedGP) else "")
                + "rescale y."
            )
        X_train = np.copy(X) if self.copy_X_train else X
        data = TrainingData(
            X_train,
            Y,
            evaluate_prior_mean(self.prior_mean, X_train, Y.shape[1], y.ndim == 1),
            np.array(np.broadcast_to(alpha, (n_samples,))),
        )
        return X_train, y, data

    def _build(self, data, one_dimensional):
        """Infer from ``data``: returns (posterior, dict of fitted attributes)."""
        raise NotImplementedError

    def _reads_X_as_numbers(self):
        """Whether a callable or the inference itself needs numeric X."""
        return True

    def _validate_X(self, X, y="no_validation", reset=True) -> Any:
        """X (and y, in fit) validated as scikit-learn does.

        X is a float64 matrix, unless nothing but the kernel reads it and the
        kernel works on non-vector inputs (strings, sequences: a kernel whose
        ``requires_vector_input`` is False), which scikit-learn passes as given.
        """
        kernel = self.__dict__.get("kernel_") or self.kernel or default_kernel()
        numeric = kernel.requires_vector_input or self._reads_X_as_numbers()
        fitting = not (isinstance(y, str) and y == "no_validation")
        if numeric and not fitting and _passes_as_it_is(self, X):
            return X
        options = {"dtype": np.float64} if numeric else {"dtype": None, "ensure_2d": False}
        arguments = {"reset": fitting and reset, **options}
        if fitting:
            arguments.update(y=y, multi_output=True, y_numeric=True)
        try:
            return validate_data(self, X, **arguments)
        except (ValueError, TypeError) as exc:
            if kernel.requires_vector_input or not str(exc).startswith("could not convert"):
                raise
            raise ValueError(
                f"X must be numeric for {type(self).__name__} here: {exc}. A kernel on "
                "non-vector inputs (strings, sequences) is supported by "
                "NonholonomicGPRegressor with constraint=None only, since a constraint "
                "(or a basis, or inducing points) reads X as numbers."
            ) from exc

    def _normalises_any_scale(self):
        """Whether targets of any magnitude are brought to unit scale before use."""
        return False

    # ------------------------------------------------------------------- predict
    def _posterior_or_prior(self):
        """The fitted posterior, else the prior (the posterior of no data)."""
        return self.__dict__.get("_posterior") or self._prior()

    def predict(
        self, X: ArrayLike, return_std: bool = False, return_cov: bool = False
    ) -> Array | tuple[Array, Array]:
        """Posterior (or, unfitted, prior) of the latent vector field f at X.

        The std, covariance and samples are those of the latent admissible
        field f, without observation noise: only f satisfies A f = 0. The
        predictive distribution of a new noisy observation adds
        ``noise_variance_`` (and ``alpha``, in the units of the normalised
        targets when ``normalize_y=True``, as in scikit-learn) to every
        output's variance.

        The mean and std are computed in blocks of query points, so their
        working memory is bounded (about 64 MiB beyond the fitted model and
        the returned arrays) whatever the number of query points. The joint
        covariance is (n_samples * n_outputs)^2 numbers and is not blocked.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Query points.
        return_std : bool, default=False
            Also return the posterior std of every output.
        return_cov : bool, default=False
            Also return the joint posterior covariance over points and outputs.

        Returns
        -------
        y_mean : ndarray of shape (n_samples, n_outputs) or (n_samples,)
            Posterior mean, admissible: A(x) y_mean(x) = 0; (n_samples,) for
            one output (y of shape (n,) or (n, 1)), as in scikit-learn.
        y_std : ndarray of the shape of y_mean
            Only with ``return_std``.
        y_cov : ndarray
            Only with ``return_cov``. Shape (n_samples, n_outputs, n_samples,
            n_outputs): entry ``[i, a, j, b]`` is Cov(f_a(x_i), f_b(x_j)), and
            A(x_i) annihilates it from both sides. Without a constraint the
            outputs are independent and the shape is scikit-learn's
            (n_samples, n_samples, n_outputs); for one output it is
            (n_samples, n_samples).
        """
        if return_std and return_cov:
            raise RuntimeError("At most one of return_std or return_cov can be requested.")
        posterior = self._posterior_or_prior()
        if is_dask_array(X):
            if return_cov:
                raise ValueError(
                    "return_cov=True is not available for a dask array X: the joint "
                    "covariance has (n_samples * n_outputs)^2 entries. Use return_std, "
                    "or a NumPy array of few query points."
                )
            return predict_distributed(self, X, return_std, partial(predict_in_blocks, posterior))
        points = self._validate_X(X)
        if return_cov:
            query = posterior.at(points)
            mean = posterior.mean(query)
            return _single(mean), _covariance_layout(posterior, query, mean.shape[1])
        outputs = predict_in_blocks(posterior, points, return_std, self._block_size())
        return (outputs[0], outputs[1]) if return_std else outputs[0]

    def predict_y(
        self, X: ArrayLike, return_std: bool = False, return_cov: bool = False
    ) -> Array | tuple[Array, Array]:
        """Predictive distribution of a new noisy observation y = f(x) + eta.

        :meth:`predict` describes the latent admissible field f; a new
        observation adds the ambient noise eta ~ N(0, ``noise_variance_`` I)
        in every direction, including those outside D_q (GPflow's
        ``predict_y`` beside ``predict_f``; scikit-learn's ``predict`` of a
        kernel with a WhiteKernel). The mean is the same. ``alpha`` is the
        noise of the training samples and is not added.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Query points.
        return_std : bool, default=False
            Also return the predictive std of every output.
        return_cov : bool, default=False
            Also return the joint predictive covariance (layout as :meth:`predict`).

        Returns
        -------
        y_mean : ndarray of shape (n_samples, n_outputs) or (n_samples,)
            Predictive mean, the posterior mean of f.
        y_std : ndarray of the shape of y_mean
            Only with ``return_std``.
        y_cov : ndarray
            Only with ``return_cov``; the layout of :meth:`predict`'s.

        Examples
        --------
        >>> import numpy as np
        >>> from sklearn.gaussian_process.kernels import RBF, WhiteKernel
        >>> from sknhgp import NonholonomicGPRegressor
        >>> X = np.linspace(0, 1, 20)[:, None]
        >>> gp = NonholonomicGPRegressor(RBF() + WhiteKernel(0.01)).fit(X, np.sin(4 * X[:, 0]))
        >>> _, latent = gp.predict(X[:2], return_std=True)
        >>> _, observed = gp.predict_y(X[:2], return_std=True)
        >>> bool(np.allclose(observed**2, latent**2 + gp.noise_variance_))
        True
        """
        result = self.predict(X, return_std=return_std, return_cov=return_cov)
        if not (return_std or return_cov):
            return result
        mean, spread = result
        noise = self._observation_noise(1 if mean.ndim == 1 else mean.shape[1])
        if return_std:
            return mean, np.sqrt(spread**2 + noise)
        n_points = mean.shape[0]
        if spread.ndim == 2:  # one output: (N, N)
            return mean, spread + noise[0] * np.eye(n_points)
        if spread.ndim == 3:  # independent outputs: (N, N, d)
            return mean, spread + np.eye(n_points)[:, :, None] * noise
        # (N, d, N, d): the noise is independent across points and outputs
        return mean, spread + np.einsum("ij,ab->iajb", np.eye(n_points), np.diag(noise))

    def _observation_noise(self, n_outputs):
        """The ambient noise variance of a new observation, one per output."""
        if "noise_variance_" in self.__dict__:
            noise = self.noise_variance_
        else:  # the prior: the kernel's WhiteKernel
            noise = white_noise(self.kernel if self.kernel is not None else default_kernel())[0]
        return np.broadcast_to(np.asarray(noise, dtype=float), (n_outputs,))

    def _block_size(self):
        """Test points per block, so that a block's temporaries stay near BLOCK_BYTES.

        The largest is the (points, n, R) matrix of explained covariances of the
        std; the kernel row k(x, support) and the frames are smaller.
        """
        posterior = self.__dict__.get("_posterior")
        if posterior is None:
            return 4096
        per_point = 8 * posterior.n_outputs * max(posterior.width, 1)
        return max(1, BLOCK_BYTES // (3 * per_point))

    def sample_y(self, X: ArrayLike, n_samples: int = 1, random_state: RandomState = 0) -> Array:
        """Draw admissible vector fields from the posterior (or prior) at X.

        Draws are made in the reduced coordinates h = C(x) g(x) and mapped
        back with U(x), so each one satisfies A(x) f(x) = 0 to rounding.
        Without a constraint they are scikit-learn's: target by target, with
        ``rng.multivariate_normal``, so the same ``random_state`` gives the
        same draws as :class:`~sklearn.gaussian_process.GaussianProcessRegressor`.

        Parameters
        ----------
        X : array-like of shape (n_samples_X, n_features)
            Query points.
        n_samples : int, default=1
            Number of draws, a positive integer.
        random_state : int, RandomState instance or None, default=0
            Seeds the draws.

        Returns
        -------
        y_samples : ndarray of shape (n_samples_X, n_outputs, n_samples)
            The draws; (n_samples_X, n_samples) for one output.
        """
        if isinstance(n_samples, bool) or not isinstance(n_samples, Integral) or n_samples < 1:
            raise ValueError(f"n_samples must be a positive integer; got {n_samples!r}")
        rng = check_random_state(random_state)
        X = self._validate_X(X)
        posterior = self._posterior_or_prior()
        query = posterior.at(X)
        mean = posterior.mean(query)
        if posterior.independent:  # scikit-learn's draws, target by target
            blocks = posterior.covariance_per_output(query)
            samples = np.stack(
                [
                    rng.multivariate_normal(mean[:, t], blocks[:, :, t], int(n_samples)).T
                    for t in range(mean.shape[1])
                ],
                axis=1,
            )
        else:
            samples = mean[:, :, None] + posterior.draws(query, rng, int(n_samples))
        return samples[:, 0, :] if samples.shape[1] == 1 else samples

    def sample_path(self, random_state: RandomState = None) -> PosteriorSample:
        """One draw of the posterior (or prior) field as a function X -> f(X).

        :meth:`sample_y` draws at points given at once; a path is revealed
        call by call, each call conditioned on the values returned before, so
        that an integrator can query it along a trajectory it does not know
        in advance (see :func:`~sknhgp.rollout_samples`). Every value is
        admissible, A(x) f(x) = 0, to rounding.

        Parameters
        ----------
        random_state : int, RandomState instance or None, default=None
            Seeds the draw.

        Returns
        -------
        path : PosteriorSample
            ``path(X)`` has the shape of ``predict(X)``.

        Examples
        --------
        >>> import numpy as np
        >>> from sklearn.gaussian_process.kernels import RBF, WhiteKernel
        >>> from sknhgp import NonholonomicGPRegressor
        >>> X = np.linspace(0, 1, 10)[:, None]
        >>> gp = NonholonomicGPRegressor(RBF() + WhiteKernel(1e-2)).fit(X, np.sin(X[:, 0]))
        >>> path = gp.sample_path(random_state=0)
        >>> first = path(X[:3])
        >>> bool(np.allclose(path(X[:3]), first, atol=1e-4))  # one function: the same values
        True
        """
        return PosteriorSample(self, random_state)

    def score(self, X: ArrayLike, y: ArrayLike, sample_weight: ArrayLike | None = None) -> float:
        """R^2 of ``predict(X)`` against y, averaged over the outputs (scikit-learn's).

        Each output is scored on its own scale. For the error of the vector
        field and for its constraint violation, use the scorers of
        :mod:`sknhgp.metrics` (``field_error_scorer``,
        ``ConstraintViolationScorer``).

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Query points.
        y : array-like of shape (n_samples, n_outputs) or (n_samples,)
            True values.
        sample_weight : array-like of shape (n_samples,), default=None
            Weights of the samples.

        Returns
        -------
        score : float
            :func:`sklearn.metrics.r2_score` of the prediction, uniform
            average over the outputs.
        """
        return super().score(X, y, sample_weight=sample_weight)

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.requires_fit = False  # unfitted, it predicts with the prior
        return tags

    def __repr__(self, N_CHAR_MAX=700):
        """scikit-learn's repr, with callables shown by name (``constraint=Unicycle.constraint``)."""
        shown = copy.copy(self)
        for name, value in self.get_params(deep=False).items():
            setattr(shown, name, readable(value))
        return BaseEstimator.__repr__(shown, N_CHAR_MAX)

    def _get_params_html(self, deep=True, doc_link=""):
        params = super()._get_params_html(deep, doc_link)
        for name, value in params.items():
            params[name] = readable(value)
        return params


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


def predict_in_blocks(posterior, points, return_std, block_size):
    """[mean] or [mean, std] of the posterior at ``points``, ``block_size`` rows at a time."""
    if 0 < _num_samples(points) <= block_size:  # one block (a rollout's step): no copies
        query = posterior.at(points)
        block = [posterior.mean(query)] + ([posterior.std(query)] if return_std else [])
        return [_single(b) for b in block]
    outputs = None
    for rows in gen_batches(_num_samples(points), block_size):
        query = posterior.at(points[rows])
        block = [posterior.mean(query)]
        if return_std:
            block.append(posterior.std(query))
        if outputs is None:
            outputs = [np.empty((_num_samples(points),) + b.shape[1:]) for b in block]
        for out, b in zip(outputs, block):
            out[rows] = b
    if outputs is None:  # no query points
        query = posterior.at(points)
        outputs = [posterior.mean(query)] * (2 if return_std else 1)
    return [_single(out) for out in outputs]


def _single(values):
    """One output: shape (n_samples,), as scikit-learn for y of shape (n, 1) or (n,)."""
    return values[:, 0] if values.shape[1] == 1 else values


def _covariance_layout(posterior, query, n):
    """The joint covariance of n outputs: (N, N) for one output; scikit-learn's
    (N, N, n) for independent outputs; (N, n, N, n) otherwise."""
    n_points = _num_samples(query.X)
    if n == 1:
        return posterior.covariance(query)
    if posterior.independent:
        return posterior.covariance_per_output(query)
    return posterior.covariance(query).reshape(n_points, n, n_points, n)


class BaseProjectedGP(BaseNonholonomicGP):
    """The exact and sparse estimators: f = f_p + P (mu + offset) + scale * P g,
    g ~ GP(0, k I_n), ambient noise. A subclass gives ``_make_model(data, parameters)``,
    an object with ``training`` (the targets in frames), ``objective(vector,
    eval_gradient)`` (the log marginal likelihood or its bound, and gradient)
    and ``infer(vector)`` (the unpacked point, the latent posterior, its
    objective value, the training it used and attributes), and may extend
    ``_make_parameters``.
    """

    _parameter_constraints: dict = {
        **BaseNonholonomicGP._parameter_constraints,
        "constraint": [None, callable],
        "metric": [None, callable],
        "output_covariance": [
            StrOptions({"shared", "diagonal", "full", "independent"}),
            Interval(Integral, 1, None, closed="left"),
            np.ndarray,
            list,
            tuple,
        ],
    }

    def __init__(
        self,
        kernel: Kernel | None = None,
        *,
        constraint: Constraint | None = None,
        metric: Field | None = None,
        prior_mean: Field | None = None,
        alpha: float | ArrayLike = 1e-10,
        optimizer: Optimizer = "fmin_l_bfgs_b",
        n_restarts_optimizer: int = 0,
        normalize_y: bool = False,
        copy_X_train: bool = True,
        n_targets: int | None = None,
        random_state: RandomState = None,
        verbose: int = 0,
        output_covariance: Any = "shared",
    ) -> None:
        self.kernel = kernel
        self.constraint = constraint
        self.metric = metric
        self.output_covariance = output_covariance
        self.prior_mean = prior_mean
        self.alpha = alpha
        self.optimizer = optimizer
        self.n_restarts_optimizer = n_restarts_optimizer
        self.normalize_y = normalize_y
        self.copy_X_train = copy_X_train
        self.n_targets = n_targets
        self.random_state = random_state
        self.verbose = verbose

    def _reads_X_as_numbers(self):
        return self.constraint is not None

    def _make_parameters(self, data, kernel, constraint, metric):
        prior = OutputPrior.initial(self.output_covariance, kernel, data.n_outputs)
        parameters = Parameters(prior, constraint, metric)
        if parameters.constants and not prior.shared:
            raise ValueError(
                "Learned constants of a Parametric constraint or metric need "
                "output_covariance='shared'; fix the constants or the output covariance."
            )
        return parameters

    def _normalises_any_scale(self):
        return self.normalize_y

    def _initial_objects(self):
        """Fresh copies of the kernel, constraint and metric to fit."""
        kernel = default_kernel() if self.kernel is None else clone(self.kernel)
        if self.metric is not None and self.constraint is None:
            warn("metric is ignored without a constraint: D_q = R^n and P_M = I.")
        constraint = fitted_copy(self.constraint)
        metric = None if self.constraint is None else fitted_copy(self.metric)
        return kernel, constraint, metric

    def _build(self, data, one_dimensional):
        kernel, constraint, metric = self._initial_objects()
        if self.normalize_y:  # at the initial constants, then held fixed
            data = data.normalised(constraint, metric)
        parameters = self._make_parameters(data, kernel, constraint, metric)
        model = self._make_model(data, parameters)
        return self._infer(model, data, parameters, one_dimensional)

    def _infer(self, model, data, parameters, one_dimensional):
        """Optimise ``model`` and describe the result: (posterior, attributes).

        ``data`` gives the outputs' number and normalisation (``n_outputs``,
        ``offset``, ``scale``); the samples are the model's.
        """
        if not _contains_white(parameters.kernel):
            bad, total = model.n_unexplained()
            if bad:
                raise ValueError(
                    f"{bad} of {total} samples have a part of y outside "
                    "D_q, which only noise can explain, but alpha=0 and the kernel has no "
                    "WhiteKernel: raise 'alpha' or add a WhiteKernel to the kernel."
                )
        vector = parameters.vector()
        try:
            if self.optimizer is not None and vector.size > 0:
                rng = check_random_state(self.random_state)
                with model.optimising():
                    vector = maximise(
                        model.objective,
                        parameters,
                        self.optimizer,
                        self.n_restarts_optimizer,
                        rng,
                        self.verbose,
                        type(self).__name__,
                    )
            point, latent, value, off_distribution, attributes = model.infer(vector)
        except np.linalg.LinAlgError as exc:
            raise np.linalg.LinAlgError(
                factor_error(self, parameters.unpack(vector).kernel)
            ) from exc
        if self.optimizer is not None and vector.size > 0:
            check_bounds(point.prior, parameters, vector)
        if one_dimensional and np.ndim(attributes.get("alpha_")) == 2:  # scikit-learn's (n,)
            attributes["alpha_"] = attributes["alpha_"][:, 0]
        check_off_distribution(*off_distribution, _contains_white(point.kernel))
        posterior = FieldPosterior(
            latent,
            point.constraint,
            point.metric,
            self.prior_mean,
            data.n_outputs,
            one_dimensional,
            data.offset,
            data.scale,
        )
        owners = {"constraint": point.constraint, "metric": point.metric}
        constants = {
            f"{role}__{name}": float(getattr(owners[role], name))
            for role, name, _ in parameters.constants
        }
        noise = _per_output(white_noise(point.kernel)[0] * data.scale**2)
        W = np.array(point.prior.matrices())
        return posterior, {
            "kernel_": point.kernel,
            "kernels_": list(point.prior.kernels),
            "output_covariance_": W[0] if len(W) == 1 else W,
            "constraint_": point.constraint,
            "metric_": point.metric,
            "constraint_params_": constants,
            "noise_variance_": noise,
            **_normalisation_attributes(data, one_dimensional and self.normalize_y),
            "hyperparameters_": {
                **kernel_hyperparameters(point.kernel),
                **{
                    f"term_{r}__{name}": value
                    for r, kernel in enumerate(point.prior.kernels[1:], 1)
                    for name, value in kernel_hyperparameters(kernel).items()
                },
                **({} if point.prior.shared else point.prior.describe(data.scale, data.X)),
                "noise_variance": noise,
                "target_scale": _per_output(data.scale),
                **constants,
            },
            "log_marginal_likelihood_value_": np.float64(value),
            "_model": model,
            "_packing": Parameters(
                point.prior,
                point.constraint,
                point.metric,
                point.inducing,
                parameters.inducing_bounds,
            ),
            **attributes,
        }

    def _prior(self):
        kernel = default_kernel() if self.kernel is None else self.kernel
        n_features = getattr(self, "n_features_in_", 0)
        latent = ExactPosterior.prior(prior_terms(self.output_covariance, kernel), n_features)
        return FieldPosterior(
            latent,
            self.constraint,
            self.metric,
            self.prior_mean,
            self.n_targets,
            self.n_targets == 1,
        )

    def log_marginal_likelihood(
        self, theta: ArrayLike | None = None, eval_gradient: bool = False, clone_kernel: bool = True
    ) -> np.float64 | tuple[np.float64, Array]:
        """Log marginal likelihood (or its bound) of the training data at theta.

        It is the likelihood of the ambient observations under
        ``K_NH + sigma^2 I``: the reduced coordinates' Gaussian plus the
        off-distribution residual, which is pure noise.

        Parameters
        ----------
        theta : array-like of shape (n_kernel_params,) or (n_parameters,), default=None
            Log-hyperparameters of the kernel (of every term's kernel, then
            the parameters of each learned output covariance, as in
            ``output_covariance``), optionally followed by the
            other parameters the fit optimises: the learned constants of the
            constraint and metric (in the order of ``constraint_params_``) or,
            for the sparse estimator with ``optimize_inducing``, the inducing
            inputs, raveled; left out, they keep their fitted values. ``None``
            returns ``log_marginal_likelihood_value_``.
        eval_gradient : bool, default=False
            Also return the gradient with respect to theta (needs theta).
        clone_kernel : bool, default=True
            False also sets ``kernel_.theta`` to theta's kernel part, as
            scikit-learn does (the fitted posterior is not recomputed).

        Returns
        -------
        log_likelihood : numpy.float64
            The log marginal likelihood (``-inf`` where the Gram matrix cannot
            be factored).
        log_likelihood_gradient : ndarray of the shape of theta
            Its gradient; only returned when ``eval_gradient`` is True.
        """
        if theta is None:
            if eval_gradient:
                raise ValueError("Gradient can only be evaluated for theta!=None")
            return self.log_marginal_likelihood_value_
        parameters = self._packing
        full = parameters.complete(theta)
        size = np.asarray(theta).size
        if not clone_kernel:
            self.kernel_.theta = full[: self.kernel_.theta.size]
        try:
            value = self._model.objective(full, eval_gradient)
        except np.linalg.LinAlgError:
            undefined = np.float64(-np.inf)
            return (undefined, np.zeros(size)) if eval_gradient else undefined
        if eval_gradient:
            return np.float64(value[0]), value[1][:size]
        return np.float64(value)
