"""The scenario file format: TOML text, its keys and their types.

Nothing here knows the :class:`~trajopt.scenario.Scenario` type: :func:`dumps_toml` writes the
plain-Python form (:meth:`Scenario.to_dict`), :func:`read_toml` and :func:`check_keys` read a file
back into one and check its keys, each error naming the file and the key.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

from trajopt.scenario.checks import ScenarioError


def _toml_value(v: Any) -> str:
    """One TOML value: floats by ``repr`` (exact round trip), strings with JSON's escapes."""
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
    """Minimal TOML writer for flat tables of numbers, strings and nested arrays.

    Enough for the scenario schema (:meth:`~trajopt.scenario.Scenario.to_dict`); tomllib reads
    it back exactly (floats are written with ``repr``).

    Parameters
    ----------
    d : dict
        Keys to values: numbers, strings, booleans, or (nested) lists of them.

    Returns
    -------
    str

    Raises
    ------
    TypeError
        For a value of any other type.

    Examples
    --------
    >>> import tomllib
    >>> from trajopt.scenario import dumps_toml
    >>> d = {"name": 'a "quoted" name', "step": 0.1, "edges": [[0, 1], [1, 0]]}
    >>> print(dumps_toml(d), end="")
    name = "a \\"quoted\\" name"
    step = 0.1
    edges = [
      [0, 1],
      [1, 0],
    ]
    >>> tomllib.loads(dumps_toml(d)) == d
    True
    """
    lines = []
    for k, v in d.items():
        if isinstance(v, list) and v and isinstance(v[0], list):
            inner = ",\n".join("  " + _toml_value(row) for row in v)
            lines.append(f"{k} = [\n{inner},\n]")
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


#: The keys of a scenario file and the TOML types each accepts.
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
#: Keys a scenario file must give (the target comes from ``desired_bearings`` or
#: ``desired_positions``; :func:`trajopt.scenario.from_dict` checks that).
_REQUIRED = ("edges", "positions", "rotations")


def check_keys(d: Any, source: str) -> None:
    """Raise naming ``source`` and the key unless ``d`` is a table of known keys of the right
    types with every required key.

    Examples
    --------
    >>> from trajopt.scenario.tomlio import check_keys
    >>> check_keys({"edges": [], "positions": [], "rotations": [], "colour": 1}, "s.toml")
    Traceback (most recent call last):
    ...
    trajopt.scenario.checks.ScenarioError: s.toml: unknown key 'colour'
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


def read_toml(path: str | Path) -> dict[str, Any]:
    """The table of a TOML file; a missing, unreadable or malformed file is a ScenarioError.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> from trajopt.scenario import ScenarioError
    >>> from trajopt.scenario.tomlio import read_toml
    >>> with tempfile.TemporaryDirectory() as d:
    ...     path = pathlib.Path(d) / "s.toml"
    ...     _ = path.write_text("step = 0.1\\n", encoding="utf-8")
    ...     table = read_toml(path)
    ...     try:
    ...         read_toml(pathlib.Path(d) / "missing.toml")
    ...     except ScenarioError as exc:
    ...         missing = str(exc).endswith("missing.toml: no such file")
    >>> table, missing
    ({'step': 0.1}, True)
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read ({exc})") from None
    try:
        return tomllib.loads(text)
    except ValueError as exc:  # TOMLDecodeError, and tomllib's 4300-digit integer limit
        raise ScenarioError(f"{path}: malformed TOML ({' '.join(str(exc).split())})") from None


__all__ = ["check_keys", "dumps_toml", "read_toml"]
