"""The paper's adapted-coordinates variant: independent GPs on nu = B(q)^+ y."""

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_triangular
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, Kernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.utils import check_random_state

from .._core._callables import evaluate_basis, evaluate_prior_mean
from .._core._parameters import store_parameters
from .._core._sklearn_compat import gpr_mean
from .._core._typing import ArrayLike, Field, Optimizer, RandomState
from .._core._warn import captured, warn
from .._linalg._noise import _contains_white, white_noise
from .._linalg._output import OutputPrior
from ._attributes import kernel_hyperparameters
from ._constant_gradient import fitted_copy
from ._guards import check_off_distribution, check_signal, off_distribution_statistic
from ._posterior import PathTerms, _root
from ._shell import BaseNonholonomicGP, default_kernel


def coordinates_map(B):
    """B^+ at every point, nu = B^+ f: refused where it is not finite (a basis of
    entries near 1e-310, whose reciprocals overflow), since the adapted GPs learn
    nu in the basis' own units."""
    with np.errstate(over="ignore", invalid="ignore"):
        B_pinv = np.linalg.pinv(B)
    bad = ~np.all(np.isfinite(B_pinv), axis=(1, 2))
    if np.any(bad):
        first = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"basis(X) has no finite pseudo-inverse at {int(bad.sum())} of {len(B)} points "
            f"(first: row {first}, largest |entry| {np.abs(B[first]).max():.3g}): the "
            "coordinates nu = B^+ f would overflow; scale the basis' columns to order 1"
        )
    return B_pinv


def _check_coordinate_scales(nu):
    """A ValueError where scikit-learn's normalisation of a coordinate nu_j would
    lose it: its std squared (the variances' unit) not a normal float64. The std
    is taken in units of max |nu_j|: np.std's squares underflow to 0 below 1e-154,
    which scikit-learn would read as a constant coordinate (and divide by 1)."""
    low, high = np.sqrt(np.finfo(float).tiny), np.sqrt(np.finfo(float).max)
    peaks = np.max(np.abs(nu), axis=0)
    stds = peaks * np.std(nu / np.where(peaks > 0, peaks, 1.0), axis=0)
    for j, std in enumerate(stds, 1):
        if std != 0 and not low <= std <= high:
            raise ValueError(
                f"normalize_y=True: the adapted coordinate nu_{j} has std {std:.3g}, whose "
                "square (the unit of its variances) is not a normal float64; rescale y (or "
                "the basis)."
            )


@dataclass
class _AdaptedQuery:
    X: np.ndarray
    B: np.ndarray  # (N', n, m)
    nu_prior: np.ndarray  # B^+ mu, (N', m)
    one_dimensional: bool


def _coordinate_kernel(gp):
    """The kernel a coordinate's GP predicts with (scikit-learn's default when unfitted)."""
    if hasattr(gp, "kernel_"):
        return gp.kernel_
    return gp.kernel if gp.kernel is not None else C(1.0, "fixed") * RBF(1.0, "fixed")


def _noise_of(gp):
    """The WhiteKernel variance scikit-learn adds to a coordinate's predicted
    covariance at the query points, in the units of nu: the field is latent."""
    return white_noise(_coordinate_kernel(gp))[0] * getattr(gp, "_y_train_std", 1.0) ** 2


def _latent_covariance(gp, X):
    cov = gp.predict(X, return_cov=True)[1]
    return cov - _noise_of(gp) * np.eye(len(X))


class _AdaptedCovariance:
    """Cov(f) = sum_j B_j Cov(nu_j) B_j^T, the coordinates nu_j independent."""

    def __init__(self, gps, query):
        self.gps, self.query = gps, query

    def dense(self):
        X, B = self.query.X, self.query.B
        spread = np.stack([_latent_covariance(gp, X) for gp in self.gps])
        N, n, _ = B.shape
        return np.einsum("iam,mij,jbm->iajb", B, spread, B).reshape(N * n, N * n)

    def sample(self, rng, n_samples):
        X, B = self.query.X, self.query.B
        draws = np.stack(
            [
                _root(_latent_covariance(gp, X)) @ rng.standard_normal((len(X), n_samples))
                for gp in self.gps
            ],
            axis=1,
        )
        return np.einsum("inm,ims->ins", B, draws)


@dataclass
class _AdaptedPosterior:
    """f = B(q) (B^+ mu + nu) with an independent GP (fitted, or the prior) per nu_j."""

    gps: list  # one GaussianProcessRegressor per coordinate; None: the prior's, m from B
    prior_gp: object
    basis: object
    prior_mean_func: object
    n_outputs: int | None
    one_dimensional: bool

    @property
    def width(self):
        """Kernel columns a query point needs: N per coordinate (asked of fitted posteriors)."""
        return sum(gp.X_train_.shape[0] for gp in self.gps)

    def at(self, X):
        B = evaluate_basis(self.basis, X, self.n_outputs)
        if self.gps is not None and B.shape[2] != len(self.gps):
            raise ValueError(
                f"basis(X) returned B of shape {B.shape}: {B.shape[2]} columns, but the "
                f"model was fitted with {len(self.gps)} (one GP per coordinate of nu); "
                "the basis must have the same number of columns at every q"
            )
        n = B.shape[1]
        mu = evaluate_prior_mean(self.prior_mean_func, X, n)
        return _AdaptedQuery(
            X, B, np.einsum("imn,in->im", coordinates_map(B), mu), self.one_dimensional
        )

    def _gps(self, q):
        return self.gps if self.gps is not None else [self.prior_gp] * q.B.shape[2]

    def mean(self, q):
        # q.X is validated: the fitted GPs' means without validating it once more each
        means = [gpr_mean(gp, q.X) for gp in self.gps] if self.gps is not None else None
        if means is None:
            means = [gp.predict(q.X) for gp in self._gps(q)]
        nu = q.nu_prior + np.stack(means, axis=1)
        return np.einsum("inm,im->in", q.B, nu)

    def std(self, q):
        variances = []
        for gp in self._gps(q):
            var = gp.predict(q.X, return_std=True)[1] ** 2 - _noise_of(gp)
            variances.append(np.maximum(var, 0))
        return np.sqrt(np.einsum("inm,mi->in", q.B**2, np.stack(variances)))

    independent = False  # f = B nu couples the outputs

    def covariance(self, q):
        return _AdaptedCovariance(self._gps(q), q).dense()

    def draws(self, q, rng, n_samples):
        return _AdaptedCovariance(self._gps(q), q).sample(rng, n_samples)

    def path_terms(self, q):
        """The :class:`PathTerms` of the query points: h = nu, sample-major,
        normalised; f - mean = B diag(std_j) h."""
        gps, (N, n, m) = self._gps(q), q.B.shape
        scales = np.array([getattr(gp, "_y_train_std", 1.0) for gp in gps]).reshape(-1)
        lift = np.zeros((N, n, N, m))
        lift[np.arange(N), :, np.arange(N), :] = q.B * scales
        factor = np.zeros((0, N * m))
        if self.gps is not None:  # L_j^-1 k_j(X_train, X) in the columns of nu_j
            n_train = gps[0].X_train_.shape[0]
            factor = np.zeros((m, n_train, N, m))
            for j, gp in enumerate(gps):
                cross = _coordinate_kernel(gp)(gp.X_train_, q.X)
                factor[j, :, :, j] = solve_triangular(gp.L_, cross, lower=True)
            factor = factor.reshape(m * n_train, N * m)
        mean = self.mean(q)
        return PathTerms(q.X, None, (None, factor), mean, lift.reshape(N * n, N * m))

    def prior_variance(self, q):
        """The largest prior variance of a coordinate (normalised units) at the query points."""
        return max(
            float(np.max(_coordinate_kernel(gp).diag(q.X), initial=0.0))
            - white_noise(_coordinate_kernel(gp))[0]
            for gp in self._gps(q)
        )

    def path_cross(self, a, b):
        m = len(self.gps) if self.gps is not None else a.factors[1].shape[1] // len(a.X)
        gps = self.gps if self.gps is not None else [self.prior_gp] * m
        prior = np.zeros((len(a.X), m, len(b.X), m))
        for j, gp in enumerate(gps):  # k(X, Y) with Y given: no WhiteKernel part
            prior[:, j, :, j] = _coordinate_kernel(gp)(a.X, b.X)
        return prior.reshape(len(a.X) * m, -1) - a.factors[1].T @ b.factors[1]


class AdaptedCoordinatesGPRegressor(BaseNonholonomicGP):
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
        (e.g. a system's ``basis`` method). B^+ is numpy's ``pinv`` of each
        B(q_i): a column direction below about 1e-15 of the largest counts as
        zero, so give the columns units of comparable size.
    prior_mean : callable, default=None
        Nominal model ``prior_mean(X) -> (n_samples, n)``; its adapted
        coordinates B^+ mu are the GP's prior mean, so it is projected.
    alpha, optimizer, n_restarts_optimizer, normalize_y, copy_X_train, random_state
        Passed to each coordinate's GaussianProcessRegressor.
    n_targets : int, default=None
        The dimension n of the field, checked against y and the basis; the
        unfitted prior takes it from the basis.
    verbose : int, default=0
        1 or more prints each coordinate's fit (its log marginal likelihood).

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
    hyperparameters_ : dict
        Each coordinate's free kernel hyperparameters in natural units, keyed
        ``nu<j>__<name>`` (in the units of that coordinate's normalised
        targets when ``normalize_y=True``), and ``noise_variance``.
    noise_variance_ : float
        The ambient noise variance sigma^2 that the coordinates' WhiteKernel
        levels imply (nu = B^+ y carries sigma^2 (B^T B)^-1); used by
        :meth:`predict_y` and the off-distribution guard rail.
    n_features_in_ : int
        Number of features seen during fit.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.gaussian_process.kernels import RBF, WhiteKernel
    >>> from sknhgp import AdaptedCoordinatesGPRegressor
    >>> from sknhgp.systems import Unicycle
    >>> system = Unicycle()
    >>> X, y = system.training_data(random_state=0)
    >>> kernel = 1.0 * RBF([1.0] * 3) + WhiteKernel(1e-2)  # y is noisy: learn its noise
    >>> gp = AdaptedCoordinatesGPRegressor(kernel, basis=system.basis).fit(X, y)
    >>> mean = gp.predict(X[:3])
    >>> bool(np.abs(np.einsum("ikn,in->ik", system.constraint(X[:3]), mean)).max() < 1e-12)
    True
    """

    _parameter_constraints: dict = {
        **BaseNonholonomicGP._parameter_constraints,
        "basis": [callable],
    }

    def __init__(
        self,
        kernel: Kernel | None = None,
        *,
        basis: Field,
        prior_mean: Field | None = None,
        alpha: float | ArrayLike = 1e-10,
        optimizer: Optimizer = "fmin_l_bfgs_b",
        n_restarts_optimizer: int = 0,
        normalize_y: bool = False,
        copy_X_train: bool = True,
        n_targets: int | None = None,
        random_state: RandomState = None,
        verbose: int = 0,
    ) -> None:
        store_parameters(self, locals())

    def _coordinate_gp(self, random_state=None):
        return GaussianProcessRegressor(
            self.kernel,
            alpha=self.alpha,
            optimizer=self.optimizer,
            n_restarts_optimizer=self.n_restarts_optimizer,
            normalize_y=self.normalize_y,
            copy_X_train=self.copy_X_train,
            random_state=random_state,
        )

    def _build(self, data, one_dimensional):
        """One GP per adapted coordinate nu_j = (B^+ (y - mu))_j."""
        B = evaluate_basis(self.basis, data.X, data.n_outputs)
        B_pinv = coordinates_map(B)
        nu = np.einsum("imn,in->im", B_pinv, data.Y - data.mu)
        if self.normalize_y:  # scikit-learn divides each coordinate by its std
            _check_coordinate_scales(nu)
        rng = check_random_state(self.random_state)
        estimators = [self._fit_coordinate(data.X, nu, j, rng) for j in range(nu.shape[1])]
        lml = np.float64(sum(gp.log_marginal_likelihood_value_ for gp in estimators))
        if not (np.isfinite(lml) and all(np.all(np.isfinite(gp.alpha_)) for gp in estimators)):
            raise ValueError(
                "A coordinate's GP has a non-finite log marginal likelihood or weights: "
                "check the kernel, or raise 'alpha'."
            )
        if self.optimizer is not None and self.kernel is not None:  # y as noise is said
            for gp in estimators:
                start, optimum = (
                    OutputPrior.initial("shared", k, 1) for k in (gp.kernel, gp.kernel_)
                )
                check_signal(
                    start,
                    optimum,
                    data.X,
                    self.prior_mean is not None,
                    data.mean_noise_floor,
                    constrained=True,  # the basis sees X as the constraint would
                )
        noise = self._ambient_noise(B_pinv, estimators)
        # alpha enters each coordinate's GP in its (normalised) units, as its noise does
        floor = data.noise_floor * self._ambient_noise(B_pinv, estimators, white=False)
        self._check_off_distribution(data, B, B_pinv, noise + floor)
        posterior = _AdaptedPosterior(
            estimators,
            None,
            fitted_copy(self.basis),
            fitted_copy(self.prior_mean),
            data.n_outputs,
            one_dimensional,
        )
        return posterior, {
            "estimators_": estimators,
            "kernels_": [gp.kernel_ for gp in estimators],
            "noise_variance_": noise,
            "hyperparameters_": {
                **{
                    f"nu{j + 1}__{name}": value
                    for j, gp in enumerate(estimators)
                    for name, value in kernel_hyperparameters(gp.kernel_).items()
                },
                "noise_variance": noise,
            },
            "log_marginal_likelihood_value_": lml,
        }

    def _fit_coordinate(self, X, nu, j, rng):
        """The fitted GP of the coordinate nu_(j+1) (counted from 1, as in hyperparameters_)."""
        gp = self._coordinate_gp(rng.randint(np.iinfo(np.int32).max))
        with captured() as caught:
            gp.fit(X, nu[:, j])
        for w in caught:  # re-issued at the user's line, naming the coordinate
            warn(
                f"{w.message} (In the GP of the adapted coordinate nu_{j + 1}, "
                f"hyperparameters_ nu{j + 1}__*.)",
                w.category,
            )
        if self.verbose:
            print(
                f"[{type(self).__name__}] coordinate {j + 1}/{nu.shape[1]}: log marginal "
                f"likelihood {gp.log_marginal_likelihood_value_:.6g}, kernel {gp.kernel_}",
                flush=True,
            )
        return gp

    @staticmethod
    def _ambient_noise(B_pinv, estimators, white=True):
        """The ambient noise variance sigma^2 that the coordinates' noise implies
        (``white=False``: that a variance of 1 in every coordinate's units implies,
        the factor of alpha, which scikit-learn adds in the normalised units).

        Ambient noise sigma^2 I gives nu = B^+ y the noise covariance
        sigma^2 (B^T B)^-1, so coordinate j's noise variance (in the units of
        nu) estimates sigma^2 times the mean of [(B^T B)^-1]_jj = ||row j of
        B^+||^2; the estimates of the coordinates are averaged.
        """
        gains = np.mean(np.sum(B_pinv**2, axis=2), axis=0)
        gains[gains == 0] = 1.0
        return float(
            np.mean(
                [
                    (white_noise(gp.kernel_)[0] if white else 1.0) * gp._y_train_std**2 / gain
                    for gp, gain in zip(estimators, gains)
                ]
            )
        )

    def _check_off_distribution(self, data, B, B_pinv, noise):
        """The guard rail of the projected estimators, with the implied ambient noise.
        The prior mean enters the model projected, B B^+ mu, so the part of y
        outside the span of B is (I - B B^+) y, whatever mu is."""
        Y = data.Y
        off = Y - np.einsum("inm,im->in", B, np.einsum("imn,in->im", B_pinv, Y))
        rank = data.n_outputs - np.linalg.matrix_rank(B)  # constrained directions per point
        kernel = default_kernel() if self.kernel is None else self.kernel
        statistic = off_distribution_statistic(rank, np.sum(off**2, axis=1), noise)
        check_off_distribution(*statistic, _contains_white(kernel))

    def _prior(self):
        return _AdaptedPosterior(
            None,
            self._coordinate_gp(),
            self.basis,
            self.prior_mean,
            self.n_targets,
            self.n_targets == 1,
        )
