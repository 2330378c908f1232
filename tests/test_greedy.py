"""GreedyRelaxation: the paper's per-step law, eq. (19) (``docs/formulation.md`` section 9).

Oracles: the cvxpy reference written with the lift ``X = A(Z)`` (against the direct Clarabel
program written with ``L(X) >= 0``), finite differences of the plant and of the bearing cost of
eq. (7), the Gauss-Newton normal equations built from finite-difference bearing Jacobians, and
SVD Procrustes for membership in conv(SO(3)).
"""

from __future__ import annotations

import dataclasses

import cvxpy as cp
import numpy as np
import pytest

from trajopt import scenario as S
from trajopt.controllers import ConvexMPC, make_controller
from trajopt.controllers.convex import GreedyRelaxation
from trajopt.controllers.convex.greedy import GreedyData, greedy_objective
from trajopt.errors import InputError
from trajopt.formation import bearing_error, bearings
from trajopt.lie import exp_so3, vee
from trajopt.lift import basis
from trajopt.simulate import State, plant_step, simulate


def _states() -> list[tuple[str, S.Scenario, State]]:
    """Initial states of paper_rigid(0) and random_rigid(5, 3), a mid-run state, near-pi."""
    out = []
    sc = S.paper_rigid(0)
    out.append(("paper_rigid(0)", sc, State(0, sc.positions, sc.rotations)))
    tr = simulate(sc, GreedyRelaxation(), steps=30)
    out.append(("paper_rigid(0) at step 30", sc, State(30, tr.positions[30], tr.rotations[30])))
    rng = np.random.default_rng(7)
    axis = rng.normal(size=(7, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    rot = exp_so3((np.pi - 1e-3) * axis)
    near = dataclasses.replace(sc, rotations=rot, name="near-pi")
    out.append(("near-pi", near, State(0, near.positions, rot)))
    sc = S.random_rigid(5, 3)
    out.append(("random_rigid(5, 3)", sc, State(0, sc.positions, sc.rotations)))
    return out


STATES = _states()


def _step(scenario: S.Scenario, state: State, **kw):
    c = GreedyRelaxation(**kw)
    c.reset(scenario)
    v, w, info = c.step(state)
    return c, v, w, info


def _procrustes_max(C: np.ndarray) -> float:
    """``max <C, R>`` over SO(3) by SVD (Wahba / Procrustes), independent of the lift."""
    U, s, Vt = np.linalg.svd(C)
    return float(s[0] + s[1] + np.sign(np.linalg.det(U @ Vt)) * s[2])


def _in_conv_so3_by_support(X: np.ndarray, rng: np.random.Generator, tol: float) -> bool:
    """Necessary test of ``X in conv(SO(3))`` through its support function: ``<C, X> <=
    max_R <C, R>`` for random ``C`` and for the rank-one directions of X's own SVD (which catch
    any singular value above 1)."""
    U, _, Vt = np.linalg.svd(X)
    dirs = [np.outer(U[:, k], Vt[k]) for k in range(3)] + list(rng.normal(size=(200, 3, 3)))
    return all(np.sum(C * X) <= _procrustes_max(C) + tol for C in dirs)


@pytest.mark.parametrize("label, sc, st", STATES, ids=[s[0] for s in STATES])
def test_fast_program_and_cvxpy_reference_agree(label, sc, st):
    """The same program written twice (``L(X) >= 0`` for Clarabel directly; ``Z >= 0, tr Z = 1,
    X = A(Z)`` in cvxpy): the optimum cvxpy reports is the value of the direct program's solution,
    and the inputs agree to the solvers' accuracy (the optimum is flat along some inputs: a
    relative gap of 1e-7 moves them by up to 4e-4)."""
    _, v, w, info = _step(sc, st)
    ref, v_ref, w_ref, info_ref = _step(sc, st, backend="cvxpy")
    assert info["status"] == info_ref["status"] == "optimal"
    assert info["objective"] == pytest.approx(ref.program.problem.value, rel=1e-6, abs=1e-7)
    np.testing.assert_allclose(v, v_ref, atol=1e-3)
    np.testing.assert_allclose(w, w_ref, atol=1e-3)


@pytest.mark.parametrize("label, sc, st", STATES, ids=[s[0] for s in STATES])
def test_solution_meets_every_row_of_the_program(label, sc, st):
    """Tangent rows ``vee(R^T X) = eps omega``, the rotation bound, the input box, and X in
    conv(SO(3)) by an SVD support-function test (not the LMI the solver enforced)."""
    c, v, w, info = _step(sc, st)
    X = c.solution[0]
    R = st.rotations
    np.testing.assert_allclose(vee(np.swapaxes(R, -1, -2) @ X), sc.step * w, atol=1e-6)
    theta = min(sc.step * np.sqrt(3) * sc.omega_max, np.pi / 2)
    assert np.all(np.einsum("nab,nab->n", R, X) >= 1 + 2 * np.cos(theta) - 1e-7)
    assert np.abs(v).max() <= sc.v_max and np.abs(w).max() <= sc.omega_max
    rng = np.random.default_rng(0)
    assert all(_in_conv_so3_by_support(Xi, rng, 1e-6) for Xi in X)
    sv = np.linalg.svd(X, compute_uv=False)
    assert info["so3_distance"] == pytest.approx(np.abs(sv - 1).max(), abs=1e-12)


@pytest.mark.parametrize("label, sc, st", STATES[:2] + STATES[3:], ids=["p0", "p0-30", "r5"])
def test_model_is_a_first_order_model_of_the_plants_bearing_cost(label, sc, st):
    """Along the plant's own attitude ``X = R exp(eps hat(omega))`` the program's objective has
    the gradient in ``(v, omega)`` at 0 of ``phi(plant(x, v, omega))`` (eq. (7), central
    differences): the alignment is exact in the attitude, the Gauss-Newton term in the
    positions, and neither models the coupling (which is second order)."""
    d = GreedyData(sc, st.positions, st.rotations)

    def model(u):
        v, w = u[: 3 * sc.n].reshape(sc.n, 3), u[3 * sc.n :].reshape(sc.n, 3)
        X = st.rotations @ exp_so3(sc.step * w)
        return greedy_objective(sc, d, X, w, v)

    def plant_cost(u):
        v, w = u[: 3 * sc.n].reshape(sc.n, 3), u[3 * sc.n :].reshape(sc.n, 3)
        p, R = plant_step(st.positions, st.rotations, v, w, sc.step)
        return bearing_error(p, R, sc.edges, sc.desired_bearings)

    h = 1e-6
    eye = np.eye(6 * sc.n)
    g_model = np.array([(model(h * e) - model(-h * e)) / (2 * h) for e in eye])
    g_plant = np.array([(plant_cost(h * e) - plant_cost(-h * e)) / (2 * h) for e in eye])
    assert np.abs(g_plant).max() > 1e-2  # not at a stationary point
    np.testing.assert_allclose(g_model, g_plant, rtol=0, atol=1e-6 * np.abs(g_plant).max() + 1e-8)


def test_position_input_is_the_gauss_newton_step():
    """With the box inactive, ``v`` solves ``(W1 (x) I + M^T M) v = M^T (b* - b)`` with ``M`` the
    Jacobian of the bearings in ``v`` through the plant (central differences): the position
    term of section 9, nothing else acts on ``v``."""
    sc = S.paper_rigid(0)
    tr = simulate(sc, GreedyRelaxation(), steps=120)
    st = State(120, tr.positions[120], tr.rotations[120])
    _, v, _, info = _step(sc, st)
    assert info["status"] == "optimal" and np.abs(v).max() < 0.5 * sc.v_max
    n = sc.n

    def b_of(vv):
        p, R = plant_step(st.positions, st.rotations, vv.reshape(n, 3), np.zeros((n, 3)), sc.step)
        return bearings(p, R, sc.edges).ravel()

    h = 1e-6
    M = np.stack([(b_of(h * e) - b_of(-h * e)) / (2 * h) for e in np.eye(3 * n)], axis=1)
    r = sc.desired_bearings.ravel() - b_of(np.zeros(3 * n))
    N = np.kron(np.eye(n), sc.W1) + M.T @ M
    np.testing.assert_allclose(v.ravel(), np.linalg.solve(N, M.T @ r), atol=1e-5)


def test_rotation_bound_is_what_ties_the_attitude_to_omega():
    """Without the bound the tangent rows alone let X turn by pi at ``omega = 0`` (vee of a
    rotation by pi vanishes): with the alignment ``<-I, X>`` (the best rotations are the half
    turns) the optimum is a half turn ``tr X = -1`` with ``omega = 0``, which the plant, applying
    ``omega``, never reaches. With the bound, X stays within the angle one step can turn."""
    eps, wmax = 0.1, 1.0
    A = basis(3).reshape(9, 16)
    Z = cp.Variable((4, 4), PSD=True)
    X = cp.reshape(A @ cp.vec(Z, order="C"), (3, 3), order="C")
    w = cp.Variable(3)
    vee_x = 0.5 * cp.hstack([X[2, 1] - X[1, 2], X[0, 2] - X[2, 0], X[1, 0] - X[0, 1]])
    rows = [cp.trace(Z) == 1, vee_x == eps * w, cp.abs(w) <= wmax]
    obj = cp.Minimize(cp.trace(X) + 0.005 * cp.sum_squares(w))  # R = I, C = -I
    cp.Problem(obj, rows).solve(solver="CLARABEL")
    assert np.trace(X.value) == pytest.approx(-1.0, abs=1e-6)
    assert np.abs(w.value).max() < 1e-6
    floor = 1 + 2 * np.cos(eps * np.sqrt(3) * wmax)
    cp.Problem(obj, rows + [cp.trace(X) >= floor]).solve(solver="CLARABEL")
    assert np.trace(X.value) == pytest.approx(floor, abs=1e-6)
    # X is now near R (|X - R|_F^2 <= 6 - 2 tr(R^T X) in conv(SO(3))), not a half turn away
    # (2 sqrt(2)); it may still sit inside the hull (here 0.99 I): the relaxation gap, reported
    # as so3_distance
    assert np.linalg.norm(X.value - np.eye(3)) <= np.sqrt(6 - 2 * floor) + 1e-6


def test_paper_law_converges_on_random_rigid_targets():
    """Closed loop, every solve optimal: 1e-6 within 200 steps on random_rigid(7, 0) and (7, 2)
    (measured 71 and 104; ``benchmarks/results/2026-12-17-greedy-law.txt``)."""
    for seed in (0, 2):
        tr = simulate(S.random_rigid(7, seed), GreedyRelaxation(), steps=200, stop_tol=1e-7)
        assert set(tr.status) == {"optimal"}
        assert tr.steps_to(1e-6) is not None, seed


def test_registry_name_greedy_is_the_paper_law_and_mpc_h1_is_not():
    """``greedy`` is the eq. (19) program; ConvexMPC(horizon=1) (our coupled one-step model)
    gives other inputs from the same state."""
    sc = S.paper_rigid(2)
    g = make_controller("greedy")
    assert isinstance(g, GreedyRelaxation)
    m = make_controller("mpc", 1)
    st = State(0, sc.positions, sc.rotations)
    out = []
    for c in (g, m):
        c.reset(sc)
        out.append(c.step(st))
    assert out[0][2]["status"] == out[1][2]["status"] == "optimal"
    assert np.abs(out[0][0] - out[1][0]).max() > 1e-3
    assert isinstance(m, ConvexMPC) and m.horizon == 1


def test_a_failed_solve_is_recorded_with_zero_input(monkeypatch):
    sc = S.paper_rigid(0)
    c = GreedyRelaxation()
    c.reset(sc)

    def fail(settings):
        raise RuntimeError("Clarabel: PanicException: boom")

    monkeypatch.setattr(c.program, "solve", fail)
    v, w, info = c.step(State(0, sc.positions, sc.rotations))
    assert info["status"] == "solver_error" and info["fallback"] == "zero"
    assert info["attempts"] == 4 and "boom" in info["error"]
    assert not v.any() and not w.any() and "objective" not in info


def test_bad_options_raise():
    with pytest.raises(InputError, match="backend must be one of"):
        GreedyRelaxation(backend="mosek")
    with pytest.raises(InputError, match="unknown Clarabel setting 'gain'"):
        GreedyRelaxation(solver_options={"gain": 1})
    with pytest.raises(InputError, match="unknown option 'horizon'|takes no horizon"):
        make_controller("greedy", horizon=2)
    with pytest.raises(RuntimeError, match="before reset"):
        GreedyRelaxation().step(State(0, np.zeros((2, 3)), np.stack([np.eye(3)] * 2)))


@pytest.mark.parametrize("backend", ["fast", "cvxpy"])
def test_program_is_built_once_per_structure(backend):
    c = GreedyRelaxation(backend=backend)
    c.reset(S.paper_rigid(0))
    prog = c.program
    c.reset(S.paper_rigid(1))  # same graph, weights and bounds: kept
    assert c.program is prog
    c.reset(S.random_rigid(5, 3))  # another graph: rebuilt
    assert c.program is not prog
    if backend == "cvxpy":
        assert c.program.problem.is_dcp(dpp=True)
