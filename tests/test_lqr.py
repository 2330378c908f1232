"""Tests for trajopt.controllers.lqr: body rigidity matrix, the DARE on the row space, LQRBaseline.

Oracles computed here: central finite differences of the bearings (rotations from scipy's
``Rotation.from_rotvec``), the Riccati equation itself, ``scipy.linalg.solve_discrete_are`` in a
basis of the row space built independently (``scipy.linalg.orth``), and the exact plant with a
tiny step for the first-order prediction.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

from trajopt.controllers import lqr
from trajopt.controllers.lqr import (
    LQRBaseline,
    RiccatiError,
    body_rigidity_matrix,
    riccati,
    terminal_cost_matrix,
)
from trajopt.errors import InputError
from trajopt.formation import bearings
from trajopt.scenario import paper_rigid, random_rigid
from trajopt.simulate import State, plant_step, simulate

#: Steps to a bearing error below 1e-6, measured: paper_rigid seeds 0, 1, 2 -> 60, 51, 59;
#: random_rigid(5, 0) -> 27; paper_rigid(0) with schedule="target" -> 46. Budgets ~1.5x.
BUDGET_PAPER_RIGID = 90
BUDGET_RANDOM_RIGID_5 = 41
BUDGET_PAPER_RIGID_TARGET = 70


def scenarios():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return [paper_rigid(0), random_rigid(5, 0)]


def stacked_bearings(p, R, edges):
    return bearings(p, R, edges).ravel()


@pytest.mark.parametrize("sc", scenarios(), ids=lambda s: s.name)
def test_body_rigidity_matrix_matches_finite_differences(sc):
    p, R, E = sc.positions, sc.rotations, sc.edges
    n = sc.n
    h = 1e-6
    Bt = body_rigidity_matrix(p, R, E)
    fd = np.zeros_like(Bt)
    for i in range(n):
        for a in range(3):
            d = np.zeros(3)
            d[a] = h
            # position deviation in body coordinates: p_i <- p_i + R_i d
            pp, pm = p.copy(), p.copy()
            pp[i] += R[i] @ d
            pm[i] -= R[i] @ d
            fd[:, 3 * i + a] = (stacked_bearings(pp, R, E) - stacked_bearings(pm, R, E)) / (2 * h)
            # attitude deviation in the body frame: R_i <- R_i exp(hat(d))
            Rp, Rm = R.copy(), R.copy()
            Rp[i] = R[i] @ Rotation.from_rotvec(d).as_matrix()
            Rm[i] = R[i] @ Rotation.from_rotvec(-d).as_matrix()
            col = 3 * n + 3 * i + a
            fd[:, col] = (stacked_bearings(p, Rp, E) - stacked_bearings(p, Rm, E)) / (2 * h)
    assert np.max(np.abs(Bt - fd)) < 1e-7


def test_body_rigidity_matrix_is_invariant_under_global_rotation():
    sc = scenarios()[0]
    G = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    Bt = body_rigidity_matrix(sc.positions, sc.rotations, sc.edges)
    Bt2 = body_rigidity_matrix(sc.positions @ G.T + 1.5, G @ sc.rotations, sc.edges)
    assert np.allclose(Bt, Bt2, atol=1e-12)


def solve(sc, p=None, R=None):
    p = sc.positions if p is None else p
    R = sc.rotations if R is None else R
    return riccati(p, R, sc.edges, sc.W1, sc.W2, sc.step)


def dare_matrices(sc, sol):
    r = sol.rank
    A = np.eye(r)
    B = sc.step * sol.U.T
    Q = sol.U.T @ sol.Bt.T @ sol.Bt @ sol.U
    W = scipy.linalg.block_diag(*([sc.W1] * sc.n + [sc.W2] * sc.n))
    return A, B, Q, W


@pytest.mark.parametrize("sc", scenarios(), ids=lambda s: s.name)
def test_riccati_equation_and_stability(sc):
    sol = solve(sc)
    assert sol.method == "control.dlqr"
    assert sol.rank == 6 * sc.n - 7  # rigid initial configurations (generic)
    A, B, Q, W = dare_matrices(sc, sol)
    P = sol.P
    rhs = A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(W + B.T @ P @ B, B.T @ P @ A) + Q
    assert np.linalg.norm(P - rhs) < 1e-8 * np.linalg.norm(P)
    K = np.linalg.solve(W + B.T @ P @ B, B.T @ P @ A)
    assert np.allclose(sol.K, K, rtol=1e-8, atol=1e-10 * np.abs(K).max())
    radius = np.max(np.abs(np.linalg.eigvals(np.eye(sol.rank) - sc.step * sol.U.T @ sol.K)))
    assert radius < 1.0
    assert radius == pytest.approx(sol.closed_loop_radius, rel=1e-12)
    assert np.allclose(sol.K_full, sol.K @ sol.U.T)
    assert np.all(np.linalg.eigvalsh(P) > 0)


@pytest.mark.parametrize("sc", scenarios(), ids=lambda s: s.name)
def test_riccati_matches_scipy_in_an_independent_basis(sc):
    sol = solve(sc)
    U2 = scipy.linalg.orth(sol.Bt.T, rcond=1e-9)  # another orthonormal basis of the row space
    assert U2.shape[1] == sol.rank
    W = scipy.linalg.block_diag(*([sc.W1] * sc.n + [sc.W2] * sc.n))
    Q2 = U2.T @ sol.Bt.T @ sol.Bt @ U2
    P2 = scipy.linalg.solve_discrete_are(np.eye(sol.rank), sc.step * U2.T, Q2, W)
    # the quadratic form on delta x does not depend on the basis
    full, full2 = sol.U @ sol.P @ sol.U.T, U2 @ P2 @ U2.T
    assert np.linalg.norm(full - full2) < 1e-8 * np.linalg.norm(full2)


@pytest.mark.parametrize("sc", scenarios(), ids=lambda s: s.name)
def test_error_space_cost_to_go(sc):
    sol = solve(sc)
    rng = np.random.default_rng(3)
    for _ in range(5):
        dx = rng.standard_normal(6 * sc.n)
        e = sol.Bt @ dx
        z = sol.U.T @ dx
        assert 0.5 * e @ sol.M @ e == pytest.approx(0.5 * z @ sol.P @ z, rel=1e-9)
    M = terminal_cost_matrix(sc, sc.positions, sc.rotations)
    assert M.shape == (3 * sc.m, 3 * sc.m)
    w = np.linalg.eigvalsh(M)
    assert w.min() > -1e-9 * w.max()


@pytest.mark.parametrize("sc", scenarios()[:2], ids=lambda s: s.name)
def test_terminal_cost_is_the_tail_after_stage_h(sc):
    """Regression: the terminal weight was the full cost-to-go M, which counts the stage-H
    bearing cost a second time. Oracle: the LQR closed loop of the linearised model rolled out
    from z_H, summing the state cost from stage H + 1 on and the input cost from stage H on."""
    sol = solve(sc)
    M_H = terminal_cost_matrix(sc, sc.positions, sc.rotations)
    W = lqr.stage_weight(sc.W1, sc.W2, sc.n)
    Bz = sc.step * sol.U.T
    Q = (sol.Bt @ sol.U).T @ (sol.Bt @ sol.U)
    rng = np.random.default_rng(4)
    for _ in range(3):
        dx = rng.standard_normal(6 * sc.n)
        e, z = sol.Bt @ dx, sol.U.T @ dx
        tail = 0.0
        for _ in range(20000):
            u = -sol.K @ z
            tail += 0.5 * u @ W @ u
            z = z + Bz @ u
            tail += 0.5 * z @ Q @ z
            if z @ z < 1e-30:
                break
        assert 0.5 * e @ M_H @ e == pytest.approx(tail, rel=1e-6)
        # and it is the full cost-to-go minus the stage cost 1/2 |e|^2
        assert 0.5 * e @ M_H @ e == pytest.approx(0.5 * e @ sol.M @ e - 0.5 * e @ e, rel=1e-9)


def test_fallback_to_scipy_when_dlqr_fails(monkeypatch):
    import control

    sc = scenarios()[0]
    ref = solve(sc)

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(control, "dlqr", broken)
    sol = solve(sc)
    assert sol.method == "scipy.linalg.solve_discrete_are"
    assert "boom" in sol.fallback_reason
    assert np.linalg.norm(sol.P - ref.P) < 1e-8 * np.linalg.norm(ref.P)
    info = LQRBaseline()
    info.reset(sc)
    _, _, i = info.step(State(0, sc.positions, sc.rotations))
    assert i["status"] == "optimal" and i["method"] == sol.method and "boom" in i["fallback_reason"]


def test_first_order_prediction_against_the_plant():
    """e(k+1) - e(k) = eps Bt u + O(eps^2): checks signs and the (v, omega) ordering."""
    sc = scenarios()[0]
    ctrl = LQRBaseline()
    ctrl.reset(sc)
    p, R = sc.positions, sc.rotations
    v, w, _ = ctrl.step(State(0, p, R))
    u = np.concatenate([v.ravel(), w.ravel()])
    Bt = body_rigidity_matrix(p, R, sc.edges)
    e0 = stacked_bearings(p, R, sc.edges)
    for eps in (1e-4, 1e-5):
        p1, R1 = plant_step(p, R, v, w, eps)
        de = stacked_bearings(p1, R1, sc.edges) - e0
        pred = eps * Bt @ u
        assert np.linalg.norm(de - pred) < 1e-2 * np.linalg.norm(pred)
    # and the LQR input decreases the error to first order
    err = e0 - sc.desired_bearings.ravel()
    assert err @ (Bt @ u) < 0


def run_and_check(sc, ctrl, budget):
    traj = simulate(sc, ctrl, steps=budget, stop_tol=1e-6)
    assert traj.stop_reason == "converged", (traj.stop_reason, traj.final_error)
    assert traj.final_error < 1e-6
    assert np.all(traj.status == "optimal")
    assert np.all(np.abs(traj.v) <= sc.v_max + 1e-12)
    assert np.all(np.abs(traj.omega) <= sc.omega_max + 1e-12)
    assert all(i["rank"] == 6 * sc.n - 7 for i in traj.info)
    return traj


def test_lqr_converges_on_paper_rigid():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = paper_rigid(0)
    traj = run_and_check(sc, LQRBaseline(), BUDGET_PAPER_RIGID)
    # the bounds are active at the start: the clipping is exercised
    assert np.max(np.abs(traj.v[0])) == pytest.approx(sc.v_max) or np.max(
        np.abs(traj.omega[0])
    ) == pytest.approx(sc.omega_max)


def test_lqr_converges_on_random_rigid_5():
    run_and_check(random_rigid(5, 0), LQRBaseline(), BUDGET_RANDOM_RIGID_5)


def test_lqr_target_schedule_converges_on_paper_rigid():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = paper_rigid(0)
    ctrl = LQRBaseline(schedule="target")
    run_and_check(sc, ctrl, BUDGET_PAPER_RIGID_TARGET)
    p, R = sc.target_configuration()
    assert np.allclose(ctrl._fixed.Bt, body_rigidity_matrix(p, R, sc.edges))


def test_riccati_failure_gives_zero_input(monkeypatch):
    sc = scenarios()[1]

    def failing(*args, **kwargs):
        raise RiccatiError("no stabilising solution")

    monkeypatch.setattr(lqr, "riccati", failing)
    ctrl = LQRBaseline()
    ctrl.reset(sc)
    v, w, info = ctrl.step(State(0, sc.positions, sc.rotations))
    assert info["status"] == "riccati_failed"
    assert "no stabilising solution" in info["error"]
    assert np.all(v == 0) and np.all(w == 0)


def test_bad_arguments_raise():
    sc = scenarios()[1]
    with pytest.raises(InputError, match="schedule"):
        LQRBaseline(schedule="later")
    with pytest.raises(InputError, match="step"):
        riccati(sc.positions, sc.rotations, sc.edges, sc.W1, sc.W2, 0.0)
    with pytest.raises(InputError, match="rotations"):
        riccati(sc.positions, sc.rotations[:-1], sc.edges, sc.W1, sc.W2, 0.1)
    with pytest.raises(InputError, match="W2"):
        riccati(sc.positions, sc.rotations, sc.edges, sc.W1, np.eye(2), 0.1)
    with pytest.raises(RuntimeError, match="before reset"):
        LQRBaseline().step(State(0, sc.positions, sc.rotations))
