"""Numerical solvers that know nothing of formations: the batched stage-wise conic QP solver
(:mod:`trajopt.solvers.ocp_ipm`)."""

from __future__ import annotations

from trajopt.solvers._jit import drop_stale_cache

drop_stale_cache()

from trajopt.solvers.ocp_ipm import (  # noqa: E402  (after the cache check)
    OCPProblem,
    OCPSettings,
    OCPSolution,
    smat,
    solve_ocp,
    svec,
)

__all__ = ["OCPProblem", "OCPSettings", "OCPSolution", "smat", "solve_ocp", "svec"]
