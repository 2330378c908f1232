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

from trajopt.runs import Batch, RunSpec, RunStore, run_specs
from trajopt.studies.config import jobs_of, scheduler_of
from trajopt.tables import Table

__all__ = [
    "COLORS",
    "COLUMN_FORMATS",
    "MARKERS",
    "Method",
    "allowed",
    "fmax",
    "median",
    "ms",
    "run_study",
    "table",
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
}

COLORS = {
    "mpc": "tab:blue",
    "ipopt": "tab:orange",
    "ipopt-ms3": "tab:red",
    "greedy": "tab:green",
    "gradient": "tab:purple",
}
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
