"""The MPC horizon study: what a longer horizon buys ConvexMPC and IpoptMPC.

For each horizon H of the grid and each scenario (``paper_rigid`` and random rigid teams), one
closed-loop run per controller on the exact plant, stopped once the bearing error is below
``stop_tol`` or at the step cap of its H. Per run (:class:`~trajopt.runs.RunRecord`): the
closed-loop total cost and energy of eq. (17), the steps and the controller time to bearing error
1e-6, the time per step (step 0 left out: it includes one-off set-up), and for ConvexMPC the
tightness of its lifted plans.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trajopt.provenance import code_fingerprint
from trajopt.runs import RunRecord, RunSpec
from trajopt.studies.common import Method, allowed, fmax, median, ms, run_study, table, tol_text
from trajopt.studies.config import jobs_of, study_dir
from trajopt.studies.figures import draw_horizon
from trajopt.studies.result import FigureSpec, StudyResult

__all__ = [
    "HORIZON_RUN_COLUMNS",
    "HORIZON_STEP_CAPS",
    "HORIZON_SUMMARY_COLUMNS",
    "HORIZON_TIGHTNESS_COLUMNS",
    "HorizonSettings",
    "horizon_findings",
    "horizon_study",
]

#: Step caps of the full horizon study by horizon (the runs stop earlier at ``stop_tol``).
HORIZON_STEP_CAPS = ((3, 300), (10, 200), (10**9, 150))
_NAMES = {"mpc": "ConvexMPC", "ipopt": "IpoptMPC"}


@dataclass(frozen=True)
class HorizonSettings:
    """Grid of :func:`horizon_study`; :meth:`make` gives the quick and the full one.

    ``caps``: ``(largest H, step cap)`` pairs in increasing H.
    """

    horizons: tuple[int, ...]
    scenarios: tuple[tuple[str, int], ...]
    methods: tuple[str, ...] = ("mpc", "ipopt")
    caps: tuple[tuple[int, int], ...] = HORIZON_STEP_CAPS
    stop_tol: float = 1e-8

    @classmethod
    def make(cls, cfg: Any, **overrides: Any) -> HorizonSettings:
        """The quick or the full grid for ``cfg``; ``overrides`` replace fields, ``steps=N``
        caps every run at N steps."""
        seed = int(getattr(cfg, "seed", 0))
        if getattr(cfg, "quick", False):
            base: dict[str, Any] = {
                "horizons": (1, 3),
                "scenarios": (("paper-rigid", seed), ("random-rigid-4", seed)),
                "caps": ((10**9, 40),),
            }
        else:
            base = {
                "horizons": (1, 2, 3, 5, 10, 20),
                "scenarios": (
                    ("paper-rigid", seed),
                    ("random-rigid-5", seed),
                    ("random-rigid-5", seed + 1),
                ),
            }
        steps = overrides.pop("steps", None)
        base.update(overrides)
        if steps is not None:
            base["caps"] = ((10**9, int(steps)),)
        return cls(**base)

    def steps_for(self, horizon: int) -> int:
        return next(cap for h, cap in self.caps if horizon <= h)

    def specs(self, methods: Sequence[str]) -> list[RunSpec]:
        """Every run of the grid (scenario, controller, H), with this code's fingerprint."""
        code = code_fingerprint()
        return [
            Method(m, m, h).spec(
                scenario=name,
                seed=seed,
                steps=self.steps_for(h),
                stop_tol=self.stop_tol,
                code=code,
            )
            for name, seed in self.scenarios
            for m in methods
            for h in self.horizons
        ]

    def caps_text(self) -> str:
        parts, lo = [], 1
        for h, cap in self.caps:
            hs = [x for x in self.horizons if lo <= x <= h]
            if hs:
                parts.append(f"{cap} steps for H in {{{', '.join(map(str, hs))}}}")
            lo = h + 1
        return "; ".join(parts)


#: Columns of the per-run table (CSV only; ``runs.csv`` holds every field).
HORIZON_RUN_COLUMNS = (
    "scenario",
    "controller",
    "H",
    "status",
    "steps run",
    "steps to 1e-3",
    "steps to 1e-6",
    "time to 1e-6 [s]",
    "final error",
    "total cost",
    "energy",
    "median step [ms]",
    "worst step [ms]",
    "failed solves",
    "max SO(3) distance",
    "max rounding gap",
    "max lift rank",
)
HORIZON_SUMMARY_COLUMNS = (
    "controller",
    "H",
    "runs",
    "reached 1e-6",
    "median steps to 1e-6",
    "median time to 1e-6 [s]",
    "median total cost",
    "median energy",
    "median step [ms]",
    "worst step [ms]",
    "failed solves",
)
HORIZON_TIGHTNESS_COLUMNS = (
    "H",
    "runs",
    "max SO(3) distance",
    "max rounding gap",
    "max lift rank",
    "rank-one steps",
)


def _run_row(r: RunRecord) -> list[Any]:
    s = r.spec
    return [
        f"{s.scenario} s{s.seed}",
        s.controller,
        s.horizon,
        r.status,
        r.steps_run,
        r.steps_to_1e_3,
        r.steps_to_1e_6,
        r.solve_s_to_1e_6,
        r.final_error,
        r.total_cost,
        r.energy,
        ms(r.median_step_s),
        ms(r.max_step_s),
        r.failures,
        r.max_so3_distance,
        r.max_rounding_gap,
        r.max_lift_rank,
    ]


def _of(records: Sequence[RunRecord], controller: str, horizon: int | None = None):
    return [
        r
        for r in records
        if r.spec.controller == controller and (horizon is None or r.spec.horizon == horizon)
    ]


def _summary_rows(records: Sequence[RunRecord], methods: Sequence[str], horizons) -> list:
    rows = []
    for m in methods:
        for h in horizons:
            rs = _of(records, m, h)
            ok = [r for r in rs if r.ok]
            reached = [r for r in ok if r.steps_to_1e_6 is not None]
            rows.append(
                [
                    m,
                    h,
                    len(rs),
                    f"{len(reached)}/{len(rs)}",
                    median(r.steps_to_1e_6 for r in reached),
                    median(r.solve_s_to_1e_6 for r in reached),
                    median(r.total_cost for r in ok),
                    median(r.energy for r in ok),
                    ms(median(r.median_step_s for r in ok)),
                    ms(fmax(r.max_step_s for r in ok)),
                    sum(r.failures or 0 for r in ok),
                ]
            )
    return rows


def _tightness_rows(records: Sequence[RunRecord], horizons) -> list:
    rows = []
    for h in horizons:
        ok = [r for r in _of(records, "mpc", h) if r.ok]
        if ok:
            rows.append(
                [
                    h,
                    len(ok),
                    fmax(r.max_so3_distance for r in ok),
                    fmax(r.max_rounding_gap for r in ok),
                    fmax(r.max_lift_rank for r in ok),
                    median(r.rank_one_fraction for r in ok),
                ]
            )
    return rows


def horizon_findings(
    records: Sequence[RunRecord], settings: HorizonSettings, methods: Sequence[str]
) -> list[str]:
    """The measured answer in short sentences, one fact each; every run counts in the
    denominators, a run that raised as one that did not reach 1e-6."""
    if not methods:
        return ["No controller of this study was in the configuration, so nothing was run."]
    reach = []
    for m in methods:
        rs = _of(records, m)
        hit = sum(r.ok and r.steps_to_1e_6 is not None for r in rs)
        raised = sum(not r.ok for r in rs)
        reach.append(
            f"{_NAMES.get(m, m)} in {hit} of {len(rs)} runs"
            + (f" ({raised} raised)" if raised else "")
        )
    out = ["Bearing error 1e-6 was reached by " + " and by ".join(reach) + "."]
    best = []
    for m in methods:
        per_h = [
            (median(r.steps_to_1e_6 for r in _of(records, m, h) if r.ok), h)
            for h in settings.horizons
        ]
        reached = [(st, h) for st, h in per_h if st is not None]
        if reached:
            st, h = min(reached)
            best.append(f"{_NAMES.get(m, m)} at H = {h} ({st:.0f} steps)")
    if best:
        out.append("The fewest median steps to 1e-6 came from " + " and ".join(best) + ".")
    if len(settings.horizons) > 1:
        lo, hi = min(settings.horizons), max(settings.horizons)
        times = []
        for m in methods:
            a = median(r.median_step_s for r in _of(records, m, lo) if r.ok)
            b = median(r.median_step_s for r in _of(records, m, hi) if r.ok)
            if a is not None and b is not None:
                times.append(f"{_NAMES.get(m, m)} from {ms(a):.3g} to {ms(b):.3g} ms")
        if times:
            out.append(
                f"The median time per step grew from H = {lo} to H = {hi}: "
                + ", ".join(times)
                + "."
            )
    return out


def horizon_study(cfg: Any, out_dir: str | Path | None = None, **overrides: Any) -> StudyResult:
    """MPC horizon study: ConvexMPC and IpoptMPC for each H of the grid (module docstring).

    Parameters
    ----------
    cfg : a :class:`~trajopt.studies.config.StudySettings` (quick or full grid, seed, jobs,
        progress, controllers)
    out_dir : keep the run files in ``out_dir/studies/horizon`` (resumable)
    **overrides : fields of :class:`HorizonSettings` (``steps=N`` caps every run at N steps)

    Returns
    -------
    StudyResult
        tables ``horizon_summary`` and ``horizon_tightness`` (shown), ``horizon_failures``
        (shown when a run raised) and ``horizon_runs`` (CSV only); one figure.
    """
    settings = HorizonSettings.make(cfg, **overrides)
    keep, left_out = allowed(cfg, [Method(m, m) for m in settings.methods])
    methods = [m.label for m in keep]
    specs = settings.specs(methods)
    t0 = time.perf_counter()
    with study_dir(cfg, out_dir, "horizon") as (out, where):
        batch = run_study(specs, out, cfg, "horizon study")
    wall = time.perf_counter() - t0
    records = batch.records
    scen = ", ".join(f"{n}({s})" for n, s in settings.scenarios)
    text = [
        f"Grid: H in {{{', '.join(map(str, settings.horizons))}}} for "
        f"{', '.join(_NAMES.get(m, m) for m in methods) or 'no controller'} (default options) "
        f"on {scen}: {len(specs)} closed-loop runs on the exact plant, each stopped once the "
        f"bearing error is below {tol_text(settings.stop_tol)} or at its step cap "
        f"({settings.caps_text()}).",
        "Time per step is the wall time of the controller's step over steps 1.. (step 0 holds "
        f"one-off set-up), measured with {jobs_of(cfg)} runs in parallel; time to 1e-6 sums the "
        "step times until the error first falls below 1e-6. Tightness (ConvexMPC): the largest "
        "|sigma(X) - 1| of a planned lifted attitude, the largest rounding gap, the largest lift "
        "rank, and the median fraction of steps whose lifts were all rank one.",
        f"{len(batch.computed)} runs computed now, {len(batch.skipped)} found done; {wall:.0f} s. "
        + where,
    ]
    if left_out:
        text.append(
            "Not run (not in the configuration): " + ", ".join(m.label for m in left_out) + "."
        )
    failed = [r for r in records if not r.ok]
    summary_rows = _summary_rows(records, methods, settings.horizons)
    tables = [
        table(
            "horizon_summary",
            "Horizon study, per controller and H (medians over the scenarios)",
            HORIZON_SUMMARY_COLUMNS,
            summary_rows,
            caption="Failed solves: steps whose solve did not end 'optimal', summed. Worst step: "
            "the largest over the runs. Medians of steps and time to 1e-6 are over the runs that "
            "reached it.",
            note="One row per run: horizon_runs.csv.",
        )
    ]
    tight = _tightness_rows(records, settings.horizons)
    if tight:
        tables.append(
            table(
                "horizon_tightness",
                "Tightness of ConvexMPC's lifted plans, per H",
                HORIZON_TIGHTNESS_COLUMNS,
                tight,
                caption="Largest over the runs and steps; rank-one steps: the median fraction of "
                "steps whose lifts were all rank one.",
            )
        )
    if failed:
        tables.append(
            table(
                "horizon_failures",
                "Horizon study runs that raised",
                ("run", "status"),
                [[r.id, r.status] for r in failed],
            )
        )
    raw = [
        table(
            "horizon_runs",
            "Horizon study, one row per run",
            HORIZON_RUN_COLUMNS,
            [_run_row(r) for r in records],
            caption="'-' in steps to 1e-6: not reached within the cap.",
        )
    ]
    figures = []
    if any(r.ok for r in records):
        figures.append(
            FigureSpec(
                "horizon_1",
                draw_horizon(records, settings.scenarios, methods, settings.horizons),
                "Horizon study: closed-loop cost, steps to 1e-6, energy and time per step against "
                "H (log axes for H and time). Colour: controller; marker: scenario; hollow: the "
                "run did not reach 1e-6 within its cap (drawn at the cap in the steps panel).",
            )
        )
    summary = {
        "runs": len(specs),
        "computed": len(batch.computed),
        "skipped": len(batch.skipped),
        "failed_runs": len(failed),
        "seconds": wall,
        "cpu_seconds": sum(r.cpu_s or 0.0 for r in records),
        "per_method_horizon": {
            f"{row[0]} H={row[1]}": dict(zip(HORIZON_SUMMARY_COLUMNS[2:], row[2:], strict=True))
            for row in summary_rows
        },
    }
    config = {
        "horizons": ", ".join(map(str, settings.horizons)),
        "scenarios (name, seed)": scen,
        "controllers": ", ".join(methods) or "none",
        "stop when bearing error <": settings.stop_tol,
        "step caps": settings.caps_text(),
        "parallel jobs": jobs_of(cfg),
    }
    return StudyResult(
        name="horizon",
        title="MPC horizon study",
        findings=horizon_findings(records, settings, methods),
        text=text,
        config=config,
        tables=tables,
        figures=figures,
        csv_only=raw,
        summary=summary,
    )
