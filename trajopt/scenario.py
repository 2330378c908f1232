"""Scenarios: who measures whom, the desired bearings, the initial state and the tuning.

A :class:`Scenario` is validated on construction (so ``dataclasses.replace`` re-validates) and
round-trips through TOML (:func:`load`, :meth:`Scenario.save`). Built-ins reproduce the paper's
simulation (Section V) with every choice the paper leaves out written down here and in
``docs/formulation.md``.

Agent indices are 0-based in the API and in error messages; figures label agents 1..n as the
paper does.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import tomllib
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import InputError
from trajopt.formation import as_edges, bearings, relative_directions, rigidity_report
from trajopt.lie import random_rotation
from trajopt.realisation import REALISE_MAX_AGENTS, Realisation, realise_bearings

Array = NDArray[np.float64]

#: Tolerance on ``|R^T R - I|_F`` and ``|det R - 1|`` for a matrix to count as a rotation.
SO3_TOL = 1e-6
#: Tolerance on ``| |b| - 1 |`` for a desired bearing.
UNIT_TOL = 1e-6
#: Default input weights ``W1 = W2 = DEFAULT_WEIGHT * I`` (eq. (17)); the paper gives none. With
#: ``eps = 0.1`` a weight of 1 makes a one-step law move by ``eps * gradient`` only (thousands of
#: steps to converge); 0.01 balances one step's progress against its energy.
DEFAULT_WEIGHT = 0.01


class ScenarioError(InputError):
    """Invalid scenario data; the message names the item at fault."""


#: Largest step budget a scenario, a sweep or the simulator accepts (a run of that length stores
#: ~10^9 numbers per agent).
MAX_STEPS = 10**8
#: Largest sampling step ``eps``: beyond it ``eps * v`` overflows long before the bounds matter
#: (``step = 1e300`` ran into NaN positions and a matplotlib error).
MAX_STEP = 1e6
#: Largest MPC horizon (controllers, command line, sweeps): an NLP or conic program of 10^3
#: stages is already minutes per step; 10^11 stages was a MemoryError, 10^6 an IPOPT build hang.
MAX_HORIZON = 1000


def check_horizon(horizon: object, what: str = "horizon") -> int:
    """``horizon`` as an ``int`` in ``1..MAX_HORIZON`` (any integer type), else InputError
    naming ``what``."""
    if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
        raise InputError(f"{what} must be an integer >= 1, got {horizon!r}")
    if horizon > MAX_HORIZON:
        raise InputError(f"{what} must be at most {MAX_HORIZON}, got {str(horizon)[:20]}")
    return int(horizon)


class NonRigidWarning(UserWarning):
    """The desired formation is not infinitesimally bearing rigid: the target is not unique."""


class UnrealisedBearingsWarning(UserWarning):
    """No configuration producing the desired bearings was found (they may be inconsistent, and
    then no controller brings the bearing error to zero); see :mod:`trajopt.realisation`."""


def _array(
    name: str,
    value: Any,
    shape: tuple[int | None, ...],
    row: Callable[[int], str] | None = None,
) -> Array:
    """``value`` as a finite float array of ``shape`` (``None``: any length), else a
    ScenarioError naming ``name`` and, through ``row``, the agent or edge of the bad row."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:  # OverflowError: a 400-digit integer
        raise ScenarioError(f"{name}: expected numbers of shape {_fmt(shape)} ({exc})") from None
    if a.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, a.shape, strict=False)
    ):
        raise ScenarioError(f"{name}: expected shape {_fmt(shape)}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = tuple(int(x) for x in np.argwhere(~np.isfinite(a))[0])
        where = f" ({row(bad[0])})" if row is not None else ""
        raise ScenarioError(f"{name}: non-finite value at index {bad}{where}")
    return a


def _agent(k: int) -> str:
    """How an error names row ``k`` of a per-agent array."""
    return f"agent {k}"


def _edge_of(edges: NDArray[np.int_]) -> Callable[[int], str]:
    """How an error names row ``k`` of a per-edge array."""
    return lambda k: f"edge ({edges[k, 0]}, {edges[k, 1]})"


def _fmt(shape: tuple[int | None, ...]) -> str:
    return "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"


def check_rotations(name: str, R: Array, tol: float = SO3_TOL) -> None:
    """Raise naming ``agent K`` when ``R[K]`` is not in SO(3) within ``tol``."""
    for k, Rk in enumerate(R):
        with np.errstate(over="ignore", invalid="ignore"):  # 1e200 entries: our error, not numpy's
            orth = float(np.linalg.norm(Rk.T @ Rk - np.eye(3)))
            det = float(np.linalg.det(Rk))
        if orth > tol or abs(det - 1.0) > tol:
            kind = "a reflection" if det < 0 else "not a rotation"
            raise ScenarioError(
                f"{name}: agent {k} is {kind} (|R^T R - I| = {orth:.3g}, det = {det:.6g}; "
                f"tolerance {tol:g})"
            )


#: Largest entry of a weight matrix, an overflow guard only: ``W = 1e308 I`` was accepted and
#: the energy ``eps/2 v^T W v`` of eq. (17) became inf. The controllers degrade far below it:
#: measured on a 3-agent scenario, ConvexMPC solves fine up to ``1e20 I`` and ends
#: ``user_limit`` at ``1e40 I`` (recorded, never returned as optimal); BearingGradient is fine
#: throughout.
MAX_WEIGHT = 1e100


def check_spd(name: str, W: Array) -> None:
    """Raise unless ``W`` is symmetric positive definite with entries at most
    :data:`MAX_WEIGHT` (tests on ``W / max|W|``, so the verdict does not depend on the units of
    the weight)."""
    scale = float(np.abs(W).max())
    if scale == 0:
        raise ScenarioError(f"{name}: weight matrix is not positive definite (W = 0)")
    Wn = W / scale
    asym = float(np.abs(Wn - Wn.T).max())
    if asym > 1e-12:
        raise ScenarioError(
            f"{name}: weight matrix is not symmetric (max |W - W^T| / max |W| = {asym:.3g})"
        )
    eig = np.linalg.eigvalsh(0.5 * (Wn + Wn.T))
    if eig[0] <= 0:
        raise ScenarioError(
            f"{name}: weight matrix is not positive definite (min eig {eig[0] * scale:.3g})"
        )
    if scale > MAX_WEIGHT:
        raise ScenarioError(
            f"{name}: weight matrix entries must be at most {MAX_WEIGHT:g} (got {scale:.3g}; "
            "rescale the cost)"
        )


def check_edges(edges: Any, n: int) -> NDArray[np.int_]:
    """Edges ``(m, 2)`` of agent indices in ``0..n-1``; no self-loops, no duplicates."""
    try:
        e = as_edges(edges)
    except (ValueError, TypeError) as exc:
        raise ScenarioError(f"edges: {exc}") from None
    seen: set[tuple[int, int]] = set()
    for i, j in e.tolist():
        for a in (i, j):
            if a < 0 or a >= n:
                raise ScenarioError(f"edge ({i}, {j}): agent {a} out of range 0..{n - 1}")
        if i == j:
            raise ScenarioError(f"edge ({i}, {j}): self-loop")
        if (i, j) in seen:
            raise ScenarioError(f"edge ({i}, {j}): duplicate")
        seen.add((i, j))
    if len(e) == 0:
        raise ScenarioError("edges: a scenario needs at least one edge")
    return e


#: Relative tolerance of the coincidence test: two agents closer than ``COINCIDENT_RTOL *
#: max|p|`` are at one point to within the rounding of the coordinates (relative, so a formation
#: validates or not independently of its scale).
COINCIDENT_RTOL = 1e-9
#: Edge lengths must lie in this range: squares of shorter or longer ones underflow or overflow
#: in ``|p_i - p_j| = sqrt(sum d^2)``.
LENGTH_RANGE = (1e-150, 1e150)


def check_separation(name: str, positions: Array, edges: NDArray[np.int_]) -> None:
    """Raise naming the edge whose two agents coincide (no bearing is defined) or whose length
    is outside :data:`LENGTH_RANGE`."""
    with np.errstate(over="ignore", invalid="ignore"):  # 1e200 entries: our error, not numpy's
        _, dist = relative_directions(positions, edges)
    scale = float(np.abs(positions).max())
    lo, hi = LENGTH_RANGE
    for (i, j), d in zip(edges.tolist(), dist, strict=True):
        if not (d > COINCIDENT_RTOL * scale and d >= lo):
            raise ScenarioError(f"{name}: edge ({i}, {j}) joins coincident agents {i} and {j}")
        if not d <= hi:
            raise ScenarioError(
                f"{name}: edge ({i}, {j}) has length {d:.3g}, beyond {hi:g} (overflows)"
            )


def check_distinct(name: str, positions: Array) -> None:
    """Raise naming two agents at one point even when no edge joins them: two bodies cannot
    share a point, and controllers that keep every pair apart (ConvexMPC) need a direction."""
    n = len(positions)
    i, j = np.triu_indices(n, 1)
    d = np.linalg.norm(positions[i] - positions[j], axis=-1)
    tol = max(COINCIDENT_RTOL * float(np.abs(positions).max()), LENGTH_RANGE[0])
    bad = np.nonzero(~(d > tol))[0]
    if bad.size:
        a, b = int(i[bad[0]]), int(j[bad[0]])
        raise ScenarioError(f"{name}: agents {a} and {b} coincide (distance {d[bad[0]]:.3g})")


def check_consistent_target(
    bearings_: Array, positions: Array, rotations: Array, edges: NDArray[np.int_]
) -> None:
    """Raise naming the first edge whose desired bearing is not the bearing of the desired
    configuration (eq. (2)), beyond :data:`UNIT_TOL`."""
    b = bearings(positions, rotations, edges)
    err = np.linalg.norm(b - bearings_, axis=1)
    bad = np.nonzero(~(err <= UNIT_TOL))[0]
    if bad.size:
        i, j = edges[bad[0]].tolist()
        raise ScenarioError(
            f"desired_bearings: edge ({i}, {j}) differs from the bearing of desired_positions "
            f"by {err[bad[0]]:.3g} (tolerance {UNIT_TOL:g})"
        )


@dataclass(frozen=True, eq=False)
class Scenario:
    """A bearing formation problem (paper Sections II-C and IV).

    Attributes
    ----------
    edges : (m, 2) int; ``(i, j)`` means agent i measures agent j.
    desired_bearings : (m, 3) unit vectors ``b*_ij`` in agent i's body frame.
    positions : (n, 3) initial positions.
    rotations : (n, 3, 3) initial attitudes, in SO(3).
    step : sampling time ``eps`` of the discrete plant, > 0.
    W1, W2 : (3, 3) symmetric positive definite weights of ``v`` and ``omega`` (eq. (17)).
    v_max, omega_max : box bounds ``|v_k| <= v_max``, ``|omega_k| <= omega_max`` per component
        (``inf`` for none).
    steps : default number of closed-loop steps.
    seed : seed the scenario was drawn with (``None`` if not random).
    name : label used in reports.
    desired_positions, desired_rotations : optional desired configuration the bearings came from
        (used for plots; the controllers only see ``desired_bearings``).
    """

    edges: NDArray[np.int_]
    desired_bearings: Array
    positions: Array
    rotations: Array
    step: float = 0.1
    W1: Array = field(default_factory=lambda: DEFAULT_WEIGHT * np.eye(3))
    W2: Array = field(default_factory=lambda: DEFAULT_WEIGHT * np.eye(3))
    v_max: float = 1.0
    omega_max: float = 1.0
    steps: int = 300
    seed: int | None = None
    name: str = "scenario"
    desired_positions: Array | None = None
    desired_rotations: Array | None = None

    def __post_init__(self) -> None:
        # huge entries (1e200) overflow inside the checks; the check's own error says what is
        # wrong, numpy's overflow warnings in front of it named nothing (regression)
        with np.errstate(over="ignore", invalid="ignore"):
            self._validate()

    def _validate(self) -> None:
        put = object.__setattr__
        pos = _array("positions", self.positions, (None, 3), row=_agent)
        n = pos.shape[0]
        if n < 2:
            raise ScenarioError(f"positions: a formation needs at least 2 agents, got {n}")
        put(self, "positions", pos)
        rot = _array("rotations", self.rotations, (n, 3, 3), row=_agent)
        check_rotations("rotations", rot)
        put(self, "rotations", rot)
        e = check_edges(self.edges, n)
        put(self, "edges", e)
        b = _array("desired_bearings", self.desired_bearings, (len(e), 3), row=_edge_of(e))
        norms = np.linalg.norm(b, axis=1)
        for (i, j), nb in zip(e, norms, strict=True):
            if abs(nb - 1.0) > UNIT_TOL:
                raise ScenarioError(
                    f"desired_bearings: edge ({i}, {j}) has |b*| = {nb:.6g}, not a unit vector"
                )
        put(self, "desired_bearings", b)
        check_separation("positions", pos, e)
        check_distinct("positions", pos)
        for key in ("step", "v_max", "omega_max"):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, int | float | np.floating | np.integer):
                raise ScenarioError(f"{key}: expected a number, got {type(val).__name__}")
            try:
                val = float(val)
            except OverflowError:
                raise ScenarioError(f"{key}: {str(val)[:12]}... is too large for a float") from None
            if math.isnan(val) or val <= 0 or (key == "step" and not math.isfinite(val)):
                raise ScenarioError(f"{key}: must be positive, got {val}")
            if key == "step" and val > MAX_STEP:
                raise ScenarioError(f"step: must be at most {MAX_STEP:g}, got {val:g}")
            put(self, key, float(val))
        if isinstance(self.steps, bool) or not isinstance(self.steps, int | np.integer):
            raise ScenarioError(f"steps: expected an integer, got {type(self.steps).__name__}")
        if not 1 <= self.steps <= MAX_STEPS:
            raise ScenarioError(f"steps: must be in 1..{MAX_STEPS}, got {str(self.steps)[:20]}")
        put(self, "steps", int(self.steps))
        for key in ("W1", "W2"):
            W = _array(key, getattr(self, key), (3, 3))
            check_spd(key, W)
            put(self, key, W)
        if self.seed is not None and (
            isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer)
        ):
            raise ScenarioError(f"seed: expected an integer, got {type(self.seed).__name__}")
        if self.seed is not None and self.seed < 0:  # as --seed and sweep seeds (regression)
            raise ScenarioError(f"seed: must be >= 0, got {self.seed}")
        if not isinstance(self.name, str):
            raise ScenarioError(f"name: expected a string, got {type(self.name).__name__}")
        if self.desired_positions is not None:
            dp = _array("desired_positions", self.desired_positions, (n, 3), row=_agent)
            check_separation("desired_positions", dp, e)
            put(self, "desired_positions", dp)
        if self.desired_rotations is not None:
            dr = _array("desired_rotations", self.desired_rotations, (n, 3, 3), row=_agent)
            check_rotations("desired_rotations", dr)
            put(self, "desired_rotations", dr)
        target = self.target_configuration()
        if target is not None:
            check_consistent_target(b, target[0], target[1], e)

    # ------------------------------------------------------------------ derived quantities
    @property
    def n(self) -> int:
        """Number of agents."""
        return int(self.positions.shape[0])

    @property
    def m(self) -> int:
        """Number of directed edges (measured bearings)."""
        return int(self.edges.shape[0])

    def target_configuration(self) -> tuple[Array, Array] | None:
        """The desired configuration, if known: ``(positions, rotations)``."""
        if self.desired_positions is None:
            return None
        R = self.desired_rotations
        if R is None:
            R = np.broadcast_to(np.eye(3), (self.n, 3, 3)).copy()
        return self.desired_positions, R

    def realisation(self, restarts: int = 4, seed: int = 0) -> Realisation | None:
        """A configuration that produces the desired bearings to :data:`UNIT_TOL`, searched from
        the initial attitudes (:func:`trajopt.realisation.realise_bearings`); None for teams of
        more than ``REALISE_MAX_AGENTS`` agents (not searched). With a desired configuration
        given, its bearings are the desired ones by construction and this search is not
        needed."""
        if self.n > REALISE_MAX_AGENTS:
            return None
        if (restarts, seed) == (4, 0):
            return self._default_realisation  # computed once per scenario object
        return self._realise(restarts, seed)

    def _realise(self, restarts: int, seed: int) -> Realisation:
        # judged at UNIT_TOL, the tolerance the desired bearings themselves are held to (unit
        # length, agreement with a given configuration): bearings written with 7 decimals were
        # reported as not realised at the search's own default, 1e-8
        return realise_bearings(
            self.desired_bearings,
            self.edges,
            self.n,
            self.rotations,
            self.positions,
            restarts=restarts,
            tol=UNIT_TOL,
            seed=seed,
        )

    @functools.cached_property
    def _default_realisation(self) -> Realisation:
        return self._realise(4, 0)

    def _rigidity_configuration(self) -> tuple[Array, Array, str, Realisation | None]:
        """Where the target's rigidity is tested, what to call it, and the realisation search
        (None when a desired configuration is given or the team is too large to search)."""
        target = self.target_configuration()
        if target is not None:
            return target[0], target[1], "desired formation", None
        r = self.realisation()
        if r is not None and r.realised:
            where = "desired formation (a realisation of the desired bearings)"
            return r.positions, r.rotations, where, r
        where = "formation (no desired_positions given" + (
            f" and the {self.n} agents are too many to search for a realisation"
            if r is None
            else " and no realisation of the desired bearings found"
        )
        return self.positions, self.rotations, where + ": rigidity at the initial positions)", r

    def rigidity(self):
        """Rigidity report of the desired configuration: the given one, else a realisation of the
        desired bearings (:meth:`realisation`), else the initial state."""
        p, R, _, _ = self._rigidity_configuration()
        return rigidity_report(p, R, self.edges)

    def with_initial_state(self, positions: ArrayLike, rotations: ArrayLike) -> Scenario:
        """A copy with another initial state (re-validated)."""
        return dataclasses.replace(self, positions=positions, rotations=rotations)

    # ------------------------------------------------------------------ TOML
    def to_dict(self) -> dict[str, Any]:
        """Plain-Python form, the schema of the TOML file."""
        d: dict[str, Any] = {
            "name": self.name,
            "step": self.step,
            "steps": self.steps,
            "v_max": self.v_max,
            "omega_max": self.omega_max,
            "W1": self.W1.tolist(),
            "W2": self.W2.tolist(),
            "edges": self.edges.tolist(),
            "desired_bearings": self.desired_bearings.tolist(),
            "positions": self.positions.tolist(),
            "rotations": self.rotations.tolist(),
        }
        if self.seed is not None:
            d["seed"] = int(self.seed)
        if self.desired_positions is not None:
            d["desired_positions"] = self.desired_positions.tolist()
        if self.desired_rotations is not None:
            d["desired_rotations"] = self.desired_rotations.tolist()
        return d

    def save(self, path: str | Path) -> Path:
        """Write the scenario as TOML (floats printed with ``repr``: the round trip is exact)."""
        from trajopt.jsonio import atomic_write_text

        return atomic_write_text(Path(path), dumps_toml(self.to_dict()))


# ---------------------------------------------------------------------- TOML I/O
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if math.isnan(v):
            return "nan"
        return repr(v)
    if isinstance(v, str):
        # a TOML basic string: JSON's escapes are valid TOML escapes (control characters as
        # \uXXXX); DEL, which JSON leaves alone, is not allowed raw in TOML
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps_toml(d: dict[str, Any]) -> str:
    """Minimal TOML writer for flat tables of numbers, strings and nested arrays."""
    lines = []
    for k, v in d.items():
        if isinstance(v, list) and v and isinstance(v[0], list):
            inner = ",\n".join("  " + _toml_value(row) for row in v)
            lines.append(f"{k} = [\n{inner},\n]")
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


_KEYS = {
    "name": str,
    "step": (int, float),
    "steps": int,
    "v_max": (int, float),
    "omega_max": (int, float),
    "seed": int,
    "W1": list,
    "W2": list,
    "edges": list,
    "desired_bearings": list,
    "positions": list,
    "rotations": list,
    "desired_positions": list,
    "desired_rotations": list,
}
_REQUIRED = ("edges", "positions", "rotations")


def from_dict(d: dict[str, Any], source: str = "scenario", _stacklevel: int = 2) -> Scenario:
    """Build a scenario from the TOML schema; errors name the key and ``source``.

    Either ``desired_bearings`` or ``desired_positions`` (with optional ``desired_rotations``,
    default identity) must be given. A target that is not infinitesimally bearing rigid is
    allowed, with one :class:`NonRigidWarning` giving the rank and deficit.
    """
    if not isinstance(d, dict):
        raise ScenarioError(f"{source}: expected a table of keys")
    for key in d:
        if key not in _KEYS:
            raise ScenarioError(f"{source}: unknown key '{key}'")
    for key, typ in _KEYS.items():
        if key in d:
            val = d[key]
            if isinstance(val, bool) or not isinstance(val, typ):
                want = typ.__name__ if isinstance(typ, type) else "number"
                raise ScenarioError(
                    f"{source}: key '{key}' must be {want}, got {type(val).__name__}"
                )
    for key in _REQUIRED:
        if key not in d:
            raise ScenarioError(f"{source}: missing key '{key}'")
    kwargs = dict(d)
    if "desired_bearings" not in kwargs:
        if "desired_positions" not in kwargs:
            raise ScenarioError(
                f"{source}: give 'desired_bearings' or 'desired_positions' for the target"
            )
        try:
            n = len(kwargs["positions"])
            dp = _array("desired_positions", kwargs["desired_positions"], (n, 3), row=_agent)
            dr = kwargs.get("desired_rotations")
            dr = (
                np.broadcast_to(np.eye(3), (n, 3, 3))
                if dr is None
                else _array("desired_rotations", dr, (n, 3, 3), row=_agent)
            )
            check_rotations("desired_rotations", dr)
            e = check_edges(kwargs["edges"], n)
            check_separation("desired_positions", dp, e)
            kwargs["desired_bearings"] = bearings(dp, dr, e)
        except ScenarioError as exc:
            raise ScenarioError(f"{source}: {exc}") from None
    try:
        s = Scenario(**kwargs)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    return _warn_if_not_rigid(s, where=f"{source}: ", stacklevel=_stacklevel)


def load(path: str | Path) -> Scenario:
    """Load a scenario from a TOML file; every problem is a :class:`ScenarioError` naming it."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read ({exc})") from None
    try:
        d = tomllib.loads(text)
    except ValueError as exc:  # TOMLDecodeError, and tomllib's 4300-digit integer limit
        raise ScenarioError(f"{path}: malformed TOML ({' '.join(str(exc).split())})") from None
    return from_dict(d, source=str(path), _stacklevel=3)


# ---------------------------------------------------------------------- constructors
def from_configuration(
    edges: ArrayLike,
    desired_positions: ArrayLike,
    positions: ArrayLike,
    rotations: ArrayLike,
    desired_rotations: ArrayLike | None = None,
    _stacklevel: int = 2,
    warn_rigidity: bool = True,
    **kwargs: Any,
) -> Scenario:
    """Scenario whose desired bearings are read off a desired configuration (eq. (2)).

    A desired configuration that is not infinitesimally bearing rigid is allowed, with one
    :class:`NonRigidWarning` giving the rank and deficit. ``warn_rigidity=False`` skips that
    dense test (O(n^3): for large teams whose rigidity is known otherwise, :func:`sparse_rigid`).
    """
    dp = _array("desired_positions", desired_positions, (None, 3), row=_agent)
    n = dp.shape[0]
    dr = (
        np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        if desired_rotations is None
        else _array("desired_rotations", desired_rotations, (n, 3, 3), row=_agent)
    )
    e = check_edges(edges, n)
    check_separation("desired_positions", dp, e)
    check_rotations("desired_rotations", dr)
    s = Scenario(
        edges=e,
        desired_bearings=bearings(dp, dr, e),
        positions=positions,
        rotations=rotations,
        desired_positions=dp,
        desired_rotations=dr,
        **kwargs,
    )
    return _warn_if_not_rigid(s, stacklevel=_stacklevel) if warn_rigidity else s


def _warn_if_not_rigid(s: Scenario, where: str = "", stacklevel: int = 3) -> Scenario:
    """Issue one :class:`NonRigidWarning` (rank and deficit) when the target is not rigid.

    Called once per scenario by the builders (:func:`from_configuration`, :func:`from_dict`, so
    :func:`load` and the built-ins), never by ``Scenario`` itself: ``dataclasses.replace`` and
    :meth:`Scenario.with_initial_state` do not warn again.
    """
    p, R, at, real = s._rigidity_configuration()
    if real is not None and not real.realised:
        found = (
            f"smallest largest bearing difference {real.error:.3g}"
            if np.isfinite(real.error)
            else "no start gave a configuration with distinct measured agents"
        )
        warnings.warn(
            f"{where}scenario '{s.name}': no configuration producing the desired bearings was "
            f"found (local search from {real.starts} starts; {found}): the bearings may be "
            "inconsistent, and then no controller brings the bearing error to zero",
            UnrealisedBearingsWarning,
            stacklevel=stacklevel + 1,
        )
    elif real is None and s.target_configuration() is None:
        warnings.warn(
            f"{where}scenario '{s.name}': the desired bearings were not checked for "
            f"realisability ({s.n} agents, more than REALISE_MAX_AGENTS = {REALISE_MAX_AGENTS}; "
            "trajopt.realisation.realise_bearings searches at any size)",
            UnrealisedBearingsWarning,
            stacklevel=stacklevel + 1,
        )
    rep = rigidity_report(p, R, s.edges)
    if not rep.rigid:
        warnings.warn(
            f"{where}scenario '{s.name}': {at} is not infinitesimally bearing rigid: "
            + rep.summary(),
            NonRigidWarning,
            stacklevel=stacklevel + 1,
        )
    return s


#: The paper's graph (Section V), paper labels 1-2, 2-3, 3-4, 1-5, 5-6, 6-7, 0-based.
PAPER_EDGES: tuple[tuple[int, int], ...] = ((0, 1), (1, 2), (2, 3), (0, 4), (4, 5), (5, 6))
#: Extra edges of :func:`paper_rigid`: every paper edge reversed plus four cross pairs (both
#: directions), chosen greedily to maximise the smallest nonzero singular value of the rigidity
#: matrix at the target (0.21; the 6n - 7 = 35 needed are all there).
RIGID_EXTRA_EDGES: tuple[tuple[int, int], ...] = tuple((j, i) for i, j in PAPER_EDGES) + tuple(
    e for pair in ((3, 6), (1, 5), (0, 3), (0, 6)) for e in (pair, pair[::-1])
)
#: Desired positions of the paper's 7 agents (the paper gives none): two three-agent arms leaving
#: agent 1, out of plane so that the configuration is generic.
PAPER_DESIRED_POSITIONS = np.array(
    [
        [0.0, 0.0, 0.0],
        [1.0, 0.3, 0.4],
        [2.0, -0.2, 1.0],
        [3.0, 0.4, 0.2],
        [0.3, 1.2, -0.8],
        [0.8, 2.1, 0.6],
        [1.5, 2.9, -0.4],
    ]
)
#: Standard deviation of the initial position offsets from the desired positions.
PAPER_POSITION_NOISE = 0.3


def _paper_initial(seed: int) -> tuple[Array, Array]:
    rng = np.random.default_rng(seed)
    pos = PAPER_DESIRED_POSITIONS + PAPER_POSITION_NOISE * rng.standard_normal((7, 3))
    return pos, random_rotation(rng, 7)


def paper(seed: int = 0, **kwargs: Any) -> Scenario:
    """The paper's simulation example (Section V): 7 agents, 6 edges, random initial attitudes.

    Choices the paper leaves out: desired positions :data:`PAPER_DESIRED_POSITIONS`, desired
    attitudes all identity (so ``b*_ij = (p*_i - p*_j)/|p*_i - p*_j|``); initial positions the
    desired ones plus N(0, 0.3^2) per coordinate and Haar-random initial attitudes, both from
    ``numpy.random.default_rng(seed)``; ``step = 0.1``, ``W1 = W2 = 0.01 I``,
    ``|v_k|, |omega_k| <= 1``, 300 steps. The graph is NOT bearing rigid (rank 12 of 35): a
    :class:`NonRigidWarning` says so.
    """
    pos, rot = _paper_initial(seed)
    return from_configuration(
        PAPER_EDGES,
        PAPER_DESIRED_POSITIONS,
        pos,
        rot,
        name="paper",
        seed=seed,
        _stacklevel=3,
        **kwargs,
    )


def paper_rigid(seed: int = 0, **kwargs: Any) -> Scenario:
    """:func:`paper` with :data:`RIGID_EXTRA_EDGES` added: 20 edges, infinitesimally rigid."""
    pos, rot = _paper_initial(seed)
    edges = PAPER_EDGES + RIGID_EXTRA_EDGES
    return from_configuration(
        edges,
        PAPER_DESIRED_POSITIONS,
        pos,
        rot,
        name="paper-rigid",
        seed=seed,
        _stacklevel=3,
        **kwargs,
    )


def rigid_graph(desired_positions: Array, degree: int, rng: np.random.Generator) -> list:
    """A sparse symmetric graph on generic points: each agent measures its ``degree`` nearest
    neighbours (and is measured back); random extra edges are added until rigid."""
    n = len(desired_positions)
    d = np.linalg.norm(desired_positions[:, None] - desired_positions[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    k = min(degree, n - 1)
    pairs: set[tuple[int, int]] = set()
    for i in range(n):
        for j in np.argsort(d[i])[:k]:
            pairs.add((min(i, int(j)), max(i, int(j))))
    R = np.broadcast_to(np.eye(3), (n, 3, 3))

    def edges_of(pairs_: set) -> list:
        return [e for i, j in sorted(pairs_) for e in ((i, j), (j, i))]

    while not rigidity_report(desired_positions, R, edges_of(pairs)).rigid:
        i, j = rng.choice(n, size=2, replace=False)
        pairs.add((min(int(i), int(j)), max(int(i), int(j))))
    return edges_of(pairs)


def random_rigid(
    n: int,
    seed: int = 0,
    degree: int = 3,
    spread: float = 3.0,
    **kwargs: Any,
) -> Scenario:
    """A generic rigid target with random initial positions and attitudes.

    Desired positions uniform in ``[0, spread]^3``, desired attitudes Haar-random, a symmetric
    graph from :func:`rigid_graph`; initial positions uniform in the same cube and initial
    attitudes Haar-random, all from ``numpy.random.default_rng(seed)``.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 3:
        raise ScenarioError(f"random_rigid: n must be an integer >= 3, got {n!r}")
    rng = np.random.default_rng(seed)
    dp = spread * rng.random((n, 3))
    dr = random_rotation(rng, n)
    edges = rigid_graph(dp, degree, rng)
    pos = spread * rng.random((n, 3))
    rot = random_rotation(rng, n)
    kwargs.setdefault("name", f"random-rigid-{n}")
    return from_configuration(
        edges, dp, pos, rot, desired_rotations=dr, seed=seed, _stacklevel=3, **kwargs
    )


BUILTINS = {"paper": paper, "paper-rigid": paper_rigid}


#: Largest team of the built-in ``random-rigid-N`` names (its dense rigidity test is O(n^3)).
RANDOM_RIGID_MAX_AGENTS = 200


def _cut(text: str, limit: int = 40) -> str:
    """``text`` for a message: at most ``limit`` characters, a cut marked by an ellipsis."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_name(name: str) -> int | None:
    """Validate a built-in scenario name without building it: ``None`` for a fixed scenario
    (``paper``, ``paper-rigid``), N for ``random-rigid-N``; :class:`ScenarioError` otherwise (the
    one parser of these names: :func:`named` and the sweep configuration both use it)."""
    if name in BUILTINS:
        return None
    if name.startswith("random-rigid-"):
        digits = name.removeprefix("random-rigid-")
        if not (digits.isascii() and digits.isdigit()):  # int() also reads other scripts' digits
            raise ScenarioError(f"unknown scenario '{_cut(name)}'")
        n = int(digits) if len(digits) <= 6 else RANDOM_RIGID_MAX_AGENTS + 1  # no 5000-digit int
        if not 3 <= n <= RANDOM_RIGID_MAX_AGENTS:
            # random_rigid's dense rigidity test grows like n^3 (10 minutes at n = 300)
            raise ScenarioError(
                f"scenario '{_cut(name)}': N must be in 3..{RANDOM_RIGID_MAX_AGENTS} (for larger "
                "teams use trajopt.scenario.sparse_rigid)"
            )
        return n
    raise ScenarioError(
        f"unknown scenario '{_cut(name)}' (choose paper, paper-rigid, random-rigid-N or a .toml "
        "file)"
    )


def named(name: str, seed: int = 0) -> Scenario:
    """A built-in scenario by name (``paper``, ``paper-rigid``, ``random-rigid-N``)."""
    n = check_name(name)
    return BUILTINS[name](seed) if n is None else random_rigid(n, seed)


def sparse_rigid(
    n: int, seed: int = 0, degree: int = 5, check: bool = True
) -> tuple[Scenario, dict[str, Any]]:
    """A random rigid target on a sparse symmetric graph, for any team size.

    Desired positions uniform in a cube of side ``3 (n / 7)^(1/3)`` (the density of
    :func:`random_rigid` at 7 agents, kept as n grows), Haar-random desired
    attitudes; every agent measures its ``degree`` nearest neighbours and is measured back (about
    ``1.2 degree`` measured bearings per agent: 6.1-6.3 for ``degree = 5``); initial positions and
    attitudes uniform and Haar-random like :func:`random_rigid`. If the graph is
    not rigid (:func:`sparse_rigidity`), the degree is raised by one until it is.

    :func:`random_rigid` adds random edges one at a time with a dense rigidity test each time,
    which took 10 minutes at n = 300 on this machine; this builder needs one sparse test
    (:func:`trajopt.formation.sparse_rigidity`) and builds the Scenario with
    :func:`from_configuration` without its dense rigidity warning (``warn_rigidity=False``).
    Returns the scenario and the graph's ``degree``, ``measured_per_agent`` and the rigidity
    result. Used by the scaling benchmark.
    """
    from scipy.spatial import cKDTree

    from trajopt.formation import sparse_rigidity

    rng = np.random.default_rng(seed)
    side = 3.0 * (n / 7.0) ** (1.0 / 3.0)
    dp = side * rng.random((n, 3))
    dr = random_rotation(rng, n)
    pos = side * rng.random((n, 3))
    rot = random_rotation(rng, n)
    tree = cKDTree(dp)
    rig: dict[str, Any] = {"rigid": None}
    k = min(degree, n - 1)
    while True:
        _, idx = tree.query(dp, k=k + 1)
        pairs = {(min(i, int(j)), max(i, int(j))) for i in range(n) for j in idx[i, 1:]}
        edges = np.array([e for i, j in sorted(pairs) for e in ((i, j), (j, i))], dtype=int)
        if check:
            rig = sparse_rigidity(dp, dr, edges)
        if not check or rig["rigid"] or k >= n - 1:
            break
        k += 1
    sc = from_configuration(
        edges, dp, pos, rot, dr, warn_rigidity=False, seed=seed, name=f"sparse-rigid-{n}"
    )
    return sc, {"degree": k, "measured_per_agent": len(edges) / n, **rig}
