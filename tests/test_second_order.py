"""ConvexMPC's second-order attitude rows (docs/formulation.md 10.8).

Oracles: scipy's Rotation for the exact exp map, the Taylor series of exp written out in the test,
and the backends' own constraint evaluations of points built here (the cross-check of the two
backends is in tests/test_fast.py).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from trajopt import scenario as S
from trajopt.controllers.convex import ConvexMPC, Plan
from trajopt.controllers.convex.model import expmap_gap, expmap_rows, expmap_weight, sym_of_rt
from trajopt.errors import InputError
from trajopt.lie import hat, random_rotation
from trajopt.simulate import State, simulate


def _hat2(w: np.ndarray) -> np.ndarray:
    return np.einsum("...a,...b->...ab", w, w) - np.sum(w * w, axis=-1)[..., None, None] * np.eye(3)


def test_hat_squared_is_w_wT_minus_norm_squared():
    w = np.random.default_rng(0).normal(size=(5, 3))
    np.testing.assert_allclose(hat(w) @ hat(w), _hat2(w), atol=1e-12)


def test_expmap_weight_inverts_the_second_order_step():
    """``W = w w^T`` is recovered from the symmetric part of ``I + eps hat(w) + eps^2/2
    hat(w)^2``, for several steps and rates."""
    rng = np.random.default_rng(1)
    for eps in (0.1, 0.03):
        w = rng.normal(size=(6, 3))
        Q = np.eye(3) + eps * hat(w) + 0.5 * eps**2 * _hat2(w)
        W = expmap_weight(0.5 * (Q + np.swapaxes(Q, -1, -2)), eps)
        np.testing.assert_allclose(W, np.einsum("na,nb->nab", w, w), atol=1e-9)


def test_sym_of_rt_is_the_symmetric_part():
    rng = np.random.default_rng(2)
    R = random_rotation(rng, 4)
    X = rng.normal(size=(4, 3, 3))
    M = np.swapaxes(R, 1, 2) @ X
    got = np.einsum("nabj,nj->nab", sym_of_rt(R), X.reshape(4, 9))
    np.testing.assert_allclose(got, 0.5 * (M + np.swapaxes(M, 1, 2)), atol=1e-14)


def test_second_order_rows_are_fourth_order_accurate_on_the_symmetric_part():
    """Against the exact exp map (scipy): the first-order step ``I + eps hat(w)`` misses the
    symmetric part by ``O(eps^2)``, the second-order rows by ``O(eps^4)``: halving eps divides
    the error by about 4 and 16."""
    w = np.array([0.7, -1.1, 0.4])
    err1, err2 = [], []
    for eps in (0.2, 0.1):
        E = Rotation.from_rotvec(eps * w).as_matrix()
        sym = 0.5 * (E + E.T)
        err1.append(np.abs(sym - np.eye(3)).max())
        err2.append(np.abs(sym - (np.eye(3) + 0.5 * eps**2 * _hat2(w))).max())
    assert err1[0] / err1[1] == pytest.approx(4.0, rel=0.02)
    assert err2[0] / err2[1] == pytest.approx(16.0, rel=0.05)


def _exact_nominal(rng: np.random.Generator, n: int, H: int, eps: float):
    """A nominal rolled out with the exact exp map (scipy) from random rotations."""
    R = np.empty((H + 1, n, 3, 3))
    R[0] = random_rotation(rng, n)
    w = rng.uniform(-1.0, 1.0, size=(H, n, 3))
    for k in range(H):
        R[k + 1] = R[k] @ Rotation.from_rotvec(eps * w[k].reshape(-1, 3)).as_matrix()
    return R, w


def test_the_nominal_is_feasible_with_the_gap_of_the_exact_step():
    """From any state on SO(3): the nominal attitudes with ``omega = vee(Rbar_k^T Rbar_{k+1}) /
    eps`` (the first-order rows' nominal input) meet the second-order rows, with
    ``W - omega omega^T = (1 - cos t)^2 / eps^2 a a^T >= 0`` (``t = eps |w|``, axis ``a``): the
    gap reported is ``(1 - cos t)^2``, about ``t^4 / 4``."""
    rng = np.random.default_rng(3)
    eps = 0.1
    R, w = _exact_nominal(rng, 4, 3, eps)
    X = R[1:]
    rel = np.swapaxes(R[:-1], -1, -2) @ R[1:]
    c = 0.5 * np.stack(
        [
            rel[..., 2, 1] - rel[..., 1, 2],
            rel[..., 0, 2] - rel[..., 2, 0],
            rel[..., 1, 0] - rel[..., 0, 1],
        ],
        axis=-1,
    )
    om = c / eps
    W = expmap_rows(R, X, eps)
    t = eps * np.linalg.norm(w, axis=-1)
    a = w / np.linalg.norm(w, axis=-1, keepdims=True)
    expect = ((1 - np.cos(t)) ** 2 / eps**2)[..., None, None] * np.einsum("...a,...b->...ab", a, a)
    np.testing.assert_allclose(W - np.einsum("...a,...b->...ab", om, om), expect, atol=1e-10)
    gap = expmap_gap(R, X, om, eps)
    assert gap == pytest.approx(float(np.max((1 - np.cos(t)) ** 2)), rel=1e-6)
    Y = np.zeros(W.shape[:-2] + (4, 4))
    Y[..., :3, :3], Y[..., :3, 3], Y[..., 3, :3], Y[..., 3, 3] = W, om, om, 1.0
    assert np.linalg.eigvalsh(Y)[..., 0].min() > -1e-12  # the Schur LMI holds


def _schur_violation(c: ConvexMPC, plan: Plan) -> float:
    """``-lambda_min [[W, omega], [omega^T, 1]]`` over stages and agents, with ``W`` of the
    plan's attitudes about the program's nominal (:func:`expmap_rows`)."""
    W = expmap_rows(c.program.data.R, plan.X, c.scenario.step)
    Y = np.zeros(W.shape[:-2] + (4, 4))
    Y[..., :3, :3], Y[..., :3, 3], Y[..., 3, :3], Y[..., 3, 3] = W, plan.omega, plan.omega, 1.0
    return float(max(-np.linalg.eigvalsh(Y)[..., 0].min(), 0.0))


def _backend_psd_violation(c: ConvexMPC, plan: Plan, backend: str) -> float:
    if backend == "fast":  # every PSD cone: the lifts' (met by any X in conv(SO(3))) and these
        return c.program.violations(plan)["psd"]
    prog = c.program  # the reference's only PSD constraints are the Schur LMIs
    cons = [k for k in prog.prob.constraints if type(k).__name__ == "PSD"]
    assert len(cons) == c.horizon * c.scenario.n
    return prog._evaluate(plan, lambda: max(float(np.max(k.violation())) for k in cons))


@pytest.mark.parametrize("backend", ["fast", "cvxpy"])
def test_backends_impose_the_schur_lmi(backend):
    """Each backend's program holds the Schur LMI of every stage and agent in the attitudes'
    own rows: a solved plan meets it; with its first-stage rates tripled it misses it by the
    amount computed here from ``W`` of its attitudes (``expmap_rows``)."""
    sc = S.paper_rigid(0)
    c = ConvexMPC(horizon=2, attitude_model="second_order", backend=backend)
    c.reset(sc)
    c.step(State(0, sc.positions, sc.rotations))
    assert _backend_psd_violation(c, c.plan, backend) < 1e-6
    om = c.plan.omega.copy()
    om[0] *= 3.0
    bad = Plan(c.plan.v, om, c.plan.p, c.plan.X, c.plan.sigma)
    expect = _schur_violation(c, bad)
    assert expect > 1e-3
    assert _backend_psd_violation(c, bad, backend) == pytest.approx(expect, rel=1e-6)


def test_second_order_converges_with_tight_rows_near_the_target():
    """random_rigid(5, 3), H = 5: every step optimal, 1e-6 reached (measured 31 steps, the
    first-order rows 30), the Schur gap never negative beyond the solver's tolerance, and near
    the target (bearing error < 1e-3) the lift tight and the gap small (measured 1.5e-6: the
    rates, hence the gap ``~ (eps |omega|)^4 / 4`` the nominal needs, vanish; in transit it
    reaches 0.03, where the rotation trust row binds)."""
    sc = S.random_rigid(5, 3)
    tr = simulate(sc, ConvexMPC(horizon=5, attitude_model="second_order"), steps=45, stop_tol=1e-7)
    assert set(tr.status) == {"optimal"}
    assert tr.steps_to(1e-6) is not None
    gaps = np.array([i["expmap_gap"] for i in tr.info])
    assert gaps.min() > -1e-6
    near = tr.bearing_error[: len(tr.info)] < 1e-3
    assert near.any() and gaps[near].max() < 1e-4
    assert max(i["so3_distance"] for i, k in zip(tr.info, near, strict=True) if k) < 1e-6


def test_bad_attitude_model_raises():
    with pytest.raises(InputError, match="attitude_model"):
        ConvexMPC(attitude_model="third_order")
