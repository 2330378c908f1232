"""Tests for trajopt.simulate: the exact plant (eq. (1), notes section 3) and the closed loop.

Organised by property: the plant stays on SO(3) and matches an independent integration (scipy's
rotation exponential, an explicit position update); the Trajectory has the documented shapes,
costs and file round trip; failed, non-finite and colliding steps are recorded, never hidden.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from trajopt import scenario as sc
from trajopt.controllers import BearingGradient
from trajopt.errors import InputError
from trajopt.formation import bearing_error, relative_directions
from trajopt.simulate import Controller, State, Trajectory, input_energy, plant_step, simulate


# ------------------------------------------------------------------------------ test controllers
class RandomInputs:
    """Uniform random inputs in the scenario's box (seeded); optional fixed v = 0."""

    name = "random"

    def __init__(self, seed: int = 0, still: bool = False) -> None:
        self.seed, self.still = seed, still

    def reset(self, scenario: sc.Scenario) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.s = scenario

    def step(self, state: State):
        n = self.s.n
        v = self.rng.uniform(-self.s.v_max, self.s.v_max, (n, 3))
        w = self.rng.uniform(-self.s.omega_max, self.s.omega_max, (n, 3))
        if self.still:
            v = np.zeros((n, 3))
        return v, w, {"status": "optimal", "k": state.k, "norm": float(np.abs(w).sum())}


class FailsAt(RandomInputs):
    """Small random inputs, but at step ``bad`` raises or returns NaN."""

    def __init__(self, bad: int, how: str) -> None:
        super().__init__(seed=1)
        self.bad, self.how = bad, how
        self.name = f"fails-{how}"

    def step(self, state: State):
        v, w, info = super().step(state)
        if state.k == self.bad:
            if self.how == "raise":
                raise RuntimeError("solver exploded")
            v[1, 2] = np.nan
        return 0.1 * v, w, info


class Approach:
    """Moves agent 0 straight at agent 1: a fraction ``frac`` of the gap per step."""

    name = "approach"

    def __init__(self, frac: float) -> None:
        self.frac = frac

    def reset(self, scenario: sc.Scenario) -> None:
        self.eps, self.n = scenario.step, scenario.n

    def step(self, state: State):
        v = np.zeros((self.n, 3))
        gap = state.positions[1] - state.positions[0]
        v[0] = state.rotations[0].T @ gap * (self.frac / self.eps)
        return v, np.zeros((self.n, 3)), {"status": "optimal"}


def line_scenario(step: float = 0.1) -> sc.Scenario:
    """Three agents, agent 0 at the origin, agent 1 at (1, 0, 0), identity attitudes."""
    p = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.5]])
    R = np.stack([np.eye(3)] * 3)
    edges = [(0, 1), (1, 2), (2, 0)]
    return sc.from_configuration(edges, p + [[0, 0.3, 0], [0, 0, 0], [0, 0, 0]], p, R, step=step)


# ------------------------------------------------------------------------------ the plant
def test_rotations_stay_on_so3_over_ten_thousand_steps():
    """10^4 steps with random inputs in [-1, 1]^3 (eps = 0.1): |R^T R - I|, |det R - 1| < 1e-12."""
    rng = np.random.default_rng(0)
    n, K = 5, 10_000
    p = rng.standard_normal((n, 3))
    R = Rotation.random(n, random_state=rng).as_matrix()
    Rs = np.empty((K + 1, n, 3, 3))
    Rs[0] = R
    for k in range(K):
        p, R = plant_step(p, R, rng.uniform(-1, 1, (n, 3)), rng.uniform(-1, 1, (n, 3)), 0.1)
        Rs[k + 1] = R
    orth = np.linalg.norm(np.swapaxes(Rs, -1, -2) @ Rs - np.eye(3), axis=(-2, -1))
    assert orth.max() < 1e-12
    assert np.abs(np.linalg.det(Rs) - 1.0).max() < 1e-12
    assert np.all(np.isfinite(p))


def test_rotations_stay_on_so3_through_simulate():
    s = dataclasses.replace(sc.random_rigid(4, 0), omega_max=1.0)
    tr = simulate(s, RandomInputs(seed=3, still=True), steps=2000)
    assert tr.n_steps == 2000 and tr.stop_reason == "steps"
    R = tr.rotations
    assert np.linalg.norm(np.swapaxes(R, -1, -2) @ R - np.eye(3), axis=(-2, -1)).max() < 1e-12
    assert np.abs(np.linalg.det(R) - 1.0).max() < 1e-12


@pytest.mark.parametrize("k", [1, 10, 1000])
def test_constant_omega_matches_scipy_exponential(k):
    """With v = 0 and constant body rate omega: R(k) = R(0) Exp(k eps omega) (scipy)."""
    rng = np.random.default_rng(k)
    n, eps = 4, 0.1
    R0 = Rotation.random(n, random_state=rng).as_matrix()
    w = rng.uniform(-1, 1, (n, 3))
    p0 = rng.standard_normal((n, 3))
    p, R = p0, R0
    for _ in range(k):
        p, R = plant_step(p, R, np.zeros((n, 3)), w, eps)
    expected = R0 @ Rotation.from_rotvec(k * eps * w).as_matrix()
    np.testing.assert_allclose(R, expected, rtol=0, atol=1e-12)
    assert np.array_equal(p, p0)


def test_position_update_uses_attitude_before_the_step():
    """p(k+1) = p(k) + eps R(k) v(k): body-frame v rotated by the *current* attitude."""
    rng = np.random.default_rng(1)
    n, eps = 3, 0.07
    p = rng.standard_normal((n, 3))
    R = Rotation.random(n, random_state=rng).as_matrix()
    v, w = rng.standard_normal((n, 3)), rng.standard_normal((n, 3))
    p1, R1 = plant_step(p, R, v, w, eps)
    for i in range(n):
        np.testing.assert_allclose(p1[i], p[i] + eps * R[i] @ v[i], rtol=0, atol=1e-15)
        expected = R[i] @ Rotation.from_rotvec(eps * w[i]).as_matrix()
        np.testing.assert_allclose(R1[i], expected, rtol=0, atol=1e-15)


def test_plant_step_is_batched_over_leading_axes():
    rng = np.random.default_rng(2)
    p = rng.standard_normal((2, 3, 3))
    R = Rotation.random(6, random_state=rng).as_matrix().reshape(2, 3, 3, 3)
    v, w = rng.standard_normal((2, 3, 3)), rng.standard_normal((2, 3, 3))
    P, Rn = plant_step(p, R, v, w, 0.1)
    for a in range(2):
        pa, Ra = plant_step(p[a], R[a], v[a], w[a], 0.1)
        np.testing.assert_allclose(P[a], pa, atol=1e-15)
        np.testing.assert_allclose(Rn[a], Ra, atol=1e-15)


# ------------------------------------------------------------------------------ trajectory
def test_trajectory_shapes_status_and_consistency():
    s = sc.paper_rigid()
    ctrl = BearingGradient()
    assert isinstance(ctrl, Controller)
    tr = simulate(s, ctrl, steps=20)
    n, K = 7, 20
    assert tr.positions.shape == (K + 1, n, 3)
    assert tr.rotations.shape == (K + 1, n, 3, 3)
    assert tr.v.shape == tr.omega.shape == (K, n, 3)
    assert tr.bearing_error.shape == (K + 1,)
    assert tr.energy.shape == tr.solve_time.shape == tr.status.shape == (K,)
    assert len(tr.info) == K and tr.n_steps == K
    assert tr.stop_reason == "steps"
    assert list(tr.status) == ["optimal"] * K and tr.failures == 0
    assert np.all(tr.solve_time >= 0)
    # the recorded run is the plant applied to the recorded inputs, from the scenario's state
    assert np.array_equal(tr.positions[0], s.positions)
    assert np.array_equal(tr.rotations[0], s.rotations)
    for k in range(K):
        pk, Rk = plant_step(tr.positions[k], tr.rotations[k], tr.v[k], tr.omega[k], s.step)
        assert np.array_equal(pk, tr.positions[k + 1]) and np.array_equal(Rk, tr.rotations[k + 1])
    phi = bearing_error(tr.positions, tr.rotations, s.edges, s.desired_bearings)
    np.testing.assert_allclose(tr.bearing_error, phi, rtol=1e-14)
    assert tr.bearing_error[-1] < tr.bearing_error[0]


def test_zero_steps_and_bad_steps():
    s = sc.random_rigid(3, 0)
    tr = simulate(s, BearingGradient(), steps=0)
    assert tr.positions.shape == (1, 3, 3) and tr.v.shape == (0, 3, 3)
    assert tr.total_cost == 0.0
    with pytest.raises(InputError, match="steps"):
        simulate(s, BearingGradient(), steps=-1)
    assert simulate(s, BearingGradient()).n_steps == s.steps


def test_energy_and_costs_match_hand_computation():
    """eq. (17): energy_k = sum_i 1/2 (v^T W1 v + omega^T W2 omega); cost = eps sum(phi + e)."""
    W1 = np.array([[2.0, 0.3, 0.0], [0.3, 1.0, 0.1], [0.0, 0.1, 0.5]])
    W2 = np.array([[0.7, 0.0, -0.2], [0.0, 1.5, 0.0], [-0.2, 0.0, 0.9]])
    s = dataclasses.replace(sc.random_rigid(5, 0), W1=W1, W2=W2, v_max=0.05, step=0.2)
    tr = simulate(s, RandomInputs(seed=4), steps=30)
    assert tr.n_steps == 30
    e = np.zeros(30)
    for k in range(30):
        for i in range(s.n):
            v, w = tr.v[k, i], tr.omega[k, i]
            e[k] += 0.5 * (v @ W1 @ v + w @ W2 @ w)
    np.testing.assert_allclose(tr.energy, e, rtol=1e-13)
    np.testing.assert_allclose(input_energy(tr.v, tr.omega, W1, W2), e, rtol=1e-13)
    eps = 0.2
    assert tr.cost_energy == pytest.approx(eps * e.sum(), rel=1e-13)
    assert tr.cost_bearing == pytest.approx(eps * tr.bearing_error[:-1].sum(), rel=1e-13)
    assert tr.total_cost == pytest.approx(eps * np.sum(tr.bearing_error[:-1] + e), rel=1e-13)


def test_trajectory_save_load_round_trip(tmp_path: Path):
    s = sc.random_rigid(4, 2)
    tr = simulate(s, RandomInputs(seed=5), steps=15)
    path = tr.save(tmp_path / "run.npz")
    assert path.exists() and not list(tmp_path.glob("*.tmp*"))
    back = Trajectory.load(path)
    for f in dataclasses.fields(Trajectory):
        a, b = getattr(tr, f.name), getattr(back, f.name)
        if isinstance(a, np.ndarray):
            assert a.shape == b.shape and np.array_equal(a, b), f.name
        else:
            assert a == b, f.name
    assert back.total_cost == tr.total_cost
    assert back.info[3]["k"] == 3 and back.meta == {"seed": 2, "n": 4, "m": s.m}


# ------------------------------------------------------------------------------ failures recorded
def test_controller_that_raises_gets_zero_input_and_run_completes():
    s = sc.random_rigid(4, 1)
    tr = simulate(s, FailsAt(3, "raise"), steps=8)
    assert tr.n_steps == 8 and tr.stop_reason == "steps"
    assert tr.status[3].startswith("error")
    assert "solver exploded" in tr.info[3]["error"]
    assert [st for k, st in enumerate(tr.status) if k != 3] == ["optimal"] * 7
    assert tr.failures == 1
    assert np.all(tr.v[3] == 0) and np.all(tr.omega[3] == 0)
    assert np.array_equal(tr.positions[4], tr.positions[3])
    assert np.array_equal(tr.rotations[4], tr.rotations[3])
    assert np.any(tr.v[2] != 0) and np.any(tr.v[4] != 0)


def test_controller_returning_nan_is_marked_nonfinite():
    s = sc.random_rigid(4, 1)
    tr = simulate(s, FailsAt(2, "nan"), steps=6)
    assert tr.status[2] == "nonfinite_input" and tr.failures == 1
    assert np.all(tr.v[2] == 0) and np.all(tr.omega[2] == 0)
    assert np.all(np.isfinite(tr.positions)) and np.all(np.isfinite(tr.bearing_error))


def test_controller_with_wrong_shapes_is_an_error_step():
    class Wrong(RandomInputs):
        def step(self, state):
            v, w, info = super().step(state)
            return v[:-1], w, info

    tr = simulate(sc.random_rigid(3, 0), Wrong(), steps=2)
    assert all(st.startswith("error") for st in tr.status)
    assert np.all(tr.v == 0)


# ------------------------------------------------------------------------------ stopping
def test_stop_tol_stops_early_when_converged():
    s = sc.random_rigid(5, 0)
    tol = 1e-6
    tr = simulate(s, BearingGradient(), steps=3000, stop_tol=tol)
    assert tr.stop_reason == "converged"
    assert tr.n_steps < 3000
    assert tr.bearing_error[-1] < tol
    assert np.all(tr.bearing_error[:-1] >= tol)  # stopped at the first state below tol
    assert tr.steps_to(tol) == tr.n_steps


def test_collision_guard_stops_before_agents_meet():
    """Agent 0 halves its distance to agent 1 every step: the run stops on the collision guard
    (edge shorter than 1e-3 of the shortest initial edge) with finite bearing errors."""
    s = line_scenario()
    tr = simulate(s, Approach(0.5), steps=100)
    assert tr.stop_reason.startswith("collision")
    assert "edge (0, 1)" in tr.stop_reason
    _, d = relative_directions(tr.positions, [(0, 1)])
    assert d[-1, 0] > 0 and np.all(d[:-1, 0] >= 1e-3)
    assert tr.n_steps < 20
    assert np.all(np.isfinite(tr.bearing_error))


def test_collision_guard_constant_speed():
    """Agent 0 at constant speed 1 along the edge: distance 1 - 0.1 k reaches ~0 at k = 10."""

    class Constant(Approach):
        def step(self, state):
            v = np.zeros((self.n, 3))
            v[0] = [1.0, 0.0, 0.0]
            return v, np.zeros((self.n, 3)), {"status": "optimal"}

    tr = simulate(line_scenario(), Constant(1.0), steps=100)
    assert tr.stop_reason.startswith("collision")
    assert tr.n_steps <= 11
    assert np.all(np.isfinite(tr.bearing_error))


# regression: the guard used to record the colliding state first, giving a NaN bearing error
def test_collision_guard_exact_hit_leaves_no_nan():
    """Agent 0 jumps exactly onto agent 1 in one step (eps = 0.5, v = 2: exact in floating
    point); the run must stop on the guard without a NaN bearing error or a zero-length edge."""
    s = line_scenario(step=0.5)
    tr = simulate(s, Approach(1.0), steps=5)
    assert tr.stop_reason.startswith("collision")
    assert np.all(np.isfinite(tr.bearing_error))
    _, d = relative_directions(tr.positions, s.edges)
    assert np.all(d > 0)
    assert math.isfinite(tr.total_cost)


def test_local_rate_of_a_geometric_tail():
    """Trajectory.local_rate is the ratio of successive errors inside the band, independent of
    the transient before it (oracle: a geometric sequence built by hand)."""
    errors = np.concatenate([[5.0, 2.0, 0.5], 1e-2 * 0.3 ** np.arange(20)])
    n = len(errors)
    tr = Trajectory(
        scenario="s",
        controller="c",
        step=0.1,
        edges=np.zeros((0, 2), dtype=int),
        desired_bearings=np.zeros((0, 3)),
        positions=np.zeros((n, 1, 3)),
        rotations=np.broadcast_to(np.eye(3), (n, 1, 3, 3)).copy(),
        v=np.zeros((n - 1, 1, 3)),
        omega=np.zeros((n - 1, 1, 3)),
        bearing_error=errors,
        energy=np.zeros(n - 1),
        solve_time=np.zeros(n - 1),
        status=np.array(["optimal"] * (n - 1)),
    )
    assert tr.local_rate() == pytest.approx(0.3, rel=1e-12)
    assert tr.local_rate(upper=1e-20) is None
