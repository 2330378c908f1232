"""A group of agents of the decentralized convex MPC: the agent-side computation.

An :class:`AgentGroup` owns some agents (all of them in process, one partition on a Dask
worker) and does, for each owned agent, exactly what that agent would do on its own computer:

1. :meth:`AgentGroup.begin_step`: roll its shifted plan out on the exact plant from its state
   (the nominal) and take its position trust radius from its measured edges; both are
   broadcast;
2. :meth:`AgentGroup.setup`: from its neighbours' broadcasts (nominal, trust radius) build its
   step program (:func:`~.program.stage_programs`; the neighbours' plans enter as data);
3. :meth:`AgentGroup.sweep`: with the neighbours' latest iterates held, solve its program and
   move its iterate toward the solution, ``x_i <- x_i + gamma (x_i* - x_i)``;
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
    Limits,
    bearing_terms,
    from_stage,
    set_sweep_data,
    stage_programs,
    to_stage,
)
from trajopt.controllers.decentralized.solvers import make_agent_solver
from trajopt.lie import vee

Array = np.ndarray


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

    def edge_halo_ids(self) -> Array:
        """:attr:`edge_halo` (a method, so that it can be called on a Dask actor)."""
        return self.edge_halo

    # ------------------------------------------------------------------ phase 1
    def reset(self) -> None:
        """Forget the plans (a new run)."""
        self._plan_v = None
        self._plan_w = None

    def begin_step(self, positions: Array, rotations: Array, halo_positions: Array) -> dict:
        """The owned agents' nominals and trust radii from their states ``positions (n_o, 3)``,
        ``rotations (n_o, 3, 3)`` and the current positions of :attr:`edge_halo`."""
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
        # measured by (the centralized model uses the team's shortest edge)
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
        self._rho = sp.trust_radius * shortest
        return {"P": P, "R": R, "rho": self._rho}

    # ------------------------------------------------------------------ phase 2
    def setup(
        self,
        halo: Array,
        halo_P: Array,
        halo_R: Array,
        halo_rho: Array,
        slot_partner: Array,
        slot_used: Array,
        boundary: Array | None = None,
    ) -> dict[str, Array]:
        """Build the owned agents' step programs from the messages of the agents ``halo``
        (global ids; their nominal ``halo_P (H+1, n_h, 3)``, ``halo_R`` and trust radii) and
        the guarded pairs: ``slot_partner (n_o, q)`` global ids, ``slot_used (n_o, q)``.
        ``boundary``: rows of the owned agents other groups hear (all by default); returns
        their initial iterates (:meth:`iterates`), as :meth:`sweep` does after each sweep."""
        sp = self.spec
        n_o = len(self.owned)
        self.halo = np.asarray(halo, dtype=np.int64)
        loc = np.full(sp.n, -1, dtype=np.int64)
        loc[self.owned] = np.arange(n_o)
        loc[self.halo] = n_o + np.arange(len(self.halo))
        self._loc = loc
        Pn = np.concatenate([self._P, halo_P], axis=1)
        Rn = np.concatenate([self._R, halo_R], axis=1)
        e = np.asarray(sp.edges)[self._edge_rows]
        el = loc[e]
        if (el < 0).any():  # pragma: no cover - the router always sends the edge neighbours
            raise RuntimeError("an edge neighbour's message is missing")
        bt = bearing_terms(
            sp.bearing_model, Pn, Rn, el, np.asarray(sp.desired)[self._edge_rows], n_o
        )
        slot_used = np.asarray(slot_used, dtype=bool)
        part = np.where(slot_used, loc[np.asarray(slot_partner, dtype=np.int64)], 0)
        if (part[slot_used] < 0).any():  # pragma: no cover
            raise RuntimeError("a guarded partner's message is missing")
        H = sp.horizon
        own_P = np.swapaxes(self._P, 0, 1)  # (n_o, H+1, 3)
        diff = own_P[:, None, :H] - np.swapaxes(Pn, 0, 1)[part][:, :, :H]  # (n_o, q, H, 3)
        nrm = np.linalg.norm(diff, axis=-1, keepdims=True)
        dirs = np.where(slot_used[..., None, None], diff / np.where(nrm > 0, nrm, 1.0), 0.0)
        Rb = np.swapaxes(self._R, 0, 1)
        vb = np.swapaxes(self._vbar, 0, 1)
        self._prog = stage_programs(sp.limits, Rb, own_P, vb, self._rho, bt, dirs, slot_used)
        self._bt, self._dirs, self._used, self._part = bt, dirs, slot_used, part
        self._Rb, self._vb = Rb, vb
        # the initial iterate: the nominal itself (feasible for every agent's program)
        wq = vee(np.swapaxes(Rb[:, :-1], -1, -2) @ Rb[:, 1:]) / sp.limits.eps
        zero_slack = np.zeros((n_o, H, slot_used.shape[1]))
        x, u = to_stage(Rb, Rb[:, 1:], vb, wq, own_P[:, 1:], zero_slack)
        x[:, 0, 9:] = own_P[:, 0]
        self._x, self._u = x, u
        # every agent starts at its nominal: the program of the first round
        set_sweep_data(self._prog, sp.limits, Rb, vb, bt, dirs, slot_used, part, Pn[1:], Rn[1:])
        self._ok = np.zeros(n_o, dtype=bool)
        self._statuses: Counter = Counter()
        self._failed: dict[int, int] = {}
        self._iters: list[int] = []
        self._walls: list[float] = []
        self._solve_time = 0.0
        self.solver.new_step()
        self._boundary = None if boundary is None else np.asarray(boundary, dtype=np.int64)
        return self.iterates(self._boundary)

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
        """One Jacobi (or, with ``select`` a colour class and ``gamma = 1``, Gauss-Seidel) update
        of the owned agents ``select`` (rows; all by default) with the halo's latest iterates
        ``halo_p (H, n_h, 3)``, ``halo_X (H, n_h, 3, 3)`` held; returns the boundary agents'
        new iterates."""
        own = self.iterates()
        p_it = np.concatenate([own["p"], halo_p], axis=1)
        X_it = np.concatenate([own["X"], halo_X], axis=1)
        sp = self.spec
        set_sweep_data(
            self._prog,
            sp.limits,
            self._Rb,
            self._vb,
            self._bt,
            self._dirs,
            self._used,
            self._part,
            p_it,
            X_it,
        )
        rows = np.arange(len(self.owned)) if select is None else np.asarray(select, np.int64)
        if not len(rows):
            return self.iterates(self._boundary)
        sol = self.solver.solve(self._prog, self.owned, rows, self.settings)
        good = np.array([s in ("optimal", "optimal_inaccurate") for s in sol.status], bool)
        for s in sol.status:
            self._statuses[s] += 1
        for r, s in zip(rows.tolist(), sol.status, strict=True):
            if s != "optimal":
                a = int(self.owned[r])
                self._failed[a] = self._failed.get(a, 0) + 1
        self._iters += [int(i) for i in sol.iterations]
        self._solve_time += float(np.sum(sol.solve_time))
        self._walls += [float(t) for t in sol.wall_time]
        upd = rows[good]
        self._x[upd] += gamma * (sol.x[good] - self._x[upd])
        self._u[upd] += gamma * (sol.u[good] - self._u[upd])
        self._ok[upd] = True
        return self.iterates(self._boundary)

    # ------------------------------------------------------------------ phase 4
    def finish(self) -> dict[str, Any]:
        """First inputs ``v, w (n_o, 3)`` of the owned agents, their plans kept for the next
        step, and the step's record: status counts, failed agents (number of failed solves),
        the agents that fell back to their shifted plan, iterations and solver time."""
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
        return {
            "v": v[0].copy(),
            "w": w[0].copy(),
            "plan_p": np.swapaxes(p, 0, 1),
            "plan_X": np.swapaxes(X, 0, 1),
            "statuses": dict(self._statuses),
            "failed": dict(self._failed),
            "fallback": self.owned[back].tolist(),
            "iterations": self._iters,
            "solve_time": self._solve_time,
            "walls": self._walls,
        }

    def program(self):
        """The owned agents' current step programs (:class:`~.program.StagePrograms`)."""
        return self._prog


__all__ = ["AgentGroup", "TeamSpec"]
