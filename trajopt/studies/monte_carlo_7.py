"""The 7-agent Monte Carlo: ConvexMPC against IpoptMPC (and the decentralized MPC where it is
registered) on many random rigid targets of seven agents, at the same horizons.

Each target ``random_rigid(7, seed + t)`` starts from its own random initial state; every method
runs at most ``steps`` steps and stops once the bearing error is below 1e-6. Per run: steps to
1e-3 and 1e-6, the closed-loop cost of eq. (17), how it ended
(:func:`~trajopt.studies.outcomes.outcome`: stalled, collision, ...) and its closest approach,
the smallest distance between two guarded agents over the run over the smallest initial one.
The goal stated for ConvexMPC: bearing error 1e-6 on every target, median steps within 1.25 times
IPOPT's at the same horizon, never more than twice on one target, no collision.

The full design (50 targets, H = 5 and 10) runs outside the report, ``trajopt study
monte-carlo-7`` (``make monte-carlo-7``), and is archived (:mod:`trajopt.studies.stored`); the
report sets the archive, or runs the quick design when there is none.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trajopt.provenance import code_fingerprint
from trajopt.runs import RunRecord, RunSpec, RunStore, run_specs
from trajopt.studies.common import (
    Method,
    allowed,
    color_of,
    median,
    method_label,
    registered,
    table,
    tol_text,
)
from trajopt.studies.config import jobs_of, scheduler_of, study_dir
from trajopt.studies.outcomes import COARSE_TOL, SUCCESS_TOL, outcome
from trajopt.studies.result import FigureSpec, StudyResult
from trajopt.studies.stored import Archive, mode_name, stored_or_quick

__all__ = [
    "MC7_SUMMARY_COLUMNS",
    "MC7_TARGET_COLUMNS",
    "MonteCarlo7Settings",
    "closest_approach",
    "monte_carlo_7",
    "monte_carlo_7_report",
    "present_monte_carlo_7",
]

#: The goal for ConvexMPC against IPOPT at the same horizon (issue 15).
MEDIAN_RATIO_GOAL = 1.25
WORST_RATIO_GOAL = 2.0
#: The command that runs the full design.
COMMAND = "trajopt study monte-carlo-7 --out DIR (make monte-carlo-7)"


@dataclass(frozen=True)
class MonteCarlo7Settings:
    """Design of :func:`monte_carlo_7`; :meth:`make` gives the quick and the full one."""

    n: int = 7
    targets: int = 50
    horizons: tuple[int, ...] = (5, 10)
    steps: int = 300
    seed: int = 0

    @classmethod
    def make(cls, cfg: Any, **overrides: Any) -> MonteCarlo7Settings:
        base: dict[str, Any] = {"seed": int(getattr(cfg, "seed", 0))}
        if getattr(cfg, "quick", False):
            base |= {"targets": 1, "horizons": (5,), "steps": 80}
        base.update(overrides)
        return cls(**base)

    def methods(self) -> list[Method]:
        out = []
        for h in self.horizons:
            out += [Method(method_label("mpc", h), "mpc", h),
                    Method(method_label("ipopt", h), "ipopt", h)]  # fmt: skip
            if registered("dmpc", horizon=True):
                out.append(Method(method_label("dmpc", h), "dmpc", h))
        return out

    def runs(self, methods: Sequence[Method]) -> list[tuple[str, RunSpec]]:
        """``(method label, spec)`` of every run: target, then method."""
        code = code_fingerprint()
        return [
            (m.label, m.spec(scenario=f"random-rigid-{self.n}", seed=self.seed + t,
                             steps=self.steps, stop_tol=SUCCESS_TOL, code=code))
            for t in range(self.targets)
            for m in methods
        ]  # fmt: skip


def closest_approach(positions: np.ndarray, n: int, edges: np.ndarray) -> float:
    """Smallest distance between two guarded agents over a run (positions ``(K+1, n, 3)``)
    over the smallest one at the start."""
    from trajopt.formation import guarded_pairs, relative_directions

    pairs = guarded_pairs(n, edges)
    _, d = relative_directions(np.asarray(positions), pairs)  # (K+1, q)
    return float(d.min() / d[0].min())


def _closest(store: RunStore, spec: RunSpec) -> float | None:
    from trajopt.simulate import Trajectory

    path = store.trajectory_path(spec)
    if not path.is_file():
        return None
    tr = Trajectory.load(path)
    return closest_approach(tr.positions, tr.positions.shape[1], tr.edges)


def monte_carlo_7(cfg: Any, out_dir: str | Path | None = None, **overrides: Any) -> StudyResult:
    """Run (or resume) the 7-agent Monte Carlo, archive it and present it (module docstring).

    Parameters
    ----------
    cfg : a :class:`~trajopt.studies.config.StudySettings` (``quick``: 1 target, H = 5)
    out_dir : run files and the archive in ``out_dir/studies/monte-carlo-7/{full,quick}``
    **overrides : fields of :class:`MonteCarlo7Settings`

    Returns
    -------
    StudyResult
        tables ``monte_carlo_7_summary`` and ``monte_carlo_7_target`` (shown),
        ``monte_carlo_7_runs`` (CSV only); one figure.
    """
    settings = MonteCarlo7Settings.make(cfg, **overrides)
    quick = bool(getattr(cfg, "quick", False))
    keep, left_out = allowed(cfg, settings.methods())
    pairs = settings.runs(keep)
    t0 = time.perf_counter()
    with study_dir(cfg, out_dir, mode_name("monte-carlo-7", quick)) as (out, where):
        specs = [s for _, s in pairs]
        batch = run_specs(
            specs,
            out,
            jobs=jobs_of(cfg),
            scheduler=scheduler_of(cfg),
            progress=bool(getattr(cfg, "progress", False)),
            label="7-agent Monte Carlo",
            save_trajectories=True,
        )
        store = RunStore(out)
        RunStore.write_csv(out / "runs.csv", batch.records)
        closest = {s.id: _closest(store, s) for s in specs}
        archive = Archive(
            "monte-carlo-7",
            quick,
            {**asdict(settings), "methods": [m.label for m in keep]},
            [(lab, r) for (lab, _), r in zip(pairs, batch.records, strict=True)],
            extra={
                "closest": closest,
                "left_out": [m.label for m in left_out],
                "computed": len(batch.computed),
                "skipped": len(batch.skipped),
                "seconds": time.perf_counter() - t0,
                "jobs": jobs_of(cfg),
                "where": where,
            },
        )
        archive.save(out / "archive.json")
    return present_monte_carlo_7(archive)


def monte_carlo_7_report(cfg: Any, out_dir: str | Path | None = None) -> StudyResult:
    """The report's 7-agent Monte Carlo: the archived full study under ``out_dir`` if there is
    one, else the quick design run now (:func:`~trajopt.studies.stored.stored_or_quick`)."""
    return stored_or_quick(
        "monte-carlo-7", monte_carlo_7, present_monte_carlo_7, cfg, out_dir, COMMAND,
        "30 minutes with one job, 45 with dmpc",
    )  # fmt: skip


# ----------------------------------------------------------------------------- presenting
MC7_SUMMARY_COLUMNS = (
    "method",
    "H",
    "targets",
    "reached 1e-3",
    "reached 1e-6",
    "median steps to 1e-3",
    "median steps to 1e-6",
    "worst steps to 1e-6",
    "median total cost",
    "stalled",
    "collisions",
    "closest approach",
    "failed solves",
)
MC7_TARGET_COLUMNS = (
    "method",
    "H",
    "reaches 1e-6 on every target",
    "median steps / IPOPT's",
    "worst steps / IPOPT's",
    "no collision",
    "goal met",
)
RUN_COLUMNS = (
    "target seed",
    "method",
    "H",
    "outcome",
    "steps run",
    "steps to 1e-3",
    "steps to 1e-6",
    "final error",
    "total cost",
    "closest approach",
    "median step [ms]",
    "failed solves",
)


def _steps(r: RunRecord, cap: int) -> float:
    """Steps to 1e-6, the cap for a run that never got there (a lower bound)."""
    return float(r.steps_to_1e_6) if r.ok and r.steps_to_1e_6 is not None else float(cap)


def _by_seed(runs: Sequence[tuple[str, RunRecord]], label: str) -> dict[int, RunRecord]:
    return {int(r.spec.seed or 0): r for m, r in runs if m == label}


def _ratios(a: dict[int, RunRecord], b: dict[int, RunRecord], cap: int) -> tuple[float, float]:
    """Median of ``a``'s steps over the median of ``b``'s, and the largest per-target ratio
    (steps to 1e-6; never reached counts as the cap)."""
    seeds = sorted(set(a) & set(b))
    if not seeds:
        return float("nan"), float("nan")
    sa = [_steps(a[s], cap) for s in seeds]
    sb = [_steps(b[s], cap) for s in seeds]
    worst = max(x / max(y, 1.0) for x, y in zip(sa, sb, strict=True))
    return float(np.median(sa) / max(np.median(sb), 1.0)), float(worst)


def present_monte_carlo_7(archive: Archive) -> StudyResult:
    """The study's tables, figure and findings from its archive alone (any code's)."""
    st = archive.settings
    cap = int(st["steps"])
    labels = list(st["methods"])
    runs = archive.runs
    closest: dict[str, float | None] = archive.extra.get("closest", {})
    horizons = [int(h) for h in st["horizons"]]

    def of(label: str) -> list[RunRecord]:
        return [r for m, r in runs if m == label]

    def near(rs: Sequence[RunRecord]) -> float | None:
        vals = [closest.get(r.id) for r in rs]
        vals = [v for v in vals if v is not None]
        return min(vals) if vals else None

    rows = []
    for lab in labels:
        rs = of(lab)
        ok = [r for r in rs if r.ok]
        r6 = [r for r in ok if r.reached(SUCCESS_TOL)]
        rows.append(
            [
                lab.split(" ")[0],
                int(lab.split("H=")[1]) if "H=" in lab else None,
                len(rs),
                f"{sum(r.reached(COARSE_TOL) for r in ok)}/{len(rs)}",
                f"{len(r6)}/{len(rs)}",
                median(r.steps_to_1e_3 for r in ok if r.steps_to_1e_3 is not None),
                median(r.steps_to_1e_6 for r in r6),
                max((r.steps_to_1e_6 for r in r6), default=None),
                median(r.total_cost for r in ok),
                sum(outcome(r) == "stalled" for r in rs),
                sum(outcome(r) == "collision" for r in rs),
                near(ok),
                sum(r.failures or 0 for r in ok),
            ]
        )
    goal_rows, verdicts = [], []
    for h in horizons:
        ip = _by_seed(runs, method_label("ipopt", h))
        for ctrl in ("mpc", "dmpc"):
            lab = method_label(ctrl, h)
            if lab not in labels or not ip:
                continue
            mine = _by_seed(runs, lab)
            med, worst = _ratios(mine, ip, cap)
            every = all(r.ok and r.reached(SUCCESS_TOL) for r in mine.values())
            clean = all(outcome(r) != "collision" for r in mine.values())
            met = every and clean and med <= MEDIAN_RATIO_GOAL and worst <= WORST_RATIO_GOAL
            n_ok = sum(r.ok and r.reached(SUCCESS_TOL) for r in mine.values())
            goal_rows.append(
                [
                    ctrl,
                    h,
                    f"{n_ok}/{len(mine)}",
                    med,
                    worst,
                    "yes" if clean else "no",
                    "yes" if met else "no",
                ]  # fmt: skip
            )
            if ctrl == "mpc":
                verdicts.append((h, n_ok, len(mine), med, worst, clean, met))
    tables = [
        table(
            "monte_carlo_7_summary",
            f"{st['n']}-agent Monte Carlo, per method and horizon",
            MC7_SUMMARY_COLUMNS,
            rows,
            caption=f"{st['targets']} targets random_rigid({st['n']}, s), each from its own "
            f"initial state, at most {cap} steps, stopped below {tol_text(SUCCESS_TOL)}. Medians "
            "of steps over the runs that reached the tolerance; closest approach: the smallest "
            "distance between two agents over every run over the smallest at its start.",
            note="One row per run: monte_carlo_7_runs.csv.",
        ),
        table(
            "monte_carlo_7_target",
            "The goal for ConvexMPC against IpoptMPC at the same horizon",
            MC7_TARGET_COLUMNS,
            goal_rows,
            caption=f"Goal: 1e-6 on every target, median steps at most {MEDIAN_RATIO_GOAL}x "
            f"IPOPT's, at most {WORST_RATIO_GOAL:g}x on any target, no collision. Steps of a run "
            "that never reached 1e-6 count as the step cap (a lower bound).",
        ),
    ]
    raw = [
        table(
            "monte_carlo_7_runs",
            f"{st['n']}-agent Monte Carlo, one row per run",
            RUN_COLUMNS,
            [
                [
                    r.spec.seed,
                    lab,
                    r.spec.horizon,
                    outcome(r),
                    r.steps_run,
                    r.steps_to_1e_3,
                    r.steps_to_1e_6,
                    r.final_error,
                    r.total_cost,
                    closest.get(r.id),
                    None if r.median_step_s is None else 1e3 * r.median_step_s,
                    r.failures,
                ]
                for lab, r in runs
            ],  # fmt: skip
        )
    ]
    figures = []
    if any(r.ok for _, r in runs) and verdicts:
        figures.append(
            FigureSpec(
                "monte_carlo_7_1",
                _draw(runs, horizons, labels, cap),
                "Steps to bearing error 1e-6 per target: ConvexMPC (and dmpc) against IpoptMPC "
                "at the same horizon (a run that never got there at the cap, hollow); lines: "
                "equal, 1.25x and 2x IPOPT's steps.",
                size=(6.5, 3.2),
            )
        )
    findings = []
    for h, n_ok, n, med, worst, clean, met in verdicts:
        findings.append(
            f"At H = {h} ConvexMPC reached 1e-6 on {n_ok} of {n} targets with median steps "
            f"{med:.2f}x IPOPT's and at most {worst:.2f}x on one target"
            + ("" if clean else ", with collisions")
            + (": the goal is met." if met else ": the goal is not met.")
        )
    coll = sum(outcome(r) == "collision" for _, r in runs)
    nearest = near([r for _, r in runs if r.ok])
    findings.append(
        ("No run collided" if not coll else f"{coll} runs collided")
        + (
            f"; the closest approach was {nearest:.3g} of a run's initial closest distance."
            if nearest is not None
            else "."
        )  # fmt: skip
    )
    if not verdicts:
        findings = ["No ConvexMPC and IPOPT pair was run, so nothing was compared."]
    ex = archive.extra
    text = [
        f"Design: {st['targets']} targets random_rigid({st['n']}, s), s = {st['seed']}.."
        f"{int(st['seed']) + int(st['targets']) - 1}, horizons {', '.join(map(str, horizons))}; "
        f"methods {', '.join(labels)}; {len(runs)} runs.",
        f"{ex.get('computed', 0)} runs computed, {ex.get('skipped', 0)} found done; "
        f"{float(ex.get('seconds', 0.0)):.0f} s with {ex.get('jobs', '?')} jobs. "
        + str(ex.get("where", "")),
    ]
    if not registered("dmpc", horizon=True) and not any(lab.startswith("dmpc") for lab in labels):
        text.append("The decentralized MPC (dmpc) is not registered in this code: no dmpc rows.")
    if ex.get("left_out"):
        text.append("Not run (not in the configuration): " + ", ".join(ex["left_out"]) + ".")
    failed = sum(not r.ok for _, r in runs)
    summary = {
        "runs": len(runs),
        "computed": int(ex.get("computed", 0)),
        "skipped": int(ex.get("skipped", 0)),
        "failed_runs": failed,
        "quick": archive.quick,
        "date": archive.date,
        "code": archive.code,
        "goal": {
            f"{r[0]} H={r[1]}": dict(zip(MC7_TARGET_COLUMNS[2:], r[2:], strict=True))
            for r in goal_rows
        },  # fmt: skip
    }
    config = {
        "team size n": st["n"],
        "targets": st["targets"],
        "horizons": ", ".join(map(str, horizons)),
        "step cap": cap,
        "methods": ", ".join(labels),
        "design": "quick" if archive.quick else "full",
    }
    return StudyResult(
        name="monte-carlo-7",
        title=f"Monte Carlo with {st['n']} agents",
        findings=findings[:3],
        text=text,
        config=config,
        tables=tables,
        figures=figures,
        csv_only=raw,
        summary=summary,
    )


def _draw(runs, horizons, labels, cap):
    def draw(fig) -> None:
        axes = np.atleast_1d(fig.subplots(1, len(horizons), sharey=True))
        for ax, h in zip(axes, horizons, strict=True):
            ip = _by_seed(runs, method_label("ipopt", h))
            top = 1.0
            for ctrl in ("mpc", "dmpc"):
                lab = method_label(ctrl, h)
                if lab not in labels:
                    continue
                mine = _by_seed(runs, lab)
                seeds = sorted(set(mine) & set(ip))
                xs = np.array([_steps(ip[s], cap) for s in seeds])
                ys = np.array([_steps(mine[s], cap) for s in seeds])
                never = np.array([mine[s].steps_to_1e_6 is None for s in seeds], dtype=bool)
                c = color_of(ctrl)
                if xs.size:
                    ax.scatter(xs[~never], ys[~never], s=12, color=c, label=lab, lw=0)
                    ax.scatter(xs[never], ys[never], s=12, facecolors="white", edgecolors=c)
                    top = max(top, float(xs.max()), float(ys.max()))
            grid = np.array([1.0, 2 * top])
            for f, ls in ((1.0, "-"), (MEDIAN_RATIO_GOAL, "--"), (WORST_RATIO_GOAL, ":")):
                ax.plot(grid, f * grid, color="k", ls=ls, lw=0.8)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlim(min(10.0, top / 2), 1.2 * top)
            ax.set_ylim(min(10.0, top / 2), 1.2 * top * WORST_RATIO_GOAL)
            ax.set_xlabel(f"IpoptMPC H = {h}: steps to 1e-6", fontsize=8)
            ax.set_title(f"H = {h}", fontsize=9)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=6.5, frameon=False, loc="upper left")
        axes[0].set_ylabel("steps to 1e-6", fontsize=8)
        fig.subplots_adjust(left=0.1, right=0.98, top=0.9, bottom=0.16, wspace=0.08)

    return draw
