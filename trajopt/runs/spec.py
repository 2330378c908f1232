"""What one closed-loop run is: :class:`RunSpec`, a frozen description whose result is a pure
function of it.

A spec names its scenario in one of three ways: a built-in name with a seed
(``paper-rigid``, ``random-rigid-5``), a scenario file with the SHA-256 of its bytes (a run
refuses a file that changed since), or a Monte Carlo initial condition (a built-in target drawn
with ``seed``, and an initial state of family ``ic``, number ``index``, drawn from ``ic_seed``:
:mod:`trajopt.runs.initial`). It also holds the controller, its horizon and options, the step
budget, the early-stop tolerance and the fingerprint of the library code
(:func:`trajopt.provenance.code_fingerprint`): a stored result is reused only for an equal spec,
so never one computed by other code.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trajopt.controllers import CONTROLLERS
from trajopt.errors import InputError
from trajopt.provenance import code_fingerprint

__all__ = [
    "HORIZON_CONTROLLERS",
    "RunSpec",
    "is_scenario_file",
    "scenario_label",
]

#: Controllers that take a horizon.
HORIZON_CONTROLLERS = ("mpc", "ipopt", "dmpc")
_SAFE = re.compile(r"^[A-Za-z0-9._-]+$")
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")

OptionValue = bool | int | float | str


def is_scenario_file(value: str, base: Path | None = None) -> bool:
    """A scenario argument names a file when it ends in ``.toml`` or is an existing file.

    >>> is_scenario_file("paper-rigid"), is_scenario_file("mine.toml")
    (False, True)
    """
    if value.endswith(".toml"):
        return True
    path = Path(value) if base is None else base / value
    try:
        return path.is_file()
    except (OSError, ValueError):
        return False


def scenario_label(scenario: str) -> str:
    """Short filesystem-safe label: the name of a built-in, the stem of a file.

    >>> scenario_label("random-rigid-5"), scenario_label("/data/my team.toml")
    ('random-rigid-5', 'my_team')
    """
    if _SAFE.match(scenario) and not scenario.endswith(".toml"):
        return scenario
    return _UNSAFE.sub("_", Path(scenario).stem) or "scenario"


def _option_text(value: OptionValue) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    return _UNSAFE.sub("_", repr(value) if isinstance(value, float) else str(value))


def _options(value: Any) -> tuple[tuple[str, OptionValue], ...]:
    """Controller options as a sorted tuple of ``(name, scalar)`` pairs (JSON-able, hashable)."""
    items: Iterable[Any] = value.items() if isinstance(value, Mapping) else value
    try:
        pairs = [tuple(p) for p in items]
    except TypeError:
        raise InputError(f"options must be name-value pairs, got {value!r:.60}") from None
    out: dict[str, OptionValue] = {}
    for pair in pairs:
        if len(pair) != 2 or not isinstance(pair[0], str) or not pair[0]:
            raise InputError(f"options: expected (name, value) pairs, got {pair!r:.60}")
        key, val = pair
        if isinstance(val, float) and not math.isfinite(val):
            raise InputError(f"options: '{key}' must be finite, got {val}")
        if not isinstance(val, bool | int | float | str):
            raise InputError(
                f"options: '{key}' must be a number, a string or a boolean, got "
                f"{type(val).__name__}"
            )
        if key in out:
            raise InputError(f"options: '{key}' given twice")
        out[key] = val
    return tuple(sorted(out.items()))


def _check_int(name: str, value: Any, low: int = 0) -> None:
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"run spec: '{name}' must be an integer, got {type(value).__name__}")
    if value < low:
        raise InputError(f"run spec: '{name}' must be >= {low}, got {value}")


@dataclass(frozen=True, kw_only=True)
class RunSpec:
    """One closed-loop run: scenario, controller, budget and code; frozen, with a stable id.

    Attributes
    ----------
    scenario : a built-in name (``paper``, ``paper-rigid``, ``random-rigid-N``) or the absolute
        path of a scenario file
    controller : a name of :data:`trajopt.controllers.CONTROLLERS`
    seed : seed of a built-in scenario (for a Monte Carlo run: of its target); ``None`` for a
        file, which holds its own state
    horizon : horizon of ``mpc`` and ``ipopt`` (``None``: the controller's default)
    steps : step budget (``None``: the scenario's own)
    stop_tol : stop once the bearing error is below this (``None``: never early)
    options : further controller options, ``(name, value)`` pairs sorted by name
    scenario_sha256 : SHA-256 of the scenario file's bytes when the spec was made
    ic, index, ic_seed : Monte Carlo initial condition: family, number and seed
        (:func:`trajopt.runs.initial.initial_condition`)
    code : fingerprint of the library code that is to compute the run

    Examples
    --------
    >>> spec = RunSpec(scenario="paper-rigid", seed=0, controller="mpc", horizon=5, code="c0")
    >>> spec.id
    'paper-rigid__s0__mpc__H5'
    >>> RunSpec.from_dict(spec.to_dict()) == spec
    True
    >>> RunSpec(scenario="random-rigid-4", seed=1, controller="ipopt", horizon=2,
    ...         options={"starts": 3}, ic="near-pi", index=7, ic_seed=0, code="c0").id
    'random-rigid-4__s1__near-pi-i007-r0__ipopt__H2__starts-3'
    """

    scenario: str
    controller: str
    seed: int | None = None
    horizon: int | None = None
    steps: int | None = None
    stop_tol: float | None = None
    options: tuple[tuple[str, OptionValue], ...] = ()
    scenario_sha256: str | None = None
    ic: str | None = None
    index: int | None = None
    ic_seed: int | None = None
    code: str = field(default_factory=code_fingerprint)

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, str) or not self.scenario.strip():
            raise InputError(f"run spec: 'scenario' must be a non-empty string: {self.scenario!r}")
        if self.controller not in CONTROLLERS:
            raise InputError(
                f"run spec: unknown controller {self.controller!r:.40} "
                f"(choose {', '.join(CONTROLLERS)})"
            )
        _check_int("seed", self.seed)
        _check_int("horizon", self.horizon, 1)
        _check_int("steps", self.steps, 0)
        _check_int("index", self.index)
        _check_int("ic_seed", self.ic_seed)
        if self.horizon is not None and self.controller not in HORIZON_CONTROLLERS:
            raise InputError(f"run spec: controller '{self.controller}' takes no horizon")
        if self.stop_tol is not None:
            tol = self.stop_tol
            if isinstance(tol, bool) or not isinstance(tol, int | float) or not tol >= 0:
                raise InputError(f"run spec: 'stop_tol' must be a number >= 0, got {tol!r}")
            object.__setattr__(self, "stop_tol", float(tol))
        object.__setattr__(self, "options", _options(self.options))
        if self.ic is not None and (self.index is None or self.ic_seed is None):
            raise InputError("run spec: a Monte Carlo initial condition needs index and ic_seed")
        if self.ic is None and (self.index is not None or self.ic_seed is not None):
            raise InputError("run spec: index and ic_seed belong to an initial condition (ic)")
        for name in ("scenario_sha256", "ic", "code"):
            v = getattr(self, name)
            if v is not None and not isinstance(v, str):
                raise InputError(f"run spec: '{name}' must be a string, got {type(v).__name__}")

    @property
    def label(self) -> str:
        """The scenario's short label (:func:`scenario_label`)."""
        return scenario_label(self.scenario)

    @property
    def is_file(self) -> bool:
        """Whether the scenario is a file (else a built-in name)."""
        return self.scenario_sha256 is not None or is_scenario_file(self.scenario)

    @property
    def id(self) -> str:
        """Stable id: ``LABEL[__sSEED][__IC-iINDEX-rICSEED]__CONTROLLER[__HH][__OPTION-VALUE...]``
        (letters, digits, ``._-``; the code fingerprint is not part of it)."""
        parts = [self.label]
        if self.seed is not None:
            parts.append(f"s{self.seed}")
        if self.ic is not None:
            parts.append(f"{_UNSAFE.sub('_', self.ic)}-i{self.index:03d}-r{self.ic_seed}")
        parts.append(self.controller)
        if self.horizon is not None:
            parts.append(f"H{self.horizon}")
        parts += [f"{_UNSAFE.sub('_', k)}-{_option_text(v)}" for k, v in self.options]
        return "__".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """Every field as JSON values (``options`` as a list of ``[name, value]`` pairs)."""
        d = dataclasses.asdict(self)
        d["options"] = [list(p) for p in self.options]
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RunSpec:
        """The spec of :meth:`to_dict`; InputError when a field is missing or unknown."""
        if not isinstance(d, Mapping):
            raise InputError(f"run spec: expected a mapping, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        missing = sorted(names - set(d))
        if unknown or missing:
            raise InputError(f"run spec: unknown fields {unknown}, missing fields {missing}")
        return cls(**dict(d))
