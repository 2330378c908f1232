"""Benchmark the decentralized convex MPC: ``python benchmarks/decentralized.py [--level L]
[--solver S] [--coordination C] [--sweeps K] [--json FILE]``.

Runs :func:`trajopt.bench_decentralized.bench_decentralized` (one agent's solve at 7 agents,
H = 10, beside the centralized fast step of the same run; whole team steps on ``sparse_rigid``
teams of 7 to 1000 agents at H = 10 and their fitted exponent), prints a table and writes every
number, with the machine and its load, to ``FILE``. BLAS and OpenMP are pinned to one thread
before numpy loads.
"""

from __future__ import annotations

import argparse
import os
import sys

for _key in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_key] = "1"


def _s(x: float | None) -> str:
    if x is None:
        return "-"
    return f"{x * 1e3:.2f} ms" if x < 1 else f"{x:.3g} s"


def table(res: dict) -> str:
    """The benchmark's numbers, one screen."""
    t = res["targets"]
    lines = [
        f"decentralized convex MPC ({res['level']}, options {res['options'] or 'defaults'})",
        f"  one agent's solve, 7 agents, H = 10   {_s(res['agent_median_s']):>10}   "
        f"target <= {_s(t['agent_median_s'])}",
        f"  centralized fast step, same run       {_s(res['central_fast_median_s']):>10}",
        f"  ratio                                 {res['agent_speedup_vs_central'] or 0:>9.1f}x"
        f"   target >= {t['agent_speedup_vs_central']:g}x",
        "  team step (sparse_rigid, H = 10):",
    ]
    for r in res["scaling"]:
        if r.get("skipped"):
            lines.append(f"    N = {r['agents']:>5}  skipped (predicted {_s(r['predicted_s'])})")
            continue
        mem = r.get("peak_memory_mb")
        lines.append(
            f"    N = {r['agents']:>5}  {_s(r['median_s']):>10}  "
            f"peak {mem if mem is None else round(mem)} MB"
        )
    e = res.get("scaling_exponent")
    lines.append(
        f"  fitted exponent of N                  {'-' if e is None else f'{e:.2f}':>10}   "
        f"target <= {t['scaling_exponent']:g}"
    )
    lines.append(f"  N = 1000 team step                    {_s(res.get('n1000_h10_s')):>10}   "
                 f"target <= {_s(t['n1000_h10_s'])}")  # fmt: skip
    load = res["machine_before"].get("loadavg")
    lines.append(f"  machine: {res['machine_before'].get('cpus')} CPUs, load {load}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from trajopt.bench_decentralized import LEVELS, bench_decentralized
    from trajopt.jsonio import jsonable

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--level", choices=sorted(LEVELS), default="quick")
    ap.add_argument("--solver", default=None)
    ap.add_argument("--coordination", default=None)
    ap.add_argument("--sweeps", type=int, default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    options = {
        k: v
        for k, v in (("solver", args.solver), ("coordination", args.coordination),
                     ("sweeps", args.sweeps))
        if v is not None
    }  # fmt: skip
    res = bench_decentralized(args.level, progress=lambda s: print(s, file=sys.stderr), **options)
    print(table(res))
    if args.json:
        import json

        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(jsonable(res), f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
