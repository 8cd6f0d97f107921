"""Structure-preserving Gaussian-process learning of nonholonomic dynamics."""

from ._regressor import NonholonomicGPRegressor

__all__ = ["NonholonomicGPRegressor"]
__version__ = "0.1.0"
