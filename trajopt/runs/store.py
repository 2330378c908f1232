"""Where runs are kept: one JSON file per finished run, written atomically, read back only for
an equal spec.

Layout of a store's directory::

    runs/<id>.json          one file per finished run (:meth:`RunRecord.to_dict`), written by
                            the process that ran it: temp file in the same directory, fsync,
                            rename. A run file is absent or complete, never partial.
    trajectories/<id>.npz   the trajectory, when asked for (written before the run file)
    .lock                   held (flock) while a batch runs: two batches never share a store

:meth:`RunStore.read` returns a stored record only when its spec equals the one asked for, the
code fingerprint included, and the code that computed it is that code: a changed budget, a
changed scenario file or other library code is recomputed, never reused. A corrupt or foreign
file reads as absent. CSV tables of records are written by
:func:`trajopt.tables.write_records_csv`, the one CSV writer of trajopt.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator, Sequence
from pathlib import Path

from trajopt.errors import InputError
from trajopt.jsonio import TMP_SUFFIX, atomic_write_text
from trajopt.runs.faults import RunError
from trajopt.runs.record import COLUMNS, RunRecord
from trajopt.runs.spec import RunSpec
from trajopt.tables import write_records_csv

__all__ = ["RunStore", "is_our_temp_file"]


def is_our_temp_file(sub: str, name: str) -> bool:
    """Whether ``name`` in ``sub`` (``"runs"``, ``"trajectories"`` or ``"."``) is a temp file that
    trajopt's writers create: ``.NAME.*.tmp`` of :func:`trajopt.jsonio.atomic_write_text` (in
    the directory itself only for a sweep's ``sweep.json`` and ``results.csv`` and a study's
    ``runs.csv``), ``ID.npz.tmp.npz`` of :meth:`Trajectory.save`. A user's own ``*.tmp`` files are
    never touched."""
    ours = name.startswith(".") and name.endswith(TMP_SUFFIX)
    if sub == ".":
        return ours and name.startswith((".sweep.json.", ".results.csv.", ".runs.csv."))
    if sub == "trajectories":
        return ours or name.endswith(".npz.tmp.npz")
    return ours


class RunStore:
    """The run files of one directory (module docstring).

    Examples
    --------
    >>> import tempfile
    >>> from trajopt.runs import RunRecord, RunSpec
    >>> store = RunStore(tempfile.mkdtemp())
    >>> spec = RunSpec(scenario="paper", controller="gradient", steps=2)
    >>> store.read(spec) is None
    True
    >>> _ = store.write(RunRecord(spec=spec, status="ok", code=spec.code))
    >>> store.read(spec).status
    'ok'
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.runs = self.root / "runs"
        self.trajectories = self.root / "trajectories"
        self._held = 0

    def path(self, spec: RunSpec) -> Path:
        """The run file of ``spec``."""
        return self.runs / f"{spec.id}.json"

    def trajectory_path(self, spec: RunSpec) -> Path:
        """The trajectory file of ``spec`` (written only when asked for)."""
        return self.trajectories / f"{spec.id}.npz"

    # ---------------------------------------------------------------- records
    def read_any(self, spec: RunSpec) -> RunRecord | None:
        """The record stored under ``spec``'s id, whatever its spec (``None``: absent or not a
        readable record)."""
        try:
            data = json.loads(self.path(spec).read_text(encoding="utf-8"))
            return RunRecord.from_dict(data)
        except (OSError, ValueError, TypeError):  # absent, partial, foreign (InputError)
            return None

    def read(self, spec: RunSpec) -> RunRecord | None:
        """The stored record of ``spec`` if it may be reused: same spec (code fingerprint
        included) and computed by that code; else ``None``."""
        rec = self.read_any(spec)
        if rec is None or rec.spec != spec or rec.code != spec.code:
            return None
        return rec

    def write(self, record: RunRecord) -> Path:
        """Write ``record``'s run file (strict JSON, atomic rename)."""
        path = self.path(record.spec)
        path.parent.mkdir(parents=True, exist_ok=True)
        return atomic_write_text(path, json.dumps(record.to_dict(), allow_nan=False, indent=1))

    def read_all(self, specs: Sequence[RunSpec]) -> list[RunRecord]:
        """Every spec's record, in order; RunError naming the first one that is missing."""
        out = []
        for spec in specs:
            rec = self.read(spec)
            if rec is None:
                raise RunError(f"run file missing after the run: {spec.id}")
            out.append(rec)
        return out

    # ---------------------------------------------------------------- files
    def remove_stale_temp_files(self) -> int:
        """Delete temp files a killed process left in ``runs/``, ``trajectories/`` and the
        directory itself (only trajopt's own, :func:`is_our_temp_file`); return the count."""
        count = 0
        for sub in ("runs", "trajectories", "."):
            d = self.root / sub
            if not d.is_dir():
                continue
            for entry in os.scandir(d):
                if entry.is_file() and is_our_temp_file(sub, entry.name):
                    with contextlib.suppress(FileNotFoundError):
                        os.unlink(entry.path)
                        count += 1
        return count

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Hold ``.lock`` (flock, re-entrant within this object): RunError when another
        process holds it."""
        if self._held:
            self._held += 1
            try:
                yield
            finally:
                self._held -= 1
            return
        self.runs.mkdir(parents=True, exist_ok=True)
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX
            yield
            return
        with open(self.root / ".lock", "a") as f:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                raise RunError(f"another trajopt process is running in {self.root}") from None
            self._held = 1
            try:
                yield
            finally:
                self._held = 0
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)

    @staticmethod
    def write_csv(path: str | Path, records: Sequence[RunRecord]) -> Path:
        """Every record as one CSV row (:meth:`RunRecord.row`; :data:`COLUMNS` first)."""
        if not all(isinstance(r, RunRecord) for r in records):
            raise InputError("write_csv: expected RunRecord objects")
        return write_records_csv(path, [r.row() for r in records], first=COLUMNS)
