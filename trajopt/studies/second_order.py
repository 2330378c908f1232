"""First- against second-order exp-map model of ConvexMPC on the horizon study's scenarios.

``ConvexMPC(attitude_model="second_order")`` adds to each stage's attitude rows the second-order
term of the exp map, made convex through the Schur-complement LMI ``[[W, omega], [omega^T, 1]]
>= 0`` (``docs/formulation.md`` section 10.8). This study runs both models from the same states
(the horizon study's scenarios, several H) and compares what the second-order term is meant to
improve: the distance of the planned lifted attitudes from SO(3), the rounding gap, the steps to
bearing error 1e-6, and what it costs per step.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from trajopt.provenance import code_fingerprint
from trajopt.runs import RunRecord
from trajopt.studies.common import Method, fmax, median, ms, run_study, table, tol_text
from trajopt.studies.config import jobs_of, study_dir
from trajopt.studies.horizon import HorizonSettings
from trajopt.studies.result import StudyResult

__all__ = ["SECOND_ORDER_COLUMNS", "second_order_study"]

#: The two models compared, as study methods (ConvexMPC's ``attitude_model`` option).
MODELS = (("first-order", ()), ("second-order", (("attitude_model", "second_order"),)))

SECOND_ORDER_COLUMNS = (
    "model",
    "H",
    "runs",
    "reached 1e-6",
    "median steps to 1e-6",
    "max SO(3) distance",
    "max rounding gap",
    "median step [ms]",
    "failed solves",
)


def _settings(cfg: Any, **overrides: Any) -> HorizonSettings:
    """The horizon study's scenarios and caps; H in {1, 3} (quick) or {1, 3, 5, 10}."""
    quick = bool(getattr(cfg, "quick", False))
    overrides.setdefault("horizons", (1, 3) if quick else (1, 3, 5, 10))
    return HorizonSettings.make(cfg, **overrides)


def _rows(records: list[tuple[str, RunRecord]], horizons) -> list[list[Any]]:
    rows = []
    for label, _ in MODELS:
        for h in horizons:
            rs = [r for lab, r in records if lab == label and r.spec.horizon == h]
            ok = [r for r in rs if r.ok]
            reached = [r for r in ok if r.steps_to_1e_6 is not None]
            rows.append(
                [
                    label,
                    h,
                    len(rs),
                    f"{len(reached)}/{len(rs)}",
                    median(r.steps_to_1e_6 for r in reached),
                    fmax(r.max_so3_distance for r in ok),
                    fmax(r.max_rounding_gap for r in ok),
                    ms(median(r.median_step_s for r in ok)),
                    sum(r.failures or 0 for r in ok),
                ]
            )
    return rows


def _findings(records: list[tuple[str, RunRecord]]) -> list[str]:
    by = {label: [r for lab, r in records if lab == label] for label, _ in MODELS}
    first, second = by["first-order"], by["second-order"]
    if not first or not second:
        return ["ConvexMPC was not in the configuration, so nothing was run."]
    out = []
    reach = [
        f"the {lab} model in {sum(r.ok and r.steps_to_1e_6 is not None for r in rs)} of {len(rs)}"
        for lab, rs in by.items()
    ]
    out.append("Bearing error 1e-6 was reached by " + " and by ".join(reach) + " runs.")
    pairs = {(r.spec.scenario, r.spec.seed, r.spec.horizon): r for r in first if r.ok}
    both = [
        (pairs[k], r)
        for r in second
        if r.ok and (k := (r.spec.scenario, r.spec.seed, r.spec.horizon)) in pairs
    ]
    steps = [
        (b.steps_to_1e_6, a.steps_to_1e_6)
        for a, b in both
        if a.steps_to_1e_6 is not None and b.steps_to_1e_6 is not None
    ]
    if steps:
        fewer = sum(s < f for s, f in steps)
        more = sum(s > f for s, f in steps)
        out.append(
            f"Where both reached it, the second-order model needed fewer steps in {fewer}, more "
            f"in {more} and as many in {len(steps) - fewer - more} of {len(steps)} runs."
        )
    d1, d2 = fmax(r.max_so3_distance for r in first), fmax(r.max_so3_distance for r in second)
    if d1 is not None and d2 is not None:
        out.append(
            f"The largest distance of a planned lifted attitude from SO(3) was {d2:.2g} with the "
            f"second-order rows against {d1:.2g} without."
        )
    ratios = [
        b.median_step_s / a.median_step_s
        for a, b in both
        if a.median_step_s and b.median_step_s is not None
    ]
    if ratios:
        out.append(
            f"A second-order step took a median {median(ratios):.2g} times the first-order one "
            "(per run, same states)."
        )
    return out


def second_order_study(
    cfg: Any, out_dir: str | Path | None = None, **overrides: Any
) -> StudyResult:
    """ConvexMPC with the first- and the second-order exp-map model on the same runs.

    Parameters
    ----------
    cfg : a :class:`~trajopt.studies.config.StudySettings` (quick: H in {1, 3}; full: H in
        {1, 3, 5, 10}; the horizon study's scenarios and step caps)
    out_dir : keep the run files in ``out_dir/studies/second-order`` (resumable)
    **overrides : fields of :class:`~trajopt.studies.horizon.HorizonSettings`

    Returns
    -------
    StudyResult
        table ``second_order_summary`` (shown) and ``second_order_runs`` (CSV only).
    """
    settings = _settings(cfg, **overrides)
    wanted = getattr(cfg, "controllers", None)
    run_it = wanted is None or "mpc" in wanted
    code = code_fingerprint()
    pairs = [
        (
            label,
            Method(label, "mpc", h, opts).spec(
                scenario=name,
                seed=seed,
                steps=settings.steps_for(h),
                stop_tol=settings.stop_tol,
                code=code,
            ),
        )
        for name, seed in settings.scenarios
        for h in settings.horizons
        for label, opts in MODELS
    ]
    if not run_it:
        pairs = []
    t0 = time.perf_counter()
    with study_dir(cfg, out_dir, "second-order") as (out, where):
        batch = run_study([s for _, s in pairs], out, cfg, "second-order study")
    wall = time.perf_counter() - t0
    by_id = {r.id: r for r in batch.records}
    records = [(label, by_id[s.id]) for label, s in pairs if s.id in by_id]
    scen = ", ".join(f"{n}({s})" for n, s in settings.scenarios)
    text = [
        f"ConvexMPC with its default first-order attitude rows and with "
        f"attitude_model='second_order' (the exp map's second-order term through a Schur-"
        f"complement LMI, docs/formulation.md 10.8), H in "
        f"{{{', '.join(map(str, settings.horizons))}}}, on {scen}: {len(pairs)} closed-loop "
        f"runs stopped below {tol_text(settings.stop_tol)} or at their cap "
        f"({settings.caps_text()}). Time per step as in the horizon study, {jobs_of(cfg)} runs "
        "in parallel.",
        f"{len(batch.computed)} runs computed now, {len(batch.skipped)} found done; {wall:.0f} s. "
        + where,
    ]
    rows = _rows(records, settings.horizons)
    tables = [
        table(
            "second_order_summary",
            "First- against second-order exp-map model, per H (ConvexMPC)",
            SECOND_ORDER_COLUMNS,
            rows,
            caption="Max SO(3) distance: the largest |sigma(X) - 1| of a planned lifted attitude "
            "over the runs and steps; rounding gap: the largest gap between the relaxed and the "
            "rounded plan's objective. Medians of steps are over the runs that reached 1e-6.",
            note="One row per run: second_order_runs.csv.",
        )
    ]
    raw = [
        table(
            "second_order_runs",
            "Second-order study, one row per run",
            (
                "model",
                "scenario",
                "H",
                "status",
                "steps to 1e-6",
                "final error",
                "max SO(3) distance",
                "max rounding gap",
                "median step [ms]",
            ),
            [
                [
                    label,
                    f"{r.spec.scenario} s{r.spec.seed}",
                    r.spec.horizon,
                    r.status,
                    r.steps_to_1e_6,
                    r.final_error,
                    r.max_so3_distance,
                    r.max_rounding_gap,
                    ms(r.median_step_s),
                ]
                for label, r in records
            ],
        )
    ]
    summary = {
        "runs": len(pairs),
        "computed": len(batch.computed),
        "skipped": len(batch.skipped),
        "seconds": wall,
        "per_model_horizon": {
            f"{row[0]} H={row[1]}": dict(zip(SECOND_ORDER_COLUMNS[2:], row[2:], strict=True))
            for row in rows
        },
    }
    config = {
        "horizons": ", ".join(map(str, settings.horizons)),
        "scenarios (name, seed)": scen,
        "models": "first-order (default), second-order",
        "stop when bearing error <": settings.stop_tol,
        "step caps": settings.caps_text(),
        "parallel jobs": jobs_of(cfg),
    }
    return StudyResult(
        name="second-order",
        title="Second-order exp-map model",
        findings=_findings(records),
        text=text,
        config=config,
        tables=tables,
        figures=[],
        csv_only=raw,
        summary=summary,
    )
