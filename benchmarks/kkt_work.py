"""The KKT factorisation work of one scaling case, without solving it.

``python benchmarks/kkt_work.py N H [--seed S] [--iterations K]`` builds the fast ConvexMPC
program of ``sparse_rigid(N, S)`` at horizon ``H`` and prints the fill and multiply-adds of one
LDL^T factorisation of its KKT pattern under QDLDL's AMD ordering, and ``K + 1`` of them priced at
one core's ``dgemm`` rate (:func:`trajopt.bench.case_work`): what an interior-point step on that
system costs in arithmetic alone, for cases too large for ``trajopt bench`` to run.
"""

from __future__ import annotations

import argparse
import json
import os

for _key in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_key] = "1"

from trajopt.bench import case_work  # noqa: E402  (after the environment is set)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("agents", type=int)
    ap.add_argument("horizon", type=int)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--iterations", type=float, default=20.0)
    args = ap.parse_args(argv)
    w = case_work(args.agents, args.horizon, args.seed, args.iterations)
    print(
        f"N = {w['agents']}, H = {w['horizon']}: KKT order {w['dim']}, nnz(L) {w['nnz_L']}, "
        f"{w['multiply_adds']:.3g} multiply-adds per factorisation; at one core's dgemm peak "
        f"({w['peak_multiply_adds_per_s']:.3g}/s) {w['factor_at_peak_s']:.3g} s each, "
        f"{w['step_factor_at_peak_s']:.3g} s for {w['iterations_assumed'] + 1:g} of them"
    )
    print(json.dumps(w))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
