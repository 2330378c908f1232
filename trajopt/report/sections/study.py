"""Comparison sections that set a study's :class:`~trajopt.studies.StudyResult`.

A study computes and returns its results; :func:`study_content` hands them to the ``study``
template unchanged (findings first, then its settings, tables, figures and paragraphs; its
CSV-only tables are written beside the PDF). :func:`study_section` makes the report section of a
study function of :mod:`trajopt.studies`, so adding a study to ``comparison.pdf`` is one entry
in :data:`trajopt.report.sections.COMPARISON_SECTIONS`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from trajopt.report.config import ReportConfig
from trajopt.report.content import Section, SectionContent
from trajopt.studies.result import StudyResult
from trajopt.tables import Table

__all__ = ["study_content", "study_section"]


def study_content(result: StudyResult) -> SectionContent:
    """The section content of a study's result; status ``"ok (K runs raised)"`` when some of
    its runs raised, so that the title page never calls such a study plainly ok."""
    c = SectionContent(template="study", findings=list(result.findings), text=list(result.text))
    if result.config:
        rows = [
            [str(k), v if isinstance(v, int | float) else str(v)] for k, v in result.config.items()
        ]
        c.add_table(
            Table(f"Settings of the {result.title}", ["setting", "value"], rows, key="settings")
        )
    for k, t in enumerate(result.tables):
        key = t.key or (t.csv or f"table{k + 1}").removesuffix(".csv")
        c.add_table(t if t.key else dataclasses.replace(t, key=key))
    for f in result.figures:
        c.add_figure(f)
    c.csv_only = [t for t in result.csv_only if t.csv]
    c.data = {"csv_files": [t.csv for t in c.csv_tables()]}
    c.summary = dict(result.summary)
    n = result.failed_runs
    c.status = "ok" if n == 0 else f"ok ({n} runs raised)"
    return c


def study_section(title: str, study: str, key: str = "") -> Section:
    """The report section of ``trajopt.studies.<study>(cfg, out_dir=out_dir)``."""

    def run(cfg: ReportConfig, out_dir: Path) -> SectionContent:
        from trajopt import studies

        # run files beside the report (<out>/studies/<name>/runs): an interrupted report resumes
        return study_content(getattr(studies, study)(cfg, out_dir=out_dir))

    run.__doc__ = f"The section of :func:`trajopt.studies.{study}`."
    return Section(title, run, key or study)
