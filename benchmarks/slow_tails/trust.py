"""Closed loop random_rigid(7, 1), H=5, safety=0: which trust rows bind, per stage, for trust settings."""

import json
import sys

import numpy as np

from trajopt import scenario as S
from trajopt.controllers import ConvexMPC
from trajopt.formation import bearing_error
from trajopt.simulate import State, plant_step

seed = int(sys.argv[1])
H = 5
for kw in (
    {"trust_growth": 0.0},
    {"trust_growth": 1.0},
    {"trust_radius": 1e3},
    {"alignment_margin": 1.0, "trust_growth": 0.0},
    {"alignment_margin": 1.0, "trust_radius": 1e3},
):
    sc = S.random_rigid(7, seed)
    c = ConvexMPC(horizon=H, safety=0, **kw)
    c.reset(sc)
    data = []
    f0 = c.program.fill
    c.program.fill = lambda d: (data.append(d), f0(d))
    p, R = sc.positions, sc.rotations
    errs, bind_far, bind_near, nfar, nnear = [], np.zeros(H), np.zeros(H), 0, 0
    for k in range(300):
        phi = bearing_error(p, R, sc.edges, sc.desired_bearings)
        errs.append(phi)
        if phi < 1e-8:
            break
        v, w, info = c.step(State(k, p, R))
        d = data[-1]
        use = np.abs(c.plan.p - d.pbar).max(axis=(1, 2)) / d.rho
        if phi < 1e-3:
            bind_near += use > 0.999
            nnear += 1
        else:
            bind_far += use > 0.999
            nfar += 1
        p, R = plant_step(p, R, v, w, sc.step)
    e = np.array(errs)
    hit = np.nonzero(e < 1e-6)[0]
    band = (e[1:] > 1e-9) & (e[1:] < 1e-3)
    rate = float(np.median(e[1:][band] / e[:-1][band])) if band.any() else None
    print(
        json.dumps(
            dict(
                seed=seed,
                opts=kw,
                k6=int(hit[0]) if hit.size else None,
                rate=rate,
                steps_far=nfar,
                bind_far_per_stage=bind_far.astype(int).tolist(),
                steps_near=nnear,
                bind_near_per_stage=bind_near.astype(int).tolist(),
            )
        ),
        flush=True,
    )
