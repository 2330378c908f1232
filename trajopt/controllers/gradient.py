"""Bearing-error gradient baseline on SE(3) (after Zhao and Zelazo, IEEE TAC 2016, extended to
body-frame bearings; derived in ``docs/formulation.md``, section "BearingGradient").

With ``phi = 1/2 sum |b*_ij - b_ij|^2`` and ``b_ij = R_i^T g_ij``:

* attitude: for ``R_i <- R_i exp(hat(theta))``, ``d b_ij / d theta = hat(b_ij)``, so the
  body-frame gradient of phi is ``sum_j b_ij x b*_ij`` and descent gives
  ``omega_i = k_omega sum_j b*_ij x b_ij`` (agent i's own measurements only);
* position (``mode="gradient"``, default): ``-grad_{p_i} phi`` in the body frame,
  ``v_i = k_v R_i^T (sum_{(i,j)} R_i P(b_ij) b*_ij / d_ij - sum_{(k,i)} R_k P(b_ki) b*_ki / d_ki)``
  with ``P(b) = I - b b^T`` and ``d`` the edge length. This is exact gradient descent on phi over
  SE(3)^n; it needs distances and the neighbours' measurements;
* position (``mode="bearing-only"``): the Zhao-Zelazo law with body-frame bearings,
  ``v_i = k_v sum_j P(b_ij) b*_ij``: own bearings only, no distances. With attitudes also moving it
  is not a gradient flow, and on ``paper_rigid()`` it does not converge (``docs/formulation.md``
  section 8); kept for comparison.

Inputs are scaled down (keeping their direction) to meet the box bounds of the scenario.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, Literal

import numpy as np

from trajopt.errors import InputError
from trajopt.formation import bearings, relative_directions
from trajopt.scenario import Scenario
from trajopt.simulate import State

Array = np.ndarray


def scale_to_box(u: Array, bound: float) -> Array:
    """Scale each row of ``u`` by ``min(1, bound / |u|_inf)``: inside the box, same direction."""
    if not np.isfinite(bound):
        return u
    peak = np.max(np.abs(u), axis=-1, keepdims=True)
    return u * np.minimum(1.0, bound / np.maximum(peak, 1e-300))


def bearing_gradient(
    positions: Array, rotations: Array, edges: Array, desired: Array
) -> tuple[Array, Array]:
    """Body-frame gradient of phi (eq. (7)): ``(d phi/d p_i expressed in body i, d phi/d theta_i)``.

    Returns arrays of shape ``(n, 3)``: the first is ``R_i^T grad_{p_i} phi``, the second the
    gradient with respect to the body-frame rotation perturbation ``theta_i``.
    """
    n = positions.shape[0]
    b = bearings(positions, rotations, edges)
    _, dist = relative_directions(positions, edges)
    i, j = edges[:, 0], edges[:, 1]
    Pb = desired - np.einsum("mi,mi->m", b, desired)[:, None] * b  # P(b) b*
    world = np.einsum("mab,mb->ma", rotations[i], Pb) / dist[:, None]
    force = np.zeros((n, 3))  # -grad_p phi, world frame
    np.add.at(force, i, world)
    np.add.at(force, j, -world)
    g_theta = np.zeros((n, 3))
    np.add.at(g_theta, i, np.cross(b, desired))
    return -np.einsum("nba,nb->na", rotations, force), g_theta


class BearingGradient:
    """Gradient descent on the bearing error over SE(3)^n, within the input bounds.

    Parameters
    ----------
    k_v, k_omega : float
        Position and attitude gains.
    mode : {"gradient", "bearing-only"}
        Exact gradient (default) or the Zhao-Zelazo bearing-only position law (see module doc).
    """

    name = "gradient"

    def __init__(
        self,
        k_v: float = 2.0,
        k_omega: float = 2.0,
        mode: Literal["gradient", "bearing-only"] = "gradient",
    ) -> None:
        for key, val in (("k_v", k_v), ("k_omega", k_omega)):
            ok = isinstance(val, numbers.Real) and not isinstance(val, bool)
            if not (ok and math.isfinite(val) and val > 0):
                raise InputError(
                    f"BearingGradient: {key} must be a finite positive number, got {val!r}"
                )
        if mode not in ("gradient", "bearing-only"):
            raise InputError(f"mode must be 'gradient' or 'bearing-only', got {mode!r}")
        self.k_v = float(k_v)
        self.k_omega = float(k_omega)
        self.mode = mode
        self.scenario: Scenario | None = None

    def reset(self, scenario: Scenario) -> None:
        self.scenario = scenario

    def step(self, state: State) -> tuple[Array, Array, dict[str, Any]]:
        s = self.scenario
        if s is None:
            raise RuntimeError("BearingGradient.step called before reset")
        g_v, g_w = bearing_gradient(state.positions, state.rotations, s.edges, s.desired_bearings)
        if self.mode == "bearing-only":
            b = bearings(state.positions, state.rotations, s.edges)
            bs = s.desired_bearings
            g_v = np.zeros((s.n, 3))
            np.add.at(g_v, s.edges[:, 0], -(bs - np.einsum("mi,mi->m", b, bs)[:, None] * b))
        v = scale_to_box(-self.k_v * g_v, s.v_max)
        w = scale_to_box(-self.k_omega * g_w, s.omega_max)
        return v, w, {"status": "optimal"}
