"""The horizon problem (H) that both MPCs solve or relax, and its exact evaluator.

From the current state ``x_0`` over ``H`` stages (``docs/formulation.md`` section 7):

    min  sum_{k=1..H} phi(x_k) + sum_{k=0..H-1} 1/2 <W1 v_k, v_k> + 1/2 <W2 omega_k, omega_k>
         [+ 1/2 e_H^T M e_H]
    s.t. R_{k+1} = R_k exp(eps hat(omega_k)),  p_{k+1} = p_k + eps R_k v_k,
         |v_k|_inf <= v_max,  |omega_k|_inf <= omega_max,
         |p_i(k) - p_j(k)| >= r_ij(x_0)  for every guarded pair (i, j), k = 1..H.

:class:`HorizonProblem` holds what both controllers take from it: the guarded pairs
(:func:`trajopt.formation.guarded_pairs`), the separation radii of :class:`SeparationRule`, the
input bounds, the terminal weight, and :meth:`HorizonProblem.evaluate`, which rolls the exact
plant (:func:`trajopt.simulate.plant_step`) under a plan's inputs and returns the true objective
and every constraint's violation. :class:`~trajopt.controllers.ipopt.IpoptMPC` imposes the
separation rows exactly; :class:`~trajopt.controllers.convex.ConvexMPC` keeps inner
approximations of them (half-spaces along the nominal directions) with an exact penalty.

The separation rule. Bearing-only targets fix the formation's shape but not its scale, so a
radius of fixed length can contradict the target at the scale the team reaches. The radius is

    r(x) = min(r_transit, c * (d*_min / s*) * s(x)),     r_ij(x) = min(r(x), |p_i - p_j|),

with ``r_transit = transit * d0`` (``d0`` the smallest initial distance between guarded agents),
``d*_min / s*`` the desired formation's closest guarded pair over its RMS radius (a shape
quantity, free of scale), ``s(x)`` the current RMS distance from the centroid and ``c = shape``.
A configuration of the desired shape at any scale has every guarded pair at least ``d*_min s /
s*`` apart, ``1 / c`` times the radius: the rule never forbids the target. ``r_ij <= |p_i - p_j|``
now, so holding still is feasible. It does not keep a shrinking team apart in absolute terms: the
radius shrinks with ``s(x)``. A target whose closest guarded pair is below ``degenerate`` times
its RMS radius asks for a near-collision; the rule then keeps ``r_transit`` (safety first, that
target is not reached).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import InputError
from trajopt.formation import bearings, guarded_pairs, relative_directions
from trajopt.scenario import Scenario, check_horizon
from trajopt.simulate import plant_step

Array = NDArray[np.float64]

#: Default transit radius: a fraction of the smallest initial distance between guarded agents.
DEFAULT_TRANSIT = 0.3
#: Default ``c``: the radius is at most this fraction of the desired shape's closest pair at the
#: current scale, so the target keeps a margin of ``1 / c`` over it.
DEFAULT_SHAPE = 0.5
#: Targets whose closest guarded pair is below this fraction of their RMS radius are treated as
#: asking for a collision: the rule keeps the transit radius for them.
DEFAULT_DEGENERATE = 0.05


def reachable_pairs(
    P: Array, rho: Array, positions: Array, r: float, eps: float, v_max: float
) -> NDArray[np.int_]:
    """The pairs ``(q, 2)``, ``i < j``, whose separation rows can bind in a step's program:
    those closer than ``r + sqrt3 (rho_i + rho_j) + 2 eps sqrt3 v_max`` at some nominal stage
    ``0..H-1`` of ``P (H+1, n, 3)``.

    ``rho (n,)`` bounds how far agent i's planned positions stray from its nominal (its widest
    trust box, per coordinate) and ``r >= r_ij`` is the step's radius; a farther pair's
    half-space row is implied by the two trust boxes (``docs/formulation.md`` 14.3), so its row
    changes nothing. Candidates come from ``positions (n, 3)`` within the reach of ``H`` steps
    at ``v_max`` (a k-d tree: no all-pairs loop).

    Examples
    --------
    Two agents 0.8 apart, one 10 away, nominal at rest (the reach is ``0.3 + 0.2 sqrt3 + 0.2
    sqrt3 = 0.99``):

    >>> p = np.array([[0.0, 0, 0], [0.8, 0, 0], [10.0, 0, 0]])
    >>> reachable_pairs(np.stack([p] * 3), np.full(3, 0.1), p, 0.3, 0.1, 1.0).tolist()
    [[0, 1]]
    """
    from scipy.spatial import cKDTree

    sqrt3 = float(np.sqrt(3.0))
    H = P.shape[0] - 1
    step_reach = 2.0 * eps * sqrt3 * v_max
    reach = H * step_reach + 2.0 * sqrt3 * float(np.max(rho, initial=0.0)) + r
    cand = cKDTree(positions).query_pairs(reach, output_type="ndarray")
    if not len(cand):
        return np.zeros((0, 2), dtype=np.int64)
    cand = np.sort(cand, axis=1)
    i, j = cand[:, 0], cand[:, 1]
    d = np.linalg.norm(P[:H, i] - P[:H, j], axis=-1).min(axis=0)
    keep = d < r + sqrt3 * (rho[i] + rho[j]) + step_reach
    return cand[keep][np.lexsort((cand[keep][:, 1], cand[keep][:, 0]))]


def rms_radius(positions: Array) -> float:
    """RMS distance of the agents from their centroid, ``s(x)`` (0 for a single point)."""
    p = np.asarray(positions, dtype=float)
    c = p - p.mean(axis=-2, keepdims=True)
    return float(np.sqrt(np.mean(np.sum(c * c, axis=-1))))


def _fraction(name: str, value: object, upper_open: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise InputError(f"{name} must be a number in [0, 1), got {value!r}")
    v = float(value)
    if not (0.0 <= v < 1.0 if upper_open else 0.0 <= v <= 1.0):
        raise InputError(f"{name} must be a number in [0, 1), got {value!r}")
    return v


@dataclass(frozen=True)
class SeparationRule:
    """The separation radius of (H): ``r(x) = min(transit * d0, shape * (d*_min / s*) * s(x))``
    (module docstring).

    Parameters
    ----------
    transit : float in [0, 1)
        Transit radius as a fraction of the smallest initial guarded distance ``d0``; 0 removes
        the separation rows.
    shape : float in (0, 1)
        ``c``: the radius never exceeds this fraction of the desired shape's closest guarded
        pair scaled to the current formation.
    degenerate : float in [0, 1)
        Targets whose ``d*_min / s*`` is below this keep the transit radius.

    Examples
    --------
    >>> rule = SeparationRule()
    >>> rule.transit, rule.shape
    (0.3, 0.5)
    """

    transit: float = DEFAULT_TRANSIT
    shape: float = DEFAULT_SHAPE
    degenerate: float = DEFAULT_DEGENERATE

    def __post_init__(self) -> None:
        _fraction("transit", self.transit)
        if not 0 < _fraction("shape", self.shape) < 1:
            raise InputError(f"shape must be a number in (0, 1), got {self.shape!r}")
        _fraction("degenerate", self.degenerate)


@dataclass(frozen=True)
class Evaluation:
    """A plan judged on (H) by exact rollout (:meth:`HorizonProblem.evaluate`).

    ``objective = bearing + energy + terminal``; ``bearing`` the sum of ``phi(x_k)``, ``k =
    1..H``; ``positions (H+1, n, 3)`` and ``rotations (H+1, n, 3, 3)`` the rolled-out states;
    ``violations``: the largest violation of the speed box (``v_box``), the angular-rate box
    (``omega_box``) and the separation rows (``separation``, a length); ``separation_ratio`` the
    smallest ``|p_i - p_j| / r_ij`` over stages and pairs (``inf`` without rows).
    """

    objective: float
    bearing: float
    energy: float
    terminal: float
    positions: Array
    rotations: Array
    violations: dict[str, float] = field(default_factory=dict)
    separation_ratio: float = float("inf")

    def feasible(self, tol: float = 1e-9) -> bool:
        """Every violation at most ``tol``."""
        return all(v <= tol for v in self.violations.values())


class HorizonProblem:
    """(H) for one scenario: pairs, separation radii, bounds, terminal weight, exact evaluator.

    Parameters
    ----------
    scenario : Scenario
        Its initial positions fix ``d0``; its desired configuration (or a realisation of its
        bearings) fixes the target shape ``d*_min / s*``.
    horizon : int
    terminal : {None, "lqr"}
        With ``"lqr"``, the terminal weight ``M`` is the LQR cost-to-go after stage H
        (:func:`trajopt.controllers.lqr.terminal_cost_matrix`) at a given terminal state.
    rule : SeparationRule

    Examples
    --------
    Holding still for two stages costs twice the current bearing error and is feasible:

    >>> from trajopt import scenario as S
    >>> from trajopt.formation import bearing_error
    >>> sc = S.paper_rigid(0)
    >>> hp = HorizonProblem(sc, horizon=2)
    >>> len(hp.pairs), hp.shape_capped
    (21, True)
    >>> zero = np.zeros((2, sc.n, 3))
    >>> ev = hp.evaluate(sc.positions, sc.rotations, zero, zero)
    >>> phi = bearing_error(sc.positions, sc.rotations, sc.edges, sc.desired_bearings)
    >>> ev.feasible(), bool(np.isclose(ev.bearing, 2 * phi))
    (True, True)
    """

    def __init__(
        self,
        scenario: Scenario,
        horizon: int,
        terminal: str | None = None,
        rule: SeparationRule | None = None,
    ) -> None:
        if terminal not in (None, "lqr"):
            raise InputError(f"terminal must be None or 'lqr', got {terminal!r}")
        self.scenario = scenario
        self.horizon = check_horizon(horizon)
        self.terminal = terminal
        self.rule = rule if rule is not None else SeparationRule()
        self.pairs = guarded_pairs(scenario.n, scenario.edges)
        self.d0 = 0.0
        if len(self.pairs):
            self.d0 = float(relative_directions(scenario.positions, self.pairs)[1].min())
        self.r_transit = self.rule.transit * self.d0
        #: ``d*_min / s*`` of the target shape (None: no target configuration known)
        self.shape_ratio = target_shape_ratio(scenario, self.pairs)
        self.shape_capped = bool(
            self.shape_ratio is not None and self.shape_ratio >= self.rule.degenerate
        )

    @property
    def separated(self) -> bool:
        """True when (H) has separation rows (guarded pairs and a positive transit radius)."""
        return bool(len(self.pairs)) and self.rule.transit > 0

    def radius(self, positions: Array) -> float:
        """``r(x)`` at positions ``(n, 3)`` (module docstring)."""
        r = self.r_transit
        if self.shape_capped and self.shape_ratio is not None:
            r = min(r, self.rule.shape * self.shape_ratio * rms_radius(positions))
        return float(r)

    def radii(self, positions: Array, pairs: Array | None = None) -> Array:
        """``r_ij = min(r(x), |p_i - p_j|)`` per guarded pair (or per pair of ``pairs (q, 2)``)
        at positions ``(n, 3)``: the radii of every stage of the plan made at ``x``."""
        pairs = self.pairs if pairs is None else np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        if not len(pairs):
            return np.zeros(0)
        _, d = relative_directions(positions, pairs)
        return np.minimum(self.radius(positions), d) if self.separated else np.zeros(len(d))

    def terminal_weight(self, positions: Array, rotations: Array) -> Array | None:
        """``M`` of the terminal cost at a terminal state (None without one), symmetrised."""
        if self.terminal != "lqr":
            return None
        from trajopt.controllers.lqr import terminal_cost_matrix

        M = np.asarray(terminal_cost_matrix(self.scenario, positions, rotations), dtype=float)
        return 0.5 * (M + M.T)

    def evaluate(
        self,
        positions: Array,
        rotations: Array,
        v: Array,
        omega: Array,
        M: Array | None = None,
    ) -> Evaluation:
        """Judge inputs ``v, omega (H, n, 3)`` from the state ``(positions, rotations)`` on (H).

        The plant is rolled out exactly; the separation radii are those of the current state
        (:meth:`radii`). ``M``: the terminal weight (``terminal="lqr"``; default: at the plan's
        own terminal state).
        """
        s = self.scenario
        H = self.horizon
        v = np.asarray(v, dtype=float).reshape(H, s.n, 3)
        omega = np.asarray(omega, dtype=float).reshape(H, s.n, 3)
        P = np.empty((H + 1, s.n, 3))
        R = np.empty((H + 1, s.n, 3, 3))
        P[0], R[0] = positions, rotations
        for k in range(H):
            P[k + 1], R[k + 1] = plant_step(P[k], R[k], v[k], omega[k], s.step)
        b = bearings(P[1:], R[1:], s.edges)  # (H, m, 3)
        res = s.desired_bearings - b
        bearing = 0.5 * float(np.sum(res * res))
        energy = 0.5 * float(
            np.einsum("kna,ab,knb->", v, s.W1, v) + np.einsum("kna,ab,knb->", omega, s.W2, omega)
        )
        terminal = 0.0
        if self.terminal == "lqr":
            if M is None:
                M = self.terminal_weight(P[-1], R[-1])
            e = (b[-1] - s.desired_bearings).reshape(-1)
            terminal = 0.5 * float(e @ np.asarray(M) @ e)
        viol: dict[str, float] = {
            "v_box": float(np.maximum(np.abs(v) - s.v_max, 0.0).max(initial=0.0)),
            "omega_box": float(np.maximum(np.abs(omega) - s.omega_max, 0.0).max(initial=0.0)),
        }
        ratio = float("inf")
        if self.separated:
            r = self.radii(P[0])
            _, d = relative_directions(P[1:], self.pairs)  # (H, q)
            viol["separation"] = float(np.maximum(r - d, 0.0).max(initial=0.0))
            pos = r > 0
            if np.any(pos):
                ratio = float((d[:, pos] / r[pos]).min())
        return Evaluation(
            objective=bearing + energy + terminal,
            bearing=bearing,
            energy=energy,
            terminal=terminal,
            positions=P,
            rotations=R,
            violations=viol,
            separation_ratio=ratio,
        )


def target_shape_ratio(scenario: Scenario, pairs: NDArray[np.int_] | None = None) -> float | None:
    """``d*_min / s*``: the desired formation's closest guarded pair over its RMS radius, from
    its desired configuration or else a realisation of its bearings (None when neither is known
    or there are no guarded pairs)."""
    if pairs is None:
        pairs = guarded_pairs(scenario.n, scenario.edges)
    if not len(pairs):
        return None
    target = scenario.target_configuration()
    if target is not None:
        p = target[0]
    else:
        real = scenario.realisation()
        if real is None or not real.realised:
            return None
        p = real.positions
    s = rms_radius(p)
    if not s > 0:
        return None
    return float(relative_directions(p, pairs)[1].min()) / s


def describe(problem: HorizonProblem) -> dict[str, Any]:
    """The rule's numbers for a report or a log line."""
    return {
        "pairs": int(len(problem.pairs)),
        "d0": problem.d0,
        "r_transit": problem.r_transit,
        "shape_ratio": problem.shape_ratio,
        "shape_capped": problem.shape_capped,
        "transit": problem.rule.transit,
        "shape": problem.rule.shape,
    }


__all__ = [
    "DEFAULT_DEGENERATE",
    "DEFAULT_SHAPE",
    "DEFAULT_TRANSIT",
    "Evaluation",
    "HorizonProblem",
    "SeparationRule",
    "describe",
    "reachable_pairs",
    "rms_radius",
    "target_shape_ratio",
]
