"""Tests for trajopt.scenario: validation that names the item at fault, TOML I/O and built-ins.

Organised by property: every invalid input raises ScenarioError (a ValueError) naming the agent,
edge or key; dataclasses.replace re-validates; save/load is an exact round trip; the built-ins
match the paper's graph and warn exactly when the target is not bearing rigid.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from trajopt import formation as fm
from trajopt import scenario as sc
from trajopt.formation import bearings


# ------------------------------------------------------------------------------ helpers
def valid_kwargs() -> dict:
    """A small valid scenario: 3 agents in a directed cycle, exact desired bearings."""
    rng = np.random.default_rng(0)
    desired = np.array([[0.0, 0.0, 0.0], [1.0, 0.2, 0.1], [0.3, 1.1, -0.4]])
    edges = np.array([(0, 1), (1, 2), (2, 0)])
    rot = Rotation.random(3, random_state=rng).as_matrix()
    return {
        "edges": edges,
        "desired_bearings": bearings(desired, np.broadcast_to(np.eye(3), (3, 3, 3)), edges),
        "positions": desired + 0.1 * rng.standard_normal((3, 3)),
        "rotations": rot,
    }


def with_change(key: str, fn) -> dict:
    kw = valid_kwargs()
    kw[key] = fn(np.array(kw[key], dtype=float if key != "edges" else int))
    return kw


def quiet_paper(seed: int = 0) -> sc.Scenario:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sc.NonRigidWarning)
        return sc.paper(seed)


def assert_scenarios_identical(a: sc.Scenario, b: sc.Scenario) -> None:
    for f in dataclasses.fields(sc.Scenario):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            assert isinstance(x, np.ndarray) and isinstance(y, np.ndarray), f.name
            assert x.dtype.kind == y.dtype.kind, f.name
            assert x.shape == y.shape, f.name
            assert np.array_equal(x, y), f.name  # exact, not approximate
        else:
            assert type(x) is type(y), f.name
            assert x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y)), f.name


def reflect(R):
    R[2] = np.diag([1.0, 1.0, -1.0])
    return R


def set_(index, value):
    def fn(a):
        a[index] = value
        return a

    return fn


# ------------------------------------------------------------------------------ validation
def test_valid_scenario_builds():
    s = sc.Scenario(**valid_kwargs())
    assert (s.n, s.m) == (3, 3)
    assert s.edges.dtype.kind == "i"


INVALID = [
    # (description, key, change, pattern the message must contain)
    (
        "not a rotation",
        "rotations",
        lambda R: R * np.array([1, 1.1, 1])[:, None, None],
        r"rotations: agent 1 is not a rotation",
    ),
    ("reflection", "rotations", reflect, r"rotations: agent 2 is a reflection"),
    (
        "nan position",
        "positions",
        set_((1, 2), np.nan),
        r"^positions: non-finite value at index \(1, 2\) \(agent 1\)$",
    ),
    (
        "inf rotation",
        "rotations",
        set_((2, 1, 1), np.inf),
        r"^rotations: non-finite value at index \(2, 1, 1\) \(agent 2\)$",
    ),
    (
        "inf bearing",
        "desired_bearings",
        set_((1, 0), -np.inf),
        r"^desired_bearings: non-finite value at index \(1, 0\) \(edge \(1, 2\)\)$",
    ),
    (
        "self-loop",
        "edges",
        lambda e: np.array([(0, 1), (1, 1), (2, 0)]),
        r"edge \(1, 1\): self-loop",
    ),
    (
        "duplicate",
        "edges",
        lambda e: np.array([(0, 1), (2, 0), (0, 1)]),
        r"edge \(0, 1\): duplicate",
    ),
    (
        "index too large",
        "edges",
        lambda e: np.array([(0, 1), (1, 3), (2, 0)]),
        r"edge \(1, 3\): agent 3 out of range",
    ),
    (
        "negative index",
        "edges",
        lambda e: np.array([(0, 1), (1, 2), (-1, 0)]),
        r"edge \(-1, 0\): agent -1 out of range",
    ),
    ("non-integer edge", "edges", lambda e: e + 0.5, r"edges"),
    (
        "non-unit bearing",
        "desired_bearings",
        lambda b: b * np.array([1, 2, 1])[:, None],
        r"desired_bearings: edge \(1, 2\) .*not a unit vector",
    ),
    (
        "coincident agents",
        "positions",
        lambda p: np.stack([p[0], p[0], p[2]]),
        r"positions: edge \(0, 1\) joins coincident agents",
    ),
    ("positions shape", "positions", lambda p: p[:, :2], r"positions: expected shape \(n, 3\)"),
    ("rotations shape", "rotations", lambda R: R[:2], r"rotations: expected shape \(3, 3, 3\)"),
    ("bearings shape", "desired_bearings", lambda b: b[:2], r"desired_bearings: expected shape"),
    ("edges shape", "edges", lambda e: np.array([(0, 1, 2)]), r"edges: .*shape"),
    ("one agent", "positions", lambda p: p[:1], r"positions: a formation needs at least 2"),
]


@pytest.mark.parametrize(("what", "key", "change", "pattern"), INVALID, ids=[c[0] for c in INVALID])
def test_invalid_item_is_named(what, key, change, pattern):
    kw = with_change(key, change)
    with pytest.raises(sc.ScenarioError, match=pattern) as info:
        sc.Scenario(**kw)
    assert isinstance(info.value, ValueError)


def test_non_finite_rows_name_their_agent_through_every_constructor(tmp_path: Path):
    """Regression (review): a NaN position was refused as "positions: non-finite value at index
    (1, 0)" without naming the agent, unlike every other per-agent message."""
    kw = valid_kwargs()
    kw["positions"][1, 0] = np.nan
    pattern = r"positions: non-finite value at index \(1, 0\) \(agent 1\)$"
    with pytest.raises(sc.ScenarioError, match="^" + pattern):
        sc.Scenario(**kw)
    d = sc.Scenario(**valid_kwargs()).to_dict()
    d["positions"][1][0] = math.nan
    path = tmp_path / "nan.toml"
    path.write_text(sc.dumps_toml(d))
    with pytest.raises(sc.ScenarioError, match=r"nan\.toml: " + pattern):
        sc.load(path)
    good = valid_kwargs()
    dp = np.array([[0.0, 0.0, 0.0], [1.0, 0.2, 0.1], [0.3, 1.1, np.inf]])
    with pytest.raises(sc.ScenarioError, match=r"^desired_positions: .* \(agent 2\)$"):
        sc.from_configuration(good["edges"], dp, good["positions"], good["rotations"])


@pytest.mark.parametrize(
    ("key", "value", "pattern"),
    [
        ("step", 0.0, r"step: must be positive"),
        ("step", -0.1, r"step: must be positive"),
        ("step", math.nan, r"step"),
        ("step", math.inf, r"step"),
        ("step", "0.1", r"step: expected a number"),
        ("v_max", 0.0, r"v_max: must be positive"),
        ("omega_max", -1.0, r"omega_max: must be positive"),
        ("steps", 0, r"steps: must be in 1\.\.100000000"),
        ("steps", 2.5, r"steps: expected an integer"),
        ("W1", np.diag([1.0, -1.0, 1.0]), r"W1: weight matrix is not positive definite"),
        ("W2", np.zeros((3, 3)), r"W2: weight matrix is not positive definite"),
        ("W2", np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]]), r"W2: weight matrix is not symm"),
        ("W1", np.eye(2), r"W1: expected shape \(3, 3\)"),
        ("seed", 1.5, r"seed: expected an integer"),
        ("name", 3, r"name: expected a string"),
        ("desired_positions", np.zeros((2, 3)), r"desired_positions: expected shape \(3, 3\)"),
        (
            "desired_rotations",
            -np.broadcast_to(np.eye(3), (3, 3, 3)),
            r"desired_rotations: agent 0 is a reflection",
        ),
    ],
)
def test_invalid_setting_is_named(key, value, pattern):
    kw = valid_kwargs()
    kw[key] = value
    with pytest.raises(sc.ScenarioError, match=pattern):
        sc.Scenario(**kw)


def test_unbounded_inputs_are_allowed():
    s = sc.Scenario(**valid_kwargs(), v_max=math.inf, omega_max=math.inf)
    assert s.v_max == math.inf and s.omega_max == math.inf


def test_replace_revalidates():
    s = sc.paper_rigid()
    with pytest.raises(sc.ScenarioError, match=r"step: must be positive"):
        dataclasses.replace(s, step=-1.0)
    bad = s.rotations.copy()
    bad[4] = -bad[4]
    with pytest.raises(sc.ScenarioError, match=r"rotations: agent 4 is a reflection"):
        dataclasses.replace(s, rotations=bad)
    with pytest.raises(sc.ScenarioError, match=r"edge \(0, 7\): agent 7 out of range"):
        dataclasses.replace(
            s,
            edges=np.vstack([s.edges, [[0, 7]]]),
            desired_bearings=np.vstack([s.desired_bearings, [[1.0, 0.0, 0.0]]]),
        )
    ok = dataclasses.replace(s, step=0.05, v_max=0.2)
    assert (ok.step, ok.v_max) == (0.05, 0.2)
    assert np.array_equal(ok.positions, s.positions)


def test_scenario_is_frozen():
    s = sc.Scenario(**valid_kwargs())
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.step = 1.0  # type: ignore[misc]


# ------------------------------------------------------------------------------ every builder
def hand_triangle() -> sc.Scenario:
    target = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.2, 1.5, 0.4]])
    edges = [(i, j) for i in range(3) for j in range(3) if i != j]
    rot = Rotation.random(3, random_state=np.random.default_rng(2)).as_matrix()
    return sc.from_configuration(edges, target, target + 0.3, rot, name="triangle")


#: Every scenario builder, with whether it promises a rigid target.
BUILDERS = {
    "paper": (lambda seed: quiet_paper(seed), False),
    "paper_rigid": (lambda seed: sc.paper_rigid(seed), True),
    "random_rigid_5": (lambda seed: sc.random_rigid(5, seed), True),
    "random_rigid_9_degree_2": (lambda seed: sc.random_rigid(9, seed, degree=2), True),
    "sparse_rigid_20": (lambda seed: sc.sparse_rigid(20, seed)[0], True),
    "named_random_rigid_6": (lambda seed: sc.named("random-rigid-6", seed), True),
    "from_configuration": (lambda seed: hand_triangle(), True),
}


@pytest.fixture(params=sorted(BUILDERS), ids=sorted(BUILDERS))
def built(request) -> tuple[sc.Scenario, bool]:
    build, rigid = BUILDERS[request.param]
    return build(3), rigid


def test_every_builder_gives_a_valid_scenario(built):
    """Valid: re-validating its own fields passes, and the target holds, checked here from eq.
    (2) directly: unit bearings equal to those of the desired configuration, rotations in SO(3),
    distinct initial positions."""
    s, _ = built
    assert_scenarios_identical(s, dataclasses.replace(s))
    p, R = s.target_configuration()
    for (i, j), b in zip(s.edges, s.desired_bearings, strict=True):
        d = p[i] - p[j]
        np.testing.assert_allclose(b, R[i].T @ d / np.sqrt(d @ d), rtol=0, atol=1e-14)
    for Rk in np.concatenate([s.rotations, R]):
        np.testing.assert_allclose(Rk.T @ Rk, np.eye(3), atol=1e-12)
        assert abs(np.linalg.det(Rk) - 1.0) < 1e-12
    gaps = [np.linalg.norm(s.positions[i] - s.positions[j]) for i, j in np.ndindex(s.n, s.n)]
    assert sorted(gaps)[s.n] > 0  # the n zeros are the diagonal


def test_every_builder_is_rigid_where_it_promises(built):
    """numpy's rank of the rigidity matrix at the target against 6n - 7 (the paper's graph:
    rank 12 of 35, and the builder warns)."""
    s, rigid = built
    p, R = s.target_configuration()
    rank = np.linalg.matrix_rank(fm.rigidity_matrix(p, R, s.edges))
    assert (rank == 6 * s.n - 7) == rigid == s.rigidity().rigid
    if not rigid:
        assert rank == 12


def test_every_builder_round_trips_through_toml_exactly(built, tmp_path: Path):
    """The file reads back to the same scenario, and warns exactly when the target is not
    rigid."""
    s, rigid = built
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t = sc.load(s.save(tmp_path / "s.toml"))
    assert_scenarios_identical(s, t)
    assert [w.category for w in caught] == ([] if rigid else [sc.NonRigidWarning])


@pytest.mark.parametrize("name", sorted(set(BUILDERS) - {"from_configuration"}))
def test_every_seeded_builder_is_reproducible_by_seed(name):
    build, _ = BUILDERS[name]
    a, b, c = build(5), build(5), build(6)
    assert_scenarios_identical(a, b)
    assert not np.allclose(a.rotations, c.rotations)


@pytest.mark.parametrize("builder", [sc.random_rigid, sc.sparse_rigid])
@pytest.mark.parametrize("n", [2, 0, -1, 3.0, True])
def test_random_builders_refuse_teams_below_three(builder, n):
    """sparse_rigid had no check: n = 1 failed inside scipy's KD-tree, n = 2 built a scenario
    that cannot be rigid."""
    with pytest.raises(sc.ScenarioError, match=r"n must be an integer >= 3"):
        builder(n, 0)


def test_toml_round_trip_with_non_default_settings(tmp_path: Path):
    W1 = np.array([[2.0, 0.3, 0.0], [0.3, 1.0, 0.1], [0.0, 0.1, 0.5]])
    s = dataclasses.replace(
        sc.paper_rigid(3),
        W1=W1,
        v_max=math.inf,
        omega_max=0.25,
        step=1 / 3,
        steps=17,
        name='odd "name" \\ here',
    )
    t = sc.load(s.save(tmp_path / "odd.toml"))
    assert_scenarios_identical(s, t)


def test_load_with_desired_positions_instead_of_bearings(tmp_path: Path):
    text = """
name = "from-positions"
edges = [[0, 1], [1, 2], [2, 0], [0, 2]]
desired_positions = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.5]]
positions = [[0.1, 0.0, 0.0], [1.0, 0.2, 0.0], [0.0, 2.0, 0.0]]
rotations = [[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
             [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
             [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]]
step = 0.05
"""
    path = tmp_path / "pos.toml"
    path.write_text(text)
    s = sc.load(path)
    dp = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.5]])
    # desired attitudes default to identity: b*_ij = (p*_i - p*_j)/|p*_i - p*_j|
    expected = [(dp[i] - dp[j]) / np.linalg.norm(dp[i] - dp[j]) for i, j in s.edges]
    np.testing.assert_allclose(s.desired_bearings, expected, rtol=0, atol=1e-15)
    assert s.name == "from-positions" and s.step == 0.05 and s.m == 4

    # with desired rotations given, the bearings are in each desired body frame
    Rd = Rotation.from_rotvec([[0, 0, 0.3], [0.2, 0, 0], [0, -0.5, 0.1]]).as_matrix()
    rows = ",\n".join(str(r.tolist()) for r in Rd)
    path.write_text(text + f"desired_rotations = [\n{rows}\n]\n")
    s2 = sc.load(path)
    expected2 = [Rd[i].T @ e for (i, _), e in zip(s2.edges, expected, strict=True)]
    np.testing.assert_allclose(s2.desired_bearings, expected2, rtol=0, atol=1e-14)


# ------------------------------------------------------------------------------ load errors
def write_valid(tmp_path: Path) -> tuple[Path, str]:
    path = sc.Scenario(**valid_kwargs()).save(tmp_path / "ok.toml")
    return path, path.read_text()


def test_load_missing_file(tmp_path: Path):
    path = tmp_path / "nope.toml"
    with pytest.raises(sc.ScenarioError, match=r"nope\.toml: no such file"):
        sc.load(path)


def test_load_malformed_toml(tmp_path: Path):
    path = tmp_path / "bad.toml"
    path.write_text("edges = [[0, 1]\nstep = \n")
    with pytest.raises(sc.ScenarioError, match=r"bad\.toml: malformed TOML"):
        sc.load(path)


@pytest.mark.parametrize(
    ("line", "key"),
    [
        ('step = "fast"', "step"),
        ("steps = 1.5", "steps"),
        ("edges = 3", "edges"),
        ("name = 7", "name"),
        ("v_max = true", "v_max"),
    ],
)
def test_load_wrong_type_names_key_and_file(tmp_path: Path, line, key):
    path, text = write_valid(tmp_path)
    d = tomllib.loads(text)
    del d[key]
    path.write_text(sc.dumps_toml(d) + line + "\n")
    with pytest.raises(sc.ScenarioError) as info:
        sc.load(path)
    msg = str(info.value)
    assert f"'{key}'" in msg and str(path) in msg


def test_load_unknown_key(tmp_path: Path):
    path, text = write_valid(tmp_path)
    path.write_text(text + "colour = 1\n")
    with pytest.raises(sc.ScenarioError, match=r"ok\.toml: unknown key 'colour'"):
        sc.load(path)


def test_load_missing_key(tmp_path: Path):
    path, text = write_valid(tmp_path)
    d = tomllib.loads(text)
    del d["positions"]
    path.write_text(sc.dumps_toml(d))
    with pytest.raises(sc.ScenarioError, match=r"ok\.toml: missing key 'positions'"):
        sc.load(path)


def test_load_validation_error_names_file_and_agent(tmp_path: Path):
    path = tmp_path / "refl.toml"
    d = sc.Scenario(**valid_kwargs()).to_dict()
    d["rotations"][1] = np.diag([1.0, -1.0, 1.0]).tolist()
    path.write_text(sc.dumps_toml(d))
    with pytest.raises(sc.ScenarioError, match=r"refl\.toml: rotations: agent 1 is a reflection"):
        sc.load(path)


# ------------------------------------------------------------------------------ built-ins
def test_paper_graph_and_target_match_the_paper():
    """Paper labels 1-2, 2-3, 3-4, 1-5, 5-6, 6-7, 0-based; identity desired attitudes."""
    s = quiet_paper()
    assert s.n == 7
    assert s.edges.tolist() == [[0, 1], [1, 2], [2, 3], [0, 4], [4, 5], [5, 6]]
    dp = s.desired_positions
    expected = [(dp[i] - dp[j]) / np.linalg.norm(dp[i] - dp[j]) for i, j in s.edges]
    np.testing.assert_allclose(s.desired_bearings, expected, rtol=0, atol=1e-15)
    # random initial attitudes, reproducible by seed
    assert np.array_equal(quiet_paper(0).rotations, s.rotations)
    assert not np.allclose(quiet_paper(1).rotations, s.rotations)


def test_paper_warns_not_rigid_with_rank_and_deficit():
    with pytest.warns(sc.NonRigidWarning, match=r"rank 12 of 35.*deficit 23"):
        sc.paper()


def test_paper_rigid_does_not_warn_and_contains_paper_edges():
    with warnings.catch_warnings():
        warnings.simplefilter("error", sc.NonRigidWarning)
        s = sc.paper_rigid()
    assert s.m == 20
    edges = {tuple(e) for e in s.edges.tolist()}
    assert {(0, 1), (1, 2), (2, 3), (0, 4), (4, 5), (5, 6)} <= edges
    assert np.array_equal(s.desired_positions, quiet_paper().desired_positions)
    rep = s.rigidity()
    assert rep.rigid and rep.rank == 35


def test_random_rigid_rejects_small_n():
    with pytest.raises(sc.ScenarioError, match=r"n must be an integer >= 3"):
        sc.random_rigid(2, 0)


@settings(max_examples=60, deadline=None)
@given(name=st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=30))
def test_any_name_round_trips_through_toml(tmp_path_factory, name):
    """Regression: names with control characters (a newline, \\x07, DEL) were written raw and
    the file could not be read back."""
    path = tmp_path_factory.mktemp("names") / "s.toml"
    s = dataclasses.replace(sc.paper_rigid(0), name=name)
    s.save(path)
    assert sc.load(path).name == name


@pytest.mark.parametrize("n", ["2", "201", "99999999999999999999999"])
def test_random_rigid_name_out_of_range_names_the_scenario(n):
    """Regression: random-rigid-<huge> gave 'Maximum allowed dimension exceeded'."""
    with pytest.raises(sc.ScenarioError, match=rf"^scenario 'random-rigid-{n}': N must be in"):
        sc.named(f"random-rigid-{n}")
