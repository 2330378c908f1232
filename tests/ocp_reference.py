"""Independent references for the OCP interior-point solver's tests: the same problem written
in cvxpy from its mathematical statement (matrices, not svec) and solved by Clarabel, and the
KKT conditions evaluated in plain numpy."""

from __future__ import annotations

import cvxpy as cp
import numpy as np

from trajopt.solvers import OCPProblem, smat


def cvxpy_solve(p: OCPProblem, b: int = 0) -> dict:
    """Problem ``b`` of the batch in cvxpy (the LMIs as matrix inequalities), solved by
    Clarabel."""
    d = p.dims
    H, nx, nu, nc, ncone = d["horizon"], d["nx"], d["nu"], d["nc"], d["ncone"]
    x = cp.Variable((H + 1, nx))
    u = cp.Variable((H, nu))
    cost = 0
    cons = [x[0] == p.x0[b]]
    for k in range(H):
        Pk = np.block([[p.R[b, k], p.S[b, k]], [p.S[b, k].T, p.Q[b, k]]])
        Pk = 0.5 * (Pk + Pk.T)
        zk = cp.hstack([u[k], x[k]])
        cost += 0.5 * cp.quad_form(zk, cp.psd_wrap(Pk)) + p.q[b, k] @ x[k] + p.r[b, k] @ u[k]
        cons.append(x[k + 1] == p.A[b, k] @ x[k] + p.B[b, k] @ u[k] + p.b[b, k])
    cost += 0.5 * cp.quad_form(x[H], cp.psd_wrap(p.Q[b, H])) + p.q[b, H] @ x[H]
    for k in range(H + 1):
        if nc == 0:
            break
        row = p.C[b, k] @ x[k] + (p.D[b, k] @ u[k] if k < H else 0)
        for i in range(nc):
            if np.isfinite(p.hi[b, k, i]):
                cons.append(row[i] <= p.hi[b, k, i])
            if np.isfinite(p.lo[b, k, i]):
                cons.append(row[i] >= p.lo[b, k, i])
    F0m = smat(p.F0[b])  # (H, ncone, m, m)
    Fm = smat(np.swapaxes(p.F[b], -1, -2))  # (H, ncone, nx, m, m)
    for k in range(1, H + 1):
        for c in range(ncone):
            M = F0m[k - 1, c] + sum(x[k, i] * Fm[k - 1, c, i] for i in range(nx))
            cons.append(0.5 * (M + M.T) >> 0)
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver=cp.CLARABEL)
    return {"status": prob.status, "objective": prob.value, "x": x.value, "u": u.value}


def kkt_residuals(p: OCPProblem, sol, b: int = 0) -> dict:
    """Stationarity, primal feasibility, complementarity and dual cone membership of problem
    ``b``'s solution, from the problem statement (not the solver's internal form)."""
    H = p.dims["horizon"]
    x, u, y = sol.x[b], sol.u[b], sol.y[b]
    gx = np.einsum("kij,kj->ki", p.Q[b], x) + p.q[b]
    gu = np.einsum("kij,kj->ki", p.R[b], u) + p.r[b]
    gx[:H] += np.einsum("kji,kj->ki", p.S[b], u)
    gu += np.einsum("kij,kj->ki", p.S[b], x[:H])
    # dynamics rows x_{k+1} - A x_k - B u_k - b = 0 with duals y[k+1]; x_0 - x0 = 0 with y[0]
    gx += y
    gx[:H] -= np.einsum("kji,kj->ki", p.A[b], y[1:])
    gu -= np.einsum("kji,kj->ki", p.B[b], y[1:])
    lam = sol.dual_hi[b] - sol.dual_lo[b]
    gx += np.einsum("kji,kj->ki", p.C[b], lam)
    gu += np.einsum("kji,kj->ki", p.D[b], lam[:H])
    gx[1:] -= np.einsum("kcti,kct->ki", p.F[b], sol.lmi_dual[b])
    row = np.einsum("kij,kj->ki", p.C[b], x)
    row[:H] += np.einsum("kij,kj->ki", p.D[b], u)
    dyn = x[1:] - np.einsum("kij,kj->ki", p.A[b], x[:H]) - np.einsum("kij,kj->ki", p.B[b], u)
    dyn -= p.b[b]
    viol = np.maximum(np.nan_to_num(row - p.hi[b], neginf=0.0), 0).max(initial=0)
    viol = max(viol, np.maximum(np.nan_to_num(p.lo[b] - row, posinf=0.0), 0).max(initial=0))
    fin_hi, fin_lo = np.isfinite(p.hi[b]), np.isfinite(p.lo[b])
    gap_hi = np.where(fin_hi, sol.dual_hi[b] * (np.where(fin_hi, p.hi[b], 0.0) - row), 0.0)
    gap_lo = np.where(fin_lo, sol.dual_lo[b] * (row - np.where(fin_lo, p.lo[b], 0.0)), 0.0)
    lmi = smat(p.F0[b] + np.einsum("kcti,ki->kct", p.F[b], x[1:]))
    Zm = smat(sol.lmi_dual[b])
    lmi_gap = np.einsum("kcij,kcji->kc", lmi, Zm) if lmi.size else np.zeros(0)
    eig_s = np.linalg.eigvalsh(lmi).min(initial=np.inf) if lmi.size else np.inf
    eig_z = np.linalg.eigvalsh(Zm).min(initial=np.inf) if Zm.size else np.inf
    return {
        "stationarity": max(np.abs(gx).max(), np.abs(gu).max()),
        "dynamics": np.abs(dyn).max(),
        "x0": np.abs(x[0] - p.x0[b]).max(),
        "row_violation": viol,
        "complementarity": max(
            np.abs(gap_hi).max(initial=0),
            np.abs(gap_lo).max(initial=0),
            np.abs(lmi_gap).max(initial=0),
        ),  # fmt: skip
        "dual_sign": min(sol.dual_hi[b].min(initial=0), sol.dual_lo[b].min(initial=0)),
        "lmi_min_eig": eig_s,
        "dual_lmi_min_eig": eig_z,
    }
