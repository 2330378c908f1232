"""Orchestration of a report build: run the sections, write their CSVs, typeset, summarise.

:func:`build` runs every section of every document of :data:`DOCUMENTS` in turn, writes each
section's CSV tables and SVG figures into the output directory, typesets each PDF with Typst
(:mod:`trajopt.report.typeset`) and writes ``report-summary.json`` (configuration, per-section
status, timings and results). A section that raises gets a FAILED notice with its error in the
PDF, the other sections still run, and :func:`build` raises :class:`ReportError` after writing
everything: a broken section is never silent. An interrupted study (Ctrl-C, SIGTERM) stops the
whole build before any PDF is replaced; the study's finished runs stay on disk for a rerun.
"""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import trajopt
from trajopt.errors import InputError
from trajopt.jsonio import write_json
from trajopt.provenance import blas_threads
from trajopt.report.config import PAPER_TITLE, ReportConfig, ReportError
from trajopt.report.content import Document, Section, SectionContent
from trajopt.report.typeset import BUILD_DIR, TEMPLATES, compile_pdf, draw_figures
from trajopt.sweep import SweepInterrupted
from trajopt.tables import write_csv

__all__ = [
    "DOCUMENTS",
    "Document",
    "Section",
    "build",
    "git_commit",
    "run_section",
    "typeset_sections",
]


def _documents() -> list[Document]:
    from trajopt.report.sections import COMPARISON_SECTIONS, PAPER_SECTIONS

    return [
        Document("paper-reproduction.pdf", "Paper reproduction", PAPER_SECTIONS),
        Document("comparison.pdf", "Controller comparison", COMPARISON_SECTIONS),
    ]


#: The PDFs :func:`build` writes, in order.
DOCUMENTS: list[Document] = _documents()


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

    versions = package_versions(NUMERICAL_STACK + ("matplotlib", "typst"))
    return [("python", platform.python_version())] + [
        (pkg, v or "not installed") for pkg, v in versions.items()
    ]


def run_section(
    sec: Section, cfg: ReportConfig, out_dir: Path, written: dict[str, str]
) -> tuple[dict[str, Any], dict[str, Any], list[Path]]:
    """Run one section; returns (its entry in the document's data, its summary record, the CSV
    files it wrote). A section that raises becomes a FAILED entry with its error and traceback;
    ``written`` maps the CSV names written so far to their section (a name is written once)."""
    t0 = time.perf_counter()
    csvs: list[Path] = []
    facts: list[tuple[str, str]] = []
    try:
        content = sec.run(cfg, out_dir)
        if not isinstance(content, SectionContent):
            raise InputError(f"section '{sec.title}' returned {type(content).__name__}")
        if content.template not in TEMPLATES:
            raise InputError(
                f"section '{sec.title}': no template {content.template!r} "
                f"(templates: {', '.join(sorted(TEMPLATES))})"
            )
        for t in content.csv_tables():
            if t.csv in written:
                raise InputError(f"CSV file {t.csv} is written by '{written[t.csv]}' already")
            written[t.csv] = sec.title
            csvs.append(write_csv(out_dir / t.csv, t.columns, t.rows))
        figures = draw_figures(content.figures, out_dir, sec.slug)
        entry = content.to_json(figures)
        result: dict[str, Any] = dict(content.summary)
        status = content.status
        facts = [(str(a), str(b)) for a, b in content.data.get("title_page_facts", [])]
    except SweepInterrupted:
        # Ctrl-C / SIGTERM inside a study: stop the whole report (no PDF is written over the
        # previous one); the study's finished runs are on disk and a rerun resumes
        raise
    except Exception as exc:
        error = f"{type(exc).__name__}: {exc}"
        tb = "".join(traceback.format_exception(exc))
        entry = {"error": error, "traceback": "\n".join(tb[-4000:].splitlines()[-45:])}
        result = {"error": error}
        status = "FAILED"
    seconds = time.perf_counter() - t0
    entry.update(title=sec.title, status=status, seconds=f"{seconds:.1f} s", facts=facts)
    record = {"title": sec.title, "status": status, "seconds": seconds, "result": result}
    return entry, record, csvs


def _facts(
    cfg: ReportConfig, started: datetime.datetime, commit: str, entries: list[dict]
) -> list[tuple[str, str]]:
    rows = [
        ("trajopt version", trajopt.__version__),
        ("date", started.strftime("%Y-%m-%d %H:%M:%S %Z").strip()),
        ("git commit", commit[:12] + commit[40:] if len(commit) >= 40 else commit),
        *cfg.rows(),
        ("platform", f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs"),
        ("BLAS threads (timings)", blas_threads()),
        *_versions(),
    ]
    for e in entries:
        rows += [tuple(f) for f in e.get("facts", [])]
    return rows


def typeset_sections(
    out_dir: str | Path,
    pdf_name: str,
    title: str,
    entries: list[dict[str, Any]],
    facts: Sequence[tuple[str, str]] = (),
    timestamp: datetime.datetime | None = None,
) -> tuple[Path, int]:
    """Typeset already-run sections (:func:`run_section` entries) into ``out_dir/pdf_name``;
    returns the path and the page count."""
    out = Path(out_dir)
    document = {
        "title": f"trajopt {title}",
        "subtitle": f'Reference implementation of "{PAPER_TITLE}" '
        "(Mansourinasab, Sojoodi, Moghadasi)",
        "author": f"trajopt {trajopt.__version__}",
        "keywords": ["bearing formation", "conv(SO(3))", "MPC", "IPOPT"],
        "facts": [list(f) for f in facts],
        "sections": entries,
    }
    path = compile_pdf(out, pdf_name, document, timestamp=timestamp)
    return path, _page_count(out, pdf_name)


def _page_count(out: Path, pdf_name: str) -> int:
    import json

    import typst

    stem = Path(pdf_name).stem
    value = typst.query(
        str(out / BUILD_DIR / "main.typ"),
        "<page-count>",
        field="value",
        one=True,
        root=str(out),
        sys_inputs={"data": f"/{BUILD_DIR}/{stem}.json"},
        ignore_system_fonts=True,
    )
    return int(json.loads(value))


def build(
    out_dir: str | Path,
    quick: bool,
    progress: bool = True,
    config: ReportConfig | None = None,
    documents: Sequence[Document] | None = None,
) -> list[Path]:
    """Write ``paper-reproduction.pdf``, ``comparison.pdf``, their CSV files, SVG figures and
    ``report-summary.json`` into ``out_dir``.

    Parameters
    ----------
    out_dir : folder (created if missing)
    quick : small settings instead of the full ones; see :meth:`ReportConfig.make`
    progress : tqdm progress bars per section and per run
    config : use this configuration instead of ``ReportConfig.make(quick, progress)``
    documents : the PDFs to write (default :data:`DOCUMENTS`)

    Returns
    -------
    The paths written: the PDFs first, then the CSV files, then the summary.

    Raises
    ------
    ReportError
        after writing everything, if a section failed (its pages show the error).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = config if config is not None else ReportConfig.make(quick, progress)
    started = datetime.datetime.now().astimezone()
    commit = git_commit()
    docs = DOCUMENTS if documents is None else documents
    summary: dict[str, Any] = {
        "trajopt_version": trajopt.__version__,
        "date": started.isoformat(timespec="seconds"),
        "git_commit": commit,
        "config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
        "documents": {},
    }
    pdfs: list[Path] = []
    csvs: list[Path] = []
    failed: list[str] = []
    unset: list[str] = []
    written: dict[str, str] = {}
    for doc in docs:
        t0 = time.perf_counter()
        entries, records = [], []
        for sec in _progress(doc.sections, cfg, doc.file):
            entry, record, files = run_section(sec, cfg, out, written)
            entries.append(entry)
            records.append(record)
            csvs += [p for p in files if p not in csvs]
        seconds = time.perf_counter() - t0
        t0 = time.perf_counter()
        failed += [f"{doc.file}: {r['title']}" for r in records if r["status"] == "FAILED"]
        pages = None
        try:
            path, pages = typeset_sections(
                out, doc.file, doc.title, entries, _facts(cfg, started, commit, entries), started
            )
            pdfs.append(path)
        except ReportError as exc:  # a template or data fault: the other documents still go
            unset.append(str(exc))
        summary["documents"][doc.file] = {
            "pages": pages,
            "seconds": seconds,
            "typeset_seconds": time.perf_counter() - t0,
            "sections": records,
        }
    summary_path = out / "report-summary.json"
    write_json(summary_path, summary, indent=2)
    if failed or unset:
        where = f" (see the pages in {out})" if failed else ""
        raise ReportError(
            "; ".join(
                (["report sections failed: " + "; ".join(failed) + where] if failed else []) + unset
            )
        )
    return pdfs + csvs + [summary_path]


def _progress(items: Sequence[Section], cfg: ReportConfig, desc: str):
    if not cfg.progress:
        return items
    from tqdm.auto import tqdm

    return tqdm(items, desc=desc, total=len(items), leave=False)
