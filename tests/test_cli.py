"""The ``trajopt`` command line: every subcommand runs, --help works, and every bad input gives
exit status 2 with exactly one ``error:`` line on stderr and no traceback."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from trajopt.cli import main
from trajopt.controllers import BearingGradient
from trajopt.scenario import dumps_toml, paper_rigid
from trajopt.simulate import Trajectory, simulate

ENV = {**os.environ, "MPLBACKEND": "Agg"}


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "trajopt.cli", *args],
        cwd=cwd,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
    )


def call(capsys, *args: str) -> tuple[int, str, str]:
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture
def scenario_file(tmp_path) -> Path:
    return paper_rigid(4).save(tmp_path / "scen.toml")


# ---------------------------------------------------------------------- subcommands run
@pytest.mark.parametrize("command", [None, "simulate", "compare", "sweep", "study", "report"])
def test_help(capsys, command):
    args = ["--help"] if command is None else [command, "--help"]
    rc, out, err = call(capsys, *args)
    assert rc == 0 and err == ""
    assert out.startswith("usage: trajopt" + ("" if command is None else f" {command}"))
    expected = {
        None: ["simulate", "compare", "sweep", "study", "report"],
        "simulate": ["--scenario", "--controller", "--horizon", "--steps", "--seed", "--out",
                     "--stop-tol"],
        "compare": ["--controllers", "--horizon", "--out"],
        "sweep": ["--config", "--jobs", "--scheduler", "dask", "resume"],
        "study": ["NAME", "horizon", "monte_carlo", "--quick", "--out", "--jobs", "--scheduler",
                  "resumes", "result.json"],
        "report": ["--quick", "reports/"],
    }[command]  # fmt: skip
    for word in expected:
        assert word in out, word


def test_simulate_subprocess_writes_outputs(tmp_path):
    out = tmp_path / "run"
    r = run_cli("simulate", "--scenario", "paper-rigid", "--controller", "gradient",
                "--steps", "15", "--seed", "2", "--out", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    words = ["scenario", "paper-rigid (seed 2)", "n = 7", "m = 20", "rigid", "gradient"]
    words += ["15 of 15", "initial", "final", "energy", "total", "median", "failures     0"]
    for word in words:
        assert word in r.stdout, word
    assert len(r.stdout.splitlines()) <= 24  # one screen
    traj = Trajectory.load(out / "trajectory.npz")
    summary = json.loads((out / "summary.json").read_text())
    oracle = simulate(paper_rigid(2), BearingGradient(), steps=15)
    assert traj.n_steps == 15 and summary["steps_run"] == 15
    np.testing.assert_allclose(traj.positions, oracle.positions, rtol=0, atol=1e-15)
    assert summary["final_error"] == oracle.final_error == traj.final_error
    assert summary["energy"] == pytest.approx(oracle.cost_energy, rel=1e-15)
    assert summary["failures"] == 0 and summary["failed_steps"] == []
    assert summary["status_counts"] == {"optimal": 15}


def test_simulate_figures(tmp_path, capsys):
    pytest.importorskip("trajopt.plots")
    rc, out, _ = call(capsys, "simulate", "--scenario", "random-rigid-4", "--controller",
                      "gradient", "--steps", "10", "--out", str(tmp_path))  # fmt: skip
    assert rc == 0
    figures = [p for p in tmp_path.iterdir() if p.suffix in (".png", ".pdf", ".svg")]
    assert figures, "save_trajectory_figures wrote nothing"


def test_simulate_file_scenario_and_stop_tol(capsys, scenario_file):
    rc, out, err = call(capsys, "simulate", "--scenario", str(scenario_file), "--controller",
                        "gradient", "--steps", "400", "--stop-tol", "1e-3")  # fmt: skip
    assert rc == 0, err
    oracle = simulate(paper_rigid(4), BearingGradient(), steps=400, stop_tol=1e-3)
    assert oracle.stop_reason == "converged"
    assert f"{oracle.n_steps} of 400 (stop: converged)" in out


def test_non_rigid_warning_is_one_line(capsys):
    rc, out, err = call(capsys, "simulate", "--scenario", "paper", "--controller", "gradient",
                        "--steps", "3")  # fmt: skip
    assert rc == 0
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning: ")
    assert "not infinitesimally bearing rigid" in lines[0] and "deficit 23" in lines[0]
    assert "NOT bearing rigid" in out


def test_compare_writes_table_and_csv(tmp_path, capsys):
    rc, out, err = call(capsys, "compare", "--scenario", "random-rigid-4", "--controllers",
                        "gradient,mpc", "--horizon", "2", "--steps", "60", "--out",
                        str(tmp_path))  # fmt: skip
    assert rc == 0, err
    for word in ("controller", "final err", "to 1e-3", "to 1e-6", "s to 1e-6", "mpc__H2"):
        assert word in out, word
    with open(tmp_path / "compare.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["controller"] for r in rows] == ["gradient", "mpc"]
    assert [r["status"] for r in rows] == ["ok", "ok"]
    for row, name in zip(rows, ("gradient", "mpc__H2"), strict=True):
        traj = Trajectory.load(tmp_path / f"trajectory-{name}.npz")  # the record's columns
        assert float(row["final_error"]) == traj.final_error
        for tol, key in ((1e-3, "1e_3"), (1e-6, "1e_6")):
            k = traj.steps_to(tol)
            assert row[f"steps_to_{key}"] == ("" if k is None else str(k))
            if k is not None:  # controller time until that step: the sum of its step times
                assert float(row[f"solve_s_to_{key}"]) == pytest.approx(
                    float(np.sum(traj.solve_time[:k])), rel=1e-12
                )
    assert rows[1]["steps_to_1e_6"] != ""  # the MPC gets there within 60 steps
    assert json.loads(rows[1]["status_counts"]) == {"optimal": int(rows[1]["steps_run"])}


def test_compare_records_a_failed_run_and_exits_non_zero(tmp_path, capsys, monkeypatch):
    from trajopt.runs import worker

    real = worker.build_controller

    def flaky(spec):
        if spec.controller == "lqr":
            raise RuntimeError("solver exploded")
        return real(spec)

    monkeypatch.setattr(worker, "build_controller", flaky)
    rc, out, err = call(capsys, "compare", "--scenario", "random-rigid-4", "--controllers",
                        "gradient,lqr", "--steps", "3", "--out", str(tmp_path))  # fmt: skip
    assert rc == 1
    assert err.strip().splitlines() == ["error: 1 of 2 runs failed (lqr: see its status)"]
    assert "failed lqr: error: RuntimeError: solver exploded" in out
    with open(tmp_path / "compare.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["status"] for r in rows] == ["ok", "error: RuntimeError: solver exploded"]
    assert rows[1]["final_error"] == "" and (tmp_path / "trajectory-gradient.npz").is_file()
    assert not (tmp_path / "trajectory-lqr.npz").exists()


def test_compare_gradient_and_lqr(tmp_path, capsys):
    pytest.importorskip("trajopt.controllers.lqr")
    rc, out, err = call(capsys, "compare", "--scenario", "random-rigid-4", "--controllers",
                        "gradient,lqr", "--steps", "3", "--out", str(tmp_path))  # fmt: skip
    assert rc == 0, err
    assert "lqr" in out
    with open(tmp_path / "compare.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [row["controller"] for row in rows] == ["gradient", "lqr"]
    assert all(row["steps_run"] == "3" for row in rows)


def test_sweep_subcommand_and_resume(tmp_path, capsys):
    cfg = tmp_path / "s.toml"
    cfg.write_text(
        '[sweep]\nname = "cli"\nscenarios = ["random-rigid-4"]\nseeds = [0, 1]\n'
        'controllers = ["gradient"]\nsteps = 10\n'
    )
    out = tmp_path / "o"
    rc, text, err = call(capsys, "sweep", "--config", str(cfg), "--out", str(out))
    assert rc == 0, err
    assert "2 runs (2 computed, 0 already done, 0 failed)" in text
    assert (out / "results.csv").is_file()
    rc, text, _ = call(capsys, "sweep", "--config", str(cfg), "--out", str(out))
    assert rc == 0 and "(0 computed, 2 already done" in text


def test_sweep_default_out_dir(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(
        '[sweep]\nscenarios = ["random-rigid-3"]\ncontrollers = ["gradient"]\nsteps = 3\n'
    )
    rc, _, err = call(capsys, "sweep", "--config", "s.toml")
    assert rc == 0, err
    assert (tmp_path / "sweeps" / "s" / "runs" / "random-rigid-3__s0__gradient.json").is_file()


def test_study_subcommand_writes_results_and_resumes(tmp_path, capsys, monkeypatch):
    """``trajopt study horizon`` (on a tiny grid) prints its findings, writes its tables, figure
    and result.json into DIR/studies/horizon and resumes from its run files."""
    from trajopt.studies.horizon import HorizonSettings

    make = HorizonSettings.make
    tiny = {"horizons": (1,), "scenarios": (("random-rigid-4", 0),), "steps": 3}
    monkeypatch.setattr(
        HorizonSettings, "make", classmethod(lambda cls, cfg, **o: make(cfg, **{**tiny, **o}))
    )
    rc, out, err = call(capsys, "study", "horizon", "--quick", "--out", str(tmp_path),
                        "--jobs", "1")  # fmt: skip
    assert rc == 0, err
    folder = tmp_path / "studies" / "horizon"
    saved = json.loads((folder / "result.json").read_text())
    assert saved["name"] == "horizon" and saved["findings"]
    lines = out.splitlines()
    assert lines[0] == "study 'horizon': MPC horizon study"
    assert [ln.strip() for ln in lines[1 : 1 + len(saved["findings"])]] == saved["findings"]
    assert "2 runs (2 computed, 0 already done, 0 failed)" in out
    for name in ("horizon_summary.csv", "horizon_runs.csv", "horizon_1.svg", "runs.csv"):
        assert (folder / name).stat().st_size > 0, name
    assert len(list((folder / "runs").glob("*.json"))) == 2
    rc, out, _ = call(capsys, "study", "horizon", "--quick", "--out", str(tmp_path),
                      "--jobs", "1")  # fmt: skip
    assert rc == 0 and "2 runs (0 computed, 2 already done, 0 failed)" in out


def test_report_calls_build(tmp_path, capsys, monkeypatch):
    """The subcommand hands its options to trajopt.report.build (stubbed: the real one is slow)."""
    calls = []

    def build(out_dir, quick, progress=True):
        calls.append((out_dir, quick, progress))
        return [Path(out_dir) / "comparison.pdf"]

    monkeypatch.setitem(sys.modules, "trajopt.report", types.SimpleNamespace(build=build))
    rc, out, err = call(capsys, "report", "--quick", "--out", str(tmp_path))
    assert rc == 0, err
    assert calls == [(tmp_path, True, False)]
    assert "comparison.pdf" in out
    rc, _, _ = call(capsys, "report")
    assert calls[-1] == (Path("reports"), False, False)


@pytest.mark.slow
def test_report_quick_real(tmp_path):
    pytest.importorskip("trajopt.report")
    r = run_cli("report", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "paper-reproduction.pdf").is_file()
    assert (tmp_path / "comparison.pdf").is_file()


def test_keyboard_interrupt(capsys, monkeypatch):
    import trajopt.simulate

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(trajopt.simulate, "simulate", interrupted)
    rc, _, err = call(capsys, "simulate", "--scenario", "paper-rigid", "--controller", "gradient")
    assert rc == 130 and err == "error: interrupted\n"


# ---------------------------------------------------------------------- bad input
def _bad_files(tmp: Path) -> dict[str, Path]:
    d = paper_rigid(0).to_dict()
    d0 = paper_rigid(0).to_dict()
    good = dumps_toml(d)
    d["rotations"][1] = (-np.array(d["rotations"][1])).tolist()  # det = -1
    head = '[sweep]\nscenarios = ["paper"]\n'
    files = {
        "malformed": "positions = [[0.0, 0.0\n",
        "wrongtype": good.replace("steps = 300", 'steps = "many"'),
        "reflection": dumps_toml(d),
        "cfg_malformed": "[sweep\n",
        "cfg_wrongtype": head + 'controllers = ["gradient"]\nseeds = "0"\n',
        "cfg_unknown": head + 'controllers = ["gradient"]\ncolor = 1\n',
        "cfg_controller": head + 'controllers = ["gradient", "pid"]\n',
        "cfg_horizon": head + 'controllers = ["mpc"]\nhorizons = [-2]\n',
        # found by an independent review of the command line (each was a crash, a hang, a
        # NaN run with exit 0, or several lines before the error)
        "hugestep": good.replace("step = 0.1", "step = 1e300"),
        "hugepos": dumps_toml({**d0, "positions": (1e200 * np.array(d0["positions"])).tolist()}),
        "cfg_bigrandom": head.replace('"paper"', '"random-rigid-999999"')
        + 'controllers = ["gradient"]\n',
        "cfg_digits": head.replace('"paper"', '"random-rigid-\u0664"')
        + 'controllers = ["gradient"]\n',
        "cfg_bigsteps": head + 'controllers = ["gradient"]\nsteps = 1000000000000\n',
        "cfg_bighorizon": head + 'controllers = ["mpc"]\nhorizons = [100000000000]\n',
        "afile": "not a directory\n",
        "cfg_gradhorizon": head + 'controllers = ["gradient"]\nhorizons = [3]\n',
        "negseed": good.replace("seed = 0", "seed = -5"),
    }
    out = {}
    for name, text in files.items():
        out[name] = tmp / f"{name}.toml"
        out[name].write_text(text)
    (tmp / "adir.toml").mkdir()
    out["dir"] = tmp / "adir.toml"
    return out


SIM = ["simulate", "--controller", "gradient", "--scenario"]
BAD = [
    # (argv, words the one line must contain)
    ([*SIM, "{tmp}/missing.toml"], ["missing.toml", "no such file"]),
    ([*SIM, "{malformed}"], ["malformed.toml", "malformed TOML"]),
    ([*SIM, "{wrongtype}"], ["wrongtype.toml", "'steps'", "int"]),
    ([*SIM, "{reflection}"], ["reflection.toml", "agent 1 is a reflection", "det = -1"]),
    ([*SIM, "{dir}"], ["adir.toml", "cannot read"]),
    ([*SIM, "nonsense"], ["unknown scenario 'nonsense'"]),
    ([*SIM, "random-rigid-2"], ["random-rigid-2", "N must be in 3..200"]),
    (["simulate", "--scenario", "paper", "--controller", "pid"], ["unknown controller 'pid'"]),
    (["simulate", "--scenario", "paper-rigid"], ["--controller", "required"]),
    ([*SIM, "paper-rigid", "--horizon", "0"], ["--horizon", "horizon must be >= 1, got 0"]),
    ([*SIM, "paper-rigid", "--horizon", "-3"], ["--horizon", ">= 1, got -3"]),
    ([*SIM, "{hugestep}"], ["hugestep.toml", "step: must be at most 1e+06"]),
    ([*SIM, "{hugepos}"], ["hugepos.toml", "positions"]),
    ([*SIM, "paper-rigid", "--horizon", "100000000000"], ["--horizon", "at most 1000"]),
    ([*SIM, "paper-rigid", "--steps", "1000000000"], ["--steps", "at most 100000000"]),
    ([*SIM, "paper-rigid", "--steps", "\uff13"], ["--steps", "must be an integer"]),
    ([*SIM, "paper-rigid", "--out", "{afile}"], ["--out", "afile.toml is not a directory"]),
    (["sweep", "--config", "{cfg_bigrandom}"], ["random-rigid-999999", "3..200"]),
    (["sweep", "--config", "{cfg_gradhorizon}"], ["'horizons'", "none of the controllers"]),
    ([*SIM, "{negseed}"], ["negseed.toml", "seed: must be >= 0"]),
    ([*SIM, "{tmp}"], ["--scenario", "is a directory"]),
    (["sweep", "--config", "{cfg_digits}"], ["item 0", "unknown scenario"]),
    (["sweep", "--config", "{cfg_bigsteps}"], ["'steps'", "1..100000000"]),
    (["sweep", "--config", "{cfg_bighorizon}"], ["'horizons' item 0", "at most 1000"]),
    (
        ["sweep", "--config", "{cfg_controller}", "--jobs", "99999999999999999999"],
        ["--jobs", "1..1024"],
    ),
    ([*SIM, "paper-rigid", "--horizon", "two"], ["--horizon", "integer"]),
    ([*SIM, "paper-rigid", "--horizon", "5"], ["controller 'gradient' takes no horizon"]),
    ([*SIM, "paper-rigid", "--steps", "-5"], ["--steps", "steps must be >= 1, got -5"]),
    ([*SIM, "paper-rigid", "--seed", "-1"], ["--seed", ">= 0"]),
    ([*SIM, "paper-rigid", "--stop-tol", "nan"], ["--stop-tol", "finite"]),
    ([*SIM, "paper-rigid", "--bogus"], ["unrecognized arguments: --bogus"]),
    ([*SIM, "paper", "--out", "{malformed}/sub"], ["--out", "malformed.toml/sub is not a dir"]),
    (["compare", "--scenario", "paper", "--controllers", "gradient,pid"], ["controller 'pid'"]),
    (["compare", "--scenario", "paper", "--controllers", "gradient,"], ["empty name"]),
    (["compare", "--scenario", "paper", "--controllers", "gradient,gradient"], ["given twice"]),
    (["compare", "--scenario", "paper", "--controllers", "gradient", "--horizon", "3"],
     ["--horizon", "takes a horizon"]),
    (["sweep", "--config", "{tmp}/absent.toml"], ["absent.toml", "no such file"]),
    (["sweep", "--config", "{cfg_malformed}"], ["cfg_malformed.toml", "malformed TOML"]),
    (["sweep", "--config", "{cfg_wrongtype}"], ["cfg_wrongtype.toml", "'seeds'", "list"]),
    (["sweep", "--config", "{cfg_unknown}"], ["cfg_unknown.toml", "unknown key 'color'"]),
    (["sweep", "--config", "{cfg_controller}"], ["cfg_controller.toml", "controller 'pid'"]),
    (["sweep", "--config", "{cfg_horizon}"], ["cfg_horizon.toml", "'horizons'", ">= 1"]),
    (["sweep", "--config", "{cfg_unknown}", "--jobs", "0"], ["--jobs", "in 1..1024"]),
    (["sweep", "--config", "x.toml", "--jobs", "2", "--scheduler", "tcp://h:1"], ["not allowed"]),
    (["report", "--quick", "--pages", "3"], ["unrecognized arguments"]),
    (["study", "nope"], ["unknown study 'nope'", "horizon, monte_carlo"]),
    (["study", "horizon", "--jobs", "0"], ["--jobs", "in 1..1024"]),
    (["study", "horizon", "--jobs", "2", "--scheduler", "tcp://h:1"], ["not allowed"]),
    (["study", "horizon", "--out", "{afile}"], ["--out", "afile.toml is not a directory"]),
    (["frobnicate"], ["invalid choice: 'frobnicate'"]),
    ([], ["required", "COMMAND"]),
]  # fmt: skip


def _expand(argv: list[str], files: dict[str, Path], tmp: Path) -> list[str]:
    return [a.format(tmp=tmp, **files) for a in argv]


@pytest.mark.parametrize(("argv", "words"), BAD, ids=[" ".join(a) or "(none)" for a, _ in BAD])
def test_bad_input_is_one_error_line(tmp_path, capsys, argv, words):
    files = _bad_files(tmp_path)
    rc, out, err = call(capsys, *_expand(argv, files, tmp_path))
    assert rc == 2, (rc, err)
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ")
    assert "Traceback" not in err
    for word in words:
        assert word in lines[0], (word, lines[0])


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "--scenario", "{wrongtype}", "--controller", "gradient"],
        ["simulate", "--scenario", "paper", "--controller", "gradient", "--horizon", "-1"],
        ["sweep", "--config", "{cfg_controller}"],
        ["simulate", "--nope"],
    ],
)
def test_bad_input_subprocess(tmp_path, argv):
    """The same through the real interpreter: status 2, one line, no traceback."""
    files = _bad_files(tmp_path)
    r = run_cli(*_expand(argv, files, tmp_path))
    assert r.returncode == 2
    assert r.stdout == ""
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr


# ---------------------------------------------------------------------- bench
def _tiny_bench_config(level: str):
    from trajopt.bench import BenchConfig

    return BenchConfig(
        level=level,
        mpc_states=2,
        mpc_horizon=2,
        ipopt=True,
        attitude_batch=2000,
        attitude_repeats=1,
        agents=(5, 7),
        horizons=(1, 2),
        scaling_steps=1,
        case_budget_s=30.0,
        total_budget_s=60.0,
    )


def test_bench_prints_table_and_writes_json(tmp_path, capsys, monkeypatch):
    """The real benchmark code on tiny sizes (no timing asserted): every required key."""
    from trajopt import bench

    monkeypatch.setattr(
        bench.BenchConfig, "make", classmethod(lambda cls, lv: _tiny_bench_config(lv))
    )
    for key, val in {
        "OPENBLAS_NUM_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
    }.items():
        monkeypatch.setenv(key, val)  # in-process (no re-run with BLAS pinned)
    out_json = tmp_path / "bench.json"
    rc, out, err = call(capsys, "bench", "--quick", "--json", str(out_json), "--no-progress")
    assert rc == 0, err
    assert "MPC step, 7 agents, H = 2" in out and "fitted exponent" in out and "load average" in out
    assert "steps not 'optimal' (timed all the same): fast 0, cvxpy 0, ipopt 0" in out
    res = json.loads(out_json.read_text())
    m = res["mpc_step"]
    for key in ("agents", "horizon", "fast_median_s", "cvxpy_median_s", "ipopt_median_s",
                "objective_rel_diff"):  # fmt: skip
        assert key in m, key
    assert m["agents"] == 7 and m["horizon"] == 2 and m["objective_rel_diff"] < 1e-6
    k = m["kkt"]  # what the fast step's factorisations cost (counted, priced)
    assert "KKT system: order" in out and "at one core's dgemm peak" in out
    assert k["nnz_L"] > 0 and k["multiply_adds"] > 0 and k["iterations_median"] >= 1
    assert k["step_factor_at_peak_s"] < k["step_factor_qdldl_s"]  # no code beats the peak
    assert res["attitude_batch"]["solves_per_s"] > 0
    assert [(r["agents"], r["horizon"]) for r in res["scaling"]] == [(5, 1), (7, 1), (5, 2), (7, 2)]
    for r in res["scaling"]:
        assert r["median_s"] > 0 and r["peak_memory_mb"] > 0 and r["factor_multiply_adds"] > 0
    assert res["scaling_fit"]["points"] == 4 and res["scaling_work_fit"]["points"] == 4
    assert res["scaling_work_fit_nh"]["points"] == 4 and "separately: N^" in out
    assert "fitted exponent of the KKT factorisation's work" in out
    assert len(res["machine_before"]["loadavg"]) == 3


def test_bench_help_and_bad_json_path(tmp_path, capsys):
    rc, out, err = call(capsys, "bench", "--help")
    assert rc == 0 and "--quick" in out and "--json" in out
    for bad, word in ((tmp_path / "nope" / "b.json", "does not exist"), (tmp_path, "directory")):
        rc, out, err = call(capsys, "bench", "--json", str(bad))
        assert rc == 2 and out == ""
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: --json") and word in lines[0]


@pytest.mark.parametrize("fault", [ValueError, RuntimeError, IndexError])
def test_program_fault_is_one_internal_error_line_not_bad_input(capsys, monkeypatch, fault):
    """Regression: any ValueError raised deep inside a run (a fault of the program, not of the
    input) was reported as bad input with status 2, and other exceptions as a traceback. Now bad
    input (InputError) is status 2 and every other exception one ``internal error:`` line with
    status 1, naming the type and where it was raised."""
    import trajopt.simulate as sim

    def broken_step(*args, **kwargs):
        raise fault("boom")

    monkeypatch.setattr(sim, "plant_step", broken_step)
    rc, out, err = call(
        capsys, "simulate", "--scenario", "paper-rigid", "--controller", "gradient", "--steps", "3"
    )
    assert rc == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    assert lines[0].startswith(f"internal error: {fault.__name__} at test_cli.py:")  # innermost
    assert "boom" in lines[0] and "TRAJOPT_TRACEBACK=1" in lines[0]
    monkeypatch.setenv("TRAJOPT_TRACEBACK", "1")
    rc, _, err = call(
        capsys, "simulate", "--scenario", "paper-rigid", "--controller", "gradient", "--steps", "3"
    )
    assert rc == 1 and "Traceback (most recent call last)" in err and "broken_step" in err
    # bad input is still a usage error (status 2), one line
    monkeypatch.delenv("TRAJOPT_TRACEBACK")
    rc, _, err = call(capsys, "simulate", "--scenario", "paper-rigid", "--steps", "0")
    assert rc == 2 and err.startswith("error: ") and len(err.strip().splitlines()) == 1


def test_cli_runs_blas_on_one_thread_unless_told_otherwise():
    """Regression: only `bench` pinned BLAS; `trajopt report` and `simulate` ran it on every core,
    where the small MPC matrices made timings swing up to 20x (LQR step 36 ms against 1.8 ms).
    The CLI now defaults to one thread before numpy loads; a user's setting wins."""
    code = (
        "import os, sys; import trajopt.cli; from trajopt.provenance import blas_threads; "
        "print(os.environ['OPENBLAS_NUM_THREADS'], os.environ['OMP_NUM_THREADS'], "
        "blas_threads(), 'numpy' in sys.modules)"
    )
    base = {
        k: v
        for k, v in os.environ.items()
        if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
    }
    out = subprocess.run([sys.executable, "-c", code], env=base, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["1", "1", "1", "True"]
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={**base, "OPENBLAS_NUM_THREADS": "2"},
        capture_output=True,
        text=True,
    )
    assert out.stdout.split() == ["2", "1", "2", "True"]


def test_seed_with_a_scenario_file_is_warned_not_silently_ignored(scenario_file, capsys):
    """Regression (CLI review): --seed with a scenario file was silently ignored."""
    rc, _, err = call(
        capsys,
        "simulate",
        "--scenario",
        str(scenario_file),
        "--controller",
        "gradient",
        "--steps",
        "2",
        "--seed",
        "5",
    )
    assert rc == 0
    assert err.strip().splitlines() == [
        f"warning: --seed 5 ignored: {scenario_file} holds its own state"
    ]


def test_review_regressions_names_huge_toml_integers_and_long_digit_names(
    tmp_path, capsys, monkeypatch
):
    """Found by an independent review of this session's changes:
    * a directory named like a built-in scenario (e.g. made by ``--out paper-rigid``) shadowed it;
    * a TOML integer of more than 4300 digits (tomllib's own ValueError, not TOMLDecodeError)
      became an internal error instead of bad input;
    * ``random-rigid-<5000 digits>`` in a sweep did the same (int() refused the digits)."""
    monkeypatch.chdir(tmp_path)
    rc, out, err = call(
        capsys,
        "simulate",
        "--scenario",
        "paper-rigid",
        "--controller",
        "gradient",
        "--steps",
        "2",
        "--out",
        "paper-rigid",
    )
    assert rc == 0, err
    assert (tmp_path / "paper-rigid" / "trajectory.npz").exists()
    rc, _, err = call(
        capsys, "simulate", "--scenario", "paper-rigid", "--controller", "gradient", "--steps", "2"
    )
    assert rc == 0, err
    good = dumps_toml(paper_rigid(0).to_dict())
    (tmp_path / "huge.toml").write_text(good.replace("seed = 0", "seed = " + "9" * 5000))
    rc, _, err = call(capsys, "simulate", "--scenario", "huge.toml", "--controller", "gradient")
    assert rc == 2 and err.startswith("error: huge.toml: malformed TOML"), err
    cfg = tmp_path / "long.toml"
    cfg.write_text(
        '[sweep]\nscenarios = ["random-rigid-' + "9" * 5000 + '"]\ncontrollers = ["gradient"]\n'
    )
    rc, _, err = call(capsys, "sweep", "--config", str(cfg))
    assert rc == 2 and "N must be in 3..200" in err and len(err.splitlines()) == 1, err
    assert len(err) < 400 and "random-rigid-9999" in err and "999...'" in err  # cut, visibly
    (tmp_path / "hugecfg.toml").write_text(
        '[sweep]\nscenarios = ["paper"]\ncontrollers = ["gradient"]\nsteps = ' + "9" * 5000
    )
    rc, _, err = call(capsys, "sweep", "--config", "hugecfg.toml")
    assert rc == 2 and "malformed TOML" in err, err
    rc, _, err = call(
        capsys, "simulate", "--scenario", "random-rigid-\u0665", "--controller", "gradient"
    )
    assert rc == 2 and "unknown scenario" in err, err


# ---------------------------------------------------------------------- simulate --animate
def test_simulate_animate_writes_a_gif_of_the_run(tmp_path, capsys):
    from PIL import Image

    path = tmp_path / "new" / "run.gif"
    rc, out, err = call(capsys, "simulate", "--scenario", "paper-rigid", "--controller",
                        "gradient", "--steps", "4", "--animate", str(path))  # fmt: skip
    assert rc == 0 and err == "", err
    lines = [line for line in out.splitlines() if line.startswith("animation")]
    assert lines == [f"animation    {path} (5 frames)"]
    with Image.open(path) as im:
        assert im.format == "GIF" and im.n_frames == 5


def test_simulate_animate_with_out_writes_both(tmp_path, capsys):
    rc, out, err = call(capsys, "simulate", "--scenario", "paper-rigid", "--controller",
                        "gradient", "--steps", "2", "--out", str(tmp_path / "run"),
                        "--animate", str(tmp_path / "run" / "a.html"))  # fmt: skip
    assert rc == 0, err
    assert (tmp_path / "run" / "trajectory.npz").exists()
    assert (tmp_path / "run" / "a.html").read_text().count("data:image/png;base64,") == 3


@pytest.mark.parametrize(
    ("name", "words"),
    [("a.avi", ["a.avi", "unknown suffix '.avi'", ".gif, .html, .mp4"]), ("a", ["no suffix"])],
)
def test_simulate_animate_bad_suffix_is_one_error_line_before_the_run(
    tmp_path, capsys, monkeypatch, name, words
):
    import trajopt.simulate

    def must_not_run(*args, **kwargs):
        raise AssertionError("simulated before the animation file was checked")

    monkeypatch.setattr(trajopt.simulate, "simulate", must_not_run)
    rc, out, err = call(capsys, "simulate", "--scenario", "paper-rigid", "--controller",
                        "gradient", "--animate", str(tmp_path / name))  # fmt: skip
    assert rc == 2 and out == ""
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: animation file "), err
    for word in words:
        assert word in lines[0], (word, lines[0])
    assert list(tmp_path.iterdir()) == []


def test_simulate_animate_mp4_without_ffmpeg_is_one_error_line(tmp_path, capsys, monkeypatch):
    import shutil

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    monkeypatch.setattr(shutil, "which", lambda name: None)
    rc, out, err = call(capsys, "simulate", "--scenario", "paper-rigid", "--controller",
                        "gradient", "--animate", str(tmp_path / "a.mp4"))  # fmt: skip
    assert rc == 2 and out == ""
    assert err.startswith("error: animation file ") and len(err.splitlines()) == 1
    assert "pip install 'trajopt[video]'" in err


def test_simulate_animate_subprocess_bad_suffix(tmp_path):
    r = run_cli("simulate", "--scenario", "paper", "--controller", "gradient",
                "--animate", str(tmp_path / "x.webm"))  # fmt: skip
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.startswith("error: animation file") and "'.webm'" in r.stderr
    assert len(r.stderr.splitlines()) == 1


def test_simulate_help_names_animate_and_its_formats(capsys):
    rc, out, _ = call(capsys, "simulate", "--help")
    assert rc == 0
    for word in ["--animate", "FILE", ".gif", ".html", ".mp4", "trajopt[video]"]:
        assert word in out, word
