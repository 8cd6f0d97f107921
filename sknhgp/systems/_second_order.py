r"""Second-order (acceleration-level) nonholonomic systems: true dynamics and data.

The configuration is q in R^n, the velocity v = q', the state X = (q, v) of
width 2n (the estimator's input) and the output y = q'' (width n). The
velocity constraints A(q) v = 0, differentiated along the motion, are the
affine acceleration constraints

    A(q) q'' = b(q, v),    b = -(dA/dt) v = -(sum_l dA/dq_l v_l) v.

With the mass matrix M(q), a known actuation tau(X), an unknown friction F(X)
(what a GP learns) and the Coriolis and centrifugal forces c(q, v), the free
acceleration is a_free = M^{-1} (tau + F - c) and, by the Lagrange-d'Alembert
principle (Gauss' principle of least constraint),

    q'' = a_free - M^{-1} A^T (A M^{-1} A^T)^{-1} (A a_free - b),

the acceleration closest to a_free in the M norm among those with A q'' = b.
``constraint(X)`` returns the pair (A, b) and ``mass_matrix(X)`` returns M, as
``NonholonomicGPRegressor(constraint=..., metric=...)`` takes them. This module
holds the base :class:`SecondOrderSystem`; the systems are
:mod:`._second_order_disk`'s and :mod:`._second_order_unicycle`'s.
"""

import numpy as np

from .._core._parameters import store_parameters
from .._rollout import rollout_second_order
from ._base import _System, rows_of
from ._settings import check_constants, check_protocol, missing


def _matvec(A, x):
    """A x for stacks: A (N, r, c), x (N, c) -> (N, r)."""
    return np.einsum("irc,ic->ir", A, x)


class SecondOrderSystem(_System):
    r"""Base class: a mechanical system q'' under the constraints A(q) q' = 0.

    The state is X = (q, v), v = q', of width 2n. The velocity constraints
    A(q) v = 0 hold along every motion, so the accelerations obey their
    derivative :math:`A(q)\, q'' = b(q, v) = -\dot A(q)\, v`. With the mass
    matrix M, the actuation :math:`\tau`, the friction F and the Coriolis and
    centrifugal forces c, the free acceleration is
    :math:`a_{free} = M^{-1} (\tau + F - c)` and

    .. math::
        q'' = a_{free} - M^{-1} A^T (A M^{-1} A^T)^{-1} (A\, a_{free} - b)
            = P_M\, a_{free} + M^{-1} A^T (A M^{-1} A^T)^{-1} b,

    with :math:`P_M = I - M^{-1} A^T (A M^{-1} A^T)^{-1} A`: the acceleration
    closest to :math:`a_{free}` in the M norm among those with A q'' = b
    (Gauss' principle of least constraint). ``acceleration`` is the true q''
    (with F), ``nominal_acceleration`` the model's without F; both satisfy
    A q'' = b to rounding.

    A subclass gives ``coordinates``, ``angles`` (indices into q),
    ``perturbed`` (indices into q perturbed in the training data) and the
    methods ``constraint``, ``basis``, ``mass_matrix``, ``actuation`` and
    ``friction``; ``coriolis`` is zero unless overridden (right for a
    constant M). Every method is batched over the rows of X (or q), any
    number of them.

    Parameters
    ----------
    initial_conditions : array-like of shape (n_trajectories, 2n)
        Admissible states (q, v), A(q) v = 0, from which the true training
        trajectories start (:meth:`admissible_state` builds them).
    test_initial_condition : array-like of shape (2n,)
        Admissible start of the test trajectory.
    dt, train_horizon, n_train, noise, test_horizon
        The data protocol's settings, those of :class:`~sknhgp.systems._base._System`
        (the noise is on y = q'').
    state_noise : float
        Std of the Gaussian perturbation of the coordinates ``perturbed`` of
        q of every training state.
    velocity_noise : float
        Std of the Gaussian perturbation of the velocity's coordinates nu in
        the basis B(q) of ker A(q): the training velocity is
        v = B(q) (nu + noise) at the perturbed q, admissible by construction.

    Examples
    --------
    A skate (a knife edge) coasting against a viscous drag:

    >>> import numpy as np
    >>> from sknhgp.systems import SecondOrderSystem
    >>> class Skate(SecondOrderSystem):
    ...     coordinates, angles, perturbed = ("x", "y", "phi"), (2,), (2,)
    ...     def constraint(self, X):
    ...         c, s, v = np.cos(X[:, 2]), np.sin(X[:, 2]), X[:, 3:]
    ...         A = np.stack([s, -c, 0 * c], 1)[:, None, :]
    ...         return A, -(v[:, 2] * (c * v[:, 0] + s * v[:, 1]))[:, None]
    ...     def basis(self, q):
    ...         c, s, z = np.cos(q[:, 2]), np.sin(q[:, 2]), 0 * q[:, 2]
    ...         return np.stack([np.stack([c, s, z], 1), np.stack([z, z, z + 1], 1)], 2)
    ...     def mass_matrix(self, X):
    ...         return np.broadcast_to(np.diag([1.0, 1.0, 0.5]), (len(X), 3, 3))
    ...     def actuation(self, X):
    ...         return np.zeros((len(X), 3))
    ...     def friction(self, X):
    ...         return -0.1 * X[:, 3:]
    >>> start = (0, 0, 0, 1, 0, 0.5)
    >>> skate = Skate([start], 0.1, 5.0, 20, 0.05, 0.05, 0.01, start, 5.0)
    >>> X, y = skate.training_data(random_state=0)
    >>> X.shape, y.shape
    ((20, 6), (20, 3))
    >>> A, b = skate.constraint(X)
    >>> bool(np.allclose(np.einsum("ikn,in->ik", A, skate.acceleration(X)), b))
    True
    """

    perturbed: tuple[int, ...] = ()
    state_noise: float
    velocity_noise: float

    def _rows(self, X, width, name="X"):
        """The rows of X of ``width`` columns (:func:`rows_of`), the constants checked
        (:func:`check_constants`): a field never computes with a mass of -1."""
        check_constants(self)
        return rows_of(X, width, name)

    def __init__(
        self,
        initial_conditions,
        dt,
        train_horizon,
        n_train,
        state_noise,
        velocity_noise,
        noise,
        test_initial_condition,
        test_horizon,
    ):
        store_parameters(self, locals())

    # -- to be provided by each system
    def constraint(self, X):
        """The pair (A, b): A(q) of shape (N, k, n) and b(q, v) of shape (N, k)."""
        raise missing(self, "constraint(X)")

    def basis(self, q):
        """B(q) of shape (N, n, m), columns spanning ker A(q); q of width n (or 2n)."""
        raise missing(self, "basis(q)")

    def mass_matrix(self, X):
        """M(q) of shape (N, n, n), symmetric positive definite."""
        raise missing(self, "mass_matrix(X)")

    def actuation(self, X):
        """The known generalised forces tau(X), shape (N, n)."""
        raise missing(self, "actuation(X)")

    def friction(self, X):
        """The unknown generalised friction forces F(X), shape (N, n)."""
        raise missing(self, "friction(X)")

    def coriolis(self, X):
        """Coriolis and centrifugal forces c(q, v), shape (N, n): zero for a constant M."""
        return np.zeros((len(X), self.n_coordinates))

    def parametric_constraint(self, **params):
        """A :class:`~sknhgp.constraints.Parametric` computing ``constraint``."""
        raise missing(self, "parametric_constraint(**params)")

    def parametric_metric(self, **params):
        """A :class:`~sknhgp.constraints.Parametric` computing M / m."""
        raise missing(self, "parametric_metric(**params)")

    # -- derived
    def constraint_matrix(self, q):
        """A(q) of shape (N, k, n); q of width n (or 2n: the velocities are ignored)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))[:, : self.n_coordinates]
        return self.constraint(np.hstack([q, np.zeros_like(q)]))[0]

    def admissible_state(self, q, nu):
        """The state X = (q, B(q) nu), shape (N, 2n): admissible for any nu (N, m).
        ``q`` has n columns, or 2n (a state, whose velocity is replaced)."""
        q = self._rows(q, self.n_coordinates, "q")[:, : self.n_coordinates]
        nu = np.atleast_2d(np.asarray(nu, dtype=float))
        B = self.basis(q)
        if nu.shape[-1] != B.shape[2] or len(nu) not in (1, len(q)):
            raise ValueError(
                f"nu must hold {B.shape[2]} coordinates of D_q (one row, or one per q); "
                f"got shape {nu.shape} for {len(q)} configuration(s)"
            )
        return np.hstack([q, _matvec(B, nu)])

    def free_acceleration(self, X, friction=True):
        """a_free = M^{-1} (tau + F - c), shape (N, n); without F if not ``friction``."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        forces = self.actuation(X) - self.coriolis(X)
        if friction:
            forces = forces + self.friction(X)
        return np.linalg.solve(self.mass_matrix(X), forces[..., None])[..., 0]

    def nominal_free_acceleration(self, X):
        """a_free of the model without friction, M^{-1} (tau - c), shape (N, n)."""
        return self.free_acceleration(X, friction=False)

    def constrained_acceleration(self, X, a_free):
        """Gauss' principle: the q'' with A q'' = b closest to ``a_free`` in the M norm."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        A, b = self.constraint(X)
        MinvAT = np.linalg.solve(self.mass_matrix(X), A.transpose(0, 2, 1))
        residual = _matvec(A, a_free) - b
        multipliers = np.linalg.solve(A @ MinvAT, residual[..., None])[..., 0]
        return a_free - _matvec(MinvAT, multipliers)

    def acceleration(self, X):
        """The true q'' (with friction), shape (N, n)."""
        return self.constrained_acceleration(X, self.free_acceleration(X))

    def nominal_acceleration(self, X):
        """q'' of the model without friction, shape (N, n)."""
        return self.constrained_acceleration(X, self.nominal_free_acceleration(X))

    def _admissible(self, states, name):
        """``states`` as a float array of admissible states (q, v), or a ValueError."""
        states = np.asarray(states, dtype=float)
        rows = np.atleast_2d(states)
        n = self.n_coordinates
        if rows.ndim != 2 or rows.shape[1] != 2 * n:
            raise ValueError(
                f"{name} must hold states (q, v) of width 2n = {2 * n}; got shape {states.shape}"
            )
        violation = np.abs(_matvec(self.constraint_matrix(rows[:, :n]), rows[:, n:])).max()
        if violation > 1e-8 * (1.0 + np.abs(rows[:, n:]).max()):
            raise ValueError(
                f"{name} must be admissible, A(q) v = 0; |A(q) v| reaches {violation:.3g}. "
                "Build them with admissible_state(q, nu)."
            )
        return states

    # -- the steps of the shared training_data and test_trajectory
    def _check_training(self):
        check_protocol(self, "train_horizon", "state_noise", "velocity_noise", "noise")

    def _test_start(self):
        return self._admissible(self.test_initial_condition, "test_initial_condition")

    def _run(self, start, t, random_state):
        return rollout_second_order(self.acceleration, start, t), None

    def _starts(self):
        return self._admissible(np.atleast_2d(self.initial_conditions), "initial_conditions")

    def _training_pool(self, rng):
        t = self.time_grid(self.train_horizon, "train_horizon")
        return self._run(self._starts(), t, rng)[0].reshape(-1, 2 * self.n_coordinates)

    def _observe(self, sampled, rng):
        """y = q'' + noise at the sampled states, q perturbed in ``perturbed`` and the
        velocity, written v = B(q) nu in the basis of ker A(q), becoming B(q') (nu +
        noise) at the perturbed q', so A(q') v' = 0 to rounding."""
        n = self.n_coordinates
        B = self.basis(sampled[:, :n])
        BT = B.transpose(0, 2, 1)
        nu = np.linalg.solve(BT @ B, _matvec(BT, sampled[:, n:])[..., None])[..., 0]
        q = sampled[:, :n].copy()
        dims = list(self.perturbed)
        q[:, dims] += self.state_noise * rng.standard_normal((self.n_train, len(dims)))
        nu += self.velocity_noise * rng.standard_normal(nu.shape)
        X = self.admissible_state(q, nu)
        y = self.acceleration(X) + self.noise * rng.standard_normal((self.n_train, n))
        return X, y
