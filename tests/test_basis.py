"""Frames of D_q = ker A(q): orthonormal, annihilated by A, and P = I - A^+ A."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from _reference import constant_constraint, constraint_fields, nh_gram, projectors
from sknhgp._geometry import _frames
from sknhgp._geometry._frames import Frames


@st.composite
def constraint_matrices(draw):
    constraint, d = draw(constraint_fields())
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    return constraint(rng.normal(size=(draw(st.integers(1, 9)), d)))


@given(constraint_matrices())
def test_frames_are_orthonormal_bases_of_the_kernel_of_A(A):
    basis = Frames.from_constraint(A)
    n = A.shape[2]
    P_ref = projectors(A)
    for i in range(A.shape[0]):
        U = basis.columns[basis.owner == i].T
        assert U.shape[1] == n - np.linalg.matrix_rank(A[i])
        np.testing.assert_allclose(U.T @ U, np.eye(U.shape[1]), atol=1e-12)
        assert np.abs(A[i] @ U).max(initial=0) <= 1e-12 * np.linalg.norm(A[i])
        np.testing.assert_allclose(U @ U.T, P_ref[i], atol=1e-12)


@given(constraint_matrices())
def test_rotation_splits_vectors_exactly(A):
    basis = Frames.from_constraint(A)
    Y = np.random.default_rng(0).normal(size=(A.shape[0], A.shape[2]))
    P = projectors(A)
    projected = np.einsum("iab,ib->ia", P, Y)
    np.testing.assert_allclose(basis.project(Y), projected, atol=1e-12)
    off = np.sum((Y - projected) ** 2, axis=1)
    np.testing.assert_allclose(basis.off_distribution_energy(Y), off, atol=1e-12)
    np.testing.assert_allclose(basis.projector_diagonal(), np.einsum("iaa->ia", P), atol=1e-12)
    # lift is the adjoint of reduce: <U^T y, h> = <y, U h>
    h = np.random.default_rng(1).normal(size=basis.n_reduced)
    assert np.isclose(basis.reduce(Y) @ h, np.sum(Y * basis.lift(h)))


@given(constraint_matrices())
def test_reduced_gram_is_the_nh_gram_in_adapted_coordinates(A):
    basis = Frames.from_constraint(A)
    rng = np.random.default_rng(2)
    Z = rng.normal(size=(A.shape[0], 2))
    K = np.exp(-0.5 * np.sum((Z[:, None] - Z[None]) ** 2, axis=-1))
    G = basis.gram(K)
    # U_blk G U_blk^T = [P_i k_ij P_j]: lift both sides
    lifted = basis.lift(basis.lift(G).reshape(-1, basis.n_reduced).T)
    P = projectors(A)
    ambient = lifted.reshape(P.shape[0] * P.shape[1], -1)
    np.testing.assert_allclose(ambient, nh_gram(K, P, P), atol=1e-12)
    assert np.linalg.eigvalsh(G).min(initial=0) >= -1e-12  # Prop. 2: PSD
    # contract is the adjoint of gram at a a^T - W: sum(S * K') = sum((a a^T - W) * gram(K'))
    W = rng.normal(size=G.shape)
    W = W + W.T
    a = rng.normal(size=G.shape[0])
    K2 = rng.normal(size=K.shape)
    K2 = K2 + K2.T
    S = basis.contract(W, basis.pullback(a))
    assert np.isclose(np.sum(S * K2), np.sum((np.outer(a, a) - W) * basis.gram(K2)))


@given(constraint_matrices())
def test_lift_energy_is_the_squared_norm_of_the_lift(A):
    basis = Frames.from_constraint(A)
    H = np.random.default_rng(1).normal(size=(basis.n_reduced, 5))
    lifted = np.einsum("iak,ial->ikl", basis.rotation, _padded(basis, H))  # U_i h_i, by hand
    np.testing.assert_allclose(basis.lift_energy(H), np.sum(lifted**2, axis=2), atol=1e-12)


def _padded(basis, H):
    full = np.zeros((basis.n_points, basis.n_outputs, H.shape[1]))
    full[basis.in_distribution] = H
    return full


def test_constant_constraint_is_detected_as_shared():
    X = np.zeros((5, 3))
    basis = Frames.from_constraint(constant_constraint(X))
    assert basis.shared and basis.uniform_dim == 2
    varying = constant_constraint(X)
    varying[0, 1, 2] = 2.0
    assert not Frames.from_constraint(varying).shared


def test_rank_tolerance_drops_rounding_level_rows():
    A = np.array([[[1.0, 0.0, 0.0], [1.0, 1e-17, 0.0]]])
    assert Frames.from_constraint(A).rank[0] == 1
    A = np.array([[[1.0, 0.0, 0.0], [1.0, 1e-6, 0.0]]])
    assert Frames.from_constraint(A).rank[0] == 2


@pytest.mark.parametrize("k", [0, 3])
def test_no_and_full_rank_constraints(k):
    A = np.zeros((4, k, 3)) if k == 0 else np.tile(np.eye(3), (4, 1, 1))
    basis = Frames.from_constraint(A)
    assert basis.n_reduced == 4 * (3 - k)


@pytest.mark.parametrize("tile", [(64, 1 << 17), (7, 60)])  # one column tile; many, ragged
def test_contract_over_several_tiles_is_the_formula(monkeypatch, tile):
    """S_ij = g_i . g_j - sum_ab (C_i C_j^T)_ab W_(ia),(jb) for a symmetric W, across
    tiles of rows and columns; only W's upper triangle is read (the transpose of
    LAPACK's lower inverse), so NaN below its diagonal, within the points' blocks
    too, must change nothing."""
    monkeypatch.setattr(_frames, "_TILE_ROWS", tile[0])
    monkeypatch.setattr(_frames, "_TILE_ENTRIES", tile[1])
    rng = np.random.default_rng(0)
    phi = rng.uniform(-3, 3, 300)  # 300 points: five rows of tiles of 64
    A = np.stack([np.sin(phi), -np.cos(phi), 0 * phi], 1)[:, None, :]
    basis = Frames.from_constraint(A)
    m = basis.uniform_dim
    W = rng.normal(size=(300 * m, 300 * m))
    W = W + W.T
    g = rng.normal(size=(300, 3))
    C = basis.coupling.reshape(300, m, 3)
    expected = g @ g.T - np.einsum("iak,jbk,iajb->ij", C, C, W.reshape(300, m, 300, m))
    np.testing.assert_allclose(basis.contract(W, g), expected, rtol=1e-12, atol=1e-10)
    upper = np.where(np.tri(300 * m, k=-1, dtype=bool), np.nan, W)
    np.testing.assert_allclose(basis.contract(upper, g), expected, rtol=1e-12, atol=1e-10)


def test_the_frames_of_one_point_are_its_frames_among_others():
    # one point skips the test for a shared frame and the broadcast: the same numbers
    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(6, 2, 4)), rng.normal(size=(6, 2))
    A[2, 1] = 2 * A[2, 0]  # a point of lower rank
    root = rng.normal(size=(6, 4, 4))
    M = root @ root.transpose(0, 2, 1) + 4 * np.eye(4)
    for args in ((A,), (A, b), (A, b, M), (A, None, M)):
        batch = Frames.from_constraint(*args)
        for i in range(len(A)):
            one = Frames.from_constraint(*(a if a is None else a[i : i + 1] for a in args))
            assert one.shared
            for name in ("rotation", "rank", "particular", "coupling_frames"):
                np.testing.assert_array_equal(getattr(one, name), getattr(batch, name)[i : i + 1])
