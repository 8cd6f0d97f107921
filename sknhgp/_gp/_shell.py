"""The estimator shell shared by the exact, sparse and adapted nonholonomic GPs.

What every estimator does the same way lives here: validation of X and y, the
all-or-nothing fit, and prediction and sampling through a
:class:`~sknhgp._gp._posterior.FieldPosterior` (the prior when unfitted).
A subclass says only how it infers: ``_build(data, one_dimensional)``
returns the fitted posterior and attributes (as GPflow's GPR and SGPR are siblings of one model
class; scikit-learn's ``_gpr.py`` for the shell). The projected estimators'
optimisation of a model is :mod:`._projected`'s.
"""

import copy
from functools import partial
from numbers import Integral, Real
from typing import Any, TypeVar

import numpy as np
from sklearn.base import BaseEstimator, MultiOutputMixin, RegressorMixin
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Kernel
from sklearn.utils import check_random_state
from sklearn.utils.validation import validate_data

from .._core._callables import evaluate_prior_mean, readable, real_array
from .._core._commit import all_or_nothing
from .._core._dask import check_not_dask, is_dask_array, predict_distributed
from .._core._sklearn_compat import Interval, StrOptions, _fit_context, _num_samples
from .._core._typing import Array, ArrayLike, RandomState
from .._geometry._frames import gen_batches
from .._linalg._noise import white_noise
from ._guards import joint_covariance
from ._sample_paths import PosteriorSample
from ._training import TrainingData
from ._validation import (
    _passes_as_it_is,
    check_alpha_shape,
    check_alpha_values,
    check_n_targets,
    check_target_peak,
    fit_settings,
)

_Estimator = TypeVar("_Estimator", bound="BaseNonholonomicGP")

# Working memory of one block of query points in predict (mean and std).
BLOCK_BYTES = 64 * 2**20


def default_kernel():
    return ConstantKernel(1.0) * RBF(1.0)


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
        return all_or_nothing(self, self._fit, X, y)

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
            "_fit_settings": fit_settings(self),
            "_added_since_optimised": 0,  # partial_fit's count starts again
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
        check_n_targets(self.n_targets, Y.shape[1])
        alpha = np.asarray(self.alpha, dtype=np.float64)
        check_alpha_shape(alpha.shape, n_samples)
        check_alpha_values(alpha)
        check_target_peak(self, np.max(np.abs(Y), initial=0.0))
        X_train = np.copy(X) if self.copy_X_train else X
        data = TrainingData(
            X_train,
            Y,
            evaluate_prior_mean(self.prior_mean, X_train, Y.shape[1]),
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

    # Whether normalize_y=True brings targets of any magnitude to unit scale before use.
    _normalize_y_rescales = False

    def _normalises_any_scale(self):
        """Whether targets of any magnitude are brought to unit scale before use."""
        return self._normalize_y_rescales and self.normalize_y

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
            with joint_covariance("predict(return_cov=True)", mean.shape, posterior.independent):
                cov = _covariance_layout(posterior, query, mean.shape[1])
            return _finite(_single(mean), "mean"), _finite(cov, "covariance")
        outputs = predict_in_blocks(posterior, points, return_std, self._block_size())
        _finite(outputs[0], "mean")
        return (outputs[0], _finite(outputs[1], "std")) if return_std else outputs[0]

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
        They are of the latent field, without the WhiteKernel's noise (as
        ``predict``'s std is). Without a constraint they are drawn as
        scikit-learn draws, target by target, with ``rng.multivariate_normal``:
        for a kernel without a WhiteKernel the same ``random_state`` gives the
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
        check_not_dask(X, "sample_y")
        X = self._validate_X(X)
        posterior = self._posterior_or_prior()
        query = posterior.at(X)
        mean = _finite(posterior.mean(query), "mean")
        with joint_covariance("sample_y", mean.shape, posterior.independent):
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
        _finite(samples, "draws")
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


def _finite(values, what):
    """``values``, or a ValueError where the posterior ``what`` is NaN or inf (a
    result, not a failure to report)."""
    if not np.all(np.isfinite(values)):
        bad = ~np.isfinite(values)
        rows = np.flatnonzero(bad.reshape(len(bad), -1).any(axis=1))
        raise ValueError(
            f"the posterior {what} is NaN or inf at {len(rows)} of {len(bad)} query points "
            f"(first: row {rows[0]}): the kernel, constraint, metric, basis or prior mean "
            "there give values outside float64's range"
        )
    return values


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
