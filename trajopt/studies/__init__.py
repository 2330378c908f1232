"""Studies: closed-loop experiments that return a typed :class:`StudyResult`.

Each study is a function ``study(cfg, out_dir=None, **overrides) -> StudyResult``, where ``cfg``
is any :class:`StudySettings` (:class:`StudyConfig`, or the report's configuration); the reports,
the notebooks and the command line (``trajopt study NAME``) read its results by attribute and
its tables by key. Every run is a :class:`~trajopt.runs.RunSpec` run by the one pipeline of
:mod:`trajopt.runs`: resumable (one file per finished run), parallel, stopped safely.

* :func:`horizon_study` (:mod:`~trajopt.studies.horizon`): what a longer horizon buys;
* :func:`monte_carlo` (:mod:`~trajopt.studies.monte_carlo`): convex MPC against IPOPT from many
  initial conditions (families: :mod:`trajopt.runs.initial`);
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
from trajopt.studies.registry import STUDIES
from trajopt.studies.result import FigureSpec, StudyResult

__all__ = [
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
    "SUCCESS_TOL",
    "Disagreement",
    "FigureSpec",
    "HorizonSettings",
    "Method",
    "MonteCarloSettings",
    "RunRecord",
    "RunSpec",
    "StudyConfig",
    "StudyResult",
    "StudySettings",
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
    "near_collinear_positions",
    "near_pi_rotations",
    "outcome",
    "random_axes",
    "run_study",
    "succeeded",
]
