"""The generated PDF reports: ``paper-reproduction.pdf`` and ``comparison.pdf``, typeset by Typst.

:func:`build` writes both PDFs and, beside them, one CSV file per table (the raw numbers, full
precision), the figures as SVG (``figures/``), the Typst sources with their data (``build/``)
and ``report-summary.json`` (configuration, per-section status, timings and results).

Layout of the package
---------------------
* :mod:`~trajopt.report.build`: orchestration (run the sections, write CSVs and the summary,
  typeset); :mod:`~trajopt.report.config`: :class:`ReportConfig`, :class:`ReportError`.
* :mod:`~trajopt.report.sections`: one module per section; each computes through the layers
  below (lift, attitude, formation, simulate, controllers, studies, bench) and returns a
  :class:`~trajopt.report.content.SectionContent` of plain data: its finding in plain
  sentences, named values, :class:`~trajopt.tables.Table` objects and
  :class:`~trajopt.studies.FigureSpec` figures. Adding a study section is one entry in
  ``sections.COMPARISON_SECTIONS``.
* ``templates/``: ``look.typ`` is the document's look, one template function (the Typst
  "Making a template" pattern: page, fonts, numbered sections, figures and tables, running
  header, title page, contents); ``sections/*.typ`` set each section's data with its prose and
  the paper's equations as Typst math; ``main.typ`` reads the data and joins them.
* ``errata.toml``: the errata table, data; :mod:`~trajopt.report.typeset` drives Typst.

How the data reaches Typst
--------------------------
As a JSON file in the build directory, read by Typst's ``json()`` (its path passed in
``sys_inputs``), not through a template engine such as Jinja. Strings from the data are then
Typst values and are set as text, never parsed as markup: a controller name, an error message
or a study's finding prints as written, with nothing to escape. The math and the prose live in
the ``.typ`` files, where Typst checks them; the numbers live in the JSON, where a user can
read them; and a PDF can be recompiled by hand from ``build/`` (:mod:`~trajopt.report.typeset`).

Examples
--------
>>> from trajopt.report import ReportConfig, controller_table, PRINTED_Z1
>>> ReportConfig.make(quick=True).horizon
3
>>> PRINTED_Z1.shape
(4, 4)
"""

from trajopt.report.build import DOCUMENTS, build, git_commit, run_section, typeset_sections
from trajopt.report.config import PAPER_TITLE, ReportConfig, ReportError
from trajopt.report.content import Document, Section, SectionContent
from trajopt.report.sections import COMPARISON_SECTIONS, PAPER_SECTIONS
from trajopt.report.sections.formation import (
    CONTROLLER_COLUMNS,
    Run,
    controller_table,
    run_controllers,
)
from trajopt.report.sections.lift import PRINTED_R1, PRINTED_Z1
from trajopt.report.sections.study import study_content, study_section
from trajopt.tables import Table

__all__ = [
    "COMPARISON_SECTIONS",
    "CONTROLLER_COLUMNS",
    "DOCUMENTS",
    "Document",
    "PAPER_SECTIONS",
    "PAPER_TITLE",
    "PRINTED_R1",
    "PRINTED_Z1",
    "ReportConfig",
    "ReportError",
    "Run",
    "Section",
    "SectionContent",
    "Table",
    "build",
    "controller_table",
    "git_commit",
    "run_controllers",
    "run_section",
    "study_content",
    "study_section",
    "typeset_sections",
]
