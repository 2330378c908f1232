"""Studies too long for the report: run by their own command, archived, read back by the report.

A stored study (the trap search, the 7-agent Monte Carlo) runs with ``trajopt study NAME --out
DIR`` (or its make target): its run files go to ``DIR/studies/NAME/full/`` (resumable, one file
per finished run), and when every run is done its :class:`Archive` (settings, date, code
fingerprint, every run's record) to ``DIR/studies/NAME/full/archive.json``. The study presents
its result from the archive alone, so the report (:func:`stored_or_quick`) sets a stored full
result computed by other code as it is and says so (date, fingerprint) instead of recomputing;
without one it runs the quick design (``DIR/studies/NAME/quick/``) and says that too.

Examples
--------
>>> from trajopt.runs import RunRecord, RunSpec
>>> spec = RunSpec(scenario="paper", controller="gradient", code="c0")
>>> a = Archive("demo", False, {"n": 5}, [("gradient", RunRecord(spec=spec, status="ok"))])
>>> b = Archive.from_dict(a.to_dict())
>>> b.study, b.settings, b.runs[0][1] == a.runs[0][1]
('demo', {'n': 5}, True)
"""

from __future__ import annotations

import datetime
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trajopt.errors import InputError
from trajopt.jsonio import write_json
from trajopt.provenance import code_fingerprint
from trajopt.runs import RunRecord
from trajopt.studies.result import StudyResult

__all__ = [
    "ARCHIVE",
    "Archive",
    "archive_path",
    "mode_name",
    "provenance_text",
    "roles",
    "stored_or_quick",
]

#: File name of a stored study's archive inside its mode directory.
ARCHIVE = "archive.json"


@dataclass
class Archive:
    """Everything a stored study presents: its settings, when and by which code it ran, and
    every run as ``(role, record)`` (``role``: the study's own label of the run).

    ``extra``: further JSON values of the study (a search's history, per-run measures).
    """

    study: str
    quick: bool
    settings: dict[str, Any]
    runs: list[tuple[str, RunRecord]]
    extra: dict[str, Any] = field(default_factory=dict)
    date: str = field(
        default_factory=lambda: datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    )
    code: str = field(default_factory=code_fingerprint)

    def to_dict(self) -> dict[str, Any]:
        return {
            "study": self.study,
            "quick": self.quick,
            "date": self.date,
            "code": self.code,
            "settings": self.settings,
            "extra": self.extra,
            "runs": [{"role": role, "record": r.to_dict()} for role, r in self.runs],
        }

    @classmethod
    def from_dict(cls, d: Any) -> Archive:
        """The archive of :meth:`to_dict`; InputError naming the key at fault."""
        if not isinstance(d, dict):
            raise InputError(f"study archive: expected a mapping, got {type(d).__name__}")
        for key in ("study", "quick", "date", "code", "settings", "runs"):
            if key not in d:
                raise InputError(f"study archive: missing key '{key}'")
        runs = []
        for k, item in enumerate(d["runs"]):
            try:
                runs.append((str(item["role"]), RunRecord.from_dict(item["record"])))
            except (KeyError, TypeError) as exc:
                raise InputError(f"study archive: run {k}: missing {exc}") from None
        return cls(
            study=str(d["study"]),
            quick=bool(d["quick"]),
            settings=dict(d["settings"]),
            runs=runs,
            extra=dict(d.get("extra") or {}),
            date=str(d["date"]),
            code=str(d["code"]),
        )

    def save(self, path: str | Path) -> Path:
        """Write the archive as strict JSON (atomic)."""
        return write_json(path, self.to_dict(), indent=None)

    @classmethod
    def load(cls, path: str | Path) -> Archive:
        """Read an archive; InputError naming the file when it is not one."""
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise InputError(f"{path}: not a readable study archive ({exc})") from None
        try:
            return cls.from_dict(data)
        except InputError as exc:
            raise InputError(f"{path}: {exc}") from None


def mode_name(study: str, quick: bool) -> str:
    """The run directory of a stored study's design under ``OUT/studies``: ``STUDY/full`` or
    ``STUDY/quick`` (the two never share run files)."""
    return f"{study}/{'quick' if quick else 'full'}"


def archive_path(out_dir: str | Path, study: str, quick: bool = False) -> Path:
    """``OUT/studies/STUDY/{full,quick}/archive.json``."""
    return Path(out_dir) / "studies" / mode_name(study, quick) / ARCHIVE


def provenance_text(archive: Archive, command: str) -> str:
    """One sentence: when and by which code the archived runs were computed, and whether that
    is the code reading them."""
    now = code_fingerprint()
    same = archive.code == now
    design = "quick" if archive.quick else "full"
    text = f"The {design} study was computed on {archive.date} by trajopt code {archive.code}" + (
        " (the code of this report)."
        if same
        else f", not the code of this report ({now}): its numbers are the stored ones, not "
        f"recomputed; `{command}` recomputes them with this code."
    )
    return text


def stored_or_quick(
    study: str,
    run: Callable[..., StudyResult],
    present: Callable[[Archive], StudyResult],
    cfg: Any,
    out_dir: str | Path | None,
    command: str,
    minutes: str,
) -> StudyResult:
    """What the report sets for a stored study: the full result archived under ``out_dir``
    when there is one (presented from its archive, with its provenance first in the text),
    else the quick design run now (``run(quick cfg)``), saying that there was none."""
    if out_dir is not None:
        path = archive_path(out_dir, study)
        if path.is_file():
            archive = Archive.load(path)
            result = present(archive)
            result.text.insert(0, provenance_text(archive, command) + f" Archive: {path}.")
            return result
    result = run(_quick(cfg), out_dir=out_dir)
    where = "no output directory" if out_dir is None else str(archive_path(out_dir, study))
    result.text.insert(
        0,
        f"No stored full result ({where}): this is the quick design, run now. The full study "
        f"runs outside the report: `{command}` (about {minutes}; resumable).",
    )
    return result


@dataclass(frozen=True)
class _QuickView:
    """A configuration's every attribute, with ``quick`` set."""

    base: Any

    @property
    def quick(self) -> bool:
        return True

    def __getattr__(self, name: str) -> Any:
        if name == "base":  # not set yet (copy, unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.base, name)


def _quick(cfg: Any) -> Any:
    return cfg if getattr(cfg, "quick", False) else _QuickView(cfg)


def roles(archive: Archive, prefix: str = "") -> Sequence[str]:
    """The distinct roles of an archive's runs (starting with ``prefix``), in first-seen order."""
    return list(dict.fromkeys(r for r, _ in archive.runs if r.startswith(prefix)))
