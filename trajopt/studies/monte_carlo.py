"""The Monte Carlo of the convex MPC against IPOPT: from how many initial conditions does each
controller reach the target, and where do they disagree?

``per_class`` initial conditions of each family of :data:`~trajopt.runs.initial.IC_CLASSES`
(uniform, attitudes turned by nearly pi, nearly collinear positions, both) on random rigid
targets of ``n`` agents, each run with ConvexMPC, IpoptMPC with one start and with ``starts``
starts, GreedyRelaxation and BearingGradient for at most ``steps`` steps. Success: bearing error
below :data:`~trajopt.studies.outcomes.SUCCESS_TOL` within the budget (the run stops there);
every other run is sorted by :func:`~trajopt.studies.outcomes.outcome`.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trajopt.provenance import code_fingerprint
from trajopt.runs import RunRecord, RunSpec
from trajopt.runs.initial import (
    COLLINEAR_LENGTH,
    COLLINEAR_OFFSET,
    IC_CLASSES,
    NEAR_PI_DELTA,
    NEAR_PI_POSITION_NOISE,
)
from trajopt.studies.common import Method, allowed, fmax, median, ms, run_study, table, tol_text
from trajopt.studies.config import jobs_of, study_dir
from trajopt.studies.figures import draw_error_curves, draw_final_errors
from trajopt.studies.outcomes import (
    COARSE_TOL,
    STALL_DECREASE,
    STALL_WINDOW,
    SUCCESS_TOL,
    Disagreement,
    count_outcomes,
    disagreements,
    failure_upper_bound,
    outcome,
    succeeded,
)
from trajopt.studies.result import FigureSpec, StudyResult

__all__ = [
    "MC_CLASS_COLUMNS",
    "MC_RUN_COLUMNS",
    "MC_SUMMARY_COLUMNS",
    "MonteCarloSettings",
    "monte_carlo",
    "monte_carlo_findings",
]


@dataclass(frozen=True)
class MonteCarloSettings:
    """Design of :func:`monte_carlo`; :meth:`make` gives the quick and the full one.

    ``per_class`` initial conditions of each class; initial condition ``index`` uses the target
    ``random_rigid(n, seed + index % targets)`` and draws its state from ``seed``.
    """

    n: int = 5
    targets: int = 2
    per_class: int = 25
    horizon: int = 2
    starts: int = 3
    steps: int = 200
    seed: int = 0
    classes: tuple[str, ...] = IC_CLASSES

    @classmethod
    def make(cls, cfg: Any, **overrides: Any) -> MonteCarloSettings:
        base: dict[str, Any] = {"seed": int(getattr(cfg, "seed", 0))}
        if getattr(cfg, "quick", False):
            base |= {"per_class": 2, "steps": 50}
        base.update(overrides)
        return cls(**base)

    @property
    def targets_used(self) -> int:
        """Targets that some initial condition uses (fewer than ``targets`` when
        ``per_class < targets``)."""
        return min(self.targets, self.per_class)

    @property
    def multistart(self) -> str:
        return f"ipopt-ms{self.starts}"

    def methods(self) -> list[Method]:
        """The compared methods; ``mpc H=1`` only where the design's horizon is longer."""
        one_step = [Method("mpc H=1", "mpc", 1)] if self.horizon != 1 else []
        return [
            Method("mpc", "mpc", self.horizon),
            Method("ipopt", "ipopt", self.horizon),
            Method(self.multistart, "ipopt", self.horizon, (("starts", self.starts),)),
            Method("greedy", "greedy"),
            *one_step,
            Method("dmpc", "dmpc", self.horizon),
            Method("gradient", "gradient"),
        ]

    def runs(self, methods: Sequence[Method]) -> list[tuple[str, RunSpec]]:
        """``(method label, spec)`` of every run: class, then index, then method."""
        code = code_fingerprint()
        return [
            (
                m.label,
                m.spec(
                    scenario=f"random-rigid-{self.n}",
                    seed=self.seed + i % self.targets,
                    steps=self.steps,
                    stop_tol=SUCCESS_TOL,
                    ic=ic,
                    index=i,
                    ic_seed=self.seed,
                    code=code,
                ),
            )
            for ic in self.classes
            for i in range(self.per_class)
            for m in methods
        ]


#: ``(method label, record)`` of one run.
Run = tuple[str, RunRecord]

MC_SUMMARY_COLUMNS = (
    "method",
    "runs",
    "success (< 1e-6)",
    "reached 1e-3",
    "stalled",
    "other endings",
    "median steps to 1e-6",
    "median time to 1e-6 [s]",
    "median energy (successes)",
    "median step [ms]",
    "failed solves",
)
MC_CLASS_COLUMNS = ("method", *IC_CLASSES)
MC_BY_CLASS_COLUMNS = (
    "method",
    "class",
    "runs",
    "success (< 1e-6)",
    "reached 1e-3",
    "other endings",
    "median final error",
    "worst final error",
    "median steps to 1e-6",
    "median energy (successes)",
    "median step [ms]",
    "median run [s]",
    "failed solves",
)
MC_RUN_COLUMNS = (
    "class",
    "index",
    "target seed",
    "method",
    "outcome",
    "initial error",
    "final error",
    "steps run",
    "steps to 1e-3",
    "steps to 1e-6",
    "time to 1e-6 [s]",
    "energy",
    "total cost",
    "median step [ms]",
    "wall [s]",
    "failed solves",
    "max SO(3) distance",
)
MC_FAILURE_COLUMNS = ("run", "method", "outcome", "status or stop", "failed solves")


def _endings(rs: Sequence[RunRecord], skip: Sequence[str] = ("converged",)) -> str:
    """``"slow 5, collision 1"``: counts of the other outcomes ("-" if none)."""
    c = count_outcomes(rs)
    return ", ".join(f"{k} {v}" for k, v in c.items() if k not in skip) or "-"


def _count(k: int, n: int) -> str:
    return f"{k}/{n}"


def _summary_row(label: str, rs: Sequence[RunRecord]) -> list[Any]:
    ok = [r for r in rs if r.ok]
    succ = [r for r in ok if succeeded(r)]
    return [
        label,
        len(rs),
        _count(len(succ), len(rs)),
        _count(sum(r.reached(COARSE_TOL) for r in ok), len(rs)),
        sum(outcome(r) == "stalled" for r in rs),
        _endings(rs, ("converged", "stalled")),
        median(r.steps_to_1e_6 for r in succ),
        median(r.solve_s_to_1e_6 for r in succ),
        # over the successes only: a run that never converges may spend little energy
        median(r.energy for r in succ),
        ms(median(r.median_step_s for r in ok)),
        sum(r.failures or 0 for r in ok),
    ]


def _by_class_row(label: str, cls: str, rs: Sequence[RunRecord]) -> list[Any]:
    ok = [r for r in rs if r.ok]
    succ = [r for r in ok if succeeded(r)]
    return [
        label,
        cls,
        len(rs),
        _count(len(succ), len(rs)),
        _count(sum(r.reached(COARSE_TOL) for r in ok), len(rs)),
        _endings(rs),
        median(r.final_error for r in ok),
        fmax(r.final_error for r in ok),
        median(r.steps_to_1e_6 for r in succ),
        median(r.energy for r in succ),
        ms(median(r.median_step_s for r in ok)),
        median(r.wall_s for r in ok),
        sum(r.failures or 0 for r in ok),
    ]


def _run_row(label: str, r: RunRecord) -> list[Any]:
    s = r.spec
    return [
        s.ic,
        s.index,
        s.seed,
        label,
        outcome(r),
        r.initial_error,
        r.final_error,
        r.steps_run,
        r.steps_to_1e_3,
        r.steps_to_1e_6,
        r.solve_s_to_1e_6,
        r.energy,
        r.total_cost,
        ms(r.median_step_s),
        r.wall_s,
        r.failures,
        r.max_so3_distance,
    ]


def _keys(keys: Sequence[tuple[str, int]], limit: int = 6) -> str:
    s = ", ".join(f"{c} #{i}" for c, i in keys[:limit])
    return s + (f" and {len(keys) - limit} more" if len(keys) > limit else "")


def monte_carlo_findings(
    runs: Sequence[Run],
    labels: Sequence[str],
    settings: MonteCarloSettings,
    found: Sequence[Disagreement],
) -> list[str]:
    """The measured answer in short sentences, one fact each."""
    if not labels:
        return ["No method of this study was in the configuration, so nothing was run."]
    n_ic = settings.per_class * len(settings.classes)
    counts = []
    for lab in labels:
        rs = [r for m, r in runs if m == lab]
        counts.append(f"{lab} {sum(bool(succeeded(r)) for r in rs)}")
    out = [
        f"Of {n_ic} initial conditions, bearing error {tol_text(SUCCESS_TOL)} was reached within "
        f"{settings.steps} steps from: " + ", ".join(counts) + "."
    ]
    for d in found[:1]:  # the convex MPC against single-start IPOPT
        if d.total == 0:
            out.append(f"{d.a} and {d.b} never disagreed on success.")
        else:
            out.append(
                f"{d.a} and {d.b} disagreed on {d.total} initial condition"
                f"{'s' if d.total > 1 else ''}: {d.a} alone "
                f"succeeded on {len(d.a_only)}, {d.b} alone on {len(d.b_only)}."
            )
    if "mpc" in labels:
        rs = [r for m, r in runs if m == "mpc"]
        fails = len(rs) - sum(bool(succeeded(r)) for r in rs)
        stalled = sum(outcome(r) == "stalled" for r in rs)
        ub = failure_upper_bound(fails, len(rs))
        if stalled:
            out.append(
                f"ConvexMPC stalled on {stalled} initial condition{'s' if stalled > 1 else ''}, "
                "a counterexample to guaranteed convergence as the paper states it."
            )
        else:
            out.append(
                f"ConvexMPC never stalled; the probability that it misses {tol_text(SUCCESS_TOL)} "
                f"within the budget is below {ub:.1%} at 95% confidence on this distribution."
            )
    return out


def _design_text(settings: MonteCarloSettings, n_runs: int) -> str:
    targets = ", ".join(str(settings.seed + t) for t in range(settings.targets_used))
    return (
        f"Design: {settings.per_class} initial conditions per class on the targets "
        f"random_rigid({settings.n}, s), s = {targets}, drawn from seed {settings.seed}: "
        "'random' (positions uniform in the target's bounding cube, at least 3 wide; attitudes "
        f"Haar-uniform), 'near-pi' (desired positions plus N(0, {NEAR_PI_POSITION_NOISE}^2) "
        f"noise; every body turned by pi - d, d in [{NEAR_PI_DELTA[0]:g}, {NEAR_PI_DELTA[1]:g}], "
        "about its own random axis), 'near-collinear' (along a random line of length "
        f"{COLLINEAR_LENGTH:g}, each agent within {COLLINEAR_OFFSET:g} of it) and "
        f"'near-pi-collinear' (both). Methods: mpc = ConvexMPC(H = {settings.horizon}); ipopt = "
        f"IpoptMPC(H = {settings.horizon}); {settings.multistart} = the same with "
        f"{settings.starts} starts per step; greedy = GreedyRelaxation, the paper's law "
        "(eq. (19)); "
        "mpc H=1 = ConvexMPC(H = 1), our coupled one-step model; "
        f"dmpc = DecentralizedMPC(H = {settings.horizon}); gradient = "
        f"BearingGradient. {n_runs} runs of at most {settings.steps} steps, each stopped below "
        f"{tol_text(SUCCESS_TOL)}."
    )


def _claim_text() -> str:
    return (
        "On the paper's claim of guaranteed globally optimal convergence: each step's program is "
        "convex, so its solution is the global optimum of that step's model (linearised plant "
        "and bearings, conv(SO(3)) for the attitudes), and a rank-one lift means the attitude "
        "relaxation was exact; neither makes the closed loop on the nonlinear plant converge. "
        "The success counts above are an empirical statement about this sample, not a proof. "
        f"Stalled: every solve 'optimal' and phi down by less than {STALL_DECREASE:.0%} over the "
        f"last {STALL_WINDOW} steps; slow: still decreasing when the budget ran out."
    )


def monte_carlo(cfg: Any, out_dir: str | Path | None = None, **overrides: Any) -> StudyResult:
    """Monte Carlo of the convex MPC against IPOPT (module docstring).

    Parameters
    ----------
    cfg : a :class:`~trajopt.studies.config.StudySettings`
    out_dir : keep the run files in ``out_dir/studies/monte_carlo`` (resumable)
    **overrides : fields of :class:`MonteCarloSettings`

    Returns
    -------
    StudyResult
        tables ``monte_carlo_summary``, ``monte_carlo_classes``, ``monte_carlo_disagreements``
        and ``monte_carlo_failures`` (shown), ``monte_carlo_by_class`` and ``monte_carlo_runs``
        (CSV only); two figures.
    """
    settings = MonteCarloSettings.make(cfg, **overrides)
    keep, left_out = allowed(cfg, settings.methods())
    labels = [m.label for m in keep]
    pairs = settings.runs(keep)
    t0 = time.perf_counter()
    with study_dir(cfg, out_dir, "monte_carlo") as (out, where):
        batch = run_study([s for _, s in pairs], out, cfg, "Monte Carlo")
    wall = time.perf_counter() - t0
    runs: list[Run] = [(lab, r) for (lab, _), r in zip(pairs, batch.records, strict=True)]
    n_ic = settings.per_class * len(settings.classes)
    by_ic: dict[tuple[str, int], dict[str, RunRecord]] = {}
    for lab, r in runs:
        by_ic.setdefault((r.spec.ic, r.spec.index), {})[lab] = r  # type: ignore[index]

    compared = [
        ("mpc", "ipopt"),
        ("mpc", settings.multistart),
        ("greedy", "ipopt"),
        ("greedy", "mpc H=1"),
        ("dmpc", "mpc"),
    ]
    found = [disagreements(by_ic, a, b) for a, b in compared if a in labels and b in labels]
    listed = sorted({k for d in found for k in (*d.a_only, *d.b_only)})
    dis_cols = ["class", "index"] + [f"{lab} {w}" for lab in labels for w in ("final", "end")]
    dis_rows = []
    for key in listed:
        row: list[Any] = [key[0], key[1]]
        for lab in labels:
            r = by_ic[key].get(lab)
            row += [None, None] if r is None else [r.final_error, outcome(r)]
        dis_rows.append(row)
    failures = [
        (lab, r) for lab, r in runs if outcome(r) in ("error", "collision", "solver failures")
    ]

    def of(lab: str, cls: str | None = None) -> list[RunRecord]:
        return [r for m, r in runs if m == lab and cls in (None, r.spec.ic)]

    tables = [
        table(
            "monte_carlo_summary",
            "Monte Carlo, per method",
            MC_SUMMARY_COLUMNS,
            [_summary_row(lab, of(lab)) for lab in labels],
            caption=f"Success: bearing error below {tol_text(SUCCESS_TOL)} within {settings.steps} "
            "steps. Stalled and the other endings: see the text. Medians of steps, time and "
            "energy over the successful runs; time to 1e-6 sums the controller's step times.",
            note="Per class: monte_carlo_by_class.csv; one row per run: monte_carlo_runs.csv.",
        ),
        table(
            "monte_carlo_classes",
            "Successes per method and initial-condition class",
            ("method", *settings.classes),
            [
                [
                    lab,
                    *(
                        _count(sum(bool(succeeded(r)) for r in of(lab, c)), len(of(lab, c)))
                        for c in settings.classes
                    ),
                ]
                for lab in labels
            ],
        ),
        table(
            "monte_carlo_disagreements",
            "Initial conditions on which the convex and the IPOPT controllers disagree",
            dis_cols,
            dis_rows,
            caption="Final bearing error and outcome of every method there; empty when they "
            "never disagree.",
        ),
        table(
            "monte_carlo_failures",
            "Runs that raised, collided or had failed solves",
            MC_FAILURE_COLUMNS,
            [
                [r.id, lab, outcome(r), r.status if not r.ok else r.stop_reason, r.failures]
                for lab, r in failures
            ],
            caption="Empty when every run completed with every solve 'optimal'.",
        ),
    ]
    raw = [
        table(
            "monte_carlo_by_class",
            "Monte Carlo, per method and initial-condition class",
            MC_BY_CLASS_COLUMNS,
            [
                _by_class_row(lab, c or "all", of(lab, c))
                for lab in labels
                for c in (*settings.classes, None)
            ],
        ),
        table(
            "monte_carlo_runs",
            "Monte Carlo, one row per run",
            MC_RUN_COLUMNS,
            [_run_row(lab, r) for lab, r in runs],
            caption="The bearing error of every step is in the run files (error_series).",
        ),
    ]
    mc_runs = [(lab, r.spec.ic or "", r) for lab, r in runs]
    figures = []
    if any(r.ok for _, r in runs):
        figures = [
            FigureSpec(
                "monte_carlo_1",
                draw_final_errors(mc_runs, settings.classes, labels),
                "Final bearing error of every run per initial-condition class and method (log "
                f"scale; dotted: the success threshold {tol_text(SUCCESS_TOL)}; boxes: quartiles).",
            ),
            FigureSpec(
                "monte_carlo_2",
                draw_error_curves(mc_runs, settings.classes, labels),
                "Bearing error against the step: median over the runs of each class and method, "
                "band from the 10% to the 90% quantile (a stopped run holds its last value).",
            ),
        ]
    text = [_design_text(settings, len(pairs)), _claim_text()]
    for d in found:
        if d.total:
            text.append(
                f"{d.a} alone succeeded on {_keys(d.a_only) or 'none'} ({len(d.b_stalled)} with "
                f"{d.b} stalled); {d.b} alone on {_keys(d.b_only) or 'none'} ({len(d.a_stalled)} "
                f"with {d.a} stalled)."
            )
    if left_out:
        text.append(
            "Not run (not in the configuration): " + ", ".join(m.label for m in left_out) + "."
        )
    n_failed = sum(not r.ok for _, r in runs)
    text.append(
        f"{len(batch.computed)} runs computed now, {len(batch.skipped)} found done, {n_failed} "
        f"raised; {wall:.0f} s. {where}"
    )
    summary = {
        "initial_conditions": n_ic,
        "runs": len(pairs),
        "computed": len(batch.computed),
        "skipped": len(batch.skipped),
        "failed_runs": n_failed,
        "seconds": wall,
        "cpu_seconds": sum(r.cpu_s or 0.0 for _, r in runs),
        "success_rate": {
            lab: {
                cls: sum(bool(succeeded(r)) for r in of(lab, c)) / max(1, len(of(lab, c)))
                for cls, c in [*((c, c) for c in settings.classes), ("all", None)]
            }
            for lab in labels
        },
        "outcomes": {lab: dict(Counter(outcome(r) for r in of(lab))) for lab in labels},
        "disagreements": {f"{d.a} vs {d.b}": d.counts() for d in found},
    }
    config = {
        "team size n": settings.n,
        "targets": ", ".join(
            f"random_rigid({settings.n}, {settings.seed + t})" for t in range(settings.targets_used)
        ),
        "initial conditions": f"{n_ic} ({settings.per_class} per class: "
        + ", ".join(settings.classes)
        + ")",
        "initial-condition seed": settings.seed,
        "methods": ", ".join(labels) or "none",
        "MPC / IPOPT horizon H": settings.horizon,
        "IPOPT multi-start starts": settings.starts,
        "step budget": settings.steps,
        "success: bearing error <": SUCCESS_TOL,
        "parallel jobs": jobs_of(cfg),
    }
    return StudyResult(
        name="monte_carlo",
        title="Monte Carlo: convex MPC against IPOPT",
        findings=monte_carlo_findings(runs, labels, settings, found),
        text=text,
        config=config,
        tables=tables,
        figures=figures,
        csv_only=raw,
        summary=summary,
    )
