"""The packed parameter vector that the optimiser moves, and what it unpacks to.

:class:`Parameters` maps the vector (the prior's log-hyperparameters and
output covariances, the learned constants of the constraint and metric, the
inducing inputs) to fresh objects and back; :class:`UnpackedParameters` is
what one value of it stands for.
"""

from dataclasses import dataclass

import numpy as np

from .._linalg._output import OutputPrior
from ._constant_gradient import fitted_copy, free_constants


@dataclass
class UnpackedParameters:
    """What one value of the packed vector stands for, on fresh objects: the
    prior (kernels and output covariances), the constraint and metric (with
    their learned constants) and the inducing inputs."""

    prior: OutputPrior
    constraint: object
    metric: object
    inducing: np.ndarray | None

    @property
    def kernel(self):
        """The first term's scalar kernel (the only one of the paper's kernel)."""
        return self.prior.kernel


class Parameters:
    """The vector the optimiser moves: the prior's hyperparameters (the kernels'
    log-hyperparameters, then the parameters of each output covariance W), then
    the learned constants of the constraint and metric, then (optionally) the
    inducing inputs.

    Unpacking never changes the objects it was built from: every vector gets
    its own kernels and constraint/metric copies.
    """

    def __init__(self, prior, constraint, metric, inducing=None, inducing_bounds=None):
        self.prior, self.constraint, self.metric = prior, constraint, metric
        self.constants = free_constants(constraint, metric)
        self.inducing, self.inducing_bounds = inducing, inducing_bounds

    @property
    def kernel(self):
        return self.prior.kernel

    @property
    def n_kernel(self):
        """The prior's hyperparameters: kernel thetas and output covariances."""
        return self.prior.n_params

    def vector(self):
        owners = {"constraint": self.constraint, "metric": self.metric}
        constants = [getattr(owners[role], name) for role, name, _ in self.constants]
        parts = [self.prior.vector(), np.asarray(constants, dtype=float)]
        if self.inducing_bounds is not None:
            parts.append(self.inducing.ravel())
        return np.concatenate(parts)

    def bounds(self):
        parts = [
            self.prior.bounds(),
            np.array([b for _, _, b in self.constants], dtype=float).reshape(-1, 2),
        ]
        if self.inducing_bounds is not None:
            parts.append(np.tile(self.inducing_bounds, (self.inducing.shape[0], 1)))
        return np.vstack(parts)

    @property
    def n_fixed_size(self):
        """Kernel hyperparameters and constants: the vector without inducing inputs."""
        return self.n_kernel + len(self.constants)

    def complete(self, theta):
        """The vector from theta: the kernels' thetas alone (scikit-learn's
        ``kernel_.theta`` for one term), with W's parameters, with the
        constants, or with the inducing inputs too; the rest at the current values."""
        theta = np.asarray(theta, dtype=np.float64)
        sizes = [self.prior.n_theta, self.n_kernel, self.n_fixed_size]
        if self.inducing is not None:
            sizes.append(self.n_fixed_size + self.inducing.size)
        if theta.ndim != 1 or theta.size not in sizes:
            n_w = self.n_kernel - self.prior.n_theta
            optional = [
                f"W's {n_w} parameters" if n_w else "",
                f"{len(self.constants)} constants" if self.constants else "",
                f"{self.inducing.size} inducing inputs" if self.inducing is not None else "",
            ]
            optional = [part for part in optional if part]
            raise ValueError(
                f"theta must have the kernels' {self.prior.n_theta} log-hyperparameters "
                "(kernels_' thetas, concatenated)"
                + (", optionally followed by " + ", then ".join(optional) if optional else "")
                + f"; got shape {theta.shape}"
            )
        full = self.vector()  # the inducing inputs too where they were optimised
        if theta.size >= full.size:
            return theta
        full[: theta.size] = theta
        return full

    def includes_inducing(self, vector):
        return self.inducing is not None and vector.size == self.n_fixed_size + self.inducing.size

    def unpack(self, vector):
        """The :class:`UnpackedParameters` that ``vector`` stands for."""
        n_theta, n_constants = self.n_kernel, len(self.constants)
        prior = self.prior.unpack(vector[:n_theta])
        constraint, metric = self.constraint, self.metric
        if self.constants:  # new copies of those whose constants this vector sets
            roles = {role for role, _, _ in self.constants}
            if "constraint" in roles:
                constraint = fitted_copy(constraint)
            if "metric" in roles:
                metric = fitted_copy(metric)
            owners = {"constraint": constraint, "metric": metric}
            for (role, name, _), value in zip(
                self.constants, vector[n_theta : n_theta + n_constants]
            ):
                owners[role].set_params(**{name: float(value)})
        inducing = self.inducing
        if self.includes_inducing(vector):
            inducing = vector[n_theta + n_constants :].reshape(self.inducing.shape)
        return UnpackedParameters(prior, constraint, metric, inducing)

    def restart(self, rng):
        """A random start: log-uniform hyperparameters and output scales and
        uniform constants inside their bounds; the inducing inputs start where they are."""
        start = self.vector()
        constants = self.bounds()[self.n_kernel : self.n_fixed_size]
        if not np.isfinite(constants).all():
            raise ValueError(
                "Multiple optimizer restarts (n_restarts_optimizer>0) requires that all "
                "bounds are finite."
            )
        start[: self.n_kernel] = self.prior.restart(rng)
        start[self.n_kernel : self.n_fixed_size] = rng.uniform(constants[:, 0], constants[:, 1])
        return start
