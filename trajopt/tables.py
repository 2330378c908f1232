"""Tables and the one CSV / Markdown writer of trajopt.

A :class:`Table` holds raw values (floats at full precision) and how to show them. The reports
typeset it, the notebooks show :meth:`Table.to_markdown`, and :func:`write_csv` (for rows) and
:func:`write_records_csv` (for JSON-like run records) write every CSV file that trajopt produces:
reports, studies, sweeps and ``trajopt compare``. One convention everywhere: a header row, empty
cells for missing values, ``true``/``false`` for booleans, ``repr`` of floats (round-trips
exactly), nested lists and mappings as compact JSON, files written atomically.

Examples
--------
>>> t = Table("Steps to formation", ["method", "steps"], [["mpc", 31], ["ipopt", None]])
>>> print(t.to_markdown())
**Steps to formation.**
<BLANKLINE>
| method | steps |
|---|---|
| mpc | 31 |
| ipopt | - |
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trajopt.errors import InputError
from trajopt.jsonio import atomic_write_text, jsonable

__all__ = [
    "Table",
    "as_table",
    "cell_text",
    "csv_value",
    "write_csv",
    "write_records_csv",
]


def cell_text(v: Any, spec: str | None = None) -> str:
    """Display form of a value: compact floats, ``yes``/``no``, ``-`` for missing.

    >>> cell_text(0.000123), cell_text(12.3456), cell_text(True), cell_text(None)
    ('1.23e-04', '12.35', 'yes', '-')
    """
    if v is None:
        return "-"
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "no"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        v = float(v)
        if spec:
            return format(v, spec)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if v == 0:
            return "0"
        if abs(v) < 1e-3 or abs(v) >= 1e5:
            return f"{v:.2e}"
        return f"{v:.4g}"
    return str(v)


def csv_value(v: Any) -> Any:
    """CSV form of a value: full precision, empty for missing, JSON for lists and mappings.

    >>> csv_value(None), csv_value(False), csv_value(0.1), csv_value({"optimal": 3})
    ('', 'false', '0.1', '{"optimal":3}')
    """
    if v is None:
        return ""
    if isinstance(v, bool | np.bool_):
        return str(bool(v)).lower()
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        return repr(float(v))
    if isinstance(v, Mapping | list | tuple | np.ndarray):
        return json.dumps(jsonable(v, "none"), separators=(",", ":"), allow_nan=False)
    return v


def write_csv(path: str | Path, columns: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    """Write one CSV file (header, then one line per row, :func:`csv_value`), atomically."""
    buf = io.StringIO(newline="")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(columns))
    for row in rows:
        w.writerow([csv_value(v) for v in row])
    return atomic_write_text(Path(path), buf.getvalue())


def write_records_csv(
    path: str | Path,
    records: Sequence[Mapping[str, Any]],
    first: Sequence[str] = (),
    exclude: Sequence[str] = (),
) -> Path:
    """Every field of every record as one CSV: the ``first`` columns in their order, then the
    other keys in first-seen order; keys in ``exclude`` are left out (e.g. per-step series)."""
    cols: dict[str, None] = dict.fromkeys(first)
    skip = set(exclude)
    for r in records:
        for k in r:
            if k not in skip:
                cols.setdefault(k, None)
    return write_csv(path, list(cols), ([r.get(k) for k in cols] for r in records))


@dataclass
class Table:
    """A table: raw values and how to show them.

    Attributes
    ----------
    title : short name, shown as "Table N: title"
    columns : header
    rows : raw values (floats keep full precision in the CSV)
    caption : one or two sentences under the title
    csv : file name of the CSV written beside a report (None: no CSV)
    formats : per-column format spec for floats (e.g. ``".4f"``), None for the default
    note : where the rest of the rows is, when the table shows only some of them
    """

    title: str
    columns: Sequence[str]
    rows: Sequence[Sequence[Any]]
    caption: str = ""
    csv: str | None = None
    formats: Sequence[str | None] | None = None
    note: str = ""
    key: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        for k, row in enumerate(self.rows):
            if len(row) != len(self.columns):
                raise InputError(
                    f"table '{self.title}': row {k} has {len(row)} values for "
                    f"{len(self.columns)} columns"
                )
        if self.formats is not None and len(self.formats) != len(self.columns):
            raise InputError(
                f"table '{self.title}': {len(self.formats)} formats for {len(self.columns)} columns"
            )

    def cells(self) -> list[list[str]]:
        """The rows as display strings (:func:`cell_text` with :attr:`formats`)."""
        fm = list(self.formats) if self.formats else [None] * len(self.columns)
        return [[cell_text(v, f) for v, f in zip(row, fm, strict=True)] for row in self.rows]

    def column(self, name: str) -> list[Any]:
        """The raw values of one column."""
        try:
            c = list(self.columns).index(name)
        except ValueError:
            raise InputError(f"table '{self.title}' has no column {name!r}") from None
        return [row[c] for row in self.rows]

    def write_csv(self, path: str | Path) -> Path:
        """This table's raw values as a CSV file."""
        return write_csv(path, self.columns, self.rows)

    def to_markdown(self) -> str:
        """Bold title, caption, then a pipe table of :meth:`cells` (for notebooks); ``|`` inside
        a cell is escaped and a cell stays on one line."""

        def row(cells: Sequence[str]) -> str:
            return (
                "| "
                + " | ".join(" ".join(str(c).split()).replace("|", "\\|") for c in cells)
                + " |"
            )

        title = self.title if self.title.endswith(".") else self.title + "."
        head = f"**{title}** {self.caption}".rstrip()
        body = [row(self.columns), "|" + "---|" * len(self.columns)]
        body += [row(r) for r in self.cells()]
        tail = f"\n\n{self.note}" if self.note else ""
        return head + "\n\n" + "\n".join(body) + tail


def as_table(obj: Any, default_title: str = "results") -> Table:
    """A :class:`Table` from a Table or a mapping of its fields."""
    if isinstance(obj, Table):
        return obj
    if isinstance(obj, Mapping):
        return Table(**{"title": default_title, **dict(obj)})
    raise InputError(f"cannot make a table of {type(obj).__name__}")
