"""Study work that is not a closed-loop run: keyed tasks, one JSON file per finished task.

A task is a module-level function and a JSON-ready mapping of its parameters; its result (a
JSON-ready mapping) is written to ``<out>/tasks/<key>.json`` with the parameters and the code
fingerprint the moment it is done, by the process that computed it. :func:`run_tasks` reuses a
stored result only for the same parameters and the same code, runs the rest in-process or in
joblib's processes, and on SIGINT/SIGTERM keeps every finished task and raises
:class:`~trajopt.runs.RunInterrupted` (a rerun resumes).

Examples
--------
>>> import tempfile
>>> out = tempfile.mkdtemp()
>>> tasks = [Task("a", {"x": 2}), Task("b", {"x": 3})]
>>> [r["square"] for r in run_tasks(_square, tasks, out)]
[4, 9]
>>> done = []
>>> _ = run_tasks(_square, tasks, out, done)
>>> done  # every one found on disk
['a', 'b']
"""

from __future__ import annotations

import json
import signal
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trajopt.jsonio import jsonable, write_json
from trajopt.provenance import code_fingerprint
from trajopt.runs import RunInterrupted
from trajopt.runs.faults import SignalGuard

__all__ = ["Task", "run_tasks"]


@dataclass(frozen=True)
class Task:
    """One task: a file-safe ``key`` and the parameters its function is called with."""

    key: str
    params: dict[str, Any]


def _path(out: Path, key: str) -> Path:
    return out / "tasks" / f"{key}.json"


def _stored(out: Path, task: Task, code: str) -> dict[str, Any] | None:
    try:
        d = json.loads(_path(out, task.key).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(d, dict) or d.get("code") != code:
        return None
    if d.get("params") != jsonable(task.params):
        return None
    result = d.get("result")
    return result if isinstance(result, dict) else None


def _execute(func: Callable[..., dict], task: Task, out: str, code: str) -> tuple[str, dict]:
    result = jsonable(func(**task.params))
    _path(Path(out), task.key).parent.mkdir(parents=True, exist_ok=True)
    write_json(
        _path(Path(out), task.key),
        {"key": task.key, "code": code, "params": jsonable(task.params), "result": result},
    )
    return task.key, result


def run_tasks(
    func: Callable[..., dict],
    tasks: Sequence[Task],
    out_dir: str | Path,
    skipped: list[str] | None = None,
    jobs: int = 1,
    label: str = "tasks",
) -> list[dict[str, Any]]:
    """Every task's result, in order: stored ones reused, the rest computed (``jobs`` > 1:
    joblib's loky processes); ``skipped`` (if given) receives the keys found done."""
    out = Path(out_dir)
    code = code_fingerprint()
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ValueError(f"{label}: task keys must be unique")
    results: dict[str, dict] = {}
    for t in tasks:
        r = _stored(out, t, code)
        if r is not None:
            results[t.key] = r
            if skipped is not None:
                skipped.append(t.key)
    todo = [t for t in tasks if t.key not in results]
    with SignalGuard() as guard:
        try:
            if jobs == 1 or len(todo) <= 1:
                for t in todo:
                    k, r = _execute(func, t, str(out), code)
                    results[k] = r
            elif todo:
                from joblib import Parallel, delayed

                par = Parallel(n_jobs=jobs, backend="loky", return_as="generator_unordered")
                for k, r in par(delayed(_execute)(func, t, str(out), code) for t in todo):
                    results[k] = r
        except KeyboardInterrupt:
            guard.stopping()
            done = sum(_stored(out, t, code) is not None for t in tasks)
            name = signal.Signals(guard.signum).name
            raise RunInterrupted(
                f"{label} interrupted by {name}: {done} of {len(tasks)} tasks finished (in "
                f"{out / 'tasks'}); run it again to resume",
                done,
                len(tasks),
                int(guard.signum),  # type: ignore[arg-type]
            ) from None
    return [results[k] for k in keys]


def _square(x: int) -> dict[str, int]:
    """The doctest's task."""
    return {"square": x * x}
