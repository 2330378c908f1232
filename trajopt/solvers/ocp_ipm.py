"""Batched interior-point solver for stage-wise convex QPs with small PSD cones.

Each of ``B`` independent problems of identical dimensions is

    minimise  sum_{k=0}^{H-1} [1/2 x_k'Q_k x_k + u_k'S_k x_k + 1/2 u_k'R_k u_k + q_k'x_k + r_k'u_k]
              + 1/2 x_H'Q_H x_H + q_H'x_H
    s.t.      x_0 given,   x_{k+1} = A_k x_k + B_k u_k + b_k            (k = 0..H-1)
              lo_k <= C_k x_k + D_k u_k <= hi_k                        (k = 0..H, D_H = 0)
              svec(F0_{k,c}) + F_{k,c} x_k  in  S^m_+                  (k = 1..H, c < ncone)

with ``svec`` the convention of Clarabel's ``PSDTriangleConeT`` (upper triangle by columns,
off-diagonal entries times ``sqrt(2)``; :func:`svec`). The method is Clarabel's homogeneous
interior-point method (Mehrotra predictor-corrector, Nesterov-Todd scaling, the same termination
tests and default tolerances) with its Newton systems solved by a Riccati recursion over the
stages (:mod:`trajopt.solvers._riccati`): ``O(H (nx + nu)^3)`` per iteration instead of a sparse
LDL of the whole KKT matrix. It is compiled with numba and runs the batch in parallel threads.

Shapes (leading axis ``B`` everywhere; a single problem is ``B = 1``):

=========  ============================  =========================================
name       shape                          meaning
=========  ============================  =========================================
x0         (B, nx)                        initial state
A, B       (B, H, nx, nx), (B, H, nx, nu) dynamics
b          (B, H, nx)                     dynamics offset (default 0)
Q, q       (B, H+1, nx, nx), (B, H+1, nx) state cost (stage 0's is a constant)
R, r       (B, H, nu, nu), (B, H, nu)     input cost
S          (B, H, nu, nx)                 cross term (default 0)
C, D       (B, H+1, nc, nx), (B, H, nc, nu)  stage rows (either may be omitted: 0)
lo, hi     (B, H+1, nc)                   bounds, entries may be -inf / +inf
F0         (B, H, ncone, nd)              LMI constants in svec form, ``nd = m(m+1)/2``
F          (B, H, ncone, nd, nx)          LMI coefficients: column ``i`` is ``svec(F_{k,i})``
=========  ============================  =========================================

``F0[:, k-1]`` and ``F[:, k-1]`` belong to stage ``k`` (``k = 1..H``); ``ncone`` may be 0 and
``(B, H, nd)``, ``(B, H, nd, nx)`` mean one cone per stage. Each stage's cost Hessian
``[[R_k, S_k], [S_k', Q_k]]`` must be positive semidefinite (checked).
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, fields

import numpy as np

from trajopt.errors import InputError
from trajopt.solvers import _cones, _ipm

Array = np.ndarray

#: Status words, indexed by the solver's status codes.
STATUS = (
    "unsolved",
    "solved",
    "almost_solved",
    "primal_infeasible",
    "dual_infeasible",
    "almost_primal_infeasible",
    "almost_dual_infeasible",
    "max_iterations",
    "numerical_error",
    "insufficient_progress",
    "nonconvex",
)
#: Batches at least this large run in parallel threads (smaller ones do not gain from them).
PARALLEL_MIN_BATCH = 8


def svec(M: Array) -> Array:
    """Clarabel's svec of symmetric matrices ``M (..., m, m)``: upper triangle by columns,
    off-diagonal entries times ``sqrt(2)``, so that ``svec(X) @ svec(Y) = tr(X Y)``.

    Examples
    --------
    >>> svec(np.array([[1.0, 2.0], [2.0, 3.0]])).round(4).tolist()
    [1.0, 2.8284, 3.0]
    """
    M = np.asarray(M, dtype=float)
    m = M.shape[-1]
    r, c = np.array([(i, j) for j in range(m) for i in range(j + 1)]).T
    w = np.where(r == c, 1.0, np.sqrt(2.0))
    return w * M[..., r, c]


def smat(v: Array) -> Array:
    """Inverse of :func:`svec`: symmetric matrices ``(..., m, m)`` from ``v (..., nd)``.

    Examples
    --------
    >>> smat(svec(np.eye(3))).tolist() == np.eye(3).tolist()
    True
    """
    v = np.asarray(v, dtype=float)
    nd = v.shape[-1]
    m = int(round((np.sqrt(8 * nd + 1) - 1) / 2))
    if m * (m + 1) // 2 != nd:
        raise InputError(f"svec length {nd} is not a triangular number")
    M = np.zeros(v.shape[:-1] + (m, m))
    t = 0
    for j in range(m):
        for i in range(j + 1):
            val = v[..., t] if i == j else v[..., t] / np.sqrt(2.0)
            M[..., i, j] = val
            M[..., j, i] = val
            t += 1
    return M


@dataclass(frozen=True)
class OCPSettings:
    """Solver settings; names and defaults follow Clarabel's ``DefaultSettings``, except
    ``static_regularization_constant`` (Clarabel: 1e-8), which Clarabel's LDL of the indefinite
    KKT matrix needs and the Riccati recursion, factoring only the positive definite blocks
    ``R + B^T P B``, does not (tiny pivots are still floored: dynamic regularisation); without
    it iterative refinement is rarely needed, which halves the time per iteration."""

    max_iter: int = 200
    tol_gap_abs: float = 1e-8
    tol_gap_rel: float = 1e-8
    tol_feas: float = 1e-8
    tol_infeas_abs: float = 1e-8
    tol_infeas_rel: float = 1e-8
    tol_ktratio: float = 1e-6
    reduced_tol_gap_abs: float = 5e-5
    reduced_tol_gap_rel: float = 5e-5
    reduced_tol_feas: float = 1e-4
    max_step_fraction: float = 0.99
    iterative_refinement_reltol: float = 1e-13
    iterative_refinement_abstol: float = 1e-12
    iterative_refinement_max_iter: int = 10
    iterative_refinement_stop_ratio: float = 5.0
    static_regularization_constant: float = 0.0
    static_regularization_proportional: float = float(np.finfo(float).eps ** 2)
    dynamic_regularization_eps: float = 1e-13
    dynamic_regularization_delta: float = 2e-7
    min_terminate_step_length: float = 1e-4
    reduced_tol_infeas_abs: float = 5e-12
    reduced_tol_infeas_rel: float = 5e-5
    reduced_tol_ktratio: float = 1e-4

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"OCPSettings.{f.name} must be finite and >= 0, got {v!r}")
        if self.max_iter < 1:
            raise InputError(f"OCPSettings.max_iter must be >= 1, got {self.max_iter}")

    def as_array(self) -> Array:
        """The settings in the order the compiled solver reads them."""
        return np.array([float(getattr(self, f.name)) for f in fields(self)])


@dataclass(frozen=True)
class OCPSolution:
    """Solutions of a batch (leading axis ``B``).

    ``status[b]`` is one of :data:`STATUS`; only ``"solved"`` meets the tolerances (``solved``
    is the boolean mask). For problems that end infeasible, ``x``, ``u`` and the duals are the
    certificate (scaled by ``1 / kappa``) and ``objective`` is NaN; for the other unsolved
    statuses they are the last iterate. Duals follow the Lagrangian ``f + sum y_k'(dynamics
    residual) + dual_hi'(Cx + Du - hi) + dual_lo'(lo - Cx - Du) - <Z_k, LMI_k>``: ``y (B, H+1,
    nx)`` (``y[:, 0]`` belongs to ``x_0 = x0``, so ``-y[:, 0]`` is the gradient of the optimal
    cost with respect to ``x0``), ``dual_hi``, ``dual_lo (B, H+1, nc)`` (zero at infinite
    bounds) and ``lmi_dual (B, H, ncone, nd)`` in svec form; ``lmi_slack`` is ``svec(LMI_k)``
    at the solution. ``kkt_solves[b]`` counts the Riccati solves of the Newton systems (three
    per iteration and one or two at the start, plus the iterative refinement steps).
    """

    status: tuple[str, ...]
    iterations: Array
    objective: Array
    x: Array
    u: Array
    y: Array
    dual_hi: Array
    dual_lo: Array
    lmi_dual: Array
    lmi_slack: Array
    res_primal: Array
    res_dual: Array
    gap_abs: Array
    gap_rel: Array
    solve_time: float
    kkt_solves: Array

    @property
    def solved(self) -> Array:
        """Boolean mask of the problems whose status is ``"solved"``."""
        return np.array([s == "solved" for s in self.status], dtype=bool)


def _arr(name: str, v, shape: tuple[int, ...]) -> Array:
    a = np.asarray(v, dtype=float)
    if a.shape != shape:
        raise InputError(f"{name} must have shape {shape}, got {a.shape}")
    return a


def _first_bad(mask: Array) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(mask)[0])


def _check_finite(name: str, a: Array) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        raise InputError(f"{name}{list(_first_bad(bad))} is not finite ({a[bad][0]})")


@dataclass(frozen=True)
class OCPProblem:
    """A batch of stage-wise convex QPs with LMIs (module docstring: shapes and meaning).

    Examples
    --------
    A double integrator driven to the origin under an input bound (B = 1, H = 10):

    >>> H = 10
    >>> A = np.tile([[1.0, 0.1], [0.0, 1.0]], (1, H, 1, 1))
    >>> Bm = np.tile([[0.005], [0.1]], (1, H, 1, 1))
    >>> p = OCPProblem(x0=[[1.0, 0.0]], A=A, B=Bm, Q=np.tile(np.eye(2), (1, H + 1, 1, 1)),
    ...                R=np.full((1, H, 1, 1), 0.1), D=np.ones((1, H, 1, 1)),
    ...                lo=np.full((1, H + 1, 1), -1.0), hi=np.full((1, H + 1, 1), 1.0))
    >>> sol = solve_ocp(p)
    >>> sol.status[0], bool(abs(sol.u).max() <= 1 + 1e-7)
    ('solved', True)
    """

    x0: Array
    A: Array
    B: Array
    Q: Array
    R: Array
    b: Array | None = None
    q: Array | None = None
    r: Array | None = None
    S: Array | None = None
    C: Array | None = None
    D: Array | None = None
    lo: Array | None = None
    hi: Array | None = None
    F0: Array | None = None
    F: Array | None = None

    def __post_init__(self) -> None:
        x0 = np.asarray(self.x0, dtype=float)
        if x0.ndim != 2:
            raise InputError(f"x0 must have shape (B, nx), got {x0.shape}")
        nb, nx = x0.shape
        A = np.asarray(self.A, dtype=float)
        if A.ndim != 4 or A.shape[0] != nb or A.shape[1] < 1:
            raise InputError(f"A must have shape (B, H, nx, nx) with B = {nb}, got {A.shape}")
        H = A.shape[1]
        A = _arr("A", A, (nb, H, nx, nx))
        Bm = np.asarray(self.B, dtype=float)
        if Bm.ndim != 4:
            raise InputError(f"B must have shape (B, H, nx, nu), got {Bm.shape}")
        nu = Bm.shape[3]
        Bm = _arr("B", Bm, (nb, H, nx, nu))
        Q = _arr("Q", self.Q, (nb, H + 1, nx, nx))
        R = _arr("R", self.R, (nb, H, nu, nu))
        z = np.zeros
        b = z((nb, H, nx)) if self.b is None else _arr("b", self.b, (nb, H, nx))
        q = z((nb, H + 1, nx)) if self.q is None else _arr("q", self.q, (nb, H + 1, nx))
        r = z((nb, H, nu)) if self.r is None else _arr("r", self.r, (nb, H, nu))
        S = z((nb, H, nu, nx)) if self.S is None else _arr("S", self.S, (nb, H, nu, nx))
        rows = [v for v in (self.lo, self.hi) if v is not None]
        if rows:
            nc = np.asarray(rows[0]).shape[-1] if np.ndim(rows[0]) == 3 else -1
            if nc < 0:
                raise InputError("lo/hi must have shape (B, H+1, nc)")
        elif self.C is not None or self.D is not None:
            raise InputError("C/D given without lo or hi")
        else:
            nc = 0
        inf = np.full((nb, H + 1, nc), np.inf)
        lo = -inf if self.lo is None else _arr("lo", self.lo, (nb, H + 1, nc))
        hi = inf if self.hi is None else _arr("hi", self.hi, (nb, H + 1, nc))
        C = z((nb, H + 1, nc, nx)) if self.C is None else _arr("C", self.C, (nb, H + 1, nc, nx))
        D = z((nb, H, nc, nu)) if self.D is None else _arr("D", self.D, (nb, H, nc, nu))
        F0, F = self.F0, self.F
        if (F0 is None) != (F is None):
            raise InputError("F0 and F must be given together")
        if F0 is None:
            F0 = z((nb, H, 0, 1))
            F = z((nb, H, 0, 1, nx))
        else:
            F0 = np.asarray(F0, dtype=float)
            F = np.asarray(F, dtype=float)
            if F0.ndim == 3:
                F0 = F0[:, :, None]
                F = F[:, :, None]
            if F0.ndim != 4:
                raise InputError(f"F0 must have shape (B, H, ncone, nd), got {F0.shape}")
            nd = F0.shape[3]
            m = int(round((np.sqrt(8 * nd + 1) - 1) / 2))
            if m * (m + 1) // 2 != nd or not 1 <= m <= 6:
                raise InputError(f"F0's last axis {nd} is not svec of an m x m matrix, m <= 6")
            F0 = _arr("F0", F0, (nb, H, F0.shape[2], nd))
            F = _arr("F", F, (nb, H, F0.shape[2], nd, nx))
        for name, a in (("x0", x0), ("A", A), ("B", Bm), ("b", b), ("Q", Q), ("q", q), ("R", R),
                        ("r", r), ("S", S), ("C", C), ("D", D), ("F0", F0), ("F", F)):  # fmt: skip
            _check_finite(name, a)
        for name, a in (("lo", lo), ("hi", hi)):
            bad = np.isnan(a)
            if bad.any():
                raise InputError(f"{name}{list(_first_bad(bad))} is NaN")
        if (lo == np.inf).any() or (hi == -np.inf).any():
            raise InputError("lo may not be +inf and hi may not be -inf")
        bad = lo > hi
        if bad.any():
            i = _first_bad(bad)
            raise InputError(
                f"lo > hi at problem {i[0]}, stage {i[1]}, row {i[2]} ({lo[i]} > {hi[i]})"
            )
        for name, a in (("Q", Q), ("R", R)):
            asym = np.abs(a - np.swapaxes(a, -1, -2)).max(axis=(-1, -2))
            scale = 1e-10 * (1.0 + np.abs(a).max(axis=(-1, -2)))
            bad = asym > scale
            if bad.any():
                i = _first_bad(bad)
                raise InputError(f"{name}[{i[0]}, {i[1]}] (problem {i[0]}, stage {i[1]}) "
                                 "is not symmetric")  # fmt: skip
        for key, val in (("x0", x0), ("A", A), ("B", Bm), ("Q", Q), ("R", R), ("b", b), ("q", q),
                         ("r", r), ("S", S), ("C", C), ("D", D), ("lo", lo), ("hi", hi),
                         ("F0", F0), ("F", F)):  # fmt: skip
            object.__setattr__(self, key, val)

    @property
    def dims(self) -> dict[str, int]:
        """``batch, horizon, nx, nu, nc, ncone, m``."""
        nd = self.F0.shape[3]
        return {
            "batch": self.x0.shape[0],
            "horizon": self.A.shape[1],
            "nx": self.x0.shape[1],
            "nu": self.B.shape[3],
            "nc": self.lo.shape[2],
            "ncone": self.F0.shape[2],
            "m": int(round((np.sqrt(8 * nd + 1) - 1) / 2)),
        }


def _stage_form(p: OCPProblem):
    """Arrays of the compiled solver (stage vectors ``z_k = (u_k, x_k)``)."""
    d = p.dims
    nb, H, nx, nu, nc, ncone, m = (d[k] for k in ("batch", "horizon", "nx", "nu", "nc",
                                                  "ncone", "m"))  # fmt: skip
    nd = p.F0.shape[3]
    nz = nu + nx
    Pst = np.zeros((nb, H + 1, nz, nz))
    Pst[:, :H, :nu, :nu] = p.R
    Pst[:, :H, :nu, nu:] = p.S
    Pst[:, :H, nu:, :nu] = np.swapaxes(p.S, -1, -2)
    Pst[:, :, nu:, nu:] = p.Q
    Pst[:, :H, :nu, :nu] += np.swapaxes(p.R, -1, -2)  # symmetric parts of R and Q
    Pst[:, :H, :nu, :nu] *= 0.5
    Pst[:, :, nu:, nu:] += np.swapaxes(p.Q, -1, -2)
    Pst[:, :, nu:, nu:] *= 0.5
    qst = np.zeros((nb, H + 1, nz))
    qst[:, :H, :nu] = p.r
    qst[:, :, nu:] = p.q
    # sparsity of the rows [D_k C_k] (union over the batch), without concatenating C and D
    pattern = np.zeros((H + 1, nc, nz), dtype=bool)
    pattern[:H, :, :nu] = (p.D != 0.0).any(axis=0)
    pattern[:, :, nu:] = (p.C != 0.0).any(axis=0)
    ccnt = pattern.sum(axis=-1).astype(np.int64)
    kmax = max(int(ccnt.max(initial=0)), 1)
    order = np.argsort(~pattern, axis=-1, kind="stable")[..., :kmax]  # nonzero columns first
    used = np.arange(kmax) < ccnt[..., None]
    cidx = np.ascontiguousarray(np.where(used, order, 0), dtype=np.int64)
    cval = np.zeros((nb, H + 1, nc, kmax))
    inx = cidx >= nu
    xi = np.broadcast_to(np.where(inx, cidx - nu, 0), (nb,) + cidx.shape)
    cval += np.where(used & inx, np.take_along_axis(p.C, xi, -1), 0.0)
    if H > 0 and nu > 0:
        ui = np.broadcast_to(np.where(inx[:H], 0, cidx[:H]), (nb,) + cidx[:H].shape)
        cval[:, :H] += np.where(used[:H] & ~inx[:H], np.take_along_axis(p.D, ui, -1), 0.0)
    act_hi = np.isfinite(p.hi)
    act_lo = np.isfinite(p.lo)
    # a row whose coefficients are all zero is a constant: 0 <= hi and lo <= 0 must hold
    empty = ccnt == 0
    for name, bad in (("hi", act_hi & empty[None] & (p.hi < 0)),
                      ("lo", act_lo & empty[None] & (p.lo > 0))):  # fmt: skip
        if bad.any():
            i = _first_bad(bad)
            raise InputError(f"row {i[2]} of stage {i[1]} (problem {i[0]}) has no coefficients "
                             f"and {name} = {getattr(p, name)[i]} excludes 0")  # fmt: skip
    act_hi &= ~empty[None]
    act_lo &= ~empty[None]
    bhi = np.where(act_hi, p.hi, 0.0)
    blo = np.where(act_lo, -p.lo, 0.0)
    bvec = np.concatenate(
        [p.x0, p.b.reshape(nb, -1), bhi.reshape(nb, -1), blo.reshape(nb, -1),
         p.F0.reshape(nb, -1)], axis=1,
    )  # fmt: skip
    act = np.concatenate([act_hi.reshape(nb, -1), act_lo.reshape(nb, -1)], axis=1)
    probs = (
        np.ascontiguousarray(Pst), np.ascontiguousarray(qst), np.ascontiguousarray(p.A),
        np.ascontiguousarray(p.B), np.ascontiguousarray(cval), np.ascontiguousarray(bvec),
        np.ascontiguousarray(act), np.ascontiguousarray(p.F),
    )  # fmt: skip
    dims = (H, nx, nu, nc, ncone, m, nd)
    return dims, probs, (cidx, ccnt)


def solve_ocp(
    problem: OCPProblem,
    settings: OCPSettings | None = None,
    parallel: bool | None = None,
    check_convexity: bool = True,
) -> OCPSolution:
    """Solve every problem of the batch (see the module docstring for the problem).

    ``parallel=None`` runs batches of at least :data:`PARALLEL_MIN_BATCH` problems on
    :func:`threads` threads (the compiled solver releases the GIL), ``True`` always, ``False``
    never. ``check_convexity`` tests every
    stage cost Hessian for positive semidefiniteness inside the compiled solve (a Cholesky of
    each block, scaled and shifted by ``1e-10 I``; about a tenth of one iteration) and raises
    :class:`~trajopt.errors.InputError` naming the first failing problem and stage.
    """
    settings = OCPSettings() if settings is None else settings
    dims, probs, shared = _stage_form(problem)
    H, nx, nu, nc, ncone, m, nd = dims
    if max(dims) > _cones.NONNEG:
        name = ("horizon", "nx", "nu", "nc", "ncone")[int(np.argmax(dims[:5]))]
        raise InputError(f"{name} = {max(dims)} exceeds the solver's limit {_cones.NONNEG}")
    nb = problem.x0.shape[0]
    n = (H + 1) * (nu + nx)
    oc = (H + 1) * nx
    mt = oc + 2 * (H + 1) * nc + H * ncone * nd
    X = np.zeros((nb, n))
    Z = np.zeros((nb, mt))
    S = np.zeros((nb, mt))
    INFO = np.zeros((nb, _ipm.NINFO))
    nthreads = threads() if parallel is None or parallel else 1
    if parallel is None and nb < PARALLEL_MIN_BATCH:
        nthreads = 1
    nthreads = max(1, min(nthreads, nb))
    sets = np.append(settings.as_array(), 1.0 if check_convexity else 0.0)
    args = (dims, probs, shared, sets, X, Z, S, INFO)
    if nthreads > 1:
        _ipm.solve_range(*args, 0, 0)  # compile or load in this thread, not in the workers
    t0 = time.perf_counter()
    if nthreads == 1:
        _ipm.solve_range(*args, 0, nb)
    else:
        cuts = np.linspace(0, nb, nthreads + 1).astype(int)
        with ThreadPoolExecutor(nthreads) as pool:
            jobs = [pool.submit(_ipm.solve_range, *args, int(a), int(b))
                    for a, b in zip(cuts[:-1], cuts[1:], strict=True)]  # fmt: skip
            for j in jobs:
                j.result()
    elapsed = time.perf_counter() - t0
    bad = np.flatnonzero(INFO[:, 0] == STATUS.index("nonconvex"))
    if bad.size:
        b = int(bad[0])
        raise InputError(
            f"stage {int(INFO[b, 9])} of problem {b}: the cost Hessian [[R, S], [S', Q]] is not "
            "positive semidefinite"
        )
    w = X.reshape(nb, H + 1, nu + nx)
    nnr = (H + 1) * nc
    return OCPSolution(
        status=tuple(STATUS[int(c)] for c in INFO[:, 0]),
        iterations=INFO[:, 1].astype(int),
        objective=INFO[:, 2].copy(),
        x=w[:, :, nu:].copy(),
        u=w[:, :H, :nu].copy(),
        y=Z[:, :oc].reshape(nb, H + 1, nx).copy(),
        dual_hi=Z[:, oc : oc + nnr].reshape(nb, H + 1, nc).copy(),
        dual_lo=Z[:, oc + nnr : oc + 2 * nnr].reshape(nb, H + 1, nc).copy(),
        lmi_dual=Z[:, oc + 2 * nnr :].reshape(nb, H, ncone, nd).copy(),
        lmi_slack=S[:, oc + 2 * nnr :].reshape(nb, H, ncone, nd).copy(),
        res_primal=INFO[:, 3].copy(),
        res_dual=INFO[:, 4].copy(),
        gap_abs=INFO[:, 5].copy(),
        gap_rel=INFO[:, 6].copy(),
        solve_time=elapsed,
        kkt_solves=INFO[:, 10].astype(int),
    )


def threads() -> int:
    """Threads a parallel batch uses: ``TRAJOPT_SOLVER_THREADS`` or one per core."""
    env = os.environ.get("TRAJOPT_SOLVER_THREADS")
    return max(1, int(env)) if env else max(1, os.cpu_count() or 1)


__all__ = [
    "OCPProblem",
    "OCPSettings",
    "OCPSolution",
    "PARALLEL_MIN_BATCH",
    "STATUS",
    "smat",
    "solve_ocp",
    "svec",
    "threads",
]
