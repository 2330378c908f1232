"""The studies by name: what ``trajopt study NAME`` runs.

A study is registered by one entry (name, ``module:function``, one line of help); its function
has the signature ``study(cfg, out_dir=None, **overrides) -> StudyResult`` and is imported only
when it runs.

Examples
--------
>>> list(STUDIES)[:2]
['horizon', 'monte_carlo']
>>> get("horizon").__name__
'horizon_study'
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trajopt.errors import InputError
from trajopt.studies.result import StudyResult

__all__ = ["STUDIES", "StudyEntry", "get", "run"]


@dataclass(frozen=True)
class StudyEntry:
    """A registered study: its name, where its function is (``module:function``) and a line of
    help for the command line."""

    name: str
    target: str
    help: str

    def load(self) -> Callable[..., StudyResult]:
        module, _, func = self.target.partition(":")
        return getattr(importlib.import_module(module), func)


#: Every study ``trajopt study`` can run, by name.
STUDIES: dict[str, StudyEntry] = {
    e.name: e
    for e in (
        StudyEntry(
            "horizon",
            "trajopt.studies.horizon:horizon_study",
            "ConvexMPC and IpoptMPC for each horizon H: cost, steps and time to 1e-6",
        ),
        StudyEntry(
            "monte_carlo",
            "trajopt.studies.monte_carlo:monte_carlo",
            "convex MPC against IPOPT from many initial conditions: success, stalls",
        ),
        StudyEntry(
            "plan-quality",
            "trajopt.studies.plan_quality:plan_quality",
            "every method's plan from the same states, scored on the true (H) objective",
        ),
        StudyEntry(
            "time-to-formation",
            "trajopt.studies.formation_time:time_to_formation",
            "steps and controller time to bearing error 1e-3 and 1e-6 per method and horizon",
        ),
        StudyEntry(
            "second-order",
            "trajopt.studies.second_order:second_order_study",
            "ConvexMPC's first- against second-order exp-map model: tightness, steps, step time",
        ),
        StudyEntry(
            "monte-carlo-7",
            "trajopt.studies.monte_carlo_7:monte_carlo_7",
            "ConvexMPC against IPOPT (and dmpc) on 50 random 7-agent targets (long: stored)",
        ),
        StudyEntry(
            "trap-search",
            "trajopt.studies.traps:trap_search",
            "starts where IPOPT fails and ConvexMPC succeeds, and the reverse (long: stored)",
        ),
    )
}


def get(name: str) -> Callable[..., StudyResult]:
    """The function of a registered study; InputError naming the known ones."""
    try:
        return STUDIES[name].load()
    except KeyError:
        raise InputError(f"unknown study '{name:.40}' (choose {', '.join(STUDIES)})") from None


def run(name: str, cfg: Any, out_dir: str | Path | None = None, **overrides: Any) -> StudyResult:
    """Run a registered study (``overrides``: its settings' fields)."""
    return get(name)(cfg, out_dir=out_dir, **overrides)
