"""The task of every worker: one run's scenario and a fresh controller from its spec, the closed
loop on the exact plant, and the record.

:func:`compute` is a pure function of the spec (up to timing): the scenario is rebuilt from it
(a built-in by name and seed, a file checked against its SHA-256, a Monte Carlo initial
condition from its seed), and the controller is a new object every time (a reused ConvexMPC
would start its solver from the previous run and give other last digits). A run that cannot be
set up or raises is a failed record, never an exception; so is a spec for other library code
than the process runs (a Dask worker of another installation). :func:`execute` is the task
every backend runs: compute, then write the run file at once.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import time
import warnings
from collections import Counter
from pathlib import Path
from typing import Any

from trajopt.errors import InputError, recordable_error
from trajopt.provenance import code_fingerprint
from trajopt.runs.initial import with_initial_condition
from trajopt.runs.record import RunRecord
from trajopt.runs.spec import RunSpec
from trajopt.runs.store import RunStore
from trajopt.scenario import Scenario

__all__ = ["build_controller", "build_scenario", "compute", "execute"]


def build_scenario(spec: RunSpec) -> Scenario:
    """The scenario of a spec: a built-in by name and seed, or its file (refused when the file's
    SHA-256 is no longer the spec's), started from the spec's initial condition if it has one.

    Rigidity and unrealised bearings are not warned about per run: they are the record's
    ``rigid`` column, and a sweep warns once when it reads its configuration.
    """
    from trajopt.scenario import NonRigidWarning, UnrealisedBearingsWarning, load, named

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NonRigidWarning)
        warnings.simplefilter("ignore", UnrealisedBearingsWarning)
        if spec.is_file:
            if spec.scenario_sha256 is not None:
                now = hashlib.sha256(Path(spec.scenario).read_bytes()).hexdigest()
                if now != spec.scenario_sha256:
                    raise InputError(
                        f"scenario file {spec.scenario} changed since the runs were configured "
                        "(its SHA-256 differs); configure them again to use the new file"
                    )
            base = load(spec.scenario)
        else:
            base = named(spec.scenario, 0 if spec.seed is None else spec.seed)
        if spec.ic is None:
            return base
        return with_initial_condition(base, spec.ic, spec.index, spec.ic_seed)  # type: ignore[arg-type]


def build_controller(spec: RunSpec):
    """A new controller for a spec: its name, horizon and options."""
    from trajopt.controllers import make_controller

    return make_controller(spec.controller, spec.horizon, **dict(spec.options))


def compute(spec: RunSpec, progress: bool = False) -> tuple[RunRecord, Any]:
    """Run ``spec`` in closed loop: ``(record, trajectory)``, the trajectory ``None`` for a
    failed run. Warnings are counted in the record (the five most frequent kept as text), not
    printed by every worker."""
    from trajopt.simulate import simulate

    if spec.code != code_fingerprint():
        # a worker of another installation: its numbers would be stored as the spec's code's
        return RunRecord(
            spec=spec,
            status=f"error: CodeMismatch: this process runs trajopt code {code_fingerprint()}, "
            f"the spec asks for {spec.code:.20} (install the same trajopt everywhere)",
            code=spec.code,
        ), None
    t0 = time.perf_counter()
    c0 = time.process_time()
    traj = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            scenario = build_scenario(spec)
            controller = build_controller(spec)
            traj = simulate(
                scenario, controller, steps=spec.steps, stop_tol=spec.stop_tol, progress=progress
            )
            record = RunRecord.from_trajectory(spec, traj, scenario)
        except BaseException as exc:  # a failing run is a result, it never stops the batch
            if not recordable_error(exc):
                raise
            record, traj = RunRecord.failed(spec, exc), None
    messages = Counter(f"{w.category.__name__}: {w.message}" for w in caught)
    record = dataclasses.replace(
        record,
        warnings=sum(messages.values()),
        warning_messages=tuple(f"{m} (x{c})" for m, c in messages.most_common(5)),
        wall_s=time.perf_counter() - t0,
        cpu_s=time.process_time() - c0,
    )
    return record, traj


def execute(spec: RunSpec, out_dir: str | Path, save_trajectory: bool = False) -> RunRecord:
    """Compute ``spec`` and write its run file at once (the task of every backend); with
    ``save_trajectory`` the trajectory file is written (and fsynced) first."""
    store = RunStore(out_dir)
    record, traj = compute(spec)
    if save_trajectory and traj is not None:
        path = store.trajectory_path(spec)
        path.parent.mkdir(parents=True, exist_ok=True)
        traj.save(path)
        with open(path, "rb") as f:
            os.fsync(f.fileno())
    store.write(record)
    return record
