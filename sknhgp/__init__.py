"""Structure-preserving Gaussian-process learning of nonholonomic dynamics."""

from . import constraints, data, kernels, metrics, systems
from ._adapted import AdaptedCoordinatesGPRegressor
from ._paths import PosteriorSample, rollout_samples
from ._regressor import NonholonomicGPRegressor
from ._rollout import rollout, rollout_second_order
from ._sparse import SparseNonholonomicGPRegressor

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
