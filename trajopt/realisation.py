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
  (:func:`trajopt.alignment.optimal_attitudes`), which minimises the bearing error over ``R``.

The two subproblems minimise different costs (a length-weighted projection error and the
normalised bearing error), so the alternation is not a descent method: it is a short warm start
(its best iterate is kept). The search then minimises ``1/2 |b(p, R) - b*|^2`` by
Levenberg-Marquardt over SE(3)^n with the rigidity matrix (eq. (5)) as Jacobian, which does the
real work and converges fast near a realisation. Starts: the given attitudes (and positions, for
a last Levenberg-Marquardt start from them when every alternation degenerates), then
``restarts - 1`` random attitudes. A realisation found certifies that the bearings are
realisable (its bearings are checked against the desired ones with
:func:`trajopt.formation.bearings`); not finding one is evidence, not proof, that they are not.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from trajopt.alignment import optimal_attitudes
from trajopt.errors import InputError
from trajopt.formation import as_edges, bearings, check_edge_indices, rigidity_matrix
from trajopt.lie import exp_so3, random_rotation

Array = np.ndarray

#: Largest team the scenario checks search a realisation for: the search solves dense
#: ``3n x 3n`` and ``6n x 6n`` systems, cubic in n (timings in ``docs/formulation.md`` 5.1).
REALISE_MAX_AGENTS = 100


@dataclass(frozen=True)
class Realisation:
    """Result of :func:`realise_bearings`.

    Attributes
    ----------
    positions : (n, 3) the best configuration found (centred; its scale is arbitrary).
    rotations : (n, 3, 3) its attitudes.
    error : largest ``|b_ij(p, R) - b*_ij|`` over the edges (0 for an exact realisation).
    realised : ``error <= tol``.
    starts : starting rotations tried.
    iterations : alternations of the start that gave the result.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.realisation import realise_bearings
    >>> b = [[-1.0, 0, 0], [1.0, 0, 0]]  # agents 0 and 1 measure each other along x
    >>> r = realise_bearings(b, [(0, 1), (1, 0)], 2)
    >>> r.realised, r.positions.shape, r.rotations.shape
    (True, (2, 3), (2, 3, 3))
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
    # that limit numerical. Translations are in the kernel but orthogonal to c: no weight. With
    # wrong attitudes the kernel can also hold motions that slide an agent along its only bearing,
    # and putting all weight there collapses the others onto one point: then the pseudo-inverse
    # on the rest of the spectrum is used instead.
    w = np.maximum(w, 0.0)
    top = max(1.0, float(w[-1]))
    coef = V.T @ c
    rest = w > 1e-10 * top
    inv = np.zeros_like(w)
    inv[rest] = 1.0 / w[rest]
    for x in (V @ (coef / (w + 1e-13 * top)), V @ (coef * inv)):
        denom = float(c @ x)
        if not np.isfinite(denom) or denom <= 0:
            continue
        q = (m * x / denom).reshape(n, 3)
        q = q - q.mean(axis=0)
        if _distinct(q, e):
            return q
    return None


#: Smallest measured-edge length, relative to the configuration's size, counted as distinct.
_MIN_RELATIVE_EDGE = 1e-9


def _distinct(q: Array, e: Array) -> bool:
    """Whether every measured pair of ``q`` is apart (else no bearing is defined there)."""
    d = np.linalg.norm(q[e[:, 0]] - q[e[:, 1]], axis=1)
    size = float(np.abs(q - q.mean(axis=0)).max())
    return bool(size > 0 and (d > _MIN_RELATIVE_EDGE * size).all())


def _refine(
    p: Array, R: Array, e: Array, b: Array, max_iter: int, tol: float
) -> tuple[Array, Array]:
    """Levenberg-Marquardt on ``1/2 |b(p, R) - b*|^2`` over SE(3)^n, steps through the exp map
    (body-frame rotations, as the rigidity matrix :func:`trajopt.formation.rigidity_matrix`,
    eq. (5)); the damping also fixes the 7 trivial motions. Converges quadratically near a
    realisation; stops when ten accepted steps in a row gain less than 1e-6 of the cost."""
    n = len(p)

    def residual(p_: Array, R_: Array) -> Array:
        return (bearings(p_, R_, e) - b).ravel()

    r = residual(p, R)
    f = float(r @ r)
    mu = 1e-3
    slow = 0
    for _ in range(max_iter):
        if np.abs(r).max() <= 0.1 * tol or slow >= 10:
            break  # realised, or ten steps in a row gained less than 1e-6 of the cost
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
                    slow = slow + 1 if f_new > f * (1 - 1e-6) else 0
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
    positions: ArrayLike | None = None,
    restarts: int = 4,
    max_iter: int = 300,
    tol: float = 1e-8,
    seed: int = 0,
    warm_iter: int = 20,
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
    positions : array_like, shape (n, 3), optional
        With ``rotations``, a last Levenberg-Marquardt start when no alternation produced a
        configuration with distinct measured agents.
    restarts : int
        Starting attitudes tried at most (the search stops at the first realisation).
    max_iter : int
        Levenberg-Marquardt iterations per start.
    tol : float
        A configuration whose largest bearing difference is at most ``tol`` is a realisation.
    seed : int
        Seed of the random starts.
    warm_iter : int
        Alternations of the warm start (module docstring).

    Returns
    -------
    Realisation
        The best configuration found over all starts (centred); ``error`` is inf when no start
        gave a configuration with distinct measured agents.

    Raises
    ------
    InputError
        If the bearings are not finite with one row per edge, an edge names an agent out of
        range, or a count or a starting state has the wrong value or shape.

    Examples
    --------
    Bearings measured on a triangle are found again from other attitudes (the realisation is
    the triangle up to a similarity):

    >>> import numpy as np
    >>> from trajopt.formation import bearings
    >>> from trajopt.lie import random_rotation
    >>> from trajopt.realisation import realise_bearings
    >>> p = np.array([[0.0, 0, 0], [1, 0, 0], [0.2, 0.9, 0.3]])
    >>> e = [(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)]
    >>> b = bearings(p, random_rotation(np.random.default_rng(3), 3), e)
    >>> r = realise_bearings(b, e, 3)
    >>> r.realised, bool(np.abs(bearings(r.positions, r.rotations, e) - b).max() <= 1e-8)
    (True, True)

    Agent 0 claiming to see agent 1 where agent 2 is breaks the triangle's angle sum: no
    configuration produces these bearings.

    >>> bad = b.copy()
    >>> bad[0] = b[1]
    >>> r = realise_bearings(bad, e, 3, restarts=2)
    >>> r.realised, bool(r.error > 0.1)
    (False, True)
    """
    e = as_edges(edges)
    n = int(n)
    check_edge_indices(e, n)
    b = np.asarray(desired_bearings, dtype=float)
    if b.shape != (len(e), 3) or not np.isfinite(b).all():
        raise InputError(f"desired_bearings must be finite, of shape ({len(e)}, 3)")
    if restarts < 1 or max_iter < 1 or warm_iter < 0:
        raise InputError("restarts and max_iter must be at least 1, warm_iter at least 0")
    R0 = np.broadcast_to(np.eye(3), (n, 3, 3)) if rotations is None else np.asarray(rotations)
    if R0.shape != (n, 3, 3):
        raise InputError(f"rotations must have shape ({n}, 3, 3), got {R0.shape}")
    p0 = None if positions is None else np.asarray(positions, dtype=float)
    if p0 is not None and p0.shape != (n, 3):
        raise InputError(f"positions must have shape ({n}, 3), got {p0.shape}")
    rng = np.random.default_rng(seed)

    def error(p: Array, R: Array) -> float:
        return float(np.linalg.norm(bearings(p, R, e) - b, axis=1).max())

    best: Realisation | None = None
    tried = 0
    first = np.array(R0, dtype=float)
    starts: list[tuple[Array, Array | None]] = [(first, None)]
    starts += [(random_rotation(rng, n), None) for _ in range(restarts - 1)]
    if p0 is not None and _distinct(p0, e):
        starts.append((first, p0 - p0.mean(axis=0)))  # the last resort (loop below)
    for R, given in starts:
        if best is not None and (best.realised or (given is not None and best.error < np.inf)):
            break  # the given-positions start is only a last resort
        tried += 1
        p, err, used = given, np.inf if given is None else error(given, R), 0
        if given is None:
            Rk, stale = R, 0
            for it in range(1, warm_iter + 1):
                g = np.einsum("mab,mb->ma", Rk[e[:, 0]], b)  # world directions R_i b*_ij
                q = _position_step(g, e, n)
                if q is None:
                    break
                Rk = optimal_attitudes(q, e, b).rotation
                new = error(q, Rk)
                if new < err:
                    p, R, err, used, stale = q, Rk, new, it, 0
                else:
                    stale += 1
                if err <= tol or stale >= 3:
                    break
        if p is None:
            continue
        if err > tol:
            p, R = _refine(p, R, e, b, max_iter, tol)
            err = error(p, R)
        if best is None or err < best.error:
            best = Realisation(p - p.mean(axis=0), R, err, err <= tol, tried, used)
    if best is None:
        z = np.zeros((n, 3))
        return Realisation(z, np.array(R0, dtype=float), np.inf, False, tried, 0)
    return dataclasses.replace(best, starts=tried)


__all__ = ["REALISE_MAX_AGENTS", "Realisation", "realise_bearings"]
