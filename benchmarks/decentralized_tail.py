"""Tail rate of DecentralizedMPC's coordination in the linear-quadratic model of the target.

Near the target the step program is, to first order, an H-stage quadratic program in the inputs
``U = (u_0 .. u_{H-1})`` of the linearised bearing error ``e = Bt dx`` (``Bt`` the body-frame
rigidity matrix at the desired configuration, ``trajopt.controllers.lqr``): ``dx_k = dx_0 + eps
sum_{j<k} u_j`` and the cost ``sum_{k=1..H} 1/2 |Bt dx_k|^2 + 1/2 u_{k-1}' W u_{k-1}`` (eq. (17)
without its ``eps``), i.e. the Hessian ``eps^2 L (x) Bt'Bt + I_H (x) W`` with ``L_jl = H -
max(j, l)``. The centralized MPC applies its exact solution's first input; the decentralized one
starts from the shifted previous plan (last stage repeated), runs ``sweeps`` block Gauss-Seidel
sweeps over the colour classes of the measured graph (each agent's block: its 6 H inputs, solved
exactly with the others held, then moved by ``gamma``) and applies the first input. The rate is
the geometric mean of ``phi(k+1) / phi(k)`` over the last 50 of ``steps`` closed-loop steps from a
random small deviation (``phi = |e|^2``, the bearing error's scale).

Usage: ``python benchmarks/decentralized_tail.py --agents 100 --horizon 3`` (about a minute at
100 agents and H = 10; the dense Hessian has ``(6 n H)^2`` entries).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import scipy.linalg as sl

from trajopt import scenario as S
from trajopt.controllers.decentralized.mpc import colour_classes
from trajopt.controllers.lqr import body_rigidity_matrix, stage_weight


def _model(sc: S.Scenario, H: int):
    Bt = body_rigidity_matrix(sc.desired_positions, sc.desired_rotations, sc.edges)
    M = Bt.T @ Bt
    W = stage_weight(sc.W1, sc.W2, sc.n)
    j = np.arange(H)
    L = H - np.maximum(j[:, None], j[None, :])
    hess = sc.step**2 * np.kron(L, M) + np.kron(np.eye(H), W)
    grad = sc.step * np.kron((H - j)[:, None], M)  # gradient of the cost in U is grad @ dx0
    return Bt, hess, grad


def _blocks(n: int, H: int) -> list[np.ndarray]:
    """Agent i's entries of ``U`` (``u = (v_0 .. v_{n-1}, omega_0 .. omega_{n-1})`` per stage)."""
    out = []
    for i in range(n):
        idx = []
        for k in range(H):
            base = 6 * n * k
            idx += [base + 3 * i + a for a in range(3)]
            idx += [base + 3 * n + 3 * i + a for a in range(3)]
        out.append(np.array(idx))
    return out


def tail_rate(
    sc: S.Scenario, H: int, sweeps: int | None, gamma: float = 1.0, steps: int = 150
) -> float:
    """The closed loop's tail rate of ``phi``: centralized (``sweeps=None``) or Gauss-Seidel."""
    Bt, hess, grad = _model(sc, H)
    n6 = 6 * sc.n
    dx = np.random.default_rng(0).standard_normal(n6) * 1e-3
    U = np.zeros(H * n6)
    if sweeps is None:
        cf = sl.cho_factor(hess)
    else:
        idx = _blocks(sc.n, H)
        colour = colour_classes(sc.n, np.sort(np.asarray(sc.edges), axis=1))
        classes = [np.flatnonzero(colour == c) for c in range(int(colour.max()) + 1)]
        own = [hess[np.ix_(b, b)] for b in idx]
        fac = [sl.cho_factor(a) for a in own]
        rows = [hess[b] for b in idx]
    phi = []
    for _ in range(steps):
        phi.append(float(np.sum((Bt @ dx) ** 2)))
        g = grad @ dx
        if sweeps is None:
            U = -sl.cho_solve(cf, g)
        else:
            U = np.concatenate([U[n6:], U[-n6:]])
            for _ in range(sweeps):
                for cls in classes:
                    new = [
                        -sl.cho_solve(fac[i], g[idx[i]] + rows[i] @ U - own[i] @ U[idx[i]])
                        for i in cls
                    ]
                    for i, x in zip(cls, new, strict=True):
                        U[idx[i]] += gamma * (x - U[idx[i]])
        dx = dx + sc.step * U[:n6]
    r = np.asarray(phi[1:]) / np.asarray(phi[:-1])
    return float(np.exp(np.mean(np.log(r[-50:]))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=30, help="sparse_rigid(n, 0); 7: paper_rigid(0)")
    ap.add_argument("--horizon", type=int, default=3)
    ap.add_argument("--sweeps", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--gamma", type=float, nargs="+", default=[1.3, 1.6])
    ap.add_argument("--json", help="write the rates here")
    a = ap.parse_args()
    sc = S.paper_rigid(0) if a.agents == 7 else S.sparse_rigid(a.agents, seed=0)[0]
    out = {"agents": sc.n, "horizon": a.horizon, "centralized": tail_rate(sc, a.horizon, None)}
    print(f"{sc.name}, H = {a.horizon}: centralized {out['centralized']:.4f}", flush=True)
    for sw in a.sweeps:
        out[f"gs{sw}"] = tail_rate(sc, a.horizon, sw)
        print(f"  Gauss-Seidel, {sw} sweeps: {out[f'gs{sw}']:.4f}", flush=True)
    for gm in a.gamma:
        out[f"gs2_gamma{gm}"] = tail_rate(sc, a.horizon, 2, gm)
        print(f"  Gauss-Seidel, 2 sweeps, gamma {gm}: {out[f'gs2_gamma{gm}']:.4f}", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
