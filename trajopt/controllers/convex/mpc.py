"""ConvexMPC: the horizon MPC in the lifted space with the conv(SO(3)) LMI (paper Section IV).

At every step one convex program (one sequential-convex-programming iteration, or more with
``scp_iterations``) about a nominal trajectory, the previous plan shifted by one stage and rolled
out on the exact plant; each agent's attitude at each stage is a point ``X = A(Z)`` of
conv(SO(3)) with ``Z >= 0, tr Z = 1`` (eqs. (26)-(29)). Per stage and agent
(``docs/formulation.md`` section 10):

* attitude dynamics in chordal (tangent-space) form, the linearisation of
  ``vee(X_k^T X_{k+1}) = eps omega_k``, and a per-step trust region on ``tr(X_k^T X_{k+1})``
  (without it the chordal model lets X jump to a rotation by pi at no cost in omega);
* position dynamics ``p_{k+1} = p_k + eps R_k v_k`` linearised in ``(R_k, v_k)``;
* the bearing term of eq. (17) as a convex model (:func:`~.model.bearing_model_data`), by default
  an alignment term about the residual, ``-<gbar (rbar + mu bbar)^T, X>`` (eq. (11) at
  ``mu = 1``), plus a Gauss-Newton model of the residual that couples the attitude and position
  corrections;
* energy and box bounds; a position trust region growing with the stage index; separation rows
  with an exact penalty (the radii of (H), :mod:`trajopt.controllers.horizon`); an optional LQR
  terminal cost.

The program is held and solved by a backend (:mod:`.backend`): ``"fast"`` assembles it directly
for Clarabel, ``"cvxpy"`` is the DPP reference. The retry loop, the fallback and the tightness
measures below are the same for every backend.
"""

from __future__ import annotations

import time
from typing import Any, Literal

import numpy as np

from trajopt.controllers.convex.backend import Attempt, Backend, check_backend, make_backend
from trajopt.controllers.convex.model import (
    ATTITUDE_MODELS,
    BEARING_MODELS,
    COUPLINGS,
    SEPARATION_PENALTY,
    Plan,
    ProgramSpec,
    StepData,
    cos_floor,
    expmap_gap,
    nominal_rollout,
    separation_slack,
    step_data,
    tightness,
)
from trajopt.controllers.horizon import (
    DEFAULT_TRANSIT,
    HorizonProblem,
    SeparationRule,
    reachable_pairs,
)
from trajopt.errors import InputError, recordable_error
from trajopt.formation import relative_directions
from trajopt.lift import lift_of
from trajopt.scenario import Scenario, check_horizon
from trajopt.simulate import State

Array = np.ndarray

#: Clarabel settings of every attempt, under ``solver_options`` and the retries. Equilibration
#: off: it stalls this model short of Clarabel's gap tolerance. QDLDL: Clarabel's "auto" choice
#: picks multithreaded faer, slower on small machines. Gap tolerances: the direct backend's solver
#: sees the change of the objective from the nominal (no large constant), so an absolute 1e-6
#: there is finer than the 1e-7 relative of the full objective; tighter gaps end AlmostSolved on
#: the rank-one face of the LMI and pay for retries.
CLARABEL_SETTINGS: dict[str, Any] = {
    "equilibrate_enable": False,
    "direct_solve_method": "qdldl",
    "tol_gap_abs": 1e-6,
    "tol_gap_rel": 1e-7,
}
#: Safer settings tried in turn when an attempt does not end "optimal" (AlmostSolved: the iterate
#: converged but the last step lost dual feasibility on the rank-one face of the LMI).
RETRY_SETTINGS: tuple[dict[str, Any], ...] = (
    {"static_regularization_constant": 1e-7, "max_iter": 400},
    {"static_regularization_constant": 1e-6},
    {"tol_gap_abs": 1e-6, "tol_gap_rel": 1e-6, "tol_feas": 1e-7, "max_step_fraction": 0.9},
)
#: Programs with ``N H >= FAER_MIN_NH`` and ``H >= FAER_MIN_H`` factorise with Clarabel's
#: supernodal faer on one thread instead of QDLDL (faster only on large, long programs).
FAER_MIN_NH = 600
FAER_MIN_H = 10


#: Default ``alignment_margin``: small enough that one convex program per step moves the plan
#: most of the way to the fixed point of the sequential linearisation near the target, large
#: enough that the lift stays tight there.
ALIGNMENT_MARGIN = 0.05
#: Default ``trust_growth``: the trust radius of stage k is k times that of stage 1.
TRUST_GROWTH = 1.0
#: The ``guard`` rules: (H)'s guarded pairs, or every pair whose row can bind this step.
GUARDS = ("horizon", "reachable")


def _number(name: str, value: object, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise InputError(f"{name} must be a number in [{low:g}, {high:g}], got {value!r}")
    v = float(value)
    if not low <= v <= high:
        raise InputError(f"{name} must be a number in [{low:g}, {high:g}], got {value!r}")
    return v


def linear_solver_settings(n: int, horizon: int) -> dict[str, Any]:
    """Clarabel's KKT solver for a program of ``n`` agents and ``horizon`` stages (QDLDL, or faer
    on one thread for the large ones, :data:`FAER_MIN_NH`); ``solver_options`` override it."""
    if n * horizon >= FAER_MIN_NH and horizon >= FAER_MIN_H:
        return {"direct_solve_method": "faer", "max_threads": 1}
    return {}


class ConvexMPC:
    """Horizon MPC in the lifted space with the conv(SO(3)) LMI (module docstring).

    Parameters
    ----------
    horizon : int
        Number of stages H >= 1.
    terminal : {None, "lqr"}
        Optional terminal cost ``1/2 e_H^T M_H e_H``, the cost-to-go after stage H of the
        Riccati solution of the linearised bearing-error dynamics (the one
        :class:`~trajopt.controllers.lqr.LQRBaseline` uses).
    coupling : {"joint", "agent"}
        ``"joint"``: one centralised program; ``"agent"``: each agent plans with its neighbours'
        positions held at their nominal values (a decentralised reading of eq. (19)).
    fix_positions : bool
        Hold ``v = 0`` (attitude-only problem; with ``horizon=1`` this is Lemma 1 plus dynamics).
    bearing_model : {"coupled", "joint", "split"}
        The convex model of the bearing term (``docs/formulation.md`` 10.2).
    trust_radius : float
        The positions' trust region of the sequential linearisation: at stage ``k = 1..H`` every
        planned position stays within ``trust_radius * (shortest current edge) * (1 +
        trust_growth (k - 1))`` of its nominal, per coordinate.
    safety : float
        The transit fraction of the separation rule of (H)
        (:class:`~trajopt.controllers.horizon.SeparationRule`): every guarded pair keeps
        ``r_ij = min(safety d0, c (d*_min / s*) s(x), |p_i - p_j|)``, imposed by the linear row
        ``gbar^T (p_i - p_j) >= r_ij`` (a lower bound on the distance, so it holds for the
        plant's next state) with an exact penalty, so that the program is always feasible.
        ``0``: the rows only keep pairs from swapping sides.
    guard : {"horizon", "reachable"}
        Which pairs get separation rows: ``"horizon"`` (default) the guarded pairs of (H)
        (every pair up to :data:`~trajopt.formation.ALL_PAIRS_MAX_AGENTS` agents, the measured
        pairs beyond: two unmeasured agents may then pass through each other); ``"reachable"``
        every pair whose row can bind this step, measured or not
        (:func:`~trajopt.controllers.horizon.reachable_pairs` with the widest trust box, the
        rule of :class:`~trajopt.controllers.decentralized.DecentralizedMPC`), the program
        rebuilt whenever a step needs a pair it lacks (``docs/formulation.md`` 10.3).
    solver_options : dict, optional
        Extra Clarabel settings (``clarabel.DefaultSettings`` names, e.g. ``max_iter``).
    backend : str
        A registered backend (:func:`~trajopt.controllers.convex.register_backend`): ``"fast"``
        (the program assembled directly for Clarabel, in-place data updates) or ``"cvxpy"`` (the
        DPP cvxpy reference). Same model, retries, fallback and ``info`` keys.
    alignment_margin : float in [0, 1]
        ``mu`` of the coupled model's alignment ``-<gbar (rbar + mu bbar)^T, X>``: 1 is the
        paper's alignment (eq. (11)), whose curvature the Gauss-Newton term counts a second time;
        0 gives the bearing cost's own curvature along SO(3) but a loose lift; the default keeps a
        small push to the boundary (:data:`ALIGNMENT_MARGIN`, ``docs/formulation.md`` 10.7).
    tight_margins : bool, optional
        Raise the margin per stage and agent where the nominal attitude would not otherwise
        maximise the alignment term over conv(SO(3)) (:func:`~.model.tight_margins`): the lift
        stays tight also at stationary points off the target, at the cost of a slower transit.
        Default: only with ``fix_positions``, whose loop stops off the target (Lemma 1); with
        positions free the residual vanishes at the target and the constant margin keeps the lift
        tight there.
    trust_growth : float >= 0
        Growth of the position trust radius with the stage index (:data:`TRUST_GROWTH`): a plan's
        stage-k positions differ from the nominal's by the effect of k input changes.
    scp_iterations : int >= 1
        Convex programs per step: after the first, the program is re-linearised about its own
        plan (unshifted, rolled out on the exact plant) until the plan's inputs move less than
        ``scp_tol`` (largest absolute change), at most this many times.
    scp_tol : float >= 0
        The input change (largest absolute component, against the program's nominal) below
        which the re-linearisation stops.
    attitude_model : {"first_order", "second_order"}
        The attitude rows (``docs/formulation.md`` 10.8): the chordal first-order exp map
        (eq. (23), its skew part), or with the second-order term of the exp map on the symmetric
        part, ``sym(X_k^T X_{k+1}) = I + eps^2/2 (W - tr(W) I)`` with ``W >= omega omega^T``
        through the Schur-complement LMI ``[[W, omega], [omega^T, 1]] >= 0``.

    Notes
    -----
    Per-step ``info``: ``status`` ("optimal", else the solver's word mapped like cvxpy's),
    ``solver_status`` (Clarabel's own word of the attempt used), ``attempts``,
    ``attempt_statuses``, ``attempt_solver_statuses``, ``used_attempt`` (when an earlier
    ``optimal_inaccurate`` attempt is used), ``iterations``, ``solver_time``, ``wall_time``,
    ``linear_solver``, ``error`` (only when no attempt is usable), ``fallback``; with a solution
    also ``objective``, the tightness measures (:func:`~.model.tightness`),
    ``separation_slack`` (the largest first-stage slack of the separation rows: the plant's next
    state keeps every guarded pair at least its radius minus this apart), ``scp_iterations`` (the
    convex programs solved), ``scp_change`` (the last one's largest input change against its
    nominal) and, when a re-linearised program failed and the last solved one was kept,
    ``scp_failed_status`` (the failed program's last status word); with
    ``attitude_model="second_order"`` also ``expmap_gap``
    (:func:`~.model.expmap_gap`: ``max eps^2 tr(W - omega omega^T)``, the relaxation gap of the
    Schur LMI, 0 when ``W = omega omega^T``). With ``scp_iterations > 1``, ``iterations`` and
    ``solver_time`` are summed over them; the other solve keys are the last program's.

    Examples
    --------
    One step from the initial state of ``paper_rigid(0)``; the first stage of the model is exact,
    so the planned ``p_1`` is the plant's next position:

    >>> from trajopt import scenario as S
    >>> from trajopt.simulate import State, plant_step
    >>> sc = S.paper_rigid(0)
    >>> c = ConvexMPC(horizon=2)
    >>> c.reset(sc)
    >>> v, omega, info = c.step(State(0, sc.positions, sc.rotations))
    >>> info["status"], v.shape, c.plan.X.shape
    ('optimal', (7, 3), (2, 7, 3, 3))
    >>> p1, _ = plant_step(sc.positions, sc.rotations, v, omega, sc.step)
    >>> bool(np.allclose(c.plan.p[0], p1, atol=1e-6))
    True

    With the second-order attitude rows the step also reports the Schur relaxation gap, never
    negative:

    >>> c2 = ConvexMPC(horizon=2, attitude_model="second_order")
    >>> c2.reset(sc)
    >>> _, _, info2 = c2.step(State(0, sc.positions, sc.rotations))
    >>> info2["status"], bool(info2["expmap_gap"] >= -1e-9)
    ('optimal', True)
    """

    name = "mpc"

    def __init__(
        self,
        horizon: int = 10,
        terminal: Literal["lqr"] | None = None,
        coupling: Literal["joint", "agent"] = "joint",
        fix_positions: bool = False,
        bearing_model: Literal["coupled", "joint", "split"] = "coupled",
        trust_radius: float = 0.25,
        safety: float = DEFAULT_TRANSIT,
        solver_options: dict[str, Any] | None = None,
        backend: str = "fast",
        alignment_margin: float = ALIGNMENT_MARGIN,
        tight_margins: bool | None = None,
        trust_growth: float = TRUST_GROWTH,
        scp_iterations: int = 1,
        scp_tol: float = 1e-6,
        attitude_model: Literal["first_order", "second_order"] = "first_order",
        guard: Literal["horizon", "reachable"] = "horizon",
    ) -> None:
        self.backend = check_backend(backend)
        if guard not in GUARDS:
            raise InputError(f"guard must be one of {GUARDS}, got {guard!r}")
        self.guard = guard
        if attitude_model not in ATTITUDE_MODELS:
            raise InputError(
                f"attitude_model must be 'first_order' or 'second_order', got {attitude_model!r}"
            )
        self.attitude_model = attitude_model
        self.alignment_margin = _number("alignment_margin", alignment_margin, 0.0, 1.0)
        if tight_margins not in (None, True, False):
            raise InputError(f"tight_margins must be None, True or False, got {tight_margins!r}")
        self.tight_margins = bool(fix_positions) if tight_margins is None else tight_margins
        self.trust_growth = _number("trust_growth", trust_growth, 0.0, np.inf)
        if (
            isinstance(scp_iterations, bool)
            or not isinstance(scp_iterations, int | np.integer)
            or scp_iterations < 1
        ):
            raise InputError(f"scp_iterations must be an integer >= 1, got {scp_iterations!r}")
        self.scp_iterations = int(scp_iterations)
        self.scp_tol = _number("scp_tol", scp_tol, 0.0, np.inf)
        if not trust_radius > 0:
            raise InputError(f"trust_radius must be positive, got {trust_radius!r}")
        self.trust_radius = float(trust_radius)
        if isinstance(safety, bool) or not isinstance(safety, int | float) or not 0 <= safety < 1:
            raise InputError(f"safety must be in [0, 1), got {safety!r}")
        self.safety = float(safety)
        horizon = check_horizon(horizon)
        if terminal not in (None, "lqr"):
            raise InputError(f"terminal must be None or 'lqr', got {terminal!r}")
        if coupling not in COUPLINGS:
            raise InputError(f"coupling must be 'joint' or 'agent', got {coupling!r}")
        if bearing_model not in BEARING_MODELS:
            raise InputError(
                f"bearing_model must be 'coupled', 'joint' or 'split', got {bearing_model!r}"
            )
        self.horizon = int(horizon)
        self.terminal = terminal
        self.coupling = coupling
        self.fix_positions = bool(fix_positions)
        self.bearing_model = bearing_model
        self.solver_options = dict(solver_options or {})
        import clarabel

        known = clarabel.DefaultSettings()
        for key in self.solver_options:
            if not hasattr(known, key):
                raise InputError(f"solver_options: unknown Clarabel setting {key!r}")
        self.scenario: Scenario | None = None
        #: The horizon problem (H) this controller relaxes (built by :meth:`reset`).
        self.horizon_problem: HorizonProblem | None = None
        #: The backend holding this controller's program (built by :meth:`reset`).
        self.program: Backend | None = None
        #: The last solved plan (``None`` before the first solution and after a fallback).
        self.plan: Plan | None = None
        self._key: tuple | None = None
        self._plan_v: Array | None = None  # inputs of the last plan, shifted to the next nominal
        self._plan_w: Array | None = None

    @property
    def _program(self) -> Backend | None:
        """The backend (older name of :attr:`program`)."""
        return self.program

    # ------------------------------------------------------------------ build
    def _make_horizon_problem(self, s: Scenario) -> HorizonProblem:
        return HorizonProblem(s, self.horizon, self.terminal, SeparationRule(transit=self.safety))

    def spec(
        self, s: Scenario, problem: HorizonProblem | None = None, pairs: Array | None = None
    ) -> ProgramSpec:
        """The structure of this controller's program on scenario ``s`` (separation rows on
        ``pairs``, by default (H)'s guarded pairs)."""
        problem = problem if problem is not None else self._make_horizon_problem(s)
        return ProgramSpec(
            n=s.n,
            edges=s.edges,
            pairs=problem.pairs if pairs is None else pairs,
            horizon=self.horizon,
            eps=s.step,
            W1=s.W1,
            W2=s.W2,
            v_max=s.v_max,
            omega_max=s.omega_max,
            cos_floor=cos_floor(s.step, s.omega_max),
            bearing_model=self.bearing_model,
            coupling=self.coupling,
            terminal=self.terminal,
            fix_positions=self.fix_positions,
            separation_penalty=SEPARATION_PENALTY,
            alignment_margin=self.alignment_margin,
            tight_margins=self.tight_margins,
            attitude_model=self.attitude_model,
        )

    def reset(self, scenario: Scenario) -> None:
        """Build the program for ``scenario`` (kept when the structure is unchanged) and clear
        the plan."""
        problem = self._make_horizon_problem(scenario)
        pairs = None
        if self.guard == "reachable":  # the pairs of a first step from rest
            P = np.broadcast_to(scenario.positions, (self.horizon + 1, scenario.n, 3))
            pairs = self._reachable(scenario, problem, P, scenario.positions)
        spec = self.spec(scenario, problem, pairs)
        key = spec.key()
        if self.program is None or key != self._key:
            self.program = make_backend(self.backend, spec)
            self._key = key
        self.scenario = scenario
        self.horizon_problem = problem
        self.rebuilds = 0
        self.plan = None
        self._plan_v = None
        self._plan_w = None

    def _trust(self, s: Scenario, positions: Array) -> Array:
        """The position trust radius of every stage ``(H,)`` on scenario ``s``."""
        _, d_now = relative_directions(positions, s.edges)
        growth = 1.0 + self.trust_growth * np.arange(self.horizon)
        return self.trust_radius * float(d_now.min()) * growth

    def _reachable(
        self, s: Scenario, problem: HorizonProblem, P: Array, positions: Array, widen: float = 1.0
    ) -> Array:
        """The pairs whose rows can bind with nominal ``P (H+1, n, 3)`` at ``positions`` (trust
        boxes ``widen`` times the program's)."""
        rho = np.full(s.n, widen * float(self._trust(s, positions)[-1]))
        r = problem.radius(positions) if problem.separated else 0.0
        return reachable_pairs(P, rho, positions, r, float(s.step), float(s.v_max))

    def _guard_pairs(self, state: State, P: Array) -> None:
        """With ``guard="reachable"``: rebuild the program when this step needs a pair it lacks
        (with the pairs reachable under twice the trust boxes, so that a rebuild lasts)."""
        s, prog, problem = self.scenario, self.program, self.horizon_problem
        assert s is not None and prog is not None and problem is not None
        # the re-linearised nominals of SCP iterations 2.. lie within the earlier trust boxes:
        # widen by the iteration count (a measured margin, not a proof: the exact rollout
        # differs from the linear model at second order)
        k = float(self.scp_iterations)
        need = self._reachable(s, problem, P, state.positions, widen=k)
        have = {tuple(p) for p in np.asarray(prog.spec.pairs).tolist()}
        if all(tuple(p) in have for p in need.tolist()):
            return
        wide = self._reachable(s, problem, P, state.positions, widen=2.0 * k)
        spec = self.spec(s, problem, wide)
        self.program = make_backend(self.backend, spec)
        self._key = spec.key()
        self.rebuilds += 1

    # ------------------------------------------------------------------ step data
    def _nominal(self, state: State) -> tuple[Array, Array, Array, Array]:
        """The shifted previous plan (last input repeated; zero at the first step) rolled out on
        the exact plant: positions, rotations, ``vbar``, ``omegabar``."""
        s = self.scenario
        assert s is not None
        n, H = s.n, self.horizon
        if self._plan_v is None or self._plan_w is None:
            v = np.zeros((H, n, 3))
            w = np.zeros((H, n, 3))
        else:
            v = np.concatenate([self._plan_v[1:], self._plan_v[-1:]])
            w = np.concatenate([self._plan_w[1:], self._plan_w[-1:]])
        P, R = nominal_rollout(state.positions, state.rotations, v, w, s.step)
        return P, R, v, w

    def _step_data(self, state: State, P: Array, R: Array, vbar: Array) -> StepData:
        """The numerical data of this step's program (the same for every backend)."""
        s, prog, problem = self.scenario, self.program, self.horizon_problem
        assert s is not None and prog is not None and problem is not None
        return step_data(
            prog.spec,
            s.desired_bearings,
            state.positions,
            P,
            R,
            vbar,
            rho=self._trust(s, state.positions),
            dsafe=problem.radii(state.positions, prog.spec.pairs),
            terminal_matrix=problem.terminal_weight,
        )

    # ------------------------------------------------------------------ solve
    def _solve(self) -> tuple[Attempt | None, dict[str, Any]]:
        """Solve the filled program, retrying with :data:`RETRY_SETTINGS` until an attempt ends
        ``"optimal"``.

        Returns the attempt whose solution is used (``None``: no attempt usable) and the solve's
        ``info`` keys. When no attempt is ``"optimal"`` but one was ``"optimal_inaccurate"``
        (usable: converged to about 1e-7), the first such attempt is used, so that a later failed
        retry never discards it. Any exception inside the solver (a Rust panic included) is an
        attempt with status ``"solver_error"`` and its message in ``error``; ``error`` is kept
        only when the step ends without a usable attempt.
        """
        prog = self.program
        s = self.scenario
        assert prog is not None and s is not None
        base = {
            **CLARABEL_SETTINGS,
            **linear_solver_settings(s.n, self.horizon),
            **self.solver_options,
        }
        attempts: list[Attempt] = []
        for opts in [base] + [{**base, **retry} for retry in RETRY_SETTINGS]:
            try:
                att = prog.solve(opts)
            except BaseException as exc:  # noqa: BLE001 - includes pyo3's PanicException
                if not recordable_error(exc):  # KeyboardInterrupt, SystemExit
                    raise
                att = Attempt("solver_error", None, error=f"{type(exc).__name__}: {exc}")
            attempts.append(att)
            if att.status == "optimal":
                break
        used = next((a for a in attempts if a.status == "optimal" and a.usable), None)
        if used is None:
            used = next((a for a in attempts if a.usable), None)
        last = attempts[-1]
        shown = used if used is not None else last
        info: dict[str, Any] = {
            "iterations": shown.iterations,
            "solver_time": shown.solve_time,
            "attempts": len(attempts),
            "attempt_statuses": [a.status for a in attempts],
            "linear_solver": str(base.get("direct_solve_method", "auto")),
            "attempt_solver_statuses": [a.solver_word for a in attempts],
            "solver_status": shown.solver_word,
        }
        if used is not None and used is not last:
            info["used_attempt"] = attempts.index(used) + 1
        if used is None:
            errors = [a.error for a in attempts if a.error]
            if errors:
                info["error"] = " ".join(errors[-1].split())
        return used, info

    def step(self, state: State) -> tuple[Array, Array, dict[str, Any]]:
        """Inputs ``v, omega (n, 3)`` for the current state and the step's ``info``."""
        s = self.scenario
        prog = self.program
        if s is None or prog is None:
            raise RuntimeError("ConvexMPC.step called before reset")
        t0 = time.perf_counter()
        P, R, vbar, wbar = self._nominal(state)
        if self.guard == "reachable":
            self._guard_pairs(state, P)
            prog = self.program
            assert prog is not None
        shifted_v, shifted_w = vbar, wbar
        found: tuple[Attempt, dict[str, Any], StepData] | None = None
        iterations, solver_time, change = 0, 0.0, float("inf")
        later_failure = None
        for it in range(self.scp_iterations):
            if it > 0:  # re-linearise about the last plan (unshifted), rolled out exactly
                assert found is not None and found[0].plan is not None
                vbar = np.clip(found[0].plan.v, -s.v_max, s.v_max)
                wbar = np.clip(found[0].plan.omega, -s.omega_max, s.omega_max)
                P, R = nominal_rollout(state.positions, state.rotations, vbar, wbar, s.step)
            data = self._step_data(state, P, R, vbar)
            prog.fill(data)
            used, info_it = self._solve()
            iterations += max(int(info_it["iterations"]), 0)
            solver_time += float(info_it["solver_time"])
            if used is None or used.plan is None:
                if found is None:
                    found_info = info_it
                else:  # keep the last solved program, whose plan is used; say so in info
                    prog.fill(found[2])
                    later_failure = info_it["attempt_statuses"][-1]
                break
            change = float(
                max(np.abs(used.plan.v - vbar).max(), np.abs(used.plan.omega - wbar).max())
            )
            found = (used, info_it, data)
            if change <= self.scp_tol:
                break
        if found is None:
            info = found_info
            info["wall_time"] = time.perf_counter() - t0
            # documented fallback: the shifted previous plan's first input (zero at step 0)
            info["status"] = info["attempt_statuses"][-1]
            info["fallback"] = "shifted_plan" if self._plan_v is not None else "zero"
            self.plan = None
            self._plan_v, self._plan_w = shifted_v, shifted_w
            return shifted_v[0].copy(), shifted_w[0].copy(), info
        used, info, data = found
        info["wall_time"] = time.perf_counter() - t0
        info["scp_iterations"] = it + 1
        info["scp_change"] = change
        if later_failure is not None:
            info["scp_failed_status"] = later_failure
        if self.scp_iterations > 1:
            info["iterations"], info["solver_time"] = iterations, solver_time
        info["status"] = used.status
        plan = used.plan
        assert plan is not None
        self.plan = plan
        self._plan_v = np.clip(plan.v, -s.v_max, s.v_max)
        self._plan_w = np.clip(plan.omega, -s.omega_max, s.omega_max)
        value = float(used.objective) if used.objective is not None else prog.objective(plan)
        info["objective"] = value
        info.update(tightness(plan, prog.objective, value))
        if self.attitude_model == "second_order":
            info["expmap_gap"] = expmap_gap(data.R, plan.X, plan.omega, s.step)
        # the first stage's slack: by how much the plant's next state may undercut the radii
        slack = separation_slack(data, prog.spec.pairs, plan.p)[: len(prog.spec.pairs)]
        info["separation_slack"] = float(slack.max(initial=0.0))
        info["guarded_pairs"] = int(len(prog.spec.pairs))
        if self.guard == "reachable":
            info["program_rebuilds"] = self.rebuilds
        return self._plan_v[0].copy(), self._plan_w[0].copy(), info

    # ------------------------------------------------------------------ plan
    def lifted_plan(self) -> tuple[Array, Array]:
        """The last plan's lifted attitudes ``Z (H, n, 4, 4)`` and ``X = A(Z) (H, n, 3, 3)``."""
        if self.plan is None:
            raise RuntimeError("ConvexMPC has no solved plan")
        X = self.plan.X
        return lift_of(X), X


__all__ = [
    "ALIGNMENT_MARGIN",
    "CLARABEL_SETTINGS",
    "TRUST_GROWTH",
    "FAER_MIN_H",
    "FAER_MIN_NH",
    "GUARDS",
    "RETRY_SETTINGS",
    "ConvexMPC",
    "linear_solver_settings",
]
