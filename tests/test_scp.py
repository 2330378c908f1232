"""ConvexMPC as sequential convex programming near the target (docs/formulation.md 10.7).

Oracles: finite differences of the exact bearing cost (eq. (7)) along SO(3) curves, the plan of
the same step re-linearised to its fixed point, and IPOPT's plan of (H) from the same warm start.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from trajopt import scenario as S
from trajopt.controllers.convex import ConvexMPC, bearing_model_data
from trajopt.controllers.convex.model import Plan, tight_margins
from trajopt.controllers.ipopt import IpoptMPC
from trajopt.errors import InputError
from trajopt.formation import bearing_error, relative_directions
from trajopt.lie import exp_so3
from trajopt.simulate import State, plant_step, simulate


def _model_and_phi(sc: S.Scenario, margin: float):
    p0, R0, e = sc.positions, sc.rotations, sc.edges
    lin, J, K, r = (
        x[0]
        for x in bearing_model_data(
            "coupled", p0[None], R0[None], e, sc.desired_bearings, sc.n, margin
        )
    )

    def model(dp: np.ndarray, dth: np.ndarray) -> float:
        p, X = p0 + dp, R0 @ exp_so3(dth)
        xv = X.reshape(sc.n, 9)
        res = (
            r
            - np.einsum("eab,eb->ea", J, p[e[:, 0]] - p[e[:, 1]])
            - np.einsum("eab,eb->ea", K, xv[e[:, 0]])
        )
        return float(np.sum(lin * xv) + 0.5 * np.sum(res**2))

    def phi(dp: np.ndarray, dth: np.ndarray) -> float:
        return float(bearing_error(p0 + dp, R0 @ exp_so3(dth), e, sc.desired_bearings))

    return model, phi


@pytest.mark.parametrize("margin", [0.0, 0.05, 1.0])
def test_alignment_margin_keeps_the_gradient(margin):
    """The gradient of the coupled model at the nominal is grad phi for every margin."""
    sc = S.paper_rigid(4)
    model, phi = _model_and_phi(sc, margin)
    rng = np.random.default_rng(1)
    h = 1e-6
    for _ in range(3):
        dp, dth = rng.normal(size=(sc.n, 3)), rng.normal(size=(sc.n, 3))
        dm = (model(h * dp, h * dth) - model(-h * dp, -h * dth)) / (2 * h)
        df = (phi(h * dp, h * dth) - phi(-h * dp, -h * dth)) / (2 * h)
        assert abs(dm - df) < 1e-6 * max(1.0, abs(df))


def test_margin_zero_has_the_bearing_costs_curvature_along_so3():
    """Cause 1 of the slow tails: along SO(3) curves (positions held) the paper's alignment plus
    the Gauss-Newton term has several times the curvature of phi (measured 7.4x here); the
    alignment about the residual (margin 0) has exactly phi's; margin mu interpolates."""
    sc = S.paper_rigid(4)
    rng = np.random.default_rng(2)
    dth = rng.normal(size=(sc.n, 3))
    z = np.zeros((sc.n, 3))
    h = 1e-3
    curv = {}
    for margin in (0.0, 0.05, 1.0):
        model, phi = _model_and_phi(sc, margin)
        curv[margin] = (model(z, h * dth) - 2 * model(z, z) + model(z, -h * dth)) / h**2
        exact = (phi(z, h * dth) - 2 * phi(z, z) + phi(z, -h * dth)) / h**2
    assert curv[0.0] == pytest.approx(exact, rel=1e-4)
    assert curv[1.0] > 3 * exact
    assert curv[0.05] == pytest.approx(exact + 0.05 * (curv[1.0] - exact), rel=1e-4)


def _eigen_sums(P, R, sc, mu):
    """(l1 + l2) of ``sym(Rr) + mu B`` and of ``B`` per stage and agent, from the definition of
    :func:`tight_margins` (one agent at a time)."""
    g, _ = relative_directions(P, sc.edges)
    b = np.einsum("keba,keb->kea", R[:, sc.edges[:, 0]], g)
    out, base = np.zeros(mu.shape), np.zeros(mu.shape)
    for k in range(P.shape[0]):
        for i in range(sc.n):
            sel = sc.edges[:, 0] == i
            Rr = b[k, sel].T @ (sc.desired_bearings[sel] - b[k, sel])
            B = b[k, sel].T @ b[k, sel]
            lam = np.linalg.eigvalsh(0.5 * (Rr + Rr.T) + mu[k, i] * B)
            lb = np.linalg.eigvalsh(B)
            out[k, i], base[k, i] = lam[0] + lam[1], lb[0] + lb[1]
    return out, base


def test_tight_margins_are_the_floor_at_the_target_and_raised_elsewhere():
    """At the target the residual part vanishes and the floor is kept; away from it the margin
    is the smallest that keeps (l1 + l2)(S(mu)) >= min(floor (l1 + l2)(B), its value at 1)."""
    sc = S.random_rigid(7, 1)
    pd, Rd = sc.target_configuration()
    mu = tight_margins(pd[None], Rd[None], sc.edges, sc.desired_bearings, sc.n, 0.05)
    np.testing.assert_allclose(mu, 0.05)
    P, R = sc.positions[None], sc.rotations[None]  # far from the target
    mu = tight_margins(P, R, sc.edges, sc.desired_bearings, sc.n, 0.05)
    assert mu.max() > 0.5 and mu.min() >= 0.05
    have, base = _eigen_sums(P, R, sc, mu)
    at_one, _ = _eigen_sums(P, R, sc, np.ones_like(mu))
    need = np.minimum(0.05 * base, at_one)
    assert np.all(have >= need - 1e-9)
    lower, _ = _eigen_sums(P, R, sc, np.maximum(mu - 1e-6, 0.05))
    raised = mu > 0.05 + 1e-6
    assert np.all(lower[raised] < need[raised])  # the smallest such margin


def test_with_positions_fixed_the_lift_is_tight_off_the_target():
    """Positions held, the loop stops at Lemma 1's rotation with bearing error left (0.82 on
    paper_rigid(3)): the constant margin leaves the lift loose there (measured 1.5e-2 from
    SO(3), rank 2), the raised margins (the default with fix_positions) keep it rank one."""
    sc = S.paper_rigid(3)
    for tight, rank in ((False, 2), (None, 1)):
        c = ConvexMPC(horizon=1, fix_positions=True, tight_margins=tight)
        tr = simulate(sc, c, steps=60)
        info = tr.info[-1]
        assert tr.bearing_error[-1] == pytest.approx(0.8207190354, abs=1e-8)
        assert info["lift_rank_max"] == rank, tight


@cache
def _recorded_state():
    """random_rigid(7, 1), ConvexMPC(horizon=5, safety=0) run until the bearing error is below
    1.6e-4 (36 steps): the state, and the plan of the step before it."""
    sc = S.random_rigid(7, 1)
    c = ConvexMPC(horizon=5, safety=0)
    c.reset(sc)
    p, R, k = sc.positions, sc.rotations, 0
    while bearing_error(p, R, sc.edges, sc.desired_bearings) > 1.6e-4:
        v, w, _ = c.step(State(k, p, R))
        p, R = plant_step(p, R, v, w, sc.step)
        k += 1
    return sc, State(k, p, R), c._plan_v.copy(), c._plan_w.copy()


def _plan_from(prev_v, prev_w, iterations: int, tol: float = 0.0, **kw):
    sc, st, _, _ = _recorded_state()
    c = ConvexMPC(horizon=5, safety=0, scp_iterations=iterations, scp_tol=tol, **kw)
    c.reset(sc)
    c._plan_v, c._plan_w = prev_v.copy(), prev_w.copy()
    _, _, info = c.step(st)
    assert info["status"] == "optimal"
    return np.concatenate([c.plan.v.ravel(), c.plan.omega.ravel()]), info


def _shifted(v, w):
    return np.concatenate(
        [np.concatenate([v[1:], v[-1:]]).ravel(), np.concatenate([w[1:], w[-1:]]).ravel()]
    )


@pytest.mark.parametrize(
    "options, bound",
    [({}, (0.0, 0.3)), ({"alignment_margin": 1.0, "trust_growth": 0.0}, (0.5, 1.0))],
    ids=["default", "paper-alignment"],
)
def test_one_scp_iteration_near_the_target_moves_most_of_the_way(options, bound):
    """From the shifted nominal, one convex program moves the plan most of the way to the fixed
    point of the sequential linearisation (measured contraction 0.21 with the default model;
    0.60 with the paper's alignment term, 0.89 on its second iteration)."""
    _, _, pv, pw = _recorded_state()
    u_star, info = _plan_from(pv, pw, 40, 1e-10, **options)
    assert info["scp_change"] <= 1e-10 or options
    u0 = _shifted(pv, pw)
    u1, info1 = _plan_from(pv, pw, 1, **options)
    contraction = np.linalg.norm(u1 - u_star) / np.linalg.norm(u0 - u_star)
    assert bound[0] < contraction < bound[1], contraction
    assert info1["so3_distance"] < 1e-6 and info1["lift_rank_max"] == 1  # the lift stays tight


def test_scp_to_convergence_is_the_ipopt_plan():
    """Re-linearised to its fixed point, the convex model's plan is IPOPT's plan of (H) from the
    same warm start: inputs within 1e-4 (measured 1.6e-5; the Clarabel gap tolerance allows
    about that), 1% of the first iteration's distance (measured 0.24%)."""
    sc, st, pv, pw = _recorded_state()
    u_star, info = _plan_from(pv, pw, 40, 1e-10)
    assert 1 < info["scp_iterations"] < 40 and info["scp_change"] <= 1e-10
    ip = IpoptMPC(horizon=5, min_separation=0, tol=1e-12)
    ip.reset(sc)
    ip.plan = Plan(pv, pw, None, None)  # warm start: the same shifted plan
    ip.step(st)
    u_ip = np.concatenate([ip.plan.v.ravel(), ip.plan.omega.ravel()])
    assert np.abs(u_star - u_ip).max() < 1e-4
    assert np.linalg.norm(u_star - u_ip) < 1e-2 * np.linalg.norm(_shifted(pv, pw) - u_star)


def test_scp_info_records_iterations_and_the_last_change():
    _, _, pv, pw = _recorded_state()
    _, one = _plan_from(pv, pw, 1)
    assert one["scp_iterations"] == 1 and one["scp_change"] > 1e-6
    _, few = _plan_from(pv, pw, 10, tol=1e-4)  # stops as soon as the plan moves less than 1e-4
    assert 1 < few["scp_iterations"] < 10 and few["scp_change"] <= 1e-4
    assert few["iterations"] > one["iterations"]  # summed over the programs


def test_the_direct_backend_solves_for_the_change_from_the_nominal():
    """The solver sees ``q + P xbar``, ``b - A xbar`` with xbar the nominal point: for any x the
    objective of the deviation ``x - xbar`` plus the objective at xbar is the objective of x,
    and the nominal itself is feasible (to rounding) in the attitude, position and residual
    rows."""
    sc, st, pv, pw = _recorded_state()
    c = ConvexMPC(horizon=5, safety=0)
    c.reset(sc)
    c._plan_v, c._plan_w = pv, pw
    c.step(st)
    prog = c.program
    rng = np.random.default_rng(3)
    Pu = prog.P_matrix()
    x = prog.assemble(c.plan)

    def quadratic(y: np.ndarray, q: np.ndarray, const: float) -> float:
        return float(y @ (Pu @ y) - 0.5 * np.sum(Pu.diagonal() * y * y) + q @ y + const)

    for y in (x, x + 1e-3 * rng.normal(size=x.shape)):
        dev = quadratic(y - prog._xbar, prog._q_dev, 0.0)
        full = quadratic(y, prog.q, prog.const)
        assert dev + quadratic(prog._xbar, prog.q, prog.const) == pytest.approx(full, abs=1e-9)
    eq = np.concatenate([prog.rows[k].ravel() for k in ("att", "pos", "res")])
    assert np.abs(prog._b_dev[eq]).max() < 1e-9
    # near the target the solver's optimum is the small gain of the step, not the objective's
    # constant (about -mu m H with the alignment margin mu; -m H with the paper's alignment)
    gain = prog._objective_x(x) - prog._objective_x(prog._xbar)
    assert -1e-3 < gain <= 1e-9 and prog._objective_x(x) < -1


def test_bad_scp_options_raise():
    for kw in (
        {"scp_iterations": 0},
        {"scp_iterations": 1.5},
        {"scp_tol": -1.0},
        {"alignment_margin": 1.5},
        {"trust_growth": -1.0},
    ):
        with pytest.raises(InputError, match=next(iter(kw))):
            ConvexMPC(**kw)


@pytest.mark.parametrize(
    "seed, budget, rate",
    [
        pytest.param(11, 39, 0.45, id="random_rigid(7, 11)"),
        pytest.param(1, 70, 0.85, id="random_rigid(7, 1)", marks=pytest.mark.slow),
    ],
)
def test_the_slow_tails_are_gone_at_horizon_5(seed, budget, rate):
    """Regression for the slow tails (docs/formulation.md 10.7): ConvexMPC(horizon=5) reaches
    1e-6 within 1.25x IPOPT's steps on the same (H) (IpoptMPC(horizon=5): 31 and 56 steps,
    local rates 0.32 and 0.79), with a local rate near IPOPT's. Measured: 31 steps, rate 0.32 on
    seed 11 and 58 steps, rate 0.80 on seed 1; with the paper's alignment term and a constant
    trust radius (``alignment_margin=1, trust_growth=0``) 45 and 156 steps, rates 0.69 and
    0.91. Seed 1 takes about 20 s on a loaded machine (slow)."""
    sc = S.random_rigid(7, seed)
    tr = simulate(sc, ConvexMPC(horizon=5), steps=budget, stop_tol=1e-7)
    assert set(tr.status) == {"optimal"}
    assert tr.steps_to(1e-6) is not None, tr.bearing_error[-1]
    assert tr.local_rate(upper=1e-3, lower=1e-7) < rate


def test_a_failed_later_scp_program_keeps_the_last_solved_one():
    """When a re-linearised program fails, the step uses the last solved plan and reports its
    measures (objective, rounding gap) from that plan's own program, as a single iteration
    does."""
    sc = S.paper_rigid(0)
    st = State(0, sc.positions, sc.rotations)
    ref = ConvexMPC(horizon=3)
    ref.reset(sc)
    v_ref, w_ref, info_ref = ref.step(st)
    c = ConvexMPC(horizon=3, scp_iterations=3, scp_tol=0.0)
    c.reset(sc)
    prog, fills = c.program, []
    fill, solve = prog.fill, prog.solve

    def counting_fill(d):
        fills.append(d)
        fill(d)

    def failing_solve(settings):
        if len(fills) >= 2:
            raise RuntimeError("injected")
        return solve(settings)

    prog.fill, prog.solve = counting_fill, failing_solve
    v, w, info = c.step(st)
    assert info["status"] == "optimal" and info["scp_iterations"] == 2
    np.testing.assert_allclose(v, v_ref, atol=1e-9)
    np.testing.assert_allclose(w, w_ref, atol=1e-9)
    assert info["objective"] == pytest.approx(info_ref["objective"], abs=1e-9)
    assert info["rounding_gap"] == pytest.approx(info_ref["rounding_gap"], abs=1e-9)
    assert fills[-1] is fills[0]  # the solved program's data is restored
    assert info["scp_failed_status"] and "scp_failed_status" not in info_ref  # and recorded
