"""Nonconvex horizon MPC directly on SO(3) with CasADi and IPOPT.

At every step the controller solves the horizon problem that :class:`ConvexMPC` relaxes, with
the exact exp-map plant and the exact bearing cost of eq. (7), from the current state ``x_0``:

    minimise   sum_{k=1..H} phi(x_k)
               + sum_{k=0..H-1} 1/2 v_k^T W1 v_k + 1/2 omega_k^T W2 omega_k
               [+ 1/2 e_H^T M e_H,  e_H = b_G(x_H) - b*,  if ``terminal == "lqr"``]
    subject to R_{k+1} = R_k exp(eps hat(omega_k)),  p_{k+1} = p_k + eps R_k v_k,
               |v_k|_inf <= v_max,  |omega_k|_inf <= omega_max,

with ``phi(x) = 1/2 sum_(i,j) |b*_ij - R_i^T (p_i - p_j)/|p_i - p_j||^2`` (eqs. (2), (7)) and
body-frame inputs (notes section 3). The objective has no ``eps`` factor: eq. (17)'s ``eps`` is
common to every term. ``e_H`` is stacked edge by edge like :func:`trajopt.formation.
rigidity_function`, and ``M`` comes from :func:`trajopt.controllers.lqr.terminal_cost_matrix`.

Numerics
--------
* Exp map: Rodrigues ``I + a hat(w) + b hat(w)^2`` with ``a = sin t / t``, ``b = (1 - cos t)/t^2``
  written as functions of ``theta2 = w.w``: a Taylor series in ``theta2`` below
  :data:`SERIES_THRESHOLD`, the closed form above it, evaluated at ``max(theta2, threshold)``.
  CasADi evaluates both branches of ``if_else``, so both must be finite everywhere, and no
  ``sqrt`` is ever taken at zero: every derivative (gradient, Lagrangian Hessian) is finite at
  ``omega = 0`` exactly.
* Rotations are 9 free entries per agent (row-major); the exact dynamics keep them on SO(3).
* ``shooting="multiple"`` (default) makes the states decision variables with the dynamics as
  equality constraints; ``"single"`` eliminates them (the same closed loop, but a dense Hessian
  that builds and solves far more slowly).
* The NLP is built once per (n, edges, H, terminal, shooting, separation) as a CasADi
  ``nlpsol`` whose parameters are the current state, the desired bearings, the weights,
  ``eps``, the separation radii and ``M``; the bounds enter as ``lbx``/``ubx``. Builds are cached
  at module level (the last :data:`CACHE_SIZE`) and shared by instances.
* Warm start: the previous plan shifted by one stage (last input repeated), states rolled forward
  from the current state with the exact plant so the guess is dynamically consistent; the
  multipliers are shifted the same way and IPOPT is told to use them
  (``warm_start_init_point``). At the first step: zero inputs, state held.
* Multi-start (``starts > 1``): extra initial guesses with inputs uniform in the box (rng from
  ``seed``), the best successful objective wins.

Separation
----------
The bare problem above is ill-posed near collisions: the bearing of an edge flips sign when one
agent passes through the other, so a plan that drives two agents through (or onto) each other
turns a bearing by pi at almost no energy, and IPOPT follows it into the singularity of
``d / |d|``. So (H) keeps every guarded pair apart (:class:`trajopt.controllers.horizon.
HorizonProblem`, the same pairs, radii, bounds and terminal weight as ConvexMPC), and this
controller imposes its rows exactly, at every stage:

    |p_i(k) - p_j(k)|^2 >= r_ij^2,    r_ij = min(r(x_0), |p_i(0) - p_j(0)|),

with ``r(x_0)`` the separation rule of (H) at the current state (``min_separation`` its transit
fraction); ``r_ij`` never exceeds the current distance, so zero input is always feasible.
``min_separation=0`` gives the bare problem.

Status: ``"optimal"`` only when IPOPT returns ``Solve_Succeeded``; otherwise IPOPT's own
``return_status``. A start that ends ``Solved_To_Acceptable_Level`` is used (its status says so)
only when no start succeeded; when no start produced either, the controller returns the first
input of the shifted previous plan (zero at the first step), ``info["fallback"] = True``, and the
status of the first start.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from trajopt.controllers.horizon import DEFAULT_TRANSIT, HorizonProblem, SeparationRule
from trajopt.errors import InputError
from trajopt.formation import as_edges, guarded_pairs
from trajopt.scenario import Scenario, check_horizon
from trajopt.simulate import State, plant_step

Array = NDArray[np.float64]

#: Below this value of ``theta2 = |w|^2`` the Rodrigues coefficients use their Taylor series
#: (truncation error ``theta2^4 / 9! < 3e-22`` there).
SERIES_THRESHOLD = 1e-4

#: Default ``min_separation``: the transit fraction of (H)'s separation rule, shared with ConvexMPC.
DEFAULT_SEPARATION = DEFAULT_TRANSIT

#: IPOPT return statuses accepted as a usable (but not "optimal") solution.
ACCEPTABLE = ("Solved_To_Acceptable_Level",)


# ------------------------------------------------------------------------------- exp map
def rodrigues_coefficients_casadi(theta2: Any) -> tuple[Any, Any]:
    """``a = sin t / t`` and ``b = (1 - cos t) / t^2`` as CasADi expressions of ``theta2 = t^2``.

    Series (Barfoot 2017, Section 7.1.3) below :data:`SERIES_THRESHOLD`, closed form above it; the
    closed form is evaluated at ``max(theta2, threshold)`` so that both ``if_else`` branches and
    all their derivatives stay finite at ``theta2 = 0``.
    """
    thr = SERIES_THRESHOLD
    t2 = theta2
    a_series = 1.0 - t2 / 6.0 + t2**2 / 120.0 - t2**3 / 5040.0
    b_series = 0.5 - t2 / 24.0 + t2**2 / 720.0 - t2**3 / 40320.0
    t2_safe = ca.fmax(t2, thr)
    t = ca.sqrt(t2_safe)
    a_exact = ca.sin(t) / t
    b_exact = 2.0 * ca.sin(0.5 * t) ** 2 / t2_safe  # = (1 - cos t)/t^2 without cancellation
    small = t2 < thr
    return ca.if_else(small, a_series, a_exact), ca.if_else(small, b_series, b_exact)


def exp_so3_casadi(w: Any) -> Any:
    """Rodrigues' exp map ``I + a hat(w) + b hat(w)^2`` for a CasADi 3-vector ``w`` (3x3 result).

    Matches :func:`trajopt.lie.exp_so3`; derivatives are finite at ``w = 0`` (module doc).
    """
    K = ca.skew(w)
    a, b = rodrigues_coefficients_casadi(ca.dot(w, w))
    return ca.DM.eye(3) + a * K + b * (K @ K)


# ------------------------------------------------------------------------------- builder
def _rot(r: Any) -> Any:
    """3x3 matrix from 9 row-major entries (CasADi reshape is column-major, hence the transpose)."""
    return ca.reshape(r, 3, 3).T


def _unrot(R: Any) -> Any:
    return ca.reshape(R.T, 9, 1)


@dataclass
class _Problem:
    """One built NLP and the maps between its vectors and the plan arrays."""

    n: int
    m: int
    pairs: Array  # (q, 2) guarded pairs (formation.guarded_pairs): the separation rows
    horizon: int
    terminal: str | None
    shooting: str
    separation: bool
    nlp: dict[str, Any]  # CasADi SX expressions x, p, f, g
    options: dict[str, dict[str, Any]]  # nlpsol options, "warm" and "cold"
    n_w: int
    n_g: int
    n_p: int
    states: Any  # Function (w, p) -> (12n, H+1) predicted states
    f: Any  # Function (w, p) -> objective
    build_time: float
    _solvers: dict[str, Any] = field(default_factory=dict)
    _derivatives: dict[str, Any] = field(default_factory=dict)

    def solver(self, kind: Literal["warm", "cold"]) -> Any:
        """The IPOPT solver object, created on first use and kept: ``"warm"`` takes the
        multipliers of the shifted plan (warm-start options), ``"cold"`` starts IPOPT afresh."""
        if kind not in self._solvers:
            self._solvers[kind] = ca.nlpsol(
                f"ipopt_mpc_{kind}", "ipopt", self.nlp, self.options[kind]
            )
        return self._solvers[kind]

    @property
    def grad_f(self) -> Any:
        """Function ``(w, p) -> grad f`` (for checks; IPOPT builds its own)."""
        if "grad_f" not in self._derivatives:
            w, P, f = self.nlp["x"], self.nlp["p"], self.nlp["f"]
            self._derivatives["grad_f"] = ca.Function("grad_f", [w, P], [ca.gradient(f, w)])
        return self._derivatives["grad_f"]

    @property
    def hess_l(self) -> Any:
        """Function ``(w, p, lam_g) -> Hessian of f + lam_g^T g`` (for checks)."""
        if "hess_l" not in self._derivatives:
            w, P, f, g = self.nlp["x"], self.nlp["p"], self.nlp["f"], self.nlp["g"]
            lam = ca.SX.sym("lam_g", g.shape[0])
            lag = f + (ca.dot(lam, g) if g.shape[0] else 0)
            self._derivatives["hess_l"] = ca.Function(
                "hess_l", [w, P, lam], [ca.hessian(lag, w)[0]]
            )
        return self._derivatives["hess_l"]

    @property
    def q(self) -> int:
        """Number of guarded pairs: separation rows per stage."""
        return len(self.pairs)

    # layout: MS stacks per stage [u_k (6n), x_{k+1} (12n)]; SS stacks [u_k] only
    def stage_size(self) -> int:
        return 6 * self.n + (12 * self.n if self.shooting == "multiple" else 0)

    def stage_constraints(self) -> int:
        """Constraints per stage: ``[dynamics (12n, multiple shooting), separation (q)]``."""
        return (12 * self.n if self.shooting == "multiple" else 0) + (
            self.q if self.separation else 0
        )

    def constraint_bounds(self) -> tuple[Array, Array]:
        """``lbg, ubg``: dynamics ``= 0``, separation ``d_ij^2 - r_ij^2 >= 0``."""
        dyn = 12 * self.n if self.shooting == "multiple" else 0
        lo = np.zeros((self.horizon, self.stage_constraints()))
        hi = np.zeros_like(lo)
        hi[:, dyn:] = np.inf
        return lo.ravel(), hi.ravel()

    def u_index(self, k: int) -> slice:
        s = k * self.stage_size()
        return slice(s, s + 6 * self.n)

    def x_index(self, k: int) -> slice:
        """Variables of state ``x_k`` (k >= 1, multiple shooting only)."""
        s = (k - 1) * self.stage_size() + 6 * self.n
        return slice(s, s + 12 * self.n)

    def pack(self, U: Array, X: Array | None) -> Array:
        """Decision vector from inputs ``U (H, 6n)`` and states ``X (H+1, 12n)``."""
        w = np.zeros(self.n_w)
        for k in range(self.horizon):
            w[self.u_index(k)] = U[k]
            if self.shooting == "multiple":
                assert X is not None
                w[self.x_index(k + 1)] = X[k + 1]
        return w

    def unpack_u(self, w: Array) -> Array:
        return np.stack([w[self.u_index(k)] for k in range(self.horizon)])


#: Number of built problems kept (each holds CasADi expressions and up to two IPOPT solvers).
CACHE_SIZE = 8
_CACHE: dict[tuple, _Problem] = {}


def _ipopt_options(max_iter: int, tol: float, warm: bool) -> dict[str, Any]:
    opts: dict[str, Any] = {
        "print_time": False,
        "record_time": True,  # gives stats()["t_wall_total"]
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.max_iter": int(max_iter),
        "ipopt.tol": float(tol),
        # no bound relaxation: the plan's inputs stay inside the box exactly, not to 1e-8
        "ipopt.bound_relax_factor": 0.0,
    }
    if warm:
        opts.update(
            {
                "ipopt.warm_start_init_point": "yes",
                "ipopt.warm_start_bound_push": 1e-9,
                "ipopt.warm_start_bound_frac": 1e-9,
                "ipopt.warm_start_slack_bound_push": 1e-9,
                "ipopt.warm_start_slack_bound_frac": 1e-9,
                "ipopt.warm_start_mult_bound_push": 1e-9,
                "ipopt.mu_init": 1e-6,
            }
        )
    return opts


def build_problem(
    n: int,
    edges: Array,
    horizon: int,
    terminal: str | None = None,
    shooting: str = "multiple",
    separation: bool = True,
    max_iter: int = 200,
    tol: float = 1e-8,
) -> _Problem:
    """Build (or fetch from the cache) the parametrised horizon NLP; see the module doc.

    Parameter vector: ``[p_0 (3n), R_0 (9n row-major), b* (3m), W1 (9), W2 (9), eps, r^2 (q),
    M (9m^2)]`` (``r^2`` per guarded pair, :func:`~trajopt.formation.guarded_pairs`, only with
    ``separation``; ``M`` only with ``terminal="lqr"``, column-major, which is the same for
    symmetric ``M``).
    """
    e = as_edges(edges)
    pairs = guarded_pairs(n, e)
    key = (n, tuple(map(tuple, e.tolist())), horizon, terminal, shooting, separation, max_iter, tol)
    if key in _CACHE:
        _CACHE[key] = _CACHE.pop(key)  # most recently used last
        return _CACHE[key]
    t0 = time.perf_counter()
    m = len(e)
    H = horizon
    SX = ca.SX
    p0 = SX.sym("p0", 3 * n)
    r0 = SX.sym("r0", 9 * n)
    bstar = SX.sym("bstar", 3 * m)
    W1 = ca.reshape(SX.sym("W1", 9), 3, 3)
    W2 = ca.reshape(SX.sym("W2", 9), 3, 3)
    eps = SX.sym("eps")
    params = [p0, r0, bstar, ca.vec(W1), ca.vec(W2), eps]
    if separation:
        r2 = SX.sym("r2", len(pairs))
        params.append(r2)
    if terminal == "lqr":
        Mv = SX.sym("M", 9 * m * m)
        params.append(Mv)
    P = ca.vertcat(*params)

    def step(x: Any, u: Any) -> Any:
        ps, rs = [], []
        for i in range(n):
            p = x[3 * i : 3 * i + 3]
            R = _rot(x[3 * n + 9 * i : 3 * n + 9 * i + 9])
            v = u[3 * i : 3 * i + 3]
            om = u[3 * n + 3 * i : 3 * n + 3 * i + 3]
            ps.append(p + eps * (R @ v))
            rs.append(_unrot(R @ exp_so3_casadi(eps * om)))
        return ca.vertcat(*ps, *rs)

    def bearing_residual(x: Any) -> Any:
        res = []
        for k, (i, j) in enumerate(e.tolist()):
            d = x[3 * i : 3 * i + 3] - x[3 * j : 3 * j + 3]
            Ri = _rot(x[3 * n + 9 * i : 3 * n + 9 * i + 9])
            res.append(Ri.T @ d / ca.sqrt(ca.dot(d, d)) - bstar[3 * k : 3 * k + 3])
        return ca.vertcat(*res)

    def energy(u: Any) -> Any:
        out = 0
        for i in range(n):
            v = u[3 * i : 3 * i + 3]
            om = u[3 * n + 3 * i : 3 * n + 3 * i + 3]
            out += 0.5 * ca.dot(v, W1 @ v) + 0.5 * ca.dot(om, W2 @ om)
        return out

    x = ca.vertcat(p0, r0)
    xs = [x]
    w_parts, g_parts = [], []
    f = 0
    for k in range(H):
        u = SX.sym(f"u{k}", 6 * n)
        w_parts.append(u)
        f += energy(u)
        x_next = step(x, u)
        if shooting == "multiple":
            xv = SX.sym(f"x{k + 1}", 12 * n)
            w_parts.append(xv)
            g_parts.append(xv - x_next)
            x = xv
        else:
            x = x_next
        if separation:
            for q, (i, j) in enumerate(pairs.tolist()):
                d = x[3 * i : 3 * i + 3] - x[3 * j : 3 * j + 3]
                g_parts.append(ca.dot(d, d) - r2[q])
        xs.append(x)
        res = bearing_residual(x)
        f += 0.5 * ca.dot(res, res)
    if terminal == "lqr":
        M = ca.reshape(Mv, 3 * m, 3 * m)
        res = bearing_residual(x)
        f += 0.5 * ca.dot(res, M @ res)
    w = ca.vertcat(*w_parts)
    g = ca.vertcat(*g_parts) if g_parts else SX(0, 1)
    prob = _Problem(
        n=n,
        m=m,
        pairs=pairs,
        horizon=H,
        terminal=terminal,
        shooting=shooting,
        separation=separation,
        nlp={"x": w, "p": P, "f": f, "g": g},
        options={
            "warm": _ipopt_options(max_iter, tol, warm=True),
            "cold": _ipopt_options(max_iter, tol, warm=False),
        },
        n_w=w.shape[0],
        n_g=g.shape[0],
        n_p=P.shape[0],
        states=ca.Function("states", [w, P], [ca.horzcat(*xs)]),
        f=ca.Function("f", [w, P], [f]),
        build_time=0.0,
    )
    prob.solver("cold")  # every run's first step is a cold start
    prob.build_time = time.perf_counter() - t0
    _CACHE[key] = prob
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.pop(next(iter(_CACHE)))
    return prob


# ------------------------------------------------------------------------------- helpers
def state_vector(positions: Array, rotations: Array) -> Array:
    """``[p_0..p_{n-1}, vec_row(R_0)..vec_row(R_{n-1})]`` (the NLP's state layout), ``(12n,)``."""
    return np.concatenate([np.asarray(positions).ravel(), np.asarray(rotations).ravel()])


def split_state(x: Array, n: int) -> tuple[Array, Array]:
    """Inverse of :func:`state_vector`: positions ``(n, 3)`` and rotations ``(n, 3, 3)``."""
    return x[: 3 * n].reshape(n, 3), x[3 * n :].reshape(n, 3, 3)


def rollout(
    positions: Array, rotations: Array, v: Array, omega: Array, eps: float
) -> tuple[Array, Array]:
    """States ``x_0..x_H`` of the exact plant under inputs ``v, omega`` of shape ``(H, n, 3)``."""
    P, R = [positions], [rotations]
    for k in range(len(v)):
        p, r = plant_step(P[-1], R[-1], v[k], omega[k], eps)
        P.append(p)
        R.append(r)
    return np.array(P), np.array(R)


@dataclass
class Plan:
    """An MPC plan: inputs ``v, omega (H, n, 3)`` and predicted ``positions (H+1, n, 3)``,
    ``rotations (H+1, n, 3, 3)``, as returned by the solver."""

    v: Array
    omega: Array
    positions: Array
    rotations: Array
    objective: float
    status: str


# ------------------------------------------------------------------------------- controller
class IpoptMPC:
    """Horizon MPC on SO(3), solved as a nonconvex NLP by IPOPT (module doc for the problem).

    Parameters
    ----------
    horizon : int
        Number of stages ``H``.
    terminal : {None, "lqr"}
        Optional terminal cost ``1/2 e_H^T M e_H``, ``M`` from
        :func:`trajopt.controllers.lqr.terminal_cost_matrix` at the terminal state of the warm-start
        guess, recomputed every step (as :class:`ConvexMPC` does at its nominal terminal state).
    starts : int
        Number of initial guesses per step: the warm start plus ``starts - 1`` random ones.
    seed : int
        Seed of the random initial guesses.
    max_iter, tol : IPOPT's ``max_iter`` and ``tol``.
    warm_start : bool
        Start from the shifted previous plan and its multipliers (else: zero inputs every step).
    shooting : {"multiple", "single"}
        States as variables (default) or eliminated.
    min_separation : float
        The transit fraction of the separation rule of (H)
        (:class:`~trajopt.controllers.horizon.SeparationRule`, the same as ConvexMPC's
        ``safety``): every guarded pair keeps ``|p_i - p_j| >= r_ij`` at every stage (module doc,
        "Separation"). ``0`` removes the constraint: the bare problem of eq. (17).

    Per-step ``info``: ``status`` (``"optimal"`` iff IPOPT's ``Solve_Succeeded``, else its
    ``return_status``), ``iterations`` (of the chosen start), ``iterations_total``,
    ``solver_time`` (CasADi's ``t_wall_total`` of the IPOPT calls, summed over starts),
    ``objective`` (NaN on fallback), ``starts``, ``starts_succeeded``, ``start_objectives``,
    ``start_statuses``, ``best_start``, ``fallback``, ``warm_started``, ``attempts`` (IPOPT calls
    this step) and ``retries``. When no start is usable, the step retries before it falls back:
    cold (IPOPT's own barrier start, no multiplier warm start) from the shifted guess, then cold
    from the held state with zero inputs; ``start_objectives``/``start_statuses`` list every call,
    retries last. An exception inside a solver call is recorded as the status ``"exception: ..."``
    of that call. The plan itself (inputs and predicted states) is :attr:`plan`.
    """

    name = "ipopt"

    def __init__(
        self,
        horizon: int = 10,
        terminal: Literal["lqr"] | None = None,
        starts: int = 1,
        seed: int = 0,
        max_iter: int = 200,
        tol: float = 1e-8,
        warm_start: bool = True,
        shooting: Literal["multiple", "single"] = "multiple",
        min_separation: float = DEFAULT_SEPARATION,
    ) -> None:
        horizon = check_horizon(horizon)
        for key, val in (("starts", starts), ("max_iter", max_iter)):
            if isinstance(val, bool) or not isinstance(val, int | np.integer) or val < 1:
                raise InputError(f"{key} must be an integer >= 1, got {val!r}")
        if terminal not in (None, "lqr"):
            raise InputError(f"terminal must be None or 'lqr', got {terminal!r}")
        if shooting not in ("multiple", "single"):
            raise InputError(f"shooting must be 'multiple' or 'single', got {shooting!r}")
        for key, val in (("tol", tol), ("min_separation", min_separation)):
            if isinstance(val, bool) or not isinstance(val, int | float) or not np.isfinite(val):
                raise InputError(f"{key} must be a finite number, got {val!r}")
        if tol <= 0:
            raise InputError(f"tol must be positive, got {tol!r}")
        if not 0 <= min_separation < 1:
            raise InputError(f"min_separation must be in [0, 1), got {min_separation!r}")
        self.horizon = int(horizon)
        self.terminal = terminal
        self.starts = int(starts)
        self.seed = seed
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        self.warm_start = bool(warm_start)
        self.shooting = shooting
        self.min_separation = float(min_separation)
        self.scenario: Scenario | None = None
        #: The horizon problem (H) (pairs, radii, bounds, terminal weight; built by :meth:`reset`).
        self.horizon_problem: HorizonProblem | None = None
        self.problem: _Problem | None = None
        #: The last plan (solved, or the fallback); ``plan.status`` says which.
        self.plan: Plan | None = None
        self._rng = np.random.default_rng(seed)
        self._lam_g: Array | None = None
        self._lam_x: Array | None = None

    # ---------------------------------------------------------------- set-up
    def reset(self, scenario: Scenario) -> None:
        """Build (or fetch) the NLP for this scenario's graph and clear the warm start."""
        self.scenario = scenario
        hp = HorizonProblem(
            scenario, self.horizon, self.terminal, SeparationRule(transit=self.min_separation)
        )
        self.horizon_problem = hp
        self.problem = build_problem(
            scenario.n,
            scenario.edges,
            self.horizon,
            terminal=self.terminal,
            shooting=self.shooting,
            separation=hp.separated,
            max_iter=self.max_iter,
            tol=self.tol,
        )
        if hp.separated and not np.array_equal(self.problem.pairs, hp.pairs):
            raise RuntimeError("IpoptMPC's NLP guards other pairs than (H)")  # pragma: no cover
        self._rng = np.random.default_rng(self.seed)
        self.plan = None
        self._lam_g = self._lam_x = None

    def parameters(self, positions: Array, rotations: Array, M: Array | None = None) -> Array:
        """The NLP parameter vector at the current state (layout in :func:`build_problem`)."""
        s = self._scenario()
        prob = self._problem()
        parts = [
            state_vector(positions, rotations),
            s.desired_bearings.ravel(),
            s.W1.ravel(order="F"),
            s.W2.ravel(order="F"),
            [s.step],
        ]
        if prob.separation:
            assert self.horizon_problem is not None
            parts.append(self.horizon_problem.radii(positions) ** 2)
        if prob.terminal == "lqr":
            if M is None:
                raise InputError("terminal='lqr' needs the terminal cost matrix M")
            parts.append(np.asarray(M, dtype=float).ravel(order="F"))
        return np.concatenate([np.asarray(p, dtype=float).ravel() for p in parts])

    def bounds(self) -> tuple[Array, Array]:
        """``lbx, ubx``: the input boxes; states are free."""
        prob = self._problem()
        lb = np.full(prob.n_w, -np.inf)
        ub = np.full(prob.n_w, np.inf)
        box = self._box()
        for k in range(prob.horizon):
            lb[prob.u_index(k)] = -box
            ub[prob.u_index(k)] = box
        return lb, ub

    def _box(self) -> Array:
        s = self._scenario()
        return np.concatenate([np.full(3 * s.n, s.v_max), np.full(3 * s.n, s.omega_max)])

    def _scenario(self) -> Scenario:
        if self.scenario is None:
            raise RuntimeError("IpoptMPC used before reset")
        return self.scenario

    def _problem(self) -> _Problem:
        if self.problem is None:
            raise RuntimeError("IpoptMPC used before reset")
        return self.problem

    # ---------------------------------------------------------------- guesses
    def _split_u(self, U: Array) -> tuple[Array, Array]:
        n = self._scenario().n
        return U[:, : 3 * n].reshape(-1, n, 3), U[:, 3 * n :].reshape(-1, n, 3)

    def _guess(self, U: Array, positions: Array, rotations: Array) -> tuple[Array, Array, Array]:
        """Decision vector for inputs ``U (H, 6n)`` with states rolled on the exact plant; also
        the rolled positions and rotations ``(H+1, ...)``."""
        s = self._scenario()
        prob = self._problem()
        v, om = self._split_u(U)
        P, R = rollout(positions, rotations, v, om, s.step)
        X = np.stack([state_vector(P[k], R[k]) for k in range(len(P))])
        return prob.pack(U, X if prob.shooting == "multiple" else None), P, R

    def shifted_inputs(self) -> Array:
        """The previous plan's inputs shifted one stage, last repeated (zeros before any plan),
        shape ``(H, 6n)`` with rows ``[v_0..v_{n-1}, omega_0..omega_{n-1}]``."""
        s = self._scenario()
        H = self.horizon
        if self.plan is None:
            return np.zeros((H, 6 * s.n))
        U = np.concatenate([self.plan.v.reshape(H, -1), self.plan.omega.reshape(H, -1)], axis=1)
        return np.concatenate([U[1:], U[-1:]], axis=0)

    def _shifted_multipliers(self) -> tuple[Array, Array] | None:
        prob = self._problem()
        if self._lam_g is None or self._lam_x is None:
            return None

        def shift(vec: Array, size: int) -> Array:
            if size == 0 or vec.size == 0:
                return vec.copy()
            return np.concatenate([vec[size:], vec[-size:]])

        return shift(self._lam_x, prob.stage_size()), shift(self._lam_g, prob.stage_constraints())

    # ---------------------------------------------------------------- step
    def step(self, state: State) -> tuple[Array, Array, dict[str, Any]]:
        s = self._scenario()
        prob = self._problem()
        n, H = s.n, self.horizon
        pos = np.asarray(state.positions, dtype=float)
        rot = np.asarray(state.rotations, dtype=float)
        U_shift = self.shifted_inputs() if self.warm_start else np.zeros((H, 6 * n))
        w_warm, P_warm, R_warm = self._guess(U_shift, pos, rot)
        M = None
        if self.terminal == "lqr":
            assert self.horizon_problem is not None
            M = self.horizon_problem.terminal_weight(P_warm[H], R_warm[H])
        par = self.parameters(pos, rot, M)
        lbx, ubx = self.bounds()
        lbg, ubg = prob.constraint_bounds()
        guesses = [w_warm]
        box = self._box()
        for _ in range(self.starts - 1):
            U = self._rng.uniform(-box, box, size=(H, 6 * n))
            guesses.append(self._guess(U, pos, rot)[0])
        mult = self._shifted_multipliers() if self.warm_start else None

        def solve_from(w0: Array, kind: str, multipliers: Any = None) -> dict[str, Any]:
            """One IPOPT solve; an exception inside the solver (CasADi raises on an evaluation
            error) is recorded as a failed start, never propagated."""
            args: dict[str, Any] = {"x0": w0, "p": par, "lbx": lbx, "ubx": ubx}
            if prob.n_g:
                args.update(lbg=lbg, ubg=ubg)
            if multipliers is not None:
                args.update(lam_x0=multipliers[0], lam_g0=multipliers[1])
            t0 = time.perf_counter()
            try:
                solver = prob.solver(kind)
                sol = solver(**args)
                st = solver.stats()
            except Exception as exc:  # noqa: BLE001 - recorded, the run goes on
                return {
                    "w": np.full(prob.n_w, np.nan),
                    "objective": float("nan"),
                    "lam_g": None,
                    "lam_x": None,
                    "return_status": f"exception: {type(exc).__name__}: "
                    + " ".join(str(exc).split())[:200],
                    "iterations": -1,
                    "time": time.perf_counter() - t0,
                    "finite": False,
                }
            wall = time.perf_counter() - t0
            w = np.asarray(sol["x"]).ravel()
            obj = float(sol["f"])
            return {
                "w": w,
                "objective": obj,
                "lam_g": np.asarray(sol["lam_g"]).ravel(),
                "lam_x": np.asarray(sol["lam_x"]).ravel(),
                "return_status": str(st.get("return_status", "unknown")),
                "iterations": int(st.get("iter_count", -1)),
                "time": float(st.get("t_wall_total", wall)),
                "finite": bool(np.all(np.isfinite(w)) and np.isfinite(obj)),
            }

        results = [
            solve_from(
                w0, "warm" if idx == 0 and mult is not None else "cold", mult if idx == 0 else None
            )  # fmt: skip
            for idx, w0 in enumerate(guesses)
        ]
        n_starts = len(results)

        def usable(r: dict[str, Any], statuses: tuple[str, ...]) -> bool:
            return r["finite"] and r["return_status"] in statuses

        def pool_of(rs: list[dict[str, Any]]) -> list[dict[str, Any]]:
            ok = [r for r in rs if usable(r, ("Solve_Succeeded",))]
            return ok or [r for r in rs if usable(r, ACCEPTABLE)]

        pool = pool_of(results)
        if not pool:
            # retries with safer settings before the fallback: a cold start (IPOPT's
            # default barrier start, no multiplier warm start) from the shifted guess, then from
            # the held state with zero inputs
            retries = [w_warm] if mult is not None else []
            w_zero = self._guess(np.zeros((H, 6 * n)), pos, rot)[0]
            if not np.array_equal(w_zero, w_warm):
                retries.append(w_zero)
            for w0 in retries:
                results.append(solve_from(w0, "cold"))
                pool = pool_of(results)
                if pool:
                    break
        succeeded = [r for r in results if usable(r, ("Solve_Succeeded",))]
        info: dict[str, Any] = {
            "attempts": len(results),
            "retries": len(results) - n_starts,
            "starts": self.starts,
            "starts_succeeded": len(succeeded),
            "start_objectives": [r["objective"] for r in results],
            "start_statuses": [r["return_status"] for r in results],
            "iterations_total": int(sum(r["iterations"] for r in results)),
            "solver_time": float(sum(r["time"] for r in results)),
            "warm_started": mult is not None,
        }
        if pool:
            # lowest objective; ties (within 1e-9 relative) go to the earlier start, so that
            # the warm start is kept unless a random start is really better
            best_index = -1
            for i, r in enumerate(results):
                if not any(r is q for q in pool):
                    continue
                f_best = results[best_index]["objective"] if best_index >= 0 else np.inf
                if r["objective"] < f_best - 1e-9 * (1.0 + abs(r["objective"])):
                    best_index = i
            best = results[best_index]
            w = best["w"]
            v, om = self._split_u(prob.unpack_u(w))
            X = np.asarray(prob.states(w, par))  # (12n, H+1)
            Pp = np.stack([split_state(X[:, k], n)[0] for k in range(H + 1)])
            Rp = np.stack([split_state(X[:, k], n)[1] for k in range(H + 1)])
            rs = best["return_status"]
            status = "optimal" if rs == "Solve_Succeeded" else rs
            self.plan = Plan(v, om, Pp, Rp, best["objective"], status)
            self._lam_g, self._lam_x = best["lam_g"], best["lam_x"]
            info.update(
                status=status,
                iterations=best["iterations"],
                objective=best["objective"],
                best_start=best_index,
                fallback=False,
            )
            # IPOPT honours the original bounds at exit; the clip only guards the last ulp
            v0 = np.clip(v[0], -s.v_max, s.v_max)
            om0 = np.clip(om[0], -s.omega_max, s.omega_max)
            return v0, om0, info
        # no usable solve: the shifted previous plan's first input, never called a solution
        first = results[0]
        v, om = self._split_u(self.shifted_inputs())
        Pp, Rp = rollout(pos, rot, v, om, s.step)
        self.plan = Plan(v, om, Pp, Rp, float("nan"), first["return_status"])
        self._lam_g = self._lam_x = None
        info.update(
            status=first["return_status"],
            iterations=first["iterations"],
            objective=float("nan"),
            best_start=None,
            fallback=True,
        )
        return v[0].copy(), om[0].copy(), info
