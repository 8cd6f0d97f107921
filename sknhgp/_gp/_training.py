"""The training data of a nonholonomic GP, in the frames of a constraint and metric.

The model of the observations is y = f_p + P (mu + offset) + scale * P g + noise,
f_p the particular solution of A f = b, mu the prior mean and (offset, scale)
the target normalisation. Only P mu enters it: the off-distribution part of mu
must not shift or scale y.
"""

from dataclasses import dataclass, replace

import numpy as np

from .._geometry._frames import DistributionBasis, frames

# The normalised targets' scale must square to a normal float (noise variances).
SCALE_RANGE = (np.sqrt(np.finfo(float).tiny) * 1e3, np.sqrt(np.finfo(float).max) * 1e-3)


@dataclass
class Training:
    """The training targets in the frames of one constraint and metric (normalised units)."""

    basis: DistributionBasis
    targets: np.ndarray  # reduced targets z, (R,)
    off_energy: np.ndarray  # ||(I - U U^T) r_i||^2, (N,)
    energy: np.ndarray  # ||r_i||^2, (N,): the scale of rounding in off_energy
    residual: np.ndarray  # r = (y - f_p) / scale - P mean, ambient (N, n)
    mean: np.ndarray  # (mu + offset) / scale, unprojected (N, n)
    values: tuple  # A, b, M at the training points


@dataclass(frozen=True)
class TrainingData:
    """Validated training data: inputs, targets, prior mean, noise floor, normalisation."""

    X: np.ndarray  # (N, d)
    Y: np.ndarray  # (N, n), never the caller's array
    mu: np.ndarray  # prior mean at X, unprojected (N, n)
    noise_floor: np.ndarray  # alpha per sample, (N,)
    offset: np.ndarray | float = 0.0
    scale: np.ndarray | float = 1.0  # an array (n,): one per output, without a constraint

    @property
    def n_outputs(self):
        return self.Y.shape[1]

    def in_frames(self, constraint, metric):
        """The targets in the frames of ``constraint`` and ``metric``."""
        basis, values = frames(self.X, self.n_outputs, constraint, metric)
        mean = (self.mu + self.offset) / self.scale
        residual = (self.Y - basis.particular) / self.scale - basis.project(mean)
        return Training(
            basis,
            basis.reduce(residual),
            basis.off_distribution_energy(residual),
            np.sum(residual**2, axis=1),
            residual,
            mean,
            values,
        )

    def normalised(self, constraint, metric):
        """These data with a normalisation that commutes with the constraint.

        The offset is the constant c whose projection best explains the
        residual r = y - f_p - P mu in least squares,

            c = argmin sum_i ||r_i - P_i c||^2,  (sum_i P_i^T P_i) c = sum_i P_i^T r_i,

        (P_i = P(q_i), or P_M(q_i) with a metric; the minimum-norm solution
        where D_q never spans a direction). It joins the prior mean, so the
        prior mean of f is P(q) c. Where every point shares one frame this is
        the per-output mean of r, scikit-learn's centring; where the frames turn
        with q (the disk's P(q) turns with phi) the mean of r is not: for the
        disk it halves the prior rolling rate. A single scale, the RMS of the
        centred residual over all outputs, divides every output (a per-output
        scale would rotate D_q); without a constraint each output has its own,
        its std, as in scikit-learn.
        """
        with np.errstate(over="ignore"):  # the energies of huge targets are not used here
            training = self.in_frames(constraint, metric)
        residual, basis = training.residual, training.basis
        offset = least_squares_offset(basis, residual)
        centred = residual - basis.project(np.broadcast_to(offset, residual.shape))
        if constraint is None:  # D_q = R^n: scikit-learn's scale per output
            scale = np.array([_rms(column) for column in centred.T])
            return replace(self, offset=offset, scale=np.where(scale == 0, 1.0, scale))
        scale = _rms(centred)
        return replace(self, offset=offset, scale=1.0 if scale == 0 else scale)


def _rms(values):
    """The RMS of values, taken relative to the largest entry so that it neither
    overflows nor underflows; 0 for constant (zero) values."""
    peak = np.max(np.abs(values), initial=0.0)
    if peak == 0:
        return 0.0
    return checked_rms(float(peak * np.sqrt(np.mean((values / peak) ** 2))))


def checked_rms(rms):
    """``rms``, or a ValueError when its square is not a normal float."""
    low, high = SCALE_RANGE
    if not low <= rms <= high:
        raise ValueError(
            f"normalize_y=True: the targets' RMS is {rms:.3g}, whose square (a noise "
            f"variance) is not a normal float64; rescale y to within [{low:.1g}, "
            f"{high:.1g}] first."
        )
    return rms


def least_squares_offset(basis, residual):
    """The constant c minimising sum_i ||residual_i - P_i c||^2 (minimum norm).

    With one frame at every point P_i = P, and the mean of the residual is a
    solution (P c = P mean); it is returned as is, so that without a
    constraint the centring is scikit-learn's to the last bit.
    """
    peak = np.max(np.abs(residual), initial=0.0)
    if basis.shared or peak == 0 or not np.isfinite(peak):
        return residual.mean(axis=0)
    # Scaled by the peak so that the normal equations neither overflow nor underflow.
    P = basis.projector()
    normal = np.einsum("ikn,ikl->nl", P, P)
    right = np.einsum("ikn,ik->n", P, residual / peak)
    return peak * np.linalg.lstsq(normal, right, rcond=None)[0]
