"""What a section hands to its template: :class:`SectionContent`, plain data only.

A section computes through the layers below (lift, attitude, formation, simulate, controllers,
studies, bench) and returns a :class:`SectionContent`: its finding in plain sentences, named
values for the template's prose (already formatted as text), tables and figures. The template
(``templates/sections/<template>.typ``) decides where each goes; the look is
``templates/look.typ``. Nothing here knows about pages.

Examples
--------
>>> from trajopt.tables import Table
>>> c = SectionContent(findings=["Two plus two is four."])
>>> _ = c.add_table(Table("sums", ["a", "a + a"], [[2, 4]], key="sums"))
>>> c.to_json({})["tables"]["sums"]["cells"]
[['2', '4']]
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from trajopt.errors import InputError
from trajopt.jsonio import jsonable
from trajopt.report.config import ReportConfig
from trajopt.studies.result import FigureSpec
from trajopt.tables import Table

__all__ = ["Document", "Section", "SectionContent", "numeric_columns", "table_json"]


def numeric_columns(table: Table) -> list[bool]:
    """Per column: every present value is a number (set right-aligned)."""
    out = []
    for c in range(len(table.columns)):
        vals = [row[c] for row in table.rows if row[c] is not None]
        out.append(
            bool(vals)
            and all(
                isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)
                for v in vals
            )
        )
    return out


def table_json(table: Table) -> dict[str, Any]:
    """A table as its template reads it: display cells, header, caption, note."""
    return {
        "key": table.key,
        "title": table.title,
        "caption": table.caption,
        "note": table.note,
        "csv": table.csv or "",
        "columns": [str(c) for c in table.columns],
        "cells": table.cells(),
        "numeric": numeric_columns(table),
    }


@dataclass
class SectionContent:
    """The plain data of one report section.

    Attributes
    ----------
    template : the Typst function that sets it (``templates/sections/<template>.typ``, or
        ``"blocks"``: finding, tables, figures, paragraphs in order)
    findings : the section's answer in two or three plain sentences, one fact each
    data : named values the template prints (strings, numbers, lists; JSON-ready)
    tables : tables to set, each with a unique ``key``; a table with ``csv`` is also written
    figures : figures to draw as SVG, each with a unique ``key``
    text : further plain paragraphs
    csv_only : tables written as CSV beside the PDF and not set
    summary : JSON-ready numbers for ``report-summary.json``
    status : ``"ok"``, or ``"ok (...)"`` when part of the section's work failed
    """

    template: str = "blocks"
    findings: list[str] = field(default_factory=list)
    data: dict[str, Any] = field(default_factory=dict)
    tables: list[Table] = field(default_factory=list)
    figures: list[FigureSpec] = field(default_factory=list)
    text: list[str] = field(default_factory=list)
    csv_only: list[Table] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    status: str = "ok"

    def add_table(self, table: Table) -> Table:
        """Append a table to set (its ``key`` must be new and non-empty)."""
        if not table.key:
            raise InputError(f"table '{table.title}' needs a key to be set in a report")
        if any(t.key == table.key for t in self.tables):
            raise InputError(f"two tables with key {table.key!r}")
        self.tables.append(table)
        return table

    def add_figure(self, figure: FigureSpec) -> FigureSpec:
        """Append a figure (its ``key`` must be new)."""
        if any(f.key == figure.key for f in self.figures):
            raise InputError(f"two figures with key {figure.key!r}")
        self.figures.append(figure)
        return figure

    def csv_tables(self) -> list[Table]:
        """Every table with a CSV file name, set or not, in order."""
        return [t for t in (*self.tables, *self.csv_only) if t.csv]

    def to_json(self, figure_files: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
        """The data the template reads; ``figure_files[key]`` holds ``file`` and ``width_in``
        of each drawn figure."""
        figures = {
            f.key: {"key": f.key, "caption": f.caption, **figure_files[f.key]}
            for f in self.figures
            if f.key in figure_files
        }
        return {
            "template": self.template,
            "status": self.status,
            "findings": [str(s) for s in self.findings],
            "text": [str(s) for s in self.text],
            "data": jsonable(self.data, "str"),
            "tables": {t.key: table_json(t) for t in self.tables},
            "table_keys": [t.key for t in self.tables],
            "figures": figures,
            "figure_keys": list(figures),
        }


@dataclass(frozen=True)
class Section:
    """One section of a report: its heading and the function that computes it.

    ``run(cfg, out_dir)`` returns the section's :class:`SectionContent`; ``key`` names its
    figure files (default: made from the title).
    """

    title: str
    run: Callable[[ReportConfig, Path], SectionContent]
    key: str = ""

    @property
    def slug(self) -> str:
        text = self.key or self.title
        return "".join(c if c.isalnum() else "-" for c in text.lower()).strip("-")[:40]


class Document(NamedTuple):
    """One PDF: its file name, its title, its sections in order."""

    file: str
    title: str
    sections: Sequence[Section]
