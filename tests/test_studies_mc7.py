"""The 7-agent Monte Carlo (trajopt.studies.monte_carlo_7), on a small design: its goal table
agrees with ratios computed from the run files, its closest approach with brute-force distances,
it resumes, and the report sets its archive as it is."""

from __future__ import annotations

import json

import numpy as np
import pytest

from trajopt.runs import RunRecord
from trajopt.simulate import Trajectory
from trajopt.studies import StudyConfig, monte_carlo_7
from trajopt.studies.monte_carlo_7 import (
    MonteCarlo7Settings,
    closest_approach,
    present_monte_carlo_7,
)
from trajopt.studies.stored import Archive, archive_path, stored_or_quick

SMALL = {"n": 4, "targets": 2, "horizons": (2,), "steps": 70}
#: Methods of the small design (mpc and ipopt, and dmpc where it is registered).
METHODS = len(MonteCarlo7Settings.make(StudyConfig(quick=True), **SMALL).methods())


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("mc7")
    cfg = StudyConfig(quick=True, jobs=1)
    return out, cfg, monte_carlo_7(cfg, out_dir=out, **SMALL)


def _records(out) -> dict[str, RunRecord]:
    runs = out / "studies" / "monte-carlo-7" / "quick" / "runs"
    recs = [RunRecord.from_dict(json.loads(p.read_text())) for p in runs.glob("*.json")]
    return {r.id: r for r in recs}


def test_goal_ratios_are_those_of_the_run_files(small):
    out, _, res = small
    recs = _records(out)
    assert len(recs) == 2 * METHODS
    steps = {}
    for r in recs.values():
        cap = SMALL["steps"]
        steps[(r.spec.controller, r.spec.seed)] = r.steps_to_1e_6 or cap
    mpc = [steps[("mpc", s)] for s in (0, 1)]
    ipo = [steps[("ipopt", s)] for s in (0, 1)]
    row = res.table("monte_carlo_7_target").rows[0]
    assert row[0] == "mpc" and row[1] == 2
    assert row[3] == pytest.approx(np.median(mpc) / np.median(ipo))
    assert row[4] == pytest.approx(max(a / b for a, b in zip(mpc, ipo, strict=True)))
    summary = {r[0]: r for r in res.table("monte_carlo_7_summary").rows}
    assert (
        summary["ipopt"][4]
        == f"{sum(r.reached(1e-6) for r in recs.values() if r.spec.controller == 'ipopt')}/2"
    )


def test_closest_approach_is_the_smallest_pair_distance_over_the_start(small):
    out, _, res = small
    folder = out / "studies" / "monte-carlo-7" / "quick" / "trajectories"
    path = sorted(folder.glob("*__mpc__*.npz"))[0]
    tr = Trajectory.load(path)
    P = tr.positions
    n = P.shape[1]
    d = np.linalg.norm(P[:, :, None] - P[:, None], axis=-1)[:, *np.triu_indices(n, 1)]
    want = d.min() / d[0].min()  # 4 agents: every pair is guarded
    assert closest_approach(P, n, tr.edges) == pytest.approx(want, rel=1e-12)
    row = next(r for r in res.table("monte_carlo_7_runs").rows if r[1] == "mpc H=2"
               and f"s{r[0]}__" in path.name)  # fmt: skip
    assert row[9] == pytest.approx(closest_approach(P, n, tr.edges))


def test_rerun_resumes_and_the_report_sets_the_archive_as_it_is(small, tmp_path):
    out, cfg, res = small
    again = monte_carlo_7(cfg, out_dir=out, **SMALL)
    assert again.summary["computed"] == 0 and again.summary["skipped"] == 2 * METHODS
    arch = Archive.load(archive_path(out, "monte-carlo-7", quick=True))
    arch.code = "feedfacefeedface"
    dest = archive_path(tmp_path, "monte-carlo-7")
    dest.parent.mkdir(parents=True)
    arch.save(dest)

    def never(*a, **k):
        raise AssertionError("recomputed")

    got = stored_or_quick("monte-carlo-7", never, present_monte_carlo_7, cfg, tmp_path, "c", "1h")
    assert "feedfacefeedface" in got.text[0]
    assert got.table("monte_carlo_7_target").rows == res.table("monte_carlo_7_target").rows


def test_dmpc_rows_only_where_it_is_registered(monkeypatch):
    import importlib

    mod = importlib.import_module("trajopt.studies.monte_carlo_7")  # the function shadows it

    s = mod.MonteCarlo7Settings.make(StudyConfig(), horizons=(5,))
    monkeypatch.setattr(mod, "registered", lambda c, horizon=False: False)
    assert [m.label for m in s.methods()] == ["mpc H=5", "ipopt H=5"]
    monkeypatch.setattr(mod, "registered", lambda c, horizon=False: True)
    assert [m.label for m in s.methods()] == ["mpc H=5", "ipopt H=5", "dmpc H=5"]
