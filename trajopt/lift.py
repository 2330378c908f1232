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

#: The 2 x 2 building blocks of eq. (26): ``sigma_0 = I``, ``sigma_1 = diag(1, -1)`` and
#: ``sigma_2 = [[0, -1], [1, 0]]``.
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

    ``A_ij = -P_e^T lambda_i rho_j P_e`` from Kronecker products of :data:`SIGMA0`,
    :data:`SIGMA1`, :data:`SIGMA2`. Every ``A_ij`` is symmetric and traceless, and the basis is
    orthogonal: ``<A_ij, A_kl> = 2^(n-1) delta_ik delta_jl`` for n >= 3.

    Parameters
    ----------
    n : int, 2 <= n <= MAX_N

    Returns
    -------
    ndarray, shape (n, n, m, m) with ``m = 2**(n-1)``
        ``basis(n)[i, j]`` is ``A_{i+1, j+1}``.

    Raises
    ------
    InputError
        If ``n`` is not an integer in ``2..MAX_N``.

    Examples
    --------
    For SO(3) the matrices are 4 x 4 (the paper's ``S^(2^(n-2))`` is a typo):

    >>> import numpy as np
    >>> from trajopt.lift import basis
    >>> A = basis(3)
    >>> A.shape
    (3, 3, 4, 4)
    >>> A[0, 0]
    array([[ 1.,  0.,  0.,  0.],
           [ 0., -1.,  0.,  0.],
           [ 0.,  0., -1.,  0.],
           [ 0.,  0.,  0.,  1.]])
    >>> gram = np.einsum("ijab,klab->ijkl", A, A).reshape(9, 9)
    >>> bool(np.array_equal(gram, 4 * np.eye(9)))
    True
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

    ``A`` maps the spectrahedron ``{Z >= 0, tr Z = 1}`` onto conv(SO(n)) (eqs. (27)-(28)).

    Parameters
    ----------
    Z : array_like, shape (..., m, m), ``m = 2^(n-1)``

    Returns
    -------
    ndarray, shape (..., n, n)

    Raises
    ------
    InputError
        If ``Z`` is not square of size ``2^(n-1)``, ``n >= 2``.

    Examples
    --------
    The paper's printed optimal lift ``Z*_1`` (Section V) maps to its printed ``R*_1`` to the
    rounding of the printed digits:

    >>> import numpy as np
    >>> from trajopt.lift import project
    >>> Z1 = np.array([[0.7011, 0.1899, -0.3764, 0.1783],
    ...                [0.1899, 0.0515, -0.1020, 0.0483],
    ...                [-0.3764, -0.1020, 0.2021, -0.0957],
    ...                [0.1783, 0.0483, -0.0957, 0.0453]])
    >>> R1 = np.array([[0.4930, 0.6562, -0.5713],
    ...                [-0.8494, 0.5052, -0.1526],
    ...                [0.1885, 0.5605, 0.8064]])
    >>> bool(np.abs(project(Z1) - R1).max() <= 2.0001e-4)
    True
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
    ndarray, shape (..., m, m)
        Symmetric and traceless, so ``Z + A^dagger(Y)`` keeps the trace of ``Z``.

    Raises
    ------
    InputError
        If ``Y`` is not square with ``n >= 2``.

    Examples
    --------
    ``<A(Z), Y> = <Z, A^dagger(Y)>``, and ``A(A^dagger(Y)) = 4 Y`` for SO(3):

    >>> import numpy as np
    >>> from trajopt.lift import adjoint, project
    >>> rng = np.random.default_rng(0)
    >>> Y, Z = rng.normal(size=(3, 3)), rng.normal(size=(4, 4))
    >>> bool(np.isclose(np.sum(project(Z) * Y), np.sum(Z * adjoint(Y))))
    True
    >>> bool(np.allclose(project(adjoint(Y)), 4 * Y))
    True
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
        Symmetric with trace one; positive semidefinite iff ``X`` is in conv(SO(3)).

    Raises
    ------
    InputError
        If ``X`` is not 3 x 3.

    Examples
    --------
    ``A(L(X)) = X`` for every X, and the lift of a rotation is rank one:

    >>> import numpy as np
    >>> from trajopt.lie import exp_so3
    >>> from trajopt.lift import lift_of, project
    >>> X = np.random.default_rng(0).normal(size=(3, 3))
    >>> bool(np.allclose(project(lift_of(X)), X))
    True
    >>> int(np.linalg.matrix_rank(lift_of(exp_so3([0.1, 0.2, 0.3])), tol=1e-12))
    1
    """
    X = np.asarray(X, dtype=float)
    if X.shape[-2:] != (3, 3):
        raise InputError(f"lift_of is defined for 3 x 3 matrices only, got {X.shape}")
    return (np.eye(4) + adjoint(X)) / 4.0


def conv_so3_margin(X: ArrayLike) -> Array:
    """``lambda_min(L(X))``: >= 0 iff ``X`` is in conv(SO(3)); its size says how deep inside.

    0 on SO(3) (the boundary's extreme points), 1/4 at the centre ``X = 0``, negative outside.

    Parameters
    ----------
    X : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (...)

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.lift import conv_so3_margin
    >>> float(conv_so3_margin(np.zeros((3, 3)))), float(conv_so3_margin(np.diag([1.0, 1, -1])))
    (0.25, -0.5)
    """
    return np.linalg.eigvalsh(lift_of(X))[..., 0]


def in_conv_so3(X: ArrayLike, tol: float = 1e-9) -> NDArray[np.bool_]:
    """Membership in conv(SO(3)): ``L(X) >= -tol I`` (Saunderson et al. 2015, Thm 1.3).

    Parameters
    ----------
    X : array_like, shape (..., 3, 3)
    tol : float
        Slack on the smallest eigenvalue of the lift (rotations sit at 0, up to rounding).

    Returns
    -------
    ndarray of bool, shape (...)

    Examples
    --------
    The midpoint of two rotations is inside; a rotation scaled by 1.05 is not:

    >>> import numpy as np
    >>> from trajopt.lie import exp_so3
    >>> from trajopt.lift import in_conv_so3
    >>> R1, R2 = exp_so3([0.0, 0.0, 1.0]), exp_so3([0.5, 0.0, 0.0])
    >>> bool(in_conv_so3(0.5 * (R1 + R2))), bool(in_conv_so3(1.05 * R1))
    (True, False)
    """
    return conv_so3_margin(X) >= -tol


def in_conv_son(X: ArrayLike, tol: float = 1e-6) -> bool:
    """Membership in conv(SO(n)) for any n >= 2 by a small SDP (cvxpy + Clarabel).

    Solves ``min |A(Z) - X|_F`` over ``Z >= 0, tr Z = 1`` (eqs. (27)-(28)); X is a member iff
    the residual is at most ``tol``. For n = 3 prefer :func:`in_conv_so3`, which needs only an
    eigenvalue.

    Parameters
    ----------
    X : array_like, shape (n, n)
    tol : float
        Largest residual counted as membership (the solver's accuracy, not zero).

    Returns
    -------
    bool

    Raises
    ------
    InputError
        If ``X`` is not one square matrix with ``n >= 2``.
    RuntimeError
        If the SDP is not solved.

    Examples
    --------
    In SO(4), ``-I`` is a rotation and ``diag(1, 1, 1, -1)`` a reflection, outside the hull:

    >>> import numpy as np
    >>> from trajopt.lift import in_conv_son
    >>> in_conv_son(-np.eye(4)), in_conv_son(np.diag([1.0, 1.0, 1.0, -1.0]))
    (True, False)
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
    q : array_like, shape (..., 2) or (..., 4)
        Normalised internally.

    Returns
    -------
    ndarray, shape (..., n, n)
        Rotations; ``q`` and ``-q`` give the same one (the double cover).

    Raises
    ------
    InputError
        If ``q`` has another length, or is zero.

    Examples
    --------
    ``(cos(t/2), sin(t/2))`` is the planar rotation by ``t``; a unit 4-vector gives a rotation:

    >>> import numpy as np
    >>> from trajopt.lie import orthogonality_error
    >>> from trajopt.lift import rotation_from_unit_vector
    >>> R2 = rotation_from_unit_vector([np.cos(0.3), np.sin(0.3)])
    >>> bool(np.allclose(R2, [[np.cos(0.6), -np.sin(0.6)], [np.sin(0.6), np.cos(0.6)]]))
    True
    >>> R3 = rotation_from_unit_vector([0.5, -0.1, 0.7, 0.2])
    >>> bool(orthogonality_error(R3) < 1e-15), bool(np.isclose(np.linalg.det(R3), 1.0))
    (True, True)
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


__all__ = [
    "MAX_N",
    "SIGMA0",
    "SIGMA1",
    "SIGMA2",
    "adjoint",
    "basis",
    "conv_so3_margin",
    "in_conv_so3",
    "in_conv_son",
    "lift_of",
    "project",
    "rotation_from_unit_vector",
]
