"""The training data of a nonholonomic GP, in the frames of a constraint and metric.

The model of the observations is y = f_p + P (mu + offset) + scale * P g + noise,
f_p the particular solution of A f = b, mu the prior mean and (offset, scale)
the target normalisation. Only P mu enters it: the off-distribution part of mu
must not shift or scale y.
"""

from dataclasses import dataclass, replace

import numpy as np

from .._geometry._frames import Frames, frames_at
from ._normalisation import normalisation, offset_sums, one_frame, square_sums


@dataclass
class Training:
    """The training targets in the frames of one constraint and metric (normalised units)."""

    frames: Frames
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

    @property
    def mean_noise_floor(self):
        return float(np.mean(self.noise_floor)) if self.noise_floor.size else 0.0

    def in_frames(self, constraint, metric):
        """The targets in the frames of ``constraint`` and ``metric``."""
        frames, values = frames_at(self.X, self.n_outputs, constraint, metric)
        mean = (self.mu + self.offset) / self.scale
        residual = (self.Y - frames.particular) / self.scale - frames.project(mean)
        return Training(
            frames,
            frames.reduce(residual),
            frames.off_distribution_energy(residual),
            np.sum(residual**2, axis=1),
            residual,
            mean,
            values,
        )

    def normalised(self, constraint, metric):
        """These data with the offset and scale of :mod:`._normalisation` (one chunk)."""
        with np.errstate(over="ignore"):  # the energies of huge targets are not used here
            training = self.in_frames(constraint, metric)
        residual, frames = training.residual, training.frames

        def centred(offset):
            return residual - frames.project(np.broadcast_to(offset, residual.shape))

        offset, scale = normalisation(
            float(np.max(np.abs(residual), initial=0.0)),
            one_frame(frames),
            len(residual),
            lambda unit, shared: offset_sums(frames, residual, unit, shared),
            lambda offset, unit: square_sums(centred(offset), unit),
            per_output=constraint is None,
        )
        return replace(self, offset=offset, scale=scale)
