"""The generated PDF reports: ``paper-reproduction.pdf`` and ``comparison.pdf`` (issue 5, item 4).

:func:`build` writes both PDFs and, beside them, one CSV file per table (the raw numbers, full
precision) and ``report-summary.json`` (configuration, per-section status, timings and results).

Structure
---------
A report is a list of sections (:data:`PAPER_SECTIONS`, :data:`COMPARISON_SECTIONS`). A section
is a function ``section_xxx(pdf, cfg, out_dir) -> dict``: ``pdf`` is a :class:`Document` (a page
layout engine over matplotlib: :meth:`Document.paragraph`, :meth:`Document.table`,
:meth:`Document.figure`, ...), ``cfg`` the :class:`ReportConfig`, and the returned dict is stored
in the summary. To add a section, write such a function and append ``Section(title, function)`` to
the list of its PDF. A section that raises gets a page saying so with the traceback, the other
sections still run, and :func:`build` raises :class:`ReportError` after writing everything: a
broken section is never silent.

The studies of ``comparison.pdf`` come from :mod:`trajopt.studies`: ``horizon_study(cfg)`` and
``monte_carlo(cfg)`` each return a mapping (or an object with these attributes), every key
optional:

* ``"text"``: a string or a list of paragraphs (say here which grids, budgets and team sizes were
  chosen);
* ``"config"``: a mapping of the settings used, set as a two-column table;
* ``"tables"``: :class:`Table` objects, or mappings with the fields of :class:`Table`, or pandas
  DataFrames (``df.attrs`` may hold ``title``, ``caption``, ``csv``);
* ``"figures"``: each a :class:`~matplotlib.figure.Figure`, a callable ``draw(subfigure)`` (drawn
  as vector graphics on the page), or a pair ``(figure_or_callable, caption)``;
* ``"summary"``: JSON-serialisable numbers copied into ``report-summary.json``.

The performance page is :func:`trajopt.bench.section_performance`.
"""

from __future__ import annotations

import datetime
import io
import os
import platform
import subprocess
import time
import traceback
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure, SubFigure
from numpy.typing import NDArray

import trajopt
from trajopt.jsonio import write_json
from trajopt.provenance import blas_threads
from trajopt.studies.result import StudyResult
from trajopt.sweep import SweepInterrupted
from trajopt.tables import Table, as_table, cell_text, write_csv

Array = NDArray[np.float64]

PAPER_TITLE = "Convex Optimization of Bearing Formation Control of Rigid bodies on Lie Group"

# --------------------------------------------------------------------------- the paper's numbers
#: The optimal lift of agent 1 printed in the paper's Section V.
PRINTED_Z1 = np.array(
    [
        [0.7011, 0.1899, -0.3764, 0.1783],
        [0.1899, 0.0515, -0.1020, 0.0483],
        [-0.3764, -0.1020, 0.2021, -0.0957],
        [0.1783, 0.0483, -0.0957, 0.0453],
    ]
)
#: The rotation ``R*_1 = A(Z*_1)`` printed in the paper's Section V.
PRINTED_R1 = np.array(
    [
        [0.4930, 0.6562, -0.5713],
        [-0.8494, 0.5052, -0.1526],
        [0.1885, 0.5605, 0.8064],
    ]
)


class ReportError(RuntimeError):
    """One or more report sections failed (the PDFs are written nonetheless)."""


# ---------------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class ReportConfig:
    """What a report run computes. :meth:`make` gives the quick and the full settings.

    Attributes
    ----------
    quick : small settings (tests, ``--quick``) instead of the full ones
    seed : seed of the scenarios (``paper(seed)``, ``paper_rigid(seed)``) and random instances
    steps : closed-loop steps of the formation-control runs
    horizon : horizon of ``mpc`` and ``ipopt`` in the formation-control section
    controllers : controller names (``trajopt.controllers.CONTROLLERS``) run in that section
    lemma_instances : random instances of the Lemma 1 check
    stop_tol : a run stops once its bearing error is below this (None: always ``steps``)
    progress : show tqdm progress bars
    jobs : parallel workers the studies may use (None: the studies decide)
    """

    quick: bool
    seed: int = 0
    steps: int = 300
    horizon: int = 10
    controllers: tuple[str, ...] = ("greedy", "mpc", "ipopt", "gradient", "lqr")
    lemma_instances: int = 200
    stop_tol: float | None = 1e-10
    progress: bool = True
    jobs: int | None = None

    @classmethod
    def make(cls, quick: bool, progress: bool = True, **overrides: Any) -> ReportConfig:
        """The standard quick (``steps=40, horizon=3, 20 instances``) or full configuration."""
        base: dict[str, Any] = (
            {"steps": 40, "horizon": 3, "lemma_instances": 20}
            if quick
            else {"steps": 300, "horizon": 10, "lemma_instances": 200}
        )
        base.update(overrides)
        return cls(quick=bool(quick), progress=progress, **base)

    def rows(self) -> list[tuple[str, str]]:
        return [
            ("mode", "quick" if self.quick else "full"),
            ("seed", str(self.seed)),
            ("closed-loop steps", str(self.steps)),
            ("MPC / IPOPT horizon H", str(self.horizon)),
            ("early stop when bearing error <", _fmt(self.stop_tol)),
            ("controllers requested", ", ".join(self.controllers)),
            ("Lemma 1 random instances", str(self.lemma_instances)),
            (
                "parallel jobs for studies",
                "studies decide" if self.jobs is None else str(self.jobs),
            ),
        ]


_fmt = cell_text


# ------------------------------------------------------------------------------ page layout engine
PAGE_W, PAGE_H = 8.27, 11.69  # A4 portrait, inches
MARGIN_X, MARGIN_TOP, MARGIN_BOTTOM = 0.75, 0.7, 0.75
BODY_SIZE = 9.0
TEXT_W = PAGE_W - 2 * MARGIN_X
FONT_FAMILY = "DejaVu Sans"


@cache
def _font(bold: bool):
    from matplotlib import font_manager, ft2font

    path = font_manager.findfont(
        font_manager.FontProperties(family=FONT_FAMILY, weight="bold" if bold else "normal")
    )
    return ft2font.FT2Font(path)


@cache
def _word_width(word: str, size: float, bold: bool) -> float:
    from matplotlib import ft2font

    f = _font(bold)
    f.set_size(size, 72)
    flags = getattr(getattr(ft2font, "LoadFlags", None), "NO_HINTING", None)
    if flags is None:
        flags = ft2font.LOAD_NO_HINTING
    f.set_text(word, 0.0, flags=flags)
    w, _ = f.get_width_height()
    return w / 64.0 / 72.0


def text_width(s: str, size: float, bold: bool = False) -> float:
    """Width in inches of one line of text in the report font (word widths plus spaces)."""
    if not s:
        return 0.0
    words = s.split(" ")
    space = _word_width("a a", size, bold) - 2 * _word_width("a", size, bold)
    return sum(_word_width(w, size, bold) for w in words if w) + space * (len(words) - 1)


def wrap(text: str, width: float, size: float, bold: bool = False) -> list[str]:
    """Greedy word wrap of ``text`` (newlines kept) to ``width`` inches."""
    lines: list[str] = []
    for para in str(text).split("\n"):
        words = para.split(" ")
        line = ""
        for word in words:
            cand = word if not line else f"{line} {word}"
            if text_width(cand, size, bold) <= width or not line:
                line = cand
            else:
                lines.append(line)
                line = word
            while text_width(line, size, bold) > width and len(line) > 1:  # over-long word
                cut = len(line)
                while cut > 1 and text_width(line[:cut], size, bold) > width:
                    cut -= 1
                lines.append(line[:cut])
                line = line[cut:]
        lines.append(line)
    return lines


def _line_h(size: float) -> float:
    return size * 1.32 / 72.0


@dataclass
class _Page:
    fig: Figure
    y: float  # cursor, inches from the bottom
    section: str


@dataclass
class _SectionMark:
    number: int
    title: str
    page: int


class Document:
    """Pages of one PDF laid out top to bottom; written by :meth:`save` after a title page.

    Figures are numbered "Figure N", tables "Table N", sections "N."; every block that does not
    fit on the current page starts a new one (tables continue across pages, header repeated).
    """

    def __init__(self, title: str, out_dir: Path) -> None:
        self.title = title
        self.out_dir = Path(out_dir)
        self.pages: list[_Page] = []
        self.sections: list[_SectionMark] = []
        self.csv_files: list[Path] = []
        self.n_figures = 0
        self.n_tables = 0
        self._section = ""

    # ----------------------------------------------------------------------- pages and cursor
    @property
    def page(self) -> _Page:
        if not self.pages:
            self.new_page()
        return self.pages[-1]

    def new_page(self, continued: bool = True) -> _Page:
        fig = Figure(figsize=(PAGE_W, PAGE_H))
        page = _Page(fig=fig, y=PAGE_H - MARGIN_TOP, section=self._section)
        self.pages.append(page)
        if continued and self._section:
            self._text_line(page, f"{self._section} (continued)", 8.0, color="0.45")
            page.y -= 0.1
        return page

    def _room(self) -> float:
        return self.page.y - MARGIN_BOTTOM

    def ensure(self, height: float) -> _Page:
        """The current page if ``height`` inches fit on it, else a new page."""
        if self._room() < height:
            self.new_page()
        return self.page

    def space(self, height: float = 0.12) -> None:
        self.page.y -= height

    def _text_line(
        self, page: _Page, s: str, size: float, bold: bool = False, color: str = "black"
    ) -> None:
        page.y -= _line_h(size)
        page.fig.text(
            MARGIN_X / PAGE_W,
            (page.y + 0.25 * _line_h(size)) / PAGE_H,
            s,
            fontsize=size,
            fontweight="bold" if bold else "normal",
            family=FONT_FAMILY,
            color=color,
            parse_math=False,
        )

    # ------------------------------------------------------------------------------- blocks
    def start_section(self, title: str) -> int:
        """A new page headed "N. title"; returns N."""
        number = len(self.sections) + 1
        self._section = f"{number}. {title}"
        page = self.new_page(continued=False)
        self.sections.append(_SectionMark(number, title, len(self.pages)))
        self._text_line(page, self._section, 15.0, bold=True)
        page.y -= 0.15
        return number

    def heading(self, text: str) -> None:
        """A subheading, kept with at least 1.5 inches of what follows."""
        self.ensure(1.5 + _line_h(11.0))
        self.space(0.08)
        self._text_line(self.page, text, 11.0, bold=True)
        self.space(0.05)

    def paragraph(self, text: str | Sequence[str], size: float = BODY_SIZE) -> None:
        """Wrapped text; a list is several paragraphs. Breaks across pages line by line."""
        paras = [text] if isinstance(text, str) else list(text)
        for para in paras:
            for line in wrap(para, TEXT_W, size):
                self.ensure(_line_h(size))
                self._text_line(self.page, line, size)
            self.space(0.07)

    def csv(self, name: str, columns: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
        """Write ``out_dir/name`` (not shown in the PDF) and remember it."""
        path = write_csv(self.out_dir / name, columns, rows)
        if path not in self.csv_files:
            self.csv_files.append(path)
        return path

    def table(self, table: Table) -> int:
        """Set a table (caption above, "Table N: ..."); writes its CSV if ``table.csv``."""
        self.n_tables += 1
        number = self.n_tables
        if table.csv:
            self.csv(table.csv, table.columns, table.rows)
        fs = 8.0 if len(table.columns) <= 6 else 6.5
        header = [str(c) for c in table.columns]
        body = table.cells()
        widths, fs = _column_widths([header, *body], TEXT_W, fs)
        pad = 0.05
        wrapped = [
            [
                wrap(cell, w - 2 * pad, fs, bold=(r == 0))
                for cell, w in zip(row, widths, strict=True)
            ]
            for r, row in enumerate([header, *body])
        ]
        row_h = [max(len(c) for c in row) * _line_h(fs) + 0.06 for row in wrapped]
        caption = f"Table {number}: {table.title}." + (f" {table.caption}" if table.caption else "")
        cap_lines = wrap(caption, TEXT_W, BODY_SIZE - 0.5)
        cap_h = len(cap_lines) * _line_h(BODY_SIZE - 0.5) + 0.06
        first = min(len(wrapped) - 1, 3)
        self.ensure(cap_h + sum(row_h[: first + 1]))
        for line in cap_lines:
            self._text_line(self.page, line, BODY_SIZE - 0.5)
        self.space(0.06)
        r = 1  # next body row to set
        fresh = False  # the current page holds nothing of this table yet but its heading
        while True:
            room = self._room()
            chunk = [0]
            used = row_h[0]
            while r < len(wrapped) and (used + row_h[r] <= room or (fresh and len(chunk) == 1)):
                chunk.append(r)  # on a fresh page one row always goes, however tall
                used += row_h[r]
                r += 1
            if len(chunk) == 1 and r < len(wrapped):  # not even one row fits here
                self._continue_table(number)
                fresh = True
                continue
            self._draw_table(
                self.page, [wrapped[k] for k in chunk], [row_h[k] for k in chunk], widths, fs, table
            )
            if r >= len(wrapped):
                break
            self._continue_table(number)
            fresh = True
        self.space(0.18)
        return number

    def _continue_table(self, number: int) -> None:
        self.new_page()
        self._text_line(self.page, f"Table {number} (continued)", BODY_SIZE - 0.5)
        self.space(0.04)

    def _draw_table(
        self,
        page: _Page,
        rows: list[list[list[str]]],
        heights: list[float],
        widths: list[float],
        fs: float,
        table: Table,
    ) -> None:
        total_h = sum(heights)
        total_w = sum(widths)
        ax = page.fig.add_axes(
            (MARGIN_X / PAGE_W, (page.y - total_h) / PAGE_H, total_w / PAGE_W, total_h / PAGE_H)
        )
        ax.axis("off")
        text = [["\n".join(c) for c in row] for row in rows]
        numeric = [_is_numeric_column(table, c) for c in range(len(widths))]
        tab = ax.table(
            cellText=text,
            cellLoc="left",
            colWidths=[w / total_w for w in widths],
            bbox=(0.0, 0.0, 1.0, 1.0),
        )
        tab.auto_set_font_size(False)
        tab.set_fontsize(fs)
        for (r, c), cell in tab.get_celld().items():
            cell.set_height(heights[r] / total_h)
            cell.PAD = 0.05 / widths[c]
            txt = cell.get_text()
            txt.set_parse_math(False)
            txt.set_family(FONT_FAMILY)
            cell.set_linewidth(0.4)
            cell.set_edgecolor("0.6")
            if numeric[c] and r > 0:
                cell._loc = "right"
                txt.set_horizontalalignment("right")
            if r == 0:
                txt.set_fontweight("bold")
                cell.set_facecolor("0.9")
        page.y -= total_h

    def figure(
        self,
        draw: Callable[[SubFigure], Any] | Figure,
        caption: str,
        height: float = 4.5,
        width: float = TEXT_W,
    ) -> int:
        """A numbered figure with its caption below ("Figure N: caption").

        ``draw`` is called with a subfigure of ``width x height`` inches (vector output); a ready
        :class:`Figure` is rasterised at 200 dpi and scaled to fit instead.
        """
        self.n_figures += 1
        number = self.n_figures
        cap = f"Figure {number}: {caption}"
        cap_lines = wrap(cap, TEXT_W, BODY_SIZE - 0.5)
        cap_h = len(cap_lines) * _line_h(BODY_SIZE - 0.5) + 0.1
        if isinstance(draw, Figure):
            fw, fh = draw.get_size_inches()
            scale = min(1.0, width / fw, (PAGE_H - MARGIN_TOP - MARGIN_BOTTOM - 0.6 - cap_h) / fh)
            width, height = fw * scale, fh * scale
        height = min(height, PAGE_H - MARGIN_TOP - MARGIN_BOTTOM - 0.4 - cap_h)
        page = self.ensure(height + cap_h)
        x0 = MARGIN_X + 0.5 * (TEXT_W - width)
        rect = (x0 / PAGE_W, (page.y - height) / PAGE_H, width / PAGE_W, height / PAGE_H)
        if isinstance(draw, Figure):
            buf = io.BytesIO()
            draw.savefig(buf, format="png", dpi=200)
            buf.seek(0)
            import matplotlib.image as mpimg

            ax = page.fig.add_axes(rect)
            ax.imshow(mpimg.imread(buf), interpolation="antialiased")
            ax.axis("off")
        else:
            # a SubFigure is placed by the ratios of its gridspec (not by left/right/top/bottom)
            x, yb, w, h = rect
            gs = page.fig.add_gridspec(
                3,
                3,
                width_ratios=[x, w, max(1e-6, 1 - x - w)],
                height_ratios=[max(1e-6, 1 - yb - h), h, max(1e-6, yb)],
                left=0,
                right=1,
                bottom=0,
                top=1,
                wspace=0,
                hspace=0,
            )
            sub = page.fig.add_subfigure(gs[1, 1])
            draw(sub)
        page.y -= height + 0.05
        for line in cap_lines:
            self._text_line(page, line, BODY_SIZE - 0.5)
        self.space(0.2)
        return number

    def error(self, title: str, exc: BaseException) -> None:
        """A clearly marked failure notice with the traceback."""
        self.heading(f"FAILED: {title}")
        tb = "".join(traceback.format_exception(exc))[-3000:]
        self.paragraph(f"{type(exc).__name__}: {exc}")
        for line in tb.splitlines()[-40:]:
            for piece in wrap(line, TEXT_W, 6.5):
                self.ensure(_line_h(6.5))
                self._text_line(self.page, piece, 6.5, color="darkred")

    # ------------------------------------------------------------------------------ output
    def save(self, path: Path, title_page: Callable[[Figure], None], metadata: dict) -> Path:
        """Write the title page then every page, with running footers, to ``path``."""
        from matplotlib import rc_context
        from matplotlib.backends.backend_pdf import PdfPages

        first = Figure(figsize=(PAGE_W, PAGE_H))
        title_page(first)
        figs = [first] + [p.fig for p in self.pages]
        total = len(figs)
        tmp = path.with_name(path.name + ".tmp.pdf")
        try:
            with rc_context({"pdf.fonttype": 42}), PdfPages(tmp, metadata=metadata) as pdf:
                for k, fig in enumerate(figs, start=1):
                    fig.text(
                        0.5,
                        0.35 / PAGE_H,
                        f"trajopt {trajopt.__version__} - {self.title} - page {k} of {total}",
                        ha="center",
                        fontsize=7,
                        color="0.4",
                        family=FONT_FAMILY,
                    )
                    pdf.savefig(fig)
            tmp.replace(path)
        except BaseException:  # never leave a half-written PDF beside the old one
            tmp.unlink(missing_ok=True)
            raise
        return path


def _is_numeric_column(table: Table, c: int) -> bool:
    vals = [row[c] for row in table.rows if row[c] is not None]
    return bool(vals) and all(
        isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)
        for v in vals
    )


def _column_widths(rows: list[list[str]], total: float, fs: float) -> tuple[list[float], float]:
    """Column widths (inches) fitting ``total``: natural widths, shrunk by wrapping long cells."""
    pad = 0.12
    ncol = len(rows[0])
    while True:
        natural = [
            max(
                max((text_width(line, fs, r == 0) for line in row[c].split("\n")), default=0)
                for r, row in enumerate(rows)
            )
            + pad
            for c in range(ncol)
        ]
        longest_word = [
            max(
                max(
                    (text_width(w, fs, r == 0) for w in row[c].replace("\n", " ").split(" ")),
                    default=0,
                )
                for r, row in enumerate(rows)
            )
            + pad
            for c in range(ncol)
        ]
        floor = [min(n, max(lw, 0.45)) for n, lw in zip(natural, longest_word, strict=True)]
        if sum(natural) <= total:
            stretch = min(1.5, total / sum(natural))
            return [n * stretch for n in natural], fs
        if sum(floor) <= total or fs <= 6.0:
            extra = total - sum(floor)
            want = [n - f for n, f in zip(natural, floor, strict=True)]
            share = extra / sum(want) if sum(want) > 0 else 0.0
            widths = [f + w * max(share, 0.0) for f, w in zip(floor, want, strict=True)]
            scale = min(1.0, total / sum(widths))
            return [w * scale for w in widths], fs
        fs -= 0.5


# ------------------------------------------------------------------------------------ sections
@dataclass(frozen=True)
class Section:
    """One section of a report: its heading and the function that writes it."""

    title: str
    run: Callable[[Document, ReportConfig, Path], dict]


def _quiet_scenarios(cfg: ReportConfig):
    from trajopt import scenario

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", scenario.NonRigidWarning)
        return scenario.paper(cfg.seed), scenario.paper_rigid(cfg.seed)


def _progress(it: Iterable, cfg: ReportConfig, desc: str, total: int | None = None):
    if not cfg.progress:
        return it
    from tqdm.auto import tqdm

    return tqdm(it, desc=desc, total=total, leave=False)


# -------------------------------------------------------------------- (a) lift and printed table
def section_lift(pdf: Document, cfg: ReportConfig, out_dir: Path) -> dict:
    """The printed ``Z*_1 -> R*_1`` table of Section V; the facts of the lift (eqs. (26)-(29))."""
    from trajopt import lie, lift

    AZ = lift.project(PRINTED_Z1)
    diff = np.abs(AZ - PRINTED_R1)
    worst = np.unravel_index(int(np.argmax(diff)), diff.shape)
    eig = np.linalg.eigvalsh(PRINTED_Z1)[::-1]
    pdf.paragraph(
        [
            "Section V of the paper prints one number table: the optimal lift Z*_1 of agent 1 "
            "(the 4 x 4 solution of the SDP of eq. (16)) and its projection R*_1 = A(Z*_1). We "
            "rebuild the matrices A_ij of eq. (26) exactly as printed (trajopt.lift.basis: "
            "P_e, lambda_i, rho_j from sigma_0, sigma_1, sigma_2) and evaluate A(Z*_1) with "
            "trajopt.lift.project, entry by entry <A_ij, Z*_1> (eq. (5-62)).",
            f"Result: the computed A(Z*_1) matches the printed R*_1 in every entry; the largest "
            f"difference is {diff.max():.2e} at entry ({worst[0] + 1}, {worst[1] + 1}), the size "
            f"of the rounding of the printed 4-digit Z*_1. Z*_1 is rank one up to rounding: its "
            f"top eigenvalue is {eig[0]:.5f} and the others are below {np.abs(eig[1:]).max():.1e} "
            f"in magnitude, as Lemma 1 predicts for an optimal lift.",
        ]
    )
    pdf.table(
        Table(
            "The paper's printed Z*_1 (Section V) and its eigenvalues",
            ["row", "col 1", "col 2", "col 3", "col 4", "eigenvalue (desc.)"],
            [[i + 1, *PRINTED_Z1[i], eig[i]] for i in range(4)],
            formats=[None, ".4f", ".4f", ".4f", ".4f", ".3e"],
            csv="printed_z1.csv",
        )
    )
    rows = [
        [f"({i + 1},{j + 1})", PRINTED_R1[i, j], AZ[i, j], AZ[i, j] - PRINTED_R1[i, j], diff[i, j]]
        for i in range(3)
        for j in range(3)
    ]
    pdf.table(
        Table(
            "Printed R*_1 against the computed A(Z*_1), entry by entry",
            ["entry", "printed R*_1", "computed A(Z*_1)", "computed - printed", "|difference|"],
            rows,
            caption=f"Largest |difference|: {diff.max():.2e}.",
            formats=[None, ".4f", ".6f", ".2e", ".2e"],
            csv="printed_table.csv",
        )
    )
    orth = float(np.linalg.norm(AZ.T @ AZ - np.eye(3)))
    angle = float(np.degrees(lie.geodesic_distance(lie.project_to_so3(AZ), PRINTED_R1)))
    pdf.table(
        Table(
            "Checks on the printed pair",
            ["quantity", "value"],
            [
                ["max |A(Z*_1) - R*_1| over the 9 entries", float(diff.max())],
                ["tr Z*_1 (should be 1)", float(np.trace(PRINTED_Z1))],
                [
                    "lambda_1 / (sum of |lambda|) of Z*_1 (1 = rank one)",
                    float(eig[0] / np.abs(eig).sum()),
                ],
                ["|A(Z*_1)^T A(Z*_1) - I|_F (distance from orthogonality)", orth],
                ["det A(Z*_1)", float(np.linalg.det(AZ))],
                [
                    "|R*_1^T R*_1 - I|_F of the printed R*_1",
                    float(np.linalg.norm(PRINTED_R1.T @ PRINTED_R1 - np.eye(3))),
                ],
                ["angle between nearest rotation to A(Z*_1) and R*_1 (deg)", angle],
            ],
            csv="printed_checks.csv",
        )
    )
    facts = _lift_facts(np.random.default_rng(cfg.seed + 7))
    pdf.heading("Facts of the lift, checked numerically")
    pdf.paragraph(
        "The paper states the size of A_ij as S^(2^(n-2)) (a typo: P_e has 2^(n-1) columns, so "
        "A_ij is 2^(n-1) x 2^(n-1), 4 x 4 for SO(3), which is also the size of the printed "
        "Z*_1). Each row below is measured on the matrices built as printed."
    )
    pdf.table(
        Table(
            "Properties of the A_ij of eq. (26)",
            ["property", "n", "measured", "tolerance", "holds"],
            facts,
            csv="lift_facts.csv",
        )
    )
    return {
        "max_difference": float(diff.max()),
        "worst_entry": [int(worst[0]) + 1, int(worst[1]) + 1],
        "z1_eigenvalues": eig.tolist(),
        "lift_facts_hold": all(bool(r[-1]) for r in facts),
    }


def _lift_facts(rng: np.random.Generator) -> list[list[Any]]:
    from trajopt import lie, lift

    rows: list[list[Any]] = []
    A3 = lift.basis(3)
    rows.append(
        [
            "size of A_ij: 2^(n-1) x 2^(n-1) (printed: 2^(n-2))",
            3,
            f"{A3.shape[2]} x {A3.shape[3]}",
            "exact",
            A3.shape[2:] == (4, 4),
        ]
    )
    for n in (2, 3, 4, 5):
        A = lift.basis(n)
        sym = float(np.abs(A - np.swapaxes(A, -1, -2)).max())
        tr = float(np.abs(np.trace(A, axis1=-2, axis2=-1)).max())
        rows.append(["every A_ij symmetric: max |A_ij - A_ij^T|", n, sym, 1e-12, sym <= 1e-12])
        rows.append(["every A_ij traceless: max |tr A_ij|", n, tr, 1e-12, tr <= 1e-12])
    for n in (3, 4, 5):
        Y = rng.standard_normal((20, n, n))
        err = float(np.abs(lift.project(lift.adjoint(Y)) - 2 ** (n - 1) * Y).max())
        rows.append(
            [
                f"A(A^dagger(Y)) = {2 ** (n - 1)} Y (i.e. A A^dagger = 2^(n-1) I), 20 random Y",
                n,
                err,
                1e-10,
                err <= 1e-10,
            ]
        )
    Y = rng.standard_normal((20, 2, 2))
    P = 0.5 * np.stack([Y[:, 0, 0] + Y[:, 1, 1], Y[:, 1, 0] - Y[:, 0, 1]], axis=-1)
    proj = np.stack([np.stack([P[:, 0], -P[:, 1]], -1), np.stack([P[:, 1], P[:, 0]], -1)], -2)
    err = float(np.abs(lift.project(lift.adjoint(Y)) - 4 * proj).max())
    rows.append(["A A^dagger = 4 x projection onto [[a,-b],[b,a]]", 2, err, 1e-10, err <= 1e-10])
    q = rng.standard_normal((500, 4))
    R = lift.rotation_from_unit_vector(q)
    orth = float(lie.orthogonality_error(R).max())
    det = float(np.abs(np.linalg.det(R) - 1).max())
    rows.append(
        [
            "rank-one trace-one Z = q q^T maps into SO(3): max |R^T R - I| (500 q)",
            3,
            orth,
            1e-12,
            orth <= 1e-12,
        ]
    )
    rows.append(["... and max |det R - 1|", 3, det, 1e-12, det <= 1e-12])
    q8 = rng.standard_normal((200, 8))
    q8 /= np.linalg.norm(q8, axis=1, keepdims=True)
    R4 = lift.project(q8[:, :, None] * q8[:, None, :])
    orth4 = float(
        np.median(np.linalg.norm(np.swapaxes(R4, -1, -2) @ R4 - np.eye(4), axis=(-2, -1)))
    )
    rows.append(
        [
            "rank-one points do NOT map into SO(4): median |R^T R - I| (200 q)",
            4,
            orth4,
            "> 1e-3",
            orth4 > 1e-3,
        ]
    )
    X = rng.standard_normal((50, 3, 3))
    inv = float(np.abs(lift.project(lift.lift_of(X)) - X).max())
    rows.append(
        ["lift_of inverts project: max |A(L(X)) - X| (50 random X)", 3, inv, 1e-12, inv <= 1e-12]
    )
    refl = float(lift.conv_so3_margin(np.diag([1.0, 1.0, -1.0])))
    rows.append(
        ["reflection diag(1,1,-1) outside conv(SO(3)): lambda_min L(X)", 3, refl, "< 0", refl < 0]
    )
    mean = lie.random_rotation(rng, 5).mean(axis=0)
    inside = float(lift.conv_so3_margin(mean))
    rows.append(
        [
            "average of 5 rotations inside conv(SO(3)): lambda_min L(X)",
            3,
            inside,
            ">= 0",
            inside >= 0,
        ]
    )
    return rows


# ----------------------------------------------------------------------------------- (b) Lemma 1
def _random_cost(rng: np.random.Generator, k: int) -> tuple[str, Array]:
    from trajopt import attitude, lie

    if k % 2 == 0:
        return "gaussian C", rng.standard_normal((3, 3))
    m = int(rng.integers(2, 5))
    bstar = rng.standard_normal((m, 3))
    bstar /= np.linalg.norm(bstar, axis=1, keepdims=True)
    R = lie.random_rotation(rng)
    pbar = bstar @ R.T + 0.2 * rng.standard_normal((m, 3))
    pbar /= np.linalg.norm(pbar, axis=1, keepdims=True)
    return f"bearings (k={m})", attitude.alignment_cost(pbar, bstar)


def _procrustes(C: Array) -> Array:
    U, _, Vt = np.linalg.svd(C)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def section_lemma1(pdf: Document, cfg: ReportConfig, out_dir: Path) -> dict:
    """Lemma 1 and its Corollary: SDP of eq. (16) against the top eigenvector of A^dagger(C)."""
    from trajopt import attitude, lie

    rng = np.random.default_rng(cfg.seed + 101)
    N = int(cfg.lemma_instances)
    attitude.maximize_alignment(np.eye(3), method="sdp")  # compile the DPP problem once
    recs = []
    for k in _progress(range(N), cfg, "Lemma 1 instances"):
        kind, C = _random_cost(rng, k)
        t0 = time.perf_counter()
        e = attitude.maximize_alignment(C, method="eig")
        t1 = time.perf_counter()
        s = attitude.maximize_alignment(C, method="sdp")
        t2 = time.perf_counter()
        unique = bool(e.unique)
        recs.append(
            {
                "instance": k,
                "kind": kind,
                "value_eig": float(e.value),
                "value_sdp": float(s.value),
                "value_gap": abs(float(s.value) - float(e.value)),
                "dual_gap": abs(float(s.dual) - float(e.value)),
                "rotation_gap": float(np.linalg.norm(s.rotation - e.rotation)),
                "procrustes_gap": float(np.linalg.norm(e.rotation - _procrustes(C))),
                "eigengap": float(e.eigengap),
                "unique": unique,
                "sdp_status": str(s.status),
                "sdp_rank": int(s.rank),
                "time_eig_s": t1 - t0,
                "time_sdp_s": t2 - t1,
            }
        )
    cols = list(recs[0])
    pdf.csv("lemma1_instances.csv", cols, [[r[c] for c in cols] for r in recs])
    vg = np.array([r["value_gap"] for r in recs])
    uniq = [r for r in recs if r["unique"]]
    rg = np.array([r["rotation_gap"] for r in uniq]) if uniq else np.array([np.nan])
    te = np.array([r["time_eig_s"] for r in recs])
    ts = np.array([r["time_sdp_s"] for r in recs])
    optimal = sum(r["sdp_status"] == "optimal" for r in recs)
    summary = {
        "instances": N,
        "max_value_gap": float(vg.max()),
        "median_value_gap": float(np.median(vg)),
        "max_dual_gap": float(max(r["dual_gap"] for r in recs)),
        "unique_instances": len(uniq),
        "max_rotation_gap_unique": float(np.max(rg)),
        "max_procrustes_gap": float(max(r["procrustes_gap"] for r in recs)),
        "sdp_optimal": int(optimal),
        "sdp_rank_one": int(sum(r["sdp_rank"] == 1 for r in recs)),
        "median_time_eig_s": float(np.median(te)),
        "median_time_sdp_s": float(np.median(ts)),
        "time_ratio_sdp_over_eig": float(np.median(ts) / np.median(te)),
    }
    pdf.paragraph(
        [
            "Lemma 1: max <C, R> over conv(SO(3)) is the linear SDP max <A^dagger(C), Z> over "
            "Z >= 0, tr Z = 1 (eq. (16)); its optimum is lambda_max(A^dagger(C)), attained at "
            "Z = eta eta^T for a top eigenvector eta, and R* = A(eta eta^T) is in SO(3). The "
            "Corollary: the optimum is unique iff lambda_max is simple.",
            f"On {N} random instances (half Gaussian C, half cost matrices of eq. (11) built from "
            "2 to 4 noisy bearings) we solve each twice: by the SDP through cvxpy and Clarabel "
            "(trajopt.attitude.maximize_alignment(C, method='sdp')) and by the eigenvector "
            "(method='eig'); an SVD Procrustes solution is a third, independent oracle. The "
            "rotation gap is taken only where the optimum is unique (Corollary). Times are wall "
            "times of single calls, after one warm-up solve that compiles the cvxpy problem.",
        ]
    )
    pdf.table(
        Table(
            f"SDP against eigenvector on {N} random instances",
            ["quantity", "value"],
            [
                ["instances", N],
                ["max |value_sdp - value_eig|", summary["max_value_gap"]],
                ["median |value_sdp - value_eig|", summary["median_value_gap"]],
                ["max |SDP dual - value_eig|", summary["max_dual_gap"]],
                ["instances with a unique optimum (Corollary)", len(uniq)],
                ["max |R_sdp - R_eig|_F where unique", summary["max_rotation_gap_unique"]],
                ["max |R_eig - R_Procrustes|_F", summary["max_procrustes_gap"]],
                ["SDP status optimal", f"{optimal} of {N}"],
                ["SDP solution Z numerically rank one", f"{summary['sdp_rank_one']} of {N}"],
                ["median time, eigenvector (s)", summary["median_time_eig_s"]],
                ["median time, SDP (s)", summary["median_time_sdp_s"]],
                ["time ratio SDP / eigenvector (medians)", summary["time_ratio_sdp_over_eig"]],
            ],
        )
    )
    pdf.csv("lemma1.csv", ["quantity", "value"], list(summary.items()))

    # the degenerate example of the Corollary
    C = -np.eye(3)
    e = attitude.maximize_alignment(C, method="eig")
    s = attitude.maximize_alignment(C, method="sdp")
    deg = {
        "eigenvalues": np.asarray(e.eigenvalues).tolist(),
        "eigengap": float(e.eigengap),
        "unique": bool(e.unique),
        "eig_angle_deg": float(np.degrees(lie.rotation_angle(e.rotation))),
        "sdp_status": str(s.status),
        "sdp_rank": int(s.rank),
        "value_eig": float(e.value),
        "value_sdp": float(s.value),
        "sdp_rounded_angle_deg": float(np.degrees(lie.rotation_angle(s.rotation))),
    }
    pdf.heading("The degenerate case C = -I (Corollary)")
    pdf.paragraph(
        "With C = -I every rotation by pi is optimal (<-I, R> = -tr R = 1 at angle pi): the top "
        "eigenvalue of A^dagger(C) is three-fold, the Corollary's uniqueness test fails, and an "
        "interior-point solver returns a higher-rank Z (the analytic centre of the optimal "
        "face). Both methods still return a valid rotation by pi."
    )
    pdf.table(
        Table(
            "Lemma 1 on C = -I",
            ["quantity", "value"],
            [
                [
                    "eigenvalues of A^dagger(-I) (ascending)",
                    ", ".join(f"{x:.6g}" for x in deg["eigenvalues"]),
                ],
                ["eigengap lambda_1 - lambda_2", deg["eigengap"]],
                ["unique (Corollary)", deg["unique"]],
                [
                    "optimal value: eigenvector / SDP",
                    f"{deg['value_eig']:.9f} / {deg['value_sdp']:.9f}",
                ],
                ["rotation angle of the eigenvector answer (deg)", deg["eig_angle_deg"]],
                ["SDP status; numerical rank of its Z", f"{deg['sdp_status']}; {deg['sdp_rank']}"],
                ["rotation angle of the SDP answer, rounded (deg)", deg["sdp_rounded_angle_deg"]],
            ],
            csv="lemma1_degenerate.csv",
        )
    )

    def draw(sub: SubFigure) -> None:
        gs = sub.add_gridspec(1, 2, left=0.08, right=0.98, bottom=0.14, top=0.9, wspace=0.3)
        ax = sub.add_subplot(gs[0, 0])
        ax.semilogy(np.maximum(vg, 1e-17), ".", ms=4)
        ax.axhline(1e-6, color="r", lw=0.8, ls="--", label="1e-6")
        ax.set_xlabel("instance")
        ax.set_ylabel("|value_sdp - value_eig|")
        ax.set_title("value gap (floored at 1e-17)", fontsize=9)
        ax.legend(fontsize=7)
        ax = sub.add_subplot(gs[0, 1])
        ax.boxplot([te * 1e3, ts * 1e3], tick_labels=["eigenvector", "SDP (Clarabel)"])
        ax.set_yscale("log")
        ax.set_ylabel("time per instance (ms)")
        ax.set_title("solve time", fontsize=9)

    pdf.figure(
        draw,
        f"Lemma 1 on {N} random instances. Left: gap between the SDP optimum of eq. (16) and "
        "lambda_max(A^dagger(C)). Right: wall time per instance of the two methods.",
        height=3.2,
    )
    return {**summary, "degenerate": deg}


# -------------------------------------------------------------------------- (c) bearing rigidity
def section_rigidity(pdf: Document, cfg: ReportConfig, out_dir: Path) -> dict:
    """Bearing rigidity (Definition 1, eq. (5)) of the paper's graph and of ``paper_rigid()``."""
    from trajopt import formation, plots

    sp, sr = _quiet_scenarios(cfg)
    rows, reports = [], {}
    for sc in (sp, sr):
        rep = sc.rigidity()
        p, R = sc.target_configuration()
        B = formation.rigidity_matrix(p, R, sc.edges)
        T = formation.trivial_motions(p, R)
        null_err = float(np.abs(B @ T).max() / max(1e-300, np.abs(B).max()))
        sv = rep.singular_values
        nz = sv[sv > rep.tol]
        reports[sc.name] = rep
        rows.append(
            [
                sc.name,
                sc.n,
                sc.m,
                rep.rank,
                rep.required,
                rep.deficit,
                2 * sc.m,
                rep.rigid,
                float(nz.min()) if nz.size else None,
                null_err,
                ", ".join(str(a + 1) for a in rep.underdetermined_agents) or "none",
            ]
        )
    pdf.paragraph(
        "A framework is infinitesimally bearing rigid in SE(3) with body-frame bearings iff its "
        "3m x 6n rigidity matrix (eq. (5), trajopt.formation.rigidity_matrix, rotations "
        "perturbed in the body frame) has rank 6n - 7: the 7 trivial motions are 3 translations, "
        "1 scaling and 3 coordinated rotations (Michieletto, Cenedese and Franchi, CDC 2016). "
        "Each directed edge adds at most 2 to the rank, and each agent needs at least two "
        "non-parallel measured bearings. Agents are labelled 1..n as in the paper."
    )
    pdf.table(
        Table(
            "Rigidity of the desired formations",
            [
                "scenario",
                "n",
                "edges m",
                "rank",
                "required 6n-7",
                "deficit",
                "bound 2m",
                "rigid",
                "smallest nonzero sing. value",
                "|B T| / |B| (trivial motions)",
                "agents with < 2 non-parallel bearings (1-based)",
            ],
            rows,
            caption="Rank threshold: 1e-9 times the largest singular value. Agents are numbered "
            "1..n here, as in the paper and the figures (library messages count from 0).",
            csv="rigidity.csv",
        )
    )
    # the paper's graph is a tree: scaling one branch keeps every bearing
    p, R = sp.target_configuration()
    q = p.copy()
    branch = [4, 5, 6]  # paper agents 5, 6, 7 hang off agent 1 through edge 1-5
    q[branch] = p[0] + 2.0 * (p[branch] - p[0])
    err = float(formation.bearing_error(q, R, sp.edges, sp.desired_bearings))
    resid = plots.shape_residual(q, p)
    pdf.heading("Why the paper's example reaches 'the target formation with different scale'")
    pdf.paragraph(
        [
            f"The paper's graph has {sp.m} edges (1-2, 2-3, 3-4, 1-5, 5-6, 6-7), each measured by "
            f"its first agent. They give rank {reports[sp.name].rank} = 2m of the "
            f"{reports[sp.name].required} needed: the bearings fix the direction of every edge "
            "but not its length, and the graph is a tree, so each edge length can change on "
            "its own. Agents 4 and 7 measure nothing, so their attitude is not determined at "
            "all. The paper's remark that the final formation has a different scale is thus "
            "expected, and the scale may differ edge by edge: the target is not unique.",
            "Check: doubling the branch 1-5-6-7 about agent 1 (agents 5, 6, 7 moved, directions "
            f"kept) gives bearing error {err:.1e} yet a shape residual of {resid:.2f} after the "
            "best similarity alignment, i.e. a different formation with exactly the desired "
            "bearings. "
            f"paper_rigid() adds every reverse edge and four cross pairs ({sr.m} edges): rank "
            f"{reports[sr.name].rank} of {reports[sr.name].required}, so its target is unique up "
            "to the trivial motions. Both are used in the formation-control section.",
        ]
    )

    def draw(sub: SubFigure) -> None:
        gs = sub.add_gridspec(1, 1, left=0.1, right=0.97, bottom=0.13, top=0.95)
        ax = sub.add_subplot(gs[0, 0])
        for sc, mk in ((sp, "o"), (sr, "s")):
            rep = reports[sc.name]
            sv = np.maximum(rep.singular_values, 1e-18)
            k = np.arange(1, len(sv) + 1)
            ax.semilogy(k, sv, mk, ms=3.5, label=f"{sc.name}: rank {rep.rank}")
            ax.axhline(rep.tol, lw=0.6, ls=":", color=ax.lines[-1].get_color())
        ax.axvline(
            sp.rigidity().required + 0.5,
            color="k",
            lw=0.8,
            ls="--",
            label="6n - 7 = 35 (rank needed)",
        )
        ax.set_xlabel("index")
        ax.set_ylabel("singular value of the rigidity matrix")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)

    pdf.figure(
        draw,
        "Singular values of the 3m x 6n rigidity matrix at the desired formation (floored at "
        "1e-18 for display; dotted: rank thresholds). The paper's graph has 12 nonzero singular "
        "values, paper_rigid() has the 35 = 6n - 7 needed (the 7 trivial motions remain).",
        height=3.6,
    )
    pdf.figure(
        lambda sub: plots.figure_formation(
            sp.target_configuration(),
            (q, R),
            sp.edges,
            fig=sub,
            note=False,
            final_label="branch doubled",
            final_title="desired and branch 1-5-6-7 doubled (constructed, not simulated)",
        ),
        "The paper's desired formation (red) and the formation with the branch 1-5-6-7 doubled "
        f"(blue): every bearing agrees (bearing error {err:.1e}) but the shapes differ "
        f"(residual {resid:.2f} after similarity alignment, right panel).",
        height=3.8,
    )
    return {
        name: {
            "rank": rep.rank,
            "required": rep.required,
            "deficit": rep.deficit,
            "rigid": rep.rigid,
            "underdetermined_agents_1based": [a + 1 for a in rep.underdetermined_agents],
        }
        for name, rep in reports.items()
    } | {"reshaped_bearing_error": err, "reshaped_shape_residual": resid}


# ------------------------------------------------------------------- (d) formation control
@dataclass
class Run:
    """One controller on one scenario: the trajectory, or why there is none."""

    name: str
    label: str
    horizon: int | None
    trajectory: Any = None
    reason: str = ""
    build_time: float = 0.0

    @property
    def ok(self) -> bool:
        return self.trajectory is not None


def run_controllers(scenario: Any, cfg: ReportConfig) -> list[Run]:
    """Run every controller of ``cfg`` on ``scenario``; a missing or failing one is kept with
    its reason (never dropped silently)."""
    from trajopt.controllers import make_controller
    from trajopt.simulate import simulate

    runs: list[Run] = []
    for name in cfg.controllers:
        horizon = cfg.horizon if name in ("mpc", "ipopt") else None
        label = f"{name} (H={horizon})" if horizon else name
        run = Run(name, label, horizon)
        t0 = time.perf_counter()
        try:
            ctrl = make_controller(name, horizon)
        except Exception as exc:  # a module not written yet, or a constructor that fails
            run.reason = f"not available: {type(exc).__name__}: {exc}"
            runs.append(run)
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                tr = simulate(
                    scenario, ctrl, steps=cfg.steps, stop_tol=cfg.stop_tol, progress=cfg.progress
                )
            tr.meta["label"] = label
            run.trajectory = tr
        except Exception as exc:
            run.reason = f"run failed: {type(exc).__name__}: {exc}"
        run.build_time = time.perf_counter() - t0
        runs.append(run)
    return runs


def controller_table(
    runs: Sequence[Any], scenario: Any, title: str | None = None, csv: str | None = None
) -> Table:
    """The report's controller comparison (:data:`CONTROLLER_COLUMNS`) for :class:`Run` objects
    or plain trajectories (labelled by ``meta["label"]``, else the controller name) on one
    scenario: final error, steps to 1e-6, energy and total cost (eq. (17)), shape residual
    against the desired formation, median solve time, failed steps, stop reason."""
    items = [
        r
        if isinstance(r, Run)
        else Run(r.controller, str(r.meta.get("label", r.controller)), None, trajectory=r)
        for r in runs
    ]
    return Table(
        title or f"Controllers on {scenario.name}",
        CONTROLLER_COLUMNS,
        _controller_rows(items, scenario),
        caption="Steps to 1e-6: first step with bearing error below 1e-6 ('-': never).",
        csv=csv,
    )


def _controller_rows(runs: list[Run], scenario: Any) -> list[list[Any]]:
    from trajopt import plots

    desired = scenario.target_configuration()
    rows = []
    for r in runs:
        if not r.ok:
            rows.append([r.label, r.reason] + [None] * 9)
            continue
        tr = r.trajectory
        fails = tr.failures
        status = "ok" if fails == 0 else f"{fails} failed steps ({_first_bad(tr)})"
        rows.append(
            [
                r.label,
                status,
                tr.final_error,
                tr.steps_to(1e-6),
                tr.n_steps,
                tr.cost_energy,
                tr.total_cost,
                plots.shape_residual(tr.positions[-1], desired[0]) if desired else None,
                float(np.median(tr.solve_time) * 1e3) if tr.n_steps else None,
                fails,
                tr.stop_reason,
            ]
        )
    return rows


def _first_bad(tr: Any) -> str:
    bad = [s for s in tr.status if s != "optimal"]
    return bad[0] if bad else ""


CONTROLLER_COLUMNS = [
    "controller",
    "status",
    "final bearing error",
    "steps to 1e-6",
    "steps run",
    "energy (eq. 17)",
    "total cost (eq. 17)",
    "shape residual",
    "median solve (ms)",
    "failed steps",
    "stop reason",
]


def section_formation(pdf: Document, cfg: ReportConfig, out_dir: Path) -> dict:
    """Paper Figs. 1-4 on ``paper()`` and ``paper_rigid()`` for every controller of ``cfg``."""
    from trajopt import plots

    sp, sr = _quiet_scenarios(cfg)
    stop = (
        ""
        if cfg.stop_tol is None
        else f", stopped early once the bearing error is below {cfg.stop_tol:g}"
    )
    pdf.paragraph(
        [
            "The paper's example (Section V): 7 agents, random initial attitudes, the graph of "
            "the previous section; the paper gives no positions, step, weights or horizon, so "
            "the choices of trajopt.scenario.paper() are used (documented there and in "
            "docs/formulation.md). Every controller runs in closed loop on the exact exp-map "
            "plant R(k+1) = R(k) exp(eps hat(omega)), p(k+1) = p(k) + eps R(k) v.",
            f"Controllers: greedy = the paper's per-step lifted relaxation (eq. (19)); mpc = "
            f"ConvexMPC with the conv(SO(3)) LMI over H stages; ipopt = the nonconvex MPC on "
            f"SO(3) by CasADi/IPOPT; gradient = the bearing-error gradient baseline; lqr = LQR on "
            f"the bearing dynamics linearised at the target. H = {cfg.horizon}, {cfg.steps} steps "
            f"per run{stop}. "
            "A controller that is missing or fails to build is listed as not available with the "
            "reason; failed solves are counted per run (the plant then receives zero input).",
            "Table columns: energy and total cost are eps times the sums over the run of the "
            "energy part and of the whole cost of eq. (17); shape residual is the RMS distance "
            "between the final and the desired positions after the best similarity transform, "
            "divided by the RMS radius of the desired formation (0 = the same shape; bearings "
            "cannot see translation, scale or a global rotation); median solve is the wall time "
            "of one controller step.",
        ]
    )
    out: dict[str, Any] = {}
    first = True
    for sc in (sp, sr):
        rigid = sc.rigidity().rigid
        pdf.heading(f"Scenario {sc.name} ({sc.m} edges, {'rigid' if rigid else 'NOT rigid'})")
        pdf.paragraph(
            f"n = {sc.n}, m = {sc.m}, eps = {sc.step:g} s, W1 = {sc.W1[0, 0]:g} I, "
            f"W2 = {sc.W2[0, 0]:g} I, |v_k| <= {sc.v_max:g}, |omega_k| <= {sc.omega_max:g} per "
            f"component, seed {sc.seed}."
        )
        runs = run_controllers(sc, cfg)
        ok = [r for r in runs if r.ok]
        slug = sc.name.replace("-", "_")
        table = controller_table(
            runs, sc, f"Controllers on {sc.name}, {cfg.steps} steps", f"controllers_{slug}.csv"
        )
        rows = table.rows
        pdf.table(table)
        if ok:
            agents = [f"omega_norm_agent{i + 1}" for i in range(sc.n)]

            def ts_row(r: Run, k: int, sc: Any = sc) -> list[Any]:
                tr = r.trajectory
                live = k < tr.n_steps  # inputs of step k (none after the last state)
                wn = np.linalg.norm(tr.omega[k], axis=-1) if live else [None] * sc.n
                return [
                    r.label,
                    k,
                    k * sc.step,
                    tr.bearing_error[k],
                    tr.energy[k] if live else None,
                    float(np.max(wn)) if live else None,
                    float(np.linalg.norm(tr.v[k], axis=-1).max()) if live else None,
                    *(float(x) if live else None for x in wn),
                ]

            # per-agent |omega_i| too (agents 1-based as in the figures), so that the paper's
            # Fig. 3 can be redrawn from the raw numbers
            pdf.csv(
                f"timeseries_{slug}.csv",
                ["controller", "k", "t", "bearing_error", "energy", "max_omega_norm", "max_v_norm"]
                + agents,
                [ts_row(r, k) for r in ok for k in range(r.trajectory.n_steps + 1)],
            )
            pdf.csv(
                f"final_formation_{slug}.csv",
                ["controller", "agent", "x", "y", "z", *(f"R{a}{b}" for a in "123" for b in "123")],
                [
                    [
                        r.label,
                        i + 1,
                        *r.trajectory.positions[-1][i],
                        *r.trajectory.rotations[-1][i].ravel(),
                    ]
                    for r in ok
                    for i in range(sc.n)
                ],
            )
        desired = sc.target_configuration()
        pdf.figure(
            lambda sub, sc=sc: plots.figure_formation(
                sc.target_configuration(), None, sc.edges, fig=sub, note=False
            ),
            f"(paper Fig. 1{'' if first else ', with the extra edges'}) Desired formation of "
            f"{sc.name}: agents 1..{sc.n}, arrows from the measuring agent to the measured one, "
            "body triads (x red, y green, z blue).",
            height=3.7,
        )
        explained: int | None = None
        for r in ok:
            tr = r.trajectory
            what = (
                "Left: as simulated. Right: the final formation mapped onto the desired one by "
                "the best similarity transform (translation, scale and global rotation, Umeyama "
                "1991), under which body-frame bearings are invariant, since a bearing-only "
                "target is defined only up to these."
                if explained is None
                else f"Panels as in Figure {explained}."
            )
            number = pdf.figure(
                lambda sub, tr=tr, sc=sc: plots.figure_formation(
                    sc.target_configuration(),
                    (tr.positions[-1], tr.rotations[-1]),
                    sc.edges,
                    fig=sub,
                    note=False,
                ),
                f"(paper Fig. 2) Final formation of {r.label} on {sc.name} after {tr.n_steps} "
                f"steps (blue) and the desired one (red). {what}",
                height=3.9,
            )
            explained = number if explained is None else explained
        if ok:
            trs = [r.trajectory for r in ok]
            pdf.figure(
                lambda sub, trs=trs: plots.figure_timeseries(trs, "error", fig=sub),
                f"Bearing error phi(k) of eq. (7) on {sc.name}, log scale.",
                height=3.4,
            )
            h = min(8.8, 1.0 + 1.9 * len(trs))
            pdf.figure(
                lambda sub, trs=trs: plots.figure_timeseries(trs, "omega", fig=sub),
                f"(paper Fig. 3) Angular velocity input |omega_i(k)| per agent on {sc.name}, "
                "held over each step.",
                height=h,
            )
            pdf.figure(
                lambda sub, trs=trs: plots.figure_timeseries(trs, "cost", fig=sub),
                f"(paper Fig. 4) Cost of eq. (17) per step on {sc.name}: bearing part phi(k), "
                "energy part 1/2 <W1 v, v> + 1/2 <W2 omega, omega> summed over agents, and their "
                "sum.",
                height=h,
            )
        else:
            pdf.paragraph("No controller produced a run on this scenario: no figures.")
        out[sc.name] = {
            "ran": [r.label for r in ok],
            "not_available": {r.label: r.reason for r in runs if not r.ok},
            "rows": [dict(zip(CONTROLLER_COLUMNS, row, strict=True)) for row in rows],
        }
        del desired
        first = False
    ran = list(dict.fromkeys(lbl for v in out.values() for lbl in v["ran"]))
    missing = {k: v for s in out.values() for k, v in s["not_available"].items()}
    return {"scenarios": out, "controllers_run": ran, "controllers_not_available": missing}


# --------------------------------------------------------------------------------- (e) errata
def _errata_rows(cfg: ReportConfig) -> list[list[str]]:
    from trajopt import lie, lift

    eps, w = 0.1, np.array([1.0, 0.0, 0.0])
    X = np.eye(3) + eps * lie.hat(w)
    sv = np.linalg.svd(X, compute_uv=False)
    margin = float(lift.conv_so3_margin(X))
    A3 = lift.basis(3)
    return [
        [
            "Sec. II-B, before eq. (26)",
            "A_ij in S^(2^(n-2))",
            "A_ij in S^(2^(n-1)): 4 x 4 for SO(3)",
            f"P_e is 2^n x 2^(n-1); trajopt.lift.basis(3) has shape {A3.shape}; the printed Z*_1 "
            "is 4 x 4 and maps to R*_1 (section 1).",
        ],
        [
            "eq. (10)",
            "middle term <b*_ij, R_ij^T pbar_ij>; '- <R_i^T pbar, R_i^T pbar>' in the "
            "first expansion line",
            "<b*_ij, R_i^T pbar_ij>; '+ |R_i^T pbar_ij|^2'",
            "There is no R_ij; |b* - R^T pbar|^2 = |b*|^2 - 2 <b*, R^T pbar> + |R^T pbar|^2 (the "
            "next lines of eq. (10) already have +). Same R_ij in eqs. (11)-(12).",
        ],
        [
            "Lemma 1, eqs. (16), (19)",
            "Z* = eta^T eta; A^dagger(pbar_ij b*_ij)",
            "Z* = eta eta^T; A^dagger(pbar_ij b*_ij^T)",
            "eta^T eta is the scalar 1; the cost matrix of eq. (15) is the outer product "
            "pbar b*^T.",
        ],
        [
            "eqs. (27) and (30), position update",
            "P_i(k+1) = R_i(k) v_i(k)",
            "p_i(k+1) = p_i(k) + eps R_i(k) v_i(k)",
            "Euler step of dp/dt = R v (eq. (1)); as printed the position would jump to the body "
            "velocity.",
        ],
        [
            "eqs. (20), (23)",
            "R_i(k+1) = exp_R(eps R_i^T hat(omega)), R_i (I + eps R_i^T hat(omega))",
            "plant R(k+1) = R(k) exp(eps hat(omega)); first order R(k)(I + eps hat(omega))",
            "omega is a body-frame velocity (eq. (1): dR/dt = R hat(omega)); R_i^T hat(omega) "
            "mixes frames and is not skew.",
        ],
        [
            "summary before eq. (27), eq. (30)",
            "R_i(k+1) = R_i(k) + eps hat(omega_i(k))",
            "R_i(k+1) = R_i(k) + eps R_i(k) hat(omega_i(k))",
            "the factor R_i(k) is dropped; as printed the update is frame-inconsistent.",
        ],
        [
            "eq. (22)",
            "exp(alpha phi) = I + alpha phi + (alpha^2/2!) phi^T phi",
            "I + alpha phi + (alpha^2/2) phi^2",
            "Taylor series of exp; for skew phi, phi^2 = -phi^T phi, so the printed sign is wrong.",
        ],
        [
            "equation labels",
            "label (27) used for conv(SO(n)) and for the position update",
            "cite the conv(SO(n)) theorem as eq. (27) and the position update by content",
            "two displayed equations carry the same number.",
        ],
        [
            "eqs. (18), (19)",
            "min of +<b*, b> + energy (18); max of alignment + energy with "
            "a plus sign (19); frame of omega unstated; X_i = A^dagger(p_i) for a vector p_i",
            "GreedyRelaxation = ConvexMPC(horizon=1): maximise the lifted alignment minus the "
            "energy, body-frame omega, plus a Gauss-Newton bearing model in the positions",
            "minimising +<b*, b> would maximise the error and maximising +energy is unbounded; "
            "A^dagger takes a 3 x 3 matrix, not a vector; the printed law has no position term "
            "besides the energy, so v = 0 would always be optimal (docs/formulation.md).",
        ],
        [
            "eqs. (19), (30): linearised dynamics + LMI",
            "R(k+1) = R(k) + eps (..) hat(omega) as "
            "an equality together with R(k+1) in conv(SO(3))",
            "ConvexMPC and GreedyRelaxation impose the linearised body-frame step on its skew "
            "(tangent) part only and leave the symmetric part to the LMI; the nominal trajectory "
            "is always feasible",
            f"Feasibility trap: for R in SO(3), R(I + eps hat(omega)) has singular values 1, "
            f"sqrt(1 + eps^2 |omega|^2) (twice) > 1, outside conv(SO(3)). Measured for eps = 0.1, "
            f"|omega| = 1: singular values {', '.join(f'{s:.6f}' for s in sv)}; lambda_min of the "
            f"lift {margin:.2e} < 0. As printed only omega = 0 is feasible.",
        ],
        [
            "eq. (2), bearing sign",
            "b_ij = R_i^T (p_i - p_j)/|p_i - p_j|",
            "the paper's sign, kept everywhere",
            "most of the literature uses p_j - p_i; ranks and rigidity are the same.",
        ],
        [
            "eq. (5), rigidity matrix",
            "rotation block -R_i^T hat(pbar_ij) (world-frame perturbation)",
            "hat(b_ij) with body-frame perturbation R_i exp(hat(dtheta_i))",
            "the same block in body coordinates (R_i^T hat(g) R_i = hat(R_i^T g)); consistent with "
            "the body-frame inputs of eq. (1).",
        ],
        [
            "Section V, the example graph",
            "6 edges 1-2, 2-3, 3-4, 1-5, 5-6, 6-7; 'reaches the "
            "target formation with different scale'",
            "paper() as printed, plus paper_rigid() (20 edges, rank 35 = 6n - 7)",
            "the paper's graph has rigidity rank 12 of 35: edge directions only, lengths free "
            "edge by edge (section 3).",
        ],
        [
            "Section V, simulation data",
            "no positions, step, weights, bounds or horizon given",
            "documented choices in trajopt.scenario.paper() and docs/formulation.md",
            "the figures can be reproduced qualitatively only; the printed Z*_1 -> R*_1 pair "
            "exactly (section 1).",
        ],
    ]


def section_errata(pdf: Document, cfg: ReportConfig, out_dir: Path) -> dict:
    """Every printed formula we do not use as printed, what we use instead, and why."""
    rows = _errata_rows(cfg)
    pdf.paragraph(
        "Each row names a place in the paper, what is printed there, what trajopt implements "
        "instead and why (see also the reading notes and docs/formulation.md). Checks quoted in "
        "the last column were computed while this report was built."
    )
    pdf.table(
        Table(
            "Errata and deviations from the printed paper",
            ["where", "paper prints", "we use", "why / check"],
            rows,
            csv="errata.csv",
        )
    )
    return {"rows": len(rows)}


# ------------------------------------------------------------------------- comparison sections
def _get(result: Any, key: str, default: Any = None) -> Any:
    if isinstance(result, Mapping):
        return result.get(key, default)
    return getattr(result, key, default)


def render_study(pdf: Document, result: StudyResult) -> dict:
    """Set a study's :class:`~trajopt.studies.StudyResult` on the pages: findings, settings,
    tables, figures, then the other paragraphs; the CSV-only tables are written beside the PDF."""
    if result.findings:
        pdf.paragraph(result.findings)
    if result.config:
        pdf.table(
            Table(
                f"Settings of the {result.title}",
                ["setting", "value"],
                [
                    [str(k), v if isinstance(v, int | float) else str(v)]
                    for k, v in result.config.items()
                ],
            )
        )
    for t in result.tables:
        pdf.table(t)
    for f in result.figures:
        pdf.figure(lambda fig, f=f: f.draw(fig), f.caption, height=4.5)
    if result.text:
        pdf.paragraph(result.text)
    for t in result.csv_only:
        if t.csv:
            pdf.csv(t.csv, t.columns, t.rows)
    return dict(result.summary)


def _study_status(summary: dict) -> dict:
    """A study section's result: status ``"ok"``, or ``"ok (K runs raised)"`` so that the title
    page's contents never call a study with failed runs plainly ok."""
    n = int(summary.get("failed_runs") or 0)
    return {"status": "ok" if n == 0 else f"ok ({n} runs raised)", **summary}


def section_horizon_study(pdf: Document, cfg: ReportConfig, out_dir: Path) -> dict:
    """The MPC horizon study: :func:`trajopt.studies.horizon_study`."""
    from trajopt import studies

    # run files beside the report (<out>/studies/horizon/runs): an interrupted report resumes
    result = studies.horizon_study(cfg, out_dir=out_dir)
    return _study_status(render_study(pdf, result))


def section_monte_carlo(pdf: Document, cfg: ReportConfig, out_dir: Path) -> dict:
    """The convex-vs-IPOPT Monte Carlo: :func:`trajopt.studies.monte_carlo`."""
    from trajopt import studies

    result = studies.monte_carlo(cfg, out_dir=out_dir)
    return _study_status(render_study(pdf, result))


def section_performance(pdf: Document, cfg: ReportConfig, out_dir: Path) -> dict:
    """The performance page: :func:`trajopt.bench.section_performance`."""
    from trajopt import bench

    return bench.section_performance(pdf, cfg, out_dir)


#: Sections of paper-reproduction.pdf, in the paper's order.
PAPER_SECTIONS: list[Section] = [
    Section("Lift and the printed table", section_lift),
    Section("Lemma 1", section_lemma1),
    Section("Bearing rigidity", section_rigidity),
    Section("Formation control (paper Figs. 1-4)", section_formation),
    Section("Errata and deviations", section_errata),
]
#: Sections of comparison.pdf.
COMPARISON_SECTIONS: list[Section] = [
    Section("MPC horizon study", section_horizon_study),
    Section("Monte Carlo: convex MPC against IPOPT", section_monte_carlo),
    Section("Performance", section_performance),
]
#: The PDFs :func:`build` writes: file name, title, sections.
DOCUMENTS: list[tuple[str, str, list[Section]]] = [
    ("paper-reproduction.pdf", "Paper reproduction", PAPER_SECTIONS),
    ("comparison.pdf", "Controller comparison", COMPARISON_SECTIONS),
]


# ------------------------------------------------------------------------------ title page, build
def git_commit() -> str:
    """The git commit of the source tree (``+dirty`` if modified), or ``unavailable``."""
    root = Path(trajopt.__file__).resolve().parent.parent
    try:
        sha = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unavailable"
    return sha + (" +dirty" if dirty else "") if sha else "unavailable"


def _versions() -> list[tuple[str, str]]:
    from trajopt.provenance import NUMERICAL_STACK, package_versions

    versions = package_versions(NUMERICAL_STACK + ("matplotlib",))
    return [("python", platform.python_version())] + [
        (pkg, v or "not installed") for pkg, v in versions.items()
    ]


def _title_page(
    doc: Document,
    cfg: ReportConfig,
    results: list[dict],
    started: datetime.datetime,
    commit: str,
) -> Callable[[Figure], None]:
    def draw(fig: Figure) -> None:
        y = PAGE_H - 1.4

        def line(
            s: str, size: float, bold: bool = False, dy: float | None = None, color: str = "black"
        ) -> None:
            nonlocal y
            for piece in wrap(s, TEXT_W, size, bold):
                fig.text(
                    MARGIN_X / PAGE_W,
                    y / PAGE_H,
                    piece,
                    fontsize=size,
                    family=FONT_FAMILY,
                    fontweight="bold" if bold else "normal",
                    parse_math=False,
                    color=color,
                )
                y -= _line_h(size) if dy is None else dy

        line(f"trajopt: {doc.title}", 20, bold=True, dy=0.45)
        line(
            f'Reference implementation of "{PAPER_TITLE}" (Mansourinasab, Sojoodi, Moghadasi).', 10
        )
        y -= 0.25
        rows = [
            ("trajopt version", trajopt.__version__),
            ("date", started.strftime("%Y-%m-%d %H:%M:%S %Z").strip()),
            ("git commit", commit),
            *cfg.rows(),
            ("platform", f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs"),
            ("BLAS threads (timings)", blas_threads()),
            *_versions(),
        ]
        formation = next((r["result"] for r in results if "controllers_run" in r["result"]), None)
        if formation is not None:
            rows.append(("controllers run", ", ".join(formation["controllers_run"]) or "none"))
            na = formation["controllers_not_available"]
            rows.append(
                (
                    "controllers not available",
                    "; ".join(f"{k}: {v.removeprefix('not available: ')}" for k, v in na.items())
                    or "none",
                )
            )
        y = _small_table(fig, y, rows, "Configuration")
        y -= 0.3
        toc = [
            (
                f"{m.number}. {m.title}",
                f"page {m.page + 1}",
                next(
                    (
                        f"{r['seconds']:.1f} s, {r['status']}"
                        for r in results
                        if r["title"] == m.title
                    ),
                    "",
                ),
            )
            for m in doc.sections
        ]
        _small_table(fig, y, toc, "Contents", widths=(4.2, 0.9, 1.6))

    return draw


def _small_table(
    fig: Figure,
    y: float,
    rows: Sequence[Sequence[str]],
    title: str,
    widths: Sequence[float] = (2.2, 4.5),
) -> float:
    fig.text(
        MARGIN_X / PAGE_W, y / PAGE_H, title, fontsize=12, fontweight="bold", family=FONT_FAMILY
    )
    y -= 0.28
    size = 8.5
    for row in rows:
        wrapped = [wrap(str(c), w - 0.1, size) for c, w in zip(row, widths, strict=False)]
        n = max(len(c) for c in wrapped)
        x = MARGIN_X
        for lines, w in zip(wrapped, widths, strict=False):
            for k, s in enumerate(lines):
                fig.text(
                    x / PAGE_W,
                    (y - k * _line_h(size)) / PAGE_H,
                    s,
                    fontsize=size,
                    family=FONT_FAMILY,
                    parse_math=False,
                    va="top",
                )
            x += w
        y -= n * _line_h(size) + 0.06
    return y


def _run_sections(
    doc: Document, sections: Sequence[Section], cfg: ReportConfig, out_dir: Path, desc: str
) -> list[dict]:
    results = []
    bar = _progress(sections, cfg, desc, total=len(sections))
    for sec in bar:
        if cfg.progress and hasattr(bar, "set_postfix_str"):
            bar.set_postfix_str(sec.title)
        doc.start_section(sec.title)
        t0 = time.perf_counter()
        try:
            res = sec.run(doc, cfg, out_dir) or {}
            status = "ok" if _get(res, "status", "ok") == "ok" else str(res["status"])
        except SweepInterrupted:
            # Ctrl-C / SIGTERM inside a study: stop the whole report (no PDF is written over
            # the previous one); the study's finished runs are on disk and a rerun resumes
            raise
        except Exception as exc:
            doc.error(sec.title, exc)
            res = {"error": f"{type(exc).__name__}: {exc}"}
            status = "FAILED"
        results.append(
            {
                "title": sec.title,
                "status": status,
                "seconds": time.perf_counter() - t0,
                "result": res,
            }
        )
    return results


def build(
    out_dir: str | Path, quick: bool, progress: bool = True, config: ReportConfig | None = None
) -> list[Path]:
    """Write ``paper-reproduction.pdf``, ``comparison.pdf``, their CSV files and
    ``report-summary.json`` into ``out_dir``.

    Parameters
    ----------
    out_dir : folder (created if missing)
    quick : small settings (about a minute with the controllers that exist) instead of the full
        ones; see :meth:`ReportConfig.make`
    progress : tqdm progress bars per section and per run
    config : use this configuration instead of ``ReportConfig.make(quick, progress)``

    Returns
    -------
    The paths written: the two PDFs first, then the CSV files, then the summary.

    Raises
    ------
    ReportError
        after writing everything, if a section failed (its page shows the traceback).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = config if config is not None else ReportConfig.make(quick, progress)
    started = datetime.datetime.now().astimezone()
    commit = git_commit()
    pdfs: list[Path] = []
    csvs: list[Path] = []
    summary: dict[str, Any] = {
        "trajopt_version": trajopt.__version__,
        "date": started.isoformat(timespec="seconds"),
        "git_commit": commit,
        "config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
        "documents": {},
    }
    failed: list[str] = []
    import matplotlib

    with matplotlib.rc_context({"font.family": FONT_FAMILY}):
        for fname, title, sections in DOCUMENTS:
            t0 = time.perf_counter()
            doc = Document(title, out)
            results = _run_sections(doc, sections, cfg, out, fname)
            meta = {
                "Title": f"trajopt {title}",
                "Author": f"trajopt {trajopt.__version__}",
                "Subject": f"{title} for '{PAPER_TITLE}'",
                "Keywords": "bearing formation, conv(SO(3)), MPC, IPOPT",
                "Creator": "trajopt.report",
            }
            pdfs.append(
                doc.save(out / fname, _title_page(doc, cfg, results, started, commit), meta)
            )
            csvs += [p for p in doc.csv_files if p not in csvs]
            failed += [f"{fname}: {r['title']}" for r in results if r["status"] == "FAILED"]
            summary["documents"][fname] = {
                "pages": len(doc.pages) + 1,
                "seconds": time.perf_counter() - t0,
                "sections": results,
            }
    summary_path = out / "report-summary.json"
    write_json(summary_path, summary, indent=2)
    if failed:
        raise ReportError(
            "report sections failed: " + "; ".join(failed) + f" (see the pages in {out})"
        )
    return pdfs + csvs + [summary_path]


__all__ = [
    "COMPARISON_SECTIONS",
    "DOCUMENTS",
    "PAPER_SECTIONS",
    "Document",
    "ReportConfig",
    "ReportError",
    "Section",
    "Table",
    "as_table",
    "build",
    "render_study",
    "run_controllers",
    "write_csv",
]
