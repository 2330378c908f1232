"""Numerical solvers that know nothing of formations: the batched stage-wise conic QP solver
(:mod:`trajopt.solvers.ocp_ipm`)."""

from __future__ import annotations

from trajopt.solvers.ocp_ipm import (
    OCPProblem,
    OCPSettings,
    OCPSolution,
    smat,
    solve_ocp,
    svec,
)

__all__ = ["OCPProblem", "OCPSettings", "OCPSolution", "smat", "solve_ocp", "svec"]
