"""Batched Riccati interior-point solver (trajopt.solvers) against Clarabel on the same problems.

``python benchmarks/ocp_ipm.py [--nu 16] [--batches 1,7,100,1000] [--clarabel-max 100]``

Problems: :func:`trajopt.solvers.instances.random_ocp` at the decentralized MPC's size (nx = 12,
H = 10, one 4 x 4 LMI per stage, 40 stage rows, about half of them single-variable boxes).
Clarabel gets the same problems in its standard form (variables ``z_k = (u_k, x_k)``, dynamics
as the zero cone, the same rows and PSD cones), with default settings, through its Python API;
only ``solve()`` is timed, setup (``DefaultSolver(...)``) is timed separately. Every figure is
a median over repeats in one process; the machine is shared, so ratios carry over and absolute
times do not. The profile times each compiled kernel of one iteration on the same data.
"""

from __future__ import annotations

import argparse
import json
import os
import time

for _key in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_key] = "1"

import clarabel  # noqa: E402
import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402

from trajopt.solvers import OCPProblem, _ipm, _riccati, ocp_ipm, solve_ocp  # noqa: E402
from trajopt.solvers.instances import random_ocp  # noqa: E402


def clarabel_data(p: OCPProblem, b: int):
    """Clarabel's standard form of problem ``b``: ``min 1/2 w'Pw + q'w, A w + s = b``."""
    d = p.dims
    H, nx, nu, nc, ncone = d["horizon"], d["nx"], d["nu"], d["nc"], d["ncone"]
    nd = p.F0.shape[3]
    nz = nu + nx
    n = (H + 1) * nz
    xs = lambda k: k * nz + nu + np.arange(nx)  # noqa: E731
    us = lambda k: k * nz + np.arange(nu)  # noqa: E731
    P = sp.lil_matrix((n, n))
    q = np.zeros(n)
    for k in range(H + 1):
        P[np.ix_(xs(k), xs(k))] = p.Q[b, k]
        q[xs(k)] = p.q[b, k]
        if k < H:
            P[np.ix_(us(k), us(k))] = p.R[b, k]
            P[np.ix_(us(k), xs(k))] = p.S[b, k]
            P[np.ix_(xs(k), us(k))] = p.S[b, k].T
            q[us(k)] = p.r[b, k]
    rows, rhs = [], []
    eq = sp.lil_matrix(((H + 1) * nx + nu, n))
    eq[np.arange(nx), xs(0)] = 1.0
    rhs.append(p.x0[b])
    for k in range(H):
        r = (k + 1) * nx + np.arange(nx)
        eq[np.ix_(r, xs(k + 1))] = np.eye(nx)
        eq[np.ix_(r, xs(k))] = -p.A[b, k]
        eq[np.ix_(r, us(k))] = -p.B[b, k]
        rhs.append(p.b[b, k])
    eq[(H + 1) * nx + np.arange(nu), us(H)] = 1.0
    rhs.append(np.zeros(nu))
    rows.append(eq.tocsr())
    cones = [clarabel.ZeroConeT((H + 1) * nx + nu)]
    nn = []
    nb = []
    for k in range(H + 1):
        for i in range(nc):
            a = np.zeros(n)
            a[xs(k)] = p.C[b, k, i]
            if k < H:
                a[us(k)] = p.D[b, k, i]
            if np.isfinite(p.hi[b, k, i]):
                nn.append(a)
                nb.append(p.hi[b, k, i])
            if np.isfinite(p.lo[b, k, i]):
                nn.append(-a)
                nb.append(-p.lo[b, k, i])
    if nn:
        rows.append(sp.csr_matrix(np.array(nn)))
        rhs.append(np.array(nb))
        cones.append(clarabel.NonnegativeConeT(len(nn)))
    m = d["m"]
    for k in range(1, H + 1):
        for c in range(ncone):
            G = sp.lil_matrix((nd, n))
            G[:, xs(k)] = -p.F[b, k - 1, c]
            rows.append(G.tocsr())
            rhs.append(p.F0[b, k - 1, c])
            cones.append(clarabel.PSDTriangleConeT(m))
    A = sp.vstack(rows).tocsc()
    return sp.triu(P.tocsc()).tocsc(), q, A, np.concatenate(rhs), cones


def time_clarabel(p: OCPProblem, count: int) -> dict:
    """Median setup and solve CPU times of Clarabel on problems ``0..count-1`` (one thread)."""
    st = clarabel.DefaultSettings()
    st.verbose = False
    setups, solves, iters, objs, status = [], [], [], [], []
    for b in range(count):
        P, q, A, bb, cones = clarabel_data(p, b)
        t0 = time.process_time()
        s = clarabel.DefaultSolver(P, q, A, bb, cones, st)
        t1 = time.process_time()
        res = s.solve()
        t2 = time.process_time()
        setups.append(t1 - t0)
        solves.append(t2 - t1)
        iters.append(res.iterations)
        objs.append(res.obj_val)
        status.append(str(res.status))
    return {
        "setup_median_s": float(np.median(setups)),
        "solve_median_s": float(np.median(solves)),
        "iterations_median": float(np.median(iters)),
        "objective": objs,
        "status": status,
        "status_counts": {w: status.count(w) for w in sorted(set(status))},
    }


def time_ipm(p: OCPProblem, repeats: int, parallel: bool | None) -> dict:
    """Wall and process CPU time of ``solve_ocp`` (the CPU time, summed over threads, is what a
    loaded machine does not inflate)."""
    t_all, t_kernel, t_cpu = [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        c0 = time.process_time()
        sol = solve_ocp(p, parallel=parallel)
        t_cpu.append(time.process_time() - c0)
        t_all.append(time.perf_counter() - t0)
        t_kernel.append(sol.solve_time)
    return {
        "wall_median_s": float(np.median(t_all)),
        "cpu_median_s": float(np.median(t_cpu)),
        "kernel_median_s": float(np.median(t_kernel)),
        "iterations_median": float(np.median(sol.iterations)),
        "solved": int(sol.solved.sum()),
        "objective": sol.objective.tolist(),
    }


def profile(p: OCPProblem, reps: int = 200) -> dict:
    """Microseconds per call of each compiled kernel of one iteration (problem 0's data at its
    solution's scaling)."""
    sol = solve_ocp(p.__class__(**{k: getattr(p, k)[:1] for k in _FIELDS}))
    dims, probs, shared = ocp_ipm._stage_form(p)
    H, nx, nu, nc, npsd, m, nd = dims
    Pst, qst, Ad, Bd, cval, bvec, act, G = probs
    prob = (Pst[0], qst[0], Ad[0], Bd[0], shared[0], shared[1], cval[0], bvec[0], act[0], G[0])
    nz = nu + nx
    n = (H + 1) * nz
    oc = (H + 1) * nx
    mt = oc + 2 * (H + 1) * nc + H * npsd * nd
    nn = 2 * (H + 1) * nc
    nnc = H * npsd
    # an interior point near the solution: s, z from the solution, pushed inside
    s = np.zeros(mt)
    z = np.zeros(mt)
    z[:oc] = sol.y[0].ravel()
    z[oc : oc + nn] = np.concatenate([sol.dual_hi[0].ravel(), sol.dual_lo[0].ravel()]) + 1e-3
    s[oc : oc + nn] = 1e-3 + np.abs(np.random.default_rng(0).standard_normal(nn))
    s[oc + nn :] = (sol.lmi_slack[0] + 1e-3 * ocp_ipm.svec(np.eye(m))).ravel()
    z[oc + nn :] = (sol.lmi_dual[0] + 1e-3 * ocp_ipm.svec(np.eye(m))).ravel()
    s[oc : oc + nn] *= act[0]
    z[oc : oc + nn] *= act[0]
    scal = (np.zeros(nn), np.zeros(nn), np.zeros((nnc, m, m)), np.zeros((nnc, m, m)),
            np.zeros((nnc, m)), np.zeros((nnc, nd, nx)), np.zeros((nnc, nd, nd)))  # fmt: skip
    work = tuple(np.zeros((m, m)) for _ in range(5))
    fac = (np.zeros((H + 1, nz, nz)), np.zeros((H, nu, nu)), np.zeros((H, nu, nx)),
           np.zeros((H + 1, nx, nx)))  # fmt: skip
    wk = _riccati.workspace(dims)
    sets = ocp_ipm.OCPSettings().as_array()
    rhs = np.random.default_rng(1).standard_normal(n + mt)
    out = np.zeros(n + mt)
    e = np.zeros(n + mt)
    calls = {
        "scale_cones": lambda: _ipm._scale_cones(dims, prob, scal, s[oc:], z[oc:], work),
        "assemble": lambda: _riccati.assemble(dims, prob, scal, fac, 1e-8),
        "factor": lambda: _riccati.factor(dims, prob, fac, 1e-13, 2e-7, wk),
        "reduced_solve": lambda: _riccati.reduced_solve(dims, prob, scal, fac, rhs, out, wk),
        "kkt_residual": lambda: _riccati.kkt_residual(dims, prob, scal, out, rhs, e),
        "kkt_solve_refined": lambda: _riccati.kkt_solve(dims, prob, scal, fac, rhs, out, sets, wk),
    }
    res = {}
    for name, f in calls.items():
        f()
        t0 = time.process_time()
        for _ in range(reps):
            f()
        res[name + "_cpu_us"] = 1e6 * (time.process_time() - t0) / reps
    t0 = time.process_time()
    for _ in range(5):
        ocp_ipm._stage_form(p)
    res["stage_form_python_cpu_s"] = (time.process_time() - t0) / 5
    return res


_FIELDS = ("x0", "A", "B", "Q", "R", "b", "q", "r", "S", "C", "D", "lo", "hi", "F0", "F")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nu", type=int, default=16)
    ap.add_argument("--batches", default="1,7,100,1000")
    ap.add_argument("--clarabel-max", type=int, default=100, help="Clarabel solves timed")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",")]
    big = max(batches)
    t0 = time.perf_counter()
    p, _, _ = random_ocp(batch=big, horizon=10, nx=12, nu=args.nu, nc=40, seed=args.seed)
    sub = lambda B: OCPProblem(**{k: getattr(p, k)[:B] for k in _FIELDS})  # noqa: E731
    solve_ocp(sub(1))  # compile or load from the cache
    warm = time.perf_counter() - t0
    out = {"nu": args.nu, "nx": 12, "horizon": 10, "nc": 40, "lmi": "1 x (4 x 4)",
           "threads": ocp_ipm.threads(), "load_avg": os.getloadavg(), "warmup_s": warm}  # fmt: skip
    # single problems, one at a time
    singles = [time_ipm(sub(1), args.repeats, False)["cpu_median_s"]]
    for b in range(1, min(20, big)):
        q = OCPProblem(**{k: getattr(p, k)[b : b + 1] for k in _FIELDS})
        singles.append(time_ipm(q, 3, False)["cpu_median_s"])
    out["single_median_s"] = float(np.median(singles))
    rows = []
    for B in batches:
        r = time_ipm(sub(B), args.repeats if B < 1000 else 3, None)
        r["batch"] = B
        rows.append(r)
        print(f"ipm     B = {B:5d}: {r['wall_median_s'] * 1e3:9.2f} ms wall, "
              f"{r['cpu_median_s'] * 1e3:9.2f} ms CPU (all threads), "
              f"{r['iterations_median']:.0f} iterations, {r['solved']}/{B} solved")  # fmt: skip
    out["ipm"] = rows
    cl = time_clarabel(p, min(args.clarabel_max, big))
    out["clarabel"] = {k: v for k, v in cl.items() if k not in ("objective", "status")}
    ipm_obj = np.array(rows[-1]["objective"][: len(cl["objective"])])
    rel = np.abs(ipm_obj - np.array(cl["objective"])) / np.maximum(1, np.abs(cl["objective"]))
    full = np.array([st == "Solved" for st in cl["status"]])
    # where Clarabel ends AlmostSolved its objective is the less accurate one
    out["objective_rel_diff_max_clarabel_solved"] = float(rel[full].max(initial=0.0))
    out["objective_rel_diff_max_clarabel_almost"] = float(rel[~full].max(initial=0.0))
    out["ratio_single_clarabel_over_ipm"] = cl["solve_median_s"] / out["single_median_s"]
    for r in rows:
        r["clarabel_estimate_s"] = r["batch"] * cl["solve_median_s"]
        r["ratio_clarabel_over_ipm_cpu"] = r["clarabel_estimate_s"] / r["cpu_median_s"]
    out["profile"] = profile(sub(1))
    print(f"single problem (CPU): ipm {out['single_median_s'] * 1e3:.2f} ms, Clarabel solve "
          f"{cl['solve_median_s'] * 1e3:.2f} ms (+ setup {cl['setup_median_s'] * 1e3:.2f} ms), "
          f"{cl['iterations_median']:.0f} iterations; ratio "
          f"{out['ratio_single_clarabel_over_ipm']:.1f}; Clarabel statuses "
          f"{cl['status_counts']}; max relative objective difference "
          f"{out['objective_rel_diff_max_clarabel_solved']:.2e} where Clarabel solved, "
          f"{out['objective_rel_diff_max_clarabel_almost']:.2e} where AlmostSolved")  # fmt: skip
    for r in rows:
        ratio = r["ratio_clarabel_over_ipm_cpu"]
        print(f"B = {r['batch']:5d}: Clarabel {r['clarabel_estimate_s'] * 1e3:9.1f} ms CPU "
              f"(B x median solve), ratio of CPU times {ratio:.1f}")  # fmt: skip
    print("profile (us per call):", json.dumps(out["profile"], indent=1))
    print(f"machine load average {out['load_avg']}, threads {out['threads']}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
