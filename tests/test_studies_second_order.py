"""The second-order study runs both exp-map models on the same runs and reports each one's own
closed loop (rerun here independently of the run pipeline)."""

from __future__ import annotations

import warnings

import numpy as np

from trajopt import scenario as S
from trajopt.controllers import ConvexMPC
from trajopt.simulate import simulate
from trajopt.studies import StudyConfig, second_order_study

GRID = {"horizons": (2,), "scenarios": (("random-rigid-4", 0),), "steps": 25}


def test_second_order_study_reports_each_models_own_closed_loop(tmp_path):
    res = second_order_study(StudyConfig(quick=True, jobs=1), out_dir=tmp_path, **GRID)
    rows = {(r[0], r[1]): r for r in res.table("second_order_summary").rows}
    assert set(rows) == {("first-order", 2), ("second-order", 2)}
    runs = {r[0]: r for r in res.csv_only[0].rows}
    sc = S.named("random-rigid-4", 0)
    for label, model in (("first-order", "first_order"), ("second-order", "second_order")):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            tr = simulate(sc, ConvexMPC(horizon=2, attitude_model=model), steps=25, stop_tol=1e-8)
        so3 = max(i["so3_distance"] for i in tr.info)
        final = runs[label][5]
        assert np.isclose(final, tr.bearing_error[-1], rtol=1e-6, atol=1e-12)
        assert np.isclose(runs[label][6], so3, rtol=1e-6, atol=1e-12)
    assert any("second-order" in f for f in res.findings)
    # the two models are different programs: their closed loops differ
    assert runs["first-order"][5] != runs["second-order"][5]
    # a second call resumes: nothing recomputed
    again = second_order_study(StudyConfig(quick=True, jobs=1), out_dir=tmp_path, **GRID)
    assert again.summary["computed"] == 0 and again.summary["skipped"] == 2
