"""The interface between :class:`~trajopt.controllers.convex.ConvexMPC` and the code that holds and
solves its convex program, and the registry of named backends.

A backend is built from a :class:`~.model.ProgramSpec` (once per scenario structure) and then,
at every step, filled with a :class:`~.model.StepData` and solved with Clarabel settings. The
controller's retry loop, fallback and tightness measures are written once against this protocol;
no code asks which backend it holds. Two are built in: ``"fast"`` (alias ``"clarabel"``, the
program assembled directly in Clarabel's standard form, :mod:`.clarabel_backend`) and
``"cvxpy"`` (the DPP cvxpy reference, :mod:`.cvxpy_backend`). Another one plugs in with
:func:`register_backend`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import scipy.sparse as sp

from trajopt.controllers.convex.model import Plan, ProgramSpec, StepData
from trajopt.errors import InputError

#: Clarabel's status word -> the solver-independent status the controller reports (cvxpy's words,
#: as cvxpy's Clarabel interface maps them).
STATUS_MAP = {
    "Solved": "optimal",
    "AlmostSolved": "optimal_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded_inaccurate",
    "MaxIterations": "user_limit",
    "MaxTime": "user_limit",
    "NumericalError": "solver_error",
    "InsufficientProgress": "solver_error",
    "Unsolved": "solver_error",
}
#: Statuses whose solution is used (``optimal_inaccurate``: converged to about 1e-7).
USABLE = ("optimal", "optimal_inaccurate")


def status_word(status: object) -> str:
    """Clarabel's status word (``"Solved"``, ``"AlmostSolved"``, ...) of a solution's status."""
    return str(status).split(".")[-1]


@dataclass(frozen=True)
class Attempt:
    """One solve of a filled program.

    ``status``: one of :data:`STATUS_MAP`'s values (``"solver_error"`` also for an exception
    inside the solver); ``solver_word``: Clarabel's own word (``None`` if it returned none);
    ``plan`` and ``objective``: the solution and its objective when ``status`` is in
    :data:`USABLE`, else ``None``; ``iterations`` (-1: unknown); ``solve_time`` (s, inside the
    solver); ``error``: the exception's message, if one was raised.
    """

    status: str
    solver_word: str | None
    iterations: int = -1
    solve_time: float = float("nan")
    plan: Plan | None = None
    objective: float | None = None
    error: str | None = None

    @property
    def usable(self) -> bool:
        """True when the solution is used (:data:`USABLE`)."""
        return self.status in USABLE and self.plan is not None


@runtime_checkable
class Backend(Protocol):
    """What ConvexMPC needs from a backend.

    * :meth:`fill` sets one step's numbers (the structure is fixed by the spec);
    * :meth:`solve` solves with Clarabel settings (names of ``clarabel.DefaultSettings``) and
      returns an :class:`Attempt`; it may raise, and the caller records that as a failed attempt;
    * :meth:`objective` and :meth:`violations` evaluate any point of the filled program (the
      cross-checks between backends, and the rounding gap of the tightness measures);
    * :meth:`kkt_matrix` gives the sparsity pattern of the KKT system the solver factorises, or
      ``None`` when the backend does not own one.
    """

    spec: ProgramSpec

    def fill(self, data: StepData) -> None: ...

    def solve(self, settings: Mapping[str, Any]) -> Attempt: ...

    def objective(self, plan: Plan) -> float: ...

    def violations(self, plan: Plan) -> dict[str, float]: ...

    def kkt_matrix(self) -> sp.csc_matrix | None: ...


Factory = Callable[[ProgramSpec], Backend]
_REGISTRY: dict[str, Factory | str] = {
    "fast": "trajopt.controllers.convex.clarabel_backend:ClarabelBackend",
    "clarabel": "trajopt.controllers.convex.clarabel_backend:ClarabelBackend",
    "cvxpy": "trajopt.controllers.convex.cvxpy_backend:CvxpyBackend",
}


def register_backend(name: str, factory: Factory, replace: bool = False) -> None:
    """Make ``ConvexMPC(backend=name)`` build its program with ``factory(spec)``.

    ``factory`` takes a :class:`~.model.ProgramSpec` and returns an object implementing
    :class:`Backend`. An existing name is refused unless ``replace``.
    """
    if not isinstance(name, str) or not name:
        raise InputError(f"backend name must be a non-empty string, got {name!r}")
    if name in _REGISTRY and not replace:
        raise InputError(f"backend {name!r} is already registered (pass replace=True)")
    if not callable(factory):
        raise InputError(f"backend {name!r}: factory must be callable, got {factory!r}")
    _REGISTRY[name] = factory


def unregister_backend(name: str) -> None:
    """Remove a backend registered with :func:`register_backend`."""
    _REGISTRY.pop(name, None)


def backend_names() -> tuple[str, ...]:
    """The registered backend names."""
    return tuple(_REGISTRY)


def check_backend(name: object) -> str:
    """``name`` if it is a registered backend, else an :class:`InputError` listing them."""
    if not isinstance(name, str) or name not in _REGISTRY:
        raise InputError(f"backend must be one of {', '.join(map(repr, _REGISTRY))}, got {name!r}")
    return name


def make_backend(name: str, spec: ProgramSpec) -> Backend:
    """Build the program of ``spec`` with the backend registered as ``name``."""
    factory = _REGISTRY[check_backend(name)]
    if isinstance(factory, str):  # built-ins load their solver stack only when used
        module, attr = factory.split(":")
        factory = getattr(importlib.import_module(module), attr)
    return factory(spec)


__all__ = [
    "STATUS_MAP",
    "USABLE",
    "Attempt",
    "Backend",
    "backend_names",
    "check_backend",
    "make_backend",
    "register_backend",
    "status_word",
    "unregister_backend",
]
