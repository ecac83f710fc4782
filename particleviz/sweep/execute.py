"""Where a sweep's runs execute: local worker processes or an existing Dask cluster.

Both executors are generators of ``(task, result)`` pairs in completion order (the table puts them back
in grid order); close them (``contextlib.closing``) to stop early, which cancels what has not run.

- :func:`run_local`: a :class:`concurrent.futures.ProcessPoolExecutor` of ``jobs`` *spawned* processes
  (a fresh interpreter, no state inherited from the caller), each taking runs one after another. A worker
  that dies (a segfault, the OOM killer) breaks the pool: the unfinished runs are retried in a new pool,
  and runs caught in two breakages are retried alone, so only the run that kills its process becomes an
  ``error`` row. The workers leave SIGINT and SIGHUP to the sweep's process (which stops them), and exit
  as soon as that process is gone (SIGKILL, a crash) rather than run the runs queued for them.
- :func:`run_dask`: tasks submitted to ``dask.distributed.Client(address)`` (or a scheduler file). Workers
  must import particleviz (same version); a user's scene file travels with the task. Recordings are
  written on the worker to a temporary file and sent back, so workers need not share the output folder.
  A task the cluster fails (scheduler or worker lost, future cancelled) is :data:`UNFINISHED`, not an
  ``error``: it is not the run's result.

A run's own exception, ``SystemExit`` and ``KeyboardInterrupt`` included, is its ``error`` row; it never
ends the sweep.
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing
import os
import signal
import threading
import uuid
from collections.abc import Callable, Generator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from .scheduler import connect
from .worker import run_one

Pair = tuple[dict[str, Any], dict[str, Any]]


#: the outcome of a run the infrastructure failed (a lost scheduler or worker, a cancelled future): not
#: the run's result, so it gets no row; the sweep ends non-zero and ``--resume`` runs it again
UNFINISHED = "unfinished"
#: the exit status of a worker process whose sweep process died (it stops without finishing its run)
EXIT_ORPHANED = 3
#: how the error rows written for such runs before began (``--resume`` runs them again)
INFRASTRUCTURE_PREFIX = "Dask task failed: "


def failed(message: str) -> dict[str, Any]:
    """A worker result for a run that could not be executed at all."""
    return {"outcome": "error", "message": message, "metrics": {}}


def unfinished(message: str) -> dict[str, Any]:
    """A result for a run the infrastructure failed: no row; the run stays to do."""
    return {"outcome": UNFINISHED, "message": message, "metrics": {}}


def is_infrastructure_error(row: dict[str, Any]) -> bool:
    """True for an ``error`` row that records an infrastructure failure, not the run's own (written by
    earlier versions): ``--resume`` runs it again."""
    return row.get("outcome") == "error" and str(row.get("message") or "").startswith(INFRASTRUCTURE_PREFIX)


def _describe(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}"[:300] if text else type(exc).__name__


def _run_error(exc: BaseException) -> bool:
    """True when a Dask task's exception is the run's own doing, not the cluster's.

    ``run_one`` never raises, so nearly every exception is the cluster's (a lost scheduler or worker, a
    cancelled future, particleviz missing on a worker). The exception: ``KilledWorker``, a task that
    every worker it was given to died running (Dask already retried it elsewhere), like a run that
    kills its local worker process twice.
    """
    return type(exc).__name__ == "KilledWorker"


def _init_worker() -> None:
    """Worker initialiser: Ctrl-C and a hangup (the terminal closed: the whole process group gets both)
    go to the sweep's process, which stops the workers itself; and a worker whose sweep process is gone
    (SIGKILL, a crash) exits at once instead of running the runs still queued for it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "SIGHUP"):
        signal.signal(signal.SIGHUP, signal.SIG_IGN)
    parent = multiprocessing.parent_process()
    if parent is not None:
        threading.Thread(target=_exit_with, args=(parent,), name="particleviz-parent-watch",
                         daemon=True).start()


def _exit_with(parent: Any) -> None:
    """Wait for the sweep's process to end, then end this worker (a thread of the worker).

    ``parent.join()`` waits on the read end of a pipe whose write end only the parent holds: it returns
    when the parent is gone however it ended, without polling."""
    parent.join()
    os._exit(EXIT_ORPHANED)  # private: os._exit (documented) ends a process from a thread, no cleanup


@contextlib.contextmanager
def _hangups_held() -> Generator[None, None, None]:
    """Block SIGHUP in this thread while the sweep's helper processes start, so they start with it
    blocked: a terminal's hangup reaches the whole process group, and multiprocessing's resource tracker
    ignores SIGINT and SIGTERM but dies of SIGHUP (then warns of leaks and prints tracebacks) before the
    sweep has stopped its workers. A hangup meanwhile waits, and is delivered here once unblocked."""
    if not hasattr(signal, "SIGHUP") or threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGHUP})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _kill(pool: ProcessPoolExecutor) -> None:
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        with contextlib.suppress(Exception):
            proc.terminate()


class LocalPool:
    """``jobs`` spawned worker processes, kept for several batches of runs; :meth:`close` at the end."""

    def __init__(self, jobs: int) -> None:
        self.jobs = max(1, int(jobs))
        self._context = multiprocessing.get_context("spawn")
        self._pool: ProcessPoolExecutor | None = None

    def _new(self, workers: int) -> ProcessPoolExecutor:
        with _hangups_held():
            from multiprocessing import resource_tracker

            resource_tracker.ensure_running()  # its process starts deaf to hangups (see _hangups_held)
            return ProcessPoolExecutor(max_workers=workers, mp_context=self._context,
                                       initializer=_init_worker)

    def run(self, tasks: Sequence[dict[str, Any]]) -> Generator[Pair, None, None]:
        """Run ``tasks``; yields ``(task, result)`` as runs finish (see the module docstring on crashes)."""
        queue = list(tasks)
        breakages = {t["index"]: 0 for t in queue}
        while queue:
            suspects = [t for t in queue if breakages[t["index"]] >= 2]
            batch = suspects[:1] if suspects else queue
            if suspects:
                pool = self._new(1)
            else:
                if self._pool is None:
                    self._pool = self._new(min(self.jobs, len(batch)))
                pool = self._pool
            with _hangups_held():  # the workers start during the submits
                futures = {pool.submit(run_one, t): t for t in batch}
            finished: set[int] = set()
            broken = False
            clean = False
            try:
                for fut in as_completed(futures):
                    task = futures[fut]
                    # the stored exception, not fut.result(): whatever the run raised (SystemExit and
                    # KeyboardInterrupt included) is its row, never this process's exception
                    exc = fut.exception()
                    if isinstance(exc, BrokenProcessPool):
                        broken = True
                        break
                    if exc is not None:  # e.g. a task that cannot be pickled
                        result = failed(f"{type(exc).__name__}: {exc}")
                    else:
                        result = fut.result()
                    finished.add(task["index"])
                    yield task, result
                clean = True
            finally:
                if not clean or broken or suspects:
                    if not clean or broken:
                        _kill(pool)
                    pool.shutdown(wait=True, cancel_futures=True)
                    if pool is self._pool:
                        self._pool = None
            if broken:
                for t in batch:
                    if t["index"] not in finished:
                        breakages[t["index"]] += 1
                if suspects and suspects[0]["index"] not in finished:  # it broke a pool of its own
                    finished.add(suspects[0]["index"])
                    yield suspects[0], failed("the worker process running it died (killed, out of memory "
                                              "or crashed)")
            queue = [t for t in queue if t["index"] not in finished]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def run_local(tasks: Sequence[dict[str, Any]], jobs: int) -> Generator[Pair, None, None]:
    """Run ``tasks`` in ``jobs`` spawned worker processes; yields ``(task, result)`` as runs finish."""
    pool = LocalPool(jobs)
    try:
        yield from pool.run(tasks)
    finally:
        pool.close()


class Executor:
    """Where a sweep's batches run: a :class:`LocalPool`, or a Dask client (``scheduler`` not None).

    Kept open for the sweep and the recorded re-run of its best run, so neither pays for new worker
    processes or a new connection. Use as a context manager.
    """

    def __init__(self, jobs: int, scheduler: Any = None, note: Callable[[str], None] = lambda _: None):
        self.note = note
        self.local = LocalPool(jobs) if scheduler is None else None
        self.client: Any = None  # a dask.distributed.Client
        self._owned = False
        if scheduler is not None:
            self.client, self._owned = connect(scheduler)

    def run(self, tasks: Sequence[dict[str, Any]]) -> Generator[Pair, None, None]:
        """``(task, result)`` pairs as the runs finish."""
        if not tasks:
            return
        pairs = self.local.run(tasks) if self.local is not None else run_dask(tasks, self.client, self.note)
        with contextlib.closing(pairs):
            yield from pairs

    def close(self) -> None:
        if self.local is not None:
            self.local.close()
        if self.client is not None and self._owned:
            with contextlib.suppress(Exception):
                self.client.close()

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_dask(tasks: Sequence[dict[str, Any]], client: Any,
             note: Callable[[str], None] = lambda _: None) -> Generator[Pair, None, None]:
    """Run ``tasks`` as Dask tasks on ``client``'s cluster; yields ``(task, result)`` as they finish."""
    from dask.distributed import as_completed as dask_completed

    try:
        workers = client.scheduler_info().get("workers", {})
        if not workers:
            note("the Dask cluster has no worker yet: the runs wait for one")
    except Exception:  # noqa: BLE001 - only for the note
        pass
    prefix = f"particleviz-sweep-{uuid.uuid4().hex[:12]}"
    futures: dict[Any, dict[str, Any]] = {}
    submitted = 0
    try:
        for t in tasks:
            shipped = dict(t, ship=bool(t.get("record")))
            futures[client.submit(run_one, shipped, key=f"{prefix}-{t['index']}", pure=False)] = t
            submitted += 1
        for fut in dask_completed(list(futures)):
            task = futures.pop(fut)
            try:
                result = fut.result()
            except (Exception, asyncio.CancelledError) as exc:  # not run: scheduler/worker lost, cancelled
                if _run_error(exc):
                    result = failed(f"the Dask workers running it died: {_describe(exc)}")
                else:
                    result = unfinished(f"the Dask cluster failed: {_describe(exc)}")
            with contextlib.suppress(Exception):
                fut.release()
            yield task, result
    except (Exception, asyncio.CancelledError) as exc:  # the client failed (scheduler gone): all to do
        why = unfinished(f"the Dask cluster failed: {_describe(exc)}")
        for task in [*futures.values(), *tasks[submitted:]]:
            yield task, dict(why)
        futures.clear()
    finally:
        if futures:
            with contextlib.suppress(Exception):
                client.cancel(list(futures))
