"""Posterior sample paths, revealed where they are asked, and rollouts of them.

A draw of the posterior field is a function, known only at the points where it
has been evaluated. :class:`PosteriorSample` reveals it point by point: every
call draws the field at the new points from the posterior conditioned on the
data *and on every value revealed before*, so all its calls are one consistent
function (Cholesky of the joint covariance, grown by blocks). The draws are
made in the reduced coordinates h of the query points and lifted by U(x), so
every value is admissible, A(x) f(x) = 0, to rounding.

Integrating such a path needs a fixed-step method: an adaptive one reacts to
the jitter that keeps the growing factor positive definite, and would reveal
(and pay for) points without end. :func:`rollout_samples` uses the classical
Runge-Kutta scheme on t_eval.
"""

import threading
from numbers import Integral
from typing import Any

import numpy as np
from scipy.linalg import LinAlgError, cholesky, solve_triangular
from sklearn.utils import check_random_state

from .._core._dask import check_not_dask
from .._core._typing import Array, ArrayLike, RandomState
from .._rollout import _check_starts, _check_t_eval, _check_velocity, _Inputs
from ._validation import _copied

# Nuggets, relative to the prior variance: the first is always added, the
# others only if it does not make the block positive definite.
_NUGGETS = (1e-10, 1e-8, 1e-6)


def _jittered_cholesky(cov, scale):
    """Lower Cholesky factor of ``cov`` plus a nugget (GPyTorch's psd_safe_cholesky).

    The values of a smooth GP at close points are determined by each other to
    rounding, so without a nugget the joint covariance of a path's revealed
    points is singular in floating point; with it, the path is a draw of f plus
    independent noise of variance 1e-10 of the prior's (std 1e-5 of the prior
    std), and its factor is backward stable.
    """
    for jitter in _NUGGETS:
        try:
            return cholesky(cov + jitter * scale * np.eye(len(cov)), lower=True, check_finite=False)
        except LinAlgError:
            continue
    raise LinAlgError(
        "The covariance of a sample path's new points given its earlier ones is not "
        "positive definite even with a jitter of 1e-6 times the prior variance; "
        "reveal fewer, better separated points (a larger time step)."
    )


def _frozen(estimator):
    """A shallow copy of the estimator as it is now, with copies of its parameters.

    A path draws one posterior: refitting the estimator, or setting its
    parameters afterwards (in place, or nested: ``constraint__skew=...``), must
    not change how the path validates X (width, feature names) nor, unfitted,
    the prior it samples (kernel, constraint, metric, basis, prior mean).
    """
    frozen = object.__new__(type(estimator))
    frozen.__dict__.update(vars(estimator))
    for name, value in estimator.get_params(deep=False).items():
        setattr(frozen, name, _copied(value))
    return frozen


class PosteriorSample:
    """One draw of an estimator's posterior (or prior) field, a callable X -> f(X).

    Made by :meth:`~sknhgp.NonholonomicGPRegressor.sample_path`; it keeps
    the posterior, the kernel and the input checks of that moment, so a path
    made before the estimator is refit stays a draw of the old posterior and
    accepts the inputs the old fit did. Each call
    draws the field at X from the posterior conditioned on the data and on
    every value the path returned before, so repeated calls are one function:
    asked twice at a point it answers the same, to a nugget: every value
    carries independent noise of std 1e-5 of the prior std (up to 1e-3 if
    that does not make the joint covariance positive definite), which keeps
    the growing factor stable. Every value is admissible to rounding.

    A call on N' points costs the posterior covariance of those points with
    the S revealed before, O(N' S) kernel entries and an O((N' + S)^2)
    triangular solve in the reduced coordinates; a path that has revealed S
    points holds an S^2 factor.

    Parameters
    ----------
    estimator : NonholonomicGPRegressor, SparseNonholonomicGPRegressor or AdaptedCoordinatesGPRegressor
        Its posterior (or, unfitted, its prior) is sampled.
    random_state : int, RandomState instance or None, default=None
        Seeds the draw.

    Attributes
    ----------
    n_revealed_ : int
        Points revealed so far.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.gaussian_process.kernels import RBF, WhiteKernel
    >>> from sknhgp import NonholonomicGPRegressor
    >>> from sknhgp.systems import Unicycle
    >>> system = Unicycle()
    >>> X, y = system.training_data(random_state=0)
    >>> kernel = RBF() + WhiteKernel(1e-3)
    >>> gp = NonholonomicGPRegressor(kernel, constraint=system.constraint).fit(X, y)
    >>> path = gp.sample_path(random_state=0)
    >>> f = path(X[:5] + 0.1)
    >>> bool(np.abs(np.einsum("ikn,in->ik", system.constraint(X[:5] + 0.1), f)).max() < 1e-12)
    True
    >>> path.n_revealed_
    5
    """

    def __init__(self, estimator, random_state=None):
        if not hasattr(estimator, "_posterior_or_prior"):
            raise TypeError(
                "estimator must be an sknhgp estimator (NonholonomicGPRegressor, "
                "SparseNonholonomicGPRegressor or AdaptedCoordinatesGPRegressor); got "
                f"{type(estimator).__name__}"
            )
        self._estimator = _frozen(estimator)
        self._posterior = self._estimator._posterior_or_prior()
        self._rng = check_random_state(random_state)
        self._revealed = None  # PathTerms of the points revealed so far
        self._L = np.zeros((0, 0))  # Cholesky factor of Cov(h) over them
        self._noise = np.zeros(0)  # the whitened draws: h = L @ noise
        self._scale = 1e-300  # the largest prior variance of h seen: the nugget's unit
        self.n_revealed_ = 0
        self._lock = threading.Lock()  # a call reads and grows the path: one at a time

    def __getstate__(self):
        state = self.__dict__.copy()
        del state["_lock"]
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def _conditional(self, query):
        """The terms of the query, the conditional mean and covariance of their
        reduced coordinates h given the revealed values, W = L^-1 Cov(h_old, h),
        and the nugget's unit with the query's prior variance."""
        terms = self._posterior.path_terms(query)
        cov = self._posterior.path_cross(terms, terms)
        # the posterior covariance is the prior's minus what the data explain:
        # its rounding, which the nugget must exceed, is relative to the prior's
        scale = max(self._scale, self._posterior.prior_variance(query))
        if self._revealed is None:
            W = np.zeros((0, cov.shape[0]))
        else:
            cross = self._posterior.path_cross(self._revealed, terms)
            W = solve_triangular(self._L, cross, lower=True, check_finite=False)
        return terms, W.T @ self._noise, cov - W.T @ W, W, scale

    def __call__(self, X: ArrayLike) -> Array:
        """The path's values at X, of the shape ``predict(X)`` returns. Calls from
        several threads take turns (each conditions on the ones before)."""
        check_not_dask(X, "a sample path")
        # a copy: the path keeps these points, and the caller may reuse its array
        query = self._posterior.at(np.array(self._estimator._validate_X(X), copy=True))
        with self._lock:
            terms, mean, cov, W, scale = self._conditional(query)
            root = _jittered_cholesky(cov, scale)
            noise = self._rng.standard_normal(len(cov))
            h = mean + root @ noise
            # the factor of the joint covariance grows by the block row [W^T, root]
            size = len(self._L)
            L = np.zeros((size + len(cov),) * 2)
            L[:size, :size], L[size:, :size], L[size:, size:] = self._L, W.T, root
            self._L, self._noise, self._scale = L, np.concatenate([self._noise, noise]), scale
            self._revealed = terms if self._revealed is None else self._revealed.concat(terms)
            self.n_revealed_ += query.X.shape[0]
        values = terms.mean + (terms.lift @ h).reshape(terms.mean.shape)
        return values[:, 0] if values.shape[1] == 1 else values  # predict's shape


def _runge_kutta(field, starts, t_eval, inputs, substeps):
    """Classical fourth-order Runge-Kutta on t_eval, ``substeps`` steps per interval.

    ``starts`` (n_traj, n); every stage is one vectorised call on all trajectories.
    """
    n_traj, n = starts.shape

    def rhs(t, Q):
        points = Q.copy()
        velocity, X = inputs.evaluate(field, t, points, "sample path")
        return _check_velocity(velocity, "sample path", X, n, "the starts")

    states = np.empty((n_traj, len(t_eval), n))
    states[:, 0] = Q = starts
    for i, (t0, t1) in enumerate(zip(t_eval[:-1], t_eval[1:])):
        h = (t1 - t0) / substeps
        for step in range(substeps):
            t = t0 + step * h
            k1 = rhs(t, Q)
            k2 = rhs(t + h / 2, Q + h / 2 * k1)
            k3 = rhs(t + h / 2, Q + h / 2 * k2)
            k4 = rhs(t + h, Q + h * k3)
            Q = Q + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        states[:, i + 1] = Q
    return states


def rollout_samples(
    estimator: Any,
    q0: ArrayLike,
    t_eval: ArrayLike,
    n_samples: int = 10,
    *,
    control: Any = None,
    substeps: int = 1,
    random_state: RandomState = None,
) -> Array:
    """Trajectories of q' = f(q) for draws f of a fitted estimator's posterior.

    Each draw is one :class:`PosteriorSample` (a whole function, consistent
    along the trajectory and across the trajectories from several starts),
    integrated by the classical Runge-Kutta scheme on ``t_eval``. Their spread
    is the model's uncertainty about the trajectory, which the pointwise
    ``predict(return_std=True)`` along the mean's trajectory does not give:
    errors of the field accumulate. Percentiles over the draws give bands.

    Parameters
    ----------
    estimator : NonholonomicGPRegressor, SparseNonholonomicGPRegressor or AdaptedCoordinatesGPRegressor
        Fitted on states X (or X = [q, u] with ``control``) and velocities;
        unfitted, the prior is sampled.
    q0 : array-like of shape (n,) or (n_trajectories, n)
        Initial conditions, finite.
    t_eval : array-like of shape (n_times,)
        At least two finite, strictly increasing times; the steps of the
        integrator, split into ``substeps`` each.
    n_samples : int, default=10
        Number of draws.
    control : callable or array-like, default=None
        Inputs appended to the state, as in :func:`~sknhgp.rollout`: a policy
        ``control(t, Q) -> U`` or a sequence of shape (n_times, p) or
        (n_trajectories, n_times, p), linear in between.
    substeps : int, default=1
        Runge-Kutta steps per interval of ``t_eval``. The cost of a draw grows
        as the square of the points it reveals (4 per step and trajectory).
    random_state : int, RandomState instance or None, default=None
        Seeds the draws.

    Returns
    -------
    states : ndarray of shape (n_samples, n_times, n) or (n_samples, n_trajectories, n_times, n)
        One trajectory (or set of trajectories) per draw.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.gaussian_process.kernels import RBF, WhiteKernel
    >>> from sknhgp import NonholonomicGPRegressor, rollout_samples
    >>> from sknhgp.systems import Unicycle
    >>> system = Unicycle()
    >>> X, y = system.training_data(random_state=0)
    >>> kernel = RBF() + WhiteKernel(1e-3)
    >>> gp = NonholonomicGPRegressor(kernel, constraint=system.constraint).fit(X, y)
    >>> t = np.linspace(0.0, 1.0, 11)
    >>> Q = rollout_samples(gp, X[0], t, n_samples=5, random_state=0)
    >>> Q.shape
    (5, 11, 3)
    >>> band = np.percentile(Q, [5, 95], axis=0)  # a 90% band, (2, 11, 3)
    """
    if isinstance(n_samples, bool) or not isinstance(n_samples, Integral) or n_samples < 1:
        raise ValueError(f"n_samples must be a positive integer; got {n_samples!r}")
    if isinstance(substeps, bool) or not isinstance(substeps, Integral) or substeps < 1:
        raise ValueError(f"substeps must be a positive integer; got {substeps!r}")
    if not hasattr(estimator, "sample_path"):
        raise TypeError(
            "estimator must be an sknhgp estimator with a sample_path method; got "
            f"{type(estimator).__name__}"
        )
    q0 = _check_starts(q0)
    starts = np.atleast_2d(q0)
    t_eval = _check_t_eval(t_eval)
    inputs = _Inputs(control, t_eval, starts.shape[0])
    rng = check_random_state(random_state)
    draws = np.stack(
        [
            _runge_kutta(estimator.sample_path(rng), starts, t_eval, inputs, int(substeps))
            for _ in range(int(n_samples))
        ]
    )
    return draws[:, 0] if q0.ndim == 1 else draws
