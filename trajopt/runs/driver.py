"""Running many specs: in-process, in joblib's loky processes, or on a dask.distributed cluster,
resumable, and stopped safely.

:func:`run_specs` is the one driver of sweeps and studies. It locks the store, removes stale temp
files, reuses every stored record whose spec equals (:meth:`RunStore.read`), computes the rest
with :func:`trajopt.runs.worker.execute` (each worker writes its run file the moment the run
ends) and returns a :class:`Batch`. Backends:

* ``jobs = 1``: in-process, in order;
* ``jobs > 1`` (or ``-1`` for all cores): joblib's loky processes, one run per task;
* ``scheduler``: a ``distributed.Client`` or the address of a Dask scheduler
  (``tcp://HOST:PORT``; ``pip install distributed``). Start one with ``dask scheduler`` (it
  prints its address, port 8786 by default) and on each machine ``dask worker tcp://HOST:8786
  --nthreads 1`` (the same Python environment, trajopt installed); on one machine
  ``distributed.LocalCluster(n_workers=2, threads_per_worker=1)`` gives an address too
  (``cluster.scheduler_address``). Workers write the run files themselves, so the directory
  should be on a filesystem they share; the client also writes every record it receives that it
  cannot see.

SIGINT or SIGTERM stops submitting, stops the local workers (the runs they were computing are
lost, never half-written), removes temp files and raises :class:`RunInterrupted` counting the
finished runs; any other failure of the machinery raises :class:`RunError` with a one-line
message that says whether a resume can get further (:func:`trajopt.runs.faults.fault_kind`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import warnings
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trajopt.errors import InputError
from trajopt.runs import worker
from trajopt.runs.faults import RunError, RunInterrupted, SignalGuard, stop_message
from trajopt.runs.record import RunRecord
from trajopt.runs.spec import RunSpec
from trajopt.runs.store import RunStore

__all__ = ["MAX_JOBS", "Batch", "check_jobs", "client_for", "connect", "run_specs"]

#: Most worker processes a batch may start (joblib overflows a C int far beyond this).
MAX_JOBS = 1024


def check_jobs(jobs: object) -> int:
    """``jobs`` in ``1..MAX_JOBS`` or ``-1`` (all cores), else InputError.

    >>> check_jobs(2)
    2
    """
    if (
        isinstance(jobs, bool)
        or not isinstance(jobs, int)
        or not (1 <= jobs <= MAX_JOBS or jobs == -1)
    ):
        raise InputError(
            f"jobs must be an integer in 1..{MAX_JOBS} or -1 (all cores), got {str(jobs)[:20]}"
        )
    return jobs


def connect(address: str, timeout: float = 10.0):
    """A ``distributed.Client`` for ``address``; OSError (naming it) when it cannot connect."""
    try:
        from distributed import Client
    except ImportError as exc:
        raise RunError(f"--scheduler needs dask.distributed ({exc})") from None
    try:
        return Client(address, timeout=f"{timeout}s")
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        msg = " ".join(str(exc).split())
        raise OSError(f"cannot connect to the Dask scheduler {address!r}: {msg}") from None


@contextlib.contextmanager
def client_for(scheduler: Any) -> Iterator[Any]:
    """``scheduler`` as a client: an address is connected here (first, so that a wrong one is
    not a stopped batch) and closed on exit; a Client or ``None`` is passed through."""
    if not isinstance(scheduler, str):
        yield scheduler
        return
    client = connect(scheduler)
    try:
        yield client
    finally:
        with contextlib.suppress(Exception):
            client.close()


@dataclass
class Batch:
    """What :func:`run_specs` did.

    Attributes
    ----------
    records : every spec's record, in the order of the specs
    computed : ids computed now
    skipped : ids whose stored record was reused
    replaced : ids whose stored file was of another spec or other code (recomputed)
    after : what the ``after`` callback returned
    """

    records: list[RunRecord]
    computed: list[str]
    skipped: list[str]
    replaced: list[str] = field(default_factory=list)
    after: Any = None

    @property
    def failed(self) -> list[str]:
        """Ids of the runs that raised (status ``"error: ..."``)."""
        return [r.id for r in self.records if not r.ok]

    @property
    def with_failed_steps(self) -> list[str]:
        """Ids of completed runs with at least one failed step (``failures > 0``)."""
        return [r.id for r in self.records if r.ok and (r.failures or 0) > 0]


def _iter_joblib(specs: Sequence[RunSpec], out: Path, save: bool, jobs: int) -> Iterator[RunRecord]:
    """Every spec in joblib's loky processes, records as they finish (one run per batch, so a
    finished run is reported and written at once)."""
    from joblib import Parallel, delayed

    par = Parallel(n_jobs=jobs, backend="loky", return_as="generator_unordered", batch_size=1)
    yield from par(delayed(worker.execute)(s, str(out), save) for s in specs)


def _iter_dask(
    specs: Sequence[RunSpec], store: RunStore, save: bool, client
) -> Iterator[RunRecord]:
    from distributed import as_completed

    token = os.urandom(4).hex()
    futures = []
    try:
        futures = [
            client.submit(worker.execute, s, str(store.root), save, key=f"trajopt-{s.id}-{token}")
            for s in specs
        ]
        for _future, record in as_completed(futures, with_results=True):
            if store.read(record.spec) is None:  # a worker without our filesystem
                store.write(record)
            yield record
    finally:
        if futures:
            with contextlib.suppress(Exception):
                client.cancel(futures)


def run_specs(
    specs: Sequence[RunSpec],
    out_dir: str | Path | RunStore,
    *,
    jobs: int = 1,
    scheduler: Any = None,
    progress: bool | None = None,
    label: str = "runs",
    desc: str | None = None,
    hint: str = "run it again to resume",
    retry_failed: bool = False,
    save_trajectories: bool = False,
    after: Callable[[list[RunRecord]], Any] | None = None,
) -> Batch:
    """Run (or resume) every spec; return what was done (module docstring).

    Parameters
    ----------
    specs : the runs; their ids must be unique
    out_dir : the store's directory (or a :class:`RunStore`)
    jobs : 1 in-process; more (or -1, all cores) joblib's loky processes
    scheduler : a Dask scheduler address or a ``distributed.Client`` (instead of ``jobs``)
    progress : tqdm bar over runs; ``None`` shows it only on a terminal
    label : what the messages call the batch (``"sweep 'small'"``)
    desc : the progress bar's text (default ``label``)
    hint : how to resume, ending the messages of a stopped batch
    retry_failed : recompute runs whose stored record is a failure
    save_trajectories : also write ``trajectories/<id>.npz``; a completed run without its
        trajectory file is recomputed
    after : called with the records once every run is done, inside the guard (so that a failure
        there is reported like one of the runs, with the count of finished runs)

    Raises
    ------
    RunInterrupted : on SIGINT/SIGTERM (finished runs are kept).
    RunError : when the machinery fails (a worker killed, a lost connection, a full disk, a
        fault of this code) or another process holds the store.

    Examples
    --------
    >>> import tempfile
    >>> specs = [RunSpec(scenario="random-rigid-4", seed=s, controller="gradient", steps=2)
    ...          for s in (0, 1)]
    >>> out = tempfile.mkdtemp()
    >>> batch = run_specs(specs, out, progress=False)
    >>> len(batch.computed), [r.steps_run for r in batch.records]
    (2, [2, 2])
    >>> len(run_specs(specs, out, progress=False).skipped)
    2
    """
    check_jobs(jobs)
    counts = Counter(s.id for s in specs)
    dup = [i for i, c in counts.items() if c > 1]
    if dup:
        raise InputError(f"{label}: run id {dup[0]!r} appears {counts[dup[0]]} times")
    store = out_dir if isinstance(out_dir, RunStore) else RunStore(out_dir)
    with store.lock(), client_for(scheduler) as client:
        store.remove_stale_temp_files()
        stored = {s.id: store.read(s) for s in specs}  # each run file read once here
        replaced = [s.id for s in specs if stored[s.id] is None and store.path(s).exists()]

        def done(spec: RunSpec) -> bool:
            r = stored[spec.id]
            if r is None or (retry_failed and not r.ok):
                return False
            return not (save_trajectories and r.ok and not store.trajectory_path(spec).is_file())

        todo = [s for s in specs if not done(s)]
        todo_ids = {s.id for s in todo}
        skipped = [s.id for s in specs if s.id not in todo_ids]

        def iterate() -> Iterator[RunRecord]:
            if not todo:
                return (r for r in ())
            if client is not None:
                return _iter_dask(todo, store, save_trajectories, client)
            if jobs == 1:
                return (worker.execute(s, store.root, save_trajectories) for s in todo)
            return _iter_joblib(todo, store.root, save_trajectories, jobs)

        computed, records, result = _drive(
            iterate,
            specs,
            store,
            label=label,
            desc=desc or label,
            initial=len(skipped),
            progress=progress,
            local=client is None,
            hint=hint,
            after=after,
        )
    return Batch(records, computed, skipped, replaced, result)


def _drive(
    iterate: Callable[[], Iterator[RunRecord]],
    specs: Sequence[RunSpec],
    store: RunStore,
    *,
    label: str,
    desc: str,
    initial: int,
    progress: bool | None,
    local: bool,
    hint: str,
    after: Callable[[list[RunRecord]], Any] | None,
) -> tuple[list[str], list[RunRecord], Any]:
    """Consume the records of ``iterate()`` under a progress bar and the signal guard, then read
    every record back and call ``after``; the one place where a batch is stopped safely."""
    from tqdm.auto import tqdm

    total = len(specs)

    def finished() -> str:
        n = sum(store.read(s) is not None for s in specs)
        return f"{n} of {total} runs finished (in {store.runs})"

    computed: list[str] = []
    with SignalGuard() as guard:
        try:
            disable = None if progress is None else not progress
            with tqdm(total=total, initial=initial, desc=desc, unit="run", disable=disable) as bar:
                it = iterate()
                # closing: on any exception the backend stops before the temp files are swept
                with contextlib.closing(it), warnings.catch_warnings():  # type: ignore[type-var]
                    # loky replaces a worker whose memory grew by 300 MB since its first task
                    # (long-horizon programs) and warns; it checks between tasks, none is lost
                    warnings.filterwarnings("ignore", message="A worker stopped while some jobs")
                    for record in it:
                        computed.append(record.id)
                        bar.update(1)
            records = store.read_all(specs)
            result = after(records) if after is not None else None
        except KeyboardInterrupt:
            guard.stopping()
            if local:
                store.remove_stale_temp_files()  # the workers are dead by now
            name = signal.Signals(guard.signum).name
            n_done = sum(store.read(s) is not None for s in specs)
            raise RunInterrupted(
                f"{label} interrupted by {name}: {n_done} of {total} runs finished "
                f"(in {store.runs}); {hint}",
                n_done,
                total,
                int(guard.signum),  # type: ignore[arg-type]
            ) from None
        except RunError as exc:
            if local:
                store.remove_stale_temp_files()
            n_done = sum(store.read(s) is not None for s in specs)
            raise RunError(f"{exc}; {n_done} of {total} runs finished, {hint}") from None
        except Exception as exc:
            if local:
                store.remove_stale_temp_files()
            raise RunError(stop_message(exc, label, finished(), hint)) from exc
    return computed, records, result
