"""The run pipeline (trajopt.runs): specs and their ids, records and their JSON round trip against
the trajectory they summarise, the store's reuse rule, and the driver's bookkeeping. Real
signals, killed workers and Dask are exercised through sweeps in test_sweep.py."""

from __future__ import annotations

import dataclasses
import fcntl
import json
import math

import numpy as np
import pytest

from trajopt.controllers import BearingGradient
from trajopt.errors import InputError
from trajopt.runs import (
    COLUMNS,
    RunError,
    RunRecord,
    RunSpec,
    RunStore,
    build_scenario,
    compute,
    run_specs,
    worker,
)
from trajopt.scenario import paper_rigid, random_rigid
from trajopt.simulate import simulate


def spec_of(**over) -> RunSpec:
    return RunSpec(**{"scenario": "random-rigid-4", "seed": 0, "controller": "gradient",
                      "steps": 4, **over})  # fmt: skip


# ------------------------------------------------------------------------------------- specs
@pytest.mark.parametrize(
    ("fields", "run_id"),
    [
        ({}, "random-rigid-4__s0__gradient"),
        ({"controller": "mpc", "horizon": 5}, "random-rigid-4__s0__mpc__H5"),
        (
            {"controller": "mpc", "options": {"trust_radius": 1.0, "backend": "cvxpy"}},
            "random-rigid-4__s0__mpc__backend-cvxpy__trust_radius-1.0",
        ),
        (
            {"ic": "near-pi", "index": 12, "ic_seed": 3},
            "random-rigid-4__s0__near-pi-i012-r3__gradient",
        ),
        ({"scenario": "/tmp/my team.toml", "seed": None}, "my_team__gradient"),
    ],
)
def test_spec_id_and_json_round_trip(fields, run_id):
    spec = spec_of(**fields)
    assert spec.id == run_id
    back = RunSpec.from_dict(json.loads(json.dumps(spec.to_dict())))
    assert back == spec and back.id == spec.id and hash(back) == hash(spec)


def test_spec_options_are_sorted_pairs_and_part_of_equality():
    a = spec_of(controller="ipopt", options={"starts": 3, "max_iter": 50})
    b = spec_of(controller="ipopt", options=[("max_iter", 50), ("starts", 3)])
    assert a == b and a.options == (("max_iter", 50), ("starts", 3))
    assert a != spec_of(controller="ipopt", options={"starts": 4, "max_iter": 50})
    assert spec_of().code  # the fingerprint of this code by default
    assert spec_of() != spec_of(code="0123456789abcdef")


@pytest.mark.parametrize(
    ("fields", "needle"),
    [
        ({"controller": "pid"}, "unknown controller 'pid'"),
        ({"horizon": 3}, "controller 'gradient' takes no horizon"),
        ({"seed": -1}, "'seed' must be >= 0"),
        ({"seed": 1.5}, "'seed' must be an integer"),
        ({"steps": True}, "'steps' must be an integer"),
        ({"stop_tol": -1.0}, "'stop_tol' must be a number >= 0"),
        ({"options": {"k": [1, 2]}}, "options: 'k' must be a number"),
        ({"options": {"k": math.inf}}, "options: 'k' must be finite"),
        ({"options": [("k", 1), ("k", 2)]}, "options: 'k' given twice"),
        ({"ic": "near-pi"}, "needs index and ic_seed"),
        ({"index": 3}, "belong to an initial condition"),
        ({"scenario": " "}, "'scenario' must be a non-empty string"),
    ],
)
def test_bad_spec_is_refused_naming_the_field(fields, needle):
    with pytest.raises(InputError, match=needle):
        spec_of(**fields)


def test_spec_from_dict_refuses_missing_and_unknown_fields():
    d = spec_of().to_dict()
    with pytest.raises(InputError, match=r"missing fields \['code'\]"):
        RunSpec.from_dict({k: v for k, v in d.items() if k != "code"})
    with pytest.raises(InputError, match=r"unknown fields \['colour'\]"):
        RunSpec.from_dict({**d, "colour": 1})


def test_scenario_file_changed_since_the_spec_is_refused(tmp_path):
    import hashlib

    path = paper_rigid(0).save(tmp_path / "s.toml")
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    spec = spec_of(scenario=str(path), seed=None, scenario_sha256=sha)
    assert build_scenario(spec).n == 7
    paper_rigid(1).save(path)
    record, traj = compute(spec)
    assert traj is None and record.status.startswith("error: InputError: scenario file")
    assert "changed since the runs were configured" in record.status


# ----------------------------------------------------------------------------------- records
def test_record_is_its_trajectory_summarised():
    """Against the trajectory itself: costs, steps and controller time to each tolerance (sums
    of the step times), step 0 apart from the later steps' median and maximum, the local
    rate."""
    spec = spec_of(controller="mpc", horizon=2, steps=50, stop_tol=1e-8)
    record, traj = compute(spec)
    oracle = simulate(random_rigid(4, 0), BearingGradient(), steps=1)  # another run: a foil
    assert record.ok and traj is not None and oracle.n_steps == 1
    assert record.final_error == traj.final_error and record.energy == traj.cost_energy
    assert record.total_cost == traj.total_cost and record.steps_run == traj.n_steps
    t = np.asarray(traj.solve_time)
    for tol, steps, secs in (
        (1e-3, record.steps_to_1e_3, record.solve_s_to_1e_3),
        (1e-6, record.steps_to_1e_6, record.solve_s_to_1e_6),
    ):
        k = int(np.argmax(traj.bearing_error < tol))
        assert traj.bearing_error[k] < tol <= traj.bearing_error[k - 1]
        assert steps == k and secs == pytest.approx(t[:k].sum(), rel=1e-12)
    assert record.first_step_s == t[0]
    assert record.median_step_s == pytest.approx(float(np.median(t[1:])), rel=1e-15)
    assert record.max_step_s == t[1:].max() and record.total_step_s == pytest.approx(t.sum())
    assert record.local_rate == traj.local_rate() and 0 < record.local_rate < 1
    assert record.error_series == tuple(traj.bearing_error)
    assert record.status_counts == {"optimal": traj.n_steps} and record.failures == 0
    assert record.wall_s >= record.total_step_s and record.cpu_s > 0


def test_record_round_trips_exactly_through_strict_json():
    record, _ = compute(spec_of())
    odd = dataclasses.replace(record, energy=math.inf, local_rate=math.nan, warnings=2,
                              warning_messages=("UserWarning: x (x2)",))  # fmt: skip
    text = json.dumps(odd.to_dict(), allow_nan=False)  # strict JSON
    back = RunRecord.from_dict(json.loads(text))
    assert back.energy == math.inf and math.isnan(back.local_rate)
    assert dataclasses.replace(back, local_rate=0.0) == dataclasses.replace(odd, local_rate=0.0)
    assert RunRecord.from_dict(record.to_dict()) == record


def test_record_from_dict_refuses_a_foreign_or_altered_file():
    d = compute(spec_of())[0].to_dict()
    with pytest.raises(InputError, match="is not its spec's"):
        RunRecord.from_dict({**d, "id": "other"})
    with pytest.raises(InputError, match=r"missing fields \['energy'\]"):
        RunRecord.from_dict({k: v for k, v in d.items() if k != "energy"})
    with pytest.raises(InputError, match="field 'final_error'"):
        RunRecord.from_dict({**d, "final_error": "small"})


def test_failed_record_has_no_metrics_and_row_has_every_column():
    record, traj = compute(spec_of(scenario="no-such-scenario"))
    assert traj is None and not record.ok and record.status.startswith("error: ScenarioError")
    assert record.steps_run is None and record.optimal_fraction is None
    ok, _ = compute(spec_of())
    for r in (record, ok):
        row = r.row()
        assert tuple(row)[: len(COLUMNS)] == COLUMNS
        assert "error_series" not in row and "warning_messages" not in row
    greedy, _ = compute(spec_of(controller="greedy", steps=2))
    assert greedy.row()["mean_iterations"] == greedy.info_means["iterations"] > 0


# ------------------------------------------------------------------------------------- store
def test_store_reuses_only_an_equal_spec_computed_by_that_code(tmp_path):
    store = RunStore(tmp_path)
    spec = spec_of()
    record, _ = compute(spec)
    store.write(record)
    assert store.read(spec) == record
    assert store.read(dataclasses.replace(spec, steps=5)) is None  # another spec, another id
    other_code = dataclasses.replace(spec, code="0123456789abcdef")
    assert store.read(other_code) is None and store.read_any(other_code) == record
    store.write(dataclasses.replace(record, code="0123456789abcdef"))  # computed elsewhere
    assert store.read(spec) is None
    store.path(spec).write_text('{"id": "random-rigid-4__s0')  # a partial file
    assert store.read(spec) is None and store.read_any(spec) is None


def test_store_lock_is_exclusive_between_holders_and_reentrant_within_one(tmp_path):
    store = RunStore(tmp_path)
    with store.lock(), store.lock():  # re-entrant: a sweep holds it around the driver
        with pytest.raises(RunError, match="another trajopt process is running"):
            with RunStore(tmp_path).lock():
                pass
    with open(tmp_path / ".lock", "a") as f:  # as another process would hold it
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(RunError, match="another trajopt process"):
            run_specs([spec_of()], tmp_path, progress=False)
    assert len(run_specs([spec_of()], tmp_path, progress=False).computed) == 1


def test_only_our_temp_files_are_removed(tmp_path):
    store = RunStore(tmp_path)
    (tmp_path / "runs").mkdir()
    (tmp_path / "trajectories").mkdir()
    ours = [tmp_path / "runs" / ".a.json.x1.tmp", tmp_path / "trajectories" / "b.npz.tmp.npz",
            tmp_path / ".runs.csv.x2.tmp"]  # fmt: skip
    mine = [tmp_path / "draft.tmp", tmp_path / ".notes.tmp", tmp_path / "runs" / "keep.txt"]
    for p in ours + mine:
        p.write_text("x")
    assert store.remove_stale_temp_files() == 3
    assert not any(p.exists() for p in ours) and all(p.exists() for p in mine)


# ------------------------------------------------------------------------------------ driver
def test_driver_refuses_duplicate_ids_and_bad_jobs(tmp_path):
    with pytest.raises(InputError, match="appears 2 times"):
        run_specs([spec_of(), spec_of()], tmp_path, progress=False)
    with pytest.raises(InputError, match="jobs must be an integer"):
        run_specs([spec_of()], tmp_path, jobs=0, progress=False)


def test_driver_reuses_retries_and_reports_what_it_replaced(tmp_path, monkeypatch):
    good, bad = spec_of(), spec_of(scenario="no-such-scenario")
    first = run_specs([good, bad], tmp_path, progress=False)
    assert first.computed == [good.id, bad.id] and first.failed == [bad.id]
    again = run_specs([good, bad], tmp_path, progress=False)
    assert again.computed == [] and again.skipped == [good.id, bad.id]
    retried = run_specs([good, bad], tmp_path, progress=False, retry_failed=True)
    assert retried.computed == [bad.id]
    # a spec for other code than this process runs: a recorded failure, never mislabelled
    other = dataclasses.replace(good, code="0123456789abcdef")
    replaced = run_specs([other], tmp_path, progress=False)
    assert replaced.replaced == [good.id] and replaced.computed == [good.id]
    assert replaced.records[0].status.startswith("error: CodeMismatch: this process runs")
    assert run_specs([good], tmp_path, progress=False).computed == [good.id]


def test_driver_recomputes_a_run_whose_trajectory_file_is_missing(tmp_path):
    spec = spec_of()
    run_specs([spec], tmp_path, progress=False)
    batch = run_specs([spec], tmp_path, progress=False, save_trajectories=True)
    assert batch.computed == [spec.id]
    path = RunStore(tmp_path).trajectory_path(spec)
    from trajopt.simulate import Trajectory

    assert Trajectory.load(path).final_error == batch.records[0].final_error
    assert run_specs([spec], tmp_path, progress=False, save_trajectories=True).computed == []


def test_a_fault_after_the_runs_counts_them_and_keeps_them(tmp_path):
    def after(records):
        raise OSError("disk on fire")

    with pytest.raises(RunError, match=r"disk on fire\); 1 of 1 runs finished .*resume"):
        run_specs([spec_of()], tmp_path, progress=False, after=after)
    assert run_specs([spec_of()], tmp_path, progress=False).skipped == [spec_of().id]


def test_worker_writes_the_run_file_the_moment_it_ends(tmp_path, monkeypatch):
    seen = []
    real = worker.compute

    def watching(spec, progress=False):
        seen.append(sorted(p.name for p in (tmp_path / "runs").glob("*.json")))
        return real(spec, progress)

    monkeypatch.setattr(worker, "compute", watching)
    specs = [spec_of(seed=s) for s in (0, 1, 2)]
    run_specs(specs, tmp_path, progress=False)
    assert seen == [[], [f"{specs[0].id}.json"], sorted(f"{s.id}.json" for s in specs[:2])]
