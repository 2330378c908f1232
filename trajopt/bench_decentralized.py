"""Benchmarks of the decentralized convex MPC (issue 14), for ``trajopt bench``.

:func:`bench_decentralized` returns the JSON block ``decentralized``:

* ``agent_median_s``: one agent's solve at 7 agents (``paper_rigid(0)``), H = 10: the median
  wall time of one agent's program solved alone (a batch of one: the solver call and its data
  hand-over), each agent's program of each step's last round, over the states of a closed-loop
  run; measured side by side in the same process with the centralized fast ConvexMPC step on
  the same states (``central_fast_median_s``, and ``agent_speedup_vs_central``, their ratio);
* ``agent_share_median_s``: the same run's median amortised share of an agent solve inside the
  controller (a batched solver's call time divided by the ``agent_share_batch`` problems it
  solved together; less than a solve alone, and not what one agent's computer would spend),
  and ``agent_share_speedup_vs_central``;
* ``scaling``: rows ``agents, horizon, median_s, peak_memory_mb`` (plus the sweeps, colour
  rounds, guarded pairs and the solver's share) of a whole team step on
  :func:`~trajopt.scenario.sparse_rigid` teams, median over a few closed-loop steps; cases
  predicted (log-log fit of the measured ones) to exceed the budget are recorded as skipped with
  the prediction;
* ``scaling_exponent``: the least-squares exponent of team-step time against N, and
  ``scaling_cpu_exponent`` the same for the process's CPU time (on a shared machine the wall
  time also measures the other processes' load);
* ``convergence``: closed-loop steps to bearing error 1e-6 of the centralized fast ConvexMPC and
  of :class:`DecentralizedMPC` at the same horizon, per team size (``None``: not reached within
  the row's step budget), with the median step times of both runs.

Timings depend on the machine's load (:func:`trajopt.bench.machine_info` is stored with them).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from trajopt.bench import format_seconds, machine_info, peak_memory_mb, reset_peak_memory
from trajopt.scenario import sparse_rigid

#: Targets of issue 14 (reported beside the measurements, never asserted in a test).
TARGETS = {
    "agent_median_s": 5e-3,
    "agent_speedup_vs_central": 17.0,
    "n1000_h10_s": 1.0,
    "scaling_exponent": 1.15,
}
#: Levels: the team sizes of the scaling rows, closed-loop steps per row, per-row budget (s).
#: ``convergence``: (agents, horizon, step budget) of the closed-loop rows (7: ``paper_rigid(0)``,
#: more: ``sparse_rigid(n, 0)``; the larger teams only in the full run, whose rows take minutes).
LEVELS = {
    "full": {
        "agents": (7, 30, 100, 300, 1000), "steps": 3, "states": 12, "budget_s": 900.0,
        "convergence": ((7, 3, 300), (30, 3, 600), (100, 3, 1500)),
    },
    "quick": {
        "agents": (7, 30, 100, 300), "steps": 2, "states": 6, "budget_s": 300.0,
        "convergence": ((7, 3, 300),),
    },
    "report": {
        "agents": (7, 15, 30), "steps": 1, "states": 3, "budget_s": 30.0,
        "convergence": ((7, 2, 300),), "horizon": 4,
    },
}  # fmt: skip
#: Bearing error of the ``convergence`` rows.
CONVERGED = 1e-6


def _median(xs: list[float]) -> float | None:
    return float(np.median(xs)) if xs else None


def bench_agent(states: int = 12, horizon: int = 10, **options: Any) -> dict[str, Any]:
    """Agent solves of :class:`DecentralizedMPC` and centralized fast ConvexMPC steps on the
    same closed-loop states of ``paper_rigid(0)``, interleaved step by step (each controller
    from its own previous plan, after one untimed warm-up step). After each team step every
    agent's program of its last round is solved again alone (a batch of one, untimed by the
    step): the single-agent time; the controller's own per-agent figure is an amortised share
    of its batched calls."""
    from trajopt import scenario as S
    from trajopt.controllers.convex import ConvexMPC
    from trajopt.controllers.decentralized import DecentralizedMPC
    from trajopt.simulate import State, simulate

    sc = S.paper_rigid(0)
    tr = simulate(sc, ConvexMPC(horizon=horizon), steps=states)
    seq = [State(k, tr.positions[k], tr.rotations[k]) for k in range(len(tr.positions))]
    cen = ConvexMPC(horizon=horizon)
    dec = DecentralizedMPC(horizon=horizon, **options)
    for c in (cen, dec):
        c.reset(sc)
        c.step(seq[0])
        c.reset(sc)
    cen_t, dec_t, agent_share, agent_solver, rounds = [], [], [], [], []
    alone: list[float] = []
    batch: list[float] = []
    cen_cpu, dec_cpu = [], []
    for st in seq:
        t, c = time.perf_counter(), time.process_time()
        cen.step(st)
        cen_t.append(time.perf_counter() - t)
        cen_cpu.append(time.process_time() - c)
        t, c = time.perf_counter(), time.process_time()
        _, _, info = dec.step(st)
        dec_t.append(time.perf_counter() - t)
        dec_cpu.append(time.process_time() - c)
        agent_share.append(info["agent_share_median"])
        batch.append(info["agent_batch_median"])
        agent_solver.append(info["agent_solve_time"])
        rounds.append(info["rounds"])
        alone += solve_alone(dec)
    a, c, sh = _median(alone), _median(cen_t), _median(agent_share)
    return {
        "agents": sc.n,
        "horizon": horizon,
        "states": len(seq),
        "agent_median_s": a,
        "agent_share_median_s": sh,
        "agent_share_batch": _median(batch),
        "agent_solver_median_s": _median(agent_solver),
        "central_fast_median_s": c,
        "agent_speedup_vs_central": (c / a) if a and c else None,
        "agent_share_speedup_vs_central": (c / sh) if sh and c else None,
        "agent_alone_times_s": alone,
        "team_step_median_s": _median(dec_t),
        "central_cpu_median_s": _median(cen_cpu),
        "team_step_cpu_median_s": _median(dec_cpu),
        "rounds": _median(rounds),
        "central_times_s": cen_t,
        "team_times_s": dec_t,
    }


def solve_alone(ctrl: Any) -> list[float]:
    """Wall time (s) of each agent's current program (its step's last round) solved alone, a
    batch of one, by the in-process controller ``ctrl``'s own agent solver: the solver call and
    its data hand-over, as one agent's computer would run it."""
    out = []
    for g in ctrl.groups:
        prog = g.program()
        for row in range(len(g.owned)):
            t = time.perf_counter()
            g.solver.solve(prog, g.owned, np.array([row]), g.settings)
            out.append(time.perf_counter() - t)
    return out


def scaling_case(n: int, horizon: int, steps: int, seed: int = 0, **options: Any) -> dict:
    """Median wall time of a whole team step of :class:`DecentralizedMPC` on ``sparse_rigid(n,
    seed)`` over ``steps`` closed-loop steps, and the peak memory of the case."""
    from trajopt.controllers.decentralized import DecentralizedMPC
    from trajopt.simulate import simulate

    sc, graph = sparse_rigid(n, seed)
    c = DecentralizedMPC(horizon=horizon, **options)
    reset = reset_peak_memory()
    tr = simulate(sc, c, steps=steps)
    times = [float(i["wall_time"]) for i in tr.info]
    return {
        "agents": n,
        "horizon": horizon,
        "median_s": _median(times),
        "cpu_median_s": _median([float(i["cpu_time"]) for i in tr.info]),
        "peak_memory_mb": peak_memory_mb(),
        "peak_memory_is_per_case": reset,
        "steps": len(times),
        "times_s": times,
        "solver_median_s": _median([float(i["solver_time"]) for i in tr.info]),
        "agent_share_median_s": _median([i["agent_share_median"] for i in tr.info]),
        "agent_share_batch": _median([i["agent_batch_median"] for i in tr.info]),
        "agent_wall_share": _median([i["agent_wall_total"] / i["wall_time"] for i in tr.info]),
        "rounds": [i["rounds"] for i in tr.info],
        "guarded_pairs": [i["guarded_pairs"] for i in tr.info],
        "statuses": [str(s) for s in tr.status],
        "edges": int(sc.m),
        "graph_degree": graph.get("degree"),
    }


def convergence_case(n: int, horizon: int, budget: int, seed: int = 0, **options: Any) -> dict:
    """Steps to bearing error :data:`CONVERGED` of the centralized fast ConvexMPC and of
    :class:`DecentralizedMPC` (``options``) at the same horizon, on ``paper_rigid(0)`` (``n =
    7``) or ``sparse_rigid(n, seed)``, each within ``budget`` steps (``None``: not reached); the
    centralized one guards by the agents' rule beyond 20 agents (``guard="reachable"``),
    with the simulator's ``stop_reason`` and the steps it ran (a run can stop before the
    budget: a collision, a nonfinite state)."""
    from trajopt import scenario as S
    from trajopt.controllers.convex import ConvexMPC
    from trajopt.controllers.decentralized import DecentralizedMPC
    from trajopt.formation import ALL_PAIRS_MAX_AGENTS
    from trajopt.simulate import simulate

    sc = S.paper_rigid(0) if n == 7 else sparse_rigid(n, seed)[0]
    out: dict[str, Any] = {"agents": n, "horizon": horizon, "budget": budget, "scenario": sc.name}
    # beyond (H)'s all-pairs size the centralized MPC guards by the agents' rule
    guard = "reachable" if n > ALL_PAIRS_MAX_AGENTS else "horizon"
    out["central_guard"] = guard
    for key, ctrl in (
        ("central", ConvexMPC(horizon=horizon, guard=guard)),
        ("decentralized", DecentralizedMPC(horizon=horizon, **options)),
    ):
        t0 = time.perf_counter()
        tr = simulate(sc, ctrl, steps=budget, stop_tol=CONVERGED)
        out[f"{key}_steps"] = tr.steps_to(CONVERGED)
        out[f"{key}_final_error"] = float(tr.bearing_error[-1])
        out[f"{key}_stop_reason"] = str(tr.stop_reason)
        out[f"{key}_steps_run"] = int(tr.n_steps)
        out[f"{key}_step_median_s"] = _median([float(i["wall_time"]) for i in tr.info])
        out[f"{key}_statuses"] = sorted({str(s) for s in tr.status})
        out[f"{key}_wall_s"] = time.perf_counter() - t0
    c, d = out["central_steps"], out["decentralized_steps"]
    out["steps_ratio"] = (d / c) if c and d else None
    return out


def fit_agents_exponent(rows: list[dict], key: str = "median_s") -> dict[str, float] | None:
    """Least squares ``log t = a + b log N`` over the measured rows (``t = row[key]``, the
    wall time by default; ``"cpu_median_s"``: the CPU time); ``b`` is the exponent."""
    pts = [(r["agents"], r[key]) for r in rows if r.get(key)]
    if len(pts) < 2:
        return None
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    b, a = np.polyfit(x, y, 1)
    resid = y - (a + b * x)
    return {
        "exponent": float(b),
        "log_intercept": float(a),
        "rms_log_residual": float(np.sqrt(np.mean(resid**2))),
        "points": len(pts),
    }


def bench_decentralized(
    level: str = "quick",
    horizon: int | None = None,
    progress: Callable[[str], None] | None = None,
    **options: Any,
) -> dict[str, Any]:
    """The ``decentralized`` block of ``trajopt bench`` at ``level`` (:data:`LEVELS`), at
    ``horizon`` (default 10; 4 at the ``report`` level, the horizon of its centralized scaling
    rows); ``options`` go to :class:`DecentralizedMPC` (its defaults otherwise)."""
    cfg = LEVELS[level]
    horizon = int(cfg.get("horizon", 10)) if horizon is None else int(horizon)
    say = progress or (lambda s: None)
    from trajopt.provenance import code_fingerprint

    out: dict[str, Any] = {"level": level, "options": dict(options), "targets": TARGETS}
    out["code"] = code_fingerprint()
    out["date"] = time.strftime("%Y-%m-%d %H:%M:%S %z")
    out["machine_before"] = machine_info()
    say(f"decentralized: agent solves at 7 agents, H = {horizon} ...")
    agent = bench_agent(cfg["states"], horizon, **options)
    keys = ("agent_median_s", "agent_share_median_s", "agent_share_batch",
            "agent_solver_median_s", "central_fast_median_s", "agent_speedup_vs_central",
            "agent_share_speedup_vs_central")  # fmt: skip
    out.update({k: agent.get(k) for k in keys})
    out["agent"] = agent
    rows: list[dict] = []
    for n in cfg["agents"]:
        fit = fit_agents_exponent(rows)
        if fit is not None:
            pred = math.exp(fit["log_intercept"]) * n ** fit["exponent"]
            if pred * cfg["steps"] > cfg["budget_s"]:
                skipped = {"median_s": None, "peak_memory_mb": None, "skipped": True}
                rows.append({"agents": n, "horizon": horizon, **skipped, "predicted_s": pred})
                say(f"decentralized N={n}: skipped (predicted {pred:.3g} s per step)")
                continue
        say(f"decentralized N={n}, H={horizon} ...")
        rows.append(scaling_case(n, horizon, cfg["steps"], **options))
        say(f"decentralized N={n}: median {rows[-1]['median_s']:.3g} s per team step")
    out["scaling"] = rows
    fit = fit_agents_exponent(rows)
    out["scaling_fit"] = fit
    out["scaling_exponent"] = None if fit is None else fit["exponent"]
    cpu = fit_agents_exponent(rows, "cpu_median_s")
    out["scaling_cpu_fit"] = cpu
    out["scaling_cpu_exponent"] = None if cpu is None else cpu["exponent"]
    big = next((r for r in rows if r["agents"] == 1000 and r["horizon"] == 10), None)
    out["n1000_h10_s"] = None if big is None else big.get("median_s")
    conv = []
    for n, h, budget in cfg["convergence"]:
        say(f"decentralized: steps to {CONVERGED:g}, N={n}, H={h} ...")
        conv.append(convergence_case(n, h, budget, **options))
    out["convergence"] = conv
    out["machine_after"] = machine_info()
    return out


def format_lines(d: dict[str, Any]) -> list[str]:
    """The block as lines of the table ``trajopt bench`` prints."""
    DT = TARGETS
    a = d["agent"]
    lines = [
        f"DecentralizedMPC ({d['level']}), {a['agents']} agents, H = {a['horizon']}, "
        f"{a['states']} states (median wall time)",
        f"  one agent's solve, alone        {format_seconds(d['agent_median_s']):>10}   "
        f"target <= {format_seconds(DT['agent_median_s'])}",
        f"  agent's share of a batched call {format_seconds(d.get('agent_share_median_s')):>10}   "
        f"(call time / {format_seconds(d.get('agent_share_batch'), '')} problems solved together)",
        f"  centralized fast step, same run {format_seconds(d['central_fast_median_s']):>10}   "
        f"ratio to the solve alone {format_seconds(d['agent_speedup_vs_central'], '')}x "
        f"(target >= {DT['agent_speedup_vs_central']:g}x), to the share "
        f"{format_seconds(d.get('agent_share_speedup_vs_central'), '')}x",
        f"  whole team step                 {format_seconds(a['team_step_median_s']):>10}",
        "  team step on sparse random rigid graphs:",
        f"  {'N':>5} {'H':>3} {'median/step':>12} {'CPU/step':>10} {'peak MB':>8}  note",
    ]
    for r in d["scaling"]:
        if r.get("skipped"):
            note = f"skipped, predicted {format_seconds(r.get('predicted_s'))}"
        else:
            note = ", ".join(sorted(set(r["statuses"])))
        lines.append(
            f"  {r['agents']:>5} {r['horizon']:>3} {format_seconds(r['median_s']):>12} "
            f"{format_seconds(r.get('cpu_median_s')):>10} "
            f"{format_seconds(r.get('peak_memory_mb'), ''):>8}  {note}"
        )
    exp, cpu = d.get("scaling_exponent"), d.get("scaling_cpu_exponent")
    lines.append(
        "  fitted exponent of team-step time vs N: "
        + ("-" if exp is None else f"{exp:.2f}")
        + ("" if cpu is None else f" (CPU time {cpu:.2f})")
        + f" (target <= {DT['scaling_exponent']})"
    )
    big = d.get("n1000_h10_s")
    lines.append(
        "  1000 agents, H = 10: "
        + ("not run" if big is None else f"{format_seconds(big)} per team step")
        + f" (target <= {format_seconds(DT['n1000_h10_s'])} per team step)"
    )
    return lines


__all__ = [
    "CONVERGED",
    "LEVELS",
    "TARGETS",
    "bench_agent",
    "bench_decentralized",
    "convergence_case",
    "fit_agents_exponent",
    "format_lines",
    "scaling_case",
    "solve_alone",
]
