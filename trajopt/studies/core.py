"""The MPC horizon study and the convex-vs-IPOPT Monte Carlo of ``comparison.pdf`` (issue 5,
items 2 and 3).

:func:`horizon_study` and :func:`monte_carlo` take a :class:`trajopt.report.ReportConfig` (any
object with ``quick``, ``seed``, ``jobs``, ``progress`` and ``controllers``) and return the
mapping that :func:`trajopt.report.render_study` sets on the page: ``text``, ``config``,
``tables`` (mappings with the fields of :class:`trajopt.report.Table`; the report writes each as a
CSV file, the per-run tables included), ``figures`` (``(draw, caption)`` pairs, vector graphics)
and ``summary`` (numbers for ``report-summary.json``; ``computed`` and ``skipped`` count the runs
done now and found done).

Runs
----
Every closed-loop run is a :class:`StudyRun` (a frozen spec with a stable id) computed by
:func:`compute_run`, a pure function of the spec, through :func:`trajopt.sweep.run_tasks`: each
finished run is written at once to ``<out>/studies/<study>/runs/<id>.json`` by atomic rename, so
an interrupted study resumes where it stopped and a second call with the same output directory
recomputes nothing. The output directory is ``out_dir`` if given, else ``cfg.out_dir`` if the
configuration has one, else a temporary directory removed afterwards (the returned text says
which). Parallel runs use joblib's loky processes, ``cfg.jobs`` of them (2 when ``None``).

Only the methods whose controller is listed in ``cfg.controllers`` run (the text names the ones
left out); with the default configuration that is all of them.

Outcomes
--------
A Monte Carlo run succeeds when its bearing error ``phi`` (eq. (7)) falls below
:data:`SUCCESS_TOL` within the step budget (the run stops there). :func:`outcome` sorts every
other run by why it ended: ``stalled`` when every step's solve ended ``"optimal"`` and ``phi``
fell by less than :data:`STALL_DECREASE` (relative) over the last :data:`STALL_WINDOW` steps (the
closed loop sits where the controller's own successful optimisation no longer moves it: a local
minimum of the receding-horizon problem, not a solver failure), ``slow`` when it was still
decreasing as the budget ran out, ``solver failures`` when some solves did not end
``"optimal"``, ``collision`` when the simulator refused a step. The outcome is computed from the
stored run files, so changing these thresholds needs no recomputation.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import shutil
import statistics
import tempfile
import time
import warnings
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import InputError
from trajopt.jsonio import jsonable
from trajopt.lie import exp_so3, random_rotation, rotation_angle
from trajopt.provenance import code_fingerprint
from trajopt.scenario import Scenario, named
from trajopt.studies.result import FigureSpec, StudyResult
from trajopt.tables import Table

Array = NDArray[np.float64]

# ------------------------------------------------------------------------------------ constants
#: A Monte Carlo run succeeds when the bearing error falls below this (issue 5, item 3).
SUCCESS_TOL = 1e-6
#: Coarser threshold reported beside the success rate (the run reached the target's basin).
COARSE_TOL = 1e-3
#: Stall test: steps looked back over, and the largest relative decrease of phi over them.
STALL_WINDOW = 25
STALL_DECREASE = 0.01
#: Initial-condition classes of the Monte Carlo, in table order.
IC_CLASSES = ("random", "near-pi", "near-collinear", "near-pi-collinear")
#: ``near-pi``: every body is turned by ``pi - delta`` about a random axis from its desired
#: attitude, ``delta`` uniform in this interval (rad).
NEAR_PI_DELTA = (1e-3, 5e-3)
#: ``near-pi``: standard deviation of the position offsets from the desired positions (as
#: :func:`trajopt.scenario.paper`).
NEAR_PI_POSITION_NOISE = 0.3
#: ``near-collinear``: every agent lies within this distance of one line, so the second and the
#: third singular values of the centred positions are at most ``COLLINEAR_OFFSET * sqrt(n)``.
COLLINEAR_OFFSET = 0.05
#: ``near-collinear``: length of the segment the agents are spread along, and the jitter of their
#: even spacing (fraction of the spacing).
COLLINEAR_LENGTH = 3.0
COLLINEAR_JITTER = 0.2
#: ``random`` and ``near-pi`` positions are redrawn until every pair is at least this far apart.
MIN_START_DISTANCE = 0.3


# ---------------------------------------------------------------------------- initial conditions
def random_axes(rng: np.random.Generator, n: int) -> Array:
    """``n`` unit vectors uniform on the sphere."""
    a = rng.standard_normal((n, 3))
    return a / np.linalg.norm(a, axis=1, keepdims=True)


def near_pi_rotations(
    desired_rotations: Array,
    rng: np.random.Generator,
    delta: tuple[float, float] = NEAR_PI_DELTA,
) -> Array:
    """Attitudes ``R_i = R*_i exp(hat((pi - d_i) a_i))``: each body turned by ``pi - d_i`` about a
    random axis ``a_i`` from its desired attitude ``R*_i``, ``d_i`` uniform in ``delta``.

    The angle of ``R*_i^T R_i`` is ``pi - d_i``; independent axes make the error impossible to
    undo by one common rotation (a trivial motion of the bearings).
    """
    lo, hi = delta
    if not 0 < lo <= hi < math.pi:
        raise InputError(f"delta must satisfy 0 < lo <= hi < pi, got {delta!r}")
    Rd = np.asarray(desired_rotations, dtype=float)
    n = Rd.shape[0]
    d = rng.uniform(lo, hi, n)
    turn = exp_so3((math.pi - d)[:, None] * random_axes(rng, n))
    return Rd @ turn


def near_collinear_positions(
    n: int,
    rng: np.random.Generator,
    center: Array | None = None,
    length: float = COLLINEAR_LENGTH,
    offset: float = COLLINEAR_OFFSET,
    jitter: float = COLLINEAR_JITTER,
) -> Array:
    """``n`` positions near a random line through ``center``: evenly spaced along a segment of
    ``length`` (spacing jittered by ``jitter`` of itself, agents in random order), each displaced
    transversally by a point uniform in a disc of radius ``offset``.

    Every agent is within ``offset`` of the line, so the second and third singular values of the
    centred positions are at most ``offset * sqrt(n)``; neighbours along the line are at least
    ``(1 - 2 jitter) length / (n - 1) - 2 offset`` apart.
    """
    if n < 2:
        raise InputError(f"n must be >= 2, got {n}")
    if not 0 <= jitter < 0.5:
        raise InputError(f"jitter must be in [0, 0.5), got {jitter}")
    c = np.zeros(3) if center is None else np.asarray(center, dtype=float)
    u = random_axes(rng, 1)[0]
    e1 = np.cross(u, np.eye(3)[int(np.argmin(np.abs(u)))])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    spacing = length / (n - 1)
    t = np.linspace(-length / 2, length / 2, n) + jitter * spacing * rng.uniform(-1, 1, n)
    t = t[rng.permutation(n)]
    r = offset * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(0, 2 * math.pi, n)
    perp = (r * np.cos(phi))[:, None] * e1 + (r * np.sin(phi))[:, None] * e2
    return c + t[:, None] * u + perp


def centred_singular_values(positions: Array) -> Array:
    """Singular values (descending) of the positions minus their centroid (collinearity test)."""
    P = np.asarray(positions, dtype=float)
    return np.linalg.svd(P - P.mean(axis=0), compute_uv=False)


def _min_distance(P: Array) -> float:
    d = np.linalg.norm(P[:, None] - P[None], axis=-1)
    d[np.diag_indices(len(P))] = np.inf
    return float(d.min())


def initial_condition(
    target: Scenario, ic_class: str, rng: np.random.Generator
) -> tuple[Array, Array]:
    """Initial ``(positions, rotations)`` of class ``ic_class`` for the desired formation of
    ``target`` (which must carry ``desired_positions``).

    * ``random``: positions uniform in the bounding cube of the desired positions (at least
      3 wide), attitudes Haar-uniform;
    * ``near-pi``: desired positions plus N(0, 0.3^2) noise, attitudes :func:`near_pi_rotations`;
    * ``near-collinear``: :func:`near_collinear_positions` about the desired centroid,
      attitudes Haar-uniform;
    * ``near-pi-collinear``: both: near-collinear positions, attitudes turned by nearly pi.

    ``random`` and ``near-pi`` positions are redrawn until every pair is at least
    :data:`MIN_START_DISTANCE` apart.
    """
    if target.desired_positions is None:
        raise InputError(f"scenario '{target.name}' has no desired_positions")
    Pd = target.desired_positions
    n = target.n
    Rd = (
        target.desired_rotations
        if target.desired_rotations is not None
        else np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    )
    if ic_class in ("near-collinear", "near-pi-collinear"):
        P = near_collinear_positions(n, rng, center=Pd.mean(axis=0))
        if ic_class == "near-collinear":
            return P, random_rotation(rng, n)
        return P, near_pi_rotations(Rd, rng)
    if ic_class not in ("random", "near-pi"):
        raise InputError(f"unknown initial-condition class '{ic_class}' (choose {IC_CLASSES})")
    lo = Pd.min(axis=0)
    width = np.maximum(Pd.max(axis=0) - lo, 3.0)
    for _ in range(1000):
        if ic_class == "random":
            P = lo + width * rng.random((n, 3))
        else:
            P = Pd + NEAR_PI_POSITION_NOISE * rng.standard_normal((n, 3))
        if _min_distance(P) >= MIN_START_DISTANCE:
            break
    else:  # pragma: no cover - needs an absurdly crowded target
        raise InputError(f"no separated initial positions found for '{target.name}'")
    R = random_rotation(rng, n) if ic_class == "random" else near_pi_rotations(Rd, rng)
    return P, R


def ic_generator(seed: int, ic_class: str, index: int) -> np.random.Generator:
    """The generator of Monte Carlo initial condition ``index`` of class ``ic_class``.

    ``SeedSequence(seed, spawn_key=(class number, index))``: independent of every plain
    ``default_rng(seed)`` stream (e.g. the one :func:`trajopt.scenario.random_rigid` draws the
    target with; ``default_rng([0, 0, 0])`` would repeat ``default_rng(0)``, trailing zero words
    are padding in numpy's SeedSequence).
    """
    if ic_class not in IC_CLASSES:
        raise InputError(f"unknown initial-condition class '{ic_class}' (choose {IC_CLASSES})")
    key = (IC_CLASSES.index(ic_class), int(index))
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=key))


# ------------------------------------------------------------------------------------ run specs
@dataclass(frozen=True)
class Method:
    """A controller of the studies: registry name, horizon (mpc, ipopt) and IPOPT starts."""

    label: str
    controller: str
    horizon: int | None = None
    starts: int = 1


@dataclass(frozen=True)
class StudyRun:
    """One closed-loop run of a study; its result is a pure function of these fields.

    ``scenario`` is a built-in name (``paper-rigid``, ``random-rigid-N``) drawn with ``seed``; for
    the Monte Carlo (``ic`` set) ``seed`` draws the target formation ``random_rigid(N, seed)`` and
    the initial state is :func:`initial_condition` of class ``ic`` drawn with
    :func:`ic_generator` ``(ic_seed, ic, index)``.
    """

    study: str
    scenario: str
    seed: int
    method: str
    controller: str
    horizon: int | None
    starts: int
    steps: int
    stop_tol: float | None
    ic: str | None = None
    index: int | None = None
    ic_seed: int | None = None
    #: :func:`code_fingerprint` of the library that computes the run: part of the spec (so a
    #: stored result of other code is recomputed, never reused) but not of the file name.
    code: str = ""

    @property
    def id(self) -> str:
        if self.ic is not None:
            return f"{self.ic}__i{self.index:03d}__t{self.seed}__{self.method}"
        h = f"__H{self.horizon}" if self.horizon is not None else ""
        return f"{self.scenario}__s{self.seed}__{self.method}{h}"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> StudyRun:
        return cls(**dict(d))


def build_scenario(run: StudyRun) -> Scenario:
    """The scenario of a run (for the Monte Carlo: the target with the generated initial state)."""
    from trajopt.scenario import NonRigidWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NonRigidWarning)
        base = named(run.scenario, run.seed)
    if run.ic is None:
        return base
    if run.index is None or run.ic_seed is None:
        raise InputError(f"run {run.id}: a Monte Carlo run needs index and ic_seed")
    rng = ic_generator(run.ic_seed, run.ic, run.index)
    P, R = initial_condition(base, run.ic, rng)
    return dataclasses.replace(
        base.with_initial_state(P, R), name=f"mc-{run.ic}-{run.index:03d}", seed=None
    )


def build_controller(run: StudyRun):
    """A fresh controller for a run (never one reused from an earlier run: a reused ConvexMPC
    starts its solver from the previous run's state and gives different last digits, so a
    result would depend on which runs its process computed before)."""
    from trajopt.controllers import make_controller

    options: dict[str, Any] = {}
    if run.controller == "ipopt" and run.starts > 1:
        options["starts"] = run.starts
    return make_controller(run.controller, run.horizon, **options)


def _finite(values: Iterable[Any]) -> list[float]:
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            continue
        if math.isfinite(float(v)):
            out.append(float(v))
    return out


def run_metrics(traj, scenario: Scenario) -> dict[str, Any]:
    """Study metrics of one trajectory, beyond :func:`trajopt.sweep.summarize`.

    Step times exclude step 0 (it includes one-off set-up: a program's first solve, IPOPT's cold
    start; reported alone as ``first_step_s``). Tightness keys (ConvexMPC and GreedyRelaxation
    only): the largest ``so3_distance`` (``max |sigma(X) - 1|`` over the plan's lifted
    attitudes), the largest ``rounding_gap`` and ``lift_rank_max`` and the smallest
    ``lift_eigengap_min`` over the run, and the fraction of steps whose lifted plan is rank one.
    """
    times = [float(t) for t in traj.solve_time]
    later = times[1:] or times
    err = np.asarray(traj.bearing_error, dtype=float)
    k = traj.n_steps
    optimal = int(np.sum(traj.status == "optimal"))
    out: dict[str, Any] = {
        "converged": bool(err[-1] < SUCCESS_TOL),
        "reached_coarse": bool(np.any(err < COARSE_TOL)),
        "min_error": float(err.min()),
        "optimal_fraction": optimal / k if k else 1.0,
        "first_step_s": times[0] if times else None,
        "median_step_s": statistics.median(later) if later else None,
        "max_step_s": max(later) if later else None,
        "total_solve_s": float(sum(times)),
    }
    w = min(STALL_WINDOW, k)
    before = err[-1 - w] if w else err[-1]
    decrease = (before - err[-1]) / before if before > 0 else 0.0
    out["window_decrease"] = float(decrease)
    infos = traj.info
    out["fallbacks"] = sum(1 for i in infos if i.get("fallback"))
    so3 = _finite(i.get("so3_distance") for i in infos)
    if so3:
        ranks = _finite(i.get("lift_rank_max") for i in infos)
        out |= {
            "max_so3_distance": max(so3),
            "min_singular_value": min(_finite(i.get("singular_values_min") for i in infos)),
            "max_rounding_gap": max(_finite(i.get("rounding_gap") for i in infos), default=None),
            "max_lift_rank": int(max(ranks)) if ranks else None,
            "rank_one_fraction": sum(r == 1 for r in ranks) / len(ranks) if ranks else None,
            "min_lift_eigengap": min(_finite(i.get("lift_eigengap_min") for i in infos)),
        }
    iters = _finite(i.get("iterations") for i in infos)
    if iters:
        out["median_iterations"] = statistics.median(iters)
    return {key: jsonable(v, "none") for key, v in out.items()}


#: Outcomes of :func:`outcome`, in table order.
OUTCOMES = ("converged", "stalled", "slow", "solver failures", "collision", "error")


def outcome(record: Mapping[str, Any]) -> str:
    """Why a run ended (module docstring, "Outcomes"), from its stored result."""
    if record.get("status") != "ok":
        return "error"
    if record.get("converged"):
        return "converged"
    if str(record.get("stop_reason") or "").startswith(("collision", "nonfinite_state")):
        return "collision"  # the simulator refused the step (an edge too short, or overflow)
    if (record.get("optimal_fraction") or 0.0) < 1.0:
        return "solver failures"
    steps = int(record.get("steps_run") or 0)
    if steps >= STALL_WINDOW and (record.get("window_decrease") or 0.0) < STALL_DECREASE:
        return "stalled"
    return "slow"


def initial_metrics(scenario: Scenario) -> dict[str, Any]:
    """Largest attitude angle from the desired one and the collinearity of the initial positions."""
    out: dict[str, Any] = {}
    if scenario.desired_rotations is not None:
        rel = np.swapaxes(scenario.desired_rotations, -1, -2) @ scenario.rotations
        ang = rotation_angle(rel)
        out["initial_max_angle"] = float(ang.max())
        out["initial_min_angle"] = float(ang.min())
    sv = centred_singular_values(scenario.positions)
    out["initial_sv2_ratio"] = float(sv[1] / sv[0])
    return out


def compute_run(run: StudyRun) -> dict[str, Any]:
    """Run one :class:`StudyRun` in closed loop; the JSON-ready result (``status`` ``"ok"`` or
    ``"error: ..."``; a failing run is a result, never an exception)."""
    from trajopt import sweep
    from trajopt.simulate import simulate

    t0 = time.perf_counter()
    c0 = time.process_time()
    result: dict[str, Any] = {
        "study": run.study,
        "scenario": run.scenario,
        "seed": run.seed,
        "method": run.method,
        "controller": run.controller,
        "horizon": run.horizon,
        "starts": run.starts,
        "ic": run.ic,
        "index": run.index,
        "steps": run.steps,
        "stop_tol": run.stop_tol,
    }
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            scenario = build_scenario(run)
            result |= initial_metrics(scenario)
            ctrl = build_controller(run)
            traj = simulate(scenario, ctrl, steps=run.steps, stop_tol=run.stop_tol)
            result |= sweep.summarize(traj, scenario)
            result = {k: v for k, v in result.items() if not k.startswith("mean_")}
            result |= run_metrics(traj, scenario)
            result["error_series"] = [jsonable(float(e), "none") for e in traj.bearing_error]
            result["status"] = "ok"
        except Exception as exc:  # recorded, never raised: one bad run must not stop a study
            msg = " ".join(str(exc).split())
            result["status"] = f"error: {type(exc).__name__}: {msg}"[:500]
    messages = Counter(f"{w.category.__name__}: {w.message}" for w in caught)
    result["warnings"] = sum(messages.values())
    result["wall_s"] = time.perf_counter() - t0
    result["cpu_s"] = time.process_time() - c0
    return {k: jsonable(v, "none") for k, v in result.items()}


# ------------------------------------------------------------------------------ running a study
@contextlib.contextmanager
def _study_dir(cfg: Any, out_dir: str | Path | None, study: str):
    """``(path, note)``: ``<out>/studies/<study>``, or a temporary directory removed on exit."""
    base = out_dir if out_dir is not None else getattr(cfg, "out_dir", None)
    if base is not None:
        path = Path(base) / "studies" / study
        path.mkdir(parents=True, exist_ok=True)
        yield (
            path,
            f"Run files: {path}/runs/*.json, every field of every run in {path}/runs.csv (a "
            "second call resumes from them).",
        )
        return
    tmp = Path(tempfile.mkdtemp(prefix=f"trajopt-{study}-"))
    try:
        yield (
            tmp,
            "Run files: a temporary directory, removed afterwards (no output directory was "
            "given; pass out_dir to keep them and to resume an interrupted study).",
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _jobs(cfg: Any) -> int:
    jobs = getattr(cfg, "jobs", None)
    return 2 if jobs is None else int(jobs)


def run_study(
    runs: Sequence[StudyRun], out: Path, cfg: Any, desc: str
) -> tuple[list[dict[str, Any]], list[str], list[str]]:
    """Every run of ``runs`` through :func:`trajopt.sweep.run_tasks` (resumable, parallel)."""
    from trajopt.sweep import run_tasks

    if not runs:
        return [], [], []
    return run_tasks(
        runs,
        out,
        compute_run,
        jobs=_jobs(cfg),
        progress=bool(getattr(cfg, "progress", False)),
        desc=desc,
    )


def write_runs_csv(path: Path, records: Sequence[Mapping[str, Any]]) -> Path:
    """Every scalar field of every run record as one CSV (``id`` first, then in first-seen
    order; the per-step ``error_series`` stays in the run files), written atomically."""
    import csv
    import io

    from trajopt.jsonio import atomic_write_text

    cols: dict[str, None] = {"id": None}
    for r in records:
        for k, v in r.items():
            if not isinstance(v, list | dict):
                cols.setdefault(k, None)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(cols))
    for r in records:
        w.writerow(["" if r.get(k) is None else r.get(k) for k in cols])
    return atomic_write_text(path, buf.getvalue())


def _allowed(cfg: Any, methods: Sequence[Method]) -> tuple[list[Method], list[Method]]:
    wanted = getattr(cfg, "controllers", None)
    if wanted is None:
        return list(methods), []
    keep = [m for m in methods if m.controller in wanted]
    return keep, [m for m in methods if m.controller not in wanted]


def _median(values: Iterable[Any]) -> float | None:
    v = _finite(values)
    return statistics.median(v) if v else None


def _max(values: Iterable[Any]) -> float | None:
    v = _finite(values)
    return max(v) if v else None


def _ms(x: Any) -> float | None:
    return None if x is None else 1e3 * float(x)


def _pct(k: int, n: int) -> str:
    return f"{k}/{n} ({100.0 * k / n:.0f}%)" if n else "0/0"


def _ok(records: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in records if r.get("status") == "ok"]


# ---------------------------------------------------------------------------------- horizon study
#: Step caps of the full horizon study by horizon (the runs stop earlier at ``stop_tol``).
HORIZON_STEP_CAPS = ((3, 300), (10, 200), (10**9, 150))


@dataclass(frozen=True)
class HorizonSettings:
    """Grid of :func:`horizon_study`; :meth:`make` gives the quick and the full one."""

    horizons: tuple[int, ...]
    scenarios: tuple[tuple[str, int], ...]
    methods: tuple[str, ...] = ("mpc", "ipopt")
    caps: tuple[tuple[int, int], ...] = HORIZON_STEP_CAPS
    stop_tol: float = 1e-8

    @classmethod
    def make(cls, cfg: Any, **overrides: Any) -> HorizonSettings:
        seed = int(getattr(cfg, "seed", 0))
        if getattr(cfg, "quick", False):
            base: dict[str, Any] = {
                "horizons": (1, 3),
                "scenarios": (("paper-rigid", seed), ("random-rigid-4", seed)),
                "caps": ((10**9, 40),),
            }
        else:
            base = {
                "horizons": (1, 2, 3, 5, 10, 20),
                "scenarios": (
                    ("paper-rigid", seed),
                    ("random-rigid-5", seed),
                    ("random-rigid-5", seed + 1),
                ),
            }
        steps = overrides.pop("steps", None)
        base.update(overrides)
        if steps is not None:
            base["caps"] = ((10**9, int(steps)),)
        return cls(**base)

    def steps_for(self, horizon: int) -> int:
        return next(cap for h, cap in self.caps if horizon <= h)

    def runs(self, methods: Sequence[str]) -> list[StudyRun]:
        return [
            StudyRun(
                study="horizon",
                scenario=name,
                seed=seed,
                method=m,
                controller=m,
                horizon=h,
                starts=1,
                steps=self.steps_for(h),
                stop_tol=self.stop_tol,
                code=code_fingerprint(),
            )
            for name, seed in self.scenarios
            for m in methods
            for h in self.horizons
        ]

    def caps_text(self) -> str:
        parts, lo = [], 1
        for h, cap in self.caps:
            hs = [x for x in self.horizons if lo <= x <= h]
            if hs:
                parts.append(f"{cap} steps for H in {{{', '.join(map(str, hs))}}}")
            lo = h + 1
        return "; ".join(parts)


#: Columns of the per-run horizon table (the run files hold more, see :func:`write_runs_csv`).
HORIZON_RUN_COLUMNS = (
    "scenario",
    "controller",
    "H",
    "steps run",
    "steps to 1e-6",
    "final error",
    "total cost",
    "energy",
    "median step [ms]",
    "worst step [ms]",
    "failed solves",
    "max SO(3) distance",
    "max rounding gap",
    "max lift rank",
)
HORIZON_SUMMARY_COLUMNS = (
    "controller",
    "H",
    "runs",
    "reached 1e-6",
    "median steps to 1e-6",
    "median total cost",
    "median energy",
    "median step [ms]",
    "worst step [ms]",
    "failed solves",
    "max SO(3) distance",
    "max rounding gap",
    "max lift rank",
)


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
    "max SO(3) distance": ".2e",
    "max rounding gap": ".2e",
    "initial error": ".3g",
    "median final error": ".2e",
    "worst final error": ".2e",
    "median run [s]": ".3g",
    "wall [s]": ".3g",
}
HORIZON_RUN_FORMATS = tuple(COLUMN_FORMATS.get(c) for c in HORIZON_RUN_COLUMNS)
HORIZON_SUMMARY_FORMATS = tuple(COLUMN_FORMATS.get(c) for c in HORIZON_SUMMARY_COLUMNS)


def _horizon_row(r: dict[str, Any]) -> list[Any]:
    ok = r.get("status") == "ok"
    return [
        f"{r['scenario']} s{r['seed']}",
        r["controller"],
        r["horizon"],
        r.get("steps_run") if ok else r.get("status"),
        r.get("steps_to_1e-6"),
        r.get("final_error"),
        r.get("total_cost"),
        r.get("energy"),
        _ms(r.get("median_step_s")),
        _ms(r.get("max_step_s")),
        r.get("failures"),
        r.get("max_so3_distance"),
        r.get("max_rounding_gap"),
        r.get("max_lift_rank"),
    ]


def _horizon_summary(records: list[dict[str, Any]], methods: Sequence[str], horizons) -> list:
    rows = []
    for m in methods:
        for h in horizons:
            rs = [r for r in records if r["controller"] == m and r["horizon"] == h]
            ok = _ok(rs)
            reached = [r for r in ok if r.get("steps_to_1e-6") is not None]
            rows.append(
                [
                    m,
                    h,
                    len(rs),
                    f"{len(reached)}/{len(rs)}",
                    _median(r["steps_to_1e-6"] for r in reached),
                    _median(r.get("total_cost") for r in ok),
                    _median(r.get("energy") for r in ok),
                    _ms(_median(r.get("median_step_s") for r in ok)),
                    _ms(_max(r.get("max_step_s") for r in ok)),
                    sum(int(r.get("failures") or 0) for r in ok),
                    _max(r.get("max_so3_distance") for r in ok),
                    _max(r.get("max_rounding_gap") for r in ok),
                    _max(r.get("max_lift_rank") for r in ok),
                ]
            )
    return rows


COLORS = {
    "mpc": "tab:blue",
    "ipopt": "tab:orange",
    "ipopt-ms3": "tab:red",
    "greedy": "tab:green",
    "gradient": "tab:purple",
}
MARKERS = ("o", "s", "^", "D", "v", "P")


def _draw_horizon(records: list[dict[str, Any]], settings: HorizonSettings) -> Callable:
    ok = _ok(records)

    def draw(sub) -> None:
        axes = sub.subplots(2, 2).ravel()
        panels = (
            ("total_cost", "closed-loop total cost (eq. (17))", False),
            ("steps_to_1e-6", "steps to bearing error < 1e-6", False),
            ("energy", "energy part of the cost", False),
            ("median_step_s", "time per step [s] (median; dashed: worst)", True),
        )
        for ax, (key, label, log_y) in zip(axes, panels, strict=True):
            for k, (name, seed) in enumerate(settings.scenarios):
                for m in settings.methods:
                    rs = sorted(
                        (
                            r
                            for r in ok
                            if r["scenario"] == name and r["seed"] == seed and r["controller"] == m
                        ),
                        key=lambda r: r["horizon"],
                    )
                    if key == "steps_to_1e-6":  # not reached: drawn at the run's length
                        pts = [
                            (r["horizon"], r[key] if r.get(key) is not None else r.get("steps_run"))
                            for r in rs
                        ]
                    else:
                        pts = [(r["horizon"], r.get(key)) for r in rs]
                    keep = [(x, y, r) for (x, y), r in zip(pts, rs, strict=True) if y is not None]
                    xs = [x for x, _, _ in keep]
                    ys = [y for _, y, _ in keep]
                    if not xs:
                        continue
                    color = COLORS.get(m, "k")
                    marker = MARKERS[k % len(MARKERS)]
                    ax.plot(
                        xs,
                        ys,
                        marker=marker,
                        color=color,
                        lw=1.2,
                        ms=4,
                        label=f"{m}, {name} s{seed}",
                    )
                    late = [(x, y) for x, y, r in keep if r.get("steps_to_1e-6") is None]
                    if late:  # hollow: the run did not reach 1e-6 within its cap
                        ax.plot(
                            [x for x, _ in late],
                            [y for _, y in late],
                            ls="none",
                            marker=marker,
                            ms=4,
                            color=color,
                            mfc="white",
                        )
                    if key == "median_step_s":
                        ws = [r.get("max_step_s") for r in rs if r.get(key) is not None]
                        ax.plot(xs, ws, ls="--", color=COLORS.get(m, "k"), lw=0.8)
            ax.set_xscale("log")
            ax.set_xticks(list(settings.horizons))
            ax.set_xticklabels([str(h) for h in settings.horizons])
            ax.minorticks_off()
            if log_y:
                ax.set_yscale("log")
            ax.set_xlabel("horizon H", fontsize=8)
            ax.set_title(label, fontsize=8.5)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
        handles, labels = axes[0].get_legend_handles_labels()
        if handles:
            sub.legend(handles, labels, loc="lower center", ncol=3, fontsize=6.5, frameon=False)
        sub.subplots_adjust(left=0.09, right=0.98, top=0.95, bottom=0.17, hspace=0.42, wspace=0.25)

    return draw


def horizon_study(cfg: Any, out_dir: str | Path | None = None, **overrides: Any) -> StudyResult:
    """MPC horizon study (issue 5, item 2): ConvexMPC and IpoptMPC for each H of the grid on
    ``paper_rigid`` and random rigid scenarios (:class:`HorizonSettings`; ``overrides`` replace
    its fields, ``steps=N`` caps every run at N steps).

    Per run: closed-loop total cost and energy (eq. (17)), steps to bearing error 1e-6, median
    and worst time per step (step 0 excluded: it includes one-off set-up, shown alone),
    and for ConvexMPC the relaxation tightness over the run (largest distance of a planned lifted
    attitude from SO(3), largest rounding gap, largest rank of a lift). Returns the mapping of
    :func:`trajopt.report.render_study` (see the module docstring).
    """
    settings = HorizonSettings.make(cfg, **overrides)
    all_methods = [Method(m, m, None) for m in settings.methods]
    keep, skipped = _allowed(cfg, all_methods)
    methods = [m.label for m in keep]
    runs = settings.runs(methods)
    t0 = time.perf_counter()
    with _study_dir(cfg, out_dir, "horizon") as (out, where):
        records, computed, done = run_study(runs, out, cfg, "horizon study")
        write_runs_csv(out / "runs.csv", records)
    wall = time.perf_counter() - t0
    ok = _ok(records)
    scen = ", ".join(f"{n}({s})" for n, s in settings.scenarios)
    text = [
        f"Grid: H in {{{', '.join(map(str, settings.horizons))}}} for "
        f"{', '.join(methods) or 'no controller'} (ConvexMPC with the conv(SO(3)) LMI, and the "
        f"nonconvex IpoptMPC on SO(3), both with their default options) on {scen}: "
        f"{len(runs)} closed-loop runs on the exact plant. Every run stops once the bearing error "
        f"is below {settings.stop_tol:g} or at its step cap ({settings.caps_text()})"
        + (
            "; the long horizons get the smaller caps because ConvexMPC's time per step grows "
            "with H (tables below)"
            if len({settings.steps_for(h) for h in settings.horizons}) > 1
            else ""
        )
        + "; a run that has not reached 1e-6 by its cap shows '-' in 'steps to 1e-6'.",
        "Time per step is the wall time of the controller's step() (solver plus model set-up) "
        "over steps 1.., median and worst; step 0 is left out because it includes one-off "
        "set-up (a program's first solve, IPOPT's cold start); its time is the 'first_step_s' "
        "column of the per-run CSV. Times were "
        f"measured with {_jobs(cfg)} runs in parallel, so they include contention between them. "
        "Tightness (ConvexMPC only): 'max SO(3) distance' is the largest |sigma(X) - 1| over "
        "every planned lifted attitude X = A(Z) of every step (0: the relaxation returned "
        "rotations), 'max rounding gap' the largest increase of the program's objective when "
        "every Z is replaced by its rank-one rounding, 'max lift rank' the largest numerical "
        "rank of a Z.",
        f"{len(computed)} runs computed now, {len(done)} found done; {wall:.0f} s. {where}",
    ]
    if skipped:
        text.append(
            "Not run (not in the configuration's controllers): "
            + ", ".join(m.label for m in skipped)
            + "."
        )
    failed = [r for r in records if r.get("status") != "ok"]
    if failed:
        text.append(
            f"{len(failed)} runs raised: "
            + "; ".join(f"{r['id']}: {r['status']}" for r in failed[:5])
        )
    text += _horizon_findings(records, settings, methods)
    summary_rows = _horizon_summary(records, methods, settings.horizons)
    tables = [
        {
            "key": "horizon_summary",
            "title": "Horizon study, per controller and H (medians over the scenarios)",
            "columns": list(HORIZON_SUMMARY_COLUMNS),
            "rows": summary_rows,
            "caption": "Failed solves: steps whose solve did not end 'optimal', summed. Worst "
            "step: the largest over the runs.",
            "csv": "horizon_summary.csv",
            "formats": list(HORIZON_SUMMARY_FORMATS),
        },
        {
            "key": "horizon_runs",
            "title": "Horizon study, one row per run",
            "columns": list(HORIZON_RUN_COLUMNS),
            "rows": [_horizon_row(r) for r in records],
            "caption": "Raw numbers in horizon_runs.csv. '-' in steps to 1e-6: not reached "
            "within the cap.",
            "csv": "horizon_runs.csv",
            "formats": list(HORIZON_RUN_FORMATS),
        },
    ]
    figures = []
    if ok:
        figures.append(
            (
                _draw_horizon(records, settings),
                "Horizon study: closed-loop cost, steps to 1e-6, energy and time per step "
                "against the horizon H (log axes for H and for time). Colour: controller; "
                "marker: scenario. Hollow markers: runs that did not reach 1e-6 within their "
                "cap (drawn at the cap in the steps panel; their cost and energy are over a run "
                "stopped early, so not comparable with the filled ones).",
            )
        )
    summary = {
        "runs": len(runs),
        "computed": len(computed),
        "skipped": len(done),
        "failed_runs": len(failed),
        "seconds": wall,
        "cpu_seconds": sum(float(r.get("cpu_s") or 0) for r in records),
        "per_method_horizon": {
            f"{row[0]} H={row[1]}": dict(zip(HORIZON_SUMMARY_COLUMNS[2:], row[2:], strict=True))
            for row in summary_rows
        },
    }
    config = {
        "horizons": ", ".join(map(str, settings.horizons)),
        "scenarios (name, seed)": scen,
        "controllers": ", ".join(methods) or "none",
        "stop when bearing error <": settings.stop_tol,
        "step caps": settings.caps_text(),
        "parallel jobs": _jobs(cfg),
    }
    return _result("horizon", "MPC horizon study", text, config, tables, figures, summary)


def _horizon_findings(
    records: list[dict[str, Any]], settings: HorizonSettings, methods
) -> list[str]:
    """The measured sentences; every run counts in the denominators, a run that raised as one
    that did not reach 1e-6 (regression: only the runs that completed were counted)."""
    ok = _ok(records)
    out = []
    for m in methods:
        rs = [r for r in records if r["controller"] == m]
        if not rs:
            continue
        parts = []
        for h in settings.horizons:
            hr = [r for r in rs if r["horizon"] == h]
            fine = [r for r in hr if r.get("status") == "ok"]
            st = _median(r.get("steps_to_1e-6") for r in fine)
            ms = _ms(_median(r.get("median_step_s") for r in fine))
            reached = sum(r.get("steps_to_1e-6") is not None for r in fine)
            raised = len(hr) - len(fine)
            parts.append(
                f"H={h}: {reached}/{len(hr)} reached 1e-6"
                + (f" ({raised} raised)" if raised else "")
                + (f" (median {st:.0f} steps)" if st is not None else "")
                + (f", {ms:.0f} ms/step" if ms is not None else "")
            )
        out.append(f"Measured, {m}: " + "; ".join(parts) + ".")
    mpc = [r for r in ok if r["controller"] == "mpc"]
    if mpc:
        so3 = _max(r.get("max_so3_distance") for r in mpc)
        gap = _max(r.get("max_rounding_gap") for r in mpc)
        rank = _max(r.get("max_lift_rank") for r in mpc)
        frac = _median(r.get("rank_one_fraction") for r in mpc)
        out.append(
            "Relaxation tightness over every ConvexMPC run and step: largest distance of a "
            f"planned lifted attitude from SO(3) {so3:.2e}, largest rounding gap {gap:.2e}, "
            f"largest lift rank {rank:.0f} (median fraction of steps with every lift rank one: "
            f"{frac:.3f})."
            if so3 is not None and gap is not None and rank is not None and frac is not None
            else "No tightness data was recorded."
        )
    return out


# ------------------------------------------------------------------------------------ Monte Carlo
@dataclass(frozen=True)
class MonteCarloSettings:
    """Design of :func:`monte_carlo`; :meth:`make` gives the quick and the full one.

    ``per_class`` initial conditions of each class of :data:`IC_CLASSES`; initial condition
    ``index`` uses the target ``random_rigid(n, seed + index % targets)``.
    """

    n: int = 5
    targets: int = 2
    per_class: int = 40
    horizon: int = 2
    starts: int = 3
    steps: int = 200
    seed: int = 0
    classes: tuple[str, ...] = IC_CLASSES

    @classmethod
    def make(cls, cfg: Any, **overrides: Any) -> MonteCarloSettings:
        base: dict[str, Any] = {"seed": int(getattr(cfg, "seed", 0))}
        if getattr(cfg, "quick", False):
            base |= {"per_class": 2, "steps": 50}
        base.update(overrides)
        return cls(**base)

    @property
    def targets_used(self) -> int:
        """Targets that some initial condition uses (fewer than ``targets`` when
        ``per_class < targets``): the ones the report lists."""
        return min(self.targets, self.per_class)

    def methods(self) -> list[Method]:
        return [
            Method("mpc", "mpc", self.horizon),
            Method("ipopt", "ipopt", self.horizon),
            Method(f"ipopt-ms{self.starts}", "ipopt", self.horizon, self.starts),
            Method("greedy", "greedy"),
            Method("gradient", "gradient"),
        ]

    def runs(self, methods: Sequence[Method]) -> list[StudyRun]:
        return [
            StudyRun(
                study="monte-carlo",
                scenario=f"random-rigid-{self.n}",
                seed=self.seed + i % self.targets,
                method=m.label,
                controller=m.controller,
                horizon=m.horizon,
                starts=m.starts,
                steps=self.steps,
                stop_tol=SUCCESS_TOL,
                ic=ic,
                index=i,
                ic_seed=self.seed,
                code=code_fingerprint(),
            )
            for ic in self.classes
            for i in range(self.per_class)
            for m in methods
        ]


MC_SUMMARY_COLUMNS = (
    "method",
    "class",
    "runs",
    "success (< 1e-6)",
    "reached 1e-3",
    "other endings",
    "median final error",
    "worst final error",
    "median steps to 1e-6",
    "median energy (successes)",
    "median step [ms]",
    "median run [s]",
    "failed solves",
)
#: Columns of the per-run Monte Carlo table (the run files hold more, see :func:`write_runs_csv`).
MC_RUN_COLUMNS = (
    "class",
    "index",
    "target seed",
    "method",
    "outcome",
    "initial error",
    "final error",
    "steps run",
    "energy",
    "total cost",
    "median step [ms]",
    "wall [s]",
    "failed solves",
    "max SO(3) distance",
)
MC_RUN_FORMATS = tuple(COLUMN_FORMATS.get(c) for c in MC_RUN_COLUMNS)
MC_SUMMARY_FORMATS = tuple(COLUMN_FORMATS.get(c) for c in MC_SUMMARY_COLUMNS)


def _mc_run_row(r: dict[str, Any]) -> list[Any]:
    return [
        r["ic"],
        r["index"],
        r["seed"],
        r["method"],
        outcome(r),
        r.get("initial_error"),
        r.get("final_error"),
        r.get("steps_run"),
        r.get("energy"),
        r.get("total_cost"),
        _ms(r.get("median_step_s")),
        r.get("wall_s"),
        r.get("failures"),
        r.get("max_so3_distance"),
    ]


def _mc_summary_row(label: str, cls: str, rs: list[dict[str, Any]]) -> list[Any]:
    ok = _ok(rs)
    succ = [r for r in ok if r.get("converged")]
    return [
        label,
        cls,
        len(rs),
        _pct(len(succ), len(rs)),
        _pct(sum(bool(r.get("reached_coarse")) for r in ok), len(rs)),
        _endings(rs),
        _median(r.get("final_error") for r in ok),
        _max(r.get("final_error") for r in ok),
        _median(r.get("steps_to_1e-6") for r in succ),
        # over successful runs only: a run that never converges may spend little energy (the
        # gradient law looked cheapest while reaching 1e-6 in none of 8 runs)
        _median(r.get("energy") for r in succ),
        _ms(_median(r.get("median_step_s") for r in ok)),
        _median(r.get("wall_s") for r in ok),
        sum(int(r.get("failures") or 0) for r in ok),
    ]


def _endings(rs: Iterable[Mapping[str, Any]]) -> str:
    """``"stalled 2, slow 5"``: counts of the outcomes other than converged ("-" if none)."""
    c = Counter(outcome(r) for r in rs)
    return ", ".join(f"{k} {c[k]}" for k in OUTCOMES[1:] if c[k]) or "-"


def _by_ic(records: list[dict[str, Any]]) -> dict[tuple[str, int], dict[str, dict[str, Any]]]:
    out: dict[tuple[str, int], dict[str, dict[str, Any]]] = {}
    for r in records:
        out.setdefault((r["ic"], r["index"]), {})[r["method"]] = r
    return out


def _success(r: dict[str, Any] | None) -> bool | None:
    if r is None or r.get("status") != "ok":
        return None
    return bool(r.get("converged"))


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


def disagreements(records: list[dict[str, Any]], a: str, b: str) -> Disagreement:
    """Initial conditions where method ``a`` succeeds and ``b`` fails and the reverse, and among
    them those where the failing method *stalls* (module docstring). Runs that raised are left
    out."""
    out = Disagreement(a, b, [], [], [], [])
    for key, by in sorted(_by_ic(records).items()):
        sa, sb = _success(by.get(a)), _success(by.get(b))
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


def _draw_final_errors(records, settings: MonteCarloSettings, labels: Sequence[str]) -> Callable:
    ok = _ok(records)

    def draw(sub) -> None:
        axes = sub.subplots(1, len(settings.classes), sharey=True)
        axes = np.atleast_1d(axes)
        rng = np.random.default_rng(0)  # jitter of the points only
        lows = [r["final_error"] for r in ok if (r.get("final_error") or 0) > 0]
        floor = 10 ** math.floor(math.log10(min(lows))) if lows else 1e-12
        for ax, cls in zip(axes, settings.classes, strict=True):
            data = []
            for k, lab in enumerate(labels):
                ys = np.array(
                    [
                        max(float(r["final_error"]), floor)
                        for r in ok
                        if r["ic"] == cls
                        and r["method"] == lab
                        and r.get("final_error") is not None
                    ]
                )
                data.append(ys)
                if ys.size:
                    xs = k + 0.12 * rng.uniform(-1, 1, ys.size)
                    ax.scatter(xs, ys, s=6, color=COLORS.get(lab, "k"), alpha=0.6, lw=0)
            ax.boxplot(
                [d if d.size else np.array([np.nan]) for d in data],
                positions=range(len(labels)),
                widths=0.5,
                showfliers=False,
                medianprops={"color": "k"},
            )
            ax.axhline(SUCCESS_TOL, color="k", ls=":", lw=0.8)
            ax.set_yscale("log")
            ax.set_xticks(range(len(labels)))
            ax.set_xticklabels(labels, rotation=40, ha="right", fontsize=7)
            ax.set_title(cls, fontsize=9)
            ax.tick_params(axis="y", labelsize=7)
            ax.grid(alpha=0.3, axis="y")
        axes[0].set_ylabel("final bearing error phi", fontsize=8)
        sub.subplots_adjust(left=0.1, right=0.98, top=0.92, bottom=0.2, wspace=0.08)

    return draw


def _draw_success(records, settings: MonteCarloSettings, labels: Sequence[str]) -> Callable:
    def draw(sub) -> None:
        ax = sub.subplots()
        width = 0.8 / max(1, len(labels))
        for k, lab in enumerate(labels):
            rates, texts = [], []
            for cls in settings.classes:
                rs = [r for r in records if r["ic"] == cls and r["method"] == lab]
                s = sum(bool(_success(r)) for r in rs)
                rates.append(s / len(rs) if rs else 0.0)
                texts.append(f"{s}/{len(rs)}")
            xs = np.arange(len(settings.classes)) + (k - (len(labels) - 1) / 2) * width
            bars = ax.bar(xs, rates, width * 0.95, color=COLORS.get(lab, "k"), label=lab)
            for bar, t in zip(bars, texts, strict=True):
                ax.text(
                    bar.get_x() + bar.get_width() / 2,
                    bar.get_height() + 0.01,
                    t,
                    ha="center",
                    va="bottom",
                    fontsize=5.5,
                    rotation=90,
                )
        ax.set_xticks(range(len(settings.classes)))
        ax.set_xticklabels(settings.classes, fontsize=8)
        ax.set_ylim(0, 1.25)
        ax.set_ylabel(
            f"success rate (phi < {SUCCESS_TOL:g} within {settings.steps} steps)", fontsize=8
        )
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7, ncol=len(labels), loc="upper center", frameon=False)
        ax.grid(alpha=0.3, axis="y")
        sub.subplots_adjust(left=0.1, right=0.98, top=0.95, bottom=0.1)

    return draw


def _draw_error_curves(records, settings: MonteCarloSettings, labels: Sequence[str]) -> Callable:
    ok = _ok(records)

    def draw(sub) -> None:
        axes = np.atleast_1d(sub.subplots(1, len(settings.classes), sharey=True))
        for ax, cls in zip(axes, settings.classes, strict=True):
            for lab in labels:
                series = [r["error_series"] for r in ok if r["ic"] == cls and r["method"] == lab]
                if not series:
                    continue
                K = max(len(s) for s in series)
                # a run that stopped holds its last value (below the tolerance) to the end
                M = np.array([s + [s[-1]] * (K - len(s)) for s in series], dtype=float)
                M = np.maximum(M, 1e-12)
                ax.plot(np.median(M, axis=0), color=COLORS.get(lab, "k"), lw=1.2, label=lab)
                ax.fill_between(
                    np.arange(K),
                    np.quantile(M, 0.1, axis=0),
                    np.quantile(M, 0.9, axis=0),
                    color=COLORS.get(lab, "k"),
                    alpha=0.12,
                    lw=0,
                )
            ax.axhline(SUCCESS_TOL, color="k", ls=":", lw=0.8)
            ax.set_yscale("log")
            ax.set_xlabel("step k", fontsize=8)
            ax.set_title(cls, fontsize=9)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("bearing error phi", fontsize=8)
        axes[0].legend(fontsize=6.5, frameon=False)
        sub.subplots_adjust(left=0.1, right=0.98, top=0.92, bottom=0.14, wspace=0.08)

    return draw


def monte_carlo(cfg: Any, out_dir: str | Path | None = None, **overrides: Any) -> StudyResult:
    """Monte Carlo of the convex MPC against IPOPT (issue 5, item 3).

    ``per_class`` initial conditions of each class of :data:`IC_CLASSES` (random, attitudes
    turned by nearly pi, nearly collinear positions) on random rigid targets of ``n`` agents,
    each run with ConvexMPC (horizon ``horizon``), IpoptMPC with one start and with ``starts``
    starts, GreedyRelaxation and BearingGradient for at most ``steps`` steps
    (:class:`MonteCarloSettings`; ``overrides`` replace its fields). Success: bearing error below
    :data:`SUCCESS_TOL` within the budget. Returns the mapping of
    :func:`trajopt.report.render_study`, whose text states the measured success rates and what
    they say about the paper's claim of guaranteed globally optimal convergence.
    """
    settings = MonteCarloSettings.make(cfg, **overrides)
    keep, left_out = _allowed(cfg, settings.methods())
    labels = [m.label for m in keep]
    runs = settings.runs(keep)
    t0 = time.perf_counter()
    with _study_dir(cfg, out_dir, "monte_carlo") as (out, where):
        records, computed, done = run_study(runs, out, cfg, "Monte Carlo")
        write_runs_csv(out / "runs.csv", records)
    wall = time.perf_counter() - t0
    n_ic = settings.per_class * len(settings.classes)
    ok = _ok(records)

    summary_rows = []
    for lab in labels:
        for cls in (*settings.classes, "all"):
            rs = [r for r in records if r["method"] == lab and cls in ("all", r["ic"])]
            summary_rows.append(_mc_summary_row(lab, cls, rs))

    ms_label = f"ipopt-ms{settings.starts}"
    pairs = [(a, b) for a, b in (("mpc", "ipopt"), ("mpc", ms_label), ("greedy", "ipopt"))]
    pairs = [(a, b) for a, b in pairs if a in labels and b in labels]
    dis_rows, dis_text = [], []
    by = _by_ic(records)
    listed: set[tuple[str, int]] = set()
    found = [disagreements(records, a, b) for a, b in pairs]
    for d in found:
        dis_text.append(
            f"{d.a} succeeded where {d.b} failed on {len(d.a_only)} of {n_ic} initial conditions"
            + (f" ({_keys(d.a_only)})" if d.a_only else "")
            + f", {len(d.b_stalled)} of them with {d.b} stalled (every solve 'optimal', phi no "
            f"longer decreasing); {d.b} succeeded where {d.a} failed on {len(d.b_only)}"
            + (f" ({_keys(d.b_only)})" if d.b_only else "")
            + f", {len(d.a_stalled)} of them with {d.a} stalled."
        )
        listed |= set(d.a_only) | set(d.b_only)
    for key in sorted(listed):
        row: list[Any] = [key[0], key[1]]
        for lab in labels:
            r = by[key].get(lab)
            row.append(None if r is None else r.get("final_error"))
            row.append(None if r is None else outcome(r))
        dis_rows.append(row)

    text = _mc_text(settings, labels, left_out, records, n_ic, computed, done, wall, where)
    text += dis_text
    text += _claim_text(records, labels, settings, n_ic)

    tables: list[dict[str, Any]] = [
        {
            "key": "monte_carlo_summary",
            "title": "Monte Carlo, per method and initial-condition class",
            "columns": list(MC_SUMMARY_COLUMNS),
            "rows": summary_rows,
            "caption": f"Success: bearing error below {SUCCESS_TOL:g} within {settings.steps} "
            "steps (the run stops there). Other endings: stalled = every solve 'optimal' and phi "
            f"down by less than {STALL_DECREASE:.0%} over the last {STALL_WINDOW} steps; slow = "
            "still decreasing when the budget ran out; solver failures = some solves not "
            "'optimal'. Median steps over the successful runs, other medians over all runs.",
            "csv": "monte_carlo_summary.csv",
            "formats": list(MC_SUMMARY_FORMATS),
        },
    ]
    dis_cols = ["class", "index"]
    for lab in labels:
        dis_cols += [f"{lab} final", f"{lab} end"]
    tables.append(
        {
            "key": "monte_carlo_disagreements",
            "title": "Initial conditions on which the convex and the IPOPT controllers disagree",
            "columns": dis_cols,
            "rows": dis_rows,
            "caption": "Final bearing error of every method and the outcome of its run (see "
            "the previous table). An empty table means they never disagree.",
            "csv": "monte_carlo_disagreements.csv",
        }
    )
    tables.append(
        {
            "key": "monte_carlo_runs",
            "title": "Monte Carlo, one row per run",
            "columns": list(MC_RUN_COLUMNS),
            "rows": [_mc_run_row(r) for r in records],
            "caption": "Raw numbers in monte_carlo_runs.csv (full precision); the bearing error "
            "of every step is in the run files (error_series).",
            "csv": "monte_carlo_runs.csv",
            "formats": list(MC_RUN_FORMATS),
        }
    )
    figures = []
    if ok:
        figures += [
            (
                _draw_final_errors(records, settings, labels),
                "Final bearing error of every run per initial-condition class and method (log "
                f"scale; dotted: the success threshold {SUCCESS_TOL:g}; boxes: quartiles).",
            ),
            (
                _draw_success(records, settings, labels),
                "Success rate per initial-condition class and method (labels: successes/runs).",
            ),
            (
                _draw_error_curves(records, settings, labels),
                "Bearing error against the step: median over the runs of each class and method, "
                "band from the 10% to the 90% quantile (a stopped run holds its last value).",
            ),
        ]
    rates = {
        lab: {
            cls: sum(
                bool(_success(r)) for r in records if r["method"] == lab and cls in ("all", r["ic"])
            )
            / max(1, sum(1 for r in records if r["method"] == lab and cls in ("all", r["ic"])))
            for cls in (*settings.classes, "all")
        }
        for lab in labels
    }
    summary = {
        "initial_conditions": n_ic,
        "runs": len(runs),
        "computed": len(computed),
        "skipped": len(done),
        "failed_runs": sum(1 for r in records if r.get("status") != "ok"),
        "seconds": wall,
        "cpu_seconds": sum(float(r.get("cpu_s") or 0) for r in records),
        "success_rate": rates,
        "outcomes": {
            lab: dict(Counter(outcome(r) for r in records if r["method"] == lab)) for lab in labels
        },
        "disagreements": {f"{d.a} vs {d.b}": d.counts() for d in found},
    }
    config = {
        "team size n": settings.n,
        "targets": ", ".join(
            f"random_rigid({settings.n}, {settings.seed + t})" for t in range(settings.targets_used)
        ),
        "initial conditions": f"{n_ic} ({settings.per_class} per class: "
        + ", ".join(settings.classes)
        + ")",
        "initial-condition seed": settings.seed,
        "methods": ", ".join(labels) or "none",
        "MPC / IPOPT horizon H": settings.horizon,
        "IPOPT multi-start starts": settings.starts,
        "step budget": settings.steps,
        "success: bearing error <": SUCCESS_TOL,
        "parallel jobs": _jobs(cfg),
    }
    return _result(
        "monte_carlo",
        "Monte Carlo: convex MPC against IPOPT",
        text,
        config,
        tables,
        figures,
        summary,
    )


def _result(name, title, text, config, tables, figures, summary) -> StudyResult:
    """The :class:`StudyResult` of a study: the per-run tables (``*_runs``) go to CSV only."""
    shown = [Table(**t) for t in tables if not t["key"].endswith("_runs")]
    raw = [Table(**t) for t in tables if t["key"].endswith("_runs")]
    specs = [
        FigureSpec(f"{name}_{k + 1}", draw, caption) for k, (draw, caption) in enumerate(figures)
    ]
    return StudyResult(
        name=name,
        title=title,
        text=list(text),
        config=dict(config),
        tables=shown,
        figures=specs,
        csv_only=raw,
        summary=dict(summary),
    )


def failure_upper_bound(failures: int, n: int, confidence: float = 0.95) -> float:
    """One-sided Clopper-Pearson upper confidence bound on a failure probability from
    ``failures`` in ``n`` independent trials (``1 - (1 - confidence)^(1/n)`` when none failed)."""
    from scipy.stats import beta

    if n <= 0:
        return 1.0
    if failures >= n:
        return 1.0
    return float(beta.ppf(confidence, failures + 1, n - failures))


def _keys(keys: Sequence[tuple[str, int]], limit: int = 8) -> str:
    s = ", ".join(f"{c} #{i}" for c, i in keys[:limit])
    return s + (f" and {len(keys) - limit} more" if len(keys) > limit else "")


def _mc_text(settings, labels, left_out, records, n_ic, computed, done, wall, where) -> list[str]:
    rigid_note = (
        f"{n_ic} initial conditions, {settings.per_class} in each class: 'random' (positions "
        "uniform in the bounding cube of the target, at least 3 wide, attitudes Haar-uniform), "
        f"'near-pi' (desired positions plus N(0, {NEAR_PI_POSITION_NOISE}^2) noise, every body "
        f"turned from its desired attitude by pi - d, d uniform in [{NEAR_PI_DELTA[0]:g}, "
        f"{NEAR_PI_DELTA[1]:g}], about an independent random axis), 'near-collinear' "
        f"(agents spread along a random line of length {COLLINEAR_LENGTH:g} through the "
        f"target's centroid, each within {COLLINEAR_OFFSET:g} of it, attitudes Haar-uniform) "
        "and 'near-pi-collinear' (both: near-collinear positions, attitudes turned by nearly pi). "
        f"Targets: the desired formations of random_rigid({settings.n}, s) for s = "
        + ", ".join(str(settings.seed + t) for t in range(settings.targets_used))
        + f" (alternating by index), initial conditions drawn from seed {settings.seed}."
    )
    methods = (
        f"Methods: mpc = ConvexMPC(H = {settings.horizon}); ipopt = IpoptMPC(H = "
        f"{settings.horizon}), warm-started from its shifted plan; ipopt-ms{settings.starts} = "
        f"the same with {settings.starts} starts per step (warm start plus random inputs in the "
        "box, best successful objective); greedy = the paper's per-step law (GreedyRelaxation, "
        "the one-stage ConvexMPC); gradient = BearingGradient. Each run has a budget of "
        f"{settings.steps} steps and stops once the bearing error is below {SUCCESS_TOL:g}."
    )
    why = (
        f"Why these sizes: team size {settings.n}, horizon {settings.horizon} and "
        f"{settings.steps} steps keep the {len(records)} runs within the report's time budget on "
        "two cores (ConvexMPC's time per step grows roughly linearly with H, see the horizon "
        "study); every method sees the same initial conditions."
    )
    text = [rigid_note, methods, why]
    if left_out:
        text.append(
            "Not run (not in the configuration's controllers): "
            + ", ".join(m.label for m in left_out)
            + "."
        )
    failed = [r for r in records if r.get("status") != "ok"]
    text.append(
        f"{len(computed)} runs computed now, {len(done)} found done, {len(failed)} raised; "
        f"{wall:.0f} s. {where}"
    )
    rates = []
    for lab in labels:
        rs = [r for r in records if r["method"] == lab]
        s = sum(bool(_success(r)) for r in rs)
        per = ", ".join(
            f"{cls} {sum(bool(_success(r)) for r in rs if r['ic'] == cls)}/"
            f"{sum(1 for r in rs if r['ic'] == cls)}"
            for cls in settings.classes
        )
        rates.append(f"{lab} {_pct(s, len(rs))} [{per}; other endings: {_endings(rs)}]")
    if rates:
        text.append("Measured success rates: " + "; ".join(rates) + ".")
    return text


def _counts_text(c: Counter) -> str:
    return ", ".join(f"{k} {c[k]}" for k in OUTCOMES if c[k])


def _claim_text(records, labels, settings: MonteCarloSettings, n_ic: int) -> list[str]:
    """What the measurements say about "globally optimal convergence is guaranteed"."""
    ok = _ok(records)
    out = []
    max_rank: dict[str, float | None] = {}
    for lab in ("mpc", "greedy"):
        if lab not in labels:
            continue
        rs = [r for r in records if r["method"] == lab]
        succ = sum(bool(_success(r)) for r in rs)
        mine = [r for r in ok if r["method"] == lab]
        fails = Counter(outcome(r) for r in rs if not _success(r))
        so3 = _max(r.get("max_so3_distance") for r in mine)
        rank = max_rank[lab] = _max(r.get("max_lift_rank") for r in mine)
        frac = _median(r.get("rank_one_fraction") for r in mine)
        min_frac = min(_finite(r.get("rank_one_fraction") for r in mine), default=None)
        solve_fail = sum(int(r.get("failures") or 0) for r in mine)
        fb = [r.get("fallbacks") for r in mine]
        fallbacks = None if any(f is None for f in fb) else sum(int(f) for f in fb)
        steps = sum(int(r.get("steps_run") or 0) for r in mine)
        ended = (
            f"the other {sum(fails.values())}: {_counts_text(fails)}" if fails else "none failed"
        )
        solves = f"{solve_fail} of {steps} solves did not end 'optimal'"
        if solve_fail and fallbacks is not None:
            solves += (
                f" ({fallbacks} of them without a usable solution, so that step applied the "
                "shifted previous plan)"
            )
        tight = (
            f"the lifted plans were at most {so3:.2e} from SO(3) (max |sigma(X) - 1|) with lift "
            f"rank at most {rank:.0f}; the fraction of steps whose lifts were all rank one was "
            f"{frac:.3f} in the median run and {min_frac:.3f} in the worst"
            if so3 is not None and rank is not None and frac is not None and min_frac is not None
            else "no tightness data"
        )
        out.append(
            f"{lab}: {succ} of {len(rs)} runs reached {SUCCESS_TOL:g} within {settings.steps} "
            f"steps ({ended}); {solves}; {tight}."
        )
    if "mpc" in labels:
        rs = [r for r in records if r["method"] == "mpc"]
        succ = sum(bool(_success(r)) for r in rs)
        fails = Counter(outcome(r) for r in rs if not _success(r))
        ub = failure_upper_bound(len(rs) - succ, len(rs))
        verdict = (
            f"ConvexMPC (H = {settings.horizon}) reached {SUCCESS_TOL:g} within "
            f"{settings.steps} steps from {succ} of {len(rs)} initial conditions"
        )
        if not fails:
            verdict += ", every attitude error near pi and every nearly collinear start included"
        elif set(fails) == {"slow"}:
            verdict += (
                f"; the other {fails['slow']} were still converging when the budget ran out (a "
                "rate, not a wrong limit)"
            )
        else:
            verdict += (
                f"; the other {sum(fails.values())} ended {_counts_text(fails)}: a stalled or "
                "failed run contradicts a guarantee of convergence as stated"
            )
        verdict += (
            f". The probability of not reaching it within the budget, on this distribution of "
            f"initial conditions, is below {ub:.1%} at 95% confidence (Clopper-Pearson)"
        )
        others, convex_only = [], 0
        for lab in labels:
            if not lab.startswith("ipopt"):
                continue
            rb = [r for r in records if r["method"] == lab]
            d = disagreements(records, "mpc", lab)
            convex_only += len(d.a_only)
            stalls = sum(outcome(r) == "stalled" for r in rb)
            others.append(
                f"{lab} from {sum(bool(_success(r)) for r in rb)} of {len(rb)} ({stalls} "
                f"stalled; mpc alone succeeded on {len(d.a_only)}, {lab} alone on "
                f"{len(d.b_only)})"
            )
        if others:
            verdict += ". The nonconvex IpoptMPC on the same initial conditions: " + "; ".join(
                others
            )
            if convex_only == 0:
                verdict += (
                    ". So on this sample convexity bought no convergence that the local NLP "
                    "solver did not also reach"
                )
        rank = max_rank.get("mpc")
        exact = (
            f" (it was not exact at every step here: lift ranks up to {rank:.0f}, see above)"
            if rank is not None and rank > 1
            else ""
        )
        out.append(
            'The paper\'s claim "globally optimal convergence is guaranteed": '
            + verdict
            + ". What the convexity guarantees is narrower: each step's program is convex, so "
            "its solution is the global optimum of that step's convex model (a linearised "
            "plant and bearing model with conv(SO(3)) for the attitudes), and only a rank-one "
            f"lift means the relaxation of the attitudes was exact{exact}. Neither makes the "
            "closed loop on the nonlinear plant converge to the global minimum; the convergence "
            f"above is an empirical statement about {n_ic} initial conditions of {settings.n} "
            "agents, not a proof."
        )
    return out
