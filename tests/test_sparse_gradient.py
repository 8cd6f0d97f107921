"""The sparse bound's gradient, contracted in closed form, is the tensor one (#29).

The reference below is the gradient as sknhgp computed it before: per block,
dK_uf / dtheta as an (M, B, p) tensor (``cross_kernel_gradient``) and
d K_uf / d Z as an (M, B, d) one, contracted with the adjoint of Kw, and H
summed over the rows. The new code shares only the first pass and the solve.
"""

import warnings
from concurrent.futures import ThreadPoolExecutor
from functools import partial, reduce

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sklearn.gaussian_process.kernels import (
    RBF,
    DotProduct,
    ExpSineSquared,
    Matern,
    WhiteKernel,
)
from sklearn.gaussian_process.kernels import ConstantKernel as C

from _reference import SmoothConstraint, central_differences, constant_constraint
from sknhgp import SparseNonholonomicGPRegressor
from sknhgp._gp._sparse import _bound as _sparse
from sknhgp._gp._sparse._bound import (
    _factor_inducing,
    _inverse_factor,
    bound_statistics,
    sparse_bound,
)
from sknhgp._gp._sparse._rows import InMemoryRows
from sknhgp._gp._sparse._rows import add_statistics as add
from sknhgp._gp._sparse._sigma import (
    Whitening,
    _functions_adjoint,
    _sigma_adjoint,
    whitened_solution,
)
from sknhgp._linalg._cross_gradient import (
    cross_kernel_gradient,
    cross_kernel_input_gradient,
    diag_kernel_gradient,
)
from sknhgp._linalg._kernel_gradient import contract, contract_inputs
from sknhgp._linalg._noise import signal_kernel, white_noise
from sknhgp.kernels import ActiveDims, circle_kernel, control_affine_kernel, torus_kernel

pytestmark = pytest.mark.filterwarnings("ignore:The part of y outside D_q")


@st.composite
def kernels(draw, d, depth=2):
    """Random trees of the kernels the contraction knows and some it does not."""
    scale = st.floats(0.4, 3.0)
    leaves = [
        lambda: C(draw(st.floats(0.1, 3.0))),
        lambda: C(draw(st.floats(0.1, 3.0)), "fixed"),
        lambda: RBF(draw(scale)),
        lambda: RBF(draw(st.lists(scale, min_size=d, max_size=d))),
        lambda: RBF(1.0, "fixed"),
        lambda: ActiveDims(RBF([draw(scale), draw(scale)]), [0, d - 1]),
        lambda: circle_kernel(d - 1, draw(scale)),
        lambda: torus_kernel([0, d - 1], [draw(scale), draw(scale)]),
        lambda: Matern(draw(scale), nu=1.5),  # no closed form: the fallbacks
        lambda: ActiveDims(ExpSineSquared(draw(st.floats(0.5, 2.0)), 3.0), [0]),  # free period
        lambda: DotProduct(draw(st.floats(0.1, 2.0))),
        lambda: control_affine_kernel(ActiveDims(RBF(draw(scale)), [0]), [d - 1]),
    ]
    if depth == 0 or draw(st.booleans()):
        return leaves[draw(st.integers(0, len(leaves) - 1))]()
    left, right = draw(kernels(d, depth - 1)), draw(kernels(d, depth - 1))
    return left + right if draw(st.booleans()) else left * right


@settings(max_examples=100, deadline=None)
@given(data=st.data(), seed=st.integers(0, 2**16))
def test_the_cross_contractions_are_the_tensors_contracted(data, seed):
    rng = np.random.default_rng(seed)
    d = data.draw(st.integers(2, 3))
    kernel = data.draw(kernels(d))
    if data.draw(st.booleans()):
        kernel = kernel + WhiteKernel(0.1)  # zero between distinct argument sets
    shift = 100.0 * rng.normal(size=d)  # far from 0: the expansions must not cancel
    Z, X = rng.normal(size=(5, d)) + shift, rng.normal(size=(9, d)) + shift
    S = rng.normal(size=(5, 9))
    K, G = cross_kernel_gradient(kernel, Z, X)
    expected = np.einsum("pi,pik->k", S, G)
    scale = 1e-9 * np.abs(S).sum()
    np.testing.assert_allclose(contract(kernel, Z, S, Y=X), expected, rtol=1e-9, atol=scale)
    np.testing.assert_allclose(contract(kernel, Z, S, K, X), expected, rtol=1e-9, atol=scale)
    inputs = np.einsum("pi,pid->pd", S, cross_kernel_input_gradient(kernel, Z, X))
    # the fallback differences k(Z +- h e_d, X) (h = 1e-6 |z|): its own rounding
    tolerance = 1e-6 * (1.0 + np.abs(inputs).max())
    np.testing.assert_allclose(contract_inputs(kernel, Z, X, S), inputs, atol=tolerance)


def reference_gradient(rows, kernel, Z, inducing=False):
    """The sparse bound's gradient with the (M, B, p) tensors (sknhgp before #29)."""
    noise_var, noise_grad = white_noise(kernel)
    K_uu, dK_uu = signal_kernel(kernel, Z, True)
    L_uu, dK_uu, jitter = _factor_inducing(K_uu, dK_uu)
    at = Whitening((kernel,), Z, (_inverse_factor(L_uu),), noise_var, noise_grad, (None,))
    sums = rows.total(partial(bound_statistics, at=at, pairs=rows.pairs))
    solution = whitened_solution(sums, at, rows.pairs)
    beta_w, L_inv = solution.beta_w.reshape(len(Z), -1), at.L_invs[0]
    W = _sigma_adjoint(solution.L_w, solution.beta_w).reshape(beta_w.shape * 2)
    W_functions = _functions_adjoint(W, rows.pairs)

    def block(rows):
        K_uf, dK_uf = cross_kernel_gradient(kernel, Z, rows.X)
        k_diag, dk_diag = diag_kernel_gradient(kernel, rows.X)
        k_diag, dk_diag = k_diag - noise_var, dk_diag - noise_grad
        D = 1.0 / (noise_var + rows.noise_floor)
        Kw = L_inv @ K_uf
        T = np.einsum("rpq,qi->rpi", W_functions, Kw)
        g = np.einsum("rpi,ri->pi", T, rows.functions)
        adj_Kw = D * (beta_w @ rows.V.T + 2 * g + rows.traces * Kw)
        adj_uf = L_inv.T @ adj_Kw
        adj_D = (
            np.sum((Kw.T @ beta_w) * rows.V, axis=1)
            + np.sum(g * Kw, axis=0)
            - 0.5 * rows.z_energy
            + 0.5 * rows.m / D
            - 0.5 * rows.traces * (k_diag - np.sum(Kw**2, axis=0))
        )
        dZ = cross_kernel_input_gradient(kernel, Z, rows.X)
        return {
            "H": adj_Kw @ Kw.T,
            "kernel": np.einsum("pi,pik->k", adj_uf, dK_uf) - 0.5 * (D * rows.traces) @ dk_diag,
            "noise": -np.sum(adj_D * D**2),
            "Z": np.einsum("pi,pid->pd", adj_uf, dZ),
        }

    blocks = [rows.rows[s] for s in np.array_split(np.arange(len(rows.rows.X)), 3)]
    total = reduce(add, map(block, blocks))
    H = total["H"]
    H_lower = np.tril(H, -1) + 0.5 * np.diag(np.diag(H))
    gradient = total["kernel"] + total["noise"] * noise_grad + noise_grad * sums["off_weight"]
    for k in range(dK_uu.shape[2]):
        gradient[k] -= np.sum((L_inv @ dK_uu[:, :, k] @ L_inv.T) * H_lower)
    if not inducing:
        return gradient
    adj_uu = -L_inv.T @ H_lower @ L_inv
    adj_uu = 0.5 * (adj_uu + adj_uu.T)
    dK_zz = cross_kernel_input_gradient(kernel, Z, Z)
    dZ = total["Z"] + np.einsum("pq,pqd->pd", adj_uu + adj_uu.T, dK_zz)
    factor, largest = jitter
    dZ[largest] += factor * np.trace(adj_uu) * 2 * dK_zz[largest, largest]
    return np.concatenate([gradient, dZ.ravel()])


CONSTRAINTS = {
    "varying rank": SmoothConstraint(1, 2, 4, 2, 2, drop=True),
    "constant": constant_constraint,
    "none": None,
}


def fitted(kernel, constraint, seed=0, N=40, n_inducing=6, alpha=1e-3):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(N, 2))
    Y = np.column_stack([np.sin(X[:, 0]), np.cos(X[:, 1]), X[:, 0] * X[:, 1], X[:, 1]])
    Y = Y + 0.1 * rng.normal(size=Y.shape)
    gp = SparseNonholonomicGPRegressor(
        kernel,
        constraint=constraint,
        n_inducing=n_inducing,
        random_state=seed,
        optimizer=None,
        alpha=alpha,
    )
    return gp.fit(X, Y), X


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    data=st.data(),
    seed=st.integers(0, 2**16),
    name=st.sampled_from(list(CONSTRAINTS)),
    per_point=st.booleans(),
)
def test_the_bound_gradient_is_the_tensor_implementations(data, seed, name, per_point):
    kernel = data.draw(kernels(2)) + WhiteKernel(0.05)
    alpha = np.random.default_rng(seed).uniform(1e-3, 1e-2, 40) if per_point else 1e-3
    gp, X = fitted(kernel, CONSTRAINTS[name], seed % 7, alpha=alpha)
    model = gp._model
    Z = gp.inducing_points_ + 0.05
    rows = InMemoryRows.of(X, model.training, model.data.noise_floor, block=16)
    fit = sparse_bound(rows, [(gp.kernel_, None)], Z, True, inducing_gradient=True)
    expected = reference_gradient(rows, gp.kernel_, Z, inducing=True)
    p = gp.kernel_.theta.size
    scale = np.abs(expected[:p]).max()
    np.testing.assert_allclose(fit.gradient[:p], expected[:p], rtol=1e-7, atol=1e-9 * scale)
    # the reference differences k(Z +- h e_d, X) (h = 1e-6) for kernels with no
    # analytic input gradient there (ExpSineSquared, Matern): their own rounding,
    # relative to the gradient's scale (the Z part is ~0 when K_uu has low rank)
    np.testing.assert_allclose(
        fit.gradient[p:], expected[p:], rtol=1e-5, atol=1e-6 * np.abs(expected).max()
    )


@pytest.mark.parametrize(
    "kernel",
    [
        C(1.0) * RBF([1.0, 1.5]) + WhiteKernel(0.05),
        C(0.7) * torus_kernel([0, 1], [1.0, 0.6]) + WhiteKernel(0.05),
        control_affine_kernel(C(1.0) * ActiveDims(RBF(1.2), [0]), [1]) + WhiteKernel(0.05),
        C(1.0) * Matern(1.2, nu=2.5) + WhiteKernel(0.05),  # the fallback
    ],
    ids=["RBF ARD", "torus", "control-affine", "Matern"],
)
@pytest.mark.parametrize("name", CONSTRAINTS)
def test_the_bound_gradient_is_its_finite_differences(kernel, name):
    gp, _ = fitted(kernel, CONSTRAINTS[name], N=50, n_inducing=7)
    point = np.concatenate([gp.kernel_.theta + 0.1, (gp.inducing_points_ + 0.05).ravel()])
    value, gradient = gp.log_marginal_likelihood(point, eval_gradient=True)
    assert value == gp.log_marginal_likelihood(point)
    h = 1e-5
    numeric = central_differences(gp.log_marginal_likelihood, point, h)
    # central differences: h^2 |f'''| ~ 1e-10 and rounding eps |f| / h ~ 1e-9 here
    np.testing.assert_allclose(gradient, numeric, rtol=1e-5, atol=1e-6 * np.abs(numeric).max())


BLOCK = 16 * 7 * 8  # bytes of one block's K_uf (or Kw): 16 rows, 7 inducing points


@pytest.mark.parametrize(
    "budget, whitened, kernels",
    # blocks of 16, 16, 16, 2 rows; each keeps (Kw, K_uf), Kw alone or nothing:
    # Kw first, for as many blocks as fit, then K_uf
    [(0, 8, 8), (2 * BLOCK, 6, 8), (3 * BLOCK, 5, 8), (6 * BLOCK, 4, 6), (2**28, 4, 4)],
)
def test_keeping_the_cross_kernels_changes_nothing(budget, whitened, kernels, monkeypatch):
    # none, some or all of the blocks' K_uf and Kw kept from the bound's pass
    kernel = C(1.0) * RBF([1.0, 1.5]) + WhiteKernel(0.05)
    gp, X = fitted(kernel, CONSTRAINTS["varying rank"], N=50, n_inducing=7)
    model = gp._model
    rows = InMemoryRows.of(X, model.training, model.data.noise_floor, block=16)
    monkeypatch.setattr(_sparse, "_KEPT_BYTES", budget)
    calls = {"whitened": 0, "kernel": 0}

    def counted(name, function):
        return lambda *a, **k: calls.__setitem__(name, calls[name] + 1) or function(*a, **k)

    monkeypatch.setattr(_sparse, "whitened_cross", counted("whitened", _sparse.whitened_cross))
    monkeypatch.setattr(_sparse, "cross_kernel", counted("kernel", _sparse.cross_kernel))
    with rows.reusing():  # twice, in the same arrays
        fits = [
            sparse_bound(rows, [(gp.kernel_, None)], gp.inducing_points_, True, True) for _ in "ab"
        ]
    assert calls == {"whitened": 2 * whitened, "kernel": 2 * kernels}
    np.testing.assert_array_equal(fits[0].gradient, fits[1].gradient)
    fit = fits[0]
    expected = reference_gradient(rows, gp.kernel_, gp.inducing_points_, inducing=True)
    np.testing.assert_allclose(fit.gradient, expected, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("entries", [1, 2 * 7 * 5, 2**18])  # chunks of 1, a few, all columns
def test_the_gradient_does_not_depend_on_the_chunks_of_its_products(entries, monkeypatch):
    kernel = C(1.0) * RBF([1.0, 1.5]) + WhiteKernel(0.05)
    gp, X = fitted(kernel, CONSTRAINTS["varying rank"], N=50, n_inducing=7)
    model = gp._model
    rows = InMemoryRows.of(X, model.training, model.data.noise_floor, block=16)
    monkeypatch.setattr(_sparse, "_CHUNK_ENTRIES", entries)
    fit = sparse_bound(
        rows, [(gp.kernel_, None)], gp.inducing_points_, True, inducing_gradient=True
    )
    expected = reference_gradient(rows, gp.kernel_, gp.inducing_points_, inducing=True)
    np.testing.assert_allclose(fit.gradient, expected, rtol=1e-9, atol=1e-12)


def test_an_optimiser_that_evaluates_in_threads_gets_each_evaluation_right():
    """Inside the fit the evaluations fill the same arrays: an optimiser evaluating
    from several threads at once (a parallel multi-start) got values off by 6% and
    gradients by 2e7, without an error (found by an outside probe). Other threads
    get arrays of their own."""
    rng = np.random.default_rng(6)
    X, Y, Z = rng.uniform(-2, 2, (3000, 2)), rng.normal(size=(3000, 4)), rng.uniform(-2, 2, (40, 2))
    seen = []

    def threaded_optimizer(obj_func, initial_theta, bounds):
        starts = [initial_theta + rng.normal(scale=0.3, size=initial_theta.size) for _ in range(4)]
        with ThreadPoolExecutor(4) as pool:
            seen.extend(zip(starts * 3, pool.map(obj_func, starts * 3)))
        return initial_theta, obj_func(initial_theta)[0]

    gp = SparseNonholonomicGPRegressor(
        C(1.0) * RBF([1.0] * 2) + WhiteKernel(0.1),
        constraint=CONSTRAINTS["varying rank"],
        inducing_points=Z,
        optimizer=threaded_optimizer,
        exact_start=0,  # the optimizer would see the exact GP's objective too
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # random targets: off the distribution
        gp.fit(X, Y)
        for theta, (value, gradient) in seen:
            expected, expected_gradient = gp.log_marginal_likelihood(theta, eval_gradient=True)
            assert -value == expected
            np.testing.assert_array_equal(-gradient, expected_gradient)


@pytest.mark.parametrize("constraint", list(CONSTRAINTS), ids=str)
@pytest.mark.parametrize("axes", [(0, 1, 2, 3), (2, 0, 2)], ids=["one per output", "repeated"])
def test_terms_of_one_output_each_are_the_general_sums(constraint, axes, monkeypatch):
    """W_r = s_r^2 e_a e_a^T ("independent"): the sums of one entry of P_i per pair
    of terms (_axes.py) against the general ones, forced by a zero second column
    in each L_r (the same W_r): bound, gradient in the kernels and Z, d / d s_r."""
    kernel = C(1.0) * RBF([1.0, 1.5]) + WhiteKernel(0.05)
    gp, X = fitted(kernel, CONSTRAINTS[constraint], N=50, n_inducing=7)
    model = gp._model
    rows = InMemoryRows.of(X, model.training, model.data.noise_floor, block=16)
    rng = np.random.default_rng(1)
    kernels = [kernel] + [C(rng.uniform(0.5, 2)) * RBF(rng.uniform(0.5, 2, 2)) for _ in axes[1:]]
    factors = []
    for axis in axes:
        L = np.zeros((4, 1))
        L[axis, 0] = rng.uniform(0.5, 2.0)
        factors.append(L)
    calls = {"axis": 0}
    grams = _sparse.axis_grams
    monkeypatch.setattr(
        _sparse, "axis_grams", lambda *a: calls.__setitem__("axis", calls["axis"] + 1) or grams(*a)
    )
    Z = gp.inducing_points_
    by_axes = sparse_bound(rows, list(zip(kernels, factors)), Z, True, True)
    assert calls["axis"] == 4  # the blocks of 50 rows, 16 at a time: this path was taken
    padded = [np.hstack([L, np.zeros_like(L)]) for L in factors]
    general = sparse_bound(rows, list(zip(kernels, padded)), Z, True, True)
    assert calls["axis"] == 4
    scale = max(1.0, abs(general.log_likelihood))
    assert abs(by_axes.log_likelihood - general.log_likelihood) < 1e-12 * scale
    np.testing.assert_allclose(by_axes.gradient, general.gradient, rtol=1e-9, atol=1e-9 * scale)
    # d / d s_r: the entry of L_r on its axis (the others are not parameters)
    for axis, mine, theirs in zip(axes, by_axes.factor_gradients, general.factor_gradients):
        np.testing.assert_allclose(mine[axis, 0], theirs[axis, 0], rtol=1e-9, atol=1e-9 * scale)
    for mine, theirs in zip(by_axes.betas, general.betas):
        np.testing.assert_allclose(mine[:, 0], theirs[:, 0], rtol=1e-9, atol=1e-12)
