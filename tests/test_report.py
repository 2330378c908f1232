"""Tests for the PDF reports (trajopt.report) and the figures (trajopt.plots).

The reports are typeset by Typst and read back with pypdf; the numbers they print are checked
against the paper's printed table and against independent oracles (the paper's digits, the
rounding of those digits, the Lemma 1 optimum, the ranks measured in the notes). The quick build
(``build(out, quick=True)``, every controller) is slow and runs with ``make test-all``; a reduced
build (gradient only, few instances) keeps the same checks in ``make test``.
"""

from __future__ import annotations

import ast
import csv
import json
import math
import re
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Line3DCollection
from pypdf import PdfReader

from trajopt import lie, lift, plots, report, scenario
from trajopt.controllers import BearingGradient
from trajopt.errors import InputError
from trajopt.report import Document, Section, SectionContent
from trajopt.report.sections import errata
from trajopt.report.sections import lift as lift_section
from trajopt.simulate import simulate
from trajopt.studies import FigureSpec, StudyResult
from trajopt.tables import Table

BUILD = sys.modules["trajopt.report.build"]  # the module (trajopt.report.build is the function)
PACKAGE = Path(report.__file__).parent
ROOT = PACKAGE.parent.parent

PAPER_HEADINGS = (
    "1. Lift and the printed table",
    "2. Lemma 1",
    "3. Bearing rigidity",
    "4. Formation control",
    "5. Errata",
)
COMPARISON_HEADINGS = (
    "1. MPC horizon study",
    "2. Monte Carlo",
    "3. Performance",
    "4. Second-order exp-map model",
    "5. Plan quality",
    "6. Time to formation",
    "7. Monte Carlo with 7 agents",
    "8. Trap search",
    "9. Scale",
)


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def pdf_text(path: Path) -> tuple[PdfReader, str]:
    reader = PdfReader(str(path))
    return reader, "\n".join(page.extract_text() or "" for page in reader.pages)


def flat(text: str) -> str:
    return " ".join(text.split())


def one_section_pdf(tmp_path: Path, run, title: str = "S", file: str = "x.pdf"):
    """Build one document of one section; returns (text of the PDF, the error raised or None)."""
    docs = [Document(file, "X", [Section(title, run)])]
    cfg = report.ReportConfig.make(True, progress=False)
    try:
        report.build(tmp_path, quick=True, config=cfg, documents=docs)
        err = None
    except report.ReportError as exc:
        err = exc
    return flat(pdf_text(tmp_path / file)[1]), err


# ------------------------------------------------------------------------------ report checks
def check_report(out: Path, paths: list[Path], cfg: report.ReportConfig) -> None:
    """Everything a report build must deliver; shared by the reduced and the quick build."""
    names = {p.name for p in paths}
    for required in (
        "paper-reproduction.pdf",
        "comparison.pdf",
        "printed_table.csv",
        "lemma1.csv",
        "lemma1_instances.csv",
        "rigidity.csv",
        "controllers_paper.csv",
        "controllers_paper_rigid.csv",
        "errata.csv",
        "report-summary.json",
    ):
        assert required in names, required
        assert (out / required).stat().st_size > 0
    assert paths[0].name == "paper-reproduction.pdf" and paths[1].name == "comparison.pdf"
    from trajopt import __version__

    summary = json.loads((out / "report-summary.json").read_text())
    for name, title, headings in (
        ("paper-reproduction.pdf", "trajopt Paper reproduction", PAPER_HEADINGS),
        ("comparison.pdf", "trajopt Controller comparison", COMPARISON_HEADINGS),
    ):
        reader, text = pdf_text(out / name)
        text = flat(text)
        assert reader.metadata.title == title
        assert reader.metadata.creator.startswith("Typst ")  # typeset by Typst
        assert len(reader.pages) == summary["documents"][name]["pages"] > 1
        assert "Contents" in text and "Finding." in text
        for heading in headings:  # numbered sections, in the contents and on their pages
            assert text.count(heading) >= 2, heading
        assert "Figure 1:" in text and "Table 1:" in text
        assert f"trajopt {__version__}" in text and ("quick" if cfg.quick else "full") in text
        for sec in summary["documents"][name]["sections"]:
            assert sec["status"] == "ok", sec
    _, text = pdf_text(out / "paper-reproduction.pdf")
    # the paper's equations as math: script A of the lift, the adjoint, the PSD order, tags
    for glyph in ("𝒜", "†", "⪰", "(26)", "(29)", "(19)", "(17)"):
        assert glyph in text, glyph
    svgs = sorted((out / "figures").glob("*.svg"))
    assert svgs and all(b"<svg" in p.read_bytes()[:400] for p in svgs)
    assert not any(b"<image" in p.read_bytes() for p in svgs)  # vector, not raster

    # the printed table: the paper's own digits, and A(Z*_1) within rounding of them
    rows = read_csv(out / "printed_table.csv")
    assert len(rows) == 9
    printed = np.array([float(r["printed R*_1"]) for r in rows]).reshape(3, 3)
    np.testing.assert_array_equal(printed, report.PRINTED_R1)
    diff = np.array([float(r["|difference|"]) for r in rows])
    assert 1e-5 < diff.max() < 3e-4  # nonzero: the printed Z*_1 is rounded to 4 digits
    assert all(float(r["|difference|"]) <= float(r["rounding bound"]) for r in rows)

    lemma = {r["quantity"]: float(r["value"]) for r in read_csv(out / "lemma1.csv")}
    assert lemma["instances"] == cfg.lemma_instances
    assert lemma["max_value_gap"] < 1e-6
    assert lemma["max_rotation_gap_unique"] < 1e-5
    assert lemma["sdp_optimal"] == cfg.lemma_instances
    assert len(read_csv(out / "lemma1_instances.csv")) == cfg.lemma_instances

    rig = {r["scenario"]: r for r in read_csv(out / "rigidity.csv")}
    assert int(rig["paper"]["rank"]) == 12 and rig["paper"]["rigid"] == "false"
    assert int(rig["paper-rigid"]["rank"]) == 35 and rig["paper-rigid"]["rigid"] == "true"

    ctrl = {r["controller"]: r for r in read_csv(out / "controllers_paper.csv")}
    assert set(ctrl) == {
        f"{n} (H={cfg.horizon})" if n in ("mpc", "ipopt") else n for n in cfg.controllers
    }
    grad = ctrl["gradient"]
    assert grad["status"] == "ok"
    assert 0 <= float(grad["final bearing error"]) < 1e-3
    assert int(grad["steps run"]) <= cfg.steps
    assert len(read_csv(out / "errata.csv")) == len(errata.load_errata())


@pytest.fixture(scope="module")
def reduced_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("reduced-report")
    cfg = report.ReportConfig.make(
        True, progress=False, controllers=("gradient", "no-such-controller"), lemma_instances=6
    )
    return out, report.build(out, quick=True, progress=False, config=cfg), cfg


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("quick-report")
    return out, report.build(out, quick=True, progress=False), report.ReportConfig.make(True)


def test_reduced_report_has_every_section_and_number(reduced_report):
    check_report(*reduced_report)


def test_report_keeps_study_runs_beside_it_to_resume(reduced_report):
    """Regression: the studies ran in a temporary directory, so an interrupted report lost every
    finished run; they are now kept in <out>/studies/<study>/runs (a rerun resumes)."""
    out, _, _ = reduced_report  # controllers: gradient only, which only the Monte Carlo runs
    runs = list((out / "studies" / "monte_carlo" / "runs").glob("*.json"))
    assert len(runs) == 8  # 2 initial conditions per class, 4 classes, one method
    assert all(json.loads(p.read_text())["spec"]["code"] for p in runs)


def test_missing_controller_is_listed_not_dropped(reduced_report):
    out, _, _ = reduced_report
    rows = {r["controller"]: r for r in read_csv(out / "controllers_paper.csv")}
    assert rows["no-such-controller"]["status"].startswith("not available: InputError")
    assert rows["no-such-controller"]["final bearing error"] == ""
    _, text = pdf_text(out / "paper-reproduction.pdf")
    assert "no-such-controller" in text and "not available" in text


def test_findings_open_each_section_with_computed_numbers(reduced_report):
    """Each section's first text is its finding, and a paper section's finding quotes the
    numbers it computed (those in its CSV files)."""
    out, _, _ = reduced_report
    summary = json.loads((out / "report-summary.json").read_text())
    lift_res = summary["documents"]["paper-reproduction.pdf"]["sections"][0]["result"]
    data = json.loads((out / "build" / "paper-reproduction.json").read_text())
    for sec in data["sections"]:
        assert sec["findings"], sec["title"]
        assert all(s.endswith(".") for s in sec["findings"]), sec["title"]
    assert f"{lift_res['max_difference']:.1e}" in data["sections"][0]["findings"][0]
    rig = {r["scenario"]: r for r in read_csv(out / "rigidity.csv")}
    assert f"rank {rig['paper']['rank']} of" in data["sections"][2]["findings"][0]
    _, text = pdf_text(out / "paper-reproduction.pdf")
    assert "Finding. The computed" in flat(text)


@pytest.mark.slow
def test_quick_report(quick_report):
    check_report(*quick_report)


@pytest.mark.slow
def test_quick_report_runs_every_controller_and_comparison_fits_ten_pages(quick_report):
    out, _, cfg = quick_report
    summary = json.loads((out / "report-summary.json").read_text())
    sec = summary["documents"]["paper-reproduction.pdf"]["sections"][3]["result"]
    one_step = "greedy" in cfg.controllers and "mpc" in cfg.controllers  # adds "mpc (H=1)"
    assert len(sec["controllers_run"]) + len(sec["controllers_not_available"]) == len(
        cfg.controllers
    ) + int(one_step)
    assert summary["documents"]["comparison.pdf"]["pages"] <= 10


# --------------------------------------------------------------------------- report machinery
def test_failed_section_is_loud(tmp_path):
    def boom(cfg, out_dir):
        raise RuntimeError("kaboom")

    def fine(cfg, out_dir):
        return SectionContent(findings=["Still here."])

    docs = [Document("x.pdf", "X", [Section("Broken", boom), Section("Fine", fine)])]
    cfg = report.ReportConfig.make(True, progress=False)
    with pytest.raises(report.ReportError, match="Broken"):
        report.build(tmp_path, quick=True, config=cfg, documents=docs)
    text = flat(pdf_text(tmp_path / "x.pdf")[1])
    assert "FAILED: Broken" in text and "RuntimeError: kaboom" in text and "Still here." in text
    assert "Traceback" in text  # the traceback is shown, verbatim
    summary = json.loads((tmp_path / "report-summary.json").read_text())
    statuses = [s["status"] for s in summary["documents"]["x.pdf"]["sections"]]
    assert statuses == ["FAILED", "ok"]


def test_section_with_an_unknown_template_fails_loudly(tmp_path):
    text, err = one_section_pdf(tmp_path, lambda cfg, out: SectionContent(template="nope"))
    assert err is not None and "FAILED: S" in text and "no template 'nope'" in text


def test_typst_error_keeps_the_old_pdf_and_names_the_file(tmp_path):
    """A section whose data its template cannot set (here: the lift template without its
    tables) makes Typst fail: ReportError with Typst's diagnostic, the previous PDF kept, the
    summary still written."""
    (tmp_path / "x.pdf").write_bytes(b"previous")
    docs = [Document("x.pdf", "X", [Section("S", lambda cfg, out: SectionContent("lift"))])]
    with pytest.raises(
        report.ReportError, match=r"(?s)^Typst could not typeset x\.pdf: .*sections/lift\.typ"
    ):
        report.build(
            tmp_path, True, config=report.ReportConfig.make(True, progress=False), documents=docs
        )
    assert (tmp_path / "x.pdf").read_bytes() == b"previous"
    assert not list(tmp_path.glob("*.tmp"))
    assert (tmp_path / "report-summary.json").is_file()


def test_data_strings_are_set_as_text_not_markup(tmp_path):
    """Strings from the data reach the page as written: Typst never evaluates them, so markup
    characters in a controller name or an error message need no escaping."""
    odd = "x_1 *b* #h $y$ <z> @ref [q] \\ `c`"
    t = Table("odd", ["name"], [[odd]], caption=odd, key="t")
    text, err = one_section_pdf(
        tmp_path, lambda cfg, out: SectionContent(findings=[odd], tables=[t], text=[odd])
    )
    assert err is None
    assert text.count(odd) == 4  # finding, caption, cell, paragraph


def test_long_table_continues_across_pages_with_its_header(tmp_path):
    rows = [[k, float(k) ** 0.5, "text " * (k % 7)] for k in range(150)]
    t = Table("many rows", ["k", "sqrt k", "words"], rows, csv="long.csv", key="long")
    _, err = one_section_pdf(tmp_path, lambda cfg, out: SectionContent(tables=[t]))
    assert err is None
    reader, text = pdf_text(tmp_path / "x.pdf")
    pages = [p.extract_text() for p in reader.pages[1:]]
    assert len(pages) >= 3 and all("sqrt k" in p for p in pages)  # header repeated
    assert "149" in text and "Table 1: many rows" in flat(text)
    back = read_csv(tmp_path / "long.csv")
    assert len(back) == 150 and float(back[2]["sqrt k"]) == pytest.approx(math.sqrt(2), 1e-15)


def test_table_edge_cases_are_typeset(tmp_path):
    tall = "\n".join(f"line {k}" for k in range(120))  # one cell taller than a page
    tables = [
        Table("header only", ["a", "b"], [], key="empty"),
        Table("tall row", ["a", "b"], [[1, "x"], [2, tall], [3, "y"]], key="tall"),
    ]
    text, err = one_section_pdf(tmp_path, lambda cfg, out: SectionContent(tables=tables))
    assert err is None and "Table 1: header only" in text and "line 119" in text


def test_table_rejects_ragged_rows():
    with pytest.raises(InputError, match="row 1 has 1 values for 2 columns"):
        report.Table("t", ["a", "b"], [[1, 2], [3]])


def test_section_content_refuses_tables_without_a_unique_key():
    c = SectionContent()
    c.add_table(Table("a", ["x"], [[1]], key="a"))
    with pytest.raises(InputError, match="two tables with key 'a'"):
        c.add_table(Table("b", ["x"], [[1]], key="a"))
    with pytest.raises(InputError, match="needs a key"):
        c.add_table(Table("c", ["x"], [[1]]))


def test_two_sections_writing_one_csv_file_is_an_error(tmp_path):
    def sec(cfg, out):
        return SectionContent(csv_only=[Table("t", ["a"], [[1]], csv="same.csv", key="t")])

    docs = [Document("x.pdf", "X", [Section("A", sec), Section("B", sec)])]
    with pytest.raises(report.ReportError, match="B"):
        report.build(
            tmp_path, True, config=report.ReportConfig.make(True, progress=False), documents=docs
        )
    assert "written by 'A' already" in flat(pdf_text(tmp_path / "x.pdf")[1])


def fake_study(failed_runs: int = 0):
    def horizon_study(cfg, out_dir=None):
        return StudyResult(
            name="horizon",
            title="MPC horizon study",
            findings=["Horizon grid 1, 2, 3."],
            config={"horizons": "1, 2, 3"},
            tables=[Table("per horizon", ["H", "cost"], [[1, 2.5]], csv="horizon.csv")],
            figures=[
                FigureSpec("a", lambda fig: fig.add_subplot().plot([1, 2, 3]), "cost against H"),
                FigureSpec("b", lambda fig: fig.add_subplot(), "vector"),
            ],
            csv_only=[Table("runs", ["run"], [[1], [2]], csv="horizon_runs.csv", key="runs")],
            summary={"best_H": 3, "failed_runs": failed_runs},
        )

    return horizon_study


@pytest.mark.parametrize("failed_runs, status", [(0, "ok"), (2, "ok (2 runs raised)")])
def test_study_result_fills_its_section(tmp_path, monkeypatch, failed_runs, status):
    from trajopt import studies

    monkeypatch.setattr(studies, "horizon_study", fake_study(failed_runs))
    sec = report.COMPARISON_SECTIONS[0]
    content = sec.run(report.ReportConfig.make(True), tmp_path)
    assert content.status == status and content.summary["best_H"] == 3
    assert [t.key for t in content.tables] == ["settings", "horizon"]
    text, err = one_section_pdf(tmp_path, sec.run, sec.title)
    assert err is None
    assert "Finding. Horizon grid 1, 2, 3." in text and "Figure 1: cost against H" in text
    assert "Figure 2: vector" in text and "Table 1: Settings of the MPC horizon study" in text
    assert "horizon_runs.csv" in text  # where the full table is
    assert read_csv(tmp_path / "horizon.csv") == [{"H": "1", "cost": "2.5"}]
    assert len(read_csv(tmp_path / "horizon_runs.csv")) == 2
    assert len(list((tmp_path / "figures").glob("*.svg"))) == 2


def test_adding_a_study_section_is_one_entry(tmp_path, monkeypatch):
    from trajopt import studies

    monkeypatch.setattr(studies, "plan_quality", fake_study(), raising=False)
    sec = report.study_section("Plan quality", "plan_quality")
    text, err = one_section_pdf(tmp_path, sec.run, sec.title)
    assert err is None and "1. Plan quality" in text and "Horizon grid 1, 2, 3." in text


def test_interrupted_study_stops_the_report_and_keeps_the_old_pdf(tmp_path):
    """Regression: SIGINT/SIGTERM inside a study (SweepInterrupted) was caught as a failed
    section, the next study started, and a PDF with a FAILED page replaced the previous one."""
    import signal

    from trajopt.sweep import SweepInterrupted

    ran = []

    def interrupted(cfg, out_dir):
        ran.append("first")
        raise SweepInterrupted("study interrupted by SIGTERM", 3, 8, int(signal.SIGTERM))

    def later(cfg, out_dir):
        ran.append("second")
        return SectionContent()

    old = tmp_path / "comparison.pdf"
    old.write_bytes(b"previous report")
    docs = [Document("comparison.pdf", "T", [Section("A", interrupted), Section("B", later)])]
    with pytest.raises(SweepInterrupted):
        report.build(tmp_path, quick=True, progress=False, documents=docs)
    assert ran == ["first"]
    assert old.read_bytes() == b"previous report"
    assert not (tmp_path / "report-summary.json").exists()


def test_cli_report_with_a_failed_section_prints_one_line(tmp_path, monkeypatch, capsys):
    from trajopt import cli

    def broken(cfg, out_dir):
        raise RuntimeError("kaboom")

    monkeypatch.setattr(BUILD, "DOCUMENTS", [Document("t.pdf", "T", [Section("A", broken)])])
    rc = cli.main(["report", "--quick", "--out", str(tmp_path), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and err[0].startswith("error: report sections failed")
    assert (tmp_path / "t.pdf").is_file()  # written, with the failed page


def test_table_to_markdown_one_line_per_row_and_one_period():
    """Table.to_markdown (used by the notebooks): a newline inside a cell stays in its row, '|'
    is escaped, and a title that ends in '.' does not get a second one."""
    t = Table("Runs.", ["a", "b"], [["x\ny", "p|q"], [1.5, None]], caption="Cap.")
    lines = t.to_markdown().splitlines()
    assert lines[0] == "**Runs.** Cap."
    assert lines[2:] == [
        "| a | b |",
        "|---|---|",
        "| x y | p\\|q |",
        f"| {t.cells()[1][0]} | {t.cells()[1][1]} |",
    ]
    assert Table("Runs", ["a"], [["1"]]).to_markdown().startswith("**Runs.**")


# ----------------------------------------------------------------------- sections and package
def test_rounding_bound_of_the_printed_table_holds_for_rounded_lifts():
    """The lift section's bound |A(round(Z)) - round(A(Z))| <= 5e-5 (sum|A_ij| + 1), checked on
    rank-one lifts of random rotations rounded to four decimals as the paper printed them."""
    bound = lift_section.rounding_bounds()
    rng = np.random.default_rng(4)
    q = rng.standard_normal((2000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    Z = q[:, :, None] * q[:, None, :]
    err = np.abs(lift.project(np.round(Z, 4)) - np.round(lift.project(Z), 4))
    assert np.all(err <= bound + 1e-15)
    assert err.max() > 0.5 * bound.max()  # and it is not loose by much
    np.testing.assert_allclose(bound, 5e-5 * 5)  # every A_ij of SO(3): four entries +-1


def test_errata_rows_are_complete_and_their_math_compiles(tmp_path):
    rows = errata.load_errata()
    assert len(rows) >= 15 and all(set(r) <= set(errata.ERRATA_FIELDS) for r in rows)
    assert {r["check"] for r in rows if "check" in r} == set(errata.CHECKS)
    text, err = one_section_pdf(tmp_path, errata.section, "Errata")
    assert err is None and "Errata and deviations from the printed paper" in text
    assert "Feasibility trap" in text and "1.004988" in text  # sqrt(1 + 0.01), measured


@pytest.mark.parametrize(
    "toml, message",
    [
        ("[[erratum]]\nwhere='w'\nprinted='p'\nused='u'\n", "erratum 1: missing key 'why'"),
        (
            "[[erratum]]\nwhere='w'\nprinted='p'\nused='u'\nwhy='y'\nwho='x'\n",
            "erratum 1: unknown key 'who'",
        ),
        ("[[erratum]]\nwhere='w'\nprinted='p'\nused='u'\nwhy=''\n", "'why' must be a non-empty"),
        (
            "[[erratum]]\nwhere='w'\nprinted='p'\nused='u'\nwhy='y'\ncheck='nope'\n",
            "unknown check 'nope'",
        ),
        ("rows = 1\n", "unknown top-level key 'rows'"),
        ("[[erratum]\n", "errata.toml"),
    ],
)
def test_bad_errata_name_the_row_and_key(toml, message):
    with pytest.raises(InputError, match=re.escape(message)):
        errata.load_errata(toml)


def test_templates_ship_as_package_data():
    """Every template and the errata file match the package-data globs of pyproject.toml, so a
    regular install ships them; main.typ dispatches to every section template."""
    from fnmatch import fnmatch

    from trajopt.report.typeset import TEMPLATES, template_files

    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"
    ]["trajopt.report"]
    files = [
        p.relative_to(PACKAGE).as_posix()
        for p in PACKAGE.rglob("*")
        if p.suffix in (".typ", ".toml")
    ]
    assert sorted(files) == sorted(["errata.toml", *(f"templates/{f}" for f in template_files())])
    for f in files:
        assert any(fnmatch(f, g) and f.count("/") == g.count("/") for g in globs), f
    main = (PACKAGE / "templates" / "main.typ").read_text()
    table = re.search(r"#let templates = \((.*?)\n\)", main, re.DOTALL)[1]
    assert set(re.findall(r"(\w+): \w+", table)) == set(TEMPLATES)


def test_report_modules_are_small_with_all():
    for path in sorted(PACKAGE.rglob("*.py")) + [PACKAGE.parent / "bench.py"]:
        text = path.read_text()
        assert text.count("\n") < 800, path
        names = {
            t.id
            for n in ast.parse(text).body
            if isinstance(n, ast.Assign)
            for t in n.targets
            if isinstance(t, ast.Name)
        }
        assert "__all__" in names, path


# ----------------------------------------------------------------------------------- plots
@pytest.fixture(scope="module")
def tiny_runs():
    sc = scenario.random_rigid(3, seed=2)
    trs = [simulate(sc, BearingGradient(), steps=4), simulate(sc, BearingGradient(k_v=1), steps=4)]
    trs[1].meta["label"] = "gradient slow"
    return sc, trs


def test_timeseries_axes_and_lines(tiny_runs):
    sc, trs = tiny_runs
    fig = plots.figure_timeseries(trs, "error")
    assert isinstance(fig, Figure) and len(fig.axes) == 1 and len(fig.axes[0].lines) == 2
    np.testing.assert_allclose(fig.axes[0].lines[0].get_xdata(), sc.step * np.arange(5))
    for quantity, per_axes in (("omega", sc.n), ("speed", sc.n), ("cost", 3)):
        fig = plots.figure_timeseries(trs, quantity)
        assert len(fig.axes) == len(trs), quantity
        assert all(len(ax.lines) == per_axes for ax in fig.axes), quantity
    fig = plots.figure_timeseries(trs[:1], "omega")
    heights = [line.get_ydata() for line in fig.axes[0].lines]
    np.testing.assert_allclose(heights[1][:4], np.linalg.norm(trs[0].omega[:, 1], axis=1))
    fig = plots.figure_timeseries(trs[:1], "cost")
    total = fig.axes[0].lines[0].get_ydata()
    np.testing.assert_allclose(total, trs[0].bearing_error[:-1] + trs[0].energy)
    with pytest.raises(ValueError, match="unknown quantity"):
        plots.figure_timeseries(trs, "torque")


def test_formation_figure_panels_and_triads(tiny_runs):
    sc, trs = tiny_runs
    tr = trs[0]
    fig = plots.figure_formation(
        sc.target_configuration(), (tr.positions[-1], tr.rotations[-1]), sc.edges, title="t"
    )
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    fig.draw_without_rendering()  # 3D collections project their segments at draw time
    for ax in fig.axes:
        triads = [c for c in ax.collections if type(c) is Line3DCollection]
        # per formation: the quiver (m arrows, each a shaft and two head strokes) and the
        # triads (3 segments per agent); desired and final formation on each panel
        counts = sorted(len(c.get_segments()) for c in triads)
        assert counts == sorted([3 * sc.m, 3 * sc.m, 3 * sc.n, 3 * sc.n])
        assert len([t for t in ax.texts if t.get_text().strip() in {"1", "2", "3"}]) == 2 * sc.n
    assert len(plots.figure_formation(None, (tr.positions[-1], None), sc.edges).axes) == 1
    assert len(plots.figure_formation(sc.target_configuration(), None, sc.edges).axes) == 1
    with pytest.raises(ValueError, match="edges"):
        plots.plot_formation(fig.axes[0], tr.positions[-1], None, [[0, 7]])


def test_similarity_alignment_recovers_transform():
    rng = np.random.default_rng(3)
    X = rng.standard_normal((6, 3))
    Q = lie.random_rotation(rng)
    Y = 2.5 * X @ Q.T + np.array([1.0, -2.0, 0.5])
    s, Qe, t = plots.similarity_align(X, Y)
    assert s == pytest.approx(2.5, rel=1e-12)
    np.testing.assert_allclose(Qe, Q, atol=1e-12)
    np.testing.assert_allclose(t, [1.0, -2.0, 0.5], atol=1e-12)
    assert plots.shape_residual(X, Y) < 1e-12
    Z = Y.copy()
    Z[0] += 1.0
    assert plots.shape_residual(X, Z) > 1e-2
    # aligned bearings are unchanged (the reason the figure may align at all)
    R = lie.random_rotation(rng, 6)
    edges = np.array([[0, 1], [1, 2], [3, 4], [5, 0]])
    from trajopt.formation import bearings

    pa, Ra = plots.apply_similarity(X, R, s, Qe, t)
    np.testing.assert_allclose(bearings(pa, Ra, edges), bearings(X, R, edges), atol=1e-12)


def test_save_trajectory_figures_writes_pngs(tiny_runs, tmp_path):
    sc, trs = tiny_runs
    paths = plots.save_trajectory_figures(trs, sc, tmp_path / "figs")
    names = [p.name for p in paths]
    assert names == [
        "formation_gradient.png",
        "formation_gradient-slow.png",
        "error.png",
        "omega.png",
        "speed.png",
        "cost.png",
    ]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
