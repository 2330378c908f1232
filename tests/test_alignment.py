"""Tests for trajopt.alignment: Lemma 1 for every agent of a formation (eqs. (9)-(16)).

Oracles: a loop over the edges written out here, SVD Procrustes per agent, the bearing error of
random perturbations of the optimum (scipy's Rotation), and bearings measured at known attitudes.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from trajopt import alignment as al
from trajopt import formation as fm
from trajopt import scenario as sc
from trajopt.errors import InputError


def procrustes(C: np.ndarray) -> np.ndarray:
    """argmax over SO(3) of <C, R>: ``U diag(1, 1, det(U V^T)) V^T`` for ``C = U S V^T``."""
    U, _, Vt = np.linalg.svd(C)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def test_agent_costs_sum_the_edges_each_agent_measures():
    """Oracle: a loop over the edges, ``C_i += g_ij b*_ij^T`` with ``g_ij`` written out; an
    agent that measures nothing gets C = 0; batched over a leading axis of positions, where a
    translation changes nothing."""
    s = sc.paper_rigid(3)
    C = al.agent_costs(s.positions, s.edges, s.desired_bearings)
    ref = np.zeros((s.n, 3, 3))
    for (i, j), b in zip(s.edges, s.desired_bearings, strict=True):
        d = s.positions[i] - s.positions[j]
        ref[i] += np.outer(d / np.sqrt(d @ d), b)
    np.testing.assert_allclose(C, ref, rtol=0, atol=1e-15)
    P2 = np.stack([s.positions, s.positions + 1.0])
    np.testing.assert_allclose(
        al.agent_costs(P2, s.edges, s.desired_bearings), np.stack([C, C]), atol=1e-12
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sc.NonRigidWarning)
        paper = sc.paper(0)  # agents 4 and 7 (indices 3, 6) measure nothing
    Cp = al.agent_costs(paper.positions, paper.edges, paper.desired_bearings)
    assert np.all(Cp[[3, 6]] == 0) and np.all(np.abs(Cp[0]) > 0)


def test_agent_costs_refuse_bearings_of_the_wrong_shape():
    s = sc.paper_rigid(3)
    with pytest.raises(InputError, match=r"desired_bearings must have shape \(20, 3\)"):
        al.agent_costs(s.positions, s.edges, s.desired_bearings[:-1])


@pytest.mark.parametrize("method", ["eig", "closed_form", "sdp"])
def test_optimal_attitudes_are_the_procrustes_rotation_of_every_agent(method):
    s = sc.paper_rigid(3)
    C = al.agent_costs(s.positions, s.edges, s.desired_bearings)
    res = al.optimal_attitudes(s.positions, s.edges, s.desired_bearings, method=method)
    ref = np.stack([procrustes(Ci) for Ci in C])
    np.testing.assert_allclose(res.rotation, ref, rtol=0, atol=1e-6 if method == "sdp" else 1e-9)
    assert res.unique.all() and res.rotation.shape == (s.n, 3, 3)


def test_optimal_attitudes_minimise_the_bearing_error_over_attitudes():
    """With the positions held, no other attitudes give a smaller bearing error (eq. (9)):
    random perturbations of the optimum only increase it."""
    s = sc.paper_rigid(5)
    res = al.optimal_attitudes(s.positions, s.edges, s.desired_bearings)
    best = fm.bearing_error(s.positions, res.rotation, s.edges, s.desired_bearings)
    rng = np.random.default_rng(0)
    for _ in range(20):
        turn = Rotation.from_rotvec(0.05 * rng.standard_normal((s.n, 3))).as_matrix()
        other = fm.bearing_error(s.positions, res.rotation @ turn, s.edges, s.desired_bearings)
        assert other > best


def test_bearings_measured_at_known_attitudes_give_those_attitudes_back():
    """On a realisation (the desired configuration itself), Lemma 1 per agent recovers the
    desired attitudes, uniquely, and the bearing error is zero there."""
    s = sc.random_rigid(6, 2)
    p, R = s.target_configuration()
    res = al.optimal_attitudes(p, s.edges, s.desired_bearings)
    angle = Rotation.from_matrix(np.swapaxes(res.rotation, 1, 2) @ R).magnitude()
    assert res.unique.all() and angle.max() < 1e-9
    assert fm.bearing_error(p, res.rotation, s.edges, s.desired_bearings) < 1e-18


def test_an_empty_team_is_refused():
    with pytest.raises(InputError, match=r"positions: a configuration needs at least one"):
        al.agent_costs(np.zeros((0, 3)), np.zeros((0, 2), dtype=int), np.zeros((0, 3)))
