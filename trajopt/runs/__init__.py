"""The run pipeline of sweeps and studies: one spec, one record, one store, one driver.

* :class:`RunSpec` (:mod:`~trajopt.runs.spec`): one closed-loop run, frozen, with a stable id;
  its scenario is a built-in name and seed, a scenario file with its SHA-256, or a Monte Carlo
  initial condition (:mod:`~trajopt.runs.initial`);
* :class:`RunRecord` (:mod:`~trajopt.runs.record`): its typed results, with a JSON round trip;
* :class:`RunStore` (:mod:`~trajopt.runs.store`): one atomic JSON file per finished run, reused
  only for an equal spec (code fingerprint included);
* :func:`run_specs` (:mod:`~trajopt.runs.driver`; each run computed by
  :mod:`~trajopt.runs.worker`): in-process, joblib or Dask, resumable, stopped safely by
  SIGINT/SIGTERM (:class:`RunInterrupted`) or a machine failure (:class:`RunError`).

Examples
--------
>>> spec = RunSpec(scenario="random-rigid-4", seed=0, controller="gradient", steps=5)
>>> record, _ = compute(spec)
>>> record.status, record.steps_run, record.failures
('ok', 5, 0)
"""

from trajopt.runs.driver import MAX_JOBS, Batch, check_jobs, client_for, connect, run_specs
from trajopt.runs.faults import RunError, RunInterrupted
from trajopt.runs.record import COLUMNS, RunRecord, is_timing_column, trajectory_metrics
from trajopt.runs.spec import HORIZON_CONTROLLERS, RunSpec, is_scenario_file, scenario_label
from trajopt.runs.store import RunStore
from trajopt.runs.worker import build_controller, build_scenario, compute, execute

__all__ = [
    "COLUMNS",
    "HORIZON_CONTROLLERS",
    "MAX_JOBS",
    "Batch",
    "RunError",
    "RunInterrupted",
    "RunRecord",
    "RunSpec",
    "RunStore",
    "build_controller",
    "build_scenario",
    "check_jobs",
    "client_for",
    "compute",
    "connect",
    "execute",
    "is_scenario_file",
    "is_timing_column",
    "run_specs",
    "scenario_label",
    "trajectory_metrics",
]
