import json

import numpy as np

from trajopt import scenario as S
from trajopt.controllers import ConvexMPC
from trajopt.simulate import simulate

for kw in (
    {"trust_growth": 0.0},
    {"trust_growth": 1.0},
    {"trust_radius": 1e3},
    {"alignment_margin": 1.0, "trust_growth": 0.0},
    {"alignment_margin": 1.0, "trust_radius": 1e3},
):
    sc = S.random_rigid(7, 1)
    tr = simulate(sc, ConvexMPC(horizon=5, safety=0, **kw), steps=300, stop_tol=1e-8)
    x = tr.positions
    s = np.sqrt(((x - x.mean(axis=1, keepdims=True)) ** 2).sum(-1).mean(-1))
    k = tr.steps_to(1e-3)
    print(
        json.dumps(
            dict(
                opts=kw,
                k3=k,
                k6=tr.steps_to(1e-6),
                rate=tr.local_rate(),
                s0=float(s[0]),
                s_at_1e3=float(s[k]) if k else None,
                s_final=float(s[-1]),
            )
        ),
        flush=True,
    )
