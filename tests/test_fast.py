"""The direct Clarabel backend of ConvexMPC against the cvxpy reference, and the backend protocol.

Both backends solve one convex program per step. The checks, from strongest to weakest:

* the same program: the reference's solution, put into the fast backend's conic data, is
  feasible there and has the reference's objective value (and the converse through cvxpy's own
  expressions), to rounding; this does not depend on either solver's accuracy;
* the same optimal value, within 1e-6 relative when both first attempts succeed (1e-5 after a
  retry with the safer, regularised settings);
* the same inputs, within what the solvers' tolerances determine: the energy makes the objective
  ``mu``-strongly convex in the inputs (``mu = lambda_min(W1, W2)``), so a feasible point with
  objective ``f`` has inputs within ``sqrt(2 (f - f*) / mu)`` of the optimal ones, and
  ``f* >= `` the fast solve's dual objective. With ``W = 0.01 I`` and a duality gap of ~1e-8
  relative this bound is ~1e-2, and the first inputs measured agree to 4e-6 ... 3e-4 (the
  objective is flat: an input difference of 1e-4 changes it by ~5e-11).
"""

from __future__ import annotations

import dataclasses
from functools import cache

import cvxpy as cp
import numpy as np
import pytest
import scipy.sparse as sp

from trajopt import formation
from trajopt import scenario as S
from trajopt.controllers.convex import (
    CLARABEL_SETTINGS,
    RETRY_SETTINGS,
    ConvexMPC,
    GreedyRelaxation,
)
from trajopt.controllers.convex import mpc as convex_mpc
from trajopt.controllers.convex.clarabel_backend import _Pattern, lift_rows, svec_weights
from trajopt.controllers.convex.model import vee_of_rt
from trajopt.errors import InputError
from trajopt.lie import exp_so3, hat, random_rotation, vee
from trajopt.lift import lift_of
from trajopt.simulate import State, plant_step, simulate


# ------------------------------------------------------------------ building blocks
def test_svec_preserves_the_inner_product_and_lifts_like_lift_of():
    rng = np.random.default_rng(0)
    r, c, w = svec_weights()
    Z = rng.normal(size=(2, 4, 4))
    Z = Z + np.swapaxes(Z, 1, 2)
    s = Z[:, r, c] * w
    assert s[0] @ s[1] == pytest.approx(np.sum(Z[0] * Z[1]), rel=1e-12)
    G, c0 = lift_rows()
    X = rng.normal(size=(5, 3, 3))
    L = lift_of(X)  # independent: (I + A^dagger(X)) / 4 from trajopt.lift
    np.testing.assert_allclose(c0 + X.reshape(5, 9) @ G.T, L[:, r, c] * w, atol=1e-14)


def test_vee_of_rt_is_vee_of_the_skew_part():
    rng = np.random.default_rng(1)
    R = random_rotation(rng, 6)
    X = rng.normal(size=(6, 3, 3))
    M = np.swapaxes(R, 1, 2) @ X
    expect = vee(0.5 * (M - np.swapaxes(M, 1, 2)))
    np.testing.assert_allclose(np.einsum("nab,nb->na", vee_of_rt(R), X.reshape(6, 9)), expect)


def test_pattern_fill_matches_scipy_coo_assembly():
    """Fixed pattern + per-fill values (duplicates summed, lower half dropped) = scipy's COO."""
    rng = np.random.default_rng(2)
    shape = (7, 7)
    rows = [rng.integers(0, 7, size=12) for _ in range(3)]
    cols = [rng.integers(0, 7, size=12) for _ in range(3)]
    for upper in (False, True):
        pat = _Pattern(shape, upper=upper)
        pat.add(rows[0], cols[0], 0.5)  # constant piece
        pat.add(rows[1], cols[1])
        pat.add(rows[2], cols[2])
        pat.finalize()
        vals = [rng.normal(size=12) for _ in range(2)]
        got = pat.matrix(pat.fill(vals)).toarray()
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        v = np.concatenate([np.full(12, 0.5), *vals])
        if upper:
            keep = r <= c
            r, c, v = r[keep], c[keep], v[keep]
        np.testing.assert_allclose(got, sp.coo_matrix((v, (r, c)), shape=shape).toarray())


def test_bad_backend_raises():
    with pytest.raises(InputError, match="backend"):
        ConvexMPC(backend="osqp")


# ------------------------------------------------------------------ same program, same plan
def _states() -> list[tuple[str, S.Scenario, State]]:
    """Initial states of paper_rigid(0, 1) and random_rigid(5), a mid-run state, near-pi."""
    out = []
    for seed in (0, 1):
        sc = S.paper_rigid(seed)
        out.append((f"paper_rigid({seed})", sc, State(0, sc.positions, sc.rotations)))
    sc = S.paper_rigid(2)
    tr = simulate(sc, GreedyRelaxation(), steps=25)
    out.append(("paper_rigid(2) at step 25", sc, State(25, tr.positions[25], tr.rotations[25])))
    rng = np.random.default_rng(7)
    axis = rng.normal(size=(7, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    rot = exp_so3((np.pi - 1e-3) * axis)  # every body turned by nearly pi
    near = dataclasses.replace(S.paper_rigid(0), rotations=rot, name="near-pi")
    out.append(("near-pi", near, State(0, near.positions, rot)))
    sc = S.random_rigid(5, 3)
    out.append(("random_rigid(5)", sc, State(0, sc.positions, sc.rotations)))
    return out


@cache
def _cached_states() -> tuple[tuple[str, S.Scenario, State], ...]:
    return tuple(_states())


OPTIONS = {
    "coupled": {},
    "joint": {"bearing_model": "joint"},
    "split": {"bearing_model": "split"},
    "lqr": {"terminal": "lqr"},
    "agent": {"coupling": "agent"},
    "fixed": {"fix_positions": True},
    "second_order": {"attitude_model": "second_order"},
}


def _fast_solution_in_cvxpy(cf: ConvexMPC, cc: ConvexMPC) -> tuple[float, float]:
    """Objective and worst constraint violation of the fast solution in the cvxpy problem."""
    viol = cc.program.violations(cf.plan)
    return cc.program.objective(cf.plan), max(viol.values())


def _compare(cf: ConvexMPC, cc: ConvexMPC, st: State, what: str) -> dict:
    vf, wf, a = cf.step(st)
    vc, wc, b = cc.step(st)
    assert a["status"] == "optimal" and b["status"] == "optimal", (what, a, b)
    assert set(a) == set(b), what  # same info keys
    fa, fb = a["objective"], b["objective"]
    # 1e-6 relative when both first attempts succeeded. A retried step (RETRY_SETTINGS: static
    # regularisation 1e-7, then looser gaps up to 1e-6 absolute) agrees less well: measured on
    # paper_rigid(1), H = 3, a retried fast solve 1.1e-6 above a point the reference found that
    # is feasible in the fast program to 5e-11 (2.9e-6 relative; Clarabel's dual bound there was
    # not a bound): 1e-5 relative for retried steps.
    gap_abs = max(_gap_tol(a["attempts"], "tol_gap_abs"), _gap_tol(b["attempts"], "tol_gap_abs"))
    rel = 1e-6 if a["attempts"] == b["attempts"] == 1 else 1e-5
    allowed = max(rel * abs(fb), 2 * gap_abs)
    assert abs(fa - fb) <= allowed, (what, fa, fb)
    pf = cf.program
    # the reference's point in the fast program: feasible, same objective (solver-independent)
    xc = pf.assemble(cc.plan)
    viol = pf.violations(cc.plan)
    # 10 x the feasibility tolerance of the attempt that produced the point (1e-8, or 1e-7 after
    # the last retry), relative like Clarabel's: to max(1, |b|, |A x|) (infinity norms)
    scale = max(1.0, np.abs(pf.b).max(), np.abs(pf.A_matrix() @ xc).max())
    assert max(viol.values()) < 10 * _gap_tol(b["attempts"], "tol_feas") * scale, (what, viol)
    assert pf.objective(cc.plan) == pytest.approx(fb, rel=1e-10, abs=1e-10), what
    # and the fast point in the cvxpy program
    value, cviol = _fast_solution_in_cvxpy(cf, cc)
    assert value == pytest.approx(fa, rel=1e-10, abs=1e-10), what
    assert cviol < 10 * _gap_tol(a["attempts"], "tol_feas"), (what, cviol)
    # inputs: strong convexity in (v, omega) bounds their distance by the suboptimalities
    s = cf.scenario
    mu = min(np.linalg.eigvalsh(s.W1)[0], np.linalg.eigvalsh(s.W2)[0])
    # f* is within the stopping tolerance (relative gap 1e-8, or a retry's looser one) of each
    # primal value; a factor 10 covers the primal/dual residuals (measured: the two backends'
    # optimal values differ by up to 2e-8 relative at tolerance 1e-8)
    tol = 10 * max(_gap_tol(a["attempts"]), _gap_tol(b["attempts"])) * max(1.0, abs(fb))
    lower = min(fa, fb) - tol
    bound = sum(np.sqrt(2 * max(f - lower, 0.0) / mu) for f in (fa, fb))
    uf = np.concatenate([cf.plan.v.ravel(), cf.plan.omega.ravel()])
    uc = np.concatenate([cc.plan.v.ravel(), cc.plan.omega.ravel()])
    assert np.linalg.norm(uf - uc) <= bound, (what, np.linalg.norm(uf - uc), bound)
    return {
        "du": max(np.abs(vf - vc).max(), np.abs(wf - wc).max()),
        "rel": abs(fa - fb) / abs(fb),
        "within": abs(fa - fb) / allowed,
    }


def _gap_tol(attempts: int, key: str = "tol_gap_rel") -> float:
    """Clarabel's tolerance ``key`` of attempt ``attempts`` (1 = base settings)."""
    opts = {"tol_gap_rel": 1e-8, "tol_gap_abs": 1e-8, "tol_feas": 1e-8, **CLARABEL_SETTINGS}
    if attempts > 1:
        opts.update(RETRY_SETTINGS[attempts - 2])
    return float(opts[key])


def _run_grid(horizons: tuple[int, ...], options: dict[str, dict]) -> list[dict]:
    out = []
    for H in horizons:
        for oname, opts in options.items():
            pair: dict[str, ConvexMPC] = {}
            for name, sc, st in _cached_states():
                for be in ("fast", "cvxpy"):
                    if be not in pair or pair[be].scenario.edges.shape != sc.edges.shape:
                        pair[be] = ConvexMPC(horizon=H, backend=be, **opts)
                    pair[be].reset(sc)
                cf, cc = pair["fast"], pair["cvxpy"]
                what = f"H={H} {oname} {name}"
                out.append(_compare(cf, cc, st, what))
                # a second step: a shifted, non-trivial nominal, the same for both
                p1, R1 = plant_step(st.positions, st.rotations, *_first(cc), sc.step)
                cf._plan_v, cf._plan_w = cc._plan_v.copy(), cc._plan_w.copy()
                out.append(_compare(cf, cc, State(1, p1, R1), what + " step 2"))
    return out


def _first(c: ConvexMPC) -> tuple[np.ndarray, np.ndarray]:
    return c._plan_v[0], c._plan_w[0]


def test_same_program_and_plan_h1_every_option():
    """H = 1: every bearing model, LQR terminal, agent coupling, fixed positions, the
    second-order attitude rows."""
    res = _run_grid((1,), OPTIONS)
    assert max(r["within"] for r in res) <= 1.0


def test_same_program_and_plan_h3():
    res = _run_grid((3,), {k: OPTIONS[k] for k in ("coupled", "lqr", "agent", "second_order")})
    assert max(r["within"] for r in res) <= 1.0


@pytest.mark.slow
def test_same_program_and_plan_h3_h10_every_option():
    """H in {3, 10} with every option set (about 3 minutes)."""
    res = _run_grid((3, 10), OPTIONS)
    assert max(r["within"] for r in res) <= 1.0


def test_closed_loop_trajectories_agree():
    """20 closed-loop steps on paper_rigid(0): the two backends' trajectories stay together.

    The inputs of each step agree to the solvers' accuracy, which the energy bounds by
    ``sqrt(2 gap / mu)`` (gap 1e-6 absolute, ``mu = 0.01``: 1.4e-2; measured up to 1.3e-3 in a
    flat direction), so the states can differ by eps times that, summed over the steps: measured
    2.3e-4 (positions) and 2.6e-4 (rotations) at H = 3, bearing errors 5e-5 relative.
    """
    sc = S.paper_rigid(0)
    tf = simulate(sc, ConvexMPC(horizon=3, backend="fast"), steps=20)
    tc = simulate(sc, ConvexMPC(horizon=3, backend="cvxpy"), steps=20)
    assert set(tf.status) == set(tc.status) == {"optimal"}
    np.testing.assert_allclose(tf.positions, tc.positions, atol=1e-3)
    np.testing.assert_allclose(tf.rotations, tc.rotations, atol=1e-3)
    np.testing.assert_allclose(tf.bearing_error, tc.bearing_error, rtol=5e-4)


# ------------------------------------------------------------------ solver handling
class _RecordingSolver:
    """Stands in for clarabel.DefaultSolver; logs ``(max_iter, static_regularization_constant)``
    of every solve."""

    log: list[tuple[int, float]] = []
    real: type | None = None

    def __init__(self, *args):
        self._s = _RecordingSolver.real(*args)

    def __getattr__(self, key):
        return getattr(self._s, key)

    def solve(self):
        st = self._s.get_settings()
        _RecordingSolver.log.append((int(st.max_iter), float(st.static_regularization_constant)))
        return self._s.solve()


@pytest.mark.parametrize("backend", ["fast", "cvxpy"])
def test_every_step_starts_from_the_base_settings(backend, monkeypatch):
    """max_iter=1 fails and the first retry (max_iter=400, static regularisation 1e-7) follows;
    the next step starts again from the base settings: no retry setting leaks into later steps
    (cvxpy's cached Clarabel settings did leak before the reference passed warm_start=False)."""
    import clarabel

    _RecordingSolver.log = []
    _RecordingSolver.real = clarabel.DefaultSolver
    monkeypatch.setattr(clarabel, "DefaultSolver", _RecordingSolver)
    sc = S.paper_rigid(0)
    c = ConvexMPC(horizon=2, backend=backend, solver_options={"max_iter": 1})
    tr = simulate(sc, c, steps=3)
    attempts = [i["attempts"] for i in tr.info]
    assert all(a >= 2 for a in attempts)
    assert len(_RecordingSolver.log) == sum(attempts)
    first = np.cumsum([0] + attempts[:-1])
    assert [_RecordingSolver.log[k] for k in first] == [(1, 1e-8)] * 3
    assert [_RecordingSolver.log[k + 1] for k in first] == [(400, 1e-7)] * 3


def test_fast_failure_reports_status_and_falls_back():
    """A real solver failure on every attempt: status is Clarabel's word mapped like cvxpy's,
    and the step falls back to the shifted plan (the reference's documented behaviour)."""
    sc = S.paper_rigid(0)
    c = ConvexMPC(horizon=2, solver_options={"max_iter": 1})
    c.reset(sc)
    st = State(0, sc.positions, sc.rotations)
    c.step(st)
    plan = c._plan_v.copy()
    old = convex_mpc.RETRY_SETTINGS
    try:
        convex_mpc.RETRY_SETTINGS = ({"max_iter": 1},) * 3
        v, w, info = c.step(st)
    finally:
        convex_mpc.RETRY_SETTINGS = old
    assert info["status"] == "user_limit" and info["attempts"] == 4
    assert info["fallback"] == "shifted_plan"
    np.testing.assert_allclose(v, plan[1])


def test_greedy_backends_agree_and_rank_one_with_fixed_positions():
    sc = S.paper_rigid(3)
    st = State(0, sc.positions, sc.rotations)
    g = {be: GreedyRelaxation(backend=be) for be in ("fast", "cvxpy")}
    out = {}
    for be, c in g.items():
        c.reset(sc)
        out[be] = c.step(st)
    assert out["fast"][2]["objective"] == pytest.approx(out["cvxpy"][2]["objective"], rel=1e-6)
    # positions held, one stage: Lemma 1, the lift is rank one and rounding costs nothing
    c = ConvexMPC(horizon=1, fix_positions=True)
    tr = simulate(sc, c, steps=40)
    assert tr.info[-1]["lift_rank_max"] == 1 and abs(tr.info[-1]["rounding_gap"]) < 1e-5
    assert hat is not None and cp is not None  # imported for the helpers above


# ------------------------------------------------------------------ benchmark pieces (no timing)
def test_sparse_rigidity_agrees_with_the_dense_test():
    from trajopt.formation import rigidity_report

    for sc in (S.paper(0), S.paper_rigid(0), S.sparse_rigid(25, 1)[0]):
        p, R = sc.target_configuration()
        sparse = formation.sparse_rigidity(p, R, sc.edges)
        assert sparse["rigid"] == rigidity_report(p, R, sc.edges).rigid, sc.name


def test_sparse_rigid_scenario_measures_about_six_bearings():

    sc, graph = S.sparse_rigid(60, 2)
    counts = np.bincount(sc.edges[:, 0], minlength=60)
    assert graph["rigid"] and counts.min() >= 5
    assert 5.5 <= graph["measured_per_agent"] == sc.m / 60 <= 7.0
    pairs = {tuple(e) for e in sc.edges.tolist()}
    assert all((j, i) in pairs for i, j in pairs)  # symmetric: measured back


def test_scaling_fit_and_budget_skip(monkeypatch):
    from trajopt import bench

    def fake_case(n, horizon, steps=3, seed=0):
        t = 2e-3 * (n * horizon) ** 1.3
        return {"agents": n, "horizon": horizon, "median_s": t, "peak_memory_mb": 1.0,
                "statuses": ["optimal"]}  # fmt: skip

    monkeypatch.setattr(bench, "scaling_case", fake_case)
    rows, fit = bench.bench_scaling((10, 100, 1000), (5, 10), steps=2, budget_s=30.0)
    assert fit["exponent"] == pytest.approx(1.3, abs=1e-9)
    skipped = [r for r in rows if r.get("skipped")]
    # 2 steps of 2e-3 (N H)^1.3 s: 12.9 s at N H = 500 (run), 31.7 s at 1000 (over budget)
    assert {(r["agents"], r["horizon"]) for r in skipped} == {(100, 10), (1000, 5), (1000, 10)}
    assert all(r["predicted_s"] * 2 > 30.0 and "not run" in r["reason"] for r in skipped)
    assert [r["agents"] * r["horizon"] for r in rows] == sorted(r["agents"] * r["horizon"]
                                                               for r in rows)  # fmt: skip


def test_separate_n_and_h_exponents_are_recovered():
    from trajopt import bench

    rows = [
        {"agents": n, "horizon": h, "w": 2.0 * n**1.5 * h**2.5}
        for n in (7, 30, 100)
        for h in (5, 10)
    ]
    fit = bench.fit_exponents_nh(rows, key="w")
    assert fit["agents_exponent"] == pytest.approx(1.5, abs=1e-9)
    assert fit["horizon_exponent"] == pytest.approx(2.5, abs=1e-9)
    assert fit["points"] == 6 and fit["rms_log_residual"] < 1e-9
    assert bench.fit_exponents_nh([r for r in rows if r["horizon"] == 5], key="w") is None
    assert bench.fit_exponents_nh(rows[:3], key="w") is None


def test_large_programs_use_faer_and_it_gives_the_same_solution():
    """The KKT solver is chosen by size (faer on one thread from N H = 600 with H >= 10, measured
    1.4-1.9x faster there, slower below); both factorisations solve the same program: on the same
    step data (lockstep nominal) the optima agree to 1e-6 relative and the first inputs to 1e-3
    (the program is only weakly convex in the inputs, W = 0.01 I: a 1e-7 relative objective
    difference allows input differences of order 1e-4; measured 2.3e-6)."""
    from trajopt.controllers.convex import FAER_MIN_NH, linear_solver_settings

    assert linear_solver_settings(7, 10) == {}
    assert linear_solver_settings(60, 10) == {"direct_solve_method": "faer", "max_threads": 1}
    assert linear_solver_settings(FAER_MIN_NH, 5) == {}  # short horizons stay on QDLDL
    sc = S.paper_rigid(1)
    st = State(0, sc.positions, sc.rotations)
    q = ConvexMPC(horizon=3)
    f = ConvexMPC(horizon=3, solver_options={"direct_solve_method": "faer", "max_threads": 1})
    for c in (q, f):
        c.reset(sc)
    pv = pw = np.zeros(0)
    for k in range(3):
        vq, wq, iq = q.step(st)
        f._plan_v, f._plan_w = (None, None) if k == 0 else (pv.copy(), pw.copy())
        vf, wf, i_f = f.step(st)
        pv, pw = q._plan_v, q._plan_w
        assert (iq["linear_solver"], i_f["linear_solver"]) == ("qdldl", "faer")
        assert iq["status"] == i_f["status"] == "optimal"
        assert abs(iq["objective"] - i_f["objective"]) <= 1e-6 * abs(iq["objective"])
        assert max(np.abs(vq - vf).max(), np.abs(wq - wf).max()) < 1e-3
        st = State(k + 1, *plant_step(st.positions, st.rotations, vq, wq, sc.step))


# ------------------------------------------------------------------ KKT factorisation cost
def _ldl_operation_count(K: np.ndarray, perm: np.ndarray) -> tuple[int, list[int]]:
    """Independent oracle: a plain right-looking LDL^T elimination of ``K[perm][:, perm]`` on
    its sparsity structure (exact zeros never occur with random values), counting every
    multiplication and division; returns the count and the column counts of L."""
    A = K[np.ix_(perm, perm)].astype(float).copy()
    n = len(A)
    ops, counts = 0, []
    for j in range(n):
        rows = [i for i in range(j + 1, n) if A[i, j] != 0.0]
        counts.append(len(rows))
        d = A[j, j]
        col = {i: A[i, j] / d for i in rows}  # l_ij: one division each
        ops += len(rows)
        for a_ in range(len(rows)):  # the symmetric update of the lower triangle
            for b_ in range(a_ + 1):
                r, c = rows[a_], rows[b_]
                A[r, c] -= col[r] * A[c, j]  # one multiplication each
                A[c, r] = A[r, c]
                ops += 1
    return ops, counts


def test_factor_statistics_counts_fill_and_work_of_known_patterns():
    """Oracles: a tridiagonal matrix factorises without fill (``c_j = 1``), a dense one fills
    completely (``c_j = n - 1 - j``), and on random sparse quasi-definite matrices the column
    counts and the multiply-adds equal those of an independent elimination (above) in qdldl's
    own ordering."""
    import qdldl

    from trajopt import bench

    n = 40
    T = sp.diags([-np.ones(n - 1), 4.0 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1], format="csc")
    st = bench.factor_statistics(T, repeats=1)
    assert st["dim"] == n and st["nnz_L"] == n - 1 and st["multiply_adds"] == 2.0 * (n - 1)
    assert st["refactor_s"] > 0
    rng = np.random.default_rng(0)
    M = rng.normal(size=(n, n))
    st = bench.factor_statistics(sp.csc_matrix(M @ M.T + n * np.eye(n)), repeats=0)
    assert st["nnz_L"] == n * (n - 1) // 2 and st["largest_column_of_L"] == n - 1
    assert st["refactor_s"] is None
    for seed in range(4):
        rng = np.random.default_rng(seed)
        m = 30
        S = sp.random(m, m, density=0.08, random_state=seed, format="csr")
        S = S + S.T
        K = S + sp.diags(np.abs(S).sum(axis=1).A.ravel() + 1.0)
        K = K.tolil()
        K[m // 2 :, m // 2 :] = -K[m // 2 :, m // 2 :]  # quasi-definite, like a KKT matrix
        K = sp.csc_matrix(K)
        st = bench.factor_statistics(K, repeats=0)
        perm = qdldl.Solver(sp.triu(K, format="csc")).factors()[2]
        ops, counts = _ldl_operation_count(K.toarray(), perm)
        assert st["nnz_L"] == sum(counts) and st["multiply_adds"] == ops, seed


def test_kkt_matrix_has_clarabels_pattern_and_is_quasi_definite():
    """The KKT pattern the benchmark counts: P (symmetrised, with its diagonal)
    and A of the program where they are, a dense 10 x 10 block per PSD cone and a diagonal for
    the other rows; quasi-definite, so an LDL^T factorisation exists in every ordering (checked:
    exactly nx positive and m negative pivots, and the factors reproduce the matrix)."""
    import qdldl

    sc = S.paper_rigid(0)
    c = ConvexMPC(horizon=3)
    c.reset(sc)
    c.step(State(0, sc.positions, sc.rotations))
    prog = c.program
    K = prog.kkt_matrix().toarray()
    nx, m = prog.P_matrix().shape[0], prog.A_matrix().shape[0]
    assert K.shape == (nx + m, nx + m)
    np.testing.assert_array_equal(K, K.T)
    Pu = prog._P.matrix(np.ones(prog._P.nnz)).toarray() != 0
    top = (Pu | Pu.T) | np.eye(nx, dtype=bool)
    np.testing.assert_array_equal(K[:nx, :nx] != 0, top)
    np.testing.assert_array_equal(
        K[nx:, :nx] != 0, prog._A.matrix(np.ones(prog._A.nnz)).toarray() != 0
    )
    n_psd = sum(type(k).__name__ == "PSDTriangleConeT" for k in prog.cones)
    assert n_psd == 3 * sc.n
    first = m - 10 * n_psd
    assert first == sum(k.dim for k in prog.cones if type(k).__name__ != "PSDTriangleConeT")
    # Clarabel's own count of its KKT matrix (kkt_assembly: triu(P), missing diagonal, A,
    # one diagonal entry per zero / nonnegative row, a 10 x 10 triangle per PSD cone)
    P = prog._P.matrix(np.ones(prog._P.nnz))
    nnz_kkt = P.nnz + nx - np.count_nonzero(P.diagonal()) + prog._A.nnz + first + 55 * n_psd
    assert sp.triu(sp.csc_matrix(K)).nnz == nnz_kkt
    low = np.zeros((m, m), dtype=bool)
    low[np.arange(first), np.arange(first)] = True
    for b in range(n_psd):
        low[first + 10 * b : first + 10 * b + 10, first + 10 * b : first + 10 * b + 10] = True
    np.testing.assert_array_equal(K[nx:, nx:] != 0, low)
    assert np.linalg.eigvalsh(K[:nx, :nx]).min() > 0 > np.linalg.eigvalsh(K[nx:, nx:]).max()
    F = qdldl.Solver(sp.triu(sp.csc_matrix(K), format="csc"))
    L, D, perm = F.factors()
    L = L.toarray() + np.eye(nx + m)
    assert (D > 0).sum() == nx and (D < 0).sum() == m
    np.testing.assert_allclose(L @ np.diag(D) @ L.T, K[np.ix_(perm, perm)], atol=1e-9)


def test_case_work_counts_the_cases_program_without_solving(capsys, monkeypatch):
    """``benchmarks/kkt_work.py`` (the count for cases too large to run): the same numbers as
    counting the controller's own program, and the script prints them."""
    import importlib.util
    from pathlib import Path

    from trajopt import bench

    w = bench.case_work(6, 2, seed=1, iterations=10)
    sc, _ = S.sparse_rigid(6, 1)
    c = ConvexMPC(horizon=2)
    c.reset(sc)
    ref = bench.factor_statistics(c.program.kkt_matrix(), repeats=0)
    assert (w["dim"], w["nnz_L"], w["multiply_adds"]) == (
        ref["dim"],
        ref["nnz_L"],
        ref["multiply_adds"],
    )
    assert w["step_factor_at_peak_s"] == pytest.approx(11 * w["factor_at_peak_s"])
    for key in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        monkeypatch.setenv(key, "1")  # the script sets them; restored after the test
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "kkt_work.py"
    spec = importlib.util.spec_from_file_location("kkt_work", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["6", "2", "--seed", "1"]) == 0
    out = capsys.readouterr().out
    assert f"KKT order {ref['dim']}, nnz(L) {ref['nnz_L']}" in out
