"""Section "Performance" of ``comparison.pdf``: the benchmark of :mod:`trajopt.bench`, presented.

The numbers come from ``out_dir/bench.json`` when it was measured with this code (same
:func:`trajopt.provenance.code_fingerprint`: ``trajopt bench --json reports/bench.json``, ``make
bench``); otherwise a reduced benchmark runs here (level ``"report"`` for a quick report,
``"quick"`` for a full one; the MPC step comparison only when ``mpc`` is among the report's
controllers, its IPOPT part only when ``ipopt`` is).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from trajopt import bench
from trajopt.bench import TARGETS, format_seconds, nh_exponents_text, not_optimal_text
from trajopt.provenance import code_fingerprint
from trajopt.report.config import ReportConfig
from trajopt.report.content import SectionContent
from trajopt.studies.result import FigureSpec
from trajopt.tables import Table

__all__ = ["load_or_run", "section"]


def load_or_run(cfg: ReportConfig, out_dir: Path) -> tuple[dict[str, Any], str]:
    """The benchmark result to show and a sentence saying where it comes from."""
    path = Path(out_dir) / "bench.json"
    stale = ""
    if path.exists():
        try:
            res = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            stale = f"{path.name} was not readable ({type(exc).__name__}) and is not used. "
        else:
            if res.get("code") == code_fingerprint():
                return res, (
                    f"Numbers from {path.name}, written by 'trajopt bench' (level "
                    f"{res['level']}) on {res['date']} with this code (fingerprint {res['code']})."
                )
            # measured with other library code or solver versions: not this code's speed
            stale = (
                f"{path.name} (written {res.get('date', '?')}) was measured with other trajopt "
                "code or solver versions and is not used. "
            )
    level = "report" if cfg.quick else "quick"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = bench.run(level, mpc="mpc" in cfg.controllers, ipopt="ipopt" in cfg.controllers)
    return res, stale + (
        f"Numbers measured while this report was built (benchmark level '{level}'; 'trajopt "
        "bench --json <out>/bench.json' runs the full one, which this page then uses)."
    )


def _mpc_table(m: dict[str, Any]) -> Table:
    def spread(key: str) -> list[float | None]:
        t = m.get(key) or []
        return [min(t), max(t)] if t else [None, None]

    rows = [
        [
            "fast (Clarabel, fixed pattern)",
            m["fast_median_s"],
            *spread("fast_times_s"),
            1.0,
            TARGETS["fast_median_s"],
        ],
        [
            "cvxpy reference (DPP)",
            m["cvxpy_median_s"],
            *spread("cvxpy_times_s"),
            m["speedup_vs_cvxpy"],
            None,
        ],
        ["IpoptMPC", m["ipopt_median_s"], *spread("ipopt_times_s"), m["speedup_vs_ipopt"], None],
    ]
    return Table(
        f"MPC step, {m['agents']} agents, H = {m['horizon']}, {m['states']} states",
        ["controller", "median s per step", "min s", "max s", "median / fast", "target s"],
        rows,
        caption=(
            f"Largest relative objective difference fast/cvxpy "
            f"{format_seconds(m['objective_rel_diff'], '')}, largest first-input difference "
            f"{format_seconds(m['first_input_diff_max'], '')} (within the solvers' tolerance; "
            "tests/test_fast.py). Timed steps whose solve did not end 'optimal': "
            f"{not_optimal_text(m)}."
        ),
        csv="performance_mpc_step.csv",
        key="mpc_step",
    )


def _scaling_table(rows_s: list[dict], fit: dict | None, work: dict | None, res: dict) -> Table:
    return Table(
        "Scaling of the fast MPC step (random rigid sparse graphs, about 6 measured bearings "
        "per agent)",
        [
            "agents N",
            "horizon H",
            "N H",
            "median s per step",
            "peak memory MB",
            "factorisation multiply-adds",
            "note",
        ],
        [
            [
                r["agents"],
                r["horizon"],
                r["agents"] * r["horizon"],
                r.get("median_s"),
                r.get("peak_memory_mb"),
                r.get("factor_multiply_adds"),
                r["reason"] if r.get("skipped") else ", ".join(sorted(set(r["statuses"]))),
            ]
            for r in rows_s
        ],
        caption=(
            "Peak memory: the resident set of the benchmark process during the case. Fitted "
            "exponent of time against N H: "
            + ("-" if fit is None else f"{fit['exponent']:.2f} ({fit['points']} cases)")
            + f", target ≤ {TARGETS['scaling_exponent']}; of the factorisation work (one LDLᵀ "
            "of the case's KKT pattern under QDLDL's AMD ordering): "
            + ("-" if work is None else f"{work['exponent']:.2f} ({work['points']} cases)")
            + nh_exponents_text(res.get("scaling_work_fit_nh"))
            + "."
        ),
        csv="performance_scaling.csv",
        key="scaling",
    )


def _draw_scaling(rows_s: list[dict], fit: dict | None):
    def draw(fig) -> None:
        ax = fig.add_subplot(1, 1, 1)
        marks = {5: "o", 10: "s", 20: "^"}
        for h in sorted({r["horizon"] for r in rows_s}):
            run_ = [r for r in rows_s if r["horizon"] == h and r.get("median_s")]
            skip = [r for r in rows_s if r["horizon"] == h and r.get("skipped")]
            mk = marks.get(h, "D")
            if run_:
                ax.loglog(
                    [r["agents"] * h for r in run_],
                    [r["median_s"] for r in run_],
                    mk,
                    label=f"H = {h}",
                )
            if skip:
                ax.loglog(
                    [r["agents"] * h for r in skip],
                    [r["predicted_s"] for r in skip],
                    mk,
                    mfc="none",
                    color="0.5",
                    label=f"H = {h}, not run (predicted)",
                )
        if fit is not None:
            nh = [r["agents"] * r["horizon"] for r in rows_s]
            x = np.array([min(nh), max(nh)], dtype=float)
            ax.loglog(
                x,
                np.exp(fit["log_intercept"]) * x ** fit["exponent"],
                "k--",
                lw=0.8,
                label=f"fit: time ~ (N H)^{fit['exponent']:.2f}",
            )
        ax.axhline(TARGETS["n1000_h10_s"], color="r", lw=0.6, ls=":", label="1 s")
        ax.set_xlabel("N H (agents × horizon)")
        ax.set_ylabel("median wall time per MPC step (s)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()

    return draw


def _findings(m: dict | None, fit: dict | None) -> list[str]:
    out = []
    if m is not None:
        out.append(
            f"The fast ConvexMPC backend took {format_seconds(m['fast_median_s'])} per step "
            f"(median, {m['agents']} agents, H = {m['horizon']}; target "
            f"{format_seconds(TARGETS['fast_median_s'])})."
        )
        ratios = [f"{m['speedup_vs_cvxpy']:.1f}× the speed of the cvxpy reference"]
        if m.get("speedup_vs_ipopt"):
            ratios.append(f"{m['speedup_vs_ipopt']:.1f}× that of IpoptMPC")
        out.append(f"That is {' and '.join(ratios)} on the same states.")
    if fit is not None:
        out.append(
            f"Over {fit['points']} sizes the step time grew like (N H)^{fit['exponent']:.2f} "
            f"(target exponent ≤ {TARGETS['scaling_exponent']})."
        )
    return out


def section(cfg: ReportConfig, out_dir: Path) -> SectionContent:
    """The performance section: MPC step, batched Lemma 1, scaling."""
    res, source = load_or_run(cfg, out_dir)
    mach = res["machine_before"]
    load = mach.get("loadavg") or []
    m = res.get("mpc_step")
    a = res["attitude_batch"]
    rows_s = res["scaling"]
    fit, work = res.get("scaling_fit"), res.get("scaling_work_fit")
    c = SectionContent(template="performance", findings=_findings(m, fit))
    c.data = {
        "source": source,
        "machine": f"{mach['platform']}, {mach['cpus']} CPUs, BLAS threads "
        f"{mach.get('OPENBLAS_NUM_THREADS') or 'default'}, load average "
        f"{', '.join(f'{x:.2f}' for x in load) or '-'} (1, 5, 15 min) before the run",
        "mpc": None,
        "attitude": (
            f"maximize_alignment(method='eig') ran {a['eig_solves_per_s']:.3g} agent-solves per "
            f"second on {a['batch']} cost matrices (numpy's batched eigh on (N, 4, 4)); "
            f"method='closed_form' (Newton on the characteristic polynomial and an adjugate "
            f"column) {a['closed_form_solves_per_s']:.3g} per second, with largest value "
            f"difference {a['closed_form_max_value_error']:.1e} and largest rotation difference "
            f"{a['closed_form_max_rotation_error_unique']:.1e} where the optimum is unique "
            f"(target {TARGETS['attitude_solves_per_s']:.0e} per second)."
        ),
    }
    summary: dict[str, Any] = {"source": source, "level": res["level"], "attitude_batch": a}
    if m is not None:
        c.add_table(_mpc_table(m))
        summary["mpc_step"] = {k: v for k, v in m.items() if not k.endswith("times_s")}
        k = m.get("kkt")
        c.data["mpc"] = {
            "states": bench.BenchConfig.make("full").mpc_states,
            "quick_states": bench.BenchConfig.make("quick").mpc_states,
            "kkt": None
            if not k
            else {
                "dim": k["dim"],
                "nnz_L": k["nnz_L"],
                "largest": k["largest_column_of_L"],
                "madds": f"{k['multiply_adds']:.3g}",
                "count": f"{k['iterations_median'] + 1:g}",
                "qdldl": format_seconds(k["step_factor_qdldl_s"]),
                "qdldl_rate": f"{k['refactor_multiply_adds_per_s']:.3g}",
                "peak": format_seconds(k["step_factor_at_peak_s"]),
                "peak_rate": f"{k['peak_multiply_adds_per_s']:.3g}",
                "step": format_seconds(m["fast_median_s"]),
            },
        }
    c.add_table(_scaling_table(rows_s, fit, work, res))
    predicted = any(r.get("skipped") and r.get("predicted_s") for r in rows_s)
    c.add_figure(
        FigureSpec(
            "scaling",
            _draw_scaling(rows_s, fit),
            "Time per fast ConvexMPC step against N H on log axes, with the least-squares power "
            "law"
            + (
                "; hollow grey markers are cases predicted from the fit and not run (budget)."
                if predicted
                else "; every case of the grid was run."
            ),
            size=(5.6, 3.3),
        )
    )
    keys = ("agents", "horizon", "median_s", "peak_memory_mb", "factor_multiply_adds", "skipped")
    summary["scaling"] = [{k: r.get(k) for k in keys} for r in rows_s]
    summary["scaling_fit"] = fit
    summary["scaling_work_fit"] = work
    summary["scaling_work_fit_nh"] = res.get("scaling_work_fit_nh")
    c.summary = summary
    return c
