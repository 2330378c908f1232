"""Tests for the figures (trajopt.plots) and the PDF reports (trajopt.report).

The reports are read back with pypdf; the numbers they print are checked against the paper's
printed table and against independent oracles (the paper's digits, the Lemma 1 optimum, the ranks
measured in the notes). The quick build (``build(out, quick=True)``, every controller) is slow and
runs with ``make test-all``; a reduced build (gradient only, few instances) keeps the same checks
in ``make test``.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Line3DCollection
from pypdf import PdfReader

from trajopt import lie, plots, report, scenario
from trajopt.controllers import BearingGradient
from trajopt.simulate import simulate

PAPER_HEADINGS = (
    "Lift and the printed table",
    "Lemma 1",
    "Bearing rigidity",
    "Formation control",
    "Errata",
)
COMPARISON_HEADINGS = ("MPC horizon study", "Monte Carlo", "Performance")


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def pdf_text(path: Path) -> tuple[PdfReader, str]:
    reader = PdfReader(str(path))
    return reader, "\n".join(page.extract_text() or "" for page in reader.pages)


# ------------------------------------------------------------------------------ report checks
def check_report(out: Path, paths: list[Path], cfg: report.ReportConfig) -> None:
    """Everything a report build must deliver; shared by the reduced and the quick build."""
    names = {p.name for p in paths}
    for required in (
        "paper-reproduction.pdf",
        "comparison.pdf",
        "printed_table.csv",
        "lemma1.csv",
        "rigidity.csv",
        "controllers_paper.csv",
        "controllers_paper_rigid.csv",
        "errata.csv",
        "report-summary.json",
    ):
        assert required in names, required
        assert (out / required).stat().st_size > 0
    assert paths[0].name == "paper-reproduction.pdf" and paths[1].name == "comparison.pdf"

    reader, text = pdf_text(out / "paper-reproduction.pdf")
    assert len(reader.pages) > 1
    assert reader.metadata.title == "trajopt Paper reproduction"
    for heading in PAPER_HEADINGS:
        assert heading in text, heading
    assert "Figure 1:" in text and "Table 1:" in text
    from trajopt import __version__

    assert f"trajopt {__version__}" in text
    assert ("quick" if cfg.quick else "full") in text

    reader, text = pdf_text(out / "comparison.pdf")
    assert len(reader.pages) > 1
    assert reader.metadata.title == "trajopt Controller comparison"
    for heading in COMPARISON_HEADINGS:
        assert heading in text, heading

    # the printed table: the paper's own digits, and A(Z*_1) within rounding of them
    rows = read_csv(out / "printed_table.csv")
    assert len(rows) == 9
    printed = np.array([float(r["printed R*_1"]) for r in rows]).reshape(3, 3)
    np.testing.assert_array_equal(printed, report.PRINTED_R1)
    diff = max(float(r["|difference|"]) for r in rows)
    assert 1e-5 < diff < 3e-4  # nonzero: the printed Z*_1 is rounded to 4 digits

    lemma = {r["quantity"]: float(r["value"]) for r in read_csv(out / "lemma1.csv")}
    assert lemma["instances"] == cfg.lemma_instances
    assert lemma["max_value_gap"] < 1e-6
    assert lemma["max_rotation_gap_unique"] < 1e-5
    assert lemma["sdp_optimal"] == cfg.lemma_instances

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

    summary = json.loads((out / "report-summary.json").read_text())
    for doc in summary["documents"].values():
        for sec in doc["sections"]:
            assert sec["status"] == "ok", sec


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


@pytest.mark.slow
def test_quick_report(quick_report):
    check_report(*quick_report)


@pytest.mark.slow
def test_quick_report_runs_every_controller(quick_report):
    out, _, cfg = quick_report
    summary = json.loads((out / "report-summary.json").read_text())
    sec = summary["documents"]["paper-reproduction.pdf"]["sections"][3]["result"]
    assert len(sec["controllers_run"]) + len(sec["controllers_not_available"]) == len(
        cfg.controllers
    )


# --------------------------------------------------------------------------- report machinery
def test_failed_section_is_loud(tmp_path, monkeypatch):
    def boom(pdf, cfg, out_dir):
        raise RuntimeError("kaboom")

    def fine(pdf, cfg, out_dir):
        pdf.paragraph("still here")
        return {}

    monkeypatch.setattr(
        report,
        "DOCUMENTS",
        [("x.pdf", "X", [report.Section("Broken", boom), report.Section("Fine", fine)])],
    )
    cfg = report.ReportConfig.make(True, progress=False)
    with pytest.raises(report.ReportError, match="Broken"):
        report.build(tmp_path, quick=True, config=cfg)
    _, text = pdf_text(tmp_path / "x.pdf")
    assert "FAILED: Broken" in text and "kaboom" in text and "still here" in text


def test_study_module_fills_its_section(tmp_path, monkeypatch):
    class FakeStudies:
        @staticmethod
        def horizon_study(cfg, out_dir=None):
            from trajopt.studies import FigureSpec, StudyResult
            from trajopt.tables import Table

            return StudyResult(
                name="horizon",
                title="MPC horizon study",
                findings=["horizon grid 1, 2, 3"],
                config={"horizons": "1, 2, 3"},
                tables=[Table("per horizon", ["H", "cost"], [[1, 2.5]], csv="horizon.csv")],
                figures=[
                    FigureSpec(
                        "a", lambda fig: fig.add_subplot().plot([1, 2, 3]), "cost against H"
                    ),
                    FigureSpec("b", lambda fig: fig.add_subplot(), "vector"),
                ],
                summary={"best_H": 3},
            )

    from trajopt import studies

    monkeypatch.setattr(studies, "horizon_study", FakeStudies.horizon_study)
    doc = report.Document("T", tmp_path)
    doc.start_section("MPC horizon study")
    res = report.section_horizon_study(doc, report.ReportConfig.make(True), tmp_path)
    assert res == {"status": "ok", "best_H": 3}
    assert doc.n_figures == 2 and doc.n_tables == 2
    assert read_csv(tmp_path / "horizon.csv") == [{"H": "1", "cost": "2.5"}]
    doc.save(tmp_path / "t.pdf", lambda fig: None, {"Title": "T"})
    _, text = pdf_text(tmp_path / "t.pdf")
    assert "horizon grid 1, 2, 3" in text and "Figure 1: cost against H" in text


def test_long_table_continues_across_pages(tmp_path):
    doc = report.Document("T", tmp_path)
    doc.start_section("Long")
    rows = [[k, float(k) ** 0.5, "text " * (k % 7)] for k in range(150)]
    doc.table(report.Table("many rows", ["k", "sqrt k", "words"], rows, csv="long.csv"))
    assert len(doc.pages) >= 3
    doc.save(tmp_path / "t.pdf", lambda fig: None, {"Title": "T"})
    _, text = pdf_text(tmp_path / "t.pdf")
    assert "Table 1 (continued)" in text and "149" in text
    back = read_csv(tmp_path / "long.csv")
    assert len(back) == 150 and float(back[2]["sqrt k"]) == pytest.approx(math.sqrt(2), 1e-15)


def test_table_edge_cases_terminate(tmp_path):
    doc = report.Document("T", tmp_path)
    doc.start_section("Edge cases")
    doc.table(report.Table("header only", ["a", "b"], []))
    tall = "\n".join(f"line {k}" for k in range(120))  # one row taller than a page
    doc.table(report.Table("tall row", ["a", "b"], [[1, "x"], [2, tall], [3, "y"]]))
    assert doc.n_tables == 2 and len(doc.pages) >= 2


def test_table_rejects_ragged_rows():
    with pytest.raises(ValueError, match="row 1 has 1 values for 2 columns"):
        report.Table("t", ["a", "b"], [[1, 2], [3]])


def test_wrap_respects_width():
    text = "the quick brown fox jumps over the lazy dog " * 20
    lines = report.wrap(text, 3.0, 9.0)
    assert len(lines) > 5
    assert all(report.text_width(line, 9.0) <= 3.0 for line in lines)
    assert " ".join(lines).split() == text.split()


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


def test_interrupted_study_stops_the_report_and_keeps_the_old_pdf(tmp_path, monkeypatch):
    """Regression: SIGINT/SIGTERM inside a study (SweepInterrupted) was caught as a failed
    section, the next study started, and a PDF with a FAILED page replaced the previous one."""
    import signal

    from trajopt.sweep import SweepInterrupted

    ran = []

    def interrupted(pdf, cfg, out_dir):
        ran.append("first")
        raise SweepInterrupted("study interrupted by SIGTERM", 3, 8, int(signal.SIGTERM))

    def later(pdf, cfg, out_dir):
        ran.append("second")
        return {}

    old = tmp_path / "comparison.pdf"
    old.write_bytes(b"previous report")
    sections = [report.Section("A", interrupted), report.Section("B", later)]
    monkeypatch.setattr(report, "DOCUMENTS", [("comparison.pdf", "T", sections)])
    with pytest.raises(SweepInterrupted):
        report.build(tmp_path, quick=True, progress=False)
    assert ran == ["first"]
    assert old.read_bytes() == b"previous report"
    assert not (tmp_path / "report-summary.json").exists()


def test_cli_report_with_a_failed_section_prints_one_line(tmp_path, monkeypatch, capsys):
    from trajopt import cli

    def broken(pdf, cfg, out_dir):
        raise RuntimeError("kaboom")

    monkeypatch.setattr(report, "DOCUMENTS", [("t.pdf", "T", [report.Section("A", broken)])])
    rc = cli.main(["report", "--quick", "--out", str(tmp_path), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and err[0].startswith("error: report sections failed")
    assert (tmp_path / "t.pdf").is_file()  # written, with the failed page


def test_table_to_markdown_one_line_per_row_and_one_period():
    """Table.to_markdown (used by the notebooks): a newline inside a cell stays in its row, '|'
    is escaped, and a title that ends in '.' does not get a second one."""
    from trajopt.report import Table

    t = Table("Runs.", ["a", "b"], [["x\ny", "p|q"], [1.5, None]], caption="Cap.")
    md = t.to_markdown()
    lines = md.splitlines()
    assert lines[0] == "**Runs.** Cap."
    assert lines[2:] == [
        "| a | b |",
        "|---|---|",
        "| x y | p\\|q |",
        f"| {t.cells()[1][0]} | {t.cells()[1][1]} |",
    ]
    assert Table("Runs", ["a"], [["1"]]).to_markdown().startswith("**Runs.**")
