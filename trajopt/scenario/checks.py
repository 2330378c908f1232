"""Scenario validation: the limits, the error and warning types, and the checks that name the
item at fault (``agent K``, ``edge (I, J)``, the key).

Every check raises :class:`ScenarioError` (an :class:`~trajopt.errors.InputError`, so a
``ValueError``) with a message that starts with the item's name; tolerances are relative where a
scale could change the verdict, so a formation validates independently of its units.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import InputError
from trajopt.formation import as_edges, bearings, relative_directions

Array = NDArray[np.float64]

#: Tolerance on ``|R^T R - I|_F`` and ``|det R - 1|`` for a matrix to count as a rotation.
SO3_TOL = 1e-6
#: Tolerance on ``| |b| - 1 |`` for a desired bearing.
UNIT_TOL = 1e-6
#: Default input weights ``W1 = W2 = DEFAULT_WEIGHT * I`` (eq. (17)); the paper gives none. With
#: ``eps = 0.1`` a weight of 1 makes a one-step law move by ``eps * gradient`` only (thousands of
#: steps to converge); 0.01 balances one step's progress against its energy.
DEFAULT_WEIGHT = 0.01


class ScenarioError(InputError):
    """Invalid scenario data; the message names the item at fault.

    Examples
    --------
    >>> from trajopt.errors import InputError
    >>> from trajopt.scenario import ScenarioError
    >>> issubclass(ScenarioError, InputError), issubclass(ScenarioError, ValueError)
    (True, True)
    """


#: Largest step budget a scenario, a sweep or the simulator accepts (a run of that length stores
#: ~10^9 numbers per agent).
MAX_STEPS = 10**8
#: Largest sampling step ``eps``: beyond it ``eps * v`` overflows long before the bounds matter.
MAX_STEP = 1e6
#: Largest MPC horizon (controllers, command line, sweeps): an NLP or conic program of 10^3
#: stages is already minutes per step, and far larger ones exhaust memory while being built.
MAX_HORIZON = 1000


def check_horizon(horizon: object, what: str = "horizon") -> int:
    """``horizon`` as an ``int`` in ``1..MAX_HORIZON`` (any integer type), else InputError
    naming ``what``.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.scenario import check_horizon
    >>> check_horizon(np.int64(10))
    10
    >>> check_horizon(0, "--horizon")
    Traceback (most recent call last):
    ...
    trajopt.errors.InputError: --horizon must be an integer >= 1, got 0
    """
    if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
        raise InputError(f"{what} must be an integer >= 1, got {horizon!r}")
    if horizon > MAX_HORIZON:
        raise InputError(f"{what} must be at most {MAX_HORIZON}, got {str(horizon)[:20]}")
    return int(horizon)


class NonRigidWarning(UserWarning):
    """The desired formation is not infinitesimally bearing rigid: the target is not unique.

    Issued once by the builders (:func:`~trajopt.scenario.paper` does), with the rank and the
    deficit; the scenario is still valid, but zero bearing error does not fix the shape.

    Examples
    --------
    A caller who knows may silence it:

    >>> import warnings
    >>> from trajopt import scenario
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("error")  # any other warning would fail here
    ...     warnings.simplefilter("ignore", scenario.NonRigidWarning)
    ...     s = scenario.paper(0)
    >>> s.rigidity().deficit
    23
    """


class UnrealisedBearingsWarning(UserWarning):
    """No configuration producing the desired bearings was found (they may be inconsistent, and
    then no controller brings the bearing error to zero); see :mod:`trajopt.realisation`.

    Examples
    --------
    A triangle in which agent 0 claims to see agent 1 where agent 2 is:

    >>> import warnings
    >>> import numpy as np
    >>> from trajopt import formation, scenario
    >>> p, I3 = np.array([[0.0, 0, 0], [1, 0, 0], [0.2, 0.9, 0.3]]), np.stack([np.eye(3)] * 3)
    >>> e = [(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)]
    >>> b = formation.bearings(p, I3, e)
    >>> b[0] = b[1]
    >>> d = {"edges": e, "desired_bearings": b.tolist(), "positions": (p + 0.3).tolist(),
    ...      "rotations": I3.tolist()}
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     s = scenario.from_dict(d)
    >>> [w.category.__name__ for w in caught]
    ['UnrealisedBearingsWarning']
    """


def _array(
    name: str,
    value: Any,
    shape: tuple[int | None, ...],
    row: Callable[[int], str] | None = None,
) -> Array:
    """``value`` as a finite float array of ``shape`` (``None``: any length), else a
    ScenarioError naming ``name`` and, through ``row``, the agent or edge of the bad row."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:  # OverflowError: a 400-digit integer
        raise ScenarioError(f"{name}: expected numbers of shape {_fmt(shape)} ({exc})") from None
    if a.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, a.shape, strict=False)
    ):
        raise ScenarioError(f"{name}: expected shape {_fmt(shape)}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = tuple(int(x) for x in np.argwhere(~np.isfinite(a))[0])
        where = f" ({row(bad[0])})" if row is not None else ""
        raise ScenarioError(f"{name}: non-finite value at index {bad}{where}")
    return a


def _agent(k: int) -> str:
    """How an error names row ``k`` of a per-agent array."""
    return f"agent {k}"


def _edge_of(edges: NDArray[np.int_]) -> Callable[[int], str]:
    """How an error names row ``k`` of a per-edge array."""
    return lambda k: f"edge ({edges[k, 0]}, {edges[k, 1]})"


def _fmt(shape: tuple[int | None, ...]) -> str:
    return "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"


def check_rotations(name: str, R: Array, tol: float = SO3_TOL) -> None:
    """Raise naming ``agent K`` when ``R[K]`` is not in SO(3) within ``tol``.

    Parameters
    ----------
    name : str
        The item's name for the message (``"rotations"``, ``"desired_rotations"``).
    R : ndarray, shape (n, 3, 3)
    tol : float
        Tolerance on ``|R^T R - I|_F`` and on ``|det R - 1|``.

    Raises
    ------
    ScenarioError
        Saying whether the matrix is a reflection or not a rotation at all.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.scenario import ScenarioError, check_rotations
    >>> try:
    ...     check_rotations("rotations", np.stack([np.eye(3), np.diag([1.0, 1.0, -1.0])]))
    ... except ScenarioError as exc:
    ...     print(exc)
    rotations: agent 1 is a reflection (|R^T R - I| = 0, det = -1; tolerance 1e-06)
    """
    for k, Rk in enumerate(R):
        with np.errstate(over="ignore", invalid="ignore"):  # 1e200 entries: our error, not numpy's
            orth = float(np.linalg.norm(Rk.T @ Rk - np.eye(3)))
            det = float(np.linalg.det(Rk))
        if orth > tol or abs(det - 1.0) > tol:
            kind = "a reflection" if det < 0 else "not a rotation"
            raise ScenarioError(
                f"{name}: agent {k} is {kind} (|R^T R - I| = {orth:.3g}, det = {det:.6g}; "
                f"tolerance {tol:g})"
            )


#: Largest entry of a weight matrix, an overflow guard only: beyond it the energy
#: ``eps/2 v^T W v`` of eq. (17) overflows to inf. The controllers degrade far below it (their
#: failures are recorded per step; ``docs/reliability.md``).
MAX_WEIGHT = 1e100


def check_spd(name: str, W: Array) -> None:
    """Raise unless ``W`` is symmetric positive definite with entries at most
    :data:`MAX_WEIGHT` (tests on ``W / max|W|``, so the verdict does not depend on the units of
    the weight).

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.scenario import check_spd
    >>> check_spd("W1", 1e-300 * np.eye(3))  # tiny but positive definite: fine
    >>> check_spd("W1", np.diag([1.0, -1.0, 1.0]))
    Traceback (most recent call last):
    ...
    trajopt.scenario.checks.ScenarioError: W1: weight matrix is not positive definite (min eig -1)
    """
    scale = float(np.abs(W).max())
    if scale == 0:
        raise ScenarioError(f"{name}: weight matrix is not positive definite (W = 0)")
    Wn = W / scale
    asym = float(np.abs(Wn - Wn.T).max())
    if asym > 1e-12:
        raise ScenarioError(
            f"{name}: weight matrix is not symmetric (max |W - W^T| / max |W| = {asym:.3g})"
        )
    eig = np.linalg.eigvalsh(0.5 * (Wn + Wn.T))
    if eig[0] <= 0:
        raise ScenarioError(
            f"{name}: weight matrix is not positive definite (min eig {eig[0] * scale:.3g})"
        )
    if scale > MAX_WEIGHT:
        raise ScenarioError(
            f"{name}: weight matrix entries must be at most {MAX_WEIGHT:g} (got {scale:.3g}; "
            "rescale the cost)"
        )


def check_edges(edges: Any, n: int) -> NDArray[np.int_]:
    """Edges ``(m, 2)`` of agent indices in ``0..n-1``; no self-loops, no duplicates, at least one.

    Examples
    --------
    >>> from trajopt.scenario import check_edges
    >>> check_edges([(0, 1), (1, 0)], 2)
    array([[0, 1],
           [1, 0]])
    >>> check_edges([(0, 1), (1, 1)], 2)
    Traceback (most recent call last):
    ...
    trajopt.scenario.checks.ScenarioError: edge (1, 1): self-loop
    """
    try:
        e = as_edges(edges)
    except (ValueError, TypeError) as exc:
        raise ScenarioError(f"edges: {exc}") from None
    seen: set[tuple[int, int]] = set()
    for i, j in e.tolist():
        for a in (i, j):
            if a < 0 or a >= n:
                raise ScenarioError(f"edge ({i}, {j}): agent {a} out of range 0..{n - 1}")
        if i == j:
            raise ScenarioError(f"edge ({i}, {j}): self-loop")
        if (i, j) in seen:
            raise ScenarioError(f"edge ({i}, {j}): duplicate")
        seen.add((i, j))
    if len(e) == 0:
        raise ScenarioError("edges: a scenario needs at least one edge")
    return e


#: Relative tolerance of the coincidence test: two agents closer than ``COINCIDENT_RTOL *
#: max|p|`` are at one point to within the rounding of the coordinates (relative, so a formation
#: validates or not independently of its scale).
COINCIDENT_RTOL = 1e-9
#: Edge lengths must lie in this range: squares of shorter or longer ones underflow or overflow
#: in ``|p_i - p_j| = sqrt(sum d^2)``.
LENGTH_RANGE = (1e-150, 1e150)


def check_separation(name: str, positions: Array, edges: NDArray[np.int_]) -> None:
    """Raise naming the edge whose two agents coincide (no bearing is defined) or whose length
    is outside :data:`LENGTH_RANGE`.

    Coincidence is relative: closer than ``COINCIDENT_RTOL * max|p|``.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.scenario import check_separation
    >>> p = np.array([[0.0, 0, 0], [1, 0, 0], [1, 0, 1e-12]])
    >>> check_separation("positions", p, np.array([(0, 1), (1, 2)]))
    Traceback (most recent call last):
    ...
    trajopt.scenario.checks.ScenarioError: positions: edge (1, 2) joins coincident agents 1 and 2
    """
    with np.errstate(over="ignore", invalid="ignore"):  # 1e200 entries: our error, not numpy's
        _, dist = relative_directions(positions, edges)
    scale = float(np.abs(positions).max())
    lo, hi = LENGTH_RANGE
    for (i, j), d in zip(edges.tolist(), dist, strict=True):
        if not (d > COINCIDENT_RTOL * scale and d >= lo):
            raise ScenarioError(f"{name}: edge ({i}, {j}) joins coincident agents {i} and {j}")
        if not d <= hi:
            raise ScenarioError(
                f"{name}: edge ({i}, {j}) has length {d:.3g}, beyond {hi:g} (overflows)"
            )


def check_distinct(name: str, positions: Array) -> None:
    """Raise naming two agents at one point even when no edge joins them: two bodies cannot
    share a point, and controllers that keep every pair apart (ConvexMPC) need a direction.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.scenario import check_distinct
    >>> check_distinct("positions", np.array([[0.0, 0, 0], [1, 0, 0], [0, 0, 0]]))
    Traceback (most recent call last):
    ...
    trajopt.scenario.checks.ScenarioError: positions: agents 0 and 2 coincide (distance 0)
    """
    n = len(positions)
    i, j = np.triu_indices(n, 1)
    d = np.linalg.norm(positions[i] - positions[j], axis=-1)
    tol = max(COINCIDENT_RTOL * float(np.abs(positions).max()), LENGTH_RANGE[0])
    bad = np.nonzero(~(d > tol))[0]
    if bad.size:
        a, b = int(i[bad[0]]), int(j[bad[0]])
        raise ScenarioError(f"{name}: agents {a} and {b} coincide (distance {d[bad[0]]:.3g})")


def check_consistent_target(
    bearings_: Array, positions: Array, rotations: Array, edges: NDArray[np.int_]
) -> None:
    """Raise naming the first edge whose desired bearing is not the bearing of the desired
    configuration (eq. (2)), beyond :data:`UNIT_TOL`.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.scenario import check_consistent_target
    >>> p, R = np.array([[0.0, 0, 0], [1, 0, 0]]), np.stack([np.eye(3)] * 2)
    >>> e = np.array([(0, 1), (1, 0)])
    >>> check_consistent_target(np.array([[-1.0, 0, 0], [1, 0, 0]]), p, R, e)  # consistent
    >>> check_consistent_target(np.array([[-1.0, 0, 0], [0, 1, 0]]), p, R, e)
    ... # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    trajopt.scenario.checks.ScenarioError: desired_bearings: edge (1, 0) differs ... by 1.41 ...
    """
    b = bearings(positions, rotations, edges)
    err = np.linalg.norm(b - bearings_, axis=1)
    bad = np.nonzero(~(err <= UNIT_TOL))[0]
    if bad.size:
        i, j = edges[bad[0]].tolist()
        raise ScenarioError(
            f"desired_bearings: edge ({i}, {j}) differs from the bearing of desired_positions "
            f"by {err[bad[0]]:.3g} (tolerance {UNIT_TOL:g})"
        )


__all__ = [
    "COINCIDENT_RTOL",
    "DEFAULT_WEIGHT",
    "LENGTH_RANGE",
    "MAX_HORIZON",
    "MAX_STEP",
    "MAX_STEPS",
    "MAX_WEIGHT",
    "SO3_TOL",
    "UNIT_TOL",
    "NonRigidWarning",
    "ScenarioError",
    "UnrealisedBearingsWarning",
    "check_consistent_target",
    "check_distinct",
    "check_edges",
    "check_horizon",
    "check_rotations",
    "check_separation",
    "check_spd",
]
