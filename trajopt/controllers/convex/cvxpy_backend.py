"""The readable reference backend of ConvexMPC: the program written once in cvxpy (DPP).

Every row of ``docs/formulation.md`` section 10 appears here as a cvxpy constraint, in the
variables of the paper: a PSD ``Z`` per agent and stage with ``tr Z = 1`` and ``X = A(Z)``
(eqs. (26)-(29)). The problem is parametrised (DPP), compiled once per program structure and
re-solved with new parameter values by Clarabel through cvxpy. The direct backend
(:mod:`.clarabel_backend`) solves the same program without cvxpy's canonicalisation;
``tests/test_fast.py`` checks that both are the same program.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import cvxpy as cp
import numpy as np
from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import CLARABEL

from trajopt.controllers.convex.backend import Attempt, status_word
from trajopt.controllers.convex.model import (
    Plan,
    ProgramSpec,
    StepData,
    separation_price,
    separation_slack,
)
from trajopt.lift import basis, lift_of, project

Array = np.ndarray
_EQUALITIES = (cp.constraints.Zero, cp.constraints.Equality)


def _vee_expr(M: cp.Expression) -> cp.Expression:
    """vee of the skew part of a 3 x 3 cvxpy expression."""
    return 0.5 * cp.hstack([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])


class _Stack:
    """One cvxpy Parameter holding ``count`` equally shaped blocks: a few large parameters make the
    DPP re-solve far cheaper than thousands of small ones (each assignment is validated)."""

    def __init__(self, count: int, shape: tuple[int, ...]) -> None:
        self.shape = shape
        if len(shape) == 2:
            self.param = cp.Parameter((count * shape[0], shape[1]))
        else:
            self.param = cp.Parameter(count * (shape[0] if shape else 1))

    def __getitem__(self, idx: int) -> cp.Expression:
        if not self.shape:
            return self.param[idx]
        r = self.shape[0]
        return self.param[idx * r : (idx + 1) * r]

    def set(self, values: Array) -> None:
        self.param.value = np.asarray(values, dtype=float).reshape(self.param.shape)


class _TrajoptClarabel(CLARABEL):
    """cvxpy's Clarabel interface that also keeps Clarabel's own status word in
    :attr:`last_word` (cvxpy's status map sends several words to one and raises on
    ``NumericalError`` and ``InsufficientProgress`` before returning)."""

    def __init__(self) -> None:
        super().__init__()
        self.last_word: str | None = None

    def name(self) -> str:
        return "TRAJOPT_CLARABEL"  # a custom solver must not reuse a built-in name

    def invert(self, solution: Any, inverse_data: Any) -> Any:
        self.last_word = status_word(solution.status)
        return super().invert(solution, inverse_data)


class CvxpyBackend:
    """ConvexMPC's program as a DPP cvxpy problem solved by Clarabel (the reference).

    Examples
    --------
    >>> from trajopt import scenario as S
    >>> from trajopt.controllers import ConvexMPC
    >>> c = ConvexMPC(horizon=1, backend="cvxpy")
    >>> c.reset(S.paper_rigid(0))
    >>> type(c.program).__name__, c.program.prob.is_dcp(dpp=True)
    ('CvxpyBackend', True)
    """

    def __init__(self, spec: ProgramSpec) -> None:
        self.spec = spec
        self.data: StepData | None = None
        self.solver = _TrajoptClarabel()
        self._build(spec)

    def _build(self, s: ProgramSpec) -> None:
        n, H, eps = s.n, s.horizon, s.eps
        edges = s.edges
        m = len(edges)
        A = basis(3)
        Bf = np.zeros((9, 16))
        for a in range(3):
            for b in range(3):
                Bf[3 * a + b] = A[a, b].reshape(-1, order="F")
        Z = [[cp.Variable((4, 4), PSD=True) for _ in range(n)] for _ in range(H)]
        xv = [[Bf @ cp.vec(Z[k][i], order="F") for i in range(n)] for k in range(H)]  # vec(X)
        X = [[cp.reshape(xv[k][i], (3, 3), order="C") for i in range(n)] for k in range(H)]
        v = cp.Variable((H, 3 * n))
        w = cp.Variable((H, 3 * n))
        p = cp.Variable((H, 3 * n))
        par: dict[str, Any] = {
            "R": _Stack((H + 1) * n, (3, 3)),  # nominal attitudes, block k * n + i
            "c": _Stack(H * n, (3,)),
            "t": _Stack(H * n, ()),
            "vbar": _Stack(H * n, (3,)),
            "d": _Stack(H * n, (3,)),
            "p0": cp.Parameter(3 * n),
            "lin": _Stack(H * n, (9,)),  # linear cost on vec(X), block k * n + i
            "J": _Stack(H * m, (3, 3)),  # block k * m + e
            "K": _Stack(H * m, (3, 9)),
            "r": _Stack(H * m, (3,)),
        }
        second = s.attitude_model == "second_order"
        if second:
            par["sym"] = _Stack(H * n, (3, 3))  # symmetric part of Rbar_k^T Rbar_{k+1}
        Rb, c, t, vb, d = par["R"], par["c"], par["t"], par["vbar"], par["d"]
        lin, J, K, r = par["lin"], par["J"], par["K"], par["r"]
        cons = [cp.trace(Z[k][i]) == 1 for k in range(H) for i in range(n)]
        for k in range(H):
            for i in range(n):
                sl = slice(3 * i, 3 * i + 3)
                # attitude: chordal linearised exp map, vee(X_k^T X_{k+1}) = eps omega_k, and the
                # step's angle bound tr(X_k^T X_{k+1}) >= 1 + 2 cos(theta_max), both linearised
                M = Rb[k * n + i].T @ X[k][i]
                if k > 0:
                    M = M + X[k - 1][i].T @ Rb[(k + 1) * n + i]
                lhs = _vee_expr(M)
                tr = cp.trace(M)
                if k > 0:
                    lhs = lhs - c[k * n + i]
                    tr = tr - t[k * n + i]
                cons.append(lhs == eps * w[k, sl])
                cons.append(tr >= s.cos_floor)
                if second:
                    # second-order exp map: sym(M) = I + eps^2/2 (W - tr(W) I) with
                    # [[W, omega], [omega^T, 1]] >= 0 (Schur: W >= omega omega^T)
                    S = 0.5 * (M + M.T)
                    if k > 0:
                        S = S - par["sym"][k * n + i]
                    N = (2.0 / eps**2) * (S - np.eye(3))
                    W = N - 0.5 * cp.trace(N) * np.eye(3)
                    wk = cp.reshape(w[k, sl], (3, 1), order="C")
                    cons.append(cp.bmat([[W, wk], [wk.T, np.ones((1, 1))]]) >> 0)
                # positions: linearised p_{k+1} = p_k + eps R_k v_k
                prev = par["p0"][sl] if k == 0 else p[k - 1, sl]
                step = eps * (Rb[k * n + i] @ v[k, sl])
                if k > 0:
                    step = step + eps * (X[k - 1][i] @ vb[k * n + i]) - d[k * n + i]
                cons.append(p[k, sl] == prev + step)
        # trust region of the sequential linearisation: stay near the nominal positions
        par["pbar"] = cp.Parameter(H * 3 * n)
        par["rho"] = cp.Parameter(H * 3 * n, nonneg=True)
        cons.append(cp.abs(cp.vec(p, order="C") - par["pbar"]) <= par["rho"])
        # separation, convex and conservative (gbar^T (p_i - p_j) <= |p_i - p_j|), exact penalty
        pairs = s.pairs
        sep_cost = 0
        sigma = None
        if len(pairs):
            par["gq"] = _Stack(H * len(pairs), (3,))
            par["dsafe"] = cp.Parameter(H * len(pairs), nonneg=True)
            par["sep_price"] = cp.Parameter(H * len(pairs), nonneg=True)
            sigma = cp.Variable(H * len(pairs), nonneg=True)
            sep = [
                par["gq"][k * len(pairs) + q] @ (p[k, 3 * i : 3 * i + 3] - p[k, 3 * j : 3 * j + 3])
                for k in range(H)
                for q, (i, j) in enumerate(pairs)
            ]
            cons.append(cp.hstack(sep) >= par["dsafe"] - sigma)
            sep_cost = par["sep_price"] @ sigma
        cons += [cp.abs(v) <= s.v_max] if np.isfinite(s.v_max) else []
        cons += [cp.abs(w) <= s.omega_max] if np.isfinite(s.omega_max) else []
        if s.fix_positions:
            cons.append(v == 0)
        L1 = np.linalg.cholesky(s.W1)
        L2 = np.linalg.cholesky(s.W2)
        energy = 0.5 * (
            cp.sum_squares(v @ np.kron(np.eye(n), L1)) + cp.sum_squares(w @ np.kron(np.eye(n), L2))
        )
        # bearing term, one form for every model (model.bearing_model_data):
        #   sum_i <lin_i, vec(X_i)> + 1/2 sum_e |r_e - J_e (p_i - p_j) - K_e vec(X_i)|^2
        att = 0
        res = []
        for k in range(H):
            for i in range(n):
                att = att + lin[k * n + i] @ xv[k][i]
            for e, (i, j) in enumerate(edges):
                pi = p[k, 3 * i : 3 * i + 3]
                ex = J[k * m + e] @ pi
                if s.coupling == "joint":
                    ex = ex - J[k * m + e] @ p[k, 3 * j : 3 * j + 3]
                if s.bearing_model != "split":
                    ex = ex + K[k * m + e] @ xv[k][i]
                res.append(r[k * m + e] - ex)
        objective = att + 0.5 * cp.sum_squares(cp.hstack(res)) + energy + sep_cost
        evar = eexpr = None
        if s.terminal == "lqr":
            # terminal cost 1/2 e_H^T M e_H with e_H = b - b* = -(stage-H residual), M = LM LM^T
            LM = cp.Parameter((3 * m, 3 * m))
            evar = cp.Variable(3 * m)
            eexpr = -res[-1] if m == 1 else -cp.hstack(res[-m:])
            cons.append(evar == eexpr)
            objective = objective + 0.5 * cp.sum_squares(LM.T @ evar)
            par["LM"] = LM
        prob = cp.Problem(cp.Minimize(objective), cons)
        if not prob.is_dcp(dpp=True):  # pragma: no cover - a construction error, not a user error
            raise RuntimeError("ConvexMPC program is not DPP")
        self.prob, self.Z, self.v, self.w, self.p = prob, Z, v, w, p
        self.sigma, self.e, self.e_expr, self.params = sigma, evar, eexpr, par

    # ------------------------------------------------------------------ data
    def fill(self, d: StepData) -> None:
        """Assign one step's data to the parameters."""
        self.data = d
        par = self.params
        par["p0"].value = d.p0.reshape(-1)
        par["pbar"].value = d.pbar.reshape(-1)
        par["rho"].value = np.repeat(d.rho, 3 * self.spec.n)
        par["R"].set(d.R)
        par["c"].set(d.c)
        par["t"].set(d.t)
        if "sym" in par:
            assert d.sym is not None
            par["sym"].set(d.sym)
        par["vbar"].set(d.vbar)
        par["d"].set(d.d)
        par["lin"].set(d.lin)
        par["J"].set(d.J)
        par["K"].set(d.K)
        par["r"].set(d.r)
        if d.gq is not None and "gq" in par:
            par["gq"].set(d.gq)
            H = self.spec.horizon
            par["dsafe"].value = np.tile(d.dsafe, H)
            par["sep_price"].value = np.tile(
                separation_price(self.spec.separation_penalty, d.dsafe), H
            )
        if d.LM is not None:
            par["LM"].value = d.LM

    def kkt_matrix(self) -> None:
        """None: cvxpy owns the conic form this backend's solver sees."""
        return None

    # ------------------------------------------------------------------ solve
    def solve(self, settings: Mapping[str, Any]) -> Attempt:
        """Solve through cvxpy with Clarabel ``settings``.

        ``warm_start=False``: cvxpy would otherwise reuse the cached Clarabel settings of the
        previous solve, so that a retry's looser tolerances leaked into later steps. cvxpy
        raises ``SolverError`` on Clarabel's ``NumericalError`` and ``InsufficientProgress``:
        that is an attempt with status ``solver_error`` and Clarabel's word kept.
        """
        self.solver.last_word = None
        try:
            with warnings.catch_warnings():  # optimal_inaccurate is recorded per step instead
                warnings.filterwarnings("ignore", message="Solution may be inaccurate")
                self.prob.solve(solver=self.solver, warm_start=False, **settings)
        except cp.error.SolverError as exc:
            return Attempt(
                status="solver_error",
                solver_word=self.solver.last_word,
                error=f"{type(exc).__name__}: {' '.join(str(exc).split())}",
            )
        status = str(self.prob.status)
        st = self.prob.solver_stats
        plan = objective = None
        if status in ("optimal", "optimal_inaccurate") and self.v.value is not None:
            plan = self._solution()
            objective = float(self.prob.value)
        return Attempt(
            status=status,
            solver_word=self.solver.last_word,
            iterations=int(st.num_iters) if st and st.num_iters is not None else -1,
            solve_time=float(st.solve_time) if st and st.solve_time else float("nan"),
            plan=plan,
            objective=objective,
        )

    def _solution(self) -> Plan:
        H, n = self.spec.horizon, self.spec.n
        Zv = np.array([[z.value for z in row] for row in self.Z])
        return Plan(
            v=self.v.value.reshape(H, n, 3).copy(),
            omega=self.w.value.reshape(H, n, 3).copy(),
            p=self.p.value.reshape(H, n, 3).copy(),
            X=project(Zv),
            sigma=None if self.sigma is None else np.array(self.sigma.value, dtype=float),
        )

    # ------------------------------------------------------------------ points
    def _evaluate(self, plan: Plan, what: Any) -> Any:
        """``what()`` with the variables set to a point (then restored). ``save_value``: a
        solver's point may sit 1e-10 outside a cone, which ``.value`` would reject."""
        H, n = self.spec.horizon, self.spec.n
        saved = {x: x.value for x in self.prob.variables()}
        try:
            Zp = lift_of(np.asarray(plan.X, dtype=float))
            for k, row in enumerate(self.Z):
                for i, z in enumerate(row):
                    z.save_value(Zp[k, i])
            self.v.save_value(np.reshape(plan.v, (H, 3 * n)))
            self.w.save_value(np.reshape(plan.omega, (H, 3 * n)))
            self.p.save_value(np.reshape(plan.p, (H, 3 * n)))
            if self.sigma is not None:
                sigma = plan.sigma
                if sigma is None:
                    assert self.data is not None
                    sigma = separation_slack(
                        self.data, self.spec.pairs, np.reshape(plan.p, (H, n, 3))
                    )
                self.sigma.save_value(np.reshape(sigma, -1))
            if self.e is not None:  # the terminal error follows the point's residual
                self.e.save_value(np.asarray(self.e_expr.value).reshape(self.e.shape))
            return what()
        finally:
            for x, val in saved.items():
                x.save_value(val)

    def objective(self, plan: Plan) -> float:
        """The objective of a point, through cvxpy's own expressions."""
        return self._evaluate(plan, lambda: float(self.prob.objective.value))

    def violations(self, plan: Plan) -> dict[str, float]:
        """Largest violation of the equality and inequality constraints by a point, and of the
        PSD cones of its lifted attitudes (cvxpy's own ``violation()`` of each constraint)."""

        def measure() -> dict[str, float]:
            out = {"equality": 0.0, "inequality": 0.0}
            for con in self.prob.constraints:
                kind = "equality" if isinstance(con, _EQUALITIES) else "inequality"
                out[kind] = max(out[kind], float(np.max(con.violation(), initial=0.0)))
            return out

        out = self._evaluate(plan, measure)
        lam = np.linalg.eigvalsh(lift_of(np.asarray(plan.X, dtype=float)))[..., 0]
        out["psd"] = float(np.maximum(-lam, 0.0).max(initial=0.0))
        return out


__all__ = ["CvxpyBackend"]
