"""The sparse GP's model: the bound as a function of the packed parameters, and its posterior."""

import numpy as np

from .._model import Inference, Model
from .._posterior import SparsePosterior
from ._bound import sparse_bound
from ._rows import InMemoryRows, block_rows


class SparseModel(Model):
    """Titsias' bound of ``data`` as a function of the packed parameter vector.

    Parameters
    ----------
    data : TrainingData
    parameters : Parameters
        The packing: kernel theta, then (with ``optimize_inducing``) the
        inducing inputs; no constants.
    training : Training, default=None
        The targets in frames; ``None`` computes them.
    """

    def __init__(self, data, parameters, training=None):
        super().__init__(data, parameters, training)
        self.rows = self._rows(block_rows(len(parameters.prior.kernels) * len(parameters.inducing)))

    def _rows(self, block):
        """The row source the bound sums over, ``block`` rows at a time."""
        return InMemoryRows.of(self.data.X, self.training, self.data.noise_floor, block)

    def optimising(self):
        """The optimiser evaluates the bound many times: into the same arrays."""
        return self.rows.reusing()

    def _bound(self, vector, eval_gradient):
        unpacked = self.parameters.unpack(vector)
        fit = sparse_bound(
            self.rows,
            unpacked.prior.terms(),
            unpacked.inducing,
            eval_gradient,
            inducing_gradient=eval_gradient and self.parameters.includes_inducing(vector),
        )
        return unpacked, fit

    def objective(self, vector, eval_gradient=False):
        """The bound at ``vector`` (and its gradient: the kernels' thetas, the output
        covariances' parameters, then the inducing inputs, as the vector packs them)."""
        unpacked, fit = self._bound(vector, eval_gradient)
        if not eval_gradient:
            return fit.log_likelihood
        prior, n_theta = unpacked.prior, unpacked.prior.n_theta
        theta, inducing = fit.gradient[:n_theta], fit.gradient[n_theta:]
        gradient = prior.gradient([theta], fit.factor_gradients)
        return fit.log_likelihood, np.concatenate([gradient, inducing])

    def infer(self, vector):
        """The :class:`~.._model.Inference` of the sparse posterior at ``vector``
        (its objective is the bound), with ``inducing_points_`` and the bound's sums."""
        unpacked, fit = self._bound(vector, False)
        if not fit.is_finite():
            raise np.linalg.LinAlgError("the bound or the posterior weights are not finite")
        latent = SparsePosterior.of(fit)
        return Inference(
            unpacked,
            latent,
            fit.log_likelihood,
            fit.off_distribution,
            {"inducing_points_": unpacked.inducing, "_bound_sums": (fit.at, fit.sums)},
        )
