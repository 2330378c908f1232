"""The paper's law (GreedyRelaxation, eq. (19)) against our one-step model ConvexMPC(horizon=1).

    python benchmarks/greedy_law.py [--steps 300] [--seeds 0-11] [--json FILE]
    python benchmarks/greedy_law.py --tightness [--json FILE]

Closed loop on ``paper_rigid(0)`` and ``random_rigid(7, seed)``: final bearing error, steps to
1e-3 and 1e-6, failed solves, the largest ``so3_distance`` of a predicted attitude and the median
controller wall time per step (both controllers in one process, on the same problems, so the
ratio is meaningful even on a loaded machine). On ``paper_rigid(0)`` it also runs the two other
one-step readings section 9 of ``docs/formulation.md`` quotes: ConvexMPC(horizon=1) with
``bearing_model="split"`` and with ``coupling="agent"``. The numbers of that section come from
this script (recorded in ``benchmarks/results/``).

``--tightness`` instead measures the numbers of section 10.6 and 10.2: the largest
``so3_distance`` of any plan of ConvexMPC(H) on ``paper_rigid(0..2)`` (H = 1, 5, 10) and of the
paper's law, and the ``"joint"`` bearing model's distance from SO(3) and lift rank with positions
held (``paper_rigid(3)``, 60 steps).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

for _k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

import numpy as np  # noqa: E402

from trajopt import scenario as S  # noqa: E402
from trajopt.controllers import ConvexMPC, GreedyRelaxation  # noqa: E402
from trajopt.simulate import simulate  # noqa: E402

CONTROLLERS = {
    "greedy": GreedyRelaxation,
    "mpc H=1": lambda: ConvexMPC(horizon=1),
    "mpc H=1 split": lambda: ConvexMPC(horizon=1, bearing_model="split"),
    "mpc H=1 agent": lambda: ConvexMPC(horizon=1, coupling="agent"),
}


def run(name: str, scenario: S.Scenario, label: str, steps: int) -> dict:
    """One closed-loop run and its summary."""
    t0 = time.perf_counter()
    tr = simulate(scenario, CONTROLLERS[name](), steps=steps)
    wall = [i.get("wall_time", np.nan) for i in tr.info]
    so3 = [i["so3_distance"] for i in tr.info if "so3_distance" in i]
    return {
        "controller": name,
        "scenario": label,
        "steps": tr.n_steps,
        "stop_reason": tr.stop_reason,
        "final_error": tr.final_error,
        "steps_to_1e-3": tr.steps_to(1e-3),
        "steps_to_1e-6": tr.steps_to(1e-6),
        "failures": tr.failures,
        "max_so3_distance": max(so3) if so3 else None,
        "median_step_wall_s": float(np.nanmedian(wall)),
        "run_s": time.perf_counter() - t0,
    }


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(x) for x in text.split(",")]


def tightness(steps: int) -> dict:
    """Largest so3_distance per controller over paper_rigid(0..2); the joint model's looseness."""
    makers = {
        "greedy": GreedyRelaxation,
        "mpc H=1": lambda: ConvexMPC(horizon=1),
        "mpc H=5": lambda: ConvexMPC(horizon=5),
        "mpc H=10": lambda: ConvexMPC(horizon=10),
    }
    out: dict = {"steps": steps, "max_so3_distance": {}}
    for name, make in makers.items():
        worst = 0.0
        for seed in range(3):
            tr = simulate(S.paper_rigid(seed), make(), steps=steps, stop_tol=1e-9)
            worst = max([worst] + [i["so3_distance"] for i in tr.info if "so3_distance" in i])
        out["max_so3_distance"][name] = worst
        print(f"{name:9s} largest so3_distance over paper_rigid(0..2), {steps} steps: {worst:.4f}")
    tr = simulate(
        S.paper_rigid(3), ConvexMPC(horizon=1, fix_positions=True, bearing_model="joint"), steps=60
    )
    last = tr.info[-10:]
    out["joint_fixed_positions"] = {
        "so3_distance_last10_min": min(i["so3_distance"] for i in last),
        "lift_rank_max_last10": [i["lift_rank_max"] for i in last],
    }
    print("joint model, positions held, paper_rigid(3), steps 50-60:", out["joint_fixed_positions"])
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--seeds", default="0-11")
    ap.add_argument("--json", default=None)
    ap.add_argument("--tightness", action="store_true")
    args = ap.parse_args(argv)
    if args.tightness:
        out = tightness(args.steps)
        if args.json:
            with open(args.json, "w") as fh:
                json.dump(out, fh, indent=1)
        return out
    rows = [run(name, S.paper_rigid(0), "paper_rigid(0)", args.steps) for name in CONTROLLERS]
    for seed in _seeds(args.seeds):
        sc = S.random_rigid(7, seed)
        rows += [
            run(name, sc, f"random_rigid(7, {seed})", args.steps) for name in ("greedy", "mpc H=1")
        ]
    head = f"{'controller':15s} {'scenario':22s} {'final':>9s} {'to1e-3':>6s} {'to1e-6':>6s}"
    print(head + f" {'fail':>4s} {'so3':>7s} {'step ms':>7s} stop")
    for r in rows:
        t3, t6 = r["steps_to_1e-3"], r["steps_to_1e-6"]
        print(
            f"{r['controller']:15s} {r['scenario']:22s} {r['final_error']:9.2e} "
            f"{'-' if t3 is None else t3:>6} {'-' if t6 is None else t6:>6} {r['failures']:4d} "
            f"{r['max_so3_distance'] or 0:7.4f} {1e3 * r['median_step_wall_s']:7.1f} "
            f"{r['stop_reason']}"
        )
    g = {r["scenario"]: r for r in rows if r["controller"] == "greedy"}
    m = {r["scenario"]: r for r in rows if r["controller"] == "mpc H=1"}
    ratio = [g[k]["median_step_wall_s"] / m[k]["median_step_wall_s"] for k in g]
    print(f"median step time greedy / mpc H=1: {np.median(ratio):.2f} (over {len(ratio)} runs)")
    out = {
        "rows": rows,
        "step_time_ratio_greedy_over_mpc1": float(np.median(ratio)),
        "steps": args.steps,
        "machine": {"node": platform.node(), "cpus": os.cpu_count(), "load": os.getloadavg()},
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    main()
