"""The :class:`Scenario` type: validated on construction, read from a plain dict or a TOML file.

A scenario is immutable and always valid: ``__post_init__`` checks every field
(:mod:`trajopt.scenario.checks`), so ``dataclasses.replace`` re-validates. The builders
(:func:`from_dict`, :func:`load` and :mod:`trajopt.scenario.builders`) add the checks of the
target that cost more than a field check: realisability of bearings given without a
configuration, and infinitesimal rigidity (one warning each, never an error).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.formation import RigidityReport, bearings, rigidity_report
from trajopt.jsonio import atomic_write_text
from trajopt.realisation import REALISE_MAX_AGENTS, Realisation, realise_bearings
from trajopt.scenario.checks import (
    DEFAULT_WEIGHT,
    MAX_STEP,
    MAX_STEPS,
    UNIT_TOL,
    NonRigidWarning,
    ScenarioError,
    UnrealisedBearingsWarning,
    _agent,
    _array,
    _edge_of,
    check_consistent_target,
    check_distinct,
    check_edges,
    check_rotations,
    check_separation,
    check_spd,
)
from trajopt.scenario.tomlio import check_keys, dumps_toml, read_toml

Array = NDArray[np.float64]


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

    Raises
    ------
    ScenarioError
        On construction (and on ``dataclasses.replace``), naming the first field, agent or edge
        at fault.

    Examples
    --------
    Three agents in a directed cycle, the desired bearings read off a triangle (identity
    attitudes):

    >>> import dataclasses
    >>> import numpy as np
    >>> from trajopt.formation import bearings
    >>> from trajopt.scenario import Scenario, ScenarioError
    >>> target = np.array([[0.0, 0, 0], [1, 0.2, 0.1], [0.3, 1.1, -0.4]])
    >>> edges = [(0, 1), (1, 2), (2, 0)]
    >>> I3 = np.stack([np.eye(3)] * 3)
    >>> s = Scenario(edges, bearings(target, I3, edges), target + 0.1, I3, name="cycle")
    >>> s.n, s.m, s.step, float(s.W1[0, 0])
    (3, 3, 0.1, 0.01)
    >>> try:
    ...     dataclasses.replace(s, step=-1.0)
    ... except ScenarioError as exc:
    ...     print(exc)
    step: must be positive, got -1.0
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
        # huge entries (1e200) overflow inside the checks: the check's own error says what is
        # wrong, so numpy's overflow warnings, which name nothing, are silenced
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
        if self.seed is not None and self.seed < 0:  # as --seed and sweep seeds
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
        """The desired configuration, if known: ``(positions, rotations)``; rotations default to
        the identity when only ``desired_positions`` is given."""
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
        needed.

        The default search (``restarts=4, seed=0``) runs once per scenario object (cached).

        Examples
        --------
        Bearings given without a configuration (a triangle, every edge both ways) are
        realised:

        >>> import numpy as np
        >>> from trajopt.formation import bearings
        >>> from trajopt.scenario import Scenario
        >>> target = np.array([[0.0, 0, 0], [1, 0.2, 0.1], [0.3, 1.1, -0.4]])
        >>> e = [(0, 1), (1, 0), (1, 2), (2, 1), (2, 0), (0, 2)]
        >>> I3 = np.stack([np.eye(3)] * 3)
        >>> s = Scenario(e, bearings(target, I3, e), target + 0.1, I3)
        >>> r = s.realisation()
        >>> b = bearings(r.positions, r.rotations, e)
        >>> r.realised, bool(np.abs(b - s.desired_bearings).max() < 1e-6)
        (True, True)
        """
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

    def rigidity(self) -> RigidityReport:
        """Rigidity report of the desired configuration: the given one, else a realisation of the
        desired bearings (:meth:`realisation`), else the initial state.

        Examples
        --------
        >>> from trajopt import scenario
        >>> print(scenario.paper_rigid(0).rigidity().summary())
        rank 35 of 35 needed (deficit 0): infinitesimally bearing rigid
        """
        p, R, _, _ = self._rigidity_configuration()
        return rigidity_report(p, R, self.edges)

    def with_initial_state(self, positions: ArrayLike, rotations: ArrayLike) -> Scenario:
        """A copy with another initial state (re-validated).

        Examples
        --------
        >>> import numpy as np
        >>> from trajopt import scenario
        >>> s = scenario.paper_rigid(0)
        >>> t = s.with_initial_state(s.desired_positions, s.desired_rotations)
        >>> bool(np.array_equal(t.positions, s.desired_positions)), t.name
        (True, 'paper-rigid')
        """
        return dataclasses.replace(self, positions=positions, rotations=rotations)

    # ------------------------------------------------------------------ TOML
    def to_dict(self) -> dict[str, Any]:
        """Plain-Python form, the schema of the TOML file (:func:`from_dict` reads it back).

        Examples
        --------
        >>> from trajopt import scenario
        >>> d = scenario.paper_rigid(0).to_dict()
        >>> sorted(d)[:5], len(d["edges"])
        (['W1', 'W2', 'desired_bearings', 'desired_positions', 'desired_rotations'], 20)
        """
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
        """Write the scenario as TOML (floats printed with ``repr``: the round trip is exact).

        The file is written atomically (:func:`trajopt.jsonio.atomic_write_text`); see
        :func:`load` for the round trip. Returns the path.
        """
        return atomic_write_text(Path(path), dumps_toml(self.to_dict()))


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


def from_dict(d: dict[str, Any], source: str = "scenario", _stacklevel: int = 2) -> Scenario:
    """Build a scenario from the TOML schema; errors name the key and ``source``.

    Either ``desired_bearings`` or ``desired_positions`` (with optional ``desired_rotations``,
    default identity) must be given. A target that is not infinitesimally bearing rigid is
    allowed, with one :class:`NonRigidWarning` giving the rank and deficit; bearings given
    without a configuration are searched for a realisation, with one
    :class:`UnrealisedBearingsWarning` when none is found.

    Parameters
    ----------
    d : dict
        The keys of the TOML schema (:meth:`Scenario.to_dict`).
    source : str
        What to call ``d`` in messages (:func:`load` passes the file's path).

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        ``SOURCE: ...`` naming the key, agent or edge at fault.

    Examples
    --------
    A target given as positions; the bearings are read off it (eq. (2)):

    >>> import numpy as np
    >>> from trajopt.scenario import ScenarioError, from_dict
    >>> s = from_dict({
    ...     "edges": [[0, 1], [1, 0], [1, 2], [2, 1], [0, 2], [2, 0]],
    ...     "desired_positions": [[0.0, 0, 0], [1, 0, 0], [0, 2, 0.5]],
    ...     "positions": [[0.1, 0, 0], [1, 0.2, 0], [0, 2, 0]],
    ...     "rotations": [np.eye(3).tolist()] * 3,
    ... })
    >>> s.desired_bearings[0]
    array([-1.,  0.,  0.])
    >>> try:
    ...     from_dict({"edges": [[0, 1]], "positions": [], "rotations": []}, "s.toml")
    ... except ScenarioError as exc:
    ...     print(exc)
    s.toml: give 'desired_bearings' or 'desired_positions' for the target
    """
    check_keys(d, source)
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
    """Load a scenario from a TOML file; every problem is a :class:`ScenarioError` naming it.

    :func:`from_dict` on the file's table, the file's path as ``source``.

    Examples
    --------
    :meth:`Scenario.save` and ``load`` are an exact round trip:

    >>> import pathlib, tempfile
    >>> import numpy as np
    >>> from trajopt import scenario
    >>> s = scenario.random_rigid(5, seed=1)
    >>> with tempfile.TemporaryDirectory() as d:
    ...     t = scenario.load(s.save(pathlib.Path(d) / "s.toml"))
    >>> bool(np.array_equal(t.rotations, s.rotations)), t.name == s.name
    (True, True)
    """
    d = read_toml(path)
    return from_dict(d, source=str(path), _stacklevel=3)


__all__ = ["Scenario", "from_dict", "load"]
