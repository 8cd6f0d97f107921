"""NonholonomicGPRegressor: GP regression with the nonholonomic kernel."""

import warnings
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np
import scipy.optimize
from sklearn.base import (
    BaseEstimator,
    MultiOutputMixin,
    RegressorMixin,
    _fit_context,
    clone,
)
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process.kernels import RBF, Kernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.utils import check_random_state, gen_batches
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import validate_data

from ._basis import DistributionBasis
from ._callables import _call, evaluate_constraint, evaluate_metric, evaluate_prior_mean
from ._constants import (
    constant_gradient,
    fitted_copy,
    free_constants,
    geometry_derivatives,
)
from ._likelihood import fit_reduced
from ._noise import _contains_white, signal_diag, signal_kernel, white_noise

# Working memory of one block of query points in predict (mean and std).
_BLOCK_BYTES = 64 * 2**20

_FACTOR_ERROR = (
    "The reduced Gram matrix of kernel {kernel} is not positive definite, or an "
    "off-distribution residual has no noise to explain it. Raise the 'alpha' "
    "parameter of NonholonomicGPRegressor or add a WhiteKernel to the kernel "
    "(e.g. C * RBF + WhiteKernel) so that the observation noise is learned."
)


def _default_kernel():
    return C(1.0) * RBF(1.0)


@dataclass
class _Training:
    """The training data in the frames of one constraint and metric (normalised units)."""

    basis: DistributionBasis
    targets: np.ndarray  # reduced targets z, (M,)
    off_energy: np.ndarray  # ||(I - U U^T) r_i||^2, (N,)
    residual: np.ndarray  # r = (y - f_p) / scale - P mean, ambient (N, n)
    mean: np.ndarray  # (mu + y_mean) / scale, unprojected (N, n)
    values: tuple  # A, b, M at the training points


class NonholonomicGPRegressor(MultiOutputMixin, RegressorMixin, BaseEstimator):
    r"""Gaussian process regression of vector fields that obey A(q) f(q) = 0.

    The prior is the nonholonomic kernel
    :math:`K_{NH}(q, q') = P(q)\, k(q, q')\, P(q')`, with the scalar kernel
    :math:`k` given by ``kernel`` and :math:`P(q) = I - A(q)^+ A(q)` the
    orthogonal projector onto the constraint distribution
    :math:`D_q = \ker A(q)`. Every function of its RKHS, hence the posterior
    mean, every posterior sample and the posterior covariance, is admissible:
    :math:`A(q) f(q) = 0` for every q, to rounding.

    Observations are :math:`y_i = f(q_i) + \eta_i`,
    :math:`\eta_i \sim N(0, \sigma^2 I_n)` in the ambient space. The part of
    :math:`y_i` outside :math:`D_{q_i}` is pure noise and enters the likelihood,
    so :math:`\sigma^2` is learned from it too.

    Inference is done in reduced coordinates: with an orthonormal basis
    :math:`U(q)` of :math:`D_q` (``n x m``), the Gram matrix has blocks
    :math:`k(q_i, q_j) U_i^T U_j` and size ``(N m) x (N m)``, never
    ``(N n) x (N n)``. Where every point shares one basis (``constraint=None``,
    or A constant in q) it is the Kronecker product ``K (x) I_m`` and a single
    ``N x N`` Cholesky serves all outputs.

    Parameters
    ----------
    kernel : sklearn.gaussian_process.kernels.Kernel, default=None
        The scalar kernel k. ``None`` means ``ConstantKernel(1.0) * RBF(1.0)``.
        Its hyperparameters are optimised during fit unless ``optimizer=None``.
        A ``WhiteKernel`` term (``C * RBF + WhiteKernel``) is read as the
        variance :math:`\sigma^2` of the ambient observation noise: it is added
        to every observed coordinate, not projected, and it is not part of the
        latent field whose std, covariance and samples ``predict`` and
        ``sample_y`` return.
    constraint : callable, default=None
        ``constraint(X) -> A`` of shape (n_samples, n_constraints, n_outputs),
        evaluated on the validated array X this estimator receives (after any
        transformer in a pipeline). ``None`` means unconstrained: the standard
        vector-valued GP with kernel ``k(q, q') I``. A need not have full row
        rank and its rank may change with q: the rank of each A(q) is that of
        an SVD with tolerance ``max(k, n) * eps * s_max`` (as
        :func:`numpy.linalg.matrix_rank`). For affine constraints
        A(q) f(q) = b(q) (acceleration-level constraints, for instance) return
        the pair ``(A, b)``, b of shape (n_samples, n_constraints): the model is
        then f = A^+ b + P g, a particular solution plus the projected GP, and
        the mean and every sample satisfy A f = b (least squares where b is not
        in the range of A). Use a module-level function, a
        :func:`functools.partial` or an instance of a callable class so that
        the estimator survives ``clone``, ``pickle`` and ``joblib``. An
        instance of a :class:`~sknhgp.constraints.Parametric` subclass has
        constants (a wheel radius) that are learned with the kernel's
        hyperparameters, on a fitted copy ``constraint_``.
    metric : callable, default=None
        ``metric(X) -> M`` of shape (n_samples, n_outputs, n_outputs),
        symmetric positive definite: a mass matrix, for Gauss' principle of
        least constraint. The projector is then the M-orthogonal
        :math:`P_M = I - M^{-1} A^T (A M^{-1} A^T)^+ A`, so that the model
        is f = f_p + P_M g, the constrained accelerations of free
        accelerations g; its range is still D_q and inference still runs in
        the reduced coordinates (with Gram blocks
        :math:`k\, C_i C_j^T`, :math:`C = (U^T M U)^{-1} U^T M`). The
        particular solution of affine constraints becomes
        :math:`M^{-1} A^T (A M^{-1} A^T)^+ b`. Only the direction of M matters,
        not its scale. ``None`` is the Euclidean projector. Ignored without a
        constraint. A :class:`~sknhgp.constraints.Parametric` metric has its
        constants (an inertia ratio) learned, as the constraint's.
    prior_mean : callable, default=None
        ``prior_mean(X) -> mu`` of shape (n_samples, n_outputs): a nominal model
        whose residual the GP learns. The prior mean of f is its projection
        :math:`P(q) \mu(q)`, so predictions stay admissible even where the
        nominal model is not.
    alpha : float or ndarray of shape (n_samples,), default=1e-10
        Variance added to the ambient noise of every training observation, as
        in :class:`~sklearn.gaussian_process.GaussianProcessRegressor`; it also
        keeps the Gram matrix positive definite.
    optimizer : "fmin_l_bfgs_b", callable or None, default="fmin_l_bfgs_b"
        Maximises the log marginal likelihood over the kernel's
        log-hyperparameters (and the learned constants of a
        :class:`~sknhgp.constraints.Parametric` constraint or metric) with its
        analytic gradient. A callable is called
        as ``optimizer(obj_func, initial_theta, bounds=bounds)`` and returns
        ``(theta_opt, func_min)``; ``obj_func(theta, eval_gradient=True)``
        returns the negative log marginal likelihood and its gradient.
        ``None`` keeps the given hyperparameters.
    n_restarts_optimizer : int, default=0
        Further optimiser runs from log-uniform draws inside the bounds.
    normalize_y : bool, default=False
        Centre and scale the targets in a way that commutes with the
        constraint: the per-output mean of the residual ``y - P mu`` joins the
        prior mean (and is projected with it), and a single scale, the RMS of
        the centred residual over all outputs, divides every output. A
        per-output scale would rotate D_q and break A f = 0. For 1-D y this is
        scikit-learn's normalisation.
    copy_X_train : bool, default=True
        Store a copy of the training data rather than a reference.
    random_state : int, RandomState instance or None, default=None
        Draws the optimiser's restart points.

    Attributes
    ----------
    kernel_ : Kernel
        The scalar kernel with the fitted hyperparameters.
    log_marginal_likelihood_value_ : float
        Log marginal likelihood of ``kernel_.theta`` and the learned
        constants (of the normalised targets when ``normalize_y=True``).
    constraint_, metric_ : callable or None
        The constraint and metric of the fitted model: copies holding the
        learned constants where they are
        :class:`~sknhgp.constraints.Parametric`, else the given ones.
    constraint_params_ : dict
        The constants with bounds (not ``"fixed"``), keyed as nested
        parameters (``{"constraint__radius": 1.02, "metric__ratio": 2.9}``):
        learned, or as given when ``optimizer=None``; empty when there are
        none. With ``normalize_y`` the normalisation is computed
        at their initial values and held fixed while they are learned.
    noise_variance_ : float
        :math:`\sigma^2` of the ``WhiteKernel`` terms of ``kernel_``, in the
        units of y (0 without a WhiteKernel; ``alpha`` comes on top).
    X_train_ : ndarray of shape (n_samples, n_features)
        Training inputs.
    y_train_ : ndarray of shape (n_samples,) or (n_samples, n_outputs)
        Training targets, as given.
    n_outputs_ : int
        Dimension n of the vector field.
    L_ : ndarray
        Lower Cholesky factor of the reduced Gram matrix (``(N m) x (N m)``),
        or of the ``N x N`` matrix K + noise when the Gram matrix is
        ``K (x) I_m``.
    alpha_ : ndarray of shape (n_reduced,)
        Dual weights of the reduced targets, sample-major.
    n_features_in_ : int
        Number of features seen during fit.
    feature_names_in_ : ndarray of shape (`n_features_in_`,)
        Names of features seen during fit, when X has string column names.

    See Also
    --------
    sklearn.gaussian_process.GaussianProcessRegressor : the unconstrained GP.

    Examples
    --------
    A unicycle moves only along its heading phi: A(q) = [sin phi, -cos phi, 0].

    >>> import numpy as np
    >>> from sklearn.gaussian_process.kernels import RBF, WhiteKernel
    >>> from sknhgp import NonholonomicGPRegressor
    >>> def no_side_slip(X):
    ...     phi = X[:, 2]
    ...     return np.stack([np.sin(phi), -np.cos(phi), 0 * phi], axis=1)[:, None, :]
    >>> rng = np.random.default_rng(0)
    >>> X = rng.uniform(-2, 2, size=(30, 3))
    >>> y = np.stack([np.cos(X[:, 2]), np.sin(X[:, 2]), 0.3 * X[:, 0]], axis=1)
    >>> y += 0.01 * rng.normal(size=y.shape)
    >>> kernel = 1.0 * RBF([1.0, 1.0, 1.0]) + WhiteKernel(1e-3)
    >>> gp = NonholonomicGPRegressor(kernel, constraint=no_side_slip).fit(X, y)
    >>> bool(0.5 < gp.noise_variance_ / 0.01**2 < 2)  # sigma^2 learned from the noise
    True
    >>> mean, std = gp.predict(X[:5], return_std=True)
    >>> mean.shape, std.shape
    ((5, 3), (5, 3))
    >>> violation = np.einsum("ikj,ij->ik", no_side_slip(X[:5]), mean)
    >>> bool(np.abs(violation).max() < 1e-12)
    True
    """

    _parameter_constraints: dict = {
        "kernel": [None, Kernel],
        "constraint": [None, callable],
        "metric": [None, callable],
        "prior_mean": [None, callable],
        "alpha": [Interval(Real, 0, None, closed="left"), np.ndarray],
        "optimizer": [StrOptions({"fmin_l_bfgs_b"}), callable, None],
        "n_restarts_optimizer": [Interval(Integral, 0, None, closed="left")],
        "normalize_y": ["boolean"],
        "copy_X_train": ["boolean"],
        "random_state": ["random_state"],
    }

    _learns_constants = True  # approximations whose bound has no constant gradient say False

    def __init__(
        self,
        kernel=None,
        *,
        constraint=None,
        metric=None,
        prior_mean=None,
        alpha=1e-10,
        optimizer="fmin_l_bfgs_b",
        n_restarts_optimizer=0,
        normalize_y=False,
        copy_X_train=True,
        random_state=None,
    ):
        self.kernel = kernel
        self.constraint = constraint
        self.metric = metric
        self.prior_mean = prior_mean
        self.alpha = alpha
        self.optimizer = optimizer
        self.n_restarts_optimizer = n_restarts_optimizer
        self.normalize_y = normalize_y
        self.copy_X_train = copy_X_train
        self.random_state = random_state

    # ------------------------------------------------------------------ geometry
    @staticmethod
    def _geometry(X, n_outputs, constraint, metric):
        """Frames of D_q at the rows of X (and the coupling of P_M), and A, b, M there."""
        if constraint is None:
            return DistributionBasis.unconstrained(X.shape[0], n_outputs), (None, None, None)
        A, b = evaluate_constraint(constraint, X, n_outputs)
        M = None if metric is None else evaluate_metric(metric, X, A.shape[2])
        return DistributionBasis.from_constraint(A, b, M), (A, b, M)

    def _distribution(self, X, n_outputs):
        """The frames of the fitted model's constraint and metric at X."""
        return self._geometry(X, n_outputs, self.constraint_, self.metric_)[0]

    def _mean(self, X, n_outputs, one_dimensional):
        """The nominal model mu(X), unprojected (zeros without prior_mean)."""
        if self.prior_mean is None:
            return np.zeros((X.shape[0], n_outputs))
        return evaluate_prior_mean(self.prior_mean, X, n_outputs, one_dimensional)

    # ----------------------------------------------------------------------- fit
    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X, y):
        """Fit the nonholonomic GP, optimising the kernel's hyperparameters.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Configurations q_i (or any features the constraint understands).
        y : array-like of shape (n_samples, n_outputs) or (n_samples,)
            Observed vectors y_i = f(q_i) + noise; 1-D for a single output.

        Returns
        -------
        self : NonholonomicGPRegressor
            The fitted estimator.
        """
        self.__dict__.pop("log_marginal_likelihood_value_", None)  # a failed refit is not fitted
        self.kernel_ = _default_kernel() if self.kernel is None else clone(self.kernel)
        self._rng = check_random_state(self.random_state)
        X, y = validate_data(
            self, X, y, multi_output=True, y_numeric=True, dtype=np.float64
        )
        one_dimensional = y.ndim == 1
        Y = y.reshape(y.shape[0], -1)
        n_samples, n_outputs = Y.shape
        alpha = np.asarray(self.alpha, dtype=np.float64)
        if alpha.ndim > 1 or (alpha.ndim == 1 and alpha.shape[0] not in (1, n_samples)):
            raise ValueError(
                "alpha must be a scalar or an array with one entry per sample "
                f"({n_samples}); got shape {alpha.shape}"
            )
        if not np.all(np.isfinite(alpha)) or np.any(alpha < 0):
            raise ValueError("alpha must be finite and non-negative")

        self.X_train_ = np.copy(X) if self.copy_X_train else X
        self.y_train_ = np.copy(y) if self.copy_X_train else y
        self.n_outputs_ = n_outputs
        self._one_dimensional = one_dimensional
        self._noise_floor = np.broadcast_to(alpha, (n_samples,))
        self._Y, self._mu = Y, self._mean(X, n_outputs, one_dimensional)
        if self.metric is not None and self.constraint is None:
            warnings.warn("metric is ignored without a constraint: D_q = R^n and P_M = I.")
        self.constraint_ = fitted_copy(self.constraint)
        self.metric_ = None if self.constraint is None else fitted_copy(self.metric)
        self._constants = free_constants(self.constraint_, self.metric_)
        if self._constants and not self._learns_constants:
            raise ValueError(
                f"{type(self).__name__} does not learn constants of the constraint or "
                f"metric ({', '.join(name for _, name, _ in self._constants)}): set their "
                "bounds to 'fixed', or learn them with NonholonomicGPRegressor on a subset."
            )
        self._y_mean, self._y_scale = np.zeros(n_outputs), 1.0
        self._train = self._training()
        if self.normalize_y:  # at the initial constants, then held fixed
            residual = self._train.residual
            self._y_mean = residual.mean(axis=0)
            rms = np.sqrt(np.mean((residual - self._train.basis.project(
                np.broadcast_to(self._y_mean, residual.shape))) ** 2))
            self._y_scale = rms if rms > 10 * np.finfo(float).eps else 1.0
            self._train = self._training()
        unexplained = (self._train.off_energy > 0) & (self._noise_floor <= 0)
        if np.any(unexplained) and not _contains_white(self.kernel_):
            raise ValueError(
                f"{np.count_nonzero(unexplained)} of {n_samples} samples have a part of y "
                "outside D_q, which only noise can explain, but alpha=0 and the kernel has "
                "no WhiteKernel: raise 'alpha' or add a WhiteKernel to the kernel."
            )

        self._prepare_approximation(X)
        if self.optimizer is not None and self._parameters().size > 0:
            self._set_parameters(self._optimize_theta())
            self._train = self._training()
            self.kernel_._check_bounds_params()  # warns of optima at a bound, as sklearn
            self._check_constant_bounds()
        self.constraint_params_ = {
            f"{role}__{name}": float(getattr(getattr(self, f"{role}_"), name))
            for role, name, _ in self._constants
        }
        try:
            reduced = self._fit_reduced(self.kernel_)
        except np.linalg.LinAlgError as exc:
            raise np.linalg.LinAlgError(_FACTOR_ERROR.format(kernel=self.kernel_)) from exc
        self._store_posterior(reduced)
        self.noise_variance_ = white_noise(self.kernel_)[0] * self._y_scale**2
        self.log_marginal_likelihood_value_ = reduced.log_likelihood
        return self

    def _prepare_approximation(self, X):
        """Hook for approximations that choose something from X before fitting."""

    def _store_posterior(self, reduced):
        """Keep what prediction needs from the final factorisation."""
        self._factor = reduced.factor
        self.L_ = reduced.factor.L
        self.alpha_ = reduced.alpha
        # the posterior mean of the unprojected g: g(x) = k(x, support) @ weights
        self._support, self._weights = self.X_train_, self._train.basis.pullback(self.alpha_)

    def _training(self, constraint=None, metric=None):
        """The training targets in the frames of constraint and metric (default: the fitted).

        The model is y = f_p + P (mu + y_mean) + scale * P g + noise, f_p the
        particular solution of A f = b. Only P mu enters it: the
        off-distribution part of mu must not shift or scale y.
        """
        if constraint is None and metric is None:
            constraint, metric = self.constraint_, self.metric_
        basis, values = self._geometry(self.X_train_, self.n_outputs_, constraint, metric)
        mean = (self._mu + self._y_mean) / self._y_scale
        residual = (self._Y - basis.particular) / self._y_scale - basis.project(mean)
        return _Training(
            basis, basis.reduce(residual), basis.off_distribution_energy(residual),
            residual, mean, values,
        )

    def _fit_reduced(self, kernel, eval_gradient=False, training=None):
        """Factor the reduced Gram matrix of the training data at kernel.theta."""
        training = self._train if training is None else training
        noise_var, noise_grad = white_noise(kernel)
        K, K_gradient = signal_kernel(kernel, self.X_train_, eval_gradient)
        return fit_reduced(
            training.basis,
            K,
            noise_var + self._noise_floor,
            training.targets,
            training.off_energy,
            K_gradient,
            noise_grad,
        )

    # -------------------------------------------------- hyperparameters and constants
    def _parameters(self):
        """Kernel log-hyperparameters followed by the learned constants."""
        constants = [getattr(getattr(self, f"{role}_"), name) for role, name, _ in self._constants]
        return np.concatenate([self.kernel_.theta, np.asarray(constants, dtype=float)])

    def _bounds(self):
        constants = np.array([bounds for _, _, bounds in self._constants]).reshape(-1, 2)
        return np.vstack([np.reshape(self.kernel_.bounds, (-1, 2)), constants])

    def _check_constant_bounds(self):
        """Warn of learned constants at a bound, as sklearn does for hyperparameters."""
        for (role, name, (low, high)), value in zip(
            self._constants, self._parameters()[self.kernel_.n_dims :]
        ):
            if min(value - low, high - value) <= 1e-5 * max(high - low, abs(value)):
                warnings.warn(
                    f"The learned value {value:.6g} of {role}__{name} is at a bound of "
                    f"{name}_bounds = ({low:g}, {high:g}): widen them and fit again, or the "
                    "likelihood does not determine it.",
                    ConvergenceWarning,
                    stacklevel=3,
                )

    def _set_parameters(self, parameters):
        """Set what the optimiser found: kernel_.theta, then the learned constants."""
        self.kernel_.theta = parameters[: self.kernel_.n_dims]
        self._set_constants(parameters[self.kernel_.n_dims :], self.constraint_, self.metric_)

    def _random_start(self, bounds):
        """A restart of the optimiser: log-uniform hyperparameters, uniform constants."""
        return self._rng.uniform(bounds[:, 0], bounds[:, 1])

    def _set_constants(self, values, constraint, metric):
        """Set the learned constants, in the order of ``_constants``."""
        owners = {"constraint": constraint, "metric": metric}
        for (role, name, _), value in zip(self._constants, values):
            owners[role].set_params(**{name: float(value)})

    def _constant_gradient(self, kernel, reduced, training, constraint, metric):
        """d log marginal likelihood / d constants (see _constants)."""
        basis = training.basis
        A, b, M = training.values
        derivatives = [
            (dP, df / self._y_scale)
            for dP, df in geometry_derivatives(
                self._constants, constraint, metric, self.X_train_, A, b, M, basis
            )
        ]
        inverse = reduced.inverse
        if basis.kronecker:  # G^-1 = (K + S)^-1 (x) I_m
            inverse = np.kron(inverse, np.eye(basis.uniform_dim))
        noise = white_noise(kernel)[0] + self._noise_floor
        return constant_gradient(
            basis, reduced.kernel_matrix, reduced.alpha, inverse, training.residual,
            training.mean, noise, derivatives,
        )

    def _optimize_theta(self):
        def obj_func(theta, eval_gradient=True):
            if eval_gradient:
                lml, grad = self.log_marginal_likelihood(
                    theta, eval_gradient=True, clone_kernel=False
                )
                return -lml, -grad
            return -self.log_marginal_likelihood(theta, clone_kernel=False)

        bounds = self._bounds()
        starts = [self._parameters()]
        if self.n_restarts_optimizer > 0:
            if not np.isfinite(bounds).all():
                raise ValueError(
                    "Multiple optimizer restarts (n_restarts_optimizer>0) "
                    "requires that all bounds are finite."
                )
            starts += [self._random_start(bounds) for _ in range(self.n_restarts_optimizer)]
        optima = [self._constrained_optimization(obj_func, t, bounds) for t in starts]
        theta, _ = min(optima, key=lambda optimum: optimum[1])
        return theta

    def _constrained_optimization(self, obj_func, initial_theta, bounds):
        if callable(self.optimizer):
            return self.optimizer(obj_func, initial_theta, bounds=bounds)
        result = scipy.optimize.minimize(
            obj_func, initial_theta, method="L-BFGS-B", jac=True, bounds=bounds
        )
        if not result.success:
            warnings.warn(
                f"L-BFGS-B did not converge while fitting the kernel "
                f"hyperparameters: {result.message}",
                ConvergenceWarning,
                stacklevel=4,
            )
        return result.x, result.fun

    def log_marginal_likelihood(self, theta=None, eval_gradient=False, clone_kernel=True):
        """Log marginal likelihood of the training data at kernel hyperparameters theta.

        It is the exact likelihood of the ambient observations under
        ``K_NH + sigma^2 I``: the reduced coordinates' Gaussian plus the
        off-distribution residual, which is pure noise.

        Parameters
        ----------
        theta : array-like of shape (n_kernel_params,) or (n_kernel_params + n_constants,), default=None
            Log-hyperparameters of the kernel, optionally followed by values of
            the learned constants of the constraint and metric (in the order
            of ``constraint_params_``; else they keep their fitted values).
            ``None`` returns ``log_marginal_likelihood_value_``.
        eval_gradient : bool, default=False
            Also return the gradient with respect to theta (needs theta).
        clone_kernel : bool, default=True
            Evaluate on a copy of ``kernel_`` (and of ``constraint_`` and
            ``metric_``); False sets ``kernel_.theta`` (and the constants).

        Returns
        -------
        log_likelihood : float
            The log marginal likelihood (``-inf`` where the Gram matrix cannot
            be factored).
        log_likelihood_gradient : ndarray of the shape of theta
            Its gradient; only returned when ``eval_gradient`` is True.
        """
        if theta is None:
            if eval_gradient:
                raise ValueError("Gradient can only be evaluated for theta!=None")
            return self.log_marginal_likelihood_value_
        theta = np.asarray(theta, dtype=np.float64)
        n_theta, n_constants = self.kernel_.n_dims, len(self._constants)
        if theta.shape not in ((n_theta,), (n_theta + n_constants,)):
            raise ValueError(
                f"theta must have {n_theta} kernel hyperparameters"
                + (f", optionally followed by {n_constants} constants" if n_constants else "")
                + f"; got shape {theta.shape}"
            )
        with_constants = theta.shape[0] > n_theta
        kernel, constraint, metric = self.kernel_, self.constraint_, self.metric_
        if clone_kernel:
            kernel = kernel.clone_with_theta(theta[:n_theta])
            if with_constants:
                constraint, metric = fitted_copy(constraint), fitted_copy(metric)
        else:
            kernel.theta = theta[:n_theta]
        training = self._train
        try:
            if with_constants:
                self._set_constants(theta[n_theta:], constraint, metric)
                training = self._training(constraint, metric)
            reduced = self._fit_reduced(kernel, eval_gradient, training)
        except np.linalg.LinAlgError:
            return (-np.inf, np.zeros_like(theta)) if eval_gradient else -np.inf
        if not eval_gradient:
            return reduced.log_likelihood
        gradient = reduced.gradient
        if with_constants:
            gradient = np.concatenate([
                gradient, self._constant_gradient(kernel, reduced, training, constraint, metric)
            ])
        return reduced.log_likelihood, gradient

    # ------------------------------------------------------------------- predict
    def _model(self, X, validate=True):
        """Validated X and what predicting there needs: kernel, frames, mean of f."""
        if validate:
            X = validate_data(self, X, reset=False, dtype=np.float64)
        fitted = self._is_fitted()
        if fitted:
            kernel, n_outputs, one_dim = self.kernel_, self.n_outputs_, self._one_dimensional
            basis = self._distribution(X, n_outputs)
        else:  # the prior: the output dimension comes from the constraint or prior mean
            kernel = _default_kernel() if self.kernel is None else self.kernel
            if self.constraint is not None:
                basis = self._geometry(X, None, self.constraint, self.metric)[0]
                n_outputs, one_dim = basis.n_outputs, False
            else:
                shape = (X.shape[0],) if self.prior_mean is None else (
                    _call(self.prior_mean, "prior_mean", X).shape
                )
                n_outputs, one_dim = (1, True) if len(shape) == 1 else (shape[1], False)
                basis = DistributionBasis.unconstrained(X.shape[0], n_outputs)
        mean = self._mean(X, n_outputs, one_dim)
        if fitted:
            mean = mean + self._y_mean
        mean = basis.particular + basis.project(mean)
        if fitted:
            g = kernel(X, self._support) @ self._weights
            mean += self._y_scale * basis.project(g)
        return X, kernel, basis, mean, one_dim

    def _is_fitted(self):
        return hasattr(self, "log_marginal_likelihood_value_")

    def _kronecker_with_training(self, basis):
        """True when test and training points share one frame: K (x) P structure."""
        if not self._is_fitted():
            return basis.kronecker
        train = self._train.basis
        return (
            train.kronecker
            and basis.kronecker
            and np.array_equal(basis.rotation[0], train.rotation[0])
        )

    def _explained(self, kernel, X, basis, kron):
        """V = L^{-1} Cov(z, h(X)): what the data explain of the test coordinates.

        Scalar form (N, n_test) when ``kron``, else (M, M_test).
        """
        if not self._is_fitted():
            return np.zeros((0, X.shape[0] if kron else basis.n_reduced))
        cross = kernel(X, self.X_train_)
        if kron:
            return self._factor.whiten(cross.T)
        return self._factor.whiten(basis.gram(cross, self._train.basis).T)

    def _latent_covariance(self, kernel, X, basis):
        """Posterior covariance of the reduced coordinates h = U(x)^T f(x).

        Returns (cov, m): Cov(h) = cov (x) I_m with cov of shape (n_test, n_test)
        when m is not None, else cov of shape (M_test, M_test). Normalised units.
        """
        kron = self._kronecker_with_training(basis)
        K = signal_kernel(kernel, X)[0]
        V = self._explained(kernel, X, basis, kron)
        prior = K if kron else basis.gram(K)
        return prior - V.T @ V, (basis.uniform_dim if kron else None)

    def _latent_variance(self, kernel, X, basis):
        """Posterior variance of every output of f at every point, normalised units."""
        kron = self._kronecker_with_training(basis)
        k_diag = signal_diag(kernel, X)
        V = self._explained(kernel, X, basis, kron)
        diag_P = basis.projector_diagonal()
        if kron:
            return (k_diag - np.sum(V**2, axis=0))[:, None] * diag_P
        # lift(V^T): the rows of Cov(f(x), z) L^-T
        return k_diag[:, None] * diag_P - basis.lift_energy(V.T)

    def predict(self, X, return_std=False, return_cov=False):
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
            Posterior mean, admissible: A(x) y_mean(x) = 0.
        y_std : ndarray of the shape of y_mean
            Only with ``return_std``.
        y_cov : ndarray of shape (n_samples * n_outputs, n_samples * n_outputs)
            Only with ``return_cov``. Sample-major: entry
            ``[i * n_outputs + a, j * n_outputs + b]`` is
            Cov(f_a(x_i), f_b(x_j)), so ``y_cov.reshape(n, d, n, d)`` indexes
            (point, output, point, output). Shape (n_samples, n_samples) for
            1-D targets. A(x_i) annihilates it from both sides.
        """
        if return_std and return_cov:
            raise RuntimeError("At most one of return_std or return_cov can be requested.")
        if return_cov:
            X, kernel, basis, mean, one_dim = self._model(X)
            cov, m = self._latent_covariance(kernel, X, basis)
            if m is not None:
                U = basis.columns[:m].T
                cov = np.kron(cov, U @ U.T)
            else:
                rows = basis.lift(cov).reshape(basis.n_points * basis.n_outputs, basis.n_reduced)
                cov = basis.lift(rows.T).reshape(rows.shape[0], rows.shape[0])
            scale2 = self._y_scale**2 if self._is_fitted() else 1.0
            return (mean[:, 0] if one_dim else mean), cov * scale2
        X = validate_data(self, X, reset=False, dtype=np.float64)
        outputs = None
        for rows in gen_batches(X.shape[0], self._block_size()):
            block = self._predict_block(X[rows], return_std)
            block = block if return_std else (block,)
            if outputs is None:
                outputs = [np.empty((X.shape[0],) + b.shape[1:]) for b in block]
            for out, b in zip(outputs, block):
                out[rows] = b
        return tuple(outputs) if return_std else outputs[0]

    def _block_size(self):
        """Test points per block, so that a block's temporaries stay near _BLOCK_BYTES.

        The largest is the (points, n, M) matrix of explained covariances of the
        std; the kernel row k(x, X_train) and the frames are smaller.
        """
        if not self._is_fitted():
            return 4096
        per_point = 8 * self.n_outputs_ * max(self.alpha_.shape[0], self.X_train_.shape[0])
        return max(1, _BLOCK_BYTES // (3 * per_point))

    def _predict_block(self, X, return_std):
        """Mean (and std) at a block of already validated query points."""
        X, kernel, basis, mean, one_dim = self._model(X, validate=False)
        squeeze = (lambda a: a[:, 0]) if one_dim else (lambda a: a)
        if not return_std:
            return squeeze(mean)
        var = self._latent_variance(kernel, X, basis)
        tolerance = 1e-8 * max(np.max(np.abs(kernel.diag(X)), initial=0), 1.0)
        if np.any(var < -tolerance):
            warnings.warn("Predicted variances smaller than 0. Setting those variances to 0.")
        scale2 = self._y_scale**2 if self._is_fitted() else 1.0
        return squeeze(mean), squeeze(np.sqrt(np.maximum(var, 0) * scale2))

    def sample_y(self, X, n_samples=1, random_state=0):
        """Draw admissible vector fields from the posterior (or prior) at X.

        Draws are made in the reduced coordinates h = U(x)^T f(x) and mapped
        back with U(x), so each one satisfies A(x) f(x) = 0 to rounding.

        Parameters
        ----------
        X : array-like of shape (n_samples_X, n_features)
            Query points.
        n_samples : int, default=1
            Number of draws.
        random_state : int, RandomState instance or None, default=0
            Seeds the draws.

        Returns
        -------
        y_samples : ndarray of shape (n_samples_X, n_outputs, n_samples)
            The draws; (n_samples_X, n_samples) for 1-D targets.
        """
        rng = check_random_state(random_state)
        X, kernel, basis, mean, one_dim = self._model(X)
        scale = self._y_scale if self._is_fitted() else 1.0
        cov, m = self._latent_covariance(kernel, X, basis)
        eigenvalues, eigenvectors = np.linalg.eigh(cov)
        root = eigenvectors * np.sqrt(np.maximum(eigenvalues, 0))
        copies = 1 if m is None else m
        noise = rng.standard_normal((cov.shape[0], copies * n_samples))
        h = (root @ noise).reshape(basis.n_reduced, n_samples)
        samples = mean[:, :, None] + scale * basis.lift(h)
        return samples[:, 0, :] if one_dim else samples

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.requires_fit = False
        return tags
