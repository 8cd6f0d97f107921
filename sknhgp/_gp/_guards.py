"""The guard rails of a fitted model: the errors and warnings that say what went wrong.

A Gram matrix that does not factor (:func:`factor_error`), hyperparameters or
learned constants at a bound (:func:`check_bounds`), an optimum that explains
the targets as noise (:func:`check_signal`), and targets with far more energy
outside D_q than the fitted noise explains (:func:`off_distribution_statistic`,
:func:`check_off_distribution`).
"""

from contextlib import contextmanager

import numpy as np
from scipy.stats import chi2
from sklearn.exceptions import ConvergenceWarning

from .._core._warn import warn
from .._linalg._noise import signal_kernel, white_noise

# Warn when the off-distribution residual is this unlikely under the fitted noise.
_OFF_DISTRIBUTION_P_VALUE = 1e-6
# Warn when the optimum's signal variance is this small a fraction of its noise variance.
_NOISE_ONLY = 1e-3


def factor_error(estimator, kernel, data=None, method="fit"):
    """The message of a Gram matrix that did not factor; NaN or inf in the
    in-memory training ``data`` given to ``method`` (which scikit-learn's
    ``assume_finite=True`` lets through validation) is named instead, as the
    cause it then is."""
    arrays = () if data is None else (data.X, data.Y)
    if all(isinstance(a, np.ndarray) for a in arrays) and not all(
        np.isfinite(a).all() for a in arrays
    ):
        return (
            f"X or y of {type(estimator).__name__}.{method} contains NaN or inf, which "
            "scikit-learn's assume_finite=True (set_config or config_context) let "
            "through validation; the Gram matrix did not factor. Remove or impute them."
        )
    return (
        f"The reduced Gram matrix of kernel {kernel} is not positive definite, or an "
        f"off-distribution residual has no noise to explain it. Raise the 'alpha' "
        f"parameter of {type(estimator).__name__} or add a WhiteKernel to the kernel "
        "(e.g. C * RBF + WhiteKernel) so that the observation noise is learned."
    )


def _bound_messages(kernel):
    """The warnings scikit-learn's fit gives of hyperparameters close to their
    bounds (``Kernel._check_bounds_params``), as messages: no warning is caught
    and given again (catching swaps the process's filters, which threads share)."""
    close = np.isclose(kernel.bounds, np.atleast_2d(kernel.theta).T)
    messages, index = [], 0
    for hyperparameter in kernel.hyperparameters:
        if hyperparameter.fixed:
            continue
        for dim in range(hyperparameter.n_elements):
            for side, (which, change) in enumerate(
                (("lower", "Decreasing"), ("upper", "Increasing"))
            ):
                if close[index, side]:
                    messages.append(
                        f"The optimal value found for dimension {dim} of parameter "
                        f"{hyperparameter.name} is close to the specified {which} bound "
                        f"{hyperparameter.bounds[dim][side]}. {change} the bound and calling "
                        "fit again may find a better value."
                    )
                    break
            index += 1
    return messages


def check_bounds(prior, parameters, vector):
    """Warn of hyperparameters, output covariances and learned constants at a
    bound (as scikit-learn does of a kernel's)."""
    for r, kernel in enumerate(prior.kernels):
        # at the user's line, with the term beyond the first
        term = f" (In kernels_[{r}], the term {r} of output_covariance.)" if r else ""
        for message in _bound_messages(kernel):
            warn(message + term, ConvergenceWarning)
    for r, (covariance, values) in enumerate(zip(prior.covariances, prior.values)):
        _check_covariance_bounds(covariance, values, r if len(prior.kernels) > 1 else None)
    n_theta = parameters.n_kernel
    for (role, name, (low, high)), value in zip(parameters.constants, vector[n_theta:]):
        if min(value - low, high - value) <= 1e-5 * max(high - low, abs(value)):
            warn(
                f"The learned value {value:.6g} of {role}__{name} is at a bound of "
                f"{name}_bounds = ({low:g}, {high:g}): widen them and fit again, or the "
                "likelihood does not determine it.",
                ConvergenceWarning,
            )


def _check_covariance_bounds(covariance, values, term):
    """Warn of a learned output covariance's parameters at a bound (with
    scikit-learn's closeness, on the packed log-scale values)."""
    if not covariance.n_params:
        return
    low, high = covariance.bounds().T
    at = np.isclose(values, low) | np.isclose(values, high)
    if not at.any():
        return
    names = covariance.parameter_names()
    where = ", ".join(
        f"{names[j]} = {values[j]:.4g} in ({low[j]:.4g}, {high[j]:.4g})" for j in np.flatnonzero(at)
    )
    which = "" if term is None else f" of the term {term} of output_covariance"
    warn(
        f"The learned output covariance W{which} is at a bound: {where}. The likelihood "
        "does not determine W there (its scale trades off with the kernel's "
        "ConstantKernel, and a low rank may not fit the data): try "
        "output_covariance='diagonal' or 'full', more data, or a fixed ConstantKernel.",
        ConvergenceWarning,
    )


def signal_to_noise(prior, X, floor=0.0):
    """How much the prior's signal varies over the training inputs ``X``,
    over the noise variance, the WhiteKernel's plus the mean ``floor`` (alpha;
    None without either noise): per term, the
    spread of k_r over X, mean k(x_i, x_i) - mean k(x_i, x_j) (a draw's variance
    about its own mean over X), times the mean of W_r's diagonal. A vanishing
    signal variance has no spread, and neither has a constant field (every
    length scale at infinity): either way the model explains y as noise."""
    noise = white_noise(prior.kernel)[0] + floor
    if noise <= 0 or len(X) < 2:
        return None
    signal = 0.0
    for kernel, W in zip(prior.kernels, prior.matrices()):
        K = signal_kernel(kernel, X)[0]
        signal += float(np.mean(np.diag(K)) - np.mean(K)) * float(np.mean(np.diag(W)))
    return signal / noise


def spread_rows(X, count):
    """At most ``count`` rows of X, evenly spaced over all of them, and the same
    for any order of the rows (a robot's log starts at rest: its first rows are
    one point), taken in X's rows sorted lexicographically. Of a dask array, its
    first rows: spread ones would read every chunk once more."""
    n = len(X)
    if n <= count or not isinstance(X, np.ndarray | list):
        return np.asarray(X[:count])
    picks = np.arange(count) * (n - 1) // (count - 1)
    if isinstance(X, np.ndarray) and X.ndim == 2 and X.dtype.kind in "biuf":
        return X[np.lexsort(X.T[::-1])[picks]]
    return np.asarray([X[i] for i in picks])


def _signal_change(start, optimum, X, floor):
    """(signal to noise of ``start``, of ``optimum``) if the optimiser went from a
    prior with a signal to one whose signal variance is a vanishing fraction of
    its noise, else None."""
    X = spread_rows(X, 256)  # enough for the spread
    before, after = signal_to_noise(start, X, floor), signal_to_noise(optimum, X, floor)
    if before is None or after is None or before < _NOISE_ONLY or after >= _NOISE_ONLY:
        return None
    return before, after


def explains_as_noise(start, optimum, X, floor=0.0):
    """The optimiser went from a prior with a signal (``start``) to one that
    explains y as noise (``optimum``): see :func:`check_signal`."""
    return _signal_change(start, optimum, X, floor) is not None


def check_signal(start, optimum, X, prior_mean=False, floor=0.0, constrained=False):
    """Warn where the optimiser went from a prior with a signal (``start``) to one
    whose signal variance is a vanishing fraction of its noise (``optimum``;
    the noise is the WhiteKernel's plus the mean ``floor``, alpha):
    the model explains y as noise, and its mean is the prior mean (a poor
    start or, for the sparse GP, too few inducing inputs for the length scales
    lead there). A start without a signal is the user's choice (a fixed zero
    signal: the prior mean alone), not warned of; with a ``prior_mean`` the
    optimum may be right (the data add nothing to it), and the message says so.
    ``constrained``: the model has a constraint (or a basis), which a transform
    of X or y before the estimator makes wrong; a constraint that does not hold
    leaves part of y outside D_q, which only noise explains, and this optimum,
    not the off-distribution test, is often what shows it."""
    change = _signal_change(start, optimum, X, floor)
    if change is None:
        return
    before, after = change
    warn(
        f"The fitted signal varies over the training inputs by {after:.1e} of the fitted "
        f"noise variance (it was {before:.2g} at the start): the model explains y as "
        "noise, and its mean is the prior mean"
        + (
            " (which may be right: the data add nothing the prior_mean does not have)"
            if prior_mean
            else ""
        )
        + ". If y has a signal, "
        + (
            "check first that the constraint sees X and y as it expects (no scaler or "
            "column reorder before the estimator in a Pipeline, no transform of y): one "
            "that does not hold for the data leaves part of y outside D_q, which only "
            "noise explains. Else "
            if constrained
            else ""
        )
        + "start the kernel nearer it (a smaller WhiteKernel, "
        "length scales of the inputs' spread), set n_restarts_optimizer, or, for a "
        "sparse model, give it more inducing points.",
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


@contextmanager
def joint_covariance(what, shape, independent):
    """numpy's bare MemoryError, where the joint covariance of many query points
    does not fit, said with its size and what to do instead."""
    try:
        yield
    except MemoryError as error:
        points, outputs = shape
        entries = float(points) ** 2 * (outputs if independent else outputs**2)
        raise MemoryError(
            f"{what} forms the joint covariance of {points} query points and "
            f"{outputs} outputs, {entries:.3g} float64 numbers "
            f"({entries * 8 / 2**30:.3g} GiB), and they do not fit in memory. Ask "
            "for fewer points at a time (draws at separate calls are independent; "
            "sample_path conditions each call on the last), or predict(X, "
            "return_std=True) for the marginal std, which is computed in blocks."
        ) from error
