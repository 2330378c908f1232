"""Compiled Newton-system solve of the interior-point method: cone elimination and Riccati.

The KKT system of one iteration (Clarabel's, with the dynamics as the zero cone) is

    [ P      A_eq^T  A_c^T ] [w]   [r_x ]
    [ A_eq   0       0     ] [y] = [r_eq]
    [ A_c    0      -H_s   ] [z]   [r_c ]

with ``H_s = W^T W`` block diagonal over the cones (``s / z`` for a nonnegative row, the
``nd x nd`` Nesterov-Todd block for a PSD cone). Every cone row reads one stage, so eliminating
``z = H_s^(-1) (A_c w - r_c)`` adds ``A_c^T H_s^(-1) A_c`` to the stage Hessians and leaves an
equality-constrained stage-wise QP, which the Riccati recursion solves in ``O(H (nx + nu)^3)``:
backward ``P_H = H_xx,H``, ``Re = H_uu + B^T P B``, ``Se = H_ux + B^T P A``,
``P_k = H_xx + A^T P A - Se^T Re^(-1) Se``; forward from ``x_0``; the dynamics duals are
``y_k = -(P_k x_k + p_k)``. The factorisation adds ``eps I`` to every stage Hessian (static
regularisation) and floors tiny Cholesky pivots (dynamic regularisation); iterative refinement on
the unregularised system above removes both from the solution.

Layouts (one problem): the primal vector is ``w[k * nz + j]`` with ``z_k = (u_k, x_k)``, ``nz =
nu + nx`` (``u_H`` is a placeholder held at zero); a dual/slack vector is ``[eq ((H+1) nx) | hi
((H+1) nc) | lo ((H+1) nc) | psd (H npsd nd)]``. The nonnegative rows are ``C x + D u + s = hi``
and ``-(C x + D u) + s = -lo``; a PSD cone on ``x_k`` is ``-G x_k + s = g0``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from trajopt.solvers._cones import FASTMATH, NONNEG, nonneg


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def workspace(dims):
    """Work arrays of :func:`factor`, :func:`reduced_solve` and :func:`kkt_solve`, allocated
    once per problem."""
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    nz = nu + nx
    n = (H + 1) * nz
    mt = (H + 1) * nx + 2 * (H + 1) * nc + H * npsd * nd
    return (
        np.zeros((nx, nx)), np.zeros((nx, nu)), np.zeros((H + 1, nx)), np.zeros((H, nu)),
        np.zeros(nx), np.zeros(nu), np.zeros((H + 1, nz)), np.zeros(nd), np.zeros(nd),
        np.zeros(n + mt), np.zeros(n + mt),
    )  # fmt: skip


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def assemble(dims, prob, scal, fac, eps):
    """Stage Hessians ``H_k = P_k + eps I + A_c,k^T H_s^(-1) A_c,k`` into ``fac[0]``; for a PSD
    cone the term is ``M^T M`` with ``M = W^(-T) G`` (kept in ``scal[5]``), positive
    semidefinite by construction."""
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    Pst, qst, Ad, Bd, cidx, ccnt, cval, bvec, act, G = prob
    hnn, hinv, Rp, Rinvp, lamp, Mk, Kp = scal
    Hk = fac[0]
    nz = nu + nx
    noff = (H + 1) * nc
    for k in range(H + 1):
        for i in range(nz):
            for j in range(nz):
                Hk[k, i, j] = Pst[k, i, j]
            Hk[k, i, i] += eps
        for r in range(nc):
            wgt = hinv[k * nc + r] + hinv[noff + k * nc + r]
            if wgt == 0.0:
                continue
            cnt = ccnt[k, r]
            for a in range(cnt):
                ia = cidx[k, r, a] & NONNEG
                va = wgt * cval[k, r, a]
                for b in range(cnt):
                    Hk[k, ia, cidx[k, r, b] & NONNEG] += va * cval[k, r, b]
        if k >= 1:
            for c in range(npsd):  # M = W^-T G, H_xx += M^T M
                ci = (k - 1) * npsd + c
                M = Mk[ci]
                K = Kp[ci]
                Gc = G[k - 1, c]
                for t in range(nd):
                    for j in range(nx):
                        M[t, j] = 0.0
                    for r in range(nd):
                        kr = K[t, r]
                        for j in range(nx):
                            M[t, j] += kr * Gc[r, j]
                for t in range(nd):  # whole rows (vectorised); the upper triangle is mirrored
                    for i in range(nx):
                        g = M[t, i]
                        for j in range(nx):
                            Hk[k, nu + i, nu + j] += g * M[t, j]
                for i in range(nx):
                    for j in range(i + 1, nx):
                        Hk[k, nu + i, nu + j] = Hk[k, nu + j, nu + i]


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def factor(dims, prob, fac, dyn_eps, dyn_delta, wk):
    """Riccati factorisation of the assembled stage Hessians; returns the number of floored
    pivots, or -1 when a pivot is not finite."""
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    Ad = prob[2]
    Bd = prob[3]
    Hk, Lk, Sek, Pk = fac
    nfloor = 0
    for i in range(nx):
        for j in range(nx):
            Pk[H, i, j] = Hk[H, nu + i, nu + j]
    PA, PB = wk[0], wk[1]
    for k in range(H - 1, -1, -1):
        P = Pk[k + 1]
        A = Ad[k]
        B = Bd[k]
        L = Lk[k]
        Se = Sek[k]
        Pn = Pk[k]
        for i in range(nx):
            for j in range(nx):
                PA[i, j] = 0.0
            for j in range(nu):
                PB[i, j] = 0.0
            for l in range(nx):
                p = P[i, l]
                for j in range(nx):
                    PA[i, j] += p * A[l, j]
                for j in range(nu):
                    PB[i, j] += p * B[l, j]
        # L <- Re = H_uu + B^T P B (lower part used), Se = H_ux + B^T P A, Pn = H_xx + A^T P A
        for i in range(nu):
            for j in range(nu):
                L[i, j] = Hk[k, i, j]
            for j in range(nx):
                Se[i, j] = Hk[k, i, nu + j]
        for i in range(nx):
            for j in range(nx):
                Pn[i, j] = Hk[k, nu + i, nu + j]
        # (whole rows, which vectorise; only the lower triangles are read)
        for l in range(nx):
            for i in range(nu):
                bli = B[l, i]
                if bli == 0.0:  # B is sparse (the inputs act on few states)
                    continue
                for j in range(nu):
                    L[i, j] += bli * PB[l, j]
                for j in range(nx):
                    Se[i, j] += bli * PA[l, j]
            for i in range(nx):
                ali = A[l, i]
                if ali == 0.0:
                    continue
                for j in range(nx):
                    Pn[i, j] += ali * PA[l, j]
        # Cholesky Re = L L^T in place (lower), then Se <- L^-1 Se, Pn -= Se^T Se
        for j in range(nu):
            d = L[j, j]
            for t in range(j):
                d -= L[j, t] * L[j, t]
            if not np.isfinite(d):
                return -1
            if d <= dyn_eps:
                d = dyn_delta
                nfloor += 1
            d = np.sqrt(d)
            L[j, j] = d
            for i in range(j + 1, nu):
                t2 = L[i, j]
                for t in range(j):
                    t2 -= L[i, t] * L[j, t]
                L[i, j] = t2 / d
        for i in range(nu):
            for j in range(i + 1, nu):
                L[i, j] = 0.0
        for i in range(nu):
            for t in range(i):
                lit = L[i, t]
                for j in range(nx):
                    Se[i, j] -= lit * Se[t, j]
            inv = 1.0 / L[i, i]
            for j in range(nx):
                Se[i, j] *= inv
        for l in range(nu):
            for i in range(nx):
                sli = Se[l, i]
                for j in range(nx):
                    Pn[i, j] -= sli * Se[l, j]
        for i in range(nx):  # mirror the lower triangle: P stays exactly symmetric
            for j in range(i + 1, nx):
                Pn[i, j] = Pn[j, i]
    return nfloor


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def riccati_solve(dims, prob, fac, g, c, w, y, wk):
    """Solve ``H w + A_eq^T y = g``, ``A_eq w = c`` with the factorised stage Hessians.

    ``g`` is primal-shaped ``(H+1, nz)``, ``c``, ``y`` are ``(H+1, nx)``."""
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    Ad = prob[2]
    Bd = prob[3]
    Hk, Lk, Sek, Pk = fac
    p, gt, v, ut = wk[2], wk[3], wk[4], wk[5]
    for i in range(nx):
        p[H, i] = -g[H, nu + i]
    for k in range(H - 1, -1, -1):
        A = Ad[k]
        B = Bd[k]
        P = Pk[k + 1]
        for i in range(nx):
            acc = p[k + 1, i]
            for j in range(nx):
                acc += P[i, j] * c[k + 1, j]
            v[i] = acc
        L = Lk[k]
        Se = Sek[k]
        for i in range(nu):  # ge_u = -g_u + B^T v
            gt[k, i] = -g[k, i]
        for i in range(nx):  # p_k = -g_x + A^T v (then - Se^T gt)
            p[k, i] = -g[k, nu + i]
        for l in range(nx):
            vl = v[l]
            for i in range(nu):
                gt[k, i] += B[l, i] * vl
            for i in range(nx):
                p[k, i] += A[l, i] * vl
        for i in range(nu):  # gt <- L^-1 gt
            acc = gt[k, i]
            for t in range(i):
                acc -= L[i, t] * gt[k, t]
            gt[k, i] = acc / L[i, i]
        for t in range(nu):
            gtt = gt[k, t]
            for i in range(nx):
                p[k, i] -= Se[t, i] * gtt
    for i in range(nx):
        w[0, nu + i] = c[0, i]
    for i in range(nu):
        w[H, i] = 0.0
    for k in range(H):
        L = Lk[k]
        Se = Sek[k]
        A = Ad[k]
        B = Bd[k]
        for i in range(nu):  # u' = L^-T (Se x + gt), u = -u' (column-oriented back substitution)
            acc = gt[k, i]
            for j in range(nx):
                acc += Se[i, j] * w[k, nu + j]
            ut[i] = acc
        for i in range(nu - 1, -1, -1):
            ui = ut[i] / L[i, i]
            ut[i] = ui
            for t in range(i):
                ut[t] -= L[i, t] * ui
        for i in range(nu):
            w[k, i] = -ut[i]
        for i in range(nx):
            acc = c[k + 1, i]
            for j in range(nx):
                acc += A[i, j] * w[k, nu + j]
            for j in range(nu):
                acc += B[i, j] * w[k, j]
            w[k + 1, nu + i] = acc
    for k in range(H + 1):
        P = Pk[k]
        for i in range(nx):
            acc = p[k, i]
            for j in range(nx):
                acc += P[i, j] * w[k, nu + j]
            y[k, i] = -acc


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def reduced_solve(dims, prob, scal, fac, rhs, out, wk):
    """One regularised solve of the KKT system (``rhs``, ``out`` flat: ``[w | z]``)."""
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    Pst, qst, Ad, Bd, cidx, ccnt, cval, bvec, act, G = prob
    hnn, hinv, Rp, Rinvp, lamp, Mk, Kp = scal
    nz = nu + nx
    n = (H + 1) * nz
    oh = n + (H + 1) * nx
    ol = oh + (H + 1) * nc
    op = ol + (H + 1) * nc
    g, tz, tz2 = wk[6], wk[7], wk[8]
    for k in range(H + 1):
        for j in range(nz):
            g[k, j] = rhs[k * nz + j]
    for k in range(H + 1):
        for r in range(nc):
            t = (
                hinv[k * nc + r] * rhs[oh + k * nc + r]
                - hinv[(H + 1) * nc + k * nc + r] * rhs[ol + k * nc + r]
            )
            if t == 0.0:
                continue
            for a in range(ccnt[k, r]):
                g[k, cidx[k, r, a] & NONNEG] += t * cval[k, r, a]
    for k in range(1, H + 1):  # g_x -= G^T H_s^-1 r = M^T (W^-T r)
        for c in range(npsd):
            ci = (k - 1) * npsd + c
            o = op + ci * nd
            K = Kp[ci]
            for t in range(nd):
                acc = 0.0
                for r in range(nd):
                    acc += K[t, r] * rhs[o + r]
                tz[t] = acc
            M = Mk[ci]
            for t in range(nd):
                for j in range(nx):
                    g[k, nu + j] -= M[t, j] * tz[t]
    w = out[:n].reshape((H + 1, nz))
    y = out[n:oh].reshape((H + 1, nx))
    c2 = rhs[n:oh].reshape((H + 1, nx))
    riccati_solve(dims, prob, fac, g, c2, w, y, wk)
    for k in range(H + 1):
        for r in range(nc):
            aw = 0.0
            for a in range(ccnt[k, r]):
                aw += cval[k, r, a] * w[k, cidx[k, r, a] & NONNEG]
            ih = k * nc + r
            out[oh + ih] = hinv[ih] * (aw - rhs[oh + ih])
            out[ol + ih] = hinv[(H + 1) * nc + ih] * (-aw - rhs[ol + ih])
    for k in range(1, H + 1):  # z = W^-1 (W^-T (-G x - r)) = K^T (-M x - K r)
        for c in range(npsd):
            ci = (k - 1) * npsd + c
            o = op + ci * nd
            K = Kp[ci]
            M = Mk[ci]
            for t in range(nd):
                acc = 0.0
                for r in range(nd):
                    acc -= K[t, r] * rhs[o + r]
                for j in range(nx):
                    acc -= M[t, j] * w[k, nu + j]
                tz2[t] = acc
            for t in range(nd):
                out[o + t] = 0.0
            for r in range(nd):
                v = tz2[r]
                for t in range(nd):
                    out[o + t] += K[r, t] * v


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def apply_A(dims, prob, w, out, alpha):
    """``out[z-part] += alpha * A w`` over all rows (dynamics, nonnegative, PSD); ``w`` flat."""
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    Pst, qst, Ad, Bd, cidx, ccnt, cval, bvec, act, G = prob
    nz = nu + nx
    W = w.reshape((H + 1, nz))
    oh = (H + 1) * nx
    ol = oh + (H + 1) * nc
    op = ol + (H + 1) * nc
    for i in range(nx):
        out[i] += alpha * W[0, nu + i]
    for k in range(H):
        A = Ad[k]
        B = Bd[k]
        for i in range(nx):
            acc = W[k + 1, nu + i]
            for j in range(nx):
                acc -= A[i, j] * W[k, nu + j]
            for j in range(nu):
                acc -= B[i, j] * W[k, j]
            out[(k + 1) * nx + i] += alpha * acc
    for k in range(H + 1):
        for r in range(nc):
            ih = k * nc + r
            aw = 0.0
            for a in range(ccnt[k, r]):
                aw += cval[k, r, a] * W[k, cidx[k, r, a] & NONNEG]
            if act[ih]:
                out[oh + ih] += alpha * aw
            if act[(H + 1) * nc + ih]:
                out[ol + ih] -= alpha * aw
    for k in range(1, H + 1):
        for c in range(npsd):
            o = op + ((k - 1) * npsd + c) * nd
            Gc = G[k - 1, c]
            for t in range(nd):
                acc = 0.0
                for j in range(nx):
                    acc += Gc[t, j] * W[k, nu + j]
                out[o + t] -= alpha * acc


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def apply_At(dims, prob, z, out, alpha):
    """``out += alpha * A^T z`` (``out`` primal-shaped flat, ``z`` the flat dual vector)."""
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    Pst, qst, Ad, Bd, cidx, ccnt, cval, bvec, act, G = prob
    nz = nu + nx
    O = out.reshape((H + 1, nz))
    oh = (H + 1) * nx
    ol = oh + (H + 1) * nc
    op = ol + (H + 1) * nc
    for k in range(H + 1):
        for i in range(nx):
            O[k, nu + i] += alpha * z[k * nx + i]
    for k in range(H):
        A = Ad[k]
        B = Bd[k]
        for i in range(nx):
            yi = alpha * z[(k + 1) * nx + i]
            if yi == 0.0:
                continue
            for j in range(nx):
                O[k, nu + j] -= A[i, j] * yi
            for j in range(nu):
                O[k, j] -= B[i, j] * yi
    for k in range(H + 1):
        for r in range(nc):
            ih = k * nc + r
            t = alpha * (z[oh + ih] - z[ol + ih])
            if t == 0.0:
                continue
            for a in range(ccnt[k, r]):
                O[k, cidx[k, r, a] & NONNEG] += t * cval[k, r, a]
    for k in range(1, H + 1):
        for c in range(npsd):
            o = op + ((k - 1) * npsd + c) * nd
            Gc = G[k - 1, c]
            for t in range(nd):
                zt = alpha * z[o + t]
                for j in range(nx):
                    O[k, nu + j] -= Gc[t, j] * zt


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def apply_P(dims, prob, w, out, alpha):
    """``out += alpha * P w`` (stage blocks; flat primal vectors)."""
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    Pst = prob[0]
    nz = nu + nx
    for k in range(H + 1):
        for i in range(nz):
            acc = 0.0
            for j in range(nz):
                acc += Pst[k, i, j] * w[k * nz + j]
            out[k * nz + i] += alpha * acc


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def kkt_residual(dims, prob, scal, sol, rhs, e):
    """``e = rhs - K sol`` for the unregularised KKT matrix ``K`` on the stationarity and
    dynamics rows; returns ``max |e|``."""
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    hnn, hinv, Rp, Rinvp, lamp, Mk, Kp = scal
    nz = nu + nx
    n = (H + 1) * nz
    for i in range(len(e)):
        e[i] = rhs[i]
    apply_P(dims, prob, sol[:n], e[:n], -1.0)
    apply_At(dims, prob, sol[n:], e[:n], -1.0)
    ez = e[n:]
    apply_A(dims, prob, sol[:n], ez, -1.0)
    # the cone rows hold exactly: reduced_solve sets z = H_s^(-1) (A w - r_c), and only that
    # inverse is used (for a PSD block near a rank-deficient optimum H_s and the computed
    # inverse agree only to cond(H_s) * eps)
    for i in range((H + 1) * nx, len(ez)):
        ez[i] = 0.0
    nrm = 0.0
    for i in range(len(e)):
        a = abs(e[i])
        if not a <= nrm:  # also catches NaN
            nrm = a if a == a else np.inf
    return nrm


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def kkt_solve(dims, prob, scal, fac, rhs, out, settings, wk):
    """Solve the KKT system with iterative refinement (Clarabel's scheme); returns the number of
    reduced solves done (1 + refinement steps), or 0 when the result is not finite."""
    reltol = settings[11]
    abstol = settings[12]
    maxit = int(settings[13])
    stopratio = settings[14]
    reduced_solve(dims, prob, scal, fac, rhs, out, wk)
    nsolve = 1
    e, d = wk[9], wk[10]
    normb = 0.0
    for i in range(len(rhs)):
        normb = max(normb, abs(rhs[i]))
    norme = kkt_residual(dims, prob, scal, out, rhs, e)
    if not np.isfinite(norme):
        return 0
    for _ in range(maxit):
        if norme <= abstol + reltol * normb:
            break
        reduced_solve(dims, prob, scal, fac, e, d, wk)
        nsolve += 1
        for i in range(len(d)):
            d[i] += out[i]
        last = norme
        norme = kkt_residual(dims, prob, scal, d, rhs, e)
        if not np.isfinite(norme):
            return 0
        ratio = last / norme if norme > 0.0 else np.inf
        if ratio < stopratio:
            if ratio > 1.0:
                for i in range(len(d)):
                    out[i] = d[i]
            break
        for i in range(len(d)):
            out[i] = d[i]
    for i in range(len(out)):
        if not np.isfinite(out[i]):
            return 0
    return nsolve
