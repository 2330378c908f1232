"""Tests for trajopt.formation: body-frame bearings and SE(3) bearing rigidity (eqs. (2)-(7)).

Organised by the property each test checks. Independent oracles: central finite differences of
``bearings`` (rotations perturbed with scipy's ``Rotation.from_rotvec``), plain Python loops over
the edges, and numpy's own rank / SVD.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from trajopt import formation as fm
from trajopt import scenario as sc
from trajopt.errors import InputError

#: Finite-difference step; central differences have error O(h^2) + O(eps_mach / h) ~ 1e-10.
H = 1e-5


# ------------------------------------------------------------------------------ helpers
def random_configuration(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Generic positions (N(0, 2^2) per coordinate) and Haar-random attitudes (from scipy)."""
    p = 2.0 * rng.standard_normal((n, 3))
    R = Rotation.random(n, random_state=rng).as_matrix()
    return p, R


def complete_edges(n: int) -> np.ndarray:
    return np.array([(i, j) for i in range(n) for j in range(n) if i != j])


def random_edges(rng: np.random.Generator, n: int, m: int) -> np.ndarray:
    pairs = complete_edges(n)
    return pairs[rng.choice(len(pairs), size=m, replace=False)]


def body_rotate(R: np.ndarray, i: int, dtheta: np.ndarray) -> np.ndarray:
    """``R`` with agent i's attitude replaced by ``R_i exp(hat(dtheta))`` (scipy exponential)."""
    out = R.copy()
    out[i] = R[i] @ Rotation.from_rotvec(dtheta).as_matrix()
    return out


def fd_jacobian(p: np.ndarray, R: np.ndarray, edges: np.ndarray, h: float = H) -> np.ndarray:
    """Central-difference Jacobian of the stacked bearings, columns ``[dp_0.., dtheta_0..]``."""
    n = p.shape[0]
    cols = []
    for i in range(n):
        for a in range(3):
            dp = np.zeros((n, 3))
            dp[i, a] = h
            plus = fm.bearings(p + dp, R, edges).ravel()
            minus = fm.bearings(p - dp, R, edges).ravel()
            cols.append((plus - minus) / (2 * h))
    for i in range(n):
        for a in range(3):
            e = h * np.eye(3)[a]
            plus = fm.bearings(p, body_rotate(R, i, e), edges).ravel()
            minus = fm.bearings(p, body_rotate(R, i, -e), edges).ravel()
            cols.append((plus - minus) / (2 * h))
    return np.stack(cols, axis=1)


def move_along(p: np.ndarray, R: np.ndarray, t: np.ndarray, s: float):
    """Configuration moved by ``s * t`` (t in the column order of the rigidity matrix)."""
    n = p.shape[0]
    dp = t[: 3 * n].reshape(n, 3)
    dth = t[3 * n :].reshape(n, 3)
    R2 = np.stack([R[i] @ Rotation.from_rotvec(s * dth[i]).as_matrix() for i in range(n)])
    return p + s * dp, R2


def loop_bearing(p: np.ndarray, R: np.ndarray, i: int, j: int) -> np.ndarray:
    d = p[i] - p[j]
    return R[i].T @ d / np.sqrt(d @ d)


def paper_target() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sc.NonRigidWarning)
        s = sc.paper()
    p, R = s.target_configuration()
    return p, R, s.edges


def paper_rigid_target() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = sc.paper_rigid()
    p, R = s.target_configuration()
    return p, R, s.edges


# ------------------------------------------------------------------------------ bearings
def test_bearing_has_paper_sign_and_is_in_body_frame():
    """eq. (2): b_ij = R_i^T (p_i - p_j)/|p_i - p_j| (not p_j - p_i), hand-computed example."""
    p = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    Rz90 = Rotation.from_rotvec([0.0, 0.0, np.pi / 2]).as_matrix()
    R = np.stack([Rz90, np.eye(3)])
    b = fm.bearings(p, R, [(0, 1), (1, 0)])
    # agent 0 sees (p0 - p1)/2 = (-1, 0, 0) in the world; R_0^T maps it to (0, 1, 0)
    np.testing.assert_allclose(b, [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], atol=1e-15)


@pytest.mark.parametrize("seed", [0, 1])
def test_bearings_match_loop_over_edges(seed):
    rng = np.random.default_rng(seed)
    p, R = random_configuration(rng, 6)
    edges = random_edges(rng, 6, 11)
    b = fm.bearings(p, R, edges)
    assert b.shape == (11, 3)
    expected = np.array([loop_bearing(p, R, i, j) for i, j in edges])
    np.testing.assert_allclose(b, expected, rtol=0, atol=1e-14)


def test_bearings_batched_over_leading_axes_equal_loop():
    rng = np.random.default_rng(3)
    n, lead = 5, (4, 2)
    edges = random_edges(rng, n, 9)
    P = 2.0 * rng.standard_normal(lead + (n, 3))
    Rs = Rotation.random(int(np.prod(lead)) * n, random_state=rng).as_matrix()
    Rs = Rs.reshape(lead + (n, 3, 3))
    D = rng.standard_normal((len(edges), 3))
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    b = fm.bearings(P, Rs, edges)
    phi = fm.bearing_error(P, Rs, edges, D)
    assert b.shape == lead + (len(edges), 3)
    assert phi.shape == lead
    for a in range(lead[0]):
        for c in range(lead[1]):
            expected = np.array([loop_bearing(P[a, c], Rs[a, c], i, j) for i, j in edges])
            np.testing.assert_allclose(b[a, c], expected, rtol=0, atol=1e-14)
            assert phi[a, c] == pytest.approx(
                fm.bearing_error(P[a, c], Rs[a, c], edges, D), rel=1e-14
            )


def test_bearings_invariant_under_global_similarity():
    """Translation, scaling and a common world rotation of all bodies leave every b_ij unchanged."""
    rng = np.random.default_rng(4)
    p, R = random_configuration(rng, 5)
    edges = complete_edges(5)
    Q = Rotation.random(random_state=rng).as_matrix()
    p2 = 3.7 * p @ Q.T + rng.standard_normal(3)
    R2 = Q @ R
    np.testing.assert_allclose(
        fm.bearings(p2, R2, edges), fm.bearings(p, R, edges), rtol=0, atol=1e-13
    )


# ------------------------------------------------------------------------------ bearing error
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bearing_error_is_half_sum_of_squared_bearing_differences(seed):
    """eqs. (6)-(7): phi = 1/2 sum_ij |b*_ij - b_ij|^2, checked with an explicit loop."""
    rng = np.random.default_rng(seed)
    p, R = random_configuration(rng, 5)
    edges = random_edges(rng, 5, 8)
    D = rng.standard_normal((8, 3))
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    expected = 0.0
    for (i, j), bstar in zip(edges, D, strict=True):
        r = bstar - loop_bearing(p, R, i, j)
        expected += 0.5 * float(r @ r)
    assert float(fm.bearing_error(p, R, edges, D)) == pytest.approx(expected, rel=1e-13)
    # zero exactly at the configuration the desired bearings were read from
    assert float(fm.bearing_error(p, R, edges, fm.bearings(p, R, edges))) == 0.0


# ------------------------------------------------------------------------------ rigidity matrix
@pytest.mark.parametrize(
    ("seed", "n", "graph"),
    [(0, 4, "complete"), (1, 5, "random"), (2, 7, "random"), (3, 3, "complete")],
)
def test_rigidity_matrix_matches_finite_difference_jacobian(seed, n, graph):
    """eq. (5) against central differences of ``bearings`` in the documented column order, with
    positions perturbed additively and rotations in the body frame, R_i exp(hat(dtheta_i))."""
    rng = np.random.default_rng(seed)
    p, R = random_configuration(rng, n)
    edges = complete_edges(n) if graph == "complete" else random_edges(rng, n, 2 * n)
    B = fm.rigidity_matrix(p, R, edges)
    J = fd_jacobian(p, R, edges)
    assert B.shape == (3 * len(edges), 6 * n)
    assert np.max(np.abs(B - J)) <= 1e-6 * np.max(np.abs(J))


@pytest.mark.parametrize(("seed", "n"), [(0, 3), (1, 5), (2, 8)])
def test_trivial_motions_span_seven_dims_in_null_space(seed, n):
    rng = np.random.default_rng(seed)
    p, R = random_configuration(rng, n)
    edges = complete_edges(n)
    B = fm.rigidity_matrix(p, R, edges)
    T = fm.trivial_motions(p, R)
    assert T.shape == (6 * n, 7)
    assert np.linalg.norm(B @ T, 2) < 1e-10 * np.linalg.norm(B, 2)
    sv = np.linalg.svd(T, compute_uv=False)
    assert np.linalg.matrix_rank(T) == 7
    assert sv[-1] > 1e-3 * sv[0]  # well conditioned, not merely rank 7 by a hair


@pytest.mark.parametrize("seed", [0, 1])
def test_trivial_motions_leave_bearings_unchanged_to_first_order(seed):
    """Finite differences of ``bearings`` along each trivial motion vanish (independent of the
    analytic rigidity matrix); a generic direction changes them, so the probe can detect motion."""
    rng = np.random.default_rng(seed)
    n = 5
    p, R = random_configuration(rng, n)
    edges = complete_edges(n)
    T = fm.trivial_motions(p, R)

    def derivative(t: np.ndarray) -> np.ndarray:
        plus = fm.bearings(*move_along(p, R, t, H), edges)
        minus = fm.bearings(*move_along(p, R, t, -H), edges)
        return (plus - minus) / (2 * H)

    for k in range(7):
        assert np.max(np.abs(derivative(T[:, k]))) < 1e-8, f"trivial motion {k}"
    generic = rng.standard_normal(6 * n)
    generic /= np.linalg.norm(generic)
    assert np.max(np.abs(derivative(generic))) > 1e-2


# ------------------------------------------------------------------------------ rigidity verdicts
@pytest.mark.parametrize("n", [3, 4, 6])
def test_complete_graph_in_generic_position_is_rigid(n):
    rng = np.random.default_rng(10 + n)
    p, R = random_configuration(rng, n)
    edges = complete_edges(n)
    assert fm.is_infinitesimally_rigid(p, R, edges)
    rep = fm.rigidity_report(p, R, edges)
    assert (rep.rank, rep.required, rep.deficit) == (6 * n - 7, 6 * n - 7, 0)
    assert rep.rigid and rep.underdetermined_agents == ()
    # independent rank: numpy's default tolerance, and a clear gap before the 7-dim null space
    B = fm.rigidity_matrix(p, R, edges)
    assert np.linalg.matrix_rank(B) == 6 * n - 7
    sv = np.linalg.svd(B, compute_uv=False)
    assert sv[6 * n - 8] > 1e-4 * sv[0] and sv[6 * n - 7] < 1e-12 * sv[0]


def test_paper_graph_has_rank_12_of_35_and_is_not_rigid():
    """Notes section 4: the paper's 6-edge graph gives rank 2m = 12 < 6n - 7 = 35."""
    p, R, edges = paper_target()
    rep = fm.rigidity_report(p, R, edges)
    assert (rep.rank, rep.required, rep.deficit) == (12, 35, 23)
    assert not rep.rigid
    assert not fm.is_infinitesimally_rigid(p, R, edges)
    # agent 0 (paper's 1) measures 1 and 4; every other agent measures at most one neighbour
    assert rep.underdetermined_agents == (1, 2, 3, 4, 5, 6)
    assert np.linalg.matrix_rank(fm.rigidity_matrix(p, R, edges)) == 12
    assert "NOT bearing rigid" in rep.summary() and "deficit 23" in rep.summary()


def test_paper_graph_rank_12_also_in_random_position():
    rng = np.random.default_rng(7)
    _, _, edges = paper_target()
    p, R = random_configuration(rng, 7)
    assert fm.rigidity_report(p, R, edges).rank == 12


def test_paper_rigid_graph_is_rigid():
    p, R, edges = paper_rigid_target()
    rep = fm.rigidity_report(p, R, edges)
    assert (rep.rank, rep.required, rep.deficit) == (35, 35, 0)
    assert rep.rigid and rep.underdetermined_agents == ()
    assert fm.is_infinitesimally_rigid(p, R, edges)
    assert np.linalg.matrix_rank(fm.rigidity_matrix(p, R, edges)) == 35


def test_two_agents_measuring_each_other_are_not_rigid():
    """Two mutual bearings give rank 4 < 6*2 - 7 = 5: the distance-free pair keeps a free
    relative rotation about the line joining them."""
    rng = np.random.default_rng(5)
    p, R = random_configuration(rng, 2)
    edges = [(0, 1), (1, 0)]
    rep = fm.rigidity_report(p, R, edges)
    assert not fm.is_infinitesimally_rigid(p, R, edges)
    assert (rep.rank, rep.required, rep.deficit) == (4, 5, 1)
    assert rep.underdetermined_agents == (0, 1)


@pytest.mark.parametrize(("n", "seed"), [(3, 0), (5, 1), (6, 3), (9, 2)])
def test_random_rigid_targets_are_rigid(n, seed):
    s = sc.random_rigid(n, seed)
    p, R = s.target_configuration()
    assert s.n == n
    assert fm.is_infinitesimally_rigid(p, R, s.edges)
    assert np.linalg.matrix_rank(fm.rigidity_matrix(p, R, s.edges)) == 6 * n - 7
    np.testing.assert_allclose(s.desired_bearings, fm.bearings(p, R, s.edges), atol=1e-15)


@pytest.mark.parametrize("scale", [1e-3, 1e3])
@pytest.mark.parametrize("target", ["paper", "paper_rigid", "complete"])
def test_rigidity_report_tolerance_is_relative(scale, target):
    """Scaling the positions scales the position columns by 1/scale; a relative rank tolerance
    keeps the rank (and the verdict) unchanged."""
    if target == "paper":
        p, R, edges = paper_target()
    elif target == "paper_rigid":
        p, R, edges = paper_rigid_target()
    else:
        p, R = random_configuration(np.random.default_rng(8), 5)
        edges = complete_edges(5)
    base = fm.rigidity_report(p, R, edges)
    scaled = fm.rigidity_report(scale * p, R, edges)
    assert scaled.rank == base.rank
    assert scaled.rigid == base.rigid
    assert scaled.tol == pytest.approx(1e-9 * scaled.singular_values[0], rel=1e-12)


# ------------------------------------------------------------------------------ bad input
EMPTY = (np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 2), dtype=int))
CALLS = {
    "bearings": lambda p, R, e: fm.bearings(p, R, e),
    "relative_directions": lambda p, R, e: fm.relative_directions(p, e),
    "bearing_error": lambda p, R, e: fm.bearing_error(p, R, e, np.zeros((len(e), 3))),
    "rigidity_matrix": lambda p, R, e: fm.rigidity_matrix(p, R, e),
    "rigidity_report": lambda p, R, e: fm.rigidity_report(p, R, e),
    "trivial_motions": lambda p, R, e: fm.trivial_motions(p, R),
    "sparse_rigidity": lambda p, R, e: fm.sparse_rigidity(p, R, e),
}


@pytest.mark.parametrize("fn", sorted(CALLS))
def test_an_empty_configuration_is_refused_without_a_numpy_warning(fn):
    """Regression: trivial_motions of zero agents raised numpy's "Mean of empty slice" warning
    (seen in the fuzz test); every function now refuses zero agents with an InputError."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(InputError, match=r"positions: a configuration needs at least one"):
            CALLS[fn](*EMPTY)


@pytest.mark.parametrize("fn", ["rigidity_report", "trivial_motions", "sparse_rigidity"])
def test_rigidity_of_one_agent_is_refused(fn):
    """6n - 7 trivial motions need two bodies: one agent gave "required -1" and 6 of 7 trivial
    motion columns."""
    p, R = np.zeros((1, 3)), np.eye(3)[None]
    with pytest.raises(InputError, match=rf"^{fn} needs at least 2 agents"):
        CALLS[fn](p, R, np.zeros((0, 2), dtype=int))


def test_sparse_rigidity_refuses_a_graph_without_edges():
    p, R = random_configuration(np.random.default_rng(0), 3)
    with pytest.raises(InputError, match=r"sparse_rigidity needs at least one edge"):
        fm.sparse_rigidity(p, R, np.zeros((0, 2), dtype=int))
