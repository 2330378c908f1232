"""The convex model of the horizon problem that :class:`ConvexMPC` solves at every step.

Everything here is backend-independent numerics (``docs/formulation.md``, section 10): the
program's structure (:class:`ProgramSpec`), one step's numerical data (:class:`StepData`) about the
nominal trajectory (:func:`nominal_rollout`), the convex bearing model (:func:`bearing_model_data`),
the plan a backend returns (:class:`Plan`) and the tightness measures of its lifted attitudes
(:func:`tightness`). A backend (:mod:`.backend`) turns a spec and step data into a program and
solves it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import InputError
from trajopt.formation import relative_directions
from trajopt.lie import hat, vee
from trajopt.lift import lift_of, project
from trajopt.simulate import plant_step

Array = np.ndarray

#: Relative eigenvalue threshold for the numerical rank of a lifted attitude Z (an interior-point
#: solution keeps eigenvalues of order sqrt(tolerance) ~ 1e-5 on a rank-one face).
RANK_TOL = 1e-4
#: Price of a violated separation per unit of violation relative to the radius (exact penalty):
#: high enough that the slack stays zero whenever the rows can be met, low enough that the
#: interior-point solver does not need retries.
SEPARATION_PENALTY = 30.0
#: Largest per-step rotation angle (rad) of the trust region when omega is unbounded.
TRUST_ANGLE_CAP = np.pi / 2

BEARING_MODELS = ("coupled", "joint", "split")
COUPLINGS = ("joint", "agent")
ATTITUDE_MODELS = ("first_order", "second_order")


@dataclass(frozen=True, eq=False)
class ProgramSpec:
    """The structure of ConvexMPC's program: everything a backend builds once.

    Two specs with equal :meth:`key` give the same program up to the numbers of a step
    (:class:`StepData`). ``pairs (q, 2)`` are the guarded pairs, ``cos_floor`` the right-hand side
    of the per-step rotation trust region (:func:`cos_floor`).
    """

    n: int
    edges: NDArray[np.int_]
    pairs: NDArray[np.int_]
    horizon: int
    eps: float
    W1: Array
    W2: Array
    v_max: float
    omega_max: float
    cos_floor: float
    bearing_model: str = "coupled"
    coupling: str = "joint"
    terminal: str | None = None
    fix_positions: bool = False
    separation_penalty: float = SEPARATION_PENALTY
    alignment_margin: float = 1.0
    tight_margins: bool = False
    attitude_model: str = "first_order"

    @property
    def m(self) -> int:
        """Number of edges."""
        return len(self.edges)

    def key(self) -> tuple:
        """A hashable summary: equal keys, same program structure and constants."""
        return (
            self.n,
            np.asarray(self.edges).tobytes(),
            np.asarray(self.pairs).tobytes(),
            self.horizon,
            self.eps,
            np.asarray(self.W1).tobytes(),
            np.asarray(self.W2).tobytes(),
            self.v_max,
            self.omega_max,
            self.cos_floor,
            self.bearing_model,
            self.coupling,
            self.terminal,
            self.fix_positions,
            self.separation_penalty,
            self.alignment_margin,
            self.tight_margins,
            self.attitude_model,
        )


@dataclass(frozen=True)
class StepData:
    """Numerical data of one MPC step (the values of the reference's cvxpy parameters).

    Shapes: ``p0 (n, 3)``; ``pbar (H, n, 3)`` nominal positions of stages 1..H; ``R (H+1, n, 3,
    3)`` nominal attitudes of stages 0..H; ``c (H, n, 3)``, ``t (H, n)``, ``sym (H, n, 3, 3)``
    vee, trace and symmetric part of ``Rbar_k^T Rbar_{k+1}``; ``vbar (H, n, 3)``; ``d (H, n, 3)``
    ``= eps Rbar_k vbar_k``;
    ``lin (H, n, 9)``, ``J (H, m, 3, 3)``, ``K (H, m, 3, 9)``, ``r (H, m, 3)`` the bearing model
    of stages 1..H (:func:`bearing_model_data`, neighbours folded in for ``coupling="agent"``);
    ``gq (H, q, 3)`` separation directions, ``dsafe (q,)`` the separation radii of the guarded
    pairs (:meth:`trajopt.controllers.horizon.HorizonProblem.radii`); ``LM (3m, 3m)``
    factor of the terminal cost (``None`` without one); ``rho (H,)`` the position trust radius of
    each stage.
    """

    p0: Array
    pbar: Array
    rho: Array
    R: Array
    c: Array
    t: Array
    vbar: Array
    d: Array
    lin: Array
    J: Array
    K: Array
    r: Array
    gq: Array | None
    dsafe: Array
    LM: Array | None
    sym: Array | None = None


@dataclass(frozen=True)
class Plan:
    """A point of the program: inputs ``v, omega (H, n, 3)``, positions ``p (H, n, 3)`` and
    lifted attitudes ``X (H, n, 3, 3)`` of stages 1..H, and the separation slacks
    ``sigma (H q,)`` (``None``: the least slack the positions need, :func:`separation_slack`)."""

    v: Array
    omega: Array
    p: Array
    X: Array
    sigma: Array | None = None

    def with_attitudes(self, X: Array) -> Plan:
        """The same point with the lifted attitudes replaced by ``X``."""
        return replace(self, X=np.asarray(X, dtype=float))


def nominal_rollout(
    positions: Array, rotations: Array, v: Array, omega: Array, eps: float
) -> tuple[Array, Array]:
    """Roll the exact plant from the current state under planned inputs ``(H, n, 3)``.

    Returns positions ``(H+1, n, 3)`` and rotations ``(H+1, n, 3, 3)``, stage 0 the current state.
    """
    H = v.shape[0]
    P = np.empty((H + 1,) + positions.shape)
    R = np.empty((H + 1,) + rotations.shape)
    P[0], R[0] = positions, rotations
    for k in range(H):
        P[k + 1], R[k + 1] = plant_step(P[k], R[k], v[k], omega[k], eps)
    return P, R


def cos_floor(step: float, omega_max: float) -> float:
    """Right-hand side ``1 + 2 cos(theta_max)`` of the per-step trust region on
    ``tr(X_k^T X_{k+1})``: ``theta_max = eps sqrt(3) omega_max``, the largest angle one bounded
    step turns, capped at :data:`TRUST_ANGLE_CAP`."""
    theta_max = min(step * np.sqrt(3.0) * omega_max, TRUST_ANGLE_CAP)
    return 1.0 + 2.0 * float(np.cos(theta_max))


def separation_price(penalty: float, d_safe: Array) -> Array:
    """Price per unit length of each pair's separation slack: ``penalty`` per unit of violation
    relative to its radius ``d_safe`` (so the exact penalty stays exact at every formation
    scale); ``penalty`` itself where the radius is 0 (the row then only keeps the pair from
    swapping sides)."""
    r = np.asarray(d_safe, dtype=float)
    return np.where(r > 0, float(penalty) / np.where(r > 0, r, 1.0), float(penalty))


def separation_slack(data: StepData, pairs: NDArray[np.int_], p: Array) -> Array:
    """The least slacks ``sigma (H q,)`` with which positions ``p (H, n, 3)`` meet the separation
    rows ``gq^T (p_i - p_j) >= dsafe - sigma``."""
    if data.gq is None or not len(pairs):
        return np.zeros(0)
    gap = np.einsum("kqa,kqa->kq", data.gq, p[:, pairs[:, 0]] - p[:, pairs[:, 1]])
    return np.maximum(data.dsafe - gap, 0.0).reshape(-1)


def vee_of_rt(R: Array) -> Array:
    """``V (..., 3, 9)`` with ``vee(R^T X) = V @ vec(X)`` (row-major vec, skew part only).

    ``(R^T X)_ab = sum_c R_ca X_cb``; vee of the skew part of M is
    ``1/2 (M_21 - M_12, M_02 - M_20, M_10 - M_01)``.
    """
    S = np.zeros((3, 3, 3))  # S[row, a, b]: coefficient of M_ab in vee(M)[row]
    for row, (a, b) in enumerate(((2, 1), (0, 2), (1, 0))):
        S[row, a, b] += 0.5
        S[row, b, a] -= 0.5
    V = np.einsum("rab,...ca->...rcb", S, R)
    return V.reshape(R.shape[:-2] + (3, 9))


def sym_of_rt(R: Array) -> Array:
    """``T (..., 3, 3, 9)`` with ``sym(R^T X) = T @ vec(X)`` (row-major vec, symmetric part).

    ``d(R^T X)_ab / dX_cd = R_ca delta_bd``, symmetrised in ``(a, b)``.
    """
    eye = np.eye(3)
    T = np.einsum("...ca,bd->...abcd", R, eye)
    T = 0.5 * (T + np.swapaxes(T, -4, -3))
    return T.reshape(R.shape[:-2] + (3, 3, 9))


def expmap_weight(S: Array, eps: float, constant: bool = True) -> Array:
    """``W (..., 3, 3)`` of the second-order exp map from the symmetric part ``S (..., 3, 3)`` of
    ``R_k^T R_{k+1}``.

    The second-order step ``R_k^T R_{k+1} = I + eps hat(w) + eps^2/2 hat(w)^2``, with
    ``hat(w)^2 = w w^T - |w|^2 I``, has symmetric part ``I + eps^2/2 (W - tr(W) I)`` at
    ``W = w w^T``. Solved for ``W`` (``N = W - tr(W) I`` has ``tr N = -2 tr W``):
    ``W = N - tr(N)/2 I`` with ``N = 2 (S - I) / eps^2``. With ``constant=False`` the map's linear
    part (``S`` not shifted by ``I``), for the coefficients of an affine ``S``.
    """
    S = np.asarray(S, dtype=float)
    N = S - np.eye(3) if constant else S
    tr = np.trace(N, axis1=-2, axis2=-1)
    return (2.0 / eps**2) * (N - 0.5 * tr[..., None, None] * np.eye(3))


def expmap_rows(R: Array, X: Array, eps: float) -> Array:
    """``W (H, n, 3, 3)`` of a plan's lifted attitudes ``X (H, n, 3, 3)`` about the nominal
    ``R (H+1, n, 3, 3)``: :func:`expmap_weight` of the symmetric part of the linearised
    ``X_k^T X_{k+1}`` (``R_0^T X_1`` at the first stage, exact), the rows' own map."""
    Rt = np.swapaxes(R, -1, -2)
    M = Rt[:-1] @ X
    M[1:] += np.swapaxes(X[:-1], -1, -2) @ R[2:] - Rt[1:-1] @ R[2:]
    return expmap_weight(0.5 * (M + np.swapaxes(M, -1, -2)), eps)


def expmap_gap(R: Array, X: Array, omega: Array, eps: float) -> float:
    """The relaxation gap of the second-order rows: ``max eps^2 tr(W - omega omega^T)`` over
    stages and agents, by how much a plan's ``tr(X_k^T X_{k+1})`` (``3 - eps^2 tr W``) falls
    short of its second-order value ``3 - eps^2 |omega|^2`` (0 when ``W = omega omega^T``)."""
    W = expmap_rows(R, X, eps)
    g = np.trace(W, axis1=-2, axis2=-1) - np.sum(np.asarray(omega) ** 2, axis=-1)
    return float(eps**2 * g.max())


def bearing_model_data(
    model: str,
    P: Array,
    R: Array,
    edges: NDArray[np.int_],
    desired: Array,
    n: int,
    margin: float | Array = 1.0,
) -> tuple[Array, Array, Array, Array]:
    """Data of the convex bearing model per stage (``docs/formulation.md``, section 10.2).

    The model is ``sum_i <lin_i, vec(X_i)> + 1/2 sum_e |r_e - J_e (p_i - p_j) - K_e vec(X_i)|^2``
    about nominal positions ``P (H, n, 3)`` and attitudes ``R (H, n, 3, 3)``, with
    ``gbar, dbar`` the nominal directions and lengths, ``bbar = Rbar_i^T gbar``,
    ``rbar = b* - bbar`` and ``J = Rbar_i^T P(gbar) / dbar`` (so ``J (pbar_i - pbar_j) = 0``):

    * ``"coupled"`` (default): the alignment ``-<gbar (rbar + margin bbar)^T, X_i>``, linear in
      X (at ``margin = 1`` the paper's ``-<gbar b*^T, X_i>``, eq. (11)), plus the Gauss-Newton
      model of the residual in tangent coordinates, ``1/2 |rbar - J dp - hat(bbar) dtheta|^2``
      with ``dtheta = vee(Rbar_i^T X_i)``, minus its linear term in ``dtheta`` (the alignment
      already carries that gradient). ``margin`` does not change the gradient at the nominal
      (``<gbar bbar^T, Rbar hat(w)> = 0``); it scales the curvature that the LMI lends the
      alignment, which the Gauss-Newton term already counts: at ``margin = 0`` the model's
      curvature along SO(3) is the bearing cost's own, and ``margin > 0`` keeps a linear push to
      the boundary of conv(SO(3)) so that the lift stays tight (``docs/formulation.md`` 10.7).
      ``margin`` is one number or one per stage and agent ``(H, n)`` (:func:`tight_margins`);
    * ``"joint"``: Gauss-Newton in X itself, ``1/2 |b* - X_i^T gbar - J dp|^2``;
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
    target = desired[None]
    if model == "coupled":  # margin per stage and measuring agent (H, n), or one number
        mu = np.broadcast_to(np.asarray(margin, dtype=float), (H, n))[:, edges[:, 0]]
        target = desired[None] - (1.0 - mu)[..., None] * bbar
    np.add.at(C, (slice(None), edges[:, 0]), g[..., :, None] * target[..., None, :])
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
        K = np.einsum("keab,kebc->keac", hat(bbar), vee_of_rt(Ri))
        corr = np.einsum("keca,kec->kea", K, r)  # K^T rbar: the duplicated gradient
        np.add.at(lin, (slice(None), edges[:, 0]), corr)
    elif model != "split":
        raise InputError(f"unknown bearing model {model!r}")
    return lin, J, K, r


def tight_margins(
    P: Array, R: Array, edges: NDArray[np.int_], desired: Array, n: int, floor: float
) -> Array:
    """Alignment margins ``mu (H, n)`` that keep the lift tight: the smallest ``mu`` in
    ``[floor, 1]`` per stage and agent for which the nominal attitude maximises the alignment's
    linear term over conv(SO(3)) with the margin the target has at ``mu = floor``.

    In the nominal body frame the linear term is ``<Rbar (Rr + mu B), X>``, ``Rr = sum_e bbar
    rbar^T``, ``B = sum_e bbar bbar^T`` over the agent's edges. ``Q = I`` maximises ``tr(S Q)``
    over SO(3), for ``S`` symmetric, iff the two smallest eigenvalues of ``S`` sum to at least 0;
    with ``S(mu) = sym(Rr) + mu B`` that sum grows with ``mu`` (``B >= 0``). At the target ``Rr =
    0`` and ``mu = floor`` leaves ``floor (l1 + l2)(B)``; elsewhere ``mu`` is raised until ``S(mu)``
    keeps that much (bisection), up to 1 (the paper's alignment, Lemma 1 at a stationary point).
    ``P (H, n, 3)``, ``R (H, n, 3, 3)``: nominal positions and attitudes of the stages.
    """
    H = P.shape[0]
    if floor >= 1.0:
        return np.ones((H, n))
    # below, "need" is what the target keeps at mu = floor; where even mu = 1 keeps less (a
    # stationary point off the target, or fewer than three independent bearings) mu = 1
    g, _ = relative_directions(P, edges)
    Ri = R[:, edges[:, 0]]
    bbar = np.einsum("keba,keb->kea", Ri, g)
    Rr = np.zeros((H, n, 3, 3))
    B = np.zeros((H, n, 3, 3))
    np.add.at(Rr, (slice(None), edges[:, 0]), bbar[..., :, None] * (desired - bbar)[..., None, :])
    np.add.at(B, (slice(None), edges[:, 0]), bbar[..., :, None] * bbar[..., None, :])
    S0 = 0.5 * (Rr + np.swapaxes(Rr, -1, -2))
    lam_b = np.linalg.eigvalsh(B)
    need = floor * (lam_b[..., 0] + lam_b[..., 1])

    def slack(mu: Array) -> Array:
        lam = np.linalg.eigvalsh(S0 + mu[..., None, None] * B)
        return lam[..., 0] + lam[..., 1] - need

    lo = np.full((H, n), float(floor))
    hi = np.ones((H, n))
    need = np.minimum(need, need + slack(hi))  # never more than mu = 1 reaches
    done = slack(lo) >= 0
    hi[done] = lo[done]
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        ok = slack(mid) >= 0
        hi = np.where(ok, mid, hi)
        lo = np.where(ok, lo, mid)
    return hi


def step_data(
    spec: ProgramSpec,
    desired: Array,
    positions: Array,
    P: Array,
    R: Array,
    vbar: Array,
    rho: Array | float,
    dsafe: Array,
    terminal_matrix: Callable[[Array, Array], Array | None] | None = None,
) -> StepData:
    """One step's :class:`StepData` about the nominal ``P (H+1, n, 3)``, ``R (H+1, n, 3, 3)``
    rolled out under ``vbar (H, n, 3)`` from the current ``positions``; ``dsafe (q,)`` the
    separation radii.

    ``terminal_matrix(P_H, R_H)`` gives the terminal weight ``M`` (``terminal="lqr"``).
    """
    eps = spec.eps
    Rk, Rk1 = R[:-1], R[1:]  # stage k and k + 1
    rel = np.swapaxes(Rk, -1, -2) @ Rk1
    margin: float | Array = spec.alignment_margin
    if spec.bearing_model == "coupled" and spec.tight_margins:
        margin = tight_margins(P[1:], R[1:], spec.edges, desired, spec.n, spec.alignment_margin)
    lin, J, K, r = bearing_model_data(
        spec.bearing_model, P[1:], R[1:], spec.edges, desired, spec.n, margin
    )
    if spec.coupling == "agent":  # fold the held neighbour into the residual
        r = r + np.einsum("keab,keb->kea", J, P[1:][:, spec.edges[:, 1]])
    pairs = spec.pairs
    # stage k + 1 is separated along the nominal direction of stage k: at the first stage that
    # is the current direction, so holding still (v = 0) meets the constraint
    gq = relative_directions(P[:-1], pairs)[0] if len(pairs) else None
    LM = None
    if spec.terminal == "lqr":
        if terminal_matrix is None:
            raise InputError("terminal='lqr' needs the terminal cost matrix")
        M = terminal_matrix(P[-1], R[-1])
        if M is None:
            raise InputError("terminal='lqr' needs the terminal cost matrix")
        lam, V = np.linalg.eigh(0.5 * (M + M.T))
        LM = V * np.sqrt(np.clip(lam, 0.0, None))
    return StepData(
        p0=np.asarray(positions, dtype=float),
        pbar=P[1:],
        rho=np.broadcast_to(np.asarray(rho, dtype=float), (spec.horizon,)).copy(),
        R=R,
        c=vee(rel),
        t=np.trace(rel, axis1=-2, axis2=-1),
        sym=0.5 * (rel + np.swapaxes(rel, -1, -2)),
        vbar=vbar,
        d=eps * np.einsum("knab,knb->kna", Rk, vbar),
        lin=lin,
        J=J,
        K=K,
        r=r,
        gq=gq,
        dsafe=np.broadcast_to(np.asarray(dsafe, dtype=float), (len(pairs),)).copy(),
        LM=LM,
    )


def tightness(plan: Plan, objective: Callable[[Plan], float], value: float) -> dict[str, Any]:
    """How far a plan's lifted attitudes are from SO(3), and what rounding them costs.

    ``so3_distance = max |sigma(X) - 1|``; ``lift_rank_max`` the largest numerical rank of
    ``Z = L(X)`` (:data:`RANK_TOL`); ``lift_eigengap_min``; ``rounding_gap`` the objective with
    every ``Z`` replaced by its top eigenvector's ``eta eta^T`` (a rotation, Lemma 1), everything
    else kept (the dynamics rows are not re-solved), minus the plan's objective ``value``.
    """
    X = plan.X
    Z = lift_of(X)
    Z = 0.5 * (Z + np.swapaxes(Z, -1, -2))
    sv = np.linalg.svd(X, compute_uv=False)  # (H, n, 3)
    lam, V = np.linalg.eigh(Z)
    top = np.maximum(lam[..., -1:], 1e-300)
    rank = np.sum(lam > RANK_TOL * top, axis=-1)
    gap = lam[..., -1] - lam[..., -2]
    eta = V[..., :, -1]
    Zr = eta[..., :, None] * eta[..., None, :]
    rounded = objective(plan.with_attitudes(project(Zr)))
    return {
        "so3_distance": float(np.max(np.abs(sv - 1.0))),
        "singular_values_min": float(sv.min()),
        "singular_values": sv.tolist(),
        "lift_rank_max": int(rank.max()),
        "lift_eigengap_min": float(gap.min()),
        "rounding_gap": rounded - value,
    }


__all__ = [
    "ATTITUDE_MODELS",
    "BEARING_MODELS",
    "COUPLINGS",
    "RANK_TOL",
    "SEPARATION_PENALTY",
    "TRUST_ANGLE_CAP",
    "Plan",
    "ProgramSpec",
    "StepData",
    "bearing_model_data",
    "cos_floor",
    "expmap_gap",
    "expmap_rows",
    "expmap_weight",
    "nominal_rollout",
    "separation_price",
    "separation_slack",
    "step_data",
    "sym_of_rt",
    "tight_margins",
    "tightness",
    "vee_of_rt",
]
