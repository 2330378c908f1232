"""The decentralized benchmark block of ``trajopt bench`` and the "Scale" section of
comparison.pdf that presents it (no timing is asserted: the block's structure, its fits against
a fit computed here by hand, and the section's numbers read back from the PDF)."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from pypdf import PdfReader

from trajopt import bench, bench_decentralized, report
from trajopt.controllers.decentralized import register_agent_solver, unregister_agent_solver
from trajopt.controllers.decentralized.solvers import ClarabelAgents
from trajopt.provenance import code_fingerprint
from trajopt.report import Document, Section
from trajopt.report.sections import scale

TINY = {
    "agents": (7, 10),
    "steps": 1,
    "states": 2,
    "budget_s": 60.0,
    "convergence": ((7, 1, 3),),
}


@pytest.fixture(scope="module")
def tiny_block():
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(bench_decentralized.LEVELS, "tiny", TINY)
        return bench_decentralized.bench_decentralized("tiny", horizon=2)


def test_block_has_the_agent_solve_beside_the_central_step(tiny_block):
    d = tiny_block
    a = d["agent"]
    assert a["agents"] == 7 and a["horizon"] == 2 and a["states"] == 3
    assert d["agent_median_s"] > 0 and d["central_fast_median_s"] > 0
    assert math.isclose(
        d["agent_speedup_vs_central"], d["central_fast_median_s"] / d["agent_median_s"]
    )
    assert len(a["central_times_s"]) == len(a["team_times_s"]) == 3
    # the solve alone: one per agent and state; the share: of batches of >= 1 problems
    assert len(a["agent_alone_times_s"]) == 7 * 3
    assert d["agent_median_s"] == float(np.median(a["agent_alone_times_s"]))
    assert d["agent_share_median_s"] > 0 and d["agent_share_batch"] >= 1
    assert math.isclose(
        d["agent_share_speedup_vs_central"],
        d["central_fast_median_s"] / d["agent_share_median_s"],
    )


class _Batched(ClarabelAgents):
    """A stand-in for a batched solver: every call costs at least SLEEP seconds whatever its
    batch, and reports each agent's share of the call (call time / batch), as the IPM does."""

    SLEEP = 0.05
    sizes: list[int] = []

    def solve(self, prog, agents, select, settings):
        t = time.perf_counter()
        time.sleep(self.SLEEP)
        out = super().solve(prog, agents, select, settings)
        _Batched.sizes.append(len(select))
        out.batch[:] = len(select)
        out.wall_time[:] = (time.perf_counter() - t) / len(select)
        return out


def test_agent_median_is_a_solve_alone_not_a_share_of_a_batch():
    """``agent_median_s`` is one agent's program solved alone (a batch of one: it costs at least
    the call's fixed SLEEP), and the amortised share of the batched calls is reported beside
    it, named as such, with its batch size."""
    register_agent_solver("batched-stand-in", _Batched)
    _Batched.sizes = []
    try:
        a = bench_decentralized.bench_agent(states=1, horizon=2, solver="batched-stand-in")
    finally:
        unregister_agent_solver("batched-stand-in")
    alone = a["agent_alone_times_s"]
    # the 7 solves after the last step are batches of one
    assert len(alone) == 7 * 2 and _Batched.sizes[-7:] == [1] * 7
    assert min(alone) >= _Batched.SLEEP and a["agent_median_s"] >= _Batched.SLEEP
    assert a["agent_share_batch"] > 1  # Gauss-Seidel colour classes of several agents
    assert a["agent_median_s"] == float(np.median(alone))


def test_block_scaling_rows_and_exponent(tiny_block):
    """Two sizes: the exponent is log(t2 / t1) / log(N2 / N1) of the two rows' medians."""
    rows = tiny_block["scaling"]
    assert [r["agents"] for r in rows] == [7, 10]
    assert all(r["horizon"] == 2 and r["median_s"] > 0 and r["steps"] == 1 for r in rows)
    t1, t2 = rows[0]["median_s"], rows[1]["median_s"]
    expect = math.log(t2 / t1) / math.log(10 / 7)
    assert math.isclose(tiny_block["scaling_exponent"], expect, rel_tol=1e-9)
    assert tiny_block["n1000_h10_s"] is None


def test_block_convergence_rows_record_a_missed_budget(tiny_block):
    """3 steps at H = 1 do not reach 1e-6 on paper_rigid(0): recorded as None with the final
    error, never as a number of steps."""
    (row,) = tiny_block["convergence"]
    assert row["agents"] == 7 and row["budget"] == 3 and row["scenario"] == "paper-rigid"
    assert row["central_steps"] is None and row["decentralized_steps"] is None
    assert row["central_final_error"] > 1e-6 and row["decentralized_final_error"] > 1e-6
    assert row["central_stop_reason"] == row["decentralized_stop_reason"] == "steps"
    assert row["central_steps_run"] == row["decentralized_steps_run"] == 3
    assert row["steps_ratio"] is None


def test_bench_run_carries_the_block_and_measures_a_configuration_once(monkeypatch):
    """``trajopt bench`` wiring: the level's ``decentralized`` level is run into the result;
    a second run of the same configuration in the process is the first result (copied)."""
    calls = []

    def fake(level, progress=None, **kw):
        calls.append(level)
        return {"level": level, "scaling": []}

    cfg = bench.BenchConfig(
        level="quick", mpc_states=2, mpc_horizon=2, ipopt=False, attitude_batch=2000,
        attitude_repeats=1, agents=(5,), horizons=(1,), scaling_steps=1, case_budget_s=30.0,
        total_budget_s=60.0, decentralized="tiny",
    )  # fmt: skip
    monkeypatch.setattr(bench.BenchConfig, "make", classmethod(lambda cls, lv: cfg))
    monkeypatch.setattr(bench_decentralized, "bench_decentralized", fake)
    monkeypatch.setattr(bench, "_RUNS", {})
    a = bench.run("quick", mpc=False)
    b = bench.run("quick", mpc=False)
    assert calls == ["tiny"] and a["decentralized"] == {"level": "tiny", "scaling": []}
    assert a == b and a is not b
    assert "DecentralizedMPC (tiny)" not in bench.format_table({**a, "decentralized": None})


def test_power_fit_recovers_a_power_law():
    rng = np.random.default_rng(0)
    n = np.array([7, 30, 100, 300, 1000])
    fit = scale.power_fit(
        list(zip(n, 0.02 * n**1.3 * np.exp(1e-3 * rng.normal(size=5)), strict=True))
    )
    assert abs(fit["exponent"] - 1.3) < 5e-3 and abs(fit["coefficient"] / 0.02 - 1) < 2e-2
    assert scale.power_fit([(7, 1.0)]) is None and scale.power_fit([(7, 1.0), (7, 2.0)]) is None


def _synthetic_result() -> dict:
    """A benchmark result of this code with exact power laws: centralized 1e-3 N^1.4 at H = 10
    (and a row at H = 5 that the section must ignore), decentralized 2e-2 N^0.9."""
    ns = (7, 30, 100, 300)
    cen = [{"agents": n, "horizon": 10, "median_s": 1e-3 * n**1.4, "statuses": ["optimal"]}
           for n in ns]  # fmt: skip
    cen.append({"agents": 7, "horizon": 5, "median_s": 50.0, "statuses": ["optimal"]})
    dec = [{"agents": n, "horizon": 10, "median_s": 2e-2 * n**0.9} for n in ns]
    dec.append({"agents": 1000, "horizon": 10, "median_s": None, "skipped": True})
    conv = [
        {"scenario": "paper-rigid", "agents": 7, "horizon": 3, "budget": 300,
         "central_steps": 100, "decentralized_steps": 120, "steps_ratio": 1.2,
         "central_final_error": 9e-7, "decentralized_final_error": 8e-7,
         "central_step_median_s": 0.01, "decentralized_step_median_s": 0.2},
        {"scenario": "sparse-rigid-30", "agents": 30, "horizon": 3, "budget": 400,
         "central_steps": None, "decentralized_steps": 302, "steps_ratio": None,
         "central_final_error": 48.0, "decentralized_final_error": 9e-7,
         "central_step_median_s": 0.05, "decentralized_step_median_s": 0.6},
        {"scenario": "sparse-rigid-100", "agents": 100, "horizon": 3, "budget": 400,
         "central_steps": 150, "decentralized_steps": None, "steps_ratio": None,
         "central_final_error": 9e-7, "decentralized_final_error": 3.5,
         "central_stop_reason": "converged", "central_steps_run": 150,
         "decentralized_stop_reason": "collision: agents 4 and 9 at step 57",
         "decentralized_steps_run": 57,
         "central_step_median_s": 0.1, "decentralized_step_median_s": 0.9},
    ]  # fmt: skip
    return {
        "level": "quick",
        "code": code_fingerprint(),
        "date": "2026-12-17 12:00:00 +0000",
        "machine_before": {"loadavg": [1.0, 1.0, 1.0]},
        "scaling": cen,
        "decentralized": {
            "scaling": dec,
            "convergence": conv,
            "agent_median_s": 0.004,
            "agent_share_median_s": 0.0025,
            "agent_share_batch": 3.0,
            "central_fast_median_s": 0.08,
            "options": {},
        },
    }


def test_scale_section_shows_the_fitted_exponents_and_steps(tmp_path):
    """The section reads <out>/bench.json of this code, fits each controller's H = 10 rows (1.40
    and 0.90 here, exact power laws) and sets the steps to 1e-6 with the missed budget shown."""
    (tmp_path / "bench.json").write_text(json.dumps(_synthetic_result()))
    cfg = report.ReportConfig.make(True, progress=False, controllers=("mpc",))
    docs = [Document("s.pdf", "S", [Section("Scale", scale.section, "scale")])]
    report.build(tmp_path, True, config=cfg, documents=docs)
    text = " ".join(p.extract_text() for p in PdfReader(tmp_path / "s.pdf").pages)
    text = " ".join(text.split())
    assert "Numbers from bench.json" in text
    assert "N^1.40" in text and "N^0.90" in text, text
    assert "> 400 (4.8e+01)" in text and "302" in text
    # a run the simulator stopped early shows why, not "> budget"
    assert "stopped at step 57: collision (3.5e+00)" in text, text
    # both agent figures, each named: the solve alone and the share of a batched call
    assert "solved alone took 4 ms (median) against 80 ms" in text, text
    assert "amortised share of a call was 2.5 ms" in text and "the 3 problems it" in text
    assert "> 400 (3.5e+00)" not in text
    summary = json.loads((tmp_path / "report-summary.json").read_text())
    res = summary["documents"]["s.pdf"]["sections"][0]["result"]
    assert res["fits"]["central"]["points"] == 4  # the H = 5 row is not fitted
    assert abs(res["fits"]["decentralized"]["exponent"] - 0.9) < 1e-9
    assert res["convergence"][1]["central_steps"] is None
    assert res["convergence"][2]["decentralized_stop_reason"].startswith("collision")


def test_table_lines_show_the_block(tiny_block):
    """What ``trajopt bench`` prints of the block: the agent solve with its target, one line per
    team size, the exponent as measured."""
    lines = bench_decentralized.format_lines(tiny_block)
    text = "\n".join(lines)
    assert lines[0].startswith("DecentralizedMPC (tiny), 7 agents, H = 2")
    assert "one agent's solve, alone" in text and "target <= 5 ms" in text
    assert "agent's share of a batched call" in text and "problems solved together" in text
    rows = [ln.split() for ln in lines if ln.split()[:2] in (["7", "2"], ["10", "2"])]
    assert [r[0] for r in rows] == ["7", "10"]
    assert f"{tiny_block['scaling_exponent']:.2f}" in text


def _stub_block(monkeypatch, horizon: int) -> dict:
    """The block at a level with one 1000-agent row, its measurements stubbed (each row's
    median 0.5 s): what the block makes of the rows, not a measurement."""
    level = {"agents": (1000,), "steps": 1, "states": 1, "budget_s": 60.0, "convergence": ()}
    monkeypatch.setitem(bench_decentralized.LEVELS, "stub", level)
    agent = {"agent_median_s": 1e-3, "agent_solver_median_s": 1e-3, "central_fast_median_s": 1e-2,
             "agent_speedup_vs_central": 10.0, "agents": 7, "horizon": horizon, "states": 1,
             "team_step_median_s": 1e-2}  # fmt: skip
    monkeypatch.setattr(bench_decentralized, "bench_agent", lambda *a, **k: dict(agent))
    row = {"median_s": 0.5, "cpu_median_s": 0.5, "peak_memory_mb": 1.0, "statuses": ["optimal"]}
    monkeypatch.setattr(
        bench_decentralized,
        "scaling_case",
        lambda n, h, steps, **o: {"agents": n, "horizon": h, **row},
    )
    return bench_decentralized.bench_decentralized("stub", horizon=horizon)


@pytest.mark.parametrize("horizon, expect", [(4, None), (10, 0.5)])
def test_the_1000_agent_figure_is_the_h10_row_only(monkeypatch, horizon, expect):
    """``n1000_h10_s`` and its printed "H = 10" line come from a 1000-agent row at H = 10 only:
    a 1000-agent row at another horizon is not reported as H = 10."""
    d = _stub_block(monkeypatch, horizon)
    assert d["scaling"][0]["agents"] == 1000 and d["scaling"][0]["horizon"] == horizon
    assert d["n1000_h10_s"] == expect
    line = next(ln for ln in bench_decentralized.format_lines(d) if "1000 agents" in ln)
    assert ("not run" in line) == (expect is None), line
