"""The studies (trajopt.studies): initial-condition generators against independent oracles
(scipy's rotation angle, numpy's SVD), the stall rule on synthetic records, the returned
structure with tiny grids, resume without recomputation, joblib giving the in-process numbers,
the registry, and a small horizon study and Monte Carlo pinned to the numbers of the pipeline
they were first computed on."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from trajopt import studies
from trajopt.errors import InputError
from trajopt.runs import RunRecord, RunSpec, RunStore, compute
from trajopt.scenario import random_rigid
from trajopt.simulate import simulate
from trajopt.studies import (
    COLLINEAR_OFFSET,
    IC_CLASSES,
    MIN_START_DISTANCE,
    NEAR_PI_DELTA,
    Method,
    StudyConfig,
    build_controller,
    build_scenario,
    centred_singular_values,
    ic_generator,
    near_collinear_positions,
    near_pi_rotations,
)
from trajopt.studies.outcomes import count_outcomes


def tiny_cfg(**over) -> StudyConfig:
    return StudyConfig(**{"quick": True, "jobs": 1, **over})


def mc_spec(ic: str, index: int, method: str = "gradient", steps: int = 5, **over) -> RunSpec:
    ctrl = {"ipopt-ms3": "ipopt"}.get(method, method)
    fields = {
        "scenario": "random-rigid-4",
        "seed": 0,
        "controller": ctrl,
        "horizon": 1 if ctrl in ("mpc", "ipopt") else None,
        "options": (("starts", 3),) if method == "ipopt-ms3" else (),
        "steps": steps,
        "stop_tol": studies.SUCCESS_TOL,
        "ic": ic,
        "index": index,
        "ic_seed": 0,
    }
    fields.update(over)
    return RunSpec(**fields)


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
        near_pi = build_scenario(mc_spec("near-pi", index))
        rel = np.swapaxes(near_pi.desired_rotations, -1, -2) @ near_pi.rotations
        assert np.all(np.abs(Rotation.from_matrix(rel).magnitude() - math.pi) < 1e-2)
        assert np.allclose(near_pi.desired_bearings, target.desired_bearings)

        for ic in ("near-collinear", "near-pi-collinear"):
            col = build_scenario(mc_spec(ic, index))
            sv = centred_singular_values(col.positions)
            assert sv[2] <= sv[1] <= COLLINEAR_OFFSET * math.sqrt(4)
        rel = np.swapaxes(col.desired_rotations, -1, -2) @ col.rotations
        assert np.all(np.abs(Rotation.from_matrix(rel).magnitude() - math.pi) < 1e-2)

        rnd = build_scenario(mc_spec("random", index))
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


# ------------------------------------------------------------------------------- outcomes, rules
def synthetic(errors, statuses=None, stop_reason="steps", status="ok") -> RunRecord:
    """A record of a run with this bearing-error series (every solve optimal by default)."""
    k = len(errors) - 1
    statuses = statuses or ["optimal"] * k
    assert len(statuses) == k
    spec = RunSpec(scenario="random-rigid-4", seed=0, controller="gradient", code="")
    counts = {s: statuses.count(s) for s in set(statuses)}
    return RunRecord(
        spec=spec,
        status=status,
        steps_run=k,
        stop_reason=stop_reason,
        final_error=float(errors[-1]),
        min_error=float(min(errors)),
        status_counts=counts,
        failures=k - counts.get("optimal", 0),
        error_series=tuple(float(e) for e in errors),
    )


def test_outcomes():
    flat = [1.0] * 10 + [0.2] * 30
    assert studies.outcome(synthetic(flat)) == "stalled"
    nearly_flat = list(0.2 * 0.9997 ** np.arange(40))  # 0.75% down over 25 steps
    assert studies.outcome(synthetic(nearly_flat)) == "stalled"
    slow = list(0.2 * 0.999 ** np.arange(40))  # 2.5% down over 25 steps: still moving
    assert studies.outcome(synthetic(slow)) == "slow"
    with_failure = ["optimal"] * 38 + ["solver_error"]  # 39 steps
    assert studies.outcome(synthetic(flat, with_failure)) == "solver failures"
    assert studies.outcome(synthetic(flat[:-1] + [1e-7])) == "converged"
    assert studies.outcome(synthetic([1.0] * 10)) == "slow"  # shorter than the window: no stall
    assert studies.outcome(synthetic(flat, stop_reason="collision: step 3 ...")) == "collision"
    assert studies.outcome(synthetic(flat[:-1] + [1e-7], status="error: boom")) == "error"
    assert count_outcomes([synthetic(flat), synthetic(slow), synthetic(flat)]) == {
        "stalled": 2,
        "slow": 1,
    }


def test_failure_upper_bound():
    # none failed: the closed form 1 - 0.05^(1/n) (about 3/n, the rule of three)
    assert studies.failure_upper_bound(0, 100) == pytest.approx(1 - 0.05 ** (1 / 100), rel=1e-9)
    # k failed: P(Binomial(n, ub) <= k) = 0.05 at the bound (scipy's binomial cdf as the oracle)
    from scipy.stats import binom

    ub = studies.failure_upper_bound(3, 120)
    assert binom.cdf(3, 120, ub) == pytest.approx(0.05, rel=1e-6)
    assert studies.failure_upper_bound(5, 5) == 1.0


def test_disagreements():
    converged = synthetic([1.0] * 39 + [1e-7])
    stalled = synthetic([1.0] * 10 + [0.2] * 30)
    slow = synthetic(list(0.2 * 0.999 ** np.arange(40)))
    raised = synthetic([1.0, 1e-7], status="error: boom")
    by_ic = {
        ("random", 0): {"mpc": converged, "ipopt": stalled},
        ("random", 1): {"mpc": converged, "ipopt": slow},
        ("near-pi", 0): {"mpc": stalled, "ipopt": converged},
        ("near-pi", 1): {"mpc": converged, "ipopt": converged},
        ("near-pi", 2): {"mpc": raised, "ipopt": slow},
    }
    d = studies.disagreements(by_ic, "mpc", "ipopt")
    assert d.a_only == [("random", 0), ("random", 1)]
    assert d.b_only == [("near-pi", 0)]
    assert d.b_stalled == [("random", 0)] and d.a_stalled == [("near-pi", 0)]
    assert d.counts()["mpc ok, ipopt stalled"] == 1 and d.total == 3


def test_run_is_a_pure_function_of_its_spec():
    spec = mc_spec("near-pi", 1, method="greedy", steps=4)
    first, _ = compute(spec)
    again, _ = compute(spec)  # same process, after another run: same numbers to the last bit
    direct = simulate(build_scenario(spec), build_controller(spec), steps=4,
                      stop_tol=studies.SUCCESS_TOL)  # fmt: skip
    assert first.status == again.status == "ok"
    assert first.error_series == again.error_series == tuple(direct.bearing_error)
    assert first.energy == again.energy == direct.cost_energy
    # the record's tightness is the trajectory's per-step info, aggregated
    ranks = [i["lift_rank_max"] for i in direct.info]
    assert first.max_lift_rank == max(ranks)
    assert first.rank_one_fraction == sum(r == 1 for r in ranks) / len(ranks)
    assert first.max_so3_distance == max(i["so3_distance"] for i in direct.info)


# ------------------------------------------------------------------------------- the studies
def check_result(res, shown: set[str], csv_only: set[str], tmp_path):
    """A StudyResult with these tables by key; short findings; it saves as CSV + JSON."""
    assert isinstance(res, studies.StudyResult)
    assert {t.key for t in res.tables} == shown and {t.key for t in res.csv_only} == csv_only
    for key in shown | csv_only:
        t = res.table(key)
        assert t.csv == f"{key}.csv"
    with pytest.raises(InputError, match="no table 'nope'"):
        res.table("nope")
    assert 1 <= len(res.findings) <= 3
    for sentence in res.findings:  # plain short sentences, one fact each
        assert sentence.endswith(".") and len(sentence) < 260, sentence
    json.dumps(res.summary)  # JSON-serialisable for report-summary.json
    paths = res.save(tmp_path / "saved")
    names = {p.name for p in paths}
    assert {f"{k}.csv" for k in shown | csv_only} | {"result.json"} <= names
    assert {f"{f.key}.svg" for f in res.figures} <= names
    saved = json.loads((tmp_path / "saved" / "result.json").read_text())
    assert saved["findings"] == res.findings and saved["summary"] == json.loads(
        json.dumps(res.summary)
    )
    for key in shown | csv_only:
        with (tmp_path / "saved" / f"{key}.csv").open(newline="") as fh:
            rows = list(csv.reader(fh))
        assert rows[0] == list(res.table(key).columns)
        assert len(rows) == 1 + len(res.table(key).rows)


def test_horizon_study_structure_and_resume(tmp_path):
    cfg = tiny_cfg()
    kw = {"horizons": (1,), "scenarios": (("random-rigid-4", 0),), "steps": 3}
    res = studies.horizon_study(cfg, out_dir=tmp_path, **kw)
    check_result(res, {"horizon_summary", "horizon_tightness"}, {"horizon_runs"}, tmp_path)
    assert len(res.figures) == 1
    runs = res.table("horizon_runs")
    rows = {r[1]: dict(zip(runs.columns, r, strict=True)) for r in runs.rows}
    assert set(rows) == {"mpc", "ipopt"}
    for r in rows.values():
        assert r["scenario"] == "random-rigid-4 s0" and r["H"] == 1 and r["steps run"] == 3
        assert r["status"] == "ok" and 0 < r["energy"] < r["total cost"]
        assert r["median step [ms]"] > 0 and r["worst step [ms]"] >= r["median step [ms]"]
    assert rows["mpc"]["max lift rank"] is not None  # ConvexMPC reports its lifts
    assert rows["ipopt"]["max lift rank"] is None  # no lift in the nonconvex MPC
    assert res.summary["computed"] == 2 and res.summary["skipped"] == 0
    study = tmp_path / "studies" / "horizon"
    assert (study / "runs" / "random-rigid-4__s0__mpc__H1.json").is_file()
    with (study / "runs.csv").open(newline="") as fh:
        every = list(csv.DictReader(fh))
    assert [r["id"] for r in every] == [
        "random-rigid-4__s0__mpc__H1",
        "random-rigid-4__s0__ipopt__H1",
    ]
    assert float(every[0]["first_step_s"]) > 0 and int(every[0]["steps"]) == 3

    again = studies.horizon_study(cfg, out_dir=tmp_path, **kw)
    assert again.summary["computed"] == 0 and again.summary["skipped"] == 2
    assert again.table("horizon_runs").rows == runs.rows

    # a stored run computed by other library code is recomputed, never reused
    path = study / "runs" / "random-rigid-4__s0__mpc__H1.json"
    rec = json.loads(path.read_text())
    assert rec["spec"]["code"] == studies.code_fingerprint() != ""
    rec["spec"]["code"] = "0123456789abcdef"
    path.write_text(json.dumps(rec))
    third = studies.horizon_study(cfg, out_dir=tmp_path, **kw)
    assert third.summary["computed"] == 1 and third.summary["skipped"] == 1
    assert json.loads(path.read_text())["spec"]["code"] == studies.code_fingerprint()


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
    shown = {
        "monte_carlo_summary",
        "monte_carlo_classes",
        "monte_carlo_disagreements",
        "monte_carlo_failures",
    }
    check_result(res, shown, {"monte_carlo_by_class", "monte_carlo_runs"}, tmp_path)
    runs_table = res.table("monte_carlo_runs")
    runs = [dict(zip(runs_table.columns, r, strict=True)) for r in runs_table.rows]
    assert len(runs) == 2 * 4  # 2 initial conditions x (mpc, ipopt, ipopt-ms3, gradient)
    assert {r["method"] for r in runs} == {"mpc", "ipopt", "ipopt-ms3", "gradient"}
    for r in runs:
        assert r["outcome"] in studies.OUTCOMES and r["outcome"] != "error"
        assert r["steps run"] <= 3 and r["initial error"] > 0
        assert (r["outcome"] == "converged") == (r["final error"] < studies.SUCCESS_TOL)
    with (tmp_path / "studies" / "monte_carlo" / "runs.csv").open(newline="") as fh:
        every = list(csv.DictReader(fh))
    assert len(every) == 8 and all(r["status"] == "ok" for r in every)
    assert {r["options"] for r in every if r["controller"] == "ipopt"} == {"", '{"starts":3}'}
    near_pi = [r for r in every if r["ic"] == "near-pi"]
    assert all(abs(float(r["initial_max_angle"]) - math.pi) < 1e-2 for r in near_pi)
    collinear = [r for r in every if r["ic"] == "near-collinear"]
    assert all(float(r["initial_sv2_ratio"]) < 0.1 for r in collinear)
    assert [r[0] for r in res.table("monte_carlo_summary").rows] == [
        "mpc",
        "ipopt",
        "ipopt-ms3",
        "gradient",
    ]
    assert len(res.table("monte_carlo_by_class").rows) == 4 * 3  # methods x (2 classes + all)
    assert res.table("monte_carlo_failures").rows == []  # every run completed, every solve ok
    assert any("greedy" in p and "Not run" in p for p in res.text)
    assert any("globally optimal convergence" in p for p in res.text)
    rates = res.summary["success_rate"]
    assert set(rates) == {"mpc", "ipopt", "ipopt-ms3", "gradient"}
    for lab, per in rates.items():  # the rates are the classes table's counts
        row = next(r for r in res.table("monte_carlo_classes").rows if r[0] == lab)
        for cls, cell in zip(kw["classes"], row[1:], strict=True):
            k, n = map(int, cell.split("/"))
            assert per[cls] == k / n
    assert res.summary["computed"] == 8 and len(res.figures) == 2

    again = studies.monte_carlo(cfg, out_dir=tmp_path, **kw)
    assert again.summary["computed"] == 0 and again.summary["skipped"] == 8


def test_partial_directory_recomputes_only_the_missing_run(tmp_path):
    cfg = tiny_cfg()
    settings = studies.MonteCarloSettings(n=4, per_class=2, steps=5)
    specs = [s for _, s in settings.runs([Method("gradient", "gradient")])]
    batch = studies.run_study(specs, tmp_path, cfg, "t")
    assert len(batch.computed) == len(specs) == 2 * len(IC_CLASSES)
    victim = specs[3]
    (tmp_path / "runs" / f"{victim.id}.json").unlink()
    batch = studies.run_study(specs, tmp_path, cfg, "t")
    assert batch.computed == [victim.id] and len(batch.skipped) == len(specs) - 1
    assert [r.id for r in batch.records] == [s.id for s in specs]


def test_joblib_processes_give_the_in_process_numbers(tmp_path):
    methods = [
        Method("gradient", "gradient"),
        Method("greedy", "greedy"),
        Method("ipopt-ms3", "ipopt", 1, (("starts", 3),)),
    ]
    settings = studies.MonteCarloSettings(n=4, per_class=1, steps=3, classes=("near-pi",))
    specs = [s for _, s in settings.runs(methods)]
    a = studies.run_study(specs, tmp_path / "a", tiny_cfg(), "a")
    b = studies.run_study(specs, tmp_path / "b", tiny_cfg(jobs=2), "b")
    assert sorted(b.computed) == sorted(s.id for s in specs)
    for ra, rb in zip(a.records, b.records, strict=True):
        assert ra.error_series == rb.error_series and ra.energy == rb.energy


def test_a_failing_run_is_a_result():
    record, traj = compute(mc_spec("random", 0, steps=2, scenario="no-such-scenario"))
    assert record.status.startswith("error: ScenarioError") and traj is None
    assert record.final_error is None and record.steps_run is None


def test_interrupted_study_keeps_finished_runs_and_resumes(tmp_path, monkeypatch):
    from trajopt.runs import RunError, RunInterrupted, worker

    specs = [
        s
        for _, s in studies.MonteCarloSettings(n=4, per_class=1, steps=3).runs(
            [Method("gradient", "gradient")]
        )
    ]
    calls = []
    real = worker.compute

    def interrupted(spec, progress=False):
        if len(calls) == 2:
            raise KeyboardInterrupt  # what the signal guard turns SIGINT/SIGTERM into
        calls.append(spec.id)
        return real(spec, progress)

    monkeypatch.setattr(worker, "compute", interrupted)
    with pytest.raises(RunInterrupted, match="2 of 4 runs finished") as exc:
        studies.run_study(specs, tmp_path, tiny_cfg(), "study")
    assert exc.value.finished == 2
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == sorted(
        f"{i}.json" for i in calls
    )

    def broken(spec, progress=False):
        raise OSError("disk on fire")

    monkeypatch.setattr(worker, "compute", broken)
    with pytest.raises(RunError, match=r"disk on fire.*2 of 4 runs finished"):
        studies.run_study(specs, tmp_path, tiny_cfg(), "study")
    monkeypatch.setattr(worker, "compute", real)
    batch = studies.run_study(specs, tmp_path, tiny_cfg(), "study")
    assert sorted(batch.skipped) == sorted(calls) and len(batch.computed) == 2
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]


def test_horizon_findings_count_runs_that_raised():
    """Regression: the sentences counted only completed runs ("2/2 reached") while the table
    said 2/3; a run that raised is one that did not reach 1e-6."""
    settings = studies.HorizonSettings.make(tiny_cfg(), horizons=(1,))

    def rec(status, steps_to):
        spec = RunSpec(scenario="random-rigid-4", seed=0, controller="mpc", horizon=1, code="")
        return RunRecord(spec=spec, status=status, steps_to_1e_6=steps_to, median_step_s=0.01)

    records = [rec("ok", 30), rec("ok", 40), rec("error: ValueError: boom", None)]
    text = " ".join(studies.horizon.horizon_findings(records, settings, ["mpc"]))
    assert "ConvexMPC in 2 of 3 runs (1 raised)" in text
    assert "ConvexMPC at H = 1 (35 steps)" in text


# ------------------------------------------------------------------------------- configuration
def test_every_registered_study_keeps_its_runs_under_its_name(tmp_path):
    """``trajopt study NAME`` writes into DIR/studies/NAME: the registry's name, the study's
    own directory and its result's name agree (one entry adds a study)."""
    cfg = tiny_cfg(controllers=("gradient",))
    both = tiny_cfg(controllers=("ipopt", "mpc"))  # the trap search needs both or runs nothing
    small = {
        "horizon": {"horizons": (1,), "scenarios": (("random-rigid-4", 0),), "steps": 2},
        "monte_carlo": {"n": 4, "per_class": 1, "classes": ("random",), "steps": 2},
        "plan-quality": {"scenarios": (("random-rigid-4", 0),), "horizons": (2,),
                         "record_steps": (0,)},
        "time-to-formation": {"horizons": (1,), "trust_radii": (), "tradeoff_horizon": 1,
                              "steps": 2},
        "monte-carlo-7": {"n": 4, "targets": 1, "horizons": (1,), "steps": 2},
        "second-order": {"horizons": (1,), "scenarios": (("random-rigid-4", 0),), "steps": 2},
        "trap-search": {"n": 4, "families": ("flip-z",), "per_family": 1, "hunts": (),
                        "steps": 2, "confirm_steps": 3},
    }  # fmt: skip
    assert set(studies.STUDIES) == set(small)
    for name, entry in studies.STUDIES.items():
        res = studies.registry.run(
            name, both if name in ("trap-search", "plan-quality") else cfg, tmp_path, **small[name]
        )
        assert res.name == name and entry.help
        assert (tmp_path / "studies" / name).is_dir()
    with pytest.raises(
        InputError, match="unknown study 'nope'.*horizon, monte_carlo, plan-quality"
    ):
        studies.registry.get("nope")


def test_the_reports_configuration_is_a_study_configuration():
    """The report hands its own configuration to the studies (trajopt.studies never imports
    trajopt.report): it must have every attribute a study reads."""
    from trajopt import report

    cfg = report.ReportConfig.make(True, progress=False)
    assert isinstance(cfg, studies.StudySettings)
    assert not isinstance(object(), studies.StudySettings)


# ------------------------------------------------------------------------------ pinned numbers
#: A small horizon study (random_rigid(4, 0), H in (1, 3), 40 steps) and a small Monte Carlo
#: (4 agents, one initial condition per class, H = 1, 50 steps), as computed by the study
#: pipeline that came before trajopt.runs: steps run, stop reason, steps to 1e-6 (exact), then
#: final error, total cost and energy (1e-9 relative); the Monte Carlo rows start with the
#: outcome. A change of a controller's numerics changes them, and they are recorded again
#: (commit message: which change, and that the outcomes are otherwise the same).
# fmt: off
PINNED_HORIZON = {  # (controller, H): values
    ("ipopt", 1): (
        40, "steps", None,
        2.4670892343785407e-05, 7.340175366615529, 0.12884053145208138,
    ),
    ("ipopt", 3): (
        40, "steps", 39,
        2.418435939137831e-07, 7.1468405194260995, 0.15932929217032782,
    ),
    ("mpc", 1): (
        40, "steps", None,
        0.0004823748306639942, 7.5883105905648245, 0.12413919290130103,
    ),
    ("mpc", 3): (
        40, "steps", 39,
        2.393786416303219e-07, 7.905282027688547, 0.1389486724945649,
    ),
}
PINNED_MONTE_CARLO = {  # (class, method): outcome, values
    ("near-collinear", "dmpc"): (
        "converged", 49, "converged", 49,
        8.372646582980351e-07, 5.193448630696387, 0.08879973364947186,
    ),
    ("near-collinear", "gradient"): (
        "stalled", 50, "steps", None,
        0.22622544823215246, 6.919621847563876, 0.09832459352267342,
    ),
    ("near-collinear", "greedy"): (
        "slow", 50, "steps", None,
        2.3221008017909196e-06, 5.250972471057224, 0.08497293520475567,
    ),
    ("near-collinear", "ipopt"): (
        "converged", 45, "converged", 45,
        7.934399915604169e-07, 4.777673545565455, 0.08527626247688043,
    ),
    ("near-collinear", "ipopt-ms3"): (
        "converged", 45, "converged", 45,
        7.934017026613005e-07, 4.777672095978162, 0.08527633490974952,
    ),
    ("near-collinear", "mpc"): (
        "converged", 48, "converged", 48,
        8.050045776089365e-07, 5.191066868535668, 0.08878610053774592,
    ),
    ("near-pi", "dmpc"): (
        "slow", 50, "steps", None,
        5.484347221395882e-06, 9.898934678156976, 0.12941478229090106,
    ),
    ("near-pi", "gradient"): (
        "slow", 50, "steps", None,
        0.06407420984109656, 12.911687647980887, 0.08047021283855424,
    ),
    ("near-pi", "greedy"): (
        "slow", 50, "steps", None,
        0.00016903023449533775, 10.634434642246324, 0.13739324788726598,
    ),
    ("near-pi", "ipopt"): (
        "slow", 50, "steps", None,
        6.136983643814227e-06, 9.665383433303225, 0.1357448553187339,
    ),
    ("near-pi", "ipopt-ms3"): (
        "slow", 50, "steps", None,
        6.136977607495671e-06, 9.665383278211022, 0.13574486767341448,
    ),
    ("near-pi", "mpc"): (
        "slow", 50, "steps", None,
        5.953794588864254e-06, 9.8875985639603, 0.12924323660682657,
    ),
    ("near-pi-collinear", "dmpc"): (
        "converged", 39, "converged", 39,
        8.393263006103372e-07, 5.687940640047039, 0.09603260642821967,
    ),
    ("near-pi-collinear", "gradient"): (
        "slow", 50, "steps", None,
        0.0025748488003330097, 6.64457466910619, 0.06391838292762438,
    ),
    ("near-pi-collinear", "greedy"): (
        "converged", 47, "converged", 47,
        9.820244467799933e-07, 6.903559598762697, 0.1015023789135503,
    ),
    ("near-pi-collinear", "ipopt"): (
        "converged", 49, "converged", 49,
        7.674984693262953e-07, 5.127487969296979, 0.09438342612030666,
    ),
    ("near-pi-collinear", "ipopt-ms3"): (
        "converged", 49, "converged", 49,
        7.674984693262953e-07, 5.127487969296979, 0.09438342612030666,
    ),
    ("near-pi-collinear", "mpc"): (
        "converged", 47, "converged", 47,
        8.862202699602947e-07, 5.4678003265071755, 0.09484776919770681,
    ),
    ("random", "dmpc"): (
        "converged", 48, "converged", 48,
        7.252344261516233e-07, 10.265099155864037, 0.15392528078299347,
    ),
    ("random", "gradient"): (
        "slow", 50, "steps", None,
        0.01786954904578553, 12.437717669352903, 0.09585981263724326,
    ),
    ("random", "greedy"): (
        "slow", 50, "steps", None,
        1.610674627662748e-05, 8.873843740772575, 0.14159150843883472,
    ),
    ("random", "ipopt"): (
        "slow", 50, "steps", None,
        1.8688914087570763e-06, 8.186720856535437, 0.13835862668153923,
    ),
    ("random", "ipopt-ms3"): (
        "slow", 50, "steps", None,
        1.868891467894781e-06, 8.186720695026615, 0.13835865534890657,
    ),
    ("random", "mpc"): (
        "converged", 49, "converged", 49,
        8.026630656742035e-07, 10.303984484260335, 0.15707672749511375,
    ),
}
# fmt: on


def _assert_pinned(got: dict, pinned: dict) -> None:
    assert sorted(got) == sorted(pinned)
    for key, want in pinned.items():
        have = got[key]
        assert have[:-3] == want[:-3], key
        for a, b in zip(have[-3:], want[-3:], strict=True):
            assert a == pytest.approx(b, rel=1e-9, abs=0), key


def test_small_studies_give_the_pinned_numbers(tmp_path):
    """The same seeds give the same outcomes, steps and costs as the pipeline they were
    recorded on (exact on outcomes and steps, 1e-9 relative on errors and costs)."""
    cfg = tiny_cfg()
    grid = {"horizons": (1, 3), "scenarios": (("random-rigid-4", 0),), "steps": 40}
    design = {"n": 4, "per_class": 1, "steps": 50, "horizon": 1}
    studies.horizon_study(cfg, out_dir=tmp_path, **grid)
    studies.monte_carlo(cfg, out_dir=tmp_path, **design)

    def values(r: RunRecord) -> tuple:
        return (r.steps_run, r.stop_reason, r.steps_to_1e_6, r.final_error, r.total_cost, r.energy)

    store = RunStore(tmp_path / "studies" / "horizon")
    specs = studies.HorizonSettings.make(cfg, **grid).specs(["mpc", "ipopt"])
    got = {(s.controller, s.horizon): values(store.read(s)) for s in specs}
    _assert_pinned(got, PINNED_HORIZON)

    store = RunStore(tmp_path / "studies" / "monte_carlo")
    settings = studies.MonteCarloSettings.make(cfg, **design)
    got = {}
    for label, spec in settings.runs(settings.methods()):
        rec = store.read(spec)
        got[(spec.ic, label)] = (studies.outcome(rec), *values(rec))
    _assert_pinned(got, PINNED_MONTE_CARLO)
