"""Convex controllers in the lifted space: the horizon MPC and the paper's greedy law (Section IV).

Both solve, at every step, one convex program in which each agent's attitude at each stage is a
point ``X = A(Z)`` of conv(SO(3)) with ``Z >= 0, tr Z = 1`` (eqs. (26)-(29)); the full derivation
is in ``docs/formulation.md`` ("Convex MPC"). Per stage ``k = 0..H-1`` and agent ``i``, about a
nominal trajectory ``(Rbar_k, pbar_k, vbar_k)`` that is the shifted previous plan rolled out on the
exact plant (at the first step: the current state held):

* attitude dynamics, chordal (tangent-space) form of the linearised exp map: the first-order step
  ``R_{k+1} = R_k (I + eps hat(omega_k))`` (eq. (23), body frame) is imposed on its skew part only,

      vee(Rbar_k^T X_{k+1} + X_k^T Rbar_{k+1} - Rbar_k^T Rbar_{k+1}) = eps omega_k,

  the linearisation of ``vee(X_k^T X_{k+1}) = eps omega_k`` about the nominal. The symmetric part,
  which the first-order step gets wrong by O(eps^2) and which makes the printed program infeasible
  for every ``omega != 0`` (notes section 3), is left to the LMI. Feasible from every state on
  SO(3) by construction: the nominal itself (with ``omega_k = vee(Rbar_k^T Rbar_{k+1}) / eps``,
  inside the box because ``|sin t| <= |t|``) satisfies every constraint;
* position dynamics, ``p_{k+1} = p_k + eps R_k v_k`` linearised in ``(R_k, v_k)``:
  ``p_{k+1} = p_k + eps (Rbar_k v_k + (X_k - Rbar_k) vbar_k)`` (exact at ``k = 0``);
* bearing term of eq. (17) per edge, by default ``bearing_model="coupled"``: the paper's alignment
  term ``-<gbar_ij b*_ij^T, X_i>`` (eqs. (11)-(12)), linear in the lifted attitude, plus a
  tangent-space Gauss-Newton model of the residual that couples the attitude and position
  corrections of the same edge (tight when the positions are fixed: Lemma 1;
  ``docs/formulation.md`` section 10.2). ``bearing_model="joint"``: the Gauss-Newton model of
  ``b*_ij - X_i^T g_ij`` linear in X and linearised in the positions,
  ``1/2 |b*_ij - X_i^T gbar_ij - Rbar_i^T P(gbar_ij) (p_i - p_j) / dbar_ij|^2`` (looser: lifts of
  rank two, 0.015 from SO(3)). It is invariant to
  scaling the formation, so a collapse is never rewarded (the naive surrogate
  ``|P(g)(p_i - p_j)|^2`` is minimised by collapse). ``bearing_model="split"`` keeps the paper's
  alignment term alone for the attitude and the Gauss-Newton term for the positions at the
  nominal attitude: both then correct the same error and the loop converges far more slowly
  (measured in ``docs/formulation.md``);
* a per-step trust region ``tr(X_k^T X_{k+1}) >= 1 + 2 cos(theta_max)`` (linearised like the
  dynamics), ``theta_max = eps sqrt(3) omega_max`` the largest angle one bounded step can turn
  (capped at ``TRUST_ANGLE_CAP = pi/2``; feasibility by construction holds below the cap):
  without it the chordal model lets X jump to a symmetric rotation (angle pi) at no cost in
  omega, because ``vee`` of a rotation by pi vanishes;
* energy ``1/2 <W1 v, v> + 1/2 <W2 omega, omega>`` and the box bounds; optional terminal cost
  ``1/2 e_H^T M_H e_H`` with ``M_H`` the LQR cost-to-go after stage H
  (:func:`trajopt.controllers.lqr.terminal_cost_matrix`).

The problem is written once as a DPP-parametrised cvxpy problem (compiled once per scenario
structure, re-solved with new parameter values) and solved by Clarabel: that is the readable
reference, ``backend="cvxpy"``. The default ``backend="fast"`` (:mod:`trajopt.controllers.fast`)
solves the same program, assembled directly in Clarabel's standard form with a fixed sparsity
pattern and Clarabel's in-place data updates; ``tests/test_fast.py`` checks that both give the
same plans.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Any, Literal

import cvxpy as cp
import numpy as np
from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import CLARABEL
from numpy.typing import NDArray

from trajopt.controllers import fast
from trajopt.controllers.fast import StepData
from trajopt.errors import InputError, recordable_error
from trajopt.formation import guarded_pairs, relative_directions
from trajopt.lie import hat, vee
from trajopt.lift import basis, lift_of, project
from trajopt.scenario import Scenario, check_horizon
from trajopt.simulate import State, plant_step

Array = np.ndarray

#: Relative eigenvalue threshold for the numerical rank of a lifted attitude Z (an interior-point
#: solution keeps eigenvalues of order sqrt(tolerance) ~ 1e-5 on a rank-one face).
RANK_TOL = 1e-4
#: Safer Clarabel settings tried in turn when a solve does not end "optimal" (Clarabel's
#: AlmostSolved, i.e. cvxpy's optimal_inaccurate: the iterate is converged to ~1e-7 but the last
#: step loses dual feasibility on the rank-one face of the LMI).
RETRY_SETTINGS: tuple[dict[str, Any], ...] = (
    {"static_regularization_constant": 1e-7, "max_iter": 400},
    {"static_regularization_constant": 1e-6, "tol_gap_abs": 1e-7, "tol_gap_rel": 1e-7},
    {"tol_gap_abs": 1e-6, "tol_gap_rel": 1e-6, "tol_feas": 1e-7, "max_step_fraction": 0.9},
)
#: Clarabel settings of every attempt (both backends), under ``solver_options`` and the retries.
#: Clarabel's equilibration stalls this model at a relative gap of about 4e-7 (AlmostSolved on
#: most steps of paper_rigid, for cvxpy's canonical form and for the fast backend's alike);
#: without it the same solver reaches Solved at its default 1e-8 tolerances in 15-20 iterations.
#: QDLDL rather than the "auto" choice, which picks faer with two threads from about 10^5 KKT
#: nonzeros on and was 1.5-3 times slower on a 2-core machine (n = 30..100 agents, H = 5).
#: Duality-gap tolerances 1e-7 instead of Clarabel's 1e-8: at 1e-8, 15-17% of the steps ended
#: AlmostSolved (the last iterations lose dual feasibility on the rank-one face of the LMI) and
#: paid for a full retry; at 1e-7 about 1% do (24 Monte Carlo runs, 5 agents: 190 -> 14 retried
#: steps of 1107 at H = 2, 163 -> 12 of 1115 at H = 10, wall time 129 -> 82 s at H = 10, same
#: successes and energies to 4 digits), and the optimum moves by at most 1.2e-7 relative (30
#: states of paper_rigid, H = 10), well inside the 1e-6 the fast backend is held to.
CLARABEL_SETTINGS: dict[str, Any] = {
    "equilibrate_enable": False,
    "direct_solve_method": "qdldl",
    "tol_gap_abs": 1e-7,
    "tol_gap_rel": 1e-7,
}
#: Programs with ``N H >= FAER_MIN_NH`` and ``H >= FAER_MIN_H`` use Clarabel's supernodal faer
#: factorisation on one thread instead of QDLDL. Measured (one step, same data, 2-core machine;
#: faer time / QDLDL time): N H = 600 or more with H >= 10: 0.72 (N=30, H=20), 0.65 (60, 10),
#: 0.53 (100, 10); below: 1.07 (7, 20), 1.19 (30, 10), 1.11 (15, 20), 2.6 (30, 5), 1.5 (100, 5),
#: 0.96 (300, 5). Two faer threads were slower still (1.2-2.2x QDLDL) on two cores.
FAER_MIN_NH = 600
FAER_MIN_H = 10


def linear_solver_settings(n: int, horizon: int) -> dict[str, Any]:
    """Clarabel's KKT solver for a program of ``n`` agents and ``horizon`` stages (QDLDL, or faer
    on one thread for the large ones, :data:`FAER_MIN_NH`); ``solver_options`` override it."""
    if n * horizon >= FAER_MIN_NH and horizon >= FAER_MIN_H:
        return {"direct_solve_method": "faer", "max_threads": 1}
    return {}


#: Price of a violated separation, per unit of violation RELATIVE to ``d_safe`` (exact penalty; the
#: slack is ``sigma / d_safe``, so the price per unit length is ``SEPARATION_PENALTY / d_safe``,
#: which scales like the bearing-cost gradient ``~ 1 / distance`` and stays exact at any scale).
#: 30: on paper_rigid (d_safe 0.19-0.31) that is 100-160 per unit length, the price measured
#: exact there; higher prices only cost the interior-point solver more retries.
SEPARATION_PENALTY = 30.0
#: Largest per-step rotation angle (rad) of the trust region when omega is unbounded.
TRUST_ANGLE_CAP = np.pi / 2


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


@dataclass
class _Program:
    """The compiled cvxpy problem and handles to its parameters and variables."""

    prob: cp.Problem
    Z: list[list[cp.Variable]]  # [k][i], stage k+1
    v: cp.Variable  # (H, 3n)
    w: cp.Variable  # (H, 3n)
    p: cp.Variable  # (H, 3n), stage k+1
    params: dict[str, Any]
    sigma: cp.Variable | None = None  # (H * pairs,) separation slacks
    e: cp.Variable | None = None  # (3m,) terminal bearing error, with terminal="lqr"
    e_expr: Any = None  # its defining expression (-(stage-H residual))
    solver: Any = None  # the _TrajoptClarabel interface this program is solved with


def nominal_rollout(
    positions: Array, rotations: Array, v: Array, omega: Array, eps: float
) -> tuple[Array, Array]:
    """Roll the exact plant from the current state under planned inputs ``(H, n, 3)``."""
    H = v.shape[0]
    P = np.empty((H + 1,) + positions.shape)
    R = np.empty((H + 1,) + rotations.shape)
    P[0], R[0] = positions, rotations
    for k in range(H):
        P[k + 1], R[k + 1] = plant_step(P[k], R[k], v[k], omega[k], eps)
    return P, R


def _cos_floor(s: Scenario) -> float:
    """Right-hand side ``1 + 2 cos(theta_max)`` of the per-step trust region on
    ``tr(X_k^T X_{k+1})``, ``theta_max = eps sqrt(3) omega_max`` capped at ``TRUST_ANGLE_CAP``
    (both backends)."""
    theta_max = min(s.step * np.sqrt(3.0) * s.omega_max, TRUST_ANGLE_CAP)
    return 1.0 + 2.0 * float(np.cos(theta_max))


def bearing_model_data(
    model: str, P: Array, R: Array, edges: NDArray[np.int_], desired: Array, n: int
) -> tuple[Array, Array, Array, Array]:
    """Data of the convex bearing model per stage (``docs/formulation.md``, "Bearing models").

    The model is ``sum_i <lin_i, vec(X_i)> + 1/2 sum_e |r_e - J_e (p_i - p_j) - K_e vec(X_i)|^2``
    about nominal positions ``P (H, n, 3)`` and attitudes ``R (H, n, 3, 3)``, with
    ``gbar, dbar`` the nominal directions and lengths, ``bbar = Rbar_i^T gbar``,
    ``rbar = b* - bbar`` and ``J = Rbar_i^T P(gbar) / dbar`` (so ``J (pbar_i - pbar_j) = 0``):

    * ``"coupled"`` (default): the paper's alignment ``-<gbar b*^T, X_i>`` (eq. (11)), linear in
      X, plus the Gauss-Newton model of the residual in tangent coordinates,
      ``1/2 |rbar - J dp - hat(bbar) dtheta|^2`` with ``dtheta = vee(Rbar_i^T X_i)``, minus its
      linear term in ``dtheta`` (the alignment already carries that gradient). The curvature in X
      comes from the LMI; the cross term couples the attitude and position corrections;
    * ``"joint"``: Gauss-Newton in X itself, ``1/2 |b* - X_i^T gbar - J dp|^2``; loose (interior X
      lowers ``|X^T g|`` whenever residuals remain);
    * ``"split"``: alignment for X, Gauss-Newton ``1/2 |rbar - J dp|^2`` for p, no coupling.

    Returns
    -------
    lin (H, n, 9), J (H, m, 3, 3), K (H, m, 3, 9), r (H, m, 3)
    """
    g, dist = relative_directions(P, edges)  # (H, m, 3), (H, m)
    Ri = R[:, edges[:, 0]]  # nominal attitude of the measuring agent
    proj = np.eye(3) - g[..., :, None] * g[..., None, :]
    J = np.einsum("keba,kebc->keac", Ri, proj) / dist[..., None, None]
    bbar = np.einsum("keba,keb->kea", Ri, g)
    H, m = g.shape[:2]
    C = np.zeros((H, n, 3, 3))  # alignment cost matrices of eq. (11)
    np.add.at(C, (slice(None), edges[:, 0]), g[..., :, None] * desired[None, :, None, :])
    lin = -C.reshape(H, n, 9)
    K = np.zeros((H, m, 3, 9))
    r = desired - bbar
    if model == "joint":
        # X^T g = G vec(X): (X^T g)_b = sum_c X_cb g_c
        for b in range(3):
            for c in range(3):
                K[..., b, 3 * c + b] = g[..., c]
        r = np.broadcast_to(desired, g.shape).copy()
        lin = np.zeros_like(lin)
    elif model == "coupled":
        K = np.einsum("keab,kebc->keac", hat(bbar), fast.vee_of_rt(Ri))
        corr = np.einsum("keca,kec->kea", K, r)  # K^T rbar: the duplicated gradient
        np.add.at(lin, (slice(None), edges[:, 0]), corr)
    elif model != "split":
        raise InputError(f"unknown bearing model {model!r}")
    return lin, J, K, r


class ConvexMPC:
    """Horizon MPC in the lifted space with the conv(SO(3)) LMI (see module docstring).

    Parameters
    ----------
    horizon : int
        Number of stages H >= 1.
    terminal : {None, "lqr"}
        Optional terminal cost ``1/2 e_H^T M_H e_H``, the cost-to-go after stage H of the
        Riccati solution of the linearised bearing-error dynamics (the one
        :class:`~trajopt.controllers.lqr.LQRBaseline` uses).
    bearing_model : {"coupled", "joint", "split"}
        The convex model of the bearing term (module docstring; ``docs/formulation.md`` 10.2).
    coupling : {"joint", "agent"}
        ``"joint"``: one centralised program; ``"agent"``: each agent plans with its neighbours'
        positions held at their nominal values (the decentralised reading of eq. (19)).
    trust_radius : float
        Every planned position stays within ``trust_radius * (shortest current edge)`` of its
        nominal, per coordinate: the positions' trust region of the sequential linearisation.
    safety : float
        Every pair of agents (every measured pair beyond ``ALL_PAIRS_MAX_AGENTS`` agents) is kept
        at least ``safety * (smallest initial distance)`` apart by the linear constraint
        ``gbar^T (p_i - p_j) >= d`` (a lower bound on the distance, so it holds for the plant's
        next state), imposed with an exact penalty so that the program is always feasible.
    fix_positions : bool
        Hold ``v = 0`` (attitude-only problem; with ``horizon=1`` this is Lemma 1 plus dynamics).
    solver_options : dict, optional
        Extra keyword arguments for Clarabel (settings names, e.g. ``max_iter``).
    backend : {"fast", "cvxpy"}
        ``"fast"``: the program assembled directly for Clarabel with a fixed sparsity pattern and
        in-place data updates (:mod:`trajopt.controllers.fast`); ``"cvxpy"``: the DPP cvxpy
        reference. Same model, same retries (:data:`RETRY_SETTINGS`), fallback and ``info`` keys.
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
        safety: float = 0.3,
        solver_options: dict[str, Any] | None = None,
        backend: Literal["fast", "cvxpy"] = "fast",
    ) -> None:
        if backend not in ("fast", "cvxpy"):
            raise InputError(f"backend must be 'fast' or 'cvxpy', got {backend!r}")
        self.backend = backend
        if not trust_radius > 0:
            raise InputError(f"trust_radius must be positive, got {trust_radius!r}")
        self.trust_radius = float(trust_radius)
        if not 0 <= safety < 1:
            raise InputError(f"safety must be in [0, 1), got {safety!r}")
        self.safety = float(safety)
        self._d_safe = 0.0
        horizon = check_horizon(horizon)
        if terminal not in (None, "lqr"):
            raise InputError(f"terminal must be None or 'lqr', got {terminal!r}")
        if coupling not in ("joint", "agent"):
            raise InputError(f"coupling must be 'joint' or 'agent', got {coupling!r}")
        self.horizon = int(horizon)
        self.terminal = terminal
        self.coupling = coupling
        self.fix_positions = bool(fix_positions)
        if bearing_model not in ("coupled", "joint", "split"):
            raise InputError(
                f"bearing_model must be 'coupled', 'joint' or 'split', got {bearing_model!r}"
            )
        self.bearing_model = bearing_model
        self.solver_options = dict(solver_options or {})
        import clarabel

        known = clarabel.DefaultSettings()
        for key in self.solver_options:
            if not hasattr(known, key):
                raise InputError(f"solver_options: unknown Clarabel setting {key!r}")
        self.scenario: Scenario | None = None
        self._program: _Program | fast.FastProgram | None = None
        self._key: tuple | None = None
        self._plan_v: Array | None = None
        self._plan_w: Array | None = None

    # ------------------------------------------------------------------ build
    def _build(self, s: Scenario) -> _Program:
        n, H, eps = s.n, self.horizon, s.step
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
        Rb, c, t, vb, d = par["R"], par["c"], par["t"], par["vbar"], par["d"]
        lin, J, K, r = par["lin"], par["J"], par["K"], par["r"]
        cons = [cp.trace(Z[k][i]) == 1 for k in range(H) for i in range(n)]
        # largest rotation angle of one step allowed by the box: eps * sqrt(3) * omega_max
        cos_floor = _cos_floor(s)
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
                cons.append(tr >= cos_floor)
                # positions: linearised p_{k+1} = p_k + eps R_k v_k
                prev = par["p0"][sl] if k == 0 else p[k - 1, sl]
                step = eps * (Rb[k * n + i] @ v[k, sl])
                if k > 0:
                    step = step + eps * (X[k - 1][i] @ vb[k * n + i]) - d[k * n + i]
                cons.append(p[k, sl] == prev + step)
        # trust region of the sequential linearisation: stay near the nominal positions, which
        # limits how far the linear bearing model is extrapolated (docs/formulation.md 10.3: a
        # limit, not a guarantee against a pair crossing; the separation rows keep pairs apart)
        par["pbar"] = cp.Parameter(H * 3 * n)
        par["rho"] = cp.Parameter(nonneg=True)
        cons.append(cp.abs(cp.vec(p, order="C") - par["pbar"]) <= par["rho"])
        # collision avoidance, convex and conservative: gbar_q^T (p_i - p_j) <= |p_i - p_j|, so
        # gbar_q^T (p_i - p_j) >= d_safe keeps every pair q at least d_safe apart. Imposed with an
        # exact penalty (slack sigma >= 0 at price SEPARATION_PENALTY / d_safe per unit length,
        # i.e. SEPARATION_PENALTY per unit of relative violation), so the program stays feasible
        # from any state and the penalty stays exact at any formation scale; whenever the hard
        # constraint can be met, sigma = 0.
        pairs = self._pairs(s)
        sep_cost = 0
        sigma = None
        if len(pairs):
            par["gq"] = _Stack(H * len(pairs), (3,))
            par["dsafe"] = cp.Parameter(nonneg=True)
            par["sep_price"] = cp.Parameter(nonneg=True)
            sigma = cp.Variable(H * len(pairs), nonneg=True)
            sep = [
                par["gq"][k * len(pairs) + q] @ (p[k, 3 * i : 3 * i + 3] - p[k, 3 * j : 3 * j + 3])
                for k in range(H)
                for q, (i, j) in enumerate(pairs)
            ]
            cons.append(cp.hstack(sep) >= par["dsafe"] - sigma)
            sep_cost = par["sep_price"] * cp.sum(sigma)
        cons += [cp.abs(v) <= s.v_max] if np.isfinite(s.v_max) else []
        cons += [cp.abs(w) <= s.omega_max] if np.isfinite(s.omega_max) else []
        if self.fix_positions:
            cons.append(v == 0)
        L1 = np.linalg.cholesky(s.W1)
        L2 = np.linalg.cholesky(s.W2)
        energy = 0.5 * (
            cp.sum_squares(v @ np.kron(np.eye(n), L1)) + cp.sum_squares(w @ np.kron(np.eye(n), L2))
        )
        # bearing term, one form for every model (see _bearing_model_data):
        #   sum_i <lin_i, vec(X_i)> + 1/2 sum_e |r_e - J_e (p_i - p_j) - K_e vec(X_i)|^2
        att = 0
        res = []
        for k in range(H):
            for i in range(n):
                att = att + lin[k * n + i] @ xv[k][i]
            for e, (i, j) in enumerate(edges):
                pi = p[k, 3 * i : 3 * i + 3]
                ex = J[k * m + e] @ pi
                if self.coupling == "joint":
                    ex = ex - J[k * m + e] @ p[k, 3 * j : 3 * j + 3]
                if self.bearing_model != "split":
                    ex = ex + K[k * m + e] @ xv[k][i]
                res.append(r[k * m + e] - ex)
        objective = att + 0.5 * cp.sum_squares(cp.hstack(res)) + energy + sep_cost
        evar = eexpr = None
        if self.terminal == "lqr":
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
        return _Program(
            prob=prob,
            Z=Z,
            v=v,
            w=w,
            p=p,
            params=par,
            sigma=sigma,
            e=evar,
            e_expr=eexpr,
            solver=_TrajoptClarabel(),
        )

    def _build_fast(self, s: Scenario) -> fast.FastProgram:
        return fast.FastProgram(
            n=s.n,
            edges=s.edges,
            pairs=self._pairs(s),
            horizon=self.horizon,
            eps=s.step,
            W1=s.W1,
            W2=s.W2,
            v_max=s.v_max,
            omega_max=s.omega_max,
            cos_floor=_cos_floor(s),
            bearing_model=self.bearing_model,
            coupling=self.coupling,
            terminal=self.terminal,
            fix_positions=self.fix_positions,
            separation_penalty=SEPARATION_PENALTY,
        )

    @staticmethod
    def _pairs(s: Scenario) -> NDArray[np.int_]:
        """Pairs kept apart (:func:`trajopt.formation.guarded_pairs`)."""
        return guarded_pairs(s.n, s.edges)

    def reset(self, scenario: Scenario) -> None:
        key = (
            scenario.n,
            scenario.edges.tobytes(),
            scenario.step,
            scenario.W1.tobytes(),
            scenario.W2.tobytes(),
            scenario.v_max,
            scenario.omega_max,
            scenario.desired_bearings.tobytes(),
        )
        if self._program is None or key != self._key:
            build = self._build_fast if self.backend == "fast" else self._build
            self._program = build(scenario)
            self._key = key
        self.scenario = scenario
        pairs = self._pairs(scenario)
        if len(pairs):
            d0 = np.linalg.norm(
                scenario.positions[pairs[:, 0]] - scenario.positions[pairs[:, 1]], axis=1
            )
            self._d_safe = self.safety * float(d0.min())
        self._plan_v = None
        self._plan_w = None

    # ------------------------------------------------------------------ parameters
    def _nominal(self, state: State) -> tuple[Array, Array, Array, Array]:
        s = self.scenario
        assert s is not None
        n, H = s.n, self.horizon
        if self._plan_v is None:
            v = np.zeros((H, n, 3))
            w = np.zeros((H, n, 3))
        else:
            v = np.concatenate([self._plan_v[1:], self._plan_v[-1:]])
            w = np.concatenate([self._plan_w[1:], self._plan_w[-1:]])
        P, R = nominal_rollout(state.positions, state.rotations, v, w, s.step)
        return P, R, v, w

    def _step_data(self, state: State, P: Array, R: Array, vbar: Array) -> StepData:
        """The numerical data of this step's program (the same for both backends)."""
        s = self.scenario
        assert s is not None
        eps, H = s.step, self.horizon
        edges, bs = s.edges, s.desired_bearings
        _, d_now = relative_directions(state.positions, edges)
        Rk, Rk1 = R[:-1], R[1:]  # (H, n, 3, 3): stage k and k + 1
        rel = np.swapaxes(Rk, -1, -2) @ Rk1
        lin_c, J, K, r = bearing_model_data(self.bearing_model, P[1:], R[1:], edges, bs, s.n)
        if self.coupling == "agent":  # fold the held neighbour into the residual
            r = r + np.einsum("keab,keb->kea", J, P[1:][:, edges[:, 1]])
        pairs = self._pairs(s)
        # stage k + 1 is separated along the nominal direction of stage k: at the first stage
        # that is the current direction, so holding still (v = 0) meets the constraint
        gq = relative_directions(P[:-1], pairs)[0] if len(pairs) else None
        LM = None
        if self.terminal == "lqr":
            from trajopt.controllers.lqr import terminal_cost_matrix

            M = terminal_cost_matrix(s, P[H], R[H])
            lam, V = np.linalg.eigh(0.5 * (M + M.T))
            LM = V * np.sqrt(np.clip(lam, 0.0, None))
        return StepData(
            p0=np.asarray(state.positions, dtype=float),
            pbar=P[1:],
            rho=self.trust_radius * float(d_now.min()),
            R=R,
            c=vee(rel),
            t=np.trace(rel, axis1=-2, axis2=-1),
            vbar=vbar,
            d=eps * np.einsum("knab,knb->kna", Rk, vbar),
            lin=lin_c,
            J=J,
            K=K,
            r=r,
            gq=gq,
            dsafe=self._d_safe,
            LM=LM,
        )

    def _set_parameters(self, d: StepData) -> None:
        """Assign one step's data to the cvxpy parameters (reference backend)."""
        prog = self._program
        assert isinstance(prog, _Program)
        par = prog.params
        par["p0"].value = d.p0.reshape(-1)
        par["pbar"].value = d.pbar.reshape(-1)
        par["rho"].value = d.rho
        par["R"].set(d.R)
        par["c"].set(d.c)
        par["t"].set(d.t)
        par["vbar"].set(d.vbar)
        par["d"].set(d.d)
        par["lin"].set(d.lin)
        par["J"].set(d.J)
        par["K"].set(d.K)
        par["r"].set(d.r)
        if d.gq is not None:
            par["gq"].set(d.gq)
            par["dsafe"].value = d.dsafe
            par["sep_price"].value = fast.separation_price(SEPARATION_PENALTY, d.dsafe)
        if d.LM is not None:
            par["LM"].value = d.LM

    # ------------------------------------------------------------------ solve
    def _solve(self) -> tuple[str, dict[str, Any]]:
        """Solve, retrying with :data:`RETRY_SETTINGS` until an attempt ends ``"optimal"``.

        Every attempt's status is recorded in ``attempt_statuses`` (cvxpy's words) and
        ``attempt_solver_statuses`` (Clarabel's own: cvxpy maps ``NumericalError`` and
        ``InsufficientProgress`` both to ``solver_error``); ``solver_status`` is the word of the
        attempt whose solution is used. When no attempt is
        ``"optimal"`` but one was ``"optimal_inaccurate"`` (usable: converged to about 1e-7), the
        first such solution is restored and returned as ``"optimal_inaccurate"``, so a later
        failed retry never discards it. Any exception inside the solver (cvxpy's SolverError, an
        error raised inside Clarabel, a Rust panic) is recorded as ``"solver_error"`` with its
        message in ``error``; ``error`` is kept only when the step ends without an optimal
        attempt.
        """
        prog = self._program
        assert prog is not None
        s = self.scenario
        assert s is not None
        base = {
            **CLARABEL_SETTINGS,
            **linear_solver_settings(s.n, self.horizon),
            **self.solver_options,
        }
        attempts = [base] + [{**base, **retry} for retry in RETRY_SETTINGS]
        status, stats = "solver_error", {}
        statuses: list[str] = []
        words: list[str | None] = []
        usable: tuple[int, Any, dict[str, Any]] | None = None
        for attempt, opts in enumerate(attempts):
            try:
                if isinstance(prog, fast.FastProgram):
                    prog.prob.solve(**opts)
                else:
                    # warm_start=False: cvxpy would otherwise reuse the cached Clarabel settings
                    # of the previous solve, so that a retry's looser tolerances leaked into
                    # every later step. cvxpy warns "Solution may be inaccurate" on
                    # optimal_inaccurate: the status is recorded per step instead.
                    with warnings.catch_warnings():
                        warnings.filterwarnings("ignore", message="Solution may be inaccurate")
                        prog.solver.last_word = None
                        prog.prob.solve(solver=prog.solver, warm_start=False, **opts)
                status = str(prog.prob.status)
            except BaseException as exc:  # noqa: BLE001 - includes pyo3's PanicException
                if not recordable_error(exc):  # KeyboardInterrupt, SystemExit
                    raise
                status = "solver_error"
                stats["error"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
            statuses.append(status)
            words.append(_solver_word(prog))
            st = prog.prob.solver_stats
            stats.update(
                {
                    "iterations": int(st.num_iters) if st and st.num_iters is not None else -1,
                    "solver_time": float(st.solve_time) if st and st.solve_time else float("nan"),
                    "attempts": attempt + 1,
                }
            )
            if status == "optimal":
                break
            if status == "optimal_inaccurate" and usable is None:
                usable = (attempt, _snapshot(prog), dict(stats))
        if status != "optimal" and usable is not None and statuses[-1] != "optimal_inaccurate":
            attempt, snap, kept = usable
            _restore(prog, snap)
            status = "optimal_inaccurate"
            stats.update({k: kept[k] for k in ("iterations", "solver_time")})
            stats["used_attempt"] = attempt + 1
        if status in ("optimal", "optimal_inaccurate"):
            stats.pop("error", None)
        stats["attempt_statuses"] = statuses
        stats["linear_solver"] = str(base.get("direct_solve_method", "auto"))
        # Clarabel's own word (cvxpy's status maps several onto one), None after an exception
        stats["attempt_solver_statuses"] = words
        stats["solver_status"] = words[stats.get("used_attempt", len(words)) - 1]
        return status, stats

    def step(self, state: State) -> tuple[Array, Array, dict[str, Any]]:
        s = self.scenario
        prog = self._program
        if s is None or prog is None:
            raise RuntimeError("ConvexMPC.step called before reset")
        n, H = s.n, self.horizon
        t0 = time.perf_counter()
        P, R, vbar, wbar = self._nominal(state)
        data = self._step_data(state, P, R, vbar)
        if isinstance(prog, fast.FastProgram):
            prog.fill(data)
        else:
            self._set_parameters(data)
        status, info = self._solve()
        info["status"] = status
        info["wall_time"] = time.perf_counter() - t0
        if isinstance(prog, fast.FastProgram):
            ok = status in ("optimal", "optimal_inaccurate")
            prog.store(prog.prob.x if ok else None)
        if status not in ("optimal", "optimal_inaccurate") or prog.v.value is None:
            # documented fallback: the shifted previous plan's first input (zero at step 0)
            info["fallback"] = "shifted_plan" if self._plan_v is not None else "zero"
            self._plan_v, self._plan_w = vbar, wbar
            return vbar[0].copy(), wbar[0].copy(), info
        v = prog.v.value.reshape(H, n, 3)
        w = prog.w.value.reshape(H, n, 3)
        v = np.clip(v, -s.v_max, s.v_max)
        w = np.clip(w, -s.omega_max, s.omega_max)
        self._plan_v, self._plan_w = v, w
        info["objective"] = float(prog.prob.value)
        info.update(self._tightness())
        return v[0].copy(), w[0].copy(), info

    # ------------------------------------------------------------------ tightness
    def lifted_plan(self) -> tuple[Array, Array]:
        """The last solve's lifted attitudes ``Z (H, n, 4, 4)`` and ``X = A(Z) (H, n, 3, 3)``."""
        prog = self._program
        assert prog is not None
        if isinstance(prog, fast.FastProgram):
            X = prog.X.value
            return lift_of(X), X
        Z = np.array([[z.value for z in row] for row in prog.Z])
        return Z, project(Z)

    def _tightness(self) -> dict[str, Any]:
        """How far the plan's attitudes are from SO(3), and what rounding them costs."""
        Z, X = self.lifted_plan()
        Z = 0.5 * (Z + np.swapaxes(Z, -1, -2))
        sv = np.linalg.svd(X, compute_uv=False)  # (H, n, 3)
        lam, V = np.linalg.eigh(Z)
        top = np.maximum(lam[..., -1:], 1e-300)
        rank = np.sum(lam > RANK_TOL * top, axis=-1)
        gap = lam[..., -1] - lam[..., -2]
        eta = V[..., :, -1]
        Zr = eta[..., :, None] * eta[..., None, :]
        # objective of the plan with every lifted attitude rounded to its top eigenvector (a
        # rotation, Lemma 1), everything else kept; the dynamics rows are not re-solved
        prog = self._program
        assert prog is not None
        relaxed = float(prog.prob.value)
        if isinstance(prog, fast.FastProgram):
            # the objective is an explicit quadratic: evaluate it with X replaced
            x = prog.prob.x
            rounded = prog.objective(prog.with_attitudes(x, project(Zr)))
        else:
            rounded = self._rounded_cvxpy(Zr)
        rounding_gap = rounded - relaxed
        return {
            "so3_distance": float(np.max(np.abs(sv - 1.0))),
            "singular_values_min": float(sv.min()),
            "singular_values": sv.tolist(),
            "lift_rank_max": int(rank.max()),
            "lift_eigengap_min": float(gap.min()),
            "rounding_gap": rounding_gap,
        }

    def _rounded_cvxpy(self, Zr: Array) -> float:
        """The reference's objective with every Z replaced by ``Zr`` (then restored)."""
        prog = self._program
        assert isinstance(prog, _Program)
        saved = [[z.value for z in row] for row in prog.Z]
        # save_value: the solver's own Z may sit 1e-10 outside the PSD cone, which .value rejects
        for k, row in enumerate(prog.Z):
            for i, z in enumerate(row):
                z.save_value(Zr[k, i])
        saved_e = None
        if prog.e is not None:  # the terminal error follows the rounded attitudes (regression)
            saved_e = prog.e.value
            prog.e.save_value(np.asarray(prog.e_expr.value).reshape(prog.e.shape))
        rounded = float(prog.prob.objective.value)
        if prog.e is not None:
            prog.e.save_value(saved_e)
        for k, row in enumerate(prog.Z):
            for i, z in enumerate(row):
                z.save_value(saved[k][i])
        return rounded


class _TrajoptClarabel(CLARABEL):
    """cvxpy's Clarabel interface that also keeps Clarabel's own status word in
    :attr:`last_word` (cvxpy's STATUS_MAP sends several words to one, ``NumericalError`` and
    ``InsufficientProgress`` to ``solver_error``, and raises on those before returning)."""

    def __init__(self) -> None:
        super().__init__()
        self.last_word: str | None = None

    def name(self) -> str:
        return "TRAJOPT_CLARABEL"  # a custom solver must not reuse a built-in name

    def invert(self, solution: Any, inverse_data: Any) -> Any:
        self.last_word = fast.status_word(solution.status)
        return super().invert(solution, inverse_data)


def _solver_word(prog: _Program | fast.FastProgram) -> str | None:
    """Clarabel's status word of the last solve of either backend (None: none returned)."""
    if isinstance(prog, fast.FastProgram):
        return prog.prob.solver_word
    return prog.solver.last_word


def _snapshot(prog: _Program | fast.FastProgram) -> tuple:
    """The solution state of the last solve of either backend (restored by :func:`_restore`)."""
    pr = prog.prob
    if isinstance(prog, fast.FastProgram):
        return (pr.status, pr.value, pr.value_dual, pr.x, pr.solver_stats)
    return (pr.status, pr.value, pr.solver_stats, [x.value for x in pr.variables()])


def _restore(prog: _Program | fast.FastProgram, snap: tuple) -> None:
    pr = prog.prob
    if isinstance(prog, fast.FastProgram):
        pr.status, pr.value, pr.value_dual, pr.x, pr.solver_stats = snap
        return
    status, value, stats, values = snap
    for x, val in zip(pr.variables(), values, strict=True):
        x.save_value(val)  # save_value: the solver's values may sit 1e-10 outside a cone
    pr._status, pr._value, pr._solver_stats = status, value, stats  # cvxpy keeps them private


class GreedyRelaxation(ConvexMPC):
    """The paper's per-step convex law (eq. (19)), read faithfully and made well posed.

    One convex program per step over one stage and all agents (eq. (19) sums over every edge), in
    the lifted space ``Z_i >= 0, tr Z_i = 1``: maximise the alignment
    ``sum_ij <A^dagger(pbar_ij b*_ij^T), Z_i>`` minus the energy (the printed ``+`` before the
    energy terms is read as ``-``: eq. (17) is minimised), with the first-order body-frame step
    ``R(k+1) = R(k)(I + eps hat(omega))`` imposed on its tangent part (the printed
    ``Z(k+1) = Z(k) + eps A^dagger(hat(omega))`` is infeasible for every ``omega != 0``, notes
    section 3). The printed law has no position term besides the energy, so it would never move
    the agents (``v = 0`` is optimal); we add the Gauss-Newton bearing model in the positions, with
    its attitude coupling (module docstring). The result is exactly ``ConvexMPC(horizon=1)``
    with no terminal cost: the greedy law is the one-stage MPC (a test checks they give the same
    inputs). Options that the paper leaves open are kept: ``bearing_model="split"`` (alignment and
    position terms decoupled) and ``coupling="agent"`` (each agent holds its neighbours fixed);
    both converge much more slowly or not at all on ``paper_rigid()`` (see
    ``docs/formulation.md``).
    """

    name = "greedy"

    def __init__(
        self,
        bearing_model: Literal["coupled", "joint", "split"] = "coupled",
        coupling: Literal["joint", "agent"] = "joint",
        solver_options: dict[str, Any] | None = None,
        backend: Literal["fast", "cvxpy"] = "fast",
    ) -> None:
        super().__init__(
            horizon=1,
            terminal=None,
            coupling=coupling,
            bearing_model=bearing_model,
            solver_options=solver_options,
            backend=backend,
        )


__all__ = ["ConvexMPC", "GreedyRelaxation", "nominal_rollout"]
