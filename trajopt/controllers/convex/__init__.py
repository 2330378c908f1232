"""Convex controllers in the lifted space (paper Section IV): :class:`ConvexMPC` and the paper's
per-step law :class:`GreedyRelaxation`.

Layout: :mod:`.model` (the convex model and a step's data), :mod:`.backend` (the interface to the
code that holds and solves the program, and the registry of named backends),
:mod:`.clarabel_backend` and :mod:`.cvxpy_backend` (the two built-in backends), :mod:`.mpc`
(the controller and its retry loop) and :mod:`.greedy`.
"""

from __future__ import annotations

from trajopt.controllers.convex.backend import (
    Attempt,
    Backend,
    backend_names,
    make_backend,
    register_backend,
    unregister_backend,
)
from trajopt.controllers.convex.greedy import GreedyRelaxation
from trajopt.controllers.convex.model import (
    SEPARATION_PENALTY,
    Plan,
    ProgramSpec,
    StepData,
    bearing_model_data,
    nominal_rollout,
)
from trajopt.controllers.convex.mpc import (
    CLARABEL_SETTINGS,
    FAER_MIN_H,
    FAER_MIN_NH,
    RETRY_SETTINGS,
    ConvexMPC,
    linear_solver_settings,
)

__all__ = [
    "CLARABEL_SETTINGS",
    "FAER_MIN_H",
    "FAER_MIN_NH",
    "RETRY_SETTINGS",
    "SEPARATION_PENALTY",
    "Attempt",
    "Backend",
    "ConvexMPC",
    "GreedyRelaxation",
    "Plan",
    "ProgramSpec",
    "StepData",
    "backend_names",
    "bearing_model_data",
    "linear_solver_settings",
    "make_backend",
    "nominal_rollout",
    "register_backend",
    "unregister_backend",
]
