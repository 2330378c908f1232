"""IpoptMPC: the nonconvex horizon MPC on SO(3) (CasADi + IPOPT).

Oracles are independent of CasADi: :func:`trajopt.lie.exp_so3` for the exp map, known analytic
derivatives at zero, central finite differences, and numpy rollouts of the exact plant
(:func:`trajopt.simulate.plant_step`) with :func:`trajopt.formation.bearing_error` for the
objective.

Measured on paper_rigid() (2-core machine, shared load), default options (multiple shooting,
warm start, the shared separation rule of trajopt.controllers.horizon): H = 5 reaches a bearing
error of 1e-6 in 56 steps, every step "optimal"; the budget below is about 1.5x that.
"""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np
import pytest

from trajopt.controllers import make_controller
from trajopt.controllers.ipopt import (
    SERIES_THRESHOLD,
    IpoptMPC,
    Plan,
    build_problem,
    exp_so3_casadi,
    state_vector,
)
from trajopt.errors import InputError
from trajopt.formation import bearing_error, bearings, guarded_pairs, relative_directions
from trajopt.lie import exp_so3, hat
from trajopt.scenario import from_configuration, paper_rigid
from trajopt.simulate import State, input_energy, plant_step, simulate

#: Steps for paper_rigid() with H = 5 to reach 1e-6 (measured 52-53, budget 1.5x).
STEP_BUDGET_H5 = 80


@pytest.fixture(scope="module")
def scenario():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return paper_rigid()


def initial_state(s) -> State:
    return State(0, s.positions.copy(), s.rotations.copy())


def numpy_objective(s, positions, rotations, v, omega, M=None) -> float:
    """The horizon objective by numpy rollout: sum_{k>=1} phi(x_k) + energy [+ terminal]."""
    P, R = [positions], [rotations]
    for k in range(len(v)):
        p, r = plant_step(P[-1], R[-1], v[k], omega[k], s.step)
        P.append(p)
        R.append(r)
    phi = sum(
        float(bearing_error(P[k], R[k], s.edges, s.desired_bearings)) for k in range(1, len(P))
    )
    energy = float(np.sum(input_energy(v, omega, s.W1, s.W2)))
    out = phi + energy
    if M is not None:
        e = (bearings(P[-1], R[-1], s.edges) - s.desired_bearings).ravel()
        out += 0.5 * e @ M @ e
    return out


# ------------------------------------------------------------------------------- exp map
def _exp_function():
    w = ca.SX.sym("w", 3)
    E = exp_so3_casadi(w)
    vecE = ca.reshape(E, 9, 1)
    J = ca.jacobian(vecE, w)
    Hs = [ca.hessian(vecE[q], w)[0] for q in range(9)]
    return ca.Function("expf", [w], [E, J, *Hs])


def test_exp_matches_numpy_on_random_and_tiny_vectors():
    f = _exp_function()
    rng = np.random.default_rng(0)
    dirs = rng.standard_normal((40, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    thr = np.sqrt(SERIES_THRESHOLD)
    scales = [0.0, 1e-12, 1e-8, 1e-5, 1e-3, thr * (1 - 1e-9), thr, thr * (1 + 1e-9), 0.1, 1.0, 3.0]
    scales += list(rng.uniform(0, np.pi, 10))
    for a in scales:
        for d in dirs[:4]:
            w = a * d
            got = np.array(f(w)[0])
            assert np.max(np.abs(got - exp_so3(w))) < 1e-12, (a, d)


def test_exp_derivatives_finite_at_zero_and_correct():
    f = _exp_function()
    out = f(np.zeros(3))
    for o in out:
        assert np.all(np.isfinite(np.array(o)))
    # d exp(w)/dw_k at 0 is hat(e_k); casadi's reshape is column-major, hence the transpose
    J = np.array(out[1])
    for k in range(3):
        assert np.allclose(J[:, k].reshape(3, 3).T, hat(np.eye(3)[k]), atol=1e-15)
    # second derivative at 0: d^2 exp / dw_a dw_b = (hat(e_a) hat(e_b) + hat(e_b) hat(e_a)) / 2
    H = np.stack([np.array(h) for h in out[2:]])  # (9, 3, 3), entry q of vec(E)
    for a in range(3):
        for b in range(3):
            Ka, Kb = hat(np.eye(3)[a]), hat(np.eye(3)[b])
            want = 0.5 * (Ka @ Kb + Kb @ Ka)
            assert np.allclose(H[:, a, b].reshape(3, 3).T, want, atol=1e-14)


def test_exp_jacobian_matches_finite_differences_across_the_series_threshold():
    f = _exp_function()
    rng = np.random.default_rng(1)
    thr = np.sqrt(SERIES_THRESHOLD)
    for a in [0.3 * thr, thr * (1 - 1e-7), thr * (1 + 1e-7), 3 * thr, 0.5, 2.5]:
        w = a * rng.standard_normal(3) / np.sqrt(3)
        J = np.array(f(w)[1])
        h = 1e-6
        fd = np.stack(
            [
                (exp_so3(w + h * e).T.ravel() - exp_so3(w - h * e).T.ravel()) / (2 * h)
                for e in np.eye(3)
            ],
            axis=1,
        )
        assert np.max(np.abs(J - fd)) < 1e-8, a


# ------------------------------------------------------------------------------- NLP
def test_nlp_derivatives_finite_at_zero_rotation(scenario):
    s = scenario
    c = IpoptMPC(horizon=3)
    c.reset(s)
    prob = c.problem
    U = np.zeros((3, 6 * s.n))
    w, _, _ = c._guess(U, s.positions, s.rotations)  # omega = 0 exactly, states held
    par = c.parameters(s.positions, s.rotations)
    f = float(prob.f(w, par))
    g = np.array(prob.grad_f(w, par)).ravel()
    lam = np.random.default_rng(2).standard_normal(prob.n_g)
    Hl = np.array(prob.hess_l(w, par, lam))
    assert np.isfinite(f) and np.all(np.isfinite(g)) and np.all(np.isfinite(Hl))
    # zero-input plan: the held state three times, no energy
    phi0 = float(bearing_error(s.positions, s.rotations, s.edges, s.desired_bearings))
    assert f == pytest.approx(3 * phi0, rel=1e-13)
    # gradient against central differences (the objective only; f is cheap)
    h = 1e-6
    idx = np.random.default_rng(3).choice(prob.n_w, size=60, replace=False)
    for i in idx:
        e = np.zeros(prob.n_w)
        e[i] = h
        fd = (float(prob.f(w + e, par)) - float(prob.f(w - e, par))) / (2 * h)
        assert abs(g[i] - fd) < 1e-6 * max(1.0, abs(g[i])), i


def test_one_solve_optimal_and_beats_the_zero_plan(scenario):
    s = scenario
    c = IpoptMPC(horizon=3)
    c.reset(s)
    x0 = initial_state(s)
    v, om, info = c.step(x0)
    assert info["status"] == "optimal"
    assert info["starts_succeeded"] == 1 and not info["fallback"]
    assert info["iterations"] > 0 and info["solver_time"] > 0
    zero = np.zeros((3, s.n, 3))
    f_zero = numpy_objective(s, s.positions, s.rotations, zero, zero)
    f_plan = numpy_objective(s, s.positions, s.rotations, c.plan.v, c.plan.omega)
    # the reported objective is the numpy objective of the returned plan
    assert info["objective"] == pytest.approx(f_plan, rel=1e-9)
    assert info["objective"] < f_zero - 1.0  # measured 39.9 against 56.5
    # the applied input is the plan's first stage
    assert np.array_equal(v, c.plan.v[0]) and np.array_equal(om, c.plan.omega[0])


def test_predicted_states_match_plant_rollout(scenario):
    s = scenario
    c = IpoptMPC(horizon=3)
    c.reset(s)
    c.step(initial_state(s))
    plan = c.plan
    p, R = s.positions, s.rotations
    assert np.max(np.abs(plan.positions[0] - p)) == 0.0
    for k in range(3):
        p, R = plant_step(p, R, plan.v[k], plan.omega[k], s.step)
        assert np.max(np.abs(plan.positions[k + 1] - p)) < 1e-9
        assert np.max(np.abs(plan.rotations[k + 1] - R)) < 1e-9


def test_bounds_and_separation_respected_and_active(scenario):
    s = scenario
    c = IpoptMPC(horizon=3)
    c.reset(s)
    c.step(initial_state(s))
    plan = c.plan
    assert np.max(np.abs(plan.v)) <= s.v_max + 1e-12
    assert np.max(np.abs(plan.omega)) <= s.omega_max + 1e-12
    # the bounds bind at this far-from-target state, so the check above is not vacuous
    assert np.sum(np.abs(plan.v) > s.v_max - 1e-6) > 0
    assert np.sum(np.abs(plan.omega) > s.omega_max - 1e-6) > 0
    pairs = guarded_pairs(s.n, s.edges)
    assert len(pairs) == s.n * (s.n - 1) // 2  # every pair of a 7-agent team
    r = c.horizon_problem.radii(s.positions)  # the rule itself: tests/test_horizon.py
    for k in range(1, 4):
        _, d = relative_directions(plan.positions[k], pairs)
        assert np.all(d >= r * (1 - 1e-6))


def test_unmeasured_pair_is_kept_apart():
    """Regression: only measured edges were guarded, so two agents that no edge joins could be
    planned onto each other. The separation rows now cover every pair of a small team (the
    rule ConvexMPC uses): a plan that puts agents 0 and 1 (no edge between them) on the same
    point violates a row, and the closed loop keeps them apart."""
    dp = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, 0, 1], [0, -1, 0.5]], dtype=float)
    edges = [(i, j) for i in range(5) for j in range(5) if i != j and {i, j} != {0, 1}]
    s = from_configuration(edges, dp, dp * 1.2, np.broadcast_to(np.eye(3), (5, 3, 3)))
    c = IpoptMPC(horizon=2)
    c.reset(s)
    prob = c.problem
    assert prob.q == 10 and prob.stage_constraints() == 12 * 5 + 10
    g = ca.Function("g", [prob.nlp["x"], prob.nlp["p"]], [prob.nlp["g"]])
    P = s.positions.copy()
    R = s.rotations.copy()
    X = np.tile(state_vector(P, R), (3, 1))
    Pc = P.copy()
    Pc[0] = Pc[1]  # agents 0 and 1 on one point at stage 1 (states need not follow dynamics)
    X[1] = state_vector(Pc, R)
    w = prob.pack(np.zeros((2, 30)), X)
    gv = np.asarray(g(w, c.parameters(P, R))).ravel().reshape(2, -1)[:, 12 * 5 :]
    lo, _ = prob.constraint_bounds()
    assert np.all(lo.reshape(2, -1)[:, 60:] == 0)  # separation rows: d^2 - r^2 >= 0
    col = {tuple(q): t for t, q in enumerate(guarded_pairs(5, s.edges).tolist())}[(0, 1)]
    r01 = c.horizon_problem.radii(P)[col]
    assert r01 > 0.1
    assert gv[0, col] == pytest.approx(-(r01**2), rel=1e-12)  # the (0, 1) row is violated
    tr = simulate(s, c, steps=10)
    d01 = np.linalg.norm(tr.positions[:, 0] - tr.positions[:, 1], axis=1)
    r = [c.horizon_problem.radii(P)[col] for P in tr.positions[:-1]]
    assert np.all(d01[1:] >= np.array(r) * (1 - 1e-6))


def test_multi_start_no_worse_than_single_start(scenario):
    s = scenario
    x0 = initial_state(s)
    one = IpoptMPC(horizon=3)
    one.reset(s)
    _, _, info1 = one.step(x0)
    many = IpoptMPC(horizon=3, starts=3, seed=1)
    many.reset(s)
    _, _, info3 = many.step(x0)
    assert info1["status"] == info3["status"] == "optimal"
    assert len(info3["start_objectives"]) == 3 and len(info3["start_statuses"]) == 3
    assert 1 <= info3["starts_succeeded"] <= 3
    assert info3["objective"] <= info1["objective"] + 1e-9
    ok = [
        f
        for f, st in zip(info3["start_objectives"], info3["start_statuses"], strict=True)
        if st == "Solve_Succeeded"
    ]
    assert info3["objective"] == min(ok)
    # the first start is the same zero-input guess as the single-start solve
    assert info3["start_objectives"][0] == pytest.approx(info1["objective"], rel=1e-9)


def test_multi_start_keeps_the_best_start_in_closed_loop(scenario):
    # measured: at step 12 of this run a random start finds a lower local minimum (7.2446
    # against 7.2502 from the warm start); before that the starts agree. (The transit radius
    # 0.1 d0 of this run is not the default; with the default no start finds a lower minimum
    # within 16 steps, which would leave the test nothing to check.)
    s = scenario
    c = IpoptMPC(horizon=5, starts=3, seed=0, min_separation=0.1)
    tr = simulate(s, c, steps=14)
    assert set(tr.status) == {"optimal"}
    switched = 0
    for info in tr.info:
        f = info["start_objectives"]
        ok = [x for x, st in zip(f, info["start_statuses"], strict=True) if st == "Solve_Succeeded"]
        assert info["objective"] == f[info["best_start"]]
        assert info["objective"] <= min(ok) + 1e-9 * (1 + abs(min(ok)))
        switched += info["best_start"] != 0 and f[0] - info["objective"] > 1e-3
    assert switched >= 1


def test_single_and_multiple_shooting_agree_on_one_step(scenario):
    s = scenario
    x0 = initial_state(s)
    out = {}
    for shooting in ("multiple", "single"):
        c = IpoptMPC(horizon=2, shooting=shooting)
        c.reset(s)
        v, om, info = c.step(x0)
        assert info["status"] == "optimal"
        out[shooting] = (v, om, info["objective"])
    assert out["single"][2] == pytest.approx(out["multiple"][2], rel=1e-7)
    assert np.max(np.abs(out["single"][0] - out["multiple"][0])) < 1e-5
    assert np.max(np.abs(out["single"][1] - out["multiple"][1])) < 1e-5


def test_fallback_is_the_shifted_plan_and_never_optimal(scenario):
    s = scenario
    c = IpoptMPC(horizon=3, max_iter=1)
    c.reset(s)
    v, om, info = c.step(initial_state(s))
    assert info["status"] == "Maximum_Iterations_Exceeded"
    assert info["fallback"] and info["starts_succeeded"] == 0 and np.isnan(info["objective"])
    assert np.all(v == 0) and np.all(om == 0)  # first step: zero input
    # with a previous plan, the fallback is its second stage (the shifted plan's first)
    rng = np.random.default_rng(4)
    pv, pw = rng.uniform(-0.5, 0.5, (2, 3, s.n, 3))
    c.plan = Plan(pv, pw, np.zeros((4, s.n, 3)), np.zeros((4, s.n, 3, 3)), 1.0, "optimal")
    v, om, info = c.step(initial_state(s))
    assert info["status"] != "optimal" and info["fallback"]
    assert np.array_equal(v, pv[1]) and np.array_equal(om, pw[1])


def test_terminal_lqr_objective_matches_numpy(scenario):
    from trajopt.controllers.lqr import terminal_cost_matrix

    s = scenario
    c = IpoptMPC(horizon=2, terminal="lqr")
    c.reset(s)
    _, _, info = c.step(initial_state(s))
    assert info["status"] == "optimal"
    # first step: the warm-start guess holds the state, so M is taken at x0
    M = terminal_cost_matrix(s, s.positions, s.rotations)
    M = 0.5 * (M + M.T)
    want = numpy_objective(s, s.positions, s.rotations, c.plan.v, c.plan.omega, M)
    assert info["objective"] == pytest.approx(want, rel=1e-9)
    bare = numpy_objective(s, s.positions, s.rotations, c.plan.v, c.plan.omega)
    assert want - bare > 1e-3  # the terminal term is really there


def test_closed_loop_h5_converges_all_optimal(scenario):
    s = scenario
    c = make_controller("ipopt", horizon=5)
    assert isinstance(c, IpoptMPC) and c.name == "ipopt"
    tr = simulate(s, c, steps=STEP_BUDGET_H5, stop_tol=1e-6)
    assert tr.stop_reason == "converged", (tr.stop_reason, tr.final_error)
    assert tr.steps_to(1e-6) <= STEP_BUDGET_H5
    assert tr.failures == 0 and set(tr.status) == {"optimal"}
    assert all(i["warm_started"] for i in tr.info[1:])
    # separation held: no pair closer than its radius at the state the plan was made
    # (an interior-point solve meets the inequality to its tolerance, not exactly)
    hp = c.horizon_problem
    for k in range(tr.n_steps):
        d = relative_directions(tr.positions[k + 1], hp.pairs)[1]
        assert np.all(d >= hp.radii(tr.positions[k]) * (1 - 1e-6)), k


def test_build_is_cached_not_rebuilt(scenario):
    s = scenario
    a = IpoptMPC(horizon=3)
    a.reset(s)
    b = IpoptMPC(horizon=3)
    b.reset(s)
    assert a.problem is b.problem
    assert build_problem(s.n, s.edges, 3) is a.problem


@pytest.mark.parametrize(
    "kwargs",
    [
        {"horizon": 0},
        {"horizon": 2.5},
        {"starts": 0},
        {"terminal": "dare"},
        {"shooting": "double"},
        {"tol": -1.0},
        {"max_iter": True},
        {"min_separation": 1.5},
    ],
)
def test_bad_options_raise(kwargs):
    key = next(iter(kwargs))
    with pytest.raises(InputError, match=key):
        IpoptMPC(**kwargs)


def test_step_before_reset_raises(scenario):
    with pytest.raises(RuntimeError, match="reset"):
        IpoptMPC(horizon=2).step(initial_state(scenario))
