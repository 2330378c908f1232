"""The spectrahedral lift of conv(SO(n)) (paper Section II-B, eqs. (26)-(29)).

Saunderson, Parrilo and Willsky ("Semidefinite descriptions of the convex hull of rotation
matrices", SIAM J. Optim. 2015) show

    conv(SO(n)) = { A(Z) : Z in S^m_+, tr Z = 1 },   m = 2^(n-1),

with ``A(Z)_ij = <A_ij, Z>`` and ``A_ij = -P_e^T lambda_i rho_j P_e`` (eq. (26)). The paper prints
the size of ``A_ij`` as ``2^(n-2)``: a typo, the matrices are ``2^(n-1) x 2^(n-1)`` (4 x 4 for
SO(3)); see ``docs/formulation.md``.

What holds for every n >= 2: the hull statement above; every ``A_ij`` symmetric and traceless,
so ``Z + A^dagger(Y)`` keeps its trace. For n >= 3: ``A(A^dagger(Y)) = 2^(n-1) Y``. For n = 2 the
image of A is only ``[[a, -b], [b, a]]``.

What holds for n = 2, 3 only: a rank-one trace-one ``Z = q q^T`` maps into SO(n) (for n = 3 this is
the unit-quaternion map), so the top eigenvector of a linear objective gives a rotation (Lemma 1).
For n >= 4 rank-one points map outside SO(n) (non-orthogonal matrices with determinants below 1,
some near 0), and the lift of a matrix is no longer unique (dim S^m - 1 > n^2), so :func:`lift_of`
and :func:`rotation_from_unit_vector` are restricted to n <= 3.
"""

from __future__ import annotations

from functools import cache, reduce

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import InputError

Array = NDArray[np.float64]

SIGMA0 = np.eye(2)
SIGMA1 = np.diag([1.0, -1.0])
SIGMA2 = np.array([[0.0, -1.0], [1.0, 0.0]])


#: Largest n for which :func:`basis` is built: ``n^2`` matrices of size ``2^(n-1)`` (8 MB at
#: n = 8, 4.8 GB at n = 12), so a larger request is refused rather than exhausting memory.
MAX_N = 8


def _kron_all(mats: list[Array]) -> Array:
    return reduce(np.kron, mats, np.ones((1, 1)))


@cache
def _basis(n: int) -> Array:
    Pe = 0.5 * np.kron(np.array([[1.0], [1.0]]), _kron_all([SIGMA0] * (n - 1))) + 0.5 * np.kron(
        np.array([[1.0], [-1.0]]), _kron_all([SIGMA1] * (n - 1))
    )
    lam = [_kron_all([SIGMA1] * (i - 1) + [SIGMA2] + [SIGMA0] * (n - i)) for i in range(1, n + 1)]
    rho = [_kron_all([SIGMA0] * (j - 1) + [SIGMA2] + [SIGMA1] * (n - j)) for j in range(1, n + 1)]
    m = 2 ** (n - 1)
    out = np.empty((n, n, m, m))
    for i in range(n):
        for j in range(n):
            out[i, j] = -Pe.T @ lam[i] @ rho[j] @ Pe
    out.setflags(write=False)
    return out


def basis(n: int = 3) -> Array:
    """The paper's ``A_ij`` (eq. (26)) for SO(n), built exactly as printed (cached, read-only).

    Parameters
    ----------
    n : int, >= 2

    Returns
    -------
    ndarray, shape (n, n, m, m) with ``m = 2**(n-1)``; ``basis(n)[i, j]`` is ``A_{i+1, j+1}``.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 2:
        raise InputError(f"basis(n) needs an integer n >= 2, got {n!r}")
    if n > MAX_N:
        raise InputError(
            f"basis(n) is limited to n <= {MAX_N} (the lift has size 2^(n-1) = {2 ** (n - 1)})"
        )
    return _basis(int(n))


def _n_from_lift_size(m: int) -> int:
    n = int(round(np.log2(m))) + 1 if m >= 2 else 0
    if m < 2 or 2 ** (n - 1) != m:
        raise InputError(f"lift matrices must be 2^(n-1) x 2^(n-1) with n >= 2, got size {m}")
    return n


def project(Z: ArrayLike) -> Array:
    """``A(Z)``: the n x n matrix with entries ``<A_ij, Z>`` (eq. (5-62)); n is read off Z's size.

    Parameters
    ----------
    Z : array_like, shape (..., m, m), ``m = 2^(n-1)``

    Returns
    -------
    ndarray, shape (..., n, n)
    """
    Z = np.asarray(Z, dtype=float)
    if Z.ndim < 2 or Z.shape[-1] != Z.shape[-2]:
        raise InputError(f"project expects square matrices (..., m, m), got {Z.shape}")
    n, m = _n_from_lift_size(Z.shape[-1]), Z.shape[-1]
    # one BLAS product over the batch: (N, m^2) @ (m^2, n^2), the basis flattened
    flat = Z.reshape(-1, m * m) @ basis(n).reshape(n * n, m * m).T
    return flat.reshape(Z.shape[:-2] + (n, n))


def adjoint(Y: ArrayLike) -> Array:
    """``A^dagger(Y) = sum_ij Y_ij A_ij`` (eq. (29)), the adjoint of :func:`project`.

    Parameters
    ----------
    Y : array_like, shape (..., n, n)

    Returns
    -------
    ndarray, shape (..., m, m), symmetric, traceless
    """
    Y = np.asarray(Y, dtype=float)
    if Y.ndim < 2 or Y.shape[-1] != Y.shape[-2] or Y.shape[-1] < 2:
        raise InputError(f"adjoint expects square matrices (..., n, n), n >= 2, got {Y.shape}")
    n = Y.shape[-1]
    B = basis(n)
    m = B.shape[-1]
    flat = Y.reshape(-1, n * n) @ B.reshape(n * n, m * m)
    return flat.reshape(Y.shape[:-2] + (m, m))


def lift_of(X: ArrayLike) -> Array:
    """The unique trace-one symmetric lift of a 3 x 3 matrix: ``L(X) = (I_4 + A^dagger(X)) / 4``.

    For n = 3, A restricted to trace-one symmetric 4 x 4 matrices is an affine isomorphism onto
    R^{3x3} (both have dimension 9), so ``A(L(X)) = X`` and L is its inverse. Not defined for
    n >= 4, where lifts are not unique.

    Parameters
    ----------
    X : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 4, 4)
    """
    X = np.asarray(X, dtype=float)
    if X.shape[-2:] != (3, 3):
        raise InputError(f"lift_of is defined for 3 x 3 matrices only, got {X.shape}")
    return (np.eye(4) + adjoint(X)) / 4.0


def conv_so3_margin(X: ArrayLike) -> Array:
    """``lambda_min(L(X))``: >= 0 iff ``X`` is in conv(SO(3)); its size says how deep inside."""
    return np.linalg.eigvalsh(lift_of(X))[..., 0]


def in_conv_so3(X: ArrayLike, tol: float = 1e-9) -> NDArray[np.bool_]:
    """Membership in conv(SO(3)): ``L(X) >= -tol I`` (Saunderson et al. 2015, Thm 1.3)."""
    return conv_so3_margin(X) >= -tol


def in_conv_son(X: ArrayLike, tol: float = 1e-6) -> bool:
    """Membership in conv(SO(n)) for any n >= 2 by a small SDP (cvxpy + Clarabel).

    Solves ``min |A(Z) - X|_F`` over ``Z >= 0, tr Z = 1``; X is a member iff the residual is at
    most ``tol``. For n = 3 prefer :func:`in_conv_so3`, which needs only an eigenvalue.
    """
    import cvxpy as cp

    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[0] != X.shape[1] or X.shape[0] < 2:
        raise InputError(f"in_conv_son expects one n x n matrix with n >= 2, got {X.shape}")
    n = X.shape[0]
    m = 2 ** (n - 1)
    B = basis(n).reshape(n * n, m * m)
    Z = cp.Variable((m, m), symmetric=True)
    residual = B @ cp.vec(Z, order="C") - X.reshape(-1)
    prob = cp.Problem(cp.Minimize(cp.norm(residual, 2)), [Z >> 0, cp.trace(Z) == 1])
    prob.solve(solver=cp.CLARABEL)
    if prob.status not in ("optimal", "optimal_inaccurate"):
        raise RuntimeError(f"membership SDP failed with status {prob.status}")
    return bool(prob.value <= tol)


def rotation_from_unit_vector(q: ArrayLike) -> Array:
    """The rank-one map ``q -> A(q q^T)`` onto SO(n) for n = 2 (q in R^2) and n = 3 (q in R^4).

    For n = 3 this is the unit-quaternion parametrisation of SO(3) in the lift's own
    coordinates. It does not map into SO(n) for n >= 4 and is refused there.

    Parameters
    ----------
    q : array_like, shape (..., 2) or (..., 4); normalised internally

    Returns
    -------
    ndarray, shape (..., n, n)
    """
    q = np.asarray(q, dtype=float)
    if q.ndim < 1 or q.shape[-1] not in (2, 4):
        raise InputError(
            f"rotation_from_unit_vector needs q of length 2 (SO(2)) or 4 (SO(3)), got {q.shape}; "
            "rank-one lifts do not map into SO(n) for n >= 4"
        )
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm == 0):
        raise InputError("rotation_from_unit_vector needs a nonzero vector")
    q = q / norm
    return project(q[..., :, None] * q[..., None, :])
