"""Pieces every study shares: its methods, running its specs, number formats and colours.

A study builds :class:`~trajopt.runs.RunSpec` objects, runs them with :func:`run_study`
(through :func:`trajopt.runs.run_specs`: resumable, parallel, stopped safely) and reads the
:class:`~trajopt.runs.RunRecord` objects back by attribute.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trajopt.errors import InputError
from trajopt.runs import Batch, RunSpec, RunStore, run_specs
from trajopt.studies.config import jobs_of, scheduler_of
from trajopt.tables import Table

__all__ = [
    "COLORS",
    "COLUMN_FORMATS",
    "MARKERS",
    "Method",
    "allowed",
    "color_of",
    "fmax",
    "median",
    "method_label",
    "ms",
    "registered",
    "run_study",
    "table",
    "takes_option",
    "tol_text",
]


@dataclass(frozen=True)
class Method:
    """A controller of a study: its label in the tables, registry name, horizon and options.

    >>> m = Method("ipopt-ms3", "ipopt", 2, (("starts", 3),))
    >>> m.spec(scenario="random-rigid-5", seed=0, steps=10, code="c").options
    (('starts', 3),)
    """

    label: str
    controller: str
    horizon: int | None = None
    options: tuple[tuple[str, Any], ...] = ()

    def spec(self, **fields: Any) -> RunSpec:
        """A run of this method (``fields``: the scenario, budget and code of the spec)."""
        return RunSpec(
            controller=self.controller, horizon=self.horizon, options=self.options, **fields
        )


def method_label(
    controller: str, horizon: int | None = None, options: Sequence[tuple[str, Any]] = ()
) -> str:
    """A method's row label: ``"greedy"``, ``"mpc H=1"``, ``"mpc H=5 trust_radius=1"``.

    >>> method_label("mpc", 5, (("trust_radius", 1.0),)), method_label("greedy")
    ('mpc H=5 trust_radius=1', 'greedy')
    """
    parts = [controller] + ([] if horizon is None else [f"H={horizon}"])
    parts += [f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in options]
    return " ".join(parts)


def registered(controller: str, horizon: bool = False) -> bool:
    """Whether ``controller`` is registered (and, with ``horizon``, takes one in a run spec): a
    study adds the rows of controllers that other work registers only once they are there."""
    from trajopt.controllers import CONTROLLERS
    from trajopt.runs import HORIZON_CONTROLLERS

    return controller in CONTROLLERS and (not horizon or controller in HORIZON_CONTROLLERS)


def takes_option(controller: str, option: str) -> bool:
    """Whether the registered ``controller`` accepts the keyword ``option`` (a study uses a
    newer option, such as ConvexMPC's ``scp_iterations``, only where it exists)."""
    import inspect

    from trajopt.controllers import make_controller

    if not registered(controller):
        return False
    try:
        make_controller(controller, **{option: None})
    except InputError as exc:
        return "unknown option" not in str(exc)
    except (TypeError, ValueError):  # the option exists, None is not a value for it
        return True
    return option in inspect.signature(type(make_controller(controller)).__init__).parameters


def allowed(cfg: Any, methods: Sequence[Method]) -> tuple[list[Method], list[Method]]:
    """``(kept, left out)``: the methods whose controller the configuration lists."""
    wanted = getattr(cfg, "controllers", None)
    if wanted is None:
        return list(methods), []
    keep = [m for m in methods if m.controller in wanted]
    return keep, [m for m in methods if m.controller not in wanted]


def run_study(specs: Sequence[RunSpec], out: Path, cfg: Any, desc: str) -> Batch:
    """Run (or resume) a study's specs in ``out`` and write ``out/runs.csv`` (every field of
    every run); parallel as the configuration says."""
    if not specs:
        return Batch([], [], [])
    batch = run_specs(
        specs,
        out,
        jobs=jobs_of(cfg),
        scheduler=scheduler_of(cfg),
        progress=bool(getattr(cfg, "progress", False)),
        label=desc,
    )
    RunStore.write_csv(out / "runs.csv", batch.records)
    return batch


def _finite(values: Iterable[Any]) -> list[float]:
    return [float(v) for v in values if v is not None and math.isfinite(float(v))]


def median(values: Iterable[Any]) -> float | None:
    """Median of the finite values (``None`` if there are none)."""
    v = _finite(values)
    return statistics.median(v) if v else None


def fmax(values: Iterable[Any]) -> float | None:
    """Largest finite value (``None`` if there are none)."""
    v = _finite(values)
    return max(v) if v else None


def tol_text(x: float) -> str:
    """A tolerance as people write it: ``1e-6``, not Python's ``1e-06``.

    >>> tol_text(1e-6), tol_text(1e-10), tol_text(2.5e-3)
    ('1e-6', '1e-10', '2.5e-3')
    """
    mant, exp = f"{x:.6e}".split("e")
    mant = mant.rstrip("0").rstrip(".")
    return f"{mant}e{int(exp)}"


def ms(x: Any) -> float | None:
    """Seconds to milliseconds (``None`` stays)."""
    return None if x is None else 1e3 * float(x)


#: Number format of each numeric column of the study tables (others are shown as they are).
COLUMN_FORMATS = {
    "final error": ".2e",
    "total cost": ".4g",
    "median total cost": ".4g",
    "energy": ".4g",
    "median energy": ".4g",
    "median energy (successes)": ".4g",
    "median step [ms]": ".3g",
    "worst step [ms]": ".3g",
    "median time to 1e-6 [s]": ".3g",
    "time to 1e-6 [s]": ".3g",
    "max SO(3) distance": ".2e",
    "max rounding gap": ".2e",
    "rank-one steps": ".3f",
    "initial error": ".3g",
    "median final error": ".2e",
    "worst final error": ".2e",
    "median run [s]": ".3g",
    "wall [s]": ".3g",
    "median time to 1e-3 [s]": ".3g",
    "median excess [%]": ".3g",
    "worst excess [%]": ".3g",
    "median vs hold still": ".4g",
    "median plan [ms]": ".3g",
    "trust radius": ".3g",
    "worst steps to 1e-6": ".0f",
    "closest approach": ".3g",
    "final error (IPOPT)": ".2e",
    "final error (ConvexMPC)": ".2e",
}

COLORS = {
    "mpc": "tab:blue",
    "ipopt": "tab:orange",
    "ipopt-ms3": "tab:red",
    "greedy": "tab:green",
    "gradient": "tab:purple",
    "mpc H=1": "tab:cyan",
    "dmpc": "tab:brown",
    "lqr": "tab:gray",
}


def color_of(label: str) -> str:
    """The colour of a method label: its own entry of :data:`COLORS`, else its controller's
    (the label's first word).

    >>> color_of("mpc H=1"), color_of("ipopt H=5"), color_of("nope")
    ('tab:cyan', 'tab:orange', 'k')
    """
    return COLORS.get(label) or COLORS.get(label.split(" ")[0], "k")


MARKERS = ("o", "s", "^", "D", "v", "P")


def table(
    key: str, title: str, columns: Sequence[str], rows: Sequence[Sequence[Any]], **kw
) -> Table:
    """A study table: ``key``, CSV file ``KEY.csv``, the formats of :data:`COLUMN_FORMATS`."""
    return Table(
        title,
        list(columns),
        [list(r) for r in rows],
        csv=f"{key}.csv",
        formats=[COLUMN_FORMATS.get(c) for c in columns],
        key=key,
        **kw,
    )
