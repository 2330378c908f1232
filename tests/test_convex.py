"""ConvexMPC (and the paper's law GreedyRelaxation where a property is shared): feasibility,
tightness, convergence, safety (paper Sec. IV). The paper's law itself: ``tests/test_greedy.py``."""

from __future__ import annotations

import dataclasses

import cvxpy as cp
import numpy as np
import pytest

from trajopt import scenario as S
from trajopt.attitude import alignment_cost, maximize_alignment
from trajopt.controllers.convex import ConvexMPC, GreedyRelaxation, bearing_model_data
from trajopt.errors import InputError
from trajopt.formation import bearing_error, bearings, relative_directions
from trajopt.lie import exp_so3, hat, random_rotation
from trajopt.lift import in_conv_so3
from trajopt.simulate import State, plant_step, simulate


def _pair_distances(positions: np.ndarray) -> np.ndarray:
    n = positions.shape[-2]
    i, j = np.triu_indices(n, 1)
    return np.linalg.norm(positions[..., i, :] - positions[..., j, :], axis=-1)


def test_printed_linearised_step_leaves_conv_so3():
    """The trap the chordal model avoids: R (I + eps hat(w)) is outside conv(SO(3)) for w != 0."""
    rng = np.random.default_rng(0)
    R = random_rotation(rng, 50)
    w = rng.normal(size=(50, 3))
    step = R @ (np.eye(3) + 0.1 * hat(w))
    assert not np.any(in_conv_so3(step, tol=1e-12))
    assert np.all(in_conv_so3(R @ exp_so3(0.1 * w)))


def test_printed_lifted_step_is_infeasible_for_almost_every_omega():
    """eq. (19)'s Z(k+1) = Z(k) + eps A^dagger(hat(w)) from Z(k) = L(R) maps to X = R + 4 eps
    hat(w) (A A^dagger = 4 I). It leaves conv(SO(3)) unless R a is parallel to a = w / |w|
    (formulation.md section 9): for random (R, w) it is outside with sigma_max(X) > 1 (the
    oracle of the proof, no lift involved); from R = I for every w != 0; but R the rotation by
    1 rad about z with w = (0, 0, -0.5) stays inside with lambda_min(L(X)) = 0."""
    from trajopt.lift import adjoint, lift_of, project

    eps = 0.1
    rng = np.random.default_rng(5)
    R = random_rotation(rng, 200)
    w = rng.normal(size=(200, 3))
    X = project(lift_of(R) + eps * adjoint(hat(w)))
    np.testing.assert_allclose(X, R + 4 * eps * hat(w), atol=1e-12)
    assert np.all(np.linalg.svd(X, compute_uv=False)[:, 0] > 1 + 1e-6)
    assert not np.any(in_conv_so3(X, tol=1e-9))
    assert np.all(np.linalg.svd(np.eye(3) + 4 * eps * hat(w), compute_uv=False)[:, 0] > 1)
    Rz = exp_so3(np.array([0.0, 0.0, 1.0]))
    wz = np.array([0.0, 0.0, -0.5])
    for e in (0.05, 0.1, 0.5, np.sin(1.0)):
        Xe = project(lift_of(Rz) + e * adjoint(hat(wz)))
        lam = np.linalg.eigvalsh(lift_of(Xe))
        assert lam[0] == pytest.approx(0.0, abs=1e-12) and lam[1] == pytest.approx(0.0, abs=1e-12)
        assert np.linalg.svd(Xe, compute_uv=False)[0] <= 1 + 1e-12
    # the same axis in the other sense turns R further and leaves the hull
    assert not in_conv_so3(Rz + 4 * eps * hat(-wz))


def test_printed_second_order_step_eq24_is_not_second_order():
    """Erratum of eq. (24): its last line R + eps hat(w) - eps^2/2 R hat(w)^2 (world-frame
    first-order term, eq. (22)'s phi^T phi sign) is not the second-order expansion of the plant's
    R exp(eps hat(w)); R + eps R hat(w) + eps^2/2 R hat(w)^2 is (error O(eps^3)). Oracle:
    scipy's matrix exponential."""
    from scipy.linalg import expm

    rng = np.random.default_rng(3)
    R = random_rotation(rng, 1)[0]
    w = rng.normal(size=3)
    W = hat(w)
    for eps in (0.1, 0.05):
        exact = R @ expm(eps * W)
        body = R + eps * R @ W + 0.5 * eps**2 * R @ W @ W
        printed = R + eps * W - 0.5 * eps**2 * R @ W @ W
        e_body = np.linalg.norm(body - exact)
        assert e_body < 0.5 * eps**3 * np.linalg.norm(w) ** 3
        assert np.linalg.norm(printed - exact) > 100 * e_body
    # halving eps divides the body-frame error by about 8 (third order)
    errs = [
        np.linalg.norm(R + e * R @ W + 0.5 * e**2 * R @ W @ W - R @ expm(e * W))
        for e in (0.1, 0.05)
    ]
    assert 6.0 < errs[0] / errs[1] < 10.0


@pytest.mark.parametrize("backend", ["fast", "cvxpy"])
def test_program_is_built_once_per_structure(backend):
    sc = S.paper_rigid(0)
    c = ConvexMPC(horizon=3, backend=backend)
    c.reset(sc)
    prog = c.program
    c.reset(S.paper_rigid(1))  # same structure, new initial state: no rebuild
    assert c.program is prog
    c.reset(S.random_rigid(5, 3))  # another graph: a new program
    assert c.program is not prog


def test_reference_program_is_dpp():
    c = ConvexMPC(horizon=2, backend="cvxpy")
    c.reset(S.paper_rigid(0))
    assert c.program.prob.is_dcp(dpp=True)


def test_first_stage_prediction_matches_plant():
    """k = 0 of the model is exact: the planned p_1 is the plant's next position."""
    sc = S.paper_rigid(0)
    c = ConvexMPC(horizon=4)
    c.reset(sc)
    st = State(0, sc.positions, sc.rotations)
    v, w, info = c.step(st)
    assert info["status"] == "optimal"
    p1, _ = plant_step(sc.positions, sc.rotations, v, w, sc.step)
    np.testing.assert_allclose(c.plan.p[0], p1, atol=1e-6)
    # the planned attitude's skew part is eps * omega (chordal model), exactly
    Z, X = c.lifted_plan()
    skew = np.einsum("nba,nbc->nac", sc.rotations, X[0])
    from trajopt.lie import vee

    np.testing.assert_allclose(vee(skew), sc.step * w, atol=1e-6)


def _procrustes_max(C: np.ndarray) -> float:
    """``max <C, R>`` over SO(3) by SVD (Wahba / Procrustes), independent of the lift."""
    U, s, Vt = np.linalg.svd(C)
    return float(s[0] + s[1] + np.sign(np.linalg.det(U @ Vt)) * s[2])


def test_support_function_test_rejects_points_outside_conv_so3():
    """The oracle below can fail: it rejects points just outside the hull."""
    rng = np.random.default_rng(1)
    R = random_rotation(rng, 1)[0]
    outside = [1.01 * R, R @ (np.eye(3) + 0.1 * hat(rng.normal(size=3))), -0.5 * np.eye(3)]
    for X in outside:
        assert not _in_conv_so3_by_support(X, rng)
    assert _in_conv_so3_by_support(0.5 * (R + exp_so3(rng.normal(size=3))), rng)


def _in_conv_so3_by_support(X: np.ndarray, rng: np.random.Generator, tol: float = 1e-6) -> bool:
    """Necessary test of ``X in conv(SO(3))`` by its support function: ``<C, X> <= max_R <C, R>``
    for random C, X's own rank-one SVD directions (a singular value above 1) and ``-I``."""
    U, _, Vt = np.linalg.svd(X)
    dirs = [np.outer(U[:, k], Vt[k]) for k in range(3)] + [-np.eye(3)]
    dirs += list(rng.normal(size=(300, 3, 3)))
    return all(np.sum(C * X) <= _procrustes_max(C) + tol for C in dirs)


@pytest.mark.parametrize("backend", ["fast", "cvxpy"])
def test_lifted_plan_lies_in_conv_so3(backend):
    """Every planned X is in conv(SO(3)) by the SVD support-function test (not the LMI the
    solver enforced); the reported so3_distance is the plan's."""
    sc = S.paper_rigid(1)
    c = ConvexMPC(horizon=3, backend=backend)
    c.reset(sc)
    _, _, info = c.step(State(0, sc.positions, sc.rotations))
    Z, X = c.lifted_plan()
    rng = np.random.default_rng(0)
    assert all(_in_conv_so3_by_support(Xi, rng) for Xi in X.reshape(-1, 3, 3))
    sv = np.linalg.svd(X, compute_uv=False)
    assert info["so3_distance"] == pytest.approx(np.abs(sv - 1).max(), abs=1e-12)


def test_bearing_models_agree_at_the_nominal():
    """Every model's residual is exact at the nominal: r - K vec(Rbar) = b* - b(nominal)."""
    sc = S.paper_rigid(3)
    P = sc.positions[None]
    R = sc.rotations[None]
    b = np.einsum(
        "eba,eb->ea",
        sc.rotations[sc.edges[:, 0]],
        relative_directions(sc.positions, sc.edges)[0],
    )
    for model in ("coupled", "joint", "split"):
        lin, J, K, r = bearing_model_data(model, P, R, sc.edges, sc.desired_bearings, sc.n)
        xbar = sc.rotations[sc.edges[:, 0]].reshape(-1, 9)
        res = r[0] - np.einsum("eab,eb->ea", K[0], xbar)
        np.testing.assert_allclose(res, sc.desired_bearings - b, atol=1e-12, err_msg=model)


def test_coupled_model_gradient_matches_finite_differences():
    """The coupled model's gradient in (dp, dtheta) at the nominal equals grad phi (eq. (7))."""
    sc = S.paper_rigid(4)
    p0, R0, e = sc.positions, sc.rotations, sc.edges
    lin, J, K, r = bearing_model_data("coupled", p0[None], R0[None], e, sc.desired_bearings, sc.n)
    lin, J, K, r = lin[0], J[0], K[0], r[0]

    def model(dp: np.ndarray, dth: np.ndarray) -> float:
        p = p0 + dp
        X = R0 @ exp_so3(dth)
        xv = X.reshape(sc.n, 9)
        res = (
            r
            - np.einsum("eab,eb->ea", J, p[e[:, 0]] - p[e[:, 1]])
            - np.einsum("eab,eb->ea", K, xv[e[:, 0]])
        )
        return float(np.sum(lin * xv) + 0.5 * np.sum(res**2))

    def phi(dp: np.ndarray, dth: np.ndarray) -> float:
        return float(bearing_error(p0 + dp, R0 @ exp_so3(dth), e, sc.desired_bearings))

    h = 1e-6
    rng = np.random.default_rng(1)
    for _ in range(4):
        dp = rng.normal(size=(sc.n, 3))
        dth = rng.normal(size=(sc.n, 3))
        z = np.zeros((sc.n, 3))
        dm = (model(h * dp, h * dth) - model(-h * dp, -h * dth)) / (2 * h)
        df = (phi(h * dp, h * dth) - phi(-h * dp, -h * dth)) / (2 * h)
        assert abs(dm - df) < 1e-6 * max(1.0, abs(df))
        assert model(z, z) == pytest.approx(phi(z, z) + float(np.sum(lin * R0.reshape(sc.n, 9))))


@pytest.mark.parametrize("model", ["coupled", "joint", "split"])
def test_bearing_model_residual_is_a_first_order_model_of_the_bearings(model):
    """Oracle: the exact bearings b(p0 + h dp, R0 exp(h dtheta)) (eq. (2)). The linear residual
    r - J (p_i - p_j) - K vec(X_i) matches b* - b to second order in h (error ratio 100 per
    decade) for the coupled and joint models, which is what checks the coupling matrix K; the
    split model's residual ignores the attitude (the alignment term handles it), so it is
    second order only in the positions."""
    sc = S.paper_rigid(4)
    p0, R0, e = sc.positions, sc.rotations, sc.edges
    lin, J, K, r = (
        x[0] for x in bearing_model_data(model, p0[None], R0[None], e, sc.desired_bearings, sc.n)
    )
    rng = np.random.default_rng(2)
    dp = rng.normal(size=(sc.n, 3))
    dth = rng.normal(size=(sc.n, 3)) * (0.0 if model == "split" else 1.0)
    errs = []
    for h in (1e-2, 1e-3, 1e-4):
        p, X = p0 + h * dp, R0 @ exp_so3(h * dth)
        res = (
            r
            - np.einsum("eab,eb->ea", J, p[e[:, 0]] - p[e[:, 1]])
            - np.einsum("eab,eb->ea", K, X.reshape(sc.n, 9)[e[:, 0]])
        )
        errs.append(np.abs(res - (sc.desired_bearings - bearings(p, X, e))).max())
    assert errs[0] / errs[1] > 90 and errs[1] / errs[2] > 90, errs
    assert errs[2] < 1e-6


def test_fixed_positions_give_lemma1_rank_one_and_zero_rounding_gap():
    """Positions held: the loop converges to Lemma 1's rotation with a rank-one lift."""
    sc = S.paper_rigid(3)
    c = ConvexMPC(horizon=1, fix_positions=True)
    tr = simulate(sc, c, steps=60)
    assert set(tr.status) == {"optimal"}
    assert np.abs(tr.v).max() < 1e-9
    last = tr.info[-10:]
    assert all(i["lift_rank_max"] == 1 for i in last)
    assert all(abs(i["rounding_gap"]) < 1e-5 for i in last)
    assert all(i["so3_distance"] < 1e-5 for i in last)
    g, _ = relative_directions(sc.positions, sc.edges)
    for i in range(sc.n):
        sel = sc.edges[:, 0] == i
        opt = maximize_alignment(alignment_cost(g[sel], sc.desired_bearings[sel]))
        assert opt.unique
        np.testing.assert_allclose(tr.rotations[-1][i], opt.rotation, atol=1e-6)


@pytest.mark.parametrize(
    "cls, budget",
    [
        (GreedyRelaxation, 300),
        (lambda: ConvexMPC(horizon=1), 300),
        (lambda: ConvexMPC(horizon=5), 150),
    ],
    ids=["greedy", "mpc H=1", "mpc H=5"],
)
def test_converges_on_paper_rigid(cls, budget):
    """The paper's law reaches 1e-6 in 254 steps (``benchmarks/results/2026-12-17-greedy-law.txt``),
    ConvexMPC(horizon=1) in about 130-210, H = 5 in about 50: each within its budget."""
    tr = simulate(S.paper_rigid(0), cls(), steps=budget, stop_tol=1e-7)
    assert set(tr.status) == {"optimal"}
    assert tr.steps_to(1e-6) is not None


def _hard_initial_states(count: int) -> list[S.Scenario]:
    """Random initial states around paper_rigid, a third with attitude errors near pi."""
    base = S.paper_rigid(0)
    rng = np.random.default_rng(42)
    out = []
    for k in range(count):
        pos = S.PAPER_DESIRED_POSITIONS + 0.5 * rng.normal(size=(7, 3))
        if k % 3 == 0:  # every body turned by nearly pi about a random axis
            axis = rng.normal(size=(7, 3))
            axis /= np.linalg.norm(axis, axis=1, keepdims=True)
            rot = exp_so3((np.pi - 1e-3) * axis)
        else:
            rot = random_rotation(rng, 7)
        out.append(dataclasses.replace(base, positions=pos, rotations=rot, name=f"hard-{k}"))
    return out


def test_feasible_from_hard_states_fast():
    """Feasible by construction: status optimal at every step from 6 hard states (short runs)."""
    for sc in _hard_initial_states(6):
        tr = simulate(sc, ConvexMPC(horizon=2), steps=25)
        assert set(tr.status) == {"optimal"}, (sc.name, set(tr.status))


def _assert_radii_kept(tr, c: ConvexMPC) -> None:
    """Every step keeps each guarded pair at least its radius (at the state the plan was made)
    apart, less the first stage's slack of the exact penalty."""
    hp = c.horizon_problem
    pairs = hp.pairs
    for k in range(tr.n_steps):
        r = hp.radii(tr.positions[k])
        d = np.linalg.norm(
            tr.positions[k + 1][pairs[:, 0]] - tr.positions[k + 1][pairs[:, 1]], axis=-1
        )
        slack = tr.info[k].get("separation_slack", 0.0)
        assert np.all(d >= (r - slack) * (1 - 1e-6)), (k, (d - r).min(), slack)


@pytest.mark.slow
def test_feasible_and_safe_from_20_random_states():
    """Full runs from 20 random states (a third near pi): always optimal, never too close."""
    for sc in _hard_initial_states(20):
        c = ConvexMPC(horizon=3)
        tr = simulate(sc, c, steps=300, stop_tol=1e-9)
        assert set(tr.status) == {"optimal"}, (sc.name, set(tr.status))
        _assert_radii_kept(tr, c)
        assert max(i["separation_slack"] for i in tr.info) < 1e-6, sc.name


def test_no_pair_comes_closer_than_its_radius():
    """Every pair keeps its radius of (H) at every step, with zero slack here: the price of the
    exact penalty exceeds the rows' multipliers on this run."""
    sc = S.paper_rigid(0)  # its unconstrained plan drove agents 1 and 2 to 0.007 apart
    c = ConvexMPC(horizon=10)
    tr = simulate(sc, c, steps=40)
    _assert_radii_kept(tr, c)
    assert max(i["separation_slack"] for i in tr.info) < 1e-7
    # the rows are active: some pair comes to its radius
    hp = c.horizon_problem
    closest = min(
        (_pair_distances(tr.positions[k + 1]) / hp.radii(tr.positions[k])).min()
        for k in range(tr.n_steps)
    )
    assert closest < 1 + 1e-3


def test_separation_slack_is_zero_only_while_the_price_exceeds_the_multipliers():
    """The exact penalty is exact only above the rows' multipliers. On the states of paper_rigid(0)
    (H = 10) where separation rows are active (a planned pair at its radius), the same step's
    program is solved again with the price scaled: at the default price and at 1/300 of it the
    slack is zero and the optimum is the one with a 100 times higher price (the hard rows); at
    1/30000 of it (below the multipliers) the rows give way, the slack is positive and the
    optimum lower."""
    import dataclasses as dc

    from trajopt.controllers.convex import CLARABEL_SETTINGS, SEPARATION_PENALTY, make_backend

    sc = S.paper_rigid(0)
    c = ConvexMPC(horizon=10)
    c.reset(sc)
    st = State(0, sc.positions, sc.rotations)
    active = []
    for k in range(6):
        v, w, info = c.step(st)
        d, spec, P = c.program.data, c.program.spec, c.plan.p
        pairs = spec.pairs
        gap = np.einsum("kqa,kqa->kq", d.gq, P[:, pairs[:, 0]] - P[:, pairs[:, 1]]) - d.dsafe
        if gap.min() < 1e-6 * d.dsafe.max():
            active.append(d)
        st = State(k + 1, *plant_step(st.positions, st.rotations, v, w, sc.step))
    assert len(active) >= 3
    for d in active:
        out = {}
        for scale in (100.0, 1.0, 1 / 30000):
            prog = make_backend(
                "fast", dc.replace(spec, separation_penalty=scale * SEPARATION_PENALTY)
            )
            prog.fill(d)
            att = prog.solve(CLARABEL_SETTINGS)
            assert att.status == "optimal"
            out[scale] = (att.objective, att.plan.sigma.max())
        hard = out[100.0][0]
        for scale in (1.0,):  # the default price; at 1/300 of it some states already pay slack
            assert out[scale][1] < 1e-7, (scale, out)
            # to Clarabel's accuracy: the optima end up to 1e-4 apart (relative gap 1e-7 on
            # the deviation objective); the priced-out optimum is 1.6e-3 to 3e-2 below (measured)
            assert out[scale][0] == pytest.approx(hard, abs=3e-4)
        assert out[1 / 30000][1] > 1e-3 and out[1 / 30000][0] < hard - 1e-3


def test_solver_failure_falls_back_to_shifted_plan(monkeypatch):
    sc = S.paper_rigid(0)
    c = ConvexMPC(horizon=3)
    c.reset(sc)
    st = State(0, sc.positions, sc.rotations)
    v0, w0, _ = c.step(st)
    plan_v = c._plan_v.copy()

    def broken(*args, **kwargs):
        raise cp.error.SolverError("injected")

    monkeypatch.setattr(c.program, "solve", broken)
    p1, R1 = plant_step(sc.positions, sc.rotations, v0, w0, sc.step)
    v1, w1, info = c.step(State(1, p1, R1))
    assert info["status"] == "solver_error"
    assert info["fallback"] == "shifted_plan"
    assert info["attempts"] == 4
    np.testing.assert_allclose(v1, plan_v[1])


def test_long_horizon_converges_faster_than_one_step():
    """On paper_rigid(1) (stated scenario), H = 5 reaches 1e-6 in fewer steps than H = 1.

    It does not spend less energy: measured 0.271 against 0.197 (W = 0.01 I weighs the bearing
    error 100 times more than the energy, so the longer horizon buys speed, 53 against 132 steps,
    with about 38% more energy; see the horizon study in comparison.pdf).
    """
    sc = S.paper_rigid(1)
    t1 = simulate(sc, ConvexMPC(horizon=1), steps=300, stop_tol=1e-7)
    t5 = simulate(sc, ConvexMPC(horizon=5), steps=300, stop_tol=1e-7)
    k1, k5 = t1.steps_to(1e-6), t5.steps_to(1e-6)
    assert k1 is not None and k5 is not None
    assert k5 < k1, (k5, k1)


def test_bad_options_raise():
    for kwargs in ({"horizon": 0}, {"horizon": -2}, {"terminal": "x"}, {"bearing_model": "q"}):
        with pytest.raises(InputError):
            ConvexMPC(**kwargs)
