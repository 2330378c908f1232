"""Compiled homogeneous-embedding interior-point iteration of one stage-wise conic QP.

The algorithm is Clarabel's (Goulart and Chen 2024): the homogeneous self-dual embedding of

    min 1/2 w^T P w + q^T w   s.t.   A w + s = b,   s in {0}^(eq) x R_+^(nn) x (S^m_+)^(psd)

with variables ``(w, z, s, tau, kappa)``, Mehrotra predictor-corrector steps, Nesterov-Todd
scaling, each Newton system solved twice per direction by :func:`_riccati.kkt_solve` (once for
the constant right-hand side ``(-q, b)``, which gives the ``tau`` direction in closed form), and
Clarabel's termination tests (relative primal and dual residuals, absolute or relative gap, the
``kappa / tau`` infeasibility tests, the reduced-accuracy tests after a failure). Inactive rows
(infinite bounds) are masked: their ``s`` and ``z`` stay zero and they count in no sum.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from trajopt.solvers._cones import (
    FASTMATH,
    cholesky,
    circ,
    congruence,
    lam_inv_circ,
    nonneg,
    nt_scaling,
    psd_step,
    sym_eig_min,
)
from trajopt.solvers._riccati import (
    apply_A,
    apply_At,
    apply_P,
    assemble,
    factor,
    kkt_solve,
    reduced_solve,
    workspace,
)

UNSOLVED = 0
SOLVED = 1
ALMOST_SOLVED = 2
PRIMAL_INFEASIBLE = 3
DUAL_INFEASIBLE = 4
ALMOST_PRIMAL_INFEASIBLE = 5
ALMOST_DUAL_INFEASIBLE = 6
MAX_ITERATIONS = 7
NUMERICAL_ERROR = 8
INSUFFICIENT_PROGRESS = 9
NONCONVEX = 10

#: per-problem info row: status, iterations, objective, res_primal, res_dual, gap_abs, gap_rel,
#: ktratio, mu, the first stage whose cost Hessian is not positive semidefinite (or -1), the
#: number of reduced KKT solves (Riccati sweeps, refinement steps included)
NINFO = 11


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _scale_cones(dims, prob, scal, s, z, work):
    """Nesterov-Todd scalings at ``(s, z)`` (z-space vectors without the equality part offset
    applied: ``s``, ``z`` start at the first nonnegative row)."""
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    act = prob[8]
    hnn, hinv, Rp, Rinvp, lamp, Mk, Kp = scal
    W1, W2, W3, W4, W5 = work
    nn = 2 * (H + 1) * nc
    for i in range(nn):
        if act[i]:
            if not (s[i] > 0.0 and z[i] > 0.0):
                return False
            hnn[i] = s[i] / z[i]
            hinv[i] = z[i] / s[i]
    for ci in range(H * npsd):
        o = nn + ci * nd
        ok = nt_scaling(
            s[o : o + nd], z[o : o + nd], Rp[ci], Rinvp[ci], lamp[ci], Kp[ci], m, W1, W2, W3, W4,
            W5,
        )  # fmt: skip
        if not ok:
            return False
    return True


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _identity_scaling(dims, prob, scal):
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    act = prob[8]
    hnn, hinv, Rp, Rinvp, lamp, Mk, Kp = scal
    for i in range(2 * (H + 1) * nc):
        hnn[i] = 1.0 if act[i] else 0.0
        hinv[i] = hnn[i]
    for ci in range(H * npsd):
        for i in range(m):
            lamp[ci, i] = 1.0
            for j in range(m):
                Rp[ci, i, j] = 1.0 if i == j else 0.0
                Rinvp[ci, i, j] = Rp[ci, i, j]
        for i in range(nd):
            for j in range(nd):
                Kp[ci, i, j] = 1.0 if i == j else 0.0


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _margins(dims, prob, v, work):
    """Smallest and summed positive 'eigenvalues' of the cone part ``v`` (nonnegative rows,
    then PSD blocks)."""
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    act = prob[8]
    W1, W2 = work[0], work[1]
    nn = 2 * (H + 1) * nc
    amin = np.inf
    pos = 0.0
    for i in range(nn):
        if act[i]:
            amin = min(amin, v[i])
            pos += max(v[i], 0.0)
    for ci in range(H * npsd):
        o = nn + ci * nd
        t = 0
        for j in range(m):
            for i in range(j + 1):
                W1[i, j] = v[o + t] if i == j else v[o + t] / np.sqrt(2.0)
                W1[j, i] = W1[i, j]
                t += 1
        lmin, lpos = sym_eig_min(W1, W2, m)
        amin = min(amin, lmin)
        pos += lpos
    return amin, pos


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _unit_shift(dims, prob, v, alpha):
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    act = prob[8]
    nn = 2 * (H + 1) * nc
    for i in range(nn):
        if act[i]:
            v[i] += alpha
    for ci in range(H * npsd):
        o = nn + ci * nd
        for j in range(m):
            v[o + j * (j + 1) // 2 + j] += alpha


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _shift_to_interior(dims, prob, v, degree, work):
    amin, pos = _margins(dims, prob, v, work)
    if degree == 0:
        return
    target = max(1.0, 0.1 * pos / degree)
    if amin <= 0.0:
        _unit_shift(dims, prob, v, -amin)
        _unit_shift(dims, prob, v, target)
    elif amin < target:
        _unit_shift(dims, prob, v, target - amin)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _step_length(dims, prob, scal, s, z, ds, dz, amax, work, d):
    """Largest step ``<= amax`` keeping the cone parts of ``s`` and ``z`` in their cones."""
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    act = prob[8]
    hnn, hinv, Rp, Rinvp, lamp, Mk, Kp = scal
    W1, W2, W3, W4, W5 = work
    nn = 2 * (H + 1) * nc
    a = amax
    for i in range(nn):
        if act[i]:
            if dz[i] < 0.0:
                a = min(a, -z[i] / dz[i])
            if ds[i] < 0.0:
                a = min(a, -s[i] / ds[i])
    for ci in range(H * npsd):
        o = nn + ci * nd
        a = psd_step(Rp[ci], dz[o : o + nd], False, lamp[ci], a, m, W1, W2, W3, d)
        a = psd_step(Rinvp[ci], ds[o : o + nd], True, lamp[ci], a, m, W1, W2, W3, d)
    return a


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _corrector(dims, prob, scal, s, z, ds, dz, mc, sm, dsc, shift, tmp, tmp2, work):
    """Corrector's cone part of the right-hand side, ``dsc = W^T (lam \\ (lam o lam + shift))``
    with ``shift = mc (W^-T ds_a) o (W dz_a) - sigma mu e`` (vectors from the first cone row;
    ``sm = sigma mu``)."""
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    act = prob[8]
    nn = 2 * (H + 1) * nc
    for i in range(nn):
        if act[i]:
            dsv = s[i] * z[i] + mc * ds[i] * dz[i] - sm
            dsc[i] = dsv / z[i]
        else:
            dsc[i] = 0.0
    for ci in range(H * npsd):
        o = nn + ci * nd
        R, Ri, lam = scal[2][ci], scal[3][ci], scal[4][ci]
        congruence(R, dz[o : o + nd], tmp, False, m, work[0], work[1])
        congruence(Ri, ds[o : o + nd], tmp2, True, m, work[0], work[1])
        circ(tmp2, tmp, shift[o : o + nd], m, work[0], work[1], work[2])
        for t in range(nd):
            shift[o + t] *= mc
        for j2 in range(m):
            shift[o + j2 * (j2 + 1) // 2 + j2] += lam[j2] * lam[j2] - sm
        lam_inv_circ(lam, shift[o : o + nd], tmp, m, work[0])
        congruence(R, tmp, dsc[o : o + nd], True, m, work[0], work[1])


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _dot(a, b):
    acc = 0.0
    for i in range(len(a)):
        acc += a[i] * b[i]
    return acc


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _ninf(a):
    acc = 0.0
    for i in range(len(a)):
        acc = max(acc, abs(a[i]))
    return acc


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _set(dst, a, x):
    """``dst = a x``."""
    for i in range(len(dst)):
        dst[i] = a * x[i]


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _lin(dst, a, x, b, y):
    """``dst = a x + b y``."""
    for i in range(len(dst)):
        dst[i] = a * x[i] + b * y[i]


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _fill(dst, v):
    for i in range(len(dst)):
        dst[i] = v


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _nonconvex_stage(dims, Pst):
    """First stage whose cost Hessian is not positive semidefinite (-1 if none): a Cholesky of
    the block scaled to unit size and shifted by ``1e-10 I``."""
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    nz = nu + nx
    M = np.empty((nz, nz))
    L = np.empty((nz, nz))
    for k in range(H + 1):
        sc = 1.0
        for i in range(nz):
            for j in range(nz):
                sc = max(sc, 1.0 + abs(Pst[k, i, j]))
        for i in range(nz):
            for j in range(nz):
                M[i, j] = Pst[k, i, j] / sc
            M[i, i] += 1e-10
        if not cholesky(M, L, nz):
            return k
    return -1


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def solve_one(dims, prob, settings, xout, zout, sout, info):
    """Interior-point solve of one problem; the solution (``x = w / tau`` etc., or the
    certificate scaled by ``1 / kappa``) goes to ``xout``, ``zout``, ``sout``, the status and
    measures to ``info``."""
    H, nx, nu, nc, npsd, m, nd = nonneg(dims)
    Pst, qst = prob[0], prob[1]
    info[9] = -1.0
    if settings[23] != 0.0:
        bad = _nonconvex_stage(dims, Pst)
        if bad >= 0:
            info[0] = NONCONVEX
            info[9] = bad
            return
    bvec = prob[7]
    nz = nu + nx
    n = (H + 1) * nz
    mt = (H + 1) * nx + 2 * (H + 1) * nc + H * npsd * nd
    oc = (H + 1) * nx  # first cone row
    nnc = H * npsd
    scal = (
        np.zeros(2 * (H + 1) * nc), np.zeros(2 * (H + 1) * nc), np.zeros((nnc, m, m)),
        np.zeros((nnc, m, m)), np.zeros((nnc, m)), np.zeros((nnc, nd, nx)),
        np.zeros((nnc, nd, nd)),
    )  # fmt: skip
    fac = (np.zeros((H + 1, nz, nz)), np.zeros((H, nu, nu)), np.zeros((H, nu, nx)),
           np.zeros((H + 1, nx, nx)))  # fmt: skip
    work = (np.zeros((m, m)), np.zeros((m, m)), np.zeros((m, m)), np.zeros((m, m)),
            np.zeros((m, m)))  # fmt: skip
    wk = workspace(dims)
    act = prob[8]
    degree = 0
    for i in range(len(act)):
        if act[i]:
            degree += 1
    degree += nnc * m
    q = qst.reshape(n)
    # settings
    max_iter = int(settings[0])
    max_step = settings[10]
    eps_static = settings[15]
    dyn_eps = settings[17]
    dyn_delta = settings[18]
    min_step = settings[19]
    normb = _ninf(bvec)
    normq = _ninf(q)
    maxdiag = 0.0
    pzero = True
    for k in range(H + 1):
        for i in range(nz):
            maxdiag = max(maxdiag, abs(Pst[k, i, i]))
            for j in range(nz):
                if Pst[k, i, j] != 0.0:
                    pzero = False
    # iterate and steps
    x = np.zeros(n)
    z = np.zeros(mt)
    s = np.zeros(mt)
    dx = np.zeros(n)
    dz = np.zeros(mt)
    ds = np.zeros(mt)
    px = np.zeros(n)
    pz = np.zeros(mt)
    ps = np.zeros(mt)
    ptk = np.zeros(2)
    rhs = np.zeros(n + mt)
    sol1 = np.zeros(n + mt)
    sol2 = np.zeros(n + mt)
    Px = np.zeros(n)
    rx_inf = np.zeros(n)
    rz_inf = np.zeros(mt)
    rx = np.zeros(n)
    rz = np.zeros(mt)
    dsc = np.zeros(mt)  # constant part of ds given dz
    shift = np.zeros(mt)
    tmp = np.zeros(nd)
    tmp2 = np.zeros(nd)
    adx = np.zeros(mt)
    nsolve = 0
    # --- default start (symmetric cones): identity scaling, one or two KKT solves ---
    _identity_scaling(dims, prob, scal)
    assemble(dims, prob, scal, fac, eps_static + settings[16] * max(maxdiag, 1.0))
    nfl = factor(dims, prob, fac, dyn_eps, dyn_delta, wk)
    status = UNSOLVED
    if nfl < 0:
        status = NUMERICAL_ERROR
    else:
        if not pzero:
            _set(rhs[:n], -1.0, q)
            _set(rhs[n:], 1.0, bvec)
            nsv = kkt_solve(dims, prob, scal, fac, rhs, sol1, settings, wk)
            nsolve += nsv
            ok = nsv > 0
            _set(x, 1.0, sol1[:n])
            _set(z, 1.0, sol1[n:])
            _set(s, -1.0, z)
        else:
            _fill(rhs[:n], 0.0)
            _set(rhs[n:], 1.0, bvec)
            nsv = kkt_solve(dims, prob, scal, fac, rhs, sol1, settings, wk)
            nsolve += nsv
            ok = nsv > 0
            _set(x, 1.0, sol1[:n])
            _set(s, -1.0, sol1[n:])
            _set(rhs[:n], -1.0, q)
            _fill(rhs[n:], 0.0)
            if ok:
                nsv = kkt_solve(dims, prob, scal, fac, rhs, sol1, settings, wk)
                nsolve += nsv
                ok = nsv > 0
            _set(z, 1.0, sol1[n:])
        _fill(s[:oc], 0.0)
        for i in range(len(act)):
            if not act[i]:
                s[oc + i] = 0.0
                z[oc + i] = 0.0
        _shift_to_interior(dims, prob, s[oc:], degree, work)
        _shift_to_interior(dims, prob, z[oc:], degree, work)
        if not ok:
            status = NUMERICAL_ERROR
    tau = 1.0
    kap = 1.0
    it = 0
    sigma = 1.0
    alpha = 0.0
    mu = 0.0
    # info values of the current and previous iterate
    cost_p = cost_d = res_p = res_d = gap_a = gap_r = kt = 0.0
    prev = np.zeros(6)
    res_pinf = res_dinf = 0.0
    dot_bz = dot_qx = 0.0
    dtau = dkap = ti = 0.0
    while status == UNSOLVED:
        # residuals
        _fill(Px, 0.0)
        apply_P(dims, prob, x, Px, 1.0)
        _fill(rx_inf, 0.0)
        apply_At(dims, prob, z, rx_inf, -1.0)
        _set(rz_inf, 1.0, s)
        apply_A(dims, prob, x, rz_inf, 1.0)
        dot_qx = _dot(q, x)
        dot_bz = _dot(bvec, z)
        dot_sz = _dot(s[oc:], z[oc:])
        xPx = _dot(x, Px)
        _lin(rx, 1.0, rx_inf, -tau, q)
        _lin(rx, 1.0, rx, -1.0, Px)
        _lin(rz, 1.0, rz_inf, -tau, bvec)
        rtau = dot_qx + dot_bz + kap + xPx / tau
        mu = (dot_sz + tau * kap) / (degree + 1)
        # info update
        ti = 1.0 / tau
        cost_p = dot_qx * ti + 0.5 * xPx * ti * ti
        cost_d = -dot_bz * ti - 0.5 * xPx * ti * ti
        normx = _ninf(x)
        normz = _ninf(z)
        norms = _ninf(s)
        res_pinf = _ninf(rx_inf) / max(1.0, normz)
        res_dinf = max(_ninf(Px) / max(1.0, normx), _ninf(rz_inf) / max(1.0, normx + norms))
        res_p = _ninf(rz) * ti / max(1.0, normb + (normx + norms) * ti)
        res_d = _ninf(rx) * ti / max(1.0, normq + (normx + normz) * ti)
        gap_a = abs(cost_p - cost_d)
        gap_r = gap_a / max(1.0, min(abs(cost_p), abs(cost_d)))
        kt = kap * ti
        # termination
        if (
            kt <= 1.0
            and (gap_a < settings[1] or gap_r < settings[2])
            and res_p < settings[3]
            and (res_d < settings[3])
        ):
            status = SOLVED
        elif kt > 1000.0 / settings[6]:
            if dot_bz < -settings[4] and res_pinf < -settings[5] * dot_bz:
                status = PRIMAL_INFEASIBLE
            elif dot_qx < -settings[4] and res_dinf < -settings[5] * dot_qx:
                status = DUAL_INFEASIBLE
        if status == UNSOLVED and it > 1 and (res_d > prev[3] or res_p > prev[2]):
            if kt < 100.0 * 2.220446049250313e-16 and (
                prev[4] < settings[1] or prev[5] < settings[2]
            ):
                status = INSUFFICIENT_PROGRESS
            if kt < 1.0 and (
                (res_d > 100.0 * settings[3] and res_d > 100.0 * prev[3])
                or (res_p > 100.0 * settings[3] and res_p > 100.0 * prev[2])
            ):
                status = INSUFFICIENT_PROGRESS
        if status == UNSOLVED and it >= max_iter:
            status = MAX_ITERATIONS
        if status == INSUFFICIENT_PROGRESS:  # back to the previous iterate
            _set(x, 1.0, px)
            _set(z, 1.0, pz)
            _set(s, 1.0, ps)
            tau = ptk[0]
            kap = ptk[1]
            cost_p, cost_d, res_p, res_d, gap_a, gap_r = (
                prev[0], prev[1], prev[2], prev[3], prev[4], prev[5],
            )  # fmt: skip
        if status != UNSOLVED:
            break
        # scaling and factorisation
        if not _scale_cones(dims, prob, scal, s[oc:], z[oc:], work):
            status = NUMERICAL_ERROR
            break
        it += 1
        md = maxdiag
        for i in range(len(act)):
            md = max(md, scal[0][i])
        assemble(dims, prob, scal, fac, eps_static + settings[16] * md)
        nfl = factor(dims, prob, fac, dyn_eps, dyn_delta, wk)
        ok = nfl >= 0
        if ok:
            _set(rhs[:n], -1.0, q)
            _set(rhs[n:], 1.0, bvec)
            nsv = kkt_solve(dims, prob, scal, fac, rhs, sol2, settings, wk)
            nsolve += nsv
            ok = nsv > 0
        # affine step: rhs (rx, rz, ds = lam o lam, rtau, tau kappa); dsc = s
        stepk = 0.0
        for phase in range(2):
            if not ok:
                break
            if phase == 0:
                rhs_tau = rtau
                rhs_kap = tau * kap
                _set(dsc, 1.0, s)
                _fill(dsc[:oc], 0.0)
                _set(rhs[:n], 1.0, rx)
                _lin(rhs[n:], 1.0, dsc, -1.0, rz)
            else:
                sigma = (1.0 - alpha) ** 3
                mc = 1.0 if it > 1 else alpha
                sm = sigma * mu
                rhs_tau = (1.0 - sigma) * rtau
                rhs_kap = -sm + mc * dtau * dkap + tau * kap
                _corrector(dims, prob, scal, s[oc:], z[oc:], ds[oc:], dz[oc:], mc, sm, dsc[oc:],
                           shift[oc:], tmp, tmp2, work)  # fmt: skip
                _set(rhs[:n], 1.0 - sigma, rx)
                _lin(rhs[n:], 1.0, dsc, sigma - 1.0, rz)
            if phase == 0:  # the predictor only sets sigma and the correction: no refinement
                reduced_solve(dims, prob, scal, fac, rhs, sol1, wk)
                nsolve += 1
                for i in range(n + mt):
                    if not np.isfinite(sol1[i]):
                        ok = False
            else:
                nsv = kkt_solve(dims, prob, scal, fac, rhs, sol1, settings, wk)
                nsolve += nsv
                ok = nsv > 0
            if not ok:
                break
            # tau direction, Clarabel's closed form with xi = x / tau and P xi = Px / tau:
            # num = rhs_tau - rhs_kap / tau + q'x1 + b'z1 + 2 xi'P x1,
            # den = kap / tau - q'x2 - b'z2 + (xi - x2)'P(xi - x2) - x2'P x2
            #     = kap / tau - q'x2 - b'z2 + xi'P xi - 2 xi'P x2
            x1 = sol1[:n]
            x2 = sol2[:n]
            num = rhs_tau - rhs_kap / tau + _dot(q, x1) + _dot(bvec, sol1[n:])
            num += 2.0 * ti * _dot(Px, x1)
            den = kap / tau - _dot(q, x2) - _dot(bvec, sol2[n:])
            den += xPx * ti * ti - 2.0 * ti * _dot(Px, x2)
            dtau = num / den
            if not np.isfinite(dtau):
                ok = False
                break
            _lin(dx, 1.0, sol1[:n], dtau, sol2[:n])
            _lin(dz, 1.0, sol1[n:], dtau, sol2[n:])
            # ds from the linearised primal rows A dx + ds - b dtau = -r_z (r_z = dsc - rhs_z):
            # the same as -dsc - H_s dz in exact arithmetic, but exact whatever H_s's condition
            _fill(adx, 0.0)
            apply_A(dims, prob, dx, adx, 1.0)
            _fill(ds[:oc], 0.0)
            for j in range(oc, mt):
                ds[j] = rhs[n + j] - dsc[j] - adx[j] + bvec[j] * dtau
            dkap = -(rhs_kap + kap * dtau) / tau
            # step length
            amax = 1.0
            if dtau < 0.0:
                amax = min(amax, -tau / dtau)
            if dkap < 0.0:
                amax = min(amax, -kap / dkap)
            alpha = _step_length(
                dims, prob, scal, s[oc:], z[oc:], ds[oc:], dz[oc:], amax, work, tmp
            )
            if phase == 1:
                alpha *= max_step
                stepk = alpha
        if not ok:
            status = NUMERICAL_ERROR
            alpha = 0.0
            break
        if stepk <= max(0.0, min_step):
            status = INSUFFICIENT_PROGRESS
            break
        prev[0], prev[1], prev[2], prev[3], prev[4], prev[5] = (
            cost_p,
            cost_d,
            res_p,
            res_d,
            gap_a,
            gap_r,
        )
        _set(px, 1.0, x)
        _set(pz, 1.0, z)
        _set(ps, 1.0, s)
        ptk[0] = tau
        ptk[1] = kap
        _lin(x, 1.0, x, stepk, dx)
        _lin(z, 1.0, z, stepk, dz)
        _lin(s, 1.0, s, stepk, ds)
        tau += stepk * dtau
        kap += stepk * dkap
    # reduced-accuracy checks after a failure or the iteration limit
    if status == NUMERICAL_ERROR or status == INSUFFICIENT_PROGRESS or status == MAX_ITERATIONS:
        if (
            kt <= 1.0
            and (gap_a < settings[7] or gap_r < settings[8])
            and res_p < settings[9]
            and (res_d < settings[9])
        ):
            status = ALMOST_SOLVED
        elif kt > 1000.0 / settings[22]:
            if dot_bz < -settings[20] and res_pinf < -settings[21] * dot_bz:
                status = ALMOST_PRIMAL_INFEASIBLE
            elif dot_qx < -settings[20] and res_dinf < -settings[21] * dot_qx:
                status = ALMOST_DUAL_INFEASIBLE
    infeasible = status in (
        PRIMAL_INFEASIBLE, DUAL_INFEASIBLE, ALMOST_PRIMAL_INFEASIBLE, ALMOST_DUAL_INFEASIBLE
    )  # fmt: skip
    sc = 1.0 / kap if infeasible else 1.0 / tau
    _set(xout, sc, x)
    _set(zout, sc, z)
    _set(sout, sc, s)
    info[0] = status
    info[1] = it
    info[2] = np.nan if infeasible else cost_p
    info[3] = res_p
    info[4] = res_d
    info[5] = gap_a
    info[6] = gap_r
    info[7] = kt
    info[8] = mu
    info[10] = nsolve


@njit(cache=True, nogil=True, error_model="numpy")
def solve_range(dims, probs, shared, settings, X, Z, S, INFO, start, stop):
    """``solve_one`` for problems ``start..stop-1`` of the batch (releases the GIL, so that
    Python threads can run disjoint ranges in parallel)."""
    Pst, qst, Ad, Bd, cval, bvec, act, G = probs
    cidx, ccnt = shared
    for b in range(start, stop):
        prob = (Pst[b], qst[b], Ad[b], Bd[b], cidx, ccnt, cval[b], bvec[b], act[b], G[b])
        solve_one(dims, prob, settings, X[b], Z[b], S[b], INFO[b])


__all__ = ["NINFO", "solve_one", "solve_range"]
