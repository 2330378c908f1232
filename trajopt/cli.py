"""The ``trajopt`` command line: ``simulate``, ``compare``, ``sweep``, ``study``, ``report`` and
``bench``.

Bad input (a missing or malformed file, a wrong type in a TOML key, an unknown scenario or
controller, a bad number, an unknown option: :class:`trajopt.errors.InputError`) prints exactly
one line ``error: ...`` on stderr and exits with status 2, never a traceback. Any other exception
is a fault of the program: one line ``internal error: ...`` and status 1 (``TRAJOPT_TRACEBACK=1``
adds the traceback). Python warnings (for example a non-rigid scenario) print
as one ``warning: ...`` line each. Ctrl-C prints ``error: interrupted`` and exits with 130; an
interrupted sweep or study says how many runs finished and exits with 128 + the signal number.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
import tomllib
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from trajopt.provenance import SINGLE_THREAD_ENV, pin_blas_threads

pin_blas_threads()  # before numpy loads: one BLAS thread unless the environment says otherwise

from trajopt.controllers import CONTROLLERS  # noqa: E402
from trajopt.errors import InputError  # noqa: E402
from trajopt.runs import MAX_JOBS  # noqa: E402
from trajopt.scenario import MAX_HORIZON, MAX_STEPS  # noqa: E402

EXIT_USAGE = 2
EXIT_FAILURE = 1


class UsageError(Exception):
    """Bad command-line input; printed as one ``error:`` line, exit status 2."""


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


class _Parser(argparse.ArgumentParser):
    """ArgumentParser that raises instead of printing usage and exiting."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see '{self.prog} --help')")


# ---------------------------------------------------------------------- argument types
def _ascii_int(text: str, what: str) -> int:
    """``text`` as an integer written in ASCII digits (int() also reads other scripts' digits:
    '\u0663' is 3), else the argparse error naming ``what``."""
    if not (text.isascii() and text.strip().lstrip("+-").isdigit()):
        raise argparse.ArgumentTypeError(f"{what} must be an integer, got {text!r}")
    return int(text)


def _int_at_least(low: int, what: str, high: int | None = None):
    def parse(text: str) -> int:
        value = _ascii_int(text, what)
        if value < low:
            raise argparse.ArgumentTypeError(f"{what} must be >= {low}, got {value}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(
                f"{what} must be at most {high}, got {str(value)[:20]}"
            )
        return value

    return parse


def _jobs(text: str) -> int:
    value = _ascii_int(text, "jobs")
    if (value < 1 and value != -1) or value > MAX_JOBS:
        raise argparse.ArgumentTypeError(
            f"jobs must be in 1..{MAX_JOBS}, or -1 for all cores, got {str(value)[:20]}"
        )
    return value


def _tolerance(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"tolerance must be a number, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"tolerance must be finite and >= 0, got {text}")
    return value


def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scenario",
        required=True,
        metavar="NAME|FILE.toml",
        help="paper, paper-rigid, random-rigid-N (N >= 3 agents) or a scenario TOML file",
    )
    p.add_argument(
        "--seed",
        type=_int_at_least(0, "seed"),
        default=None,
        help="seed of a built-in scenario's random initial state (default 0; a file has its own)",
    )
    p.add_argument(
        "--steps",
        type=_int_at_least(1, "steps", MAX_STEPS),
        default=None,
        help="closed-loop steps (default: the scenario's own, 300 for the built-ins)",
    )
    p.add_argument(
        "--horizon",
        type=_int_at_least(1, "horizon", MAX_HORIZON),
        default=None,
        help="prediction horizon of mpc and ipopt (default: the controller's own)",
    )
    p.add_argument(
        "--stop-tol",
        type=_tolerance,
        default=None,
        metavar="T",
        help="stop early once the bearing error is below T",
    )
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="write results here")
    _add_progress(p)


def _add_progress(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="show progress bars (default: only when stderr is a terminal)",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``trajopt`` and its subcommands."""
    parser = _Parser(
        prog="trajopt",
        description="Bearing formation control of rigid bodies on SE(3): closed-loop "
        "simulations, controller comparisons, parallel sweeps and PDF reports.",
    )
    from trajopt import __version__

    parser.add_argument("--version", action="version", version=f"trajopt {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    names = ", ".join(CONTROLLERS)

    p = sub.add_parser(
        "simulate",
        help="run one controller on one scenario",
        description="Run one controller in closed loop on one scenario, print a one-screen "
        "summary and, with --out, save trajectory.npz, summary.json and the figures; with "
        "--animate, write an animation of the run.",
    )
    _add_scenario_args(p)
    p.add_argument("--controller", required=True, metavar="NAME", help=f"one of {names}")
    p.add_argument(
        "--animate",
        type=Path,
        default=None,
        metavar="FILE",
        help="write an animation of the run (formation in 3-D beside the bearing error): "
        ".gif, .html (self-contained player) or .mp4 (needs ffmpeg: pip install "
        "'trajopt[video]')",
    )
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser(
        "compare",
        help="several controllers on one scenario",
        description="Run several controllers on the same scenario; print one table (steps and "
        "controller time to bearing error 1e-3 and 1e-6, cost, step time) and, with --out, "
        "write compare.csv (every field of every run), one trajectory file per controller and "
        "one figure set. --horizon applies to the controllers that take one (mpc, ipopt).",
    )
    _add_scenario_args(p)
    p.add_argument(
        "--controllers",
        required=True,
        metavar="A,B,...",
        help=f"comma-separated controllers from {names}",
    )
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser(
        "sweep",
        help="a grid of scenarios x seeds x controllers x horizons, in parallel",
        description="Run a study from a TOML configuration ([sweep] with scenarios, seeds, "
        "controllers, horizons, steps, stop_tol, save_trajectories; see examples/"
        "sweep-small.toml). Every finished run is saved at once in DIR/runs/; running the same "
        "command again resumes and computes only what is missing. Results: DIR/results.csv.",
    )
    p.add_argument("--config", required=True, type=Path, metavar="FILE.toml", help="the study")
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--jobs",
        type=_jobs,
        default=1,
        metavar="J",
        help="parallel local processes (joblib/loky; default 1 = in-process, -1 = all cores)",
    )
    where.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run on a Dask cluster, e.g. tcp://HOST:8786 (start one with 'dask scheduler' and "
        "'dask worker tcp://HOST:8786'; DIR must be on a filesystem the workers share)",
    )
    p.add_argument(
        "--out", type=Path, default=None, metavar="DIR", help="output (default sweeps/NAME)"
    )
    p.add_argument("--retry-failed", action="store_true", help="recompute runs recorded as failed")
    _add_progress(p)
    p.set_defaults(func=cmd_sweep)

    from trajopt.studies.registry import STUDIES

    p = sub.add_parser(
        "study",
        help="run one study (" + ", ".join(STUDIES) + ")",
        description="Run one registered study: "
        + "; ".join(f"{e.name}: {e.help}" for e in STUDIES.values())
        + ". Its run files go to DIR/studies/NAME/runs (running it again resumes, and "
        "'trajopt report --out DIR' reuses the runs of the same design, --quick or not); its "
        "tables (CSV), figures (SVG) and result.json (findings, summary) to DIR/studies/NAME. "
        "Prints the findings.",
    )
    p.add_argument("name", metavar="NAME", help="the study: " + ", ".join(STUDIES))
    p.add_argument("--quick", action="store_true", help="the small design (a few minutes)")
    p.add_argument(
        "--seed", type=_int_at_least(0, "seed"), default=0, help="seed of scenarios and starts"
    )
    p.add_argument(
        "--out", type=Path, default=Path("reports"), metavar="DIR", help="default reports/"
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--jobs",
        type=_jobs,
        default=None,
        metavar="J",
        help="parallel local processes (joblib/loky; default 2, 1 = in-process, -1 = all cores)",
    )
    where.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run on a Dask cluster, e.g. tcp://HOST:8786 (DIR on a filesystem the workers share)",
    )
    _add_progress(p)
    p.set_defaults(func=cmd_study)

    p = sub.add_parser(
        "report",
        help="write paper-reproduction.pdf and comparison.pdf",
        description="Write paper-reproduction.pdf and comparison.pdf (typeset by Typst), the raw "
        "numbers as CSV files and the figures as SVG into DIR. --quick uses smaller grids (same "
        "sections).",
    )
    p.add_argument("--quick", action="store_true", help="smaller grids, a few minutes")
    p.add_argument(
        "--out", type=Path, default=Path("reports"), metavar="DIR", help="default reports/"
    )
    _add_progress(p)
    p.set_defaults(func=cmd_report)

    p = sub.add_parser(
        "bench",
        help="time the MPC step, the batched attitude relaxation and the scaling",
        description="Benchmark: the fast and cvxpy ConvexMPC backends and IpoptMPC on the same "
        "recorded states (7 agents, H = 10), maximize_alignment on a large batch, and the fast "
        "MPC step for N up to 1000 agents and H up to 20 (cases predicted to exceed the budget "
        "are listed, not run). Prints a table; --json writes every number with the machine "
        "load. BLAS runs on one thread. --quick finishes within 5 minutes.",
    )
    p.add_argument("--quick", action="store_true", help="smaller sizes, fewer repeats (< 5 min)")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="write results here")
    _add_progress(p)
    p.set_defaults(func=cmd_bench)
    return parser


# ---------------------------------------------------------------------- helpers
def _progress(args: argparse.Namespace) -> bool:
    return sys.stderr.isatty() if args.progress is None else bool(args.progress)


def _load_scenario(args: argparse.Namespace):
    from trajopt.scenario import BUILTINS, load, named
    from trajopt.sweep import is_scenario_file

    value = args.scenario
    if is_scenario_file(value):
        if args.seed is not None:
            warnings.warn(f"--seed {args.seed} ignored: {value} holds its own state", stacklevel=2)
        return load(value)
    is_name = value in BUILTINS or value.startswith("random-rigid-")  # wins over a directory
    if not is_name and Path(value).is_dir():
        raise UsageError(f"--scenario: {value} is a directory, give a .toml file or a name")
    return named(value, 0 if args.seed is None else args.seed)


def _make_controller(name: str, horizon: int | None):
    from trajopt.controllers import make_controller
    from trajopt.sweep import HORIZON_CONTROLLERS

    if name not in CONTROLLERS:
        raise UsageError(f"unknown controller '{name}' (choose {', '.join(CONTROLLERS)})")
    if horizon is not None and name not in HORIZON_CONTROLLERS:
        raise UsageError(
            f"--horizon: controller '{name}' takes no horizon "
            f"(only {', '.join(HORIZON_CONTROLLERS)} do)"
        )
    return make_controller(name, horizon)


def _make_out_dir(path: Path) -> None:
    """Create ``--out`` before the run, so that a bad path is one line and no lost run."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise UsageError(f"--out: {path} is not a directory (a file is in the way)") from None


def _save_figures(trajectories: list, scenario, out: Path) -> list[Path]:
    try:
        plots = importlib.import_module("trajopt.plots")
    except ModuleNotFoundError as exc:
        if exc.name != "trajopt.plots":
            raise
        warnings.warn("figures skipped: trajopt.plots is not available", stacklevel=2)
        return []
    return list(plots.save_trajectory_figures(trajectories, scenario, out))


def _fmt(x: Any, spec: str = ".3e") -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return format(x, spec)
    return str(x)


def _summary(traj, scenario, horizon: int | None = None) -> dict[str, Any]:
    """The run's summary (the fields of a sweep's RunRecord), with its failed steps."""
    from trajopt.runs.record import trajectory_metrics

    s = trajectory_metrics(traj, scenario)
    s.pop("error_series")
    failed = [{"step": k, "status": str(st)} for k, st in enumerate(traj.status) if st != "optimal"]
    return {
        "scenario": scenario.name,
        "seed": scenario.seed,
        "controller": traj.controller,
        "horizon": horizon,
        "rigidity": scenario.rigidity().summary(),
        **s,
        "failed_steps": failed,
    }


def _print_summary(d: dict[str, Any], requested: int) -> None:
    ms = 1e3
    seed = "" if d["seed"] is None else f" (seed {d['seed']})"
    to6 = d["steps_to_1e_6"]
    lines = [
        f"scenario     {d['scenario']}{seed}: n = {d['n']} agents, m = {d['m']} edges",
        f"rigidity     {d['rigidity']}",
        f"controller   {d['controller']}"
        + ("" if d["horizon"] is None else f" (horizon {d['horizon']})"),
        f"steps        {d['steps_run']} of {requested} (stop: {d['stop_reason']})",
        f"bearing err  initial {_fmt(d['initial_error'])}, final {_fmt(d['final_error'])}, "
        f"below 1e-6 {'never' if to6 is None else f'at step {to6}'}",
        f"cost         energy {_fmt(d['energy'])}, total {_fmt(d['total_cost'])} (eq. (17))",
    ]
    if d["median_step_s"] is not None:
        lines.append(
            f"step time    median {d['median_step_s'] * ms:.3g} ms, "
            f"max {d['max_step_s'] * ms:.3g} ms per step (step 0, with set-up: "
            f"{d['first_step_s'] * ms:.3g} ms)"
        )
    counts = ", ".join(f"{k} {v}" for k, v in d["status_counts"].items()) or "-"
    lines.append(f"failures     {d['failures']} of {d['steps_run']} steps (statuses: {counts})")
    failed = d["failed_steps"]
    if failed:
        shown = ", ".join(f"{f['step']}: {f['status']}" for f in failed[:8])
        more = f", ... ({len(failed) - 8} more)" if len(failed) > 8 else ""
        lines.append(f"failed steps {shown}{more}")
    print("\n".join(lines))


# ---------------------------------------------------------------------- subcommands
def cmd_simulate(args: argparse.Namespace) -> int:
    from trajopt.simulate import simulate

    # cheap checks first, so that a bad option is the only line printed
    controller = _make_controller(args.controller, args.horizon)
    if args.out is not None:
        _make_out_dir(args.out)
    if args.animate is not None:
        from trajopt.plots.animation import animation_path

        animation_path(args.animate)  # suffix, ffmpeg for .mp4, folder: before the run
    scenario = _load_scenario(args)
    steps = scenario.steps if args.steps is None else args.steps
    traj = simulate(
        scenario, controller, steps=steps, stop_tol=args.stop_tol, progress=_progress(args)
    )
    summary = _summary(traj, scenario, getattr(controller, "horizon", None))
    _print_summary(summary, steps)
    if args.out is not None:
        from trajopt.jsonio import atomic_write_text

        traj.save(args.out / "trajectory.npz")
        atomic_write_text(args.out / "summary.json", json.dumps(summary, indent=1))
        figures = _save_figures([traj], scenario, args.out)
        print(f"saved        {args.out}/trajectory.npz, summary.json, {len(figures)} figures")
    if args.animate is not None:
        from trajopt.plots.animation import animate, frame_steps

        path = animate(traj, scenario, path=args.animate)
        print(f"animation    {path} ({len(frame_steps(traj))} frames)")
    return 0


def _scenario_spec_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The scenario part of a run spec for ``--scenario`` and ``--seed``: a built-in name and
    seed, or the resolved file and the SHA-256 of its bytes."""
    import hashlib

    from trajopt.runs import is_scenario_file

    if is_scenario_file(args.scenario):
        path = Path(args.scenario).resolve()
        return {
            "scenario": str(path),
            "scenario_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        }
    return {"scenario": args.scenario, "seed": 0 if args.seed is None else args.seed}


def cmd_compare(args: argparse.Namespace) -> int:
    from trajopt.runs import HORIZON_CONTROLLERS, RunSpec, RunStore, compute

    names = [c.strip() for c in args.controllers.split(",")]
    for c in names:
        if not c:
            raise UsageError(f"--controllers: empty name in '{args.controllers}'")
        if c not in CONTROLLERS:
            raise UsageError(
                f"--controllers: unknown controller '{c}' (choose {', '.join(CONTROLLERS)})"
            )
    dup = {c for c in names if names.count(c) > 1}
    if dup:
        raise UsageError(f"--controllers: '{sorted(dup)[0]}' given twice")
    if args.horizon is not None and not any(c in HORIZON_CONTROLLERS for c in names):
        raise UsageError(
            f"--horizon: none of {', '.join(names)} takes a horizon "
            f"(only {', '.join(HORIZON_CONTROLLERS)} do)"
        )
    horizons = [args.horizon if c in HORIZON_CONTROLLERS else None for c in names]
    for c, h in zip(names, horizons, strict=True):
        _make_controller(c, h)  # a bad option is refused before anything runs
    if args.out is not None:
        _make_out_dir(args.out)
    scenario = _load_scenario(args)  # its warnings (rigidity) once, here
    steps = scenario.steps if args.steps is None else args.steps
    where = _scenario_spec_fields(args)
    records, trajs, short = [], [], []
    for name, h in zip(names, horizons, strict=True):
        spec = RunSpec(controller=name, horizon=h, steps=steps, stop_tol=args.stop_tol, **where)
        record, traj = compute(spec, progress=_progress(args))
        records.append(record)
        trajs.append(traj)
        short.append(name if h is None else f"{name}__H{h}")
        if record.warnings:
            warnings.warn(
                f"{short[-1]}: {record.warnings} warnings during the run (most frequent: "
                f"{record.warning_messages[0]})",
                stacklevel=1,
            )
    rep = scenario.rigidity()
    print(f"scenario {scenario.name}: n = {scenario.n}, m = {scenario.m}; {rep.summary()}")
    header = ("controller", "steps", "stop", "final err", "to 1e-3", "to 1e-6", "s to 1e-6",
              "energy", "cost", "med ms", "fail")  # fmt: skip
    table = [header]
    for name, r in zip(short, records, strict=True):
        if not r.ok:
            table.append((name, "-", "error", *("-",) * (len(header) - 3)))
            continue
        med = r.median_step_s
        table.append(
            (
                name,
                str(r.steps_run),
                str(r.stop_reason).split(":")[0],
                _fmt(r.final_error, ".2e"),
                _fmt(r.steps_to_1e_3),
                _fmt(r.steps_to_1e_6),
                _fmt(r.solve_s_to_1e_6, ".3g"),
                _fmt(r.energy, ".4g"),
                _fmt(r.total_cost, ".4g"),
                "-" if med is None else f"{med * 1e3:.3g}",
                str(r.failures),
            )
        )
    widths = [max(len(row[k]) for row in table) for k in range(len(header))]
    for row in table:
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip())
    for name, r in zip(short, records, strict=True):
        if not r.ok:
            print(f"  failed {name}: {r.status}")
    if args.out is not None:
        RunStore.write_csv(args.out / "compare.csv", records)
        done = [(n, t) for n, t in zip(short, trajs, strict=True) if t is not None]
        for name, traj in done:
            traj.save(args.out / f"trajectory-{name}.npz")
        figures = _save_figures([t for _, t in done], scenario, args.out) if done else []
        print(f"saved {args.out}/compare.csv, {len(done)} trajectories, {len(figures)} figures")
    failed = [n for n, r in zip(short, records, strict=True) if not r.ok]
    if failed:
        print(
            f"error: {len(failed)} of {len(records)} runs failed ({failed[0]}: see its status)",
            file=sys.stderr,
        )
        return EXIT_FAILURE
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from trajopt.sweep import load_config, run_sweep

    config = load_config(args.config)
    res = run_sweep(
        config,
        out_dir=args.out,
        jobs=args.jobs,
        scheduler=args.scheduler,
        progress=None if args.progress is None else args.progress,
        retry_failed=args.retry_failed,
    )
    total = len(res.records)
    print(
        f"sweep '{config.name}': {total} runs ({len(res.computed)} computed, "
        f"{len(res.skipped)} already done, {len(res.failed)} failed); results in {res.csv}"
    )
    for rid in res.failed[:10]:
        print(f"  failed {rid}: {res.record(rid).status}")
    if res.failed:
        warnings.warn(
            f"{len(res.failed)} of {total} runs failed (see the status column; "
            "--retry-failed recomputes them)",
            stacklevel=1,
        )
    partial = res.with_failed_steps
    if partial:
        warnings.warn(
            f"{len(partial)} of {total} runs completed with failed steps (e.g. {partial[0]}: "
            f"{res.record(partial[0]).failures} steps; see the failures and status_counts "
            "columns)",
            stacklevel=1,
        )
    return 0


def cmd_study(args: argparse.Namespace) -> int:
    from trajopt.studies import StudyConfig
    from trajopt.studies.registry import get

    study = get(args.name)  # an unknown name is one error line
    _make_out_dir(args.out)
    cfg = StudyConfig(
        quick=args.quick,
        seed=args.seed,
        jobs=args.jobs,
        progress=_progress(args),
        out_dir=args.out,
        scheduler=args.scheduler,
    )
    result = study(cfg, out_dir=args.out)
    folder = args.out / "studies" / args.name
    paths = result.save(folder)
    s = result.summary
    print(f"study '{args.name}': {result.title}")
    for sentence in result.findings:
        print(f"  {sentence}")
    print(
        f"{s.get('runs', 0)} runs ({s.get('computed', 0)} computed, {s.get('skipped', 0)} already "
        f"done, {result.failed_runs} failed); {len(paths)} files in {folder}"
    )
    if result.failed_runs:
        warnings.warn(
            f"{result.failed_runs} runs of study '{args.name}' failed (see runs.csv, status)",
            stacklevel=1,
        )
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    try:
        report = importlib.import_module("trajopt.report")
    except ModuleNotFoundError as exc:
        if exc.name != "trajopt.report":
            raise
        print("error: the report module (trajopt.report) is not available", file=sys.stderr)
        return EXIT_FAILURE
    _make_out_dir(args.out)
    try:
        paths = report.build(args.out, args.quick, progress=_progress(args))
    except report.ReportError as exc:  # every file was written; the failed pages say why
        print(f"error: {_one_line(str(exc))}", file=sys.stderr)
        return EXIT_FAILURE
    for path in paths:
        print(f"wrote {path}")
    return 0


#: Environment that pins BLAS/OpenMP to one thread; set before numpy loads, so ``trajopt bench``
#: re-runs itself in a child process when the calling environment asks for other values (every
#: other command only defaults to it, :func:`trajopt.provenance.pin_blas_threads`).
BENCH_ENV = SINGLE_THREAD_ENV


def cmd_bench(args: argparse.Namespace) -> int:
    import os
    import subprocess

    if args.json is not None:
        if args.json.is_dir():
            raise UsageError(f"--json: {args.json} is a directory, give a file name")
        parent = args.json.parent
        if not parent.is_dir():
            what = "is not a directory" if parent.exists() else "does not exist"
            raise UsageError(f"--json: {parent} {what}")
    if any(os.environ.get(k) != v for k, v in BENCH_ENV.items()):
        argv = ["bench"] + (["--quick"] if args.quick else [])
        argv += [] if args.json is None else ["--json", str(args.json)]
        argv += (
            [] if args.progress is None else ["--progress" if args.progress else "--no-progress"]
        )
        env = {**os.environ, **BENCH_ENV}
        return subprocess.run([sys.executable, "-m", "trajopt.cli", *argv], env=env).returncode
    from trajopt import bench

    show = _progress(args)
    res = bench.run(
        "quick" if args.quick else "full",
        progress=(lambda msg: print(f"bench: {msg}", file=sys.stderr, flush=True))
        if show
        else None,
    )
    print(bench.format_table(res))
    if args.json is not None:
        bench.write_json(res, args.json)
        print(f"wrote {args.json}")
    return 0


# ---------------------------------------------------------------------- entry point
def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"warning: {_one_line(str(message))}", file=sys.stderr)


def _describe_os_error(exc: OSError) -> str:
    # a rename's destination (filename2) is the file the user named; the source is a temp file
    name = exc.filename2 if getattr(exc, "filename2", None) is not None else exc.filename
    if name is not None and exc.strerror:
        return f"{name}: {exc.strerror}"
    return str(exc)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``trajopt`` command line; return the exit status."""
    from trajopt.runs import RunError, RunInterrupted

    parser = build_parser()
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        try:
            args = parser.parse_args(argv)
            return int(args.func(args))
        except SystemExit as exc:  # --help and --version
            code = exc.code
            return code if isinstance(code, int) else (0 if code is None else EXIT_FAILURE)
        except UsageError as exc:
            print(f"error: {_one_line(str(exc))}", file=sys.stderr)
            return EXIT_USAGE
        except RunInterrupted as exc:
            print(f"error: {_one_line(str(exc))}", file=sys.stderr)
            return 128 + exc.signum
        except RunError as exc:
            print(f"error: {_one_line(str(exc))}", file=sys.stderr)
            return EXIT_FAILURE
        except KeyboardInterrupt:
            print("error: interrupted", file=sys.stderr)
            return 130
        except (InputError, tomllib.TOMLDecodeError) as exc:  # refused input, unreadable TOML
            print(f"error: {_one_line(str(exc))}", file=sys.stderr)
            return EXIT_USAGE
        except OSError as exc:
            print(f"error: {_one_line(_describe_os_error(exc))}", file=sys.stderr)
            return EXIT_USAGE
        except Exception as exc:  # noqa: BLE001 - a fault of the program, not of the input
            return _internal_error(exc)


def _internal_error(exc: Exception) -> int:
    """One line for an exception that is not bad input (status 1); the traceback only when
    ``TRAJOPT_TRACEBACK=1``. Before, any ``ValueError`` raised deep inside a run (a program fault)
    was reported as bad input with status 2."""
    import os
    import traceback

    if os.environ.get("TRAJOPT_TRACEBACK") == "1":
        traceback.print_exception(exc, file=sys.stderr)
    frames = traceback.extract_tb(exc.__traceback__)
    where = f" at {Path(frames[-1].filename).name}:{frames[-1].lineno}" if frames else ""
    print(
        f"internal error: {type(exc).__name__}{where}: {_one_line(str(exc))} (a fault of "
        "trajopt or a library under it, not of the input; TRAJOPT_TRACEBACK=1 prints the "
        "traceback)",
        file=sys.stderr,
    )
    return EXIT_FAILURE


if __name__ == "__main__":
    raise SystemExit(main())
