"""Closed-loop measurement: steps to 1e-3/1e-6, local rate, min pair distance.

usage: python measure.py OUT.jsonl CONTROLLER H SCEN[,SCEN...] [json-options] [steps]
SCEN: paper_rigid:0 or random_rigid:7:11
"""

import json
import os
import sys
import time

import numpy as np

out, ctrl, H, scens = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4].split(",")
opts = json.loads(sys.argv[5]) if len(sys.argv) > 5 else {}
steps = int(sys.argv[6]) if len(sys.argv) > 6 else 300
import trajopt
from trajopt import scenario as S
from trajopt.controllers import ConvexMPC, IpoptMPC
from trajopt.simulate import simulate

done = set()
if os.path.exists(out):
    for line in open(out):
        r = json.loads(line)
        done.add((r["scenario"], r["controller"], r["H"], json.dumps(r["opts"], sort_keys=True)))
for sname in scens:
    parts = sname.split(":")
    sc = getattr(S, parts[0])(*map(int, parts[1:]))
    key = (sname, ctrl, H, json.dumps(opts, sort_keys=True))
    if key in done:
        continue
    c = (ConvexMPC if ctrl == "mpc" else IpoptMPC)(horizon=H, **opts)
    t0 = time.perf_counter()
    tr = simulate(sc, c, steps=steps, stop_tol=1e-8)
    wall = time.perf_counter() - t0
    i, j = np.triu_indices(sc.n, 1)
    d = np.linalg.norm(tr.positions[:, i] - tr.positions[:, j], axis=-1)
    e = tr.bearing_error
    rec = dict(
        scenario=sname,
        controller=ctrl,
        H=H,
        opts=opts,
        steps=steps,
        k3=tr.steps_to(1e-3),
        k6=tr.steps_to(1e-6),
        rate=tr.local_rate(),
        final=float(e[-1]),
        n=int(tr.n_steps),
        dmin_rel=float(d.min() / d[0].min()),
        dfinal_rel=float(d[-1].min() / d[0].min()),
        nonopt=int(sum(s != "optimal" for s in tr.status)),
        wall=wall,
        cost=float(tr.total_cost) if hasattr(tr, "total_cost") else None,
        stop=tr.stop_reason,
        code=trajopt.__file__,
        err50=float(e[min(50, len(e) - 1)]),
        err100=float(e[min(100, len(e) - 1)]),
        so3max=max((i.get("so3_distance", 0.0) for i in tr.info), default=None),
        so3tail=max(
            (i.get("so3_distance", 0.0) for k, i in enumerate(tr.info) if e[k] < 1e-3), default=None
        ),
        retried=int(sum(i.get("attempts", 1) > 1 for i in tr.info)),
        scp=float(np.mean([i.get("scp_iterations", 1) for i in tr.info])) if tr.info else None,
        step_median=float(np.median(tr.solve_time)) if len(tr.solve_time) else None,
    )
    with open(out, "a") as f:
        f.write(json.dumps(rec) + "\n")
    print(json.dumps(rec), flush=True)
