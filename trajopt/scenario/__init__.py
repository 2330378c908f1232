"""Scenarios: who measures whom, the desired bearings, the initial state and the tuning.

A :class:`Scenario` is validated on construction (so ``dataclasses.replace`` re-validates) and
round-trips through TOML (:func:`load`, :meth:`Scenario.save`). Built-ins reproduce the paper's
simulation (Section V) with every choice the paper leaves out written down here and in
``docs/formulation.md``.

Agent indices are 0-based in the API and in error messages; figures label agents 1..n as the
paper does.

The package has one module per concept, every public name importable from here:
:mod:`~trajopt.scenario.checks` (limits, errors, validation), :mod:`~trajopt.scenario.core` (the
:class:`Scenario` type, :func:`from_dict`, :func:`load`), :mod:`~trajopt.scenario.tomlio` (the
file format) and :mod:`~trajopt.scenario.builders` (:func:`from_configuration`, the paper's
example, random rigid targets, the built-in names).

Examples
--------
>>> from trajopt import scenario
>>> s = scenario.paper_rigid(seed=0)
>>> s.name, s.n, s.m, s.step, s.steps
('paper-rigid', 7, 20, 0.1, 300)
"""

from trajopt.scenario.builders import (
    BUILTINS,
    PAPER_DESIRED_POSITIONS,
    PAPER_EDGES,
    PAPER_POSITION_NOISE,
    RANDOM_RIGID_MAX_AGENTS,
    RIGID_EXTRA_EDGES,
    check_name,
    from_configuration,
    named,
    paper,
    paper_rigid,
    random_rigid,
    rigid_graph,
    sparse_rigid,
)
from trajopt.scenario.checks import (
    COINCIDENT_RTOL,
    DEFAULT_WEIGHT,
    LENGTH_RANGE,
    MAX_HORIZON,
    MAX_STEP,
    MAX_STEPS,
    MAX_WEIGHT,
    SO3_TOL,
    UNIT_TOL,
    NonRigidWarning,
    ScenarioError,
    UnrealisedBearingsWarning,
    check_consistent_target,
    check_distinct,
    check_edges,
    check_horizon,
    check_rotations,
    check_separation,
    check_spd,
)
from trajopt.scenario.core import Scenario, from_dict, load
from trajopt.scenario.tomlio import _KEYS, dumps_toml  # noqa: F401 (_KEYS: the file schema)

__all__ = [
    "BUILTINS",
    "COINCIDENT_RTOL",
    "DEFAULT_WEIGHT",
    "LENGTH_RANGE",
    "MAX_HORIZON",
    "MAX_STEP",
    "MAX_STEPS",
    "MAX_WEIGHT",
    "PAPER_DESIRED_POSITIONS",
    "PAPER_EDGES",
    "PAPER_POSITION_NOISE",
    "RANDOM_RIGID_MAX_AGENTS",
    "RIGID_EXTRA_EDGES",
    "SO3_TOL",
    "UNIT_TOL",
    "NonRigidWarning",
    "Scenario",
    "ScenarioError",
    "UnrealisedBearingsWarning",
    "check_consistent_target",
    "check_distinct",
    "check_edges",
    "check_horizon",
    "check_name",
    "check_rotations",
    "check_separation",
    "check_spd",
    "dumps_toml",
    "from_configuration",
    "from_dict",
    "load",
    "named",
    "paper",
    "paper_rigid",
    "random_rigid",
    "rigid_graph",
    "sparse_rigid",
]
