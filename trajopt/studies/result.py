"""What a study returns: :class:`StudyResult`, read by the reports, notebooks and the CLI.

A study computes and returns plain data; it never lays out a page. The report sets ``findings``
first (two or three plain sentences, one fact each), then ``tables`` and ``figures``, then
``text``; ``csv_only`` tables (one row per run, say) are written beside the PDF and not set on
the page, and a shown table's ``note`` says where the rest is.
"""

from __future__ import annotations

import io
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trajopt.errors import InputError
from trajopt.jsonio import atomic_write_text, write_json
from trajopt.tables import Table

__all__ = ["FigureSpec", "StudyResult"]


@dataclass(frozen=True)
class FigureSpec:
    """A figure a study asks for: ``draw(fig)`` draws onto an empty matplotlib Figure of
    ``size`` inches (vector graphics in the reports); ``key`` names its file."""

    key: str
    draw: Callable[[Any], None]
    caption: str
    size: tuple[float, float] = (6.5, 4.2)

    def render(self):
        """A new matplotlib Figure with this figure drawn on it."""
        from matplotlib.figure import Figure

        fig = Figure(figsize=self.size)
        self.draw(fig)
        return fig


@dataclass
class StudyResult:
    """A study's results, by attribute.

    Attributes
    ----------
    name : short key (``"horizon"``, ``"monte_carlo"``, ...)
    title : section title
    findings : the measured answer in two or three plain sentences
    text : further paragraphs: design, budgets, where the run files are
    config : settings used, ``{name: value}``
    tables : tables to show (:class:`~trajopt.tables.Table`, each with a ``key``)
    figures : :class:`FigureSpec` list
    csv_only : full tables written as CSV only (one row per run)
    summary : JSON-ready numbers (``runs``, ``computed``, ``skipped``, ``failed_runs``, ...)
    """

    name: str
    title: str
    findings: list[str] = field(default_factory=list)
    text: list[str] = field(default_factory=list)
    config: dict[str, Any] = field(default_factory=dict)
    tables: list[Table] = field(default_factory=list)
    figures: list[FigureSpec] = field(default_factory=list)
    csv_only: list[Table] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)

    def table(self, key: str) -> Table:
        """The table (shown or CSV-only) whose ``key`` is ``key``."""
        for t in (*self.tables, *self.csv_only):
            if t.key == key:
                return t
        known = ", ".join(t.key for t in (*self.tables, *self.csv_only)) or "none"
        raise InputError(f"study '{self.name}' has no table {key!r} (tables: {known})")

    @property
    def failed_runs(self) -> int:
        return int(self.summary.get("failed_runs") or 0)

    def to_dict(self) -> dict[str, Any]:
        """Everything but the figures' drawing code, as JSON values: name, title, findings,
        text, config, summary, and per table its key, title, CSV file and whether it is shown."""
        return {
            "name": self.name,
            "title": self.title,
            "findings": list(self.findings),
            "text": list(self.text),
            "config": dict(self.config),
            "summary": dict(self.summary),
            "tables": [
                {"key": t.key, "title": t.title, "csv": _csv_name(t), "shown": shown}
                for t, shown in [
                    *((t, True) for t in self.tables),
                    *((t, False) for t in self.csv_only),
                ]
            ],
            "figures": [{"key": f.key, "caption": f.caption} for f in self.figures],
        }

    def save(self, out_dir: str | Path, figures: bool = True) -> list[Path]:
        """Write every table as CSV, ``result.json`` (:meth:`to_dict`) and, with ``figures``,
        every figure as SVG into ``out_dir``; return the paths written."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = [t.write_csv(out / _csv_name(t)) for t in (*self.tables, *self.csv_only)]
        if figures:
            for f in self.figures:
                buf = io.StringIO()
                f.render().savefig(buf, format="svg")
                paths.append(atomic_write_text(out / f"{_safe(f.key)}.svg", buf.getvalue()))
        paths.append(write_json(out / "result.json", self.to_dict()))
        return paths


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "_", name) or "table"


def _csv_name(t: Table) -> str:
    return t.csv or f"{_safe(t.key or t.title)}.csv"
