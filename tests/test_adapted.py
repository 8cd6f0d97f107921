"""The adapted-coordinates variant: admissible, and the paper's model exactly."""

import pickle
import warnings

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from _reference import assert_same_optimum, converged, sample_major, violation
from sknhgp import AdaptedCoordinatesGPRegressor, NonholonomicGPRegressor
from sknhgp.kernels import ActiveDims
from sknhgp.systems import VerticalRollingDisk

DISK = VerticalRollingDisk()


def data():
    X, y = DISK.training_data(random_state=0)
    return X[:60], y[:60], X[60:70]


def test_is_independent_gps_on_adapted_coordinates():
    X, y, X_test = data()
    kernel = C(1.0) * RBF([1.0] * 4) + WhiteKernel(1e-2)
    gp = AdaptedCoordinatesGPRegressor(kernel, basis=DISK.basis, random_state=0).fit(X, y)
    nu = np.einsum("imn,in->im", np.linalg.pinv(DISK.basis(X)), y)
    B_test = DISK.basis(X_test)
    expected = np.zeros((len(X_test), 4))
    for j, fitted in enumerate(gp.estimators_):
        reference = GaussianProcessRegressor(kernel, random_state=fitted.random_state).fit(
            X, nu[:, j]
        )
        np.testing.assert_allclose(fitted.kernel_.theta, reference.kernel_.theta)
        expected += B_test[:, :, j] * reference.predict(X_test)[:, None]
    np.testing.assert_allclose(gp.predict(X_test), expected, rtol=1e-10, atol=1e-12)
    assert gp.kernels_[0] != gp.kernels_[1]  # own hyperparameters per coordinate


@pytest.mark.parametrize("normalize_y", [False, True])
def test_std_is_the_latent_fields_without_the_coordinates_white_noise(normalize_y):
    """scikit-learn's std of each coordinate includes its WhiteKernel; the field's does not."""
    X, y, X_test = data()
    kernel = C(1.0) * RBF([1.0] * 4) + WhiteKernel(1e-2)
    gp = AdaptedCoordinatesGPRegressor(
        kernel, basis=DISK.basis, normalize_y=normalize_y, random_state=0
    ).fit(X, y)
    B = DISK.basis(X_test)
    expected = np.zeros((len(X_test), 4))
    for j, fitted in enumerate(gp.estimators_):
        noisy = fitted.predict(X_test, return_std=True)[1] ** 2
        white = fitted.kernel_.k2.noise_level * fitted._y_train_std**2
        assert white > 1e-3 * noisy.min()  # the noise is a visible part of the std
        expected += B[:, :, j] ** 2 * (noisy - white)[:, None]
    np.testing.assert_allclose(gp.predict(X_test, return_std=True)[1], np.sqrt(expected))


def test_mean_std_cov_and_samples_are_consistent_and_admissible():
    X, y, X_test = data()
    gp = AdaptedCoordinatesGPRegressor(
        C(1.0) * RBF([1.0] * 4), basis=DISK.basis, prior_mean=DISK.nominal_field, alpha=1e-3
    ).fit(X, y)
    A = DISK.constraint(X_test)
    mean, std = gp.predict(X_test, return_std=True)
    mean2, cov = gp.predict(X_test, return_cov=True)
    cov = sample_major(cov, mean2)
    np.testing.assert_allclose(mean, mean2)
    np.testing.assert_allclose(std**2, np.diag(cov).reshape(std.shape), rtol=1e-6, atol=1e-12)
    assert violation(A, mean) < 1e-12
    blocks = cov.reshape(len(X_test), 4, len(X_test), 4)
    assert violation(A, blocks) < 1e-12
    samples = gp.sample_y(X_test, 200, random_state=0)
    assert samples.shape == (len(X_test), 4, 200) and violation(A, samples) < 1e-12
    assert np.abs(samples.mean(axis=2) - mean).max() < 5 * std.max() / np.sqrt(200) + 1e-12
    copy = pickle.loads(pickle.dumps(gp))
    np.testing.assert_array_equal(copy.predict(X_test), mean)


def test_orthonormal_basis_and_shared_hyperparameters_match_the_nh_gp_mean():
    """With U orthonormal, fixed shared hyperparameters and the same noise on every
    coordinate, nu-regression is the reduced-coordinate computation (Theorem 1)."""
    X, y, X_test = data()

    def orthonormal(Z):
        return np.linalg.qr(DISK.basis(Z))[0]

    kernel = C(0.5) * RBF([2.0] * 4)
    adapted = AdaptedCoordinatesGPRegressor(kernel, basis=orthonormal, alpha=1e-2, optimizer=None)
    nh = NonholonomicGPRegressor(kernel, constraint=DISK.constraint, alpha=1e-2, optimizer=None)
    # the NH GP's blocks couple U_i^T U_j across points; the adapted GPs do not,
    # so they agree where U is the same at every point: a constant heading
    X, X_test = X.copy(), X_test.copy()
    X[:, 2], X_test[:, 2] = 0.3, 0.3
    np.testing.assert_allclose(
        adapted.fit(X, y).predict(X_test), nh.fit(X, y).predict(X_test), rtol=1e-9, atol=1e-12
    )


def test_unfitted_prior():
    X_test = data()[2]
    mean, std = AdaptedCoordinatesGPRegressor(basis=DISK.basis).predict(X_test, return_std=True)
    np.testing.assert_array_equal(mean, 0)
    np.testing.assert_allclose(std**2, np.einsum("inm->in", DISK.basis(X_test) ** 2))


def line(X):
    """D_q = R: a basis that fits the estimator checks' 1-D y."""
    return np.ones((len(X), 1, 1))


def test_sklearn_estimator_checks_and_param_validation():
    from sklearn.utils.estimator_checks import check_estimator, check_param_validation

    check_param_validation(
        "AdaptedCoordinatesGPRegressor", AdaptedCoordinatesGPRegressor(basis=line)
    )
    results = check_estimator(AdaptedCoordinatesGPRegressor(basis=line), on_fail=None)
    failures = [
        (r["check_name"], str(r["exception"])[:300]) for r in results if r["status"] == "failed"
    ]
    # the only failure: that check fits y with 5 outputs, and this basis has one
    assert [name for name, _ in failures] == ["check_regressor_multioutput"]


def test_one_dimensional_targets_and_prior_mean():
    X, y, X_test = data()
    gp = AdaptedCoordinatesGPRegressor(basis=line, prior_mean=lambda Z: Z[:, 0]).fit(X, y[:, 0])
    assert gp.predict(X_test).shape == (len(X_test),)
    assert gp.sample_y(X_test, 3).shape == (len(X_test), 3)


class ScaledBasis:
    """The disk's basis with its columns scaled: the same D_q in other units of nu."""

    def __init__(self, scales):
        self.scales = np.asarray(scales, float)

    def __call__(self, X):
        return DISK.basis(X) * self.scales


@pytest.mark.parametrize("scales", [(1.0, 1.0), (10.0, 0.1), (0.05, 3.0)])
def test_guard_rail_uses_the_ambient_noise_the_coordinates_imply(scales):
    """nu = B^+ y carries noise sigma^2 (B^T B)^-1, not sigma^2: on admissible
    data with exactly the ambient noise, no basis scaling may raise the
    off-distribution warning; data off D_q must."""
    kernel = C(1.0) * ActiveDims(RBF([1.0, 1.0]), [2, 3]) + WhiteKernel(1e-2)
    basis = ScaledBasis(scales)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        for seed in range(6):
            X, y = VerticalRollingDisk(train_horizon=10.0).training_data(random_state=seed)
            AdaptedCoordinatesGPRegressor(kernel, basis=basis, normalize_y=True).fit(X, y)
    X, y = DISK.training_data(random_state=0)
    sideways = DISK.constraint(X)[:, 0, :] * 0.2  # a slip the basis cannot hold
    with pytest.warns(UserWarning, match="outside D_q"):
        AdaptedCoordinatesGPRegressor(kernel, basis=basis, normalize_y=True).fit(X, y + sideways)


def test_the_disks_heading_coordinate_is_the_standard_gp_of_its_heading_rate():
    """The disk's basis (R cos phi, R sin phi, 0, 1), (0, 0, 1, 0) has nu_2 = phi':
    the adapted GP of nu_2 is scikit-learn's GP of output 3. At fixed
    hyperparameters they agree to the rounding of B^+ (an SVD); optimised to
    convergence from the same start they reach one optimum, as far as the two
    likelihoods' rounding lets optima agree. (The demo's heading-rate columns of
    the two models rest on this; there the optimiser stops by its default rule.)"""
    disk = VerticalRollingDisk()
    X, y = disk.training_data(random_state=0)
    kernel = C(1.0) * RBF([1.0] * 4, (1e-2, 1e3)) + WhiteKernel(1e-3)
    X_test = disk.training_data(random_state=1)[0][:20]
    for optimizer in (None, converged):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # length scales of unused inputs at a bound
            adapted = AdaptedCoordinatesGPRegressor(
                kernel, basis=disk.basis, optimizer=optimizer
            ).fit(X, y)
            standard = GaussianProcessRegressor(kernel, optimizer=optimizer).fit(X, y[:, 2])
        heading = adapted.estimators_[1]
        if optimizer is None:
            for a, b in zip(
                heading.predict(X_test, return_std=True), standard.predict(X_test, return_std=True)
            ):
                np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
        else:
            assert_same_optimum(heading, standard)


def test_a_basis_whose_number_of_columns_changes_is_named():
    """One GP per coordinate of nu: a basis with another m at predict is an error
    that names basis, not numpy's broadcasting."""
    rng = np.random.default_rng(0)
    X, y = rng.normal(size=(12, 2)), rng.normal(size=(12, 3))

    def basis(X):
        m = 2 if len(X) == 12 else 1  # two columns on the training points only
        return np.tile(np.eye(3)[:, :m], (len(X), 1, 1))

    gp = AdaptedCoordinatesGPRegressor(basis=basis, optimizer=None).fit(X, y)
    with pytest.raises(ValueError, match=r"basis\(X\) returned B of shape \(3, 3, 1\)"):
        gp.predict(X[:3])


def test_an_adapted_fit_that_explains_y_as_noise_says_so():
    """The disk's velocities in km/s, without normalize_y: every coordinate's GP
    ends at a constant field, as the NH GP does, and says so as it does."""
    system = VerticalRollingDisk(n_train=80)
    X, y = system.training_data(random_state=0)
    kernel = 1.0 * RBF([1.0] * 4) + WhiteKernel(1e-2)
    gp = AdaptedCoordinatesGPRegressor(kernel, basis=system.basis, random_state=0)
    with pytest.warns(ConvergenceWarning, match="the model explains y as noise"):
        gp.fit(X, 1e-3 * y)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*explains y as noise")
        gp.set_params(normalize_y=True).fit(X, 1e-3 * y)


def test_a_coordinates_warning_points_at_the_users_line_and_names_it():
    """The coordinate GPs are scikit-learn's: their ConvergenceWarnings are issued
    again at the caller's line, naming the coordinate."""
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, (50, 2))
    y = np.sin(X[:, 0]) + 0.01 * rng.normal(size=50)  # does not depend on column 1
    kernel = C(1.0) * RBF([1.0, 1.0], length_scale_bounds=(1e-2, 10.0)) + WhiteKernel(1e-3)
    gp = AdaptedCoordinatesGPRegressor(kernel, basis=lambda Z: np.ones((len(Z), 1, 1)))
    with pytest.warns(ConvergenceWarning, match="adapted coordinate nu_1") as caught:
        gp.fit(X, y)
    assert {w.filename for w in caught} == {__file__}


def test_a_one_dimensional_prior_mean_for_one_output_of_either_shape():
    """y of shape (n,) and (n, 1) are one output (scikit-learn's rule), and a prior
    mean of shape (n,) serves both."""
    rng = np.random.default_rng(1)
    X = rng.uniform(-2, 2, (20, 2))
    y = np.sin(X[:, 0])

    def prior(Z):
        return 0.5 * Z[:, 0]

    for estimator in (
        NonholonomicGPRegressor(prior_mean=prior, optimizer=None),
        AdaptedCoordinatesGPRegressor(
            basis=lambda Z: np.ones((len(Z), 1, 1)), prior_mean=prior, optimizer=None
        ),
    ):
        flat = clone(estimator).fit(X, y).predict(X[:5])
        column = clone(estimator).fit(X, y[:, None]).predict(X[:5])
        np.testing.assert_allclose(column, flat, rtol=1e-12, atol=1e-14)


def test_an_inadmissible_prior_mean_is_not_read_as_y_outside_the_distribution():
    """The prior mean enters projected (B B^+ mu): a sideways offset in it is not a
    part of y outside D_q, and y in D_q gives no warning, as for the NH GP."""
    disk = VerticalRollingDisk()
    X, y = disk.training_data(random_state=0)
    sideways = np.zeros_like(y)
    sideways[:, 0] = 0.5  # x' alone: outside D_q = span(R cos, R sin, 0, 1), (0, 0, 1, 0)
    kernel = C(1.0) * RBF([1.0] * 4) + WhiteKernel(1e-3)
    for gp in (
        AdaptedCoordinatesGPRegressor(kernel, basis=disk.basis, prior_mean=lambda Z: sideways),
        NonholonomicGPRegressor(kernel, constraint=disk.constraint, prior_mean=lambda Z: sideways),
    ):
        with warnings.catch_warnings():
            warnings.filterwarnings("error", message="The part of y outside")
            gp.set_params(optimizer=None).fit(X, y)
    y_off = y.copy()
    y_off[:, 0] += 0.5  # y itself outside D_q: still said
    with pytest.warns(UserWarning, match="The part of y outside"):
        AdaptedCoordinatesGPRegressor(kernel, basis=disk.basis, optimizer=None).fit(X, y_off)


def test_the_off_distribution_test_reads_alpha_in_the_coordinates_units():
    """scikit-learn adds alpha to each coordinate's GP in its normalised units; the
    test of the part of y outside span B added it in the units of y, so its
    verdict changed with the units of y (no warning for y, 9.9e5 times the
    energy for y in thousandths). Its statistic is the same in any units now."""
    from sknhgp.systems import Unicycle

    system = Unicycle()
    X, y = system.training_data(random_state=0)
    X, y = X[:60], y[:60]
    y = y + 0.03 * np.random.default_rng(0).normal(size=y.shape)  # off span B too
    kernel = C(0.5, "fixed") * RBF([1.0, 1.2, 0.8], "fixed")
    ratios = []
    for c in (1e-3, 1.0, 1e3):
        gp = AdaptedCoordinatesGPRegressor(
            kernel, basis=system.basis, optimizer=None, normalize_y=True, alpha=1e-3
        )
        with warnings.catch_warnings(record=True) as record:
            warnings.simplefilter("always")
            gp.fit(X, c * y)
        (warned,) = [w for w in record if "outside D_q" in str(w.message)]
        ratios.append(float(str(warned.message).split(" times")[0].split()[-1]))
    assert ratios[0] == pytest.approx(ratios[1], rel=1e-6)
    assert ratios[2] == pytest.approx(ratios[1], rel=1e-6)
