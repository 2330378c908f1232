"""Solvers of a batch of agent programs (:class:`~.program.StagePrograms`), and their registry.

An agent solver takes the stage-form programs of a batch of agents and returns every agent's
solution independently: agent i's answer depends on agent i's program only (locality, and a
distributed run that reproduces the in-process one, rest on that). Built in:

* ``"clarabel"``: each agent's program in Clarabel's standard form with a fixed sparsity pattern
  per slot count (:class:`_Layout`), held by a persistent ``clarabel.DefaultSolver`` per agent
  and refilled in place; the data of all agents are gathered in one vectorised operation per
  layout, and the loop over agents only hands each its arrays and calls ``solve``;
* ``"clarabel-block"``: the same programs stacked into one block-diagonal Clarabel program per
  call (linear in the batch, but one interior-point iteration for all: iteration count, step
  sizes and hence the answers depend on which agents are solved together). Kept to measure that
  choice (``docs/performance.md``);
* ``"ipm"`` (:class:`IpmAgents`, the controller's default): ``trajopt.solvers.solve_ocp``, a
  batched interior-point method for stage-wise QPs with small PSD cones in compiled code, each
  problem of the batch with its own iterates and step sizes, one call per batch.

Further solvers plug in with :func:`register_agent_solver`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from trajopt.controllers.convex.backend import STATUS_MAP, USABLE, status_word
from trajopt.controllers.convex.clarabel_backend import BASE_SETTINGS
from trajopt.controllers.convex.mpc import CLARABEL_SETTINGS, RETRY_SETTINGS
from trajopt.controllers.decentralized.program import (
    NC0,
    ND,
    NU0,
    NX,
    StagePrograms,
    structure,
)
from trajopt.errors import InputError, recordable_error

Array = np.ndarray


@dataclass
class BatchSolution:
    """Per-agent results of one batch solve (leading axis: the agents asked for).

    ``status`` the solver-independent word (``"optimal"``, ``"optimal_inaccurate"``, ...,
    :data:`~trajopt.controllers.convex.backend.STATUS_MAP`), ``solver_word`` the solver's own,
    ``x (b, H+1, 12)`` and ``u (b, H, nu)`` the stage solution (NaN where unusable),
    ``iterations``, ``attempts``, ``solve_time`` (s, inside the solver) and ``wall_time`` (s,
    the agent's share of the call: its data hand-over, solves and unpacking; a batched solver's
    call time divided by the problems it solved together, ``batch``) per agent;
    ``attempt_statuses`` every attempt's word per agent, in order, and ``used_attempt`` the
    attempt whose solution is used (1-based; 0: none usable). Of an agent's attempts the first
    ``"optimal"`` one is used, else the first ``"optimal_inaccurate"`` one, so that a failed
    retry never discards a usable answer (as :meth:`ConvexMPC._solve
    <trajopt.controllers.convex.ConvexMPC>` does); ``status``, ``solver_word`` and
    ``iterations`` are those of the used attempt (of the last one when none is usable).
    """

    status: list[str]
    solver_word: list[str]
    x: Array
    u: Array
    iterations: NDArray[np.int_]
    attempts: NDArray[np.int_]
    solve_time: Array
    wall_time: Array
    attempt_statuses: list[list[str]] = dataclasses.field(default_factory=list)
    used_attempt: NDArray[np.int_] = dataclasses.field(
        default_factory=lambda: np.zeros(0, dtype=np.int64)
    )
    #: Problems solved together in the agent's first attempt (1: solved alone).
    batch: NDArray[np.int_] = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=np.int64))


class AgentSolver(Protocol):
    """What the decentralized MPC needs from an agent solver.

    ``solve(prog, agents, select, settings)`` solves the programs ``prog`` of the rows
    ``select`` (indices into the batch; ``agents`` are their global ids, for solvers that keep
    per-agent state) with Clarabel-named ``settings`` and returns a :class:`BatchSolution` for
    those rows; ``new_step()`` says that the next call brings a new step's programs (not only
    new per-sweep data).
    """

    name: str

    def new_step(self) -> None: ...

    def solve(
        self,
        prog: StagePrograms,
        agents: NDArray[np.int_],
        select: NDArray[np.int_],
        settings: Mapping[str, Any],
    ) -> BatchSolution: ...


# ---------------------------------------------------------------------------- layout
_FIELDS = ("one", "A", "B", "C", "D", "F", "Q", "R")


def _expand(mask: Array, rows: Array) -> tuple[Array, Array]:
    """For each entry of ``rows``, the columns of ``mask``'s nonzeros in that row: returns the
    position in ``rows`` and the column of every (row, nonzero) pair."""
    csr = sp.csr_matrix(np.asarray(mask, dtype=float))
    cnt = np.diff(csr.indptr)[rows]
    rep = np.repeat(np.arange(len(rows)), cnt)
    start = np.repeat(csr.indptr[rows], cnt)
    offs = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    return rep, csr.indices[start + offs].astype(np.int64)


class _Layout:
    """Clarabel standard form of an agent program with ``q`` slots inside a padded batch.

    Variables ``z = (x_1..x_H, u_0..u_{H-1})``; rows: the dynamics (zero cone), every stage row
    with a finite bound and a coefficient (one nonnegative row per finite side), the LMIs
    (``PSDTriangleConeT(4)`` per stage). Each matrix entry is a gather from one of the batch's
    arrays, so one fancy-indexing operation fills the data of every agent of the layout.
    """

    def __init__(
        self, H: int, q: int, pad_nu: int, pad_nc: int, lo_fin: Array, hi_fin: Array
    ) -> None:
        import clarabel

        st = structure(q)
        nu, nc = NU0 + q, NC0 + 2 * q
        self.H, self.q, self.nu = H, q, nu
        self.nz = H * NX + H * nu
        ux = H * NX  # first column of u_0
        pieces: dict[str, list[tuple[Array, Array, Array, float]]] = {f: [] for f in _FIELDS}
        bsrc: list[tuple[Array, str, Array, float]] = []
        # ---- dynamics rows k NX + i: x_{k+1} - A_k x_k - B_k u_k = b_k (x_0 moves to b)
        k = np.arange(H)[:, None]
        i = np.arange(NX)[None, :]
        rows = (k * NX + i).ravel()
        pieces["one"].append((rows, rows, np.zeros_like(rows), 1.0))  # column of x_{k+1}[i]
        ai, aj = np.nonzero(st.A)
        k1 = np.arange(1, H)[:, None]
        pieces["A"].append(
            (
                (k1 * NX + ai).ravel(),
                ((k1 - 1) * NX + aj).ravel(),
                ((k1 * NX + ai) * NX + aj).ravel(),
                -1.0,
            )
        )
        bi, bj = np.nonzero(st.B)
        pieces["B"].append(
            (
                (k * NX + bi).ravel(),
                (ux + k * nu + bj).ravel(),
                ((k * NX + bi) * pad_nu + bj).ravel(),
                -1.0,
            )
        )
        bsrc.append((rows, "b", rows, 1.0))
        # ---- stage rows: one per finite side, in order (stage, row, hi then lo)
        ks, rs = np.meshgrid(np.arange(H + 1), np.arange(nc), indexing="ij")
        has = ((ks >= 1) & st.C.any(axis=1)[None, :]) | ((ks < H) & st.D.any(axis=1)[None, :])
        fin = np.stack([hi_fin[:, :nc], lo_fin[:, :nc]], axis=-1) & has[..., None]
        kk, rr, side = np.nonzero(fin)  # C order: stage, row, side (0 = hi, 1 = lo)
        t = len(kk)
        row0 = H * NX
        trow = row0 + np.arange(t)
        sign = np.where(side == 0, 1.0, -1.0)
        for mask, field, stride, colbase in (
            (st.C, "C", NX, lambda kq: (kq - 1) * NX),
            (st.D, "D", pad_nu, lambda kq: ux + kq * nu),
        ):
            ok = (kk >= 1) if field == "C" else (kk < H)
            sel = np.flatnonzero(ok)
            tr, cols = _expand(mask, rr[sel])
            src_t = sel[tr]
            kq = kk[src_t]
            for sgn in (1.0, -1.0):
                m = sign[src_t] == sgn
                pieces[field].append(
                    (
                        trow[src_t[m]],
                        colbase(kq[m]) + cols[m],
                        (kq[m] * pad_nc + rr[src_t[m]]) * stride + cols[m],
                        sgn,
                    )
                )
        for sgn, field in ((1.0, "hi"), (-1.0, "lo")):
            m = sign == sgn
            bsrc.append((trow[m], field, kk[m] * pad_nc + rr[m], sgn))
        n_zero, n_nonneg = H * NX, t
        # ---- LMIs, stage k = 1..H: svec(F0) + F x_k in S^4_+  ->  A = -F, b = F0
        psd0 = row0 + t
        fi, fj = np.nonzero(st.F)
        kp = np.arange(H)[:, None]  # index k - 1
        pieces["F"].append(
            (
                (psd0 + kp * ND + fi).ravel(),
                (kp * NX + fj).ravel(),
                ((kp * ND + fi) * NX + fj).ravel(),
                -1.0,
            )
        )
        prow = psd0 + np.arange(H * ND)
        bsrc.append((prow, "F0", np.arange(H * ND), 1.0))
        self.nrows = psd0 + H * ND
        self.cones = [clarabel.ZeroConeT(n_zero)]
        if n_nonneg:
            self.cones.append(clarabel.NonnegativeConeT(n_nonneg))
        self.cones += [clarabel.PSDTriangleConeT(4) for _ in range(H)]
        self._A = self._csc(pieces, (self.nrows, self.nz))
        self._b = bsrc
        # ---- P (upper triangle) and q
        pp: dict[str, list[tuple[Array, Array, Array, float]]] = {f: [] for f in _FIELDS}
        qi, qj = np.nonzero(np.triu(st.Q))
        kq = np.arange(1, H + 1)[:, None]
        pp["Q"].append(
            (((kq - 1) * NX + qi).ravel(), ((kq - 1) * NX + qj).ravel(),
             ((kq * NX + qi) * NX + qj).ravel(), 1.0)
        )  # fmt: skip
        ri, rj = np.nonzero(np.triu(st.R))
        pp["R"].append(
            ((ux + k * nu + ri).ravel(), (ux + k * nu + rj).ravel(),
             ((k * pad_nu + ri) * pad_nu + rj).ravel(), 1.0)
        )  # fmt: skip
        self._P = self._csc(pp, (self.nz, self.nz))
        self._qx = (np.arange(NX)[None, :] + NX * np.arange(1, H + 1)[:, None]).ravel()
        self._qu = (np.arange(nu)[None, :] + pad_nu * np.arange(H)[:, None]).ravel()

    @staticmethod
    def _csc(pieces, shape):
        """CSC pattern of the pieces and, per field, where its entries go and come from."""
        rows, cols, fld, idx, sign = [], [], [], [], []
        for code, f in enumerate(_FIELDS):
            for r, c, i, sg in pieces[f]:
                rows.append(np.asarray(r, np.int64))
                cols.append(np.asarray(c, np.int64))
                idx.append(np.asarray(i, np.int64))
                fld.append(np.full(len(rows[-1]), code))
                sign.append(np.full(len(rows[-1]), sg))
        rows_a, cols_a = np.concatenate(rows), np.concatenate(cols)
        fld_a, idx_a, sign_a = np.concatenate(fld), np.concatenate(idx), np.concatenate(sign)
        key = cols_a * shape[0] + rows_a
        order = np.argsort(key, kind="stable")
        if len(np.unique(key)) != len(key):  # pragma: no cover - an assembly error
            raise RuntimeError("duplicate entries in an agent program's pattern")
        rows_a, cols_a = rows_a[order], cols_a[order]
        fld_a, idx_a, sign_a = fld_a[order], idx_a[order], sign_a[order]
        indptr = np.zeros(shape[1] + 1, dtype=np.int64)
        np.cumsum(np.bincount(cols_a, minlength=shape[1]), out=indptr[1:])
        out = {}
        for code, f in enumerate(_FIELDS):
            at = np.flatnonzero(fld_a == code)
            if len(at):
                out[f] = (at, idx_a[at], sign_a[at])
        return {"indices": rows_a, "indptr": indptr, "shape": shape, "pieces": out}

    @staticmethod
    def _gather(pat, arrays: dict[str, Array], G: int) -> Array:
        out = np.empty((G, len(pat["indices"])))
        for f, (at, idx, sign) in pat["pieces"].items():
            if f == "one":
                out[:, at] = sign
            else:
                out[:, at] = arrays[f][:, idx] * sign
        return out

    def fill(self, prog: StagePrograms, sel: NDArray[np.int_]) -> dict[str, Array]:
        """CSC data of ``P``, ``A`` and the vectors ``q``, ``b`` for the agents ``sel``, and
        the objective constant (each with a leading axis over ``sel``)."""
        G = len(sel)
        x0 = prog.x0[sel]
        bb = prog.b[sel].copy()
        bb[:, 0] += np.einsum("bij,bj->bi", prog.A[sel, 0], x0)
        Cx0 = np.einsum("brj,bj->br", prog.C[sel, 0], x0)
        hi = prog.hi[sel].copy()
        lo = prog.lo[sel].copy()
        hi[:, 0] -= Cx0
        lo[:, 0] -= Cx0
        arrays = {
            "A": prog.A[sel].reshape(G, -1),
            "B": prog.B[sel].reshape(G, -1),
            "C": prog.C[sel].reshape(G, -1),
            "D": prog.D[sel].reshape(G, -1),
            "F": prog.F[sel].reshape(G, -1),
            "Q": prog.Q[sel].reshape(G, -1),
            "R": prog.R[sel].reshape(G, -1),
        }
        bf = {
            "b": bb.reshape(G, -1),
            "hi": hi.reshape(G, -1),
            "lo": lo.reshape(G, -1),
            "F0": prog.F0[sel].reshape(G, -1),
        }
        b = np.empty((G, self.nrows))
        for rows, f, idx, sign in self._b:
            b[:, rows] = bf[f][:, idx] * sign
        q = np.concatenate(
            [prog.q[sel].reshape(G, -1)[:, self._qx], prog.r[sel].reshape(G, -1)[:, self._qu]],
            axis=1,
        )
        const = (
            prog.const[sel]
            + 0.5 * np.einsum("bi,bij,bj->b", x0, prog.Q[sel, 0], x0)
            + np.einsum("bi,bi->b", prog.q[sel, 0], x0)
        )
        return {
            "P": self._gather(self._P, arrays, G),
            "A": self._gather(self._A, arrays, G),
            "q": q,
            "b": b,
            "const": const,
        }

    def matrices(self, Pd: Array, Ad: Array) -> tuple[sp.csc_matrix, sp.csc_matrix]:
        P = sp.csc_matrix((Pd, self._P["indices"], self._P["indptr"]), shape=self._P["shape"])
        A = sp.csc_matrix((Ad, self._A["indices"], self._A["indptr"]), shape=self._A["shape"])
        return P, A

    def unpack(self, z: Array, x0: Array, pad_nu: int) -> tuple[Array, Array]:
        """Stage solution ``x (H+1, 12)``, ``u (H, pad_nu)`` (unused slots zero) of ``z``."""
        H = self.H
        x = np.empty((H + 1, NX))
        x[0] = x0
        x[1:] = z[: H * NX].reshape(H, NX)
        u = np.zeros((H, pad_nu))
        u[:, : self.nu] = z[H * NX :].reshape(H, self.nu)
        return x, u


def _settings(opts: Mapping[str, Any]):
    import clarabel

    st = clarabel.DefaultSettings()
    for k, v in opts.items():
        setattr(st, k, v)
    return st


def _layout_key(prog: StagePrograms, q: int, a: int) -> tuple:
    H = prog.horizon
    nc = NC0 + 2 * q
    lo_fin = np.isfinite(prog.lo[a, :, :nc])
    hi_fin = np.isfinite(prog.hi[a, :, :nc])
    return (H, q, prog.B.shape[-1], prog.C.shape[-2], lo_fin.tobytes(), hi_fin.tobytes())


class _Layouts:
    """Cache of :class:`_Layout` objects by structure."""

    def __init__(self) -> None:
        self._cache: dict[tuple, _Layout] = {}

    def groups(self, prog: StagePrograms, select: NDArray[np.int_]):
        """``(layout, rows of select)`` for each distinct structure among ``select``."""
        out = []
        qs = prog.slots[select]
        for q in np.unique(qs):
            at = np.flatnonzero(qs == q)
            key = _layout_key(prog, int(q), int(select[at[0]]))
            nc = NC0 + 2 * int(q)
            fin = np.isfinite(prog.lo[select[at], :, :nc]) == np.frombuffer(
                key[4], dtype=bool
            ).reshape(prog.horizon + 1, nc)
            if not fin.all():  # pragma: no cover - the builder's bounds are structural
                raise RuntimeError("agent programs of one slot count differ in finite bounds")
            lay = self._cache.get(key)
            if lay is None:
                lay = _Layout(
                    prog.horizon,
                    int(q),
                    prog.B.shape[-1],
                    prog.C.shape[-2],
                    np.frombuffer(key[4], dtype=bool).reshape(prog.horizon + 1, nc),
                    np.frombuffer(key[5], dtype=bool).reshape(prog.horizon + 1, nc),
                )
                self._cache[key] = lay
            out.append((key, lay, at))
        return out


def _record_attempt(
    out: BatchSolution,
    pos: int,
    attempt: int,
    status: str,
    word: str,
    iterations: int,
    solved: bool = True,
) -> bool:
    """Record attempt ``attempt`` (1-based) of agent ``pos``; whether its solution is to be used
    (the caller stores it): the first usable attempt is kept and an ``optimal`` one replaces it
    (``solved=False``: the attempt has no solution). Status, solver word and iterations are those
    of the used attempt, else of the last (:class:`BatchSolution`)."""
    out.attempt_statuses[pos].append(status)
    use = solved and status in USABLE and (status == "optimal" or not out.used_attempt[pos])
    if use:
        out.used_attempt[pos] = attempt
    if out.used_attempt[pos] in (0, attempt):
        out.status[pos], out.solver_word[pos] = status, word
        out.iterations[pos] = iterations
    return use


def _empty_solution(prog: StagePrograms, n: int) -> BatchSolution:
    H, nu = prog.horizon, prog.B.shape[-1]
    return BatchSolution(
        status=["solver_error"] * n,
        solver_word=[""] * n,
        x=np.full((n, H + 1, NX), np.nan),
        u=np.full((n, H, nu), np.nan),
        iterations=np.full(n, -1, dtype=np.int64),
        attempts=np.zeros(n, dtype=np.int64),
        solve_time=np.zeros(n),
        wall_time=np.zeros(n),
        attempt_statuses=[[] for _ in range(n)],
        used_attempt=np.zeros(n, dtype=np.int64),
        batch=np.ones(n, dtype=np.int64),
    )


class ClarabelAgents:
    """Each agent's program solved by its own persistent Clarabel solver (module docstring).

    A solver is (re)built when the agent's layout changes (its slot count); otherwise each step
    updates ``P, q, A, b`` in place and each further sweep only ``q, b``. An attempt that does
    not end ``Solved`` is retried with :data:`~trajopt.controllers.convex.RETRY_SETTINGS`, as
    ConvexMPC does, and the first usable attempt is kept (:class:`BatchSolution`); an exception
    inside Clarabel is an attempt with status ``solver_error``.
    """

    name = "clarabel"

    def __init__(self) -> None:
        self._layouts = _Layouts()
        self._solvers: dict[int, tuple[tuple, Any, dict]] = {}  # agent -> (key, solver, opts)
        self._step = 0
        self._filled: dict[int, int] = {}  # agent -> step of its last P, A update

    def new_step(self) -> None:
        self._step += 1

    def forget(self, agents: NDArray[np.int_]) -> None:
        """Drop the solvers of ``agents`` (they move to another solver or leave)."""
        for a in np.asarray(agents).tolist():
            self._solvers.pop(int(a), None)
            self._filled.pop(int(a), None)

    def solve(
        self,
        prog: StagePrograms,
        agents: NDArray[np.int_],
        select: NDArray[np.int_],
        settings: Mapping[str, Any],
    ) -> BatchSolution:
        import clarabel

        select = np.asarray(select, dtype=np.int64)
        out = _empty_solution(prog, len(select))
        base = {**BASE_SETTINGS, **CLARABEL_SETTINGS, **settings}
        pad_nu = prog.B.shape[-1]
        for key, lay, at in self._layouts.groups(prog, select):
            rows = select[at]
            t_fill = time.perf_counter()
            data = lay.fill(prog, rows)
            fill_share = (time.perf_counter() - t_fill) / len(rows)
            for j, (pos, a) in enumerate(zip(at.tolist(), agents[rows].tolist(), strict=True)):
                t_agent = time.perf_counter()
                held = self._solvers.get(a)
                t_solve = 0.0
                for n_att, opts in enumerate([base] + [{**base, **r} for r in RETRY_SETTINGS], 1):
                    try:
                        if held is None or held[0] != key:
                            P, A = lay.matrices(data["P"][j], data["A"][j])
                            solver = clarabel.DefaultSolver(
                                P, data["q"][j], A, data["b"][j], lay.cones, _settings(opts)
                            )
                            held = (key, solver, opts)
                            self._filled[a] = self._step
                        else:
                            solver = held[1]
                            kw: dict[str, Any] = {"q": data["q"][j], "b": data["b"][j]}
                            if self._filled.get(a) != self._step:
                                kw.update(P=data["P"][j], A=data["A"][j])
                                self._filled[a] = self._step
                            if held[2] != opts:
                                kw["settings"] = _settings(opts)
                                held = (key, solver, opts)
                            solver.update(**kw)
                        self._solvers[a] = held
                        sol = solver.solve()
                        word = status_word(sol.status)
                        t_solve += float(sol.solve_time)
                    except BaseException as exc:  # a Rust panic included
                        if not recordable_error(exc):
                            raise
                        self._solvers.pop(a, None)
                        held, sol, word = None, None, "SolverError"
                    status = STATUS_MAP.get(word, "solver_error")
                    iters = -1 if sol is None else int(sol.iterations)
                    if _record_attempt(out, pos, n_att, status, word, iters, sol is not None):
                        x, u = lay.unpack(np.asarray(sol.x), prog.x0[rows[j]], pad_nu)
                        out.x[pos], out.u[pos] = x, u
                    if status == "optimal":
                        break
                out.attempts[pos] = len(out.attempt_statuses[pos])
                out.solve_time[pos] = t_solve
                out.wall_time[pos] = fill_share + time.perf_counter() - t_agent
        return out


class ClarabelBlock:
    """All programs of a call stacked into one block-diagonal Clarabel program (module docstring).

    A fresh solver per call (its set-up is not timed); ``solve_time`` and ``wall_time`` are
    Clarabel's solve time for the whole block, split evenly over the agents.
    """

    name = "clarabel-block"

    def __init__(self) -> None:
        self._layouts = _Layouts()

    def new_step(self) -> None:
        pass

    def solve(
        self,
        prog: StagePrograms,
        agents: NDArray[np.int_],
        select: NDArray[np.int_],
        settings: Mapping[str, Any],
    ) -> BatchSolution:
        import clarabel

        select = np.asarray(select, dtype=np.int64)
        out = _empty_solution(prog, len(select))
        opts = {**BASE_SETTINGS, **CLARABEL_SETTINGS, **settings}
        Ps, As, qs, bs, parts = [], [], [], [], []
        col = 0
        for _key, lay, at in self._layouts.groups(prog, select):
            data = lay.fill(prog, select[at])
            for j, pos in enumerate(at.tolist()):
                P, A = lay.matrices(data["P"][j], data["A"][j])
                Ps.append(P)
                As.append(A)
                qs.append(data["q"][j])
                bs.append(data["b"][j])
                parts.append((pos, lay, col))
                col += lay.nz
        if not Ps:
            return out
        # rows cone by cone: every block's zero rows, then nonnegative rows, then PSD rows
        spans, off = [], 0
        for (_pos, lay, _c), A in zip(parts, As, strict=True):
            n_zero, n_psd = lay.H * NX, lay.H * ND
            spans.append((off, n_zero, A.shape[0] - n_zero - n_psd, n_psd))
            off += A.shape[0]
        perm = np.concatenate(
            [np.arange(o, o + z) for o, z, _, _ in spans]
            + [np.arange(o + z, o + z + k) for o, z, k, _ in spans]
            + [np.arange(o + z + k, o + z + k + p) for o, z, k, p in spans]
        )
        A = sp.block_diag(As, format="csr")[perm].tocsc()
        b = np.concatenate(bs)[perm]
        n_nonneg = sum(s[2] for s in spans)
        cones = [clarabel.ZeroConeT(sum(s[1] for s in spans))]
        if n_nonneg:
            cones.append(clarabel.NonnegativeConeT(n_nonneg))
        cones += [clarabel.PSDTriangleConeT(4) for _ in range(sum(s[3] for s in spans) // ND)]
        P = sp.block_diag(Ps, format="csc")
        try:
            solver = clarabel.DefaultSolver(P, np.concatenate(qs), A, b, cones, _settings(opts))
            sol = solver.solve()
        except BaseException as exc:
            if not recordable_error(exc):
                raise
            return out
        word = status_word(sol.status)
        status = STATUS_MAP.get(word, "solver_error")
        z = np.asarray(sol.x)
        pad_nu = prog.B.shape[-1]
        for pos, lay, c0 in parts:
            out.status[pos], out.solver_word[pos] = status, word
            out.iterations[pos] = int(sol.iterations)
            out.attempts[pos] = 1
            out.batch[pos] = len(parts)
            out.attempt_statuses[pos] = [status]
            out.solve_time[pos] = float(sol.solve_time) / len(parts)
            out.wall_time[pos] = out.solve_time[pos]
            if status in ("optimal", "optimal_inaccurate"):
                x, u = lay.unpack(z[c0 : c0 + lay.nz], prog.x0[select[pos]], pad_nu)
                out.x[pos], out.u[pos] = x, u
                out.used_attempt[pos] = 1
        return out


#: The batched solver's status words -> the controller's (as for Clarabel's words).
IPM_STATUS = {
    "solved": "optimal",
    "almost_solved": "optimal_inaccurate",
    "primal_infeasible": "infeasible",
    "almost_primal_infeasible": "infeasible_inaccurate",
    "dual_infeasible": "unbounded",
    "almost_dual_infeasible": "unbounded_inaccurate",
    "max_iterations": "user_limit",
}


class IpmAgents:
    """The batch solved by ``trajopt.solvers.solve_ocp``, a batched structure-exploiting
    interior-point method for stage-wise QPs with small PSD cones (Riccati recursion per
    problem, each problem with its own iterates): one call per batch, no loop over agents.

    Clarabel-named settings that the solver knows are passed on (``tol_gap_abs``, ...); an
    agent that does not end ``solved`` is retried with
    :data:`~trajopt.controllers.convex.RETRY_SETTINGS` like the Clarabel solver's agents, and
    keeps its first usable attempt (:class:`BatchSolution`). Each
    agent's program is solved with its used separation slots only (one call per distinct slot
    count): an idle slot is a variable of the interior-point iteration, so padding to the
    batch's capacity would make an agent's answer depend on the agents batched with it.
    """

    name = "ipm"

    def __init__(self) -> None:
        try:
            from trajopt.solvers import OCPProblem, OCPSettings, solve_ocp  # noqa: F401
        except ImportError as exc:
            raise InputError(
                f"agent solver 'ipm' needs trajopt.solvers (the batched interior-point solver): "
                f"{exc}"
            ) from None

    def new_step(self) -> None:
        pass

    def solve(
        self,
        prog: StagePrograms,
        agents: NDArray[np.int_],
        select: NDArray[np.int_],
        settings: Mapping[str, Any],
    ) -> BatchSolution:
        from dataclasses import fields

        from trajopt.solvers import OCPSettings

        select = np.asarray(select, dtype=np.int64)
        out = _empty_solution(prog, len(select))
        known = {f.name for f in fields(OCPSettings)}
        base = {**CLARABEL_SETTINGS, **settings}
        counts = prog.slots[select]
        for k in np.unique(counts).tolist():
            # each agent's program with its own slots only (the used slots come first), so that
            # its answer does not depend on which agents share its batch
            mine = np.flatnonzero(counts == k)
            arrays = _with_slots(prog, select[mine], int(k))
            out.u[mine, :, NU0 + k :] = 0.0
            self._solve_batch(arrays, mine, out, known, base)
        return out

    @staticmethod
    def _solve_batch(arrays: dict, rows: Array, out: BatchSolution, known: set, base: dict):
        from trajopt.solvers import OCPProblem, OCPSettings, solve_ocp

        nu = arrays["B"].shape[-1]
        todo = np.arange(len(rows))
        for n_att, extra in enumerate([{}] + list(RETRY_SETTINGS), 1):
            if not len(todo):
                break
            opts = {k: v for k, v in {**base, **extra}.items() if k in known}
            part = {k: a[todo] for k, a in arrays.items()}
            t0 = time.perf_counter()
            try:
                sol = solve_ocp(OCPProblem(**part), OCPSettings(**opts), check_convexity=False)
            except BaseException as exc:
                if not recordable_error(exc):
                    raise
                for pos in rows[todo].tolist():
                    out.attempts[pos] += 1
                    out.attempt_statuses[pos].append("solver_error")
                break
            share = (time.perf_counter() - t0) / len(todo)
            if n_att == 1:
                out.batch[rows[todo]] = len(todo)
            for j, pos in enumerate(rows[todo].tolist()):
                word = sol.status[j]
                status = IPM_STATUS.get(word, "solver_error")
                out.attempts[pos] += 1
                out.solve_time[pos] += share
                out.wall_time[pos] += share
                if _record_attempt(out, pos, n_att, status, word, int(sol.iterations[j])):
                    out.x[pos], out.u[pos, :, :nu] = sol.x[j], sol.u[j]
            todo = todo[[out.status[p] != "optimal" for p in rows[todo].tolist()]]


def _with_slots(prog: StagePrograms, rows: Array, k: int) -> dict[str, Array]:
    """The programs of the agents ``rows`` as ``OCPProblem`` arrays with their first ``k``
    separation slots only (inputs ``NU0 + k``, rows ``NC0 + 2 k``)."""
    nu, nc = NU0 + k, NC0 + 2 * k
    a = {key: v[rows] for key, v in prog.ocp_fields().items()}
    a["B"] = a["B"][..., :nu]
    a["R"] = a["R"][..., :nu, :nu]
    a["r"] = a["r"][..., :nu]
    a["C"] = a["C"][:, :, :nc]
    a["D"] = a["D"][:, :, :nc, :nu]
    a["lo"] = a["lo"][:, :, :nc]
    a["hi"] = a["hi"][:, :, :nc]
    return a


Factory = Callable[[], AgentSolver]
_REGISTRY: dict[str, Factory] = {
    "clarabel": ClarabelAgents,
    "clarabel-block": ClarabelBlock,
    "ipm": IpmAgents,
}


def register_agent_solver(name: str, factory: Factory, replace: bool = False) -> None:
    """Make ``DecentralizedMPC(solver=name)`` solve its agents with ``factory()``.

    ``factory()`` returns an object with the :class:`AgentSolver` interface. An existing name
    is refused unless ``replace``.

    Examples
    --------
    >>> register_agent_solver("mine", ClarabelAgents)
    >>> "mine" in agent_solver_names()
    True
    >>> unregister_agent_solver("mine")
    """
    if not isinstance(name, str) or not name:
        raise InputError(f"agent solver name must be a non-empty string, got {name!r}")
    if name in _REGISTRY and not replace:
        raise InputError(f"agent solver {name!r} is already registered (pass replace=True)")
    if not callable(factory):
        raise InputError(f"agent solver {name!r}: factory must be callable")
    _REGISTRY[name] = factory


def unregister_agent_solver(name: str) -> None:
    """Remove an agent solver registered with :func:`register_agent_solver`."""
    _REGISTRY.pop(name, None)


def agent_solver_names() -> tuple[str, ...]:
    """The registered agent solvers."""
    return tuple(_REGISTRY)


def make_agent_solver(name: str) -> AgentSolver:
    """A new agent solver registered as ``name``."""
    if not isinstance(name, str) or name not in _REGISTRY:
        raise InputError(f"solver must be one of {', '.join(map(repr, _REGISTRY))}, got {name!r}")
    return _REGISTRY[name]()


__all__ = [
    "AgentSolver",
    "BatchSolution",
    "ClarabelAgents",
    "ClarabelBlock",
    "IpmAgents",
    "agent_solver_names",
    "make_agent_solver",
    "register_agent_solver",
    "unregister_agent_solver",
]
