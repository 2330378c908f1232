"""The trap search: initial conditions (and targets) where IPOPT's closed loop fails while the
convex MPC succeeds, and the reverse.

A *candidate* is a target ``random_rigid(n, s)`` (its desired positions possibly squashed
towards a line) with an initial state; it is written as a scenario file and every method runs
on it in closed loop (at most ``steps`` steps, stopped below 1e-6). Candidates come from

* structured families (:data:`TRAP_FAMILIES`): every body turned by nearly pi about one body
  axis (x, y or z), the formation mirrored in a plane, agents near one line, two neighbours
  swapped (on the wrong side of each other), the team's positions turned by pi about an axis
  with the attitudes kept (turning positions and attitudes together is a symmetry: the bearings
  of eq. (1) do not change);
* a derivative-free search (scipy's ``differential_evolution``) per hunted method over a
  13-parameter family mixing all of these, maximising the hunted method's *hardness*
  (:func:`hardness`: the log of its final bearing error, plus the fraction of the step cap it
  used when it converged); the other method runs on every candidate the hunted one failed.

A run fails when it did not end below 1e-6 (:func:`~trajopt.studies.outcomes.outcome`: stalled,
slow, solver failures, collision). A failure of one method where the other converged is rerun
with ``confirm_steps``; when it still fails and is not merely slow (:data:`TRAP_OUTCOMES`: it
stalls, its solves fail, or it collides) it is a *trap*, saved as a scenario file with the
failing and the succeeding method in its comments (a ``# trap = {...}`` line of JSON that
:func:`read_trap` reads back). The full design runs outside the report (``trajopt study
trap-search --out DIR``, ``make trap-search``; resumable) and is archived
(:mod:`trajopt.studies.stored`).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trajopt.errors import InputError
from trajopt.provenance import code_fingerprint
from trajopt.runs import RunRecord, RunSpec, RunStore, run_specs
from trajopt.runs.initial import NEAR_PI_DELTA, near_collinear_positions, random_axes
from trajopt.studies.common import Method, method_label, tol_text
from trajopt.studies.config import jobs_of, scheduler_of, study_dir
from trajopt.studies.outcomes import (
    SUCCESS_TOL,
    TRAP_OUTCOMES,
    succeeded,
    trap_outcome,
)
from trajopt.studies.result import StudyResult
from trajopt.studies.stored import Archive, mode_name, stored_or_quick

__all__ = [
    "DE_DIMENSIONS",
    "TRAP_FAMILIES",
    "TrapSettings",
    "decode",
    "family_state",
    "hardness",
    "read_trap",
    "rerun_trap",
    "trap_search",
    "trap_search_report",
]

#: Structured families of initial conditions, in table order.
TRAP_FAMILIES = (
    "flip-x",
    "flip-y",
    "flip-z",
    "mirrored",
    "near-collinear",
    "swapped",
    "team-turned",
)
#: Standard deviation of the position noise of the structured families (breaks their symmetry).
FAMILY_NOISE = 0.05
#: Parameters of the searched family beyond one turn angle per agent (:func:`decode`).
DE_DIMENSIONS = ("target", "axis azimuth", "axis cos-elevation", "mirror", "team turn",
                 "collinear", "noise", "target squash")  # fmt: skip
COMMAND = "trajopt study trap-search --out DIR (make trap-search)"
STUDY = "trap-search"


@dataclass(frozen=True)
class TrapSettings:
    """Design of :func:`trap_search`; :meth:`make` gives the quick and the full one.

    ``families``: structured families run, ``per_family`` candidates each (targets in turn);
    ``population`` and ``generations``: each differential-evolution hunt evaluates
    ``population * (generations + 1)`` candidates; ``hunts``: the methods hunted, by controller.
    """

    n: int = 5
    horizon: int = 3
    steps: int = 100
    confirm_steps: int = 400
    targets: int = 10
    families: tuple[str, ...] = TRAP_FAMILIES
    per_family: int = 25
    population: int = 26
    generations: int = 12
    hunts: tuple[str, ...] = ("ipopt", "mpc")
    ipopt_options: tuple[tuple[str, Any], ...] = ()
    mpc_options: tuple[tuple[str, Any], ...] = ()
    seed: int = 0
    traps_dir: str | None = None

    @classmethod
    def make(cls, cfg: Any, **overrides: Any) -> TrapSettings:
        base: dict[str, Any] = {"seed": int(getattr(cfg, "seed", 0))}
        if getattr(cfg, "quick", False):
            base |= {"steps": 60, "confirm_steps": 120, "targets": 2,
                     "families": ("flip-x", "mirrored", "team-turned"), "per_family": 1,
                     "hunts": ("ipopt",), "population": 5, "generations": 0}  # fmt: skip
        base.update(overrides)
        s = cls(**base)
        for f in s.families:
            if f not in TRAP_FAMILIES:
                raise InputError(f"trap search: unknown family '{f}' (choose {TRAP_FAMILIES})")
        if s.population < 5:
            raise InputError(f"trap search: population must be >= 5, got {s.population}")
        return s

    def methods(self) -> dict[str, Method]:
        """The two methods by controller: IpoptMPC and ConvexMPC at the same horizon."""
        opts = {"ipopt": tuple(map(tuple, self.ipopt_options)),
                "mpc": tuple(map(tuple, self.mpc_options))}  # fmt: skip
        return {c: Method(method_label(c, self.horizon, o), c, self.horizon, o)
                for c, o in opts.items()}  # fmt: skip

    @property
    def ipopt_evaluations(self) -> int:
        """IPOPT closed loops of the design, at least (hunts' cross-checks come on top)."""
        k = len(self.families) * self.per_family
        return k + (self.population * (self.generations + 1) if "ipopt" in self.hunts else 0)


# ----------------------------------------------------------------------------- candidates
def _target(n: int, seed: int):
    from trajopt.scenario import random_rigid

    return random_rigid(n, seed)


def _axis_rotation(axis: np.ndarray, angle: float | np.ndarray) -> np.ndarray:
    from trajopt.lie import exp_so3

    a = np.atleast_1d(np.asarray(angle, dtype=float))
    return exp_so3(a[:, None] * np.asarray(axis, dtype=float)[None])


def _principal(P: np.ndarray) -> np.ndarray:
    c = P - P.mean(axis=0)
    return np.linalg.svd(c, full_matrices=False)[2][0]


def _squash(P: np.ndarray, amount: float) -> np.ndarray:
    """Positions moved towards the line of their principal direction through their centroid:
    the part across it scaled by ``1 - amount``."""
    c = P.mean(axis=0)
    u = _principal(P)
    along = ((P - c) @ u)[:, None] * u
    return c + along + (1.0 - amount) * (P - c - along)


def _reflection(u: np.ndarray) -> np.ndarray:
    return np.eye(3) - 2.0 * np.outer(u, u)


def family_state(target, family: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Initial ``(positions, rotations)`` of a structured family for ``target`` (module
    docstring); every family adds N(0, FAMILY_NOISE^2) position noise.

    >>> P, R = family_state(_target(5, 0), "flip-z", np.random.default_rng(0))
    >>> from trajopt.lie import rotation_angle
    >>> t = _target(5, 0)
    >>> bool(np.all(rotation_angle(np.swapaxes(t.desired_rotations, 1, 2) @ R) > 3.13))
    True
    """
    Pd, Rd = target.desired_positions, target.desired_rotations
    n = target.n
    c = Pd.mean(axis=0)
    P, R = Pd.copy(), Rd.copy()
    if family.startswith("flip-"):
        axis = np.eye(3)["xyz".index(family[-1])]
        d = rng.uniform(*NEAR_PI_DELTA, n)
        R = Rd @ _axis_rotation(axis, math.pi - d)
        P = Pd + 0.3 * rng.standard_normal((n, 3))
    elif family == "mirrored":
        S = _reflection(random_axes(rng, 1)[0])
        P = c + (Pd - c) @ S.T
        R = S @ Rd @ S
    elif family == "near-collinear":
        P = near_collinear_positions(n, rng, center=c)
    elif family == "swapped":
        i, j = target.edges[rng.integers(len(target.edges))]
        P[[i, j]] = P[[j, i]]
    elif family == "team-turned":
        Q = _axis_rotation(random_axes(rng, 1)[0], math.pi)[0]
        P = c + (Pd - c) @ Q.T
    else:
        raise InputError(f"unknown trap family '{family}' (choose {', '.join(TRAP_FAMILIES)})")
    return P + FAMILY_NOISE * rng.standard_normal((n, 3)), R


def de_bounds(settings: TrapSettings) -> tuple[list[tuple[float, float]], np.ndarray]:
    """Bounds of the searched parameters (:func:`decode`) and which are integers."""
    n = settings.n
    b = [(0.0, settings.targets - 1.0), (0.0, 2 * math.pi), (-1.0, 1.0)]
    b += [(0.0, math.pi)] * n  # each body's turn about the common axis
    b += [(0.0, 1.0), (0.0, math.pi), (0.0, 0.95), (0.0, 0.5), (0.0, 0.9)]
    integ = np.zeros(len(b), dtype=bool)
    integ[0] = True
    return b, integ


def decode(x: Sequence[float], settings: TrapSettings):
    """The candidate scenario of a searched parameter vector ``x`` (bounds: :func:`de_bounds`):
    target ``random_rigid(n, seed + x[0])``, its desired positions squashed towards a line by
    ``x[-1]``; an axis ``u`` (azimuth, cos-elevation); body ``i`` turned by ``x[3 + i]`` about
    ``u`` in its body frame from its desired attitude; positions mirrored in the plane normal
    to ``u`` by a fraction ``mirror``, turned about ``u`` by ``team turn``, squashed towards a
    line by ``collinear`` and moved by ``noise`` times a fixed normal draw of the target.

    >>> s = TrapSettings()
    >>> x = [0, 0.0, 1.0] + [0.0] * s.n + [0.0, 0.0, 0.0, 0.0, 0.0]
    >>> bool(decode(x, s).desired_bearings.shape == (len(_target(5, 0).edges), 3))
    True
    """
    from trajopt.scenario import from_configuration

    n = settings.n
    x = np.asarray(x, dtype=float)
    t = int(round(x[0]))
    az, ce = x[1], x[2]
    turns = x[3 : 3 + n]
    mirror, team, collinear, noise, squash = x[3 + n : 8 + n]
    base = _target(n, settings.seed + t)
    Pd = _squash(base.desired_positions, squash) if squash > 0 else base.desired_positions
    Rd = base.desired_rotations
    se = math.sqrt(max(0.0, 1.0 - ce * ce))
    u = np.array([se * math.cos(az), se * math.sin(az), ce])
    c = Pd.mean(axis=0)
    P = (1.0 - mirror) * Pd + mirror * (c + (Pd - c) @ _reflection(u).T)
    P = c + (P - c) @ _axis_rotation(u, team)[0].T
    if collinear > 0:
        P = _squash(P, collinear)
    draw = np.random.default_rng(np.random.SeedSequence(settings.seed, spawn_key=(99, t)))
    P = P + noise * draw.standard_normal((n, 3))
    R = Rd @ _axis_rotation(u, turns)
    return from_configuration(
        base.edges, Pd, P, R, desired_rotations=Rd, name=f"trap-candidate-{t}",
        warn_rigidity=False, _stacklevel=3,
    )  # fmt: skip


def _write_candidate(scenario, prefix: str, folder: Path) -> tuple[str, Path, str]:
    """Write a candidate's scenario file (named after its content); ``(name, path, sha256)``."""
    import dataclasses

    from trajopt.scenario.tomlio import dumps_toml

    key = hashlib.sha256(
        np.concatenate(
            [
                scenario.positions.ravel(),
                scenario.rotations.ravel(),
                scenario.desired_bearings.ravel(),
            ]
        ).tobytes()  # fmt: skip
    ).hexdigest()[:12]
    name = f"{prefix}-{key}"
    text = dumps_toml(dataclasses.replace(scenario, name=name).to_dict())
    path = folder / f"{name}.toml"
    if not path.is_file() or path.read_text(encoding="utf-8") != text:
        from trajopt.jsonio import atomic_write_text

        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, text)
    return name, path.resolve(), hashlib.sha256(text.encode("utf-8")).hexdigest()


def hardness(record: RunRecord, cap: int) -> float:
    """How badly a run went: ``log10`` of its final bearing error (floored at 1e-12), plus the
    fraction of the step cap it used when it converged and plus one when it did not (so every
    failure scores above every success); ``-12`` for a run that raised.

    >>> from trajopt.runs import RunSpec
    >>> spec = RunSpec(scenario="paper", controller="gradient", code="")
    >>> hardness(RunRecord(spec=spec, status="ok", final_error=1e-7, steps_to_1e_6=50), 100)
    -6.5
    """
    if not record.ok or record.final_error is None:
        return -12.0
    score = math.log10(max(record.final_error, 1e-12))
    if succeeded(record) and record.steps_to_1e_6 is not None:
        return score + record.steps_to_1e_6 / cap
    return score + 1.0


# ----------------------------------------------------------------------------- running
@dataclass
class _Search:
    """The runs of one search: candidates by name, records by ``(name, method label)``."""

    settings: TrapSettings
    out: Path
    cfg: Any
    code: str = field(default_factory=code_fingerprint)
    candidates: dict[str, dict[str, Any]] = field(default_factory=dict)
    records: dict[tuple[str, str], RunRecord] = field(default_factory=dict)
    confirm: dict[tuple[str, str], RunRecord] = field(default_factory=dict)
    computed: int = 0
    skipped: int = 0
    invalid: int = 0

    def add(self, scenario, prefix: str, family: str, phase: str, target: int) -> str:
        name, path, sha = _write_candidate(scenario, prefix, self.out / "candidates")
        self.candidates.setdefault(
            name,
            {
                "family": family,
                "phase": phase,
                "target": target,
                "file": str(path),
                "sha256": sha,
            },  # fmt: skip
        )
        return name

    def spec(self, name: str, m: Method, steps: int) -> RunSpec:
        c = self.candidates[name]
        return m.spec(scenario=c["file"], scenario_sha256=c["sha256"], steps=steps,
                      stop_tol=SUCCESS_TOL, code=self.code)  # fmt: skip

    def run(self, names: Sequence[str], m: Method, confirm: bool = False) -> list[RunRecord]:
        """Run (or read back) method ``m`` on the named candidates."""
        steps = self.settings.confirm_steps if confirm else self.settings.steps
        specs = [self.spec(nm, m, steps) for nm in names]
        if not specs:
            return []
        batch = run_specs(
            specs,
            self.out / "confirm" if confirm else self.out,
            jobs=jobs_of(self.cfg),
            scheduler=scheduler_of(self.cfg),
            progress=bool(getattr(self.cfg, "progress", False)),
            label=f"trap search ({m.label}{', confirming' if confirm else ''})",
        )
        self.computed += len(batch.computed)
        self.skipped += len(batch.skipped)
        book = self.confirm if confirm else self.records
        for nm, r in zip(names, batch.records, strict=True):
            book[(nm, m.label)] = r
        return batch.records


def _structured(search: _Search) -> None:
    st = search.settings
    names = []
    for fi, fam in enumerate(st.families):
        for k in range(st.per_family):
            t = k % st.targets
            rng = np.random.default_rng(np.random.SeedSequence(st.seed, spawn_key=(fi, k)))
            target = _target(st.n, st.seed + t)
            try:
                scen = target.with_initial_state(*family_state(target, fam, rng))
            except InputError:  # a start the scenario checks refuse (agents too close)
                search.invalid += 1
                continue
            names.append(search.add(scen, fam, fam, "structured", st.seed + t))
    for m in st.methods().values():
        search.run(names, m)


def _hunt(search: _Search, hunted: str) -> dict[str, Any]:
    """One differential-evolution hunt for failures of the ``hunted`` controller; returns its
    history (best hardness after each generation) and its evaluation count."""
    from scipy.optimize import differential_evolution
    from scipy.stats import qmc

    st = search.settings
    methods = st.methods()
    me, other = methods[hunted], methods["mpc" if hunted == "ipopt" else "ipopt"]
    bounds, integ = de_bounds(st)
    lo, hi = np.array(bounds).T
    init = qmc.scale(qmc.LatinHypercube(d=len(bounds), seed=st.seed + 7).random(st.population),
                     lo, hi)  # fmt: skip
    init[:, 0] = np.round(init[:, 0])
    history: list[float] = []
    evaluations = [0]

    def evaluate(_func, xs) -> list[float]:
        xs = [np.asarray(x, dtype=float) for x in xs]
        names: list[str | None] = []
        for x in xs:
            try:
                scen = decode(x, st)
            except InputError:
                names.append(None)
                search.invalid += 1
                continue
            t = st.seed + int(round(x[0]))
            names.append(search.add(scen, f"de-{hunted}", "searched", f"hunt {hunted}", t))
        valid = list(dict.fromkeys(nm for nm in names if nm is not None))
        recs = dict(zip(valid, search.run(valid, me), strict=True))
        search.run([nm for nm in valid if not succeeded(recs[nm])], other)
        evaluations[0] += len(xs)
        scores = [12.0 if nm is None else -hardness(recs[nm], st.steps) for nm in names]
        history.append(max(-s for s in scores))
        return scores

    differential_evolution(
        lambda x: 0.0,  # every evaluation goes through `evaluate`, a whole generation at once
        bounds,
        integrality=integ,
        init=init,
        maxiter=st.generations,
        popsize=1,
        tol=0.0,
        atol=0.0,
        polish=False,
        updating="deferred",
        workers=evaluate,
        rng=np.random.default_rng(st.seed + 11),
    )
    return {"history": history, "evaluations": evaluations[0]}


def _disputes(search: _Search) -> list[tuple[str, str, str]]:
    """``(candidate, failing label, succeeding label)`` where exactly one method converged."""
    ms = search.settings.methods()
    a, b = ms["ipopt"].label, ms["mpc"].label
    out = []
    for nm in search.candidates:
        ra, rb = search.records.get((nm, a)), search.records.get((nm, b))
        sa, sb = succeeded(ra), succeeded(rb)
        if sa is None or sb is None or sa == sb:
            continue
        out.append((nm, b, a) if sa else (nm, a, b))
    return out


def _confirm(search: _Search) -> list[dict[str, Any]]:
    """Rerun each dispute's failing method with the longer budget; the traps that remain."""
    ms = {m.label: m for m in search.settings.methods().values()}
    disputes = _disputes(search)
    for label in ms:
        search.run([nm for nm, f, _ in disputes if f == label], ms[label], confirm=True)
    traps = []
    for nm, fail, ok in disputes:
        long = search.confirm[(nm, fail)]
        if succeeded(long) is False and trap_outcome(long) in TRAP_OUTCOMES:
            good = search.records[(nm, ok)]
            traps.append({"candidate": nm, "fails": fail, "succeeds": ok,
                          "outcome": trap_outcome(long), "final_error": long.final_error,
                          "steps": long.steps_run, "other_steps_to_1e_6": good.steps_to_1e_6,
                          **search.candidates[nm]})  # fmt: skip
    return traps


def _trap_text(trap: dict[str, Any], settings: TrapSettings, code: str) -> str:
    ms = {m.label: m for m in settings.methods().values()}
    fail, ok = ms[trap["fails"]], ms[trap["succeeds"]]
    meta = {
        "family": trap["family"],
        "fails": {"controller": fail.controller, "horizon": fail.horizon,
                  "options": dict(fail.options),
                  "steps": settings.confirm_steps, "outcome": trap["outcome"],
                  "final_error": trap["final_error"]},
        "succeeds": {"controller": ok.controller, "horizon": ok.horizon,
                     "options": dict(ok.options),
                     "steps": settings.steps, "steps_to_1e_6": trap["other_steps_to_1e_6"]},
        "code": code,
    }  # fmt: skip
    head = [
        f"# Trap found by `trajopt study trap-search` (family {trap['family']}, code {code}).",
        f"# {fail.label} fails: {trap['outcome']} at bearing error {trap['final_error']:.3g} "
        f"after {settings.confirm_steps} steps;",
        f"# {ok.label} reaches {tol_text(SUCCESS_TOL)} in {trap['other_steps_to_1e_6']} steps.",
        f"# trap = {json.dumps(meta, sort_keys=True)}",
    ]
    body = Path(trap["file"]).read_text(encoding="utf-8")
    return "\n".join(head) + "\n" + body


def read_trap(path: str | Path) -> dict[str, Any]:
    """The ``# trap = {...}`` metadata of a saved trap file; InputError naming the file when it
    has none."""
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        if line.startswith("# trap = "):
            try:
                return json.loads(line.removeprefix("# trap = "))
            except ValueError as exc:
                raise InputError(f"{path}: unreadable trap line ({exc})") from None
    raise InputError(f"{path}: no '# trap = ' line")


def rerun_trap(path: str | Path) -> tuple[RunRecord, RunRecord]:
    """Run a saved trap again: ``(record of the method that failed, of the one that
    succeeded)``, each with the budget of its metadata (:func:`read_trap`)."""
    from trajopt.runs import compute

    meta = read_trap(path)
    sha = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    out = []
    for role in ("fails", "succeeds"):
        m = meta[role]
        spec = RunSpec(scenario=str(Path(path).resolve()), scenario_sha256=sha,
                       controller=m["controller"], horizon=m["horizon"], options=m["options"],
                       steps=int(m["steps"]), stop_tol=SUCCESS_TOL)  # fmt: skip
        out.append(compute(spec)[0])
    return out[0], out[1]


def _save_traps(traps: list[dict[str, Any]], settings: TrapSettings, out: Path) -> list[str]:
    from trajopt.jsonio import atomic_write_text

    code = code_fingerprint()
    dirs = [out / "traps"] + ([Path(settings.traps_dir)] if settings.traps_dir else [])
    written = []
    for trap in traps:
        text = _trap_text(trap, settings, code)
        for d in dirs:
            d.mkdir(parents=True, exist_ok=True)
            written.append(str(atomic_write_text(d / f"{trap['candidate']}.toml", text)))
        trap["saved"] = str(dirs[-1] / f"{trap['candidate']}.toml")
    return written


def trap_search(cfg: Any, out_dir: str | Path | None = None, **overrides: Any) -> StudyResult:
    """Run (or resume) the trap search, archive it and present it (module docstring).

    Parameters
    ----------
    cfg : a :class:`~trajopt.studies.config.StudySettings` (``quick``: 3 families, one
        candidate each, one IPOPT hunt of 5 candidates, 60 steps)
    out_dir : run files, candidates, traps and the archive in
        ``out_dir/studies/trap-search/{full,quick}``
    **overrides : fields of :class:`TrapSettings` (``traps_dir``: also save the traps there)

    Returns
    -------
    StudyResult
        tables ``trap_search_summary`` and ``trap_search_traps`` (shown), ``trap_search_runs``
        (CSV only); one figure.
    """
    from trajopt.studies.trap_report import present_trap_search

    settings = TrapSettings.make(cfg, **overrides)
    quick = bool(getattr(cfg, "quick", False))
    wanted = getattr(cfg, "controllers", None)
    if wanted is not None and not {"ipopt", "mpc"} <= set(wanted):
        return StudyResult(
            name=STUDY,
            title="Trap search",
            findings=[
                "Not run: the trap search compares ipopt and mpc, and the configuration "
                f"lists {', '.join(wanted) or 'no controller'}."
            ],  # fmt: skip
            summary={"runs": 0, "computed": 0, "skipped": 0, "failed_runs": 0},
        )
    t0 = time.perf_counter()
    with study_dir(cfg, out_dir, mode_name(STUDY, quick)) as (out, where):
        search = _Search(settings, out, cfg)
        _structured(search)
        hunts = {h: _hunt(search, h) for h in settings.hunts}
        traps = _confirm(search)
        _save_traps(traps, settings, out)
        runs = [(f"{nm}|{lab}", r) for (nm, lab), r in search.records.items()]
        runs += [(f"{nm}|{lab}|confirm", r) for (nm, lab), r in search.confirm.items()]
        RunStore.write_csv(out / "runs.csv", [r for _, r in runs])
        archive = Archive(
            STUDY,
            quick,
            {**asdict(settings), "methods": [m.label for m in settings.methods().values()]},
            runs,
            extra={
                "candidates": search.candidates,
                "hunts": hunts,
                "traps": traps,
                "invalid": search.invalid,
                "computed": search.computed,
                "skipped": search.skipped,
                "seconds": time.perf_counter() - t0,
                "jobs": jobs_of(cfg),
                "where": where,
            },
        )
        archive.save(out / "archive.json")
    return present_trap_search(archive)


def trap_search_report(cfg: Any, out_dir: str | Path | None = None) -> StudyResult:
    """The report's trap search: the archived full search under ``out_dir`` if there is one,
    else the quick design run now (:func:`~trajopt.studies.stored.stored_or_quick`)."""
    from trajopt.studies.trap_report import present_trap_search

    return stored_or_quick(
        STUDY,
        trap_search,
        present_trap_search,
        cfg,
        out_dir,
        COMMAND,
        "40 to 60 minutes with one job",
    )
