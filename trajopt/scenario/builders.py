"""Scenario builders: from a desired configuration, the paper's example, random rigid targets,
and the built-in names (``paper``, ``paper-rigid``, ``random-rigid-N``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.formation import bearings, rigidity_report, sparse_rigidity
from trajopt.lie import random_rotation
from trajopt.scenario.checks import (
    ScenarioError,
    _agent,
    _array,
    check_edges,
    check_rotations,
    check_separation,
)
from trajopt.scenario.core import Scenario, _warn_if_not_rigid

Array = NDArray[np.float64]


def from_configuration(
    edges: ArrayLike,
    desired_positions: ArrayLike,
    positions: ArrayLike,
    rotations: ArrayLike,
    desired_rotations: ArrayLike | None = None,
    _stacklevel: int = 2,
    warn_rigidity: bool = True,
    **kwargs: Any,
) -> Scenario:
    """Scenario whose desired bearings are read off a desired configuration (eq. (2)).

    A desired configuration that is not infinitesimally bearing rigid is allowed, with one
    :class:`NonRigidWarning` giving the rank and deficit. ``warn_rigidity=False`` skips that
    dense test (O(n^3): for large teams whose rigidity is known otherwise, :func:`sparse_rigid`).

    Parameters
    ----------
    edges : array_like, shape (m, 2)
    desired_positions : array_like, shape (n, 3)
    positions : array_like, shape (n, 3)
        Initial positions.
    rotations : array_like, shape (n, 3, 3)
        Initial attitudes.
    desired_rotations : array_like, shape (n, 3, 3), optional
        Identity when omitted: then ``b*_ij = (p*_i - p*_j) / |p*_i - p*_j|``.
    warn_rigidity : bool
        Test the target's rigidity and warn when it is not rigid.
    **kwargs
        Further :class:`~trajopt.scenario.Scenario` fields (``step``, ``W1``, ``name``, ...).

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        Naming the field, agent or edge at fault.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.scenario import from_configuration
    >>> target = np.array([[0.0, 0, 0], [1, 0, 0], [0, 2, 0.5]])
    >>> e = [(0, 1), (1, 0), (1, 2), (2, 1), (0, 2), (2, 0)]
    >>> s = from_configuration(e, target, target + 0.2, np.stack([np.eye(3)] * 3), step=0.05)
    >>> s.desired_bearings[:2]
    array([[-1.,  0.,  0.],
           [ 1.,  0.,  0.]])
    >>> s.step, s.rigidity().rigid
    (0.05, True)
    """
    dp = _array("desired_positions", desired_positions, (None, 3), row=_agent)
    n = dp.shape[0]
    dr = (
        np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        if desired_rotations is None
        else _array("desired_rotations", desired_rotations, (n, 3, 3), row=_agent)
    )
    e = check_edges(edges, n)
    check_separation("desired_positions", dp, e)
    check_rotations("desired_rotations", dr)
    s = Scenario(
        edges=e,
        desired_bearings=bearings(dp, dr, e),
        positions=positions,
        rotations=rotations,
        desired_positions=dp,
        desired_rotations=dr,
        **kwargs,
    )
    return _warn_if_not_rigid(s, stacklevel=_stacklevel) if warn_rigidity else s


#: The paper's graph (Section V), paper labels 1-2, 2-3, 3-4, 1-5, 5-6, 6-7, 0-based.
PAPER_EDGES: tuple[tuple[int, int], ...] = ((0, 1), (1, 2), (2, 3), (0, 4), (4, 5), (5, 6))
#: Extra edges of :func:`paper_rigid`: every paper edge reversed plus four cross pairs (both
#: directions), chosen greedily to maximise the smallest nonzero singular value of the rigidity
#: matrix at the target (0.21; the 6n - 7 = 35 needed are all there).
RIGID_EXTRA_EDGES: tuple[tuple[int, int], ...] = tuple((j, i) for i, j in PAPER_EDGES) + tuple(
    e for pair in ((3, 6), (1, 5), (0, 3), (0, 6)) for e in (pair, pair[::-1])
)
#: Desired positions of the paper's 7 agents (the paper gives none): two three-agent arms leaving
#: agent 1, out of plane so that the configuration is generic.
PAPER_DESIRED_POSITIONS = np.array(
    [
        [0.0, 0.0, 0.0],
        [1.0, 0.3, 0.4],
        [2.0, -0.2, 1.0],
        [3.0, 0.4, 0.2],
        [0.3, 1.2, -0.8],
        [0.8, 2.1, 0.6],
        [1.5, 2.9, -0.4],
    ]
)
#: Standard deviation of the initial position offsets from the desired positions.
PAPER_POSITION_NOISE = 0.3


def _paper_initial(seed: int) -> tuple[Array, Array]:
    rng = np.random.default_rng(seed)
    pos = PAPER_DESIRED_POSITIONS + PAPER_POSITION_NOISE * rng.standard_normal((7, 3))
    return pos, random_rotation(rng, 7)


def paper(seed: int = 0, **kwargs: Any) -> Scenario:
    """The paper's simulation example (Section V): 7 agents, 6 edges, random initial attitudes.

    Choices the paper leaves out: desired positions :data:`PAPER_DESIRED_POSITIONS`, desired
    attitudes all identity (so ``b*_ij = (p*_i - p*_j)/|p*_i - p*_j|``); initial positions the
    desired ones plus N(0, 0.3^2) per coordinate and Haar-random initial attitudes, both from
    ``numpy.random.default_rng(seed)``; ``step = 0.1``, ``W1 = W2 = 0.01 I``,
    ``|v_k|, |omega_k| <= 1``, 300 steps. The graph is NOT bearing rigid (rank 12 of 35): a
    :class:`NonRigidWarning` says so.

    Parameters
    ----------
    seed : int
        Seed of the initial state.
    **kwargs
        Further :class:`~trajopt.scenario.Scenario` fields, overriding the choices above.

    Returns
    -------
    Scenario

    Examples
    --------
    >>> import warnings
    >>> from trajopt import scenario
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     s = scenario.paper(0)
    >>> s.n, s.m, s.edges[:3].tolist()
    (7, 6, [[0, 1], [1, 2], [2, 3]])
    >>> [w.category.__name__ for w in caught], "rank 12 of 35" in str(caught[0].message)
    (['NonRigidWarning'], True)
    """
    pos, rot = _paper_initial(seed)
    return from_configuration(
        PAPER_EDGES,
        PAPER_DESIRED_POSITIONS,
        pos,
        rot,
        name="paper",
        seed=seed,
        _stacklevel=3,
        **kwargs,
    )


def paper_rigid(seed: int = 0, **kwargs: Any) -> Scenario:
    """:func:`paper` with :data:`RIGID_EXTRA_EDGES` added: 20 edges, infinitesimally rigid.

    The same agents, desired formation and initial state as :func:`paper` for the same seed;
    the extra edges make the target unique up to the trivial motions.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt import scenario
    >>> s = scenario.paper_rigid(0)
    >>> rep = s.rigidity()
    >>> s.m, rep.rank, rep.required
    (20, 35, 35)
    >>> round(float(rep.singular_values[rep.rank - 1]), 2)  # the smallest nonzero one
    0.21
    """
    pos, rot = _paper_initial(seed)
    edges = PAPER_EDGES + RIGID_EXTRA_EDGES
    return from_configuration(
        edges,
        PAPER_DESIRED_POSITIONS,
        pos,
        rot,
        name="paper-rigid",
        seed=seed,
        _stacklevel=3,
        **kwargs,
    )


def rigid_graph(desired_positions: Array, degree: int, rng: np.random.Generator) -> list:
    """A sparse symmetric graph on generic points: each agent measures its ``degree`` nearest
    neighbours (and is measured back); random extra edges are added until rigid.

    Rigidity is tested at identity attitudes: for a symmetric graph the rank of the rigidity
    matrix does not depend on the attitudes.

    Returns
    -------
    list of (int, int)
        Directed edges, each pair in both directions.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.formation import is_infinitesimally_rigid
    >>> from trajopt.scenario import rigid_graph
    >>> rng = np.random.default_rng(0)
    >>> p = rng.random((6, 3))
    >>> e = rigid_graph(p, 2, rng)
    >>> is_infinitesimally_rigid(p, np.stack([np.eye(3)] * 6), e), set(e) == {(j, i) for i, j in e}
    (True, True)
    """
    n = len(desired_positions)
    d = np.linalg.norm(desired_positions[:, None] - desired_positions[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    k = min(degree, n - 1)
    pairs: set[tuple[int, int]] = set()
    for i in range(n):
        for j in np.argsort(d[i])[:k]:
            pairs.add((min(i, int(j)), max(i, int(j))))
    R = np.broadcast_to(np.eye(3), (n, 3, 3))

    def edges_of(pairs_: set) -> list:
        return [e for i, j in sorted(pairs_) for e in ((i, j), (j, i))]

    while not rigidity_report(desired_positions, R, edges_of(pairs)).rigid:
        i, j = rng.choice(n, size=2, replace=False)
        pairs.add((min(int(i), int(j)), max(int(i), int(j))))
    return edges_of(pairs)


def random_rigid(
    n: int,
    seed: int = 0,
    degree: int = 3,
    spread: float = 3.0,
    **kwargs: Any,
) -> Scenario:
    """A generic rigid target with random initial positions and attitudes.

    Desired positions uniform in ``[0, spread]^3``, desired attitudes Haar-random, a symmetric
    graph from :func:`rigid_graph`; initial positions uniform in the same cube and initial
    attitudes Haar-random, all from ``numpy.random.default_rng(seed)``.

    Parameters
    ----------
    n : int, >= 3
    seed : int
    degree : int
        Nearest neighbours each agent measures before random edges are added.
    spread : float
        Side of the cube.
    **kwargs
        Further :class:`~trajopt.scenario.Scenario` fields.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        If ``n`` is not an integer >= 3.

    Examples
    --------
    >>> from trajopt import scenario
    >>> s = scenario.random_rigid(5, seed=1)
    >>> s.name, s.n, s.rigidity().rigid
    ('random-rigid-5', 5, True)
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 3:
        raise ScenarioError(f"random_rigid: n must be an integer >= 3, got {n!r}")
    rng = np.random.default_rng(seed)
    dp = spread * rng.random((n, 3))
    dr = random_rotation(rng, n)
    edges = rigid_graph(dp, degree, rng)
    pos = spread * rng.random((n, 3))
    rot = random_rotation(rng, n)
    kwargs.setdefault("name", f"random-rigid-{n}")
    return from_configuration(
        edges, dp, pos, rot, desired_rotations=dr, seed=seed, _stacklevel=3, **kwargs
    )


#: The fixed built-in scenarios by name (``random-rigid-N`` is parsed by :func:`check_name`).
BUILTINS = {"paper": paper, "paper-rigid": paper_rigid}


#: Largest team of the built-in ``random-rigid-N`` names (its dense rigidity test is O(n^3)).
RANDOM_RIGID_MAX_AGENTS = 200


def _cut(text: str, limit: int = 40) -> str:
    """``text`` for a message: at most ``limit`` characters, a cut marked by an ellipsis."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_name(name: str) -> int | None:
    """Validate a built-in scenario name without building it: ``None`` for a fixed scenario
    (``paper``, ``paper-rigid``), N for ``random-rigid-N``; :class:`ScenarioError` otherwise (the
    one parser of these names: :func:`named` and the sweep configuration both use it).

    Examples
    --------
    >>> from trajopt.scenario import check_name
    >>> check_name("paper-rigid") is None, check_name("random-rigid-12")
    (True, 12)
    >>> check_name("random-rigid-2")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    trajopt.scenario.checks.ScenarioError: scenario 'random-rigid-2': N must be in 3..200 ...
    """
    if name in BUILTINS:
        return None
    if name.startswith("random-rigid-"):
        digits = name.removeprefix("random-rigid-")
        if not (digits.isascii() and digits.isdigit()):  # int() also reads other scripts' digits
            raise ScenarioError(f"unknown scenario '{_cut(name)}'")
        n = int(digits) if len(digits) <= 6 else RANDOM_RIGID_MAX_AGENTS + 1  # no 5000-digit int
        if not 3 <= n <= RANDOM_RIGID_MAX_AGENTS:
            # random_rigid's dense rigidity test grows like n^3 (docs/formulation.md section 5)
            raise ScenarioError(
                f"scenario '{_cut(name)}': N must be in 3..{RANDOM_RIGID_MAX_AGENTS} (for larger "
                "teams use trajopt.scenario.sparse_rigid)"
            )
        return n
    raise ScenarioError(
        f"unknown scenario '{_cut(name)}' (choose paper, paper-rigid, random-rigid-N or a .toml "
        "file)"
    )


def named(name: str, seed: int = 0) -> Scenario:
    """A built-in scenario by name (``paper``, ``paper-rigid``, ``random-rigid-N``).

    Examples
    --------
    >>> from trajopt import scenario
    >>> s = scenario.named("random-rigid-6", seed=2)
    >>> s.n, s.seed, s.name
    (6, 2, 'random-rigid-6')
    """
    n = check_name(name)
    return BUILTINS[name](seed) if n is None else random_rigid(n, seed)


def sparse_rigid(
    n: int, seed: int = 0, degree: int = 5, check: bool = True
) -> tuple[Scenario, dict[str, Any]]:
    """A random rigid target on a sparse symmetric graph, for any team size.

    Desired positions uniform in a cube of side ``3 (n / 7)^(1/3)`` (the density of
    :func:`random_rigid` at 7 agents, kept as n grows), Haar-random desired
    attitudes; every agent measures its ``degree`` nearest neighbours and is measured back (a
    symmetric k-nearest-neighbour graph has between ``degree`` and ``2 degree`` measured
    bearings per agent, about ``1.2 degree`` in practice); initial positions and attitudes
    uniform and Haar-random like :func:`random_rigid`. If the graph is not rigid
    (:func:`~trajopt.formation.sparse_rigidity`), the degree is raised by one until it is.

    :func:`random_rigid` adds random edges one at a time with a dense rigidity test each time
    (cubic in n); this builder needs one sparse test and builds the Scenario with
    :func:`from_configuration` without its dense rigidity warning (``warn_rigidity=False``).
    Used by the scaling benchmark.

    Parameters
    ----------
    n : int, >= 3
    seed : int
    degree : int
        Nearest neighbours each agent measures (raised until rigid).
    check : bool
        Test rigidity (one sparse eigenvalue problem); without it ``rigid`` is ``None``.

    Returns
    -------
    scenario : Scenario
    info : dict
        The graph's ``degree``, ``measured_per_agent`` and the result of
        :func:`~trajopt.formation.sparse_rigidity`.

    Raises
    ------
    ScenarioError
        If ``n`` is not an integer >= 3.

    Examples
    --------
    >>> from trajopt import scenario
    >>> s, info = scenario.sparse_rigid(30, seed=0)
    >>> s.n, info["rigid"], info["degree"], 5 <= info["measured_per_agent"] <= 10
    (30, True, 5, True)
    """
    from scipy.spatial import cKDTree

    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 3:
        raise ScenarioError(f"sparse_rigid: n must be an integer >= 3, got {n!r}")
    rng = np.random.default_rng(seed)
    side = 3.0 * (n / 7.0) ** (1.0 / 3.0)
    dp = side * rng.random((n, 3))
    dr = random_rotation(rng, n)
    pos = side * rng.random((n, 3))
    rot = random_rotation(rng, n)
    tree = cKDTree(dp)
    rig: dict[str, Any] = {"rigid": None}
    k = min(degree, n - 1)
    while True:
        _, idx = tree.query(dp, k=k + 1)
        pairs = {(min(i, int(j)), max(i, int(j))) for i in range(n) for j in idx[i, 1:]}
        edges = np.array([e for i, j in sorted(pairs) for e in ((i, j), (j, i))], dtype=int)
        if check:
            rig = sparse_rigidity(dp, dr, edges)
        if not check or rig["rigid"] or k >= n - 1:
            break
        k += 1
    sc = from_configuration(
        edges, dp, pos, rot, dr, warn_rigidity=False, seed=seed, name=f"sparse-rigid-{n}"
    )
    return sc, {"degree": k, "measured_per_agent": len(edges) / n, **rig}


__all__ = [
    "BUILTINS",
    "PAPER_DESIRED_POSITIONS",
    "PAPER_EDGES",
    "PAPER_POSITION_NOISE",
    "RANDOM_RIGID_MAX_AGENTS",
    "RIGID_EXTRA_EDGES",
    "check_name",
    "from_configuration",
    "named",
    "paper",
    "paper_rigid",
    "random_rigid",
    "rigid_graph",
    "sparse_rigid",
]
