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

from trajopt.errors import InputError, recordable_error
from trajopt.lift import adjoint, basis, project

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

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.attitude import maximize_alignment
    >>> res = maximize_alignment(np.diag([3.0, 2.0, 1.0]))
    >>> res.rotation
    array([[1., 0., 0.],
           [0., 1., 0.],
           [0., 0., 1.]])
    >>> float(res.value), bool(res.unique), str(res.status)
    (6.0, True, 'optimal')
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

    Raises
    ------
    InputError
        If the shapes differ or are not (..., k, 3).

    Examples
    --------
    An agent sees the world's x and y axes as its own y and -x: it is turned by -90 degrees
    about z, and Lemma 1 finds that attitude from the cost matrix:

    >>> import numpy as np
    >>> from trajopt.attitude import alignment_cost, maximize_alignment
    >>> C = alignment_cost([[1.0, 0, 0], [0, 1, 0]], [[0.0, 1, 0], [-1, 0, 0]])
    >>> C
    array([[ 0.,  1.,  0.],
           [-1.,  0.,  0.],
           [ 0.,  0.,  0.]])
    >>> np.round(maximize_alignment(C).rotation, 12) + 0.0
    array([[ 0.,  1.,  0.],
           [-1.,  0.,  0.],
           [ 0.,  0.,  1.]])
    """
    pbar = np.asarray(pbar, dtype=float)
    bstar = np.asarray(bstar, dtype=float)
    if pbar.shape != bstar.shape or pbar.shape[-1:] != (3,):
        raise InputError(
            f"pbar and bstar need equal shapes (..., k, 3), got {pbar.shape}, {bstar.shape}"
        )
    return np.einsum("...ka,...kb->...ab", pbar, bstar)


def _rank(eigs: Array) -> NDArray[np.int_]:
    top = np.max(np.abs(eigs), axis=-1, keepdims=True)
    return np.sum(eigs > RANK_TOL * np.maximum(top, 1e-300), axis=-1)


#: Matrices per block of the closed-form path: small enough that its temporaries stay in cache
#: (``docs/formulation.md`` section 3).
_CHUNK = 1 << 15


def _from_eig(C: Array, closed_form: bool = False) -> tuple[Array, Array, Array]:
    if closed_form:
        # A^dagger(C) straight into the 16-row layout: one (16, 9) @ (9, N) product with the
        # basis of eqs. (26)-(28) (no transpose copy, already symmetric)
        lead = C.shape[:-2]
        Bt = basis(3).reshape(9, 16).T
        flat = C.reshape(-1, 9)
        w = np.empty((flat.shape[0], 4))
        eta = np.empty((flat.shape[0], 4))
        for k in range(0, flat.shape[0], _CHUNK):  # chunks keep the temporaries in cache
            w[k : k + _CHUNK], eta[k : k + _CHUNK] = _eig_top_rows(Bt @ flat[k : k + _CHUNK].T)
        w, eta = w.reshape(lead + (4,)), eta.reshape(lead + (4,))
    else:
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
    """One solve of eq. (16); a solver failure is the matrix's status ``"solver_error"``, never an
    exception (cvxpy's SolverError, e.g. at |C| ~ 1e150, or a Rust panic inside Clarabel, e.g.
    its PSD step length on subnormal data). After a failure the compiled problem is dropped:
    cvxpy would otherwise re-use the failed Clarabel solver, which then panics on every later
    solve in the same process."""
    prob, M, Z, trace = _sdp_problem()
    M.value = adjoint(C)
    try:
        prob.solve(solver="CLARABEL")
    except BaseException as exc:
        if not recordable_error(exc):
            raise
        _sdp_problem.cache_clear()
        return np.full((4, 4), np.nan), "solver_error", float("nan")
    if Z.value is None:
        return np.full((4, 4), np.nan), str(prob.status), float("nan")
    Zv = 0.5 * (Z.value + Z.value.T)
    return Zv, str(prob.status), float(trace.dual_value)


def eigh_4x4_top(M: Array, iters: int = 10) -> tuple[Array, Array]:
    """Eigenvalues and the top unit eigenvector of symmetric 4 x 4 matrices, in closed form.

    Closed form, vectorised over leading axes, entries stored as 16 contiguous rows (the
    ``"closed_form"`` method of :func:`maximize_alignment`; no LAPACK call per matrix).
    Davenport's q-method solved as in QUEST (Shuster and Oh, J. Guidance Control 1981):
    Newton's method on the characteristic polynomial ``p(l) = det(l I - A)`` of the traceless
    part ``A``, from the upper bound ``sqrt(3/4 |A|_F^2)`` (all roots real, so the iterates
    decrease monotonically to the largest root); the eigenvector is the column of
    ``adj(A - l I)`` with the largest diagonal entry (``adj = prod_{i > 1} (l_i - l) eta eta^T``
    for a simple root); the second eigenvalue is the largest root of the deflated cubic
    (trigonometric form). Matrices whose iteration has not converged after ``iters`` steps or
    whose adjugate nearly vanishes (a repeated top eigenvalue) are handed to
    ``numpy.linalg.eigh``.

    Parameters
    ----------
    M : array_like, shape (..., 4, 4)
        Symmetric matrices (the symmetric part is used).
    iters : int
        Newton steps before a matrix is handed to ``eigh``.

    Returns
    -------
    w : ndarray, shape (..., 4)
        Ascending eigenvalues.
    eta : ndarray, shape (..., 4)
        Unit eigenvector of ``w[..., -1]`` (its sign is arbitrary).

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.attitude import eigh_4x4_top
    >>> G = np.random.default_rng(0).normal(size=(1000, 4, 4))
    >>> M = G + np.swapaxes(G, 1, 2)
    >>> w, eta = eigh_4x4_top(M)
    >>> bool(np.allclose(w, np.linalg.eigvalsh(M), atol=1e-10))
    True
    >>> residual = np.einsum("nij,nj->ni", M, eta) - w[:, -1:] * eta
    >>> bool(np.abs(residual).max() < 1e-10)
    True
    """
    M = np.asarray(M, dtype=float)
    lead = M.shape[:-2]
    F = M.reshape(-1, 16)
    w, eta = _eig_top_rows(np.ascontiguousarray(0.5 * (F + F[:, _TRANSPOSE16]).T), iters)
    return w.reshape(lead + (4,)), eta.reshape(lead + (4,))


def _eig_top_rows(S: Array, iters: int = 10) -> tuple[Array, Array]:
    """:func:`eigh_4x4_top` on symmetric matrices stored as 16 contiguous rows ``S (16, N)``
    (overwritten); returns ``w (N, 4)``, ``eta (N, 4)``."""
    shift = 0.25 * (S[0] + S[5] + S[10] + S[15])
    for d in (0, 5, 10, 15):
        S[d] -= shift
    a = [[S[4 * i + j] for j in range(4)] for i in range(4)]
    t2 = np.einsum("kn,kn->n", S, S)  # tr(A^2)
    sm, cm = _minors(a)
    # p(l) = l^4 + c2 l^2 + c1 l + c0: c2 = -tr(A^2) / 2, c1 = -tr(adj A), c0 = det A
    c2 = -0.5 * t2
    d0, d1, d2, d3 = _adjugate_diagonal(a, sm, cm)
    c1 = -(d0 + d1 + d2 + d3)
    c0 = (
        sm[0] * cm[5]
        - sm[1] * cm[4]
        + sm[2] * cm[3]
        + sm[3] * cm[2]
        - sm[4] * cm[1]
        + sm[5] * cm[0]
    )
    lam = np.sqrt(0.75 * t2)
    scale = np.maximum(lam, 1e-300)
    step = lam
    for _ in range(iters):
        l2 = lam * lam
        p = ((l2 + c2) * lam + c1) * lam + c0
        dp = (4.0 * l2 + 2.0 * c2) * lam + c1
        step = np.where(dp > 0, p / np.where(dp > 0, dp, 1.0), 0.0)
        lam = lam - step
    converged = np.abs(step) <= 1e-11 * scale
    b = [[a[i][j] - lam if i == j else a[i][j] for j in range(4)] for i in range(4)]
    adj = _adjugate(b, *_minors(b))
    j = np.argmax(np.stack([adj[k][k] for k in range(4)]), axis=0)
    eta = np.stack([np.choose(j, adj[k]) for k in range(4)], axis=1)  # (N, 4)
    norm = np.sqrt(np.einsum("ni,ni->n", eta, eta))
    ok = converged & (norm > 1e-8 * scale**3)
    eta /= np.where(ok, norm, 1.0)[:, None]
    # the other roots: p(l) / (l - lam) = l^3 + lam l^2 + (c2 + lam^2) l + (c1 + lam c2 + lam^3)
    rest = _cubic_roots(lam, c2 + lam * lam, c1 + lam * c2 + lam**3)  # (N, 3) ascending
    w = np.concatenate([np.minimum(rest, lam[:, None]), lam[:, None]], axis=1)
    bad = np.nonzero(~ok)[0]
    if bad.size:
        wb, V = np.linalg.eigh(S.T[bad].reshape(-1, 4, 4))
        w[bad] = wb
        eta[bad] = V[:, :, -1]
    return w + shift[:, None], eta


_TRANSPOSE16 = np.arange(16).reshape(4, 4).T.ravel()


#: Column pairs of the six 2 x 2 minors of two rows, in the order the Laplace expansion uses.
_MINOR_COLUMNS = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))


def _minors(a: list[list[Array]]) -> tuple[list[Array], list[Array]]:
    """The 2 x 2 minors of rows 0-1 (``s``) and rows 2-3 (``c``) of a 4 x 4 matrix."""

    def of_rows(r0: list[Array], r1: list[Array]) -> list[Array]:
        return [r0[i] * r1[j] - r1[i] * r0[j] for i, j in _MINOR_COLUMNS]

    return of_rows(a[0], a[1]), of_rows(a[2], a[3])


def _adjugate_diagonal(a: list[list[Array]], s: list[Array], c: list[Array]) -> list[Array]:
    """The diagonal of :func:`_adjugate` alone (its sum is ``tr adj``)."""
    return [
        a[1][1] * c[5] - a[1][2] * c[4] + a[1][3] * c[3],
        a[0][0] * c[5] - a[0][2] * c[2] + a[0][3] * c[1],
        a[3][0] * s[4] - a[3][1] * s[2] + a[3][3] * s[0],
        a[2][0] * s[3] - a[2][1] * s[1] + a[2][2] * s[0],
    ]


def _adjugate(a: list[list[Array]], s: list[Array], c: list[Array]) -> list[list[Array]]:
    """Adjugate (transposed cofactor matrix) of a 4 x 4 matrix from its 2 x 2 minors."""
    d = _adjugate_diagonal(a, s, c)
    return [
        [
            d[0],
            -a[0][1] * c[5] + a[0][2] * c[4] - a[0][3] * c[3],
            a[3][1] * s[5] - a[3][2] * s[4] + a[3][3] * s[3],
            -a[2][1] * s[5] + a[2][2] * s[4] - a[2][3] * s[3],
        ],
        [
            -a[1][0] * c[5] + a[1][2] * c[2] - a[1][3] * c[1],
            d[1],
            -a[3][0] * s[5] + a[3][2] * s[2] - a[3][3] * s[1],
            a[2][0] * s[5] - a[2][2] * s[2] + a[2][3] * s[1],
        ],
        [
            a[1][0] * c[4] - a[1][1] * c[2] + a[1][3] * c[0],
            -a[0][0] * c[4] + a[0][1] * c[2] - a[0][3] * c[0],
            d[2],
            -a[2][0] * s[4] + a[2][1] * s[2] - a[2][3] * s[0],
        ],
        [
            -a[1][0] * c[3] + a[1][1] * c[1] - a[1][2] * c[0],
            a[0][0] * c[3] - a[0][1] * c[1] + a[0][2] * c[0],
            -a[3][0] * s[3] + a[3][1] * s[1] - a[3][2] * s[0],
            d[3],
        ],
    ]


def _cubic_roots(b2: Array, b1: Array, b0: Array) -> Array:
    """The roots ``(N, 3)``, ascending, of ``l^3 + b2 l^2 + b1 l + b0`` with three real roots
    (Viete's trigonometric form)."""
    s = b2 / 3.0
    p = b1 - 3.0 * s * s  # depressed cubic t^3 + p t + q with l = t - s
    q = 2.0 * s**3 - s * b1 + b0
    r = np.sqrt(np.maximum(-p / 3.0, 0.0))
    safe = np.where(r > 0, r, 1.0)
    arg = np.where(r > 0, -q / (2.0 * safe**3), 0.0)
    theta = np.arccos(np.clip(arg, -1.0, 1.0)) / 3.0
    k = np.array([2.0, 1.0, 0.0]) * (2.0 * np.pi / 3.0)  # cos(theta - 2 pi k / 3): ascending
    return 2.0 * r[:, None] * np.cos(theta[:, None] - k) - s[:, None]


def maximize_alignment(
    C: ArrayLike,
    method: Literal["eig", "closed_form", "sdp"] = "eig",
    unique_tol: float = UNIQUE_TOL,
) -> AlignmentResult:
    """Solve ``max <C, R>`` over conv(SO(3)) = over SO(3) (eqs. (15)-(16), Lemma 1).

    Parameters
    ----------
    C : array_like, shape (..., 3, 3)
        Cost matrices, e.g. from :func:`alignment_cost`.
    method : {"eig", "closed_form", "sdp"}
        ``"eig"``: top eigenvector of ``A^dagger(C)`` (Lemma 1), vectorised over leading axes,
        numpy's batched ``eigh``. ``"closed_form"``: the same by :func:`eigh_4x4_top` (QUEST's
        Newton iteration on the characteristic polynomial), for large batches;
        the top eigenvalue (the value) agrees with ``eig`` to ~1e-14 and rotations to ~1e-9
        where the optimum is unique (repeated top eigenvalues are handed to ``eigh``); the lower
        three eigenvalues, and so the eigengap, to ~1e-7 when two of them coincide (e.g. ``C``
        a rotation: spectrum 3, -1, -1, -1), else ~1e-14.
        ``"sdp"``: the lifted SDP of eq. (16) through cvxpy and Clarabel, one solve per matrix;
        the rotation is rounded from the top eigenvector of the solver's Z.
    unique_tol : float
        Relative eigengap tolerance of the Corollary's uniqueness test.

    Returns
    -------
    AlignmentResult

    Raises
    ------
    InputError
        If ``C`` is not real, finite and of shape (..., 3, 3), is too large for
        ``A^dagger(C)``, or ``method`` or ``unique_tol`` is unknown or invalid.

    Examples
    --------
    Lemma 1: the top eigenvector of ``A^dagger(C)`` gives the Procrustes rotation, and the SDP
    of eq. (16) has the same optimum, at a rank-one lift:

    >>> import numpy as np
    >>> from trajopt.attitude import maximize_alignment
    >>> from trajopt.lie import project_to_so3
    >>> from trajopt.lift import adjoint
    >>> C = np.random.default_rng(1).normal(size=(3, 3))
    >>> res = maximize_alignment(C)
    >>> bool(np.allclose(res.rotation, project_to_so3(C), atol=1e-12))
    True
    >>> lam_max = np.linalg.eigvalsh(adjoint(C))[-1]
    >>> bool(np.isclose(res.value, lam_max)), bool(np.isclose(np.sum(C * res.rotation), lam_max))
    (True, True)
    >>> sdp = maximize_alignment(C, method="sdp")
    >>> str(sdp.status), int(sdp.rank), bool(abs(sdp.value - res.value) < 1e-6)
    ('optimal', 1, True)

    The Corollary: for ``C = -I`` the top eigenvalue is triple, and every rotation by pi is
    optimal:

    >>> deg = maximize_alignment(-np.eye(3))
    >>> deg.eigenvalues, bool(deg.unique)
    (array([-3.,  1.,  1.,  1.]), False)
    """
    if method not in ("eig", "closed_form", "sdp"):
        raise InputError(f"unknown method {method!r}; use 'eig', 'closed_form' or 'sdp'")
    if (
        isinstance(unique_tol, bool)
        or not isinstance(unique_tol, int | float | np.floating)
        or not 0 <= unique_tol < np.inf
    ):
        raise InputError(f"unique_tol must be a finite number >= 0, got {unique_tol!r}")
    if np.iscomplexobj(C):
        raise InputError("maximize_alignment expects a real cost matrix C, got complex values")
    try:
        C = np.asarray(C, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"maximize_alignment expects numbers in C ({exc})") from None
    if C.shape[-2:] != (3, 3):
        raise InputError(f"maximize_alignment expects C of shape (..., 3, 3), got {C.shape}")
    if not np.all(np.isfinite(C)):
        raise InputError("maximize_alignment: C has non-finite entries")
    # A^dagger(C) adds up to four entries of C: beyond ~4e307 it overflows to inf
    if C.size and float(np.abs(C).max()) > 1e307:
        raise InputError(
            f"maximize_alignment: |C| = {float(np.abs(C).max()):.3g} is too large "
            "(A^dagger(C) would overflow; rescale C, the maximiser does not change)"
        )
    lead = C.shape[:-2]
    w, Zeig, Reig = _from_eig(C, closed_form=method == "closed_form")
    gap = w[..., -1] - w[..., -2]
    scale = np.maximum(1.0, np.max(np.abs(w), axis=-1))
    unique = gap > unique_tol * scale
    if method in ("eig", "closed_form"):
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


__all__ = [
    "RANK_TOL",
    "UNIQUE_TOL",
    "AlignmentResult",
    "alignment_cost",
    "eigh_4x4_top",
    "maximize_alignment",
]
