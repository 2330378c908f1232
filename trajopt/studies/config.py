"""What a study is told: :class:`StudySettings` (the attributes it reads) and
:class:`StudyConfig` (a small dataclass that has them).

Any object with ``quick``, ``seed``, ``jobs``, ``progress`` and ``controllers`` configures a
study (the report passes its own configuration); ``out_dir`` and ``scheduler`` are read when
present. Run files go to ``<out>/studies/<study>/``: ``out_dir`` if given, else ``cfg.out_dir``,
else a temporary directory removed afterwards (the study's text says which).

Examples
--------
>>> cfg = StudyConfig(quick=True, jobs=1)
>>> isinstance(cfg, StudySettings), jobs_of(cfg), jobs_of(StudyConfig())
(True, 1, 2)
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

__all__ = ["DEFAULT_JOBS", "StudyConfig", "StudySettings", "jobs_of", "scheduler_of", "study_dir"]

#: Parallel runs when the configuration leaves ``jobs`` to the study.
DEFAULT_JOBS = 2


@runtime_checkable
class StudySettings(Protocol):
    """The attributes a study reads from its configuration.

    Attributes
    ----------
    quick : the small design (tests, ``--quick``) instead of the full one
    seed : seed of the scenarios and initial conditions
    jobs : parallel runs (``None``: :data:`DEFAULT_JOBS`; 1: in-process)
    progress : show a progress bar over the runs
    controllers : only the methods whose controller is listed run (``None``: all)
    """

    @property
    def quick(self) -> bool: ...

    @property
    def seed(self) -> int: ...

    @property
    def jobs(self) -> int | None: ...

    @property
    def progress(self) -> bool: ...

    @property
    def controllers(self) -> Sequence[str] | None: ...


@dataclass(frozen=True)
class StudyConfig:
    """A study configuration (:class:`StudySettings`, plus where to keep the runs and a Dask
    scheduler address or ``distributed.Client`` to run them on)."""

    quick: bool = False
    seed: int = 0
    jobs: int | None = None
    progress: bool = False
    controllers: tuple[str, ...] | None = None
    out_dir: str | Path | None = None
    scheduler: Any = None


def jobs_of(cfg: Any) -> int:
    """Parallel runs of a configuration (:data:`DEFAULT_JOBS` when it leaves them open)."""
    jobs = getattr(cfg, "jobs", None)
    return DEFAULT_JOBS if jobs is None else int(jobs)


def scheduler_of(cfg: Any) -> Any:
    """The configuration's Dask scheduler (address or Client), ``None`` for local runs."""
    return getattr(cfg, "scheduler", None)


@contextlib.contextmanager
def study_dir(cfg: Any, out_dir: str | Path | None, study: str) -> Iterator[tuple[Path, str]]:
    """``(path, note)``: ``<out>/studies/<study>`` (kept, so a second call resumes), or a
    temporary directory removed on exit; ``note`` says which, for the study's text."""
    base = out_dir if out_dir is not None else getattr(cfg, "out_dir", None)
    if base is not None:
        path = Path(base) / "studies" / study
        path.mkdir(parents=True, exist_ok=True)
        yield path, f"Run files: {path}/runs/*.json, every run in {path}/runs.csv."
        return
    tmp = Path(tempfile.mkdtemp(prefix=f"trajopt-{study}-"))
    try:
        yield (
            tmp,
            "Run files: a temporary directory, removed afterwards (pass out_dir to keep them).",
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
