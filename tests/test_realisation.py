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
    monkeypatch.setattr(S, "REALISE_MAX_AGENTS", 2)
    assert s.realisation() is None  # too many agents to search: not searched
    assert "too many to search" in s._rigidity_configuration()[2]


def test_bad_input_is_named():
    p, R, e = triangle()
    with pytest.raises(InputError, match=r"desired_bearings must be finite, of shape \(6, 3\)"):
        rz.realise_bearings(np.zeros((5, 3)), e, 3)
    with pytest.raises(InputError, match=r"edge \(0, 1\)"):
        rz.realise_bearings(direct_bearings(p, R, e), e, 1)
    with pytest.raises(InputError, match="restarts"):
        rz.realise_bearings(direct_bearings(p, R, e), e, 3, restarts=0)
