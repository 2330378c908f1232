"""Section "Formation control (paper Figs. 1-4)": every controller on ``paper()`` and
``paper_rigid()`` in closed loop, and the controller table that notebook 04 uses too.

:func:`run_controllers` runs the report's controllers on a scenario (a controller that is missing
or raises is kept with its reason, never dropped); :func:`controller_table` tabulates runs or
plain trajectories (final error, steps to 1e-6, energy and total cost of eq. (17), shape
residual, median solve time, failed steps).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trajopt.report.config import ReportConfig
from trajopt.report.content import SectionContent
from trajopt.report.sections.rigidity import quiet_scenarios
from trajopt.runs import HORIZON_CONTROLLERS
from trajopt.studies.result import FigureSpec
from trajopt.tables import Table

__all__ = ["CONTROLLER_COLUMNS", "Run", "controller_table", "run_controllers", "section"]

#: Columns of :func:`controller_table`.
CONTROLLER_COLUMNS = [
    "controller",
    "status",
    "final bearing error",
    "steps to 1e-6",
    "steps run",
    "energy (eq. 17)",
    "total cost (eq. 17)",
    "shape residual",
    "median solve (ms)",
    "failed steps",
    "stop reason",
]
#: Bearing error a run must reach to count as converged in this section's finding.
CONVERGED_TOL = 1e-6


@dataclass
class Run:
    """One controller on one scenario: the trajectory, or why there is none."""

    name: str
    label: str
    horizon: int | None
    trajectory: Any = None
    reason: str = ""
    build_time: float = 0.0

    @property
    def ok(self) -> bool:
        return self.trajectory is not None


def run_controllers(scenario: Any, cfg: ReportConfig) -> list[Run]:
    """Run every controller of ``cfg`` on ``scenario``; a missing or failing one is kept with
    its reason (never dropped silently). With both ``greedy`` and ``mpc``, ``mpc (H=1)`` runs
    beside the paper's law: our coupled one-step model, a different law at the same horizon."""
    from trajopt.controllers import make_controller
    from trajopt.simulate import simulate

    runs: list[Run] = []
    todo = [
        (name, cfg.horizon if name in HORIZON_CONTROLLERS else None) for name in cfg.controllers
    ]
    if "greedy" in cfg.controllers and "mpc" in cfg.controllers and cfg.horizon != 1:
        # the paper's law beside our coupled one-step model: two different laws at H = 1
        todo.insert(cfg.controllers.index("greedy") + 1, ("mpc", 1))
    for name, horizon in todo:
        label = f"{name} (H={horizon})" if horizon else name
        run = Run(name, label, horizon)
        t0 = time.perf_counter()
        try:
            ctrl = make_controller(name, horizon)
        except Exception as exc:  # an unknown name, or a constructor that fails
            run.reason = f"not available: {type(exc).__name__}: {exc}"
            runs.append(run)
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                tr = simulate(
                    scenario, ctrl, steps=cfg.steps, stop_tol=cfg.stop_tol, progress=cfg.progress
                )
            tr.meta["label"] = label
            run.trajectory = tr
        except Exception as exc:
            run.reason = f"run failed: {type(exc).__name__}: {exc}"
        run.build_time = time.perf_counter() - t0
        runs.append(run)
    return runs


def controller_table(
    runs: Sequence[Any], scenario: Any, title: str | None = None, csv: str | None = None
) -> Table:
    """The controller comparison (:data:`CONTROLLER_COLUMNS`) of :class:`Run` objects or plain
    trajectories (labelled by ``meta["label"]``, else the controller name) on one scenario.

    Steps to 1e-6 is the first step with bearing error below 1e-6 (None: never); the shape
    residual is the RMS distance of the final to the desired positions after the best
    similarity transform, over the desired formation's RMS radius.
    """
    items = [
        r
        if isinstance(r, Run)
        else Run(r.controller, str(r.meta.get("label", r.controller)), None, trajectory=r)
        for r in runs
    ]
    return Table(
        title or f"Controllers on {scenario.name}",
        CONTROLLER_COLUMNS,
        _controller_rows(items, scenario),
        caption="Steps to 1e-6: first step with bearing error below 1e-6 ('-': never).",
        csv=csv,
        key=(csv or "controllers").removesuffix(".csv"),
    )


def _controller_rows(runs: list[Run], scenario: Any) -> list[list[Any]]:
    from trajopt import plots

    desired = scenario.target_configuration()
    rows = []
    for r in runs:
        if not r.ok:
            rows.append([r.label, r.reason] + [None] * 9)
            continue
        tr = r.trajectory
        fails = tr.failures
        bad = [s for s in tr.status if s != "optimal"]
        status = "ok" if fails == 0 else f"{fails} failed steps ({bad[0] if bad else ''})"
        rows.append(
            [
                r.label,
                status,
                tr.final_error,
                tr.steps_to(CONVERGED_TOL),
                tr.n_steps,
                tr.cost_energy,
                tr.total_cost,
                plots.shape_residual(tr.positions[-1], desired[0]) if desired else None,
                float(np.median(tr.solve_time) * 1e3) if tr.n_steps else None,
                fails,
                tr.stop_reason,
            ]
        )
    return rows


def _call(sc: Any) -> str:
    """The scenario's builder as called: ``paper_rigid()``."""
    return sc.name.replace("-", "_") + "()"


def _tol_text(x: float) -> str:
    return f"{x:.0e}".replace("e-0", "e-").replace("e+0", "e")


def _scenario_findings(sc: Any, runs: list[Run], table: Table) -> list[str]:
    """One sentence per fact: how many converged and the fastest; shape spread if not rigid."""
    rows = [dict(zip(CONTROLLER_COLUMNS, row, strict=True)) for row in table.rows]
    ran = [r for r in rows if r["steps run"] is not None]
    done = [r for r in ran if r["steps to 1e-6"] is not None]
    if not ran:
        return [f"On {_call(sc)}, no controller produced a run."]
    if not done:
        return [
            f"On {_call(sc)}, none of the {len(ran)} controllers reached bearing error "
            f"{_tol_text(CONVERGED_TOL)} within {max(r['steps run'] for r in ran)} steps."
        ]
    best = min(done, key=lambda r: r["steps to 1e-6"])
    out = [
        f"On {_call(sc)}, {len(done)} of {len(ran)} controllers reached bearing error "
        f"{_tol_text(CONVERGED_TOL)}, the fastest ({best['controller']}) in "
        f"{best['steps to 1e-6']} steps."
    ]
    res = [r["shape residual"] for r in done if r["shape residual"] is not None]
    if not sc.rigidity().rigid and len(res) > 1:
        out.append(
            f"Their final shapes on {_call(sc)} differ from the desired one by residuals "
            f"{min(res):.2f} to {max(res):.2f}, as expected of a target that is not unique."
        )
    return out


def _figures(c: SectionContent, sc: Any, ok: list[Run], slug: str, first: bool) -> None:
    from trajopt import plots

    c.add_figure(
        FigureSpec(
            f"desired_{slug}",
            lambda fig: plots.figure_formation(
                sc.target_configuration(), None, sc.edges, fig=fig, note=False
            ),
            f"(paper Fig. 1{'' if first else ', with the extra edges'}) Desired formation of "
            f"{_call(sc)}: agents 1..{sc.n}, arrows from the measuring agent to the measured "
            "one, body triads (x red, y green, z blue).",
            size=(4.6, 3.8),
        )
    )
    if not ok:
        return
    r = ok[0]
    tr = r.trajectory
    c.add_figure(
        FigureSpec(
            f"final_{slug}",
            lambda fig: plots.figure_formation(
                sc.target_configuration(),
                (tr.positions[-1], tr.rotations[-1]),
                sc.edges,
                fig=fig,
                note=False,
            ),
            f"(paper Fig. 2) Final formation of {r.label} on {_call(sc)} after {tr.n_steps} "
            "steps (blue) and the desired one (red). Left: as simulated. Right: mapped onto "
            "the desired formation by the best similarity transform (translation, scale, "
            "global rotation), which leaves body-frame bearings unchanged.",
            size=(6.6, 3.4),
        )
    )
    trs = [x.trajectory for x in ok]
    c.add_figure(
        FigureSpec(
            f"error_{slug}",
            lambda fig: plots.figure_timeseries(trs, "error", fig=fig),
            f"Bearing error φ(k) of eq. (7) on {_call(sc)}, log scale.",
            size=(6.6, 3.0),
        )
    )
    h = min(8.4, 1.0 + 1.5 * len(trs))
    c.add_figure(
        FigureSpec(
            f"omega_{slug}",
            lambda fig: plots.figure_timeseries(trs, "omega", fig=fig),
            f"(paper Fig. 3) Angular velocity input |ω_i(k)| per agent on {_call(sc)}, held "
            "over each step.",
            size=(6.6, h),
        )
    )
    c.add_figure(
        FigureSpec(
            f"cost_{slug}",
            lambda fig: plots.figure_timeseries(trs, "cost", fig=fig),
            f"(paper Fig. 4) Cost of eq. (17) per step on {_call(sc)}: bearing part φ(k), "
            "energy part ½⟨W¹v, v⟩ + ½⟨W²ω, ω⟩ summed over agents, and their sum.",
            size=(6.6, h),
        )
    )


def _csvs(c: SectionContent, sc: Any, ok: list[Run], slug: str) -> None:
    agents = [f"omega_norm_agent{i + 1}" for i in range(sc.n)]

    def ts_row(r: Run, k: int) -> list[Any]:
        tr = r.trajectory
        live = k < tr.n_steps  # inputs of step k (none after the last state)
        wn = np.linalg.norm(tr.omega[k], axis=-1) if live else [None] * sc.n
        return [
            r.label,
            k,
            k * sc.step,
            tr.bearing_error[k],
            tr.energy[k] if live else None,
            float(np.max(wn)) if live else None,
            float(np.linalg.norm(tr.v[k], axis=-1).max()) if live else None,
            *(float(x) if live else None for x in wn),
        ]

    cols = ["controller", "k", "t", "bearing_error", "energy", "max_omega_norm", "max_v_norm"]
    c.csv_only.append(
        Table(
            f"Time series on {sc.name}",
            cols + agents,
            [ts_row(r, k) for r in ok for k in range(r.trajectory.n_steps + 1)],
            csv=f"timeseries_{slug}.csv",
            key=f"timeseries_{slug}",
        )
    )
    c.csv_only.append(
        Table(
            f"Final formations on {sc.name}",
            ["controller", "agent", "x", "y", "z", *(f"R{a}{b}" for a in "123" for b in "123")],
            [
                [
                    r.label,
                    i + 1,
                    *r.trajectory.positions[-1][i],
                    *r.trajectory.rotations[-1][i].ravel(),
                ]
                for r in ok
                for i in range(sc.n)
            ],
            csv=f"final_formation_{slug}.csv",
            key=f"final_formation_{slug}",
        )
    )


def section(cfg: ReportConfig, out_dir: Path) -> SectionContent:
    """Paper Figs. 1-4 on ``paper()`` and ``paper_rigid()`` for every controller of ``cfg``."""
    sp, sr = quiet_scenarios(cfg)
    c = SectionContent(template="formation")
    scenarios: list[dict[str, Any]] = []
    out: dict[str, Any] = {}
    findings: dict[str, list[str]] = {}
    for k, sc in enumerate((sr, sp)):  # the rigid one first: its result is the clear one
        runs = run_controllers(sc, cfg)
        ok = [r for r in runs if r.ok]
        slug = sc.name.replace("-", "_")
        table = controller_table(
            runs, sc, f"Controllers on {_call(sc)}, {cfg.steps} steps", f"controllers_{slug}.csv"
        )
        if ok:
            table.note = (
                f"Per-step series of every run: timeseries_{slug}.csv; final formations: "
                f"final_formation_{slug}.csv (beside this PDF)."
            )
        c.add_table(table)
        before = len(c.figures)
        _figures(c, sc, ok, slug, first=k == 1)
        _csvs(c, sc, ok, slug)
        findings[sc.name] = _scenario_findings(sc, runs, table)
        scenarios.append(
            {
                "name": sc.name,
                "call": _call(sc),
                "slug": slug,
                "rigid": bool(sc.rigidity().rigid),
                "m": sc.m,
                "setup": f"n = {sc.n}, m = {sc.m}, ε = {sc.step:g} s, W¹ = {sc.W1[0, 0]:g} I, "
                f"W² = {sc.W2[0, 0]:g} I, |v_k| ≤ {sc.v_max:g}, |ω_k| ≤ {sc.omega_max:g} per "
                f"component, seed {sc.seed}.",
                "table": table.key,
                "figures": [f.key for f in c.figures[before:]],
            }
        )
        out[sc.name] = {
            "ran": [r.label for r in ok],
            "not_available": {r.label: r.reason for r in runs if not r.ok},
            "rows": [dict(zip(CONTROLLER_COLUMNS, row, strict=True)) for row in table.rows],
        }
    ran = list(dict.fromkeys(lbl for v in out.values() for lbl in v["ran"]))
    missing = {k: v for s in out.values() for k, v in s["not_available"].items()}
    c.findings = findings[sr.name] + findings[sp.name]
    if missing:
        c.findings.append(f"Not available: {', '.join(missing)} (reasons in the tables).")
    stop = (
        ""
        if cfg.stop_tol is None
        else f", stopped once the bearing error is below {cfg.stop_tol:g}"
    )
    c.data = {
        "scenarios": scenarios[::-1],  # in the paper's order: its own graph first
        "horizon": cfg.horizon,
        "steps": cfg.steps,
        "stop": stop,
        "title_page_facts": [
            ["controllers run", ", ".join(ran) or "none"],
            [
                "controllers not available",
                "; ".join(f"{k}: {v.removeprefix('not available: ')}" for k, v in missing.items())
                or "none",
            ],
        ],
    }
    c.summary = {"scenarios": out, "controllers_run": ran, "controllers_not_available": missing}
    return c
