"""Reliability (issue 7): bad input named where it is, solver faults that never lose a run,
numerical edge cases, fuzzing of the loader and the public entry points.

What is tested elsewhere is not repeated here (``docs/reliability.md`` lists every case and its
test): the per-field Scenario checks and TOML errors of ``tests/test_scenario.py``, the CLI's
one-line errors of ``tests/test_cli.py``, log near pi and exp near zero in ``tests/test_lie.py``,
the simulator's collision guard in ``tests/test_simulate.py`` and the interrupted sweeps
(SIGINT, SIGTERM, SIGKILL of a worker) in ``tests/test_sweep.py``.

Faults are injected where they arise. Clarabel: ``clarabel.DefaultSolver.solve`` is wrapped,
its result's status word replaced (or an exception raised inside it), so that both ConvexMPC
backends read the fault exactly as a real one (through cvxpy's status map and exceptions for
``backend="cvxpy"``: ``NumericalError`` and ``InsufficientProgress`` raise ``SolverError``,
``MaxIterations`` gives ``user_limit``, ``AlmostSolved`` gives ``optimal_inaccurate``); plus real
failures from ``max_iter=1``. IPOPT: chosen steps are solved by the same NLP built with
``max_iter=1`` (a real ``Maximum_Iterations_Exceeded``), or IPOPT's return status is replaced;
plus real failures from ``tol=1e-300``.

Defects these tests found are fixed; their tests stay as regression tests (``docs/reliability.md``,
section 6).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any

import clarabel
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from trajopt import attitude, formation, lie, lift
from trajopt import scenario as sc
from trajopt.controllers import CONTROLLERS, make_controller
from trajopt.controllers.convex import RETRY_SETTINGS, ConvexMPC
from trajopt.controllers.convex import mpc as convex_mod
from trajopt.controllers.gradient import BearingGradient
from trajopt.controllers.ipopt import IpoptMPC, build_problem
from trajopt.controllers.lqr import LQRBaseline
from trajopt.errors import InputError
from trajopt.runs.record import trajectory_metrics
from trajopt.simulate import State, Trajectory, plant_step, simulate

I3 = np.eye(3)


# ------------------------------------------------------------------------------------ helpers
def quiet(fn, *args, **kwargs):
    """Call ``fn`` with NonRigidWarning silenced (the warning itself is tested on its own)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sc.NonRigidWarning)
        return fn(*args, **kwargs)


def small_kwargs() -> dict[str, Any]:
    """A valid 3-agent scenario (directed cycle plus one chord), exact desired bearings."""
    rng = np.random.default_rng(5)
    dp = np.array([[0.0, 0.0, 0.0], [1.0, 0.2, 0.1], [0.3, 1.1, -0.4]])
    edges = np.array([(0, 1), (1, 2), (2, 0), (0, 2)])
    return {
        "edges": edges,
        "desired_bearings": formation.bearings(dp, np.broadcast_to(I3, (3, 3, 3)), edges),
        "positions": dp + 0.1 * rng.standard_normal((3, 3)),
        "rotations": lie.random_rotation(rng, 3),
    }


def toml_value(v: Any) -> str:
    """TOML text of a value, inline tables and dates included (for the fuzzers)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return (
            "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        )
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, dt.date):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_string(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def toml_string(text: str) -> str:
    """A TOML basic string: backslash, quote and control characters escaped (TOML 1.0)."""
    out = []
    for ch in text:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def toml_text(d: dict[str, Any]) -> str:
    return "".join(f"{toml_string(k)} = {toml_value(v)}\n" for k, v in d.items())


def write(tmp: Path, name: str, d: dict[str, Any]) -> Path:
    path = tmp / name
    path.write_text(toml_text(d), encoding="utf-8")
    return path


# ============================================================================================
# 1. validation at the boundary
# ============================================================================================
def _rot_off(eps: float):
    def fn(kw):
        R = kw["rotations"].copy()
        R[1] = R[1] @ (I3 + eps * np.diag([1.0, 0.0, 0.0]))
        kw["rotations"] = R

    return fn


def _set(key, value):
    def fn(kw):
        kw[key] = value

    return fn


def _pos(agent, value):
    def fn(kw):
        p = kw["positions"].copy()
        p[agent] = value
        kw["positions"] = p

    return fn


def _unjoined_coincident(kw):
    """Agents 0 and 2 at one point while the only edges join agents 0 and 1."""
    kw["edges"] = np.array([(0, 1), (1, 0)])
    kw["desired_bearings"] = kw["desired_bearings"][[0, 0]] * [[1], [-1]]
    kw["positions"] = kw["positions"][[0, 1, 0]]


def _target(dp_change=None, **extra):
    """Give the scenario its desired configuration (optionally altered) and extra fields."""

    def fn(kw):
        dp = np.array([[0.0, 0.0, 0.0], [1.0, 0.2, 0.1], [0.3, 1.1, -0.4]])
        if dp_change is not None:
            dp = dp_change(dp)
        kw["desired_positions"] = dp
        kw.update(extra)

    return fn


#: (id, change to small_kwargs(), regex the ScenarioError message must match). Only cases that
#: tests/test_scenario.py does not already cover.
BAD_SCENARIOS = [
    (
        "rotation just beyond tolerance",
        _rot_off(1e-5),
        r"^rotations: agent 1 is not a rotation \(\|R\^T R - I\| = 2e-05, det = 1\.00001; tol",
    ),
    (
        "reflection says det -1",
        lambda kw: kw["rotations"].__setitem__(0, np.diag([1, 1, -1.0])),
        r"^rotations: agent 0 is a reflection \(\|R\^T R - I\| = 0, det = -1;",
    ),
    (
        "rotation scaled by 2",
        lambda kw: kw["rotations"].__setitem__(2, 2 * I3),
        r"^rotations: agent 2 is not a rotation \(\|R\^T R - I\| = 5\.2, det = 8;",
    ),
    (
        "NaN in W1",
        _set("W1", np.diag([1.0, np.nan, 1.0])),
        r"^W1: non-finite value at index \(1, 1\)",
    ),
    ("inf in W2", _set("W2", np.full((3, 3), np.inf)), r"^W2: non-finite value at index \(0, 0\)"),
    (
        "W1 symmetric indefinite",
        _set("W1", np.array([[1.0, 2, 0], [2, 1, 0], [0, 0, 1]])),
        r"^W1: weight matrix is not positive definite \(min eig -1\)",
    ),
    (
        "W2 huge and asymmetric",
        _set("W2", 1e300 * np.array([[1.0, 1, 0], [0, 1, 0], [0, 0, 1]])),
        r"^W2: weight matrix is not symmetric",
    ),
    ("W1 as text", _set("W1", "identity"), r"^W1: expected numbers of shape \(3, 3\)"),
    (
        "W1 = 1e308 I (regression: accepted, energy inf)",
        _set("W1", 1e308 * np.eye(3)),
        r"^W1: weight matrix entries must be at most 1e\+100 \(got 1e\+308",
    ),
    ("v_max NaN", _set("v_max", math.nan), r"^v_max: must be positive, got nan"),
    ("omega_max NaN", _set("omega_max", np.float64("nan")), r"^omega_max: must be positive"),
    ("v_max -inf", _set("v_max", -math.inf), r"^v_max: must be positive, got -inf"),
    ("v_max bool", _set("v_max", True), r"^v_max: expected a number, got bool"),
    ("v_max array", _set("v_max", np.ones(3)), r"^v_max: expected a number, got ndarray"),
    ("steps bool", _set("steps", True), r"^steps: expected an integer, got bool"),
    ("edges bool", _set("edges", np.ones((4, 2), bool)), r"^edges: .*integer agent indices.*bool"),
    ("edges text", _set("edges", [["0", "1"]]), r"^edges: .*integer agent indices"),
    ("edges NaN", _set("edges", np.array([[0, 1], [1, np.nan]])), r"^edges: .*row 1"),
    ("edges 1e300", _set("edges", np.full((4, 2), 1e300)), r"^edges: .*row 0"),
    ("edges ragged", _set("edges", [[0, 1], [1]]), r"^edges: "),
    ("edges 3-d", _set("edges", np.zeros((1, 2, 2), int)), r"^edges: edges must have shape"),
    (
        "edge out of range (large)",
        _set("edges", [(0, 1), (1, 2), (2, 0), (0, 9)]),
        r"^edge \(0, 9\): agent 9 out of range 0\.\.2",
    ),
    ("positions with text", _set("positions", [["a", 0, 0]] * 3), r"^positions: expected numbers"),
    ("positions None", _set("positions", None), r"^positions: expected shape \(n, 3\), got \(\)"),
    (
        "coincident agents joined by no edge",
        lambda kw: _unjoined_coincident(kw),
        r"^positions: agents 0 and 2 coincide \(distance 0\)",
    ),
    (
        "edge longer than 1e150 (overflows)",
        _pos(0, [1e200, 0, 0]),
        r"^positions: edge \(0, 1\) has length inf, beyond 1e\+150 \(overflows\)",
    ),
    (
        "desired NaN position",
        _target(lambda dp: dp * [[1, 1, 1], [1, np.nan, 1], [1, 1, 1]]),
        r"^desired_positions: non-finite value at index \(1, 1\)",
    ),
    (
        "desired rotation not SO(3)",
        _target(desired_rotations=np.stack([I3, I3, 1.1 * I3])),
        r"^desired_rotations: agent 2 is not a rotation",
    ),
    (
        "bearings disagree with desired_positions",
        _target(lambda dp: dp + [[0, 0, 0.5], [0] * 3, [0] * 3]),
        r"^desired_bearings: edge \(0, 1\) differs from the bearing of desired_positions by",
    ),
    (
        "desired coincident on an edge",
        _target(lambda dp: dp[[0, 0, 2]]),
        r"^desired_positions: edge \(0, 1\) joins coincident agents 0 and 1",
    ),
]


@pytest.mark.parametrize(
    ("what", "change", "pattern"), BAD_SCENARIOS, ids=[c[0] for c in BAD_SCENARIOS]
)
def test_bad_scenario_is_named(what, change, pattern):
    kw = small_kwargs()
    change(kw)
    with pytest.raises(sc.ScenarioError, match=pattern) as info:
        sc.Scenario(**kw)
    assert isinstance(info.value, ValueError)


def test_rotation_within_tolerance_is_accepted_and_the_bound_is_stated():
    kw = small_kwargs()
    _rot_off(0.25 * sc.SO3_TOL)(kw)  # |R^T R - I| = 2 eps
    assert sc.Scenario(**kw).n == 3
    kw = small_kwargs()
    _rot_off(sc.SO3_TOL)(kw)
    with pytest.raises(sc.ScenarioError, match=rf"tolerance {sc.SO3_TOL:g}\)"):
        sc.Scenario(**kw)


def test_weight_check_is_scale_free():
    """SPD-ness does not depend on the units: 1e-300 I and MAX_WEIGHT I are fine, a symmetric
    matrix with a relative asymmetry of 1e-13 is taken as symmetric; only the magnitude limit
    (an energy that overflows, session 4) refuses 1e300 I, and it says so, not "not SPD"."""
    for W in (1e-300 * I3, sc.MAX_WEIGHT * I3, I3 + 1e-13 * np.triu(np.ones((3, 3)), 1)):
        s = sc.Scenario(**small_kwargs(), W1=W)
        assert np.array_equal(s.W1, W)
    with pytest.raises(sc.ScenarioError, match=r"^W1: weight matrix entries must be at most"):
        sc.Scenario(**small_kwargs(), W1=1e300 * I3)


@pytest.mark.parametrize("k", [1e-100, 1e-4, 1e4, 1e100])
def test_validation_is_scale_invariant(k):
    """A formation scaled by k validates exactly when the unscaled one does (relative tests)."""
    kw = small_kwargs()
    s = sc.Scenario(**{**kw, "positions": k * kw["positions"]})
    assert s.n == 3
    bad = kw["positions"][[0, 0, 2]] + [[0, 0, 0], [1e-12, 0, 0], [0, 0, 0]]  # 1e-12 apart
    with pytest.raises(sc.ScenarioError, match=r"edge \(0, 1\) joins coincident agents"):
        sc.Scenario(**{**kw, "positions": k * bad})


# --------------------------------------------------------------------------- TOML loading
def valid_dict() -> dict[str, Any]:
    return sc.Scenario(**small_kwargs()).to_dict()


BAD_TOML = [
    # (id, change to the dict, words the message must contain after the file name)
    ("W1 text", lambda d: d.update(W1="eye"), ["key 'W1' must be list, got str"]),
    ("positions table", lambda d: d.update(positions={"a": 1}), ["key 'positions'", "dict"]),
    ("seed float", lambda d: d.update(seed=1.5), ["key 'seed' must be int, got float"]),
    ("omega_max text", lambda d: d.update(omega_max="1"), ["key 'omega_max' must be number"]),
    ("rotations int", lambda d: d.update(rotations=3), ["key 'rotations' must be list"]),
    ("step date", lambda d: d.update(step=dt.date(2024, 1, 1)), ["key 'step'", "date"]),
    (
        "desired_positions bool",
        lambda d: d.update(desired_positions=True),
        ["key 'desired_positions' must be list, got bool"],
    ),
    (
        "text inside positions",
        lambda d: d["positions"][1].__setitem__(2, "x"),
        ["positions: expected numbers of shape (n, 3)"],
    ),
    ("ragged rotations", lambda d: d["rotations"][0].pop(), ["rotations: expected numbers"]),
    (
        "nan in positions",
        lambda d: d["positions"][2].__setitem__(0, math.nan),
        ["positions: non-finite value at index (2, 0)"],
    ),
    ("v_max nan", lambda d: d.update(v_max=math.nan), ["v_max: must be positive, got nan"]),
    ("steps negative", lambda d: d.update(steps=-3), ["steps: must be in 1..100000000, got -3"]),
    (
        "edge out of range",
        lambda d: d["edges"].__setitem__(3, [0, 5]),
        ["edge (0, 5): agent 5 out of range 0..2"],
    ),
    (
        "negative edge",
        lambda d: d["edges"].__setitem__(3, [-1, 2]),
        ["edge (-1, 2): agent -1 out of range"],
    ),
    (
        "bearing not unit",
        lambda d: d["desired_bearings"].__setitem__(1, [0.0, 0.0, 2.0]),
        ["desired_bearings: edge (1, 2) has |b*| = 2, not a unit vector"],
    ),
    (
        "coincident on an edge",
        lambda d: d["positions"].__setitem__(1, d["positions"][0]),
        ["positions: edge (0, 1) joins coincident agents 0 and 1"],
    ),
    (
        "no target",
        lambda d: d.pop("desired_bearings"),
        ["give 'desired_bearings' or 'desired_positions'"],
    ),
]


@pytest.mark.parametrize(("what", "change", "words"), BAD_TOML, ids=[c[0] for c in BAD_TOML])
def test_bad_toml_names_file_and_key(tmp_path, what, change, words):
    d = valid_dict()
    change(d)
    path = write(tmp_path, "bad.toml", d)
    with pytest.raises(sc.ScenarioError) as info:
        sc.load(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: "), msg
    for w in words:
        assert w in msg, (w, msg)


def test_undecodable_file_is_a_scenario_error(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(sc.ScenarioError, match=r"latin1\.toml: cannot read"):
        sc.load(path)


def _non_rigid_dict() -> dict[str, Any]:
    """Three agents, a directed cycle only: rank 6 of 11 needed (deficit 5)."""
    d = valid_dict()
    keep = [0, 1, 2]
    d["edges"] = [d["edges"][k] for k in keep]
    d["desired_bearings"] = [d["desired_bearings"][k] for k in keep]
    d["desired_positions"] = [[0.0, 0.0, 0.0], [1.0, 0.2, 0.1], [0.3, 1.1, -0.4]]
    return d


def test_non_rigid_file_warns_once_with_rank_and_deficit(tmp_path):
    path = write(tmp_path, "cycle.toml", _non_rigid_dict())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        s = sc.load(path)
        dataclasses.replace(s, step=0.05)  # re-validates, does not warn again
        s.with_initial_state(s.positions + 0.01, s.rotations)
    msgs = [str(w.message) for w in caught if issubclass(w.category, sc.NonRigidWarning)]
    assert len(msgs) == 1, msgs
    assert msgs[0].startswith(f"{path}: scenario 'scenario': desired formation is not")
    assert "rank 6 of 11 needed (deficit 5)" in msgs[0]
    assert caught[0].filename == __file__  # attributed to the caller of load()
    # without desired positions the rank is taken at a realisation of the desired bearings
    # (session 4; before, at the initial positions), and it says so
    d = _non_rigid_dict()
    del d["desired_positions"]
    with pytest.warns(
        sc.NonRigidWarning, match=r"a realisation of the desired bearings\).*deficit 5"
    ):
        sc.load(write(tmp_path, "cycle2.toml", d))


def test_rigid_file_and_built_ins_warn_as_often_as_they_should(tmp_path):
    path = quiet(sc.paper_rigid).save(tmp_path / "rigid.toml")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sc.load(path)
        sc.paper_rigid(1)
        sc.random_rigid(4, 2)
        sc.paper(0)
    kinds = [w.category for w in caught]
    assert kinds == [sc.NonRigidWarning], [str(w.message) for w in caught]  # paper(), once


# --------------------------------------------------------------------------- controllers
@pytest.mark.parametrize("name", ["mpc", "ipopt"])
@pytest.mark.parametrize("horizon", [0, -1, 2.5, True, "3", math.nan])
def test_make_controller_rejects_bad_horizons(name, horizon):
    with pytest.raises(InputError, match=r"horizon must be an integer >= 1"):
        make_controller(name, horizon)


@pytest.mark.parametrize("cls", [ConvexMPC, IpoptMPC])
@pytest.mark.parametrize("horizon", [0, -5, 1.0, None, "2"])
def test_horizon_controllers_reject_bad_horizons(cls, horizon):
    with pytest.raises(InputError, match=r"horizon must be an integer >= 1"):
        cls(horizon=horizon)


@pytest.mark.parametrize("name", ["greedy", "gradient", "lqr"])
def test_horizon_is_refused_where_it_means_nothing(name):
    with pytest.raises(InputError, match=rf"controller '{name}' takes no horizon"):
        make_controller(name, 3)


def test_make_controller_accepts_numpy_integer_horizon():
    assert make_controller("mpc", np.int64(3)).horizon == 3


def test_make_controller_unknown_option_is_a_value_error():
    with pytest.raises(InputError, match=r"unknown option 'gain'"):
        make_controller("gradient", gain=3.0)


@pytest.mark.parametrize("bad", ["a", float("inf"), float("nan"), True, -1.0, 0.0])
@pytest.mark.parametrize("key", ["k_v", "k_omega"])
def test_bearing_gradient_refuses_bad_gains(key, bad):
    """Regression: k_v='a' was a TypeError and k_v=inf gave nonfinite_input at every step."""
    with pytest.raises(InputError, match=rf"BearingGradient: {key} must be a finite positive"):
        BearingGradient(**{key: bad})


def test_sweep_of_a_non_rigid_file_does_not_warn_per_run(tmp_path):
    """Regression: a non-rigid scenario file added a NonRigidWarning to every run's count (it is
    the rigid column, as for built-ins)."""
    from trajopt import sweep

    path = tmp_path / "paper.toml"
    quiet(sc.paper).save(path)
    spec = sweep.RunSpec(scenario=str(path), controller="gradient", seed=None, horizon=None)
    with warnings.catch_warnings():
        warnings.simplefilter("error", sc.NonRigidWarning)
        s = sweep.build_scenario(spec)
    assert not s.rigidity().rigid


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"stop_tol": math.nan}, r"stop_tol must be None or a number >= 0, got nan"),
        ({"stop_tol": -1.0}, r"stop_tol must be"),
        ({"stop_tol": "1e-6"}, r"stop_tol must be"),
        ({"min_separation": math.nan}, r"min_separation must be a number in \[0, 1\), got nan"),
        ({"min_separation": 1.0}, r"min_separation must be"),
        ({"min_separation": -0.1}, r"min_separation must be"),
        ({"steps": 2.0}, r"steps must be a non-negative integer"),
    ],
)
def test_simulate_rejects_bad_run_settings(kwargs, pattern):
    """Before the fix a NaN min_separation stopped every run at step 0 as a 'collision', and a NaN
    stop_tol was silently never met."""
    s = sc.Scenario(**small_kwargs())
    with pytest.raises(InputError, match=pattern):
        simulate(s, BearingGradient(), **kwargs)


# --------------------------------------------------------------------------- public functions
P4 = np.random.default_rng(1).random((4, 3))
R4 = lie.random_rotation(np.random.default_rng(2), 4)
E4 = [(0, 1), (1, 2), (2, 3)]

BAD_CALLS = [
    # (id, call, regex): before this issue most of these were IndexErrors or silent wrong answers
    (
        "bearings: edge out of range",
        lambda: formation.bearings(P4, R4, [(0, 4)]),
        r"^edge \(0, 4\): agent 4 out of range 0\.\.3$",
    ),
    (
        "bearings: negative index (numpy would wrap)",
        lambda: formation.bearings(P4, R4, [(0, -1)]),
        r"^edge \(0, -1\): agent -1 out of range",
    ),
    (
        "bearings: rotations for 3 agents",
        lambda: formation.bearings(P4, R4[:3], E4),
        r"^rotations must have shape \(\.\.\., 4, 3, 3\)",
    ),
    (
        "bearings: 2-d positions",
        lambda: formation.bearings(P4[:, :2], R4, E4),
        r"^positions must have shape \(\.\.\., n, 3\), got \(4, 2\)",
    ),
    (
        "bearings: batch axes disagree",
        lambda: formation.bearings(np.stack([P4] * 2), np.stack([R4] * 3), E4),
        r"incompatible leading axes",
    ),
    (
        "relative_directions: 1-d positions",
        lambda: formation.relative_directions(np.zeros(3), E4),
        r"^positions must have shape",
    ),
    (
        "bearing_error: desired for 2 edges",
        lambda: formation.bearing_error(P4, R4, E4, np.zeros((2, 3))),
        r"^desired bearings must have shape \(3, 3\), got \(2, 3\)",
    ),
    (
        "bearing_error: desired (3,) broadcast",
        lambda: formation.bearing_error(P4, R4, E4, np.ones(3)),
        r"^desired bearings must have shape \(3, 3\), got \(3,\)",
    ),
    (
        "bearing_error: edge out of range",
        lambda: formation.bearing_error(P4, R4, [(5, 0)], np.ones((1, 3))),
        r"^edge \(5, 0\): agent 5 out of range",
    ),
    (
        "rigidity_matrix: rotations for 2 agents",
        lambda: formation.rigidity_matrix(P4, R4[:2], E4),
        r"^rotations must have shape",
    ),
    (
        "rigidity_matrix: edge out of range",
        lambda: formation.rigidity_matrix(P4, R4, [(0, 9)]),
        r"^edge \(0, 9\): agent 9 out of range",
    ),
    (
        "rigidity_matrix: coincident agents",
        lambda: formation.rigidity_matrix(P4[[0, 0, 2, 3]], R4, E4),
        r"^edge \(0, 1\) joins coincident agents 0 and 1",
    ),
    (
        "rigidity_report: NaN position",
        lambda: formation.rigidity_report(P4 * [[np.nan], [1], [1], [1]], R4, E4),
        r"positions and rotations must be finite",
    ),
    (
        "rigidity_report: bad rtol",
        lambda: formation.rigidity_report(P4, R4, E4, rtol=-1.0),
        r"^rtol must be a number in \[0, 1\)",
    ),
    (
        "trivial_motions: mismatch",
        lambda: formation.trivial_motions(P4, R4[:2]),
        r"^rotations must",
    ),
    ("as_edges: booleans", lambda: formation.as_edges([[True, False]]), r"got dtype bool"),
    (
        "maximize_alignment: bad method (checked first)",
        lambda: attitude.maximize_alignment(np.eye(3), method=None),
        r"^unknown method None",
    ),
    (
        "maximize_alignment: NaN unique_tol",
        lambda: attitude.maximize_alignment(np.eye(3), unique_tol=math.nan),
        r"^unique_tol must be a finite number >= 0",
    ),
    (
        "maximize_alignment: complex C",
        lambda: attitude.maximize_alignment(1j * np.eye(3)),
        r"real cost matrix",
    ),
    (
        "maximize_alignment: |C| = 1e308",
        lambda: attitude.maximize_alignment(np.full((3, 3), 1e308)),
        r"too large",
    ),
    (
        "maximize_alignment: text",
        lambda: attitude.maximize_alignment([["a"] * 3] * 3),
        r"expects numbers",
    ),
    (
        "lift.project: 0 x 0",
        lambda: lift.project(np.zeros((0, 0))),
        r"lift matrices must be 2\^\(n-1\)",
    ),
    (
        "lift.adjoint: 9 x 9 (4 GB of basis)",
        lambda: lift.adjoint(np.zeros((9, 9))),
        r"limited to n <= 8",
    ),
    ("lift.basis: bool", lambda: lift.basis(True), r"integer n >= 2"),
    (
        "lift.rotation_from_unit_vector: scalar",
        lambda: lift.rotation_from_unit_vector(1.0),
        r"length 2 \(SO\(2\)\) or 4",
    ),
    (
        "lie.exp_so3: scalar",
        lambda: lie.exp_so3(1.0),
        r"^exp_so3 expects shape \(\.\.\., 3\), got \(\)",
    ),
    ("lie.project_to_so3: NaN", lambda: lie.project_to_so3(np.full((3, 3), np.nan)), r"non-finite"),
    ("lie.project_to_so3: 2 x 2", lambda: lie.project_to_so3(np.eye(2)), r"expects shape"),
    (
        "lie.quaternion_to_rotation: zero",
        lambda: lie.quaternion_to_rotation(np.zeros(4)),
        r"zero quaternion",
    ),
    (
        "lie.quaternion_to_rotation: length 3",
        lambda: lie.quaternion_to_rotation(np.ones(3)),
        r"expects shape",
    ),
    (
        "lie.se3_log: 3 x 3",
        lambda: lie.se3_log(np.eye(3)),
        r"se3_log expects shape \(\.\.\., 4, 4\)",
    ),
    ("lie.se3_inverse: 3 x 3", lambda: lie.se3_inverse(np.eye(3)), r"se3_inverse expects"),
    ("lie.pose: t of length 2", lambda: lie.pose(np.eye(3), np.zeros(2)), r"pose expects"),
    (
        "lie.geodesic_distance: 2 x 2",
        lambda: lie.geodesic_distance(np.eye(3), np.eye(2)),
        r"expects",
    ),
    ("lie.so3_left_jacobian: length 2", lambda: lie.so3_left_jacobian(np.zeros(2)), r"expects"),
]


@pytest.mark.parametrize(("what", "call", "pattern"), BAD_CALLS, ids=[c[0] for c in BAD_CALLS])
def test_public_functions_raise_clear_value_errors(what, call, pattern):
    with pytest.raises(InputError, match=pattern):
        call()


def test_formation_checks_do_not_change_good_answers():
    """The new checks leave batched calls and the rigidity verdicts as they were."""
    s = sc.paper_rigid(0)
    P = np.stack([s.positions, s.positions + 0.1])
    R = np.stack([s.rotations, s.rotations])
    b = formation.bearings(P, R, s.edges)
    np.testing.assert_array_equal(b[0], formation.bearings(s.positions, s.rotations, s.edges))
    np.testing.assert_array_equal(  # positions batched, rotations shared
        formation.bearings(P, s.rotations, s.edges), b
    )
    assert formation.rigidity_report(s.positions, s.rotations, s.edges).rank == 35


# ============================================================================================
# 2. solver faults
# ============================================================================================
class _Status:
    """A solver result with its status word replaced; every other attribute is the real one."""

    def __init__(self, real: Any, status: str) -> None:
        self._real, self.status = real, status

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


class ClarabelFaults:
    """Faults injected into Clarabel itself (``clarabel.DefaultSolver.solve``), so that both
    ConvexMPC backends read them exactly as they read a real result.

    ``plan[k]`` lists the status words of the attempts of step ``k`` (``None`` or a missing entry:
    the real status; ``"raise"``: an exception inside Clarabel).
    ``plans[k]`` is a copy of the controller's plan after step ``k``, ``calls`` the settings
    passed to each attempt and ``real`` the real status words.
    """

    def __init__(self, monkeypatch, c: ConvexMPC, s: sc.Scenario, plan: dict) -> None:
        self.plan = plan
        self.k, self.attempt = -1, 0
        self.plans: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.calls: list[tuple[int, dict]] = []
        self.real: list[tuple[int, str]] = []
        real_solve = clarabel.DefaultSolver.solve

        def solve(solver):
            words = self.plan.get(self.k, [])
            word = words[self.attempt] if self.attempt < len(words) else None
            if word == "raise":
                raise RuntimeError("injected")
            sol = real_solve(solver)
            self.real.append((self.k, str(sol.status)))
            return sol if word is None else _Status(sol, word)

        monkeypatch.setattr(clarabel.DefaultSolver, "solve", solve)
        c.reset(s)  # build now; simulate's reset keeps the same program
        prog = c.program
        prog_solve = prog.solve

        def recorded(settings):
            self.attempt = sum(k == self.k for k, _ in self.calls)  # 0-based attempt number
            self.calls.append((self.k, dict(settings)))
            return prog_solve(settings)

        monkeypatch.setattr(prog, "solve", recorded)
        real_step = c.step

        def step(state: State):
            self.k = state.k
            out = real_step(state)
            self.plans[state.k] = (c._plan_v.copy(), c._plan_w.copy())
            return out

        monkeypatch.setattr(c, "step", step)


@pytest.fixture(scope="module")
def tiny() -> sc.Scenario:
    """random_rigid(3, 0): 3 agents, 6 edges (Clarabel ends 'AlmostSolved' on about two solves
    in three here, so steps not under test may end 'optimal' or 'optimal_inaccurate')."""
    return sc.random_rigid(3, 0)


USABLE = ("optimal", "optimal_inaccurate")
ALL4 = 1 + len(RETRY_SETTINGS)


@pytest.mark.parametrize("backend", ["fast", "cvxpy"])
def test_convex_faults_are_recorded_with_the_solvers_word_and_fall_back(monkeypatch, tiny, backend):
    """One attempt per step (retries are tested on their own below): each Clarabel status
    other than Solved ends as cvxpy's word for it, with the documented fallback input."""
    monkeypatch.setattr(convex_mod, "RETRY_SETTINGS", ())
    c = ConvexMPC(horizon=3, backend=backend)
    f = ClarabelFaults(
        monkeypatch,
        c,
        tiny,
        plan={
            0: ["InsufficientProgress"],
            2: ["NumericalError"],
            3: ["MaxIterations"],
            5: ["PrimalInfeasible"],
            6: ["MaxTime"],
        },
    )
    tr = simulate(tiny, c, steps=8)
    assert tr.n_steps == 8 and tr.stop_reason == "steps"  # the run is never lost
    want = {0: "solver_error", 2: "solver_error", 3: "user_limit", 5: "infeasible", 6: "user_limit"}
    for k, st_ in enumerate(tr.status):
        assert st_ == want[k] if k in want else st_ in USABLE, (k, st_)
    assert tr.failures == 5 + sum(tr.status[k] == "optimal_inaccurate" for k in (1, 4, 7))
    for k in want:
        info = tr.info[k]
        assert info["attempts"] == 1
        assert "objective" not in info and "so3_distance" not in info  # no result presented
    # documented fallback: zero before any plan, then the shifted previous plan
    assert tr.info[0]["fallback"] == "zero"
    assert np.all(tr.v[0] == 0) and np.all(tr.omega[0] == 0)
    v1, w1 = f.plans[1]
    for k, idx in ((2, 1), (3, 2)):  # step 3 shifts the already shifted plan once more
        assert tr.info[k]["fallback"] == "shifted_plan"
        np.testing.assert_array_equal(tr.v[k], v1[idx])
        np.testing.assert_array_equal(tr.omega[k], w1[idx])
    v4, w4 = f.plans[4]
    np.testing.assert_array_equal(tr.v[5], v4[1])
    np.testing.assert_array_equal(tr.omega[6], w4[2])
    assert np.abs(tr.v[4] - v1[2]).max() > 1e-3  # step 4 really re-solved
    # counted in the reports (sweep result columns) and kept by save/load
    row = trajectory_metrics(tr, tiny)
    counts = row["status_counts"]
    assert row["failures"] == tr.failures
    assert (counts["solver_error"], counts["user_limit"], counts["infeasible"]) == (2, 2, 1)
    with tempfile.TemporaryDirectory() as tmp:
        back = Trajectory.load(tr.save(Path(tmp) / "faults.npz"))
    assert list(back.status) == list(tr.status)


@pytest.mark.parametrize("backend", ["fast", "cvxpy"])
def test_convex_every_retry_is_tried_and_reaches_clarabel(monkeypatch, tiny, backend):
    c = ConvexMPC(horizon=1, backend=backend)
    f = ClarabelFaults(monkeypatch, c, tiny, plan={1: ["NumericalError"] * ALL4})
    tr = simulate(tiny, c, steps=2)
    assert tr.status[1] == "solver_error" and tr.info[1]["fallback"] == "shifted_plan"
    assert tr.info[1]["attempts"] == ALL4
    step1 = [kw for k, kw in f.calls if k == 1]
    for kw, retry in zip(step1[1:], RETRY_SETTINGS, strict=True):
        assert {k: kw[k] for k in retry} == retry
    # each attempt was a real Clarabel solve (none refused before it started)
    assert sum(k == 1 for k, _ in f.real) == ALL4, tr.info[1].get("error")


def test_convex_retry_with_safer_settings_recovers(monkeypatch, tiny):
    c = ConvexMPC(horizon=1)
    f = ClarabelFaults(monkeypatch, c, tiny, plan={1: ["NumericalError", "Solved"]})
    tr = simulate(tiny, c, steps=3)
    assert tr.status[1] == "optimal"
    assert tr.info[1]["attempts"] == 2 and "fallback" not in tr.info[1]
    step1 = [kw for k, kw in f.calls if k == 1]
    assert len(step1) == 2
    assert {k: step1[1][k] for k in RETRY_SETTINGS[0]} == RETRY_SETTINGS[0]


def test_convex_almost_solved_is_used_but_never_called_optimal(monkeypatch, tiny):
    monkeypatch.setattr(convex_mod, "RETRY_SETTINGS", ())
    c = ConvexMPC(horizon=1)
    f = ClarabelFaults(monkeypatch, c, tiny, plan={1: ["AlmostSolved"]})
    tr = simulate(tiny, c, steps=2)
    assert tr.status[1] == "optimal_inaccurate" and "fallback" not in tr.info[1]
    assert tr.failures >= 1
    # the (real) solution is applied, not the shifted plan
    assert np.abs(tr.v[1] - f.plans[0][0][0]).max() > 1e-3
    assert np.isfinite(tr.info[1]["objective"])


def test_convex_real_max_iterations_without_retries(monkeypatch, tiny):
    """A real Clarabel failure (max_iter=1, retries switched off): 'user_limit' at every step,
    zero input (there is never a plan to shift), the state held, the run complete."""
    monkeypatch.setattr(convex_mod, "RETRY_SETTINGS", ())
    tr = simulate(tiny, ConvexMPC(horizon=1, solver_options={"max_iter": 1}), steps=3)
    assert list(tr.status) == ["user_limit"] * 3 and tr.failures == 3
    assert np.all(tr.v == 0) and np.all(tr.omega == 0)
    np.testing.assert_array_equal(tr.positions[-1], tiny.positions)


@pytest.mark.parametrize(
    "backend",
    [
        "fast",
        "cvxpy",
    ],
)
def test_convex_exception_inside_clarabel_falls_back(monkeypatch, tiny, backend):
    c = ConvexMPC(horizon=3, backend=backend)
    f = ClarabelFaults(monkeypatch, c, tiny, plan={1: ["raise"] * ALL4})
    tr = simulate(tiny, c, steps=2)
    assert tr.status[1] == "solver_error" and tr.info[1]["fallback"] == "shifted_plan"
    assert "injected" in tr.info[1]["error"]
    np.testing.assert_array_equal(tr.v[1], f.plans[0][0][1])


@pytest.mark.parametrize("backend", ["fast", "cvxpy"])
def test_convex_keeps_the_best_attempt(monkeypatch, tiny, backend):
    """Regression: only the LAST attempt was kept, so a usable optimal_inaccurate attempt followed
    by failed retries ended in the fallback (seen for real with max_iter=1)."""
    c = ConvexMPC(horizon=1, backend=backend)
    ClarabelFaults(
        monkeypatch,
        c,
        tiny,
        plan={1: ["MaxIterations", "AlmostSolved", "MaxIterations", "MaxIterations"]},
    )
    tr = simulate(tiny, c, steps=2)
    assert tr.status[1] == "optimal_inaccurate" and "fallback" not in tr.info[1]
    info = tr.info[1]
    assert info["used_attempt"] == 2 and info["attempts"] == 4
    assert info["attempt_statuses"] == ["user_limit", "optimal_inaccurate"] + ["user_limit"] * 2
    # Clarabel's own words are kept too, and the used attempt's word is solver_status
    assert (
        info["attempt_solver_statuses"] == ["MaxIterations", "AlmostSolved"] + ["MaxIterations"] * 2
    )
    assert info["solver_status"] == "AlmostSolved"
    assert np.isfinite(info["objective"]) and np.abs(tr.v[1]).max() > 0


@pytest.mark.parametrize("backend", ["fast", "cvxpy"])
def test_convex_keeps_clarabel_status_words(monkeypatch, tiny, backend):
    """Regression: only cvxpy's words were kept, and cvxpy maps NumericalError and
    InsufficientProgress both to solver_error (MaxIterations and MaxTime both to user_limit), so
    a user could not tell a numerical breakdown from a stall."""
    c = ConvexMPC(horizon=1, backend=backend)
    plan = ["NumericalError", "InsufficientProgress", "MaxTime", "MaxIterations"]
    ClarabelFaults(monkeypatch, c, tiny, plan={1: plan})
    tr = simulate(tiny, c, steps=2)
    info = tr.info[1]
    assert info["attempt_statuses"] == ["solver_error"] * 2 + ["user_limit"] * 2
    assert info["attempt_solver_statuses"] == plan
    assert info["solver_status"] == "MaxIterations" and info["fallback"] == "shifted_plan"
    assert tr.info[0]["solver_status"] in ("Solved", "AlmostSolved")


@pytest.mark.parametrize("backend", ["fast", "cvxpy"])
def test_convex_successful_retry_carries_no_stale_error(monkeypatch, tiny, backend):
    """Regression: the failed attempt's error message stayed on an 'optimal' step."""
    c = ConvexMPC(horizon=1, backend=backend)
    ClarabelFaults(monkeypatch, c, tiny, plan={1: ["raise", "Solved"]})
    tr = simulate(tiny, c, steps=2)
    assert tr.status[1] == "optimal"
    assert "error" not in tr.info[1]
    assert tr.info[1]["attempt_statuses"] == ["solver_error", "optimal"]
    assert tr.info[1]["attempt_solver_statuses"] == [None, "Solved"]
    assert tr.info[1]["solver_status"] == "Solved"


def test_solver_panic_is_recorded_but_ctrl_c_still_stops(tiny):
    """pyo3 raises a Rust panic as PanicException, a BaseException: the simulator records it
    like any failed step; KeyboardInterrupt and SystemExit still stop the run."""

    class PanicException(BaseException):  # the name pyo3 gives it
        pass

    class Panics:
        name = "panics"

        def __init__(self, exc: BaseException) -> None:
            self.exc = exc

        def reset(self, scenario):
            pass

        def step(self, state):
            if state.k == 1:
                raise self.exc
            return np.zeros((3, 3)), np.zeros((3, 3)), {"status": "optimal"}

    tr = simulate(tiny, Panics(PanicException("index out of bounds")), steps=3)
    assert list(tr.status) == ["optimal", "error: PanicException", "optimal"]
    for exc in (KeyboardInterrupt(), SystemExit(3)):
        with pytest.raises(type(exc)):
            simulate(tiny, Panics(exc), steps=3)


# --------------------------------------------------------------------------- IPOPT
class _IpoptStatus:
    """An IPOPT solver whose reported return_status is replaced (the solve itself is real)."""

    def __init__(self, real: Any, status: str) -> None:
        self.real, self.status = real, status

    def __call__(self, **kwargs):
        return self.real(**kwargs)

    def stats(self) -> dict:
        return {**self.real.stats(), "return_status": self.status}


class _IpoptRaises:
    def __call__(self, **kwargs):
        raise RuntimeError("Error in Function::call for 'ipopt_mpc_warm' [IpoptInterface]")


class IpoptFaults:
    """Per step: ``"max_iter"`` solves with the same NLP built with max_iter=1 (a real IPOPT
    failure), ``"raise"`` raises like a CasADi evaluation error, any other word replaces IPOPT's
    return status. ``first_only`` limits the fault to the first solver call of the step."""

    def __init__(self, monkeypatch, c: IpoptMPC, s: sc.Scenario, plan: dict, first_only=False):
        c.reset(s)
        prob = c.problem
        bad = build_problem(s.n, s.edges, c.horizon, max_iter=1)
        self.k, self.calls = -1, 0
        self.plans: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        real_solver = prob.solver

        def solver(kind):
            word = plan.get(self.k)
            self.calls += 1
            if word is None or (first_only and self.calls > 1):
                return real_solver(kind)
            if word == "max_iter":
                return bad.solver(kind)
            if word == "raise":
                return _IpoptRaises()
            return _IpoptStatus(real_solver(kind), word)

        monkeypatch.setattr(prob, "solver", solver)
        real_step = c.step

        def step(state: State):
            self.k, self.calls = state.k, 0
            out = real_step(state)
            self.plans[state.k] = (c.plan.v.copy(), c.plan.omega.copy())
            return out

        monkeypatch.setattr(c, "step", step)


def test_ipopt_faults_are_recorded_and_fall_back_to_the_shifted_plan(monkeypatch, tiny):
    c = IpoptMPC(horizon=3)
    f = IpoptFaults(
        monkeypatch,
        c,
        tiny,
        {0: "Invalid_Number_Detected", 2: "max_iter", 3: "max_iter", 5: "Restoration_Failed"},
    )
    tr = simulate(tiny, c, steps=7)
    assert tr.n_steps == 7
    want = [
        "Invalid_Number_Detected",
        "optimal",
        "Maximum_Iterations_Exceeded",
        "Maximum_Iterations_Exceeded",
        "optimal",
        "Restoration_Failed",
        "optimal",
    ]
    assert list(tr.status) == want and tr.failures == 4
    for k in (0, 2, 3, 5):
        assert tr.info[k]["fallback"] is True and math.isnan(tr.info[k]["objective"])
    assert np.all(tr.v[0] == 0) and np.all(tr.omega[0] == 0)
    v1, w1 = f.plans[1]
    np.testing.assert_array_equal(tr.v[2], v1[1])
    np.testing.assert_array_equal(tr.omega[2], w1[1])
    np.testing.assert_array_equal(tr.v[3], v1[2])
    np.testing.assert_array_equal(tr.v[5], f.plans[4][0][1])
    assert trajectory_metrics(tr, tiny)["status_counts"]["Maximum_Iterations_Exceeded"] == 2


def test_ipopt_real_failures_from_an_impossible_tolerance(tiny):
    """tol=1e-300 can never be met: IPOPT ends each step with its own word. Acceptable-level
    solves are used and say so, the others fall back; not one step is called 'optimal'."""
    tr = simulate(tiny, IpoptMPC(horizon=2, tol=1e-300), steps=4)
    assert tr.n_steps == 4 and tr.failures == 4
    assert "optimal" not in set(tr.status)
    for st_, info in zip(tr.status, tr.info, strict=True):
        assert st_ == info["start_statuses"][0]  # IPOPT's return_status, verbatim
        assert info["fallback"] is (st_ != "Solved_To_Acceptable_Level")
    assert "Solved_To_Acceptable_Level" in set(tr.status)


def test_ipopt_solver_exception_falls_back_to_the_shifted_plan(monkeypatch, tiny):
    c = IpoptMPC(horizon=3)
    f = IpoptFaults(monkeypatch, c, tiny, {2: "raise"})
    tr = simulate(tiny, c, steps=3)
    assert tr.info[2].get("fallback") is True
    np.testing.assert_array_equal(tr.v[2], f.plans[1][0][1])
    # every call of the step (the start and both retries) raised and is recorded as such
    assert tr.info[2]["attempts"] == 3 and tr.info[2]["retries"] == 2
    assert all(st.startswith("exception: ") for st in tr.info[2]["start_statuses"])
    assert tr.status[2].startswith("exception: ") and tr.n_steps == 3


def test_ipopt_retries_before_falling_back(monkeypatch, tiny):
    c = IpoptMPC(horizon=3)
    IpoptFaults(monkeypatch, c, tiny, {2: "Restoration_Failed"}, first_only=True)
    tr = simulate(tiny, c, steps=3)
    assert tr.status[2] == "optimal"
    info = tr.info[2]
    assert info["start_statuses"] == ["Restoration_Failed", "Solve_Succeeded"]
    assert info["retries"] == 1 and info["fallback"] is False


# ============================================================================================
# 3. numerical edge cases
# ============================================================================================
def test_repeated_top_eigenvalue_at_the_symmetric_point_gives_a_valid_step():
    """Agent 0 sees its neighbours along e1, e2, e3 and wants them along -e1, -e2, -e3: C_0 = -I,
    A^dagger(C_0) has a triple top eigenvalue and the Lemma 1 optimum is every rotation by pi (a
    2-sphere). With positions fixed, ConvexMPC still returns finite bounded inputs, status
    'optimal'. By symmetry the interior-point solution is the centre of the optimal face (X_0 a
    multiple of I on the trust-region boundary), whose chordal step is omega = 0: the loop stays
    at this equilibrium (as the gradient law does), and so3_distance = 0.01 reports that the
    lifted step is not a rotation."""
    pos = np.array([[0, 0, 0], [-1, 0, 0], [0, -1, 0], [0, 0, -1.0]])
    R = np.broadcast_to(I3, (4, 3, 3))
    edges = [(0, 1), (0, 2), (0, 3)]
    s = sc.Scenario(edges=edges, desired_bearings=-I3, positions=pos, rotations=R, name="sym")
    g, _ = formation.relative_directions(pos, edges)
    opt = attitude.maximize_alignment(attitude.alignment_cost(g, -I3))
    assert not opt.unique
    np.testing.assert_allclose(opt.eigenvalues, [-3, 1, 1, 1], atol=1e-12)
    c = ConvexMPC(horizon=1, fix_positions=True)
    tr = simulate(s, c, steps=3)
    assert list(tr.status) == ["optimal"] * 3
    assert np.all(np.isfinite(tr.omega)) and np.abs(tr.omega).max() <= s.omega_max
    assert np.abs(tr.omega).max() < 1e-8 and np.abs(tr.v).max() < 1e-9
    # agent 0's lifted step is the centre of the optimal face: the trust region
    # tr X >= 1 + 2 cos(theta_max) is active and X is a multiple of I (0.990), not a rotation
    theta = s.step * np.sqrt(3.0) * s.omega_max
    _, X = c.lifted_plan()
    np.testing.assert_allclose(X[0, 0], (1 + 2 * np.cos(theta)) / 3 * I3, atol=1e-5)
    assert tr.info[-1]["so3_distance"] >= 1 - (1 + 2 * np.cos(theta)) / 3 - 1e-5  # reported
    assert tr.bearing_error[-1] == pytest.approx(6.0, abs=1e-9)


def test_repeated_top_eigenvalue_off_the_symmetric_point_converges_to_the_optimal_set():
    """One edge reversed: C_0 = g b*^T = -e3 e3^T, a double top eigenvalue; the optimum is the
    circle {R : R^T e3 = -e3}. Started 0.3 rad off the identity about x, ConvexMPC (positions
    fixed) reaches a member of it (measured: error 2e-10 at step 41), every step 'optimal'. The
    lifted step is never a rotation here (measured: second eigenvalue of Z 0.5% of the first,
    |sv(X) - 1| = 0.01): a face of optimal points, not a vertex; the step reports it."""
    pos = np.array([[0, 0, 1.0], [0, 0, 0]])
    R = np.stack([lie.exp_so3(np.array([0.3, 0, 0])), I3])
    s = sc.Scenario(edges=[(0, 1)], desired_bearings=[[0, 0, -1.0]], positions=pos, rotations=R)
    g, _ = formation.relative_directions(pos, s.edges)
    assert not attitude.maximize_alignment(attitude.alignment_cost(g, s.desired_bearings)).unique
    c = ConvexMPC(horizon=1, fix_positions=True)
    tr = simulate(s, c, steps=60, stop_tol=1e-9)
    assert set(tr.status) == {"optimal"} and tr.stop_reason == "converged"
    np.testing.assert_allclose(tr.rotations[-1][0].T @ [0, 0, 1.0], [0, 0, -1.0], atol=1e-4)
    _, X = c.lifted_plan()
    sv = np.linalg.svd(X, compute_uv=False)  # (H, n, 3)
    assert tr.info[-1]["so3_distance"] == pytest.approx(np.abs(sv - 1).max(), abs=1e-12)
    assert 1e-3 < np.abs(sv[0, 0] - 1).max() < 0.1  # agent 0: near SO(3), not on it


def _collision_scenario(k: float = 1.0) -> sc.Scenario:
    """Agents 0 and 1 each measure the anchors 2 and 3 (and are measured back) but not each
    other, and their desired bearings put both at (1, 1, 0): a controller without separation
    drives the unmeasured pair together (the simulator's edge guard does not see it). ``k``
    scales the formation consistently (positions, v_max, W1 / k^2)."""
    dp = np.array([[1, 1, 0], [1, 1, 0], [0, 0, 0], [2, 0, 0.0]])
    pos = np.array([[0.4, 1.6, 0.3], [1.6, 0.5, -0.3], [0, 0, 0], [2, 0, 0.0]])
    edges = [(0, 2), (0, 3), (1, 2), (1, 3), (2, 3), (3, 2), (2, 0), (3, 0), (2, 1), (3, 1)]
    R = np.broadcast_to(I3, (4, 3, 3))
    return sc.Scenario(
        edges=edges,
        desired_bearings=formation.bearings(dp, R, edges),
        positions=k * pos,
        rotations=R,
        name="collide",
        v_max=k,
        W1=sc.DEFAULT_WEIGHT * I3 / k**2,
    )


def _pair_distances(P: np.ndarray) -> np.ndarray:
    i, j = np.triu_indices(P.shape[-2], 1)
    return np.linalg.norm(P[..., i, :] - P[..., j, :], axis=-1)


def test_convex_separation_keeps_an_unmeasured_pair_apart():
    """Measured: without separation (safety=0) the pair 0-1 comes to 0.012 of the smallest
    initial distance d0 in 20 steps, the gradient law to 3e-4 d0 in 150; with the default safety
    0.3 every pair stays at >= 0.3 d0 (the constraint is active) and no edge guard is needed.
    IpoptMPC: without separation 3.6e-6 d0 in 30 steps; its separation rows guarded the measured
    edges only, so it did the same by default (regression); now every pair of the team is guarded
    and the pair stays at 0.1 d0 (active)."""
    s = _collision_scenario()
    d0 = _pair_distances(s.positions).min()
    for ctrl, steps in (
        (ConvexMPC(horizon=1, safety=0.0), 20),
        (BearingGradient(), 150),
        (IpoptMPC(horizon=3, min_separation=0.0), 30),
    ):
        tr = simulate(s, ctrl, steps=steps)
        assert tr.stop_reason == "steps"  # the pair is not an edge: the guard does not see it
        assert _pair_distances(tr.positions).min() < 0.05 * d0, type(ctrl).__name__
    c = ConvexMPC(horizon=1)
    tr = simulate(s, c, steps=20)
    assert set(tr.status) == {"optimal"}
    assert _pair_distances(tr.positions).min() >= 0.95 * c.safety * d0
    ip = IpoptMPC(horizon=3)
    tr = simulate(s, ip, steps=30)
    assert set(tr.status) == {"optimal"}
    assert _pair_distances(tr.positions).min() >= (1 - 1e-6) * ip.min_separation * d0


@pytest.mark.parametrize("backend", ["fast", "cvxpy"])
@pytest.mark.parametrize("k", [1e-4, 1e2])
def test_convex_separation_holds_at_every_scale(k, backend):
    """Regression: the separation slack was priced per unit LENGTH, so at scale 1e-4 the pair came
    to 0.09 d0 < 0.3 d0; priced relative to d_safe it holds at every scale."""
    s = _collision_scenario(k)
    d0 = _pair_distances(s.positions).min()
    c = ConvexMPC(horizon=1, backend=backend)
    tr = simulate(s, c, steps=20)
    assert _pair_distances(tr.positions).min() >= 0.95 * c.safety * d0


# --------------------------------------------------------------------------- scales
def scaled(base: sc.Scenario, k: float, consistent: bool) -> sc.Scenario:
    """``base`` with positions and desired positions times k. ``consistent``: also v_max times
    k and W1 / k^2, which maps every trajectory (p, R, v, omega) to (k p, R, k v, omega) with the
    same bearings and the same cost; otherwise step, bounds and weights are kept."""
    kw: dict[str, Any] = {
        "positions": k * base.positions,
        "desired_positions": k * base.desired_positions,
    }
    if consistent:
        kw.update(v_max=k * base.v_max, W1=base.W1 / k**2)
    return dataclasses.replace(base, name=f"{base.name}-x{k:g}", **kw)


@pytest.mark.parametrize("k", [1e-4, 1e4])
def test_scaled_scenarios_validate_and_keep_their_rigidity(k):
    for base, rank in ((quiet(sc.paper), 12), (sc.paper_rigid(0), 35)):
        ref = base.rigidity()
        rep = scaled(base, k, consistent=False).rigidity()
        assert (rep.rank, rep.deficit, rep.rigid) == (ref.rank, ref.deficit, ref.rigid)
        assert rep.rank == rank
        assert rep.tol == pytest.approx(1e-9 * rep.singular_values[0], rel=1e-12)


def _run_ok(tr: Trajectory, s: sc.Scenario) -> None:
    """Finite, bounded inputs; every step's status recorded; no NaN bearing error."""
    assert np.all(np.isfinite(tr.v)) and np.all(np.isfinite(tr.omega))
    assert np.abs(tr.v).max() <= s.v_max * (1 + 1e-9)
    assert np.abs(tr.omega).max() <= s.omega_max * (1 + 1e-9)
    assert np.all(np.isfinite(tr.bearing_error)) and len(tr.status) == tr.n_steps


@pytest.mark.parametrize("k", [1e-4, 1e4])
def test_gradient_is_exactly_scale_equivariant(k):
    """Consistent scaling with k_v times k^2: the same bearing-error history (measured deviation
    4e-15 at 1e4 over 300 steps on paper_rigid(0)). Raw scaling (same bounds): finite, bounded
    steps; at 1e4 the speed bound makes it slow (measured final error 0.41 after 400 steps
    against 0.0033), at 1e-4 the box-scaled gradient is huge and it converges faster."""
    base = sc.paper_rigid(0)
    ref = simulate(base, BearingGradient(), steps=300)
    s = scaled(base, k, consistent=True)
    tr = simulate(s, BearingGradient(k_v=2.0 * k**2), steps=300)
    _run_ok(tr, s)
    np.testing.assert_allclose(tr.bearing_error, ref.bearing_error, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.positions / k, ref.positions, rtol=0, atol=1e-11)
    raw = scaled(base, k, consistent=False)
    _run_ok(simulate(raw, BearingGradient(), steps=50), raw)


@pytest.mark.parametrize("k", [1e-4, 1e4])
def test_lqr_is_scale_equivariant(k):
    """LQRBaseline is scale-free by construction (Riccati on the bearing error with W1 / k^2):
    measured deviation 2e-12 over 40 steps of random_rigid(4, 0); raw scaling stays finite."""
    base = sc.random_rigid(4, 0)
    ref = simulate(base, LQRBaseline(), steps=25)
    s = scaled(base, k, consistent=True)
    tr = simulate(s, LQRBaseline(), steps=25)
    _run_ok(tr, s)
    assert set(tr.status) == {"optimal"}
    np.testing.assert_allclose(tr.bearing_error, ref.bearing_error, rtol=0, atol=1e-8)
    raw = scaled(base, k, consistent=False)
    _run_ok(simulate(raw, LQRBaseline(), steps=5), raw)


_SCALE_1E4_XFAIL = pytest.mark.xfail(
    strict=True,
    reason="Clarabel loses accuracy at scale 1e4 (W1 = 1e-10 I): 'optimal' optima up to 6% off",
)


@pytest.mark.parametrize("k", [1e-4, pytest.param(1e4, marks=_SCALE_1E4_XFAIL)])
def test_convex_mpc_step_is_scale_equivariant(k):
    """Consistent scaling maps ConvexMPC's program onto itself (``p -> k p``, ``v -> k v``, the
    same bearings and cost; trust and separation radii and the separation price are relative to
    the formation's scale). Oracle: the unscaled program. From every state of a 10-step run of
    random_rigid(4, 0), a fresh ConvexMPC(horizon=1) on the scaled state must report the same
    optimum (relative 1e-5: Clarabel's feasibility tolerance is absolute) and inputs (``v / k``,
    ``omega``). Measured: at 1e-4 the optima agree to 2.6e-6 and the inputs to 5e-3 (flat
    directions); at 1e4 Clarabel ends 'optimal' with optima 4e-4 to 6e-2 off (a known limit:
    xfail, strict, so a fix shows)."""
    base = sc.random_rigid(4, 0)
    ref = simulate(base, ConvexMPC(horizon=1), steps=10)
    s = scaled(base, k, consistent=True)
    c0, c1 = ConvexMPC(horizon=1), ConvexMPC(horizon=1)
    for t in range(ref.n_steps):
        c0.reset(base)
        c1.reset(s)
        v0, w0, i0 = c0.step(State(t, ref.positions[t], ref.rotations[t]))
        v1, w1, i1 = c1.step(State(t, k * ref.positions[t], ref.rotations[t]))
        assert i0["status"] == "optimal" and i1["status"] == "optimal", t
        assert i1["objective"] == pytest.approx(i0["objective"], rel=1e-5), t
        np.testing.assert_allclose(v1 / k, v0, atol=1e-2)
        np.testing.assert_allclose(w1, w0, atol=1e-2)


@pytest.mark.parametrize("k", [1e-4, 1e4])
def test_convex_mpc_first_stage_is_the_plant_at_extreme_raw_scales(k):
    """Raw scaling (bounds and weights kept: a different problem at every scale). What must
    hold at every scale: every step recorded, and on every usable step the planned first-stage
    position is the plant's next position under the returned inputs (independent oracle:
    ``plant_step``), to 1e-6 of the formation's scale (measured at most 6e-10)."""
    s = scaled(sc.random_rigid(4, 0), k, consistent=False)
    c = ConvexMPC(horizon=1)
    c.reset(s)
    st_ = State(0, s.positions, s.rotations)
    usable = 0
    for t in range(10):
        v, w, info = c.step(st_)
        assert "status" in info and np.all(np.isfinite(v)) and np.all(np.isfinite(w))
        p1, R1 = plant_step(st_.positions, st_.rotations, v, w, s.step)
        if c.plan is not None:
            usable += 1
            assert np.abs(c.plan.p[0] - p1).max() <= 1e-6 * k, t
        else:
            assert "fallback" in info and info["status"] != "optimal"
        st_ = State(t + 1, p1, R1)
    assert usable >= 5


# ============================================================================================
# 4. fuzzing: a result or a clear ValueError, never another exception
# ============================================================================================
FUZZ = settings(
    max_examples=int(os.environ.get("FUZZ_N", "150")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
_TEXT = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=6)
_LEAF = (
    st.integers(-3, 9)
    | st.integers()
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.booleans()
    | _TEXT
    | st.dates()
)
_VALUE = st.recursive(
    _LEAF,
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(_TEXT, kids, max_size=2),
    max_leaves=12,
)


@st.composite
def mutated_scenario_dict(draw) -> dict[str, Any]:
    """A valid scenario dict with one to three random mutations (whole keys or deep entries)."""
    d = valid_dict()
    if draw(st.booleans()):
        d["desired_positions"] = [[0.0, 0.0, 0.0], [1.0, 0.2, 0.1], [0.3, 1.1, -0.4]]
        if draw(st.booleans()):
            del d["desired_bearings"]
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["replace", "delete", "add", "deep", "scale", "row"]))
        keys = sorted(d)
        if not keys:
            break
        key = draw(st.sampled_from(keys))
        if kind == "replace":
            d[key] = draw(_VALUE)
        elif kind == "delete":
            del d[key]
        elif kind == "add":
            d[draw(_TEXT | st.sampled_from(sorted(sc._KEYS)))] = draw(_VALUE)
        elif isinstance(d[key], list) and d[key]:
            # walk into the nested list and change one entry
            node = d[key]
            while True:
                idx = draw(st.integers(0, len(node) - 1))
                if isinstance(node[idx], list) and node[idx] and draw(st.booleans()):
                    node = node[idx]
                    continue
                break
            if kind == "deep":
                node[idx] = draw(_VALUE)
            elif kind == "scale" and isinstance(node[idx], float):
                node[idx] *= draw(st.sampled_from([0.0, -1.0, 1 + 1e-7, 1e-300, 1e300]))
            elif kind == "row":
                if draw(st.booleans()):
                    node.pop(idx)
                else:
                    node.append(node[idx])
    return d


def _check_loaded(s: sc.Scenario) -> None:
    """What a loaded scenario guarantees."""
    assert np.all(np.isfinite(s.positions)) and np.all(np.isfinite(s.desired_bearings))
    assert np.all(np.abs(np.linalg.norm(s.desired_bearings, axis=1) - 1) <= sc.UNIT_TOL)
    assert np.all(np.abs(np.linalg.det(s.rotations) - 1) <= sc.SO3_TOL)
    assert s.step > 0 and s.v_max > 0 and s.omega_max > 0 and s.steps >= 1
    np.linalg.cholesky(s.W1)
    np.linalg.cholesky(s.W2)
    assert formation.relative_directions(s.positions, s.edges)[1].min() > 0


@FUZZ
@given(d=mutated_scenario_dict())
def test_fuzz_toml_loader_dicts(d):
    with tempfile.TemporaryDirectory() as tmp:
        path = write(Path(tmp), "fuzz.toml", d)
        try:
            s = quiet(sc.load, path)
        except sc.ScenarioError as exc:
            assert str(exc).startswith(f"{path}: "), str(exc)
            return
        _check_loaded(s)
        again = quiet(sc.load, s.save(Path(tmp) / "again.toml"))
        assert np.array_equal(again.positions, s.positions)


@FUZZ
@given(text=st.text(max_size=300) | st.binary(max_size=100))
def test_fuzz_toml_loader_text(text):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.toml"
        if isinstance(text, bytes):
            path.write_bytes(text)
        else:
            path.write_text(text, encoding="utf-8", errors="surrogatepass")
        try:
            _check_loaded(quiet(sc.load, path))
        except sc.ScenarioError as exc:
            assert str(exc).startswith(f"{path}: ")


_FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)
_SMALL_FLOATS = st.floats(-3, 3) | _FLOATS


@st.composite
def scenario_kwargs(draw) -> dict[str, Any]:
    """Scenario arguments, each part valid about two times in three, else broken at random."""
    n = draw(st.sampled_from([3, 4, 2, 3, 4, 1]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    bad = st.integers(0, 2).map(lambda x: x == 2)  # one time in three (0 is what it shrinks to)
    dp = rng.standard_normal((n, 3))
    positions: Any = dp + 0.3 * rng.standard_normal((n, 3))
    if draw(bad):
        shape = draw(st.sampled_from([(n, 3), (n, 3), (n, 2), (n,), (n, 3, 1)]))
        positions = draw(hnp.arrays(float, shape, elements=_SMALL_FLOATS))
    R: Any = lie.random_rotation(rng, n)
    if draw(bad):
        kind = draw(st.sampled_from(["noisy", "random", "reflect", "short", "nan"]))
        if kind == "noisy":
            R = R + draw(st.sampled_from([1e-9, 1e-7, 1e-6, 1e-3])) * rng.standard_normal(R.shape)
        elif kind == "random":
            R = draw(hnp.arrays(float, (n, 3, 3), elements=_SMALL_FLOATS))
        elif kind == "reflect":
            R = -R
        elif kind == "short":
            R = R[:-1]
        else:
            R[0, 0, 0] = np.nan
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    chosen = (
        draw(st.lists(st.sampled_from(pairs), unique=True, min_size=1, max_size=6)) if pairs else []
    )
    edges: Any = np.array(chosen, dtype=int).reshape(-1, 2)
    if draw(bad):
        m = draw(st.integers(0, 5))
        if draw(st.booleans()):
            edges = draw(hnp.arrays(int, (m, 2), elements=st.integers(-1, n)))
        else:
            edges = draw(
                hnp.arrays(
                    float, draw(st.sampled_from([(m, 2), (m, 3), (m,)])), elements=_SMALL_FLOATS
                )
            )
    m = len(edges) if np.ndim(edges) else 0
    try:
        with np.errstate(all="ignore"):
            bs: Any = formation.bearings(dp, np.broadcast_to(I3, (n, 3, 3)), edges)
    except ValueError:
        bs = np.zeros((m, 3))
    if draw(bad):
        bs = draw(hnp.arrays(float, (m, draw(st.sampled_from([3, 3, 2]))), elements=_SMALL_FLOATS))
    kw: dict[str, Any] = {
        "edges": edges,
        "desired_bearings": bs,
        "positions": positions,
        "rotations": R,
    }
    if draw(st.booleans()):
        kw["desired_positions"] = dp if not draw(bad) else dp + draw(st.sampled_from([1e-7, 1.0]))
    for key, strat in (
        ("step", _FLOATS),
        ("v_max", _FLOATS),
        ("steps", st.integers(-2, 5)),
        ("W1", hnp.arrays(float, (3, 3), elements=_SMALL_FLOATS)),
    ):
        if draw(st.integers(0, 3)) == 3:
            kw[key] = draw(strat)
    return kw


@FUZZ
@given(kw=scenario_kwargs())
def test_fuzz_scenario_constructor(kw):
    with np.errstate(all="ignore"):
        try:
            s = sc.Scenario(**kw)
        except sc.ScenarioError as exc:
            assert str(exc)
            return
    _check_loaded(s)


@st.composite
def formation_call(draw):
    n = draw(st.integers(0, 4))
    pshape = draw(st.sampled_from([(n, 3), (n, 3), (2, n, 3), (n, 2), (3,)]))
    P = draw(hnp.arrays(float, pshape, elements=_SMALL_FLOATS))
    rn = draw(st.sampled_from([n, n, max(n - 1, 0)]))
    R = lie.random_rotation(np.random.default_rng(0), rn).reshape(rn, 3, 3)
    m = draw(st.integers(0, 4))
    edges = draw(hnp.arrays(int, (m, 2), elements=st.integers(-2, n + 1)))
    desired = draw(
        hnp.arrays(float, draw(st.sampled_from([(m, 3), (m, 3), (3,)])), elements=_SMALL_FLOATS)
    )
    fn = draw(
        st.sampled_from(
            [
                "bearings",
                "relative_directions",
                "bearing_error",
                "rigidity_matrix",
                "rigidity_report",
                "trivial_motions",
            ]
        )
    )
    return fn, P, R, edges, desired


@FUZZ
@given(call=formation_call())
def test_fuzz_formation_functions(call):
    fn, P, R, edges, desired = call
    args = {
        "bearings": (P, R, edges),
        "relative_directions": (P, edges),
        "bearing_error": (P, R, edges, desired),
        "rigidity_matrix": (P, R, edges),
        "rigidity_report": (P, R, edges),
        "trivial_motions": (P, R),
    }[fn]
    with np.errstate(all="ignore"):
        try:
            getattr(formation, fn)(*args)
        except ValueError as exc:
            msg = str(exc)
            assert msg
            n = P.shape[-2] if P.ndim >= 2 else None
            shapes_ok = P.ndim >= 2 and P.shape[-1] == 3 and R.shape[0] == n
            out = n is not None and len(edges) and (edges.min() < 0 or edges.max() >= n)
            if fn != "trivial_motions" and shapes_ok and out and "positions" not in msg:
                assert msg.startswith("edge ("), msg  # an index error names the edge


@FUZZ
@given(
    C=hnp.arrays(
        float,
        hnp.array_shapes(min_dims=0, max_dims=4, max_side=3),
        elements=_SMALL_FLOATS | st.sampled_from([1e308, -1e308, 1e-310]),
    ),
    method=st.sampled_from(["eig", "eig", "eig", "sdp", "svd", None]),
)
def test_fuzz_maximize_alignment(C, method):
    if method == "sdp" and C.size > 18:
        method = "eig"  # keep the SDP calls few
    try:
        res = attitude.maximize_alignment(C, method=method)
    except ValueError as exc:
        assert str(exc)
        return
    if C.size:
        R = res.rotation
        ok = np.isfinite(R).all(axis=(-2, -1))
        assert ok.all() or method == "sdp"
        Rk = R[ok]
        np.testing.assert_allclose(
            Rk @ np.swapaxes(Rk, -1, -2), np.broadcast_to(I3, Rk.shape), atol=1e-9
        )
        np.testing.assert_allclose(np.linalg.det(Rk), 1.0, atol=1e-9)


_NAMES = st.sampled_from(CONTROLLERS) | _TEXT
_HORIZONS = (
    st.none()
    | st.integers(-3, 6)
    | st.floats()
    | st.booleans()
    | _TEXT
    | st.integers(-2, 4).map(np.int64)
)


@FUZZ
@given(name=_NAMES, horizon=_HORIZONS)
def test_fuzz_make_controller(name, horizon):
    try:
        c = make_controller(name, horizon)
    except ValueError as exc:
        assert str(exc)
        return
    assert c.name == name and hasattr(c, "reset") and hasattr(c, "step")
    if horizon is not None:
        assert name in ("mpc", "ipopt", "dmpc") and c.horizon == horizon


_LIE_FUNCS = {
    "exp_so3": lie.exp_so3,
    "log_so3": lie.log_so3,
    "project_to_so3": lie.project_to_so3,
    "hat": lie.hat,
    "vee": lie.vee,
    "quaternion_to_rotation": lie.quaternion_to_rotation,
    "so3_left_jacobian": lie.so3_left_jacobian,
    "se3_exp": lie.se3_exp,
    "se3_log": lie.se3_log,
    "project": lift.project,
    "adjoint": lift.adjoint,
    "lift_of": lift.lift_of,
    "in_conv_so3": lift.in_conv_so3,
    "rotation_from_unit_vector": lift.rotation_from_unit_vector,
}


@FUZZ
@given(
    fn=st.sampled_from(sorted(_LIE_FUNCS)),
    x=hnp.arrays(
        float,
        hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=10),
        elements=_SMALL_FLOATS,
    ),
)
def test_fuzz_lie_and_lift_functions(fn, x):
    with np.errstate(all="ignore"):
        try:
            _LIE_FUNCS[fn](x)
        except ValueError as exc:
            assert str(exc)


@pytest.mark.parametrize("key", ["step", "v_max", "omega_max", "steps", "positions", "W1"])
def test_huge_toml_integers_are_value_errors(key):
    """Regression: TOML integers are unbounded and a 400-digit one raised OverflowError."""
    big = 10**400
    base = sc.paper_rigid(0)
    value = {
        "positions": [[big, 0, 0]] + base.positions[1:].tolist(),
        "W1": [[big, 0, 0], [0, 1, 0], [0, 0, 1]],
    }.get(key, big)
    with pytest.raises(InputError, match=rf"^{key}: "):
        dataclasses.replace(base, **{key: value})


def test_huge_sweep_stop_tol_is_a_value_error(tmp_path):
    from trajopt.sweep import config_from_dict

    doc = {
        "sweep": {"scenarios": ["paper-rigid"], "controllers": ["gradient"], "stop_tol": 10**400}
    }
    with pytest.raises(InputError, match="stop_tol"):
        config_from_dict(doc, source="s.toml", base_dir=tmp_path)


# --------------------------------------------------------------------------- limits (review)
def test_huge_horizons_steps_and_step_are_refused_with_a_name():
    """Regression (an independent review of the command line): a horizon of 1e11 was a
    MemoryError, 1e6 an IPOPT build that hung, steps = 1e9 ran until killed, step = 1e300 ran
    into NaN positions with exit status 0."""
    from trajopt.scenario import MAX_HORIZON, MAX_STEP, MAX_STEPS

    for make in (
        lambda: ConvexMPC(horizon=MAX_HORIZON + 1),
        lambda: IpoptMPC(horizon=10**6),
        lambda: make_controller("mpc", 10**11),
        lambda: make_controller("ipopt", np.int64(MAX_HORIZON + 1)),
    ):
        with pytest.raises(InputError, match=f"horizon must be at most {MAX_HORIZON}"):
            make()
    assert ConvexMPC(horizon=np.int64(MAX_HORIZON)).horizon == MAX_HORIZON  # the bound itself
    s = sc.random_rigid(3, 0)
    with pytest.raises(InputError, match=f"steps must be at most {MAX_STEPS}"):
        simulate(s, BearingGradient(), steps=MAX_STEPS + 1)
    with pytest.raises(InputError, match="step: must be at most"):
        dataclasses.replace(s, step=MAX_STEP * 10)


def test_overflowing_step_ends_the_run_with_a_reason_not_nan():
    """Regression: a next state of inf passed the simulator's edge-length guard, so the run went
    on with NaN bearings. Now the step is refused, like a collision, with its reason."""
    s = dataclasses.replace(sc.random_rigid(3, 0), step=1e6, v_max=math.inf)

    class Huge:
        name = "huge"

        def reset(self, scenario):
            pass

        def step(self, state):
            return np.full((3, 3), 1e308), np.zeros((3, 3)), {"status": "optimal"}

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning leaks either
        tr = simulate(s, Huge(), steps=5)
    assert tr.stop_reason.startswith("nonfinite_state: step 0")
    assert len(tr.positions) == 1 and np.all(np.isfinite(tr.bearing_error))


def test_trajectory_save_onto_a_directory_leaves_no_temp_file(tmp_path):
    """Regression: saving onto a path that is a directory left ``NAME.tmp.npz`` behind."""
    tr = simulate(sc.random_rigid(3, 0), BearingGradient(), steps=2)
    (tmp_path / "t.npz").mkdir()
    with pytest.raises(IsADirectoryError):
        tr.save(tmp_path / "t.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.npz"]
