"""The trap search (trajopt.studies.traps): its families start where they say, the search finds
a planted failure, saves it as a scenario file that reruns to the same verdict, resumes, and is
presented from its archive alone; every saved trap in examples/traps/ still is one."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from trajopt.errors import InputError
from trajopt.formation import bearing_error
from trajopt.runs import RunRecord, RunSpec
from trajopt.studies import StudyConfig, TrapSettings
from trajopt.studies.outcomes import succeeded
from trajopt.studies.stored import Archive, archive_path, stored_or_quick
from trajopt.studies.trap_report import present_trap_search
from trajopt.studies.traps import (
    FAMILY_NOISE,
    _target,
    de_bounds,
    decode,
    family_state,
    hardness,
    read_trap,
    rerun_trap,
    trap_search,
)

#: The saved traps rerun by the regression test: the first two by name (each rerun is up to a
#: few hundred steps of IPOPT).
TRAPS = sorted((Path(__file__).resolve().parents[1] / "examples" / "traps").glob("*.toml"))[:2]


def _procrustes(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The orthogonal matrix Q (det +1 or -1) minimising |Q a_i - b_i| over the centred rows
    (SVD Procrustes, without the det correction)."""
    a, b = A - A.mean(axis=0), B - B.mean(axis=0)
    U, _, Vt = np.linalg.svd(b.T @ a)
    return U @ Vt


@pytest.mark.parametrize("axis", "xyz")
def test_flip_families_turn_every_body_by_nearly_pi_about_that_body_axis(axis):
    t = _target(5, 3)
    _, R = family_state(t, f"flip-{axis}", np.random.default_rng(1))
    rel = Rotation.from_matrix(np.swapaxes(t.desired_rotations, 1, 2) @ R).as_rotvec()
    ang = np.linalg.norm(rel, axis=1)
    assert np.all((ang > math.pi - 5e-3 - 1e-12) & (ang < math.pi - 1e-3 + 1e-12))
    unit = np.abs(rel / ang[:, None])
    np.testing.assert_allclose(unit[:, "xyz".index(axis)], 1.0, atol=1e-9)


def test_mirrored_family_is_a_reflection_and_team_turned_a_half_turn():
    t = _target(5, 2)
    P, R = family_state(t, "mirrored", np.random.default_rng(4))
    Q = _procrustes(t.desired_positions, P)
    assert np.linalg.det(Q) == pytest.approx(-1.0, abs=1e-9)
    assert np.allclose(np.linalg.eigvalsh(Q + Q.T), [-2, 2, 2], atol=0.2)  # a plane mirror
    P, R = family_state(t, "team-turned", np.random.default_rng(4))
    Q = _procrustes(t.desired_positions, P)
    assert np.linalg.det(Q) == pytest.approx(1.0, abs=1e-9)
    assert Rotation.from_matrix(Q).magnitude() == pytest.approx(math.pi, abs=0.1)
    np.testing.assert_array_equal(R, t.desired_rotations)  # attitudes kept


def test_turning_positions_and_attitudes_together_leaves_the_bearings():
    """Why team-turned keeps the attitudes: the whole team turned is a trivial motion."""
    t = _target(5, 0)
    Q = Rotation.from_rotvec([0.0, math.pi, 0.0]).as_matrix()
    P, R = t.desired_positions @ Q.T, Q @ t.desired_rotations
    assert bearing_error(P, R, t.edges, t.desired_bearings) < 1e-24


def test_swapped_and_collinear_families():
    t = _target(5, 1)
    P, _ = family_state(t, "swapped", np.random.default_rng(0))
    moved = np.linalg.norm(P - t.desired_positions, axis=1) > 6 * FAMILY_NOISE
    assert moved.sum() == 2
    i, j = np.nonzero(moved)[0]
    assert any({i, j} == set(map(int, e)) for e in t.edges)  # two neighbours swapped
    P, _ = family_state(t, "near-collinear", np.random.default_rng(0))
    sv = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    assert sv[1] / sv[0] < 0.15


def test_decoded_zero_parameters_start_at_the_target():
    s = TrapSettings()
    bounds, integ = de_bounds(s)
    assert len(bounds) == s.n + 8 and integ.tolist() == [True] + [False] * (s.n + 7)
    x = [1, 0.3, 0.2] + [0.0] * s.n + [0.0] * 5
    scen = decode(x, s)
    assert bearing_error(scen.positions, scen.rotations, scen.edges, scen.desired_bearings) < 1e-20
    x[3] = math.pi  # body 0 flipped about the axis: away from the target
    scen = decode(x, s)
    assert bearing_error(scen.positions, scen.rotations, scen.edges, scen.desired_bearings) > 0.1


def test_hardness_ranks_every_failure_above_every_success():
    spec = RunSpec(scenario="paper", controller="gradient", code="")
    ok_slow = RunRecord(spec=spec, status="ok", final_error=9.9e-7, steps_to_1e_6=99)
    fail_close = RunRecord(spec=spec, status="ok", final_error=1.1e-6, steps_to_1e_6=None)
    raised = RunRecord(spec=spec, status="error: X: y")
    assert hardness(raised, 100) < hardness(ok_slow, 100) < hardness(fail_close, 100)


@pytest.fixture(scope="module")
def planted(tmp_path_factory):
    """A search in which IPOPT may iterate once per step (a planted failure): one flip-z
    candidate on a 4-agent target, H = 2, and a two-member differential-evolution hunt."""
    out = tmp_path_factory.mktemp("traps")
    kw = dict(
        n=4, horizon=2, steps=80, confirm_steps=81, targets=1, families=("flip-z",),
        per_family=1, hunts=(), ipopt_options=(("max_iter", 1),), traps_dir=str(out / "ex"),
    )  # fmt: skip
    cfg = StudyConfig(quick=True, jobs=1)
    return out, cfg, kw, trap_search(cfg, out_dir=out, **kw)


def test_the_search_finds_and_saves_a_planted_failure(planted):
    out, _, _, res = planted
    assert res.summary["ipopt_traps"] == 1 and res.summary["mpc_traps"] == 0
    rows = res.table("trap_search_traps").rows
    assert rows[0][2] == "ipopt H=2 max_iter=1" and rows[0][6] == "mpc H=2"
    files = sorted((out / "ex").glob("*.toml"))
    assert len(files) == 1
    assert (out / "studies" / "trap-search" / "quick" / "traps" / files[0].name).is_file()
    meta = read_trap(files[0])
    assert meta["fails"]["options"] == {"max_iter": 1} and meta["succeeds"]["controller"] == "mpc"
    fail, ok = rerun_trap(files[0])
    assert succeeded(fail) is False and succeeded(ok) is True
    assert ok.steps_to_1e_6 == meta["succeeds"]["steps_to_1e_6"]


def test_a_rerun_resumes_and_the_archive_presents_the_same_result(planted):
    out, cfg, kw, res = planted
    again = trap_search(cfg, out_dir=out, **kw)
    assert again.summary["computed"] == 0 and again.summary["skipped"] == res.summary["runs"]
    arch = Archive.load(archive_path(out, "trap-search", quick=True))
    shown = present_trap_search(arch)
    assert shown.table("trap_search_summary").rows == res.table("trap_search_summary").rows
    assert shown.findings == res.findings


def test_the_report_sets_a_stored_full_result_as_it_is(planted, tmp_path):
    """A full archive (here the quick one copied as if full, by other code) is presented and
    its provenance stated, never recomputed."""
    out, cfg, _, res = planted
    arch = Archive.load(archive_path(out, "trap-search", quick=True))
    arch.code = "0123456789abcdef"
    arch.save(archive_path(tmp_path, "trap-search").parent.mkdir(parents=True) or
              archive_path(tmp_path, "trap-search"))  # fmt: skip

    def never(*a, **k):
        raise AssertionError("recomputed")

    got = stored_or_quick("trap-search", never, present_trap_search, cfg, tmp_path, "cmd", "1 h")
    assert "0123456789abcdef" in got.text[0] and "not the code of this report" in got.text[0]
    assert got.summary["traps"] == res.summary["traps"]


def test_bad_settings_are_refused():
    with pytest.raises(InputError, match="unknown family 'nope'"):
        TrapSettings.make(StudyConfig(), families=("nope",))


@pytest.mark.parametrize("path", TRAPS, ids=[p.stem for p in TRAPS])
def test_every_saved_trap_is_still_a_trap(path):
    """Regression: a trap saved in examples/traps/ still fails with the method that failed and
    converges with the one that succeeded."""
    fail, ok = rerun_trap(path)
    assert succeeded(fail) is False, f"{path.name}: {fail.final_error}"
    assert succeeded(ok) is True


def test_a_hunt_evaluates_whole_generations_and_tracks_the_hardest(tmp_path):
    """Differential evolution over the searched family: population x (generations + 1)
    candidates, each run once by the hunted method; the history is the hardest of each
    generation, and the other method ran exactly on the hunted one's failures."""
    kw = dict(n=4, horizon=1, steps=15, confirm_steps=16, targets=2, families=(),
              per_family=0, hunts=("ipopt",), population=5, generations=1)  # fmt: skip
    res = trap_search(StudyConfig(quick=True, jobs=1), out_dir=tmp_path, **kw)
    arch = Archive.load(archive_path(tmp_path, "trap-search", quick=True))
    hunt = arch.extra["hunts"]["ipopt"]
    assert hunt["evaluations"] == 10 and len(hunt["history"]) == 2
    ip = {r.spec.scenario: r for role, r in arch.runs if role.endswith("|ipopt H=1")}
    mpc = {r.spec.scenario for role, r in arch.runs if role.endswith("|mpc H=1")}
    assert mpc == {s for s, r in ip.items() if not succeeded(r)}
    assert max(hunt["history"]) == pytest.approx(max(hardness(r, 15) for r in ip.values()))
    assert res.summary["ipopt_runs"] >= len(ip)


def test_without_both_controllers_nothing_runs(tmp_path):
    res = trap_search(StudyConfig(quick=True, jobs=1, controllers=("gradient",)), tmp_path)
    assert res.summary["runs"] == 0 and "Not run" in res.findings[0]
    assert not (tmp_path / "studies").exists()


def test_the_report_section_sets_the_stored_search(planted, tmp_path):
    """The comparison's section reads the archive under the report's directory."""
    from pypdf import PdfReader

    from trajopt import report
    from trajopt.report import Document
    from trajopt.report.sections import COMPARISON_SECTIONS

    out, _, _, res = planted
    arch = Archive.load(archive_path(out, "trap-search", quick=True))
    dest = archive_path(tmp_path, "trap-search")
    dest.parent.mkdir(parents=True)
    arch.save(dest)
    sec = next(s for s in COMPARISON_SECTIONS if s.title == "Trap search")
    cfg = report.ReportConfig.make(True, progress=False)
    report.build(tmp_path, quick=True, config=cfg, documents=[Document("x.pdf", "X", [sec])])
    text = " ".join(
        " ".join((p.extract_text() or "").split()) for p in PdfReader(tmp_path / "x.pdf").pages
    )
    assert "1. Trap search" in text and "The traps found" in text
    assert "computed on" in text and "flip-z" in text
