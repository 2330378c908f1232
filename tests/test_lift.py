"""Tests for trajopt.lift: the spectrahedral lift of conv(SO(n)) (paper Section II-B).

Organised by property: the basis, the map A and its adjoint, rank-one points, the n = 3 lift
``L``, hull membership, the paper's printed numbers, and argument errors.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation
from scipy.stats import special_ortho_group

from trajopt import lie, lift
from trajopt.errors import InputError

SETTINGS = settings(max_examples=60, deadline=None)

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False, allow_subnormal=False)


def frob(A, B):
    return float(np.sum(np.asarray(A) * np.asarray(B)))


def symmetric(M):
    return 0.5 * (M + np.swapaxes(M, -1, -2))


def orthogonality_error(X):
    n = X.shape[-1]
    return np.linalg.norm(np.swapaxes(X, -1, -2) @ X - np.eye(n), axis=(-2, -1))


def random_psd_trace_one(rng, m):
    G = rng.standard_normal((m, m))
    Z = G @ G.T
    return Z / np.trace(Z)


# --------------------------------------------------------------------------------------------
# the basis A_ij: shape, symmetric, traceless
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_basis_symmetric_traceless(n):
    B = lift.basis(n)
    m = 2 ** (n - 1)
    assert B.shape == (n, n, m, m)
    for i in range(n):
        for j in range(n):
            np.testing.assert_array_equal(B[i, j], B[i, j].T)
            assert np.trace(B[i, j]) == 0.0
            assert np.abs(B[i, j]).max() > 0.5  # not trivially zero


def test_basis_is_read_only():
    B = lift.basis(3)
    with pytest.raises(ValueError, match="read-only"):  # numpy's own error
        B[0, 0, 0, 0] = 1.0


# --------------------------------------------------------------------------------------------
# A A^dagger
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [3, 4, 5])
def test_project_adjoint_is_multiple_of_identity(n):
    rng = np.random.default_rng(n)
    for _ in range(20):
        Y = rng.standard_normal((n, n))
        np.testing.assert_allclose(
            lift.project(lift.adjoint(Y)), 2 ** (n - 1) * Y, rtol=0, atol=1e-12
        )


def test_project_adjoint_n2_is_projection_onto_rotation_scalings():
    rng = np.random.default_rng(20)
    for _ in range(20):
        Y = rng.standard_normal((2, 2))
        a = 0.5 * (Y[0, 0] + Y[1, 1])
        b = 0.5 * (Y[1, 0] - Y[0, 1])
        P = np.array([[a, -b], [b, a]])
        # P is the Frobenius-orthogonal projection: the residual is orthogonal to the subspace
        assert abs(frob(Y - P, np.eye(2))) < 1e-12
        assert abs(frob(Y - P, [[0.0, -1.0], [1.0, 0.0]])) < 1e-12
        np.testing.assert_allclose(lift.project(lift.adjoint(Y)), 4 * P, rtol=0, atol=1e-12)


@SETTINGS
@given(st.integers(2, 5), st.data())
def test_adjoint_is_adjoint_of_project(n, data):
    m = 2 ** (n - 1)
    Z = symmetric(data.draw(arrays(np.float64, (m, m), elements=finite)))
    Y = data.draw(arrays(np.float64, (n, n), elements=finite))
    lhs = frob(lift.project(Z), Y)
    rhs = frob(Z, lift.adjoint(Y))
    scale = 1.0 + np.abs(Z).sum() * np.abs(Y).sum()
    assert abs(lhs - rhs) <= 1e-12 * scale


@SETTINGS
@given(st.integers(2, 5), st.data())
def test_adjoint_keeps_trace_and_symmetry(n, data):
    Y = data.draw(arrays(np.float64, (n, n), elements=finite))
    M = lift.adjoint(Y)
    np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-12)
    assert abs(np.trace(M)) <= 1e-12 * (1 + np.abs(Y).sum())


def test_project_and_adjoint_are_batched():
    rng = np.random.default_rng(21)
    Z = symmetric(rng.standard_normal((2, 3, 4, 4)))
    Y = rng.standard_normal((2, 3, 3, 3))
    P = lift.project(Z)
    M = lift.adjoint(Y)
    assert P.shape == (2, 3, 3, 3)
    assert M.shape == (2, 3, 4, 4)
    for i, j in itertools.product(range(2), range(3)):
        np.testing.assert_allclose(P[i, j], lift.project(Z[i, j]), rtol=0, atol=1e-14)
        np.testing.assert_allclose(M[i, j], lift.adjoint(Y[i, j]), rtol=0, atol=1e-14)


# --------------------------------------------------------------------------------------------
# rank-one trace-one points: into SO(2), SO(3); not into SO(4)
# --------------------------------------------------------------------------------------------


def test_rank_one_maps_into_so2():
    rng = np.random.default_rng(30)
    for q in rng.standard_normal((200, 2)):
        R = lift.rotation_from_unit_vector(q)
        u = q / np.linalg.norm(q)
        np.testing.assert_allclose(lift.project(np.outer(u, u)), R, rtol=0, atol=1e-15)
        assert R.shape == (2, 2)
        assert orthogonality_error(R) < 1e-12
        assert abs(np.linalg.det(R) - 1.0) < 1e-12


def test_rank_one_maps_into_so3():
    rng = np.random.default_rng(31)
    Q = rng.standard_normal((200, 4))
    R = lift.rotation_from_unit_vector(Q)
    assert R.shape == (200, 3, 3)
    assert np.max(lie.orthogonality_error(R)) < 1e-12
    np.testing.assert_allclose(np.linalg.det(R), 1.0, rtol=0, atol=1e-12)
    # scale invariance: q is normalised internally, and q, -q give the same rotation
    np.testing.assert_allclose(lift.rotation_from_unit_vector(-3.0 * Q), R, rtol=0, atol=1e-14)


def test_rank_one_does_not_map_into_so4():
    rng = np.random.default_rng(32)
    Q = rng.standard_normal((200, 8))
    Q /= np.linalg.norm(Q, axis=1, keepdims=True)
    X = lift.project(Q[:, :, None] * Q[:, None, :])
    err = orthogonality_error(X)
    assert np.mean(err > 1e-3) > 0.75
    # the same measurement for n = 3 is at rounding level, so the check discriminates
    Q3 = rng.standard_normal((200, 4))
    Q3 /= np.linalg.norm(Q3, axis=1, keepdims=True)
    assert np.max(orthogonality_error(lift.project(Q3[:, :, None] * Q3[:, None, :]))) < 1e-12


def _signed_permutations():
    for perm in itertools.permutations(range(4)):
        for tail in itertools.product([1.0, -1.0], repeat=3):
            yield perm, np.array((1.0,) + tail)  # q and -q give one rotation: fix one sign


def test_rotation_from_unit_vector_matches_scipy_quaternions():
    search = np.random.default_rng(33).standard_normal((10, 4))
    ours = lift.rotation_from_unit_vector(search)
    matches = [
        (perm, signs)
        for perm, signs in _signed_permutations()
        if np.allclose(
            Rotation.from_quat(search[:, list(perm)] * signs).as_matrix(), ours, atol=1e-12
        )
    ]
    assert len(list(_signed_permutations())) == 8 * 24
    assert len(matches) == 1, matches
    perm, signs = matches[0]
    Q = np.random.default_rng(34).standard_normal((200, 4))
    ref = Rotation.from_quat(Q[:, list(perm)] * signs).as_matrix()
    np.testing.assert_allclose(lift.rotation_from_unit_vector(Q), ref, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------------------------
# the n = 3 lift L(X) = (I + A^dagger(X)) / 4
# --------------------------------------------------------------------------------------------


@SETTINGS
@given(arrays(np.float64, (3, 3), elements=finite))
def test_project_of_lift_is_identity(X):
    L = lift.lift_of(X)
    np.testing.assert_allclose(L, L.T, rtol=0, atol=1e-14)
    assert abs(np.trace(L) - 1.0) < 1e-12
    np.testing.assert_allclose(lift.project(L), X, rtol=0, atol=1e-12)


@SETTINGS
@given(arrays(np.float64, (4, 4), elements=finite))
def test_lift_of_project_is_identity_on_trace_one(S):
    S = symmetric(S)
    Z = S + (1.0 - np.trace(S)) / 4.0 * np.eye(4)
    np.testing.assert_allclose(lift.lift_of(lift.project(Z)), Z, rtol=0, atol=1e-12)


def test_lift_of_rotation_is_rank_one_psd():
    rng = np.random.default_rng(40)
    R = lie.random_rotation(rng, 100)
    w = np.linalg.eigvalsh(lift.lift_of(R))
    np.testing.assert_allclose(w[:, :3], 0.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(w[:, 3], 1.0, rtol=0, atol=1e-12)


def test_lift_of_zero():
    np.testing.assert_allclose(lift.lift_of(np.zeros((3, 3))), np.eye(4) / 4, rtol=0, atol=0)


def test_lift_of_reflections_has_eigenvalue_minus_half():
    for X in (-np.eye(3), np.diag([1.0, 1.0, -1.0])):
        assert abs(np.linalg.eigvalsh(lift.lift_of(X))[0] + 0.5) < 1e-12


# --------------------------------------------------------------------------------------------
# membership in conv(SO(3)) and conv(SO(n))
# --------------------------------------------------------------------------------------------


def test_in_conv_so3_accepts_rotations_and_zero():
    rng = np.random.default_rng(50)
    R = lie.random_rotation(rng, 200)
    assert np.all(lift.in_conv_so3(R))
    assert lift.in_conv_so3(np.zeros((3, 3)))
    assert abs(lift.conv_so3_margin(np.zeros((3, 3))) - 0.25) < 1e-15


def test_in_conv_so3_accepts_convex_combinations():
    rng = np.random.default_rng(51)
    for k in (2, 3, 5, 10):
        for _ in range(40):
            R = lie.random_rotation(rng, k)
            w = rng.dirichlet(np.ones(k))
            assert lift.in_conv_so3(np.einsum("k,kij->ij", w, R), tol=1e-12)


def test_in_conv_so3_rejects_reflections_and_scaled_rotations():
    rng = np.random.default_rng(52)
    assert not lift.in_conv_so3(np.diag([1.0, 1.0, -1.0]))
    assert not lift.in_conv_so3(-np.eye(3))
    for R in lie.random_rotation(rng, 50):
        assert not lift.in_conv_so3(1.01 * R)
        assert not lift.in_conv_so3(R @ np.diag([1.0, 1.0, -1.0]))  # det -1, orthogonal
        assert lift.in_conv_so3(0.99 * R)


def test_in_conv_son_agrees_with_in_conv_so3():
    rng = np.random.default_rng(53)
    R = lie.random_rotation(rng, 3)
    cases = [
        R[0],
        np.zeros((3, 3)),
        (R[0] + R[1] + R[2]) / 3,
        1.01 * R[1],
        np.diag([1.0, 1.0, -1.0]),
        -np.eye(3),
    ]
    expected = [True, True, True, False, False, False]
    for X, want in zip(cases, expected, strict=True):
        assert bool(lift.in_conv_so3(X)) is want
        assert lift.in_conv_son(X) is want


def test_in_conv_son_n4():
    Q1, Q2 = special_ortho_group.rvs(4, size=2, random_state=54)
    assert lift.in_conv_son(0.5 * (Q1 + Q2))
    assert lift.in_conv_son(Q1)
    assert not lift.in_conv_son(np.diag([1.0, 1.0, 1.0, -1.0]))


def test_in_conv_son_rejects_bad_shape():
    with pytest.raises(InputError):
        lift.in_conv_son(np.zeros((3, 4)))


# --------------------------------------------------------------------------------------------
# the paper's printed table (Section V)
# --------------------------------------------------------------------------------------------

Z1 = np.array(
    [
        [0.7011, 0.1899, -0.3764, 0.1783],
        [0.1899, 0.0515, -0.1020, 0.0483],
        [-0.3764, -0.1020, 0.2021, -0.0957],
        [0.1783, 0.0483, -0.0957, 0.0453],
    ]
)
R1 = np.array(
    [
        [0.4930, 0.6562, -0.5713],
        [-0.8494, 0.5052, -0.1526],
        [0.1885, 0.5605, 0.8064],
    ]
)


def test_paper_table_z1_maps_to_r1():
    np.testing.assert_allclose(lift.project(Z1), R1, rtol=0, atol=3e-4)


def test_paper_table_z1_is_rank_one():
    w = np.linalg.eigvalsh(Z1)
    assert w[-1] > 0.9999
    assert np.all(np.abs(w[:-1]) < 1e-3)
    # and its top eigenvector alone gives R1 to the printed precision
    eta = np.linalg.eigh(Z1)[1][:, -1]
    np.testing.assert_allclose(lift.rotation_from_unit_vector(eta), R1, rtol=0, atol=3e-4)


# --------------------------------------------------------------------------------------------
# argument errors
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 0, -2, 2.0, "3"])
def test_basis_rejects_bad_n(n):
    with pytest.raises(InputError):
        lift.basis(n)


@pytest.mark.parametrize("shape", [(3, 3), (1, 1), (6, 6), (4, 3), (4,)])
def test_project_rejects_bad_size(shape):
    with pytest.raises(InputError):
        lift.project(np.zeros(shape))


@pytest.mark.parametrize("length", [8, 3, 1])
def test_rotation_from_unit_vector_rejects_bad_length(length):
    with pytest.raises(InputError):
        lift.rotation_from_unit_vector(np.ones(length))


def test_rotation_from_unit_vector_rejects_zero():
    with pytest.raises(InputError):
        lift.rotation_from_unit_vector(np.zeros(4))


def test_lift_of_rejects_non_3x3():
    with pytest.raises(InputError):
        lift.lift_of(np.eye(4))


def test_adjoint_rejects_bad_shape():
    with pytest.raises(InputError):
        lift.adjoint(np.zeros((2, 3)))


def test_random_psd_points_map_into_hull():
    """A(Z) for PSD trace-one Z lies in conv(SO(3)): the hull statement, one direction.

    Independent oracle (not in_conv_so3, which only recomputes lambda_min(Z)): a point of the
    hull satisfies every supporting inequality <C, X> <= max_{R in SO(3)} <C, R>, the latter from
    the SVD Procrustes solution; tested with random C, and its singular values are <= 1."""
    rng = np.random.default_rng(60)
    for _ in range(100):
        X = lift.project(random_psd_trace_one(rng, 4))
        C = rng.normal(size=(20, 3, 3))
        U, _, Vt = np.linalg.svd(C)
        D = np.ones((20, 3))
        D[:, 2] = np.sign(np.linalg.det(U @ Vt))
        best = np.einsum("nij,nij->n", C, (U * D[:, None, :]) @ Vt)
        assert np.all(np.einsum("nij,ij->n", C, X) <= best + 1e-12)
        assert np.linalg.svd(X, compute_uv=False).max() <= 1 + 1e-12
