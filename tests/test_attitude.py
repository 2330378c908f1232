"""Tests for trajopt.attitude: max <C, R> over conv(SO(3)) (paper Section III, Lemma 1).

Oracles computed here, independently of the library: the SVD (Procrustes) solution, scipy's
``Rotation.align_vectors`` (Kabsch), and the eigenvalues of ``A^dagger(C)``.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from trajopt import attitude, lie, lift
from trajopt.errors import InputError

SETTINGS = settings(max_examples=60, deadline=None)

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False, allow_subnormal=False)
cost_matrices = arrays(np.float64, (3, 3), elements=finite)


def procrustes(C):
    """argmax_{R in SO(3)} <C, R> = U diag(1, 1, det(U V^T)) V^T for C = U S V^T."""
    U, _, Vt = np.linalg.svd(C)
    d = np.linalg.det(U @ Vt)
    return U @ np.diag([1.0, 1.0, d]) @ Vt


def well_separated(C, rel_gap=1e-4):
    """The top eigenvalue of A^dagger(C) is simple with a relative gap (unique, well-posed)."""
    w = np.linalg.eigvalsh(lift.adjoint(C))
    scale = max(1.0, np.abs(w).max())
    return w[-1] - w[-2] > rel_gap * scale


def assert_rotation(R, tol=1e-12):
    assert lie.orthogonality_error(R) < tol
    assert abs(np.linalg.det(R) - 1.0) < tol


# --------------------------------------------------------------------------------------------
# eig agrees with the SVD Procrustes solution and with scipy's Wahba solver
# --------------------------------------------------------------------------------------------


@SETTINGS
@given(cost_matrices)
def test_eig_matches_procrustes(C):
    assume(well_separated(C))
    res = attitude.maximize_alignment(C)
    Rp = procrustes(C)
    scale = 1.0 + np.abs(C).max()
    assert_rotation(res.rotation)
    np.testing.assert_allclose(res.rotation, Rp, rtol=0, atol=1e-9)
    assert abs(res.value - np.sum(C * Rp)) < 1e-9 * scale
    assert bool(res.unique)


@st.composite
def wahba_problems(draw):
    k = draw(st.integers(3, 8))
    unit = st.floats(-1.0, 1.0, allow_subnormal=False)
    a = draw(arrays(np.float64, (k, 3), elements=unit))
    b = draw(arrays(np.float64, (k, 3), elements=unit))
    weights = draw(arrays(np.float64, k, elements=st.floats(0.1, 10.0)))
    return a, b, weights


@SETTINGS
@given(wahba_problems())
def test_eig_matches_scipy_align_vectors(problem):
    a, b, weights = problem
    # scipy: R minimising sum_k w_k |a_k - R b_k|^2, i.e. maximising <sum_k w_k a_k b_k^T, R>
    C = np.einsum("k,ka,kb->ab", weights, a, b)
    assume(well_separated(C))
    R_ref, _ = Rotation.align_vectors(a, b, weights=weights)
    res = attitude.maximize_alignment(C)
    np.testing.assert_allclose(res.rotation, R_ref.as_matrix(), rtol=0, atol=1e-9)
    assert abs(res.value - np.sum(C * R_ref.as_matrix())) < 1e-9 * (1 + np.abs(C).max())


@SETTINGS
@given(cost_matrices)
def test_value_is_inner_product_and_top_eigenvalue(C):
    res = attitude.maximize_alignment(C)
    w = np.linalg.eigvalsh(lift.adjoint(C))
    scale = 1.0 + np.abs(C).max()
    assert abs(res.value - np.sum(C * res.rotation)) < 1e-9 * scale
    assert abs(res.value - w[-1]) < 1e-12 * scale
    np.testing.assert_allclose(res.eigenvalues, w, rtol=0, atol=1e-12 * scale)
    assert abs(res.eigengap - (w[-1] - w[-2])) < 1e-12 * scale
    assert_rotation(res.rotation)
    # the lift is rank one, trace one and maps to the rotation
    assert abs(np.trace(res.lift) - 1.0) < 1e-12
    np.testing.assert_allclose(lift.project(res.lift), res.rotation, rtol=0, atol=1e-12)


@SETTINGS
@given(cost_matrices, st.integers(0, 2**32 - 1))
def test_eig_value_beats_random_rotations(C, seed):
    res = attitude.maximize_alignment(C)
    others = lie.random_rotation(np.random.default_rng(seed), 200)
    assert np.all(np.einsum("ij,kij->k", C, others) <= res.value + 1e-9 * (1 + np.abs(C).max()))


# --------------------------------------------------------------------------------------------
# sdp agrees with eig
# --------------------------------------------------------------------------------------------


def test_sdp_matches_eig_on_random_costs():
    rng = np.random.default_rng(70)
    for _ in range(10):
        C = rng.standard_normal((3, 3))
        eig = attitude.maximize_alignment(C, method="eig")
        sdp = attitude.maximize_alignment(C, method="sdp")
        assert bool(eig.unique)
        assert sdp.status == "optimal"
        assert abs(sdp.value - eig.value) < 1e-6
        assert abs(sdp.dual - eig.value) < 1e-6
        np.testing.assert_allclose(sdp.rotation, eig.rotation, rtol=0, atol=1e-5)
        assert sdp.rank == 1
        assert_rotation(sdp.rotation)


# --------------------------------------------------------------------------------------------
# the degenerate case C = -I (Corollary: non-unique optimum)
# --------------------------------------------------------------------------------------------


def test_minus_identity_eig():
    C = -np.eye(3)
    res = attitude.maximize_alignment(C)
    assert not bool(res.unique)
    assert_rotation(res.rotation)
    assert abs(lie.rotation_angle(res.rotation) - np.pi) < 1e-9
    # tr R = 1 + 2 cos(pi) = -1 for a rotation by pi, so <-I, R> = -tr R = +1
    assert abs(res.value - 1.0) < 1e-12
    assert abs(np.sum(C * res.rotation) - 1.0) < 1e-9
    # three-fold top eigenvalue
    np.testing.assert_allclose(res.eigenvalues, [-3.0, 1.0, 1.0, 1.0], rtol=0, atol=1e-12)


def test_minus_identity_sdp_value():
    C = -np.eye(3)
    eig = attitude.maximize_alignment(C)
    sdp = attitude.maximize_alignment(C, method="sdp")
    assert abs(sdp.value - eig.value) < 1e-6
    assert_rotation(sdp.rotation, tol=1e-6)


def test_repeated_eigenvalue_flags_not_unique():
    rng = np.random.default_rng(71)
    R = lie.random_rotation(rng)
    # a generic C has a simple top eigenvalue; C = 0 and C = -R (every R Y, Y a rotation by pi) tie
    assert bool(attitude.maximize_alignment(rng.standard_normal((3, 3))).unique)
    assert not bool(attitude.maximize_alignment(np.zeros((3, 3))).unique)
    assert not bool(attitude.maximize_alignment(-R).unique)


# --------------------------------------------------------------------------------------------
# batching
# --------------------------------------------------------------------------------------------


def test_batched_eig_matches_loop():
    rng = np.random.default_rng(72)
    C = rng.standard_normal((2, 3, 3, 3))
    res = attitude.maximize_alignment(C)
    assert res.rotation.shape == (2, 3, 3, 3)
    assert res.lift.shape == (2, 3, 4, 4)
    assert res.value.shape == (2, 3)
    assert res.eigenvalues.shape == (2, 3, 4)
    assert res.unique.shape == (2, 3)
    for i, j in itertools.product(range(2), range(3)):
        one = attitude.maximize_alignment(C[i, j])
        np.testing.assert_allclose(res.rotation[i, j], one.rotation, rtol=0, atol=1e-12)
        np.testing.assert_allclose(res.lift[i, j], one.lift, rtol=0, atol=1e-12)
        assert abs(res.value[i, j] - one.value) < 1e-12
        assert res.unique[i, j] == one.unique


def test_batched_sdp_matches_loop():
    rng = np.random.default_rng(73)
    C = rng.standard_normal((1, 2, 3, 3))
    res = attitude.maximize_alignment(C, method="sdp")
    assert res.rotation.shape == (1, 2, 3, 3)
    assert res.status.shape == (1, 2)
    for j in range(2):
        one = attitude.maximize_alignment(C[0, j], method="sdp")
        np.testing.assert_allclose(res.rotation[0, j], one.rotation, rtol=0, atol=1e-6)
        assert abs(res.value[0, j] - one.value) < 1e-6


# --------------------------------------------------------------------------------------------
# alignment_cost and eq. (11)
# --------------------------------------------------------------------------------------------


def test_alignment_cost_is_sum_of_outer_products():
    rng = np.random.default_rng(74)
    pbar = rng.standard_normal((5, 3))
    bstar = rng.standard_normal((5, 3))
    expected = sum(np.outer(p, b) for p, b in zip(pbar, bstar, strict=True))
    np.testing.assert_allclose(attitude.alignment_cost(pbar, bstar), expected, rtol=0, atol=1e-14)
    # batched over agents
    P = rng.standard_normal((4, 5, 3))
    B = rng.standard_normal((4, 5, 3))
    Cb = attitude.alignment_cost(P, B)
    assert Cb.shape == (4, 3, 3)
    for i in range(4):
        np.testing.assert_allclose(Cb[i], attitude.alignment_cost(P[i], B[i]), atol=1e-14)


@pytest.mark.parametrize("k", [3, 4, 7])
def test_alignment_recovers_rotation_eq11(k):
    rng = np.random.default_rng(75 + k)
    for _ in range(20):
        R0 = lie.random_rotation(rng)
        pbar = rng.standard_normal((k, 3))
        pbar /= np.linalg.norm(pbar, axis=1, keepdims=True)
        assert np.linalg.matrix_rank(pbar) == 3  # non-collinear, spanning
        bstar = pbar @ R0  # rows: b*_j = R0^T pbar_j
        res = attitude.maximize_alignment(attitude.alignment_cost(pbar, bstar))
        np.testing.assert_allclose(res.rotation, R0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(res.rotation.T @ pbar.T, bstar.T, rtol=0, atol=1e-9)
        assert abs(res.value - k) < 1e-9  # sum_j |pbar_j|^2


def test_alignment_cost_rejects_mismatched_shapes():
    with pytest.raises(InputError):
        attitude.alignment_cost(np.zeros((3, 3)), np.zeros((4, 3)))
    with pytest.raises(InputError):
        attitude.alignment_cost(np.zeros((3, 2)), np.zeros((3, 2)))


# --------------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_cost_raises(bad):
    C = np.eye(3)
    C[1, 2] = bad
    with pytest.raises(InputError):
        attitude.maximize_alignment(C)
    Cb = np.zeros((2, 3, 3))
    Cb[1, 0, 0] = bad
    with pytest.raises(InputError):
        attitude.maximize_alignment(Cb, method="sdp")


def test_bad_shape_and_method_raise():
    with pytest.raises(InputError):
        attitude.maximize_alignment(np.eye(4))
    with pytest.raises(InputError):
        attitude.maximize_alignment(np.eye(3), method="svd")


# ------------------------------------------------------------------ closed-form batched path
def test_eigh_4x4_top_matches_numpy_eigh():
    """Oracle: numpy's eigh. Random symmetric matrices plus a repeated and a nearly repeated top
    eigenvalue (handed to eigh) and a zero matrix."""
    from trajopt.attitude import eigh_4x4_top

    rng = np.random.default_rng(5)
    M = rng.normal(size=(2000, 4, 4)) + 3.0 * np.eye(4)
    M = M + np.swapaxes(M, 1, 2)
    M[0] = np.diag([2.0, 2.0, 1.0, -5.0])
    M[1] = np.diag([2.0, 2.0 - 1e-9, 1.0, -5.0])
    M[2] = 0.0
    w, eta = eigh_4x4_top(M)
    w_ref = np.linalg.eigvalsh(M)
    np.testing.assert_allclose(w, w_ref, atol=1e-9 * np.abs(w_ref).max())
    np.testing.assert_allclose(np.linalg.norm(eta, axis=1), 1.0, atol=1e-12)
    res = np.linalg.norm(np.einsum("nij,nj->ni", M, eta) - w[:, -1:] * eta, axis=1)
    assert res.max() < 1e-8 * np.abs(w_ref).max()
    # batched over leading axes
    w2, eta2 = eigh_4x4_top(M[:12].reshape(3, 4, 4, 4))
    assert w2.shape == (3, 4, 4) and eta2.shape == (3, 4, 4)
    np.testing.assert_allclose(w2.reshape(12, 4), w[:12], atol=1e-12)


def test_closed_form_method_agrees_with_eig_and_procrustes():
    """maximize_alignment(method="closed_form") against method="eig" and the SVD Procrustes
    rotation (an independent oracle of max <C, R> over SO(3))."""
    rng = np.random.default_rng(11)
    C = rng.normal(size=(500, 3, 3))
    cf = attitude.maximize_alignment(C, method="closed_form")
    ref = attitude.maximize_alignment(C, method="eig")
    np.testing.assert_allclose(cf.value, ref.value, atol=1e-10)
    np.testing.assert_allclose(cf.eigenvalues, ref.eigenvalues, atol=1e-9)
    np.testing.assert_allclose(cf.eigengap, ref.eigengap, atol=1e-9)
    assert np.array_equal(cf.unique, ref.unique)
    np.testing.assert_allclose(cf.rotation[ref.unique], ref.rotation[ref.unique], atol=1e-7)
    U, _, Vt = np.linalg.svd(C)
    D = np.ones((500, 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    R_svd = (U * D[:, None, :]) @ Vt
    np.testing.assert_allclose(np.einsum("nij,nij->n", C, R_svd), cf.value, atol=1e-9)
    np.testing.assert_allclose(cf.rotation, R_svd, atol=1e-6)
    # rotations exactly (to rounding) in SO(3)
    RtR = np.swapaxes(cf.rotation, -1, -2) @ cf.rotation
    np.testing.assert_allclose(RtR, np.broadcast_to(np.eye(3), RtR.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(cf.rotation), 1.0, atol=1e-12)


def test_closed_form_with_repeated_lower_eigenvalues():
    """Found by an independent review: with two of the lower three eigenvalues equal (C a
    rotation: spectrum 3, -1, -1, -1; or R diag(2, 1, 1)), Viete's cubic loses about half the
    digits of the LOWER eigenvalues and the eigengap (measured up to 8.6e-8); the value and the
    rotation keep full accuracy. Oracles: numpy's eigh and SVD Procrustes (the optimum of
    <R0, R> is R0 itself)."""
    R0 = Rotation.random(200, random_state=4).as_matrix()
    C = np.concatenate([R0, R0 @ np.diag([2.0, 1.0, 1.0])])
    cf = attitude.maximize_alignment(C, method="closed_form")
    ref = attitude.maximize_alignment(C, method="eig")
    np.testing.assert_allclose(cf.value, ref.value, atol=1e-12)
    np.testing.assert_allclose(cf.value[:200], 3.0, atol=1e-12)
    np.testing.assert_allclose(cf.rotation[:200], R0, atol=1e-9)
    np.testing.assert_allclose(cf.eigenvalues, ref.eigenvalues, atol=1e-6)  # not 1e-14 here
    np.testing.assert_allclose(cf.eigengap, ref.eigengap, atol=1e-6)
    assert cf.unique.all() and ref.unique.all()


def test_closed_form_blocks_do_not_change_the_result(monkeypatch):
    """The closed-form path works in blocks of attitude._CHUNK matrices: a block size that does not
    divide the batch (and one of 1) gives the same numbers as one block, to rounding (the BLAS
    product that forms A^dagger(C) may sum in another order for another shape)."""
    rng = np.random.default_rng(12)
    C = rng.normal(size=(7, 11, 3, 3))
    one = attitude.maximize_alignment(C, method="closed_form")
    for chunk in (1, 5, 32):
        monkeypatch.setattr(attitude, "_CHUNK", chunk)
        res = attitude.maximize_alignment(C, method="closed_form")
        np.testing.assert_allclose(res.eigenvalues, one.eigenvalues, rtol=0, atol=1e-13)
        np.testing.assert_allclose(res.rotation, one.rotation, rtol=0, atol=1e-12)
    assert one.rotation.shape == (7, 11, 3, 3) and one.eigenvalues.shape == (7, 11, 4)


@pytest.mark.parametrize(
    "C",
    [
        # Clarabel panics (its PSD step length) on this one; cvxpy raises SolverError on the next
        [[3.0, 3.0, 1e150], [-0.5, 0.0, 1e-310], [5e-324, -0.5, 1.0]],
        [[1e150, -0.5, 1e-310], [1.0, 1e-310, 1.0], [-1.0, 0.0, 2.5]],
    ],
)
def test_sdp_failure_is_a_status_and_does_not_poison_later_solves(C):
    """Regression: a solver failure inside method="sdp" escaped as an exception (a Rust panic,
    a BaseException, or cvxpy's SolverError), and after a panic cvxpy re-used the failed solver,
    which panicked on every later SDP in the process (the report's Lemma 1 section broke after
    the fuzz test). Now the matrix's status is "solver_error" with a NaN rotation, and the next
    solve is optimal and agrees with the eigenvector path."""
    rng = np.random.default_rng(0)
    G = rng.normal(size=(3, 3))
    # warm first: the poisoning needs a Clarabel solver already cached in the compiled problem
    # (run alone, without this solve, the test passed even with the fix removed)
    assert attitude.maximize_alignment(G, method="sdp").status == "optimal"
    bad = attitude.maximize_alignment(np.array(C), method="sdp")
    assert bad.status == "solver_error" and np.isnan(bad.rotation).all()
    good = attitude.maximize_alignment(G, method="sdp")
    ref = attitude.maximize_alignment(G, method="eig")
    assert good.status == "optimal"
    assert abs(float(good.value) - float(ref.value)) <= 1e-6 * max(1.0, abs(float(ref.value)))
