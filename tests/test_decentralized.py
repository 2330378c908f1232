"""DecentralizedMPC: each agent's program is the centralized step program restricted to it, the
coordination rounds descend on the centralized program and approach its optimum, an agent hears
only its neighbours, a failed agent falls back to its shifted plan, and the closed loop meets the
contract of issue 14 (bearing error 1e-6 within 2x the centralized steps, no pair closer than
0.95 of the safety distance).

The oracle throughout is ConvexMPC's own Clarabel backend (:class:`ClarabelBackend`) holding the
centralized step program of the same nominal, guarded pairs and trust radii.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import pdist

from trajopt import scenario as S
from trajopt.controllers import DecentralizedMPC, make_controller
from trajopt.controllers.convex import ConvexMPC, Plan, ProgramSpec
from trajopt.controllers.convex.clarabel_backend import ClarabelBackend
from trajopt.controllers.convex.model import cos_floor, step_data
from trajopt.controllers.convex.mpc import CLARABEL_SETTINGS
from trajopt.controllers.decentralized import (
    colour_classes,
    partition_agents,
    register_agent_solver,
    unregister_agent_solver,
)
from trajopt.controllers.decentralized.program import (
    NU0,
    least_slacks,
    stage_objective,
    stage_violations,
    to_stage,
)
from trajopt.controllers.decentralized.solvers import ClarabelAgents
from trajopt.errors import InputError
from trajopt.simulate import State, simulate

TIGHT = {**CLARABEL_SETTINGS, "tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}


# --------------------------------------------------------------------------- helpers
def _controller_at(sc, k: int, **kw) -> tuple[DecentralizedMPC, State]:
    """A controller that has run ``k`` closed-loop steps, and the state it is now at."""
    tr = simulate(sc, DecentralizedMPC(**kw), steps=k)
    c = DecentralizedMPC(**kw)
    c.reset(sc)
    for j in range(k):
        c.step(State(j, tr.positions[j], tr.rotations[j]))
    return c, State(k, tr.positions[k], tr.rotations[k])


def _central(sc, c: DecentralizedMPC, state: State) -> ClarabelBackend:
    """ConvexMPC's Clarabel backend holding the centralized program of ``c``'s current step:
    same nominal, pairs, separation radii and per-agent trust radii."""
    ls = c.last_step
    H = c.horizon
    spec = ProgramSpec(
        n=sc.n, edges=sc.edges, pairs=ls["pairs"], horizon=H, eps=sc.step, W1=sc.W1, W2=sc.W2,
        v_max=sc.v_max, omega_max=sc.omega_max, cos_floor=cos_floor(sc.step, sc.omega_max),
        bearing_model=c.bearing_model, alignment_margin=c.alignment_margin,
    )  # fmt: skip
    vbar = c.groups[0].nominal()["vbar"]
    be = ClarabelBackend(spec)
    radii = _pair_radii(c, state.positions, ls["pairs"])
    d = step_data(spec, sc.desired_bearings, state.positions, ls["P"], ls["R"], vbar, 1.0, radii)
    be.fill(d)
    # the backend takes one trust radius per stage; the agents have one per agent and stage
    rho = ls["rho"][None, :, None] * (1.0 + c.trust_growth * np.arange(H))[:, None, None]
    be.b[be.rows["trust"][0].ravel()] = (rho + d.pbar).ravel()
    be.b[be.rows["trust"][1].ravel()] = (rho - d.pbar).ravel()
    be._deviations(d)  # the solver works in deviations from the nominal: refresh them
    return be


def _pair_radii(c: DecentralizedMPC, positions: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """``r_ij = min(r(x), |p_i - p_j|)`` of (H)'s rule, from :class:`HorizonProblem`'s ``r(x)``."""
    pairs = np.asarray(pairs).reshape(-1, 2)
    d = np.linalg.norm(positions[pairs[:, 0]] - positions[pairs[:, 1]], axis=-1)
    return np.minimum(c.horizon_problem.radius(positions), d)


def _plan(it: dict) -> Plan:
    return Plan(v=it["v"], omega=it["omega"], p=it["p"], X=it["X"])


# --------------------------------------------------------------------------- the program
@pytest.fixture
def step7():
    """paper_rigid(0) after 3 steps at H = 3 (a non-trivial nominal), one group, the step's
    programs built, and the centralized program of the same step."""
    sc = S.paper_rigid(0)
    c, st = _controller_at(
        sc, 3, horizon=3, sweeps=1, coordination="jacobi", lazy_pairs=False, solver="clarabel"
    )
    c.begin(st)
    return sc, c, st, _central(sc, c, st)


def test_agent_objective_is_the_centralized_objective_restricted(step7):
    """Moving one agent's block changes its program's objective exactly as it changes the
    centralized objective (the other agents held): random moves of every block of every agent."""
    sc, c, st, be = step7
    g = c.groups[0]
    prog = g.program()
    base = c.iterate()
    F0 = be.objective(_plan(base))
    Rb = np.swapaxes(g.nominal()["R"], 0, 1)
    rng = np.random.default_rng(1)

    def agent_value(i: int, it: dict) -> float:
        x, u = to_stage(
            Rb[i : i + 1], it["X"][:, i][None], it["v"][:, i][None], it["omega"][:, i][None],
            it["p"][:, i][None], np.zeros((1, c.horizon, prog.capacity)),
        )  # fmt: skip
        x[:, 0, 9:] = st.positions[i]
        one = type(prog)(**{k: getattr(prog, k)[i : i + 1] for k in prog.__dataclass_fields__})
        return float(stage_objective(one, x, least_slacks(one, x, u))[0])

    for i in range(sc.n):
        f0 = agent_value(i, base)
        for key in ("X", "v", "omega", "p"):
            moved = {k: a.copy() for k, a in base.items()}
            moved[key][:, i] += 0.05 * rng.normal(size=moved[key][:, i].shape)
            dF = be.objective(_plan(moved)) - F0
            df = agent_value(i, moved) - f0
            assert abs(dF - df) <= 1e-9 * (1 + abs(dF)), (i, key, dF, df)


def test_centralized_optimum_is_a_fixed_point_of_every_agent_program(step7):
    """With its neighbours held at the centralized optimum, each agent's optimum has the
    centralized optimum's value (its block is a best response) and is feasible for the
    centralized program; the centralized block is feasible for the agent's program."""
    sc, c, st, be = step7
    att = be.solve(TIGHT)
    assert att.status in ("optimal", "optimal_inaccurate")  # 1e-10 asked; checked below
    star = {"X": att.plan.X, "v": att.plan.v, "omega": att.plan.omega, "p": att.plan.p}
    g = c.groups[0]
    prog = g.program()
    g._hold(star["p"], star["X"])
    sol = ClarabelAgents().solve(prog, g.owned, np.arange(sc.n), TIGHT)
    assert sol.status == ["optimal"] * sc.n
    Rb = g._Rb
    sw = np.swapaxes
    xs, us = to_stage(
        Rb, sw(star["X"], 0, 1), sw(star["v"], 0, 1), sw(star["omega"], 0, 1),
        sw(star["p"], 0, 1), np.zeros((sc.n, c.horizon, prog.capacity)),
    )  # fmt: skip
    xs[:, 0, 9:] = st.positions
    us = least_slacks(prog, xs, us)
    viol = stage_violations(prog, xs, us)
    assert max(float(v.max()) for v in viol.values()) < 1e-7, viol
    f_star = stage_objective(prog, xs, us)
    f_agent = stage_objective(prog, sol.x, least_slacks(prog, sol.x, sol.u))
    np.testing.assert_array_less(f_agent, f_star + 1e-7)
    np.testing.assert_allclose(f_agent, f_star, atol=1e-6 * (1 + abs(att.objective)))
    # the agents' answers, each put into the centralized optimum, are centrally feasible
    from trajopt.controllers.decentralized.program import from_stage

    X, v, w, p = from_stage(Rb, sol.x, sol.u)
    for i in range(sc.n):
        moved = {k: a.copy() for k, a in star.items()}
        moved["X"][:, i], moved["v"][:, i], moved["omega"][:, i] = X[i], v[i], w[i]
        moved["p"][:, i] = p[i]
        viol = be.violations(_plan(moved))
        assert max(viol.values()) < 1e-7, (i, viol)


def test_jacobi_rounds_descend_on_the_centralized_program(step7):
    """Damped Jacobi (gamma = 1/2): the centralized objective never increases from round to
    round (section 14's convexity argument; 1e-7 allows for the solver's tolerance), every
    iterate is feasible for the centralized program, and the gap to its optimum shrinks."""
    sc, c, st, be = step7
    Fstar = be.solve(TIGHT).objective
    c.begin(st)
    values = [be.objective(_plan(c.iterate()))]
    for _ in range(12):
        c.run_round(None)
        it = c.iterate()
        values.append(be.objective(_plan(it)))
        viol = be.violations(_plan(it))
        assert max(viol.values()) < 1e-7, viol
    assert np.all(np.diff(values) <= 1e-7), np.diff(values)
    gaps = np.array(values) - Fstar
    assert gaps[-1] < 0.05 * gaps[0], gaps
    c.end()


@pytest.mark.parametrize("coordination", ["jacobi", "gauss-seidel"])
def test_rounds_approach_the_centralized_plan(coordination):
    """As the sweeps grow the team plan approaches the centralized optimum of the same step.
    Reached on paper_rigid(0) after 3 steps, H = 3, agents and reference solved to 1e-10,
    separation radius 0 (the rows only keep pairs from swapping sides, none binds), alignment
    margin 0.05: after 32 sweeps the objective gap fell from 2.1 to 1.4e-7 (Jacobi) and from
    3.0e-2 to 1.1e-6 (Gauss-Seidel), the first inputs to within 1.7e-3 / 2.0e-3 of the
    centralized ones (with trust growth 1: 3.6e-6 / 3.1e-5 and 5.2e-3 / 1.5e-2). With a binding
    separation row the sweeps can stall short of it (``docs/formulation.md`` 14.4)."""
    sc = S.paper_rigid(0)
    tight = {k: TIGHT[k] for k in ("tol_gap_abs", "tol_gap_rel", "tol_feas")}
    kw = dict(horizon=3, sweeps=1, coordination=coordination, safety=0.0, solver_options=tight)
    c, st = _controller_at(sc, 3, **kw)
    rounds = c.begin(st)
    be = _central(sc, c, st)
    att = be.solve(TIGHT)
    gaps, du = [], []
    for sweep in range(32):
        for sel in rounds:
            c.run_round(sel)
        if sweep in (0, 7, 31):
            it = c.iterate()
            gaps.append(be.objective(_plan(it)) - att.objective)
            du.append(max(np.abs(it["v"][0] - att.plan.v[0]).max(),
                          np.abs(it["omega"][0] - att.plan.omega[0]).max()))  # fmt: skip
    c.end()
    assert gaps[-1] < 1e-5 and du[-1] < 5e-3, (gaps, du)
    assert gaps[-1] < 1e-4 * gaps[0] and du[-1] < 0.1 * du[0], (gaps, du)
    assert gaps[2] < gaps[1] < gaps[0], gaps


# --------------------------------------------------------------------------- locality
def _hops(n: int, pairs: np.ndarray) -> np.ndarray:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import shortest_path

    pairs = np.asarray(pairs).reshape(-1, 2)
    A = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)).tocsr()
    return shortest_path(A, directed=False, unweighted=True)


def _spread(n: int):
    """sparse_rigid(n, 0) started near its target (0.2 noise): near agents are graph neighbours,
    so the coupling graph has agents many hops apart."""
    sc, _ = S.sparse_rigid(n, seed=0)
    noise = 0.2 * np.random.default_rng(0).normal(size=(n, 3))
    return S.from_configuration(
        sc.edges, sc.desired_positions, sc.desired_positions + noise, sc.rotations,
        sc.desired_rotations, warn_rigidity=False, name=f"spread-{n}",
    )  # fmt: skip


@pytest.mark.parametrize(
    "sweeps, make",
    [(1, lambda: S.sparse_rigid(30, seed=0)[0]), (2, lambda: _spread(60))],
    ids=["1-sweep-random-start", "2-sweeps-near-start"],
)
def test_an_agent_hears_only_its_neighbours(sweeps, make):
    """Jacobi with ``sweeps`` rounds: perturbing the state of an agent more than ``sweeps + 1``
    hops away in the coupling graph
    (measured edges and guarded pairs, before and after the perturbation) leaves agent i's next
    input and plan bitwise unchanged; perturbing one of its neighbours changes them. (Each round
    reaches one hop further; the extra hop is a neighbour's trust radius, which it takes from
    its own measured edges.) The separation radius r(x) is one team-wide number, through the
    team's RMS radius when the shape cap of (H)'s rule binds; here it does not (r = the transit
    radius, fixed before the run), which the test checks first."""
    sc = make()
    kw = dict(horizon=2, sweeps=sweeps, coordination="jacobi")
    base, st = _controller_at(sc, 1, **kw)
    v0, w0, _ = base.step(st)
    assert base.last_step["r"] == base.horizon_problem.r_transit > 0
    plan0 = base.plan
    coupling = np.concatenate([np.asarray(sc.edges), base.last_step["pairs"]])
    hops0 = _hops(sc.n, coupling)
    rng = np.random.default_rng(3)
    checked = 0
    for i in range(sc.n):
        far = np.flatnonzero(hops0[i] > sweeps + 1)
        near = np.flatnonzero(hops0[i] == 1)
        if not len(far):
            continue
        for z, expect_same in ((int(far[0]), True), (int(near[0]), False)):
            c, _ = _controller_at(sc, 1, **kw)
            pos, rot = st.positions.copy(), st.rotations.copy()
            pos[z] += 0.02 * rng.normal(size=3)
            from trajopt.lie import exp_so3

            rot[z] = rot[z] @ exp_so3(0.1 * rng.normal(size=3))
            v, w, _ = c.step(State(st.k, pos, rot))
            assert c.last_step["r"] == base.last_step["r"]
            both = np.concatenate([coupling, c.last_step["pairs"]])
            if expect_same and _hops(sc.n, both)[i, z] <= sweeps + 1:
                continue  # the perturbation brought z near: not a test of locality
            same = (
                np.array_equal(v[i], v0[i])
                and np.array_equal(w[i], w0[i])
                and np.array_equal(c.plan["p"][:, i], plan0["p"][:, i])
                and np.array_equal(c.plan["X"][:, i], plan0["X"][:, i])
            )
            assert same == expect_same, (i, z, expect_same)
            checked += 1
        if checked >= 2:
            break
    assert checked >= 2


# --------------------------------------------------------------------------- failures
class _FailAgent(ClarabelAgents):
    """Clarabel, except that agent 3's solves fail from the third step on."""

    def __init__(self) -> None:
        super().__init__()
        self.steps = 0

    def new_step(self) -> None:
        super().new_step()
        self.steps += 1

    def solve(self, prog, agents, select, settings):
        out = super().solve(prog, agents, select, settings)
        if self.steps >= 3:
            for pos, a in enumerate(np.asarray(agents)[select].tolist()):
                if a == 3:
                    out.status[pos], out.solver_word[pos] = "solver_error", "NumericalError"
                    out.x[pos] = np.nan
                    out.u[pos] = np.nan
        return out


@pytest.fixture
def failing():
    register_agent_solver("fail-agent-3", _FailAgent)
    yield
    unregister_agent_solver("fail-agent-3")


@pytest.mark.parametrize("coordination", ["jacobi", "gauss-seidel"])
def test_a_failed_agent_applies_its_shifted_plan_and_is_recorded(failing, coordination):
    """When agent 3's solves fail, its input is the first input of its shifted previous plan,
    the others still plan, and the step records the counts, the failing agent and the
    fallback; the simulator records the step as not optimal."""
    sc = S.paper_rigid(0)
    c = DecentralizedMPC(horizon=3, sweeps=2, coordination=coordination, solver="fail-agent-3")
    tr = simulate(sc, c, steps=4)
    ok, bad = tr.info[1], tr.info[2]
    assert ok["status"] == "optimal" and ok["fallback_agents"] == []
    rounds = bad["rounds"]
    solves_of_3 = 2 if coordination == "jacobi" else 2  # one per sweep
    assert bad["status"] == "solver_error" and tr.status[2] == "solver_error"
    assert bad["agent_statuses"] == {"optimal": 6 * solves_of_3, "solver_error": solves_of_3}
    assert bad["failed_agents"] == {3: solves_of_3} and bad["fallback_agents"] == [3]
    assert rounds >= 2
    # replay: the applied input of agent 3 at step 2 is its shifted plan's first input
    c2 = DecentralizedMPC(horizon=3, sweeps=2, coordination=coordination, solver="fail-agent-3")
    c2.reset(sc)
    for k in range(2):
        c2.step(State(k, tr.positions[k], tr.rotations[k]))
    v, w, _ = c2.step(State(2, tr.positions[2], tr.rotations[2]))
    nom = c2.groups[0].nominal()
    np.testing.assert_array_equal(v[3], nom["vbar"][0, 3])
    np.testing.assert_array_equal(w[3], nom["wbar"][0, 3])
    np.testing.assert_array_equal(tr.v[2], v)
    assert np.abs(v[np.arange(7) != 3] - nom["vbar"][0, np.arange(7) != 3]).max() > 1e-3


# --------------------------------------------------------------------------- closed loop
def _separation_ratio(tr, c: DecentralizedMPC) -> float:
    """Smallest ``|p_i - p_j|(t + 1) / r_ij(x_t)`` over steps and every pair of the team (measured
    or not), ``r_ij(x_t) = min(r(x_t), |p_i - p_j|(t))`` the radius of the plan made at ``x_t``
    (:class:`~trajopt.controllers.horizon.HorizonProblem`'s rule)."""
    hp = c.horizon_problem
    worst = np.inf
    for t in range(len(tr.positions) - 1):
        r = np.minimum(hp.radius(tr.positions[t]), pdist(tr.positions[t]))
        d = pdist(tr.positions[t + 1])
        pos = r > 0
        if pos.any():
            worst = min(worst, float((d[pos] / r[pos]).min()))
    return worst


@pytest.mark.parametrize(
    "make", [lambda: S.paper_rigid(0), lambda: S.random_rigid(7, seed=0)], ids=["paper", "rand7"]
)
def test_closed_loop_contract_small_teams(make):
    """Bearing error 1e-6 within twice the centralized ConvexMPC's steps at the same horizon
    (H = 2), no pair ever closer than 0.95 of the safety distance, every agent solve recorded."""
    sc = make()
    ref = simulate(sc, ConvexMPC(horizon=2), steps=300, stop_tol=1e-6)
    c = DecentralizedMPC(horizon=2)
    tr = simulate(sc, c, steps=300, stop_tol=1e-6)
    n_ref, n_dec = ref.steps_to(1e-6), tr.steps_to(1e-6)
    assert n_ref is not None and n_dec is not None and n_dec <= 2 * n_ref, (n_ref, n_dec)
    assert _separation_ratio(tr, c) >= 0.95
    assert all(sum(i["agent_statuses"].values()) >= sc.n for i in tr.info)


@pytest.mark.slow
@pytest.mark.parametrize("n", [30, 100])
def test_closed_loop_contract_sparse_teams(n):
    """sparse_rigid(n, 0) at H = 3: bearing error 1e-6 within twice the steps of ConvexMPC
    under the agents' guarding rule (``guard="reachable"``: every pair that can come within its
    radius, measured or not; both programs are those with every pair guarded), no pair ever
    closer than 0.95 of its radius.
    Measured at 100 agents: ConvexMPC 416 steps, the default (3 sweeps, ``gamma = 1.6``) 593;
    two plain sweeps stall on a plateau (bearing error 0.39 after 600 steps); 23 minutes on a
    shared 2-core machine, most of it ConvexMPC."""
    sc, _ = S.sparse_rigid(n, seed=0)
    ref = simulate(sc, ConvexMPC(horizon=3, guard="reachable"), steps=1500, stop_tol=1e-6)
    n_ref = ref.steps_to(1e-6)
    assert n_ref is not None, ref.final_error
    c = DecentralizedMPC(horizon=3)
    tr = simulate(sc, c, steps=2 * n_ref, stop_tol=1e-6)
    n_dec = tr.steps_to(1e-6)
    assert n_dec is not None and n_dec <= 2 * n_ref, (n_ref, n_dec, tr.final_error)
    assert _separation_ratio(tr, c) >= 0.95
    assert all(sum(i["agent_statuses"].values()) >= sc.n for i in tr.info)


# --------------------------------------------------------------------------- API
def test_registry_and_horizon():
    c = make_controller("dmpc", 4, sweeps=2)
    assert isinstance(c, DecentralizedMPC) and c.horizon == 4 and c.name == "dmpc"


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"sweeps": 0}, "sweeps"),
        ({"sweeps": 1.5}, "sweeps"),
        ({"coordination": "admm"}, "coordination"),
        ({"damping": 0.0}, "damping"),
        ({"damping": 2.0}, "damping"),
        ({"coordination": "jacobi", "damping": 1.5}, "damping"),
        ({"bearing_model": "exact"}, "bearing_model"),
        ({"trust_radius": 0.0}, "trust_radius"),
        ({"safety": 1.0}, "safety"),
        ({"solver": "mosek"}, "solver"),
        ({"partitions": 0}, "partitions"),
        ({"horizon": 0}, "horizon"),
    ],
)
def test_bad_options_are_refused_by_name(kw, match):
    with pytest.raises(InputError, match=match):
        DecentralizedMPC(**kw)


def test_more_partitions_than_agents_is_refused():
    with pytest.raises(InputError, match="partitions"):
        DecentralizedMPC(horizon=1, partitions=8).reset(S.paper_rigid(0))


@pytest.mark.parametrize("parts", [1, 2, 3, 7])
def test_partitions_cover_the_team_in_balanced_groups(parts):
    pts = np.random.default_rng(0).random((7, 3))
    groups = partition_agents(pts, parts)
    allids = np.sort(np.concatenate(groups))
    assert np.array_equal(allids, np.arange(7)) and len(groups) == parts
    sizes = [len(g) for g in groups]
    assert max(sizes) - min(sizes) <= 1


def test_colour_classes_are_a_proper_colouring():
    sc, _ = S.sparse_rigid(30, seed=1)
    col = colour_classes(sc.n, sc.edges)
    e = np.asarray(sc.edges)
    assert (col[e[:, 0]] != col[e[:, 1]]).all() and col.min() == 0


def test_partitioned_run_in_process_is_the_single_group_run():
    """Agents solve independently, so the grouping does not change a single bit."""
    sc = S.random_rigid(7, seed=0)
    a = simulate(sc, DecentralizedMPC(horizon=2, partitions=1), steps=4)
    b = simulate(sc, DecentralizedMPC(horizon=2, partitions=3), steps=4)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.rotations, b.rotations)


def test_grouping_does_not_change_a_bit_when_slot_counts_differ():
    """Regression: the IPM agents were solved padded to their batch's slot capacity (idle
    slacks are variables of the iteration), so on sparse_rigid(30), H = 10, where agents hold
    different numbers of separation slots, 1 and 2 partitions differed by 3e-4 in position
    after 3 steps. Each agent is now solved with its own slots (as the Clarabel agents were)."""
    sc, _ = S.sparse_rigid(30, seed=0)
    a = DecentralizedMPC(horizon=10, solver="ipm", partitions=1)
    ta = simulate(sc, a, steps=2)
    tb = simulate(sc, DecentralizedMPC(horizon=10, solver="ipm", partitions=2), steps=2)
    assert len(set(a.groups[0].program().slots.tolist())) > 1  # the case of the bug
    np.testing.assert_array_equal(ta.positions, tb.positions)
    np.testing.assert_array_equal(ta.rotations, tb.rotations)


def test_lazy_pairs_give_the_answers_of_the_programs_with_every_pair():
    """Pairs enter a program only when near binding or violated, and the step's answer is that
    of the programs holding every pair that can bind (to the solvers' tolerance, on a crowded
    random start where 48 pairs can bind; measured 2.6e-3 in the first inputs), from programs
    with far fewer separation rows; every candidate row holds at the final iterate."""
    sc, _ = S.sparse_rigid(30, seed=0)
    out = {}
    for lazy in (True, False):
        c, st = _controller_at(sc, 1, horizon=3, sweeps=1, coordination="jacobi", lazy_pairs=lazy)
        v, w, info = c.step(st)
        pairs = c.last_step["pairs"]
        out[lazy] = (v, w, info, c.plan["p"], pairs, _pair_radii(c, st.positions, pairs))
    (v1, w1, i1, p1, pairs, ds), (v2, w2, i2, _, _, _) = out[True], out[False]
    assert i1["guarded_pairs"] == i2["guarded_pairs"] > 20
    assert i1["pair_rows_in_programs"] < 0.5 * i2["pair_rows_in_programs"]
    assert max(np.abs(v1 - v2).max(), np.abs(w1 - w2).max()) < 5e-3
    # every candidate pair's distance at every planned stage is at least the radius
    gap = np.linalg.norm(p1[:, pairs[:, 0]] - p1[:, pairs[:, 1]], axis=-1)
    assert (gap >= ds * (1 - 1e-6)).all()


def test_a_violation_left_after_the_last_re_solve_is_recorded(monkeypatch):
    """Every row lazy (none in the first programs): on paper_rigid(0) an agent's answer breaks a
    row it did not have within 8 steps; with the default re-solves that row is activated and no
    agent is left unresolved, with none allowed (``MAX_ACTIVATIONS = 0``) the step names the
    agents whose kept answers break a row in ``unresolved_agents``."""
    from trajopt.controllers.decentralized import group

    monkeypatch.setattr(group, "NEAR_BINDING", -np.inf)
    sc = S.paper_rigid(0)
    full = simulate(sc, DecentralizedMPC(horizon=3, sweeps=1, coordination="jacobi"), steps=8)
    assert sum(i["pair_activations"] for i in full.info) > 0
    assert all(i["unresolved_agents"] == [] for i in full.info)
    monkeypatch.setattr(group, "MAX_ACTIVATIONS", 0)
    none = simulate(sc, DecentralizedMPC(horizon=3, sweeps=1, coordination="jacobi"), steps=8)
    assert all(i["pair_activations"] == 0 for i in none.info)
    named = [a for i in none.info for a in i["unresolved_agents"]]
    assert named and set(named) <= set(range(sc.n))


def test_over_relaxation_keeps_the_rows_of_every_solve():
    """Gauss-Seidel over-relaxed (``damping = 1.8``): each agent moves past its solution only as
    far as every linear row of its program (the data it solved with) and every candidate
    separation row still hold, so the final iterates meet them; some steps exceed 1 on this
    state (the extrapolation is not a no-op) and none is below 1; Jacobi refuses a step above
    1."""
    sc, _ = S.sparse_rigid(30, seed=0)
    c, st = _controller_at(sc, 2, horizon=3, damping=1.8)
    for select in c.begin(st):
        c.run_round(select)
    g = c.groups[0]
    viol = stage_violations(g.program(), g._x, g._u)
    assert viol["rows"].max() <= 1e-7 and viol["dynamics"].max() <= 1e-8
    pairs = c.last_step["pairs"]
    p = c.iterate()["p"]
    gap = np.linalg.norm(p[:, pairs[:, 0]] - p[:, pairs[:, 1]], axis=-1)
    assert (gap >= _pair_radii(c, st.positions, pairs) * (1 - 1e-6)).all()
    assert 1.0 < max(g._steps) <= 1.8 and min(g._steps) >= 1.0
    _, _, info = c.end()
    assert 1.0 <= info["relaxation_median"] <= 1.8
    with pytest.raises(InputError, match="damping"):
        DecentralizedMPC(coordination="jacobi", damping=1.5)


# --------------------------------------------------------------------------- the batched IPM
def test_ipm_agents_give_the_clarabel_agents_answers(step7):
    """trajopt.solvers' batched interior-point method on the same 7 agent programs (one batch):
    every agent optimal, feasible to 1e-7, objective within 1e-6 relative of Clarabel's (both at
    1e-10 tolerances), first inputs within 1e-4."""
    pytest.importorskip("numba")
    from trajopt.controllers.decentralized.solvers import IpmAgents

    sc, c, st, be = step7
    g = c.groups[0]
    prog = g.program()
    every = np.arange(sc.n)
    tight = {k: TIGHT[k] for k in ("tol_gap_abs", "tol_gap_rel", "tol_feas")}
    a = ClarabelAgents().solve(prog, g.owned, every, TIGHT)
    b = IpmAgents().solve(prog, g.owned, every, tight)
    assert a.status == b.status == ["optimal"] * sc.n
    viol = stage_violations(prog, b.x, b.u)
    assert max(float(v.max()) for v in viol.values()) < 1e-7, viol
    fa, fb = stage_objective(prog, a.x, a.u), stage_objective(prog, b.x, b.u)
    assert np.all(np.abs(fa - fb) <= 1e-6 * (1 + np.abs(fa))), (fa, fb)
    assert np.abs(a.u[:, 0, :6] - b.u[:, 0, :6]).max() < 1e-4


def test_ipm_agents_closed_loop_is_the_clarabel_closed_loop():
    """Six closed-loop steps of paper_rigid(0) at H = 3 with either agent solver: positions
    within 1e-3 and bearing errors within 1e-4 relative, every solve recorded optimal. (Both
    solve the same programs to 1e-7 in the objective; the inputs, weakly determined by energy
    weights 0.01, then differ by about 1e-4 per step: measured 1.1e-4 in position after 6.)"""
    pytest.importorskip("numba")
    sc = S.paper_rigid(0)
    a = simulate(sc, DecentralizedMPC(horizon=3), steps=6)
    b = simulate(sc, DecentralizedMPC(horizon=3, solver="ipm"), steps=6)
    assert list(b.status) == ["optimal"] * 6
    assert all(set(i["agent_statuses"]) == {"optimal"} for i in b.info)
    np.testing.assert_allclose(b.positions, a.positions, rtol=0, atol=1e-3)
    np.testing.assert_allclose(b.bearing_error, a.bearing_error, rtol=1e-4, atol=0)


# --------------------------------------------------------------------------- retries and status
def _first_usable_then_failing(words: tuple[str, str], per_solve: int):
    """A status source whose first of every ``per_solve`` consecutive calls says ``words[0]``
    (usable) and the others ``words[1]`` (failed): every agent's first attempt is usable and
    every retry fails."""
    calls = [0]

    def word(*_a):
        k = calls[0]
        calls[0] += 1
        return words[0] if k % per_solve == 0 else words[1]

    return word, calls


def test_clarabel_agents_keep_a_usable_first_attempt_over_failed_retries(step7, monkeypatch):
    """Every agent's first attempt ends AlmostSolved and its retries MaxIterations: each agent
    reports optimal_inaccurate with the first attempt's solution (bit for bit the solution of
    an unpatched solver, which ends at that attempt), and every attempt is recorded."""
    from trajopt.controllers.convex.mpc import RETRY_SETTINGS
    from trajopt.controllers.decentralized import solvers as SV

    sc, c, st, _be = step7
    g = c.groups[0]
    prog, every = g.program(), np.arange(sc.n)
    ref = ClarabelAgents().solve(prog, g.owned, every, {})
    assert ref.status == ["optimal"] * sc.n and (ref.used_attempt == 1).all()
    tries = 1 + len(RETRY_SETTINGS)
    fake, calls = _first_usable_then_failing(("AlmostSolved", "MaxIterations"), tries)
    monkeypatch.setattr(SV, "status_word", fake)
    out = ClarabelAgents().solve(prog, g.owned, every, {})
    assert calls[0] == tries * sc.n
    assert out.status == ["optimal_inaccurate"] * sc.n
    assert out.solver_word == ["AlmostSolved"] * sc.n
    assert out.attempt_statuses == [["optimal_inaccurate"] + ["user_limit"] * (tries - 1)] * sc.n
    assert (out.used_attempt == 1).all() and (out.attempts == tries).all()
    np.testing.assert_array_equal(out.x, ref.x)
    np.testing.assert_array_equal(out.u, ref.u)


def test_a_usable_first_attempt_is_applied_not_the_shifted_plan(monkeypatch):
    """The closed loop with every retry failing after a usable first attempt: no agent falls
    back, the step is optimal_inaccurate and its attempts are counted."""
    from trajopt.controllers.convex.mpc import RETRY_SETTINGS
    from trajopt.controllers.decentralized import solvers as SV

    tries = 1 + len(RETRY_SETTINGS)
    fake, _ = _first_usable_then_failing(("AlmostSolved", "MaxIterations"), tries)
    monkeypatch.setattr(SV, "status_word", fake)
    c = DecentralizedMPC(horizon=2, sweeps=1, solver="clarabel", lazy_pairs=False)
    info = simulate(S.paper_rigid(0), c, steps=1).info[0]
    solves = sum(info["agent_statuses"].values())
    assert info["fallback_agents"] == [] and info["failed_agents"] == {}
    assert info["status"] == "optimal_inaccurate"
    assert info["agent_statuses"] == {"optimal_inaccurate": solves}
    assert info["attempt_statuses"] == {
        "optimal_inaccurate": solves,
        "user_limit": (tries - 1) * solves,
    }


def test_ipm_agents_keep_a_usable_first_attempt_over_failed_retries(step7, monkeypatch):
    """The batched IPM's retries: the first call of a batch ends almost_solved (solution 1.0),
    the retries max_iterations (solution 2.0); every agent keeps the first solution, and a
    retry that ends solved replaces it."""
    import types

    import trajopt.solvers as TS
    from trajopt.controllers.convex.mpc import RETRY_SETTINGS
    from trajopt.controllers.decentralized.solvers import IpmAgents

    sc, c, st, _be = step7
    g = c.groups[0]
    prog, every = g.program(), np.arange(sc.n)
    tries = 1 + len(RETRY_SETTINGS)

    def fake_with(words_of_call):
        calls = [0]

        def solve_ocp(problem, settings, **_kw):
            k = calls[0]
            calls[0] += 1
            b, H = problem.x0.shape[0], problem.A.shape[1]
            word, value = words_of_call(k)
            return types.SimpleNamespace(
                status=(word,) * b,
                iterations=np.full(b, 10 + k),
                x=np.full((b, H + 1, problem.x0.shape[1]), value),
                u=np.full((b, H, problem.B.shape[-1]), value),
            )

        return solve_ocp

    def inaccurate_then_failed(k):
        return ("almost_solved", 1.0) if k % tries == 0 else ("max_iterations", 2.0)

    monkeypatch.setattr(TS, "solve_ocp", fake_with(inaccurate_then_failed))
    out = IpmAgents().solve(prog, g.owned, every, {})
    assert out.status == ["optimal_inaccurate"] * sc.n
    assert out.attempt_statuses == [["optimal_inaccurate"] + ["user_limit"] * (tries - 1)] * sc.n
    assert (out.used_attempt == 1).all()
    assert np.all(out.x == 1.0)
    used_u = [out.u[i, :, : NU0 + int(prog.slots[i])] for i in range(sc.n)]
    assert all(np.all(u == 1.0) for u in used_u)

    def inaccurate_then_solved(k):
        return ("almost_solved", 1.0) if k % 2 == 0 else ("solved", 3.0)

    monkeypatch.setattr(TS, "solve_ocp", fake_with(inaccurate_then_solved))
    out = IpmAgents().solve(prog, g.owned, every, {})
    assert out.status == ["optimal"] * sc.n and (out.used_attempt == 2).all()
    assert out.attempt_statuses == [["optimal_inaccurate", "optimal"]] * sc.n
    assert np.all(out.x == 3.0)


class _WorstWords(ClarabelAgents):
    """Agent 3's solves fail (solver_error), agent 2's end optimal_inaccurate."""

    def solve(self, prog, agents, select, settings):
        out = super().solve(prog, agents, select, settings)
        for pos, a in enumerate(np.asarray(agents)[select].tolist()):
            if a == 3:
                out.status[pos] = "solver_error"
                out.x[pos] = np.nan
                out.u[pos] = np.nan
            if a == 2:
                out.status[pos] = "optimal_inaccurate"
        return out


def test_step_status_is_the_worst_word_by_severity():
    """A step with a failed solve and an inaccurate one is solver_error (the alphabetical first
    word would be optimal_inaccurate); the ranking puts every failure above an inaccurate
    optimum."""
    register_agent_solver("worst-words", _WorstWords)
    try:
        c = DecentralizedMPC(horizon=2, sweeps=1, solver="worst-words")
        info = simulate(S.paper_rigid(0), c, steps=1).info[0]
    finally:
        unregister_agent_solver("worst-words")
    assert set(info["agent_statuses"]) == {"optimal", "optimal_inaccurate", "solver_error"}
    assert info["status"] == "solver_error" and info["fallback_agents"] == [3]
    assert info["failed_agents"] == {3: 1}  # agent 2's inaccurate solve was used, not failed
    from trajopt.controllers.decentralized.mpc import SEVERITY, worst_status

    for bad in SEVERITY[2:]:
        assert worst_status(["optimal", "optimal_inaccurate", bad]) == bad
    assert worst_status(["optimal_inaccurate", "optimal"]) == "optimal_inaccurate"
    assert worst_status(["solver_error", "some_new_word"]) == "some_new_word"
