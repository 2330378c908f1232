"""Where the batched OCP interior-point solver's time goes, on the decentralized MPC's batches.

``python benchmarks/ocp_ipm_kernels.py [--capture FILE] [--reps 3] [--kernel-reps 20]``

The problems are every ``solve_ocp`` call of a few ``DecentralizedMPC`` steps (``sparse_rigid(N,
0)``, H = 10), captured once to ``FILE`` (a pickled list of ``(OCPProblem, OCPSettings,
iterations)``; regenerated with ``--agents N --steps S`` when missing, default 100 agents and 3
steps). Printed, all in CPU time (``process_time``, one BLAS thread):

* whole solves of every captured batch, single thread (``parallel=False``) and on the default
  path (threads for batches of 8 and more; CPU of all threads): per problem and per iteration,
  the fastest of ``--reps`` repeats per batch;
* the time of one iteration split between its kernels, each kernel called alone in a compiled
  loop on every captured problem at a mid-solve iterate (the solver stopped after half its
  iterations; the fastest of ``--kernel-rounds`` timings), times the number of calls per
  iteration (the Riccati solves and residuals of
  iterative refinement from the solver's own count); "other" is the measured iteration minus
  their sum (vector updates, termination tests, the start).

The machine may be shared: compare figures of one run, not across runs.
"""

from __future__ import annotations

import argparse
import os
import pickle
import time
from dataclasses import replace
from pathlib import Path

for _key in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_key] = "1"

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

import trajopt.solvers as TS  # noqa: E402
from trajopt.solvers import _ipm, ocp_ipm  # noqa: E402
from trajopt.solvers._riccati import (  # noqa: E402
    apply_A,
    apply_At,
    apply_P,
    assemble,
    factor,
    kkt_residual,
    reduced_solve,
    workspace,
)

DEFAULT_CAPTURE = Path("/tmp/trajopt-ocp-capture-100.pkl")


def capture(path: Path, agents: int, steps: int) -> list:
    """Every ``solve_ocp`` call of ``steps`` closed-loop steps of ``DecentralizedMPC(10)`` on
    ``sparse_rigid(agents, 0)``, pickled to ``path``."""
    from trajopt import scenario
    from trajopt.controllers import DecentralizedMPC
    from trajopt.simulate import simulate

    cap = []
    orig = TS.solve_ocp

    def recording(problem, settings=None, parallel=None, check_convexity=True):
        sol = orig(problem, settings, parallel, check_convexity)
        cap.append((problem, settings, sol.iterations.copy()))
        return sol

    TS.solve_ocp = recording
    try:
        sc, _ = scenario.sparse_rigid(agents, seed=0)
        simulate(sc, DecentralizedMPC(horizon=10), steps=steps)
    finally:
        TS.solve_ocp = orig
    with open(path, "wb") as fh:
        pickle.dump(cap, fh)
    return cap


def whole_solves(cap: list, parallel: bool | None, reps: int) -> dict:
    """CPU seconds of every batch's solve (fastest of ``reps``), summed, with the counts."""
    cpu = 0.0
    problems = iterations = kkt = 0
    for prob, st, _ in cap:
        best = np.inf
        for _ in range(reps):
            c0 = time.process_time()
            sol = TS.solve_ocp(prob, st, parallel=parallel, check_convexity=False)
            best = min(best, time.process_time() - c0)
        cpu += best
        problems += len(sol.iterations)
        iterations += int(sol.iterations.sum())
        kkt += int(sol.kkt_solves.sum())
    return {"cpu": cpu, "problems": problems, "iterations": iterations, "kkt_solves": kkt}


@njit(cache=False)
def _prepare(dims, probs, shared, X, Z, S, SC, FA, RHS, OUT, DZ, DS):
    """Scaling, factorisation and a Newton direction of every problem at its iterate."""
    H, nx, nu, nc, npsd, m, nd = dims
    Pst, qst, Ad, Bd, cval, bvec, act, G = probs
    cidx, ccnt = shared
    oc = (H + 1) * nx
    n = (H + 1) * (nu + nx)
    work = (np.zeros((m, m)), np.zeros((m, m)), np.zeros((m, m)), np.zeros((m, m)),
            np.zeros((m, m)))  # fmt: skip
    wk = workspace(dims)
    for b in range(X.shape[0]):
        prob = (Pst[b], qst[b], Ad[b], Bd[b], cidx, ccnt, cval[b], bvec[b], act[b], G[b])
        scal = (SC[0][b], SC[1][b], SC[2][b], SC[3][b], SC[4][b], SC[5][b], SC[6][b])
        fac = (FA[0][b], FA[1][b], FA[2][b], FA[3][b])
        _ipm._scale_cones(dims, prob, scal, S[b, oc:], Z[b, oc:], work)
        assemble(dims, prob, scal, fac, 1e-30)
        factor(dims, prob, fac, 1e-13, 2e-7, wk)
        q = qst[b].reshape(n)
        for i in range(n):
            RHS[b, i] = -q[i]
        for i in range(len(bvec[b])):
            RHS[b, n + i] = bvec[b, i]
        reduced_solve(dims, prob, scal, fac, RHS[b], OUT[b], wk)
        for i in range(len(bvec[b])):
            DZ[b, i] = 1e-3 * OUT[b, n + i]
            DS[b, i] = -1e-3 * OUT[b, n + i]


@njit(cache=False)
def _run(kid, reps, dims, probs, shared, X, Z, S, SC, FA, RHS, OUT, DZ, DS):
    """``reps`` calls of kernel ``kid`` on every problem."""
    H, nx, nu, nc, npsd, m, nd = dims
    Pst, qst, Ad, Bd, cval, bvec, act, G = probs
    cidx, ccnt = shared
    oc = (H + 1) * nx
    n = (H + 1) * (nu + nx)
    mt = Z.shape[1]
    work = (np.zeros((m, m)), np.zeros((m, m)), np.zeros((m, m)), np.zeros((m, m)),
            np.zeros((m, m)))  # fmt: skip
    wk = workspace(dims)
    e = np.zeros(n + mt)
    px = np.zeros(n)
    rxi = np.zeros(n)
    rzi = np.zeros(mt)
    dsc = np.zeros(mt)
    shift = np.zeros(mt)
    tmp = np.zeros(nd)
    tmp2 = np.zeros(nd)
    acc = 0.0
    for _ in range(reps):
        for b in range(X.shape[0]):
            prob = (Pst[b], qst[b], Ad[b], Bd[b], cidx, ccnt, cval[b], bvec[b], act[b], G[b])
            scal = (SC[0][b], SC[1][b], SC[2][b], SC[3][b], SC[4][b], SC[5][b], SC[6][b])
            fac = (FA[0][b], FA[1][b], FA[2][b], FA[3][b])
            if kid == 0:
                _ipm._scale_cones(dims, prob, scal, S[b, oc:], Z[b, oc:], work)
            elif kid == 1:
                assemble(dims, prob, scal, fac, 1e-30)
            elif kid == 2:
                acc += factor(dims, prob, fac, 1e-13, 2e-7, wk)
            elif kid == 3:
                reduced_solve(dims, prob, scal, fac, RHS[b], OUT[b], wk)
            elif kid == 4:
                acc += kkt_residual(dims, prob, scal, OUT[b], RHS[b], e)
            elif kid == 5:  # the iteration's residuals and norms
                x = X[b]
                px[:] = 0.0
                apply_P(dims, prob, x, px, 1.0)
                rxi[:] = 0.0
                apply_At(dims, prob, Z[b], rxi, -1.0)
                rzi[:] = S[b]
                apply_A(dims, prob, x, rzi, 1.0)
                acc += _ipm._dot(qst[b].reshape(n), x) + _ipm._dot(bvec[b], Z[b])
                acc += _ipm._dot(x, px) + _ipm._ninf(rxi) + _ipm._ninf(rzi) + _ipm._ninf(px)
                acc += _ipm._ninf(x) + _ipm._ninf(Z[b]) + _ipm._ninf(S[b])
            elif kid == 6:
                rzi[:] = 0.0
                apply_A(dims, prob, X[b], rzi, 1.0)
            elif kid == 7:
                acc += _ipm._step_length(
                    dims, prob, scal, S[b, oc:], Z[b, oc:], DS[b, oc:], DZ[b, oc:], 1.0, work, tmp
                )
            elif kid == 8:
                _ipm._corrector(dims, prob, scal, S[b, oc:], Z[b, oc:], DS[b, oc:], DZ[b, oc:],
                                1.0, 1e-3, dsc[oc:], shift[oc:], tmp, tmp2, work)  # fmt: skip
    return acc


KERNELS = ("NT scaling", "assemble", "factor", "Riccati solve", "KKT residual",
           "iterate residuals", "A dx", "step length", "corrector rhs")  # fmt: skip


def kernel_split(cap: list, reps: int, rounds: int) -> dict:
    """CPU seconds of each kernel summed over one call on every captured problem (the fastest
    of ``rounds`` timings of ``reps`` calls), and the calls per iteration."""
    tot = np.zeros(len(KERNELS))
    counts = {"problems": 0, "iterations": 0, "kkt_solves": 0, "kkt_calls": 0}
    for prob, st, _ in cap:
        full = TS.solve_ocp(prob, st, parallel=False, check_convexity=False)
        its = full.iterations
        mid = replace(st, max_iter=max(1, int(its.min()) // 2))
        dims, probs, shared = ocp_ipm._stage_form(prob)
        H, nx, nu, nc, npsd, m, nd = dims
        nb = prob.x0.shape[0]
        n = (H + 1) * (nu + nx)
        mt = (H + 1) * nx + 2 * (H + 1) * nc + H * npsd * nd
        X, Z, S = np.zeros((nb, n)), np.zeros((nb, mt)), np.zeros((nb, mt))
        info = np.zeros((nb, _ipm.NINFO))
        sets = np.append(mid.as_array(), 0.0)
        _ipm.solve_range(dims, probs, shared, sets, X, Z, S, info, 0, nb)
        nn, nnc = 2 * (H + 1) * nc, H * npsd
        SC = (np.zeros((nb, nn)), np.zeros((nb, nn)), np.zeros((nb, nnc, m, m)),
              np.zeros((nb, nnc, m, m)), np.zeros((nb, nnc, m)), np.zeros((nb, nnc, nd, nx)),
              np.zeros((nb, nnc, nd, nd)))  # fmt: skip
        FA = (np.zeros((nb, H + 1, nu + nx, nu + nx)), np.zeros((nb, H, nu, nu)),
              np.zeros((nb, H, nu, nx)), np.zeros((nb, H + 1, nx, nx)))  # fmt: skip
        RHS, OUT = np.zeros((nb, n + mt)), np.zeros((nb, n + mt))
        DZ, DS = np.zeros((nb, mt)), np.zeros((nb, mt))
        args = (dims, probs, shared, X, Z, S, SC, FA, RHS, OUT, DZ, DS)
        _prepare(*args)
        for kid in range(len(KERNELS)):
            _run(kid, 1, *args)
            best = np.inf
            for _ in range(rounds):
                c0 = time.process_time()
                _run(kid, reps, *args)
                best = min(best, time.process_time() - c0)
            tot[kid] += best / reps
        counts["problems"] += nb
        counts["iterations"] += int(its.sum())
        counts["kkt_solves"] += int(full.kkt_solves.sum())
        # Newton systems solved with refinement: two per iteration and one at the start
        counts["kkt_calls"] += int(2 * its.sum() + nb)
    return {"per_problem_call": tot, **counts}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--capture", type=Path, default=DEFAULT_CAPTURE)
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--kernel-reps", type=int, default=10)
    ap.add_argument("--kernel-rounds", type=int, default=3)
    args = ap.parse_args()
    if args.capture.exists():
        with open(args.capture, "rb") as fh:
            cap = pickle.load(fh)
    else:
        print(f"capturing {args.steps} steps at {args.agents} agents to {args.capture}")
        cap = capture(args.capture, args.agents, args.steps)
    p0 = cap[0][0]
    t0 = time.perf_counter()
    TS.solve_ocp(p0, cap[0][1], parallel=False)
    print(f"compile or cache load: {time.perf_counter() - t0:.1f} s wall")
    print(f"{len(cap)} batches, {sum(len(p.x0) for p, _, _ in cap)} problems, dims {p0.dims}")
    print(f"load average {os.getloadavg()[0]:.2f}")
    whole = {}
    for label, par in (("single thread", False), ("default (threads)", None)):
        r = whole_solves(cap, par, args.reps)
        whole[label] = r
        print(f"{label:18s}: {1e3 * r['cpu'] / r['problems']:.3f} ms CPU per problem, "
              f"{1e6 * r['cpu'] / r['iterations']:.1f} us per iteration, "
              f"{r['iterations'] / r['problems']:.2f} iterations, "
              f"{r['kkt_solves'] / r['iterations']:.3f} Riccati solves per iteration")  # fmt: skip
    k = kernel_split(cap, args.kernel_reps, args.kernel_rounds)
    it = k["iterations"]
    refine = k["kkt_solves"] - it - k["kkt_calls"]  # beyond the one solve of each system
    calls = np.array([1.0, 1.0, 1.0, k["kkt_solves"] / it, (k["kkt_calls"] + refine) / it,
                      1.0, 2.0, 2.0, 1.0])  # fmt: skip
    # kernel time per iteration: per-problem call time x calls per iteration of that problem
    per_call = k["per_problem_call"] / k["problems"]
    per_it = per_call * calls
    meas = whole["single thread"]["cpu"] / whole["single thread"]["iterations"]
    print(f"refinement steps: {refine / k['kkt_calls']:.3f} per refined system")
    print(f"{'kernel':18s} {'us/call':>8s} {'calls/it':>8s} {'us/it':>8s} {'share':>6s}")
    for name, c, n, t in zip(KERNELS, per_call, calls, per_it, strict=True):
        print(f"{name:18s} {1e6 * c:8.2f} {n:8.3f} {1e6 * t:8.2f} {t / meas:6.1%}")
    other = meas - per_it.sum()
    print(f"{'other':18s} {'':8s} {'':8s} {1e6 * other:8.2f} {other / meas:6.1%}")
    print(f"{'measured iteration':18s} {'':8s} {'':8s} {1e6 * meas:8.2f}")


if __name__ == "__main__":
    main()
