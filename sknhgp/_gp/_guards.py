"""The guard rails of a fitted model: the errors and warnings that say what went wrong.

A Gram matrix that does not factor (:func:`factor_error`), hyperparameters or
learned constants at a bound (:func:`check_bounds`), and targets with far
more energy outside D_q than the fitted noise explains
(:func:`off_distribution_statistic`, :func:`check_off_distribution`).
"""

import warnings

import numpy as np
from scipy.stats import chi2
from sklearn.exceptions import ConvergenceWarning

from .._core._sklearn_compat import check_kernel_bounds
from .._core._warn import warn

# Warn when the off-distribution residual is this unlikely under the fitted noise.
_OFF_DISTRIBUTION_P_VALUE = 1e-6


def factor_error(estimator, kernel):
    return (
        f"The reduced Gram matrix of kernel {kernel} is not positive definite, or an "
        f"off-distribution residual has no noise to explain it. Raise the 'alpha' "
        f"parameter of {type(estimator).__name__} or add a WhiteKernel to the kernel "
        "(e.g. C * RBF + WhiteKernel) so that the observation noise is learned."
    )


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
