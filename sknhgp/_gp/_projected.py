"""The projected estimators' shell: f = f_p + P (mu + offset) + scale * P g.

What the exact and the sparse estimators share beyond :mod:`._shell`: the
constraint, metric and output covariance, the packed parameters, the
optimisation of a model and the attributes of its result.
"""

from functools import partial
from numbers import Integral
from typing import Any, TypeVar

import numpy as np
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.gaussian_process.kernels import Kernel
from sklearn.utils import check_random_state

from .._core._callables import real_array
from .._core._commit import all_or_nothing
from .._core._parameters import store_parameters
from .._core._sklearn_compat import Interval, StrOptions, _fit_context
from .._core._typing import Array, ArrayLike, Constraint, Field, Optimizer, RandomState
from .._core._warn import warn
from .._linalg._noise import _contains_white, white_noise
from .._linalg._output import (
    OutputPrior,
    check_one_first_kernel,
    is_independent,
    is_pooled,
    is_uncorrelated,
    prior_terms,
)
from ._attributes import (
    _normalisation_attributes,
    _per_output,
    kernel_hyperparameters,
    output_description,
)
from ._constant_gradient import fitted_copy
from ._guards import check_bounds, check_off_distribution, check_signal, factor_error
from ._optimiser import maximise
from ._parameters import Parameters
from ._posterior import ExactPosterior, FieldPosterior
from ._shell import BaseNonholonomicGP, default_kernel
from ._validation import check_kernel, check_unchanged_since_fit

_Projected = TypeVar("_Projected", bound="BaseProjectedGP")
_FAINT = 1e-2  # a list's extra terms start at this fraction of their W from the first's optimum


class BaseProjectedGP(BaseNonholonomicGP):
    """The exact and sparse estimators: f = f_p + P (mu + offset) + scale * P g,
    g ~ GP(0, k I_n), ambient noise. A subclass gives ``_make_model(data, parameters)``,
    its :class:`~._model.Model` (the objective and the posterior at a packed
    vector), and ``_add_samples(X, y)``, the step of :meth:`partial_fit` after
    the first; it may extend ``_make_parameters``.
    """

    _normalize_y_rescales = True

    _parameter_constraints: dict = {
        **BaseNonholonomicGP._parameter_constraints,
        "constraint": [None, callable],
        "metric": [None, callable],
        "output_covariance": [
            StrOptions({"shared", "diagonal", "full", "independent", "pooled"}),
            Interval(Integral, 1, None, closed="left"),
            np.ndarray,
            list,
        ],
        "refit_every": [Interval(Integral, 1, None, closed="left"), None],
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
        refit_every: int | None = None,
    ) -> None:
        store_parameters(self, locals())

    @_fit_context(prefer_skip_nested_validation=True)
    def partial_fit(self: _Projected, X: ArrayLike, y: ArrayLike) -> _Projected:
        """Add samples to the model, updating it rather than refitting.

        The first call (on an unfitted estimator) is :meth:`fit`. Later calls
        add the samples at the current hyperparameters (and inducing inputs),
        at a cost that does not grow with the samples already seen:

        - the exact estimator grows the factor of its reduced Gram matrix by
          a block Cholesky update, O(R^2 b) for b new reduced rows where a
          refit costs O(R^3);
        - the sparse estimator adds the new samples' terms to the sums that
          Titsias' bound and the posterior of the inducing values are made
          of, O(b r M_u^2), and factors the (M_u n) x (M_u n) matrix Sigma
          again, O((M_u n)^3); the old samples are not read. On a model
          fitted on dask arrays the batch (in memory) becomes one more row
          chunk: ``X_train_`` and ``y_train_`` stay dask arrays.

        The result is the model that :meth:`fit` with ``optimizer=None`` and
        the same hyperparameters (for the sparse estimator also
        ``inducing_points=inducing_points_``) gives on all the samples, to
        rounding. With ``refit_every`` the hyperparameters (and, with
        ``optimize_inducing``, the inducing inputs) are re-optimised every so
        many samples, on all of them. With ``normalize_y`` the normalisation
        (offset and scale) is the one of the first fit, kept: later samples
        are centred and scaled as the first batch was.

        The samples are added to the fitted model: between calls ``set_params``
        may change ``alpha`` (the new samples' noise floor) and how refits run
        (``refit_every``, ``optimizer``, ``n_restarts_optimizer``,
        ``random_state``, ``verbose``, ``copy_X_train``, ``optimize_inducing``);
        a change to anything else (the kernel, the constraint, the prior mean,
        ...) raises a ValueError naming it: call :meth:`fit` to start again.

        Like :meth:`fit` the call is all-or-nothing: if it raises (bad input,
        an exception in a callable, a matrix that does not factor) the
        estimator is left exactly as it was.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            New configurations, of the fitted number of features.
        y : array-like of shape (n_samples, n_outputs) or (n_samples,)
            Their observations, of the fitted shape.

        Returns
        -------
        self : object
            The updated estimator.

        Examples
        --------
        >>> import numpy as np
        >>> from sklearn.gaussian_process.kernels import RBF, WhiteKernel
        >>> from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor
        >>> rng = np.random.default_rng(0)
        >>> X = rng.uniform(-2, 2, size=(400, 1))
        >>> y = np.sin(X[:, 0]) + 0.1 * rng.normal(size=400)
        >>> kernel = RBF() + WhiteKernel(1e-2)
        >>> gp = NonholonomicGPRegressor(kernel, optimizer=None)
        >>> gp = gp.partial_fit(X[:30], y[:30]).partial_fit(X[30:40], y[30:40])
        >>> refit = NonholonomicGPRegressor(kernel, optimizer=None).fit(X[:40], y[:40])
        >>> bool(np.allclose(gp.predict(X), refit.predict(X), rtol=1e-10, atol=0))
        True
        >>> params = dict(kernel=kernel, n_inducing=20, optimizer=None)
        >>> sparse = SparseNonholonomicGPRegressor(**params, random_state=0)
        >>> sparse = sparse.partial_fit(X[:300], y[:300]).partial_fit(X[300:], y[300:])
        >>> refit = SparseNonholonomicGPRegressor(
        ...     **params, inducing_points=sparse.inducing_points_).fit(X, y)
        >>> bool(np.allclose(sparse.predict(X), refit.predict(X), rtol=1e-10, atol=0))
        True
        """
        if "_posterior" not in self.__dict__:
            return all_or_nothing(self, self._fit, X, y)
        self._validate_params()  # scikit-learn's fit context checks them in a first call only
        check_unchanged_since_fit(self)
        self._add_samples(X, y)
        return self

    def _reads_X_as_numbers(self):
        return self.constraint is not None

    def _make_parameters(self, data, kernel, constraint, metric):
        prior = OutputPrior.initial(self.output_covariance, kernel, data.n_outputs)
        parameters = Parameters(prior, constraint, metric)
        if self.optimizer is not None:  # L-BFGS-B would start from the bound instead
            start = parameters.vector()[parameters.n_kernel :]
            for (role, name, (low, high)), value in zip(parameters.constants, start):
                if not low <= value <= high:
                    raise ValueError(
                        f"{role}.{name} = {float(value)!r} is outside {name}_bounds ({low!r}, "
                        f"{high!r}): start it within its bounds, or widen them."
                    )
        return parameters

    def _initial_objects(self):
        """Fresh copies of the kernel, constraint and metric to fit."""
        check_one_first_kernel(self.output_covariance, self.kernel)
        kernel = default_kernel() if self.kernel is None else clone(self.kernel)
        check_kernel(kernel, optimised=self.optimizer is not None)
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
        _check_explainable(model, _contains_white(parameters.kernel))
        vector = parameters.vector()
        optimises = self.optimizer is not None and vector.size > 0
        vector, inference = self._optimise(model, parameters, vector, optimises)
        unpacked = inference.unpacked
        if optimises:
            check_bounds(unpacked.prior, parameters, vector)
            check_signal(
                parameters.prior,
                unpacked.prior,
                model.data.X,
                self.prior_mean is not None,
                model.data.mean_noise_floor,
                constrained=unpacked.constraint is not None,
            )
        attributes = inference.attributes
        if one_dimensional and np.ndim(attributes.get("alpha_")) == 2:  # scikit-learn's (n,)
            attributes["alpha_"] = attributes["alpha_"][:, 0]
        check_off_distribution(*inference.off_distribution, _contains_white(unpacked.kernel))
        posterior = FieldPosterior(
            inference.latent,
            unpacked.constraint,
            unpacked.metric,
            fitted_copy(self.prior_mean),
            data.n_outputs,
            one_dimensional,
            data.offset,
            data.scale,
            uncorrelated=is_uncorrelated(self.output_covariance),
        )
        normalised = one_dimensional and self.normalize_y
        return posterior, _fitted_attributes(model, data, parameters, inference, normalised)

    def _optimise(self, model, parameters, vector, optimises):
        """The optimum from ``vector`` and the inference there, a failed factorisation explained."""
        try:
            if optimises:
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
                        # a refit (partial_fit's) starts from the fitted optimum alone
                        extra_starts=[]
                        if model.warm
                        else self._extra_starts(model, parameters, rng),
                        fallback_starts=None
                        if model.warm
                        else partial(self._fallback_starts, model, parameters, rng),
                    )
            return vector, model.infer(vector)
        except np.linalg.LinAlgError as exc:
            raise np.linalg.LinAlgError(
                factor_error(self, parameters.unpack(vector).kernel, model.data)
            ) from exc

    def _fallback_starts(self, model, parameters, rng, best):
        """Starts run after the others, given their ``best`` vector, to rescue a
        run that ended poorly (see :func:`~._optimiser.maximise`): none here."""
        return []

    def _extra_starts(self, model, parameters, rng):
        """Starts beside the given hyperparameters, as (vector, what it is), from
        the optimum of a smaller model the sum of kernels contains: for
        ``"independent"`` the shared model (one kernel, W = I, fitted from the
        given one) in each of the n copies of the kernel; for ``"pooled"`` and
        a list of terms the first term alone, every other term faint (its W at
        ``_FAINT`` of its start; ``"pooled"``'s own terms copies of the first
        term's kernel there). The run from the given terms can end far below
        that optimum (the control-affine kernel's many constants, or the noise,
        lead there); the run from it cannot, and the better of the two is kept."""
        spec, prior = self.output_covariance, parameters.prior
        n = prior.covariances[0].n
        if is_independent(spec):
            alone, what = OutputPrior.initial("shared", parameters.kernel, n), "the shared model"

            def grown(fitted):  # every copy of the kernel at the shared optimum, w_a = 1
                return OutputPrior.initial(spec, fitted.kernel, n)

        elif len(prior.kernels) > 1 and all(
            c.faint(_FAINT) is not None for c in prior.covariances[1:]
        ):
            alone = OutputPrior(prior.kernels[:1], prior.covariances[:1], prior.values[:1])
            what = "the first term alone"

            def grown(fitted):
                kernels = [fitted.kernel, *prior.kernels[1:]]
                if is_pooled(spec):  # its own terms: copies of the shared term's kernel
                    kernels = OutputPrior.initial(spec, fitted.kernel, n).kernels
                faint = [c.faint(_FAINT) for c in prior.covariances[1:]]
                return OutputPrior(kernels, prior.covariances, [fitted.values[0], *faint])

        else:
            return []
        one = Parameters(
            alone,
            parameters.constraint,
            parameters.metric,
            parameters.inducing,
            parameters.inducing_bounds,
        )
        if one.vector().size == 0:  # a fixed kernel: that model is the given start
            return []
        optimum = maximise(
            model.with_parameters(one).objective,
            one,
            self.optimizer,
            0,
            rng,
            self.verbose,
            f"{type(self).__name__}, {what}",
        )
        # the learned constants (and inducing inputs) where that model left them
        start = grown(one.unpack(optimum).prior).vector()
        start = np.concatenate([start, optimum[one.n_kernel :]])
        return [(start, f"from the optimum of {what}")]

    def _prior(self):
        self._validate_params()  # as a fit would: the unfitted estimator predicts with them
        check_one_first_kernel(self.output_covariance, self.kernel)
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
            check=partial(OutputPrior.initial, self.output_covariance, kernel),
            uncorrelated=is_uncorrelated(self.output_covariance),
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
            Log-hyperparameters of the kernel (of every term's kernel: with
            one term, scikit-learn's ``kernel_.theta``), optionally followed
            by the parameters of each learned output covariance (as in
            ``output_covariance``) and then by the other parameters the fit
            optimises: the learned constants of the
            constraint and metric (in the order of ``constraint_params_``) or,
            for the sparse estimator with ``optimize_inducing``, the inducing
            inputs, raveled; left out, they keep their fitted values. ``None``
            returns ``log_marginal_likelihood_value_``.
        eval_gradient : bool, default=False
            Also return the gradient with respect to theta (needs theta).
        clone_kernel : bool, default=True
            False also sets ``kernel_.theta`` to theta's kernel part, as
            scikit-learn does (with several terms, every ``kernels_[r].theta``
            to its part). The fitted posterior is not recomputed, and
            it keeps its own kernel: ``predict`` and sample paths do not change
            (scikit-learn's would mix the new kernel with the old weights).

        Returns
        -------
        log_likelihood : numpy.float64
            The log marginal likelihood (``-inf`` where the Gram matrix cannot
            be factored, or the value overflows to NaN).
        log_likelihood_gradient : ndarray of the shape of theta
            Its gradient; only returned when ``eval_gradient`` is True.
        """
        if theta is None:
            if eval_gradient:
                raise ValueError("Gradient can only be evaluated for theta!=None")
            return self.log_marginal_likelihood_value_
        if "_packing" not in self.__dict__:  # the unfitted estimator predicts, it has no data
            raise NotFittedError(
                f"This {type(self).__name__} is not fitted: the likelihood needs training data."
            )
        theta = np.asarray(real_array(theta, "theta must be", ValueError))
        if not np.all(np.isfinite(theta)):
            raise ValueError(f"theta must be finite log-hyperparameters; got {theta}")
        full = self._packing.complete(theta)
        size = theta.size
        if not clone_kernel:  # every term's kernel (kernel_ is the first), in theta's order
            start = 0
            for kernel in self.kernels_:
                kernel.theta = full[start : start + kernel.theta.size]
                start += kernel.theta.size
        try:
            with np.errstate(all="ignore"):  # an overflow is -inf below, not a warning
                value = self._model.objective(full, eval_gradient)
        except np.linalg.LinAlgError:
            value = (np.nan, np.zeros(0)) if eval_gradient else np.nan
        lml, gradient = value if eval_gradient else (value, np.zeros(0))
        if np.isnan(lml):  # not factored, or overflowed: undefined
            lml, gradient = -np.inf, np.zeros(size)
        return (np.float64(lml), gradient[:size]) if eval_gradient else np.float64(lml)


def _check_explainable(model, has_white):
    """Warns of a constraint that leaves nothing to learn, and refuses data whose
    part off D_q only noise explains when there is no noise to explain it."""
    if model.constrained_to_zero():  # exact, but rarely what was meant
        warn(
            "constraint(X) leaves no admissible direction at any training sample (A(q) has "
            "rank n, D_q = {0}) and has no b: it fixes f = 0 there, and the model "
            "explains all of y as noise. Check that A has shape (n_samples, "
            "n_constraints, n_outputs) with one row per constraint."
        )
    bad, total = (0, 0) if has_white else model.n_unexplained()
    if bad:
        raise ValueError(
            f"{bad} of {total} samples have a part of y outside "
            "D_q, which only noise can explain, but alpha=0 and the kernel has no "
            "WhiteKernel: raise 'alpha' or add a WhiteKernel to the kernel."
        )


def _fitted_attributes(model, data, parameters, inference, normalised):
    """The fitted estimator's attributes, in the units of the data, from the inference."""
    unpacked = inference.unpacked
    constants = _fitted_constants(parameters, unpacked)
    noise = _per_output(white_noise(unpacked.kernel)[0] * data.scale**2)
    W = np.array(unpacked.prior.matrices())
    # the posterior keeps the kernels it was computed with: kernel_ is the user's to
    # change (log_marginal_likelihood(clone_kernel=False) sets its theta)
    kernels = [clone(kernel) for kernel in unpacked.prior.kernels]
    return {
        "kernel_": kernels[0],
        "kernels_": kernels,
        "output_covariance_": W[0] if len(W) == 1 else W,
        "constraint_": unpacked.constraint,
        "metric_": unpacked.metric,
        "constraint_params_": constants,
        "noise_variance_": noise,
        **_normalisation_attributes(data, normalised),
        "hyperparameters_": _hyperparameters(unpacked, data, noise, constants),
        "log_marginal_likelihood_value_": np.float64(inference.log_likelihood),
        "_model": model,
        "_packing": Parameters(
            unpacked.prior,
            unpacked.constraint,
            unpacked.metric,
            unpacked.inducing,
            parameters.inducing_bounds,
        ),
        **inference.attributes,
    }


def _fitted_constants(parameters, unpacked):
    """The learned constants of the fitted constraint and metric, named ``role__name``."""
    owners = {"constraint": unpacked.constraint, "metric": unpacked.metric}
    return {
        f"{role}__{name}": float(getattr(owners[role], name))
        for role, name, _ in parameters.constants
    }


def _hyperparameters(unpacked, data, noise, constants):
    """``hyperparameters_``: every fitted hyperparameter by one flat name, for reading."""
    return {
        **kernel_hyperparameters(unpacked.kernel),
        **{
            f"term_{r}__{name}": value
            for r, kernel in enumerate(unpacked.prior.kernels[1:], 1)
            for name, value in kernel_hyperparameters(kernel).items()
        },
        **({} if unpacked.prior.shared else output_description(unpacked.prior, data.scale, data.X)),
        "noise_variance": noise,
        "target_scale": _per_output(data.scale),
        **constants,
    }
