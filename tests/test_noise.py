"""WhiteKernel terms are read as the ambient noise variance, with its gradient; an
optimum that explains y as noise is reported."""

import warnings
from functools import partial

import numpy as np
import pytest
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process.kernels import RBF, DotProduct, Kernel, Matern, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as C

from sknhgp import NonholonomicGPRegressor, SparseNonholonomicGPRegressor
from sknhgp._gp._guards import check_signal
from sknhgp._linalg._cross_gradient import cross_kernel
from sknhgp._linalg._noise import signal_kernel, white_noise
from sknhgp._linalg._output import OutputPrior
from sknhgp.kernels import ActiveDims
from sknhgp.systems import Unicycle

KERNELS = [
    C(2.0) * RBF(1.5),
    C(2.0) * RBF([1.0, 2.0]) + WhiteKernel(0.3),
    WhiteKernel(0.3) + Matern(0.7) + WhiteKernel(0.1),
    C(0.5) * (RBF(1.0) + WhiteKernel(0.2)),
    (RBF(1.0) + WhiteKernel(0.2)) * C(0.5),
    C(2.0, "fixed") * RBF(1.0) + WhiteKernel(0.3),
]


@pytest.mark.parametrize("kernel", KERNELS, ids=repr)
def test_noise_is_what_the_kernel_adds_to_the_diagonal(kernel):
    X = np.random.default_rng(0).normal(size=(5, 2))
    variance, _ = white_noise(kernel)
    # k(X) - k(X, X): only WhiteKernel depends on whether Y is given
    np.testing.assert_allclose(kernel(X) - kernel(X, X.copy()), variance * np.eye(5))


class KeptGram(Kernel):
    """A kernel that returns an array it keeps (a precomputed Gram matrix)."""

    def __init__(self, gram=None):
        self.gram = gram

    def __call__(self, X, Y=None, eval_gradient=False):
        return self.gram

    def diag(self, X):
        return np.diag(self.gram).copy()

    def is_stationary(self):
        return False


SIGNALS = KERNELS + [
    WhiteKernel(0.3),
    C(0.5) * WhiteKernel(0.2) + WhiteKernel(0.1),
    RBF(1.0) * Matern(0.5) + C(0.3) * DotProduct(0.5) + WhiteKernel(0.2),
    C(2.0) * ActiveDims(RBF(0.7) + WhiteKernel(0.2), [1]) + ActiveDims(Matern(1.0), [0]) * RBF(),
    C(1) + RBF(1.0) + WhiteKernel(0.1),  # scikit-learn's k(X) of C(1) is an int array
    C(np.float32(0.3)) + RBF(0.5),  # ... and of a float32 constant a float32 one
    C(0.5) * C(2) + RBF(0.5) + WhiteKernel(0.1),
    C(1e-22) * RBF(0.5) + WhiteKernel(1e-2),  # (c k + s^2) - s^2 would lose c k
]


@pytest.mark.parametrize("kernel", SIGNALS, ids=repr)
def test_the_signal_matrix_is_the_kernel_without_its_noise(kernel):
    # k(X, X') with X' a copy of X is k(X) without WhiteKernel's part
    X = np.random.default_rng(0).normal(size=(6, 2))
    K = signal_kernel(kernel, X)[0]
    assert K.dtype == np.float64
    np.testing.assert_allclose(K, kernel(X, X.copy()), rtol=1e-14)
    np.testing.assert_array_equal(signal_kernel(kernel, X, eval_gradient=True)[0], K)


def test_an_integer_constant_fits_as_its_float():
    X = np.random.default_rng(0).normal(size=(20, 2))
    y = np.sin(X)
    fits = [
        NonholonomicGPRegressor(constant + RBF() + WhiteKernel(1e-2), optimizer=None).fit(X, y)
        for constant in (C(1), C(1.0))
    ]
    np.testing.assert_array_equal(fits[0].predict(X), fits[1].predict(X))


def test_the_signal_matrix_leaves_a_kernels_own_array_alone():
    gram = np.random.default_rng(0).normal(size=(4, 4))
    gram = gram @ gram.T
    kept = gram.copy()
    kernel = C(3.0) * KeptGram(gram) + WhiteKernel(0.1)
    np.testing.assert_allclose(signal_kernel(kernel, np.zeros((4, 1)))[0], 3.0 * kept)
    np.testing.assert_array_equal(gram, kept)
    # and the cross kernel's (the sparse bound's k(Z, X), scaled in place)
    np.testing.assert_allclose(cross_kernel(kernel, np.zeros((4, 1)), np.ones((4, 1))), 3 * kept)
    np.testing.assert_array_equal(gram, kept)


@pytest.mark.parametrize("kernel", KERNELS, ids=repr)
def test_noise_gradient_matches_finite_differences(kernel):
    _, gradient = white_noise(kernel)
    theta, step = kernel.theta, 1e-6
    for p in range(theta.size):
        e = np.zeros_like(theta)
        e[p] = step
        up = white_noise(kernel.clone_with_theta(theta + e))[0]
        down = white_noise(kernel.clone_with_theta(theta - e))[0]
        assert gradient[p] == pytest.approx((up - down) / (2 * step), rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("kernel", [RBF(1.0) * WhiteKernel(0.1), WhiteKernel(0.1) ** 2])
def test_white_noise_in_other_positions_is_refused(kernel):
    with pytest.raises(ValueError, match="WhiteKernel may only appear"):
        white_noise(kernel)


NOISE_ONLY = "the model explains y as noise"


def _signal_warnings(record):
    return [w for w in record if NOISE_ONLY in str(w.message)]


def test_an_optimum_that_explains_y_as_noise_says_so():
    """The sparse GP with 30 inducing inputs on the unicycle's states, unconstrained,
    from the given kernel alone (``exact_start=0``), starts far from its data's
    length scales and ends with a signal variance of 1e-5 of its noise; the exact GP
    from the same start learns the field, and so does the sparse GP that also starts
    from the exact GP's optimum on a subset (the default)."""
    X, y = Unicycle(n_train=300).training_data(random_state=0)
    kernel = C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2)
    params = dict(normalize_y=True, random_state=0)
    sparse = SparseNonholonomicGPRegressor(kernel, n_inducing=30, exact_start=0, **params)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        sparse.fit(X, y)
    assert len(_signal_warnings(record)) == 1
    assert sparse.kernel_.k1.k1.constant_value < 1e-3 * sparse.kernel_.k2.noise_level
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        default = sparse.set_params(exact_start=256).fit(X, y)
    assert not _signal_warnings(record)
    assert default.kernel_.k1.k1.constant_value > default.kernel_.k2.noise_level
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        exact = NonholonomicGPRegressor(kernel, **params).fit(X, y)
    assert not _signal_warnings(record)
    assert exact.kernel_.k1.k1.constant_value > exact.kernel_.k2.noise_level


def test_an_optimum_that_explains_y_as_noise_without_a_white_kernel_says_so():
    """With the noise in alpha alone (no WhiteKernel), the sparse GP on a linear
    10-feature problem ends with no signal (predictions 0): alpha is the noise the
    guard compares the signal with. The exact GP learns the field."""
    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 10))
    y = X @ rng.normal(size=10)
    y = (y - y.mean()) / y.std()
    params = dict(alpha=0.01, random_state=0)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        sparse = SparseNonholonomicGPRegressor(n_inducing=20, exact_start=0, **params)
        sparse.fit(X, y)
    assert np.abs(sparse.predict(X)).max() < 1e-3  # the collapse itself
    assert len(_signal_warnings(record)) == 1
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        exact = NonholonomicGPRegressor(**params).fit(X, y)
    assert exact.score(X, y) > 0.9 and not _signal_warnings(record)


def test_fixed_hyperparameters_are_the_users_and_not_warned_of():
    rng = np.random.default_rng(0)
    X, y = rng.normal(size=(20, 2)), rng.normal(size=20)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        NonholonomicGPRegressor(C(1e-6) * RBF() + WhiteKernel(1.0), optimizer=None).fit(X, y)
    assert not _signal_warnings(record)


def test_an_optimum_of_a_constant_field_explains_y_as_noise_too():
    """The signal variance may stay while every length scale runs to its upper
    bound: a constant field, y explained as noise (found where a learned constant
    started far from its value). The guard reads how much the prior varies over
    the training inputs, so it says so; a field that varies is not warned of."""
    X = np.random.default_rng(0).uniform(-2, 2, (40, 3))

    def prior(kernel):
        return OutputPrior.initial("shared", kernel, 3)

    start = prior(C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2))
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        check_signal(start, prior(C(1.0) * RBF([1e5] * 3) + WhiteKernel(0.33)), X)
        assert len(_signal_warnings(record)) == 1
        check_signal(start, prior(C(1.0) * RBF([7.5, 11.2, 1.6]) + WhiteKernel(3e-4)), X)
        check_signal(start, prior(C(1.0) * RBF([1e5, 1e5, 1.6]) + WhiteKernel(3e-4)), X)
    assert len(_signal_warnings(record)) == 1


def test_the_signal_check_does_not_depend_on_the_order_of_the_rows():
    """A robot's log starts at rest: 300 rows at one configuration. The check's
    256 rows were the first ones, where no prior varies: an all-noise optimum went
    unwarned, and a good one, with the rest rows jittered by 1e-4, was warned of
    (found by an outside probe). They are spread over all rows, in any order."""
    rng = np.random.default_rng(0)
    moving = rng.uniform(-2, 2, (300, 3))
    still = np.array([0.3, -0.5, 0.7]) + 1e-4 * rng.normal(size=(300, 3))
    X = np.vstack([still, moving])

    def prior(kernel):
        return OutputPrior.initial("shared", kernel, 3)

    start = prior(C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-2))
    cases = {
        "all noise": (C(1.0) * RBF([1e5] * 3) + WhiteKernel(0.33), 1),
        "a field": (C(0.27) * RBF([2.8, 0.47, 0.26]) + WhiteKernel(1e-4), 0),
    }
    for order in (np.arange(len(X)), rng.permutation(len(X)), np.arange(len(X))[::-1]):
        for kernel, warned in cases.values():
            with warnings.catch_warnings(record=True) as record:
                warnings.simplefilter("always")
                check_signal(start, prior(kernel), X[order])
            assert len(_signal_warnings(record)) == warned


def test_a_constrained_model_that_explains_y_as_noise_names_the_constraint_first():
    """A constraint that does not hold for X and y as the estimator sees them (a
    scaler before it in a Pipeline) leaves part of y outside D_q, which only
    noise explains; the optimiser's noise grows to take it in, past the
    off-distribution test's reach, and the fit often explains y as noise (an
    outside probe: 11 of 20 such fits warned of that alone). The warning of a
    constrained model names the constraint first; an unconstrained one's does not."""
    X = np.random.default_rng(0).uniform(-2, 2, (60, 3))
    start = OutputPrior.initial("shared", C(1.0) * RBF([1.0] * 3) + WhiteKernel(1e-3), 3)
    optimum = OutputPrior.initial("shared", C(1e-8) * RBF([1.0] * 3) + WhiteKernel(0.4), 3)
    for constrained in (True, False):
        with pytest.warns(ConvergenceWarning, match=NOISE_ONLY) as record:
            check_signal(start, optimum, X, constrained=constrained)
        named = "check first that the constraint sees X and y as it expects"
        assert (named in str(record[0].message)) == constrained


@pytest.mark.parametrize("scale", [1e-80, 1e80])
@pytest.mark.parametrize("sparse", [False, True], ids=["exact", "sparse"])
def test_the_noise_gradient_holds_at_any_units_of_y(scale, sparse):
    """y times c with every variance times c^2 is the same model: the gradient in
    the log-hyperparameters is the same numbers. The off-distribution term's
    energy / s^4 and the sparse bound's D^2 overflowed (or underflowed) there
    from |c| ~ 1e77, and the optimiser stopped at its start."""
    system = Unicycle()
    X, y = system.training_data(random_state=0)
    X, y = X[:60], y[:60]

    def kernel(c2):
        return C(0.5 * c2, (1e-5 * c2, 1e5 * c2)) * RBF([1.0, 1.2, 0.8]) + WhiteKernel(
            1e-3 * c2, (1e-8 * c2, 1e1 * c2)
        )

    if sparse:
        make = partial(SparseNonholonomicGPRegressor, inducing_points=X[::3])
    else:
        make = NonholonomicGPRegressor
    gradients = []
    for c in (1.0, scale):
        gp = make(kernel(c * c), constraint=system.constraint, alpha=1e-10 * c * c, optimizer=None)
        gp.fit(X, c * y)
        value, gradient = gp.log_marginal_likelihood(gp.kernel_.theta, eval_gradient=True)
        assert np.isfinite(value) and np.all(np.isfinite(gradient))
        gradients.append(gradient)
    np.testing.assert_allclose(gradients[1], gradients[0], rtol=1e-9, atol=1e-9)
