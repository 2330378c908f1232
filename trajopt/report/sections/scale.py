"""Section "Scale" of ``comparison.pdf``: the centralized and the decentralized convex MPC
against the team size N, from the benchmark's JSON.

Two measurements of :func:`trajopt.bench.run` (the same result the "Performance" section shows:
``out_dir/bench.json`` when measured with this code, else the reduced run of this process):

* time per MPC step against N at the decentralized rows' horizon (H = 10; 4 in the reduced
  benchmark of a quick report) on log-log axes, ConvexMPC's fast step (its ``scaling`` rows at
  that horizon) beside a whole team step of :class:`~trajopt.controllers.DecentralizedMPC`
  (``decentralized.scaling``), each with its least-squares power law fitted here over the
  plotted points;
* closed-loop steps to bearing error 1e-6 of both controllers at the same horizon against N
  (``decentralized.convergence``; a controller that does not reach it within the row's budget is
  drawn at the budget, hollow; one the simulator stopped early, its ``stop_reason`` a collision
  or a nonfinite state, at the step it stopped, as x, and the table says why).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from trajopt.bench import format_seconds
from trajopt.report.config import ReportConfig
from trajopt.report.content import SectionContent
from trajopt.report.sections.performance import load_or_run
from trajopt.studies.result import FigureSpec
from trajopt.tables import Table

__all__ = ["power_fit", "section"]

#: The horizon of the step-time comparison (the decentralized rows' own, where they say).
HORIZON = 10


def power_fit(points: list[tuple[float, float]]) -> dict[str, float] | None:
    """Least squares ``log t = a + b log N`` over ``(N, t)`` points with ``t > 0``; ``None``
    for fewer than two distinct N.

    Examples
    --------
    >>> fit = power_fit([(10, 2.0), (100, 20.0), (1000, 200.0)])
    >>> round(fit["exponent"], 6), round(fit["coefficient"], 6), fit["points"]
    (1.0, 0.2, 3)
    """
    pts = [(float(n), float(t)) for n, t in points if t is not None and t > 0]
    if len({n for n, _ in pts}) < 2:
        return None
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    b, a = np.polyfit(x, y, 1)
    return {"exponent": float(b), "coefficient": float(np.exp(a)), "points": len(pts)}


def _horizon(res: dict[str, Any]) -> int:
    """The horizon of the decentralized rows (:data:`HORIZON` without them)."""
    rows = (res.get("decentralized") or {}).get("scaling") or []
    return int(rows[0]["horizon"]) if rows else HORIZON


def _step_points(res: dict[str, Any], h: int) -> tuple[list, list]:
    def points(rows: list[dict]) -> list:
        return [
            (r["agents"], r["median_s"])
            for r in rows
            if r.get("horizon") == h and r.get("median_s") and not r.get("skipped")
        ]

    return points(res.get("scaling") or []), points(
        (res.get("decentralized") or {}).get("scaling") or []
    )


def _fit_text(fit: dict[str, float] | None) -> str:
    return "-" if fit is None else f"N^{fit['exponent']:.2f} ({fit['points']} sizes)"


def _draw(cen: list, dec: list, fits: dict[str, dict | None], rows: list[dict], h: int):
    """Left: step time against N; right (with convergence rows): steps to 1e-6 against N."""

    def draw(fig) -> None:
        ax = fig.add_subplot(1, 2 if rows else 1, 1)
        for pts, fit, mark, label in (
            (cen, fits["central"], "o", "ConvexMPC (fast), one step"),
            (dec, fits["decentralized"], "s", "DecentralizedMPC, one team step"),
        ):
            if not pts:
                continue
            n = np.array([p[0] for p in pts], dtype=float)
            (line,) = ax.loglog(n, [p[1] for p in pts], mark, label=label)
            if fit is not None:
                x = np.array([n.min(), n.max()])
                ax.loglog(
                    x,
                    fit["coefficient"] * x ** fit["exponent"],
                    "--",
                    color=line.get_color(),
                    lw=0.8,
                    label=f"fit ~ N^{fit['exponent']:.2f}",
                )
        ax.axhline(1.0, color="r", lw=0.6, ls=":", label="1 s")
        ax.set_xlabel("agents N", fontsize=8)
        ax.set_ylabel(f"s per step (median), H = {h}", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6)
        if rows:
            _draw_convergence(fig.add_subplot(1, 2, 2), rows)
        fig.tight_layout()

    return draw


def _draw_convergence(ax, rows: list[dict]) -> None:
    for key, mark, label in (
        ("central", "o", "ConvexMPC"),
        ("decentralized", "s", "DecentralizedMPC"),
    ):
        hit = [(r["agents"], r[f"{key}_steps"]) for r in rows if r.get(f"{key}_steps")]
        out = [r for r in rows if not r.get(f"{key}_steps")]
        miss = [(r["agents"], r["budget"]) for r in out if not _stopped_early(r, key)]
        early = [
            (r["agents"], r.get(f"{key}_steps_run") or 1) for r in out if _stopped_early(r, key)
        ]
        (line,) = ax.loglog([p[0] for p in hit], [p[1] for p in hit], mark, label=label)
        if early:
            ax.loglog(
                [p[0] for p in early],
                [p[1] for p in early],
                "x",
                color=line.get_color(),
                label=f"{label}: stopped early (collision or nonfinite state)",
            )
        if miss:
            ax.loglog(
                [p[0] for p in miss],
                [p[1] for p in miss],
                mark,
                mfc="none",
                color=line.get_color(),
                label=f"{label}: not reached within the budget",
            )
    ax.set_xlabel("agents N", fontsize=8)
    ax.set_ylabel("steps to bearing error 1e-6", fontsize=8)
    ax.tick_params(labelsize=7, which="both")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=6)


def _stopped_early(r: dict, key: str) -> bool:
    """True when the run of ``key`` stopped before its budget without converging (a collision,
    a nonfinite state: the simulator's ``stop_reason``)."""
    return r.get(f"{key}_stop_reason") not in (None, "steps", "converged")


def _steps_cell(r: dict, key: str) -> Any:
    """Steps to 1e-6, or why not: ``> budget (final error)`` when the budget ran out, ``stopped
    at step k: reason (final error)`` when the simulator stopped the run early."""
    s = r.get(f"{key}_steps")
    if s is not None:
        return s
    err = f"{r[f'{key}_final_error']:.1e}"
    if _stopped_early(r, key):
        kind = str(r[f"{key}_stop_reason"]).split(":")[0].replace("_", " ")
        return f"stopped at step {r.get(f'{key}_steps_run', '?')}: {kind} ({err})"
    return f"> {r['budget']} ({err})"


def _convergence_table(rows: list[dict]) -> Table:
    steps = _steps_cell

    return Table(
        "Closed-loop steps to bearing error 1e-6",
        [
            "scenario",
            "agents N",
            "horizon H",
            "ConvexMPC steps",
            "DecentralizedMPC steps",
            "ratio",
            "ConvexMPC s per step",
            "DecentralizedMPC s per team step",
        ],
        [
            [
                r["scenario"],
                r["agents"],
                r["horizon"],
                steps(r, "central"),
                steps(r, "decentralized"),
                r.get("steps_ratio"),
                r.get("central_step_median_s"),
                r.get("decentralized_step_median_s"),
            ]
            for r in rows
        ],
        caption=(
            "Both controllers from the same initial state at the same horizon; a run that does "
            "not reach 1e-6 within the budget shows '> budget (final bearing error)', one the "
            "simulator stopped early 'stopped at step k: reason (final bearing error)' (a "
            "collision or a nonfinite state). The "
            "contract of DecentralizedMPC is at most twice the centralized steps."
        ),
        csv="scale_convergence.csv",
        key="convergence",
    )


def _findings(
    d: dict[str, Any], fits: dict[str, dict | None], rows: list[dict], h: int
) -> list[str]:
    out = []
    fc, fd = fits["central"], fits["decentralized"]
    if fc is not None and fd is not None:
        out.append(
            f"At H = {h} the centralized step time grew like N^{fc['exponent']:.2f} and "
            f"the decentralized team step like N^{fd['exponent']:.2f} (fitted over the "
            "measured sizes)."
        )
    if d.get("agent_median_s") and d.get("central_fast_median_s"):
        share = ""
        if d.get("agent_share_median_s"):
            share = (
                f"; inside the controller's batched calls an agent's amortised share was "
                f"{format_seconds(d['agent_share_median_s'])} (a call's time over the "
                f"{format_seconds(d.get('agent_share_batch'), '')} problems it solved together)"
            )
        out.append(
            f"One agent's program solved alone took {format_seconds(d['agent_median_s'])} "
            f"(median) against {format_seconds(d['central_fast_median_s'])} for the centralized "
            f"step at 7 agents{share}."
        )
    ratios = [r["steps_ratio"] for r in rows if r.get("steps_ratio")]
    if ratios:
        span = f"{min(ratios):.2f}" + (f"-{max(ratios):.2f}" if len(ratios) > 1 else "")
        out.append(
            f"To bearing error 1e-6 the decentralized controller took {span}× the centralized "
            "steps where both reached it."
        )
    return out


def section(cfg: ReportConfig, out_dir: Path) -> SectionContent:
    """The scale section: step time and steps to 1e-6 against N, centralized and decentralized."""
    res, source = load_or_run(cfg, out_dir)
    d = res.get("decentralized") or {}
    h = _horizon(res)
    cen, dec = _step_points(res, h)
    fits = {"central": power_fit(cen), "decentralized": power_fit(dec)}
    rows = d.get("convergence") or []
    c = SectionContent(template="scale", findings=_findings(d, fits, rows, h))
    load = (res.get("machine_before") or {}).get("loadavg") or []
    c.data = {
        "source": source,
        "load": ", ".join(f"{x:.2f}" for x in load) or "-",
        "horizon": h,
        "measured": bool(d),
        "central_fit": _fit_text(fits["central"]),
        "decentralized_fit": _fit_text(fits["decentralized"]),
        "agent": format_seconds(d.get("agent_median_s")),
        "agent_share": format_seconds(d.get("agent_share_median_s")),
        "agent_batch": format_seconds(d.get("agent_share_batch"), ""),
        "central_step": format_seconds(d.get("central_fast_median_s")),
        "sweeps": str((d.get("options") or {}).get("sweeps", "default")),
    }
    summary: dict[str, Any] = {"source": source, "level": res.get("level"), "fits": fits}
    if cen or dec:
        c.add_figure(
            FigureSpec(
                "scale_steps",
                _draw(cen, dec, fits, rows, h),
                f"Left: median wall time per step against N at H = {h} on log axes, each "
                "with its least-squares power law; the centralized step solves the whole team's "
                "program, the decentralized one every agent's programs over its coordination "
                "rounds, in one process."
                + (
                    " Right: closed-loop steps to bearing error 1e-6 (hollow: not reached "
                    "within the budget, drawn at the budget; x: stopped early by the simulator, "
                    "drawn at the step it stopped)."
                    if rows
                    else ""
                ),
                size=(6.5, 2.8) if rows else (5.0, 2.8),
            )
        )
    if rows:
        c.add_table(_convergence_table(rows))
    summary["central_steps"] = cen
    summary["decentralized_steps"] = dec
    keys = ("agents", "horizon", "central_steps", "decentralized_steps",
            "central_stop_reason", "decentralized_stop_reason")  # fmt: skip
    summary["convergence"] = [{k: r.get(k) for k in keys} for r in rows]
    c.summary = summary
    return c
