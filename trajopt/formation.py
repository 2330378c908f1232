"""Body-frame bearings and SE(3) bearing rigidity (paper Section II-C, eqs. (2)-(7)).

Agents are indexed ``0 .. n-1``; a directed edge ``(i, j)`` means agent i measures agent j, in
its own body frame, with the paper's sign (eq. (2)):

    b_ij = R_i^T (p_i - p_j) / |p_i - p_j| = R_i^T g_ij.

(Most of the bearing literature uses ``p_j - p_i``; ranks and rigidity are the same.)

The rigidity matrix is the Jacobian of the stacked bearings (eq. (5)) with columns
``[dp_0, ..., dp_{n-1}, dtheta_0, ..., dtheta_{n-1}]`` and rotations perturbed in the body frame,
``R_i <- R_i exp(hat(dtheta_i))``:

    d b_ij / d p_i = d_ij R_i^T P(g_ij),   d b_ij / d p_j = -d_ij R_i^T P(g_ij),
    d b_ij / d theta_i = hat(b_ij),

with ``P(g) = I - g g^T`` and ``d_ij = 1 / |p_i - p_j|``. (The paper prints the rotation block
as ``-R_i^T hat(pbar_ij)``: the block of the world-frame perturbation ``R_i <- exp(-hat(d)) R_i``,
i.e. ``R_i^T <- R_i^T exp(hat(d))``; the usual ``R_i <- exp(hat(d)) R_i`` gives ``+R_i^T
hat(g_ij)``. ``hat(b_ij) = R_i^T hat(g_ij) R_i`` is that block in body coordinates; the rank does
not depend on the convention.) The trivial motions are 3 translations, 1 scaling and 3
coordinated rotations, so a framework is infinitesimally bearing rigid iff the rank is ``6n - 7``
(Michieletto, Cenedese and Franchi, CDC 2016).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import InputError
from trajopt.lie import hat

Array = NDArray[np.float64]
Edges = NDArray[np.int_]


def as_edges(edges: ArrayLike) -> Edges:
    """Edges as an int array of shape ``(m, 2)``.

    Accepts integers, or floats with integral values (as a TOML or JSON file may carry them);
    anything else (booleans, strings, NaN, values beyond ``2**53``) is refused. Ranges are
    checked against the number of agents by :func:`check_edge_indices`.

    Parameters
    ----------
    edges : array_like, shape (m, 2)

    Returns
    -------
    ndarray of int, shape (m, 2)

    Raises
    ------
    InputError
        Naming the first row that is not a pair of integers.

    Examples
    --------
    >>> from trajopt.formation import as_edges
    >>> as_edges([(0, 1), (1.0, 2.0)])
    array([[0, 1],
           [1, 2]])
    >>> as_edges([(0, 1), (1, 2.5)])
    Traceback (most recent call last):
    ...
    trajopt.errors.InputError: edges must hold integer agent indices, got row 1 = [1.0, 2.5]
    """
    try:
        e = np.asarray(edges)
    except (TypeError, ValueError) as exc:  # ragged nested lists
        raise InputError(f"edges must be an (m, 2) array of agent indices ({exc})") from None
    if e.size == 0:
        return np.zeros((0, 2), dtype=int)
    if e.ndim != 2 or e.shape[1] != 2:
        raise InputError(f"edges must have shape (m, 2), got {e.shape}")
    if np.issubdtype(e.dtype, np.integer):
        return e.astype(int)
    if e.dtype.kind != "f":
        raise InputError(f"edges must hold integer agent indices, got dtype {e.dtype}")
    bad = ~(np.isfinite(e) & (np.mod(e, 1) == 0) & (np.abs(e) <= 2.0**53))
    if np.any(bad):
        r = int(np.argwhere(bad)[0][0])
        raise InputError(f"edges must hold integer agent indices, got row {r} = {e[r].tolist()}")
    return e.astype(int)


def check_edge_indices(e: Edges, n: int) -> None:
    """Raise naming the first ``edge (I, J)`` with an agent outside ``0..n-1``.

    Negative indices are refused too: numpy would silently read them from the end.

    Parameters
    ----------
    e : ndarray of int, shape (m, 2)
        From :func:`as_edges`.
    n : int
        Number of agents.

    Raises
    ------
    InputError
        ``edge (I, J): agent K out of range 0..n-1``.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.formation import check_edge_indices
    >>> check_edge_indices(np.array([(0, 1), (2, 0)]), 3)  # fine: nothing happens
    >>> check_edge_indices(np.array([(0, 1), (1, -1)]), 3)
    Traceback (most recent call last):
    ...
    trajopt.errors.InputError: edge (1, -1): agent -1 out of range 0..2
    """
    if len(e) and (e.min() < 0 or e.max() >= n):
        for i, j in e.tolist():
            for a in (i, j):
                if not 0 <= a < n:
                    raise InputError(f"edge ({i}, {j}): agent {a} out of range 0..{n - 1}")


#: Up to this team size every pair of agents is kept apart by the MPCs; beyond it the measured
#: pairs (the all-pairs constraint count grows like n^2 and its rows couple every agent).
ALL_PAIRS_MAX_AGENTS = 20


def guarded_pairs(n: int, edges: ArrayLike, all_pairs_max: int = ALL_PAIRS_MAX_AGENTS) -> Edges:
    """The unordered pairs ``(i, j)``, ``i < j``, that the MPCs keep apart (collision avoidance).

    Every pair when ``n <= all_pairs_max``, otherwise the pairs joined by a measured edge in
    either direction; sorted, shape ``(q, 2)``. One rule for :class:`~trajopt.controllers.convex.
    ConvexMPC` and :class:`~trajopt.controllers.ipopt.IpoptMPC` (docs/formulation.md sections
    10.3 and 12).
    """
    if n <= all_pairs_max:
        iu = np.triu_indices(n, k=1)
        return np.stack(iu, axis=1).astype(int).reshape(-1, 2)
    e = as_edges(edges)
    und = np.sort(e, axis=1)
    und = und[und[:, 0] != und[:, 1]]
    return np.unique(und, axis=0).astype(int).reshape(-1, 2)


def _positions(positions: ArrayLike) -> Array:
    p = np.asarray(positions, dtype=float)
    if p.ndim < 2 or p.shape[-1] != 3:
        raise InputError(f"positions must have shape (..., n, 3), got {p.shape}")
    if p.shape[-2] == 0:
        raise InputError(f"positions: a configuration needs at least one agent, got {p.shape}")
    return p


def _two_agents(p: Array, what: str) -> None:
    """Refuse fewer than 2 agents: bearing rigidity (``6n - 7``) needs a pair."""
    if p.shape[-2] < 2:
        raise InputError(
            f"{what} needs at least 2 agents (rigidity is rank 6n - 7), got {p.shape[-2]}"
        )


def _rotations(rotations: ArrayLike, p: Array) -> Array:
    R = np.asarray(rotations, dtype=float)
    n = p.shape[-2]
    if R.ndim < 3 or R.shape[-3:] != (n, 3, 3):
        raise InputError(
            f"rotations must have shape (..., {n}, 3, 3) like positions, got {R.shape}"
        )
    try:
        np.broadcast_shapes(p.shape[:-2], R.shape[:-3])
    except ValueError:
        raise InputError(
            f"positions {p.shape} and rotations {R.shape} have incompatible leading axes"
        ) from None
    return R


def _graph(positions: ArrayLike, edges: ArrayLike) -> tuple[Array, Edges]:
    p = _positions(positions)
    e = as_edges(edges)
    check_edge_indices(e, p.shape[-2])
    return p, e


def relative_directions(positions: ArrayLike, edges: ArrayLike) -> tuple[Array, Array]:
    """World-frame unit vectors ``g_ij = (p_i - p_j) / |p_i - p_j|`` and distances ``|p_i - p_j|``.

    Coincident agents give ``dist = 0`` and NaN directions (no error here; the scenario checks
    and the simulator refuse such states).

    Parameters
    ----------
    positions : array_like, shape (..., n, 3)
    edges : array_like, shape (m, 2)

    Returns
    -------
    g : ndarray, shape (..., m, 3)
    dist : ndarray, shape (..., m)

    Raises
    ------
    InputError
        If the shapes are wrong, there is no agent, or an edge names an agent out of range.

    Examples
    --------
    >>> from trajopt.formation import relative_directions
    >>> g, dist = relative_directions([[0.0, 0, 0], [3, 4, 0]], [(0, 1), (1, 0)])
    >>> g
    array([[-0.6, -0.8,  0. ],
           [ 0.6,  0.8,  0. ]])
    >>> dist
    array([5., 5.])
    """
    p, e = _graph(positions, edges)
    diff = p[..., e[:, 0], :] - p[..., e[:, 1], :]
    dist = np.linalg.norm(diff, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = diff / dist[..., None]
    return g, dist


def bearings(positions: ArrayLike, rotations: ArrayLike, edges: ArrayLike) -> Array:
    """Body-frame bearings ``b_ij = R_i^T (p_i - p_j)/|p_i - p_j|`` (eq. (2)).

    The paper's sign: agent i sees agent j along ``-b_ij``. Stacking the rows gives the bearing
    rigidity function ``b_G`` (eqs. (3)-(4)).

    Parameters
    ----------
    positions : array_like, shape (..., n, 3)
    rotations : array_like, shape (..., n, 3, 3)
        Leading axes broadcast against those of ``positions``.
    edges : array_like, shape (m, 2)

    Returns
    -------
    ndarray, shape (..., m, 3)
        Unit vectors, each in the measuring agent's body frame.

    Raises
    ------
    InputError
        If the shapes disagree or an edge names an agent out of range.

    Examples
    --------
    Agent 0, turned by 90 degrees about z, measures agent 1 one unit along the world's x axis:

    >>> import numpy as np
    >>> from trajopt.formation import bearings
    >>> from trajopt.lie import exp_so3
    >>> R = np.stack([exp_so3([0.0, 0.0, np.pi / 2]), np.eye(3)])
    >>> np.round(bearings([[0.0, 0, 0], [1, 0, 0]], R, [(0, 1), (1, 0)]), 12) + 0.0
    array([[0., 1., 0.],
           [1., 0., 0.]])
    """
    p, e = _graph(positions, edges)
    R = _rotations(rotations, p)
    g, _ = relative_directions(p, e)
    return np.einsum("...mba,...mb->...ma", R[..., e[:, 0], :, :], g)


def rigidity_function(positions: ArrayLike, rotations: ArrayLike, edges: ArrayLike) -> Array:
    """Stacked bearing rigidity function ``b_G(chi)`` (eq. (3)), shape ``(..., 3m)``.

    :func:`bearings` with the edge axis flattened, in the row order of :func:`rigidity_matrix`.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.formation import rigidity_function
    >>> rigidity_function([[0.0, 0, 0], [0, 0, 2]], np.stack([np.eye(3)] * 2), [(0, 1), (1, 0)])
    array([ 0.,  0., -1.,  0.,  0.,  1.])
    """
    b = bearings(positions, rotations, edges)
    return b.reshape(b.shape[:-2] + (-1,))


def bearing_error(
    positions: ArrayLike, rotations: ArrayLike, edges: ArrayLike, desired: ArrayLike
) -> Array:
    """Bearing potential ``phi = 1/2 sum_ij |b*_ij - b_ij|^2`` (eqs. (6)-(7)).

    The cost the controllers drive to zero; it is blind to the trivial motions (a common
    translation, a scaling, a coordinated rotation of positions and attitudes).

    Parameters
    ----------
    positions : array_like, shape (..., n, 3)
    rotations : array_like, shape (..., n, 3, 3)
    edges : array_like, shape (m, 2)
    desired : array_like, shape (m, 3)
        Desired bearings ``b*_ij``.

    Returns
    -------
    ndarray, shape (...)

    Raises
    ------
    InputError
        If the desired bearings do not have one row per edge.

    Examples
    --------
    Zero at the target, and still zero after scaling, shifting and turning the whole team:

    >>> import numpy as np
    >>> from trajopt.formation import bearing_error, bearings
    >>> from trajopt.lie import exp_so3, random_rotation
    >>> rng = np.random.default_rng(0)
    >>> p, R = rng.normal(size=(4, 3)), random_rotation(rng, 4)
    >>> e = [(0, 1), (1, 2), (2, 3), (3, 0)]
    >>> b_star = bearings(p, R, e)
    >>> float(bearing_error(p, R, e, b_star))
    0.0
    >>> Q = exp_so3([0.3, -0.2, 0.9])
    >>> moved = bearing_error(2.5 * p @ Q.T + 1.0, Q @ R, e, b_star)
    >>> bool(moved < 1e-28)
    True
    """
    b = bearings(positions, rotations, edges)
    d = np.asarray(desired, dtype=float)
    if d.shape[-2:] != b.shape[-2:]:
        raise InputError(f"desired bearings must have shape ({b.shape[-2]}, 3), got {d.shape}")
    diff = d - b
    return 0.5 * np.sum(diff * diff, axis=(-2, -1))


def rigidity_matrix(positions: ArrayLike, rotations: ArrayLike, edges: ArrayLike) -> Array:
    """SE(3) bearing rigidity matrix ``B_G = d b_G / d chi`` (eq. (5)), analytic, ``(3m, 6n)``.

    Columns ``[dp_0..dp_{n-1}, dtheta_0..dtheta_{n-1}]``; rotations perturbed in the body frame
    (``R_i <- R_i exp(hat(dtheta_i))``; the blocks are in the module docstring).

    Parameters
    ----------
    positions : array_like, shape (n, 3)
    rotations : array_like, shape (n, 3, 3)
    edges : array_like, shape (m, 2)

    Returns
    -------
    ndarray, shape (3m, 6n)

    Raises
    ------
    InputError
        If the configuration is batched or not finite, or an edge joins coincident agents.

    Examples
    --------
    The Jacobian of :func:`rigidity_function` (central differences as the oracle), with the
    trivial motions in its kernel:

    >>> import numpy as np
    >>> from trajopt.formation import rigidity_function, rigidity_matrix, trivial_motions
    >>> from trajopt.lie import random_rotation
    >>> rng = np.random.default_rng(0)
    >>> p, R = rng.normal(size=(3, 3)), random_rotation(rng, 3)
    >>> e = [(0, 1), (1, 2), (2, 0), (0, 2)]
    >>> B = rigidity_matrix(p, R, e)
    >>> B.shape
    (12, 18)
    >>> h, dp = 1e-6, np.zeros((3, 3))
    >>> dp[1, 2] = h
    >>> fd = (rigidity_function(p + dp, R, e) - rigidity_function(p - dp, R, e)) / (2 * h)
    >>> bool(np.allclose(fd, B[:, 3 * 1 + 2], atol=1e-8))
    True
    >>> bool(np.abs(B @ trivial_motions(p, R)).max() < 1e-12)
    True
    """
    p, e = _graph(positions, edges)
    R = _rotations(rotations, p)
    if p.ndim != 2 or R.ndim != 3:
        raise InputError(f"rigidity_matrix takes one configuration, got positions {p.shape}")
    n = p.shape[0]
    m = len(e)
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(R))):
        raise InputError("rigidity_matrix: positions and rotations must be finite")
    g, dist = relative_directions(p, e)
    for (i, j), d in zip(e.tolist(), dist, strict=True):
        if not d > 0:
            raise InputError(
                f"edge ({i}, {j}) joins coincident agents {i} and {j}: no bearing is defined"
            )
    b = bearings(p, R, e)
    B = np.zeros((3 * m, 6 * n))
    for k, (i, j) in enumerate(e):
        proj = np.eye(3) - np.outer(g[k], g[k])
        block = R[i].T @ proj / dist[k]
        B[3 * k : 3 * k + 3, 3 * i : 3 * i + 3] += block
        B[3 * k : 3 * k + 3, 3 * j : 3 * j + 3] -= block
        B[3 * k : 3 * k + 3, 3 * n + 3 * i : 3 * n + 3 * i + 3] = hat(b[k])
    return B


def trivial_motions(positions: ArrayLike, rotations: ArrayLike) -> Array:
    """Basis ``(6n, 7)`` of the trivial motions: 3 translations, scaling, 3 coordinated rotations.

    A coordinated rotation about world axis ``a`` moves ``p_i`` by ``a x (p_i - c)`` (c the
    centroid) and turns every body by the same world rotation, i.e. ``dtheta_i = R_i^T a`` in the
    body frame. Columns are orthonormalised. No bearing sees these motions, so they span the
    kernel of :func:`rigidity_matrix` exactly when the framework is rigid.

    Parameters
    ----------
    positions : array_like, shape (n, 3)
    rotations : array_like, shape (n, 3, 3)

    Returns
    -------
    ndarray, shape (6n, 7)
        Orthonormal columns, rows ordered as the columns of :func:`rigidity_matrix`.

    Raises
    ------
    InputError
        If the configuration is batched, empty or has a single agent.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.formation import trivial_motions
    >>> T = trivial_motions(np.random.default_rng(0).normal(size=(4, 3)), np.stack([np.eye(3)] * 4))
    >>> T.shape, bool(np.allclose(T.T @ T, np.eye(7)))
    ((24, 7), True)
    """
    p = _positions(positions)
    R = _rotations(rotations, p)
    if p.ndim != 2 or R.ndim != 3:
        raise InputError(f"trivial_motions takes one configuration, got positions {p.shape}")
    _two_agents(p, "trivial_motions")
    n = p.shape[0]
    c = p.mean(axis=0)
    cols = []
    for k in range(3):
        t = np.zeros((n, 6))
        t[:, k] = 1.0
        cols.append(t)
    s = np.zeros((n, 6))
    s[:, :3] = p - c
    cols.append(s)
    for k in range(3):
        a = np.eye(3)[k]
        r = np.zeros((n, 6))
        r[:, :3] = np.cross(a, p - c)
        r[:, 3:] = np.einsum("nba,b->na", R, a)
        cols.append(r)
    # reorder each column from per-agent (p_i, theta_i) rows to [p_0..p_{n-1}, theta_0..]
    T = np.stack([np.concatenate([col[:, :3].ravel(), col[:, 3:].ravel()]) for col in cols], 1)
    q, _ = np.linalg.qr(T)
    return q


@dataclass(frozen=True)
class RigidityReport:
    """Infinitesimal bearing rigidity of a framework (Definition 1, eq. (5)).

    Attributes
    ----------
    rank : numerical rank of the rigidity matrix.
    required : ``6n - 7``.
    deficit : ``required - rank`` (0 iff rigid).
    rigid : whether ``rank == required``.
    underdetermined_agents : agents with fewer than two non-parallel measured bearings (a
        necessary condition for rigidity fails there).
    singular_values : all singular values, descending.
    tol : the rank threshold used.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.formation import rigidity_report
    >>> p = np.array([[0.0, 0, 0], [1, 0, 0], [0, 2, 0.5]])
    >>> e = [(0, 1), (1, 0), (0, 2), (2, 0), (1, 2), (2, 1)]
    >>> print(rigidity_report(p, np.stack([np.eye(3)] * 3), e).summary())
    rank 11 of 11 needed (deficit 0): infinitesimally bearing rigid
    """

    rank: int
    required: int
    deficit: int
    rigid: bool
    underdetermined_agents: tuple[int, ...]
    singular_values: Array
    tol: float

    def summary(self) -> str:
        """One line: the rank against ``6n - 7``, the verdict, the agents that lack bearings."""
        verdict = "infinitesimally bearing rigid" if self.rigid else "NOT bearing rigid"
        s = f"rank {self.rank} of {self.required} needed (deficit {self.deficit}): {verdict}"
        if self.underdetermined_agents:
            s += "; agents (0-based) with < 2 non-parallel bearings: " + ", ".join(
                str(a) for a in self.underdetermined_agents
            )
        return s


def rigidity_report(
    positions: ArrayLike, rotations: ArrayLike, edges: ArrayLike, rtol: float = 1e-9
) -> RigidityReport:
    """Rank of the rigidity matrix against ``6n - 7`` and the agents that lack bearings.

    Infinitesimal bearing rigidity (Definition 1, eq. (5)): the bearings determine the
    formation up to the 7 trivial motions iff ``rank B_G = 6n - 7``. A dense SVD; for large
    sparse graphs see :func:`sparse_rigidity`.

    Parameters
    ----------
    positions : array_like, shape (n, 3)
    rotations : array_like, shape (n, 3, 3)
    edges : array_like, shape (m, 2)
    rtol : float
        Singular values below ``rtol * sigma_max`` count as zero (relative, so the verdict does
        not depend on the formation's scale).

    Returns
    -------
    RigidityReport

    Raises
    ------
    InputError
        If ``rtol`` is not in [0, 1), the configuration is invalid (see
        :func:`rigidity_matrix`) or has fewer than 2 agents.

    Examples
    --------
    The paper's example graph (Section V: edges 1-2, 2-3, 3-4, 1-5, 5-6, 6-7, here 0-based) is
    not rigid in any position: each edge adds at most 2 to the rank.

    >>> import numpy as np
    >>> from trajopt.formation import rigidity_report
    >>> from trajopt.lie import random_rotation
    >>> rng = np.random.default_rng(0)
    >>> paper_edges = [(0, 1), (1, 2), (2, 3), (0, 4), (4, 5), (5, 6)]
    >>> rep = rigidity_report(rng.normal(size=(7, 3)), random_rotation(rng, 7), paper_edges)
    >>> rep.rank, rep.required, rep.rigid
    (12, 35, False)
    >>> rep.underdetermined_agents
    (1, 2, 3, 4, 5, 6)
    """
    if (
        isinstance(rtol, bool)
        or not isinstance(rtol, int | float | np.floating)
        or not 0 <= rtol < 1
    ):
        raise InputError(f"rtol must be a number in [0, 1), got {rtol!r}")
    p, e = _graph(positions, edges)
    _two_agents(p, "rigidity_report")
    n = p.shape[-2]
    B = rigidity_matrix(p, rotations, e)
    sv = np.linalg.svd(B, compute_uv=False) if B.size else np.zeros(0)
    tol = float(rtol * sv[0]) if sv.size else 0.0
    rank = int(np.sum(sv > tol)) if sv.size else 0
    required = 6 * n - 7
    g, _ = relative_directions(p, e)
    lacking = []
    for i in range(n):
        gi = g[e[:, 0] == i]
        if len(gi) < 2 or np.linalg.matrix_rank(gi, tol=1e-9) < 2:
            lacking.append(i)
    return RigidityReport(
        rank=rank,
        required=required,
        deficit=required - rank,
        rigid=rank == required,
        underdetermined_agents=tuple(lacking),
        singular_values=sv,
        tol=tol,
    )


def is_infinitesimally_rigid(
    positions: ArrayLike, rotations: ArrayLike, edges: ArrayLike, rtol: float = 1e-9
) -> bool:
    """Whether the rigidity matrix has rank ``6n - 7`` (tolerance relative to ``sigma_max``).

    ``rigidity_report(...).rigid``; see :func:`rigidity_report`.

    Examples
    --------
    Three agents measuring each other in a generic triangle are rigid; two are not (they may
    turn together about the line joining them):

    >>> import numpy as np
    >>> from trajopt.formation import is_infinitesimally_rigid
    >>> p = np.array([[0.0, 0, 0], [1, 0, 0], [0, 2, 0.5]])
    >>> I3 = np.stack([np.eye(3)] * 3)
    >>> is_infinitesimally_rigid(p, I3, [(0, 1), (1, 0), (0, 2), (2, 0), (1, 2), (2, 1)])
    True
    >>> is_infinitesimally_rigid(p[:2], I3[:2], [(0, 1), (1, 0)])
    False
    """
    return rigidity_report(positions, rotations, edges, rtol).rigid


def sparse_rigidity(
    positions: Array, rotations: Array, edges: NDArray[np.int_], chunk: int = 256
) -> dict[str, Any]:
    """Infinitesimal bearing rigidity of a large sparse framework without a dense SVD.

    The rigidity matrix ``B`` (eq. (5)) comes from :func:`rigidity_matrix`, built for ``chunk``
    edges at a time and stored sparse; the 10 smallest eigenvalues of ``B^T B`` are found by
    shift-invert Lanczos (``scipy.sparse.linalg.eigsh``). Rigid iff exactly the 7 trivial
    motions have ``sigma^2 < 1e-10 sigma_max^2`` (stricter than the dense test's
    ``sigma < 1e-9 sigma_max``, which shift-invert cannot resolve).

    Parameters
    ----------
    positions : array_like, shape (n, 3)
    rotations : array_like, shape (n, 3, 3)
    edges : array_like, shape (m, 2)
    chunk : int
        Edges per dense block of the rigidity matrix.

    Returns
    -------
    dict
        ``rigid`` (bool); ``nullity``, the number of the 10 smallest eigenvalues below the
        threshold (so at most 10: a count of 10 means "10 or more"); the smallest nonzero and
        the largest singular value (the former ``None`` when all 10 are below the threshold).

    Raises
    ------
    InputError
        If the configuration is invalid, has fewer than 2 agents, or there is no edge.

    Examples
    --------
    It agrees with the dense test:

    >>> import numpy as np
    >>> from trajopt.formation import is_infinitesimally_rigid, sparse_rigidity
    >>> from trajopt.lie import random_rotation
    >>> rng = np.random.default_rng(0)
    >>> p, R = rng.normal(size=(8, 3)), random_rotation(rng, 8)
    >>> e = np.array([(i, j) for i in range(8) for j in range(8) if 0 < abs(i - j) <= 2])
    >>> res = sparse_rigidity(p, R, e)
    >>> res["rigid"], res["nullity"], is_infinitesimally_rigid(p, R, e)
    (True, 7, True)
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import eigsh

    positions, edges = _graph(positions, edges)
    _two_agents(positions, "sparse_rigidity")
    if not len(edges):
        raise InputError("sparse_rigidity needs at least one edge")
    blocks = [
        sp.csr_matrix(rigidity_matrix(positions, rotations, edges[k : k + chunk]))
        for k in range(0, len(edges), chunk)
    ]
    B = sp.vstack(blocks).tocsc()
    BtB = (B.T @ B).tocsc()
    top = float(eigsh(BtB, k=1, which="LA", return_eigenvectors=False)[0])
    k = min(10, BtB.shape[0] - 2)
    low = np.sort(eigsh(BtB, k=k, sigma=-1e-6 * top, which="LM", return_eigenvectors=False))
    tol = 1e-10 * top
    nullity = int(np.sum(low < tol))
    return {
        "rigid": nullity == 7,
        "nullity": nullity,
        "smallest_nonzero_singular_value": float(np.sqrt(max(low[nullity], 0.0)))
        if nullity < k
        else None,
        "largest_singular_value": math.sqrt(top),
    }


__all__ = [
    "ALL_PAIRS_MAX_AGENTS",
    "RigidityReport",
    "as_edges",
    "bearing_error",
    "bearings",
    "check_edge_indices",
    "guarded_pairs",
    "is_infinitesimally_rigid",
    "relative_directions",
    "rigidity_function",
    "rigidity_matrix",
    "rigidity_report",
    "sparse_rigidity",
    "trivial_motions",
]
