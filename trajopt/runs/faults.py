"""How a batch of runs stops: the errors it raises, the signal guard, and which faults a resume
can get past.

A run that fails is a recorded result (:meth:`trajopt.runs.record.RunRecord.failed`); what this
module handles is the machinery failing around the runs: SIGINT or SIGTERM of the parent
(:class:`RunInterrupted`), a dead worker, a lost connection, a full disk, or a fault of this code
(:class:`RunError`). :func:`fault_kind` sorts them so that the message says whether running again
can get further.
"""

from __future__ import annotations

import re
import signal
import threading
import traceback
from pathlib import Path
from typing import Any

__all__ = [
    "RunError",
    "RunInterrupted",
    "SignalGuard",
    "fault_kind",
    "fault_place",
    "stop_message",
]


class RunError(RuntimeError):
    """A batch of runs stopped before every run finished (for example a worker process died)."""


class RunInterrupted(RunError):
    """SIGINT or SIGTERM stopped a batch of runs; the finished ones are saved and it can be
    resumed. ``finished`` of ``total`` runs were done; ``signum`` is the signal's number."""

    def __init__(self, message: str, finished: int, total: int, signum: int) -> None:
        super().__init__(message)
        self.finished = finished
        self.total = total
        self.signum = signum


class SignalGuard:
    """Turn the first SIGINT/SIGTERM into KeyboardInterrupt; ignore further ones while stopping.

    Installed only in the main thread (Python delivers signals there); elsewhere a no-op.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        if self.signum is not None:
            return
        self.signum = signum
        raise KeyboardInterrupt

    def __enter__(self) -> SignalGuard:
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handler)
        return self

    def stopping(self) -> None:
        """Record SIGINT as the cause when a KeyboardInterrupt came from elsewhere."""
        if self.signum is None:
            self.signum = signal.SIGINT

    def __exit__(self, *exc: Any) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


#: Exceptions of the machine or its processes, not of this code: a resume can get past them.
_ENVIRONMENTAL_NAMES = frozenset(
    {
        "TerminatedWorkerError",  # joblib/loky: a worker died (killed, out of memory)
        "CommClosedError",  # dask.distributed: a scheduler or worker connection was lost
        "StreamClosedError",
        "KilledWorker",
        "TimeoutError",  # multiprocessing's own class is not the builtin
        "CancelledError",  # dask's FutureCancelledError derives from it
    }
)


def _chain(exc: BaseException) -> list[BaseException]:
    """``exc`` and the exceptions it was raised from or during (``__cause__``, ``__context__``)."""
    out: list[BaseException] = []
    e: BaseException | None = exc
    while e is not None and e not in out and len(out) < 20:
        out.append(e)
        e = e.__cause__ or e.__context__
    return out


def fault_kind(exc: BaseException) -> str:
    """``"machine"``: a failure of the machine (disk, memory, processes, network) after which
    running again can get further; ``"import"``: a module is missing (on a worker, or here);
    ``"program"``: a fault of this code, which a resume would repeat. The whole chain of causes
    is looked at (a library may wrap an ``OSError``).

    >>> fault_kind(OSError(28, "No space left on device")), fault_kind(TypeError("a bug"))
    ('machine', 'program')
    """
    for e in _chain(exc):
        names = {t.__name__ for t in type(e).__mro__}
        if isinstance(e, OSError | MemoryError) or names & _ENVIRONMENTAL_NAMES:
            return "machine"
        # loky's BrokenProcessPool means a dead worker only when it says so; it is also raised
        # when a task cannot be unpickled in the worker (a program fault or version skew)
        if "BrokenProcessPool" in names and "terminated" in str(e):
            return "machine"
        if isinstance(e, ImportError):
            return "import"
    return "program"


_TRAJOPT_DIR = str(Path(__file__).resolve().parents[1])
_REMOTE_FRAME = re.compile(r'File "([^"]+)", line (\d+)')


def fault_place(exc: BaseException) -> str:
    """``FILE:LINE`` of the innermost frame inside the trajopt package, over the chain of causes
    and joblib's remote traceback text (a worker's fault is re-raised in the parent with the
    worker's traceback as a string cause); the innermost frame of all when none is ours; ``""``
    for an exception never raised."""
    ours: list[tuple[str, int]] = []
    last: tuple[str, int] | None = None
    for e in reversed(_chain(exc)):  # outermost cause first, so the raise site comes last
        frames = [(f.filename, f.lineno or 0) for f in traceback.extract_tb(e.__traceback__)]
        frames += [(f, int(n)) for f, n in _REMOTE_FRAME.findall(str(e))]
        for f in frames:
            last = f
            if str(Path(f[0]).resolve()).startswith(_TRAJOPT_DIR):
                ours.append(f)
    place = ours[-1] if ours else last
    return "" if place is None else f"{Path(place[0]).name}:{place[1]}"


def stop_message(exc: BaseException, label: str, progress_text: str, hint: str) -> str:
    """The one-line message of a batch stopped by ``exc``: what stopped it, how many runs
    finished (``progress_text``) and, by :func:`fault_kind`, whether to resume (``hint``)."""
    msg = " ".join(str(exc).split())
    kind = fault_kind(exc)
    if kind == "machine" and type(exc).__name__ in ("TerminatedWorkerError", "BrokenProcessPool"):
        codes = re.search(r"exit codes of the workers are (\{[^}]*\})", msg)
        msg = "a worker process was terminated" + (
            f" (exit codes {codes.group(1)})" if codes else ""
        )
    why = hint
    if kind == "import":
        why = (
            "a module could not be imported: check that trajopt and its dependencies are "
            f"installed where the runs execute (every dask worker), then {hint}"
        )
    elif kind == "program":
        where = fault_place(exc)
        why = (
            f"this is a program fault{' at ' + where if where else ''}, not a machine failure: "
            "resuming keeps the finished runs but will likely stop the same way; please report it"
        )
    return f"{label} stopped ({type(exc).__name__}: {msg}); {progress_text}; {why}"
