"""Sweeps: config validation (with a hypothesis fuzz), pure runs, atomic result files, resume,
interruption by SIGINT/SIGTERM and SIGKILL of a worker with real subprocesses, and Dask (the
pipeline under them, trajopt.runs, is tested on its own in test_runs.py)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trajopt import jsonio, sweep
from trajopt.controllers import CONTROLLERS, BearingGradient
from trajopt.errors import InputError
from trajopt.runs import faults
from trajopt.scenario import named, paper_rigid
from trajopt.simulate import simulate
from trajopt.sweep import (
    RunSpec,
    SweepConfig,
    SweepError,
    config_from_dict,
    load_config,
    run_spec,
    run_sweep,
)

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "MPLBACKEND": "Agg"}


def small_config(**over) -> SweepConfig:
    s = {
        "name": "t",
        "scenarios": ["paper-rigid", "random-rigid-4"],
        "seeds": [0, 1],
        "controllers": ["gradient"],
        "steps": 30,
    }
    s.update(over)
    return config_from_dict({"sweep": s}, source="test.toml")


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def files_state(runs: Path) -> dict[str, tuple[int, bytes]]:
    return {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in sorted(runs.iterdir())}


def assert_clean(out: Path) -> None:
    """No temp file anywhere; every result file is complete, valid JSON with its spec."""
    leftovers = [p for p in out.rglob("*") if p.name.endswith(".tmp") or ".tmp." in p.name]
    assert leftovers == []
    for p in (out / "runs").iterdir():
        assert p.suffix == ".json", p
        data = json.loads(p.read_text())  # raises on a partial file
        assert data["id"] == p.stem
        assert RunSpec.from_dict(data["spec"]).id == p.stem
        assert data["status"] == "ok"
        assert np.isfinite(data["final_error"])


# ---------------------------------------------------------------------- config
def test_example_config_grid():
    cfg = load_config(ROOT / "examples" / "sweep-small.toml")
    ids = [s.id for s in cfg.specs()]
    # 2 scenarios x 2 seeds x (gradient once + mpc at H = 1, 5)
    assert len(ids) == 12 == len(set(ids))
    assert "paper-rigid__s0__mpc__H5" in ids
    assert "random-rigid-5__s1__gradient" in ids
    assert not any("gradient__H" in i for i in ids)
    assert cfg.steps == 200 and cfg.stop_tol == 1e-9 and cfg.save_trajectories is False


def test_scenario_file_relative_to_config(tmp_path):
    (tmp_path / "sub").mkdir()
    paper_rigid(3).save(tmp_path / "sub" / "mine.toml")
    cfg_path = tmp_path / "study.toml"
    cfg_path.write_text(
        '[sweep]\nscenarios = ["sub/mine.toml", "paper"]\nseeds = [0, 1]\n'
        'controllers = ["gradient"]\nsteps = 5\n'
    )
    cfg = load_config(cfg_path)
    assert cfg.name == "study"
    ids = [s.id for s in cfg.specs()]
    # a file has its own initial state: one run, no seed
    assert ids == ["mine__gradient", "paper__s0__gradient", "paper__s1__gradient"]
    spec = cfg.specs()[0]
    assert Path(spec.scenario) == (tmp_path / "sub" / "mine.toml").resolve()
    r = run_spec(spec)
    assert r.status == "ok" and r.spec.seed is None
    oracle = simulate(paper_rigid(3), BearingGradient(), steps=5)
    assert r.final_error == oracle.final_error


@pytest.mark.parametrize(
    ("sweep_table", "needle"),
    [
        (
            {"scenarios": ["paper"], "controllers": ["gradient"], "colour": 1},
            "unknown key 'colour'",
        ),
        ({"scenarios": "paper", "controllers": ["gradient"]}, "'scenarios' must be a list"),
        ({"scenarios": [], "controllers": ["gradient"]}, "'scenarios' is an empty list"),
        ({"scenarios": ["paper"], "controllers": ["gradient", "pid"]}, "unknown controller 'pid'"),
        ({"scenarios": ["paper"], "controllers": [1]}, "'controllers' item 0 must be str"),
        ({"scenarios": ["paper"], "controllers": ["gradient"], "seeds": [0, "1"]}, "'seeds'"),
        ({"scenarios": ["paper"], "controllers": ["gradient"], "seeds": [-1]}, "'seeds'"),
        ({"scenarios": ["paper"], "controllers": ["gradient"], "seeds": [True]}, "'seeds'"),
        ({"scenarios": ["paper"], "controllers": ["mpc"], "horizons": [0]}, "'horizons'"),
        ({"scenarios": ["paper"], "controllers": ["mpc"], "horizons": [2, 2]}, "repeats"),
        ({"scenarios": ["paper"], "controllers": ["gradient"], "steps": 0}, "'steps'"),
        ({"scenarios": ["paper"], "controllers": ["gradient"], "steps": 2.5}, "'steps'"),
        ({"scenarios": ["paper"], "controllers": ["gradient"], "stop_tol": -1.0}, "'stop_tol'"),
        ({"scenarios": ["paper"], "controllers": ["gradient"], "stop_tol": "x"}, "'stop_tol'"),
        (
            {"scenarios": ["paper"], "controllers": ["gradient"], "save_trajectories": 1},
            "'save_trajectories'",
        ),
        ({"scenarios": ["paper"], "controllers": ["gradient"], "name": "a b"}, "'name'"),
        (  # the same parser and message as scenario.named (one parser since session 4)
            {"scenarios": ["random-rigid-2"], "controllers": ["gradient"]},
            "item 0: scenario 'random-rigid-2': N must be in 3..200",
        ),
        ({"scenarios": ["nope"], "controllers": ["gradient"]}, "unknown scenario 'nope'"),
        ({"scenarios": ["missing.toml"], "controllers": ["gradient"]}, "no such scenario file"),
        ({"controllers": ["gradient"]}, "missing key 'scenarios'"),
        ({"scenarios": ["paper"]}, "missing key 'controllers'"),
    ],
)
def test_config_errors_name_key_and_file(tmp_path, sweep_table, needle):
    with pytest.raises(InputError) as err:
        config_from_dict({"sweep": sweep_table}, source="study.toml", base_dir=tmp_path)
    assert needle in str(err.value)
    assert str(err.value).startswith("study.toml:")


def test_config_file_errors(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_config(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[sweep\nscenarios = [")
    with pytest.raises(InputError, match=r"bad\.toml: malformed TOML"):
        load_config(bad)
    other = tmp_path / "other.toml"
    other.write_text('[study]\nscenarios = ["paper"]\n')
    with pytest.raises(InputError, match="unknown table or key 'study'"):
        load_config(other)
    broken = tmp_path / "broken.toml"
    broken.write_text("positions = [[0.0, 0.0, 0.0]]\n")
    ref = tmp_path / "ref.toml"
    ref.write_text('[sweep]\nscenarios = ["broken.toml"]\ncontrollers = ["gradient"]\n')
    with pytest.raises(InputError, match=r"ref\.toml: key 'scenarios' item 0: .*broken\.toml"):
        load_config(ref)


_SCALARS = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(),
    st.text(max_size=12),
    st.datetimes(),
    st.sampled_from(
        ["paper", "paper-rigid", "random-rigid-4", "random-rigid-x", "x.toml", "scen.toml"]
        + list(CONTROLLERS)
    ),
)
_VALUES = st.recursive(
    _SCALARS,
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=3),
    max_leaves=8,
)
_PLAUSIBLE = st.fixed_dictionaries(
    {},
    optional={
        "name": st.sampled_from(["ok", "a b", ""]) | _SCALARS,
        "scenarios": st.lists(
            st.sampled_from(["paper", "paper-rigid", "random-rigid-3", "scen.toml", "no.toml"]),
            max_size=3,
        )
        | _VALUES,
        "seeds": st.lists(st.integers(-2, 4), max_size=3) | _VALUES,
        "controllers": st.lists(st.sampled_from([*CONTROLLERS, "pid"]), max_size=3) | _VALUES,
        "horizons": st.lists(st.integers(-1, 4), max_size=3) | _VALUES,
        "steps": st.integers(-1, 5) | _SCALARS,
        "stop_tol": st.floats() | _SCALARS,
        "save_trajectories": st.booleans() | _SCALARS,
    },
)
_DOCS = st.one_of(
    _PLAUSIBLE.map(lambda t: {"sweep": t}),
    st.dictionaries(
        st.sampled_from(sorted(sweep._CONFIG_KEYS)) | st.text(max_size=8), _VALUES, max_size=6
    ).map(lambda t: {"sweep": t}),
    st.dictionaries(st.text(max_size=8), _VALUES, max_size=3),
)


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(doc=_DOCS)
def test_fuzz_config_loader(tmp_path, doc):
    """Any dict of TOML-able values gives a config or a ValueError, never another exception."""
    scen = tmp_path / "scen.toml"
    if not scen.exists():
        paper_rigid(0).save(scen)
    try:
        cfg = config_from_dict(doc, source="fuzz.toml", base_dir=tmp_path)
    except ValueError as exc:
        assert str(exc).startswith("fuzz.toml")
        return
    specs = cfg.specs()
    assert specs and len({s.id for s in specs}) == len(specs)
    assert all(s.controller in CONTROLLERS for s in specs)


@settings(
    max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(text=st.text(max_size=200))
def test_fuzz_config_file_text(tmp_path, text):
    path = tmp_path / "f.toml"
    path.write_text(text, encoding="utf-8")
    try:
        load_config(path)
    except ValueError:
        pass


# ---------------------------------------------------------------------- runs and files
def test_run_spec_is_pure_and_matches_simulate():
    spec = RunSpec(scenario="random-rigid-4", seed=2, controller="gradient", steps=40,
                   stop_tol=1e-12)  # fmt: skip
    assert spec.id == "random-rigid-4__s2__gradient"
    a, b = run_spec(spec), run_spec(spec)
    row_a, row_b = a.row(), b.row()
    for key in row_a:
        if not sweep.is_timing_column(key):
            assert row_a[key] == row_b[key], key
    assert a.error_series == b.error_series
    traj = simulate(named("random-rigid-4", 2), BearingGradient(), steps=40, stop_tol=1e-12)
    assert a.status == "ok"
    assert a.final_error == traj.final_error
    assert a.energy == traj.cost_energy
    assert a.total_cost == traj.total_cost
    assert a.steps_run == traj.n_steps
    assert a.status_counts == {"optimal": traj.n_steps}
    assert RunSpec(scenario="paper", seed=0, controller="mpc", horizon=5).id == "paper__s0__mpc__H5"


def test_atomic_write_leaves_old_file_or_new(tmp_path, monkeypatch):
    path = tmp_path / "r.json"
    jsonio.atomic_write_text(path, "old")

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(jsonio.os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        jsonio.atomic_write_text(path, "new")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_failing_controller_is_a_result_not_a_crash(tmp_path, monkeypatch):
    import trajopt.controllers as ctrl

    real = ctrl.make_controller

    def flaky(name, horizon=None, **kw):
        if name == "lqr":
            raise RuntimeError("solver exploded")
        return real(name, horizon, **kw)

    monkeypatch.setattr(ctrl, "make_controller", flaky)
    cfg = small_config(scenarios=["paper-rigid"], seeds=[0], controllers=["gradient", "lqr"])
    res = run_sweep(cfg, tmp_path, progress=False)
    assert res.record("paper-rigid__s0__gradient").status == "ok"
    assert res.record("paper-rigid__s0__lqr").status == "error: RuntimeError: solver exploded"
    assert res.record("paper-rigid__s0__lqr").final_error is None
    assert res.failed == ["paper-rigid__s0__lqr"]
    rows = read_csv(res.csv)
    assert [r["status"] for r in rows] == ["ok", "error: RuntimeError: solver exploded"]
    assert rows[1]["final_error"] == ""
    # a failed run counts as done; retry_failed recomputes it (and only it)
    assert run_sweep(cfg, tmp_path, progress=False).computed == []
    again = run_sweep(cfg, tmp_path, progress=False, retry_failed=True)
    assert again.computed == ["paper-rigid__s0__lqr"]


def test_run_whose_steps_fail_is_listed(tmp_path, monkeypatch):
    """A controller that raises in step() does not stop the run (the simulator records each step
    and applies zero input), so the run is "ok" with failures counted; it is listed by
    with_failed_steps (regression: the command line said "0 failed" with no warning)."""
    import trajopt.controllers as ctrl

    real = ctrl.make_controller

    class Raises(BearingGradient):
        def step(self, state):
            raise RuntimeError("step exploded")

    def flaky(name, horizon=None, **kw):
        return Raises() if name == "lqr" else real(name, horizon, **kw)

    monkeypatch.setattr(ctrl, "make_controller", flaky)
    cfg = small_config(scenarios=["paper-rigid"], seeds=[0], controllers=["gradient", "lqr"])
    res = run_sweep(cfg, tmp_path, progress=False)
    bad = res.record("paper-rigid__s0__lqr")
    assert bad.status == "ok" and bad.failures == bad.steps_run > 0
    assert bad.status_counts == {"error: RuntimeError": bad.steps_run}
    assert res.failed == [] and res.with_failed_steps == ["paper-rigid__s0__lqr"]


def test_resume_recomputes_only_the_missing_run(tmp_path):
    cfg = small_config()
    out = tmp_path / "out"
    first = run_sweep(cfg, out, jobs=1, progress=False)
    assert len(first.computed) == 4 and first.skipped == [] and first.failed == []
    rows_before = read_csv(out / "results.csv")
    assert [r["id"] for r in rows_before] == [s.id for s in cfg.specs()]
    before = files_state(out / "runs")
    victim = "paper-rigid__s1__gradient"
    (out / "runs" / f"{victim}.json").unlink()
    (out / "runs" / f".{victim}.json.x.tmp").write_text('{"half": ')  # a killed writer's temp
    time.sleep(0.01)
    second = run_sweep(cfg, out, jobs=1, progress=False)
    assert second.computed == [victim]
    assert sorted(f"{i}.json" for i in second.skipped) == sorted(set(before) - {f"{victim}.json"})
    after = files_state(out / "runs")
    assert set(after) == set(before)  # the temp file is gone
    for name, state in before.items():
        if name != f"{victim}.json":
            assert after[name] == state, f"{name} was rewritten"
    rows_after = read_csv(out / "results.csv")
    assert len(rows_after) == len(rows_before)
    for a, b in zip(rows_before, rows_after, strict=True):
        for key in a:
            if a["id"] == victim and sweep.is_timing_column(key):
                continue
            assert a[key] == b[key], (a["id"], key)
    # nothing missing: a third run computes nothing and rewrites the same CSV
    third = run_sweep(cfg, out, jobs=1, progress=False)
    assert third.computed == [] and len(third.skipped) == 4
    assert read_csv(out / "results.csv") == rows_after


@pytest.mark.parametrize("where", ["spec", "record"])
def test_results_of_other_code_are_recomputed_with_a_warning(tmp_path, where):
    """A stored run is reused only for an equal spec, the code fingerprint included, and only
    when that code computed it: a run of other trajopt code is recomputed, and the sweep says
    so (naming a run) rather than silently spending the time."""
    cfg = small_config()
    out = tmp_path / "out"
    run_sweep(cfg, out, jobs=1, progress=False)
    victim = out / "runs" / "paper-rigid__s1__gradient.json"
    rec = json.loads(victim.read_text())
    assert rec["code"] == rec["spec"]["code"] == sweep.code_fingerprint()
    if where == "spec":
        rec["spec"]["code"] = "0123456789abcdef"
    else:
        rec["code"] = "0123456789abcdef"
    victim.write_text(json.dumps(rec))
    with pytest.warns(UserWarning, match=r"1 stored results \(e.g. paper-rigid__s1__gradient\)"):
        again = run_sweep(cfg, out, jobs=1, progress=False)
    assert again.computed == ["paper-rigid__s1__gradient"]
    assert json.loads(victim.read_text())["code"] == sweep.code_fingerprint()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the same code: no warning
        assert run_sweep(cfg, out, jobs=1, progress=False).computed == []


def test_user_temp_files_are_not_deleted_and_no_stale_table_is_left(tmp_path):
    """Regression: a sweep deleted every *.tmp / *.tmp.npz in its output directory (with
    `--out .`, the user's own files), and an interrupted resumed sweep left the previous
    configuration's results.csv beside the new sweep.json."""
    out = tmp_path / "out"
    out.mkdir()
    mine = [out / "draft.tmp", out / "data.tmp.npz", out / ".notes.tmp"]
    for p in mine:
        p.write_text("mine")
    (out / ".sweep.json.abc123.tmp").write_text("{")  # a killed writer's temp file: ours
    cfg = small_config()
    run_sweep(cfg, out, jobs=1, progress=False)
    assert all(p.read_text() == "mine" for p in mine)
    assert not (out / ".sweep.json.abc123.tmp").exists()
    assert (out / "results.csv").is_file()

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    (out / "runs" / f"{cfg.specs()[0].id}.json").unlink()
    import trajopt.runs.worker as ex

    orig = ex.execute
    ex.execute = interrupted
    try:
        with pytest.raises(sweep.SweepInterrupted):
            run_sweep(cfg, out, jobs=1, progress=False)
    finally:
        ex.execute = orig
    assert not (out / "results.csv").exists()


def test_changed_spec_or_corrupt_file_is_recomputed(tmp_path):
    out = tmp_path / "out"
    run_sweep(small_config(), out, progress=False)
    (out / "runs" / "paper-rigid__s0__gradient.json").write_text('{"id": "paper-rigid__s0')
    res = run_sweep(small_config(), out, progress=False)
    assert res.computed == ["paper-rigid__s0__gradient"]
    res = run_sweep(small_config(steps=31), out, progress=False)  # another spec: all redone
    assert len(res.computed) == 4
    assert {r.steps_run for r in res.records} == {31}


def test_save_trajectories(tmp_path):
    cfg = small_config(scenarios=["random-rigid-4"], seeds=[0], save_trajectories=True)
    res = run_sweep(cfg, tmp_path, progress=False)
    from trajopt.simulate import Trajectory

    traj = Trajectory.load(tmp_path / "trajectories" / "random-rigid-4__s0__gradient.npz")
    assert traj.final_error == res.records[0].final_error


def test_joblib_processes_give_the_in_process_numbers(tmp_path):
    cfg = small_config(steps=20)
    a = run_sweep(cfg, tmp_path / "a", jobs=1, progress=False)
    b = run_sweep(cfg, tmp_path / "b", jobs=2, progress=False)
    assert sorted(b.computed) == sorted(a.computed)
    for ra, rb in zip(a.records, b.records, strict=True):
        assert ra.id == rb.id
        assert ra.final_error == rb.final_error and ra.energy == rb.energy
        assert ra.error_series == rb.error_series


def test_dask_local_cluster_gives_the_same_numbers(tmp_path):
    pytest.importorskip("distributed")
    from distributed import LocalCluster

    from trajopt.cli import main

    cfg_path = tmp_path / "d.toml"
    cfg_path.write_text(
        '[sweep]\nscenarios = ["paper-rigid", "random-rigid-4"]\nseeds = [0, 1]\n'
        'controllers = ["gradient"]\nsteps = 40\n'
    )
    local = run_sweep(load_config(cfg_path), tmp_path / "local", jobs=1, progress=False)
    with LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=False,
        host="127.0.0.1",
        protocol="tcp",
        dashboard_address=":0",
    ) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        rc = main(["sweep", "--config", str(cfg_path), "--scheduler", address, "--out",
                   str(tmp_path / "dask"), "--no-progress"])  # fmt: skip
    assert rc == 0
    dask_rows = read_csv(tmp_path / "dask" / "results.csv")
    assert [r["id"] for r in dask_rows] == [r.id for r in local.records]
    for r, d in zip(local.records, dask_rows, strict=True):
        assert float(d["final_error"]) == pytest.approx(r.final_error, rel=1e-12, abs=1e-12)
        assert float(d["energy"]) == pytest.approx(r.energy, rel=1e-12, abs=1e-12)
        assert d["status"] == "ok"
    assert_clean(tmp_path / "dask")


def test_jobs_validation():
    with pytest.raises(InputError, match="jobs"):
        run_sweep(small_config(), "unused", jobs=0)


# ---------------------------------------------------------------------- real interruptions
INTERRUPT_TOML = """[sweep]
name = "interrupt"
scenarios = ["paper-rigid", "random-rigid-5"]
seeds = [0, 1, 2, 3, 4, 5]
controllers = ["gradient"]
steps = 400
"""
N_INTERRUPT_RUNS = 12


def start_sweep(tmp_path: Path, jobs: int = 2) -> tuple[subprocess.Popen, Path]:
    cfg = tmp_path / "interrupt.toml"
    cfg.write_text(INTERRUPT_TOML)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "trajopt.cli", "sweep", "--config", str(cfg), "--out", str(out),
           "--jobs", str(jobs)]  # fmt: skip
    proc = subprocess.Popen(
        cmd, cwd=tmp_path, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    return proc, out


def wait_for_first_result(proc: subprocess.Popen, out: Path, timeout: float = 90) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if (out / "runs").is_dir() and any(p.suffix == ".json" for p in (out / "runs").iterdir()):
            return
        if proc.poll() is not None:
            pytest.fail(f"sweep ended early: {proc.communicate()}")
        time.sleep(0.02)
    proc.kill()
    pytest.fail("no result file appeared")


def resume(tmp_path: Path, out: Path) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "trajopt.cli", "sweep", "--config",
           str(tmp_path / "interrupt.toml"), "--out", str(out), "--jobs", "2"]  # fmt: skip
    return subprocess.run(cmd, cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=180)


def check_resume_keeps_finished(tmp_path: Path, out: Path) -> None:
    before = files_state(out / "runs")
    assert 1 <= len(before) < N_INTERRUPT_RUNS
    done = resume(tmp_path, out)
    assert done.returncode == 0, done.stderr
    assert f"{N_INTERRUPT_RUNS - len(before)} computed, {len(before)} already done" in done.stdout
    after = files_state(out / "runs")
    assert len(after) == N_INTERRUPT_RUNS
    for name, state in before.items():
        assert after[name] == state, f"finished run {name} was recomputed"
    assert_clean(out)
    assert len(read_csv(out / "results.csv")) == N_INTERRUPT_RUNS


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_to_parent_stops_cleanly_and_resumes(tmp_path, sig):
    proc, out = start_sweep(tmp_path)
    wait_for_first_result(proc, out)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig, (proc.returncode, stderr)
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith(f"error: sweep 'interrupt' interrupted by {sig.name}: ")
    assert "resume" in lines[0] and "Traceback" not in stderr
    finished = int(lines[0].split(": ")[2].split(" of ")[0])
    assert finished == len(list((out / "runs").iterdir()))
    assert not (out / "results.csv").exists()
    assert_clean(out)
    check_resume_keeps_finished(tmp_path, out)


def test_sigkill_of_a_worker_loses_nothing_finished(tmp_path):
    psutil = pytest.importorskip("psutil")
    proc, out = start_sweep(tmp_path)
    wait_for_first_result(proc, out)
    workers = [
        c
        for c in psutil.Process(proc.pid).children(recursive=True)
        if any("LokyProcess" in part for part in c.cmdline())
    ]
    assert workers, "no loky worker found"
    workers[0].kill()
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert "Traceback" not in stderr
    assert stderr.strip().splitlines()[-1].startswith("error: ")
    assert "worker process was terminated" in stderr
    assert_clean(out)
    check_resume_keeps_finished(tmp_path, out)


def test_sweep_error_message_counts_finished(tmp_path, monkeypatch):
    def broken(*a, **k):
        raise OSError("disk on fire")

    monkeypatch.setattr(sweep, "write_results_csv", broken)
    with pytest.raises(SweepError, match=r"disk on fire.*4 of 4 runs finished"):
        run_sweep(small_config(), tmp_path, progress=False)


def test_program_fault_in_the_machinery_does_not_suggest_resuming(tmp_path, monkeypatch):
    """Regression: any fault in the sweep machinery ended with "run the same command again to
    resume", also a program fault that a resume repeats. A machine failure (OSError above) keeps
    the hint; a program fault names its place and says a resume will likely stop the same way."""

    def broken(*a, **k):
        raise TypeError("a bug")

    monkeypatch.setattr(sweep, "write_results_csv", broken)
    with pytest.raises(SweepError) as info:
        run_sweep(small_config(), tmp_path, progress=False)
    msg = str(info.value)
    assert "TypeError: a bug" in msg and "4 of 4 runs finished" in msg
    # the innermost frame inside trajopt: where the sweep called the failing code
    assert "program fault at sweep.py:" in msg and "stop the same way" in msg
    assert "run the same command again" not in msg
    monkeypatch.setattr(sweep, "write_results_csv", lambda *a, **k: (_ for _ in ()).throw(
        MemoryError()))  # fmt: skip
    with pytest.raises(SweepError, match="run the same command again to resume"):
        run_sweep(small_config(), tmp_path, progress=False)


def _raised(exc: BaseException, cause: BaseException | None = None) -> BaseException:
    try:
        try:
            if cause is not None:
                raise cause
        except BaseException as inner:
            raise exc from inner
        raise exc
    except BaseException as caught:
        return caught


def _fault_cases():
    from distributed.client import FutureCancelledError
    from distributed.comm.core import CommClosedError
    from distributed.scheduler import KilledWorker
    from joblib.externals.loky.process_executor import BrokenProcessPool, TerminatedWorkerError

    died = "A process in the executor was terminated abruptly while the future was running"
    unpickle = "A task has failed to un-serialize. Please ensure that the arguments are picklable"
    return [
        ("loky worker killed", TerminatedWorkerError("A worker process ... terminated"), "machine"),
        ("loky pool broken by a death", BrokenProcessPool(died), "machine"),
        ("loky task not unpicklable", BrokenProcessPool(unpickle), "program"),
        ("dask connection lost", CommClosedError("in <TCP>: Stream is closed"), "machine"),
        ("dask worker killed", KilledWorker("task", "tcp://w", 3), "machine"),
        ("dask future cancelled", FutureCancelledError("k", "lost"), "machine"),
        ("disk full", OSError(28, "No space left on device"), "machine"),
        (
            "OSError wrapped by a library",
            _raised(RuntimeError("write failed"), OSError()),
            "machine",
        ),
        ("module missing on a worker", ModuleNotFoundError("No module named 'trajopt'"), "import"),
        ("a bug", TypeError("unsupported operand"), "program"),
        ("a bug raised while handling a bug", _raised(KeyError("x"), ValueError()), "program"),
    ]


@pytest.mark.parametrize("case", range(11))
def test_fault_kind_of_real_exception_classes(case):
    """Regression (review): loky's BrokenProcessPool also means "a task could not be
    unpickled", a program fault, and then the resume hint and a "worker terminated" message
    were both wrong; causes are followed (a library wrapping an OSError)."""
    cases = _fault_cases()
    assert len(cases) == 11
    name, exc, kind = cases[case]
    assert faults.fault_kind(exc) == kind, name


def test_fault_place_prefers_trajopt_frames_and_reads_remote_tracebacks():
    import trajopt.runs.driver as mod

    remote = RuntimeError(
        f'Traceback:\n  File "{mod.__file__}", line 123, in _run\n'
        '  File "/usr/lib/python3/json/encoder.py", line 200, in encode\nTypeError: x'
    )
    exc = _raised(TypeError("x"), remote)  # joblib re-raises with the worker's text as cause
    assert faults.fault_place(exc) == "driver.py:123"
    assert faults.fault_place(TypeError("never raised")) == ""


def test_two_sweeps_never_share_an_output_directory(tmp_path):
    import fcntl

    run_sweep(small_config(), tmp_path, progress=False)
    with open(tmp_path / ".lock", "a") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(SweepError, match="another trajopt process is running"):
            run_sweep(small_config(), tmp_path, progress=False)
    assert run_sweep(small_config(), tmp_path, progress=False).computed == []


def test_scenario_file_edited_during_a_sweep_is_not_run_under_the_old_hash(tmp_path):
    """Regression: a run loaded the file as it is now while its spec held the hash taken when
    the configuration was read; it now refuses (a recorded failed run) instead."""
    path = tmp_path / "s.toml"
    paper_rigid(0).save(path)
    doc = {"sweep": {"scenarios": [str(path)], "controllers": ["gradient"], "steps": 2}}
    cfg = sweep.config_from_dict(doc, source="c.toml", base_dir=tmp_path)
    spec = cfg.specs()[0]
    assert sweep.build_scenario(spec).n == 7
    paper_rigid(1).save(path)  # edited after the configuration was read
    with pytest.raises(InputError, match="changed since the runs were configured"):
        sweep.build_scenario(spec)
