"""The decentralized convex MPC (issue 14): each agent solves ConvexMPC's step program restricted
to its own variables, from its neighbours' messages, coordinated by damped Jacobi or Gauss-Seidel
sweeps.

Layout: :mod:`.program` (one agent's program in stage form), :mod:`.solvers` (batch solvers of
agent programs and their registry), :mod:`.group` (the agent-side computation for a group of
agents), :mod:`.mpc` (the controller: message routing and coordination), :mod:`.distributed`
(groups on Dask workers) and :mod:`.bench` (the measurements ``trajopt bench`` reports).
"""

from __future__ import annotations

from trajopt.controllers.decentralized.mpc import (
    COORDINATIONS,
    DecentralizedMPC,
    colour_classes,
    partition_agents,
)
from trajopt.controllers.decentralized.solvers import (
    agent_solver_names,
    make_agent_solver,
    register_agent_solver,
    unregister_agent_solver,
)

__all__ = [
    "COORDINATIONS",
    "DecentralizedMPC",
    "agent_solver_names",
    "colour_classes",
    "make_agent_solver",
    "partition_agents",
    "register_agent_solver",
    "unregister_agent_solver",
]
