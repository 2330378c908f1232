"""Sweeps: a grid of scenarios x seeds x controllers x horizons, read from TOML into
:class:`~trajopt.runs.RunSpec` objects and run by :func:`trajopt.runs.run_specs`.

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

A scenario file has a fixed initial state, so it runs once per controller and horizon (no seed),
and its SHA-256 is part of the run's spec: a file edited after the configuration was read is
refused (a failed run). A built-in scenario runs once per seed. Controllers without a horizon run
once per scenario and seed. Each run's id is stable, such as ``paper-rigid__s0__mpc__H5``.

Output directory::

    <out>/runs/<id>.json          one file per finished run (:class:`~trajopt.runs.RunStore`)
    <out>/trajectories/<id>.npz   with save_trajectories = true (written before the run file)
    <out>/results.csv             every record in grid order (:meth:`RunRecord.row`), rewritten
                                  at the end of each sweep and removed when one starts
    <out>/sweep.json              the configuration, the run ids and the code fingerprint

Resume: running the same sweep again removes stale temp files, reuses every run file that holds
the same spec (code fingerprint included: runs of other trajopt code are recomputed, with a
warning) and computes only what is missing. A run that cannot be set up is a failed record
(``status = "error: ..."``), not retried unless ``retry_failed`` is set; a run that completes with
failed steps has ``status = "ok"`` with the count in ``failures`` and the words in
``status_counts`` (:attr:`SweepResult.with_failed_steps`; the command line warns about them).
SIGINT/SIGTERM, a killed worker and Dask clusters: :mod:`trajopt.runs.driver`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import tomllib
import warnings
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trajopt import scenario as scenario_mod
from trajopt.controllers import CONTROLLERS
from trajopt.errors import InputError
from trajopt.jsonio import atomic_write_text
from trajopt.provenance import code_fingerprint
from trajopt.runs import (
    HORIZON_CONTROLLERS,
    MAX_JOBS,
    RunError,
    RunInterrupted,
    RunRecord,
    RunSpec,
    RunStore,
    build_scenario,
    check_jobs,
    client_for,
    compute,
    connect,
    is_scenario_file,
    is_timing_column,
    run_specs,
    scenario_label,
)

__all__ = [
    "HORIZON_CONTROLLERS",
    "MAX_JOBS",
    "RunSpec",
    "SweepConfig",
    "SweepError",
    "SweepInterrupted",
    "SweepResult",
    "build_scenario",
    "check_jobs",
    "config_from_dict",
    "connect",
    "is_scenario_file",
    "is_timing_column",
    "load_config",
    "run_spec",
    "run_sweep",
    "write_results_csv",
]

#: A sweep stopped before every run finished: :class:`trajopt.runs.RunError` itself.
SweepError = RunError
#: SIGINT or SIGTERM stopped a sweep: :class:`trajopt.runs.RunInterrupted` itself.
SweepInterrupted = RunInterrupted

_NAME_RE = re.compile(r"^[A-Za-z0-9._-]+$")

#: Keys of the [sweep] table.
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
        code = code_fingerprint()
        for scen, sha in zip(self.scenarios, hashes, strict=True):
            seeds: Sequence[int | None] = (None,) if sha is not None else self.seeds
            for seed in seeds:
                for ctrl in self.controllers:
                    hs: Sequence[int | None] = (None,)
                    if ctrl in HORIZON_CONTROLLERS and self.horizons is not None:
                        hs = self.horizons
                    for h in hs:
                        out.append(
                            RunSpec(
                                scenario=scen,
                                seed=seed,
                                controller=ctrl,
                                horizon=h,
                                steps=self.steps,
                                stop_tol=self.stop_tol,
                                scenario_sha256=sha,
                                code=code,
                            )
                        )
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
def run_spec(spec: RunSpec) -> RunRecord:
    """Run one spec in-process and return its record (``status`` ``"ok"`` or ``"error: ..."``)."""
    return compute(spec)[0]


def write_results_csv(path: str | Path, records: Sequence[RunRecord]) -> Path:
    """Every record as one CSV row (:meth:`trajopt.runs.RunStore.write_csv`)."""
    return RunStore.write_csv(path, records)


# ---------------------------------------------------------------------- the sweep
@dataclass
class SweepResult:
    """What :func:`run_sweep` did: the records in grid order, the ids computed now, already
    done and failed, and the results table."""

    out_dir: Path
    csv: Path
    records: list[RunRecord]
    computed: list[str]
    skipped: list[str]
    failed: list[str]

    @property
    def with_failed_steps(self) -> list[str]:
        """Ids of completed runs with at least one failed step (``failures > 0``)."""
        return [r.id for r in self.records if r.ok and (r.failures or 0) > 0]

    def record(self, run_id: str) -> RunRecord:
        """The record of one run by its id."""
        for r in self.records:
            if r.id == run_id:
                return r
        raise InputError(f"sweep has no run {run_id!r}")


def _other_code(store: RunStore, specs: Sequence[RunSpec]) -> list[str]:
    """Ids whose stored run is of this spec but was computed by other code."""
    out = []
    for s in specs:
        r = store.read_any(s)
        if r is None or dataclasses.replace(r.spec, code=s.code) != s:
            continue
        if r.spec.code != s.code or r.code != s.code:
            out.append(s.id)
    return out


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
    SweepError : when the machinery fails (for example a worker process was killed) or another
        sweep holds the output directory.
    """
    check_jobs(jobs)
    out = Path("sweeps") / config.name if out_dir is None else Path(out_dir)
    store = RunStore(out)
    specs = config.specs()
    with store.lock(), client_for(scheduler) as client:
        store.remove_stale_temp_files()
        # the results table describes one finished sweep: an old one must not stand beside the
        # new configuration while this run is incomplete (it is rewritten at the end)
        (out / "results.csv").unlink(missing_ok=True)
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
        other = _other_code(store, specs)
        if other:
            warnings.warn(
                f"sweep '{config.name}': {len(other)} stored results (e.g. {other[0]}) were "
                f"computed by other trajopt code than this one ({code_fingerprint()}); they are "
                "recomputed",
                stacklevel=2,
            )
        batch = run_specs(
            specs,
            store,
            jobs=jobs,
            scheduler=client,
            progress=progress,
            label=f"sweep '{config.name}'",
            desc=f"sweep {config.name}",
            hint="run the same command again to resume",
            retry_failed=retry_failed,
            save_trajectories=config.save_trajectories,
            after=lambda records: write_results_csv(out / "results.csv", records),
        )
    return SweepResult(out, batch.after, batch.records, batch.computed, batch.skipped, batch.failed)
