"""ConvexMPC(horizon=10, scp_iterations=3, scp_tol=1e-4) on the 7-agent Monte Carlo's 50 targets
(random_rigid(7, 0..49), 300 steps, stop below 1e-6): python mc7_scp3.py OUT.jsonl (resumable)."""

import json
import os
import sys
import time
import warnings

warnings.simplefilter("ignore")
from trajopt import scenario as S
from trajopt.controllers import ConvexMPC
from trajopt.simulate import simulate

out = sys.argv[1]
done = set()
if os.path.exists(out):
    done = {json.loads(l)["seed"] for l in open(out)}
for s in range(50):
    if s in done:
        continue
    t0 = time.perf_counter()
    tr = simulate(
        S.random_rigid(7, s),
        ConvexMPC(horizon=10, scp_iterations=3, scp_tol=1e-4),
        steps=300,
        stop_tol=1e-6,
    )
    rec = {
        "seed": s,
        "steps_to_1e_6": tr.steps_to(1e-6),
        "final": float(tr.bearing_error[-1]),
        "stop": tr.stop_reason,
        "wall": time.perf_counter() - t0,
        "nonopt": sum(st != "optimal" for st in tr.status),
    }
    with open(out, "a") as fh:
        fh.write(json.dumps(rec) + "\n")
