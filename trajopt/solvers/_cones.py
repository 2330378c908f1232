"""Compiled small dense linear algebra and the positive semidefinite cone's operations.

Everything here works on one cone of ``m x m`` symmetric matrices (``m <= 6``) stored in the svec
convention of Clarabel's ``PSDTriangleConeT``: the upper triangle column by column, off-diagonal
entries scaled by ``sqrt(2)`` (so ``<svec(X), svec(Y)> = tr(XY)``). The Nesterov-Todd scaling
follows Clarabel's: with ``S = L1 L1^T``, ``Z = L2 L2^T`` and the singular value
decomposition ``L2^T L1 = U diag(lam) V^T``, ``R = L1 V diag(lam)^(-1/2)``, ``W x = svec(R^T X
R)`` and ``W z = W^(-T) s = lam`` (a diagonal matrix). Eigenvalues and the singular value
decomposition are cyclic Jacobi iterations, accurate to working precision on these sizes and
free of LAPACK call overhead.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: fast-math flags without ``nnan``/``ninf``, so that the solver's finiteness tests stay valid
FASTMATH = {"nsz", "arcp", "contract", "reassoc"}
SQRT2 = np.sqrt(2.0)
#: mask of sizes known to be small and non-negative: ``n & NONNEG`` is ``n``, and tells LLVM
#: that indices built from it are non-negative, so that it drops numba's negative-index
#: wraparound test from inner loops and vectorises them
NONNEG = 0xFFFF


@njit(cache=True, inline="always")
def nonneg(dims):
    """The solver's dimension tuple, each entry masked with :data:`NONNEG`."""
    H, nx, nu, nc, npsd, m, nd = dims
    return (H & NONNEG, nx & NONNEG, nu & NONNEG, nc & NONNEG, npsd & NONNEG, m & NONNEG,
            nd & NONNEG)  # fmt: skip


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", inline="always")
def svec_to_mat(v, M, m):
    """``M = mat(v)`` (full symmetric ``m x m``)."""
    m = m & NONNEG
    t = 0
    for j in range(m):
        for i in range(j + 1):
            if i == j:
                M[i, i] = v[t]
            else:
                M[i, j] = v[t] / SQRT2
                M[j, i] = M[i, j]
            t += 1


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", inline="always")
def mat_to_svec(M, v, m):
    """``v = svec(M)`` of the symmetric part of ``M``."""
    m = m & NONNEG
    t = 0
    for j in range(m):
        for i in range(j + 1):
            if i == j:
                v[t] = M[i, i]
            else:
                v[t] = (M[i, j] + M[j, i]) * (0.5 * SQRT2)
            t += 1


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", inline="always")
def cholesky(A, L, m):
    """Lower Cholesky factor ``L`` of ``A`` (``m x m``); False when ``A`` is not positive
    definite."""
    m = m & NONNEG
    for j in range(m):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        d = np.sqrt(d)
        L[j, j] = d
        for i in range(j + 1, m):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
        for i in range(j):
            L[i, j] = 0.0
    return True


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def sym_eig_min(A, W, m):
    """Smallest eigenvalue of the symmetric ``A`` (``m x m``) and the sum of its positive
    eigenvalues, by cyclic Jacobi rotations on the copy ``W``."""
    m = m & NONNEG
    for i in range(m):
        for j in range(m):
            W[i, j] = A[i, j]
    for _sweep in range(60):
        off = 0.0
        tot = 0.0
        for i in range(m):
            tot += W[i, i] * W[i, i]
            for j in range(i + 1, m):
                off += W[i, j] * W[i, j]
        if off <= 1e-32 * (tot + off) or off == 0.0:
            break
        for p in range(m - 1):
            for q in range(p + 1, m):
                apq = W[p, q]
                if apq == 0.0:
                    continue
                theta = (W[q, q] - W[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for k in range(m):
                    wkp = W[k, p]
                    wkq = W[k, q]
                    W[k, p] = c * wkp - s * wkq
                    W[k, q] = s * wkp + c * wkq
                for k in range(m):
                    wpk = W[p, k]
                    wqk = W[q, k]
                    W[p, k] = c * wpk - s * wqk
                    W[q, k] = s * wpk + c * wqk
    lmin = W[0, 0]
    pos = 0.0
    for i in range(m):
        lmin = min(lmin, W[i, i])
        if W[i, i] > 0.0:
            pos += W[i, i]
    return lmin, pos


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def jacobi_svd(M, U, sig, V, m):
    """``M = U diag(sig) V^T`` by one-sided (Hestenes) Jacobi rotations; ``M`` is overwritten.

    ``M`` must be nonsingular (here ``L2^T L1`` of two positive definite matrices)."""
    m = m & NONNEG
    for i in range(m):
        for j in range(m):
            V[i, j] = 1.0 if i == j else 0.0
    for _sweep in range(60):
        rotated = False
        for p in range(m - 1):
            for q in range(p + 1, m):
                a = 0.0
                b = 0.0
                g = 0.0
                for k in range(m):
                    a += M[k, p] * M[k, p]
                    b += M[k, q] * M[k, q]
                    g += M[k, p] * M[k, q]
                if abs(g) <= 1e-15 * np.sqrt(a * b) or g == 0.0:
                    continue
                rotated = True
                zeta = (b - a) / (2.0 * g)
                t = 1.0 / (abs(zeta) + np.sqrt(1.0 + zeta * zeta))
                if zeta < 0.0:
                    t = -t
                c = 1.0 / np.sqrt(1.0 + t * t)
                s = c * t
                for k in range(m):
                    mp = M[k, p]
                    mq = M[k, q]
                    M[k, p] = c * mp - s * mq
                    M[k, q] = s * mp + c * mq
                    vp = V[k, p]
                    vq = V[k, q]
                    V[k, p] = c * vp - s * vq
                    V[k, q] = s * vp + c * vq
        if not rotated:
            break
    for j in range(m):
        nrm = 0.0
        for k in range(m):
            nrm += M[k, j] * M[k, j]
        nrm = np.sqrt(nrm)
        sig[j] = nrm
        for k in range(m):
            U[k, j] = M[k, j] / nrm if nrm > 0.0 else 0.0


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def congruence_matrix(A, K, m):
    """``K`` (``nd x nd``) with ``K svec(X) = svec(A X A^T)``: for ``A = R^(-1)`` the matrix of
    ``W^(-T)`` (and ``K^T`` is ``W^(-1)``)."""
    m = m & NONNEG
    col = 0
    for q in range(m):
        for p in range(q + 1):
            row = 0
            for j in range(m):
                for i in range(j + 1):
                    wij = 1.0 if i == j else SQRT2
                    if p == q:
                        K[row, col] = wij * A[i, p] * A[j, p]
                    else:
                        K[row, col] = wij * (A[i, p] * A[j, q] + A[i, q] * A[j, p]) / SQRT2
                    row += 1
            col += 1


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", inline="always")
def congruence(Rm, x, y, transpose, m, X, T):
    """``y = svec(Rm^T X Rm)`` (``transpose`` False) or ``svec(Rm X Rm^T)`` with ``X = mat(x)``.

    With ``Rm = R`` these are ``W x`` and ``W^T x``; with ``Rm = R^(-1)``, ``W^(-1) x`` and
    ``W^(-T) x``. ``X`` and ``T`` are ``m x m`` work matrices."""
    m = m & NONNEG
    svec_to_mat(x, X, m)
    if transpose:  # T = X Rm^T, Y = Rm T
        for i in range(m):
            for j in range(m):
                acc = 0.0
                for k in range(m):
                    acc += X[i, k] * Rm[j, k]
                T[i, j] = acc
        for i in range(m):
            for j in range(m):
                acc = 0.0
                for k in range(m):
                    acc += Rm[i, k] * T[k, j]
                X[i, j] = acc
    else:  # T = X Rm, Y = Rm^T T
        for i in range(m):
            for j in range(m):
                acc = 0.0
                for k in range(m):
                    acc += X[i, k] * Rm[k, j]
                T[i, j] = acc
        for i in range(m):
            for j in range(m):
                acc = 0.0
                for k in range(m):
                    acc += Rm[k, i] * T[k, j]
                X[i, j] = acc
    mat_to_svec(X, y, m)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def nt_scaling(s, z, R, Rinv, lam, K, m, W1, W2, W3, W4, W5):
    """Nesterov-Todd scaling of one cone at ``(s, z)``; False when either is not positive
    definite. Fills ``R``, ``R^(-1)``, ``lam`` and ``K``, the matrix of ``W^(-T)``
    (:func:`congruence_matrix`). ``W^T W`` is never formed: near a
    rank-deficient optimum its condition number is ``1 / mu^2``, and only the congruences with
    ``R^(-1)`` keep the scaled quantities accurate."""
    m = m & NONNEG
    svec_to_mat(s, W1, m)
    if not cholesky(W1, W2, m):  # W2 = L1
        return False
    svec_to_mat(z, W1, m)
    if not cholesky(W1, W3, m):  # W3 = L2
        return False
    for i in range(m):  # W1 = L2^T L1
        for j in range(m):
            acc = 0.0
            for k in range(m):
                acc += W3[k, i] * W2[k, j]
            W1[i, j] = acc
    jacobi_svd(W1, W4, lam, W5, m)  # U = W4, V = W5
    for i in range(m):
        if not lam[i] > 0.0:
            return False
    for i in range(m):
        for j in range(m):
            acc = 0.0  # R = L1 V diag(lam^-1/2)
            for k in range(m):
                acc += W2[i, k] * W5[k, j]
            R[i, j] = acc / np.sqrt(lam[j])
            acc = 0.0  # Rinv = diag(lam^-1/2) U^T L2^T
            for k in range(m):
                acc += W4[k, i] * W3[j, k]
            Rinv[i, j] = acc / np.sqrt(lam[i])
    congruence_matrix(Rinv, K, m)
    return True


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", inline="always")
def circ(y, z, out, m, Y, Zm, X):
    """Jordan product ``out = svec((Y Z + Z Y) / 2)``."""
    m = m & NONNEG
    svec_to_mat(y, Y, m)
    svec_to_mat(z, Zm, m)
    for i in range(m):
        for j in range(m):
            acc = 0.0
            for k in range(m):
                acc += Y[i, k] * Zm[k, j] + Zm[i, k] * Y[k, j]
            X[i, j] = 0.5 * acc
    mat_to_svec(X, out, m)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", inline="always")
def lam_inv_circ(lam, d, out, m, X):
    """``out = lam \\ d``: the solution of ``(lam X + X lam) / 2 = mat(d)`` for diagonal
    ``lam``."""
    m = m & NONNEG
    svec_to_mat(d, X, m)
    for i in range(m):
        for j in range(m):
            X[i, j] = 2.0 * X[i, j] / (lam[i] + lam[j])
    mat_to_svec(X, out, m)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def psd_step(Rm, dx, transpose, lam, amax, m, X, T, Wk, d):
    """Largest ``a <= amax`` keeping ``lam + a Wd`` semidefinite, ``Wd = svec(Rm^T D Rm)`` (or the
    transposed congruence): the step to the boundary of one cone (``d`` is work)."""
    m = m & NONNEG
    congruence(Rm, dx, d, transpose, m, X, T)
    svec_to_mat(d, X, m)
    for i in range(m):
        for j in range(m):
            X[i, j] = X[i, j] / np.sqrt(lam[i] * lam[j])
    for i in range(m):  # the full step when I + amax X is positive definite (no eigenvalues)
        for j in range(m):
            T[i, j] = amax * X[i, j]
        T[i, i] += 1.0
    if cholesky(T, Wk, m):
        return amax
    g, _ = sym_eig_min(X, Wk, m)
    if g < 0.0:
        return min(-1.0 / g, amax)
    return amax
