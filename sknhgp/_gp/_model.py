"""The model: the objective of the training data as a function of the packed vector."""

import contextlib

import numpy as np

from .._linalg._likelihood import unexplained
from .._linalg._noise import white_noise
from ._guards import off_distribution_statistic


class Model:
    """The objective of ``data`` as a function of the packed ``parameters``; the
    targets' frames at the initial constants (all of them without constants)."""

    def __init__(self, data, parameters, training=None):
        self.data, self.parameters = data, parameters
        if training is None:  # else given: the targets in the frames of the initial constants
            training = data.in_frames(parameters.constraint, parameters.metric)
        self.training = training

    def n_unexplained(self):
        """(How many samples have a part of y outside D_q that only noise explains,
        with no noise (alpha = 0 there), of how many); asked without a WhiteKernel."""
        training = self.training
        bad = unexplained(
            training.basis, self.data.noise_floor, training.off_energy, training.energy
        )
        return np.count_nonzero(bad), bad.size

    def optimising(self):
        """A context for the optimiser's many evaluations (a distributed model
        keeps its rows in memory meanwhile)."""
        return contextlib.nullcontext()

    def off_distribution(self, training, kernel):
        """:func:`off_distribution_statistic` of ``training`` under the noise of ``kernel``."""
        noise = white_noise(kernel)[0] + self.data.noise_floor
        return off_distribution_statistic(training.basis.rank, training.off_energy, noise)
