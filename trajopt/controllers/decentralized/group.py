"""A group of agents of the decentralized convex MPC: the agent-side computation.

An :class:`AgentGroup` owns some agents (all of them in process, one partition on a Dask
worker) and does, for each owned agent, exactly what that agent would do on its own computer:

1. :meth:`AgentGroup.begin_step`: roll its shifted plan out on the exact plant from its state
   (the nominal) and take its position trust radius from its measured edges; both are
   broadcast;
2. :meth:`AgentGroup.setup`: from its neighbours' broadcasts (nominal, trust radius) build its
   step program (:func:`~.program.stage_programs`; the neighbours' plans enter as data);
3. :meth:`AgentGroup.sweep`: with the neighbours' latest iterates held, solve its program and
   move its iterate toward (or, over-relaxed, past) the solution, ``x_i <- x_i + gamma (x_i* -
   x_i)``;
4. :meth:`AgentGroup.finish`: apply the first input of its final iterate and keep the plan
   (the shifted plan when no solve of the step succeeded).

Everything is vectorised over the owned agents; the group reads only its agents' states and
plans and the messages of their neighbours (the "halo"), indexed locally as owned first.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.controllers.convex.model import nominal_rollout
from trajopt.controllers.decentralized.program import (
    NU0,
    Limits,
    StagePrograms,
    bearing_terms,
    from_stage,
    least_slacks,
    row_values,
    set_slots,
    set_sweep_data,
    stage_programs,
    to_stage,
    with_capacity,
)
from trajopt.controllers.decentralized.solvers import make_agent_solver
from trajopt.lie import vee

Array = np.ndarray
SQRT3 = float(np.sqrt(3.0))
#: A candidate row starts in a program when its nominal gap is within this many ``eps v_max``
#: of binding: how far two agents close in one step at full speed (``2 sqrt3 eps v_max``).
NEAR_BINDING = 2.0 * SQRT3
#: Re-solves of one agent per round for separation rows its solution violated.
MAX_ACTIVATIONS = 4


def _rows_of(prog: StagePrograms, rows: Array) -> StagePrograms:
    """The programs of the agents ``rows`` (copies)."""
    return StagePrograms(**{k: getattr(prog, k)[rows] for k in prog.__dataclass_fields__})


@dataclass(frozen=True)
class TeamSpec:
    """What every agent knows before the run: the graph, the desired bearings, the horizon, the
    program's constants (:class:`~.program.Limits`), the bearing model and the trust radius
    factor."""

    n: int
    horizon: int
    edges: NDArray[np.int_]
    desired: Array
    limits: Limits
    bearing_model: str
    trust_radius: float
    lazy_pairs: bool = True
    #: ConvexMPC's alignment margin and trust growth (the trust radius of stage k is ``1 +
    #: trust_growth (k - 1)`` times that of stage 1).
    alignment_margin: float = 1.0
    trust_growth: float = 0.0


class AgentGroup:
    """The agent-side computation for the agents ``owned`` (module docstring).

    Parameters
    ----------
    spec : TeamSpec
    owned : array of int
        Global ids of the agents this group computes for.
    solver : str
        A registered agent solver (:func:`~.solvers.make_agent_solver`).
    settings : dict
        Clarabel settings passed to every solve.
    """

    def __init__(
        self, spec: TeamSpec, owned: Any, solver: str = "clarabel", settings: dict | None = None
    ) -> None:
        self.spec = spec
        self.owned = np.asarray(owned, dtype=np.int64)
        self.solver = make_agent_solver(solver)
        self.settings = dict(settings or {})
        e = np.asarray(spec.edges, dtype=np.int64)
        mine = np.zeros(spec.n, bool)
        mine[self.owned] = True
        self._edge_rows = np.flatnonzero(mine[e[:, 0]] | mine[e[:, 1]])
        ends = np.unique(e[self._edge_rows].ravel())
        #: Agents whose current position the group needs for its trust radii (edge neighbours).
        self.edge_halo = ends[~mine[ends]]
        self._plan_v: Array | None = None
        self._plan_w: Array | None = None
        self._kept_pairs = np.zeros(0, dtype=np.int64)

    def edge_halo_ids(self) -> Array:
        """:attr:`edge_halo` (a method, so that it can be called on a Dask actor)."""
        return self.edge_halo

    # ------------------------------------------------------------------ phase 1
    def reset(self) -> None:
        """Forget the plans (a new run)."""
        self._plan_v = None
        self._plan_w = None
        self._kept_pairs = np.zeros(0, dtype=np.int64)

    def begin_step(
        self,
        positions: Array,
        rotations: Array,
        halo_positions: Array,
        nearest: Array | None = None,
    ) -> dict:
        """The owned agents' nominals and trust radii from their states ``positions (n_o, 3)``,
        ``rotations (n_o, 3, 3)``, the current positions of :attr:`edge_halo` and each owned
        agent's distance to its nearest other agent ``nearest (n_o,)`` (sensed; ``None``: not
        used)."""
        sp, H, n_o = self.spec, self.spec.horizon, len(self.owned)
        if self._plan_v is None or self._plan_w is None:
            v = np.zeros((H, n_o, 3))
            w = np.zeros((H, n_o, 3))
        else:
            v = np.concatenate([self._plan_v[1:], self._plan_v[-1:]])
            w = np.concatenate([self._plan_w[1:], self._plan_w[-1:]])
        P, R = nominal_rollout(positions, rotations, v, w, sp.limits.eps)
        self._vbar, self._wbar = v, w
        self._P, self._R = P, R
        # trust radius: trust_radius x the shortest current edge the agent measures or is
        # measured by, or its distance to the nearest agent if shorter (the centralized model
        # uses the team's shortest edge)
        where = np.full(sp.n, -1, dtype=np.int64)
        where[self.owned] = np.arange(n_o)
        where[self.edge_halo] = n_o + np.arange(len(self.edge_halo))
        pos = np.concatenate([positions, halo_positions])
        e = np.asarray(sp.edges)[self._edge_rows]
        d = np.linalg.norm(pos[where[e[:, 0]]] - pos[where[e[:, 1]]], axis=-1)
        shortest = np.full(n_o, np.inf)
        for col in (0, 1):
            loc = where[e[:, col]]
            ok = loc < n_o
            np.minimum.at(shortest, loc[ok], d[ok])
        if nearest is not None:
            shortest = np.minimum(shortest, np.asarray(nearest, dtype=float))
        self._rho = sp.trust_radius * shortest
        return {"P": P, "R": R, "rho": self._rho}

    # ------------------------------------------------------------------ phase 2
    def setup(
        self,
        halo: Array,
        halo_P: Array,
        halo_R: Array,
        halo_rho: Array,
        cand_partner: Array,
        cand_used: Array,
        cand_radius: Array,
        boundary: Array | None = None,
    ) -> dict[str, Array]:
        """Build the owned agents' step programs from the messages of the agents ``halo``
        (global ids; their nominal ``halo_P (H+1, n_h, 3)``, ``halo_R`` and trust radii) and
        the pairs whose separation rows can bind: ``cand_partner (n_o, q)`` global ids,
        ``cand_used (n_o, q)``, ``cand_radius (n_o, q)`` their radii ``r_ij`` of this step. A
        candidate pair enters an agent's program when its row is near binding at the nominal,
        when it was in the program at the last step, or when the agent's solution violates it
        (then the agent solves again: :meth:`sweep`); with ``spec.lazy_pairs`` false every
        candidate is in from the start.
        ``boundary``: rows of the owned agents other groups hear (all by default); returns
        their initial iterates (:meth:`iterates`), as :meth:`sweep` does after each sweep."""
        sp = self.spec
        lim = sp.limits
        n_o = len(self.owned)
        H = sp.horizon
        self.halo = np.asarray(halo, dtype=np.int64)
        loc = np.full(sp.n, -1, dtype=np.int64)
        loc[self.owned] = np.arange(n_o)
        loc[self.halo] = n_o + np.arange(len(self.halo))
        Pn = np.concatenate([self._P, halo_P], axis=1)
        Rn = np.concatenate([self._R, halo_R], axis=1)
        e = np.asarray(sp.edges)[self._edge_rows]
        el = loc[e]
        if (el < 0).any():  # pragma: no cover - the router always sends the edge neighbours
            raise RuntimeError("an edge neighbour's message is missing")
        bt = bearing_terms(
            sp.bearing_model, Pn, Rn, el, np.asarray(sp.desired)[self._edge_rows], n_o,
            sp.alignment_margin,
        )  # fmt: skip
        used = np.asarray(cand_used, dtype=bool)
        glob = np.where(used, np.asarray(cand_partner, dtype=np.int64), 0)
        part = np.where(used, loc[glob], 0)
        radius = np.where(used, np.asarray(cand_radius, dtype=float), 0.0)
        if (part[used] < 0).any():  # pragma: no cover
            raise RuntimeError("a guarded partner's message is missing")
        own_P = np.swapaxes(self._P, 0, 1)  # (n_o, H+1, 3)
        diff = own_P[:, None, :H] - np.swapaxes(Pn, 0, 1)[part][:, :, :H]  # (n_o, q, H, 3)
        nrm = np.linalg.norm(diff, axis=-1, keepdims=True)
        dirs = np.where(used[..., None, None], diff / np.where(nrm > 0, nrm, 1.0), 0.0)
        # which candidates start in the programs
        if sp.lazy_pairs:
            gap = np.einsum(
                "bqka,bqka->bqk", dirs, own_P[:, None, 1:] - np.swapaxes(Pn, 0, 1)[part][:, :, 1:]
            )
            near = (gap - radius[..., None]).min(axis=-1) < NEAR_BINDING * lim.eps * lim.v_max
            keys = self.owned[:, None] * sp.n + glob
            active = used & (near | np.isin(keys, self._kept_pairs))
        else:
            active = used.copy()
        self._cand = {"glob": glob, "part": part, "dirs": dirs, "used": used, "radius": radius}
        self._active = active
        Rb = np.swapaxes(self._R, 0, 1)
        vb = np.swapaxes(self._vbar, 0, 1)
        self._Rb, self._vb, self._bt = Rb, vb, bt
        cap = int(active.sum(axis=1).max(initial=0))
        grow = 1.0 + sp.trust_growth * np.arange(H)
        self._prog = stage_programs(lim, Rb, own_P, vb, self._rho[:, None] * grow, bt, cap)
        self._compact(np.arange(n_o))
        # the initial iterate: the nominal itself (feasible for every agent's program)
        wq = vee(np.swapaxes(Rb[:, :-1], -1, -2) @ Rb[:, 1:]) / lim.eps
        x, u = to_stage(Rb, Rb[:, 1:], vb, wq, own_P[:, 1:], np.zeros((n_o, H, cap)))
        x[:, 0, 9:] = own_P[:, 0]
        self._x, self._u = x, u
        # every agent starts at its nominal: the program of the first round
        self._hold(Pn[1:], Rn[1:])
        self._ok = np.zeros(n_o, dtype=bool)
        self._statuses: Counter = Counter()
        self._attempt_statuses: Counter = Counter()
        self._failed: dict[int, int] = {}
        self._iters: list[int] = []
        self._walls: list[float] = []
        self._batches: list[int] = []
        self._solve_time = 0.0
        self._activations = 0
        self._unresolved: set[int] = set()
        self._steps: list[float] = []
        self.solver.new_step()
        self._boundary = None if boundary is None else np.asarray(boundary, dtype=np.int64)
        return self.iterates(self._boundary)

    def _compact(self, rows: Array) -> None:
        """The slots of the agents ``rows``: their active candidates, in candidate order."""
        c = self._cand
        cap = self._prog.capacity
        if not hasattr(self, "_slot_part") or self._slot_part.shape[1] != cap:
            n_o = len(self.owned)
            H = self.spec.horizon
            self._slot_part = np.zeros((n_o, cap), dtype=np.int64)
            self._slot_dirs = np.zeros((n_o, cap, H, 3))
            self._slot_used = np.zeros((n_o, cap), dtype=bool)
            self._slot_radius = np.zeros((n_o, cap))
            rows = np.arange(n_o)
        if not cap or not len(rows):
            return
        order = np.argsort(~self._active[rows], axis=1, kind="stable")[:, :cap]
        take = np.take_along_axis
        self._slot_used[rows] = take(self._active[rows], order, axis=1)
        self._slot_part[rows] = take(c["part"][rows], order, axis=1)
        self._slot_dirs[rows] = take(c["dirs"][rows], order[..., None, None], axis=1)
        self._slot_radius[rows] = take(c["radius"][rows], order, axis=1)
        set_slots(
            self._prog, self.spec.limits, self._Rb, self._vb, rows,
            self._slot_dirs[rows], self._slot_used[rows], self._slot_radius[rows],
        )  # fmt: skip

    def _hold(self, p_it: Array, X_it: Array, rows: Array | None = None) -> None:
        """The data of the programs ``rows`` (all by default) that depend on the held iterates
        of the local agents."""
        set_sweep_data(
            self._prog, self.spec.limits, self._Rb, self._vb, self._bt, self._slot_dirs,
            self._slot_used, self._slot_part, self._slot_radius, p_it, X_it, rows,
        )  # fmt: skip

    def _violated(self, rows: Array, x: Array, p_it: Array) -> Array:
        """``(len(rows), q)`` mask of the candidate rows not in the programs that the
        solutions ``x (b, H+1, 12)`` of the agents ``rows`` violate (partners held)."""
        c = self._cand
        gap = self._gaps(rows, x, p_it)
        r = c["radius"][rows]
        tol = 1e-7 * np.maximum(1.0, r)
        return c["used"][rows] & ~self._active[rows] & ((gap.min(axis=-1) - r) < -tol)

    def iterates(self, which: Array | None = None) -> dict[str, Array]:
        """The owned agents' current iterates ``p (H, k, 3)``, ``X (H, k, 3, 3)`` (all owned, or
        the rows ``which``)."""
        sel = slice(None) if which is None else np.asarray(which, dtype=np.int64)
        X, _, _, p = from_stage(self._Rb[sel], self._x[sel], self._u[sel])
        return {"p": np.swapaxes(p, 0, 1), "X": np.swapaxes(X, 0, 1)}

    def full_iterate(self) -> dict[str, Array]:
        """The owned agents' current iterates ``X (H, n_o, 3, 3)``, ``v, omega, p (H, n_o, 3)``
        (unclipped; diagnostics)."""
        X, v, w, p = from_stage(self._Rb, self._x, self._u)
        sw = np.swapaxes
        return {"X": sw(X, 0, 1), "v": sw(v, 0, 1), "omega": sw(w, 0, 1), "p": sw(p, 0, 1)}

    def nominal(self) -> dict[str, Array]:
        """The owned agents' nominal of this step: ``P (H+1, n_o, 3)``, ``R``, ``vbar, wbar (H,
        n_o, 3)`` (the shifted plan) and the trust radii ``rho``."""
        return {"P": self._P, "R": self._R, "vbar": self._vbar, "wbar": self._wbar,
                "rho": self._rho}  # fmt: skip

    # ------------------------------------------------------------------ phase 3
    def sweep(
        self, halo_p: Array, halo_X: Array, select: Array | None = None, gamma: float = 0.5
    ) -> dict[str, Array]:
        """One Jacobi (or, with ``select`` a colour class and ``gamma >= 1``, Gauss-Seidel) update
        of the owned agents ``select`` (rows; all by default) with the halo's latest iterates
        ``halo_p (H, n_h, 3)``, ``halo_X (H, n_h, 3, 3)`` held; returns the boundary agents'
        new iterates.

        An agent whose solution violates a candidate separation row that is not in its program
        gets that row and solves again (at most :data:`MAX_ACTIVATIONS` times): its final
        answer then meets every candidate row, so it is also the optimum of the program with
        all of them. An agent still violating one after the last re-solve keeps that answer
        and is recorded (``unresolved`` in :meth:`finish`)."""
        rows = np.arange(len(self.owned)) if select is None else np.asarray(select, np.int64)
        if not len(rows):
            return self.iterates(self._boundary)
        own = self.iterates()
        p_it = np.concatenate([own["p"], halo_p], axis=1)
        X_it = np.concatenate([own["X"], halo_X], axis=1)
        self._hold(p_it, X_it, None if select is None else rows)
        H = self.spec.horizon
        nx, nu = self._x.shape[-1], self._u.shape[-1]
        xs = np.full((len(rows), H + 1, nx), np.nan)
        us = np.full((len(rows), H, nu), np.nan)
        good = np.zeros(len(rows), dtype=bool)
        todo = np.arange(len(rows))
        for attempt in range(MAX_ACTIVATIONS + 1):
            sol = self.solver.solve(self._prog, self.owned, rows[todo], self.settings)
            ok = np.array([s in ("optimal", "optimal_inaccurate") for s in sol.status], bool)
            self._record(rows[todo], sol)
            if us.shape[-1] != sol.u.shape[-1]:  # the programs grew slots
                us = np.pad(us, [(0, 0), (0, 0), (0, sol.u.shape[-1] - us.shape[-1])])
            xs[todo], us[todo], good[todo] = sol.x, sol.u, ok
            if not self.spec.lazy_pairs:
                break
            viol = self._violated(rows[todo[ok]], sol.x[ok], p_it)
            again = todo[ok][viol.any(axis=1)]
            if not len(again):
                break
            if attempt == MAX_ACTIVATIONS:  # kept, but its plan breaks a row it never had
                self._unresolved.update(self.owned[rows[again]].tolist())
                break
            self._activate(rows[again], viol[viol.any(axis=1)], p_it, X_it)
            todo = again
        upd = rows[good]
        if self._u.shape[-1] != us.shape[-1]:
            self._u = np.pad(self._u, [(0, 0), (0, 0), (0, us.shape[-1] - self._u.shape[-1])])
        step = np.full(len(upd), gamma)
        if gamma > 1.0:
            step = 1.0 + self._extrapolation(upd, xs[good], us[good], p_it, gamma - 1.0)
        self._steps += step.tolist()
        self._x[upd] += step[:, None, None] * (xs[good] - self._x[upd])
        self._u[upd] += step[:, None, None] * (us[good] - self._u[upd])
        self._ok[upd] = True
        return self.iterates(self._boundary)

    def _gaps(self, rows: Array, x: Array, p_it: Array | None) -> Array:
        """``(len(rows), q, H)``: each candidate row's ``g'(p_i - p_j)`` at the stage points
        ``x (b, H+1, 12)`` of the agents ``rows``, partners held at ``p_it`` (``None``: the
        partners' part left out, for a direction ``x``)."""
        c = self._cand
        own = x[:, None, 1:, 9:]
        if p_it is not None:
            own = own - np.swapaxes(p_it, 0, 1)[c["part"][rows]]  # partner at stage k + 1
        return np.einsum("bqka,bqka->bqk", c["dirs"][rows], own)

    def _extrapolation(self, rows: Array, xs: Array, us: Array, p_it: Array, t: float) -> Array:
        """The largest ``t_i <= t`` per agent ``rows`` such that ``x_i* + t_i (x_i* - x_i)``
        meets every linear row of its program and every candidate separation row (partners
        held), i.e. over-relaxation that keeps each solve's rows; 0 where it cannot."""
        prog, c = self._prog, self._cand
        dx, du = xs - self._x[rows], us - self._u[rows]
        C, D = prog.C[rows], prog.D[rows]
        row, drow = row_values(C, D, xs, us), row_values(C, D, dx, du)
        lo, hi = prog.lo[rows], prog.hi[rows]
        with np.errstate(divide="ignore", invalid="ignore"):
            up = np.where(drow > 1e-14, (hi - row) / drow, np.inf)
            down = np.where(drow < -1e-14, (lo - row) / drow, np.inf)
        lim = np.minimum(np.nan_to_num(up, nan=np.inf), np.nan_to_num(down, nan=np.inf))
        best = np.clip(lim.min(axis=(1, 2)), 0.0, t)
        best[np.isin(self.owned[rows], list(self._unresolved))] = 0.0  # kept while breaking a row
        if c["used"].shape[1]:  # candidate rows, in the program or not: gap(t) >= r_ij
            gap, dgap = self._gaps(rows, xs, p_it), self._gaps(rows, dx, None)
            r = c["radius"][rows][..., None]
            with np.errstate(divide="ignore", invalid="ignore"):
                tg = np.where(dgap < -1e-14, (r - gap) / dgap, np.inf)
            tol = 1e-7 * np.maximum(1.0, r)  # the tolerance of :meth:`_violated`
            tg = np.where(c["used"][rows][..., None] & (gap >= r - tol), tg, np.inf)
            best = np.minimum(best, np.clip(tg.min(axis=(1, 2), initial=np.inf), 0.0, t))
        return best

    def _record(self, rows: Array, sol) -> None:
        for r, s in zip(rows.tolist(), sol.status, strict=True):
            self._statuses[s] += 1
            if s not in ("optimal", "optimal_inaccurate"):  # a used solve is not a failure
                a = int(self.owned[r])
                self._failed[a] = self._failed.get(a, 0) + 1
        for words in sol.attempt_statuses:
            self._attempt_statuses.update(words)
        self._iters += [int(i) for i in sol.iterations]
        self._walls += [float(t) for t in sol.wall_time]
        self._batches += [int(b) for b in sol.batch]
        self._solve_time += float(np.sum(sol.solve_time))

    def _activate(self, rows: Array, mask: Array, p_it: Array, X_it: Array) -> None:
        """Put the candidates ``mask (len(rows), q)`` into the programs of the agents ``rows``
        (growing every program's slot capacity if needed), refresh their data with the held
        iterates ``p_it``, ``X_it`` and re-derive the iterates' slacks for the new slot order
        from the refreshed bounds."""
        self._active[rows] |= mask
        self._activations += int(mask.sum())
        need = int(self._active[rows].sum(axis=1).max(initial=0))
        lim = self.spec.limits
        if need > self._prog.capacity:
            self._prog = with_capacity(self._prog, need, lim.penalty)
            self._compact(np.arange(len(self.owned)))
            pad = need - (self._u.shape[-1] - NU0)
            self._u = np.pad(self._u, [(0, 0), (0, 0), (0, pad)])
        else:
            self._compact(rows)
        self._hold(p_it, X_it, rows)
        self._u[rows] = least_slacks(_rows_of(self._prog, rows), self._x[rows], self._u[rows])

    # ------------------------------------------------------------------ phase 4
    def finish(self) -> dict[str, Any]:
        """First inputs ``v, w (n_o, 3)`` of the owned agents, their plans kept for the next
        step, and the step's record: status counts (of the solves and of their attempts), failed
        agents (number of failed solves), the agents that fell back to their shifted plan,
        iterations and solver time."""
        sp = self.spec
        X, v, w, p = from_stage(self._Rb, self._x, self._u)
        lim = sp.limits
        v = np.clip(np.swapaxes(v, 0, 1), -lim.v_max, lim.v_max)
        w = np.clip(np.swapaxes(w, 0, 1), -lim.omega_max, lim.omega_max)
        # an agent none of whose solves succeeded keeps its shifted plan (its first input too)
        back = ~self._ok
        v[:, back] = self._vbar[:, back]
        w[:, back] = self._wbar[:, back]
        self._plan_v, self._plan_w = v, w
        keys = self.owned[:, None] * self.spec.n + self._cand["glob"]
        self._kept_pairs = np.sort(keys[self._active])
        return {
            "v": v[0].copy(),
            "w": w[0].copy(),
            "plan_p": np.swapaxes(p, 0, 1),
            "plan_X": np.swapaxes(X, 0, 1),
            "statuses": dict(self._statuses),
            "attempt_statuses": dict(self._attempt_statuses),
            "failed": dict(self._failed),
            "fallback": self.owned[back].tolist(),
            "iterations": self._iters,
            "solve_time": self._solve_time,
            "walls": self._walls,
            "batches": self._batches,
            "pairs_in_programs": int(self._active.sum()),
            "activations": self._activations,
            "unresolved": sorted(self._unresolved),
            "steps": self._steps,
        }

    def program(self):
        """The owned agents' current step programs (:class:`~.program.StagePrograms`)."""
        return self._prog


__all__ = ["AgentGroup", "TeamSpec"]
