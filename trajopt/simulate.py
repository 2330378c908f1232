"""The exact discrete plant and the closed-loop simulator (paper eq. (1), eq. (20); notes sec. 3).

Each agent follows the body-frame kinematics ``dR/dt = R hat(omega)``, ``dp/dt = R v`` with the
inputs held over a step of length ``eps``. The plant is

    R(k+1) = R(k) exp(eps hat(omega(k))),     p(k+1) = p(k) + eps R(k) v(k).

(The paper prints ``P_i(k+1) = R_i(k) v_i(k)``, a typo.) The attitude update is exact for an
input held over the step; the position update is the one the notes and the paper specify, exact
when ``omega = 0`` and first order otherwise (the full zero-order hold would be
``p + eps R J(eps omega) v`` with J the left Jacobian of SO(3)). Every controller sees the same
plant.

The simulator alone integrates the plant; a controller only returns inputs. Failed solves are
recorded per step in :attr:`Trajectory.status`, never hidden: a controller that raises or returns
non-finite inputs gets zero input for that step and the step is marked.
"""

from __future__ import annotations

import json
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from trajopt.errors import InputError, recordable_error
from trajopt.formation import bearing_error, relative_directions
from trajopt.jsonio import jsonable
from trajopt.lie import exp_so3
from trajopt.scenario import MAX_STEPS, Scenario

Array = NDArray[np.float64]

#: Stop when an edge's length falls below this fraction of its smallest initial length.
MIN_SEPARATION = 1e-3


@dataclass(frozen=True)
class State:
    """What a controller sees at step ``k``: the full state of every agent.

    Attributes
    ----------
    k : step index, from 0.
    positions : (n, 3) world-frame positions ``p_i(k)`` (a copy: the controller may not change
        the plant's state).
    rotations : (n, 3, 3) attitudes ``R_i(k)``, body to world.
    """

    k: int
    positions: Array
    rotations: Array


@runtime_checkable
class Controller(Protocol):
    """The interface every controller follows.

    ``reset(scenario)`` prepares a run; ``step(state)`` returns body-frame inputs ``v`` and
    ``omega`` of shape ``(n, 3)`` and an ``info`` dict whose ``"status"`` is ``"optimal"`` for a
    successful solve and otherwise the solver's own word. A controller only returns inputs:
    :func:`simulate` owns the plant.

    Examples
    --------
    Any class with these members is a controller (structural typing); this one turns every
    body about its own z axis and does not translate:

    >>> import numpy as np
    >>> from trajopt.simulate import Controller
    >>> class Turn:
    ...     name = "turn"
    ...     def reset(self, scenario):
    ...         self.n = scenario.n
    ...     def step(self, state):
    ...         omega = np.zeros((self.n, 3))
    ...         omega[:, 2] = 0.5
    ...         return np.zeros((self.n, 3)), omega, {"status": "optimal"}
    >>> isinstance(Turn(), Controller)
    True
    """

    name: str

    def reset(self, scenario: Scenario) -> None: ...

    def step(self, state: State) -> tuple[Array, Array, dict[str, Any]]: ...


def plant_step(
    positions: Array, rotations: Array, v: Array, omega: Array, eps: float
) -> tuple[Array, Array]:
    """One step of the exact plant (eq. (20)): ``R exp(eps hat(omega))`` and ``p + eps R v``.

    Body-frame inputs held over the step; the position moves along the attitude at the start
    of the step (module docstring). Batched over leading axes.

    Parameters
    ----------
    positions : ndarray, shape (..., n, 3)
    rotations : ndarray, shape (..., n, 3, 3)
    v, omega : ndarray, shape (..., n, 3)
        Body-frame linear and angular velocities.
    eps : float
        Sampling time.

    Returns
    -------
    positions, rotations : ndarray
        The next state, same shapes.

    Examples
    --------
    Two agents move forward in their own frames; agent 0 faces world x, agent 1 world y:

    >>> import numpy as np
    >>> from trajopt.lie import exp_so3, geodesic_distance
    >>> from trajopt.simulate import plant_step
    >>> p = np.array([[0.0, 0, 0], [1, 0, 0]])
    >>> R = np.stack([np.eye(3), exp_so3([0.0, 0.0, np.pi / 2])])
    >>> v = np.array([[1.0, 0, 0], [1.0, 0, 0]])
    >>> omega = np.array([[0.0, 0, 1.0], [0, 0, 0]])
    >>> p1, R1 = plant_step(p, R, v, omega, 0.1)
    >>> np.round(p1, 12) + 0.0
    array([[0.1, 0. , 0. ],
           [1. , 0.1, 0. ]])
    >>> np.round(geodesic_distance(R, R1), 12)  # agent 0 turned by eps |omega| = 0.1 rad
    array([0.1, 0. ])
    """
    p_next = positions + eps * np.einsum("...ij,...j->...i", rotations, v)
    R_next = rotations @ exp_so3(eps * omega)
    return p_next, R_next


def input_energy(v: Array, omega: Array, W1: Array, W2: Array) -> Array:
    """Energy term of eq. (17): ``sum_i 1/2 <W1 v_i, v_i> + 1/2 <W2 omega_i, omega_i>``.

    Parameters
    ----------
    v, omega : ndarray, shape (..., n, 3)
    W1, W2 : ndarray, shape (3, 3)

    Returns
    -------
    ndarray, shape (...)
        One value per step (summed over agents); times ``eps`` it is a step's energy cost.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.simulate import input_energy
    >>> v, omega = np.array([[1.0, 0, 0], [0, 2, 0]]), np.zeros((2, 3))
    >>> float(input_energy(v, omega, np.eye(3), np.eye(3)))  # (1 + 4) / 2
    2.5
    """
    return 0.5 * (
        np.einsum("...ni,ij,...nj->...", v, W1, v)
        + np.einsum("...ni,ij,...nj->...", omega, W2, omega)
    )


@dataclass
class Trajectory:
    """A closed-loop run. ``K`` is the number of steps taken (``steps`` unless stopped early).

    Attributes
    ----------
    positions : (K+1, n, 3); rotations : (K+1, n, 3, 3)
    v, omega : (K, n, 3) body-frame inputs applied
    bearing_error : (K+1,) ``phi`` of eq. (7) at each state
    energy : (K,) input term of eq. (17) at each step
    solve_time : (K,) wall time of each controller step (s)
    status : (K,) ``"optimal"`` where the step's solve succeeded, else the solver's word
    info : per-step extra info from the controller (JSON-serialisable dicts)
    stop_reason : ``"steps"``, ``"converged"``, ``"collision: ..."`` or
        ``"nonfinite_state: ..."``
    meta : the scenario's seed, n and m

    Examples
    --------
    A trajectory is what :func:`simulate` returns; it saves to one ``.npz`` file and back:

    >>> import tempfile, pathlib
    >>> import numpy as np
    >>> from trajopt import scenario
    >>> from trajopt.simulate import Trajectory, simulate
    >>> class Hold:
    ...     name = "hold"
    ...     def reset(self, scenario):
    ...         self.n = scenario.n
    ...     def step(self, state):
    ...         return np.zeros((self.n, 3)), np.zeros((self.n, 3)), {}
    >>> tr = simulate(scenario.paper_rigid(0), Hold(), steps=3)
    >>> with tempfile.TemporaryDirectory() as d:
    ...     back = Trajectory.load(tr.save(pathlib.Path(d) / "run.npz"))
    >>> bool(np.array_equal(back.rotations, tr.rotations)), back.stop_reason
    (True, 'steps')
    """

    scenario: str
    controller: str
    step: float
    edges: NDArray[np.int_]
    desired_bearings: Array
    positions: Array
    rotations: Array
    v: Array
    omega: Array
    bearing_error: Array
    energy: Array
    solve_time: Array
    status: NDArray[np.str_]
    info: list[dict[str, Any]] = field(default_factory=list)
    stop_reason: str = "steps"
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        """Number of steps taken, ``K``."""
        return int(self.v.shape[0])

    @property
    def cost_bearing(self) -> float:
        """``eps sum_k phi(k)`` over the steps taken (bearing part of eq. (17))."""
        return float(self.step * np.sum(self.bearing_error[:-1]))

    @property
    def cost_energy(self) -> float:
        """``eps sum_k 1/2 (<W1 v, v> + <W2 omega, omega>)`` (energy part of eq. (17))."""
        return float(self.step * np.sum(self.energy))

    @property
    def total_cost(self) -> float:
        """Closed-loop cost of eq. (17) summed over the run: bearing plus energy parts."""
        return self.cost_bearing + self.cost_energy

    @property
    def final_error(self) -> float:
        """Bearing error ``phi`` of eq. (7) at the last state."""
        return float(self.bearing_error[-1])

    @property
    def failures(self) -> int:
        """Number of steps whose solve did not succeed."""
        return int(np.sum(self.status != "optimal"))

    def steps_to(self, tol: float = 1e-6) -> int | None:
        """First step at which the bearing error is below ``tol`` (``None`` if never)."""
        hit = np.nonzero(self.bearing_error < tol)[0]
        return int(hit[0]) if hit.size else None

    def local_rate(self, upper: float = 1e-3, lower: float = 1e-9) -> float | None:
        """Local convergence rate near the target: the median ratio ``phi(k+1) / phi(k)`` of
        successive bearing errors over the steps with ``lower < phi(k+1) < upper`` (``None``
        when no step is in that band).

        A linearly convergent loop has a constant ratio there (0.5: the error halves every
        step); it diagnoses what limits the tail, whatever the transient did.
        """
        e = np.asarray(self.bearing_error, dtype=float)
        if e.size < 2:
            return None
        prev, nxt = e[:-1], e[1:]
        band = (nxt > lower) & (nxt < upper) & (prev > 0)
        return float(np.median(nxt[band] / prev[band])) if np.any(band) else None

    def save(self, path: str | Path) -> Path:
        """Write one ``.npz`` file: the arrays plus a JSON string ``meta`` for the rest."""
        path = Path(path)
        meta = {
            "scenario": self.scenario,
            "controller": self.controller,
            "step": self.step,
            "stop_reason": self.stop_reason,
            "info": jsonable(self.info),
            "meta": jsonable(self.meta),
        }
        tmp = path.with_name(path.name + ".tmp.npz")
        try:
            self._write_npz(tmp, meta)
            tmp.replace(path)
        except BaseException:
            tmp.unlink(missing_ok=True)  # no half-written temp file is left behind
            raise
        return path

    def _write_npz(self, tmp: Path, meta: dict) -> None:
        np.savez_compressed(
            tmp,
            edges=self.edges,
            desired_bearings=self.desired_bearings,
            positions=self.positions,
            rotations=self.rotations,
            v=self.v,
            omega=self.omega,
            bearing_error=self.bearing_error,
            energy=self.energy,
            solve_time=self.solve_time,
            status=self.status.astype(str),
            meta=np.array(json.dumps(meta)),
        )

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        """Read a file written by :meth:`save`."""
        with np.load(Path(path), allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in z.files if k != "meta"}
        return cls(
            scenario=meta["scenario"],
            controller=meta["controller"],
            step=float(meta["step"]),
            stop_reason=meta["stop_reason"],
            info=meta["info"],
            meta=meta["meta"],
            **arrays,
        )


def simulate(
    scenario: Scenario,
    controller: Controller,
    steps: int | None = None,
    stop_tol: float | None = None,
    min_separation: float = MIN_SEPARATION,
    progress: bool = False,
) -> Trajectory:
    """Run ``controller`` in closed loop on the exact plant from the scenario's initial state.

    Parameters
    ----------
    scenario : Scenario
    controller : Controller
    steps : int, optional
        Number of steps (default ``scenario.steps``).
    stop_tol : float, optional
        Stop early once the bearing error is below this value (``stop_reason = "converged"``).
    min_separation : float
        Stop (``stop_reason = "collision: ..."``) instead of taking a step after which an edge
        would be shorter than this fraction of the shortest initial edge: no recorded bearing ever
        divides by a near-zero distance.
    progress : bool
        Show a tqdm progress bar.

    Returns
    -------
    Trajectory
        Every step, failed ones included (zero input, status recorded); a run refused by the
        collision or overflow guard ends at the last valid state.

    Raises
    ------
    InputError
        If ``steps``, ``stop_tol`` or ``min_separation`` is invalid.

    Examples
    --------
    A controller that turns every body about its own z axis at 0.5 rad/s for four steps:
    nobody moves, the energy is ``eps * 4 steps * 7 agents * 1/2 * 0.01 * 0.5^2``.

    >>> import numpy as np
    >>> from trajopt import scenario
    >>> from trajopt.simulate import simulate
    >>> class Turn:
    ...     name = "turn"
    ...     def reset(self, scenario):
    ...         self.n = scenario.n
    ...     def step(self, state):
    ...         omega = np.zeros((self.n, 3))
    ...         omega[:, 2] = 0.5
    ...         return np.zeros((self.n, 3)), omega, {"status": "optimal"}
    >>> sc = scenario.paper_rigid(0)
    >>> tr = simulate(sc, Turn(), steps=4)
    >>> tr.n_steps, tr.positions.shape, tr.failures, tr.stop_reason
    (4, (5, 7, 3), 0, 'steps')
    >>> bool(np.array_equal(tr.positions[-1], sc.positions)), round(tr.cost_energy, 12)
    (True, 0.0035)
    """
    steps = scenario.steps if steps is None else steps
    if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or steps < 0:
        raise InputError(f"steps must be a non-negative integer, got {steps!r}")
    if steps > MAX_STEPS:
        raise InputError(f"steps must be at most {MAX_STEPS}, got {str(steps)[:20]}")
    if stop_tol is not None and (
        isinstance(stop_tol, bool)
        or not isinstance(stop_tol, int | float | np.floating | np.integer)
        or not stop_tol >= 0
    ):
        raise InputError(f"stop_tol must be None or a number >= 0, got {stop_tol!r}")
    if (
        isinstance(min_separation, bool)
        or not isinstance(min_separation, int | float | np.floating | np.integer)
        or not 0 <= min_separation < 1
    ):
        raise InputError(f"min_separation must be a number in [0, 1), got {min_separation!r}")
    n = scenario.n
    eps = scenario.step
    p = scenario.positions.copy()
    R = scenario.rotations.copy()
    _, d0 = relative_directions(p, scenario.edges)
    d_stop = min_separation * float(d0.min())
    controller.reset(scenario)
    P, Rs, V, W = [p], [R], [], []
    errs = [float(bearing_error(p, R, scenario.edges, scenario.desired_bearings))]
    times, statuses, infos = [], [], []
    stop_reason = "steps"
    iterator = range(steps)
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(iterator, desc=f"{controller.name} on {scenario.name}", leave=False)
    for k in iterator:
        if stop_tol is not None and errs[-1] < stop_tol:
            stop_reason = "converged"
            break
        t0 = time.perf_counter()
        try:
            v, w, info = controller.step(State(k, p.copy(), R.copy()))
            v = np.asarray(v, dtype=float)
            w = np.asarray(w, dtype=float)
            info = dict(info)
            if v.shape != (n, 3) or w.shape != (n, 3):
                raise InputError(f"controller returned shapes {v.shape}, {w.shape}; want ({n}, 3)")
            status = str(info.get("status", "optimal"))
            if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w))):
                status, v, w = "nonfinite_input", np.zeros((n, 3)), np.zeros((n, 3))
        except BaseException as exc:  # a failed step is recorded, the run goes on with zero input
            if not recordable_error(exc):
                raise  # KeyboardInterrupt, SystemExit: whoever stops the run means it
            status = f"error: {type(exc).__name__}"
            info = {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
            v, w = np.zeros((n, 3)), np.zeros((n, 3))
        with np.errstate(over="ignore", invalid="ignore"):
            p_next, R_next = plant_step(p, R, v, w, eps)
        if not (np.all(np.isfinite(p_next)) and np.all(np.isfinite(R_next))):
            # refuse the step, as for a collision (inf would pass the edge-length test)
            stop_reason = f"nonfinite_state: step {k} would overflow the positions or attitudes"
            break
        _, dist = relative_directions(p_next, scenario.edges)
        if not dist.min() >= d_stop:
            # refuse the step: the recorded run ends at the last state whose bearings are defined
            e = scenario.edges[int(np.nanargmin(np.where(np.isnan(dist), -1.0, dist)))]
            stop_reason = (
                f"collision: step {k} would bring edge ({e[0]}, {e[1]}) to length "
                f"{float(np.nanmin(dist)):.3g} < {d_stop:.3g}"
            )
            break
        times.append(time.perf_counter() - t0)
        info["status"] = status
        statuses.append(status)
        infos.append(info)
        p, R = p_next, R_next
        P.append(p)
        Rs.append(R)
        V.append(v)
        W.append(w)
        errs.append(float(bearing_error(p, R, scenario.edges, scenario.desired_bearings)))
    V_arr = np.array(V).reshape(-1, n, 3)
    W_arr = np.array(W).reshape(-1, n, 3)
    return Trajectory(
        scenario=scenario.name,
        controller=controller.name,
        step=eps,
        edges=scenario.edges.copy(),
        desired_bearings=scenario.desired_bearings.copy(),
        positions=np.array(P),
        rotations=np.array(Rs),
        v=V_arr,
        omega=W_arr,
        bearing_error=np.array(errs),
        energy=input_energy(V_arr, W_arr, scenario.W1, scenario.W2).reshape(-1),
        solve_time=np.array(times, dtype=float),
        status=np.array(statuses, dtype=str),
        info=infos,
        stop_reason=stop_reason,
        meta={"seed": scenario.seed, "n": n, "m": scenario.m},
    )


__all__ = [
    "MIN_SEPARATION",
    "Controller",
    "State",
    "Trajectory",
    "input_energy",
    "plant_step",
    "simulate",
]
