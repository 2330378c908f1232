"""Plan quality (trajopt.studies.plan_quality) and time to formation
(trajopt.studies.formation_time) on small designs: plans are scored on the true (H) objective
(checked against the closed loop of the simulator and the hold-still identity), the best plan
is the reference of every excess, and time to formation counts what it says."""

from __future__ import annotations

import json

import numpy as np
import pytest

from trajopt.controllers import make_controller
from trajopt.formation import bearing_error
from trajopt.runs import RunRecord, RunSpec
from trajopt.scenario import named
from trajopt.simulate import simulate
from trajopt.studies import StudyConfig
from trajopt.studies.formation_time import (
    FormationTimeSettings,
    _beats,
    default_trust,
    time_to,
    time_to_formation,
)
from trajopt.studies.plan_quality import FEASIBILITY_TOL, plan_quality, plan_task

CFG = StudyConfig(quick=True, jobs=1)


@pytest.fixture(scope="module")
def plans(tmp_path_factory):
    out = tmp_path_factory.mktemp("plans")
    return out, plan_quality(CFG, out_dir=out)


def _states(res):
    t = res.table("plan_quality_states")
    return [dict(zip(t.columns, row, strict=True)) for row in t.rows]


def test_holding_still_costs_H_times_the_current_bearing_error(plans):
    _, res = plans
    rows = [r for r in _states(res) if r["method"] == "hold still"]
    assert rows
    for r in rows:
        assert r["objective"] == pytest.approx(r["H"] * r["phi"], rel=1e-12)
        assert r["energy"] == 0.0


def test_every_excess_is_over_the_best_feasible_plan_of_its_state(plans):
    _, res = plans
    rows = _states(res)
    for key in {(r["scenario"], r["H"], r["step"]) for r in rows}:
        at = [r for r in rows if (r["scenario"], r["H"], r["step"]) == key]
        feas = [r for r in at if r["max violation"] <= FEASIBILITY_TOL]
        best = min(r["objective"] for r in feas)
        for r in feas:
            assert r["excess [%]"] == pytest.approx(100 * (r["objective"] / best - 1), abs=1e-9)
            assert r["excess [%]"] >= 0
        assert min(r["excess [%]"] for r in feas) == 0.0
        ip = {r["method"]: r["objective"] for r in at}
        # several starts include the single start's initial guess: never worse
        assert ip["ipopt starts=3"] <= ip["ipopt"] * (1 + 1e-6)


def test_one_step_laws_are_scored_by_their_own_closed_loop():
    """The greedy plan over H stages is the simulator's closed loop of the greedy law for H
    steps from the recorded state: its bearing part equals the sum of phi over those steps."""
    res = plan_task("random-rigid-4", 0, 3, [4], 2, ["hold still", "greedy", "mpc H=1"])
    state = res["states"][0]
    sc = named("random-rigid-4", 0)
    ref = simulate(sc, make_controller("ipopt", 3), steps=4)
    P, R = ref.positions[4], ref.rotations[4]
    assert state["phi"] == pytest.approx(bearing_error(P, R, sc.edges, sc.desired_bearings))
    start = sc.with_initial_state(P, R)
    for m in ("greedy", "mpc H=1"):
        loop = simulate(start, make_controller(*(("greedy",) if m == "greedy" else ("mpc", 1))),
                        steps=3)  # fmt: skip
        # the plan's stages are planned with the separation radii of the recorded state
        assert state["plans"][m]["bearing"] == pytest.approx(loop.bearing_error[1:].sum(), rel=1e-6)


def test_plan_quality_resumes_from_its_task_files(plans):
    out, res = plans
    again = plan_quality(CFG, out_dir=out)
    assert again.summary["computed"] == 0 and again.summary["skipped"] == res.summary["tasks"]
    assert again.table("plan_quality").rows == res.table("plan_quality").rows
    files = list((out / "studies" / "plan-quality" / "tasks").glob("*.json"))
    assert len(files) == res.summary["tasks"]
    assert json.loads(files[0].read_text())["code"]


def _rec(**kw) -> RunRecord:
    spec = RunSpec(scenario="paper", controller="gradient", code="")
    return RunRecord(spec=spec, status="ok", **kw)


def test_time_to_counts_step_zero_at_the_median_step():
    r = _rec(steps_to_1e_6=4, solve_s_to_1e_6=1.0 + 3 * 0.1, first_step_s=1.0,
             median_step_s=0.1, steps_to_1e_3=2, solve_s_to_1e_3=1.1)  # fmt: skip
    assert time_to(r, 1e-6) == pytest.approx(0.4)
    assert time_to(r, 1e-3) == pytest.approx(0.2)
    assert time_to(_rec(steps_to_1e_6=None, solve_s_to_1e_6=None), 1e-6) is None


def test_beats_counts_a_run_that_never_arrived_as_beaten():
    a = [_rec(steps_to_1e_6=10), _rec(steps_to_1e_6=30), _rec(steps_to_1e_6=None)]
    b = [_rec(steps_to_1e_6=20), _rec(steps_to_1e_6=None), _rec(steps_to_1e_6=5)]
    assert _beats(a, b, "steps") == "2/3"


def test_time_to_formation_rows_match_its_runs(tmp_path):
    res = time_to_formation(CFG, out_dir=tmp_path, horizons=(1, 2), trust_radii=(1.0,),
                            tradeoff_horizon=2, steps=70)  # fmt: skip
    rows = {r[0]: r for r in res.table("formation_time").rows}
    assert {"greedy", "mpc H=1", "mpc H=2", "ipopt H=2", "mpc H=2 trust_radius=1"} <= set(rows)
    runs = {r[1]: r for r in res.table("formation_time_runs").rows}
    for label, row in rows.items():
        assert row[7] == runs[label][7]  # one start: the median is that run's steps to 1e-6
    trade = res.table("formation_time_tradeoff").rows
    assert [r[1] for r in trade] == [default_trust(), 1.0, None]


def test_a_trust_radius_equal_to_the_default_is_the_plain_row():
    s = FormationTimeSettings.make(CFG, trust_radii=(default_trust(), 1.0))
    labels = [m.label for m in s.methods()]
    assert labels.count("mpc H=3") == 1 and "mpc H=3 trust_radius=1" in labels
    assert not any(f"trust_radius={default_trust():g}" in lab for lab in labels)
    assert np.isfinite(default_trust())


def test_plan_quality_needs_ipopt_for_its_reference_loop(tmp_path):
    res = plan_quality(StudyConfig(quick=True, jobs=1, controllers=("gradient",)), tmp_path)
    assert res.summary["tasks"] == 0 and res.findings[0].startswith("Not run")
    kept = plan_quality(StudyConfig(quick=True, jobs=1, controllers=("ipopt",)), tmp_path)
    assert {r[1] for r in kept.table("plan_quality").rows} == {"hold still", "ipopt",
                                                              "ipopt starts=3"}  # fmt: skip


def test_compare_prints_the_studys_times_to_formation(tmp_path, capsys):
    """``trajopt compare`` has the time-to-formation columns, with the study's definition."""
    import csv

    from trajopt.cli import main

    rc = main(["compare", "--scenario", "random-rigid-4", "--controllers", "gradient,mpc",
               "--horizon", "1", "--steps", "80", "--out", str(tmp_path)])  # fmt: skip
    out = capsys.readouterr().out
    assert rc == 0
    lines = [ln.split() for ln in out.splitlines()]
    header = next(ln for ln in lines if ln[:1] == ["controller"])
    assert "1e-3" in " ".join(header) and header.count("s") == 2  # "s to 1e-3", "s to 1e-6"
    with open(tmp_path / "compare.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    mpc = next(ln for ln in lines if ln[:1] == ["mpc__H1"])
    row = next(r for r in rows if r["controller"] == "mpc")
    rec = _rec(
        steps_to_1e_3=int(row["steps_to_1e_3"]),
        solve_s_to_1e_3=float(row["solve_s_to_1e_3"]),
        first_step_s=float(row["first_step_s"]),
        median_step_s=float(row["median_step_s"]),
    )
    assert float(mpc[6]) == pytest.approx(time_to(rec, 1e-3), rel=5e-3)  # printed to 3 digits


def test_a_failed_solve_is_never_a_methods_plan():
    """Regression: a plan whose solve failed (here ConvexMPC's ``solver_error`` with a lower
    objective than any real plan) is counted as failed, not as feasible or best, and the excess
    of the others is measured from the best usable plan."""
    from trajopt.studies.plan_quality import PLAN_QUALITY_COLUMNS, _rows

    def plan(obj, status="optimal"):
        return {"objective": obj, "violation": 0.0, "status": status, "seconds": 0.01}

    states = [("s", 3, 4, 1.0, {"hold still": plan(3.0), "mpc": plan(2.0, "solver_error"),
                                "ipopt": plan(2.5)})]  # fmt: skip
    rows = {r[1]: dict(zip(PLAN_QUALITY_COLUMNS, r, strict=True))
            for r in _rows(states, ["hold still", "mpc", "ipopt"], [3])}  # fmt: skip
    assert rows["mpc"]["failed solves"] == 1 and rows["mpc"]["feasible"] == "0/1"
    assert rows["mpc"]["best found"] == "0/1" and rows["mpc"]["median excess [%]"] is None
    assert rows["ipopt"]["best found"] == "1/1" and rows["ipopt"]["median excess [%]"] == 0.0
    assert rows["hold still"]["median excess [%]"] == pytest.approx(20.0)
