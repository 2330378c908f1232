"""DecentralizedMPC: each agent solves its own conv(SO(3)) horizon program from its neighbours'
messages, coordinated by a few damped Jacobi (or Gauss-Seidel) sweeps per step.

``docs/formulation.md`` section 14 derives it. Per step, every agent

1. rolls its shifted plan out from its state (its nominal) and broadcasts it with its position
   trust radius;
2. builds ConvexMPC's step program restricted to its own variables (:mod:`.program`): its lifted
   attitudes under the LMI, positions, inputs, dynamics, bounds and trust regions, every bearing
   term that involves it (the edges it measures and the edges that measure it) and the
   separation rows of the pairs that can bind, its neighbours' variables held at their latest
   broadcast;
3. runs ``sweeps`` rounds of: solve, then ``x_i <- x_i + gamma (x_i* - x_i)``, broadcast (Jacobi,
   ``gamma = 1/2``: every coupling term is pairwise, so each sweep is a descent step of the
   centralized step program and keeps the separation rows satisfied); or, with
   ``coordination="gauss-seidel"``, one colour class of the coupling graph after another,
   over-relaxed (``gamma = 1.6``) as far as every row of the agent's program still holds;
4. applies the first input of its final iterate.

The agents are computed in groups (:class:`~.group.AgentGroup`): one in process, or one per
partition on Dask workers (``client=``), exchanging only the messages of the agents on their
boundaries (:mod:`.distributed`). The controller itself only routes messages and returns inputs;
the simulator owns the plant.
"""

from __future__ import annotations

import time
from collections import Counter
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from trajopt.controllers.convex.model import BEARING_MODELS, SEPARATION_PENALTY, cos_floor
from trajopt.controllers.convex.mpc import ALIGNMENT_MARGIN
from trajopt.controllers.decentralized.group import AgentGroup, TeamSpec
from trajopt.controllers.decentralized.program import Limits
from trajopt.controllers.decentralized.solvers import agent_solver_names
from trajopt.controllers.horizon import (
    DEFAULT_TRANSIT,
    HorizonProblem,
    SeparationRule,
    reachable_pairs,
)
from trajopt.errors import InputError
from trajopt.scenario import Scenario, check_horizon
from trajopt.simulate import State

Array = np.ndarray

COORDINATIONS = ("jacobi", "gauss-seidel")
#: Gauss-Seidel's default over-relaxation: it speeds up the slow collective modes of large teams
#: at no extra solves (docs/formulation.md 14.4 has the measurements).
GS_RELAXATION = 1.6
#: Agent-solve statuses from best to worst: a step's status is the worst word of its solves
#: (a failure ranks above an inaccurate optimum; a word not listed ranks worst).
SEVERITY = (
    "optimal",
    "optimal_inaccurate",
    "user_limit",
    "infeasible_inaccurate",
    "unbounded_inaccurate",
    "infeasible",
    "unbounded",
    "solver_error",
)


def worst_status(words) -> str:
    """The worst of the statuses ``words`` by :data:`SEVERITY` (``"optimal"`` for none).

    Examples
    --------
    >>> worst_status(["optimal", "solver_error", "optimal_inaccurate"])
    'solver_error'
    >>> worst_status([])
    'optimal'
    """
    rank = {w: k for k, w in enumerate(SEVERITY)}
    return max(words, key=lambda w: rank.get(w, len(SEVERITY)), default="optimal")


def partition_agents(points: Array, parts: int) -> list[Array]:
    """Split agents into ``parts`` groups of near-equal size by recursive coordinate bisection of
    ``points (n, 3)`` (the desired positions: the measured graph is geometric there, so few
    edges cross a cut). Deterministic; each group's ids sorted.

    Examples
    --------
    >>> pts = np.array([[0.0, 0, 0], [5, 0, 0], [0.1, 0, 0], [5.1, 0, 0], [2.4, 0, 0]])
    >>> [g.tolist() for g in partition_agents(pts, 2)]
    [[0, 2], [1, 3, 4]]
    """
    points = np.asarray(points, dtype=float)
    n = len(points)
    if not 1 <= parts <= n:
        raise InputError(f"partitions must be in 1..{n}, got {parts!r}")

    def split(ids: Array, k: int) -> list[Array]:
        if k == 1:
            return [np.sort(ids)]
        k1 = k // 2
        ax = int(np.argmax(np.ptp(points[ids], axis=0)))
        order = ids[np.argsort(points[ids, ax], kind="stable")]
        cut = int(round(len(ids) * k1 / k))
        return split(order[:cut], k1) + split(order[cut:], k - k1)

    return split(np.arange(n), int(parts))


def colour_classes(n: int, pairs: Array) -> Array:
    """A proper colouring ``(n,)`` of the graph with edges ``pairs (q, 2)``: greedy in order of
    decreasing degree (agents of one colour share no coupling term).

    Examples
    --------
    A path 0 - 1 - 2 - 3 and a triangle 4 - 5 - 6:

    >>> colour_classes(7, [(0, 1), (1, 2), (2, 3), (4, 5), (5, 6), (4, 6)]).tolist()
    [1, 0, 1, 0, 0, 1, 2]
    """
    nbrs: list[list[int]] = [[] for _ in range(n)]
    for i, j in np.asarray(pairs, dtype=np.int64).reshape(-1, 2).tolist():
        if i != j:
            nbrs[i].append(j)
            nbrs[j].append(i)
    colour = np.full(n, -1, dtype=np.int64)
    for i in sorted(range(n), key=lambda a: -len(nbrs[a])):
        used = {int(colour[j]) for j in nbrs[i] if colour[j] >= 0}
        c = 0
        while c in used:
            c += 1
        colour[i] = c
    return colour


class DecentralizedMPC:
    """Decentralized convex MPC (module docstring; ``docs/formulation.md`` section 14).

    Parameters
    ----------
    horizon : int
        Stages H >= 1 of every agent's program.
    sweeps : int
        Sweeps per step (each agent solves its program once per sweep).
    coordination : {"gauss-seidel", "jacobi"}
        Gauss-Seidel over colour classes of the coupling graph (the agents of one colour at
        once, then the next colour: one round per colour) or damped Jacobi (all agents at once,
        one round per sweep). Over-relaxed Gauss-Seidel with 3 sweeps is the default (three
        solves per agent and step: two left 100 agents at 2.0x the centralized steps,
        ``docs/formulation.md`` section 14 has the measurements).
    damping : float, optional
        The step ``gamma`` of ``x_i <- x_i + gamma (x_i* - x_i)``: 1/2 for Jacobi (the largest
        with a descent guarantee for pairwise coupling; at most 1), :data:`GS_RELAXATION` for
        Gauss-Seidel, where ``1 < gamma < 2`` over-relaxes: each agent steps past its solution
        only as far as every linear row of its program and every candidate separation row
        still hold (per agent; ``info["relaxation_median"]``), which speeds up the slow
        collective modes of large teams (``docs/formulation.md`` 14.4); 1 is plain block
        coordinate descent.
    bearing_model : {"coupled", "joint", "split"}
        ConvexMPC's bearing model (``docs/formulation.md`` 10.2).
    trust_radius : float
        Agent i's planned positions of stage 1 stay within ``trust_radius x`` its shortest
        current edge, or its distance to the nearest agent if that is shorter, of the nominal,
        per coordinate; stage k within ``1 + trust_growth (k - 1)`` times that.
    alignment_margin, trust_growth : float
        As ConvexMPC's: the coupled bearing model's alignment margin
        (:func:`~trajopt.controllers.convex.model.bearing_model_data`; the same default) and the
        growth of the trust radius along the horizon (default 0, ConvexMPC's
        :data:`~trajopt.controllers.convex.mpc.TRUST_GROWTH` is 1: wider late-stage boxes make
        many more pairs able to bind, and the colour rounds of a step grew from 14 to 250 on
        300 agents at H = 10, ``docs/performance.md``).
    safety : float
        The transit fraction of the separation rule of (H)
        (:class:`~trajopt.controllers.horizon.SeparationRule`, as ConvexMPC): a pair keeps
        ``r_ij = min(safety d0, c (d*_min / s*) s(x), |p_i - p_j|)`` (ConvexMPC's separation
        rows with their exact penalty), imposed on every pair that can come that close within
        the horizon, measured or not.
    solver : str
        A registered agent solver (:func:`~.solvers.register_agent_solver`): ``"ipm"`` (the
        default: ``trajopt.solvers``' batched interior-point method, one compiled call per
        batch, each agent with its own iterates; about half Clarabel's CPU time per team step,
        ``docs/performance.md``; its kernels are compiled on first use and cached on disk),
        ``"clarabel"`` (one persistent Clarabel solver per agent) or ``"clarabel-block"``.
    lazy_pairs : bool
        Put a pair's separation rows into an agent's program only when they are near binding
        at the nominal, were there at the last step, or the agent's solution violates them
        (then it solves again): the answers are those of the programs with every pair that can
        bind, from smaller programs. ``False``: every such pair from the start.
    partitions : int
        Groups the agents are computed in (recursive coordinate bisection of the desired
        positions); with ``client`` each group runs on a Dask worker.
    client : dask.distributed.Client, optional
        Run the groups as actors on this client's workers (:mod:`.distributed`).
    solver_options : dict, optional
        Extra Clarabel settings.

    Notes
    -----
    Per-step ``info``: ``status`` ("optimal" when every agent solve of the step was, else the
    worst word of its solves by :data:`SEVERITY`), ``agent_statuses`` (counts over all agent
    solves, each the status of the attempt it used), ``attempt_statuses`` (counts over every
    attempt of those solves, retries included), ``failed_agents`` (agent -> failed
    solves: none usable), ``fallback_agents`` (agents that applied their shifted plan), ``sweeps``,
    ``rounds``, ``iterations`` (median interior-point iterations of an agent solve),
    ``solver_time`` (total inside the solver), ``agent_solve_time`` (its mean per agent solve),
    ``agent_share_median`` (median wall time per agent solve as an amortised share: a batched
    solver's call time divided by the problems it solved together, not one agent's solve alone),
    ``agent_batch_median`` (median problems per such call), ``agent_wall_total`` (total wall time
    of the agent solves: the solver calls and their data hand-over), ``guarded_pairs`` (pairs
    whose rows can bind), ``separation_radius`` (the step's ``r(x)``), ``pair_rows_in_programs``
    (agent-pair slots the programs held at the end, two per pair in both programs),
    ``pair_activations`` (slots added after a violation), ``unresolved_agents`` (agents whose
    kept answer still violated a guarded pair's row after the last re-solve,
    :data:`~.group.MAX_ACTIVATIONS`, in some round of the step), ``wall_time``, ``cpu_time`` (this
    process's CPU time of the step, every thread: on a shared machine it measures the work where
    the wall time measures the load).

    Examples
    --------
    >>> from trajopt import scenario as S
    >>> from trajopt.simulate import simulate
    >>> sc = S.paper_rigid(0)
    >>> tr = simulate(sc, DecentralizedMPC(horizon=2, sweeps=2, solver="clarabel"), steps=3)
    >>> tr.status.tolist(), bool(tr.bearing_error[-1] < tr.bearing_error[0])
    (['optimal', 'optimal', 'optimal'], True)
    >>> sorted(tr.info[0]["agent_statuses"].items())
    [('optimal', 14)]
    """

    name = "dmpc"

    def __init__(
        self,
        horizon: int = 10,
        sweeps: int = 3,
        coordination: str = "gauss-seidel",
        damping: float | None = None,
        bearing_model: str = "coupled",
        trust_radius: float = 0.25,
        safety: float = DEFAULT_TRANSIT,
        solver: str = "ipm",
        lazy_pairs: bool = True,
        partitions: int = 1,
        client: Any = None,
        solver_options: dict[str, Any] | None = None,
        alignment_margin: float = ALIGNMENT_MARGIN,
        trust_growth: float = 0.0,
    ) -> None:
        self.horizon = check_horizon(horizon)
        for key, val, hi in (("alignment_margin", alignment_margin, 1.0),
                             ("trust_growth", trust_growth, np.inf)):  # fmt: skip
            if isinstance(val, bool) or not isinstance(val, int | float) or not 0 <= val <= hi:
                raise InputError(f"{key} must be a number in [0, {hi}], got {val!r}")
        self.alignment_margin = float(alignment_margin)
        self.trust_growth = float(trust_growth)
        if isinstance(sweeps, bool) or not isinstance(sweeps, int | np.integer) or sweeps < 1:
            raise InputError(f"sweeps must be an integer >= 1, got {sweeps!r}")
        self.sweeps = int(sweeps)
        if coordination not in COORDINATIONS:
            raise InputError(f"coordination must be one of {COORDINATIONS}, got {coordination!r}")
        self.coordination = coordination
        if damping is None:
            damping = 0.5 if coordination == "jacobi" else GS_RELAXATION
        jacobi = coordination == "jacobi"
        if not (0 < damping <= 1 if jacobi else 0 < damping < 2):
            span = "(0, 1]" if jacobi else "(0, 2)"
            raise InputError(f"damping must be in {span} for {coordination}, got {damping!r}")
        self.damping = float(damping)
        if bearing_model not in BEARING_MODELS:
            raise InputError(
                f"bearing_model must be one of {BEARING_MODELS}, got {bearing_model!r}"
            )
        self.bearing_model = bearing_model
        if not trust_radius > 0:
            raise InputError(f"trust_radius must be positive, got {trust_radius!r}")
        self.trust_radius = float(trust_radius)
        if isinstance(safety, bool) or not isinstance(safety, int | float) or not 0 <= safety < 1:
            raise InputError(f"safety must be in [0, 1), got {safety!r}")
        self.safety = float(safety)
        self.rule = SeparationRule(transit=self.safety)
        if solver not in agent_solver_names():
            raise InputError(f"solver must be one of {agent_solver_names()}, got {solver!r}")
        self.solver = solver
        self.lazy_pairs = bool(lazy_pairs)
        if isinstance(partitions, bool) or not isinstance(partitions, int | np.integer):
            raise InputError(f"partitions must be an integer >= 1, got {partitions!r}")
        if partitions < 1:
            raise InputError(f"partitions must be an integer >= 1, got {partitions!r}")
        self.partitions = int(partitions)
        self.client = client
        self.solver_options = dict(solver_options or {})
        self.scenario: Scenario | None = None
        self.groups: list[Any] = []
        #: The last step's plans of every agent: ``p (H, n, 3)``, ``X (H, n, 3, 3)``.
        self.plan: dict[str, Array] | None = None
        #: The horizon problem (H) whose separation rule the agents share (built by :meth:`reset`).
        self.horizon_problem: HorizonProblem | None = None

    # ------------------------------------------------------------------ build
    def reset(self, scenario: Scenario) -> None:
        """Partition the team and start every agent without a plan."""
        s = scenario
        n = s.n
        if self.partitions > n:
            raise InputError(f"partitions must be at most the {n} agents, got {self.partitions}")
        self.horizon_problem = HorizonProblem(s, self.horizon, rule=self.rule)
        lim = Limits(
            eps=float(s.step),
            W1=np.asarray(s.W1, dtype=float),
            W2=np.asarray(s.W2, dtype=float),
            v_max=float(s.v_max),
            omega_max=float(s.omega_max),
            cos_floor=cos_floor(s.step, s.omega_max),
            penalty=SEPARATION_PENALTY,
        )
        self.spec = TeamSpec(
            n=n,
            horizon=self.horizon,
            edges=np.asarray(s.edges, dtype=np.int64),
            desired=np.asarray(s.desired_bearings, dtype=float),
            limits=lim,
            bearing_model=self.bearing_model,
            trust_radius=self.trust_radius,
            lazy_pairs=self.lazy_pairs,
            alignment_margin=self.alignment_margin,
            trust_growth=self.trust_growth,
        )
        pts = s.desired_positions if s.desired_positions is not None else s.positions
        self.parts = partition_agents(pts, self.partitions)
        self._drop_groups()
        if self.client is None:
            self.groups = [
                AgentGroup(self.spec, ids, self.solver, self.solver_options) for ids in self.parts
            ]
        else:
            from trajopt.controllers.decentralized.distributed import start_groups

            self.groups = start_groups(
                self.client, self.spec, self.parts, self.solver, self.solver_options
            )
        self._edge_halo = [np.asarray(h, dtype=np.int64) for h in self._call_all("edge_halo_ids")]
        self.scenario = scenario
        self.plan = None

    def _drop_groups(self) -> None:
        self.groups = []

    # ------------------------------------------------------------------ group calls
    def _call_all(self, method: str, args: list[tuple] | None = None, kwargs=None) -> list[Any]:
        """``method`` on every group (in parallel on Dask), results in group order."""
        args = args if args is not None else [()] * len(self.groups)
        kwargs = kwargs if kwargs is not None else [{}] * len(self.groups)
        if self.client is None:
            return [
                getattr(g, method)(*a, **k)
                for g, a, k in zip(self.groups, args, kwargs, strict=True)
            ]
        from trajopt.controllers.decentralized.distributed import call_all

        return call_all(self.groups, method, args, kwargs)

    # ------------------------------------------------------------------ routing
    def _guarded_pairs(self, P: Array, rho: Array, positions: Array, r: float) -> Array:
        """Pairs ``(q, 2)``, ``i < j``, whose separation rows can bind this step
        (:func:`~trajopt.controllers.horizon.reachable_pairs`; section 14)."""
        lim = self.spec.limits
        return reachable_pairs(P, rho, positions, r, lim.eps, lim.v_max)

    def step(self, state: State) -> tuple[Array, Array, dict[str, Any]]:
        """Inputs ``v, omega (n, 3)`` for the current state and the step's ``info``."""
        t0, c0 = time.perf_counter(), time.process_time()
        rounds = self.begin(state)
        for select in rounds:
            self.run_round(select)
        v, w, info = self.end()
        info["wall_time"] = time.perf_counter() - t0
        info["cpu_time"] = time.process_time() - c0  # this process (Dask workers not counted)
        return v, w, info

    # ------------------------------------------------------------------ phases of a step
    def begin(self, state: State) -> list:
        """Phases 1-2 of a step: every agent's nominal and trust radius, the guarded pairs, the
        halos, every agent's program. Returns the coordination rounds (each ``None``: every
        agent, or a boolean mask of the agents of one colour) for :meth:`run_round`."""
        if self.scenario is None:
            raise RuntimeError("DecentralizedMPC.step called before reset")
        sp = self.spec
        n, H = sp.n, self.horizon
        pos, rot = state.positions, state.rotations
        parts = self.parts
        nearest = cKDTree(pos).query(pos, k=2)[0][:, 1]  # what each agent senses
        res = self._call_all(
            "begin_step",
            [
                (pos[ids], rot[ids], pos[eh], nearest[ids])
                for ids, eh in zip(parts, self._edge_halo, strict=True)
            ],
        )
        P = np.empty((H + 1, n, 3))
        R = np.empty((H + 1, n, 3, 3))
        rho = np.empty(n)
        for ids, r in zip(parts, res, strict=True):
            P[:, ids], R[:, ids], rho[ids] = r["P"], r["R"], r["rho"]
        hp = self.horizon_problem
        assert hp is not None
        # the rule of (H): r(x) (the team's RMS radius enters: one scalar per step), then
        # r_ij = min(r, |p_i - p_j|) per pair, the same at both ends
        r = hp.radius(pos)
        # the widest trust box of the horizon (stage H) bounds how far a plan strays
        pairs = self._guarded_pairs(P, rho * (1.0 + self.trust_growth * (self.horizon - 1)), pos, r)
        partner, used = slots_of(n, pairs)
        gap = np.linalg.norm(pos[:, None] - pos[partner], axis=-1)
        radius = np.where(used, np.minimum(r, gap), 0.0)
        halos, bounds, args = [], [], []
        heard = np.zeros(n, bool)
        for ids, eh in zip(parts, self._edge_halo, strict=True):
            mine = np.zeros(n, bool)
            mine[ids] = True
            h = np.union1d(eh, partner[ids][used[ids]]).astype(np.int64)
            h = h[~mine[h]]
            halos.append(h)
            heard[h] = True
        for ids, h in zip(parts, halos, strict=True):
            b = np.flatnonzero(heard[ids])
            bounds.append(ids[b])
            args.append((h, P[:, h], R[:, h], rho[h], partner[ids], used[ids], radius[ids], b))
        #: The step's routing and messages (for diagnostics): nominal ``P, R``, trust radii
        #: ``rho``, guarded ``pairs``, each group's ``halos``, the separation radius ``r``.
        self.last_step = {"P": P, "R": R, "rho": rho, "pairs": pairs, "halos": halos, "r": r}
        self._halos, self._bounds = halos, bounds
        self._p_it = np.zeros((H, n, 3))
        self._X_it = np.zeros((H, n, 3, 3))
        self._gather(self._call_all("setup", args))
        if self.coordination == "jacobi":
            rounds: list = [None] * self.sweeps
        else:
            coupling = np.concatenate([np.sort(np.asarray(sp.edges), axis=1), pairs])
            colour = colour_classes(n, coupling)
            self.last_step["colours"] = colour
            rounds = [colour == c for c in range(int(colour.max()) + 1)] * self.sweeps
        self.last_step["rounds"] = len(rounds)
        return rounds

    def _gather(self, results: list) -> None:
        for bd, r in zip(self._bounds, results, strict=True):
            self._p_it[:, bd], self._X_it[:, bd] = r["p"], r["X"]

    def run_round(self, select: Array | None = None) -> None:
        """One coordination round: the agents ``select`` (a boolean mask; every agent when
        ``None``) solve with their neighbours' latest iterates held and move by ``damping``."""
        sel = [None if select is None else np.flatnonzero(select[ids]) for ids in self.parts]
        args = [
            (self._p_it[:, h], self._X_it[:, h], s, self.damping)
            for h, s in zip(self._halos, sel, strict=True)
        ]
        self._gather(self._call_all("sweep", args))

    def iterate(self) -> dict[str, Array]:
        """Every agent's current iterate: ``X (H, n, 3, 3)``, ``v, omega, p (H, n, 3)``."""
        n, H = self.spec.n, self.horizon
        out = {k: np.empty((H, n, 3)) for k in ("v", "omega", "p")}
        out["X"] = np.empty((H, n, 3, 3))
        for ids, r in zip(self.parts, self._call_all("full_iterate"), strict=True):
            for k in out:
                out[k][:, ids] = r[k]
        return out

    def end(self) -> tuple[Array, Array, dict[str, Any]]:
        """Phase 4: every agent's first input, its plan kept, the step's ``info``."""
        n, H = self.spec.n, self.horizon
        fin = self._call_all("finish")
        v = np.empty((n, 3))
        w = np.empty((n, 3))
        statuses: Counter = Counter()
        attempt_statuses: Counter = Counter()
        failed: dict[int, int] = {}
        fallback: list[int] = []
        unresolved: list[int] = []
        steps: list[float] = []
        iters: list[int] = []
        walls: list[float] = []
        batches: list[int] = []
        solver_time = 0.0
        in_programs = activations = 0
        plan_p = np.empty((H, n, 3))
        plan_X = np.empty((H, n, 3, 3))
        for ids, f in zip(self.parts, fin, strict=True):
            v[ids], w[ids] = f["v"], f["w"]
            plan_p[:, ids], plan_X[:, ids] = f["plan_p"], f["plan_X"]
            statuses.update(f["statuses"])
            attempt_statuses.update(f["attempt_statuses"])
            failed.update(f["failed"])
            fallback += f["fallback"]
            unresolved += f["unresolved"]
            steps += f["steps"]
            iters += f["iterations"]
            walls += f["walls"]
            batches += f["batches"]
            solver_time += f["solve_time"]
            in_programs += f["pairs_in_programs"]
            activations += f["activations"]
        self.plan = {"p": plan_p, "X": plan_X}
        solves = sum(statuses.values())
        info: dict[str, Any] = {
            "status": worst_status(sorted(statuses)),
            "agent_statuses": dict(statuses),
            "attempt_statuses": dict(attempt_statuses),
            "failed_agents": {int(a): int(c) for a, c in sorted(failed.items())},
            "fallback_agents": sorted(int(a) for a in fallback),
            "sweeps": self.sweeps,
            "rounds": self.last_step["rounds"],
            "iterations": float(np.median(iters)) if iters else -1,
            "solver_time": solver_time,
            "agent_solve_time": solver_time / max(1, solves),
            "agent_share_median": float(np.median(walls)) if walls else None,
            "agent_batch_median": float(np.median(batches)) if batches else None,
            "agent_wall_total": float(np.sum(walls)),
            "guarded_pairs": int(len(self.last_step["pairs"])),
            "separation_radius": float(self.last_step["r"]),
            "pair_rows_in_programs": in_programs,
            "pair_activations": activations,
            "unresolved_agents": sorted(int(a) for a in unresolved),
            "relaxation_median": float(np.median(steps)) if steps else None,
        }
        return v, w, info


def slots_of(n: int, pairs: Array) -> tuple[Array, Array]:
    """Each agent's separation slots for the guarded ``pairs (q, 2)``: partner ids ``(n, s)``
    (sorted) and the mask of used slots, ``s`` the most pairs of one agent.

    Examples
    --------
    >>> partner, used = slots_of(3, [(0, 1), (0, 2)])
    >>> partner.tolist(), used.tolist()
    ([[1, 2], [0, 0], [0, 0]], [[True, True], [True, False], [True, False]])
    """
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    both = np.concatenate([pairs, pairs[:, ::-1]])
    both = both[np.lexsort((both[:, 1], both[:, 0]))]
    count = np.bincount(both[:, 0], minlength=n)
    smax = int(count.max(initial=0))
    partner = np.zeros((n, smax), dtype=np.int64)
    used = np.zeros((n, smax), dtype=bool)
    if len(both):
        start = np.concatenate([[0], np.cumsum(count)[:-1]])
        slot = np.arange(len(both)) - start[both[:, 0]]
        partner[both[:, 0], slot] = both[:, 1]
        used[both[:, 0], slot] = True
    return partner, used


__all__ = [
    "COORDINATIONS",
    "GS_RELAXATION",
    "SEVERITY",
    "DecentralizedMPC",
    "colour_classes",
    "partition_agents",
    "slots_of",
    "worst_status",
]
