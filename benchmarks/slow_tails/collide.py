"""Closed loop, default ConvexMPC: smallest pair distance relative to the radius of (H) in force at the step before."""

import json
import sys

import numpy as np

from trajopt import scenario as S
from trajopt.controllers import ConvexMPC
from trajopt.simulate import simulate

for H in (5, 10):
    for seed in [int(x) for x in sys.argv[1].split(",")]:
        sc = S.random_rigid(7, seed)
        c = ConvexMPC(horizon=H)
        tr = simulate(sc, c, steps=300, stop_tol=1e-8)
        hp = c.horizon_problem
        i, j = hp.pairs[:, 0], hp.pairs[:, 1]
        worst, wslack, rmin = np.inf, 0.0, np.inf
        for k in range(tr.n_steps):
            r = hp.radii(tr.positions[k])
            d = np.linalg.norm(tr.positions[k + 1][i] - tr.positions[k + 1][j], axis=-1)
            ratio = np.min(d / np.maximum(r, 1e-300))
            worst = min(worst, ratio)
            rmin = min(rmin, float(r.min()))
            wslack = max(wslack, tr.info[k].get("separation_slack", 0.0))
        print(
            json.dumps(
                dict(
                    seed=seed,
                    H=H,
                    min_dist_over_radius=float(worst),
                    max_slack=wslack,
                    k6=tr.steps_to(1e-6),
                )
            ),
            flush=True,
        )
