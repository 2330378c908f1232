"""First vs second-order attitude rows, H = 5: paper_rigid(0), random_rigid(5, 3)."""

import json
import sys
import time

import numpy as np

from trajopt import scenario as S
from trajopt.controllers import ConvexMPC
from trajopt.simulate import simulate

H = int(sys.argv[1]) if len(sys.argv) > 1 else 5
for name, sc in (
    ("paper_rigid(0)", S.paper_rigid(0)),
    ("random_rigid(5, 3)", S.random_rigid(5, 3)),
):
    for rep in range(2):
        for am in ("first_order", "second_order"):
            t0 = time.perf_counter()
            tr = simulate(sc, ConvexMPC(horizon=H, attitude_model=am), steps=300, stop_tol=1e-8)
            wall = time.perf_counter() - t0
            e = tr.bearing_error
            inf = tr.info
            far = [i for k, i in enumerate(inf) if e[k] >= 1e-3]
            near = [i for k, i in enumerate(inf) if e[k] < 1e-3]

            def g(key, L):
                return max((i[key] for i in L if key in i), default=None)

            rec = dict(
                scenario=name,
                H=H,
                rep=rep,
                model=am,
                k3=tr.steps_to(1e-3),
                k6=tr.steps_to(1e-6),
                n=tr.n_steps,
                rate=tr.local_rate(),
                nonopt=int(sum(s != "optimal" for s in tr.status)),
                retried=int(sum(i.get("attempts", 1) > 1 for i in inf)),
                so3_far=g("so3_distance", far),
                so3_near=g("so3_distance", near),
                rank_far=g("lift_rank_max", far),
                rank_near=g("lift_rank_max", near),
                rgap_far=g("rounding_gap", far),
                rgap_near=g("rounding_gap", near),
                egap_far=g("expmap_gap", far),
                egap_near=g("expmap_gap", near),
                egap_min=min((i["expmap_gap"] for i in inf if "expmap_gap" in i), default=None),
                solve_median=float(np.median(tr.solve_time)),
                iters_median=float(np.median([i["iterations"] for i in inf])),
                wall=wall,
                final=float(e[-1]),
            )
            print(json.dumps(rec), flush=True)
