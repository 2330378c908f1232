"""Controllers on one interface (:class:`trajopt.simulate.Controller`).

Every controller returns body-frame inputs only; the simulator owns the plant. Per-step ``info``
keys shared by all optimisation-based controllers: ``status`` ("optimal" on success, else the
solver's own word), ``iterations``, ``solver_time`` (s, inside the solver) and ``objective``.
"""

from __future__ import annotations

import inspect
from typing import Any

from trajopt.controllers.gradient import BearingGradient
from trajopt.errors import InputError
from trajopt.scenario import check_horizon

__all__ = [
    "BearingGradient",
    "ConvexMPC",
    "DecentralizedMPC",
    "GreedyRelaxation",
    "IpoptMPC",
    "LQRBaseline",
    "CONTROLLERS",
    "make_controller",
]

#: Command-line names of the controllers.
CONTROLLERS = ("greedy", "mpc", "ipopt", "gradient", "lqr", "dmpc")


def __getattr__(name: str) -> Any:
    # heavy solver stacks (cvxpy, casadi, control) load only when a controller needs them
    if name in ("ConvexMPC", "GreedyRelaxation"):
        from trajopt.controllers import convex

        return getattr(convex, name)
    if name == "DecentralizedMPC":
        from trajopt.controllers.decentralized import DecentralizedMPC

        return DecentralizedMPC
    if name == "IpoptMPC":
        from trajopt.controllers.ipopt import IpoptMPC

        return IpoptMPC
    if name == "LQRBaseline":
        from trajopt.controllers.lqr import LQRBaseline

        return LQRBaseline
    raise AttributeError(f"module 'trajopt.controllers' has no attribute {name!r}")


def make_controller(name: str, horizon: int | None = None, **options: Any):
    """A controller by its command-line name; ``horizon`` applies to ``mpc``, ``ipopt`` and
    ``dmpc``.

    ``horizon`` may be any integer type (``int``, ``numpy.int64``, ...). An option the
    controller does not take raises ``ValueError`` naming the controller and the option.
    """
    if name not in CONTROLLERS:
        raise InputError(f"unknown controller '{name}' (choose {', '.join(CONTROLLERS)})")
    if horizon is not None:
        horizon = check_horizon(horizon)
        if name not in ("mpc", "ipopt", "dmpc"):
            raise InputError(f"controller '{name}' takes no horizon")
        options["horizon"] = horizon
    cls = {
        "greedy": "GreedyRelaxation",
        "mpc": "ConvexMPC",
        "ipopt": "IpoptMPC",
        "gradient": "BearingGradient",
        "lqr": "LQRBaseline",
        "dmpc": "DecentralizedMPC",
    }[name]
    import trajopt.controllers as mod

    ctor = getattr(mod, cls)
    params = inspect.signature(ctor).parameters
    if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        for key in options:
            if key not in params:
                known = ", ".join(k for k in params if k != "self") or "none"
                raise InputError(f"controller '{name}': unknown option '{key}' (options: {known})")
    return ctor(**options)
