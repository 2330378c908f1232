"""What a report run computes (:class:`ReportConfig`) and how a failed build is reported.

Examples
--------
>>> cfg = ReportConfig.make(quick=True, progress=False)
>>> cfg.steps, cfg.horizon, cfg.lemma_instances
(40, 3, 20)
>>> dict(cfg.rows())["mode"]
'quick'
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from trajopt.tables import cell_text

__all__ = ["PAPER_TITLE", "ReportConfig", "ReportError"]

#: Title of the paper the reports reproduce.
PAPER_TITLE = "Convex Optimization of Bearing Formation Control of Rigid bodies on Lie Group"


class ReportError(RuntimeError):
    """One or more report sections failed, or Typst could not typeset a document.

    Raised by :func:`trajopt.report.build` after every other file has been written.
    """


@dataclass(frozen=True)
class ReportConfig:
    """What a report run computes; :meth:`make` gives the quick and the full settings.

    The studies read ``quick``, ``seed``, ``jobs``, ``progress`` and ``controllers`` from it.

    Attributes
    ----------
    quick : small settings (tests, ``--quick``) instead of the full ones
    seed : seed of the scenarios (``paper(seed)``, ``paper_rigid(seed)``) and random instances
    steps : closed-loop steps of the formation-control runs
    horizon : horizon of ``mpc`` and ``ipopt`` in the formation-control section
    controllers : controller names (``trajopt.controllers.CONTROLLERS``) the report runs
    lemma_instances : random instances of the Lemma 1 check
    stop_tol : a run stops once its bearing error is below this (None: always ``steps``)
    progress : show tqdm progress bars
    jobs : parallel workers the studies may use (None: the studies decide)
    """

    quick: bool
    seed: int = 0
    steps: int = 300
    horizon: int = 10
    controllers: tuple[str, ...] = ("greedy", "mpc", "dmpc", "ipopt", "gradient", "lqr")
    lemma_instances: int = 200
    stop_tol: float | None = 1e-10
    progress: bool = True
    jobs: int | None = None

    @classmethod
    def make(cls, quick: bool, progress: bool = True, **overrides: Any) -> ReportConfig:
        """The quick (40 steps, H = 3, 20 instances) or full (300, 10, 200) configuration."""
        base: dict[str, Any] = (
            {"steps": 40, "horizon": 3, "lemma_instances": 20}
            if quick
            else {"steps": 300, "horizon": 10, "lemma_instances": 200}
        )
        base.update(overrides)
        return cls(quick=bool(quick), progress=progress, **base)

    def rows(self) -> list[tuple[str, str]]:
        """The settings as ``(name, value)`` text pairs for a title page."""
        return [
            ("mode", "quick" if self.quick else "full"),
            ("seed", str(self.seed)),
            ("closed-loop steps", str(self.steps)),
            ("MPC / IPOPT horizon H", str(self.horizon)),
            ("early stop when bearing error <", cell_text(self.stop_tol)),
            ("controllers requested", ", ".join(self.controllers)),
            ("Lemma 1 random instances", str(self.lemma_instances)),
            (
                "parallel jobs for studies",
                "studies decide" if self.jobs is None else str(self.jobs),
            ),
        ]
