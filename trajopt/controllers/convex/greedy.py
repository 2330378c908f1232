"""GreedyRelaxation: the paper's per-step convex law (eq. (19)) as a one-stage ConvexMPC."""

from __future__ import annotations

from typing import Any, Literal

from trajopt.controllers.convex.mpc import ConvexMPC


class GreedyRelaxation(ConvexMPC):
    """The paper's per-step convex law (eq. (19)), read faithfully and made well posed.

    One convex program per step over one stage and all agents (eq. (19) sums over every edge), in
    the lifted space ``Z_i >= 0, tr Z_i = 1``: maximise the alignment
    ``sum_ij <A^dagger(pbar_ij b*_ij^T), Z_i>`` minus the energy (the printed ``+`` before the
    energy terms is read as ``-``: eq. (17) is minimised), with the first-order body-frame step
    ``R(k+1) = R(k)(I + eps hat(omega))`` imposed on its tangent part (the printed
    ``Z(k+1) = Z(k) + eps A^dagger(hat(omega))`` is infeasible for almost every ``omega != 0``).
    The printed law has no position term besides the energy, so it would never move the agents
    (``v = 0`` is optimal); the Gauss-Newton bearing model in the positions is added, with its
    attitude coupling. The result is ``ConvexMPC(horizon=1, alignment_margin=1)`` without a
    terminal cost: the paper's alignment term as printed (``docs/formulation.md`` section 9 lists
    each deviation from eq. (19)).

    Parameters
    ----------
    bearing_model, coupling, solver_options, backend
        As for :class:`ConvexMPC`.

    Examples
    --------
    >>> from trajopt import scenario as S
    >>> from trajopt.simulate import simulate
    >>> tr = simulate(S.paper_rigid(0), GreedyRelaxation(), steps=3)
    >>> set(tr.status) == {"optimal"}, bool(tr.bearing_error[-1] < tr.bearing_error[0])
    (True, True)
    """

    name = "greedy"

    def __init__(
        self,
        bearing_model: Literal["coupled", "joint", "split"] = "coupled",
        coupling: Literal["joint", "agent"] = "joint",
        solver_options: dict[str, Any] | None = None,
        backend: str = "fast",
    ) -> None:
        super().__init__(
            horizon=1,
            terminal=None,
            coupling=coupling,
            bearing_model=bearing_model,
            solver_options=solver_options,
            backend=backend,
            alignment_margin=1.0,
        )


__all__ = ["GreedyRelaxation"]
