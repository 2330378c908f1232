"""Strict JSON for results: plain values from numpy ones, and atomic file writes.

One home for what every result file needs (trajectories, sweep and study runs, the report summary,
the benchmark): numpy arrays and scalars become lists and Python numbers; non-finite floats, which
strict JSON (RFC 8259) cannot hold, become the strings ``"nan"``, ``"inf"``, ``"-inf"`` (or
``None`` where a consumer wants "no value"); a file is written to a temp file in the same
directory, fsynced and renamed, so a reader sees the old file or the new one, never a part.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np

#: Suffix of the temp files of :func:`atomic_write_text` (a sweep removes stale ones).
TMP_SUFFIX = ".tmp"

NonFinite = Literal["str", "none"]


def jsonable(x: Any, nonfinite: NonFinite = "str") -> Any:
    """``x`` with every numpy value made plain and every non-finite float replaced.

    Mappings become dicts with string keys, tuples and arrays lists. ``nonfinite="str"``:
    ``str(x)`` (``"nan"``, ``"inf"``; :func:`float` reads them back); ``"none"``: ``None``.

    Examples
    --------
    >>> import json
    >>> import numpy as np
    >>> from trajopt.jsonio import jsonable
    >>> x = {"err": np.float64(1.5e-9), "steps": np.int64(12), "v": np.array([1.0, np.inf])}
    >>> jsonable(x)
    {'err': 1.5e-09, 'steps': 12, 'v': [1.0, 'inf']}
    >>> json.dumps(jsonable(x, nonfinite="none"), allow_nan=False)
    '{"err": 1.5e-09, "steps": 12, "v": [1.0, null]}'
    """
    if isinstance(x, Mapping):
        return {str(k): jsonable(v, nonfinite) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v, nonfinite) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist(), nonfinite)
    if isinstance(x, np.generic):
        return jsonable(x.item(), nonfinite)
    if isinstance(x, float) and not math.isfinite(x):
        return str(x) if nonfinite == "str" else None
    return x


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically: temp file in the same directory, fsync, rename.

    On any exception (including KeyboardInterrupt) the temp file is removed; a reader sees the old
    file or the new one, never a partial one.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> from trajopt.jsonio import atomic_write_text
    >>> with tempfile.TemporaryDirectory() as d:
    ...     path = atomic_write_text(pathlib.Path(d) / "out.txt", "done\\n")
    ...     text, left = path.read_text(), sorted(p.name for p in pathlib.Path(d).iterdir())
    >>> text, left
    ('done\\n', ['out.txt'])
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TMP_SUFFIX)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            os.fchmod(f.fileno(), 0o644)
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)
    return path


def write_json(path: str | Path, obj: Any, indent: int = 1, nonfinite: NonFinite = "str") -> Path:
    """``obj`` as strict JSON (:func:`jsonable`), written with :func:`atomic_write_text`.

    Examples
    --------
    >>> import json, math, pathlib, tempfile
    >>> from trajopt.jsonio import write_json
    >>> with tempfile.TemporaryDirectory() as d:
    ...     back = json.loads(write_json(pathlib.Path(d) / "r.json", {"x": math.nan}).read_text())
    >>> back, float(back["x"])
    ({'x': 'nan'}, nan)
    """
    text = json.dumps(jsonable(obj, nonfinite), indent=indent, allow_nan=False)
    return atomic_write_text(path, text)


__all__ = ["TMP_SUFFIX", "atomic_write_text", "jsonable", "write_json"]
