"""The generated tables of ``docs/performance.md``, from recorded benchmark results.

A block of the document between ``<!-- BEGIN GENERATED FROM path -->`` and ``<!-- END
GENERATED -->`` is :func:`render_bench_markdown` of the recorded ``trajopt bench --json`` file
at ``path`` (relative to the repository). ``python -m trajopt.report.perfdoc [DOC]`` rewrites
every block; a test checks that the committed document equals what its recorded files give, so
its numbers cannot go stale.

Examples
--------
>>> text = "a\\n<!-- BEGIN GENERATED FROM x.json -->\\nold\\n<!-- END GENERATED -->\\nb\\n"
>>> [(src, body) for src, body, _ in generated_blocks(text)]
[('x.json', 'old\\n')]
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from trajopt.bench import TARGETS, format_seconds, nh_exponents_text, not_optimal_text
from trajopt.errors import InputError
from trajopt.jsonio import atomic_write_text

__all__ = ["generated_blocks", "main", "render_bench_markdown", "update_doc"]

_BLOCK = re.compile(
    r"<!-- BEGIN GENERATED FROM (?P<src>\S+) -->\n(?P<body>.*?)<!-- END GENERATED -->",
    re.DOTALL,
)


def _md_table(columns: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    return out + ["| " + " | ".join(r) + " |" for r in rows]


def _num(x: float | None, spec: str = ".3g") -> str:
    return "-" if x is None else format(x, spec)


def render_bench_markdown(res: dict[str, Any], source: str) -> str:
    """Markdown tables of one recorded benchmark result (``trajopt bench --json``)."""
    mach = res["machine_before"]
    load = ", ".join(f"{x:.2f}" for x in mach.get("loadavg") or []) or "-"
    versions = ", ".join(f"{k} {v}" for k, v in mach.get("versions", {}).items())
    lines = [
        f"Recorded in `{source}`: level `{res['level']}`, {res['date']}, code fingerprint "
        f"`{res['code']}`; {mach['platform']}, {mach['cpus']} CPUs, BLAS threads "
        f"{mach.get('OPENBLAS_NUM_THREADS') or 'default'}, load average {load} before the run; "
        f"{versions}.",
        "",
    ]
    m = res.get("mpc_step")
    if m is not None:
        lines.append(
            f"**MPC step**, {m['agents']} agents, H = {m['horizon']}, {m['states']} recorded "
            "states (wall time of each `step` call):"
        )
        lines.append("")
        rows = []
        for name, key, ratio in (
            ("fast (Clarabel, fixed pattern)", "fast", 1.0),
            ("cvxpy reference (DPP)", "cvxpy", m.get("speedup_vs_cvxpy")),
            ("IpoptMPC", "ipopt", m.get("speedup_vs_ipopt")),
        ):
            times = m.get(f"{key}_times_s") or []
            rows.append(
                [
                    name,
                    format_seconds(m.get(f"{key}_median_s")),
                    format_seconds(min(times) if times else None),
                    format_seconds(max(times) if times else None),
                    _num(ratio, ".2f"),
                    format_seconds(m.get(f"{key}_first_step_s")),
                ]
            )
        lines += _md_table(
            ["method", "median", "min", "max", "median / fast", "first (untimed) step"], rows
        )
        lines += [
            "",
            f"Targets: fast ≤ {format_seconds(TARGETS['fast_median_s'])}, ≥ "
            f"{TARGETS['speedup_vs_cvxpy']:g}x the cvxpy reference, ≥ "
            f"{TARGETS['speedup_vs_ipopt']:g}x IpoptMPC. Largest relative objective difference "
            f"fast/cvxpy {_num(m.get('objective_rel_diff'))}, largest first-input difference "
            f"{_num(m.get('first_input_diff_max'))}; steps not 'optimal': {not_optimal_text(m)}.",
        ]
        k = m.get("kkt")
        if k:
            lines += [
                "",
                f"KKT factorisation of this step: order {k['dim']}, nnz(L) {k['nnz_L']} under "
                f"QDLDL's AMD ordering, {k['multiply_adds']:.3g} multiply-adds per "
                f"factorisation, {k['iterations_median'] + 1:g} factorisations per step (median "
                f"iterations + 1): {format_seconds(k['step_factor_qdldl_s'])} at the qdldl "
                f"package's measured {k['refactor_multiply_adds_per_s']:.3g} per second, "
                f"{format_seconds(k['step_factor_at_peak_s'])} at one core's dgemm rate "
                f"({k['peak_multiply_adds_per_s']:.3g} per second).",
            ]
        lines.append("")
    a = res["attitude_batch"]
    lines += [
        f"**Batched attitude relaxation** (Lemma 1), {a['batch']} cost matrices:",
        "",
        *_md_table(
            ["method", "agent-solves per second", "largest value difference to eig"],
            [
                ["`eig` (numpy eigh)", f"{a['eig_solves_per_s']:.3g}", "-"],
                ["`closed_form`", f"{a['closed_form_solves_per_s']:.3g}",
                 f"{a['closed_form_max_value_error']:.1e}"],
            ],
        ),
        "",
        f"Target ≥ {TARGETS['attitude_solves_per_s']:.0e} per second.",
        "",
        "**Scaling** of the fast step (`sparse_rigid(N)`, about 6 measured bearings per agent):",
        "",
    ]  # fmt: skip
    rows = []
    for r in res["scaling"]:
        note = (
            "not run: predicted " + format_seconds(r.get("predicted_s")) if r.get("skipped") else ""
        )
        rows.append(
            [
                str(r["agents"]),
                str(r["horizon"]),
                str(r["agents"] * r["horizon"]),
                format_seconds(r.get("median_s")),
                _num(r.get("peak_memory_mb"), ".0f"),
                _num(r.get("factor_multiply_adds")),
                note,
            ]
        )
    lines += _md_table(
        ["N", "H", "N H", "median per step", "peak MB", "factorisation multiply-adds", "note"],
        rows,
    )
    fit, work = res.get("scaling_fit"), res.get("scaling_work_fit")
    lines += [
        "",
        "Fitted exponent of time against N H: "
        + ("-" if fit is None else f"{fit['exponent']:.2f} over {fit['points']} cases")
        + nh_exponents_text(res.get("scaling_fit_nh"))
        + f" (target ≤ {TARGETS['scaling_exponent']}); of the factorisation work: "
        + ("-" if work is None else f"{work['exponent']:.2f} over {work['points']} cases")
        + nh_exponents_text(res.get("scaling_work_fit_nh"))
        + f". Whole run: {res['seconds']:.0f} s.",
        "",
    ]
    return "\n".join(lines)


def generated_blocks(text: str) -> list[tuple[str, str, re.Match]]:
    """Every generated block of a document: (source path, current body, match)."""
    return [(m["src"], m["body"], m) for m in _BLOCK.finditer(text)]


def update_doc(
    path: str | Path,
    root: str | Path | None = None,
    render: Callable[[dict[str, Any], str], str] = render_bench_markdown,
) -> bool:
    """Rewrite the generated blocks of the document at ``path`` from their sources (paths
    relative to ``root``, default the document's parent's parent); True if it changed."""
    doc = Path(path)
    base = Path(root) if root is not None else doc.resolve().parent.parent
    text = doc.read_text(encoding="utf-8")
    out, last = [], 0
    for src, _, m in generated_blocks(text):
        file = base / src
        if not file.is_file():
            raise InputError(f"{doc.name}: generated block from {src}: no such file")
        body = render(json.loads(file.read_text()), src)
        out += [text[last : m.start("body")], body]
        last = m.end("body")
    new = "".join(out) + text[last:]
    if new != text:
        atomic_write_text(doc, new)
    return new != text


def main(argv: list[str] | None = None) -> int:
    """``python -m trajopt.report.perfdoc [DOC]``: rewrite the generated blocks of DOC
    (default ``docs/performance.md``)."""
    args = sys.argv[1:] if argv is None else argv
    path = Path(args[0] if args else "docs/performance.md")
    changed = update_doc(path)
    print(f"{'updated' if changed else 'unchanged'}: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
