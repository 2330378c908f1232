"""What one closed-loop run gave: :class:`RunRecord`, typed results with a JSON round trip.

A record is made from a :class:`~trajopt.simulate.Trajectory` and its scenario
(:meth:`RunRecord.from_trajectory`) or from a run that could not be set up
(:meth:`RunRecord.failed`); it never holds a half result. :meth:`RunRecord.row` is its flat form
for CSV files (:func:`trajopt.tables.write_records_csv`).

Costs are eq. (17) summed over the run (:attr:`Trajectory.total_cost`, its energy part
:attr:`Trajectory.cost_energy`). Step times: ``first_step_s`` is step 0 alone (it includes one-off
set-up: a program's first solve, IPOPT's cold start); ``median_step_s`` and ``max_step_s`` are
over the later steps (all steps when there is one); ``solve_s_to_1e_3`` / ``solve_s_to_1e_6`` sum
the step times until the step that first brings the bearing error below 1e-3 / 1e-6. Tightness
(ConvexMPC and GreedyRelaxation only): the largest ``so3_distance`` of a planned lifted attitude
(``max |sigma(X) - 1|``), the largest rounding gap and lift rank, the smallest eigengap, and the
fraction of steps whose lifts were all rank one.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trajopt.errors import InputError
from trajopt.jsonio import jsonable
from trajopt.provenance import code_fingerprint
from trajopt.runs.initial import initial_metrics
from trajopt.runs.spec import RunSpec

__all__ = [
    "COLUMNS",
    "RunRecord",
    "is_timing_column",
    "trajectory_metrics",
]


def _finite(values: Iterable[Any]) -> list[float]:
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            continue
        if math.isfinite(float(v)):
            out.append(float(v))
    return out


def _steps_to(err: np.ndarray, tol: float) -> int | None:
    hit = np.nonzero(err < tol)[0]
    return int(hit[0]) if hit.size else None


def trajectory_metrics(traj, scenario) -> dict[str, Any]:
    """The fields of :class:`RunRecord` that a trajectory and its scenario determine."""
    rep = scenario.rigidity()
    times = [float(t) for t in traj.solve_time]
    later = times[1:] or times
    err = np.asarray(traj.bearing_error, dtype=float)
    to3, to6 = _steps_to(err, 1e-3), _steps_to(err, 1e-6)
    infos = traj.info
    out: dict[str, Any] = {
        "n": int(scenario.n),
        "m": int(scenario.m),
        "rigid": bool(rep.rigid),
        "rigidity_deficit": int(rep.deficit),
        "steps_run": int(traj.n_steps),
        "stop_reason": str(traj.stop_reason),
        "initial_error": float(err[0]),
        "final_error": float(err[-1]),
        "min_error": float(err.min()),
        "steps_to_1e_3": to3,
        "steps_to_1e_6": to6,
        "solve_s_to_1e_3": None if to3 is None else float(sum(times[:to3])),
        "solve_s_to_1e_6": None if to6 is None else float(sum(times[:to6])),
        "total_cost": float(traj.total_cost),
        "energy": float(traj.cost_energy),
        "failures": int(traj.failures),
        "status_counts": dict(sorted(Counter(str(s) for s in traj.status).items())),
        "fallbacks": sum(1 for i in infos if i.get("fallback")),
        "first_step_s": times[0] if times else None,
        "median_step_s": statistics.median(later) if later else None,
        "max_step_s": max(later) if later else None,
        "total_step_s": float(sum(times)),
        "local_rate": traj.local_rate(),
        "error_series": tuple(float(e) for e in err),
    }
    so3 = _finite(i.get("so3_distance") for i in infos)
    if so3:
        ranks = _finite(i.get("lift_rank_max") for i in infos)
        out |= {
            "max_so3_distance": max(so3),
            "min_singular_value": min(_finite(i.get("singular_values_min") for i in infos)),
            "max_rounding_gap": max(_finite(i.get("rounding_gap") for i in infos), default=None),
            "max_lift_rank": int(max(ranks)) if ranks else None,
            "rank_one_fraction": sum(r == 1 for r in ranks) / len(ranks) if ranks else None,
            "min_lift_eigengap": min(_finite(i.get("lift_eigengap_min") for i in infos)),
        }
    iters = _finite(i.get("iterations") for i in infos)
    if iters:
        out["median_iterations"] = statistics.median(iters)
    sums: dict[str, list[float]] = {}
    for info in infos:
        for key, val in info.items():
            sums.setdefault(str(key), []).extend(_finite([val]))
    out["info_means"] = {k: float(np.mean(v)) for k, v in sorted(sums.items()) if v}
    out |= initial_metrics(scenario)
    return out


_FLOATS = {
    "initial_error",
    "final_error",
    "min_error",
    "solve_s_to_1e_3",
    "solve_s_to_1e_6",
    "total_cost",
    "energy",
    "first_step_s",
    "median_step_s",
    "max_step_s",
    "total_step_s",
    "local_rate",
    "max_so3_distance",
    "min_singular_value",
    "max_rounding_gap",
    "rank_one_fraction",
    "min_lift_eigengap",
    "median_iterations",
    "initial_max_angle",
    "initial_min_angle",
    "initial_sv2_ratio",
    "wall_s",
    "cpu_s",
}


def _float(x: Any) -> float | None:
    """A stored float: JSON holds non-finite values as ``"nan"``, ``"inf"``, ``"-inf"``."""
    if x is None:
        return None
    if isinstance(x, str) and x in ("nan", "inf", "-inf"):
        return float(x)
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise InputError(f"expected a number, got {type(x).__name__}")
    return float(x)


@dataclass(frozen=True)
class RunRecord:
    """Typed results of one run (module docstring for the definitions).

    ``status`` is ``"ok"`` for a run that completed (its failed steps are counted in
    ``failures`` and named in ``status_counts``) and ``"error: TYPE: message"`` for one that could
    not be set up or raised; every metric of a failed run is ``None``. ``code`` is the
    fingerprint of the code that computed it.

    Examples
    --------
    >>> from trajopt.controllers import BearingGradient
    >>> from trajopt.scenario import random_rigid
    >>> from trajopt.simulate import simulate
    >>> spec = RunSpec(scenario="random-rigid-4", seed=0, controller="gradient", steps=3)
    >>> scen = random_rigid(4, 0)
    >>> rec = RunRecord.from_trajectory(spec, simulate(scen, BearingGradient(), steps=3), scen)
    >>> rec.status, rec.steps_run, rec.status_counts
    ('ok', 3, {'optimal': 3})
    >>> RunRecord.from_dict(rec.to_dict()) == rec
    True
    """

    spec: RunSpec
    status: str
    code: str = ""
    n: int | None = None
    m: int | None = None
    rigid: bool | None = None
    rigidity_deficit: int | None = None
    steps_run: int | None = None
    stop_reason: str | None = None
    initial_error: float | None = None
    final_error: float | None = None
    min_error: float | None = None
    steps_to_1e_3: int | None = None
    steps_to_1e_6: int | None = None
    solve_s_to_1e_3: float | None = None
    solve_s_to_1e_6: float | None = None
    total_cost: float | None = None
    energy: float | None = None
    failures: int | None = None
    status_counts: dict[str, int] = field(default_factory=dict)
    fallbacks: int | None = None
    first_step_s: float | None = None
    median_step_s: float | None = None
    max_step_s: float | None = None
    total_step_s: float | None = None
    local_rate: float | None = None
    max_so3_distance: float | None = None
    min_singular_value: float | None = None
    max_rounding_gap: float | None = None
    max_lift_rank: int | None = None
    rank_one_fraction: float | None = None
    min_lift_eigengap: float | None = None
    median_iterations: float | None = None
    info_means: dict[str, float] = field(default_factory=dict)
    initial_max_angle: float | None = None
    initial_min_angle: float | None = None
    initial_sv2_ratio: float | None = None
    warnings: int = 0
    warning_messages: tuple[str, ...] = ()
    wall_s: float | None = None
    cpu_s: float | None = None
    error_series: tuple[float, ...] | None = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_trajectory(cls, spec: RunSpec, traj, scenario, **extra: Any) -> RunRecord:
        """The record of a completed run (``extra``: warnings, timing)."""
        fields = trajectory_metrics(traj, scenario)
        return cls(spec=spec, status="ok", code=code_fingerprint(), **fields, **extra)

    @classmethod
    def failed(cls, spec: RunSpec, exc: BaseException, **extra: Any) -> RunRecord:
        """The record of a run that raised: ``status = "error: TYPE: message"`` (one line, at
        most 500 characters), every metric ``None``."""
        msg = " ".join(str(exc).split())
        status = f"error: {type(exc).__name__}: {msg}"[:500]
        return cls(spec=spec, status=status, code=code_fingerprint(), **extra)

    # ------------------------------------------------------------------ reading
    @property
    def id(self) -> str:
        return self.spec.id

    @property
    def ok(self) -> bool:
        """Whether the run completed (it may still have failed steps: :attr:`failures`)."""
        return self.status == "ok"

    @property
    def optimal_fraction(self) -> float | None:
        """Fraction of the steps whose solve ended ``"optimal"`` (``None`` for a failed run)."""
        if self.steps_run is None:
            return None
        return self.status_counts.get("optimal", 0) / self.steps_run if self.steps_run else 1.0

    def reached(self, tol: float) -> bool:
        """Whether the bearing error fell below ``tol`` at some step."""
        return self.min_error is not None and self.min_error < tol

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        """Strict-JSON values: ``id``, ``spec`` (:meth:`RunSpec.to_dict`), then every field
        (non-finite floats as ``"nan"``, ``"inf"``)."""
        d: dict[str, Any] = {"id": self.id, "spec": self.spec.to_dict()}
        for f in dataclasses.fields(self):
            if f.name != "spec":
                d[f.name] = getattr(self, f.name)
        return jsonable(d, "str")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RunRecord:
        """The record of :meth:`to_dict`; InputError when a field is missing, unknown or of the
        wrong type, or the id is not the spec's."""
        if not isinstance(d, Mapping):
            raise InputError(f"run record: expected a mapping, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)} | {"id"}
        unknown = sorted(set(d) - names)
        missing = sorted(names - set(d))
        if unknown or missing:
            raise InputError(f"run record: unknown fields {unknown}, missing fields {missing}")
        spec = RunSpec.from_dict(d["spec"])
        if d["id"] != spec.id:
            raise InputError(f"run record: id {d['id']!r:.60} is not its spec's {spec.id!r}")
        kw: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            v = d[f.name]
            if f.name == "spec":
                continue
            try:
                if f.name in _FLOATS:
                    v = _float(v)
                elif f.name == "error_series":
                    v = None if v is None else tuple(_float(x) for x in v)
                elif f.name == "warning_messages":
                    v = tuple(str(x) for x in v)
                elif f.name in ("status_counts", "info_means"):
                    if not isinstance(v, Mapping):
                        raise InputError(f"expected a mapping, got {type(v).__name__}")
                    conv = int if f.name == "status_counts" else _float
                    v = {str(k): conv(x) for k, x in v.items()}
            except (InputError, TypeError, ValueError) as exc:
                raise InputError(f"run record: field '{f.name}': {exc}") from None
            kw[f.name] = v
        return cls(spec=spec, **kw)

    def row(self) -> dict[str, Any]:
        """Flat form for a CSV row: the id, the spec's fields (the scenario by its label, the
        options as a mapping), the results (``info_means`` as ``mean_KEY`` columns); the per-step
        series and the warning texts stay in the run file."""
        s = self.spec
        out: dict[str, Any] = {
            "id": self.id,
            "scenario": s.label,
            "seed": s.seed,
            "ic": s.ic,
            "index": s.index,
            "ic_seed": s.ic_seed,
            "controller": s.controller,
            "horizon": s.horizon,
            "options": dict(s.options) or None,
            "steps": s.steps,
            "stop_tol": s.stop_tol,
        }
        for f in dataclasses.fields(self):
            if f.name in ("spec", "error_series", "warning_messages", "info_means"):
                continue
            out[f.name] = getattr(self, f.name)
        out |= {f"mean_{k}": v for k, v in self.info_means.items()}
        return out


#: Columns of :meth:`RunRecord.row` in order (``mean_KEY`` columns follow, per run).
COLUMNS = tuple(
    RunRecord(spec=RunSpec(scenario="paper", controller="gradient", code=""), status="").row()
)


def is_timing_column(name: str) -> bool:
    """Whether a result column is a wall-clock measurement (differs between identical runs)."""
    return name in ("wall_s", "cpu_s") or name.endswith("_step_s") or name.startswith("solve_s_")
