"""Time to formation: how many steps and how much controller time each method needs to bring
the bearing error below 1e-3 and 1e-6, from the same starts, in one study run.

Methods: the paper's greedy law (``greedy``), ConvexMPC with one stage (``mpc H=1``, our coupled
one-step model) and ConvexMPC and IpoptMPC at every horizon of the grid, the decentralized MPC
(``dmpc``) where it is registered, and ConvexMPC at one horizon with other trust radii (the
tuning that trades steps against time). Every run starts from the scenario's own initial state
and stops once the bearing error is below 1e-6 (or at the step cap). Time is the sum of the
controller's step times until the error first falls below the tolerance
(:attr:`~trajopt.runs.RunRecord.solve_s_to_1e_6`), step 0 counted at the run's median step time
(:func:`time_to`: step 0 holds one-off set-up); the simulator's own work is not counted.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trajopt.provenance import code_fingerprint
from trajopt.runs import RunRecord
from trajopt.studies.common import (
    Method,
    allowed,
    color_of,
    median,
    method_label,
    ms,
    registered,
    run_study,
    table,
    tol_text,
)
from trajopt.studies.config import jobs_of, study_dir
from trajopt.studies.outcomes import SUCCESS_TOL
from trajopt.studies.result import FigureSpec, StudyResult

__all__ = [
    "FORMATION_TIME_COLUMNS",
    "FormationTimeSettings",
    "TRADEOFF_COLUMNS",
    "default_trust",
    "formation_time_findings",
    "time_to",
    "time_to_formation",
]


def default_trust() -> float:
    """ConvexMPC's default trust radius (the ``trust_radius`` rows name the others)."""
    import inspect

    from trajopt.controllers import ConvexMPC

    return float(inspect.signature(ConvexMPC).parameters["trust_radius"].default)


@dataclass(frozen=True)
class FormationTimeSettings:
    """Design of :func:`time_to_formation`; :meth:`make` gives the quick and the full one.

    ``trust_radii``: ConvexMPC's trust radii tried at horizon ``tradeoff_horizon`` besides the
    default; ``steps``: the step cap of every run.
    """

    scenarios: tuple[tuple[str, int], ...]
    horizons: tuple[int, ...]
    trust_radii: tuple[float, ...]
    tradeoff_horizon: int
    steps: int

    @classmethod
    def make(cls, cfg: Any, **overrides: Any) -> FormationTimeSettings:
        seed = int(getattr(cfg, "seed", 0))
        if getattr(cfg, "quick", False):
            base: dict[str, Any] = {
                "scenarios": (("random-rigid-4", seed),),
                "horizons": (1, 3),
                "trust_radii": (1.0,),
                "tradeoff_horizon": 3,
                "steps": 60,
            }
        else:
            base = {
                "scenarios": (
                    ("paper-rigid", seed),
                    ("random-rigid-5", seed),
                    ("random-rigid-5", seed + 1),
                    ("random-rigid-7", seed),
                ),
                "horizons": (1, 3, 5, 10),
                "trust_radii": (0.5, 1.0),
                "tradeoff_horizon": 5,
                "steps": 300,
            }
        base.update(overrides)
        return cls(**base)

    def methods(self) -> list[Method]:
        """greedy, then per horizon ConvexMPC, IpoptMPC (and dmpc when registered), then the
        trust-radius variants; ``mpc H=1`` is its own row."""
        out = [Method("greedy", "greedy")]
        for h in self.horizons:
            out.append(Method(method_label("mpc", h), "mpc", h))
            out.append(Method(method_label("ipopt", h), "ipopt", h))
            if registered("dmpc", horizon=True):
                out.append(Method(method_label("dmpc", h), "dmpc", h))
        for r in self.trust_radii:
            if float(r) == default_trust():
                continue  # the plain row
            opts = (("trust_radius", float(r)),)
            out.append(Method(method_label("mpc", self.tradeoff_horizon, opts), "mpc",
                              self.tradeoff_horizon, opts))  # fmt: skip
        return out

    def runs(self, methods: Sequence[Method]) -> list[tuple[str, Any]]:
        """``(method label, spec)`` of every run: scenario, then method."""
        code = code_fingerprint()
        return [
            (
                m.label,
                m.spec(scenario=name, seed=seed, steps=self.steps, stop_tol=SUCCESS_TOL, code=code),
            )
            for name, seed in self.scenarios
            for m in methods
        ]


FORMATION_TIME_COLUMNS = (
    "method",
    "H",
    "starts",
    "reached 1e-3",
    "median steps to 1e-3",
    "median time to 1e-3 [s]",
    "reached 1e-6",
    "median steps to 1e-6",
    "median time to 1e-6 [s]",
    "median step [ms]",
    "median total cost",
)
TRADEOFF_COLUMNS = (
    "method",
    "trust radius",
    "reached 1e-6",
    "median steps to 1e-6",
    "median time to 1e-6 [s]",
    "median total cost",
    "fewer steps than IPOPT",
    "less time than IPOPT",
)
RUN_COLUMNS = (
    "scenario",
    "method",
    "H",
    "status",
    "stop",
    "steps to 1e-3",
    "time to 1e-3 [s]",
    "steps to 1e-6",
    "time to 1e-6 [s]",
    "final error",
    "total cost",
    "median step [ms]",
    "failed solves",
)


def time_to(r: RunRecord, tol: float) -> float | None:
    """Controller time until the bearing error first fell below ``tol`` (1e-3 or 1e-6), with
    step 0 counted at the run's median step time: step 0 holds one-off set-up (a solver's first
    call in a fresh process, IPOPT's solver creation) that a long-running controller pays once."""
    total = r.solve_s_to_1e_3 if tol == 1e-3 else r.solve_s_to_1e_6
    steps = r.steps_to_1e_3 if tol == 1e-3 else r.steps_to_1e_6
    if total is None or not steps:
        return total
    if r.first_step_s is None or r.median_step_s is None:
        return total
    return total - r.first_step_s + r.median_step_s


def _of(runs: Sequence[tuple[str, RunRecord]], label: str) -> list[RunRecord]:
    return [r for m, r in runs if m == label]


def _reached(rs: Sequence[RunRecord], tol: float) -> list[RunRecord]:
    return [r for r in rs if r.ok and r.reached(tol)]


def _summary_row(m: Method, rs: Sequence[RunRecord]) -> list[Any]:
    r3, r6 = _reached(rs, 1e-3), _reached(rs, SUCCESS_TOL)
    ok = [r for r in rs if r.ok]
    return [
        m.label,
        m.horizon if m.horizon is not None else 1,
        len(rs),
        f"{len(r3)}/{len(rs)}",
        median(r.steps_to_1e_3 for r in r3),
        median(time_to(r, 1e-3) for r in r3),
        f"{len(r6)}/{len(rs)}",
        median(r.steps_to_1e_6 for r in r6),
        median(time_to(r, SUCCESS_TOL) for r in r6),
        ms(median(r.median_step_s for r in ok)),
        median(r.total_cost for r in ok),
    ]


def _beats(a: Sequence[RunRecord], b: Sequence[RunRecord], key: str) -> str:
    """``"k/n"``: starts where run ``a`` reached 1e-6 in fewer steps (``key="steps"``) or less
    time (``"time"``) than run ``b`` (a run of ``b`` that never reached it is beaten by any ``a``
    that did)."""

    def value(r: RunRecord) -> float | None:
        if not r.ok:
            return None
        return r.steps_to_1e_6 if key == "steps" else time_to(r, SUCCESS_TOL)

    wins = 0
    for ra, rb in zip(a, b, strict=True):
        va, vb = value(ra), value(rb)
        if va is not None and (vb is None or va < vb):
            wins += 1
    return f"{wins}/{len(a)}"


def _tradeoff(
    runs: Sequence[tuple[str, RunRecord]], settings: FormationTimeSettings, labels: Sequence[str]
) -> list[list[Any]]:
    h = settings.tradeoff_horizon
    ipopt = _of(runs, method_label("ipopt", h))
    rows = []
    base = default_trust()
    for r in dict.fromkeys((base, *map(float, settings.trust_radii))):
        opts = () if r == base else (("trust_radius", float(r)),)
        lab = method_label("mpc", h, opts)
        rs = _of(runs, lab)
        if lab not in labels or not rs:
            continue
        r6 = _reached(rs, SUCCESS_TOL)
        ok = [x for x in rs if x.ok]
        rows.append(
            [
                lab,
                float(r),
                f"{len(r6)}/{len(rs)}",
                median(x.steps_to_1e_6 for x in r6),
                median(time_to(x, SUCCESS_TOL) for x in r6),
                median(x.total_cost for x in ok),
                _beats(rs, ipopt, "steps") if ipopt else None,
                _beats(rs, ipopt, "time") if ipopt else None,
            ]
        )
    if ipopt:
        r6 = _reached(ipopt, SUCCESS_TOL)
        rows.append(
            [
                method_label("ipopt", h),
                None,
                f"{len(r6)}/{len(ipopt)}",
                median(x.steps_to_1e_6 for x in r6),
                median(time_to(x, SUCCESS_TOL) for x in r6),
                median(x.total_cost for x in ipopt if x.ok),
                None,
                None,
            ]
        )
    return rows


def _run_row(label: str, r: RunRecord) -> list[Any]:
    return [
        f"{r.spec.scenario} s{r.spec.seed}",
        label,
        r.spec.horizon,
        r.status,
        r.stop_reason,
        r.steps_to_1e_3,
        time_to(r, 1e-3),
        r.steps_to_1e_6,
        time_to(r, SUCCESS_TOL),
        r.final_error,
        r.total_cost,
        ms(r.median_step_s),
        r.failures,
    ]


def formation_time_findings(
    runs: Sequence[tuple[str, RunRecord]],
    methods: Sequence[Method],
    settings: FormationTimeSettings,
) -> list[str]:
    """The measured answer: the fastest method in steps and in time to 1e-6, and what the trust
    radius does to ConvexMPC against IPOPT."""
    if not methods:
        return ["No method of this study was in the configuration, so nothing was run."]
    n = len(settings.scenarios)
    stats = []
    for m in methods:
        rs = _of(runs, m.label)
        r6 = _reached(rs, SUCCESS_TOL)
        stats.append(
            (
                m.label,
                len(r6),
                median(x.steps_to_1e_6 for x in r6),
                median(time_to(x, SUCCESS_TOL) for x in r6),
            )
        )
    full = [s for s in stats if s[1] == n]
    out = []
    if full:
        by_steps = min(full, key=lambda s: s[2])
        by_time = min(full, key=lambda s: s[3])
        out.append(
            f"Of the methods that reached bearing error 1e-6 from all {n} starts, {by_steps[0]} "
            f"needed the fewest steps (median {by_steps[2]:.0f}) and {by_time[0]} the least "
            f"controller time (median {by_time[3]:.3g} s)."
        )
    else:
        out.append(f"No method reached bearing error 1e-6 from all {n} starts.")
    missed = [f"{s[0]} ({s[1]}/{n})" for s in stats if s[1] < n]
    if missed:
        shown = ", ".join(missed[:4]) + (f" and {len(missed) - 4} more" if len(missed) > 4 else "")
        out.append(f"Not every start reached 1e-6 within {settings.steps} steps for {shown}.")
    h = settings.tradeoff_horizon
    ip = next((s for s in stats if s[0] == method_label("ipopt", h)), None)
    tuned = [s for s in stats if s[0] == f"mpc H={h}" or s[0].startswith(f"mpc H={h} ")]
    if ip is not None and ip[3] is not None and len(tuned) > 1:
        faster = [s for s in tuned if s[3] is not None and s[3] < ip[3]]
        base = next(s for s in tuned if s[0] == method_label("mpc", h))
        if faster and (base[3] is None or base[3] >= ip[3]):
            best = min(faster, key=lambda s: s[3])
            out.append(
                f"The trust radius changes the ranking at H = {h}: with the default ConvexMPC "
                f"needs more controller time than IPOPT (median {_s(base[3])} and "
                f"{_n(base[2])} steps against {ip[3]:.3g} s and {_n(ip[2])} steps), with "
                f"{best[0].split(' ', 2)[-1]} less ({best[3]:.3g} s, {_n(best[2])} steps)."
            )
        else:
            out.append(
                f"At H = {h} no trust radius tried changed ConvexMPC's ranking against IPOPT in "
                f"median controller time to 1e-6 (IPOPT {ip[3]:.3g} s)."
            )
    return out[:3]


def _s(x: float | None) -> str:
    return "never" if x is None else f"{x:.3g} s"


def _n(x: float | None) -> str:
    return "-" if x is None else f"{x:.3g}"


def draw_formation_time(runs, methods: Sequence[Method], settings: FormationTimeSettings):
    """Steps and controller time to 1e-6 per horizon: median over the starts (marker), range
    (bar); ConvexMPC, IpoptMPC (and dmpc) as lines over H, greedy and the tuned rows as points
    at their H."""
    import numpy as np

    def draw(fig) -> None:
        axes = fig.subplots(1, 2)
        keys = (("steps", "steps to bearing error < 1e-6"),
                ("time", "controller time to 1e-6 [s]"))  # fmt: skip
        for ax, (key, title) in zip(axes, keys, strict=True):
            lines: dict[str, list[tuple[float, float, float, float]]] = {}
            for k, m in enumerate(methods):
                vals = [
                    r.steps_to_1e_6 if key == "steps" else time_to(r, SUCCESS_TOL)
                    for r in _of(runs, m.label)
                    if r.ok
                ]
                vals = [v for v in vals if v is not None]
                if not vals:
                    continue
                h = m.horizon if m.horizon is not None else 1
                base = m.controller if not m.options else m.label
                x = h * (1.0 + 0.04 * (k % 5 - 2)) if m.options or m.controller == "greedy" else h
                lines.setdefault(base, []).append((x, float(np.median(vals)), min(vals), max(vals)))
            for base, pts in lines.items():
                pts.sort()
                xs, med, lo, hi = (np.array(c) for c in zip(*pts, strict=True))
                c = color_of(base)
                style = "-" if len(pts) > 1 else "none"
                ax.plot(xs, med, marker="o", ls=style, color=c, ms=4, lw=1.2, label=base)
                ax.vlines(xs, lo, hi, color=c, lw=0.8, alpha=0.6)
            ax.set_xscale("log")
            ax.set_yscale("log")
            hs = list(settings.horizons)
            ax.set_xticks(hs)
            ax.set_xticklabels([str(h) for h in hs])
            ax.minorticks_off()
            ax.set_xlabel("horizon H", fontsize=8)
            ax.set_title(title, fontsize=8.5)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
        handles, labels = axes[0].get_legend_handles_labels()
        if handles:
            fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=6.5, frameon=False)
        fig.subplots_adjust(left=0.08, right=0.98, top=0.92, bottom=0.25, wspace=0.25)

    return draw


def time_to_formation(cfg: Any, out_dir: str | Path | None = None, **overrides: Any) -> StudyResult:
    """Steps and controller time to bearing error 1e-3 and 1e-6 per method and horizon
    (module docstring).

    Parameters
    ----------
    cfg : a :class:`~trajopt.studies.config.StudySettings`
    out_dir : keep the run files in ``out_dir/studies/time-to-formation`` (resumable)
    **overrides : fields of :class:`FormationTimeSettings`

    Returns
    -------
    StudyResult
        tables ``formation_time`` and ``formation_time_tradeoff`` (shown),
        ``formation_time_runs`` (CSV only); one figure.
    """
    settings = FormationTimeSettings.make(cfg, **overrides)
    keep, left_out = allowed(cfg, settings.methods())
    pairs = settings.runs(keep)
    t0 = time.perf_counter()
    with study_dir(cfg, out_dir, "time-to-formation") as (out, where):
        batch = run_study([s for _, s in pairs], out, cfg, "time to formation")
    wall = time.perf_counter() - t0
    runs = [(lab, r) for (lab, _), r in zip(pairs, batch.records, strict=True)]
    labels = [m.label for m in keep]
    rows = [_summary_row(m, _of(runs, m.label)) for m in keep]
    h = settings.tradeoff_horizon
    tables = [
        table(
            "formation_time",
            "Time to formation, per method and horizon",
            FORMATION_TIME_COLUMNS,
            rows,
            caption="Reached: starts whose bearing error fell below the tolerance within "
            f"{settings.steps} steps. Medians over those starts; time is the controller's, summed "
            "over the steps until the error first fell below the tolerance. greedy is the "
            "paper's law (eq. (19)); mpc H=1 is ConvexMPC with one stage. Step 0 is counted at "
            "the run's median step time (it holds one-off set-up).",
            note="One row per run: formation_time_runs.csv.",
        ),
        table(
            "formation_time_tradeoff",
            f"The trust radius of ConvexMPC at H = {h} against IpoptMPC at H = {h}",
            TRADEOFF_COLUMNS,
            _tradeoff(runs, settings, labels),
            caption="Fewer steps / less time than IPOPT: starts where this tuning reached 1e-6 "
            "in fewer steps or less controller time than IpoptMPC at the same horizon (a run "
            "that never reached it loses).",
        ),
    ]
    raw = [
        table(
            "formation_time_runs",
            "Time to formation, one row per run",
            RUN_COLUMNS,
            [_run_row(lab, r) for lab, r in runs],
        )
    ]
    figures = []
    if any(r.ok for _, r in runs):
        figures.append(
            FigureSpec(
                "formation_time_1",
                draw_formation_time(runs, keep, settings),
                "Steps (left) and controller time (right) to bearing error 1e-6 against the "
                "horizon: median over the starts that reached it (marker) and their range (bar). "
                "greedy and the trust-radius rows are drawn at their horizon.",
                size=(6.5, 2.8),
            )
        )
    scen = ", ".join(f"{n}({s})" for n, s in settings.scenarios)
    text = [
        f"Design: {len(settings.scenarios)} starts ({scen}, each from its own initial state), "
        f"{len(keep)} methods, {len(pairs)} closed-loop runs on the exact plant, each stopped "
        f"once the bearing error is below {tol_text(SUCCESS_TOL)} or after {settings.steps} "
        f"steps. Trust radii of ConvexMPC at H = {h}: {default_trust():g} (default), "
        + ", ".join(f"{r:g}" for r in settings.trust_radii)
        + ".",
        f"Timings were measured with {jobs_of(cfg)} runs in parallel on a shared machine: "
        "compare them within this table, not with other machines.",
        f"{len(batch.computed)} runs computed now, {len(batch.skipped)} found done; {wall:.0f} s. "
        + where,
    ]
    if not registered("dmpc", horizon=True):
        text.append("The decentralized MPC (dmpc) is not registered in this code: no dmpc rows.")
    if left_out:
        text.append(
            "Not run (not in the configuration): " + ", ".join(m.label for m in left_out) + "."
        )
    failed = [r for _, r in runs if not r.ok]
    summary = {
        "runs": len(pairs),
        "computed": len(batch.computed),
        "skipped": len(batch.skipped),
        "failed_runs": len(failed),
        "seconds": wall,
        "per_method": {
            row[0]: dict(zip(FORMATION_TIME_COLUMNS[1:], row[1:], strict=True)) for row in rows
        },
    }
    config = {
        "starts": scen,
        "horizons": ", ".join(map(str, settings.horizons)),
        "methods": ", ".join(labels) or "none",
        "step cap": settings.steps,
        "stop when bearing error <": SUCCESS_TOL,
        "parallel jobs": jobs_of(cfg),
    }
    return StudyResult(
        name="time-to-formation",
        title="Time to formation",
        findings=formation_time_findings(runs, keep, settings),
        text=text,
        config=config,
        tables=tables,
        figures=figures,
        csv_only=raw,
        summary=summary,
    )
