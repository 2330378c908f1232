"""Typst as the report engine: figures to SVG, data to JSON, templates to PDF.

A document is typeset in three steps: :func:`draw_figures` saves each figure of a section as SVG
(vector graphics, matplotlib's ``savefig(format="svg")``) in ``<out>/figures/``;
:func:`compile_pdf` copies the package's templates to ``<out>/build/``, writes the document's
data there as JSON and compiles ``build/main.typ`` with Typst (the ``typst`` package, fonts
included, system fonts ignored so that every machine gives the same pages). The build
directory stays, so a PDF can be recompiled by hand after editing a template or the data:
``typst.compile("OUT/build/main.typ", output="x.pdf", root="OUT",
sys_inputs={"data": "/build/NAME.json"})``, or with the Typst command line
(``typst compile --root OUT OUT/build/main.typ --input data=/build/NAME.json``).

Examples
--------
>>> sorted(TEMPLATES)[:3]
['blocks', 'errata', 'formation']
"""

from __future__ import annotations

import datetime
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any

from trajopt.jsonio import write_json
from trajopt.report.config import ReportError
from trajopt.studies.result import FigureSpec

__all__ = [
    "TEMPLATES",
    "TEXT_WIDTH_IN",
    "compile_pdf",
    "draw_figures",
    "install_templates",
    "template_files",
]

#: Width of the text block of the A4 pages of ``look.typ`` (2 cm margins), inches.
TEXT_WIDTH_IN = (210.0 - 40.0) / 25.4
#: Where the data and the templates go, under the output directory (the Typst root).
BUILD_DIR = "build"
#: Where the SVG figures go, under the output directory.
FIGURE_DIR = "figures"


def _template_root():
    return resources.files("trajopt.report") / "templates"


def template_files() -> list[str]:
    """Paths (relative to ``templates/``) of every template the package ships."""
    root = _template_root()
    out = []
    for entry in root.iterdir():
        if entry.name.endswith(".typ"):
            out.append(entry.name)
        elif entry.is_dir():
            out += [f"{entry.name}/{e.name}" for e in entry.iterdir() if e.name.endswith(".typ")]
    return sorted(out)


#: Section templates ``main.typ`` dispatches to: ``sections/<name>.typ`` and ``blocks``.
TEMPLATES = frozenset(
    ["blocks"]
    + [f.removeprefix("sections/").removesuffix(".typ") for f in template_files() if "/" in f]
)


def install_templates(out_dir: Path) -> Path:
    """Copy the templates to ``out_dir/build`` (replacing older copies); returns that folder."""
    build = Path(out_dir) / BUILD_DIR
    build.mkdir(parents=True, exist_ok=True)
    root = _template_root()
    for rel in template_files():
        dest = build / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_bytes((root / rel).read_bytes())
    return build


def draw_figures(
    figures: Sequence[FigureSpec], out_dir: Path, prefix: str
) -> dict[str, dict[str, Any]]:
    """Draw each figure to ``out_dir/figures/<prefix>-<key>.svg``.

    Returns ``{key: {"file": path from the Typst root, "width_in": width on the page}}``.
    """
    from matplotlib import rc_context

    fig_dir = Path(out_dir) / FIGURE_DIR
    fig_dir.mkdir(parents=True, exist_ok=True)
    out: dict[str, dict[str, Any]] = {}
    for spec in figures:
        name = f"{prefix}-{spec.key}.svg"
        with rc_context({"svg.hashsalt": "trajopt", "svg.fonttype": "path"}):
            fig = spec.render()
            tmp = fig_dir / (name + ".tmp")
            fig.savefig(tmp, format="svg", metadata={"Date": None})
        tmp.replace(fig_dir / name)
        width = min(float(spec.size[0]), TEXT_WIDTH_IN)
        out[spec.key] = {"file": f"/{FIGURE_DIR}/{name}", "width_in": width}
    return out


def compile_pdf(
    out_dir: Path,
    pdf_name: str,
    document: dict[str, Any],
    timestamp: datetime.datetime | None = None,
) -> Path:
    """Typeset ``document`` (the data ``main.typ`` reads) into ``out_dir/pdf_name``.

    The PDF is written atomically: on a Typst error the previous file stays and
    :class:`~trajopt.report.ReportError` carries Typst's diagnostic (file, line, message).
    """
    import typst

    out = Path(out_dir)
    build = install_templates(out)
    stem = Path(pdf_name).stem
    write_json(build / f"{stem}.json", document, indent=1, nonfinite="str")
    target = out / pdf_name
    tmp = target.with_name(target.name + ".tmp")
    try:
        typst.compile(
            str(build / "main.typ"),
            output=str(tmp),
            root=str(out),
            sys_inputs={"data": f"/{BUILD_DIR}/{stem}.json"},
            ignore_system_fonts=True,
            timestamp=None if timestamp is None else timestamp.replace(microsecond=0),
        )
    except typst.TypstError as exc:
        tmp.unlink(missing_ok=True)
        detail = getattr(exc, "diagnostic", "") or str(exc)
        raise ReportError(f"Typst could not typeset {pdf_name}: {detail.strip()}") from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    tmp.replace(target)
    return target
