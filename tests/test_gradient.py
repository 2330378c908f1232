"""Tests for trajopt.controllers.gradient: the SE(3) bearing-gradient baseline.

Organised by property: its gradient is the gradient of phi (eq. (7)) under body-frame
perturbations (checked by central finite differences with scipy's rotation exponential); it drives
phi below 1e-8 on the rigid built-ins within a stated step budget; its inputs stay in the box and
keep the direction of the unconstrained law; the bearing-only variant runs with finite inputs.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from trajopt import scenario as sc
from trajopt.controllers import BearingGradient, make_controller
from trajopt.controllers.gradient import bearing_gradient, scale_to_box
from trajopt.errors import InputError
from trajopt.formation import bearing_error, bearings
from trajopt.simulate import State, simulate

H = 1e-5


def fd_gradient(p, R, edges, desired, h=H):
    """Central differences of phi along p_i + R_i dp and R_i exp(hat(dtheta)), per agent."""
    n = p.shape[0]
    gp, gt = np.zeros((n, 3)), np.zeros((n, 3))
    phi = lambda P, Q: float(bearing_error(P, Q, edges, desired))  # noqa: E731
    for i in range(n):
        for a in range(3):
            e = np.eye(3)[a]
            Pp, Pm = p.copy(), p.copy()
            Pp[i] += h * R[i] @ e
            Pm[i] -= h * R[i] @ e
            gp[i, a] = (phi(Pp, R) - phi(Pm, R)) / (2 * h)
            Rp, Rm = R.copy(), R.copy()
            Rp[i] = R[i] @ Rotation.from_rotvec(h * e).as_matrix()
            Rm[i] = R[i] @ Rotation.from_rotvec(-h * e).as_matrix()
            gt[i, a] = (phi(p, Rp) - phi(p, Rm)) / (2 * h)
    return gp, gt


def quiet_paper():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sc.NonRigidWarning)
        return sc.paper()


# ------------------------------------------------------------------------------ the gradient
@pytest.mark.parametrize(
    "build",
    [sc.paper_rigid, lambda: sc.random_rigid(5, 0), quiet_paper, lambda: sc.random_rigid(8, 3)],
    ids=["paper_rigid", "random_rigid_5_0", "paper", "random_rigid_8_3"],
)
def test_bearing_gradient_matches_finite_differences(build):
    s = build()
    gp, gt = bearing_gradient(s.positions, s.rotations, s.edges, s.desired_bearings)
    fp, ft = fd_gradient(s.positions, s.rotations, s.edges, s.desired_bearings)
    assert gp.shape == gt.shape == (s.n, 3)
    scale = max(np.abs(fp).max(), np.abs(ft).max())
    assert scale > 1e-2  # away from the target: a nontrivial gradient
    assert np.abs(gp - fp).max() <= 1e-6 * scale
    assert np.abs(gt - ft).max() <= 1e-6 * scale


def test_gradient_vanishes_and_controller_is_still_at_the_target():
    s = sc.random_rigid(6, 4)
    p, R = s.target_configuration()
    gp, gt = bearing_gradient(p, R, s.edges, s.desired_bearings)
    assert np.abs(gp).max() < 1e-12 and np.abs(gt).max() < 1e-12
    ctrl = BearingGradient()
    ctrl.reset(s)
    v, w, info = ctrl.step(State(0, p, R))
    assert np.abs(v).max() < 1e-12 and np.abs(w).max() < 1e-12
    assert info["status"] == "optimal"


def test_unbounded_law_is_minus_gain_times_gradient():
    s = dataclasses.replace(sc.paper_rigid(), v_max=math.inf, omega_max=math.inf)
    ctrl = BearingGradient(k_v=1.5, k_omega=0.7)
    ctrl.reset(s)
    v, w, _ = ctrl.step(State(0, s.positions, s.rotations))
    fp, ft = fd_gradient(s.positions, s.rotations, s.edges, s.desired_bearings)
    scale = np.abs(fp).max()
    np.testing.assert_allclose(v, -1.5 * fp, rtol=0, atol=1e-6 * 1.5 * scale)
    np.testing.assert_allclose(w, -0.7 * ft, rtol=0, atol=1e-6 * 0.7 * scale)


# ------------------------------------------------------------------------------ convergence
# Budget: 3000 steps with default gains (k_v = k_omega = 2, eps = 0.1, |v|, |omega| <= 1).
# Measured: phi < 1e-8 after ~1540 steps on paper_rigid() and ~140 on random_rigid(5, 0); the run
# stops at phi < 1e-9 (~1750 and ~170 steps, about 1 s and 0.1 s).
@pytest.mark.parametrize(
    "build",
    [sc.paper_rigid, lambda: sc.random_rigid(5, 0)],
    ids=["paper_rigid", "random_rigid_5_0"],
)
def test_drives_bearing_error_below_1e8_within_3000_steps(build):
    s = build()
    tr = simulate(s, BearingGradient(), steps=3000, stop_tol=1e-9)
    assert tr.stop_reason == "converged", (tr.stop_reason, tr.final_error)
    assert tr.final_error < 1e-8
    assert tr.failures == 0
    assert tr.steps_to(1e-8) is not None and tr.steps_to(1e-8) <= 3000
    assert tr.bearing_error[0] > 1e-1  # it started far away


# ------------------------------------------------------------------------------ input bounds
@pytest.mark.parametrize("v_max", [1.0, 0.2])
def test_inputs_respect_box_bounds(v_max):
    s = dataclasses.replace(sc.paper_rigid(), v_max=v_max, omega_max=0.3)
    tr = simulate(s, BearingGradient(), steps=60)
    assert np.abs(tr.v).max() <= v_max * (1 + 1e-12)
    assert np.abs(tr.omega).max() <= 0.3 * (1 + 1e-12)
    # the bounds are active at the start (otherwise this test would check nothing)
    assert np.abs(tr.v[0]).max() == pytest.approx(v_max, rel=1e-12)
    assert np.abs(tr.omega[0]).max() == pytest.approx(0.3, rel=1e-12)


def test_box_scaling_keeps_each_agents_direction():
    s = sc.paper_rigid()
    free = dataclasses.replace(s, v_max=math.inf, omega_max=math.inf)
    boxed = dataclasses.replace(s, v_max=0.2, omega_max=0.1)
    out = []
    for scen in (free, boxed):
        c = BearingGradient()
        c.reset(scen)
        out.append(c.step(State(0, s.positions, s.rotations)))
    (v0, w0, _), (v1, w1, _) = out
    for a, b, bound in ((v0, v1, 0.2), (w0, w1, 0.1)):
        for i in range(s.n):
            factor = min(1.0, bound / np.abs(a[i]).max())
            np.testing.assert_allclose(b[i], factor * a[i], rtol=1e-13, atol=1e-15)


def test_scale_to_box():
    u = np.array([[0.5, -2.0, 1.0], [0.1, 0.2, -0.3], [0.0, 0.0, 0.0]])
    out = scale_to_box(u, 1.0)
    np.testing.assert_allclose(out, [[0.25, -1.0, 0.5], [0.1, 0.2, -0.3], [0, 0, 0]], atol=1e-15)
    assert scale_to_box(u, math.inf) is u


# ------------------------------------------------------------------------------ bearing-only mode
def test_bearing_only_mode_runs_with_finite_bounded_inputs():
    s = sc.paper_rigid()
    tr = simulate(s, BearingGradient(mode="bearing-only"), steps=50)
    assert tr.n_steps == 50 and tr.failures == 0
    assert np.all(np.isfinite(tr.v)) and np.all(np.isfinite(tr.omega))
    assert np.abs(tr.v).max() <= s.v_max and np.abs(tr.omega).max() <= s.omega_max
    assert np.abs(tr.v).max() > 0


def test_bearing_only_position_law():
    """Zhao-Zelazo law with body-frame bearings: v_i = k_v sum_j P(b_ij) b*_ij, own bearings."""
    s = dataclasses.replace(sc.random_rigid(5, 0), v_max=math.inf)
    c = BearingGradient(k_v=0.8, mode="bearing-only")
    c.reset(s)
    v, _, _ = c.step(State(0, s.positions, s.rotations))
    b = bearings(s.positions, s.rotations, s.edges)
    expected = np.zeros((s.n, 3))
    for (i, _j), bij, bs in zip(s.edges, b, s.desired_bearings, strict=True):
        expected[i] += 0.8 * (np.eye(3) - np.outer(bij, bij)) @ bs
    np.testing.assert_allclose(v, expected, rtol=0, atol=1e-14)


# ------------------------------------------------------------------------------ construction
def test_invalid_gains_and_mode_and_unreset_step():
    with pytest.raises(InputError, match="k_v must be a finite positive"):
        BearingGradient(k_v=0.0)
    with pytest.raises(InputError, match="k_omega must be a finite positive"):
        BearingGradient(k_omega=-1.0)
    with pytest.raises(InputError, match="mode"):
        BearingGradient(mode="fast")  # type: ignore[arg-type]
    s = sc.random_rigid(3, 0)
    with pytest.raises(RuntimeError, match="reset"):
        BearingGradient().step(State(0, s.positions, s.rotations))


def test_registry_builds_gradient_controller():
    c = make_controller("gradient", k_v=3.0)
    assert isinstance(c, BearingGradient) and c.k_v == 3.0 and c.name == "gradient"
