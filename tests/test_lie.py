"""Tests for trajopt.lie: SO(3) and SE(3) maps, organised by the property each test checks.

Independent oracles: numpy's cross product, scipy.spatial.transform.Rotation, scipy.linalg.expm
of the 4 x 4 twist matrix, and a power series of the SO(3) left Jacobian.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.linalg import expm
from scipy.spatial.transform import Rotation
from scipy.stats import kstest

from trajopt import lie
from trajopt.errors import InputError

SETTINGS = settings(max_examples=60, deadline=None)
EPS = np.finfo(float).eps

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False, allow_subnormal=False)
vec3 = arrays(np.float64, 3, elements=finite)
mat3 = arrays(np.float64, (3, 3), elements=finite)
unit_cube = st.floats(-1.0, 1.0, allow_subnormal=False)


@st.composite
def unit_vectors(draw):
    v = draw(arrays(np.float64, 3, elements=unit_cube))
    n = np.linalg.norm(v)
    assume(n > 0.1)
    return v / n


@st.composite
def rotvecs(draw, max_angle=np.pi):
    """Rotation vectors ``angle * axis`` with angle in [0, max_angle]."""
    return draw(st.floats(0.0, max_angle)) * draw(unit_vectors())


@st.composite
def rotations(draw):
    return lie.exp_so3(draw(rotvecs()))


def so3_errors(R):
    """(orthogonality error |R^T R - I|_F, |det R - 1|)."""
    return float(lie.orthogonality_error(R)), abs(float(np.linalg.det(R)) - 1.0)


def random_unit(rng, size=None):
    shape = (3,) if size is None else (size, 3)
    v = rng.standard_normal(shape)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def twist_matrix(xi):
    """The 4 x 4 se(3) matrix [[hat(phi), rho], [0, 0]] of xi = (rho, phi)."""
    M = np.zeros((4, 4))
    M[:3, :3] = lie.hat(xi[3:])
    M[:3, 3] = xi[:3]
    return M


def left_jacobian_series(phi, terms=40):
    """V(phi) = sum_k hat(phi)^k / (k+1)!, summed directly (accurate for |phi| << 1)."""
    K = lie.hat(phi)
    out = np.zeros((3, 3))
    term = np.eye(3)
    for k in range(terms):
        out = out + term
        term = term @ K / (k + 2)
    return out


# --------------------------------------------------------------------------------------------
# hat / vee
# --------------------------------------------------------------------------------------------


@SETTINGS
@given(vec3, vec3)
def test_hat_is_cross_product(w, x):
    np.testing.assert_allclose(lie.hat(w) @ x, np.cross(w, x), rtol=0, atol=1e-12)


@SETTINGS
@given(vec3)
def test_vee_inverts_hat(w):
    W = lie.hat(w)
    np.testing.assert_array_equal(W, -W.T)
    np.testing.assert_array_equal(lie.vee(W), w)


@SETTINGS
@given(mat3)
def test_hat_inverts_vee_on_skew_part(M):
    skew = 0.5 * (M - M.T)
    np.testing.assert_allclose(lie.hat(lie.vee(M)), skew, rtol=0, atol=1e-14)


def test_hat_vee_reject_wrong_shapes():
    with pytest.raises(InputError):
        lie.hat(np.zeros(4))
    with pytest.raises(InputError):
        lie.vee(np.zeros((2, 2)))


# --------------------------------------------------------------------------------------------
# exp_so3 lands in SO(3); exp and log are inverse
# --------------------------------------------------------------------------------------------


@SETTINGS
@given(vec3)
def test_exp_so3_is_in_so3(w):
    orth, det = so3_errors(lie.exp_so3(w))
    assert orth < 1e-12
    assert det < 1e-12


@SETTINGS
@given(rotations())
def test_exp_of_log_is_identity(R):
    np.testing.assert_allclose(lie.exp_so3(lie.log_so3(R)), R, rtol=0, atol=1e-12)


@SETTINGS
@given(rotvecs(max_angle=np.pi - 1e-6))
def test_log_of_exp_is_identity_below_pi(w):
    np.testing.assert_allclose(lie.log_so3(lie.exp_so3(w)), w, rtol=0, atol=1e-12)


def test_log_rejects_wrong_shape():
    with pytest.raises(InputError):
        lie.log_so3(np.eye(4))


# --------------------------------------------------------------------------------------------
# near 0: compare with scipy, relative accuracy in the rotation vector
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("angle", [1e-10, 1e-7, 1e-5, 0.999e-4, 1.001e-4])
def test_exp_near_zero_matches_scipy(angle):
    rng = np.random.default_rng(1)
    for axis in random_unit(rng, 50):
        w = angle * axis
        R = lie.exp_so3(w)
        Rs = Rotation.from_rotvec(w).as_matrix()
        # the identity part is exact to rounding; the rotation lives in the skew part
        np.testing.assert_allclose(R, Rs, rtol=0, atol=2 * EPS)
        assert np.linalg.norm(lie.vee(R) - lie.vee(Rs)) <= 1e-12 * angle


@pytest.mark.parametrize("angle", [1e-10, 1e-7, 1e-5, 0.999e-4, 1.001e-4])
def test_log_near_zero_matches_scipy(angle):
    rng = np.random.default_rng(2)
    for axis in random_unit(rng, 50):
        w = angle * axis
        R = Rotation.from_rotvec(w).as_matrix()
        log = lie.log_so3(R)
        ref = Rotation.from_matrix(R).as_rotvec()
        assert np.linalg.norm(log - ref) <= 1e-12 * angle
        assert np.linalg.norm(log - w) <= 1e-12 * angle
        assert np.linalg.norm(lie.log_so3(lie.exp_so3(w)) - w) <= 1e-12 * angle


def test_log_of_identity_is_zero():
    np.testing.assert_array_equal(lie.log_so3(np.eye(3)), np.zeros(3))


# --------------------------------------------------------------------------------------------
# near pi: the log stays accurate; at exactly pi the sign is free
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("gap", [1e-9, 1e-6, 1e-3, 0.99e-2, 1.01e-2])
def test_log_near_pi_recovers_rotation_vector(gap):
    rng = np.random.default_rng(3)
    for axis in random_unit(rng, 100):
        w = (np.pi - gap) * axis
        log = lie.log_so3(lie.exp_so3(w))
        # a naive theta / sin(theta) * vee(R) is off by ~1e-7 at gap = 1e-9
        assert np.linalg.norm(log - w) < 1e-12
        assert abs(np.linalg.norm(log) - (np.pi - gap)) < 1e-12


def test_log_at_exactly_pi_up_to_sign():
    rng = np.random.default_rng(4)
    axes = np.vstack([np.eye(3), -np.eye(3), random_unit(rng, 100)])
    for axis in axes:
        w = np.pi * axis
        R = lie.exp_so3(w)
        log = lie.log_so3(R)
        assert abs(np.linalg.norm(log) - np.pi) < 1e-8
        assert min(np.linalg.norm(log - w), np.linalg.norm(log + w)) < 1e-8
        np.testing.assert_allclose(lie.exp_so3(log), R, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------------------------
# oracle: scipy Rotation on random rotations
# --------------------------------------------------------------------------------------------


def test_exp_log_match_scipy_on_random_rotations():
    rots = Rotation.random(500, random_state=5)
    mats = rots.as_matrix()
    rv = rots.as_rotvec()  # scipy's rotvec has angle in [0, pi]
    np.testing.assert_allclose(lie.log_so3(mats), rv, rtol=0, atol=1e-12)
    np.testing.assert_allclose(lie.exp_so3(rv), mats, rtol=0, atol=1e-12)


@SETTINGS
@given(rotvecs(max_angle=np.pi - 1e-6))
def test_exp_log_match_scipy_hypothesis(w):
    np.testing.assert_allclose(
        lie.exp_so3(w), Rotation.from_rotvec(w).as_matrix(), rtol=0, atol=1e-12
    )
    R = Rotation.from_rotvec(w).as_matrix()
    np.testing.assert_allclose(
        lie.log_so3(R), Rotation.from_matrix(R).as_rotvec(), rtol=0, atol=1e-12
    )


def test_quaternion_to_rotation_matches_scipy_scalar_first():
    rng = np.random.default_rng(6)
    q = rng.standard_normal((200, 4))
    ref = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(lie.quaternion_to_rotation(q), ref, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------------------------
# project_to_so3: nearest rotation
# --------------------------------------------------------------------------------------------


@SETTINGS
@given(mat3)
def test_project_returns_rotation_and_is_idempotent(M):
    P = lie.project_to_so3(M)
    orth, det = so3_errors(P)
    assert orth < 1e-12
    assert det < 1e-12
    np.testing.assert_allclose(lie.project_to_so3(P), P, rtol=0, atol=1e-12)


@SETTINGS
@given(rotations())
def test_project_is_identity_on_rotations(R):
    np.testing.assert_allclose(lie.project_to_so3(R), R, rtol=0, atol=1e-12)


@SETTINGS
@given(mat3, st.integers(0, 2**32 - 1))
def test_project_is_nearest(M, seed):
    P = lie.project_to_so3(M)
    d_best = np.linalg.norm(M - P)
    rng = np.random.default_rng(seed)
    others = lie.random_rotation(rng, 200)
    d_others = np.linalg.norm(M - others, axis=(-2, -1))
    assert np.all(d_best <= d_others + 1e-9)
    # small perturbations of the projection along the group are no closer
    for w in 1e-3 * random_unit(rng, 20):
        assert d_best <= np.linalg.norm(M - P @ lie.exp_so3(w)) + 1e-12


# --------------------------------------------------------------------------------------------
# random_rotation: in SO(3) and Haar distributed
# --------------------------------------------------------------------------------------------


def haar_angle_cdf(t):
    return (t - np.sin(t)) / np.pi


def test_random_rotation_shapes_and_membership():
    rng = np.random.default_rng(7)
    assert lie.random_rotation(rng).shape == (3, 3)
    assert lie.random_rotation(rng, 4).shape == (4, 3, 3)
    R = lie.random_rotation(rng, (2, 5))
    assert R.shape == (2, 5, 3, 3)
    assert np.max(lie.orthogonality_error(R)) < 1e-12
    np.testing.assert_allclose(np.linalg.det(R), 1.0, rtol=0, atol=1e-12)


def test_random_rotation_is_haar():
    R = lie.random_rotation(np.random.default_rng(12345), 20000)
    # E[R] = 0 under Haar measure; each entry has std 1/sqrt(3), so the mean's std is ~0.004
    assert np.max(np.abs(R.mean(axis=0))) < 0.03
    angles = lie.rotation_angle(R)
    assert kstest(angles, haar_angle_cdf).pvalue > 1e-3


def test_haar_ks_check_has_power():
    """The same KS check rejects a non-Haar sampler (normalised uniform-cube quaternions)."""
    rng = np.random.default_rng(12345)
    q = rng.uniform(-1.0, 1.0, (20000, 4))
    angles = lie.rotation_angle(lie.quaternion_to_rotation(q))
    assert kstest(angles, haar_angle_cdf).pvalue < 1e-3


# --------------------------------------------------------------------------------------------
# geodesic_distance: a metric, equal to the rotation angle
# --------------------------------------------------------------------------------------------


@SETTINGS
@given(rotations(), rotations())
def test_geodesic_distance_symmetric(R1, R2):
    assert abs(lie.geodesic_distance(R1, R2) - lie.geodesic_distance(R2, R1)) < 1e-12


@SETTINGS
@given(rotations())
def test_geodesic_distance_zero_on_equal(R):
    assert lie.geodesic_distance(R, R) < 1e-12


@SETTINGS
@given(rotvecs(), rotations())
def test_geodesic_distance_is_angle(w, R):
    angle = np.linalg.norm(w)
    assert abs(lie.geodesic_distance(np.eye(3), lie.exp_so3(w)) - angle) < 1e-12
    # left invariance: d(R, R exp(w)) = |w|
    assert abs(lie.geodesic_distance(R, R @ lie.exp_so3(w)) - angle) < 1e-10


@SETTINGS
@given(rotations(), rotations(), rotations())
def test_geodesic_triangle_inequality(R1, R2, R3):
    d13 = lie.geodesic_distance(R1, R3)
    d12 = lie.geodesic_distance(R1, R2)
    d23 = lie.geodesic_distance(R2, R3)
    assert d13 <= d12 + d23 + 1e-12


# --------------------------------------------------------------------------------------------
# batched inputs agree with a loop
# --------------------------------------------------------------------------------------------


def test_batched_so3_maps_match_loop():
    rng = np.random.default_rng(8)
    w = rng.standard_normal((2, 5, 3))
    w[0, 0] *= 1e-8  # small-angle branch
    w[1, 1] = (np.pi - 1e-4) * w[1, 1] / np.linalg.norm(w[1, 1])  # near-pi branch
    w[1, 2] = np.pi * w[1, 2] / np.linalg.norm(w[1, 2])
    M = rng.standard_normal((2, 5, 3, 3))
    R = lie.exp_so3(w)
    R2 = lie.random_rotation(rng, (2, 5))
    assert lie.hat(w).shape == (2, 5, 3, 3)
    assert R.shape == (2, 5, 3, 3)
    logs = lie.log_so3(R)
    assert logs.shape == (2, 5, 3)
    proj = lie.project_to_so3(M)
    dist = lie.geodesic_distance(R, R2)
    assert dist.shape == (2, 5)
    for i in range(2):
        for j in range(5):
            np.testing.assert_array_equal(lie.hat(w)[i, j], lie.hat(w[i, j]))
            np.testing.assert_array_equal(lie.vee(lie.hat(w))[i, j], w[i, j])
            np.testing.assert_allclose(R[i, j], lie.exp_so3(w[i, j]), rtol=0, atol=1e-15)
            np.testing.assert_allclose(logs[i, j], lie.log_so3(R[i, j]), rtol=0, atol=1e-15)
            np.testing.assert_allclose(proj[i, j], lie.project_to_so3(M[i, j]), atol=1e-12)
            assert abs(dist[i, j] - lie.geodesic_distance(R[i, j], R2[i, j])) < 1e-15


def test_batched_se3_maps_match_loop():
    rng = np.random.default_rng(9)
    xi = rng.standard_normal((2, 5, 6))
    xi[0, 1, 3:] *= 1e-9
    T = lie.se3_exp(xi)
    logs = lie.se3_log(T)
    inv = lie.se3_inverse(T)
    assert T.shape == (2, 5, 4, 4)
    assert logs.shape == (2, 5, 6)
    for i in range(2):
        for j in range(5):
            np.testing.assert_allclose(T[i, j], lie.se3_exp(xi[i, j]), rtol=0, atol=1e-15)
            np.testing.assert_allclose(logs[i, j], lie.se3_log(T[i, j]), rtol=0, atol=1e-15)
            np.testing.assert_allclose(inv[i, j], lie.se3_inverse(T[i, j]), rtol=0, atol=1e-15)


# --------------------------------------------------------------------------------------------
# SE(3)
# --------------------------------------------------------------------------------------------


@st.composite
def twists(draw, max_angle=np.pi - 1e-6):
    rho = draw(arrays(np.float64, 3, elements=finite))
    return np.concatenate([rho, draw(rotvecs(max_angle=max_angle))])


@SETTINGS
@given(twists())
def test_se3_log_inverts_exp(xi):
    np.testing.assert_allclose(lie.se3_log(lie.se3_exp(xi)), xi, rtol=0, atol=1e-10)


@SETTINGS
@given(twists(max_angle=np.pi))
def test_se3_exp_inverts_log(xi):
    T = lie.se3_exp(xi)
    np.testing.assert_allclose(lie.se3_exp(lie.se3_log(T)), T, rtol=0, atol=1e-10)


@SETTINGS
@given(twists(max_angle=np.pi))
def test_se3_compose_with_inverse_is_identity(xi):
    T = lie.se3_exp(xi)
    Ti = lie.se3_inverse(T)
    np.testing.assert_allclose(lie.se3_compose(T, Ti), np.eye(4), rtol=0, atol=1e-12)
    np.testing.assert_allclose(lie.se3_compose(Ti, T), np.eye(4), rtol=0, atol=1e-12)


@SETTINGS
@given(twists(max_angle=np.pi))
def test_se3_exp_matches_expm(xi):
    T = lie.se3_exp(xi)
    np.testing.assert_allclose(
        T, expm(twist_matrix(xi)), rtol=0, atol=1e-12 * (1 + np.abs(xi).max())
    )


@pytest.mark.parametrize(
    "angle",
    [0.0, 1e-10, 1e-7, 1e-5, 0.999e-4, 1.001e-4, 0.5, 2.0]
    + [np.pi - 1e-9, np.pi - 1e-6, np.pi - 1e-3, np.pi],
)
def test_se3_exp_matches_expm_near_zero_and_pi(angle):
    rng = np.random.default_rng(10)
    for _ in range(30):
        rho = rng.standard_normal(3)
        xi = np.concatenate([rho, angle * random_unit(rng)])
        T = lie.se3_exp(xi)
        np.testing.assert_allclose(T, expm(twist_matrix(xi)), rtol=0, atol=1e-12)
        np.testing.assert_allclose(lie.se3_exp(lie.se3_log(T)), T, rtol=0, atol=1e-12)
        if angle < np.pi:
            np.testing.assert_allclose(lie.se3_log(T), xi, rtol=0, atol=1e-12)


# regression: b = (1 - cos t)/t^2 and c = (t - sin t)/t^3 lost ~1e-13 to cancellation just above
# SMALL_ANGLE (found by the oracle below); now b = 2 sin^2(t/2)/t^2 and c uses its series below 1e-2
def test_left_jacobian_accurate_just_above_small_angle():
    phi = np.array([1.0001e-4, 0.0, 0.0])
    np.testing.assert_allclose(
        lie.so3_left_jacobian(phi), left_jacobian_series(phi), rtol=0, atol=1e-14
    )


def test_left_jacobian_matches_series_elsewhere():
    rng = np.random.default_rng(11)
    for angle in [0.0, 1e-9, 1e-6, 0.999e-4, 0.3, 1.0]:
        for axis in random_unit(rng, 10):
            phi = angle * axis
            np.testing.assert_allclose(
                lie.so3_left_jacobian(phi), left_jacobian_series(phi), rtol=0, atol=1e-14
            )


def test_se3_exp_rejects_wrong_shape():
    with pytest.raises(InputError):
        lie.se3_exp(np.zeros(3))


def test_pose_assembles_blocks():
    rng = np.random.default_rng(12)
    R = lie.random_rotation(rng)
    t = rng.standard_normal(3)
    T = lie.pose(R, t)
    np.testing.assert_array_equal(T[:3, :3], R)
    np.testing.assert_array_equal(T[:3, 3], t)
    np.testing.assert_array_equal(T[3], [0.0, 0.0, 0.0, 1.0])
