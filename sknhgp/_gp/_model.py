"""The model: the objective of the training data as a function of the packed vector.

:class:`Model` is what the projected estimators' shell (:mod:`._projected`)
asks of the exact and the sparse models; :class:`Inference` is what a model
infers at one vector.
"""

import contextlib
import copy
from abc import ABC, abstractmethod
from typing import Any, NamedTuple

import numpy as np

from .._linalg._likelihood import unexplained
from .._linalg._noise import white_noise
from ._guards import off_distribution_statistic
from ._parameters import UnpackedParameters


class Inference(NamedTuple):
    """What a model infers at one packed vector (see :meth:`Model.infer`)."""

    unpacked: UnpackedParameters  # the prior, constraint, metric and inducing inputs
    latent: Any  # the latent posterior: an ExactPosterior or a SparsePosterior
    log_likelihood: float  # the log marginal likelihood (the sparse model: its bound)
    off_distribution: tuple[float, int]  # :func:`off_distribution_statistic`'s
    attributes: dict  # the fitted attributes only this model has (alpha_, inducing_points_)


class Model(ABC):
    """The objective of ``data`` as a function of the packed ``parameters``.

    Parameters
    ----------
    data : TrainingData
        The training data (normalised, when the estimator normalises).
    parameters : Parameters
        The packing of the vector the optimiser moves.
    training : Training, default=None
        The targets in the frames of the initial constraint and metric;
        ``None`` computes them (:meth:`_frames`).

    Attributes
    ----------
    training : Training or None
        The targets in frames; ``None`` where no process holds them all (the
        distributed model's rows live on the workers).
    """

    # a refit from a fitted model's optimum (partial_fit's refit_every): the
    # optimiser runs from it alone, without the estimator's other starts
    warm = False

    def __init__(self, data, parameters, training=None):
        self.data, self.parameters = data, parameters
        self.training = self._frames() if training is None else training

    def _frames(self):
        """The targets' frames at the initial constants (all of them without constants)."""
        return self.data.in_frames(self.parameters.constraint, self.parameters.metric)

    @abstractmethod
    def objective(self, vector, eval_gradient=False):
        """The objective at the packed ``vector``: the log marginal likelihood
        (or a bound of it), a float; with ``eval_gradient`` the pair (value,
        gradient in ``vector``, an array of its shape). Raises
        :class:`numpy.linalg.LinAlgError` where it is undefined."""

    @abstractmethod
    def infer(self, vector):
        """The :class:`Inference` at the packed ``vector`` (the optimum): the
        latent posterior, the objective and what the estimator reports of
        them. Raises :class:`numpy.linalg.LinAlgError` where the posterior is
        not finite."""

    def n_unexplained(self):
        """(How many samples have a part of y outside D_q that only noise explains,
        with no noise (alpha = 0 there), of how many); asked without a WhiteKernel."""
        training = self.training
        bad = unexplained(
            training.frames, self.data.noise_floor, training.off_energy, training.energy
        )
        return np.count_nonzero(bad), bad.size

    def with_parameters(self, parameters):
        """This model of the same data (its frames and rows, not computed again)
        under another packing ``parameters``."""
        other = copy.copy(self)
        other.parameters = parameters
        return other

    def constrained_to_zero(self):
        """Whether the constraint fixes f = 0 at every sample: D_q = {0} and no b
        (no reduced coordinate, a zero particular solution)."""
        frames = self.training.frames
        return frames.n_reduced == 0 and not np.any(frames.particular)

    def optimising(self):
        """A context for the optimiser's many evaluations (a distributed model
        keeps its rows in memory meanwhile)."""
        return contextlib.nullcontext()

    def off_distribution(self, training, kernel):
        """:func:`off_distribution_statistic` of ``training`` under the noise of ``kernel``."""
        noise = white_noise(kernel)[0] + self.data.noise_floor
        return off_distribution_statistic(training.frames.rank, training.off_energy, noise)
