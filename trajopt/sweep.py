"""Studies: a grid of scenarios x seeds x controllers x horizons, run in parallel, resumable.

Configuration (TOML; every key is checked, errors name the key and the file)::

    [sweep]
    name = "small"                                # default: the file's stem
    scenarios = ["paper-rigid", "random-rigid-5"]  # built-in names or .toml files (relative
                                                  # to the config file)
    seeds = [0, 1]                                # default [0]; built-in scenarios only
    controllers = ["gradient", "mpc"]             # greedy | mpc | ipopt | gradient | lqr
    horizons = [1, 5]                             # mpc and ipopt only; default: their own
    steps = 200                                   # default: the scenario's steps
    stop_tol = 1e-9                               # stop a run early below this bearing error
    save_trajectories = false                     # also keep <out>/trajectories/<id>.npz

A scenario file has a fixed initial state, so it runs once per controller and horizon (no seed);
a built-in scenario runs once per seed. Controllers without a horizon run once per scenario and
seed. Each run is a :class:`RunSpec` with a stable id such as ``paper-rigid__s0__mpc__H5`` and
its result is a pure function of the spec (:func:`run_spec`).

Output directory::

    <out>/runs/<id>.json          one file per finished run, written by the process that ran it:
                                  temp file in the same directory, fsync, os.replace. A result
                                  file is either absent or complete.
    <out>/trajectories/<id>.npz   with save_trajectories = true (written before the result file)
    <out>/results.csv             every result in grid order, rewritten at the end of each sweep
    <out>/sweep.json              the configuration and the run ids

Resume: running the same sweep again removes stale temp files, skips every run whose result file
exists and holds the same spec (a changed ``steps``, ``stop_tol`` or scenario file is recomputed)
and computes only what is missing. A run that cannot be set up (its scenario or controller raises)
is recorded as a failed result (``status = "error: ..."``) and is not retried unless
``retry_failed`` is set. A run that completes with failed steps (a solve that did not end
"optimal", a controller that raised in ``step``: the simulator records the step and goes on) has
``status = "ok"`` with the count in ``failures`` and the words in ``status_counts``;
:attr:`SweepResult.with_failed_steps` lists such runs and the command line warns about them.

Interruption: SIGINT or SIGTERM of the parent stops submitting, kills the local workers (the runs
they were computing are lost, never half-written), removes temp files and raises
:class:`SweepInterrupted` saying how many runs finished. SIGKILL of a worker breaks the joblib pool:
the parent raises :class:`SweepError`; every result written before stays valid.

Backends:

* ``jobs = 1``: in-process, in order;
* ``jobs > 1`` (or ``-1`` for all cores): joblib with the loky process backend;
* ``scheduler = "tcp://HOST:PORT"``: a dask.distributed cluster (``pip install distributed``).
  Start one with ``dask scheduler`` (prints its address, port 8786 by default) and on each
  machine ``dask worker tcp://HOST:8786 --nthreads 1`` (same Python environment, trajopt
  installed), then ``trajopt sweep --config study.toml --scheduler tcp://HOST:8786 --out DIR``.
  On one machine, ``distributed.LocalCluster(n_workers=2, threads_per_worker=1)`` gives an
  address too (``cluster.scheduler_address``), or pass a ``distributed.Client`` as
  ``scheduler``. Workers write the result files themselves, so ``DIR`` should be on a filesystem
  they share; the client also writes every result it receives that it cannot see on its own disk.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import re
import signal
import statistics
import threading
import time
import tomllib
import traceback
import warnings
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trajopt import scenario as scenario_mod
from trajopt.controllers import CONTROLLERS
from trajopt.errors import InputError
from trajopt.jsonio import TMP_SUFFIX, atomic_write_text, jsonable
from trajopt.provenance import code_fingerprint

#: Controllers that take a horizon.
HORIZON_CONTROLLERS = ("mpc", "ipopt")
#: Result columns in the order of ``results.csv``; numeric ``info`` means follow as ``mean_KEY``.
COLUMNS = (
    "id",
    "scenario",
    "seed",
    "controller",
    "horizon",
    "status",
    "n",
    "m",
    "rigid",
    "rigidity_deficit",
    "steps",
    "stop_tol",
    "steps_run",
    "stop_reason",
    "initial_error",
    "final_error",
    "steps_to_1e-6",
    "energy",
    "total_cost",
    "median_solve_s",
    "max_solve_s",
    "failures",
    "status_counts",
    "warnings",
    "wall_s",
)
#: Keys of a result file that are not columns of ``results.csv``.
NOT_COLUMNS = ("spec", "warning_messages")
_NAME_RE = re.compile(r"^[A-Za-z0-9._-]+$")
#: Most worker processes a sweep may start (joblib overflows a C int far beyond this).
MAX_JOBS = 1024


def check_jobs(jobs: object) -> int:
    """``jobs`` in ``1..MAX_JOBS`` or ``-1`` (all cores), else InputError."""
    if (
        isinstance(jobs, bool)
        or not isinstance(jobs, int)
        or not (1 <= jobs <= MAX_JOBS or jobs == -1)
    ):
        raise InputError(
            f"jobs must be an integer in 1..{MAX_JOBS} or -1 (all cores), got {str(jobs)[:20]}"
        )
    return jobs


_CONFIG_KEYS = {
    "name",
    "scenarios",
    "seeds",
    "controllers",
    "horizons",
    "steps",
    "stop_tol",
    "save_trajectories",
}


class SweepError(RuntimeError):
    """The sweep stopped before every run finished (for example a worker process died)."""


class SweepInterrupted(SweepError):
    """SIGINT or SIGTERM stopped the sweep; the finished runs are saved and it can be resumed."""

    def __init__(self, message: str, finished: int, total: int, signum: int) -> None:
        super().__init__(message)
        self.finished = finished
        self.total = total
        self.signum = signum


def is_timing_column(name: str) -> bool:
    """Whether a result column is a wall-clock measurement (differs between identical runs)."""
    return name in ("wall_s", "median_solve_s", "max_solve_s") or name.endswith("_time")


# ---------------------------------------------------------------------- specs and config
def is_scenario_file(value: str, base: Path | None = None) -> bool:
    """A scenario argument names a file when it ends in ``.toml`` or is an existing file."""
    if value.endswith(".toml"):
        return True
    path = Path(value) if base is None else base / value
    try:
        return path.is_file()
    except (OSError, ValueError):
        return False


def scenario_label(scenario: str) -> str:
    """Short filesystem-safe label: the name of a built-in, the stem of a file."""
    if _NAME_RE.match(scenario) and not scenario.endswith(".toml"):
        return scenario
    return re.sub(r"[^A-Za-z0-9._-]", "_", Path(scenario).stem) or "scenario"


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep. ``scenario`` is a built-in name or an absolute ``.toml`` path."""

    scenario: str
    seed: int | None
    controller: str
    horizon: int | None = None
    steps: int | None = None
    stop_tol: float | None = None
    scenario_sha256: str | None = None

    @property
    def label(self) -> str:
        return scenario_label(self.scenario)

    @property
    def id(self) -> str:
        """Stable id, e.g. ``paper-rigid__s0__mpc__H5`` (no seed part for a scenario file)."""
        parts = [self.label]
        if self.seed is not None:
            parts.append(f"s{self.seed}")
        parts.append(self.controller)
        if self.horizon is not None:
            parts.append(f"H{self.horizon}")
        return "__".join(parts)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunSpec:
        return cls(**d)


@dataclass(frozen=True)
class SweepConfig:
    """A validated sweep configuration (see the module docstring for the keys)."""

    name: str
    scenarios: tuple[str, ...]
    seeds: tuple[int, ...] = (0,)
    controllers: tuple[str, ...] = ("gradient",)
    horizons: tuple[int, ...] | None = None
    steps: int | None = None
    stop_tol: float | None = None
    save_trajectories: bool = False
    source: str = "sweep"
    scenario_hashes: tuple[str | None, ...] = field(default=(), repr=False)

    def specs(self) -> list[RunSpec]:
        """Every run of the grid, in a fixed order (scenario, seed, controller, horizon)."""
        out = []
        hashes = self.scenario_hashes or (None,) * len(self.scenarios)
        for scen, sha in zip(self.scenarios, hashes, strict=True):
            seeds: Sequence[int | None] = (None,) if sha is not None else self.seeds
            for seed in seeds:
                for ctrl in self.controllers:
                    hs: Sequence[int | None] = (None,)
                    if ctrl in HORIZON_CONTROLLERS and self.horizons is not None:
                        hs = self.horizons
                    for h in hs:
                        out.append(RunSpec(scen, seed, ctrl, h, self.steps, self.stop_tol, sha))
        return out


def _type_name(v: Any) -> str:
    return type(v).__name__


def _list_of(
    d: dict[str, Any], key: str, kind: type, where: str, check=None
) -> tuple[Any, ...] | None:
    if key not in d:
        return None
    val = d[key]
    if not isinstance(val, list):
        raise InputError(f"{where}: key '{key}' must be a list, got {_type_name(val)}")
    if not val:
        raise InputError(f"{where}: key '{key}' is an empty list")
    seen = set()
    for k, item in enumerate(val):
        if isinstance(item, bool) or not isinstance(item, kind):
            raise InputError(
                f"{where}: key '{key}' item {k} must be {kind.__name__}, got {_type_name(item)}"
            )
        if check is not None:
            check(item, k)
        if item in seen:
            raise InputError(f"{where}: key '{key}' repeats {item!r}")
        seen.add(item)
    return tuple(val)


def config_from_dict(
    d: Any, source: str = "sweep", base_dir: str | Path | None = None
) -> SweepConfig:
    """Validate a parsed TOML document (``{"sweep": {...}}``); ValueError names key and ``source``.

    Relative scenario paths are resolved against ``base_dir`` (default: the current directory).
    """
    where = source
    if not isinstance(d, dict):
        raise InputError(f"{where}: expected a TOML document with a [sweep] table")
    for key in d:
        if key != "sweep":
            raise InputError(f"{where}: unknown table or key '{key}' (expected [sweep])")
    if "sweep" not in d:
        raise InputError(f"{where}: missing [sweep] table")
    s = d["sweep"]
    if not isinstance(s, dict):
        raise InputError(f"{where}: 'sweep' must be a table, got {_type_name(s)}")
    for key in s:
        if key not in _CONFIG_KEYS:
            known = ", ".join(sorted(_CONFIG_KEYS))
            raise InputError(f"{where}: unknown key '{key}' in [sweep] (known: {known})")
    base = Path(base_dir) if base_dir is not None else Path.cwd()

    name = s.get("name", scenario_label(Path(source).stem) if source else "sweep")
    if not isinstance(name, str):
        raise InputError(f"{where}: key 'name' must be str, got {_type_name(name)}")
    if not _NAME_RE.match(name):
        raise InputError(f"{where}: key 'name' must use only letters, digits, '.', '_', '-'")

    def check_scenario(v: str, k: int) -> None:
        if not v.strip():
            raise InputError(f"{where}: key 'scenarios' item {k} is empty")

    scenarios = _list_of(s, "scenarios", str, where, check_scenario)
    if scenarios is None:
        raise InputError(f"{where}: missing key 'scenarios'")
    resolved: list[str] = []
    hashes: list[str | None] = []
    for k, v in enumerate(scenarios):
        if is_scenario_file(v, base):
            item = f"{where}: key 'scenarios' item {k}"
            try:
                path = (base / v).resolve()
            except (OSError, ValueError) as exc:
                raise InputError(f"{item}: bad path {v!r} ({exc})") from None
            resolved.append(str(path))
            hashes.append(_scenario_file_hash(path, item))
            continue
        try:
            scenario_mod.check_name(v)
        except InputError as exc:
            raise InputError(f"{where}: key 'scenarios' item {k}: {exc}") from None
        resolved.append(v)
        hashes.append(None)

    def check_seed(v: int, k: int) -> None:
        if v < 0:
            raise InputError(f"{where}: key 'seeds' item {k} must be >= 0, got {v}")

    seeds = _list_of(s, "seeds", int, where, check_seed) or (0,)

    def check_controller(v: str, k: int) -> None:
        if v not in CONTROLLERS:
            raise InputError(
                f"{where}: key 'controllers' item {k}: unknown controller '{v}' "
                f"(choose {', '.join(CONTROLLERS)})"
            )

    controllers = _list_of(s, "controllers", str, where, check_controller)
    if controllers is None:
        raise InputError(f"{where}: missing key 'controllers'")

    def check_horizon(v: int, k: int) -> None:
        scenario_mod.check_horizon(v, f"{where}: key 'horizons' item {k}")

    horizons = _list_of(s, "horizons", int, where, check_horizon)
    if horizons is not None and not any(c in HORIZON_CONTROLLERS for c in controllers):
        # as the command line refuses --horizon for them; it was silently ignored (regression)
        raise InputError(
            f"{where}: key 'horizons': none of the controllers takes a horizon (only "
            f"{', '.join(HORIZON_CONTROLLERS)} do)"
        )

    steps = s.get("steps")
    if steps is not None:
        if isinstance(steps, bool) or not isinstance(steps, int):
            raise InputError(f"{where}: key 'steps' must be int, got {_type_name(steps)}")
        if not 1 <= steps <= scenario_mod.MAX_STEPS:
            raise InputError(
                f"{where}: key 'steps' must be in 1..{scenario_mod.MAX_STEPS}, "
                f"got {str(steps)[:20]}"
            )
    stop_tol = s.get("stop_tol")
    if stop_tol is not None:
        if isinstance(stop_tol, bool) or not isinstance(stop_tol, int | float):
            raise InputError(
                f"{where}: key 'stop_tol' must be a number, got {_type_name(stop_tol)}"
            )
        try:
            stop_tol = float(stop_tol)
        except OverflowError:
            raise InputError(f"{where}: key 'stop_tol' is too large for a float") from None
        if not (math.isfinite(stop_tol) and stop_tol >= 0):
            raise InputError(f"{where}: key 'stop_tol' must be finite and >= 0, got {stop_tol}")
    save = s.get("save_trajectories", False)
    if not isinstance(save, bool):
        raise InputError(
            f"{where}: key 'save_trajectories' must be true or false, got {_type_name(save)}"
        )
    cfg = SweepConfig(
        name=name,
        scenarios=tuple(resolved),
        seeds=seeds,
        controllers=controllers,
        horizons=horizons,
        steps=steps,
        stop_tol=stop_tol,
        save_trajectories=save,
        source=source,
        scenario_hashes=tuple(hashes),
    )
    ids = Counter(spec.id for spec in cfg.specs())
    dup = [i for i, c in ids.items() if c > 1]
    if dup:
        raise InputError(f"{where}: key 'scenarios': two scenario files give the same id {dup[0]}")
    return cfg


def _scenario_file_hash(path: Path, where: str) -> str:
    from trajopt.scenario import load

    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{where}: no such scenario file {path}") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"{where}: cannot read {path} ({exc})") from None
    try:
        load(path)  # validate now rather than in every run
    except ValueError as exc:
        raise InputError(f"{where}: {exc}") from None
    return hashlib.sha256(data).hexdigest()


def load_config(path: str | Path) -> SweepConfig:
    """Read and validate a sweep configuration file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, expected a TOML file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read ({exc})") from None
    try:
        doc = tomllib.loads(text)
    except ValueError as exc:  # TOMLDecodeError, and tomllib's 4300-digit integer limit
        raise InputError(f"{path}: malformed TOML ({' '.join(str(exc).split())})") from None
    return config_from_dict(doc, source=str(path), base_dir=path.resolve().parent)


# ---------------------------------------------------------------------- one run
def build_scenario(spec: RunSpec):
    """The scenario of a spec (built-in by name and seed, or loaded from its file)."""
    from trajopt.scenario import NonRigidWarning, UnrealisedBearingsWarning, load, named

    with warnings.catch_warnings():
        # recorded as the "rigid" column (the command line warns once, when the config is read,
        # also about bearings it could not realise)
        warnings.simplefilter("ignore", NonRigidWarning)
        warnings.simplefilter("ignore", UnrealisedBearingsWarning)
        if spec.scenario_sha256 is not None or is_scenario_file(spec.scenario):
            if spec.scenario_sha256 is not None:
                now = hashlib.sha256(Path(spec.scenario).read_bytes()).hexdigest()
                if now != spec.scenario_sha256:
                    # the run's spec (and its result file) would name the old contents
                    raise InputError(
                        f"scenario file {spec.scenario} changed since the sweep was configured "
                        "(its SHA-256 differs); run the sweep again to pick up the new file"
                    )
            return load(spec.scenario)
        return named(spec.scenario, 0 if spec.seed is None else spec.seed)


def summarize(traj, scenario, wall_s: float | None = None) -> dict[str, Any]:
    """Flat, JSON-ready summary of a run (the result columns of :data:`COLUMNS` it determines).

    ``energy`` and ``total_cost`` are the energy part and the whole closed-loop cost of eq. (17)
    (:attr:`Trajectory.cost_energy`, :attr:`Trajectory.total_cost`); ``steps_to_1e-6`` is the
    first step with bearing error below 1e-6 (``None`` if never). Every ``info`` key whose values
    are numbers is averaged over the steps that report it, as ``mean_KEY``.
    """
    rep = scenario.rigidity()
    times = [float(t) for t in traj.solve_time]
    counts = Counter(str(s) for s in traj.status)
    out: dict[str, Any] = {
        "n": scenario.n,
        "m": scenario.m,
        "rigid": bool(rep.rigid),
        "rigidity_deficit": int(rep.deficit),
        "steps_run": traj.n_steps,
        "stop_reason": traj.stop_reason,
        "initial_error": float(traj.bearing_error[0]),
        "final_error": traj.final_error,
        "steps_to_1e-6": traj.steps_to(1e-6),
        "energy": traj.cost_energy,
        "total_cost": traj.total_cost,
        "median_solve_s": statistics.median(times) if times else None,
        "max_solve_s": max(times) if times else None,
        "failures": traj.failures,
        "status_counts": json.dumps(dict(sorted(counts.items()))),
    }
    sums: dict[str, list[float]] = {}
    for info in traj.info:
        for key, val in info.items():
            if isinstance(val, bool) or not isinstance(val, int | float | np.integer | np.floating):
                continue
            if math.isfinite(float(val)):
                sums.setdefault(str(key), []).append(float(val))
    for key in sorted(sums):
        out[f"mean_{key}"] = float(np.mean(sums[key]))
    if wall_s is not None:
        out["wall_s"] = wall_s
    return {k: jsonable(v) for k, v in out.items()}


def _run(spec: RunSpec):
    from trajopt.controllers import make_controller
    from trajopt.simulate import simulate

    t0 = time.perf_counter()
    result: dict[str, Any] = dict.fromkeys(COLUMNS)
    result |= {
        "id": spec.id,
        "scenario": spec.label,
        "seed": spec.seed,
        "controller": spec.controller,
        "horizon": spec.horizon,
        "steps": spec.steps,
        "stop_tol": spec.stop_tol,
    }
    traj = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            scenario = build_scenario(spec)
            controller = make_controller(spec.controller, spec.horizon)
            traj = simulate(scenario, controller, steps=spec.steps, stop_tol=spec.stop_tol)
            result.update(summarize(traj, scenario))
            result["status"] = "ok"
        except Exception as exc:  # a failing run is a result, it never stops the sweep
            msg = " ".join(str(exc).split())
            result["status"] = f"error: {type(exc).__name__}: {msg}"[:500]
            traj = None
    # warnings (solver chatter) are counted, not printed by every worker
    messages = Counter(f"{w.category.__name__}: {w.message}" for w in caught)
    result["warnings"] = sum(messages.values())
    result["warning_messages"] = [f"{m} (x{c})" for m, c in messages.most_common(5)]
    result["wall_s"] = time.perf_counter() - t0
    return result, traj


def run_spec(spec: RunSpec) -> dict[str, Any]:
    """Run one spec and return its flat result dict (``status`` is ``"ok"`` or ``"error: ..."``)."""
    return _run(spec)[0]


# ---------------------------------------------------------------------- files
def _is_our_temp_file(sub: str, name: str) -> bool:
    """Whether ``name`` in ``sub`` is a temp file this module's writers create: ``.NAME.*.tmp``
    of :func:`trajopt.jsonio.atomic_write_text` (in the output directory itself only for its own
    ``sweep.json`` and ``results.csv``), ``ID.npz.tmp.npz`` of ``Trajectory.save``. A user's own
    ``*.tmp`` files are never touched (regression: ``--out .`` deleted them)."""
    ours = name.startswith(".") and name.endswith(TMP_SUFFIX)
    if sub == ".":
        return ours and name.startswith((".sweep.json.", ".results.csv."))
    if sub == "trajectories":
        return ours or name.endswith(".npz.tmp.npz")
    return ours


def remove_stale_temp_files(out_dir: str | Path) -> int:
    """Delete temp files left in ``runs/``, ``trajectories/`` and the output directory by a killed
    process (only the ones this module writes, :func:`_is_our_temp_file`)."""
    count = 0
    for sub in ("runs", "trajectories", "."):
        d = Path(out_dir) / sub
        if not d.is_dir():
            continue
        for entry in os.scandir(d):
            if entry.is_file() and _is_our_temp_file(sub, entry.name):
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(entry.path)
                    count += 1
    return count


def result_path(out_dir: str | Path, spec: RunSpec) -> Path:
    return Path(out_dir) / "runs" / f"{spec.id}.json"


def trajectory_path(out_dir: str | Path, spec: RunSpec) -> Path:
    return Path(out_dir) / "trajectories" / f"{spec.id}.npz"


def read_result(out_dir: str | Path, spec: RunSpec) -> dict[str, Any] | None:
    """The stored result of ``spec``, or ``None`` if absent, unreadable or of another spec."""
    try:
        data = json.loads(result_path(out_dir, spec).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("spec") != spec.to_dict():
        return None
    return data


def execute(spec: RunSpec, out_dir: str | Path, save_trajectory: bool = False) -> dict[str, Any]:
    """Run ``spec`` and write its result file at once (the worker's task in every backend)."""
    out_dir = Path(out_dir)
    result, traj = _run(spec)
    if save_trajectory and traj is not None:
        path = trajectory_path(out_dir, spec)
        path.parent.mkdir(parents=True, exist_ok=True)
        traj.save(path)
        with open(path, "rb") as f:
            os.fsync(f.fileno())
    return _write_result(
        out_dir, spec, {**result, "spec": spec.to_dict(), "code": code_fingerprint()}
    )


def _write_result(out_dir: str | Path, item: Any, record: dict[str, Any]) -> dict[str, Any]:
    """Write ``record`` as ``item``'s result file (strict JSON, atomic rename) and return it."""
    path = result_path(out_dir, item)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(record, allow_nan=False, indent=1))
    return record


def write_results_csv(path: str | Path, results: Sequence[dict[str, Any]]) -> Path:
    """All results as one CSV: :data:`COLUMNS` first, then any ``mean_*`` columns, sorted."""
    extra = sorted({k for r in results for k in r if k not in COLUMNS and k not in NOT_COLUMNS})
    buf = io.StringIO()
    w = csv.DictWriter(
        buf, fieldnames=[*COLUMNS, *extra], extrasaction="ignore", lineterminator="\n"
    )
    w.writeheader()
    for r in results:
        w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    return atomic_write_text(path, buf.getvalue())


# ---------------------------------------------------------------------- the sweep
@dataclass
class SweepResult:
    """What :func:`run_sweep` did: ids computed now, ids already done, failed ids, results."""

    out_dir: Path
    csv: Path
    results: list[dict[str, Any]]
    computed: list[str]
    skipped: list[str]
    failed: list[str]

    @property
    def with_failed_steps(self) -> list[str]:
        """Ids of completed runs with at least one failed step (``failures > 0``)."""
        return [
            r["id"]
            for r in self.results
            if r.get("status") == "ok" and int(r.get("failures") or 0) > 0
        ]


class _SignalGuard:
    """Turn the first SIGINT/SIGTERM into KeyboardInterrupt; ignore further ones while stopping."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        if self.signum is not None:
            return
        self.signum = signum
        raise KeyboardInterrupt

    def __enter__(self) -> _SignalGuard:
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handler)
        return self

    def stopping(self) -> None:
        if self.signum is None:
            self.signum = signal.SIGINT

    def __exit__(self, *exc: Any) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


def _iter_joblib(fn: Callable, calls: Iterator[tuple], jobs: int) -> Iterator[dict[str, Any]]:
    """``fn(*args)`` for every ``args`` of ``calls`` in joblib's loky processes, results as they
    finish (one task per batch, so a finished run is reported and written at once)."""
    from joblib import Parallel, delayed

    par = Parallel(n_jobs=jobs, backend="loky", return_as="generator_unordered", batch_size=1)
    yield from par(delayed(fn)(*args) for args in calls)


def connect(address: str, timeout: float = 10.0):
    """A ``distributed.Client`` for ``address``; OSError (naming it) when it cannot connect."""
    try:
        from distributed import Client
    except ImportError as exc:
        raise SweepError(f"--scheduler needs dask.distributed ({exc})") from None
    try:
        return Client(address, timeout=f"{timeout}s")
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        msg = " ".join(str(exc).split())
        raise OSError(f"cannot connect to the Dask scheduler {address!r}: {msg}") from None


def _iter_dask(todo, out_dir, save, client) -> Iterator[dict[str, Any]]:
    from distributed import as_completed

    token = os.urandom(4).hex()
    futures = []
    try:
        futures = [
            client.submit(execute, spec, str(out_dir), save, key=f"trajopt-{spec.id}-{token}")
            for spec in todo
        ]
        for _future, record in as_completed(futures, with_results=True):
            spec = RunSpec.from_dict(record["spec"])
            if read_result(out_dir, spec) is None:  # worker without our filesystem
                atomic_write_text(
                    result_path(out_dir, spec), json.dumps(record, allow_nan=False, indent=1)
                )
            yield record
    finally:
        if futures:
            with contextlib.suppress(Exception):
                client.cancel(futures)


def run_sweep(
    config: SweepConfig,
    out_dir: str | Path | None = None,
    jobs: int = 1,
    scheduler: Any = None,
    progress: bool | None = None,
    retry_failed: bool = False,
) -> SweepResult:
    """Run (or resume) a sweep; return what was done. See the module docstring.

    Parameters
    ----------
    config : SweepConfig
    out_dir : output directory (default ``sweeps/<name>``).
    jobs : 1 runs in-process; more (or -1, all cores) uses joblib's loky processes.
    scheduler : a Dask scheduler address ``tcp://HOST:PORT`` or a ``distributed.Client``.
    progress : tqdm bar over runs; ``None`` shows it only on a terminal.
    retry_failed : recompute runs whose stored result is a failure.

    Raises
    ------
    SweepInterrupted : on SIGINT/SIGTERM (finished runs are kept).
    SweepError : when the backend fails (for example a worker process was killed) or another
        sweep holds the output directory.
    """
    check_jobs(jobs)
    out = Path("sweeps") / config.name if out_dir is None else Path(out_dir)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    with _exclusive(out):
        own_client = None
        if isinstance(scheduler, str):  # connect first: a wrong address is not a stopped sweep
            scheduler = own_client = connect(scheduler)
        try:
            return _run_sweep(config, out, jobs, scheduler, progress, retry_failed)
        finally:
            if own_client is not None:
                with contextlib.suppress(Exception):
                    own_client.close()


@contextlib.contextmanager
def _exclusive(out: Path) -> Iterator[None]:
    """Hold ``<out>/.lock`` (flock) so that two sweeps never share an output directory."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with open(out / ".lock", "a") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise SweepError(f"another sweep is running in {out}") from None
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def _read_all(out: Path, items: Sequence[Any]) -> list[dict[str, Any]]:
    """Every item's result, in order, read back from its file after a run."""
    results = [read_result(out, t) for t in items]
    missing = [t.id for t, r in zip(items, results, strict=True) if r is None]
    if missing:
        raise SweepError(f"result file missing after the run: {missing[0]}")
    return results  # type: ignore[return-value]


#: Exceptions of the machine or its processes, not of this code: a resume can get past them.
_ENVIRONMENTAL_NAMES = frozenset(
    {
        "TerminatedWorkerError",  # joblib/loky: a worker died (killed, out of memory)
        "CommClosedError",  # dask.distributed: a scheduler or worker connection was lost
        "StreamClosedError",
        "KilledWorker",
        "TimeoutError",  # multiprocessing's own class is not the builtin
        "CancelledError",  # dask's FutureCancelledError derives from it
    }
)


def _chain(exc: BaseException) -> list[BaseException]:
    """``exc`` and the exceptions it was raised from or during (``__cause__``, ``__context__``)."""
    out: list[BaseException] = []
    e: BaseException | None = exc
    while e is not None and e not in out and len(out) < 20:
        out.append(e)
        e = e.__cause__ or e.__context__
    return out


def _fault_kind(exc: BaseException) -> str:
    """``"machine"``: a failure of the machine (disk, memory, processes, network) after which
    running the sweep again can get further; ``"import"``: a module is missing (on a worker, or
    here); ``"program"``: a fault of this code, which a resume would repeat. The whole chain of
    causes is looked at (a library may wrap an ``OSError``)."""
    for e in _chain(exc):
        names = {t.__name__ for t in type(e).__mro__}
        if isinstance(e, OSError | MemoryError) or names & _ENVIRONMENTAL_NAMES:
            return "machine"
        # loky's BrokenProcessPool means a dead worker only when it says so; it is also raised
        # when a task cannot be unpickled in the worker (a program fault or version skew)
        if "BrokenProcessPool" in names and "terminated" in str(e):
            return "machine"
        if isinstance(e, ImportError):
            return "import"
    return "program"


_TRAJOPT_DIR = str(Path(__file__).resolve().parent)
_REMOTE_FRAME = re.compile(r'File "([^"]+)", line (\d+)')


def _fault_place(exc: BaseException) -> str:
    """``FILE:LINE`` of the innermost frame inside the trajopt package, over the chain of causes
    and joblib's remote traceback text (a worker's fault is re-raised in the parent with the
    worker's traceback as a string cause); the innermost frame of all when none is ours."""
    ours: list[tuple[str, int]] = []
    last: tuple[str, int] | None = None
    for e in reversed(_chain(exc)):  # outermost cause first, so the raise site comes last
        frames = [(f.filename, f.lineno or 0) for f in traceback.extract_tb(e.__traceback__)]
        frames += [(f, int(n)) for f, n in _REMOTE_FRAME.findall(str(e))]
        for f in frames:
            last = f
            if str(Path(f[0]).resolve()).startswith(_TRAJOPT_DIR):
                ours.append(f)
    place = ours[-1] if ours else last
    return "" if place is None else f"{Path(place[0]).name}:{place[1]}"


def _drive(
    iterate: Callable[[], Iterator[dict[str, Any]]],
    collect: Callable[[], Any],
    *,
    out: Path,
    label: str,
    desc: str,
    total: int,
    initial: int,
    finished: Callable[[], int],
    progress: bool | None,
    local: bool,
    hint: str,
) -> tuple[list[str], Any]:
    """Consume the result records of ``iterate()`` under a progress bar and the signal guard,
    then ``collect()``; return ``(ids computed now, what collect returned)``.

    The one place where a run of many results is stopped safely: SIGINT/SIGTERM raise
    :class:`SweepInterrupted`, a failed backend or a missing result :class:`SweepError`, each
    after the backend is closed (joblib kills its workers) and, for local workers, the temp files
    are removed; the message counts the finished results and ends with ``hint``.
    """
    from tqdm.auto import tqdm

    computed: list[str] = []
    with _SignalGuard() as guard:
        try:
            bar = tqdm(
                total=total,
                initial=initial,
                desc=desc,
                unit="run",
                disable=None if progress is None else not progress,
            )
            with bar:
                it = iterate()
                # closing: on any exception the backend stops before the temp files are swept
                with contextlib.closing(it), warnings.catch_warnings():  # type: ignore[type-var]
                    # loky replaces a worker whose memory grew by 300 MB since its first task
                    # (long-horizon programs) and warns; it checks between tasks, none is lost
                    warnings.filterwarnings("ignore", message="A worker stopped while some jobs")
                    for record in it:
                        computed.append(record["id"])
                        bar.update(1)
            collected = collect()
        except KeyboardInterrupt:
            guard.stopping()
            if local:
                remove_stale_temp_files(out)  # the workers are dead by now
            name = signal.Signals(guard.signum).name
            n_done = finished()
            raise SweepInterrupted(
                f"{label} interrupted by {name}: {n_done} of {total} runs finished "
                f"(in {out / 'runs'}); {hint}",
                n_done,
                total,
                int(guard.signum),
            ) from None
        except SweepError as exc:
            if local:
                remove_stale_temp_files(out)
            raise SweepError(f"{exc}; {finished()} of {total} runs finished, {hint}") from None
        except Exception as exc:
            if local:
                remove_stale_temp_files(out)
            msg = " ".join(str(exc).split())
            kind = _fault_kind(exc)
            if kind == "machine" and type(exc).__name__ in (
                "TerminatedWorkerError",
                "BrokenProcessPool",
            ):
                codes = re.search(r"exit codes of the workers are (\{[^}]*\})", msg)
                msg = "a worker process was terminated" + (
                    f" (exit codes {codes.group(1)})" if codes else ""
                )
            why = hint
            if kind == "import":
                why = (
                    "a module could not be imported: check that trajopt and its dependencies "
                    f"are installed where the runs execute (every dask worker), then {hint}"
                )
            elif kind == "program":
                # a fault in this code, not in the machine: a resume would stop the same way
                where = _fault_place(exc)
                why = (
                    f"this is a program fault{' at ' + where if where else ''}, not a machine "
                    "failure: resuming keeps the finished runs but will likely stop the same "
                    "way; please report it"
                )
            raise SweepError(
                f"{label} stopped ({type(exc).__name__}: {msg}); {finished()} of {total} runs "
                f"finished (in {out / 'runs'}); {why}"
            ) from exc
    return computed, collected


def _run_sweep(
    config: SweepConfig,
    out: Path,
    jobs: int,
    scheduler: Any,
    progress: bool | None,
    retry_failed: bool,
) -> SweepResult:

    remove_stale_temp_files(out)
    specs = config.specs()
    # the results table describes one finished sweep: an old one must not stand beside the new
    # configuration while this run is incomplete (it is rewritten at the end)
    with contextlib.suppress(FileNotFoundError):
        (out / "results.csv").unlink()
    meta = {
        "name": config.name,
        "source": config.source,
        "config": {
            k: v
            for k, v in dataclasses.asdict(config).items()
            if k not in ("source", "scenario_hashes")
        },
        "runs": [s.id for s in specs],
        "code": code_fingerprint(),
    }
    atomic_write_text(out / "sweep.json", json.dumps(meta, indent=1, allow_nan=False))

    stored = {s.id: read_result(out, s) for s in specs}  # each result file read once here

    def done(spec: RunSpec) -> bool:
        r = stored[spec.id]
        if r is None:
            return False
        ok = r.get("status") == "ok"
        if retry_failed and not ok:
            return False
        if config.save_trajectories and ok and not trajectory_path(out, spec).is_file():
            return False
        return True

    todo = [s for s in specs if not done(s)]
    todo_ids = {s.id for s in todo}
    skipped = [s.id for s in specs if s.id not in todo_ids]
    local = scheduler is None
    # stored results computed by other library code
    other = [i for i in skipped if stored[i].get("code") != code_fingerprint()]  # type: ignore[union-attr]
    if other:
        # kept (a sweep is a cache of expensive runs), but never silently: the user decides
        warnings.warn(
            f"sweep '{config.name}': {len(other)} stored results (e.g. {other[0]}) were computed "
            f"by other trajopt code than this one ({code_fingerprint()}); delete "
            f"{out / 'runs'} to recompute them",
            stacklevel=3,
        )

    def finished() -> int:
        return sum(read_result(out, s) is not None for s in specs)

    def iterate() -> Iterator[dict[str, Any]]:
        if not todo:
            return (r for r in ())
        if scheduler is not None:
            return _iter_dask(todo, out, config.save_trajectories, scheduler)
        if jobs == 1:
            return (execute(s, out, config.save_trajectories) for s in todo)
        save = config.save_trajectories
        return _iter_joblib(execute, ((s, str(out), save) for s in todo), jobs)

    def collect() -> tuple[list[dict[str, Any]], Path]:
        results = _read_all(out, specs)
        return results, write_results_csv(out / "results.csv", results)

    computed, (results, csv_path) = _drive(
        iterate,
        collect,
        out=out,
        label=f"sweep '{config.name}'",
        desc=f"sweep {config.name}",
        total=len(specs),
        initial=len(skipped),
        finished=finished,
        progress=progress,
        local=local,
        hint="run the same command again to resume",
    )
    failed = [r["id"] for r in results if r["status"] != "ok"]  # type: ignore[index]
    return SweepResult(out, csv_path, results, computed, skipped, failed)  # type: ignore[arg-type]


# ---------------------------------------------------------------------- other kinds of runs
def execute_task(
    compute: Callable[[Any], dict[str, Any]], task: Any, out_dir: str | Path
) -> dict[str, Any]:
    """Compute one task of :func:`run_tasks` and write its result file at once (atomic rename).

    The record is ``compute(task)`` plus ``"id"`` and ``"spec": task.to_dict()``, so that
    :func:`read_result` recognises it exactly as it recognises a :class:`RunSpec`'s result.
    """
    return _write_result(out_dir, task, {**compute(task), "id": task.id, "spec": task.to_dict()})


def run_tasks(
    tasks: Sequence[Any],
    out_dir: str | Path,
    compute: Callable[[Any], dict[str, Any]],
    jobs: int = 1,
    progress: bool | None = None,
    desc: str = "runs",
) -> tuple[list[dict[str, Any]], list[str], list[str]]:
    """Run (or resume) tasks that are not :class:`RunSpec` with the guarantees of :func:`run_sweep`.

    A task is any picklable object with an ``id`` (letters, digits, ``._-``; unique) and a
    ``to_dict()`` of JSON values; ``compute(task)`` (a module-level function, so that joblib's loky
    processes can import it) returns its JSON-ready result dict. Each finished task is written at
    once to ``<out_dir>/runs/<id>.json`` by :func:`execute_task`; a task whose result file holds
    its spec is skipped; the output directory is locked; SIGINT/SIGTERM raise
    :class:`SweepInterrupted` and a broken backend :class:`SweepError`, both after removing temp
    files and with every finished result kept. ``jobs``: 1 in-process, more (or -1) joblib/loky.

    Returns ``(results in task order, ids computed now, ids already done)``.
    """

    check_jobs(jobs)
    ids = Counter(t.id for t in tasks)
    dup = [i for i, c in ids.items() if c > 1]
    if dup:
        raise InputError(f"run_tasks: task id {dup[0]!r} appears {ids[dup[0]]} times")
    out = Path(out_dir)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    with _exclusive(out):
        remove_stale_temp_files(out)
        todo = [t for t in tasks if read_result(out, t) is None]
        todo_ids = {t.id for t in todo}
        skipped = [t.id for t in tasks if t.id not in todo_ids]

        def finished() -> int:
            return sum(read_result(out, t) is not None for t in tasks)

        def iterate() -> Iterator[dict[str, Any]]:
            if not todo:
                return (r for r in ())
            if jobs == 1:
                return (execute_task(compute, t, out) for t in todo)
            return _iter_joblib(execute_task, ((compute, t, str(out)) for t in todo), jobs)

        computed, results = _drive(
            iterate,
            lambda: _read_all(out, tasks),
            out=out,
            label=desc,
            desc=desc,
            total=len(tasks),
            initial=len(skipped),
            finished=finished,
            progress=progress,
            local=True,
            hint="run it again to resume",
        )
    return results, computed, skipped  # type: ignore[return-value]
