r"""First-order (kinematic) systems: the base :class:`NonholonomicSystem` and the paper's disk.

Every system is kinematic: q' = f(q), with f(q) = B(q) \nu(q) in the
distribution D_q = ker A(q). Following section V of the paper, the true field
is a nominal one plus a smooth disturbance in adapted coordinates,

    f_nom(q) = B(q) nu_nom(q),    f*(q) = B(q) (nu_nom(q) + delta(q)),

so both are admissible by construction. ``training_data`` samples states along
true trajectories, perturbs them, and observes y = f*(q) + eta with ambient
noise eta ~ N(0, noise^2 I). The test trajectory is integrated once and kept
until the system changes. The planar examples are :mod:`._planar`'s.
"""

import pickle

import numpy as np

from .._core._parameters import store_parameters
from .._core._typing import Array, ArrayLike
from .._rollout import rollout
from ._base import Trajectory, _System
from ._settings import check_protocol, missing
from ._settings import starts as checked_starts

_TEST_TRAJECTORY = "_test_trajectory"  # the attribute that keeps it

# The paper's starts (x, y, phi, theta) of the disk's three training trajectories; the
# test trajectory starts at the first. The simulated disk takes them too.
PAPER_DISK_STARTS = ((0, 0, 0.2, 0.1), (0, 0, -0.6, 0.4), (0, 0, 0.8, -0.5))


def _state_key(system, kept):
    """The class and pickled attributes of ``system`` (but ``kept``), which
    determine what its methods compute; None when they do not pickle (a lambda
    attribute), and then nothing is kept."""
    state = {name: value for name, value in vars(system).items() if name != kept}
    try:
        return type(system), pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # anything that does not pickle: compute every time
        return None


class NonholonomicSystem(_System):
    """Base class: a kinematic system q' = B(q) nu(q) under A(q) q' = 0.

    Parameters
    ----------
    initial_conditions, dt, train_horizon, n_train, noise, test_initial_condition, test_horizon
        The data protocol's settings, those of :class:`~sknhgp.systems._base._System`:
        the training states are sampled along the true trajectories from
        ``initial_conditions``.
    state_noise : float
        Std of the Gaussian perturbation added to the perturbed coordinates
        (``perturbed``) of every training state.
    observe_at_perturbed : bool
        y is f*(q) at the perturbed state (True) or at the sampled one.

    Examples
    --------
    A new system provides A, B and the two velocity fields in adapted
    coordinates; data and fields come with the base class:

    >>> import numpy as np
    >>> from sknhgp.systems import NonholonomicSystem
    >>> class Skate(NonholonomicSystem):
    ...     coordinates, angles, perturbed = ("x", "y", "phi"), (2,), (2,)
    ...     def constraint(self, X):
    ...         phi = X[:, 2]
    ...         return np.stack([np.sin(phi), -np.cos(phi), 0 * phi], 1)[:, None, :]
    ...     def basis(self, X):
    ...         c, s, z = np.cos(X[:, 2]), np.sin(X[:, 2]), 0 * X[:, 2]
    ...         return np.stack([np.stack([c, s, z], 1), np.stack([z, z, z + 1], 1)], 2)
    ...     def nominal_velocity(self, X):
    ...         return np.ones((len(X), 2))
    ...     def disturbance(self, X):
    ...         return 0.1 * np.sin(X[:, :2])
    >>> skate = Skate([(0, 0, 0)], 0.1, 5.0, 20, 0.05, 0.01, True, (0, 0, 1), 5.0)
    >>> X, y = skate.training_data(random_state=0)
    >>> X.shape
    (20, 3)
    """

    perturbed: tuple[int, ...] = ()
    state_noise: float
    observe_at_perturbed: bool

    def __init__(
        self,
        initial_conditions,
        dt,
        train_horizon,
        n_train,
        state_noise,
        noise,
        observe_at_perturbed,
        test_initial_condition,
        test_horizon,
    ):
        store_parameters(self, locals())

    # -- to be provided by each system
    def constraint(self, X: Array) -> Array:
        """A(q) of shape (n_samples, k, n)."""
        raise missing(self, "constraint(X)")

    def basis(self, X: Array) -> Array:
        """B(q) of shape (n_samples, n, m), columns spanning D_q."""
        raise missing(self, "basis(X)")

    def nominal_velocity(self, X):
        """nu_nom(q), shape (n_samples, m)."""
        raise missing(self, "nominal_velocity(X)")

    def disturbance(self, X):
        """delta(q), shape (n_samples, m)."""
        raise missing(self, "disturbance(X)")

    # -- derived
    def nominal_field(self, X: ArrayLike) -> Array:
        """f_nom(q) = B(q) nu_nom(q), shape (n_samples, n)."""
        X = np.atleast_2d(X)
        return np.einsum("inm,im->in", self.basis(X), self.nominal_velocity(X))

    def true_field(self, X: ArrayLike) -> Array:
        """f*(q) = B(q) (nu_nom(q) + delta(q)), shape (n_samples, n)."""
        X = np.atleast_2d(X)
        nu = self.nominal_velocity(X) + self.disturbance(X)
        return np.einsum("inm,im->in", self.basis(X), nu)

    def test_trajectory(self) -> Trajectory:
        """The true trajectory from ``test_initial_condition``.

        It is integrated once and kept (in the instance, so a pickled copy
        sent to a worker has it too) until an attribute of the system
        changes; every call returns fresh copies.

        Returns
        -------
        Trajectory
            Its times ``t`` (n_times,) and ``states`` (n_times, n);
            ``commands`` is None. It unpacks as ``t, states``.
        """
        key = _state_key(self, _TEST_TRAJECTORY)
        kept = self.__dict__.get(_TEST_TRAJECTORY)
        if key is None or kept is None or kept[0] != key:
            kept = (key, super().test_trajectory())
            if key is not None:
                self.__dict__[_TEST_TRAJECTORY] = kept
        trajectory = kept[1]
        return Trajectory(trajectory.t.copy(), trajectory.states.copy())

    # -- the steps of the shared training_data and test_trajectory
    def _check_training(self):
        check_protocol(self, "train_horizon", "state_noise", "noise")

    def _run(self, start, t, random_state):
        return rollout(self.true_field, start, t), None

    def _training_pool(self, rng):
        starts = checked_starts(self.initial_conditions, self.n_coordinates, "initial_conditions")
        t = self.time_grid(self.train_horizon, "train_horizon")
        return self._run(starts, t, rng)[0].reshape(-1, self.n_coordinates)

    def _observe(self, sampled, rng):
        """y = f*(q) + noise at the perturbed states (or at the sampled ones)."""
        perturbed = sampled.copy()
        dims = list(self.perturbed)
        perturbed[:, dims] += self.state_noise * rng.standard_normal((self.n_train, len(dims)))
        at = perturbed if self.observe_at_perturbed else sampled
        y = self.true_field(at) + self.noise * rng.standard_normal(at.shape)
        return perturbed, y


class _DiskLayout:
    """The rolling disk's q = (x, y, phi, theta), its angles phi and theta the
    perturbed coordinates: the first- and second-order disks share it."""

    coordinates: tuple[str, ...] = ("x", "y", "phi", "theta")
    angles: tuple[int, ...] = (2, 3)
    perturbed: tuple[int, ...] = (2, 3)
    _positive: tuple[str, ...] = ("radius",)


class VerticalRollingDisk(_DiskLayout, NonholonomicSystem):
    r"""The vertical rolling disk of section V of the paper.

    q = (x, y, phi, theta): contact point, heading and rolling angle. Rolling
    without slipping, x' = R cos(phi) theta', y' = R sin(phi) theta':

    .. math::
        A(q) = \begin{bmatrix} 1 & 0 & 0 & -R\cos\varphi \\
                               0 & 1 & 0 & -R\sin\varphi \end{bmatrix},
        \quad B(q) = \begin{bmatrix} R\cos\varphi & 0 \\ R\sin\varphi & 0 \\
                               0 & 1 \\ 1 & 0 \end{bmatrix}.

    nu_nom = (Omega + 0.10 sin phi + 0.06 cos theta,
    omega + 0.08 cos phi - 0.05 sin theta) and
    delta = epsilon (0.60 sin(phi - theta) + 0.25 cos 2 theta,
    0.50 cos(phi + theta) - 0.20 sin 2 phi), as in the paper.

    The protocol's defaults are the paper's where its numbers pin them down.
    The test trajectory starts at the first training start (0, 0, 0.2, 0.1):
    from there the nominal model's mean and final planar errors over T = 25
    are Table 2's nominal row to six digits (0.449343, 1.302615). The
    training trajectories are 10 s long (``train_horizon=10``): Table 1's
    learned noise variances, in normalised units, give back sigma = 0.03 at
    that horizon, and its x' and y' noise levels match it (a 25 s horizon
    gives values outside Table 1's). Where the paper is silent: the 120
    training states are drawn at random without replacement from the
    3 x 201 states of the three trajectories, and y is observed at the
    perturbed state (``observe_at_perturbed=True``).

    Parameters
    ----------
    radius : float, default=1.0
        Disk radius R.
    Omega, omega : float, default=1.0, 0.35
        Nominal rolling and turning rates.
    epsilon : float, default=0.18
        Amplitude of the disturbance delta.
    **protocol
        ``initial_conditions``, ``dt``, ``train_horizon``, ``n_train``,
        ``state_noise``, ``noise``, ``observe_at_perturbed``,
        ``test_initial_condition``, ``test_horizon``: see
        :class:`NonholonomicSystem`; the defaults are the paper's protocol.

    Examples
    --------
    >>> import numpy as np
    >>> from sknhgp.systems import VerticalRollingDisk
    >>> disk = VerticalRollingDisk()
    >>> X, y = disk.training_data(random_state=0)
    >>> X.shape, y.shape
    ((120, 4), (120, 4))
    >>> bool(np.allclose(np.einsum("ikn,in->ik", disk.constraint(X), disk.true_field(X)), 0))
    True
    """

    def __init__(
        self,
        radius=1.0,
        Omega=1.0,
        omega=0.35,
        epsilon=0.18,
        *,
        initial_conditions=PAPER_DISK_STARTS,
        dt=0.05,
        train_horizon=10.0,
        n_train=120,
        state_noise=0.05,
        noise=0.03,
        observe_at_perturbed=True,
        test_initial_condition=PAPER_DISK_STARTS[0],
        test_horizon=25.0,
    ):
        store_parameters(self, locals())

    def constraint(self, X):
        X = self._states(X)
        phi = X[:, 2]
        A = np.zeros((X.shape[0], 2, 4))
        A[:, 0, 0] = A[:, 1, 1] = 1.0
        A[:, 0, 3] = -self.radius * np.cos(phi)
        A[:, 1, 3] = -self.radius * np.sin(phi)
        return A

    def basis(self, X):
        X = self._states(X)
        # columns roll = (R cos phi, R sin phi, 0, 1) and turn = (0, 0, 1, 0), written
        # into zeros: a quarter of the time of stacking them (true_field, and the
        # adapted GP's predict, ask for B at every step of a rollout)
        phi = X[:, 2]
        B = np.zeros((X.shape[0], 4, 2))
        B[:, 0, 0] = self.radius * np.cos(phi)
        B[:, 1, 0] = self.radius * np.sin(phi)
        B[:, 3, 0] = B[:, 2, 1] = 1.0
        return B

    def nominal_velocity(self, X):
        X = self._states(X)
        phi, theta = X[:, 2], X[:, 3]
        return np.stack(
            [
                self.Omega + 0.10 * np.sin(phi) + 0.06 * np.cos(theta),
                self.omega + 0.08 * np.cos(phi) - 0.05 * np.sin(theta),
            ],
            axis=1,
        )

    def disturbance(self, X):
        X = self._states(X)
        phi, theta = X[:, 2], X[:, 3]
        return self.epsilon * np.stack(
            [
                0.60 * np.sin(phi - theta) + 0.25 * np.cos(2 * theta),
                0.50 * np.cos(phi + theta) - 0.20 * np.sin(2 * phi),
            ],
            axis=1,
        )
