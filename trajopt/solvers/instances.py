"""Random feasible instances of :class:`~trajopt.solvers.ocp_ipm.OCPProblem` for tests and the
benchmark.

Feasible by construction: a trajectory ``(xbar, ubar)`` is simulated first; every bound is put a
positive margin away from the trajectory's row values (some bounds are infinite), and every LMI
is ``F0 + F x`` with ``F0 = svec(M) - F xbar_k`` for a positive definite ``M``, so the trajectory
is strictly inside every cone. Stage cost Hessians are ``W W^T`` plus a multiple of the identity
on the inputs: positive semidefinite, the state part possibly singular.
"""

from __future__ import annotations

import numpy as np

from trajopt.solvers.ocp_ipm import OCPProblem, svec

Array = np.ndarray


def random_ocp(
    batch: int = 1,
    horizon: int = 10,
    nx: int = 12,
    nu: int = 16,
    nc: int = 40,
    ncone: int = 1,
    m: int = 4,
    seed: int = 0,
    inf_fraction: float = 0.2,
    box_fraction: float = 0.5,
) -> tuple[OCPProblem, Array, Array]:
    """A random feasible batch and its interior trajectory ``(xbar (B, H+1, nx), ubar (B, H,
    nu))``.

    A fraction ``box_fraction`` of the rows bound one variable (input or state); the others have
    three nonzero coefficients. About ``inf_fraction`` of the bounds are infinite.

    Examples
    --------
    >>> p, xbar, ubar = random_ocp(batch=2, horizon=3, nx=2, nu=2, nc=3, seed=1)
    >>> p.dims["batch"], p.dims["horizon"], p.dims["m"]
    (2, 3, 4)
    """
    rng = np.random.default_rng(seed)
    B, H = batch, horizon
    A = np.eye(nx) + 0.15 * rng.standard_normal((B, H, nx, nx))
    Bm = 0.4 * rng.standard_normal((B, H, nx, nu))
    b = 0.1 * rng.standard_normal((B, H, nx))
    xbar = np.zeros((B, H + 1, nx))
    xbar[:, 0] = rng.standard_normal((B, nx))
    ubar = 0.5 * rng.standard_normal((B, H, nu))
    for k in range(H):
        xbar[:, k + 1] = (
            np.einsum("bij,bj->bi", A[:, k], xbar[:, k])
            + np.einsum("bij,bj->bi", Bm[:, k], ubar[:, k])
            + b[:, k]
        )
        # keep the trajectory bounded whatever A's spectrum
        xbar[:, k + 1] /= np.maximum(1.0, np.abs(xbar[:, k + 1]).max(axis=1, keepdims=True) / 3.0)
        b[:, k] = xbar[:, k + 1] - (
            np.einsum("bij,bj->bi", A[:, k], xbar[:, k])
            + np.einsum("bij,bj->bi", Bm[:, k], ubar[:, k])
        )
    nz = nu + nx
    W = rng.standard_normal((B, H + 1, nz, nz // 2)) / np.sqrt(nz)
    Pst = W @ np.swapaxes(W, -1, -2)
    Pst[:, :, :nu, :nu] += 0.1 * np.eye(nu)
    R = Pst[:, :H, :nu, :nu]
    S = Pst[:, :H, :nu, nu:]
    Q = Pst[:, :, nu:, nu:]
    q = rng.standard_normal((B, H + 1, nx))
    r = rng.standard_normal((B, H, nu))
    C = np.zeros((B, H + 1, nc, nx))
    D = np.zeros((B, H, nc, nu))
    for k in range(H + 1):
        for row in range(nc):
            width = nu if k < H else 0
            if rng.random() < box_fraction:
                cols = rng.integers(0, width + nx, size=1)
            else:
                cols = rng.choice(width + nx, size=min(3, width + nx), replace=False)
            vals = rng.standard_normal((B, len(cols)))
            for c, v in zip(cols, vals.T, strict=True):
                if c < width:
                    D[:, k, row, c] = v
                else:
                    C[:, k, row, c - width] = v
    val = np.einsum("bkij,bkj->bki", C, xbar)
    val[:, :H] += np.einsum("bkij,bkj->bki", D, ubar)
    lo = val - rng.uniform(0.1, 1.0, val.shape)
    hi = val + rng.uniform(0.1, 1.0, val.shape)
    lo[rng.random(val.shape) < inf_fraction] = -np.inf
    hi[rng.random(val.shape) < inf_fraction] = np.inf
    nd = m * (m + 1) // 2
    F = rng.standard_normal((B, H, ncone, nd, nx)) / np.sqrt(nx)
    V = rng.standard_normal((B, H, ncone, m, m))
    M = V @ np.swapaxes(V, -1, -2) / m + 0.1 * np.eye(m)
    F0 = svec(M) - np.einsum("bkcij,bkj->bkci", F, xbar[:, 1:])
    p = OCPProblem(
        x0=xbar[:, 0], A=A, B=Bm, b=b, Q=Q, q=q, R=R, r=r, S=S, C=C, D=D, lo=lo, hi=hi,
        F0=F0, F=F,
    )  # fmt: skip
    return p, xbar, ubar


__all__ = ["random_ocp"]
