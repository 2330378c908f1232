"""The batched Riccati interior-point solver (trajopt.solvers) against independent oracles:
Clarabel on the same problem written in cvxpy from its mathematical statement, the KKT
conditions evaluated from the problem data, a dense KKT solve of an unconstrained instance, and
closed-form optima (a rotation maximising a linear function over conv(SO(3)))."""

from __future__ import annotations

import numpy as np
import pytest
from ocp_reference import cvxpy_solve, kkt_residuals

from trajopt.errors import InputError
from trajopt.solvers import OCPProblem, OCPSettings, smat, solve_ocp, svec
from trajopt.solvers.instances import random_ocp


@pytest.fixture(scope="module", autouse=True)
def _warm():
    """Compile (or load from numba's cache) once per module, outside any single test."""
    p, _, _ = random_ocp(batch=1, horizon=2, nx=2, nu=2, nc=2, seed=0)
    solve_ocp(p)


def _assert_kkt(p, sol, b, tol=1e-6):
    k = kkt_residuals(p, sol, b)
    assert k["stationarity"] < tol, k
    assert k["dynamics"] < 1e-9 and k["x0"] < 1e-12, k
    assert k["row_violation"] < 1e-7, k
    assert k["complementarity"] < tol, k
    assert k["dual_sign"] >= 0.0, k
    assert k["lmi_min_eig"] > -1e-7 and k["dual_lmi_min_eig"] > -1e-7, k


@pytest.mark.parametrize(
    "dims",
    [
        {"horizon": 4, "nx": 5, "nu": 4, "nc": 8, "ncone": 1, "m": 4, "seed": 1},
        {"horizon": 3, "nx": 4, "nu": 3, "nc": 6, "ncone": 2, "m": 3, "seed": 2},
        {"horizon": 3, "nx": 3, "nu": 2, "nc": 5, "ncone": 0, "m": 4, "seed": 3},
        {"horizon": 2, "nx": 4, "nu": 3, "nc": 3, "ncone": 1, "m": 6, "seed": 4},
    ],
    ids=["one-4x4-lmi", "two-3x3-lmis", "qp-only", "one-6x6-lmi"],
)
def test_matches_clarabel_on_random_feasible_instances(dims):
    p, _, _ = random_ocp(batch=2, **dims)
    sol = solve_ocp(p)
    for b in range(2):
        ref = cvxpy_solve(p, b)
        assert ref["status"] == "optimal"
        assert sol.status[b] == "solved"
        assert abs(sol.objective[b] - ref["objective"]) <= 1e-7 * max(1.0, abs(ref["objective"]))
        # both stop at a 1e-8 gap: their solutions agree to a few 1e-6
        assert np.abs(sol.x[b] - ref["x"]).max() < 3e-5
        assert np.abs(sol.u[b] - ref["u"]).max() < 3e-5
        _assert_kkt(p, sol, b)


def test_initial_state_dual_is_the_value_gradient():
    """-y[0] (y[0] the dual of x_0 = x0) is d(optimal cost)/d(x0): central differences of
    re-solves."""
    p, _, _ = random_ocp(batch=1, horizon=3, nx=3, nu=3, nc=4, seed=5)
    sol = solve_ocp(p)
    h = 1e-5
    grad = np.zeros(3)
    for i in range(3):
        vals = []
        for sgn in (1, -1):
            x0 = p.x0.copy()
            x0[0, i] += sgn * h
            q = OCPProblem(**{**_fields(p), "x0": x0})
            vals.append(solve_ocp(q).objective[0])
        grad[i] = (vals[0] - vals[1]) / (2 * h)
    assert np.allclose(-sol.y[0, 0], grad, atol=1e-4)


def _fields(p: OCPProblem) -> dict:
    keys = ("x0", "A", "B", "Q", "R", "b", "q", "r", "S", "C", "D", "lo", "hi", "F0", "F")
    return {k: getattr(p, k) for k in keys}


def _lift():
    """``svec(L(X)) = c0 + G vec(X)``, the conv(SO(3)) lift (the MPC's LMI)."""
    from trajopt.controllers.convex.clarabel_backend import lift_rows

    G, c0 = lift_rows()
    return G, c0


def test_active_lmi_at_a_rank_one_point():
    """max tr(Rt^T X) over conv(SO(3)) is attained at X = Rt, where L(X) has rank one: the
    degenerate case the MPC lives on."""
    from scipy.spatial.transform import Rotation

    G, c0 = _lift()
    H, nx, nu = 3, 9, 9
    Rt = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    A = np.zeros((1, H, nx, nx))
    Bm = np.tile(np.eye(nx), (1, H, 1, 1))  # x_{k+1} = u_k
    Q = np.zeros((1, H + 1, nx, nx))
    q = np.zeros((1, H + 1, nx))
    q[0, 1:] = -Rt.reshape(9)
    p = OCPProblem(
        x0=np.zeros((1, nx)), A=A, B=Bm, Q=Q, q=q, R=np.tile(0.01 * np.eye(nu), (1, H, 1, 1)),
        F0=np.tile(c0, (1, H, 1)), F=np.tile(G, (1, H, 1, 1)),
    )  # fmt: skip
    sol = solve_ocp(p)
    assert sol.status[0] == "solved"
    for k in range(1, H + 1):
        assert np.abs(sol.x[0, k] - Rt.reshape(9)).max() < 1e-5
        ev = np.linalg.eigvalsh(smat(sol.lmi_slack[0, k - 1, 0]))
        assert ev[-1] == pytest.approx(1.0, abs=1e-5) and abs(ev[:3]).max() < 1e-5
    ref = cvxpy_solve(p, 0)
    assert abs(sol.objective[0] - ref["objective"]) <= 1e-7 * abs(ref["objective"])
    _assert_kkt(p, sol, 0)


def test_unconstrained_instance_matches_a_dense_kkt_solve():
    """Infinite bounds everywhere and no LMI: an equality-constrained QP, solved exactly by one
    dense linear system; loose (inactive) finite bounds give the same solution."""
    p, _, _ = random_ocp(batch=1, horizon=4, nx=3, nu=2, nc=3, ncone=0, seed=7, inf_fraction=1.0)
    assert np.isinf(p.lo).all() and np.isinf(p.hi).all()
    d = p.dims
    H, nx, nu = d["horizon"], d["nx"], d["nu"]
    n = (H + 1) * nx + H * nu  # order: x_0..x_H, u_0..u_{H-1}
    P = np.zeros((n, n))
    c = np.zeros(n)
    xi = lambda k: slice(k * nx, (k + 1) * nx)  # noqa: E731
    ui = lambda k: slice((H + 1) * nx + k * nu, (H + 1) * nx + (k + 1) * nu)  # noqa: E731
    for k in range(H + 1):
        P[xi(k), xi(k)] = p.Q[0, k]
        c[xi(k)] = p.q[0, k]
    for k in range(H):
        P[ui(k), ui(k)] = p.R[0, k]
        P[ui(k), xi(k)] = p.S[0, k]
        P[xi(k), ui(k)] = p.S[0, k].T
        c[ui(k)] = p.r[0, k]
    E = np.zeros(((H + 1) * nx, n))
    e = np.zeros((H + 1) * nx)
    E[:nx, xi(0)] = np.eye(nx)
    e[:nx] = p.x0[0]
    for k in range(H):
        r = slice((k + 1) * nx, (k + 2) * nx)
        E[r, xi(k + 1)] = np.eye(nx)
        E[r, xi(k)] = -p.A[0, k]
        E[r, ui(k)] = -p.B[0, k]
        e[r] = p.b[0, k]
    K = np.block([[P, E.T], [E, np.zeros((E.shape[0], E.shape[0]))]])
    z = np.linalg.solve(K, np.concatenate([-c, e]))
    xs = z[: (H + 1) * nx].reshape(H + 1, nx)
    us = z[(H + 1) * nx : n].reshape(H, nu)
    for lo, hi in ((p.lo, p.hi), (np.full_like(p.lo, -1e6), np.full_like(p.hi, 1e6))):
        sol = solve_ocp(OCPProblem(**{**_fields(p), "lo": lo, "hi": hi}))
        assert sol.status[0] == "solved"
        assert np.abs(sol.x[0] - xs).max() < 1e-6 and np.abs(sol.u[0] - us).max() < 1e-6
        assert np.abs(sol.dual_hi).max() < 1e-6 and np.abs(sol.dual_lo).max() < 1e-6


def test_equality_row_as_equal_bounds_matches_clarabel():
    """lo == hi on a row: two opposite inequalities with an empty interior."""
    p, xbar, ubar = random_ocp(batch=1, horizon=3, nx=3, nu=3, nc=4, seed=23)
    f = _fields(p)
    lo, hi = p.lo.copy(), p.hi.copy()
    row = p.C[0, 2, 1] @ xbar[0, 2] + p.D[0, 2, 1] @ ubar[0, 2]
    lo[0, 2, 1] = hi[0, 2, 1] = row
    q = OCPProblem(**{**f, "lo": lo, "hi": hi})
    sol = solve_ocp(q)
    ref = cvxpy_solve(q, 0)
    assert sol.status[0] == "solved" and ref["status"] == "optimal"
    assert abs(sol.objective[0] - ref["objective"]) <= 1e-7 * max(1.0, abs(ref["objective"]))
    val = p.C[0, 2, 1] @ sol.x[0, 2] + p.D[0, 2, 1] @ sol.u[0, 2]
    assert abs(val - row) < 1e-7
    _assert_kkt(q, sol, 0, tol=1e-5)


def _infeasible(p: OCPProblem, b: int) -> dict:
    """Problem ``b`` made infeasible: stage 1's first row must exceed its own upper bound."""
    f = _fields(p)
    lo, hi = p.lo.copy(), p.hi.copy()
    C, D = p.C.copy(), p.D.copy()
    C[b, 1, 0] = 0.0
    C[b, 1, 0, 0] = 1.0
    D[b, 1, 0] = 0.0
    hi[b, 1, 0] = 5.0
    C[b, 1, 1] = C[b, 1, 0]
    D[b, 1, 1] = 0.0
    lo[b, 1, 1] = 6.0  # x_1[0] <= 5 and x_1[0] >= 6
    hi[b, 1, 1] = np.inf
    return {**f, "C": C, "D": D, "lo": lo, "hi": hi}


def test_infeasible_problem_is_reported_and_its_batch_neighbours_solved():
    p, _, _ = random_ocp(batch=3, horizon=3, nx=3, nu=3, nc=4, seed=11)
    q = OCPProblem(**_infeasible(p, 1))
    sol = solve_ocp(q)
    assert sol.status[1] == "primal_infeasible"
    assert np.isnan(sol.objective[1])
    assert sol.status[0] == "solved" and sol.status[2] == "solved"
    ref = solve_ocp(p)
    assert np.allclose(sol.x[[0, 2]], ref.x[[0, 2]], atol=1e-12)
    assert not sol.solved[1]


def test_unbounded_problem_is_not_reported_solved():
    """A linear cost on a free input: dual infeasible."""
    H, nx, nu = 3, 2, 1
    p = OCPProblem(
        x0=np.zeros((1, nx)), A=np.tile(np.eye(nx), (1, H, 1, 1)), B=np.ones((1, H, nx, nu)),
        Q=np.zeros((1, H + 1, nx, nx)), R=np.zeros((1, H, nu, nu)), r=np.ones((1, H, nu)),
    )  # fmt: skip
    sol = solve_ocp(p)
    assert sol.status[0] == "dual_infeasible"
    assert not sol.solved.any()


def test_linear_program_start_matches_clarabel():
    """No quadratic cost (the LP initialisation): bounds keep it bounded."""
    p, _, _ = random_ocp(batch=1, horizon=3, nx=3, nu=2, nc=4, seed=13)
    f = _fields(p)
    d = p.dims
    H, nx, nu = d["horizon"], d["nx"], d["nu"]
    C = np.concatenate([p.C, np.tile(np.eye(nx), (1, H + 1, 1, 1)), np.zeros((1, H + 1, nu, nx))],
                       axis=2)  # fmt: skip
    D = np.concatenate([p.D, np.zeros((1, H, nx, nu)), np.tile(np.eye(nu), (1, H, 1, 1))], axis=2)
    box = np.full((1, H + 1, nx + nu), 10.0)
    f.update(
        Q=np.zeros_like(p.Q), R=np.zeros_like(p.R), S=np.zeros_like(p.S), C=C, D=D,
        lo=np.concatenate([p.lo, -box], axis=2), hi=np.concatenate([p.hi, box], axis=2),
    )  # fmt: skip
    q = OCPProblem(**f)
    sol = solve_ocp(q)
    ref = cvxpy_solve(q, 0)
    assert sol.status[0] == "solved" and ref["status"] == "optimal"
    assert abs(sol.objective[0] - ref["objective"]) <= 1e-7 * max(1.0, abs(ref["objective"]))
    _assert_kkt(q, sol, 0)


def test_batching_and_threads_do_not_change_the_solutions():
    p, _, _ = random_ocp(batch=9, horizon=3, nx=3, nu=3, nc=4, seed=17)
    par = solve_ocp(p, parallel=True)
    ser = solve_ocp(p, parallel=False)
    one = solve_ocp(OCPProblem(**{k: v[4:5] for k, v in _fields(p).items()}))
    assert par.status == ser.status and all(s == "solved" for s in par.status)
    assert np.array_equal(par.x, ser.x) and np.array_equal(par.lmi_dual, ser.lmi_dual)
    assert np.array_equal(one.x[0], ser.x[4])


def test_sparse_dynamics_match_clarabel():
    """Exact zeros in A and B (skipped by the factorisation), in a different pattern in each
    problem of the batch, and A's last block the identity as for the positions of the MPC."""
    p, xbar, ubar = random_ocp(batch=2, horizon=5, nx=6, nu=5, nc=8, seed=23)
    rng = np.random.default_rng(5)
    A, Bm = p.A.copy(), p.B.copy()
    Bm[rng.random(Bm.shape) < 0.6] = 0.0
    A[rng.random(A.shape) < 0.3] = 0.0
    A[:, :, :3, 3:] = 0.0
    A[:, :, 3:, 3:] = np.eye(3)
    # the offsets that keep the interior trajectory (xbar, ubar) feasible
    b = xbar[:, 1:] - np.einsum("bkij,bkj->bki", A, xbar[:, :-1])
    b -= np.einsum("bkij,bkj->bki", Bm, ubar)
    q = OCPProblem(**{**_fields(p), "A": A, "B": Bm, "b": b})
    sol = solve_ocp(q)
    for i in range(2):
        ref = cvxpy_solve(q, i)
        assert ref["status"] == "optimal" and sol.status[i] == "solved"
        assert abs(sol.objective[i] - ref["objective"]) <= 1e-7 * max(1.0, abs(ref["objective"]))
        assert np.abs(sol.x[i] - ref["x"]).max() < 3e-5
        assert np.abs(sol.u[i] - ref["u"]).max() < 3e-5
        _assert_kkt(q, sol, i)


def test_kkt_solve_count_is_three_per_iteration_plus_the_start_and_refinement():
    """``kkt_solves`` counts Riccati solves: with refinement off exactly three per iteration
    (the constant right-hand side, predictor, corrector) and one at the start; with refinement
    on, at least that."""
    p, _, _ = random_ocp(batch=3, horizon=4, nx=5, nu=4, nc=8, ncone=1, m=4, seed=1)
    off = solve_ocp(p, OCPSettings(iterative_refinement_max_iter=0))
    on = solve_ocp(p)
    assert all(s == "solved" for s in off.status + on.status)
    assert np.array_equal(off.kkt_solves, 3 * off.iterations + 1)
    assert (on.kkt_solves >= 3 * on.iterations + 1).all()


def test_sizes_beyond_the_kernels_index_mask_are_refused():
    H = 70_000
    p = OCPProblem(x0=[[1.0]], A=np.ones((1, H, 1, 1)), B=np.ones((1, H, 1, 1)),
                   Q=np.ones((1, H + 1, 1, 1)), R=np.ones((1, H, 1, 1)))  # fmt: skip
    with pytest.raises(InputError, match="horizon = 70000 exceeds"):
        solve_ocp(p)


def test_iteration_limit_is_not_solved():
    p, _, _ = random_ocp(batch=1, horizon=3, nx=3, nu=3, nc=4, seed=19)
    sol = solve_ocp(p, OCPSettings(max_iter=2))
    assert sol.status[0] == "max_iterations" and sol.iterations[0] == 2


def test_svec_is_clarabels_triangle():
    from trajopt.controllers.convex.clarabel_backend import svec_weights

    rng = np.random.default_rng(0)
    X, Y = (rng.standard_normal((2, 4, 4)) for _ in range(2))
    X, Y = X[0] + X[0].T, Y[0] + Y[0].T
    r, c, w = svec_weights()
    assert np.allclose(svec(X), w * X[r, c])
    assert svec(X) @ svec(Y) == pytest.approx(np.trace(X @ Y))
    assert np.allclose(smat(svec(X)), X)


@pytest.mark.parametrize(
    "change, match",
    [
        ({"A": np.zeros((1, 3, 2, 3))}, r"A must have shape \(1, 3, 2, 2\)"),
        ({"lo": np.full((1, 4, 2), 1.0), "hi": np.full((1, 4, 2), 0.0)}, "lo > hi at problem 0"),
        ({"Q": np.tile([[1.0, 1.0], [0.0, 1.0]], (1, 4, 1, 1))}, r"Q\[0, 0\].*not symmetric"),
        ({"x0": np.array([[np.nan, 0.0]])}, r"x0\[0, 0\] is not finite"),
        ({"R": -np.ones((1, 3, 1, 1))}, "stage 0 of problem 0: the cost Hessian"),
        ({"F0": np.zeros((1, 3, 7))}, "svec of an m x m"),
    ],
)
def test_bad_input_is_refused_naming_the_item(change, match):
    H = 3
    base = {
        "x0": np.zeros((1, 2)), "A": np.tile(np.eye(2), (1, H, 1, 1)), "B": np.ones((1, H, 2, 1)),
        "Q": np.tile(np.eye(2), (1, H + 1, 1, 1)), "R": np.ones((1, H, 1, 1)),
        "C": np.zeros((1, H + 1, 2, 2)), "D": np.ones((1, H, 2, 1)),
        "lo": -np.ones((1, H + 1, 2)), "hi": np.ones((1, H + 1, 2)),
    }  # fmt: skip
    if "F0" in change:
        change = {**change, "F": np.zeros((1, H, 7, 2))}
    with pytest.raises(InputError, match=match):
        solve_ocp(OCPProblem(**{**base, **change}))


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(6))
def test_matches_clarabel_at_mpc_size(seed):
    """The benchmark's size: nx = 12, nu = 16, H = 10, 40 rows and one 4 x 4 LMI per stage."""
    p, _, _ = random_ocp(batch=2, horizon=10, nx=12, nu=16, nc=40, seed=100 + seed)
    sol = solve_ocp(p)
    for b in range(2):
        ref = cvxpy_solve(p, b)
        assert sol.status[b] == "solved"
        assert abs(sol.objective[b] - ref["objective"]) <= 1e-7 * max(1.0, abs(ref["objective"]))
        assert np.abs(sol.x[b] - ref["x"]).max() < 3e-5
        _assert_kkt(p, sol, b)
