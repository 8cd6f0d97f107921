"""What every system shares: its settings, time grid, training data and test trajectory.

:class:`_System` stores the settings of the data protocol common to all
families and runs ``training_data`` and ``test_trajectory`` once for all of
them; a family (first-order, commanded, second-order, simulated) gives the
steps that differ: how one trajectory is integrated (``_run``), which states
are sampled (``_training_pool``) and how they are observed (``_observe``).
:class:`Trajectory` is the one result of ``test_trajectory``, and
:func:`smooth_commands` the random inputs of every commanded system.
"""

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from sklearn.utils import check_random_state

from .._core._typing import Array, ArrayLike, RandomState
from ._settings import check_constants, check_protocol, draw_rows, positive, starts

# The seed of the commands along the test trajectory: the same for every call.
TEST_SEED = 12345


def rows_of(X: ArrayLike, width: int, name: str = "X") -> Array:
    """X as float rows of at least ``width`` columns (a 1-D X is one row), or a
    ValueError that names it: a system's methods read their columns by index."""
    rows = np.atleast_2d(np.asarray(X, dtype=float))
    if rows.ndim != 2 or rows.shape[1] < width:
        raise ValueError(
            f"{name} must have shape (n_samples, {width}) (or ({width},) for one "
            f"configuration; further columns, such as inputs, are ignored); got shape "
            f"{np.shape(X)}"
        )
    return rows


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A test trajectory: its times, states and, if the system is commanded, commands.

    It is what ``test_trajectory`` returns, for every system. It unpacks,
    indexes and has the length of the tuple ``test_trajectory`` returned
    before it had a name: ``t, states = trajectory`` without commands, and
    ``t, commands, states = trajectory`` with them (so ``trajectory[1]`` is
    the states of the one and the commands of the other, and
    ``_, *_, states = trajectory`` the states of both). Two trajectories are
    equal only if they are the same object: compare their arrays.

    Attributes
    ----------
    t : ndarray of shape (n_times,)
        The time grid, step ``dt``.
    states : ndarray of shape (n_times, n)
        The states along it: q (n = n_coordinates), or (q, v) for a
        second-order system (n = 2 n_coordinates).
    commands : ndarray of shape (n_times, p), or None
        The commands applied at those times; None for a system without.

    Examples
    --------
    >>> from sknhgp.systems import CommandedUnicycle, Unicycle
    >>> trajectory = Unicycle(test_horizon=1.0).test_trajectory()
    >>> trajectory.states.shape, trajectory.commands is None
    ((21, 3), True)
    >>> t, states = trajectory
    >>> t, commands, states = CommandedUnicycle(test_horizon=1.0).test_trajectory()
    >>> commands.shape, states.shape
    ((21, 2), (21, 3))
    """

    t: Array
    states: Array
    commands: Array | None = None

    def _values(self) -> tuple[Array, ...]:
        if self.commands is None:
            return self.t, self.states
        return self.t, self.commands, self.states

    def __iter__(self) -> Iterator[Array]:
        return iter(self._values())

    def __getitem__(self, index):
        return self._values()[index]

    def __len__(self) -> int:
        return len(self._values())


def smooth_commands(t, centre, amplitude, random_state=None):
    """Smooth random inputs on the times t, shape (n_times, p): each input the
    mean of three sinusoids of random frequency in (0.2, 1.5) and phase, about
    ``centre`` and within ``amplitude``."""
    rng = check_random_state(random_state)
    t = np.asarray(t, dtype=float)[:, None]
    p = len(centre)
    frequencies = rng.uniform(0.2, 1.5, (3, p))
    phases = rng.uniform(0, 2 * np.pi, (3, p))
    waves = np.sin(t[:, :, None] * frequencies.T[None] + phases.T[None]).mean(axis=2)
    return np.asarray(centre) + np.asarray(amplitude) * waves


class _System:
    """The base of every system: the shared settings, ``training_data`` and ``test_trajectory``.

    Every system takes these settings (its data protocol), with those of its
    family and its own, in an explicit ``__init__`` signature, and stores each
    of them as given under its name (``_core._parameters.store_parameters``);
    they are checked where they are used.

    Parameters
    ----------
    initial_conditions : array-like of shape (n_trajectories, n)
        Starts of the training trajectories.
    dt : float
        Time step of the sampled trajectories.
    train_horizon : float
        Length of each training trajectory.
    n_train : int
        Number of training samples, drawn without replacement from all
        sampled states of all training trajectories.
    noise : float
        Std of the ambient observation noise on y.
    test_initial_condition : array-like of shape (n,)
        Start of the test trajectory.
    test_horizon : float
        Length of the test trajectory.
    """

    coordinates: tuple[str, ...] = ()
    angles: tuple[int, ...] = ()
    _positive: tuple[str, ...] = ()  # the constants that must be above 0 (a radius, a mass)

    # the shared settings, as given
    initial_conditions: ArrayLike
    dt: float
    train_horizon: float
    n_train: int
    noise: float
    test_initial_condition: ArrayLike
    test_horizon: float

    @property
    def n_coordinates(self) -> int:
        return len(self.coordinates)

    def time_grid(self, horizon: float, name: str = "horizon") -> Array:
        """Times 0, dt, ..., horizon of a sampled trajectory: ``horizon`` (the
        setting or argument ``name``) must be a multiple of dt, the step the
        samples are taken at (and a scorer given ``dt`` assumes)."""
        if positive(horizon, name) < positive(self.dt, "dt"):
            raise ValueError(f"{name} = {horizon!r} is shorter than dt = {self.dt!r}")
        samples = int(round(horizon / self.dt))
        if not np.isclose(samples * self.dt, horizon, rtol=1e-9, atol=0.0):
            raise ValueError(
                f"{name} = {horizon!r} must be a multiple of dt = {self.dt!r}: the "
                f"trajectories are sampled every dt (e.g. {name} = {samples * self.dt:g})"
            )
        return np.asarray(self.dt * np.arange(samples + 1), dtype=np.float64)

    def _states(self, X: ArrayLike) -> Array:
        """The state columns of X (q of X = [q, u]); a 1-D X is one configuration,
        and X without a column of q is refused by name; and the system's constants
        checked (:func:`check_constants`): a field never computes with a radius of -1."""
        check_constants(self)
        return rows_of(X, self.n_coordinates)[:, : self.n_coordinates]

    def training_data(self, random_state: RandomState = None) -> tuple[Array, Array]:
        """Noisy observations at states sampled along true training trajectories.

        ``n_train`` states are drawn without replacement from the trajectories
        from ``initial_conditions`` (driven by random commands if the system
        is commanded), then observed: the class says how (which coordinates
        are perturbed, what y is).

        Parameters
        ----------
        random_state : int, RandomState instance or None
            Seeds the commands, the subsampling, the perturbation and the noise.

        Returns
        -------
        X : ndarray of shape (n_train, n_features)
            The training inputs: q, [q, u] with the commands u applied there,
            (q, v) or [q, v, u] for a second-order system.
        y : ndarray of shape (n_train, n_coordinates)
            The observed velocities q' (or accelerations q'') plus noise.
        """
        self._check_training()
        rng = check_random_state(random_state)
        sampled = draw_rows(rng, self._training_pool(rng), self.n_train)
        return self._observe(sampled, rng)

    def test_trajectory(self) -> Trajectory:
        """The true trajectory from ``test_initial_condition``, under fixed test commands.

        Returns
        -------
        Trajectory
            Its times ``t`` (n_times,), ``states`` ((q, v) for a second-order
            system) and ``commands`` (None for a system without). It unpacks
            as ``t, states`` without commands and ``t, commands, states`` with
            them; the commands are the same at every call.
        """
        self._check_test()
        start = self._test_start()
        t = self.time_grid(self.test_horizon, "test_horizon")
        states, commands = self._run(start, t, TEST_SEED)
        return Trajectory(t, states, commands)

    # -- the steps a family gives
    def _check_training(self):
        """Check the settings ``training_data`` reads, before it draws anything."""
        check_protocol(self, "train_horizon", "noise")

    def _check_test(self):
        """Check the settings ``test_trajectory`` reads."""
        check_protocol(self, "test_horizon")

    def _test_start(self) -> Array:
        start = starts(self.test_initial_condition, self.n_coordinates, "test_initial_condition")
        if start.ndim != 1:
            raise ValueError(f"test_initial_condition must be one state; got shape {start.shape}")
        return start

    def _run(self, start: ArrayLike, t: Array, random_state: RandomState):
        """One true trajectory (or a batch) from ``start`` on the times ``t``:
        (states, commands), commands drawn from ``random_state`` (None if the
        system has no commands)."""
        raise NotImplementedError

    def _training_pool(self, rng) -> Array:
        """The states of the training trajectories, one a row, to draw from."""
        raise NotImplementedError

    def _observe(self, sampled: Array, rng) -> tuple[Array, Array]:
        """The training pair (X, y) of the drawn states ``sampled``."""
        raise NotImplementedError
