"""The backend protocol of ConvexMPC: a further backend plugs in by registering a name.

The controller's loop (fill, solve with retries, plan, tightness) talks to its program only
through :class:`trajopt.controllers.convex.Backend`; a backend registered here, which wraps the
direct Clarabel backend and records every call, must drive the same closed loop as ``"fast"``
and be called exactly as the protocol says.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest

from trajopt import scenario as S
from trajopt.controllers.convex import (
    CLARABEL_SETTINGS,
    Backend,
    ConvexMPC,
    ProgramSpec,
    backend_names,
    make_backend,
    register_backend,
    unregister_backend,
)
from trajopt.controllers.convex.clarabel_backend import ClarabelBackend
from trajopt.errors import InputError
from trajopt.simulate import simulate


class RecordingBackend:
    """Wraps the Clarabel backend; logs each protocol call with its arguments."""

    def __init__(self, spec: ProgramSpec) -> None:
        self.spec = spec
        self.inner = ClarabelBackend(spec)
        self.calls: list[tuple[str, Any]] = []
        RecordingBackend.instances.append(self)

    instances: list[RecordingBackend] = []

    def fill(self, data):
        self.calls.append(("fill", data))
        self.inner.fill(data)

    def solve(self, settings: Mapping[str, Any]):
        self.calls.append(("solve", dict(settings)))
        return self.inner.solve(settings)

    def objective(self, plan):
        self.calls.append(("objective", plan))
        return self.inner.objective(plan)

    def violations(self, plan):
        self.calls.append(("violations", plan))
        return self.inner.violations(plan)

    def kkt_matrix(self):
        return None


@pytest.fixture
def recording():
    RecordingBackend.instances = []
    register_backend("recording", RecordingBackend)
    yield RecordingBackend
    unregister_backend("recording")


def test_registered_backend_drives_the_same_closed_loop(recording):
    """The same trajectory as the built-in backend it wraps, to the last bit, with one fill and
    one or more solves per step, the first solve of each step with the base settings."""
    sc = S.paper_rigid(0)
    ref = simulate(sc, ConvexMPC(horizon=2), steps=6)
    c = ConvexMPC(horizon=2, backend="recording")
    tr = simulate(sc, c, steps=6)
    np.testing.assert_array_equal(tr.v, ref.v)
    np.testing.assert_array_equal(tr.omega, ref.omega)
    assert [i["objective"] for i in tr.info] == [i["objective"] for i in ref.info]
    (prog,) = recording.instances
    assert c.program is prog and isinstance(prog, Backend)
    kinds = [k for k, _ in prog.calls]
    assert kinds.count("fill") == 6
    assert kinds.count("solve") == sum(i["attempts"] for i in tr.info)
    # every step: fill, then its solves, then the rounding gap's objective evaluation
    starts = [i for i, k in enumerate(kinds) if k == "fill"]
    for s in starts:
        assert kinds[s + 1] == "solve"
        first = prog.calls[s + 1][1]
        assert {k: first[k] for k in CLARABEL_SETTINGS} == CLARABEL_SETTINGS
    assert kinds.count("objective") == 6  # one per step, for the rounding gap


def test_both_built_in_backends_implement_the_protocol():
    c = ConvexMPC(horizon=1)
    spec = c.spec(S.random_rigid(4, 0))
    for name in ("fast", "clarabel", "cvxpy"):
        prog = make_backend(name, spec)
        assert isinstance(prog, Backend), name
        assert prog.spec is spec


def test_backend_names_are_checked():
    assert {"fast", "cvxpy"} <= set(backend_names())
    with pytest.raises(InputError, match="backend must be one of 'fast'"):
        ConvexMPC(backend="osqp")
    with pytest.raises(InputError, match="already registered"):
        register_backend("fast", ClarabelBackend)
    with pytest.raises(InputError, match="callable"):
        register_backend("nothing", None)  # type: ignore[arg-type]
