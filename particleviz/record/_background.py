"""A file sink's worker thread: the simulation thread fills a slot and queues a job; the worker writes.

Recording a 10^5-particle frame means writing 1.2 MB. Done in the simulation thread, that costs about as
much as a step (``os.write`` to the page cache: ~0.3 ms here); on a worker it overlaps with the next
step on the machine's other core (the kernels and ``os.writev`` release the GIL).

Slots are reusable buffers (one frame each) owned by the sink. :meth:`BackgroundWriter.acquire` blocks
while every slot is in flight, so memory stays bounded and a slow disk slows the simulation down instead
of filling RAM. Jobs run in order. An exception on the worker is re-raised in the simulation thread at
its next call (and every call after); later jobs are skipped (their slots still come back).
:meth:`BackgroundWriter.close` runs every queued job to the end even when the calling thread is
interrupted (Ctrl-C). A process killed with SIGKILL loses the queued jobs (at most one per slot) besides
what the sink had not flushed.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Sequence
from typing import Any


class BackgroundWriter:
    """One worker thread running a sink's jobs in order.

    Args:
        name: thread name (shows in debuggers and ``threading.enumerate()``).
        slots: the reusable per-frame buffers handed out by :meth:`acquire`.
    """

    def __init__(self, name: str, slots: Sequence[Any]) -> None:
        if not slots:
            raise ValueError("BackgroundWriter needs at least one slot")
        # SimpleQueue (C): a put/get pair costs a few microseconds, queue.Queue's condition variables ~10x
        self._free: queue.SimpleQueue[Any] = queue.SimpleQueue()
        for slot in slots:
            self._free.put(slot)
        #: (job, slot, run even after an error) or None to stop
        self._jobs: queue.SimpleQueue[tuple[Callable[[], None], Any, bool] | None] = queue.SimpleQueue()
        self._error: BaseException | None = None
        self._closing = False  # close() was called: no more jobs
        self._stopped = False  # the worker has run its last job (set before _done is released)
        self._done = threading.Lock()
        self._done.acquire()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def acquire(self) -> Any:
        """A free slot (blocks while all are in flight); raises the worker's error if it had one."""
        self._check()
        slot = self._free.get()
        if self._error is not None:
            self._free.put(slot)
            self._check()
        return slot

    def submit(self, job: Callable[[], None], slot: Any = None) -> None:
        """Queue ``job``; ``slot`` (from :meth:`acquire`) returns to the pool once the job has run."""
        self._check()
        if self._closing:
            raise RuntimeError("BackgroundWriter: submit() after close()")
        self._jobs.put((job, slot, False))

    def wait(self) -> None:
        """Block until every job queued so far has run; raises the worker's error if it had one."""
        self._check()
        done = threading.Event()
        self._jobs.put((done.set, None, True))
        done.wait()
        self._check()

    def close(self, last: Callable[[], None] | None = None) -> None:
        """Run the queued jobs, then ``last`` (also after an error: a file's closing job), stop the
        worker, and raise its error if it had one. A second call only waits for the worker and raises
        that error.

        An interrupt of the calling thread (Ctrl-C's ``KeyboardInterrupt``, or whatever a signal handler
        raises) does not cut this short: the worker still runs every job to the end, then the interrupt
        is raised. The jobs are bounded (at most one per slot), so this waits a bounded time. (Not
        ``Thread.join``: on Python 3.11 an interrupted join marks a running thread as stopped.)
        """
        if not self._closing:
            self._closing = True
            if last is not None:
                self._jobs.put((last, None, True))
            self._jobs.put(None)
        interrupt: BaseException | None = None
        while not self._stopped:
            try:
                # released by the worker once it stopped; an interrupted acquire leaves the lock as it was,
                # and an interrupt just after it succeeded finds _stopped set
                self._done.acquire()
            except BaseException as exc:  # noqa: BLE001 - raised below, once the worker is done
                interrupt = interrupt or exc
        if interrupt is not None:
            raise interrupt
        self._check()

    # -- worker -----------------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            while True:
                item = self._jobs.get()
                if item is None:
                    return
                job, slot, always = item
                try:
                    if always or self._error is None:
                        job()
                except BaseException as exc:  # re-raised in the simulation thread
                    if self._error is None:
                        self._error = exc
                finally:
                    if slot is not None:
                        self._free.put(slot)
        finally:
            self._stopped = True
            self._done.release()

    @property
    def error(self) -> BaseException | None:
        """The worker's exception, if a job raised one."""
        return self._error

    def _check(self) -> None:
        if self._error is not None:
            raise self._error
