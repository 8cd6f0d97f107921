"""Structure-preserving Gaussian-process learning of nonholonomic dynamics."""

from . import constraints, data, kernels, metrics, systems
from ._gp._adapted import AdaptedCoordinatesGPRegressor
from ._gp._exact import NonholonomicGPRegressor
from ._gp._sample_paths import PosteriorSample, rollout_samples
from ._gp._sparse._estimator import SparseNonholonomicGPRegressor
from ._rollout import rollout, rollout_second_order

__all__ = [
    "NonholonomicGPRegressor",
    "AdaptedCoordinatesGPRegressor",
    "SparseNonholonomicGPRegressor",
    "rollout",
    "rollout_second_order",
    "rollout_samples",
    "PosteriorSample",
    "constraints",
    "data",
    "kernels",
    "metrics",
    "systems",
]
__version__ = "0.1.0"
