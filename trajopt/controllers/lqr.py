"""LQR on the bearing-error dynamics linearised through the rigidity matrix (paper eqs. (5), (17)).

Model (derived in full in :func:`riccati`). Write every agent's deviation in its own body frame,
``delta x = (dp_0^b .. dp_{n-1}^b, dtheta_0 .. dtheta_{n-1})`` with ``p_i <- p_i + R_i dp_i^b``
and ``R_i <- R_i exp(hat(dtheta_i))``. The exact plant ``p + eps R v``, ``R exp(eps hat(omega))``
then moves ``delta x`` by ``eps u`` to first order, with
``u = (v_0 .. v_{n-1}, omega_0 .. omega_{n-1})``, and the bearing error ``e = b - b*`` moves by
``eps Bt u`` with ``Bt`` the body-frame rigidity matrix (:func:`body_rigidity_matrix`). The stage
cost is the MPC's, eq. (17) without the ``eps`` factor: ``1/2 |e|^2 + 1/2 u^T W u``. The trivial
motions (null space of ``Bt``) are unobservable with eigenvalue 1, so the Riccati equation is
solved on the row space of ``Bt`` only.

``Bt`` depends only on the bearings, the edge lengths and the relative attitudes
(``d b_ij / d p_i^b = P(b_ij) / d_ij``, ``d b_ij / d p_j^b = -P(b_ij) R_i^T R_j / d_ij``,
``d b_ij / d theta_i = hat(b_ij)``), hence it is invariant under the trivial translations and
coordinated rotations of the whole formation; under a scaling its position columns scale as
``1/scale``.

The same Riccati solution gives the terminal cost ``1/2 e_H^T M e_H`` of the horizon MPCs
(:func:`terminal_cost_matrix`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from trajopt.controllers.gradient import scale_to_box
from trajopt.errors import InputError
from trajopt.formation import as_edges, bearings, rigidity_matrix
from trajopt.scenario import Scenario
from trajopt.simulate import State

Array = NDArray[np.float64]


class RiccatiError(RuntimeError):
    """The discrete algebraic Riccati equation could not be solved."""


def body_rigidity_matrix(positions: ArrayLike, rotations: ArrayLike, edges: ArrayLike) -> Array:
    """Rigidity matrix with position columns in body coordinates, shape ``(3m, 6n)``.

    ``Bt = B_G blockdiag(R_0, .., R_{n-1}, I_{3n})`` with ``B_G`` the SE(3) rigidity matrix of
    eq. (5) (:func:`trajopt.formation.rigidity_matrix`) and ``dp_i = R_i dp_i^b``. Columns
    ``[dp_0^b .. dp_{n-1}^b, dtheta_0 .. dtheta_{n-1}]``, the order of the input vector
    ``u = (v_0 .. v_{n-1}, omega_0 .. omega_{n-1})``, so that ``e(k+1) ~ e(k) + eps Bt u(k)``
    under the exact plant.
    """
    R = np.asarray(rotations, dtype=float)
    p = np.asarray(positions, dtype=float)
    B = rigidity_matrix(p, R, edges)
    n = p.shape[0]
    Bt = B.copy()
    for i in range(n):
        Bt[:, 3 * i : 3 * i + 3] = B[:, 3 * i : 3 * i + 3] @ R[i]
    return Bt


def stage_weight(W1: ArrayLike, W2: ArrayLike, n: int) -> Array:
    """Input weight ``W = blockdiag(W1 x n, W2 x n)`` of eq. (17) in the ordering of ``u``."""
    return scipy.linalg.block_diag(*([np.asarray(W1, float)] * n + [np.asarray(W2, float)] * n))


@dataclass(frozen=True)
class RiccatiSolution:
    """DARE solution on the non-trivial subspace (see :func:`riccati`).

    Attributes
    ----------
    K : (6n, r) gain on ``z = U^T delta x``: ``u = -K z``.
    P : (r, r) Riccati solution: cost-to-go ``V = 1/2 z^T P z``.
    U : (6n, r) orthonormal basis of the row space of ``Bt``.
    Bt : (3m, 6n) body-frame rigidity matrix.
    K_full : (6n, 6n) ``K U^T``: ``u = -K_full delta x``.
    M : (3m, 3m) cost-to-go in error space: ``V(e) = 1/2 e^T M e`` for ``e`` in range(Bt).
    M_terminal : (3m, 3m) the cost-to-go after the stage of ``e``, ``G^T (P - Q) G``: the MPCs'
        terminal weight (:func:`terminal_cost_matrix`).
    Bt_pinv : (6n, 3m) pseudo-inverse of ``Bt`` at the rank ``r``.
    singular_values : all singular values of ``Bt``, descending.
    rank : ``r``.
    closed_loop_radius : spectral radius of ``I - eps U^T K`` (< 1: Schur stable).
    method : ``"control.dlqr"`` or, if dlqr failed, ``"scipy.linalg.solve_discrete_are"``.
    fallback_reason : dlqr's error message when the fallback was used, else ``""``.
    """

    K: Array
    P: Array
    U: Array
    Bt: Array
    K_full: Array
    M: Array
    M_terminal: Array
    Bt_pinv: Array
    singular_values: Array
    rank: int
    closed_loop_radius: float
    method: str
    fallback_reason: str = ""


def _solve_dare(A: Array, B: Array, Q: Array, R: Array) -> tuple[Array, Array, str, str]:
    """``(K, P, method, fallback_reason)`` from ``control.dlqr``, else scipy's DARE solver."""
    try:
        import control

        K, P, _ = control.dlqr(A, B, Q, R)
        K, P = np.asarray(K, float), np.asarray(P, float)
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(P))):
            raise RiccatiError("control.dlqr returned non-finite values")
        return K, P, "control.dlqr", ""
    except Exception as exc:  # any dlqr failure triggers the documented fallback
        reason = f"{type(exc).__name__}: {exc}"
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise RiccatiError(f"dlqr failed ({reason}); solve_discrete_are failed ({exc})") from exc
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(P))):
        raise RiccatiError(f"dlqr failed ({reason}); solve_discrete_are returned non-finite values")
    return K, P, "scipy.linalg.solve_discrete_are", reason


def riccati(
    positions: ArrayLike,
    rotations: ArrayLike,
    edges: ArrayLike,
    W1: ArrayLike,
    W2: ArrayLike,
    step: float,
    rtol: float = 1e-9,
) -> RiccatiSolution:
    """Infinite-horizon LQR of the bearing error linearised at a configuration.

    Derivation. With body-frame deviations ``delta x`` (see the module docstring) the exact plant
    gives ``delta x(k+1) = delta x(k) + eps u(k) + O(eps |u| |delta x|)`` and the bearings of
    eq. (2) give ``e = b - b* ~ Bt delta x`` (eq. (5) in body coordinates,
    :func:`body_rigidity_matrix`). The stage cost of eq. (17), without its ``eps`` factor, is
    ``1/2 |Bt delta x|^2 + 1/2 u^T W u``, ``W = blockdiag(W1 x n, W2 x n)``.

    The null space of ``Bt`` (the 7 trivial motions when the framework is infinitesimally rigid,
    more otherwise) is unobservable with eigenvalue 1, so (A, Q^(1/2)) is not detectable on the
    full state and the DARE has no stabilising solution there. Reduce to the row space: ``U`` an
    orthonormal basis from the SVD of ``Bt`` (singular values above ``rtol * sigma_max``),
    ``z = U^T delta x``, ``z(k+1) = z(k) + eps U^T u(k)``, error ``Bt U z``. The DARE

        P = A^T P A - A^T P B (R + B^T P B)^(-1) B^T P A + Q,
        A = I_r,  B = eps U^T,  Q = U^T Bt^T Bt U,  R = W,

    (Q positive definite, (A, B) controllable since ``U^T U = I``) has a unique stabilising
    solution ``P``; ``K = (R + B^T P B)^(-1) B^T P A`` and ``V(z) = 1/2 z^T P z`` (the 1/2 of
    both cost terms cancels in K and carries over to V). Standard reference: Bertsekas, Dynamic
    Programming and Optimal Control, vol. I, sec. 4.1; solved with ``control.dlqr`` (falling back
    to ``scipy.linalg.solve_discrete_are`` only if dlqr fails).

    For ``e = Bt delta x``, ``pinv(Bt) e = U U^T delta x`` so ``z = U^T pinv(Bt) e`` and
    ``V(e) = 1/2 e^T M e`` with ``M = pinv(Bt)^T U P U^T pinv(Bt)``.

    Raises
    ------
    ValueError
        On inconsistent shapes, a non-positive step, or a zero rigidity matrix.
    RiccatiError
        If neither solver returns a finite solution.
    """
    p = np.asarray(positions, dtype=float)
    R = np.asarray(rotations, dtype=float)
    e = as_edges(edges)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"positions must have shape (n, 3), got {p.shape}")
    n = p.shape[0]
    if R.shape != (n, 3, 3):
        raise InputError(f"rotations must have shape ({n}, 3, 3), got {R.shape}")
    if not (np.isfinite(step) and step > 0):
        raise InputError(f"step must be positive, got {step}")
    for name, Wk in (("W1", W1), ("W2", W2)):
        if np.asarray(Wk).shape != (3, 3):
            raise InputError(f"{name} must have shape (3, 3), got {np.asarray(Wk).shape}")
    Bt = body_rigidity_matrix(p, R, e)
    if Bt.size == 0:
        raise InputError("edges: no edges, the rigidity matrix is empty")
    Ul, s, Vt = np.linalg.svd(Bt, full_matrices=False)
    if s[0] <= 0 or not np.isfinite(s[0]):
        raise InputError("rigidity matrix is zero or non-finite at this configuration")
    r = int(np.sum(s > rtol * s[0]))
    U = Vt[:r].T
    Bt_pinv = U @ np.diag(1.0 / s[:r]) @ Ul[:, :r].T
    W = stage_weight(W1, W2, n)
    A = np.eye(r)
    Bz = step * U.T
    BU = Bt @ U
    Q = BU.T @ BU
    Q = 0.5 * (Q + Q.T)
    K, P, method, reason = _solve_dare(A, Bz, Q, W)
    P = 0.5 * (P + P.T)
    G = U.T @ Bt_pinv  # maps e to z
    M = G.T @ P @ G
    M = 0.5 * (M + M.T)
    # P includes the stage cost Q of its first state; P - Q is the cost from the next one on
    M_terminal = G.T @ (P - Q) @ G
    M_terminal = 0.5 * (M_terminal + M_terminal.T)
    radius = float(np.max(np.abs(np.linalg.eigvals(A - Bz @ K))))
    return RiccatiSolution(
        K=K,
        P=P,
        U=U,
        Bt=Bt,
        K_full=K @ U.T,
        M=M,
        M_terminal=M_terminal,
        Bt_pinv=Bt_pinv,
        singular_values=s,
        rank=r,
        closed_loop_radius=radius,
        method=method,
        fallback_reason=reason,
    )


def terminal_cost_matrix(scenario: Scenario, positions: ArrayLike, rotations: ArrayLike) -> Array:
    """Terminal weight ``M_H`` (3m, 3m) of the MPCs at a configuration: ``1/2 e_H^T M_H e_H``.

    The horizon problem already counts the bearing cost of stage H, so the terminal cost is the
    LQR cost-to-go of :func:`riccati` *after* that stage: ``M_H = G^T (P - Q) G`` with ``G = U^T
    pinv(Bt)`` (``P`` includes the stage cost ``Q`` of its first state; ``P - Q = A^T P A - ...``
    is the cost from the next state on, PSD). Then the H-stage problem plus ``M_H`` equals the
    infinite-horizon LQR cost for the linearised model, for ``e`` in the range of ``Bt``.
    """
    return riccati(
        positions, rotations, scenario.edges, scenario.W1, scenario.W2, scenario.step
    ).M_terminal


class LQRBaseline:
    """Gain-scheduled LQR on the linearised bearing-error dynamics, inside the input bounds.

    Each step: ``e = b - b*``; the Riccati solution at the current state (``schedule="current"``)
    or at the target computed once at reset (``schedule="target"``; the initial state when the
    scenario has no target configuration); ``delta x = pinv(Bt) e``, the least-squares deviation
    that explains ``e`` to first order; ``u = -K_full delta x``; each agent's ``v`` and ``omega``
    scaled into the box by :func:`trajopt.controllers.gradient.scale_to_box`.

    ``Bt`` in body coordinates is invariant under translations and coordinated rotations (module
    docstring), so the target schedule stays meaningful when the formation converges to a
    translated, rotated copy of the target (a scaled copy rescales the position gains).
    Inputs are clipped after the fact: the LQR itself ignores the bounds.
    """

    name = "lqr"

    def __init__(self, schedule: Literal["current", "target"] = "current") -> None:
        if schedule not in ("current", "target"):
            raise InputError(f"schedule must be 'current' or 'target', got {schedule!r}")
        self.schedule = schedule
        self.scenario: Scenario | None = None
        self._fixed: RiccatiSolution | None = None
        self._fixed_error: str | None = None

    def _solve(self, positions: Array, rotations: Array) -> RiccatiSolution:
        s = self.scenario
        assert s is not None
        return riccati(positions, rotations, s.edges, s.W1, s.W2, s.step)

    def reset(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self._fixed = None
        self._fixed_error = None
        if self.schedule == "target":
            target = scenario.target_configuration()
            p, R = target if target is not None else (scenario.positions, scenario.rotations)
            try:
                self._fixed = self._solve(p, R)
            except (RiccatiError, np.linalg.LinAlgError, ValueError) as exc:
                self._fixed_error = f"{type(exc).__name__}: {exc}"

    def step(self, state: State) -> tuple[Array, Array, dict[str, Any]]:
        s = self.scenario
        if s is None:
            raise RuntimeError("LQRBaseline.step called before reset")
        n = s.n
        t0 = time.perf_counter()
        e = (bearings(state.positions, state.rotations, s.edges) - s.desired_bearings).ravel()
        if self.schedule == "target":
            sol, err = self._fixed, self._fixed_error
        else:
            try:
                sol, err = self._solve(state.positions, state.rotations), None
            except (RiccatiError, np.linalg.LinAlgError, ValueError) as exc:
                sol, err = None, f"{type(exc).__name__}: {exc}"
        if sol is None:
            zero = np.zeros((n, 3))
            info = {
                "status": "riccati_failed",
                "error": err,
                "solver_time": time.perf_counter() - t0,
                "rank": 0,
            }
            return zero, zero.copy(), info
        dx = sol.Bt_pinv @ e
        z = sol.U.T @ dx
        u = -sol.K_full @ dx
        v = scale_to_box(u[: 3 * n].reshape(n, 3), s.v_max)
        w = scale_to_box(u[3 * n :].reshape(n, 3), s.omega_max)
        info: dict[str, Any] = {
            "status": "optimal",
            "solver_time": time.perf_counter() - t0,
            "rank": sol.rank,
            "objective": float(0.5 * z @ sol.P @ z),
            "method": sol.method,
            "closed_loop_radius": sol.closed_loop_radius,
        }
        if sol.fallback_reason:
            info["fallback_reason"] = sol.fallback_reason
        return v, w, info
