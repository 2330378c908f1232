"""The horizon study and the Monte Carlo (trajopt.studies): initial-condition generators against
independent oracles (scipy's rotation angle, numpy's SVD), the stall rule on synthetic runs, the
returned structure with tiny grids, resume without recomputation, and joblib giving the
in-process numbers."""

from __future__ import annotations

import csv
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from trajopt import report, studies
from trajopt.errors import InputError
from trajopt.scenario import random_rigid
from trajopt.simulate import simulate
from trajopt.studies import (
    COLLINEAR_OFFSET,
    IC_CLASSES,
    MIN_START_DISTANCE,
    NEAR_PI_DELTA,
    StudyRun,
    build_controller,
    build_scenario,
    centred_singular_values,
    compute_run,
    ic_generator,
    near_collinear_positions,
    near_pi_rotations,
)


def tiny_cfg(**over):
    return report.ReportConfig.make(True, progress=False, **{"jobs": 1, **over})


def mc_run(ic: str, index: int, method: str = "gradient", steps: int = 5, **over) -> StudyRun:
    ctrl = {"ipopt-ms3": "ipopt"}.get(method, method)
    fields = {
        "study": "monte-carlo",
        "scenario": "random-rigid-4",
        "seed": 0,
        "method": method,
        "controller": ctrl,
        "horizon": 1 if ctrl in ("mpc", "ipopt") else None,
        "starts": 3 if method == "ipopt-ms3" else 1,
        "steps": steps,
        "stop_tol": studies.SUCCESS_TOL,
        "ic": ic,
        "index": index,
        "ic_seed": 0,
    }
    fields.update(over)
    return StudyRun(**fields)


# ------------------------------------------------------------------------- initial conditions
def test_near_pi_rotations_are_turned_by_nearly_pi():
    rng = np.random.default_rng(3)
    target = random_rigid(6, 2)
    R = near_pi_rotations(target.desired_rotations, rng)
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-12)
    rel = np.swapaxes(target.desired_rotations, -1, -2) @ R
    angle = Rotation.from_matrix(rel).magnitude()  # scipy, independent of trajopt.lie
    assert np.all(np.abs(angle - math.pi) < 1e-2)
    assert np.all(angle <= math.pi - NEAR_PI_DELTA[0] + 1e-9)
    assert np.all(angle >= math.pi - NEAR_PI_DELTA[1] - 1e-9)
    # independent axes: no common rotation undoes the error (pairwise relative turns differ)
    axes = Rotation.from_matrix(rel).as_rotvec()
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    assert np.min(np.abs(axes @ axes.T)[np.triu_indices(6, 1)]) < 0.99
    with pytest.raises(InputError, match="delta"):
        near_pi_rotations(target.desired_rotations, rng, delta=(0.0, 0.1))


@pytest.mark.parametrize("n", [3, 5, 8])
def test_near_collinear_positions_lie_near_a_line(n):
    bound = COLLINEAR_OFFSET * math.sqrt(n)
    for seed in range(40):
        P = near_collinear_positions(n, np.random.default_rng(seed))
        sv = centred_singular_values(P)
        assert sv[2] <= sv[1] <= bound, (seed, sv)
        assert sv[0] > 10 * bound  # and spread along the line
        d = np.linalg.norm(P[:, None] - P[None], axis=-1)[np.triu_indices(n, 1)]
        spacing = 3.0 / (n - 1)
        assert d.min() >= (1 - 2 * studies.COLLINEAR_JITTER) * spacing - 2 * COLLINEAR_OFFSET


def test_initial_conditions_of_every_class_through_the_run_spec():
    target = random_rigid(4, 0)
    for index in range(4):
        near_pi = build_scenario(mc_run("near-pi", index))
        rel = np.swapaxes(near_pi.desired_rotations, -1, -2) @ near_pi.rotations
        assert np.all(np.abs(Rotation.from_matrix(rel).magnitude() - math.pi) < 1e-2)
        assert np.allclose(near_pi.desired_bearings, target.desired_bearings)

        for ic in ("near-collinear", "near-pi-collinear"):
            col = build_scenario(mc_run(ic, index))
            sv = centred_singular_values(col.positions)
            assert sv[2] <= sv[1] <= COLLINEAR_OFFSET * math.sqrt(4)
        rel = np.swapaxes(col.desired_rotations, -1, -2) @ col.rotations
        assert np.all(np.abs(Rotation.from_matrix(rel).magnitude() - math.pi) < 1e-2)

        rnd = build_scenario(mc_run("random", index))
        d = np.linalg.norm(rnd.positions[:, None] - rnd.positions[None], axis=-1)
        assert d[np.triu_indices(4, 1)].min() >= MIN_START_DISTANCE
        # the initial state is not the target's own random draw (a stream-collision guard)
        assert not np.allclose(rnd.positions, target.positions)
        assert not np.allclose(rnd.rotations, target.desired_rotations)
        assert rnd.with_initial_state(rnd.positions, rnd.rotations).m == target.m


def test_ic_generator_is_reproducible_and_separates_streams():
    draws = {
        (c, i): ic_generator(7, c, i).random(4).tobytes() for c in IC_CLASSES for i in range(3)
    }
    assert len(set(draws.values())) == len(draws)
    assert ic_generator(7, "near-pi", 2).random(4).tobytes() == draws[("near-pi", 2)]
    assert (
        ic_generator(7, "random", 0).random(4).tobytes()
        != np.random.default_rng(7).random(4).tobytes()
    )
    with pytest.raises(InputError, match="near-zero"):
        ic_generator(0, "near-zero", 0)


# ------------------------------------------------------------------------------- metrics, rules
def fake_traj(errors, statuses=None):
    k = len(errors) - 1
    assert statuses is None or len(statuses) == k
    return SimpleNamespace(
        solve_time=np.full(k, 0.01),
        bearing_error=np.asarray(errors, dtype=float),
        n_steps=k,
        status=np.array(statuses or ["optimal"] * k),
        info=[{} for _ in range(k)],
    )


def outcome_of(errors, statuses=None, stop_reason="steps"):
    traj = fake_traj(errors, statuses)
    record = {"status": "ok", "steps_run": traj.n_steps, "stop_reason": stop_reason}
    return studies.outcome(record | studies.run_metrics(traj, None))


def test_outcomes():
    flat = [1.0] * 10 + [0.2] * 30
    assert outcome_of(flat) == "stalled"
    nearly_flat = list(0.2 * 0.9997 ** np.arange(40))  # 0.75% down over 25 steps
    assert outcome_of(nearly_flat) == "stalled"
    slow = list(0.2 * 0.999 ** np.arange(40))  # 2.5% down over 25 steps: still moving
    assert outcome_of(slow) == "slow"
    with_failure = ["optimal"] * 38 + ["solver_error"]  # 39 steps
    assert outcome_of(flat, with_failure) == "solver failures"
    assert outcome_of(flat[:-1] + [1e-7]) == "converged"
    assert outcome_of([1.0] * 10) == "slow"  # fewer steps than the window: never a stall
    assert outcome_of(flat, stop_reason="collision: step 3 ...") == "collision"
    assert studies.outcome({"status": "error: boom", "converged": True}) == "error"


def test_failure_upper_bound():
    # none failed: the closed form 1 - 0.05^(1/n) (about 3/n, the rule of three)
    assert studies.failure_upper_bound(0, 100) == pytest.approx(1 - 0.05 ** (1 / 100), rel=1e-9)
    # k failed: P(Binomial(n, ub) <= k) = 0.05 at the bound (scipy's binomial cdf as the oracle)
    from scipy.stats import binom

    ub = studies.failure_upper_bound(3, 120)
    assert binom.cdf(3, 120, ub) == pytest.approx(0.05, rel=1e-6)
    assert studies.failure_upper_bound(5, 5) == 1.0


def test_disagreements():
    def rec(ic, i, method, converged, stalled=False):
        return {
            "ic": ic,
            "index": i,
            "method": method,
            "status": "ok",
            "converged": converged,
            "optimal_fraction": 1.0,
            "steps_run": 100,
            "window_decrease": 0.0 if stalled else 0.5,
        }

    records = [
        rec("random", 0, "mpc", True),
        rec("random", 0, "ipopt", False, stalled=True),
        rec("random", 1, "mpc", True),
        rec("random", 1, "ipopt", False),
        rec("near-pi", 0, "mpc", False, stalled=True),
        rec("near-pi", 0, "ipopt", True),
        rec("near-pi", 1, "mpc", True),
        rec("near-pi", 1, "ipopt", True),
        {**rec("near-pi", 2, "mpc", True), "status": "error: boom"},
        rec("near-pi", 2, "ipopt", False),
    ]
    d = studies.disagreements(records, "mpc", "ipopt")
    assert d.a_only == [("random", 0), ("random", 1)]
    assert d.b_only == [("near-pi", 0)]
    assert d.b_stalled == [("random", 0)] and d.a_stalled == [("near-pi", 0)]
    assert d.counts()["mpc ok, ipopt stalled"] == 1


def test_run_is_a_pure_function_of_its_spec():
    run = mc_run("near-pi", 1, method="greedy", steps=4)
    first = compute_run(run)
    again = compute_run(run)  # same process, after another run: same numbers to the last bit
    scen = build_scenario(run)
    direct = simulate(scen, build_controller(run), steps=4, stop_tol=studies.SUCCESS_TOL)
    assert first["status"] == again["status"] == "ok"
    assert first["error_series"] == again["error_series"]
    assert first["error_series"] == [float(e) for e in direct.bearing_error]
    assert first["energy"] == again["energy"] == direct.cost_energy
    assert first["max_lift_rank"] >= 1 and 0 <= first["rank_one_fraction"] <= 1


# ------------------------------------------------------------------------------- the studies
def check_tables(res, expected: dict[str, tuple[str, ...]]):
    assert isinstance(res, studies.StudyResult)
    assert isinstance(res.text, list) and all(isinstance(p, str) for p in res.text)
    by_csv = {t.csv: t for t in (*res.tables, *res.csv_only)}
    for name, cols in expected.items():
        assert tuple(by_csv[name].columns) == cols
        assert res.table(name.removesuffix(".csv")) is by_csv[name]
    json.dumps(res.summary)  # JSON-serialisable for report-summary.json
    return {name: {"rows": t.rows} for name, t in by_csv.items()}


def render(res, tmp_path, name):
    """Typeset the study's section alone; returns its content and the PDF's text."""
    from pypdf import PdfReader

    content = report.study_content(res)
    section = report.Section(name, lambda cfg, out: content)
    docs = [report.Document(f"{name}.pdf", "T", [section])]
    report.build(tmp_path, True, config=tiny_cfg(), documents=docs)
    text = " ".join(p.extract_text() or "" for p in PdfReader(tmp_path / f"{name}.pdf").pages)
    return content, " ".join(text.split())


def test_horizon_study_structure_and_resume(tmp_path):
    cfg = tiny_cfg()
    kw = {"horizons": (1,), "scenarios": (("random-rigid-4", 0),), "steps": 3}
    res = studies.horizon_study(cfg, out_dir=tmp_path, **kw)
    tables = check_tables(
        res,
        {
            "horizon_runs.csv": studies.HORIZON_RUN_COLUMNS,
            "horizon_summary.csv": studies.HORIZON_SUMMARY_COLUMNS,
        },
    )
    rows = {
        r[1]: dict(zip(studies.HORIZON_RUN_COLUMNS, r, strict=True))
        for r in tables["horizon_runs.csv"]["rows"]
    }
    assert set(rows) == {"mpc", "ipopt"}
    for r in rows.values():
        assert r["scenario"] == "random-rigid-4 s0" and r["H"] == 1 and r["steps run"] == 3
        assert r["energy"] > 0 and r["total cost"] > r["energy"]
        assert r["median step [ms]"] > 0 and r["worst step [ms]"] >= r["median step [ms]"]
    assert rows["mpc"]["max lift rank"] >= 1 and rows["mpc"]["max SO(3) distance"] >= 0
    assert rows["ipopt"]["max lift rank"] is None  # no lift in the nonconvex MPC
    assert res.summary["computed"] == 2 and res.summary["skipped"] == 0
    assert (
        tmp_path / "studies" / "horizon" / "runs" / "random-rigid-4__s0__mpc__H1.json"
    ).is_file()
    with (tmp_path / "studies" / "horizon" / "runs.csv").open(newline="") as fh:
        every = list(csv.DictReader(fh))
    assert [r["id"] for r in every] == [
        "random-rigid-4__s0__mpc__H1",
        "random-rigid-4__s0__ipopt__H1",
    ]
    assert float(every[0]["first_step_s"]) > 0 and int(every[0]["steps"]) == 3

    again = studies.horizon_study(cfg, out_dir=tmp_path, **kw)
    assert again.summary["computed"] == 0 and again.summary["skipped"] == 2
    assert again.table("horizon_runs").rows == tables["horizon_runs.csv"]["rows"]

    # a stored run computed by other library code is recomputed, never reused (regression: the
    # report now keeps its study runs beside the PDFs, so they outlive code changes)
    path = tmp_path / "studies" / "horizon" / "runs" / "random-rigid-4__s0__mpc__H1.json"
    rec = json.loads(path.read_text())
    assert rec["spec"]["code"] == studies.code_fingerprint() != ""
    rec["spec"]["code"] = "0123456789abcdef"
    path.write_text(json.dumps(rec))
    third = studies.horizon_study(cfg, out_dir=tmp_path, **kw)
    assert third.summary["computed"] == 1 and third.summary["skipped"] == 1
    assert json.loads(path.read_text())["spec"]["code"] == studies.code_fingerprint()

    doc, text = render(res, tmp_path, "horizon")
    assert len(doc.figures) == 1 and len(doc.tables) == 2  # settings, summary (runs: CSV only)
    assert "Horizon study, per controller and H" in text and "Figure 1: Horizon study" in text
    assert (tmp_path / "horizon_runs.csv").is_file()


def test_monte_carlo_structure_and_resume(tmp_path):
    cfg = tiny_cfg(controllers=("mpc", "ipopt", "gradient"))
    kw = {
        "n": 4,
        "per_class": 1,
        "classes": ("near-pi", "near-collinear"),
        "steps": 3,
        "horizon": 1,
    }
    res = studies.monte_carlo(cfg, out_dir=tmp_path, **kw)
    tables = check_tables(
        res,
        {
            "monte_carlo_runs.csv": studies.MC_RUN_COLUMNS,
            "monte_carlo_summary.csv": studies.MC_SUMMARY_COLUMNS,
        },
    )
    runs = [
        dict(zip(studies.MC_RUN_COLUMNS, r, strict=True))
        for r in tables["monte_carlo_runs.csv"]["rows"]
    ]
    assert len(runs) == 2 * 4  # 2 initial conditions x (mpc, ipopt, ipopt-ms3, gradient)
    assert {r["method"] for r in runs} == {"mpc", "ipopt", "ipopt-ms3", "gradient"}
    for r in runs:
        assert r["outcome"] in studies.OUTCOMES and r["outcome"] != "error"
        assert r["steps run"] <= 3 and r["initial error"] > 0
        assert (r["outcome"] == "converged") == (r["final error"] < studies.SUCCESS_TOL)
    with (tmp_path / "studies" / "monte_carlo" / "runs.csv").open(newline="") as fh:
        every = list(csv.DictReader(fh))
    assert len(every) == 8 and all(r["status"] == "ok" for r in every)
    near_pi = [r for r in every if r["ic"] == "near-pi"]
    assert all(abs(float(r["initial_max_angle"]) - math.pi) < 1e-2 for r in near_pi)
    collinear = [r for r in every if r["ic"] == "near-collinear"]
    assert all(float(r["initial_sv2_ratio"]) < 0.1 for r in collinear)
    summary_rows = tables["monte_carlo_summary.csv"]["rows"]
    assert len(summary_rows) == 4 * 3  # methods x (2 classes + "all")
    assert any("greedy" in p and "Not run" in p for p in res.text)
    assert any("globally optimal convergence is guaranteed" in p for p in res.text)
    rates = res.summary["success_rate"]
    assert set(rates) == {"mpc", "ipopt", "ipopt-ms3", "gradient"}
    assert all(0 <= v <= 1 for per in rates.values() for v in per.values())
    assert res.summary["computed"] == 8

    again = studies.monte_carlo(cfg, out_dir=tmp_path, **kw)
    assert again.summary["computed"] == 0 and again.summary["skipped"] == 8

    doc, text = render(res, tmp_path, "mc")
    assert len(doc.figures) == 3
    assert "Monte Carlo, per method" in text and "Figure 3:" in text
    assert (tmp_path / "monte_carlo_runs.csv").is_file()


def test_partial_directory_recomputes_only_the_missing_run(tmp_path):
    cfg = tiny_cfg()
    settings = studies.MonteCarloSettings(n=4, per_class=2, steps=5)
    runs = settings.runs([studies.Method("gradient", "gradient")])
    _, computed, _ = studies.run_study(runs, tmp_path, cfg, "t")
    assert len(computed) == len(runs) == 2 * len(IC_CLASSES)
    victim = runs[3]
    (tmp_path / "runs" / f"{victim.id}.json").unlink()
    records, computed, skipped = studies.run_study(runs, tmp_path, cfg, "t")
    assert computed == [victim.id] and len(skipped) == len(runs) - 1
    assert [r["id"] for r in records] == [r.id for r in runs]


def test_joblib_processes_give_the_in_process_numbers(tmp_path):
    methods = [
        studies.Method("gradient", "gradient"),
        studies.Method("greedy", "greedy"),
        studies.Method("ipopt-ms3", "ipopt", 1, 3),
    ]
    runs = studies.MonteCarloSettings(n=4, per_class=1, steps=3, classes=("near-pi",)).runs(methods)
    a, _, _ = studies.run_study(runs, tmp_path / "a", tiny_cfg(), "a")
    b, computed, _ = studies.run_study(runs, tmp_path / "b", tiny_cfg(jobs=2), "b")
    assert sorted(computed) == sorted(r.id for r in runs)
    for ra, rb in zip(a, b, strict=True):
        assert ra["error_series"] == rb["error_series"] and ra["energy"] == rb["energy"]


def test_a_failing_run_is_a_result(tmp_path, monkeypatch):
    run = mc_run("random", 0, steps=2)
    bad = StudyRun(**{**run.to_dict(), "ic": "random", "scenario": "no-such-scenario"})
    res = compute_run(bad)
    assert res["status"].startswith("error: ScenarioError")


def test_interrupted_study_keeps_finished_runs_and_resumes(tmp_path):
    from trajopt.sweep import SweepError, SweepInterrupted, run_tasks

    runs = studies.MonteCarloSettings(n=4, per_class=1, steps=3).runs(
        [studies.Method("gradient", "gradient")]
    )
    calls = []

    def interrupted(run):
        if len(calls) == 2:
            raise KeyboardInterrupt  # what the signal guard turns SIGINT/SIGTERM into
        calls.append(run.id)
        return compute_run(run)

    with pytest.raises(SweepInterrupted, match="2 of 4 runs finished") as exc:
        run_tasks(runs, tmp_path, interrupted, progress=False, desc="study")
    assert exc.value.finished == 2
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == sorted(
        f"{i}.json" for i in calls
    )

    def broken(run):
        raise OSError("disk on fire")

    with pytest.raises(SweepError, match=r"disk on fire.*2 of 4 runs finished"):
        run_tasks(runs, tmp_path, broken, progress=False, desc="study")
    _, computed, skipped = run_tasks(runs, tmp_path, compute_run, progress=False)
    assert sorted(skipped) == sorted(calls) and len(computed) == 2
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]


def test_horizon_findings_count_runs_that_raised():
    """Regression: the sentences counted only completed runs ("2/2 reached") while the table
    said 2/3; a run that raised is one that did not reach 1e-6."""
    settings = studies.HorizonSettings.make(tiny_cfg(), horizons=(1,))
    ok = {"controller": "mpc", "horizon": 1, "status": "ok", "median_step_s": 0.01}
    records = [
        {**ok, "steps_to_1e-6": 30},
        {**ok, "steps_to_1e-6": 40},
        {"controller": "mpc", "horizon": 1, "status": "error: ValueError: boom"},
    ]
    text = " ".join(studies.core._horizon_findings(records, settings, ["mpc"]))
    assert "H=1: 2/3 reached 1e-6 (1 raised) (median 35 steps)" in text
