"""Constraint discovery: A(q) learned from states and noisy velocities."""

import pickle
import re
import warnings

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.linalg import null_space, subspace_angles
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning, NotFittedError
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C
from sklearn.utils._param_validation import InvalidParameterError

from _reference import CHECKS_THAT_FIT_ONE_COLUMN, parametrize_with_checks, violation
from sknhgp import AdaptedCoordinatesGPRegressor, NonholonomicGPRegressor
from sknhgp.constraints import (
    ConstraintDiscovery,
    DiscoveredBasis,
    DiscoveredConstraint,
    TrigonometricLibrary,
)
from sknhgp.constraints._formatting import _format_vector
from sknhgp.constraints._search import _basis, _energy, _unit_coefficients
from sknhgp.systems import (
    ChaplyginSleigh,
    KinematicCar,
    OmnidirectionalRobot,
    Unicycle,
    VerticalRollingDisk,
)

UNICYCLE, DISK, OMNI = Unicycle(), VerticalRollingDisk(), OmnidirectionalRobot()


def largest_angle(discovered, true, states):
    return max(
        subspace_angles(null_space(a), null_space(b)).max()
        for a, b in zip(discovered(states), true(states))
    )


def discover(system, seed, **kwargs):
    library = kwargs.pop("library", TrigonometricLibrary(angles=list(system.angles)))
    X, y = system.training_data(random_state=seed)
    return ConstraintDiscovery(library, coordinates=system.coordinates, **kwargs).fit(X, y), X, y


@pytest.mark.parametrize("seed", [0, 1])
def test_the_unicycle_and_the_disk_at_the_papers_noise(seed):
    for system, k in ((UNICYCLE, 1), (DISK, 2)):
        discovery, _, _ = discover(system, seed)
        assert discovery.n_constraints_ == k
        states = system.test_trajectory()[1][::20]
        assert largest_angle(discovery, system.constraint, states) < 0.05
        assert len(discovery.equations_) == k and all(" = 0" in e for e in discovery.equations_)
        assert discovery.log_marginal_likelihoods_[k] == max(
            discovery.log_marginal_likelihoods_.values()
        )


def test_noise_free_data_give_the_constraint_to_rounding():
    X = np.random.default_rng(0).uniform(-3, 3, (80, 3))
    y = UNICYCLE.true_field(X)
    discovery = ConstraintDiscovery(
        TrigonometricLibrary(angles=[2]), noise=1e-6, coordinates=UNICYCLE.coordinates
    ).fit(X, y)
    assert discovery.n_constraints_ == 1
    assert largest_angle(discovery, UNICYCLE.constraint, X) < 1e-8
    assert discovery.equations_ == ["sin(phi)*x' - cos(phi)*y' = 0"]


def test_a_free_system_has_no_constraint_and_gives_the_standard_gp():
    discovery, X, y = discover(OMNI, 0)
    assert discovery.n_constraints_ == 0 and discovery.equations_ == []
    kernel = C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2)
    # at fixed hyperparameters (two optimisations of likelihoods summed in another
    # order may stop 1e-6 apart): the same likelihood and gradient, the same posterior
    free = NonholonomicGPRegressor(kernel, optimizer=None).fit(X, y)
    found = NonholonomicGPRegressor(kernel, constraint=discovery.constraint_, optimizer=None)
    found.fit(X, y)
    np.testing.assert_allclose(found.predict(X[:10]), free.predict(X[:10]), atol=1e-10)
    for theta in (kernel.theta, kernel.theta + 0.3):
        value, gradient = found.log_marginal_likelihood(theta, eval_gradient=True)
        free_value, free_gradient = free.log_marginal_likelihood(theta, eval_gradient=True)
        assert value == pytest.approx(free_value, rel=1e-10)
        np.testing.assert_allclose(gradient, free_gradient, rtol=1e-8, atol=1e-8 * abs(value))


def test_the_discovered_constraint_is_a_constraint_for_any_estimator():
    discovery, X, y = discover(UNICYCLE, 0)
    kernel = C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2)
    for constraint in (discovery, discovery.constraint_):
        gp = NonholonomicGPRegressor(kernel, constraint=constraint).fit(X, y)
        assert violation(discovery(X[:20]), gp.predict(X[:20])) < 1e-12
    # frozen: it survives clone (GridSearchCV) and pickle; the discovery itself refits
    gp = clone(NonholonomicGPRegressor(kernel, constraint=discovery.constraint_)).fit(X, y)
    assert violation(discovery(X[:20]), gp.predict(X[:20])) < 1e-12
    copy = pickle.loads(pickle.dumps(discovery.constraint_))
    np.testing.assert_array_equal(copy(X), discovery(X))
    assert "sin(phi)*x'" in repr(discovery.constraint_)
    with pytest.raises(NotFittedError, match="constraint_"):
        clone(discovery)(X)


def test_a_library_that_cannot_represent_the_constraint_says_so():
    discovery, _, _ = discover(UNICYCLE, 0, library=TrigonometricLibrary())  # constants only
    assert discovery.n_constraints_ == 0
    assert any("library cannot represent it" in note for note in discovery.identifiability_)
    assert "library cannot represent it" in discovery.report()
    # a relation exists, with two terms: too few allowed is said as such
    discovery, _, _ = discover(UNICYCLE, 0, max_terms=1)
    assert discovery.n_constraints_ == 0
    assert any("raise max_terms" in note for note in discovery.identifiability_)


def test_what_the_data_cannot_decide_is_reported():
    X, y = UNICYCLE.training_data(random_state=0)
    y = y.copy()
    y[:, 2] = 0.01 * np.random.default_rng(0).normal(size=len(y))  # phi' never excited
    library = TrigonometricLibrary(angles=[2], degree=2)  # cos^2 + sin^2 = 1: dependent
    with pytest.warns(UserWarning, match="involves phi'"):  # the row phi' = 0 reads it
        discovery = ConstraintDiscovery(library, coordinates=UNICYCLE.coordinates).fit(X, y)
    notes = " ".join(discovery.identifiability_)
    assert "phi' stays within the noise" in notes
    assert "were dropped" in notes  # one of 1, cos^2, sin^2
    assert len(discovery.library_names_) == len(library.names(UNICYCLE.coordinates)) - 1


def test_an_imposed_number_of_constraints():
    discovery, _, _ = discover(DISK, 0, n_constraints=1)
    assert discovery.n_constraints_ == 1 and list(discovery.log_marginal_likelihoods_) == [1]


def test_bad_input_is_named():
    X, y = UNICYCLE.training_data(random_state=0)
    library = TrigonometricLibrary(angles=[2])
    bad = X.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        ConstraintDiscovery(library).fit(bad, y)
    with pytest.raises(ValueError, match="too few samples for the library"):
        ConstraintDiscovery(TrigonometricLibrary(angles=[2], degree=3)).fit(X[:30], y[:30])
    with pytest.raises(ValueError, match="n >= 2"):
        ConstraintDiscovery(library).fit(X, y[:, 0])
    with pytest.raises(ValueError, match=r"library\(X\) must return an array of shape"):
        ConstraintDiscovery(lambda X: np.ones(len(X))).fit(X, y)
    with pytest.raises(ValueError, match=r"library\(X\) raised ZeroDivisionError"):
        ConstraintDiscovery(lambda X: 1 / 0).fit(X, y)
    with pytest.raises(ValueError, match=r"library\(X\) returned NaN"):
        ConstraintDiscovery(lambda X: np.full((len(X), 2), np.nan)).fit(X, y)
    with pytest.raises(InvalidParameterError):
        ConstraintDiscovery(library, noise=-1.0).fit(X, y)
    with pytest.raises(ValueError, match="only 0 candidate relations"):
        ConstraintDiscovery(TrigonometricLibrary(), n_constraints=1).fit(X, y)
    with pytest.raises(ValueError, match="coordinates must name every column"):
        ConstraintDiscovery(library, coordinates=["x", "y"]).fit(X, y)
    with pytest.raises(ValueError, match="n_constraints must be less than n = 3"):
        ConstraintDiscovery(library, n_constraints=3).fit(X, y)
    flat = X.copy()
    flat[:, 2] = 0.0
    with pytest.raises(ValueError, match=r"every function of library\(X\) is zero"):
        ConstraintDiscovery(lambda X: np.sin(X[:, 2:3])).fit(flat, y)

    class FewerDegrees(TrigonometricLibrary):
        def degrees(self):
            return super().degrees()[:-1]

    class FewerNames(TrigonometricLibrary):
        def names(self, coordinates):
            return super().names(coordinates)[:-1]

    with pytest.raises(ValueError, match=r"library.degrees\(\) must give one degree"):
        ConstraintDiscovery(FewerDegrees(angles=[2])).fit(X, y)
    with pytest.raises(ValueError, match=r"library.names\(coordinates\) must give one name"):
        ConstraintDiscovery(FewerNames(angles=[2])).fit(X, y)
    ConstraintDiscovery(library, max_terms=9).fit(X, y)  # 9 terms: 511 supports, allowed
    big = TrigonometricLibrary(angles=[0, 1, 2], degree=2)  # 28 functions, 84 terms
    with pytest.raises(ValueError, match="supports to try"):
        # twice the samples, moved a little (exact repeats would be dropped)
        ConstraintDiscovery(big, max_terms=5).fit(np.vstack([X, X + 1e-3]), np.vstack([y, y]))


def test_a_failed_refit_leaves_the_discovery_as_it_was():
    discovery, X, y = discover(UNICYCLE, 0)
    before = {k: v for k, v in discovery.__dict__.items()}
    with pytest.raises(ValueError):
        discovery.fit(X[:, :2], np.full_like(y, np.nan))
    assert discovery.__dict__.keys() == before.keys()
    assert all(discovery.__dict__[k] is v for k, v in before.items())


def test_the_library():
    library = TrigonometricLibrary(angles=[1], polynomial=[0], degree=2)
    assert library.names(["x", "a"]) == [
        "1", "x", "cos(a)", "sin(a)", "x*x", "x*cos(a)", "x*sin(a)",
        "cos(a)*cos(a)", "cos(a)*sin(a)", "sin(a)*sin(a)",
    ]  # fmt: skip
    assert library.degrees() == [0, 1, 1, 1, 2, 2, 2, 2, 2, 2]
    X = np.array([[2.0, 0.5]])
    expected = [1, 2, np.cos(0.5), np.sin(0.5), 4, 2 * np.cos(0.5), 2 * np.sin(0.5)]
    np.testing.assert_allclose(library(X)[0, :7], expected)
    assert isinstance(clone(ConstraintDiscovery(library)).library, TrigonometricLibrary)
    rows = np.zeros((0, 2, 10))
    assert DiscoveredConstraint(rows, library, np.arange(10))(X).shape == (1, 1, 2)


def test_discovered_coefficients_are_refined_by_the_marginal_likelihood():
    """A wheel radius left in the rows (here 1 / R = 0.769) is learned back from a
    20% error by the exact estimator's learned-constants path."""
    disk = VerticalRollingDisk(radius=1.3, noise=0.003)
    discovery, X, y = discover(disk, 0)
    free = discovery.constraint_.with_free_coefficients()
    # the other coefficients are +-1 (fixed by the discovery, so not learnable)
    assert free.learnable and free.free_parameters()[0][1][0] < 0
    np.testing.assert_allclose(
        [getattr(free, name) for name in free.learnable], -1 / 1.3, rtol=0.01
    )  # the discovery itself
    wrong = clone(free).set_params(**{name: 0.8 * getattr(free, name) for name in free.learnable})
    assert largest_angle(wrong, disk.constraint, X[:20]) > 0.05
    kernel = C(1.0) * RBF([1.0] * 4) + WhiteKernel(1e-4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        gp = NonholonomicGPRegressor(kernel, constraint=wrong).fit(X, y)
    learned = np.array(list(gp.constraint_params_.values()))
    np.testing.assert_allclose(learned, -1 / 1.3, rtol=0.01)  # measured within 0.4%
    assert f"free={list(free.learnable)}" in repr(wrong)


def test_an_unknown_parameter_of_a_discovered_constraint_lists_its_coefficients():
    rows = np.array([[[0.0, 0.0, 1.0], [0.0, -0.9, 0.0], [0.0, 0.0, 0.0]]])
    library = TrigonometricLibrary(angles=[2])
    free = DiscoveredConstraint(rows, library, [0, 1, 2]).with_free_coefficients()
    with pytest.raises(ValueError, match=r"Invalid parameter 'c2'.*'c1', 'c1_bounds'"):
        free.set_params(c2=1.0)
    assert free.set_params(c1=-0.8).c1 == -0.8 and free(np.zeros((1, 3)))[0, 0, 1] == -0.8


def test_coefficients_the_data_cannot_tell_from_one_are_fixed_by_bic():
    """A relation c1 x + c2 z with c2 = -1 fitted as -0.99 is fixed at -1 (one
    parameter less for a chi^2 increase below log N); one with c2 = -0.7 keeps
    its fitted value."""
    rng = np.random.default_rng(0)
    N, sigma = 400, 0.05
    x = rng.normal(size=N)
    for truth, fixed in ((-1.0, True), (-0.7, False)):
        # the samples obey x - truth z = 0 up to noise, z the second column
        D = np.column_stack([x + sigma * rng.normal(size=N), x / -truth])
        D[:, 1] += sigma * rng.normal(size=N)
        gram, metric = D.T @ D, sigma**2 * np.eye(2) * N
        w, V = np.linalg.eigh(gram / N)
        v = V[:, 0] / V[np.argmax(np.abs(V[:, 0])), 0]
        u, energy, free = _unit_coefficients(v, gram, metric, N)
        assert (free == 0) is fixed
        if fixed:
            np.testing.assert_array_equal(np.sort(np.abs(u)), [1.0, 1.0])
            assert N * (energy - _energy(v, gram, metric)) < np.log(N)
        else:
            np.testing.assert_array_equal(u, v)
            np.testing.assert_allclose(np.abs(u).min(), 0.7, rtol=0.05)


@pytest.mark.parametrize("length", [1.0, 1.3])
def test_the_kinematic_car_at_the_papers_noise(length):
    """Seed 3 gave the rear wheel as -0.976 sin(theta) x' + cos(theta) cos(psi) y'
    (psi barely moves: cos(psi) ~ 0.98) before unit coefficients were fixed by
    BIC. The rear wheel's row is now exact; the front wheel's coefficient L or
    1 / L stays fitted when L = 1.3."""
    car = KinematicCar(length=length)
    library = TrigonometricLibrary(angles=[2, 3], degree=2)
    discovery, _, _ = discover(car, 3, library=library)
    assert discovery.n_constraints_ == 2
    states = car.test_trajectory()[1][::10]
    angle = largest_angle(discovery, car.constraint, states)
    if length == 1.0:  # no fitted coefficient (the sets exact on these data tie to rounding)
        np.testing.assert_array_equal(np.unique(np.abs(discovery.coefficients_)), [0.0, 1.0])
        assert angle < 1e-12
    else:
        rows, rear = discovery(states), car.constraint(states)[:, 0]
        cosines = np.abs(np.einsum("irj,ij->ir", rows, rear)) / np.linalg.norm(rows, axis=2)
        assert np.any(np.all(cosines > 1 - 1e-12, axis=0))  # one row is the rear wheel's
        assert 0 < angle < 0.01
        fitted = [abs(c) for c in discovery.coefficients_.ravel() if 0 < abs(c) < 1]
        assert len(fitted) == 1 and abs(fitted[0] - 1 / 1.3) < 0.05


@pytest.mark.parametrize("system", [UNICYCLE, DISK, OMNI, KinematicCar(length=1.3)])
def test_a_basis_of_the_discovered_distribution(system):
    """n - k library vector fields that the discovered rows annihilate, of full
    rank at every state, for the adapted-coordinates GP."""
    degree = 2 if isinstance(system, KinematicCar) else 1
    library = TrigonometricLibrary(angles=list(system.angles), degree=degree)
    discovery, X, y = discover(system, 0, library=library)
    basis = discovery.basis_
    states = np.vstack([X, system.test_trajectory()[1][::10]])
    A, B = discovery(states), basis(states)
    m = system.n_coordinates - discovery.n_constraints_
    assert B.shape == (len(states), system.n_coordinates, m)
    assert np.abs(np.einsum("irj,ijs->irs", A, B)).max() < 1e-12
    assert np.linalg.svd(B, compute_uv=False)[:, -1].min() > 0.05
    assert len(discovery.basis_equations_) == m and f"b{m} = (" in discovery.report()
    copy = pickle.loads(pickle.dumps(basis))
    np.testing.assert_array_equal(copy(X), basis(X))


def test_the_basis_vectors_are_the_sparsest_that_vanish_nowhere():
    """The car's steering direction is (0, 0, 0, 1), not cos(theta) (0, 0, 0, 1)
    (one term too, but zero at theta = pi / 2); the unicycle's drive direction
    has two terms, so with one term allowed there is no basis."""
    car = KinematicCar()
    discovery, _, _ = discover(car, 0, library=TrigonometricLibrary(angles=[2, 3], degree=2))
    assert "(0, 0, 0, 1)" in discovery.basis_equations_
    rows = np.zeros((1, 3, 3))
    rows[0, 0, 2], rows[0, 1, 1] = 1.0, -1.0  # sin(phi) x' - cos(phi) y'
    library = TrigonometricLibrary(angles=[2])
    theta = library(np.random.default_rng(0).uniform(-3, 3, (50, 3)))
    degree = np.tile(library.degrees(), 3)
    assert _basis(rows, theta, 1, degree) is None
    vectors = _basis(rows, theta, 2, degree)
    assert [_format_vector(v, library.names(["x", "y", "phi"])) for v in vectors] == [
        "(0, 0, 1)",
        "(cos(phi), sin(phi), 0)",
    ]


def test_the_adapted_gp_on_the_discovered_basis():
    """On the unicycle the independent GPs on nu = (speed, turn rate), each with
    its own hyperparameters, beat the standard GP where the NH GP's shared kernel
    does not (rollout error: examples/plot_constraint_discovery.py)."""
    discovery, X, y = discover(UNICYCLE, 0)
    kernel = C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        adapted = AdaptedCoordinatesGPRegressor(kernel, basis=discovery.basis_, normalize_y=True)
        adapted = clone(adapted).fit(X, y)
        standard = NonholonomicGPRegressor(kernel, normalize_y=True).fit(X, y)
    states = UNICYCLE.test_trajectory()[1]
    assert violation(UNICYCLE.constraint(states), adapted.predict(states)) < 1e-12
    error = [
        np.sqrt(np.mean((gp.predict(states) - UNICYCLE.true_field(states)) ** 2))
        for gp in (adapted, standard)
    ]
    assert error[0] < 0.7 * error[1], error


@given(
    n=st.integers(2, 4),
    seed=st.integers(0, 2**31 - 1),
    data=st.data(),
)
@settings(max_examples=25, deadline=None)
def test_whatever_basis_is_returned_spans_the_distribution(n, seed, data):
    """Random sparse rows over cos and sin of one angle: a basis, when one is
    found, is annihilated by every row and has full rank m = n - k at every
    sample, so D_q = span B(q) wherever the rows have rank k."""
    k = data.draw(st.integers(0, n - 1))
    library = TrigonometricLibrary(angles=[0])  # 1, cos(q0), sin(q0)
    rng = np.random.default_rng(seed)
    rows = np.zeros((k, n, 3))
    for r in range(k):  # two terms: a unit one and a fitted one
        (j1, l1), (j2, l2) = (divmod(int(i), 3) for i in rng.choice(3 * n, 2, replace=False))
        rows[r, j1, l1], rows[r, j2, l2] = 1.0, rng.choice([-1.0, rng.uniform(-1, 1)])
    X = rng.uniform(-3, 3, (60, n))
    theta = library(X)
    vectors = _basis(rows, theta, 3, np.tile(library.degrees(), n))
    if vectors is None:
        return
    A, B = np.einsum("rjl,il->irj", rows, theta), np.einsum("sjl,il->ijs", vectors, theta)
    assert B.shape == (60, n, n - k)
    assert np.abs(np.einsum("irj,ijs->irs", A, B)).max(initial=0.0) < 1e-10
    assert np.all(np.linalg.matrix_rank(B) == n - k)


def test_the_basis_is_as_well_conditioned_as_the_library_allows():
    """The sleigh's (cos, sin, 0) and (-a sin, a cos, 1) are orthogonal, where the
    sparser (-a, 0, sin) and (0, a, cos) are not; the adapted GP's coordinates
    on the latter fit the sleigh worse (examples/plot_constraint_discovery.py)."""
    sleigh = ChaplyginSleigh()
    discovery, X, _ = discover(sleigh, 0)
    B = discovery.basis_(X)
    np.testing.assert_allclose(np.einsum("ij,ij->i", B[:, :, 0], B[:, :, 1]), 0, atol=1e-12)
    assert discovery.basis_equations_[0] == "(cos(theta), sin(theta), 0)"


def test_the_likelihood_of_each_k_pays_log_n_over_2_per_fitted_coefficient():
    """log_marginal_likelihoods_[k] is the NH GP's, refitted from the standard
    GP's hyperparameters on the discovered rows, less log(N) / 2 for each
    coefficient that is neither a row's largest nor +-1 (BIC). The refits here
    are the discovery's own computations (its default kernel, the same rows,
    the same start), so they repeat it to the bit: rel=1e-9 is no stopping rule's."""
    disk = VerticalRollingDisk(radius=1.3, noise=0.003)
    discovery, X, y = discover(disk, 0)
    v = np.mean(y**2)  # the default kernel's variances and alpha are in the units of y
    kernel = C(v, (1e-5 * v, 1e5 * v)) * RBF(np.ones(4), (1e-2, 1e3))
    kernel += WhiteKernel(1e-3 * v, (1e-8 * v, 1e1 * v))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        base = NonholonomicGPRegressor(kernel, alpha=1e-10 * v, normalize_y=False).fit(X, y)
        nh = NonholonomicGPRegressor(
            base.kernel_, constraint=discovery.constraint_, alpha=1e-10 * v, normalize_y=False
        ).fit(X, y)
    fitted = len(discovery.constraint_.with_free_coefficients().learnable)
    assert fitted >= 1
    expected = nh.log_marginal_likelihood_value_ - 0.5 * np.log(len(X)) * fitted
    k = discovery.n_constraints_
    assert discovery.log_marginal_likelihoods_[k] == pytest.approx(expected, rel=1e-9)
    assert discovery.log_marginal_likelihoods_[0] == pytest.approx(
        base.log_marginal_likelihood_value_, rel=1e-9
    )


@pytest.mark.parametrize("spread", [3e-5, 1e-4, 3e-4, 1e-3])
def test_an_angle_that_barely_moves(spread):
    """cos and sin of an angle within 1e-4 of a constant on the data: dropped
    (kept, Theta^T Theta is near singular: negative energies, a factorisation
    that fails, and near-null vectors taken for a basis that fails off the
    data, 0.63 in A B); a basis is exact on any state."""
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-2, 2, (120, 2)), 0.3 + spread * rng.normal(size=120)]
    speed = 1 + 0.5 * np.sin(X[:, 0]) + 0.5 * np.cos(X[:, 1])
    y = np.c_[speed * np.cos(X[:, 2]), speed * np.sin(X[:, 2]), 0.5 * np.cos(X[:, 0])]
    y += 0.03 * rng.normal(size=y.shape)
    discovery = ConstraintDiscovery(TrigonometricLibrary(angles=[2])).fit(X, y)
    assert discovery.n_constraints_ == 1 and discovery.spectrum_.min() > 0
    elsewhere = X.copy()
    elsewhere[:, 2] = np.linspace(0, 6, len(X))  # states the data never visit
    A, B = discovery(elsewhere), discovery.basis_(elsewhere)
    assert np.abs(np.einsum("irj,ijs->irs", A, B)).max() < 1e-12
    assert np.linalg.matrix_rank(B[0]) == 2
    if spread < 1e-4:
        assert any("were dropped: cos(q2), sin(q2)" in note for note in discovery.identifiability_)


def test_the_discovered_basis_clones_and_the_likelihoods_are_ordered_floats():
    discovery, X, _ = discover(UNICYCLE, 0)
    copy = clone(discovery.basis_)
    np.testing.assert_array_equal(copy(X), discovery.basis_(X))
    assert list(discovery.log_marginal_likelihoods_) == [0, 1]
    assert all(type(v) is float for v in discovery.log_marginal_likelihoods_.values())


# ---------------------------------------------------------------- issue 25, section 2
def kth_singular_value(constraint, X, states):
    """Worst k-th singular value of A on ``states``, each row in units of its RMS
    on the data X: 0 where the rank drops."""
    rms = np.sqrt(np.mean(np.sum(constraint(X) ** 2, axis=2), axis=0))
    return np.linalg.svd(constraint(states) / rms[None, :, None], compute_uv=False)[:, -1].min()


def whole_circle(X, angles, size=2000, seed=1):
    """Random states of the box of X, the angles over the whole circle."""
    rng = np.random.default_rng(seed)
    states = rng.uniform(X.min(axis=0), X.max(axis=0), (size, X.shape[1]))
    for a in angles:
        states[:, a] = rng.uniform(-np.pi, np.pi, size)
    return states


@pytest.mark.parametrize("seed", [1, 3])
def test_the_disks_rows_keep_rank_2_on_the_whole_circle(seed):
    """Seed 3 gave x' - cos(phi) theta' = 0 and sin(phi) x' - cos(phi) y' = 0,
    exact on the data and parallel at phi = pi / 2 (rank 1 there: the NH GP does
    not enforce the second constraint; seed 1 likewise). Of the sets the data
    cannot tell apart, one that keeps rank 2 on the whole circle is chosen."""
    discovery, X, _ = discover(DISK, seed)
    assert discovery.n_constraints_ == 2
    assert kth_singular_value(discovery, X, whole_circle(X, DISK.angles)) > 0.5
    assert largest_angle(discovery, DISK.constraint, DISK.test_trajectory()[1][::20]) < 0.05


def test_rows_that_lose_rank_off_the_data_are_said_so():
    """The car's front wheel needs five terms to keep rank 2 everywhere; with
    four, every row the data allow is the front row times cos(theta) or
    sin(theta), which drop rank where those vanish: a note and a warning name
    the state."""
    car = KinematicCar()
    X, y = car.training_data(random_state=3)
    library = TrigonometricLibrary(angles=[2, 3], degree=2)
    with pytest.warns(UserWarning, match="lose rank 2 off the data"):
        discovery = ConstraintDiscovery(library, coordinates=car.coordinates).fit(X, y)
    assert kth_singular_value(discovery, X, whole_circle(X, car.angles)) < 0.05
    note = next(n for n in discovery.identifiability_ if "lose rank 2" in n)
    assert "theta=" in note and "raise max_terms" in note.lower()


def heading_data(seed, centre, width, N=80, noise=0.03):
    """D_q = span (cos phi, sin phi, 1) (two constraints, as the disk's), headings
    in an arc of the circle only."""
    rng = np.random.default_rng(seed)
    X = np.c_[rng.uniform(-2, 2, (N, 2)), centre + width * rng.uniform(-1, 1, N)]
    speed = 1 + 0.5 * np.sin(X[:, 0]) + 0.3 * np.cos(X[:, 1])
    y = speed[:, None] * np.c_[np.cos(X[:, 2]), np.sin(X[:, 2]), np.ones(N)]
    return X, y + noise * rng.normal(size=y.shape)


@given(
    seed=st.integers(0, 2**31 - 1),
    centre=st.floats(-np.pi, np.pi),
    width=st.floats(0.5, np.pi),
)
@example(seed=2520, centre=1.0, width=0.5)  # a narrow arc: k undecided, the smaller kept
@settings(max_examples=8, deadline=None)
def test_a_discovered_constraint_has_rank_k_on_the_whole_circle(seed, centre, width):
    """Whatever arc of headings the data visit, the discovered A has rank k at
    random states of the whole circle (its k-th singular value, rows in units of
    their RMS on the data, well above 0): the true rows, which keep it, are
    among the sparsest relations. k is the true 2, or, where a narrow arc leaves
    the second row only approximately exact, the smaller k = 1 said undecided."""
    X, y = heading_data(seed, centre, width)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        discovery = ConstraintDiscovery(TrigonometricLibrary(angles=[2])).fit(X, y)
    if discovery.n_constraints_ != 2:
        assert discovery.n_constraints_ == 1
        assert "k is undecided between 1 and 2" in discovery.report()
    assert not any("lose rank" in note for note in discovery.identifiability_)
    states = whole_circle(X, [2], seed=seed % 1000)  # not the discovery's own states
    assert kth_singular_value(discovery, X, states) > 0.05


@pytest.mark.parametrize("seed", range(6))
def test_thirty_samples_do_not_over_estimate_k(seed):
    """With 30 samples the unicycle gave k = 2 on 5 of 6 seeds: a relation of the
    one observed field (the turn rate about 0.45 times the speed) scored above
    the true k. Its energy is several times the true row's, more than exact rows
    spread: k is reported undecided and the smaller kept."""
    X, y = Unicycle(n_train=30).training_data(random_state=seed)
    library = TrigonometricLibrary(angles=[2])
    discovery = ConstraintDiscovery(library, coordinates=UNICYCLE.coordinates).fit(X, y)
    assert discovery.n_constraints_ == 1
    assert largest_angle(discovery, UNICYCLE.constraint, X) < 0.05
    if max(discovery.log_marginal_likelihoods_, key=discovery.log_marginal_likelihoods_.get) == 2:
        assert "k is undecided between 1 and 2" in discovery.report()


def test_a_refit_discovery_leaves_an_estimator_fitted_with_it():
    """A live ConstraintDiscovery given as constraint=: the estimator is fitted
    with what it had discovered, and keeps it when the discovery is refit on
    other data (here a free robot's: k = 0)."""
    discovery, X, y = discover(UNICYCLE, 0)
    kernel = C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2)
    gp = NonholonomicGPRegressor(kernel, constraint=discovery).fit(X, y)
    states = UNICYCLE.test_trajectory()[1][::10]
    before = gp.predict(states)
    discovery.fit(*OMNI.training_data(random_state=0))
    assert discovery.n_constraints_ == 0
    np.testing.assert_array_equal(gp.predict(states), before)
    assert violation(UNICYCLE.constraint(states), gp.predict(states)) < 1e-10
    assert isinstance(gp.constraint_, DiscoveredConstraint)
    with pytest.raises(NotFittedError, match=r"call fit\(X, y\) first"):
        NonholonomicGPRegressor(kernel, constraint=ConstraintDiscovery()).fit(X, y)


def brockett_commanded():
    from sknhgp.systems import CommandedSystem

    class Brockett(CommandedSystem):
        coordinates, inputs, angles = ("x", "y", "z"), ("u1", "u2"), ()
        command_centre, command_amplitude = (0.0, 0.0), (1.0, 1.0)

        def constraint(self, X):
            x, y = self._states(X)[:, 0], self._states(X)[:, 1]
            return np.stack([y, -x, np.ones_like(x)], 1)[:, None, :]

        def basis(self, X):
            x, y = self._states(X)[:, 0], self._states(X)[:, 1]
            one, zero = np.ones_like(x), np.zeros_like(x)
            return np.stack([np.stack([one, zero, -y], 1), np.stack([zero, one, x], 1)], 2)

        def drift(self, q):
            return 0.2 * np.stack([np.cos(q[:, 2]), np.sin(q[:, 2])], 1)

    starts = [(1, 0, 0), (0, 1, 0), (-1, -1, 0)]
    return Brockett((1.1, 0.9), 0.1, starts, 0.05, 10.0, 120, 0.03, (0, 0, 0), 5.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_commanded_data_settle_what_one_field_cannot(seed):
    """Brockett's integrator from one field (a rotation: x x' + y y' ~ 0 holds too)
    gives k = 2; logs with varied commands, X = [q, u] and rows reading q only,
    give the one constraint z' = x y' - y x' exactly."""
    from sknhgp.systems import NonholonomicIntegrator

    library = TrigonometricLibrary(polynomial=[0, 1])  # x and y: the state columns
    one_field = NonholonomicIntegrator()
    X, y = one_field.training_data(random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        single = ConstraintDiscovery(library, coordinates=one_field.coordinates).fit(X, y)
    assert single.n_constraints_ == 2  # the limitation the commands lift
    robot = brockett_commanded()
    X, y = robot.training_data(random_state=seed)
    names = robot.coordinates + robot.inputs
    discovery = ConstraintDiscovery(library, coordinates=names).fit(X, y)
    assert discovery.n_constraints_ == 1
    assert re.search(r"\d\.\d", discovery.equations_[0]) is None  # unit coefficients
    _, commands, states = robot.test_trajectory()
    test = np.c_[states, commands][::10]  # X = [q, u], as fitted
    assert largest_angle(discovery, robot.constraint, test) < 1e-12


def test_weak_errors_of_the_discovery_name_the_argument():
    X, y = UNICYCLE.training_data(random_state=0)
    library = TrigonometricLibrary(angles=[2])
    with pytest.raises(NotFittedError, match=r"call fit\(X, y\) first"):
        ConstraintDiscovery(library).report()
    with pytest.raises(ValueError, match="y has 4 velocity columns but X only 3"):
        ConstraintDiscovery(library).fit(X, np.c_[y, y[:, 0]])
    with pytest.raises(ValueError, match=r"coordinates must name every column of X \(4"):
        ConstraintDiscovery(library, coordinates=["x", "y", "phi"]).fit(np.c_[X, X[:, 0]], y)
    discovery = ConstraintDiscovery(library, coordinates=UNICYCLE.coordinates).fit(X, y)
    for bad in (X[:, :2], np.c_[X, X]):
        with pytest.raises(ValueError, match=r"X must have the 3 columns"):
            discovery(bad)
        with pytest.raises(ValueError, match=r"DiscoveredConstraint: X must have the 3 columns"):
            discovery.constraint_(bad)
        with pytest.raises(ValueError, match=r"DiscoveredBasis: X must have the 3 columns"):
            discovery.basis_(bad)
    rows, vectors = discovery.coefficients_, discovery.basis_.coefficients
    with pytest.raises(ValueError, match=r"DiscoveredConstraint: columns must be 3 integers"):
        DiscoveredConstraint(rows, library, [0, 1])(X)
    with pytest.raises(ValueError, match=r"DiscoveredBasis: columns must be 3 integers"):
        DiscoveredBasis(vectors, library, [0, 1])(X)
    with pytest.raises(ValueError, match=r"columns \[0, 1, 5\] must index the functions"):
        DiscoveredConstraint(rows, library, [0, 1, 5])(X)


@pytest.mark.parametrize("unit", [1e-6, 1e-4, 1e-2, 1e2, 1e4])
def test_the_discovery_does_not_depend_on_the_unit_of_y(unit):
    """The unicycle's velocities in m/s or cm/s: the same equation, the noise in
    the new unit (the default kernel's variances and bounds follow y's mean
    square; with fixed bounds, cm/s found no constraint; so does the GPs'
    jitter alpha: a fixed 1e-10, the noise variance at 1e-4, found none there)."""
    X, y = Unicycle().training_data(random_state=0)
    X, y = X[:80], y[:80]
    library = TrigonometricLibrary(angles=[2])
    reference = ConstraintDiscovery(library).fit(X, y)
    scaled = ConstraintDiscovery(library).fit(X, unit * y)
    assert scaled.equations_ == reference.equations_ == ["sin(q2)*q0' - cos(q2)*q1' = 0"]
    # two optimiser runs agree to their stopping rule, not to rounding
    assert scaled.noise_ == pytest.approx(unit * reference.noise_, rel=1e-3)


def test_a_row_on_a_component_within_the_noise_is_warned():
    """Positions in mm beside a heading in rad: one noise level (dominated by the
    mm/s components) hides the turn rate, and the only row the data then give,
    phi' = 0, is no constraint of the robot. It is not returned silently."""
    X, y = Unicycle(n_train=80).training_data(random_state=0)
    scale = np.array([1e3, 1e3, 1.0])
    library = TrigonometricLibrary(angles=[2])
    with pytest.warns(UserWarning, match=r"involves phi'.*comparable units"):
        ConstraintDiscovery(library, coordinates=["x", "y", "phi"]).fit(X * scale, y * scale)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # in metres: the true row, no warning
        found = ConstraintDiscovery(library, coordinates=["x", "y", "phi"]).fit(X, y)
    assert found.equations_ == ["sin(phi)*x' - cos(phi)*y' = 0"]


@pytest.mark.parametrize(
    "settings, error, match",
    [
        (dict(angles=[2], degree=1.9), ValueError, "degree must be an integer >= 0"),
        (dict(angles=[2], degree=-1), ValueError, "degree must be an integer >= 0"),
        (dict(angles=2), TypeError, r"angles must be a sequence of columns, e.g. \[2\]"),
        (dict(angles=[2.0]), ValueError, "angles must be columns of X"),
        (dict(polynomial=[-1]), ValueError, "polynomial must be columns of X"),
    ],
)
def test_bad_settings_of_the_library_are_named_and_its_repr_holds(settings, error, match):
    library = TrigonometricLibrary(**settings)
    assert repr(library).startswith("TrigonometricLibrary(")  # printing never raises
    with pytest.raises(error, match=match):
        library(np.zeros((3, 3)))


@pytest.mark.parametrize("cls", [DiscoveredConstraint, DiscoveredBasis])
def test_coefficients_of_the_wrong_rank_are_named(cls):
    discovered = cls(np.ones((3, 3)), TrigonometricLibrary(angles=[2]), [0, 1, 2])
    with pytest.raises(ValueError, match=r"coefficients must have shape \(rows, n, L\)"):
        discovered(np.zeros((2, 3)))


def test_scikit_learns_contracts_on_velocities_of_several_coordinates():
    """scikit-learn's own checks give y of one column, which has no constraint to
    find (the tags say single_output=False); the contracts they test, on the
    unicycle: fit returns self, leaves its parameters and data alone, is
    idempotent and pickles; a DataFrame's columns must come in the fitted order;
    too few samples for the library is named even at 1 or 2."""
    pandas = pytest.importorskip("pandas")
    X, y = UNICYCLE.training_data(random_state=0)
    X, y = X[:60], y[:60]
    library = TrigonometricLibrary(angles=[2])
    discovery = ConstraintDiscovery(library, coordinates=UNICYCLE.coordinates)
    params = discovery.get_params(deep=False)
    X_copy, y_copy = X.copy(), y.copy()
    assert discovery.fit(X, y) is discovery
    np.testing.assert_array_equal(X, X_copy)
    np.testing.assert_array_equal(y, y_copy)
    assert discovery.get_params(deep=False).keys() == params.keys()
    assert all(value is params[k] for k, value in discovery.get_params(deep=False).items())
    assert repr(discovery.library) == repr(library)  # the library object is not changed
    first = discovery.coefficients_.copy()
    np.testing.assert_array_equal(discovery.fit(X, y).coefficients_, first)
    restored = pickle.loads(pickle.dumps(discovery))
    np.testing.assert_array_equal(restored(X), discovery(X))
    assert not ConstraintDiscovery().__sklearn_tags__().target_tags.single_output

    frame = pandas.DataFrame(X, columns=list(UNICYCLE.coordinates))
    fitted = clone(discovery).fit(frame, y)
    np.testing.assert_array_equal(fitted(frame), fitted(X))
    with pytest.raises(ValueError, match=r"columns \['phi', 'x', 'y'\].*fitted on"):
        fitted(frame[["phi", "x", "y"]])
    for n in (1, 2):
        with pytest.raises(ValueError, match="too few samples for the library"):
            clone(discovery).fit(X[:n], y[:n])


def test_a_log_given_twice_is_the_log_given_once():
    """Exact repeats (a log concatenated with itself) read as noise-free data: the
    noise estimate collapsed and no constraint was found. They are dropped, said."""
    X, y = UNICYCLE.training_data(random_state=0)
    X, y = X[:60], y[:60]
    library = TrigonometricLibrary(angles=[2])
    once = ConstraintDiscovery(library).fit(X, y)
    with pytest.warns(UserWarning, match="60 of 120 samples repeat an earlier one"):
        twice = ConstraintDiscovery(library).fit(np.vstack([X, X]), np.vstack([y, y]))
    assert twice.equations_ == once.equations_ == ["sin(q2)*q0' - cos(q2)*q1' = 0"]
    assert twice.noise_ == pytest.approx(once.noise_, rel=1e-6)


# scikit-learn's checks fit 1-D y (or y of one column): discovery needs velocities
# of two or more coordinates, and says so (ValueError naming y's shape). The
# checks' properties are tested above with velocities instead.
_NEEDS_VELOCITIES = "fits y of one column; discovery needs velocities of n >= 2 coordinates"
DISCOVERY_EXPECTED_FAILURES = dict.fromkeys(CHECKS_THAT_FIT_ONE_COLUMN, _NEEDS_VELOCITIES)


@parametrize_with_checks(
    [ConstraintDiscovery()], expected_failed_checks=lambda _: DISCOVERY_EXPECTED_FAILURES
)
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)
