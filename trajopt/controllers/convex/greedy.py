"""GreedyRelaxation: the paper's per-step convex law, eq. (19), in its closest well-posed reading.

At every step one convex program over all agents (eq. (19) sums over every edge), about the
current state ``(p, R)``, in the variables ``X_i = A(Z_i)`` (the next attitude, a point of
conv(SO(3)), eqs. (26)-(29)), ``omega_i`` and ``v_i``::

    min  sum_ij -<gbar_ij b*_ij^T, X_i>                          alignment, eqs. (11), (19)
         + 1/2 sum_ij |rbar_ij - eps J_ij (R_i v_i - R_j v_j)|^2   position term (see below)
         + sum_i 1/2 <W1 v_i, v_i> + 1/2 <W2 omega_i, omega_i>     energy, eq. (17)
    s.t. Z_i >= 0, tr Z_i = 1                                      the lift, eq. (19)
         vee(R_i^T X_i) = eps omega_i                              tangent part of eq. (23)
         tr(R_i^T X_i) >= 1 + 2 cos(theta_max)                     rotation bound
         |v_i|_inf <= v_max, |omega_i|_inf <= omega_max            the scenario's input box

with ``gbar_ij`` the current direction of ``p_i - p_j``, ``rbar = b* - R_i^T gbar`` and
``J = R_i^T P(gbar) / |p_i - p_j|``. The inputs go to the plant (``docs/formulation.md`` section 9
lists every deviation from the printed eq. (19) and why it is forced):

* the energy is subtracted from the maximised alignment (the printed ``+`` is unbounded);
* ``Z(k+1) = Z(k) + eps A^dagger(hat(omega))`` is infeasible for almost every ``omega != 0``;
  the first-order step is imposed on its tangent (skew) part only, and since ``vee`` of a
  rotation by pi vanishes that row alone lets ``X`` turn by pi at ``omega = 0``: the rotation
  bound (``theta_max = eps sqrt(3) omega_max``, the largest angle one bounded step turns) ties
  ``X`` to the rotation ``omega`` makes;
* ``A^dagger`` of a vector is undefined, and the printed objective has no position term besides
  the energy (``v = 0`` would be optimal): the Gauss-Newton residual of the same bearing cost in
  the positions is added, with no attitude-position coupling (that coupling is ConvexMPC's).

No trust region on positions and no separation rows: the program is feasible (``X = R``,
``omega = 0``, ``v = 0``) and bounded without them. The program is assembled once per scenario
structure directly in Clarabel's standard form (``backend="fast"``); ``backend="cvxpy"`` is the
readable DPP reference of the same program.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from trajopt.controllers.convex.backend import STATUS_MAP, status_word
from trajopt.controllers.convex.clarabel_backend import BASE_SETTINGS, lift_rows
from trajopt.controllers.convex.model import (
    Plan,
    bearing_model_data,
    cos_floor,
    tightness,
    vee_of_rt,
)
from trajopt.controllers.convex.mpc import CLARABEL_SETTINGS, RETRY_SETTINGS
from trajopt.errors import InputError, recordable_error
from trajopt.lift import basis
from trajopt.scenario import Scenario
from trajopt.simulate import State

Array = np.ndarray

GREEDY_BACKENDS = ("fast", "clarabel", "cvxpy")


class GreedyData:
    """The numbers of one step's program about the current state (shared by both backends).

    ``lin (n, 9)``: ``-vec(C_i)``, ``C_i = sum_j gbar_ij b*_ij^T`` (row-major vec);
    ``V (n, 3, 9)``: ``vee(R_i^T X_i) = V_i vec(X_i)``; ``Rvec (n, 9)``: ``tr(R_i^T X_i) =
    Rvec_i . vec(X_i)``; ``r (m, 3)`` and ``Mi, Mj (m, 3, 3)``: the position residual of edge
    ``(i, j)`` is ``r - Mi v_i - Mj v_j``.
    """

    def __init__(self, scenario: Scenario, positions: Array, rotations: Array) -> None:
        s = scenario
        e = s.edges
        lin, J, _, r = bearing_model_data(
            "split", positions[None], rotations[None], e, s.desired_bearings, s.n
        )
        self.lin = lin[0]
        self.r = r[0]
        JR = np.einsum("eab,ebc->eac", J[0], rotations[e[:, 0]])
        JRj = np.einsum("eab,ebc->eac", J[0], rotations[e[:, 1]])
        self.Mi = s.step * JR
        self.Mj = -s.step * JRj
        self.V = vee_of_rt(rotations)
        self.Rvec = rotations.reshape(s.n, 9)
        self.rotations = rotations
        self.positions = positions


def greedy_objective(s: Scenario, d: GreedyData, X: Array, omega: Array, v: Array) -> float:
    """The program's objective at any point ``X (n, 3, 3)``, ``omega, v (n, 3)``."""
    e = s.edges
    res = (
        d.r - np.einsum("eab,eb->ea", d.Mi, v[e[:, 0]]) - np.einsum("eab,eb->ea", d.Mj, v[e[:, 1]])
    )
    energy = 0.5 * np.einsum("na,ab,nb->", v, s.W1, v) + 0.5 * np.einsum(
        "na,ab,nb->", omega, s.W2, omega
    )
    return float(np.sum(d.lin * X.reshape(s.n, 9)) + 0.5 * np.sum(res * res) + energy)


class _FastProgram:
    """The program in Clarabel's form ``min 1/2 x'Px + q'x, Ax + s = b, s in K``, built once.

    ``x = [vec X_i (9n), omega (3n), v (3n), y (3m)]`` with the residuals ``y = r - Mi v_i - Mj
    v_j`` as variables, so ``P`` is constant (block diagonal) and a step refills only ``q``,
    ``b`` and the values of ``A`` (its pattern is fixed). Rows: zero cone (tangent rows 3n,
    residual rows 3m), nonnegative cone (rotation bound n, boxes), ``n`` PSD cones of size 4.
    """

    def __init__(self, s: Scenario) -> None:
        import clarabel

        n, m, e = s.n, len(s.edges), s.edges
        self.n, self.m = n, m
        iX = np.arange(9 * n).reshape(n, 9)
        iw = 9 * n + np.arange(3 * n).reshape(n, 3)
        iv = 12 * n + np.arange(3 * n).reshape(n, 3)
        iy = 15 * n + np.arange(3 * m).reshape(m, 3)
        self.iX, self.iw, self.iv = iX, iw, iv
        self.nx = 15 * n + 3 * m
        rows: list[Array] = []
        cols: list[Array] = []
        const: list[Array | None] = []  # None: filled per step
        self._pieces: list[int] = []  # sizes of the per-step pieces, in order

        def add(r: Array, c: Array, vals: Array | None = None) -> None:
            r, c = np.broadcast_arrays(np.asarray(r), np.asarray(c))
            rows.append(r.ravel())
            cols.append(c.ravel())
            const.append(None if vals is None else np.broadcast_to(vals, r.shape).ravel())

        # zero cone: tangent rows V_i vec(X_i) - eps omega_i = 0
        ra = np.arange(3 * n).reshape(n, 3)
        add(ra[:, :, None], iX[:, None, :])
        add(ra, iw, -s.step)
        # residual rows y_e + Mi v_i + Mj v_j = r_e
        rr = 3 * n + np.arange(3 * m).reshape(m, 3)
        add(rr, iy, 1.0)
        add(rr[:, :, None], iv[e[:, 0]][:, None, :])
        add(rr[:, :, None], iv[e[:, 1]][:, None, :])
        nz = 3 * n + 3 * m
        # nonnegative cone: rotation bound -tr(R_i^T X_i) <= -cos_floor, then the boxes
        rt = nz + np.arange(n)
        add(rt[:, None], iX)
        b = [np.zeros(nz), np.full(n, -cos_floor(s.step, s.omega_max))]
        nn = n
        for idx, bound in ((iw, s.omega_max), (iv, s.v_max)):
            if np.isfinite(bound):
                k = idx.size
                rb = nz + nn + np.arange(2 * k)
                add(rb[:k], idx.ravel(), 1.0)
                add(rb[k:], idx.ravel(), -1.0)
                b.append(np.full(2 * k, float(bound)))
                nn += 2 * k
        # PSD cones: s = svec(L(X_i)) = c0 + G vec(X_i)
        G, c0 = lift_rows()
        rp = nz + nn + np.arange(10 * n).reshape(n, 10)
        add(rp[:, :, None], iX[:, None, :], np.broadcast_to(-G, (n, 10, 9)))
        b.append(np.tile(c0, n))
        self.b0 = np.concatenate(b)
        self.nrows = nz + nn + 10 * n
        r_all, c_all = np.concatenate(rows), np.concatenate(cols)
        self._order = np.lexsort((r_all, c_all))
        self._slots = [len(x) for x in rows]
        self._const = const
        self.indices = r_all[self._order]
        self.indptr = np.searchsorted(c_all[self._order], np.arange(self.nx + 1))
        self.cones = [
            clarabel.ZeroConeT(nz),
            clarabel.NonnegativeConeT(nn),
            *[clarabel.PSDTriangleConeT(4) for _ in range(n)],
        ]
        # P: W2 on each omega_i, W1 on each v_i, I on y (upper triangle)
        blocks = [sp.csc_matrix((9 * n, 9 * n))]
        blocks += [sp.kron(sp.eye(n), sp.csc_matrix(np.asarray(s.W2, dtype=float)))]
        blocks += [sp.kron(sp.eye(n), sp.csc_matrix(np.asarray(s.W1, dtype=float)))]
        blocks += [sp.eye(3 * m)]
        self.P = sp.triu(sp.block_diag(blocks, format="csc"), format="csc")
        self.e = e
        self._solver: Any = None
        self._opts: dict[str, Any] | None = None
        self.q = np.zeros(self.nx)
        self.b = self.b0.copy()
        self.A_data = np.zeros(len(self.indices))

    def fill(self, d: GreedyData) -> None:
        """Set ``q``, ``b`` and the values of ``A`` from one step's data."""
        var = iter([d.V, d.Mi, d.Mj, -d.Rvec])
        vals = [v if v is not None else np.asarray(next(var)).ravel() for v in self._const]
        self.A_data = np.concatenate(vals)[self._order]
        self.q = np.zeros(self.nx)
        self.q[self.iX.ravel()] = d.lin.ravel()
        self.b = self.b0.copy()
        self.b[3 * self.n : 3 * self.n + 3 * self.m] = d.r.ravel()

    def A(self) -> sp.csc_matrix:
        """The constraint matrix of the last fill."""
        return sp.csc_matrix((self.A_data, self.indices, self.indptr), (self.nrows, self.nx))

    def solve(self, settings: dict[str, Any]) -> tuple[str, str, int, float, Array | None]:
        """Status, Clarabel's word, iterations, solve time and ``(X, omega, v)`` (or None)."""
        import clarabel

        opts = {**BASE_SETTINGS, **settings}
        st = clarabel.DefaultSettings()
        for k, v in opts.items():
            setattr(st, k, v)
        try:
            if self._solver is None or opts != self._opts:
                self._solver = clarabel.DefaultSolver(
                    self.P, self.q, self.A(), self.b, self.cones, st
                )
                self._opts = opts
            else:
                self._solver.update(q=self.q, A=self.A_data, b=self.b)
            sol = self._solver.solve()
        except BaseException as exc:  # a Rust panic surfaces as pyo3's PanicException
            if not recordable_error(exc):
                raise
            self._solver, self._opts = None, None
            raise RuntimeError(f"Clarabel: {type(exc).__name__}: {exc}") from None
        word = status_word(sol.status)
        status = STATUS_MAP.get(word, "solver_error")
        out = None
        if status in ("optimal", "optimal_inaccurate"):
            x = np.asarray(sol.x, dtype=float)
            out = (x[self.iX].reshape(self.n, 3, 3), x[self.iw], x[self.iv])
        return status, word, int(sol.iterations), float(sol.solve_time), out


class _CvxpyProgram:
    """The same program written in cvxpy with the lift ``X_i = A(Z_i)``, ``Z_i >= 0``,
    ``tr Z_i = 1`` (DPP: compiled once, the step's numbers are parameters)."""

    def __init__(self, s: Scenario) -> None:
        import cvxpy as cp

        n, m, e = s.n, len(s.edges), s.edges
        self.n = n
        A = basis(3).reshape(9, 16)  # vec(X)_j = <A_j, Z>
        self.Z = [cp.Variable((4, 4), PSD=True) for _ in range(n)]
        self.X = [A @ cp.vec(Z, order="C") for Z in self.Z]
        self.w = cp.Variable((n, 3))
        self.v = cp.Variable((n, 3))
        self.lin = cp.Parameter((n, 9))
        self.V = [cp.Parameter((3, 9)) for _ in range(n)]
        self.Rvec = cp.Parameter((n, 9))
        self.r = cp.Parameter(3 * m)
        self.M = cp.Parameter((3 * m, 3 * n))
        W1, W2 = np.linalg.cholesky(s.W1), np.linalg.cholesky(s.W2)
        cf = cos_floor(s.step, s.omega_max)
        cons = []
        for i in range(n):
            cons += [cp.trace(self.Z[i]) == 1, self.V[i] @ self.X[i] == s.step * self.w[i]]
            cons += [self.Rvec[i] @ self.X[i] >= cf]
        if np.isfinite(s.omega_max):
            cons.append(cp.abs(self.w) <= s.omega_max)
        if np.isfinite(s.v_max):
            cons.append(cp.abs(self.v) <= s.v_max)
        align = sum(self.lin[i] @ self.X[i] for i in range(n))
        res = self.r - self.M @ cp.vec(self.v, order="C")
        energy = 0.5 * cp.sum_squares(self.v @ W1) + 0.5 * cp.sum_squares(self.w @ W2)
        self.problem = cp.Problem(cp.Minimize(align + 0.5 * cp.sum_squares(res) + energy), cons)
        self.e, self.m = e, m

    def fill(self, d: GreedyData) -> None:
        """Set the parameters from one step's data."""
        n, m, e = self.n, self.m, self.e
        self.lin.value = d.lin
        for i in range(n):
            self.V[i].value = d.V[i]
        self.Rvec.value = d.Rvec
        self.r.value = d.r.ravel()
        M = np.zeros((m, 3, n, 3))
        M[np.arange(m), :, e[:, 0]] += d.Mi
        M[np.arange(m), :, e[:, 1]] += d.Mj
        self.M.value = M.reshape(3 * m, 3 * n)

    def solve(self, settings: dict[str, Any]) -> tuple[str, str, int, float, Array | None]:
        """Status, Clarabel's word, iterations, solve time and ``(X, omega, v)`` (or None)."""
        try:
            self.problem.solve(solver="CLARABEL", **settings)
        except Exception as exc:  # noqa: BLE001 - cvxpy.SolverError and Clarabel's own
            raise RuntimeError(f"cvxpy: {type(exc).__name__}: {exc}") from None
        stats = self.problem.solver_stats
        status = str(self.problem.status)
        word = status
        out = None
        if status in ("optimal", "optimal_inaccurate"):
            X = np.array([np.asarray(x.value).reshape(3, 3) for x in self.X])
            out = (X, np.asarray(self.w.value), np.asarray(self.v.value))
        t = float(stats.solve_time) if stats.solve_time is not None else float("nan")
        return status, word, int(stats.num_iters or -1), t, out


class GreedyRelaxation:
    """The paper's per-step convex law, eq. (19), made well posed (module docstring).

    Parameters
    ----------
    solver_options : dict, optional
        Extra Clarabel settings (``clarabel.DefaultSettings`` names, e.g. ``max_iter``).
    backend : {"fast", "clarabel", "cvxpy"}
        ``"fast"`` (alias ``"clarabel"``): the program assembled once for Clarabel, refilled in
        place every step; ``"cvxpy"``: the DPP reference (slower, the same program).

    Notes
    -----
    Per-step ``info``: ``status`` ("optimal", else the solver's word mapped like cvxpy's),
    ``solver_status``, ``attempts``, ``attempt_statuses``, ``iterations``, ``solver_time``,
    ``wall_time``; with a solution ``objective`` and the tightness measures of the predicted
    attitudes ``X`` (:func:`~.model.tightness`: ``so3_distance``, ``lift_rank_max``,
    ``rounding_gap``, ...). When no attempt is usable the step applies zero input and records
    ``fallback = "zero"``. ``ConvexMPC(horizon=1)`` is our coupled one-step model, not this law.

    Examples
    --------
    >>> from trajopt import scenario as S
    >>> from trajopt.simulate import simulate
    >>> tr = simulate(S.paper_rigid(0), GreedyRelaxation(), steps=3)
    >>> set(tr.status) == {"optimal"}, bool(tr.bearing_error[-1] < tr.bearing_error[0])
    (True, True)
    """

    name = "greedy"

    def __init__(self, solver_options: dict[str, Any] | None = None, backend: str = "fast") -> None:
        if backend not in GREEDY_BACKENDS:
            raise InputError(
                f"backend must be one of {', '.join(GREEDY_BACKENDS)}, got {backend!r}"
            )
        self.backend = "fast" if backend == "clarabel" else backend
        self.solver_options = dict(solver_options or {})
        import clarabel

        known = clarabel.DefaultSettings()
        for key in self.solver_options:
            if not hasattr(known, key):
                raise InputError(f"solver_options: unknown Clarabel setting {key!r}")
        self.scenario: Scenario | None = None
        self.program: _FastProgram | _CvxpyProgram | None = None
        #: The last step's data and solution ``(X, omega, v)`` (``None`` after a fallback).
        self.data: GreedyData | None = None
        self.solution: tuple[Array, Array, Array] | None = None
        self._key: tuple | None = None

    def reset(self, scenario: Scenario) -> None:
        """Build the program for ``scenario`` (kept when its structure is unchanged)."""
        s = scenario
        key = (
            s.n,
            np.asarray(s.edges).tobytes(),
            s.step,
            np.asarray(s.W1, dtype=float).tobytes(),
            np.asarray(s.W2, dtype=float).tobytes(),
            s.v_max,
            s.omega_max,
        )
        if self.program is None or key != self._key:
            self.program = _FastProgram(s) if self.backend == "fast" else _CvxpyProgram(s)
            self._key = key
        self.scenario = s
        self.data = self.solution = None

    def step(self, state: State) -> tuple[Array, Array, dict[str, Any]]:
        """Inputs ``v, omega (n, 3)`` for the current state and the step's ``info``."""
        s, prog = self.scenario, self.program
        if s is None or prog is None:
            raise RuntimeError("GreedyRelaxation.step called before reset")
        t0 = time.perf_counter()
        d = GreedyData(s, np.asarray(state.positions, float), np.asarray(state.rotations, float))
        prog.fill(d)
        self.data = d
        base = {**CLARABEL_SETTINGS, **self.solver_options}
        statuses: list[str] = []
        words: list[str | None] = []
        used = None
        info: dict[str, Any] = {}
        for opts in [base] + [{**base, **retry} for retry in RETRY_SETTINGS]:
            try:
                status, word, iters, t, out = prog.solve(opts)
            except RuntimeError as exc:
                status, word, iters, t, out = "solver_error", None, -1, float("nan"), None
                info["error"] = " ".join(str(exc).split())
            statuses.append(status)
            words.append(word)
            if out is not None and (used is None or status == "optimal"):
                used = (status, word, iters, t, out)
            if status == "optimal":
                break
        info.update(attempts=len(statuses), attempt_statuses=statuses)
        info["attempt_solver_statuses"] = words
        if used is None:
            info.update(status=statuses[-1], solver_status=words[-1], fallback="zero")
            info.update(iterations=-1, solver_time=float("nan"))
            info["wall_time"] = time.perf_counter() - t0
            self.solution = None
            return np.zeros((s.n, 3)), np.zeros((s.n, 3)), info
        info.pop("error", None)
        status, word, iters, t, (X, w, v) = used
        v = np.clip(v, -s.v_max, s.v_max)
        w = np.clip(w, -s.omega_max, s.omega_max)
        self.solution = (X, w, v)
        info.update(status=status, solver_status=word, iterations=iters, solver_time=t)
        value = greedy_objective(s, d, X, w, v)
        info["objective"] = value

        def objective(plan: Plan) -> float:
            return greedy_objective(s, d, plan.X[0], plan.omega[0], plan.v[0])

        p1 = d.positions + s.step * np.einsum("nab,nb->na", d.rotations, v)
        plan = Plan(v=v[None], omega=w[None], p=p1[None], X=X[None])
        info.update(tightness(plan, objective, value))
        info["wall_time"] = time.perf_counter() - t0
        return v.copy(), w.copy(), info


__all__ = ["GREEDY_BACKENDS", "GreedyData", "GreedyRelaxation", "greedy_objective"]
