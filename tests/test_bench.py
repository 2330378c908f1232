"""Tests for how the benchmark is presented: the performance section of comparison.pdf and the
generated tables of docs/performance.md; and the layering (bench never imports the reports).

The benchmark's own measurements are tested in tests/test_cli.py and tests/test_fast.py (no
timing is asserted anywhere).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest
from pypdf import PdfReader

from trajopt import bench, report
from trajopt.report import Document, Section, perfdoc
from trajopt.report.sections import performance

ROOT = Path(__file__).resolve().parent.parent


def tiny_bench_config(level: str) -> bench.BenchConfig:
    return bench.BenchConfig(
        level=level,
        mpc_states=2,
        mpc_horizon=2,
        ipopt=False,
        attitude_batch=2000,
        attitude_repeats=1,
        agents=(5, 7),
        horizons=(1, 2),
        scaling_steps=1,
        case_budget_s=30.0,
        total_budget_s=60.0,
    )


@pytest.fixture(scope="module")
def tiny_result():
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(bench.BenchConfig, "make", classmethod(lambda cls, lv: tiny_bench_config(lv)))
        return bench.run("quick", ipopt=False)


def page_text(out: Path, cfg: report.ReportConfig) -> str:
    docs = [Document("p.pdf", "P", [Section("Performance", performance.section)])]
    report.build(out, True, config=cfg, documents=docs)
    text = " ".join(p.extract_text() for p in PdfReader(out / "p.pdf").pages)
    return " ".join(text.split())


def test_performance_page_uses_bench_json_only_from_this_code(tmp_path, monkeypatch, tiny_result):
    """Regression: the page reused any <out>/bench.json, whatever code or solver versions had
    measured it."""
    monkeypatch.setattr(
        bench.BenchConfig, "make", classmethod(lambda cls, lv: tiny_bench_config(lv))
    )
    bench.write_json(tiny_result, tmp_path / "bench.json")
    cfg = report.ReportConfig.make(True, progress=False, controllers=("mpc",))
    text = page_text(tmp_path, cfg)
    assert "Numbers from bench.json" in text and "with this code" in text
    assert "Finding. The fast ConvexMPC backend took" in text
    summary = json.loads((tmp_path / "report-summary.json").read_text())
    res = summary["documents"]["p.pdf"]["sections"][0]["result"]
    assert res["source"].startswith("Numbers from bench.json") and res["level"] == "quick"
    stale = json.loads((tmp_path / "bench.json").read_text())
    stale["code"] = "0123456789abcdef"
    (tmp_path / "bench.json").write_text(json.dumps(stale))
    text = page_text(tmp_path, cfg)
    assert "was measured with other trajopt code" in text
    assert "Numbers measured while this report was built" in text


def test_performance_page_without_mpc_says_so(tmp_path, monkeypatch):
    monkeypatch.setattr(
        bench.BenchConfig, "make", classmethod(lambda cls, lv: tiny_bench_config(lv))
    )
    cfg = report.ReportConfig.make(True, progress=False, controllers=("gradient",))
    text = page_text(tmp_path, cfg)
    assert "The MPC step comparison was not run" in text and "Scaling of the fast MPC step" in text


def test_docs_performance_tables_equal_the_recorded_results():
    """The generated blocks of docs/performance.md are what their recorded JSON files give:
    rerun `python -m trajopt.report.perfdoc` after recording a new benchmark."""
    doc = ROOT / "docs" / "performance.md"
    blocks = perfdoc.generated_blocks(doc.read_text())
    assert blocks, "docs/performance.md has no generated block"
    for src, body, _ in blocks:
        res = json.loads((ROOT / src).read_text())
        assert body == perfdoc.render_bench_markdown(res, src), src


def test_perfdoc_rewrites_only_the_generated_blocks(tmp_path, tiny_result):
    (tmp_path / "r.json").write_text(json.dumps(tiny_result))
    doc = tmp_path / "docs" / "p.md"
    doc.parent.mkdir()
    doc.write_text(
        "# t\n<!-- BEGIN GENERATED FROM r.json -->\nstale\n<!-- END GENERATED -->\nend\n"
    )
    assert perfdoc.update_doc(doc) is True
    text = doc.read_text()
    assert text.startswith("# t\n<!-- BEGIN") and text.endswith("<!-- END GENERATED -->\nend\n")
    assert "stale" not in text and "| 7 | 2 | 14 |" in text
    assert perfdoc.update_doc(doc) is False
    doc.write_text("<!-- BEGIN GENERATED FROM missing.json -->\n<!-- END GENERATED -->\n")
    with pytest.raises(Exception, match="missing.json: no such file"):
        perfdoc.update_doc(doc)


def test_bench_does_not_import_the_reports():
    """The bench <-> report cycle is gone: bench.py names no report module, and importing it
    loads none."""
    tree = ast.parse((ROOT / "trajopt" / "bench.py").read_text())
    imported = [
        n.module if isinstance(n, ast.ImportFrom) else a.name
        for n in ast.walk(tree)
        if isinstance(n, ast.Import | ast.ImportFrom)
        for a in (n.names if isinstance(n, ast.Import) else [n])
    ]
    assert not any("report" in (m or "") for m in imported), imported
    code = (
        "import sys, trajopt.bench; print(any(m.startswith('trajopt.report') for m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
