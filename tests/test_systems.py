"""Systems: textbook constraints, A B = 0 and the rank; data; FromBasis."""

import pickle

import numpy as np
import pytest
from sklearn.base import clone

from sknhgp import NonholonomicGPRegressor
from sknhgp.constraints import FromBasis
from sknhgp.systems import (
    ChaplyginSleigh,
    CommandedCar,
    CommandedSystem,
    CommandedUnicycle,
    KinematicCar,
    NonholonomicIntegrator,
    NonholonomicSystem,
    SecondOrderUnicycle,
    TorqueDrivenRollingDisk,
    Unicycle,
    VerticalRollingDisk,
)

SYSTEMS = {
    "disk": (VerticalRollingDisk(), 2),
    "disk R=0.5": (VerticalRollingDisk(radius=0.5), 2),
    "unicycle": (Unicycle(), 1),
    "sleigh": (ChaplyginSleigh(), 1),
    "car": (KinematicCar(), 2),
    "integrator": (NonholonomicIntegrator(), 1),
}


def states(system, n=50, seed=0):
    return np.random.default_rng(seed).uniform(-4, 4, size=(n, system.n_coordinates))


@pytest.mark.parametrize("name", SYSTEMS)
def test_constraint_annihilates_basis_and_ranks_are_right(name):
    system, k = SYSTEMS[name]
    X = states(system)
    A, B = system.constraint(X), system.basis(X)
    n = system.n_coordinates
    assert A.shape == (50, k, n) and B.shape == (50, n, n - k)
    assert np.abs(np.einsum("ikn,inm->ikm", A, B)).max() < 1e-12
    assert all(np.linalg.matrix_rank(a) == k for a in A)
    assert all(np.linalg.matrix_rank(b) == n - k for b in B)
    for field in (system.true_field, system.nominal_field):
        assert np.abs(np.einsum("ikn,in->ik", A, field(X))).max() < 1e-12


def test_textbook_constraints():
    q = np.array([[0.3, -0.2, 0.7, 1.1]])
    phi, theta, psi = 0.7, 0.7, 1.1
    np.testing.assert_allclose(
        VerticalRollingDisk(radius=2.0).constraint(q)[0],
        [[1, 0, 0, -2 * np.cos(phi)], [0, 1, 0, -2 * np.sin(phi)]],
    )
    np.testing.assert_allclose(Unicycle().constraint(q[:, :3])[0], [[np.sin(phi), -np.cos(phi), 0]])
    np.testing.assert_allclose(
        ChaplyginSleigh(a=0.4).constraint(q[:, :3])[0], [[-np.sin(theta), np.cos(theta), -0.4]]
    )
    np.testing.assert_allclose(NonholonomicIntegrator().constraint(q[:, :3])[0], [[-0.2, -0.3, 1]])
    car = KinematicCar(length=2.0).constraint(q)[0]
    np.testing.assert_allclose(
        car[1], [np.sin(theta + psi), -np.cos(theta + psi), -2 * np.cos(psi), 0]
    )


def test_rolling_disk_is_the_papers():
    disk = VerticalRollingDisk()
    q = np.array([[0.0, 0.0, 0.4, -1.3]])
    phi, theta = 0.4, -1.3
    nu1 = 1.0 + 0.10 * np.sin(phi) + 0.06 * np.cos(theta)
    nu1 += 0.18 * (0.60 * np.sin(phi - theta) + 0.25 * np.cos(2 * theta))
    nu2 = 0.35 + 0.08 * np.cos(phi) - 0.05 * np.sin(theta)
    nu2 += 0.18 * (0.50 * np.cos(phi + theta) - 0.20 * np.sin(2 * phi))
    np.testing.assert_allclose(
        disk.true_field(q)[0], [np.cos(phi) * nu1, np.sin(phi) * nu1, nu2, nu1]
    )
    # the paper's explicit projector for R = 1 (section V)
    c, s = np.cos(phi), np.sin(phi)
    P = np.array(
        [
            [c * c / 2, s * c / 2, 0, c / 2],
            [s * c / 2, s * s / 2, 0, s / 2],
            [0, 0, 1, 0],
            [c / 2, s / 2, 0, 0.5],
        ]
    )
    B = disk.basis(q)[0]
    np.testing.assert_allclose(B @ np.linalg.solve(B.T @ B, B.T), P, atol=1e-15)


@pytest.mark.parametrize("name", ["disk", "unicycle", "car"])
def test_training_data_follow_the_protocol(name):
    system, _ = SYSTEMS[name]
    X, y = system.training_data(random_state=0)
    assert X.shape == y.shape == (system.n_train, system.n_coordinates)
    residual = y - system.true_field(X)
    assert np.std(residual) == pytest.approx(system.noise, rel=0.15)
    X2, y2 = system.training_data(random_state=0)
    np.testing.assert_array_equal(X, X2)
    np.testing.assert_array_equal(y, y2)
    t, q = system.test_trajectory()
    assert q.shape == (len(t), system.n_coordinates)
    np.testing.assert_allclose(q[0], system.test_initial_condition)
    np.testing.assert_allclose(t[1] - t[0], system.dt)


def test_observe_at_sampled_state():
    disk = VerticalRollingDisk(observe_at_perturbed=False, noise=0.0)
    X, y = disk.training_data(random_state=0)
    assert np.abs(y - disk.true_field(X)).max() > 1e-3  # X is perturbed, y is not


@pytest.mark.parametrize("name", SYSTEMS)
def test_from_basis_gives_the_same_distribution(name):
    system, _ = SYSTEMS[name]
    X = states(system, 20)
    A = FromBasis(system.basis)(X)
    B = system.basis(X)
    assert np.abs(np.einsum("ikn,inm->ikm", A, B)).max() < 1e-12
    P_from_basis = np.eye(system.n_coordinates) - np.linalg.pinv(A) @ A
    A_true = system.constraint(X)
    P_true = np.eye(system.n_coordinates) - np.linalg.pinv(A_true) @ A_true
    np.testing.assert_allclose(P_from_basis, P_true, atol=1e-12)
    # no samples: no rows, of the right width (a reshape error before)
    assert FromBasis(system.basis)(X[:0]).shape[::2] == (0, system.n_coordinates)


def test_from_basis_with_changing_rank():
    def basis(X):
        B = np.zeros((len(X), 3, 2))
        B[:, 0, 0] = 1.0
        B[:, 1, 1] = X[:, 0]  # vanishes at x = 0: rank drops to 1
        return B

    X = np.array([[0.0], [1.0]])
    A = FromBasis(basis)(X)
    assert A.shape == (2, 2, 3)
    assert [np.linalg.matrix_rank(a) for a in A] == [2, 1]
    assert np.abs(np.einsum("ikn,inm->ikm", A, basis(X))).max() < 1e-15


def test_system_methods_survive_clone_and_pickle():
    disk = VerticalRollingDisk(radius=0.7)
    X, y = disk.training_data(random_state=0)
    for constraint in (disk.constraint, FromBasis(disk.basis)):
        gp = NonholonomicGPRegressor(constraint=constraint, alpha=1e-3).fit(X[:40], y[:40])
        copy = pickle.loads(pickle.dumps(gp))
        np.testing.assert_array_equal(copy.predict(X[40:50]), gp.predict(X[40:50]))
        clone(gp).fit(X[:40], y[:40])


class _Bare(CommandedSystem):
    """A commanded subclass that names its columns and ranges but no methods."""

    coordinates, inputs = ("x", "y", "z"), ("a", "b")
    command_centre, command_amplitude = (0.0, 0.0), (1.0, 1.0)


class _NoRanges(CommandedUnicycle):
    command_centre, command_amplitude = (), ()


class _ShortRanges(CommandedUnicycle):
    command_amplitude = (1.0,)


def _bare():
    return _Bare((1.0, 1.0), 0.0, [(0, 0, 0)], 0.1, 1.0, 5, 0.01, (0, 0, 0), 1.0)


ROBOT_X = CommandedUnicycle().training_data(random_state=0)[0]  # [x, y, phi, v, w]


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: CommandedUnicycle(noise=np.nan).training_data(0), "noise must be a finite"),
        (lambda: CommandedUnicycle(noise=-0.1).training_data(0), "noise must be a finite"),
        (lambda: Unicycle(noise=np.nan).training_data(0), "noise must be a finite"),
        (lambda: Unicycle(state_noise=np.inf).training_data(0), "state_noise must be"),
        # one input column missing: the other must not be read in its place
        (lambda: CommandedUnicycle().field(ROBOT_X[:, :4]), r"X must be \[q, u\], 3 state and 2"),
        (lambda: CommandedUnicycle().field(ROBOT_X[:, :3]), r"X must be \[q, u\]"),
        (lambda: CommandedUnicycle().nominal_field(ROBOT_X[:, :4]), r"X must be \[q, u\]"),
        (lambda: CommandedUnicycle(gains=(1.0,)).field(ROBOT_X), "gains must be 2 finite"),
        (lambda: CommandedUnicycle(gains=(1, 1, 1)).training_data(0), "gains must be 2"),
        (lambda: CommandedUnicycle(gains=(1, np.nan)).field(ROBOT_X), "gains must be 2 finite"),
        (lambda: CommandedUnicycle(dt=0).training_data(0), "dt must be a positive"),
        (lambda: CommandedUnicycle(dt=-0.1).test_trajectory(), "dt must be a positive"),
        (lambda: Unicycle(dt=0).training_data(0), "dt must be a positive"),
        (lambda: Unicycle(test_horizon=0.0).test_trajectory(), "test_horizon must be"),
        (lambda: CommandedUnicycle(train_horizon=0.01).training_data(0), "shorter than dt"),
        (lambda: CommandedCar(length=0).training_data(0), "length must be a positive"),
        (lambda: CommandedCar(length=0).constraint(np.zeros((1, 6))), "length must be"),
        (lambda: KinematicCar(length=0).training_data(0), "length must be a positive"),
        (lambda: KinematicCar(length=np.nan).basis(np.zeros((1, 4))), "length must be"),
        (lambda: CommandedUnicycle(n_train=10_000).training_data(0), "n_train = 10000 is above"),
        (lambda: Unicycle(n_train=10_000).training_data(0), "n_train = 10000 is above"),
        (lambda: Unicycle(n_train=0).training_data(0), "n_train must be a positive integer"),
        (lambda: _NoRanges().training_data(0), "command_centre must be 2 finite"),
        (lambda: _ShortRanges().test_trajectory(), "command_amplitude must be 2 finite"),
    ],
)
def test_bad_settings_of_a_system_are_named(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_a_subclass_missing_its_methods_is_told_which():
    with pytest.raises(NotImplementedError, match="_Bare must define drift"):
        _bare().training_data(0)
    with pytest.raises(NotImplementedError, match="_Bare must define constraint"):
        _bare().constraint(np.zeros((1, 5)))
    with pytest.raises(
        NotImplementedError, match="Skate must define nominal_velocity.*NonholonomicSystem"
    ):
        type("Skate", (NonholonomicSystem,), {"coordinates": ("x",)})(
            [(0,)], 0.1, 1.0, 5, 0.0, 0.0, True, (0,), 1.0
        ).training_data(0)


def test_the_second_order_systems_name_their_settings_too():
    with pytest.raises(ValueError, match="velocity_noise must be"):
        SecondOrderUnicycle(velocity_noise=np.nan).training_data(0)
    with pytest.raises(ValueError, match="n_train = 10000 is above"):
        TorqueDrivenRollingDisk(n_train=10_000).training_data(0)
    with pytest.raises(ValueError, match="gains must be 2 finite"):
        TorqueDrivenRollingDisk(gains=(1.0,)).training_data(0)


def test_the_test_trajectory_is_kept_until_the_system_changes(monkeypatch):
    import sknhgp.systems as systems

    disk = VerticalRollingDisk(test_horizon=3.0)
    t, q = disk.test_trajectory()
    expected = systems.rollout(disk.true_field, np.asarray(disk.test_initial_condition, float), t)
    np.testing.assert_array_equal(q, expected)
    calls = []
    monkeypatch.setattr(systems, "rollout", lambda *a, **k: calls.append(a) or expected)
    for _ in range(3):  # kept: no rollout, and fresh copies the caller may change
        t_again, q_again = disk.test_trajectory()
        np.testing.assert_array_equal(q_again, q)
        np.testing.assert_array_equal(t_again, t)
        q_again[...], t_again[...] = np.nan, np.nan
    copy = pickle.loads(pickle.dumps(disk))  # what a joblib worker gets: kept too
    np.testing.assert_array_equal(copy.test_trajectory()[1], q)
    assert calls == []
    monkeypatch.undo()
    # any change of an attribute, also inside one, integrates again
    for change in (
        lambda d: setattr(d, "test_horizon", 2.0),
        lambda d: setattr(d, "radius", 0.5),
        lambda d: setattr(d, "test_initial_condition", np.array([0.0, 0.0, 0.2, 0.1])),
    ):
        changed = pickle.loads(pickle.dumps(disk))
        change(changed)
        t_new, q_new = changed.test_trajectory()
        start = np.asarray(changed.test_initial_condition, float)
        np.testing.assert_array_equal(q_new, systems.rollout(changed.true_field, start, t_new))
    changed.test_initial_condition[3] = 0.3
    t_new, q_new = changed.test_trajectory()
    assert q_new[0, 3] == 0.3
    # a subclass with another field is another system, even with the same attributes
    Other = type("Other", (VerticalRollingDisk,), {"disturbance": lambda self, X: 0 * X[:, :2]})
    other = Other(test_horizon=3.0)
    other.__dict__["_test_trajectory"] = disk.__dict__["_test_trajectory"]
    np.testing.assert_array_equal(
        other.test_trajectory()[1], systems.rollout(other.true_field, q[0], t)
    )
    assert not np.array_equal(other.test_trajectory()[1], q)


def test_a_system_that_does_not_pickle_integrates_its_test_trajectory_every_time():
    disk = VerticalRollingDisk(test_horizon=2.0)
    disk.note = lambda: None  # an attribute that does not pickle
    first, second = disk.test_trajectory()[1], disk.test_trajectory()[1]
    np.testing.assert_array_equal(first, second)
    assert "_test_trajectory" not in disk.__dict__


def test_the_rolling_disks_basis_is_its_two_columns():
    disk = VerticalRollingDisk(radius=0.7)
    X = np.random.default_rng(0).uniform(-4, 4, size=(20, 4))
    for Z in (X, X.astype(np.float32), np.round(X).astype(int), X[:1], X[:0]):
        # in float64 whatever Z's dtype (float32 angles are not cosined in float32)
        phi, zero, one = Z[:, 2].astype(np.float64), np.zeros(len(Z)), np.ones(len(Z))
        roll = np.stack([0.7 * np.cos(phi), 0.7 * np.sin(phi), zero, one], 1)
        turn = np.stack([zero, zero, one, zero], 1)
        B = disk.basis(Z)
        assert B.dtype == np.float64 and B.flags.c_contiguous
        np.testing.assert_array_equal(B, np.stack([roll, turn], axis=2))


@pytest.mark.parametrize(
    "make, call, match",
    [
        (
            lambda: VerticalRollingDisk(initial_conditions=[(0, 0, 0.2)]),
            "training_data",
            "initial_conditions must hold at least one state of 4 coordinates",
        ),
        (
            lambda: Unicycle(test_initial_condition=(0, 0)),
            "test_trajectory",
            "test_initial_condition must hold at least one state of 3 coordinates",
        ),
        (
            lambda: Unicycle(initial_conditions=[(0, np.nan, 0)]),
            "training_data",
            "initial_conditions must be finite",
        ),
        (
            lambda: CommandedUnicycle(initial_conditions=[(0, 0)]),
            "training_data",
            "initial_conditions must hold at least one state of 3 coordinates",
        ),
        (  # no start at all: an unpacking error, a concatenation of nothing
            lambda: CommandedUnicycle(initial_conditions=np.zeros((0, 3))),
            "training_data",
            "initial_conditions must hold at least one state",
        ),
        (
            lambda: VerticalRollingDisk(initial_conditions=np.zeros((0, 4))),
            "training_data",
            "initial_conditions must hold at least one state",
        ),
        (
            lambda: Unicycle(test_initial_condition=[(0, 0, 0), (1, 1, 1)]),
            "test_trajectory",
            "test_initial_condition must be one state",
        ),
    ],
    ids=lambda value: value if isinstance(value, str) else None,
)
def test_starts_of_the_wrong_width_are_named(make, call, match):
    # they were an IndexError, or an error of the field or of the control
    with pytest.raises(ValueError, match=match):
        getattr(make(), call)()


@pytest.mark.parametrize("name", [*SYSTEMS, "second-order unicycle"])
def test_a_single_configuration_is_one_sample_and_missing_columns_are_named(name):
    """A 1-D q is one configuration in every method, as in true_field (it was read
    as n samples by some, an IndexError in others); X without a column of the
    state is refused by name (it was read past its end or accepted); further
    columns (inputs) are ignored."""
    if name == "second-order unicycle":
        system = SecondOrderUnicycle()
        width = 2 * system.n_coordinates
        methods = ["constraint", "mass_matrix", "basis", "friction"]
    else:
        system, _ = SYSTEMS[name]
        width = system.n_coordinates
        methods = ["constraint", "basis", "nominal_field", "true_field"]
    X = np.random.default_rng(0).uniform(-1, 1, size=(4, width))
    for method in methods:
        call = getattr(system, method)
        batched = call(X)
        batched = batched[0] if isinstance(batched, tuple) else batched
        single = call(X[1])
        single = single[0] if isinstance(single, tuple) else single
        assert single.shape == (1, *batched.shape[1:])
        # one row and four may take different SIMD paths of cos/sin: an ulp apart
        ulps = 4 * np.finfo(float).eps * max(np.abs(batched).max(), 1.0)
        np.testing.assert_allclose(single[0], batched[1], rtol=0, atol=ulps)
        wider = call(np.hstack([X, np.ones((4, 2))]))
        np.testing.assert_array_equal(wider[0] if isinstance(wider, tuple) else wider, batched)
        needed = system.n_coordinates if method in ("basis", "mass_matrix") else width
        with pytest.raises(ValueError, match=rf"must have shape \(n_samples, {needed}\)"):
            call(X[:, : needed - 1])


@pytest.mark.parametrize(
    "system, call, name",
    [
        (Unicycle(dt=0.4, test_horizon=1.0), "test_trajectory", "test_horizon"),
        (ChaplyginSleigh(dt=0.05, train_horizon=0.12), "training_data", "train_horizon"),
        (CommandedUnicycle(dt=0.3, train_horizon=1.0), "training_data", "train_horizon"),
    ],
    ids=["test", "train", "commanded"],
)
def test_a_horizon_off_the_grid_of_dt_is_refused(system, call, name):
    """The samples are dt apart (a RolloutErrorScorer given system.dt assumes it):
    a grid rounded to end at the horizon would have another step."""
    with pytest.raises(ValueError, match=f"{name} = .* must be a multiple of dt"):
        getattr(system, call)()


@pytest.mark.parametrize(
    "system, match",
    [
        (SecondOrderUnicycle(mass=0.0), "mass must be a positive"),
        (SecondOrderUnicycle(inertia=-1.0), "inertia must be a positive"),
        (VerticalRollingDisk(radius=np.nan), "radius must be a finite number"),
        (VerticalRollingDisk(Omega=[1.0, 2.0]), "Omega must be a finite number"),
        (ChaplyginSleigh(a="0.5"), "a must be a finite number"),
        (KinematicCar(length=0.0), "length must be a positive"),
    ],
    ids=["mass", "inertia", "radius", "Omega", "a", "length"],
)
def test_physical_constants_are_checked_by_name(system, match):
    """Not a singular matrix, a broadcast error or accelerations of 1e8 later on;
    by the fields too (a disk of radius -1 rolled backwards in silence: found by
    an outside probe)."""
    with pytest.raises(ValueError, match=match):
        system.training_data(random_state=0)
    with pytest.raises(ValueError, match=match):
        system.test_trajectory()
    X = np.zeros((3, 2 * len(system.coordinates)))  # wide enough for (q, q') and for q
    fields = ("true_field", "nominal_field", "constraint", "acceleration", "nominal_acceleration")
    for name in (field for field in fields if hasattr(system, field)):
        with pytest.raises(ValueError, match=match):
            getattr(system, name)(X[:, : len(system.coordinates)] if "field" in name else X)
    with pytest.raises(ValueError, match=match):
        system.basis(X[:, : len(system.coordinates)])
