"""Realising desired bearings (trajopt.realisation): found realisations are checked against
bearings computed here from eq. (2) directly, rigid targets are recovered up to a similarity
(Procrustes oracle), and inconsistent bearings (a triangle whose measured angles do not add up to
pi) are not realised."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trajopt import realisation as rz
from trajopt import scenario as S
from trajopt.errors import InputError
from trajopt.lie import exp_so3, random_rotation
from trajopt.scenario import core as scenario_core


def direct_bearings(p: np.ndarray, R: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Eq. (2) written out: b_ij = R_i^T (p_i - p_j) / |p_i - p_j|."""
    out = []
    for i, j in edges:
        d = p[i] - p[j]
        out.append(R[i].T @ d / np.sqrt(d @ d))
    return np.array(out)


def assert_similar(p: np.ndarray, R: np.ndarray, p_ref: np.ndarray, R_ref: np.ndarray) -> None:
    """(p, R) = (s Q p_ref + t, Q R_ref) for one rotation Q, scale s > 0 and translation t."""
    Q = R[0] @ R_ref[0].T
    np.testing.assert_allclose(R, Q[None] @ R_ref, atol=1e-6)
    a = p - p.mean(axis=0)
    b = (p_ref - p_ref.mean(axis=0)) @ Q.T
    s = float(np.sum(a * b) / np.sum(b * b))
    assert s > 0
    np.testing.assert_allclose(a, s * b, atol=1e-6 * np.abs(a).max())


def triangle() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.2, 0.9, 0.3]])
    R = random_rotation(np.random.default_rng(3), 3)
    e = np.array([[0, 1], [0, 2], [1, 0], [1, 2], [2, 0], [2, 1]])
    return p, R, e


@pytest.mark.parametrize("n,seed", [(4, 0), (7, 1), (10, 2), (15, 3)])
def test_rigid_targets_are_realised_from_random_attitudes_up_to_a_similarity(n, seed):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", S.NonRigidWarning)
        sc = S.random_rigid(n, seed)
    start = random_rotation(np.random.default_rng(100 + seed), n)
    r = rz.realise_bearings(sc.desired_bearings, sc.edges, n, start, seed=seed)
    assert r.realised and r.error <= 1e-8
    b = direct_bearings(r.positions, r.rotations, sc.edges)
    assert np.abs(b - sc.desired_bearings).max() <= 1e-8
    assert sc.rigidity().rigid  # so the target is unique up to a similarity
    assert_similar(r.positions, r.rotations, sc.desired_positions, sc.desired_rotations)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(3, 9))
def test_bearings_of_any_configuration_are_realised(seed, n):
    """Any configuration's bearings on the complete directed graph are realisable, and the
    search finds a realisation (its bearings, computed here, equal the given ones)."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    R = random_rotation(rng, n)
    e = np.array([(i, j) for i in range(n) for j in range(n) if i != j])
    b = direct_bearings(p, R, e)
    r = rz.realise_bearings(b, e, n, seed=seed)
    assert r.realised, r.error
    assert np.abs(direct_bearings(r.positions, r.rotations, e) - b).max() <= 1e-8


def test_a_triangle_whose_angles_do_not_add_up_is_not_realised():
    """Agent i's two bearings fix the triangle's angle at i whatever R_i is, so the measured
    angles must add up to pi; turning one bearing by 0.3 rad in the triangle's plane breaks
    that, and no configuration realises them (the search keeps a clear bearing difference)."""
    p, R, e = triangle()
    b = direct_bearings(p, R, e)
    ok = rz.realise_bearings(b, e, 3)
    assert ok.realised and ok.error <= 1e-8
    normal = np.cross(p[1] - p[0], p[2] - p[0])
    bad = b.copy()
    bad[0] = R[0].T @ exp_so3(0.3 * normal / np.linalg.norm(normal)) @ R[0] @ b[0]
    angles = [
        np.arccos(np.clip(bad[k] @ bad[k + 1], -1, 1)) for k in (0, 2, 4)
    ]  # at agents 0, 1, 2
    assert abs(sum(angles) - np.pi) > 0.1
    r = rz.realise_bearings(bad, e, 3, restarts=6)
    assert not r.realised and r.error > 1e-2 and r.starts == 6


def test_position_step_returns_the_realisation_when_the_rotations_are_right():
    """The kernel case of the position step: with the true attitudes, the current positions
    are a zero-cost solution and are returned (up to translation and scale) at once."""
    p, R, e = triangle()
    b = direct_bearings(p, R, e)
    g = np.einsum("mab,mb->ma", R[e[:, 0]], b)
    q = rz._position_step(g, e, 3)
    assert_similar(q, R, p, R)


def test_scenarios_search_a_realisation_only_without_a_desired_configuration(monkeypatch):
    p, R, e = triangle()
    b = direct_bearings(p, R, e)
    kw = {"edges": e, "positions": p + 0.3, "rotations": np.broadcast_to(np.eye(3), (3, 3, 3))}
    good = {**kw, "desired_bearings": b}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        s = S.from_dict({k: np.asarray(v).tolist() for k, v in good.items()})
    assert not [w for w in caught if issubclass(w.category, S.UnrealisedBearingsWarning)]
    r = s.realisation()
    assert r is not None and r.realised
    bad_b = b.copy()
    normal = np.cross(p[1] - p[0], p[2] - p[0])
    bad_b[0] = R[0].T @ exp_so3(0.3 * normal / np.linalg.norm(normal)) @ R[0] @ b[0]
    bad = {**kw, "desired_bearings": bad_b}
    with pytest.warns(S.UnrealisedBearingsWarning, match=r"no configuration producing the desired"):
        S.from_dict({k: np.asarray(v).tolist() for k, v in bad.items()})
    monkeypatch.setattr(scenario_core, "REALISE_MAX_AGENTS", 2)
    assert s.realisation() is None  # too many agents to search: not searched
    assert "too many to search" in s._rigidity_configuration()[2]
    with pytest.warns(S.UnrealisedBearingsWarning, match=r"not checked for realisability \(3"):
        S.from_dict({k: np.asarray(v).tolist() for k, v in good.items()})  # and it says so


def test_bad_input_is_named():
    p, R, e = triangle()
    with pytest.raises(InputError, match=r"desired_bearings must be finite, of shape \(6, 3\)"):
        rz.realise_bearings(np.zeros((5, 3)), e, 3)
    with pytest.raises(InputError, match=r"edge \(0, 1\)"):
        rz.realise_bearings(direct_bearings(p, R, e), e, 1)
    with pytest.raises(InputError, match="restarts"):
        rz.realise_bearings(direct_bearings(p, R, e), e, 3, restarts=0)


def test_position_step_solves_its_constrained_least_squares_away_from_the_kernel():
    """Oracle: the KKT system of min p^T L p s.t. c^T p = m, T^T p = 0 (translations), solved
    here densely, with directions g that no configuration realises (random unit vectors)."""
    rng = np.random.default_rng(4)
    n = 6
    e = np.array([(i, j) for i in range(n) for j in range(n) if i != j and rng.random() < 0.6])
    g = rng.normal(size=(len(e), 3))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    q = rz._position_step(g, e, n)
    L = np.zeros((3 * n, 3 * n))
    c = np.zeros(3 * n)
    for (i, j), gk in zip(e, g, strict=True):
        a = np.zeros(n)
        a[i], a[j] = 1.0, -1.0
        L += np.kron(np.outer(a, a), np.eye(3) - np.outer(gk, gk))
        c += np.kron(a, gk)
    T = np.kron(np.ones((n, 1)), np.eye(3))
    K = np.block(
        [
            [2 * L, c[:, None], T],
            [c[None, :], np.zeros((1, 1)), np.zeros((1, 3))],
            [T.T, np.zeros((3, 1)), np.zeros((3, 3))],
        ]
    )
    rhs = np.concatenate([np.zeros(3 * n), [len(e)], np.zeros(3)])
    ref = np.linalg.solve(K, rhs)[: 3 * n].reshape(n, 3)
    np.testing.assert_allclose(q, ref, atol=1e-9 * np.abs(ref).max())


def test_levenberg_marquardt_converges_fast_near_a_realisation():
    """From a realisation perturbed by ~1e-3 (positions and body-frame rotations), three
    iterations reach 1e-8: the Jacobian (the rigidity matrix, eq. (5)) and the exp-map update
    agree in convention (a world-frame update would stall)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", S.NonRigidWarning)
        sc = S.random_rigid(8, 5)
    rng = np.random.default_rng(0)
    p = sc.desired_positions + 1e-3 * rng.normal(size=(8, 3))
    R = sc.desired_rotations @ exp_so3(1e-3 * rng.normal(size=(8, 3)))
    q, Q = rz._refine(p, R, sc.edges, sc.desired_bearings, max_iter=3, tol=1e-8)
    assert np.abs(direct_bearings(q, Q, sc.edges) - sc.desired_bearings).max() <= 1e-8


@pytest.mark.parametrize("direction", ["measured", "measuring"])
def test_an_agent_on_one_one_way_edge_is_realised(direction):
    """Regression (review): an agent on a single one-way edge let the position step slide it
    along that bearing and collapse every other agent onto one point, and the scenario warned
    about realisable bearings (1 of 10 realised on such graphs)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", S.NonRigidWarning)
        sc = S.random_rigid(12, 2)
    rng = np.random.default_rng(7)
    p = np.vstack([sc.desired_positions, sc.desired_positions[0] + rng.normal(size=3)])
    R = np.concatenate([sc.desired_rotations, random_rotation(rng, 1)])
    extra = [[0, 12]] if direction == "measured" else [[12, 0]]
    e = np.vstack([sc.edges, extra])
    b = direct_bearings(p, R, e)
    for k in range(3):
        r = rz.realise_bearings(b, e, 13, random_rotation(rng, 13), seed=k)
        assert r.realised, (k, r.error)


def test_bearings_written_with_seven_decimals_are_realised_by_the_scenario():
    """Regression: the scenario judged its realisation at the search's default 1e-8, so bearings
    rounded to 7 decimals (as a hand-written TOML carries them; error ~5e-8) warned that no
    configuration produces them. The scenario now uses UNIT_TOL, the tolerance its bearings are
    held to elsewhere; bearings off by far more than that still warn (triangle test above)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", S.NonRigidWarning)
        sc = S.random_rigid(6, 1)
    d = sc.to_dict()
    del d["desired_positions"]
    d.pop("desired_rotations", None)
    d["desired_bearings"] = np.round(np.array(d["desired_bearings"]), 7).tolist()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        s = S.from_dict(d)
    assert not [w for w in caught if issubclass(w.category, S.UnrealisedBearingsWarning)]
    r = s.realisation()
    assert r.realised and 1e-8 < r.error <= S.UNIT_TOL
