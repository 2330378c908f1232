"""The attitude relaxation (paper Section III: eqs. (11)-(16), Lemma 1 and its Corollary).

``max <C, R>`` over conv(SO(3)) is the linear SDP (eq. (16))

    max <A^dagger(C), Z>   s.t.  Z >= 0, tr Z = 1,

whose optimum is ``lambda_max(A^dagger(C))``, attained at ``Z = eta eta^T`` for a top
eigenvector ``eta`` (Lemma 1). Since a linear function on a compact convex set attains its maximum
at an extreme point, the relaxation is exact: it equals Wahba's problem over SO(3) (Davenport's
q-method). The optimum is unique iff the top eigenvalue is simple (Corollary).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.lift import adjoint, project

Array = NDArray[np.float64]

#: Relative eigengap below which the top eigenvalue counts as repeated (Corollary).
UNIQUE_TOL = 1e-9
#: Relative eigenvalue threshold for the numerical rank of an SDP solution Z.
RANK_TOL = 1e-6


@dataclass(frozen=True)
class AlignmentResult:
    """Solution of ``max <C, R>`` over conv(SO(3)) (eqs. (15)-(16)); arrays batched like ``C``.

    Attributes
    ----------
    rotation : (..., 3, 3) optimal rotation ``A(eta eta^T)``, always in SO(3).
    lift : (..., 4, 4) the lifted optimum Z (rank one for ``method="eig"``; the solver's Z for
        ``method="sdp"``).
    value : (...,) optimal value ``<C, R*>``.
    eigenvalues : (..., 4) ascending eigenvalues of ``A^dagger(C)``.
    eigengap : (...,) ``lambda_1 - lambda_2`` of ``A^dagger(C)``.
    unique : (...,) Corollary: the top eigenvalue is simple, i.e. ``eigengap > UNIQUE_TOL *
        max(1, |lambda|_max)``.
    status : solver status per instance (``"optimal"`` for ``eig``).
    dual : (...,) for ``sdp``, the multiplier of ``tr Z = 1`` (equals the optimal value); NaN else.
    rank : (...,) numerical rank of Z (eigenvalues above ``RANK_TOL`` times the largest).
    relaxed : (..., 3, 3) ``A(Z)`` itself; equals ``rotation`` when Z has rank one.
    """

    rotation: Array
    lift: Array
    value: Array
    eigenvalues: Array
    eigengap: Array
    unique: NDArray[np.bool_]
    status: NDArray[np.str_]
    dual: Array
    rank: NDArray[np.int_]
    relaxed: Array


def alignment_cost(pbar: ArrayLike, bstar: ArrayLike) -> Array:
    """Cost matrix of eq. (11)/(15) for one agent: ``C_i = sum_j pbar_ij b*_ij^T``.

    Maximising ``<C_i, R_i>`` maximises ``sum_j <b*_ij, R_i^T pbar_ij>``, i.e. minimises the
    bearing error of eq. (9) over ``R_i`` with positions fixed.

    Parameters
    ----------
    pbar : array_like, shape (..., k, 3)
        World-frame unit vectors ``(p_i - p_j) / |p_i - p_j|`` for the k edges agent i measures.
    bstar : array_like, shape (..., k, 3)
        Desired body-frame bearings ``b*_ij``.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    pbar = np.asarray(pbar, dtype=float)
    bstar = np.asarray(bstar, dtype=float)
    if pbar.shape != bstar.shape or pbar.shape[-1:] != (3,):
        raise ValueError(
            f"pbar and bstar need equal shapes (..., k, 3), got {pbar.shape}, {bstar.shape}"
        )
    return np.einsum("...ka,...kb->...ab", pbar, bstar)


def _rank(eigs: Array) -> NDArray[np.int_]:
    top = np.max(np.abs(eigs), axis=-1, keepdims=True)
    return np.sum(eigs > RANK_TOL * np.maximum(top, 1e-300), axis=-1)


def _from_eig(C: Array) -> tuple[Array, Array, Array]:
    M = adjoint(C)
    w, V = np.linalg.eigh(M)
    eta = V[..., :, -1]
    Z = eta[..., :, None] * eta[..., None, :]
    return w, Z, project(Z)


@cache
def _sdp_problem():
    """The DPP-parametrised SDP of eq. (16), compiled once and re-solved with new costs."""
    import cvxpy as cp

    M = cp.Parameter((4, 4), symmetric=True)
    Z = cp.Variable((4, 4), symmetric=True)
    trace = cp.trace(Z) == 1
    prob = cp.Problem(cp.Maximize(cp.trace(M @ Z)), [Z >> 0, trace])
    return prob, M, Z, trace


def _solve_sdp(C: Array) -> tuple[Array, str, float]:
    prob, M, Z, trace = _sdp_problem()
    M.value = adjoint(C)
    prob.solve(solver="CLARABEL")
    if Z.value is None:
        return np.full((4, 4), np.nan), str(prob.status), float("nan")
    Zv = 0.5 * (Z.value + Z.value.T)
    return Zv, str(prob.status), float(trace.dual_value)


def maximize_alignment(
    C: ArrayLike, method: Literal["eig", "sdp"] = "eig", unique_tol: float = UNIQUE_TOL
) -> AlignmentResult:
    """Solve ``max <C, R>`` over conv(SO(3)) = over SO(3) (eqs. (15)-(16), Lemma 1).

    Parameters
    ----------
    C : array_like, shape (..., 3, 3)
        Cost matrices, e.g. from :func:`alignment_cost`.
    method : {"eig", "sdp"}
        ``"eig"``: top eigenvector of ``A^dagger(C)`` (Lemma 1), vectorised over leading axes.
        ``"sdp"``: the lifted SDP of eq. (16) through cvxpy and Clarabel, one solve per matrix;
        the rotation is rounded from the top eigenvector of the solver's Z.
    unique_tol : float
        Relative eigengap tolerance of the Corollary's uniqueness test.

    Returns
    -------
    AlignmentResult
    """
    if method not in ("eig", "sdp"):
        raise ValueError(f"unknown method {method!r}; use 'eig' or 'sdp'")
    if (
        isinstance(unique_tol, bool)
        or not isinstance(unique_tol, int | float | np.floating)
        or not 0 <= unique_tol < np.inf
    ):
        raise ValueError(f"unique_tol must be a finite number >= 0, got {unique_tol!r}")
    if np.iscomplexobj(C):
        raise ValueError("maximize_alignment expects a real cost matrix C, got complex values")
    try:
        C = np.asarray(C, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"maximize_alignment expects numbers in C ({exc})") from None
    if C.shape[-2:] != (3, 3):
        raise ValueError(f"maximize_alignment expects C of shape (..., 3, 3), got {C.shape}")
    if not np.all(np.isfinite(C)):
        raise ValueError("maximize_alignment: C has non-finite entries")
    # A^dagger(C) adds up to four entries of C: beyond ~4e307 it overflows to inf
    if C.size and float(np.abs(C).max()) > 1e307:
        raise ValueError(
            f"maximize_alignment: |C| = {float(np.abs(C).max()):.3g} is too large "
            "(A^dagger(C) would overflow; rescale C, the maximiser does not change)"
        )
    lead = C.shape[:-2]
    w, Zeig, Reig = _from_eig(C)
    gap = w[..., -1] - w[..., -2]
    scale = np.maximum(1.0, np.max(np.abs(w), axis=-1))
    unique = gap > unique_tol * scale
    if method == "eig":
        return AlignmentResult(
            rotation=Reig,
            lift=Zeig,
            value=w[..., -1],
            eigenvalues=w,
            eigengap=gap,
            unique=unique,
            status=np.full(lead, "optimal"),
            dual=np.full(lead, np.nan),
            rank=np.ones(lead, dtype=int),
            relaxed=Reig,
        )
    flat = C.reshape(-1, 3, 3)
    Zs, statuses, duals = [], [], []
    for Ck in flat:
        Zk, st, du = _solve_sdp(Ck)
        Zs.append(Zk)
        statuses.append(st)
        duals.append(du)
    Z = np.array(Zs).reshape(lead + (4, 4))
    ok = np.all(np.isfinite(Z), axis=(-2, -1))
    zw, zV = np.linalg.eigh(np.where(ok[..., None, None], Z, 0.0))
    eta = zV[..., :, -1]
    R = project(eta[..., :, None] * eta[..., None, :])
    R = np.where(ok[..., None, None], R, np.nan)
    return AlignmentResult(
        rotation=R,
        lift=Z,
        value=np.einsum("...ij,...ij->...", C, np.where(ok[..., None, None], project(Z), np.nan)),
        eigenvalues=w,
        eigengap=gap,
        unique=unique,
        status=np.array(statuses).reshape(lead),
        dual=np.array(duals).reshape(lead),
        rank=np.where(ok, _rank(zw), 0),
        relaxed=project(Z),
    )
