"""Where IpoptMPC's step time goes: IPOPT's own work against CasADi's function evaluations.

``python benchmarks/ipopt_profile.py [--scenario paper-rigid] [--horizons 5 10] [--steps 30]``
runs the closed loop of ``IpoptMPC(horizon=H)`` and sums, over every IPOPT call, CasADi's
per-function wall times (objective, constraints, their derivatives, the Lagrangian's Hessian)
against the call's total: the remainder is IPOPT itself (the MUMPS factorisations of its KKT
systems, the line search, the barrier updates). It prints one table per horizon and, with
``--json FILE``, writes the numbers.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import time

for _key in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_key] = "1"

from trajopt import scenario  # noqa: E402
from trajopt.controllers import ipopt  # noqa: E402
from trajopt.simulate import simulate  # noqa: E402

#: CasADi's function-evaluation timers, in the order printed.
EVALUATIONS = ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")


def profile(name: str, horizon: int, steps: int) -> dict:
    """Closed loop of ``steps`` steps; CasADi's timers summed over every IPOPT call."""
    acc: dict[str, float] = collections.defaultdict(float)
    original = ipopt._Problem.solver

    def recording(self, kind):  # the built solver, with its stats summed after each call
        solver = original(self, kind)

        class Recorded:
            def __call__(self, **kwargs):
                out = solver(**kwargs)
                st = solver.stats()
                acc["calls"] += 1
                acc["iterations"] += st.get("iter_count", 0)
                acc["total"] += st.get("t_wall_total", 0.0)
                for key in EVALUATIONS:
                    acc[key] += st.get(f"t_wall_{key}", 0.0)
                return out

            def stats(self):
                return solver.stats()

        return Recorded()

    ipopt._Problem.solver = recording
    try:
        sc = scenario.named(name)
        t0 = time.perf_counter()
        simulate(sc, ipopt.IpoptMPC(horizon=horizon), steps=steps)
        wall = time.perf_counter() - t0
    finally:
        ipopt._Problem.solver = original
    evals = sum(acc[k] for k in EVALUATIONS)
    return {
        "scenario": name,
        "agents": sc.n,
        "horizon": horizon,
        "steps": steps,
        "wall_s": wall,
        "ipopt_calls": int(acc["calls"]),
        "iterations_per_call": acc["iterations"] / max(acc["calls"], 1),
        "solver_s": acc["total"],
        "evaluations_s": {k: acc[k] for k in EVALUATIONS},
        "ipopt_internal_s": acc["total"] - evals,
        "per_iteration_ms": 1e3 * acc["total"] / max(acc["iterations"], 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-rigid")
    ap.add_argument("--horizons", type=int, nargs="+", default=[5, 10])
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rows = [profile(args.scenario, h, args.steps) for h in args.horizons]
    for r in rows:
        tot = r["solver_s"]
        print(
            f"{r['scenario']} ({r['agents']} agents), H = {r['horizon']}, {r['steps']} steps: "
            f"wall {r['wall_s']:.2f} s, IPOPT {tot:.2f} s in {r['ipopt_calls']} calls, "
            f"{r['iterations_per_call']:.1f} iterations per call, "
            f"{r['per_iteration_ms']:.1f} ms per iteration"
        )
        for key, val in r["evaluations_s"].items():
            print(f"  {key:12s} {val:7.3f} s  {val / tot:6.1%}")
        print(
            f"  {'IPOPT itself':12s} {r['ipopt_internal_s']:7.3f} s  "
            f"{r['ipopt_internal_s'] / tot:6.1%}"
        )
        outside = r["wall_s"] - tot
        print(f"  outside IPOPT (building the NLP once, the plant): {outside:.2f} s")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
