"""The paper's adapted-coordinates variant: independent GPs on nu = B(q)^+ y."""

import numpy as np
from sklearn.base import BaseEstimator, MultiOutputMixin, RegressorMixin, _fit_context
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.utils import check_random_state
from sklearn.utils.validation import validate_data

from ._callables import evaluate_basis, evaluate_prior_mean
from ._regressor import NonholonomicGPRegressor


class AdaptedCoordinatesGPRegressor(MultiOutputMixin, RegressorMixin, BaseEstimator):
    r"""Independent GPs in coordinates adapted to D_q, mapped back through B(q).

    With a basis B(q) of D_q (n x m), every admissible field is
    :math:`f(q) = B(q) \nu(q)`. This estimator, the one the paper trains in
    section V, regresses each adapted coordinate of
    :math:`\nu_i = B(q_i)^+ (y_i - \mu(q_i))` on q with its own scikit-learn
    :class:`~sklearn.gaussian_process.GaussianProcessRegressor` (own
    hyperparameters), and predicts :math:`f = B (B^+ \mu + \hat\nu)`, admissible
    by construction.

    It differs from :class:`NonholonomicGPRegressor` in two ways (Remark after
    Theorem 1 of the paper): each adapted coordinate has its own
    hyperparameters, and the noise model is the adapted one (independent
    noise on each nu_j) rather than the ambient one; the off-distribution part
    of y is discarded, not used to learn the noise. When B(q) is orthonormal
    and the hyperparameters are shared the two coincide up to that noise model.

    Parameters
    ----------
    kernel : Kernel, default=None
        Scalar kernel of every adapted coordinate (cloned for each); ``None``
        is scikit-learn's default ``ConstantKernel(1.0) * RBF(1.0)``.
    basis : callable
        ``basis(X) -> B`` of shape (n_samples, n, m), columns spanning D_q
        (e.g. a system's ``basis`` method).
    prior_mean : callable, default=None
        Nominal model ``prior_mean(X) -> (n_samples, n)``; its adapted
        coordinates B^+ mu are the GP's prior mean, so it is projected.
    alpha, optimizer, n_restarts_optimizer, normalize_y, copy_X_train, random_state
        Passed to each coordinate's GaussianProcessRegressor.

    Attributes
    ----------
    estimators_ : list of GaussianProcessRegressor
        The fitted GP of each adapted coordinate.
    kernels_ : list of Kernel
        Their fitted kernels.
    log_marginal_likelihood_value_ : float
        Sum of their log marginal likelihoods.
    n_outputs_ : int
        Dimension n of the field.
    n_features_in_ : int
        Number of features seen during fit.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp import AdaptedCoordinatesGPRegressor
    >>> from sknhgp.systems import Unicycle
    >>> system = Unicycle()
    >>> X, y = system.training_data(random_state=0)
    >>> gp = AdaptedCoordinatesGPRegressor(basis=system.basis).fit(X, y)
    >>> mean = gp.predict(X[:3])
    >>> bool(np.abs(np.einsum("ikn,in->ik", system.constraint(X[:3]), mean)).max() < 1e-12)
    True
    """

    # The GP settings are NonholonomicGPRegressor's; a basis replaces the constraint
    # (and its metric: the coordinates are those of the Euclidean B^+).
    _parameter_constraints: dict = {
        **{k: v for k, v in NonholonomicGPRegressor._parameter_constraints.items()
           if k not in ("constraint", "metric")},
        "basis": [callable],
    }

    def __init__(
        self, kernel=None, *, basis, prior_mean=None, alpha=1e-10,
        optimizer="fmin_l_bfgs_b", n_restarts_optimizer=0, normalize_y=False,
        copy_X_train=True, random_state=None,
    ):
        self.kernel = kernel
        self.basis = basis
        self.prior_mean = prior_mean
        self.alpha = alpha
        self.optimizer = optimizer
        self.n_restarts_optimizer = n_restarts_optimizer
        self.normalize_y = normalize_y
        self.copy_X_train = copy_X_train
        self.random_state = random_state

    def _coordinate_gp(self, random_state=None):
        return GaussianProcessRegressor(
            self.kernel, alpha=self.alpha, optimizer=self.optimizer,
            n_restarts_optimizer=self.n_restarts_optimizer, normalize_y=self.normalize_y,
            copy_X_train=self.copy_X_train, random_state=random_state,
        )

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X, y):
        """Fit one GP per adapted coordinate.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Configurations.
        y : array-like of shape (n_samples, n_outputs) or (n_samples,)
            Observed vectors (1-D for a single output; predictions are then 1-D).

        Returns
        -------
        self : AdaptedCoordinatesGPRegressor
            The fitted estimator.
        """
        X, y = validate_data(self, X, y, multi_output=True, y_numeric=True, dtype=np.float64)
        Y = y.reshape(y.shape[0], -1)
        self.n_outputs_ = Y.shape[1]
        self._one_dimensional = y.ndim == 1
        B = evaluate_basis(self.basis, X, self.n_outputs_)
        nu = np.einsum("imn,in->im", np.linalg.pinv(B), Y - self._mean(X, self.n_outputs_))
        rng = check_random_state(self.random_state)
        self.estimators_ = [
            self._coordinate_gp(rng.randint(np.iinfo(np.int32).max)).fit(X, nu[:, j])
            for j in range(nu.shape[1])
        ]
        self.kernels_ = [gp.kernel_ for gp in self.estimators_]
        self.log_marginal_likelihood_value_ = float(
            sum(gp.log_marginal_likelihood_value_ for gp in self.estimators_)
        )
        return self

    def _mean(self, X, n_outputs):
        if self.prior_mean is None:
            return np.zeros((X.shape[0], n_outputs))
        return evaluate_prior_mean(self.prior_mean, X, n_outputs, self._predicts_1d())

    def _coordinates(self, X):
        """Validated X, B(X), the GPs of nu (unfitted: priors) and the projected mean."""
        X = validate_data(self, X, reset=False, dtype=np.float64)
        fitted = hasattr(self, "estimators_")
        B = evaluate_basis(self.basis, X, self.n_outputs_ if fitted else None)
        gps = self.estimators_ if fitted else [self._coordinate_gp()] * B.shape[2]
        nu_mean = np.einsum("imn,in->im", np.linalg.pinv(B), self._mean(X, B.shape[1]))
        return X, B, gps, nu_mean

    def predict(self, X, return_std=False, return_cov=False):
        """Posterior (or prior) of f = B(q) nu(q) at X.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Query points.
        return_std : bool, default=False
            Also return the std of every output.
        return_cov : bool, default=False
            Also return the joint covariance, shape
            (n_samples * n_outputs, n_samples * n_outputs), sample-major as in
            :meth:`NonholonomicGPRegressor.predict`.

        Returns
        -------
        y_mean : ndarray of shape (n_samples, n_outputs)
            Posterior mean, admissible.
        y_std or y_cov : ndarray
            Only when asked for.
        """
        if return_std and return_cov:
            raise RuntimeError("At most one of return_std or return_cov can be requested.")
        X, B, gps, nu = self._coordinates(X)
        outputs = [gp.predict(X, return_std=return_std, return_cov=return_cov) for gp in gps]
        if return_std or return_cov:
            nu = nu + np.stack([o[0] for o in outputs], axis=1)
            spread = np.stack([o[1] for o in outputs])  # (m, N) std or (m, N, N) cov
        else:
            nu = nu + np.stack(outputs, axis=1)
        mean = np.einsum("inm,im->in", B, nu)
        squeeze = (lambda a: a[:, 0]) if self._predicts_1d() else (lambda a: a)
        if return_std:
            return squeeze(mean), squeeze(np.sqrt(np.einsum("inm,mi->in", B**2, spread**2)))
        if return_cov:
            N, n = mean.shape
            cov = np.einsum("iam,mij,jbm->iajb", B, spread, B).reshape(N * n, N * n)
            return squeeze(mean), cov
        return squeeze(mean)

    def _predicts_1d(self):
        return getattr(self, "_one_dimensional", False)

    def sample_y(self, X, n_samples=1, random_state=0):
        """Draw admissible fields f = B nu, nu drawn from each coordinate's GP.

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
            The draws.
        """
        rng = check_random_state(random_state)
        X, B, gps, nu = self._coordinates(X)
        draws = np.stack(
            [gp.sample_y(X, n_samples, random_state=rng).reshape(len(X), -1) for gp in gps], axis=1
        )
        samples = np.einsum("inm,ims->ins", B, nu[:, :, None] + draws)
        return samples[:, 0, :] if self._predicts_1d() else samples

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.requires_fit = False  # unfitted, it predicts with the prior
        return tags
