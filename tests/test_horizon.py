"""The horizon problem (H) shared by both MPCs: its separation rule and its exact evaluator.

Oracles: a plain numpy computation of the rule from its definition, the desired formation moved
by random similarities, IPOPT's own objective (the CasADi NLP), and the exact plant.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from trajopt import scenario as S
from trajopt.controllers.convex import ConvexMPC
from trajopt.controllers.convex.model import separation_slack
from trajopt.controllers.horizon import (
    DEFAULT_SHAPE,
    DEFAULT_TRANSIT,
    HorizonProblem,
    SeparationRule,
    reachable_pairs,
)
from trajopt.controllers.ipopt import IpoptMPC, rollout
from trajopt.errors import InputError
from trajopt.formation import guarded_pairs
from trajopt.lie import random_rotation
from trajopt.simulate import State, plant_step, simulate


def _pair_dist(P: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    return np.linalg.norm(P[..., pairs[:, 0], :] - P[..., pairs[:, 1], :], axis=-1)


def _rule_oracle(sc: S.Scenario, x: np.ndarray, transit: float, shape: float) -> np.ndarray:
    """r_ij = min(transit d0, shape (d*_min / s*) s(x), |x_i - x_j|), from the definition."""
    pairs = guarded_pairs(sc.n, sc.edges)
    d0 = _pair_dist(sc.positions, pairs).min()
    dp = sc.desired_positions
    s_star = np.sqrt(np.mean(np.sum((dp - dp.mean(0)) ** 2, axis=1)))
    s_now = np.sqrt(np.mean(np.sum((x - x.mean(0)) ** 2, axis=1)))
    r = min(transit * d0, shape * _pair_dist(dp, pairs).min() / s_star * s_now)
    return np.minimum(r, _pair_dist(x, pairs))


def _builtin_targets() -> list[S.Scenario]:
    out = [S.paper_rigid(seed) for seed in range(3)]
    out += [S.random_rigid(7, seed) for seed in range(12)]
    out += [S.random_rigid(n, seed) for n in (3, 4, 5, 10, 20) for seed in range(3)]
    with pytest.warns(S.NonRigidWarning):
        out.append(S.paper(0))
    return out


def test_radii_follow_the_rule_from_its_definition():
    rng = np.random.default_rng(0)
    for sc in (S.paper_rigid(0), S.random_rigid(7, 11), S.random_rigid(5, 1)):
        for transit, shape in ((DEFAULT_TRANSIT, DEFAULT_SHAPE), (0.1, 0.3)):
            hp = HorizonProblem(sc, 3, rule=SeparationRule(transit=transit, shape=shape))
            assert hp.shape_capped
            for scale in (1e-2, 0.3, 1.0, 5.0):
                x = scale * (sc.positions + 0.3 * rng.normal(size=sc.positions.shape))
                np.testing.assert_allclose(
                    hp.radii(x), _rule_oracle(sc, x, transit, shape), rtol=1e-12
                )


@pytest.mark.parametrize("sc", _builtin_targets(), ids=lambda s: f"{s.name}-{s.seed}")
def test_the_desired_formation_at_any_scale_keeps_the_rule_with_margin(sc):
    """The desired formation, moved by any similarity (rotation, translation, scale), keeps every
    guarded pair at least 1 / shape = 2 times its radius apart: the rule never forbids the
    target, whatever scale the loop ends at. No built-in target is degenerate."""
    hp = HorizonProblem(sc, 5)
    assert hp.shape_capped, sc.name
    rng = np.random.default_rng(1)
    Q = random_rotation(rng, 1)[0]
    for scale in (1e-3, 0.1, 0.5, 1.0, 10.0, 1e3):
        x = scale * sc.desired_positions @ Q.T + rng.normal(size=3)
        d = _pair_dist(x, hp.pairs)
        assert d.min() >= (1.0 / DEFAULT_SHAPE) * hp.radius(x) * (1 - 1e-12), scale


def test_a_target_that_asks_for_a_collision_keeps_the_transit_radius():
    """Two agents' desired positions coincide: no radius is compatible with that target, and the
    rule keeps the transit radius (safety first)."""
    dp = np.array([[1, 1, 0], [1, 1, 0], [0, 0, 0], [2, 0, 0.0]])
    pos = np.array([[0.4, 1.6, 0.3], [1.6, 0.5, -0.3], [0, 0, 0], [2, 0, 0.0]])
    edges = [(0, 2), (0, 3), (1, 2), (1, 3), (2, 3), (3, 2), (2, 0), (3, 0), (2, 1), (3, 1)]
    R = np.broadcast_to(np.eye(3), (4, 3, 3))
    sc = S.from_configuration(edges, dp, pos, R, warn_rigidity=False)
    hp = HorizonProblem(sc, 2)
    assert hp.shape_ratio == 0.0 and not hp.shape_capped
    assert hp.radius(0.01 * pos) == pytest.approx(DEFAULT_TRANSIT * hp.d0)


def test_bad_rule_raises():
    for kw in ({"transit": 1.0}, {"transit": -0.1}, {"shape": 0.0}, {"shape": 1.0}):
        with pytest.raises(InputError, match=next(iter(kw))):
            SeparationRule(**kw)


def test_both_controllers_pose_the_same_problem():
    """Same pairs, radii at every state, bounds and terminal weight: a plan is feasible for one
    controller's (H) exactly when it is for the other's (one evaluator, the same numbers)."""
    sc = S.random_rigid(7, 11)
    rng = np.random.default_rng(2)
    for terminal in ("lqr",):
        cm, ci = ConvexMPC(horizon=3, terminal=terminal), IpoptMPC(horizon=3, terminal=terminal)
        cm.reset(sc)
        ci.reset(sc)
        a, b = cm.horizon_problem, ci.horizon_problem
        np.testing.assert_array_equal(a.pairs, b.pairs)
        assert (a.d0, a.r_transit, a.shape_ratio) == (b.d0, b.r_transit, b.shape_ratio)
        for _ in range(3):
            x = sc.positions + 0.5 * rng.normal(size=sc.positions.shape)
            R = random_rotation(rng, sc.n)
            np.testing.assert_array_equal(a.radii(x), b.radii(x))
            v = rng.uniform(-1.2, 1.2, size=(3, sc.n, 3))
            w = rng.uniform(-1.2, 1.2, size=(3, sc.n, 3))
            ea, eb = a.evaluate(x, R, v, w), b.evaluate(x, R, v, w)
            assert ea.objective == eb.objective and ea.violations == eb.violations
            M = a.terminal_weight(x, R)
            np.testing.assert_array_equal(M, b.terminal_weight(x, R))
            assert ea.violations["v_box"] == pytest.approx(np.abs(v).max() - sc.v_max)


@pytest.mark.parametrize("terminal", [None, "lqr"])
def test_evaluator_reproduces_ipopts_objective_and_feasibility(terminal):
    """Oracle: IPOPT's objective of its own plan (the CasADi NLP) equals the evaluator's exact
    rollout of the plan's inputs, and the plan is feasible for (H)."""
    sc = S.random_rigid(7, 11)
    c = IpoptMPC(horizon=3, terminal=terminal)
    c.reset(sc)
    hp = c.horizon_problem
    st = State(0, sc.positions, sc.rotations)
    for k in range(3):
        # the terminal weight IPOPT uses: at the terminal state of its warm start
        U = c.shifted_inputs()
        v0, w0 = U[:, : 3 * sc.n].reshape(3, sc.n, 3), U[:, 3 * sc.n :].reshape(3, sc.n, 3)
        P, R = rollout(st.positions, st.rotations, v0, w0, sc.step)
        M = hp.terminal_weight(P[-1], R[-1])
        v, w, info = c.step(st)
        assert info["status"] == "optimal"
        ev = hp.evaluate(st.positions, st.rotations, c.plan.v, c.plan.omega, M)
        assert ev.objective == pytest.approx(info["objective"], rel=1e-9)
        np.testing.assert_allclose(ev.positions, c.plan.positions, atol=1e-8)
        assert ev.feasible(tol=1e-7 * hp.d0), ev.violations
        st = State(k + 1, *plant_step(st.positions, st.rotations, v, w, sc.step))


def test_convex_plans_are_judged_on_the_same_problem():
    """ConvexMPC's plan, rolled out exactly: inside the boxes, and its separation rows (inner
    approximations along the nominal directions) keep every pair apart in the exact rollout."""
    sc = S.random_rigid(7, 11)
    c = ConvexMPC(horizon=5)
    tr = simulate(sc, c, steps=3)
    assert set(tr.status) == {"optimal"}
    ev = c.horizon_problem.evaluate(tr.positions[-2], tr.rotations[-2], c.plan.v, c.plan.omega)
    assert ev.violations["v_box"] <= 1e-9 and ev.violations["omega_box"] <= 1e-9
    assert ev.separation_ratio > 1 - 1e-3


def test_random_rigid_7_11_converges_with_both_mpcs_and_keeps_the_radii():
    """Regression: with a fixed radius (0.3 d0) ConvexMPC(horizon=5) never reached 1e-6 here
    (1.0e-4 after 600 steps): the target's closest pair at the scale the team reaches is 0.14
    d0. With the rule it converges (measured 31 steps; IPOPT 31); no pair comes closer than its
    radius beyond the first-stage slack of the exact penalty, and the final formation keeps the
    rule with margin."""
    sc = S.random_rigid(7, 11)
    for c, budget in ((ConvexMPC(horizon=5), 80), (IpoptMPC(horizon=5), 60)):
        tr = simulate(sc, c, steps=budget, stop_tol=1e-7)
        assert tr.steps_to(1e-6) is not None, (c.name, tr.bearing_error[-1])
        assert set(tr.status) == {"optimal"}
        hp = c.horizon_problem
        for k in range(tr.n_steps):
            r = hp.radii(tr.positions[k])
            slack = tr.info[k].get("separation_slack", 0.0)
            d = _pair_dist(tr.positions[k + 1], hp.pairs)
            assert np.all(d >= (r - slack) * (1 - 1e-6)), (c.name, k)
        final = tr.positions[-1]
        assert _pair_dist(final, hp.pairs).min() >= 1.5 * hp.radius(final)
        assert hp.radius(final) < hp.r_transit  # the fixed radius would forbid this formation


def test_scaled_scenario_keeps_the_same_rule():
    """The rule is a similarity invariant: a scenario scaled by k has radii k times larger."""
    sc = S.random_rigid(7, 11)
    k = 7.5
    big = dataclasses.replace(
        sc, positions=k * sc.positions, desired_positions=k * sc.desired_positions
    )
    a, b = HorizonProblem(sc, 2), HorizonProblem(big, 2)
    x = sc.positions + 0.1
    np.testing.assert_allclose(b.radii(k * x), k * a.radii(x), rtol=1e-12)


# --------------------------------------------------------------------------- reachable pairs
@pytest.mark.parametrize("seed", range(4))
def test_reachable_pairs_leave_out_only_pairs_whose_rows_cannot_bind(seed):
    """Every pair left out stays farther than ``r`` apart at every stage 1..H for any positions
    in the two trust boxes, and its separation row (along the nominal direction of the stage
    before) holds at the boxes' worst corner, when the nominal moves at full speed along box
    diagonals (brute force over all pairs; dropping the rule's step term breaks the row check);
    and the k-d tree candidates miss no pair of the all-pairs rule."""
    rng = np.random.default_rng(seed)
    n, H, eps, v_max, r = 40, 5, 0.1, 1.0, 0.3
    P = np.empty((H + 1, n, 3))
    P[0] = 4.0 * rng.random((n, 3))
    for k in range(H):  # full speed along box diagonals: the nominal's largest moves
        P[k + 1] = P[k] + eps * v_max * rng.choice([-1.0, 1.0], (n, 3))
    rho = 0.2 * rng.random(n)
    got = {tuple(p) for p in reachable_pairs(P, rho, P[0], r, eps, v_max).tolist()}
    sqrt3 = np.sqrt(3.0)
    iu = np.triu_indices(n, 1)
    d = np.linalg.norm(P[:, iu[0]] - P[:, iu[1]], axis=-1)  # (H+1, pairs)
    rule = d[:H].min(axis=0) < r + sqrt3 * (rho[iu[0]] + rho[iu[1]]) + 2 * eps * sqrt3 * v_max
    assert got == {(int(i), int(j)) for i, j in zip(iu[0][rule], iu[1][rule], strict=True)}
    # a box of half-width rho per coordinate reaches sqrt3 rho from its centre
    closest = d[1:] - sqrt3 * (rho[iu[0]] + rho[iu[1]])
    left_out = ~rule
    assert left_out.any() and (closest[:, left_out] >= r).all()
    assert 0 < len(got) < len(iu[0])
    # the rows themselves: at stage k the row is g'(p_i - p_j) >= r along the nominal direction
    # g of stage k - 1; its least value over the two boxes is g'(P_i - P_j) - |g|_1 (rho_i + rho_j)
    diff = P[:, iu[0]] - P[:, iu[1]]
    g = diff[:-1] / np.linalg.norm(diff[:-1], axis=-1, keepdims=True)
    least = np.einsum("kqa,kqa->kq", g, diff[1:]) - np.abs(g).sum(-1) * (rho[iu[0]] + rho[iu[1]])
    assert (least[:, left_out] >= r).all()


def test_reachable_guard_drops_only_redundant_rows():
    """ConvexMPC with ``guard="reachable"`` on a 12-agent team (where (H) guards all 66 pairs)
    keeps fewer pairs on the first step, and its plan is optimal for the all-pairs program:
    the left-out rows hold there with zero slack and its objective in that program equals the
    all-pairs optimum to 1e-7."""
    sc, _ = S.sparse_rigid(12, seed=1)
    st = State(positions=sc.positions, rotations=sc.rotations, k=0)
    a, b = ConvexMPC(horizon=5), ConvexMPC(horizon=5, guard="reachable")
    a.reset(sc)
    b.reset(sc)
    _, _, ia = a.step(st)
    _, _, ib = b.step(st)
    assert ib["guarded_pairs"] < ia["guarded_pairs"] == 66
    assert ia["status"] == ib["status"] == "optimal"
    plan = dataclasses.replace(b.plan, sigma=None)  # the least slacks of a's 66 rows
    slack = separation_slack(a.program.data, a.program.spec.pairs, plan.p)
    assert float(np.max(slack)) <= 1e-9
    v = a.program.violations(plan)
    assert max(v["equality"], v["inequality"], v["psd"]) <= 1e-7, v
    fa, fb = ia["objective"], a.program.objective(plan)
    assert abs(fb - fa) <= 1e-7 * max(1.0, abs(fa)), (fa, fb)


def test_reachable_guard_keeps_unmeasured_pairs_in_the_program():
    """Beyond 20 agents (H) guards the measured pairs only; ``guard="reachable"`` also guards
    every unmeasured pair that can come within its radius, and keeps every pair apart."""
    sc, _ = S.sparse_rigid(30, seed=0)
    c = ConvexMPC(horizon=3, guard="reachable")
    tr = simulate(sc, c, steps=12)
    measured = {tuple(sorted(e)) for e in np.asarray(sc.edges).tolist()}
    pairs = {tuple(p) for p in np.asarray(c.program.spec.pairs).tolist()}
    assert pairs - measured  # unmeasured pairs are guarded
    hp = c.horizon_problem
    for t in range(tr.n_steps):
        iu = np.triu_indices(sc.n, 1)
        d = _pair_dist(tr.positions[t], np.stack(iu, axis=1))
        r = np.minimum(hp.radius(tr.positions[t]), d)
        d1 = _pair_dist(tr.positions[t + 1], np.stack(iu, axis=1))
        assert (d1 >= r * (1 - 1e-6)).all()
