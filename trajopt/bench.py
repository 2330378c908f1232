"""Benchmarks: the ConvexMPC step, the batched attitude relaxation, and scaling.

``trajopt bench [--quick] [--json FILE]`` runs :func:`run` and prints :func:`format_table`. The
parts, all in one process, BLAS pinned to one thread (the command re-runs itself with
``OPENBLAS_NUM_THREADS=1`` when the environment does not set it):

* ``mpc_step``: 7 agents (``paper_rigid(0)``), H = 10. The states of one closed-loop run of the
  fast backend are recorded; then ``ConvexMPC(backend="fast")``, ``ConvexMPC(backend="cvxpy")``
  and ``IpoptMPC(horizon=10)`` each step through those same states (each from its own previous
  plan, after one untimed warm-up step that includes cvxpy's compilation and CasADi's build), and
  the wall time of every ``step`` call is recorded. The two ConvexMPC backends are run in lockstep
  with the fast one given the reference's previous plan, so that both solve the same program at
  every state: ``objective_rel_diff`` is the largest ``|f_fast - f_cvxpy| / |f_cvxpy|``.
* ``attitude_batch``: :func:`trajopt.attitude.maximize_alignment` (``method="eig"``) on a batch of
  random cost matrices, agent-solves per second, for ``method="eig"`` (numpy's batched ``eigh``)
  and ``method="closed_form"`` (:func:`trajopt.attitude.eigh_4x4_top`).
* ``mpc_step["kkt"]`` (:func:`kkt_work`): the fill and multiply-adds of one LDL^T factorisation
  of the step's KKT pattern under QDLDL's AMD ordering, and the step's factorisations priced at
  the ``qdldl`` package's measured rate and, optimistically, at one core's ``dgemm`` rate: a
  reference point for what a faster solver of the same system could gain, not a bound.
* ``scaling``: N in {7, 30, 100, 300, 1000} agents on random rigid sparse graphs
  (:func:`trajopt.scenario.sparse_rigid`, about 6 measured bearings per agent), H in {5, 10, 20}:
  median wall time of a fast ConvexMPC step over a few closed-loop steps, peak resident memory
  during the case (Linux: ``VmHWM`` reset through ``/proc/self/clear_refs``), and the least-squares
  exponent of time against N H on log axes, and the same for the factorisation work of each
  case's KKT pattern (``scaling_work_fit``). Cases are run by increasing N H; a case whose time,
  predicted from the fit so far, exceeds the budget is recorded as skipped with its prediction,
  never silently dropped.
* ``decentralized``: :func:`trajopt.bench_decentralized.bench_decentralized` at the same level
  (DecentralizedMPC's agent solve and team steps, N up to 300 (quick) or 1000 (full)).

Timings depend on the machine and its load: :func:`machine_info` (CPU count, ``os.getloadavg``
before and after) is stored with every result. The performance section of ``comparison.pdf``
(:mod:`trajopt.report.sections.performance`) presents a result; recorded runs are in
``benchmarks/results/`` and ``docs/performance.md`` is generated from them.
"""

from __future__ import annotations

import copy
import math
import os
import platform
import re
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import InputError
from trajopt.scenario import sparse_rigid

Array = NDArray[np.float64]

#: Performance targets the benchmark reports against (measured, never asserted in a test).
TARGETS = {
    "fast_median_s": 5e-3,
    "speedup_vs_cvxpy": 20.0,
    "speedup_vs_ipopt": 50.0,
    "attitude_solves_per_s": 1e6,
    "scaling_exponent": 1.15,
    "n1000_h10_s": 1.0,
}


def machine_info() -> dict[str, Any]:
    """Where and how loaded: platform, CPUs, 1/5/15-minute load averages, thread settings."""
    from trajopt.provenance import package_versions

    return {
        "platform": f"{platform.system()} {platform.machine()}",
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "loadavg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
        "versions": package_versions(),
    }


# ------------------------------------------------------------------------------ memory
def _vm(key: str) -> float | None:
    try:
        text = Path("/proc/self/status").read_text()
    except OSError:
        return None
    m = re.search(rf"{key}:\s+(\d+)\s+kB", text)
    return int(m.group(1)) / 1024.0 if m else None


def reset_peak_memory() -> bool:
    """Reset the peak resident set size (``VmHWM``) of this process; False where unsupported."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        return False
    return True


def peak_memory_mb() -> float | None:
    """Peak resident set size of this process in MB since the last reset (Linux), or since start
    (``ru_maxrss``) elsewhere."""
    hwm = _vm("VmHWM")
    if hwm is not None:
        return hwm
    try:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    except (ImportError, OSError):  # pragma: no cover - not on Linux
        return None


# ------------------------------------------------------------------------------ scenarios
# ------------------------------------------------------------------------------ timing helpers
def _median(xs: list[float]) -> float | None:
    return float(np.median(xs)) if xs else None


def record_states(scenario, controller, steps: int) -> list:
    """States of one closed-loop run (``steps`` states, the initial one first)."""
    from trajopt.simulate import State, simulate

    tr = simulate(scenario, controller, steps=steps - 1)
    return [State(k, tr.positions[k], tr.rotations[k]) for k in range(len(tr.positions))]


def _timed_steps(controller, scenario, states: list, before: Callable | None = None) -> dict:
    """Reset, one untimed warm-up step on the first state, reset, then time every step."""
    t0 = time.perf_counter()
    controller.reset(scenario)
    controller.step(states[0])
    first = time.perf_counter() - t0
    controller.reset(scenario)
    times, infos = [], []
    for k, st in enumerate(states):
        if before is not None:
            before(k)
        t = time.perf_counter()
        _, _, info = controller.step(st)
        times.append(time.perf_counter() - t)
        infos.append(info)
    return {"times": times, "infos": infos, "first_step_s": first}


# ------------------------------------------------------------------------------ KKT cost
def factor_statistics(K: Any, repeats: int = 5) -> dict[str, Any]:
    """Fill and work of the LDL^T factorisation of a quasi-definite sparse ``K`` (QDLDL, AMD).

    The ``qdldl`` package is the C library that Clarabel's default linear solver is ported from
    (Clarabel's Rust port calls AMD with a dense-row scale of 1.5, the package with 1.0: the two
    orderings differ only when some row has more than ``10 sqrt(order)`` entries, which no
    pattern built here has). ``multiply_adds`` is ``1/2 sum_j c_j (c_j + 3)`` with ``c_j`` the
    number of entries of column ``j`` of ``L`` below the diagonal: the multiplications and
    divisions of the factorisation (George and Liu, "Computer Solution of Large Sparse Positive
    Definite Systems", 1981; ``n^3/6 + O(n^2)`` for a dense matrix). The count holds for this
    ordering only: AMD is a heuristic, and relabelling the same matrix changes its result
    (docs/performance.md). ``refactor_s`` is the best of ``repeats``
    numerical refactorisations on the fixed pattern (what an interior-point iteration pays);
    ``repeats=0`` skips the timing (``refactor_s`` None).
    """
    import qdldl
    import scipy.sparse as sp

    upper = sp.triu(K, format="csc")
    solver = qdldl.Solver(upper)
    times = []
    for _ in range(max(0, int(repeats))):
        t = time.perf_counter()
        solver.update(upper)
        times.append(time.perf_counter() - t)
    L, _, _ = solver.factors()
    counts = np.diff(sp.csc_matrix(L).indptr).astype(float)
    del solver, L
    madds = float(0.5 * np.sum(counts * (counts + 3.0)))
    best = min(times) if times else None
    return {
        "dim": int(K.shape[0]),
        "nnz_kkt_upper": int(upper.nnz),
        "nnz_L": int(counts.sum()),
        "largest_column_of_L": int(counts.max()) if len(counts) else 0,
        "multiply_adds": madds,
        "refactor_s": best,
        "refactor_multiply_adds_per_s": madds / best if best else None,
    }


def peak_rate(n: int = 1000, repeats: int = 3, seed: int = 0) -> float:
    """Multiply-adds per second of a dense ``n x n`` matrix product (BLAS ``dgemm`` through
    numpy) on this machine: ``n^3`` over the best time of ``repeats``. With BLAS on one thread,
    one core's practical peak; sparse factorisations on fronts of a few hundred columns run
    below it."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    N = rng.standard_normal((n, n))
    best = math.inf
    for _ in range(max(1, int(repeats))):
        t = time.perf_counter()
        M @ N
        best = min(best, time.perf_counter() - t)
    return n**3 / best


def kkt_work(
    program: Any, iterations: float, peak_n: int = 1000, repeats: int = 5
) -> dict[str, Any]:
    """What the factorisations of one MPC step cost, counted and priced (not a bound).

    ``program`` is a direct Clarabel backend
    (:class:`~trajopt.controllers.convex.clarabel_backend.ClarabelBackend`), ``iterations`` the
    median Clarabel iteration count of its steps; Clarabel factorises its KKT system once before the
    first iteration and once per iteration, so a step does ``iterations + 1`` factorisations.
    Returned (besides :func:`factor_statistics`): ``step_factor_qdldl_s``, those factorisations
    at the ``qdldl`` package's measured refactorisation time (an estimate of Clarabel's share: its
    Rust QDLDL is not timed separately), and ``step_factor_at_peak_s``, the same work at one
    core's ``dgemm`` rate (:func:`peak_rate`): an optimistic price, which an ideal supernodal
    code on this pattern and ordering could approach but not pass on one core. Another
    ordering, formulation, iteration count or more cores change both. ``repeats=0`` skips the
    qdldl timing (``step_factor_qdldl_s`` None).
    """
    out = factor_statistics(program.kkt_matrix(), repeats=repeats)
    rate = peak_rate(peak_n)
    its = float(iterations) + 1.0
    out["peak_multiply_adds_per_s"] = rate
    out["factor_at_peak_s"] = out["multiply_adds"] / rate
    out["iterations_median"] = float(iterations)
    out["step_factor_at_peak_s"] = its * out["factor_at_peak_s"]
    out["step_factor_qdldl_s"] = None if out["refactor_s"] is None else its * out["refactor_s"]
    return out


# ------------------------------------------------------------------------------ mpc_step
def bench_mpc_step(states: int = 20, horizon: int = 10, ipopt: bool = True) -> dict[str, Any]:
    """Fast, cvxpy and IPOPT MPC steps on the same recorded states of ``paper_rigid(0)``."""
    from trajopt import scenario as S
    from trajopt.controllers.convex import ConvexMPC

    sc = S.paper_rigid(0)
    seq = record_states(sc, ConvexMPC(horizon=horizon), states)
    fast = ConvexMPC(horizon=horizon, backend="fast")
    ref = ConvexMPC(horizon=horizon, backend="cvxpy")
    # lockstep: before the fast step at state k, give it the reference's plan of step k - 1, so
    # that both solve the same program (same nominal) at every state
    fast_times, ref_times, rel, du, statuses, iters = [], [], [], [], [], []
    for c in (fast, ref):
        c.reset(sc)
    t0 = time.perf_counter()
    ref.step(seq[0])  # warm-up: compiles the cvxpy problem
    ref_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    fast.step(seq[0])
    fast_first = time.perf_counter() - t0
    for c in (fast, ref):
        c.reset(sc)
    for st in seq:
        if ref._plan_v is not None:
            fast._plan_v, fast._plan_w = ref._plan_v.copy(), ref._plan_w.copy()
        t = time.perf_counter()
        vf, wf, a = fast.step(st)
        fast_times.append(time.perf_counter() - t)
        t = time.perf_counter()
        vc, wc, b = ref.step(st)
        ref_times.append(time.perf_counter() - t)
        statuses.append((a["status"], b["status"]))
        if a.get("iterations", -1) >= 0 and a.get("attempts") == 1:
            iters.append(a["iterations"])
        if "objective" in a and "objective" in b:
            rel.append(abs(a["objective"] - b["objective"]) / max(1e-300, abs(b["objective"])))
            du.append(float(max(np.abs(vf - vc).max(), np.abs(wf - wc).max())))
    out: dict[str, Any] = {
        "agents": sc.n,
        "horizon": horizon,
        "states": len(seq),
        "fast_median_s": _median(fast_times),
        "cvxpy_median_s": _median(ref_times),
        "ipopt_median_s": None,
        "objective_rel_diff": max(rel) if rel else None,
        "objective_rel_diff_median": _median(rel),
        "first_input_diff_max": max(du) if du else None,
        "first_input_diff_median": _median(du),
        "fast_times_s": fast_times,
        "cvxpy_times_s": ref_times,
        "fast_first_step_s": fast_first,
        "cvxpy_first_step_s": ref_first,
        "fast_not_optimal": sum(s[0] != "optimal" for s in statuses),
        "cvxpy_not_optimal": sum(s[1] != "optimal" for s in statuses),
    }
    out["kkt"] = kkt_work(fast._program, _median(iters)) if iters else None
    if ipopt:
        try:
            from trajopt.controllers.ipopt import IpoptMPC
        except ImportError as exc:  # pragma: no cover - casadi is a dependency
            out["ipopt_error"] = f"{type(exc).__name__}: {exc}"
        else:
            r = _timed_steps(IpoptMPC(horizon=horizon), sc, seq)
            out["ipopt_median_s"] = _median(r["times"])
            out["ipopt_times_s"] = r["times"]
            out["ipopt_first_step_s"] = r["first_step_s"]
            out["ipopt_not_optimal"] = sum(i["status"] != "optimal" for i in r["infos"])
    f = out["fast_median_s"]
    out["speedup_vs_cvxpy"] = out["cvxpy_median_s"] / f if f else None
    out["speedup_vs_ipopt"] = out["ipopt_median_s"] / f if f and out["ipopt_median_s"] else None
    return out


# ------------------------------------------------------------------------------ attitude batch
def bench_attitude_batch(batch: int = 1_000_000, repeats: int = 3, seed: int = 0) -> dict:
    """Agent-solves per second of ``maximize_alignment(C, method="eig")`` on ``batch`` random
    cost matrices (each the alignment cost of 4 random bearings), and of the closed-form
    ``method="closed_form"`` with its largest deviation from ``"eig"``."""
    from trajopt.attitude import alignment_cost, maximize_alignment

    rng = np.random.default_rng(seed)
    g = rng.normal(size=(batch, 4, 3))
    b = rng.normal(size=(batch, 4, 3))
    g /= np.linalg.norm(g, axis=-1, keepdims=True)
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    C = alignment_cost(g, b)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        res = maximize_alignment(C, method="eig")
        times.append(time.perf_counter() - t)
    ptimes = []
    for _ in range(repeats):
        t = time.perf_counter()
        cf = maximize_alignment(C, method="closed_form")
        ptimes.append(time.perf_counter() - t)
    eig_rate = batch / float(np.median(times))
    cf_rate = batch / float(np.median(ptimes))
    return {
        "batch": batch,
        "repeats": repeats,
        # the library's fastest Lemma 1 path (both are public methods of maximize_alignment)
        "solves_per_s": max(eig_rate, cf_rate),
        "method": "closed_form" if cf_rate >= eig_rate else "eig",
        "eig_solves_per_s": eig_rate,
        "closed_form_solves_per_s": cf_rate,
        "closed_form_max_value_error": float(np.max(np.abs(cf.value - res.value))),
        "closed_form_max_eigenvalue_error": float(np.max(np.abs(cf.eigenvalues - res.eigenvalues))),
        "closed_form_max_eigengap_error": float(np.max(np.abs(cf.eigengap - res.eigengap))),
        "closed_form_max_rotation_error_unique": float(
            np.max(np.abs(cf.rotation - res.rotation)[res.unique], initial=0.0)
        ),
    }


# ------------------------------------------------------------------------------ scaling
def scaling_case(n: int, horizon: int, steps: int = 3, seed: int = 0) -> dict[str, Any]:
    """Median wall time of a fast ConvexMPC step (``steps`` closed-loop steps) and peak memory."""
    from trajopt.controllers.convex import ConvexMPC
    from trajopt.simulate import simulate

    sc, graph = sparse_rigid(n, seed)
    c = ConvexMPC(horizon=horizon)
    base = _vm("VmRSS")
    reset = reset_peak_memory()
    t0 = time.perf_counter()
    c.reset(sc)
    build = time.perf_counter() - t0
    tr = simulate(sc, c, steps=steps)
    times = [float(i["wall_time"]) for i in tr.info]
    solver = [float(i["solver_time"]) for i in tr.info]
    peak = peak_memory_mb()
    variables, constraints = int(c._program.nx), int(c._program.nrows)
    # after the peak is read, and with the controller (and Clarabel's factors) released: the
    # count's own factorisation is neither the solver's memory nor timed
    K = c._program.kkt_matrix()
    del c
    work = factor_statistics(K, repeats=0)
    del K
    return {
        "agents": n,
        "horizon": horizon,
        "median_s": _median(times),
        "peak_memory_mb": peak,
        "memory_above_start_mb": None if (peak is None or base is None) else peak - base,
        "peak_memory_is_per_case": reset,
        "steps": len(times),
        "times_s": times,
        "solver_median_s": _median(solver),
        "iterations": [int(i["iterations"]) for i in tr.info],
        "statuses": [str(s) for s in tr.status],
        "build_s": build,
        "edges": int(sc.m),
        "variables": variables,
        "constraints": constraints,
        "graph": graph,
        "kkt_dim": work["dim"],
        "nnz_L": work["nnz_L"],
        "factor_multiply_adds": work["multiply_adds"],
    }


def case_work(n: int, horizon: int, seed: int = 0, iterations: float = 20.0) -> dict[str, Any]:
    """The KKT factorisation work of a scaling case without solving it (``benchmarks/kkt_work.py``):
    :func:`factor_statistics` (untimed) of the fast ConvexMPC program of ``sparse_rigid(n,
    seed)`` at ``horizon``, and ``iterations + 1`` factorisations priced at one core's ``dgemm``
    rate (:func:`peak_rate`; ``iterations`` 20 by default, about the median of the cases that
    are run). For the cases too large to run (docs/performance.md gives its cost)."""
    from trajopt.controllers.convex import ConvexMPC

    sc, _ = sparse_rigid(n, seed)
    c = ConvexMPC(horizon=horizon)
    c.reset(sc)  # builds the program only: no solver yet
    out = kkt_work(c._program, iterations, repeats=0)
    out["iterations_assumed"] = out.pop("iterations_median")  # assumed, not measured here
    out.update(agents=n, horizon=horizon)
    return out


def fit_exponent(rows: list[dict], key: str = "median_s") -> dict[str, float] | None:
    """Least squares ``log y = a + b log(N H)`` over the measured rows, ``y = row[key]`` (the
    step time by default; ``"factor_multiply_adds"``: the KKT factorisation's work); ``b`` is the
    exponent."""
    pts = [(r["agents"] * r["horizon"], r[key]) for r in rows if r.get(key)]
    if len(pts) < 2:
        return None
    x = np.log([p[0] for p in pts])
    y = np.log([p[1] for p in pts])
    b, a = np.polyfit(x, y, 1)
    resid = y - (a + b * x)
    return {
        "exponent": float(b),
        "log_intercept": float(a),
        "rms_log_residual": float(np.sqrt(np.mean(resid**2))),
        "points": len(pts),
    }


def fit_exponents_nh(rows: list[dict], key: str = "median_s") -> dict[str, float] | None:
    """Least squares ``log y = a + b log N + c log H`` over the measured rows (``y = row[key]``):
    the exponents of N and of H separately (one exponent of N H hides that the factorisation
    work grows faster in H than in N). None unless there are four points and at least two
    values of each."""
    pts = [(r["agents"], r["horizon"], r[key]) for r in rows if r.get(key)]
    if len(pts) < 4 or len({p[0] for p in pts}) < 2 or len({p[1] for p in pts}) < 2:
        return None
    X = np.column_stack(
        [np.ones(len(pts)), np.log([p[0] for p in pts]), np.log([p[1] for p in pts])]
    )
    y = np.log([p[2] for p in pts])
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    resid = y - X @ coef
    return {
        "agents_exponent": float(coef[1]),
        "horizon_exponent": float(coef[2]),
        "log_intercept": float(coef[0]),
        "rms_log_residual": float(np.sqrt(np.mean(resid**2))),
        "points": len(pts),
    }


def nh_exponents_text(fit: dict[str, float] | None) -> str:
    if fit is None:
        return ""
    return (
        f" (separately: N^{fit['agents_exponent']:.2f} H^{fit['horizon_exponent']:.2f}, "
        f"rms log residual {fit['rms_log_residual']:.2f})"
    )


def bench_scaling(
    agents: tuple[int, ...],
    horizons: tuple[int, ...],
    steps: int,
    budget_s: float,
    progress: Callable[[str], None] | None = None,
    total_budget_s: float = math.inf,
) -> tuple[list[dict], dict | None]:
    """Every (N, H) by increasing N H; cases predicted (from the fit of the measured ones) to
    need more than ``budget_s`` for their ``steps`` solves, or to end beyond ``total_budget_s``
    since the start, are skipped and recorded with the prediction."""
    cases = sorted(((n, h) for n in agents for h in horizons), key=lambda c: (c[0] * c[1], c[0]))
    rows: list[dict] = []
    start = time.perf_counter()
    for n, h in cases:
        fit = fit_exponent([r for r in rows if not r.get("skipped")])
        if fit is not None:
            pred = math.exp(fit["log_intercept"]) * (n * h) ** fit["exponent"]
            left = total_budget_s - (time.perf_counter() - start)
            if pred * steps > min(budget_s, left):
                rows.append(
                    {
                        "agents": n,
                        "horizon": h,
                        "median_s": None,
                        "peak_memory_mb": None,
                        "skipped": True,
                        "predicted_s": pred,
                        "reason": f"not run: predicted {pred:.3g} s per step (fit of the "
                        f"measured cases), {steps} steps exceed the budget "
                        f"({min(budget_s, left):.0f} s left for this case)",
                    }
                )
                if progress:
                    progress(f"scaling N={n} H={h}: skipped (predicted {pred:.3g} s/step)")
                continue
        if progress:
            progress(f"scaling N={n} H={h} ...")
        rows.append(scaling_case(n, h, steps=steps))
        if progress:
            progress(f"scaling N={n} H={h}: median {rows[-1]['median_s']:.3g} s")
    return rows, fit_exponent([r for r in rows if not r.get("skipped")])


# ------------------------------------------------------------------------------ run
@dataclass(frozen=True)
class BenchConfig:
    """Sizes of one benchmark run (:meth:`make`: ``"full"``, ``"quick"``, ``"report"``)."""

    level: str
    mpc_states: int
    mpc_horizon: int
    ipopt: bool
    attitude_batch: int
    attitude_repeats: int
    agents: tuple[int, ...]
    horizons: tuple[int, ...]
    scaling_steps: int
    case_budget_s: float
    total_budget_s: float
    #: Level of :func:`trajopt.bench_decentralized.bench_decentralized` (None: not run).
    decentralized: str | None = None

    @classmethod
    def make(cls, level: str) -> BenchConfig:
        sizes: dict[str, dict[str, Any]] = {
            "full": {
                "mpc_states": 20,
                "mpc_horizon": 10,
                "ipopt": True,
                "attitude_batch": 1_000_000,
                "attitude_repeats": 5,
                "agents": (7, 30, 100, 300, 1000),
                "horizons": (5, 10, 20),
                "scaling_steps": 4,
                "case_budget_s": 600.0,
                "total_budget_s": 3600.0,
            },
            "quick": {
                "mpc_states": 6,
                "mpc_horizon": 10,
                "ipopt": True,
                "attitude_batch": 200_000,
                "attitude_repeats": 3,
                "agents": (7, 30, 100),
                "horizons": (5, 10, 20),
                "scaling_steps": 2,
                "case_budget_s": 40.0,
                "total_budget_s": 150.0,
            },
            "report": {
                "mpc_states": 3,
                "mpc_horizon": 3,
                "ipopt": True,
                "attitude_batch": 50_000,
                "attitude_repeats": 2,
                "agents": (7, 15, 30),
                "horizons": (2, 4),
                "scaling_steps": 1,
                "case_budget_s": 5.0,
                "total_budget_s": 30.0,
            },
        }
        if level in sizes:
            return cls(level=level, decentralized=level, **sizes[level])
        raise InputError(f"unknown benchmark level {level!r} (full, quick, report)")


def run(
    level: str = "full",
    progress: Callable[[str], None] | None = None,
    mpc: bool = True,
    ipopt: bool = True,
) -> dict[str, Any]:
    """Run the benchmark at ``level`` (see :class:`BenchConfig`) and return the JSON-able result.

    ``mpc=False`` skips the MPC-step comparison (``mpc_step`` is then None), ``ipopt=False`` its
    IPOPT part. A configuration is measured once per process: later calls return copies (the
    report's sections that show the benchmark share one run).
    """
    cfg = BenchConfig.make(level)
    key = (cfg, bool(mpc), bool(ipopt), _code())
    if key not in _RUNS:
        _RUNS[key] = _run(cfg, progress, mpc, ipopt)
    return copy.deepcopy(_RUNS[key])


#: Results of :func:`run` in this process, by configuration and code.
_RUNS: dict[tuple, dict[str, Any]] = {}


def _run(cfg: BenchConfig, progress: Callable | None, mpc: bool, ipopt: bool) -> dict[str, Any]:
    level = cfg.level
    say = progress or (lambda s: None)
    started = time.perf_counter()
    out: dict[str, Any] = {
        "level": level,
        "code": _code(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S %z"),
        "machine_before": machine_info(),
        "config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
        "targets": TARGETS,
    }
    out["mpc_step"] = None
    if mpc:
        say(f"mpc_step: {cfg.mpc_states} states, H = {cfg.mpc_horizon} ...")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # cvxpy's "solution may be inaccurate" on retries
            out["mpc_step"] = bench_mpc_step(cfg.mpc_states, cfg.mpc_horizon, cfg.ipopt and ipopt)
    say("attitude_batch ...")
    out["attitude_batch"] = bench_attitude_batch(cfg.attitude_batch, cfg.attitude_repeats)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rows, fit = bench_scaling(
            cfg.agents,
            cfg.horizons,
            cfg.scaling_steps,
            cfg.case_budget_s,
            progress,
            total_budget_s=cfg.total_budget_s,
        )
    out["scaling"] = rows
    out["scaling_fit"] = fit
    out["scaling_work_fit"] = fit_exponent(rows, key="factor_multiply_adds")
    out["scaling_fit_nh"] = fit_exponents_nh(rows)
    out["scaling_work_fit_nh"] = fit_exponents_nh(rows, key="factor_multiply_adds")
    n1000 = next((r for r in rows if r["agents"] == 1000 and r["horizon"] == 10), None)
    out["n1000_h10_s"] = None if n1000 is None else n1000.get("median_s")
    if n1000 is not None and n1000.get("skipped"):
        out["n1000_h10_predicted_s"] = n1000["predicted_s"]
    out["decentralized"] = None
    if cfg.decentralized is not None:
        from trajopt.bench_decentralized import bench_decentralized

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out["decentralized"] = bench_decentralized(cfg.decentralized, progress=progress)
    out["machine_after"] = machine_info()
    out["seconds"] = time.perf_counter() - started
    return out


def format_seconds(x: float | None, unit: str = "s") -> str:
    """A duration as ``85 ms`` / ``1.58 s`` (``unit=""``: a plain 3-digit number); ``-`` for None.

    >>> format_seconds(0.085), format_seconds(12.3), format_seconds(1.49, ""), format_seconds(None)
    ('85 ms', '12.3 s', '1.49', '-')
    """
    if x is None:
        return "-"
    if unit == "s":
        return f"{x * 1e3:.3g} ms" if x < 1 else f"{x:.3g} s"
    return f"{x:.3g}"


def not_optimal_text(m: dict[str, Any]) -> str:
    """Counts of timed steps whose solve did not end "optimal", per method."""
    keys = (("fast", "fast_not_optimal"), ("cvxpy", "cvxpy_not_optimal"))
    keys += (("ipopt", "ipopt_not_optimal"),)
    return ", ".join(f"{name} {m[k]}" for name, k in keys if m.get(k) is not None)


def _kkt_lines(k: dict[str, Any] | None, fast_s: float | None) -> list[str]:
    """What the step's KKT factorisations cost (:func:`kkt_work`), for the table."""
    if not k:
        return []
    its = k["iterations_median"] + 1
    return [
        f"  KKT system: order {k['dim']}; under QDLDL's AMD ordering nnz(L) {k['nnz_L']}, "
        f"{k['multiply_adds']:.3g} multiply-adds per factorisation, {its:g} factorisations "
        "per step (median iterations + 1)",
        f"    at qdldl's measured rate ({k['refactor_multiply_adds_per_s']:.3g}/s): "
        f"{format_seconds(k['step_factor_qdldl_s'])} of the {format_seconds(fast_s)} step; "
        f"at one core's dgemm peak ({k['peak_multiply_adds_per_s']:.3g}/s, optimistic): "
        f"{format_seconds(k['step_factor_at_peak_s'])}",
    ]


def format_table(res: dict[str, Any]) -> str:
    """The human-readable summary printed by ``trajopt bench``."""
    m = res["mpc_step"]
    a = res["attitude_batch"]
    load = res["machine_before"]["loadavg"]
    lines = [
        f"trajopt bench ({res['level']}), {res['date']}, {res['machine_before']['cpus']} CPUs, "
        f"load average {' '.join(f'{x:.2f}' for x in load) if load else '-'}",
        "",
    ]
    if m is None:
        lines += ["MPC step: not run", ""]
    else:
        lines += [
            f"MPC step, {m['agents']} agents, H = {m['horizon']}, {m['states']} recorded states "
            "(median wall time of ConvexMPC.step / IpoptMPC.step)",
            f"  fast (Clarabel, fixed pattern)  {format_seconds(m['fast_median_s']):>10}   "
            f"target <= {format_seconds(TARGETS['fast_median_s'])}",
            f"  cvxpy reference (DPP)           {format_seconds(m['cvxpy_median_s']):>10}   "
            f"speed-up {format_seconds(m['speedup_vs_cvxpy'], '')}x "
            f"(target >= {TARGETS['speedup_vs_cvxpy']:g}x)",
            f"  IpoptMPC                        {format_seconds(m['ipopt_median_s']):>10}   "
            f"speed-up {format_seconds(m['speedup_vs_ipopt'], '')}x "
            f"(target >= {TARGETS['speedup_vs_ipopt']:g}x)",
            f"  objective rel. diff fast/cvxpy  max {format_seconds(m['objective_rel_diff'], '')}, "
            f"first inputs max diff {format_seconds(m['first_input_diff_max'], '')}",
            f"  steps not 'optimal' (timed all the same): {not_optimal_text(m)}",
        ]
        lines += _kkt_lines(m.get("kkt"), m["fast_median_s"])
        lines.append("")
    lines += [
        f"Attitude relaxation batch ({a['batch']} agents): maximize_alignment "
        f"{a['solves_per_s']:.3g} solves/s with method={a['method']!r} (target >= "
        f"{TARGETS['attitude_solves_per_s']:.0e}); eig {a['eig_solves_per_s']:.3g}, closed_form "
        f"{a['closed_form_solves_per_s']:.3g} solves/s, max value difference "
        f"{a['closed_form_max_value_error']:.1e}, max rotation difference (unique optima) "
        f"{a['closed_form_max_rotation_error_unique']:.1e}",
        "",
        "Scaling (fast ConvexMPC, sparse random rigid graphs, ~6 bearings per agent)",
        f"  {'N':>5} {'H':>3} {'N*H':>6} {'median/step':>12} {'peak MB':>8} "
        f"{'factor work':>11}  note",
    ]
    for r in res["scaling"]:
        note = r["reason"] if r.get("skipped") else ", ".join(sorted(set(r["statuses"])))
        lines.append(
            f"  {r['agents']:>5} {r['horizon']:>3} {r['agents'] * r['horizon']:>6} "
            f"{format_seconds(r['median_s']):>12} {format_seconds(r.get('peak_memory_mb'), ''):>8} "
            f"{format_seconds(r.get('factor_multiply_adds'), ''):>11}  {note}"
        )
    fit = res["scaling_fit"]
    lines.append(
        "  fitted exponent of time vs N*H: "
        + ("-" if fit is None else f"{fit['exponent']:.2f} over {fit['points']} cases")
        + f" (target <= {TARGETS['scaling_exponent']})"
        + nh_exponents_text(res.get("scaling_fit_nh"))
    )
    work = res.get("scaling_work_fit")
    if work is not None:
        lines.append(
            "  fitted exponent of the KKT factorisation's work (multiply-adds, AMD) vs N*H: "
            f"{work['exponent']:.2f} over {work['points']} cases"
            + nh_exponents_text(res.get("scaling_work_fit_nh"))
        )
    big = res.get("n1000_h10_s")
    pred = res.get("n1000_h10_predicted_s")
    lines.append(
        "  1000 agents, H = 10: "
        + (
            format_seconds(big)
            if big is not None
            else ("not run" + (f", predicted {format_seconds(pred)}" if pred else ""))
        )
        + f" per step (target <= {format_seconds(TARGETS['n1000_h10_s'])})"
    )
    if res.get("decentralized"):
        from trajopt.bench_decentralized import format_lines

        lines += ["", *format_lines(res["decentralized"])]
    lines.append(f"\n(total {res['seconds']:.0f} s)")
    return "\n".join(lines)


def write_json(res: dict[str, Any], path: str | Path) -> Path:
    """Write the result atomically."""
    from trajopt.jsonio import write_json as _write

    return _write(path, res, indent=1, nonfinite="none")


def _code() -> str:
    from trajopt.provenance import code_fingerprint

    return code_fingerprint()


__all__ = [
    "BenchConfig",
    "case_work",
    "factor_statistics",
    "fit_exponents_nh",
    "kkt_work",
    "peak_rate",
    "bench_attitude_batch",
    "bench_mpc_step",
    "bench_scaling",
    "fit_exponent",
    "format_seconds",
    "format_table",
    "machine_info",
    "nh_exponents_text",
    "not_optimal_text",
    "run",
    "scaling_case",
    "write_json",
]
