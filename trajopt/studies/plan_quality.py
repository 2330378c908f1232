"""Plan quality on the true objective: every method's plan from the same states, scored by exact
rollout on the horizon problem (H).

For each scenario and horizon H a reference closed loop (IpoptMPC at that H, single start) is
run and its states are recorded at the steps of the design. From each recorded state every
method plans as at a first step (a fresh controller: zero initial guess or nominal, no memory),
and :meth:`~trajopt.controllers.horizon.HorizonProblem.evaluate` rolls the exact plant under the
plan's inputs and returns the true objective of (H) and the largest violation of every
constraint. Methods:

* ``hold still``: zero input (the baseline every plan must beat);
* ``greedy`` (the paper's law) and ``mpc H=1`` (ConvexMPC with one stage): one-step laws, whose
  plan over H stages is what they would apply, their own H-step closed loop from the state;
* ``mpc``: ConvexMPC at H, one sequential-convex-programming (SCP) iteration (its default);
* ``mpc SCP``: the same, re-linearised about its own plan until it stops moving
  (``scp_iterations``; only where ConvexMPC has that option);
* ``ipopt`` and ``ipopt starts=K``: IpoptMPC at H with one start and with K starts.

Each plan is compared with the best feasible plan any method found at that state:
``excess = objective / best - 1``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trajopt.studies.common import color_of, fmax, median, table, takes_option
from trajopt.studies.config import jobs_of, study_dir
from trajopt.studies.result import FigureSpec, StudyResult
from trajopt.studies.tasks import Task, run_tasks

__all__ = [
    "FEASIBILITY_TOL",
    "PLAN_QUALITY_COLUMNS",
    "PlanQualitySettings",
    "plan_quality",
    "plan_quality_findings",
    "plan_task",
]

#: A plan is feasible when every violation of (H) is at most this (a length or an input).
FEASIBILITY_TOL = 1e-6
#: A plan "found the best" when its objective is within this relative distance of the best.
BEST_RTOL = 1e-6
#: Statuses of a usable plan (a converged solve, if less tightly); a plan with any other status
#: (a failed solve, a fallback) is counted as failed and left out of feasible, best and excess.
USABLE_STATUSES = ("optimal", "optimal_inaccurate", "Solved_To_Acceptable_Level")
#: ConvexMPC's SCP iterations for "to convergence" (its own tolerance stops it earlier).
SCP_ITERATIONS = 30


@dataclass(frozen=True)
class PlanQualitySettings:
    """Design of :func:`plan_quality`; :meth:`make` gives the quick and the full one.

    ``record_steps``: the steps of the reference closed loop whose states are planned from;
    ``starts``: IpoptMPC's multi-start count.
    """

    scenarios: tuple[tuple[str, int], ...]
    horizons: tuple[int, ...]
    record_steps: tuple[int, ...]
    starts: int = 5
    controllers: tuple[str, ...] | None = None

    @classmethod
    def make(cls, cfg: Any, **overrides: Any) -> PlanQualitySettings:
        seed = int(getattr(cfg, "seed", 0))
        wanted = getattr(cfg, "controllers", None)
        overrides.setdefault("controllers", None if wanted is None else tuple(wanted))
        if getattr(cfg, "quick", False):
            base: dict[str, Any] = {
                "scenarios": (("random-rigid-4", seed),),
                "horizons": (3,),
                "record_steps": (0, 5),
                "starts": 3,
            }
        else:
            base = {
                "scenarios": (
                    ("paper-rigid", seed),
                    ("random-rigid-5", seed),
                    ("random-rigid-7", seed),
                ),
                "horizons": (2, 5, 10),
                "record_steps": (0, 3, 10, 25),
            }
        base.update(overrides)
        return cls(**base)

    def methods(self) -> list[str]:
        """The plan makers, in table order (``mpc SCP`` only where ConvexMPC re-linearises)."""
        out = ["hold still", "greedy", "mpc H=1", "mpc"]
        if takes_option("mpc", "scp_iterations"):
            out.append("mpc SCP")
        out += ["ipopt", f"ipopt starts={self.starts}"]
        if self.controllers is None:
            return out
        return [m for m in out if m == "hold still" or m.split(" ")[0] in self.controllers]

    @property
    def runs_reference(self) -> bool:
        """Whether the configuration allows the reference closed loop (IpoptMPC's)."""
        return self.controllers is None or "ipopt" in self.controllers

    def tasks(self) -> list[Task]:
        """One task per scenario and horizon (its reference loop and every plan from it)."""
        methods = self.methods()
        if not self.runs_reference:
            return []
        return [
            Task(
                f"{name}__s{seed}__H{h}",
                {
                    "scenario": name,
                    "seed": seed,
                    "horizon": h,
                    "record_steps": list(self.record_steps),
                    "starts": self.starts,
                    "methods": methods,
                },
            )
            for name, seed in self.scenarios
            for h in self.horizons
        ]


def _controller(method: str, horizon: int, starts: int):
    from trajopt.controllers import make_controller

    if method == "greedy":
        return make_controller("greedy"), 1
    if method == "mpc H=1":
        return make_controller("mpc", 1), 1
    if method == "mpc":
        return make_controller("mpc", horizon), horizon
    if method == "mpc SCP":
        return make_controller("mpc", horizon, scp_iterations=SCP_ITERATIONS), horizon
    if method == "ipopt":
        return make_controller("ipopt", horizon), horizon
    if method.startswith("ipopt starts="):
        return make_controller("ipopt", horizon, starts=starts), horizon
    raise ValueError(f"unknown plan method {method!r}")


def _plan(method: str, scenario, horizon: int, starts: int, P, R) -> dict[str, Any]:
    """Inputs ``v, omega (H, n, 3)`` of one method's plan from state ``(P, R)``, its status
    (``"optimal"`` unless some solve was not) and its wall time."""
    from trajopt.simulate import State, plant_step

    n, H = scenario.n, horizon
    if method == "hold still":
        return {"v": np.zeros((H, n, 3)), "omega": np.zeros((H, n, 3)), "status": "optimal",
                "seconds": 0.0, "scp_iterations": None}  # fmt: skip
    ctrl, stages = _controller(method, horizon, starts)
    ctrl.reset(scenario)
    t0 = time.perf_counter()
    if stages == 1:  # a one-step law: its plan is its own H-step closed loop
        vs, ws, statuses = [], [], []
        p, r = P, R
        for k in range(H):
            v, w, info = ctrl.step(State(k, p.copy(), r.copy()))
            vs.append(v)
            ws.append(w)
            statuses.append(str(info.get("status")))
            p, r = plant_step(p, r, v, w, scenario.step)
        seconds = time.perf_counter() - t0
        bad = [s for s in statuses if s not in USABLE_STATUSES]  # the worst word first
        bad = bad or [s for s in statuses if s != "optimal"]
        return {"v": np.array(vs), "omega": np.array(ws), "status": bad[0] if bad else "optimal",
                "seconds": seconds, "scp_iterations": None}  # fmt: skip
    _, _, info = ctrl.step(State(0, P.copy(), R.copy()))
    seconds = time.perf_counter() - t0
    plan = ctrl.plan
    if plan is None:  # ConvexMPC's fallback at a first step: zero input
        v, w = np.zeros((H, n, 3)), np.zeros((H, n, 3))
    else:
        v = np.clip(plan.v, -scenario.v_max, scenario.v_max)
        w = np.clip(plan.omega, -scenario.omega_max, scenario.omega_max)
    return {"v": v, "omega": w, "status": str(info.get("status")), "seconds": seconds,
            "scp_iterations": info.get("scp_iterations")}  # fmt: skip


def plan_task(
    scenario: str,
    seed: int,
    horizon: int,
    record_steps: Sequence[int],
    starts: int,
    methods: Sequence[str],
) -> dict[str, Any]:
    """Record the reference loop's states and score every method's plan from each of them
    (module docstring); JSON-ready."""
    from trajopt.controllers import make_controller
    from trajopt.controllers.horizon import HorizonProblem
    from trajopt.formation import bearing_error
    from trajopt.scenario import named
    from trajopt.simulate import simulate

    sc = named(scenario, seed)
    last = max(record_steps)
    ref = simulate(sc, make_controller("ipopt", horizon), steps=last)
    problem = HorizonProblem(sc, horizon)
    states = []
    for k in record_steps:
        if k > ref.n_steps:
            continue
        P, R = ref.positions[k], ref.rotations[k]
        phi = float(bearing_error(P, R, sc.edges, sc.desired_bearings))
        plans = {}
        for m in methods:
            out = _plan(m, sc, horizon, starts, P, R)
            ev = problem.evaluate(P, R, out["v"], out["omega"])
            plans[m] = {
                "objective": ev.objective,
                "bearing": ev.bearing,
                "energy": ev.energy,
                "violation": max(ev.violations.values(), default=0.0),
                "violations": ev.violations,
                "separation_ratio": ev.separation_ratio,
                "status": out["status"],
                "seconds": out["seconds"],
                "scp_iterations": out["scp_iterations"],
            }
        states.append({"step": int(k), "phi": phi, "plans": plans})
    return {"reference": f"ipopt H={horizon}", "states": states, "stop": ref.stop_reason}


# ----------------------------------------------------------------------------- presenting
#: ``(scenario label, H, step, phi, {method: plan dict})`` of one recorded state.
State_ = tuple[str, int, int, float, dict[str, dict[str, Any]]]

PLAN_QUALITY_COLUMNS = (
    "H",
    "method",
    "states",
    "failed solves",
    "feasible",
    "best found",
    "median excess [%]",
    "worst excess [%]",
    "median vs hold still",
    "median plan [ms]",
)
STATE_COLUMNS = (
    "scenario",
    "H",
    "step",
    "phi",
    "method",
    "objective",
    "bearing",
    "energy",
    "excess [%]",
    "max violation",
    "status",
    "plan [ms]",
    "SCP iterations",
)


def _failed(p: dict[str, Any]) -> bool:
    return p["status"] not in USABLE_STATUSES


def _feasible(p: dict[str, Any]) -> bool:
    """A usable plan within :data:`FEASIBILITY_TOL` of every row of (H)."""
    return not _failed(p) and p["violation"] <= FEASIBILITY_TOL


def _best(plans: dict[str, dict[str, Any]]) -> float | None:
    ok = [p["objective"] for p in plans.values() if _feasible(p)]
    return min(ok) if ok else None


def _excess(p: dict[str, Any], best: float | None) -> float | None:
    if best is None or not _feasible(p):
        return None
    return 100.0 * (p["objective"] / best - 1.0) if best > 0 else 0.0


def _rows(states: Sequence[State_], methods: Sequence[str], horizons) -> list[list[Any]]:
    rows = []
    for h in horizons:
        at = [s for s in states if s[1] == h]
        for m in methods:
            ps = [(s[4][m], _best(s[4]), s[4]["hold still"]) for s in at if m in s[4]]
            if not ps:
                continue
            exc = [_excess(p, b) for p, b, _ in ps]
            feas = [p for p, _, _ in ps if _feasible(p)]
            failed = sum(_failed(p) for p, _, _ in ps)
            found = [e for e in exc if e is not None and e <= 100 * BEST_RTOL]
            rows.append(
                [
                    h,
                    m,
                    len(ps),
                    failed,
                    f"{len(feas)}/{len(ps)}",
                    f"{len(found)}/{len(ps)}",
                    median(exc),
                    fmax(exc),
                    median(p["objective"] / z["objective"] for p, _, z in ps if z["objective"] > 0),
                    median(1e3 * p["seconds"] for p, _, _ in ps),
                ]
            )
    return rows


def _state_rows(states: Sequence[State_], methods: Sequence[str]) -> list[list[Any]]:
    rows = []
    for label, h, k, phi, plans in states:
        best = _best(plans)
        for m in methods:
            if m not in plans:
                continue
            p = plans[m]
            rows.append(
                [
                    label,
                    h,
                    k,
                    phi,
                    m,
                    p["objective"],
                    p["bearing"],
                    p["energy"],
                    _excess(p, best),
                    p["violation"],
                    p["status"],
                    1e3 * p["seconds"],
                    p.get("scp_iterations"),
                ]  # fmt: skip
            )
    return rows


def plan_quality_findings(
    states: Sequence[State_], methods: Sequence[str], settings: PlanQualitySettings
) -> list[str]:
    """Which method found the best plan how often, and how far ConvexMPC's and the greedy law's
    plans were from it on the true objective."""
    if not settings.runs_reference:
        return ["Not run: the states are recorded along IpoptMPC's closed loop, and the "
                "configuration does not list ipopt."]  # fmt: skip
    if not states:
        return ["No state was recorded, so no plan was scored."]
    n = len(states)
    counts = []
    for m in methods:
        if m == "hold still":
            continue
        k = sum(
            1
            for s in states
            if m in s[4]
            and (e := _excess(s[4][m], _best(s[4]))) is not None
            and e <= 100 * BEST_RTOL
        )
        counts.append(f"{m} {k}")
    out = [f"Of {n} recorded states, the best plan on the true objective came from: "
           + ", ".join(counts) + "."]  # fmt: skip
    parts = []
    for m in ("mpc", "mpc SCP", "greedy"):
        if m not in methods:
            continue
        exc = [_excess(s[4][m], _best(s[4])) for s in states if m in s[4]]
        med, worst = median(exc), fmax(exc)
        if med is not None and worst is not None:
            parts.append(f"{m} {med:.3g}% (worst {worst:.3g}%)")
    if parts:
        out.append("Median excess over the best plan: " + ", ".join(parts) + ".")
    if "mpc SCP" not in methods:
        out.append(
            "ConvexMPC to SCP convergence was not scored: this code's ConvexMPC has no "
            "scp_iterations option."
        )
    return out[:3]


def draw_plan_quality(states: Sequence[State_], methods: Sequence[str], horizons) -> Any:
    """Excess over the best plan, per horizon (panel) and method (column), log scale; plans
    that found the best are drawn at the floor."""
    floor = 1e-4  # percent

    def draw(fig) -> None:
        axes = np.atleast_1d(fig.subplots(1, len(horizons), sharey=True))
        rng = np.random.default_rng(0)  # jitter only
        shown = [m for m in methods if m != "hold still"]
        for ax, h in zip(axes, horizons, strict=True):
            for k, m in enumerate(shown):
                ys = []
                for s in states:
                    if s[1] == h and m in s[4]:
                        e = _excess(s[4][m], _best(s[4]))
                        if e is not None:
                            ys.append(max(e, floor))
                if ys:
                    xs = k + 0.15 * rng.uniform(-1, 1, len(ys))
                    ax.scatter(xs, ys, s=9, color=color_of(m), alpha=0.7, lw=0)
                    ax.plot([k - 0.3, k + 0.3], [np.median(ys)] * 2, color="k", lw=1)
            ax.set_yscale("log")
            ax.set_xticks(range(len(shown)))
            ax.set_xticklabels(shown, rotation=40, ha="right", fontsize=7)
            ax.set_title(f"H = {h}", fontsize=9)
            ax.tick_params(axis="y", labelsize=7)
            ax.grid(alpha=0.3, axis="y")
        axes[0].set_ylabel("objective over the best plan - 1 [%]", fontsize=8)
        fig.subplots_adjust(left=0.1, right=0.98, top=0.9, bottom=0.3, wspace=0.08)

    return draw


def plan_quality(cfg: Any, out_dir: str | Path | None = None, **overrides: Any) -> StudyResult:
    """Every method's plan from the same recorded states, scored on the true (H) objective
    (module docstring).

    Parameters
    ----------
    cfg : a :class:`~trajopt.studies.config.StudySettings`
    out_dir : keep the task files in ``out_dir/studies/plan-quality`` (resumable)
    **overrides : fields of :class:`PlanQualitySettings`

    Returns
    -------
    StudyResult
        table ``plan_quality`` (shown), ``plan_quality_states`` (CSV only); one figure.
    """
    settings = PlanQualitySettings.make(cfg, **overrides)
    methods = settings.methods()
    tasks = settings.tasks()
    skipped: list[str] = []
    t0 = time.perf_counter()
    with study_dir(cfg, out_dir, "plan-quality") as (out, where):
        results = run_tasks(plan_task, tasks, out, skipped, jobs=jobs_of(cfg), label="plans")
    wall = time.perf_counter() - t0
    states: list[State_] = []
    for task, res in zip(tasks, results, strict=True):
        p = task.params
        label = f"{p['scenario']} s{p['seed']}"
        for s in res["states"]:
            states.append((label, int(p["horizon"]), s["step"], s["phi"], s["plans"]))
    rows = _rows(states, methods, settings.horizons)
    scen = ", ".join(f"{n}({s})" for n, s in settings.scenarios)
    tables = [
        table(
            "plan_quality",
            "Plan quality on the true objective of (H), per horizon and method",
            PLAN_QUALITY_COLUMNS,
            rows,
            caption="Every plan scored by exact rollout on (H). Feasible: every violation at "
            f"most {FEASIBILITY_TOL:g}. Excess: objective over the best feasible plan found at "
            "that state, minus 1 (feasible plans only); best found: excess at most "
            f"{100 * BEST_RTOL:g}%. vs hold still: objective over the zero plan's.",
            note="One row per state and method: plan_quality_states.csv.",
        )
    ]
    raw = [
        table(
            "plan_quality_states",
            "Plan quality, one row per recorded state and method",
            STATE_COLUMNS,
            _state_rows(states, methods),
        )
    ]
    figures = []
    if states:
        figures.append(
            FigureSpec(
                "plan_quality_1",
                draw_plan_quality(states, methods, settings.horizons),
                "Objective of each method's plan over the best plan found at the same state, "
                "minus 1, in percent (log scale; plans that found the best at the floor, 1e-4%); "
                "bar: the median. One panel per horizon.",
                size=(6.5, 3.2),
            )
        )
    text = [
        f"Design: reference closed loops of IpoptMPC (one start) at each H in "
        f"{{{', '.join(map(str, settings.horizons))}}} on {scen}; states recorded at steps "
        f"{', '.join(map(str, settings.record_steps))}. From each state every method plans as a "
        "fresh controller (zero initial guess or nominal); the one-step laws (greedy, mpc H=1) "
        "are scored by the H inputs of their own closed loop from the state. IPOPT with several "
        f"starts: {settings.starts} initial guesses (the zero one and random inputs in the box).",
        "The reference loop is IPOPT's, so its states are ones IPOPT's own closed loop visits. "
        "Each method plans from them cold, so none has the warm start of its own loop: in "
        "closed loop ConvexMPC linearises about its shifted previous plan, here about holding "
        "still, and IPOPT starts from the shifted plan and its multipliers, here from zero.",
        f"{len(tasks) - len(skipped)} tasks computed now, {len(skipped)} found done; "
        f"{wall:.0f} s. " + (where if "temporary" in where else f"Task files: {out}/tasks/*.json."),
    ]
    summary = {
        "states": len(states),
        "tasks": len(tasks),
        "computed": len(tasks) - len(skipped),
        "skipped": len(skipped),
        "failed_runs": 0,
        "seconds": wall,
        "per_horizon_method": {
            f"{r[1]} H={r[0]}": dict(zip(PLAN_QUALITY_COLUMNS[2:], r[2:], strict=True))
            for r in rows
        },
    }
    config = {
        "scenarios (name, seed)": scen,
        "horizons": ", ".join(map(str, settings.horizons)),
        "recorded steps": ", ".join(map(str, settings.record_steps)),
        "methods": ", ".join(methods),
        "IPOPT starts": settings.starts,
        "parallel jobs": jobs_of(cfg),
    }
    return StudyResult(
        name="plan-quality",
        title="Plan quality",
        findings=plan_quality_findings(states, methods, settings),
        text=text,
        config=config,
        tables=tables,
        figures=figures,
        csv_only=raw,
        summary=summary,
    )
