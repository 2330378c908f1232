"""The trap search's tables, figure and findings, from its archive alone (any code's):
:func:`present_trap_search` (the search itself: :mod:`trajopt.studies.traps`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from trajopt.runs import RunRecord
from trajopt.studies.common import color_of, median, table
from trajopt.studies.outcomes import SUCCESS_TOL, TRAP_OUTCOMES, outcome, succeeded, trap_outcome
from trajopt.studies.result import FigureSpec, StudyResult
from trajopt.studies.stored import Archive

__all__ = ["TRAP_SUMMARY_COLUMNS", "TRAP_TABLE_COLUMNS", "present_trap_search"]

TRAP_SUMMARY_COLUMNS = (
    "source",
    "candidates",
    "IPOPT converged",
    "ConvexMPC converged",
    "IPOPT fails, ConvexMPC ok",
    "ConvexMPC fails, IPOPT ok",
    "still slow",
    "traps",
    "median IPOPT steps",
    "median ConvexMPC steps",
)
TRAP_TABLE_COLUMNS = (
    "candidate",
    "family",
    "fails",
    "outcome",
    "final error",
    "after steps",
    "succeeds",
    "its steps to 1e-6",
)
RUN_COLUMNS = (
    "candidate",
    "family",
    "phase",
    "method",
    "budget",
    "outcome",
    "steps run",
    "steps to 1e-6",
    "final error",
    "initial error",
)


def _split(role: str) -> tuple[str, str, bool]:
    parts = role.split("|")
    return parts[0], parts[1], len(parts) > 2


def _count(recs: Sequence[RunRecord | None]) -> str:
    ran = [r for r in recs if r is not None]
    return f"{sum(bool(succeeded(r)) for r in ran)}/{len(ran)}"


def present_trap_search(archive: Archive) -> StudyResult:
    """The trap search's result (:mod:`trajopt.studies.traps`) from its archive."""
    st = archive.settings
    ex = archive.extra
    ipopt, mpc = st["methods"]
    cands: dict[str, dict[str, Any]] = ex.get("candidates", {})
    traps: list[dict[str, Any]] = ex.get("traps", [])
    runs: dict[tuple[str, str], RunRecord] = {}
    confirm: dict[tuple[str, str], RunRecord] = {}
    for role, r in archive.runs:
        nm, lab, conf = _split(role)
        (confirm if conf else runs)[(nm, lab)] = r
    # judged again from the stored long runs, so an archive of older code follows today's rule
    judged = []
    for t in traps:
        long = confirm.get((t["candidate"], t["fails"]))
        if long is not None:
            if trap_outcome(long) not in TRAP_OUTCOMES:
                continue
            t = {**t, "outcome": trap_outcome(long)}
        judged.append(t)
    traps = judged
    sources = list(dict.fromkeys(c["family"] if c["phase"] == "structured" else c["phase"]
                                 for c in cands.values()))  # fmt: skip

    def source_of(c: dict[str, Any]) -> str:
        return c["family"] if c["phase"] == "structured" else c["phase"]

    rows = []
    for src in sources:
        names = [nm for nm, c in cands.items() if source_of(c) == src]
        ri = [runs.get((nm, ipopt)) for nm in names]
        rm = [runs.get((nm, mpc)) for nm in names]
        i_only = sum(
            succeeded(a) is False and succeeded(b) is True for a, b in zip(ri, rm, strict=True)
        )
        m_only = sum(
            succeeded(b) is False and succeeded(a) is True for a, b in zip(ri, rm, strict=True)
        )
        rows.append([
            src, len(names), _count(ri), _count(rm), i_only, m_only,
            sum(r.ok and trap_outcome(r) == "slow"
                for (nm, _), r in confirm.items() if nm in names),
            sum(t["candidate"] in names for t in traps),
            median(r.steps_to_1e_6 for r in ri if r is not None and succeeded(r)),
            median(r.steps_to_1e_6 for r in rm if r is not None and succeeded(r)),
        ])  # fmt: skip
    trap_rows = [
        [t["candidate"], t["family"], t["fails"], t["outcome"], t["final_error"], t["steps"],
         t["succeeds"], t["other_steps_to_1e_6"]]
        for t in traps
    ]  # fmt: skip
    n_ip = sum(lab == ipopt for (_, lab) in runs) + sum(lab == ipopt for (_, lab) in confirm)
    n_mpc = sum(lab == mpc for (_, lab) in runs) + sum(lab == mpc for (_, lab) in confirm)
    tables = [
        table(
            "trap_search_summary",
            "Trap search: failures of one method where the other converged",
            TRAP_SUMMARY_COLUMNS,
            rows,
            caption=f"{st['n']} agents, H = {st['horizon']}, at most {st['steps']} steps, "
            f"converged: bearing error below {SUCCESS_TOL:g}. Hunts (differential evolution) run "
            "the other method only where the hunted one failed. Such a failure is run again "
            f"with {st['confirm_steps']} steps: still slow (decreasing at the end), or a trap "
            "(stalled, failed solves or a collision) while the other method converged.",
            note="One row per run: trap_search_runs.csv; the traps' scenario files: traps/.",
        )
    ]
    if trap_rows:
        tables.append(table("trap_search_traps", "The traps found", TRAP_TABLE_COLUMNS, trap_rows))
    raw = [
        table(
            "trap_search_runs",
            "Trap search, one row per run",
            RUN_COLUMNS,
            [
                [
                    nm,
                    cands.get(nm, {}).get("family"),
                    cands.get(nm, {}).get("phase"),
                    lab,
                    st["confirm_steps"] if conf else st["steps"],
                    outcome(r),
                    r.steps_run,
                    r.steps_to_1e_6,
                    r.final_error,
                    r.initial_error,
                ]
                for (nm, lab, conf), r in [(_split(role), r) for role, r in archive.runs]
            ],  # fmt: skip
        )
    ]
    figures = []
    if runs:
        figures.append(
            FigureSpec(
                "trap_search_1",
                _draw(runs, cands, ipopt, mpc, ex.get("hunts", {})),
                "Left: final bearing error of IpoptMPC against ConvexMPC on every candidate both "
                "ran (dotted: the success threshold). Right: the hardest candidate (log10 final "
                "error, plus the used fraction of the step cap when converged) after each "
                "generation of each hunt.",
                size=(6.5, 3.0),
            )
        )
    slow = sum(r.ok and trap_outcome(r) == "slow" for r in confirm.values())
    fails_i = [t for t in traps if t["fails"] == ipopt]
    fails_m = [t for t in traps if t["fails"] == mpc]
    findings = [
        f"{n_ip} closed-loop IPOPT and {n_mpc} ConvexMPC runs on {len(cands)} candidates "
        f"({len(sources)} sources: structured families and differential-evolution hunts).",
        f"IPOPT failed where ConvexMPC converged on {len(fails_i)} traps, and ConvexMPC failed "
        f"where IPOPT converged on {len(fails_m)}"
        + (f" (outcomes: {', '.join(sorted({t['outcome'] for t in traps}))})" if traps else "")
        + (
            f"; {slow} more failures were only slow, still decreasing after "
            f"{st['confirm_steps']} steps."
            if slow
            else "."
        ),
    ]
    claim = "the paper's claim that 'globally optimal convergence is guaranteed'"
    if fails_m:
        findings.append(
            f"So {claim} does not hold for the closed-loop convex MPC: {fails_m[0]['candidate']} "
            f"is a start it does not bring to the target ({fails_m[0]['outcome']})."
        )
    else:
        n_fail = sum(lab == mpc and succeeded(r) is False for (_, lab), r in runs.items())
        findings.append(
            f"No trap of ConvexMPC was found ({n_fail} of its runs failed, none confirmed where "
            f"IPOPT converged): consistent with {claim}, which a search cannot prove."
        )
    text = [
        f"Design: targets random_rigid({st['n']}, s) for s = {st['seed']}.."
        f"{int(st['seed']) + int(st['targets']) - 1}; structured families "
        f"{', '.join(st['families'])} ({st['per_family']} candidates each); hunts of "
        f"{', '.join(st['hunts']) or 'none'}, each {st['population']} candidates per generation "
        f"for {int(st['generations']) + 1} generations; methods {ipopt} and {mpc}.",
        f"{ex.get('computed', 0)} runs computed, {ex.get('skipped', 0)} found done, "
        f"{ex.get('invalid', 0)} candidates refused by the scenario checks; "
        f"{float(ex.get('seconds', 0.0)):.0f} s with {ex.get('jobs', '?')} jobs. "
        + str(ex.get("where", "")),
    ]
    failed = sum(not r.ok for _, r in archive.runs)
    summary = {
        "runs": len(archive.runs),
        "computed": int(ex.get("computed", 0)),
        "skipped": int(ex.get("skipped", 0)),
        "failed_runs": failed,
        "ipopt_runs": n_ip,
        "mpc_runs": n_mpc,
        "candidates": len(cands),
        "traps": len(traps),
        "ipopt_traps": len(fails_i),
        "mpc_traps": len(fails_m),
        "quick": archive.quick,
        "date": archive.date,
        "code": archive.code,
    }
    config = {
        "team size n": st["n"],
        "horizon": st["horizon"],
        "step cap (confirmation)": f"{st['steps']} ({st['confirm_steps']})",
        "targets": st["targets"],
        "design": "quick" if archive.quick else "full",
    }
    return StudyResult(
        name="trap-search",
        title="Trap search",
        findings=findings,
        text=text,
        config=config,
        tables=tables,
        figures=figures,
        csv_only=raw,
        summary=summary,
    )


def _phase_color(phase: str) -> str:
    """Structured candidates grey; a hunt in its hunted controller's colour."""
    return color_of(phase.split(" ")[-1]) if phase.startswith("hunt") else "0.45"


def _draw(runs, cands, ipopt, mpc, hunts):
    def draw(fig) -> None:
        from matplotlib.ticker import MaxNLocator, NullFormatter

        ax, bx = fig.subplots(1, 2)
        phases = list(dict.fromkeys(c["phase"] for c in cands.values()))
        for ph in phases:
            pts = [
                (runs[(nm, ipopt)].final_error, runs[(nm, mpc)].final_error)
                for nm, c in cands.items()
                if c["phase"] == ph and (nm, ipopt) in runs and (nm, mpc) in runs
                and runs[(nm, ipopt)].ok and runs[(nm, mpc)].ok
            ]  # fmt: skip
            if pts:
                x, y = np.maximum(np.array(pts, dtype=float).T, 1e-12)
                ax.scatter(x, y, s=10, lw=0, color=_phase_color(ph), label=ph)
        for f in (ax.axvline, ax.axhline):
            f(SUCCESS_TOL, color="k", ls=":", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(f"{ipopt}: final bearing error", fontsize=8)
        ax.set_ylabel(f"{mpc}: final bearing error", fontsize=8)
        ax.legend(fontsize=6.5, frameon=False)
        for h, d in hunts.items():
            hist = d.get("history", [])
            if hist:
                bx.plot(range(len(hist)), hist, marker="o", ms=3, color=_phase_color(f"hunt {h}"),
                        label=f"hunt {h}")  # fmt: skip
        bx.set_xlabel("generation", fontsize=8)
        bx.xaxis.set_major_locator(MaxNLocator(integer=True))
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_minor_formatter(NullFormatter())
        bx.set_ylabel("hardest candidate", fontsize=8)
        if hunts:
            bx.legend(fontsize=6.5, frameon=False)
        for a in (ax, bx):
            a.tick_params(labelsize=7)
            a.grid(alpha=0.3)
        fig.subplots_adjust(left=0.1, right=0.98, top=0.95, bottom=0.16, wspace=0.3)

    return draw
