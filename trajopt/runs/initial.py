"""Initial-condition families of the Monte Carlo runs, drawn reproducibly from a seed.

A :class:`~trajopt.runs.spec.RunSpec` with ``ic`` set starts from :func:`initial_condition` of
that family for the desired formation of its target, drawn with :func:`ic_generator`
``(ic_seed, ic, index)``: any worker rebuilds the same state from the spec alone. The families
stress a local method: attitudes turned by nearly pi from the desired ones, positions close to
one line, both, and a uniform draw.

Examples
--------
>>> from trajopt.scenario import random_rigid
>>> target = random_rigid(4, 0)
>>> P, R = initial_condition(target, "near-pi", ic_generator(0, "near-pi", 3))
>>> P.shape, R.shape
((4, 3), (4, 3, 3))
>>> bool(initial_metrics(target.with_initial_state(P, R))["initial_min_angle"] > 3.1)
True
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import InputError
from trajopt.lie import exp_so3, random_rotation, rotation_angle
from trajopt.scenario import Scenario

__all__ = [
    "COLLINEAR_JITTER",
    "COLLINEAR_LENGTH",
    "COLLINEAR_OFFSET",
    "IC_CLASSES",
    "MIN_START_DISTANCE",
    "NEAR_PI_DELTA",
    "NEAR_PI_POSITION_NOISE",
    "centred_singular_values",
    "ic_generator",
    "initial_condition",
    "initial_metrics",
    "near_collinear_positions",
    "near_pi_rotations",
    "random_axes",
    "with_initial_condition",
]

Array = NDArray[np.float64]

#: Initial-condition classes of the Monte Carlo, in table order.
IC_CLASSES = ("random", "near-pi", "near-collinear", "near-pi-collinear")
#: ``near-pi``: every body is turned by ``pi - delta`` about a random axis from its desired
#: attitude, ``delta`` uniform in this interval (rad).
NEAR_PI_DELTA = (1e-3, 5e-3)
#: ``near-pi``: standard deviation of the position offsets from the desired positions (as
#: :func:`trajopt.scenario.paper`).
NEAR_PI_POSITION_NOISE = 0.3
#: ``near-collinear``: every agent lies within this distance of one line, so the second and the
#: third singular values of the centred positions are at most ``COLLINEAR_OFFSET * sqrt(n)``.
COLLINEAR_OFFSET = 0.05
#: ``near-collinear``: length of the segment the agents are spread along, and the jitter of their
#: even spacing (fraction of the spacing).
COLLINEAR_LENGTH = 3.0
COLLINEAR_JITTER = 0.2
#: ``random`` and ``near-pi`` positions are redrawn until every pair is at least this far apart.
MIN_START_DISTANCE = 0.3


def random_axes(rng: np.random.Generator, n: int) -> Array:
    """``n`` unit vectors uniform on the sphere."""
    a = rng.standard_normal((n, 3))
    return a / np.linalg.norm(a, axis=1, keepdims=True)


def near_pi_rotations(
    desired_rotations: Array,
    rng: np.random.Generator,
    delta: tuple[float, float] = NEAR_PI_DELTA,
) -> Array:
    """Attitudes ``R_i = R*_i exp(hat((pi - d_i) a_i))``: each body turned by ``pi - d_i`` about a
    random axis ``a_i`` from its desired attitude ``R*_i``, ``d_i`` uniform in ``delta``.

    The angle of ``R*_i^T R_i`` is ``pi - d_i``; independent axes make the error impossible to
    undo by one common rotation (a trivial motion of the bearings).
    """
    lo, hi = delta
    if not 0 < lo <= hi < math.pi:
        raise InputError(f"delta must satisfy 0 < lo <= hi < pi, got {delta!r}")
    Rd = np.asarray(desired_rotations, dtype=float)
    n = Rd.shape[0]
    d = rng.uniform(lo, hi, n)
    turn = exp_so3((math.pi - d)[:, None] * random_axes(rng, n))
    return Rd @ turn


def near_collinear_positions(
    n: int,
    rng: np.random.Generator,
    center: Array | None = None,
    length: float = COLLINEAR_LENGTH,
    offset: float = COLLINEAR_OFFSET,
    jitter: float = COLLINEAR_JITTER,
) -> Array:
    """``n`` positions near a random line through ``center``: evenly spaced along a segment of
    ``length`` (spacing jittered by ``jitter`` of itself, agents in random order), each displaced
    transversally by a point uniform in a disc of radius ``offset``.

    Every agent is within ``offset`` of the line, so the second and third singular values of the
    centred positions are at most ``offset * sqrt(n)``; neighbours along the line are at least
    ``(1 - 2 jitter) length / (n - 1) - 2 offset`` apart.
    """
    if n < 2:
        raise InputError(f"n must be >= 2, got {n}")
    if not 0 <= jitter < 0.5:
        raise InputError(f"jitter must be in [0, 0.5), got {jitter}")
    c = np.zeros(3) if center is None else np.asarray(center, dtype=float)
    u = random_axes(rng, 1)[0]
    e1 = np.cross(u, np.eye(3)[int(np.argmin(np.abs(u)))])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    spacing = length / (n - 1)
    t = np.linspace(-length / 2, length / 2, n) + jitter * spacing * rng.uniform(-1, 1, n)
    t = t[rng.permutation(n)]
    r = offset * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(0, 2 * math.pi, n)
    perp = (r * np.cos(phi))[:, None] * e1 + (r * np.sin(phi))[:, None] * e2
    return c + t[:, None] * u + perp


def centred_singular_values(positions: Array) -> Array:
    """Singular values (descending) of the positions minus their centroid (collinearity test)."""
    P = np.asarray(positions, dtype=float)
    return np.linalg.svd(P - P.mean(axis=0), compute_uv=False)


def _min_distance(P: Array) -> float:
    d = np.linalg.norm(P[:, None] - P[None], axis=-1)
    d[np.diag_indices(len(P))] = np.inf
    return float(d.min())


def initial_condition(
    target: Scenario, ic_class: str, rng: np.random.Generator
) -> tuple[Array, Array]:
    """Initial ``(positions, rotations)`` of class ``ic_class`` for the desired formation of
    ``target`` (which must carry ``desired_positions``).

    * ``random``: positions uniform in the bounding cube of the desired positions (at least
      3 wide), attitudes Haar-uniform;
    * ``near-pi``: desired positions plus N(0, 0.3^2) noise, attitudes :func:`near_pi_rotations`;
    * ``near-collinear``: :func:`near_collinear_positions` about the desired centroid,
      attitudes Haar-uniform;
    * ``near-pi-collinear``: both: near-collinear positions, attitudes turned by nearly pi.

    ``random`` and ``near-pi`` positions are redrawn until every pair is at least
    :data:`MIN_START_DISTANCE` apart.
    """
    if target.desired_positions is None:
        raise InputError(f"scenario '{target.name}' has no desired_positions")
    Pd = target.desired_positions
    n = target.n
    Rd = (
        target.desired_rotations
        if target.desired_rotations is not None
        else np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    )
    if ic_class in ("near-collinear", "near-pi-collinear"):
        P = near_collinear_positions(n, rng, center=Pd.mean(axis=0))
        if ic_class == "near-collinear":
            return P, random_rotation(rng, n)
        return P, near_pi_rotations(Rd, rng)
    if ic_class not in ("random", "near-pi"):
        raise InputError(f"unknown initial-condition class '{ic_class}' (choose {IC_CLASSES})")
    lo = Pd.min(axis=0)
    width = np.maximum(Pd.max(axis=0) - lo, 3.0)
    for _ in range(1000):
        if ic_class == "random":
            P = lo + width * rng.random((n, 3))
        else:
            P = Pd + NEAR_PI_POSITION_NOISE * rng.standard_normal((n, 3))
        if _min_distance(P) >= MIN_START_DISTANCE:
            break
    else:  # pragma: no cover - needs an absurdly crowded target
        raise InputError(f"no separated initial positions found for '{target.name}'")
    R = random_rotation(rng, n) if ic_class == "random" else near_pi_rotations(Rd, rng)
    return P, R


def ic_generator(seed: int, ic_class: str, index: int) -> np.random.Generator:
    """The generator of Monte Carlo initial condition ``index`` of class ``ic_class``.

    ``SeedSequence(seed, spawn_key=(class number, index))``: independent of every plain
    ``default_rng(seed)`` stream (e.g. the one :func:`trajopt.scenario.random_rigid` draws the
    target with; ``default_rng([0, 0, 0])`` would repeat ``default_rng(0)``, trailing zero words
    are padding in numpy's SeedSequence).
    """
    if ic_class not in IC_CLASSES:
        raise InputError(f"unknown initial-condition class '{ic_class}' (choose {IC_CLASSES})")
    key = (IC_CLASSES.index(ic_class), int(index))
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=key))


def with_initial_condition(target: Scenario, ic: str, index: int, ic_seed: int) -> Scenario:
    """``target`` started from initial condition ``index`` of family ``ic`` drawn from
    ``ic_seed`` (named ``mc-IC-INDEX``; its seed field is cleared: the state is not the
    target's own draw)."""
    P, R = initial_condition(target, ic, ic_generator(ic_seed, ic, index))
    started = target.with_initial_state(P, R)
    return dataclasses.replace(started, name=f"mc-{ic}-{index:03d}", seed=None)


def initial_metrics(scenario: Scenario) -> dict[str, Any]:
    """Largest and smallest attitude angle from the desired one (when the scenario has desired
    attitudes) and the collinearity ``sigma_2 / sigma_1`` of the centred initial positions."""
    out: dict[str, Any] = {}
    if scenario.desired_rotations is not None:
        rel = np.swapaxes(scenario.desired_rotations, -1, -2) @ scenario.rotations
        ang = rotation_angle(rel)
        out["initial_max_angle"] = float(ang.max())
        out["initial_min_angle"] = float(ang.min())
    sv = centred_singular_values(scenario.positions)
    out["initial_sv2_ratio"] = float(sv[1] / sv[0]) if sv[0] > 0 else None
    return out
