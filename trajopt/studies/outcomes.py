"""Why a study run ended, where two methods disagree, and a confidence bound on failures.

A run succeeds when its bearing error ``phi`` (eq. (7)) ends below :data:`SUCCESS_TOL`.
:func:`outcome` sorts every other run by why it ended: ``stalled`` when every step's solve ended
``"optimal"`` and ``phi`` fell by less than :data:`STALL_DECREASE` (relative) over the last
:data:`STALL_WINDOW` steps (the loop sits where the controller's own successful optimisation no
longer moves it: a local minimum of the receding-horizon problem, not a solver failure),
``slow`` when it was still decreasing as the budget ran out, ``solver failures`` when some
solves did not end ``"optimal"``, ``collision`` when the simulator refused a step, ``error`` when
the run raised. Outcomes are computed from the stored records (their error series), so changing
these thresholds needs no recomputation.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from trajopt.runs import RunRecord

__all__ = [
    "COARSE_TOL",
    "OUTCOMES",
    "STALL_DECREASE",
    "STALL_WINDOW",
    "TRAP_OUTCOMES",
    "SUCCESS_TOL",
    "Disagreement",
    "count_outcomes",
    "disagreements",
    "failure_upper_bound",
    "outcome",
    "succeeded",
    "trap_outcome",
    "window_decrease",
]

#: A run succeeds when the bearing error ends below this.
SUCCESS_TOL = 1e-6
#: Coarser threshold reported beside success (the run reached the target's basin).
COARSE_TOL = 1e-3
#: Stall test: steps looked back over, and the largest relative decrease of phi over them.
STALL_WINDOW = 25
STALL_DECREASE = 0.01
#: Outcomes of a failing run, at the trap search's longer budget, that make a trap
#: (:func:`trap_outcome`); a run still decreasing there (``slow``) is not one.
TRAP_OUTCOMES = ("stalled", "solver failures", "collision")
#: Outcomes of :func:`outcome`, in table order.
OUTCOMES = ("converged", "stalled", "slow", "solver failures", "collision", "error")


def window_decrease(record: RunRecord, window: int = STALL_WINDOW) -> float:
    """Relative decrease of ``phi`` over the last ``window`` steps of a run (0 without data)."""
    err = record.error_series or ()
    if not err:
        return 0.0
    w = min(window, len(err) - 1)
    before = err[-1 - w]
    return (before - err[-1]) / before if before > 0 else 0.0


def succeeded(record: RunRecord | None) -> bool | None:
    """Whether a run ended below :data:`SUCCESS_TOL`; ``None`` for a missing run or one that
    raised."""
    if record is None or not record.ok:
        return None
    return record.final_error is not None and record.final_error < SUCCESS_TOL


def outcome(record: RunRecord) -> str:
    """Why a run ended (module docstring).

    >>> from trajopt.runs import RunSpec
    >>> spec = RunSpec(scenario="paper", controller="gradient", code="")
    >>> flat = RunRecord(spec=spec, status="ok", steps_run=30, final_error=0.2,
    ...                  status_counts={"optimal": 30}, error_series=(0.2,) * 31)
    >>> outcome(flat)
    'stalled'
    """
    if not record.ok:
        return "error"
    if succeeded(record):
        return "converged"
    if str(record.stop_reason or "").startswith(("collision", "nonfinite_state")):
        return "collision"  # the simulator refused the step (an edge too short, or overflow)
    if (record.optimal_fraction or 0.0) < 1.0:
        return "solver failures"
    steps = record.steps_run or 0
    if steps >= STALL_WINDOW and window_decrease(record) < STALL_DECREASE:
        return "stalled"
    return "slow"


@dataclass
class Disagreement:
    """Initial conditions ``(class, index)`` on which methods ``a`` and ``b`` differ."""

    a: str
    b: str
    a_only: list[tuple[str, int]]  # a succeeds, b fails
    b_only: list[tuple[str, int]]  # b succeeds, a fails
    b_stalled: list[tuple[str, int]]  # a succeeds, b stalls (subset of a_only)
    a_stalled: list[tuple[str, int]]  # b succeeds, a stalls (subset of b_only)

    def counts(self) -> dict[str, int]:
        return {
            f"{self.a} only": len(self.a_only),
            f"{self.b} only": len(self.b_only),
            f"{self.a} ok, {self.b} stalled": len(self.b_stalled),
            f"{self.b} ok, {self.a} stalled": len(self.a_stalled),
        }

    @property
    def total(self) -> int:
        return len(self.a_only) + len(self.b_only)


def disagreements(
    by_ic: Mapping[tuple[str, int], Mapping[str, RunRecord]], a: str, b: str
) -> Disagreement:
    """Initial conditions where method ``a`` succeeds and ``b`` fails and the reverse, and among
    them those where the failing method *stalls*; ``by_ic`` maps ``(class, index)`` to the
    records by method. Runs that raised are left out."""
    out = Disagreement(a, b, [], [], [], [])
    for key, by in sorted(by_ic.items()):
        sa, sb = succeeded(by.get(a)), succeeded(by.get(b))
        if sa is None or sb is None:
            continue
        if sa and not sb:
            out.a_only.append(key)
            if outcome(by[b]) == "stalled":
                out.b_stalled.append(key)
        elif sb and not sa:
            out.b_only.append(key)
            if outcome(by[a]) == "stalled":
                out.a_stalled.append(key)
    return out


def failure_upper_bound(failures: int, n: int, confidence: float = 0.95) -> float:
    """One-sided Clopper-Pearson upper confidence bound on a failure probability from
    ``failures`` in ``n`` independent trials (``1 - (1 - confidence)^(1/n)`` when none failed).

    >>> round(failure_upper_bound(0, 100), 4)
    0.0295
    """
    from scipy.stats import beta

    if n <= 0 or failures >= n:
        return 1.0
    return float(beta.ppf(confidence, failures + 1, n - failures))


def count_outcomes(records: Iterable[RunRecord]) -> dict[str, int]:
    """``{outcome: count}`` in :data:`OUTCOMES` order, zero counts left out."""
    counts = dict.fromkeys(OUTCOMES, 0)
    for r in records:
        counts[outcome(r)] += 1
    return {k: v for k, v in counts.items() if v}


def trap_outcome(record: RunRecord) -> str:
    """:func:`outcome` for the trap search: a run still decreasing at the end of its budget is
    ``slow`` whatever its solves' statuses (one ``optimal_inaccurate`` step in a converging run
    is not a trap); ``solver failures`` only when the loop also stopped making progress.

    >>> from trajopt.runs import RunSpec
    >>> spec = RunSpec(scenario="paper", controller="ipopt", horizon=3, code="")
    >>> err = tuple(0.97 ** k for k in range(401))  # still falling 3% a step
    >>> run = RunRecord(spec=spec, status="ok", steps_run=400, final_error=err[-1],
    ...                 status_counts={"optimal": 399, "optimal_inaccurate": 1},
    ...                 error_series=err)
    >>> outcome(run), trap_outcome(run)
    ('solver failures', 'slow')
    """
    out = outcome(record)
    if out == "solver failures" and window_decrease(record) >= STALL_DECREASE:
        return "slow"
    return out
