"""Studies: closed-loop experiments that return a typed :class:`StudyResult`.

Each study is a function ``study(cfg, out_dir=None, **overrides) -> StudyResult``, where ``cfg``
is any :class:`StudySettings` (:class:`StudyConfig`, or the report's configuration); the reports,
the notebooks and the command line (``trajopt study NAME``) read its results by attribute and
its tables by key. Every run is a :class:`~trajopt.runs.RunSpec` run by the one pipeline of
:mod:`trajopt.runs`: resumable (one file per finished run), parallel, stopped safely.

* :func:`horizon_study` (:mod:`~trajopt.studies.horizon`): what a longer horizon buys;
* :func:`monte_carlo` (:mod:`~trajopt.studies.monte_carlo`): convex MPC against IPOPT from many
  initial conditions (families: :mod:`trajopt.runs.initial`);
* :func:`plan_quality` (:mod:`~trajopt.studies.plan_quality`): every method's plan from the
  same states, scored on the true objective of (H);
* :func:`time_to_formation` (:mod:`~trajopt.studies.formation_time`): steps and controller time
  to bearing error 1e-3 and 1e-6;
* :func:`monte_carlo_7` (:mod:`~trajopt.studies.monte_carlo_7`): the same with seven agents
  on 50 targets (stored);
* :func:`trap_search` (:mod:`~trajopt.studies.traps`): starts where IPOPT fails and the convex
  MPC succeeds, and the reverse (stored: :mod:`~trajopt.studies.stored`);
* :data:`STUDIES` (:mod:`~trajopt.studies.registry`): the studies by name.
"""

from trajopt.provenance import code_fingerprint
from trajopt.runs import RunRecord, RunSpec, build_controller, build_scenario, compute
from trajopt.runs.initial import (
    COLLINEAR_JITTER,
    COLLINEAR_LENGTH,
    COLLINEAR_OFFSET,
    IC_CLASSES,
    MIN_START_DISTANCE,
    NEAR_PI_DELTA,
    NEAR_PI_POSITION_NOISE,
    centred_singular_values,
    ic_generator,
    initial_condition,
    initial_metrics,
    near_collinear_positions,
    near_pi_rotations,
    random_axes,
)
from trajopt.studies.common import COLORS, COLUMN_FORMATS, MARKERS, Method, run_study
from trajopt.studies.config import StudyConfig, StudySettings
from trajopt.studies.formation_time import FormationTimeSettings, time_to_formation
from trajopt.studies.horizon import (
    HORIZON_RUN_COLUMNS,
    HORIZON_STEP_CAPS,
    HORIZON_SUMMARY_COLUMNS,
    HORIZON_TIGHTNESS_COLUMNS,
    HorizonSettings,
    horizon_study,
)
from trajopt.studies.monte_carlo import (
    MC_RUN_COLUMNS,
    MC_SUMMARY_COLUMNS,
    MonteCarloSettings,
    monte_carlo,
)
from trajopt.studies.monte_carlo_7 import (
    MonteCarlo7Settings,
    monte_carlo_7,
    monte_carlo_7_report,
)
from trajopt.studies.outcomes import (
    COARSE_TOL,
    OUTCOMES,
    STALL_DECREASE,
    STALL_WINDOW,
    SUCCESS_TOL,
    Disagreement,
    disagreements,
    failure_upper_bound,
    outcome,
    succeeded,
)
from trajopt.studies.plan_quality import PlanQualitySettings, plan_quality
from trajopt.studies.registry import STUDIES
from trajopt.studies.result import FigureSpec, StudyResult
from trajopt.studies.second_order import second_order_study
from trajopt.studies.traps import TRAP_FAMILIES, TrapSettings, trap_search, trap_search_report

__all__ = [
    "second_order_study",
    "COARSE_TOL",
    "COLLINEAR_JITTER",
    "COLLINEAR_LENGTH",
    "COLLINEAR_OFFSET",
    "COLORS",
    "COLUMN_FORMATS",
    "HORIZON_RUN_COLUMNS",
    "HORIZON_STEP_CAPS",
    "HORIZON_SUMMARY_COLUMNS",
    "HORIZON_TIGHTNESS_COLUMNS",
    "IC_CLASSES",
    "MARKERS",
    "MC_RUN_COLUMNS",
    "MC_SUMMARY_COLUMNS",
    "MIN_START_DISTANCE",
    "NEAR_PI_DELTA",
    "NEAR_PI_POSITION_NOISE",
    "OUTCOMES",
    "STALL_DECREASE",
    "STALL_WINDOW",
    "STUDIES",
    "TRAP_FAMILIES",
    "SUCCESS_TOL",
    "Disagreement",
    "FigureSpec",
    "FormationTimeSettings",
    "HorizonSettings",
    "Method",
    "PlanQualitySettings",
    "MonteCarlo7Settings",
    "MonteCarloSettings",
    "RunRecord",
    "RunSpec",
    "StudyConfig",
    "StudyResult",
    "StudySettings",
    "TrapSettings",
    "build_controller",
    "build_scenario",
    "centred_singular_values",
    "code_fingerprint",
    "compute",
    "disagreements",
    "failure_upper_bound",
    "horizon_study",
    "ic_generator",
    "initial_condition",
    "initial_metrics",
    "monte_carlo",
    "monte_carlo_7",
    "monte_carlo_7_report",
    "near_collinear_positions",
    "near_pi_rotations",
    "outcome",
    "plan_quality",
    "random_axes",
    "run_study",
    "succeeded",
    "time_to_formation",
    "trap_search",
    "trap_search_report",
]
