"""Contraction per SCP iteration at the recorded state (random_rigid(7,1), H=5, safety=0, error<1.6e-4)
for alignment margins mu (= 1 - beta), trust growth 0/1, and trust_radius 1e3; and which trust rows bind."""

import json

import numpy as np

from trajopt import scenario as S
from trajopt.controllers import ConvexMPC, IpoptMPC
from trajopt.controllers.convex.model import Plan
from trajopt.formation import bearing_error
from trajopt.simulate import State, plant_step

sc = S.random_rigid(7, 1)
c = ConvexMPC(horizon=5, safety=0)
c.reset(sc)
p, R, k = sc.positions, sc.rotations, 0
while bearing_error(p, R, sc.edges, sc.desired_bearings) > 1.6e-4:
    v, w, _ = c.step(State(k, p, R))
    p, R = plant_step(p, R, v, w, sc.step)
    k += 1
st = State(k, p, R)
pv, pw = c._plan_v.copy(), c._plan_w.copy()
print(
    "recorded state: step", k, "error", f"{bearing_error(p, R, sc.edges, sc.desired_bearings):.3e}"
)
u0 = np.concatenate(
    [np.concatenate([pv[1:], pv[-1:]]).ravel(), np.concatenate([pw[1:], pw[-1:]]).ravel()]
)


def plan(its, tol=0.0, **kw):
    cc = ConvexMPC(horizon=5, safety=0, scp_iterations=its, scp_tol=tol, **kw)
    cc.reset(sc)
    cc._plan_v, cc._plan_w = pv.copy(), pw.copy()
    data = []
    f0 = cc.program.fill
    cc.program.fill = lambda d: (data.append(d), f0(d))
    _, _, info = cc.step(st)
    return np.concatenate([cc.plan.v.ravel(), cc.plan.omega.ravel()]), info, cc, data[-1]


ip = IpoptMPC(horizon=5, min_separation=0, tol=1e-12)
ip.reset(sc)
ip.plan = Plan(pv, pw, None, None)
ip.step(st)
uip = np.concatenate([ip.plan.v.ravel(), ip.plan.omega.ravel()])
for mu in (1.0, 0.5, 0.1, 0.05, 0.0):
    for kw in ({"trust_growth": 0.0}, {"trust_growth": 1.0}, {"trust_radius": 1e3}):
        kw = dict(kw, alignment_margin=mu)
        us, info, _, _ = plan(40, 1e-10, **kw)
        u1, i1, c1, d1 = plan(1, **kw)
        u2, _, _, _ = plan(2, **kw)
        use = np.abs(c1.plan.p - d1.pbar).max(axis=(1, 2)) / d1.rho
        print(
            json.dumps(
                dict(
                    mu=mu,
                    opts=kw,
                    its=info["scp_iterations"],
                    chg=info["scp_change"],
                    c1=np.linalg.norm(u1 - us) / np.linalg.norm(u0 - us),
                    c2=np.linalg.norm(u2 - us) / np.linalg.norm(u1 - us),
                    so3_1=i1["so3_distance"],
                    so3_star=info["so3_distance"],
                    rank_star=info["lift_rank_max"],
                    star_vs_ipopt=float(np.abs(us - uip).max()),
                    star_vs_ipopt_rel=float(np.linalg.norm(us - uip) / np.linalg.norm(u0 - us)),
                    trust_use_per_stage=np.round(use, 3).tolist(),
                )
            ),
            flush=True,
        )
