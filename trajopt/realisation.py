"""Realising desired bearings: a configuration that produces them (Section II-C, eq. (2)).

A scenario may give its target only as body-frame bearings ``b*_ij``. They are *realisable* when
some configuration ``(p, R)`` has ``R_i^T (p_i - p_j) / |p_i - p_j| = b*_ij`` on every edge; hand
made or perturbed bearings often are not (the angles of a measured triangle must add up to pi),
and then no controller can bring the bearing error to zero. :func:`realise_bearings` searches for
a realisation by alternating the two convex subproblems the bearings pose:

* rotations held, the positions: the world directions ``g*_ij = R_i b*_ij`` are fixed, and
  ``p`` minimises ``sum_ij |P(g*_ij) (p_i - p_j)|^2`` (the bearing Laplacian ``L = sum (a a^T)
  kron P(g*)``, ``a = e_i - e_j``; Zhao and Zelazo, "Localizability and distributed protocols
  for bearing-based network localization", IEEE TAC 2016) subject to ``p`` orthogonal to the
  translations and ``sum_ij g*_ij . (p_i - p_j) = m`` (fixes the scale and the sign, so the
  edges point the measured way on average): ``p = m L^+ c / (c^T L^+ c)``,
  ``c = sum_ij a kron g*_ij``;
* positions held, the rotations: Lemma 1 for every agent
  (:func:`trajopt.attitude.optimal_attitudes`), which minimises the bearing error over ``R``.

Each step does not increase its own subproblem's cost, and a realisation is a fixed point. The
search is local: it starts from the given rotations and then from ``restarts - 1`` random ones.
A found realisation certifies that the bearings are realisable (its bearings are checked against
the desired ones with :func:`trajopt.formation.bearings`); not finding one is evidence, not proof,
that they are not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from trajopt.attitude import optimal_attitudes
from trajopt.errors import InputError
from trajopt.formation import as_edges, bearings, check_edge_indices, rigidity_matrix
from trajopt.lie import exp_so3, random_rotation

Array = np.ndarray

#: Largest team the scenario checks search a realisation for (dense 3n x 3n and 6n x 6n
#: solves: about 0.7 s at 100 agents, 6 s at 200).
REALISE_MAX_AGENTS = 100


@dataclass(frozen=True)
class Realisation:
    """Result of :func:`realise_bearings`.

    Attributes
    ----------
    positions : (n, 3) the best configuration found (centred, scale fixed by the search).
    rotations : (n, 3, 3) its attitudes.
    error : largest ``|b_ij(p, R) - b*_ij|`` over the edges (0 for an exact realisation).
    realised : ``error <= tol``.
    starts : starting rotations tried.
    iterations : alternations of the start that gave the result.
    """

    positions: Array
    rotations: Array
    error: float
    realised: bool
    starts: int
    iterations: int


def _position_step(g: Array, e: Array, n: int) -> Array | None:
    """Positions for fixed world directions ``g (m, 3)`` (module docstring); None if degenerate."""
    m = len(e)
    P = np.eye(3)[None] - g[:, :, None] * g[:, None, :]  # (m, 3, 3)
    L = np.zeros((n, 3, n, 3))
    i, j = e[:, 0], e[:, 1]
    np.add.at(L, (i, slice(None), i, slice(None)), P)
    np.add.at(L, (j, slice(None), j, slice(None)), P)
    np.add.at(L, (i, slice(None), j, slice(None)), -P)
    np.add.at(L, (j, slice(None), i, slice(None)), -P)
    L = L.reshape(3 * n, 3 * n)
    c = np.zeros((n, 3))
    np.add.at(c, i, g)
    np.add.at(c, j, -g)
    c = c.ravel()
    w, V = np.linalg.eigh(0.5 * (L + L.T))
    # min p^T L p subject to c^T p = m: p ~ L^+ c, except that a kernel direction with c . v != 0
    # (a realisation: the current positions themselves) wins outright; a tiny shift delta makes
    # that limit numerical. Translations are in the kernel but orthogonal to c: no weight.
    delta = 1e-13 * max(1.0, float(w[-1]))
    x = V @ ((V.T @ c) / (np.maximum(w, 0.0) + delta))
    denom = float(c @ x)
    if not np.isfinite(denom) or denom <= 0:
        return None
    return (m * x / denom).reshape(n, 3)


def _refine(
    p: Array, R: Array, e: Array, b: Array, max_iter: int, tol: float
) -> tuple[Array, Array]:
    """Levenberg-Marquardt on ``1/2 |b(p, R) - b*|^2`` over SE(3)^n, steps through the exp map
    (body-frame rotations, as the rigidity matrix :func:`trajopt.formation.rigidity_matrix`,
    eq. (5)); the damping also fixes the 7 trivial motions. Converges quadratically near a
    realisation, where the alternation of the two subproblems is only linear."""
    n = len(p)

    def residual(p_: Array, R_: Array) -> Array:
        return (bearings(p_, R_, e) - b).ravel()

    r = residual(p, R)
    f = float(r @ r)
    mu = 1e-3
    for _ in range(max_iter):
        if np.abs(r).max() <= 0.1 * tol:
            break
        J = rigidity_matrix(p, R, e)
        JtJ = J.T @ J
        g = J.T @ r
        while mu < 1e12:
            step = np.linalg.solve(JtJ + mu * (np.diag(np.diag(JtJ)) + 1e-9 * np.eye(6 * n)), -g)
            q = p + step[: 3 * n].reshape(n, 3)
            S = R @ exp_so3(step[3 * n :].reshape(n, 3))
            d = np.linalg.norm(q[e[:, 0]] - q[e[:, 1]], axis=1)
            if (d > 0).all():
                r_new = residual(q, S)
                f_new = float(r_new @ r_new)
                if f_new < f:
                    p, R, r, f = q, S, r_new, f_new
                    mu = max(mu / 3.0, 1e-12)
                    break
            mu *= 4.0
        else:
            break
    return p, R


def realise_bearings(
    desired_bearings: ArrayLike,
    edges: ArrayLike,
    n: int,
    rotations: ArrayLike | None = None,
    restarts: int = 4,
    max_iter: int = 300,
    tol: float = 1e-8,
    seed: int = 0,
) -> Realisation:
    """Search for a configuration whose body-frame bearings are ``desired_bearings`` (eq. (2)).

    Parameters
    ----------
    desired_bearings : array_like, shape (m, 3)
        Unit vectors ``b*_ij``, measured by agent i in its own frame.
    edges : array_like, shape (m, 2)
    n : int
        Number of agents.
    rotations : array_like, shape (n, 3, 3), optional
        First starting attitudes (identity if omitted); later starts are random.
    restarts : int
        Starting attitudes tried at most (the search stops at the first realisation).
    max_iter : int
        Alternations per start.
    tol : float
        A configuration whose largest bearing difference is at most ``tol`` is a realisation.
    seed : int
        Seed of the random starts.

    Returns
    -------
    Realisation
        The best configuration found over all starts.
    """
    e = as_edges(edges)
    n = int(n)
    check_edge_indices(e, n)
    b = np.asarray(desired_bearings, dtype=float)
    if b.shape != (len(e), 3) or not np.isfinite(b).all():
        raise InputError(f"desired_bearings must be finite, of shape ({len(e)}, 3)")
    if restarts < 1 or max_iter < 1:
        raise InputError("restarts and max_iter must be at least 1")
    rng = np.random.default_rng(seed)
    R0 = np.broadcast_to(np.eye(3), (n, 3, 3)) if rotations is None else np.asarray(rotations)
    best: Realisation | None = None
    for start in range(restarts):
        R = np.array(R0 if start == 0 else random_rotation(rng, n), dtype=float)
        p, err, used = None, np.inf, 0
        for it in range(1, max_iter + 1):
            used = it
            g = np.einsum("mab,mb->ma", R[e[:, 0]], b)  # world directions R_i b*_ij
            q = _position_step(g, e, n)
            if q is None:
                break
            d = np.linalg.norm(q[e[:, 0]] - q[e[:, 1]], axis=1)
            if not (d > 1e-12 * max(1.0, float(np.abs(q).max()))).all():
                break  # two measured agents coincide: no bearing there
            R = optimal_attitudes(q, e, b).rotation
            p = q
            new = float(np.linalg.norm(bearings(p, R, e) - b, axis=1).max())
            done = new <= tol or new >= err * (1 - 1e-6)  # realised, or no more progress
            err = min(err, new)
            if done:
                break
        if p is not None and err > tol:
            p, R = _refine(p, R, e, b, max_iter, tol)
            err = float(np.linalg.norm(bearings(p, R, e) - b, axis=1).max())
        if p is not None and (best is None or err < best.error):
            best = Realisation(p, R, err, err <= tol, start + 1, used)
        if best is not None and best.realised:
            break
    if best is None:
        z = np.zeros((n, 3))
        return Realisation(z, np.array(R0, dtype=float), np.inf, False, restarts, 0)
    return Realisation(
        best.positions,
        best.rotations,
        best.error,
        best.realised,
        min(start + 1, restarts),
        best.iterations,
    )


__all__ = ["REALISE_MAX_AGENTS", "Realisation", "realise_bearings"]
