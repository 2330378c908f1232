"""Lemma 1 for every agent of a formation (paper Section III, eqs. (9)-(16)).

With the positions held, the bearing error (eq. (9)) separates by agent: agent i's share
depends on ``R_i`` only through ``<C_i, R_i>``, ``C_i = sum_j g_ij b*_ij^T`` over the edges it
measures (eqs. (10)-(11), (15)). :func:`agent_costs` builds every ``C_i`` from the formation's
positions, edges and desired bearings; :func:`optimal_attitudes` solves all the attitude
problems at once by :func:`trajopt.attitude.maximize_alignment` (Lemma 1, with the Corollary's
uniqueness certificate per agent). The math core knows one cost matrix; this module knows the
formation.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.attitude import AlignmentResult, maximize_alignment
from trajopt.errors import InputError
from trajopt.formation import as_edges, relative_directions

Array = NDArray[np.float64]


def agent_costs(positions: ArrayLike, edges: ArrayLike, desired_bearings: ArrayLike) -> Array:
    """The attitude cost matrix of every agent, positions held (eqs. (11), (15)).

    ``C_i = sum_j g_ij b*_ij^T`` over the edges ``(i, j)`` that agent i measures, with ``g_ij``
    from :func:`trajopt.formation.relative_directions`; maximising ``<C_i, R_i>`` over SO(3)
    minimises agent i's share of the bearing error (eq. (9)).
    :func:`trajopt.attitude.alignment_cost` for every agent at once; an agent that measures
    nothing gets ``C_i = 0``.

    Parameters
    ----------
    positions : array_like, shape (..., n, 3)
    edges : array_like, shape (m, 2)
    desired_bearings : array_like, shape (m, 3)

    Returns
    -------
    ndarray, shape (..., n, 3, 3)

    Raises
    ------
    InputError
        If the shapes disagree or an edge names an agent outside ``0..n-1``.

    Examples
    --------
    Agent 0 measures agents 1 and 2, agent 2 measures nobody:

    >>> import numpy as np
    >>> from trajopt import alignment
    >>> p = np.array([[0.0, 0, 0], [1, 0, 0], [0, 2, 0]])
    >>> C = alignment.agent_costs(p, [(0, 1), (0, 2), (1, 0)], np.eye(3))
    >>> C[0]
    array([[-1.,  0.,  0.],
           [ 0., -1.,  0.],
           [ 0.,  0.,  0.]])
    >>> bool(np.all(C[2] == 0))
    True
    """
    g, _ = relative_directions(positions, edges)
    e = as_edges(edges)
    b = np.asarray(desired_bearings, dtype=float)
    if b.shape != (len(e), 3):
        raise InputError(f"desired_bearings must have shape ({len(e)}, 3), got {b.shape}")
    per_edge = np.einsum("...ka,kb->...kab", g, b)  # (..., m, 3, 3)
    n = np.shape(positions)[-2]
    onehot = (e[:, 0][None, :] == np.arange(n)[:, None]).astype(float)  # (n, m)
    return np.einsum("ik,...kab->...iab", onehot, per_edge)


def optimal_attitudes(
    positions: ArrayLike,
    edges: ArrayLike,
    desired_bearings: ArrayLike,
    method: Literal["eig", "closed_form", "sdp"] = "eig",
) -> AlignmentResult:
    """Lemma 1 for every agent at once, positions held: the attitudes minimising eq. (9).

    ``maximize_alignment(agent_costs(...))``: each agent's attitude problem is Wahba's problem,
    solved exactly through the conv(SO(3)) relaxation (eq. (16)), with the Corollary's
    uniqueness certificate per agent (generically unique when the agent measures two
    non-parallel bearings; an agent measuring one bearing may still turn about it, one measuring
    none has ``C_i = 0`` and any attitude is optimal).

    Parameters
    ----------
    positions : array_like, shape (..., n, 3)
    edges : array_like, shape (m, 2)
    desired_bearings : array_like, shape (m, 3)
    method : {"eig", "closed_form", "sdp"}
        As in :func:`trajopt.attitude.maximize_alignment`.

    Returns
    -------
    AlignmentResult
        Batched over ``(..., n)``.

    Examples
    --------
    Bearings measured at hidden attitudes give those attitudes back, uniquely:

    >>> import numpy as np
    >>> from trajopt import alignment, formation, lie
    >>> p = np.array([[0.0, 0, 0], [1, 0, 0], [0, 2, 0]])
    >>> e = [(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)]
    >>> R = lie.random_rotation(np.random.default_rng(0), 3)
    >>> res = alignment.optimal_attitudes(p, e, formation.bearings(p, R, e))
    >>> bool(res.unique.all()), bool(lie.geodesic_distance(res.rotation, R).max() < 1e-9)
    (True, True)
    """
    return maximize_alignment(agent_costs(positions, edges, desired_bearings), method=method)


__all__ = ["agent_costs", "optimal_attitudes"]
