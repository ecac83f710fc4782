"""A file sink's worker thread: the simulation thread fills a slot and queues a job; the worker writes.

Recording a 10^5-particle frame means writing 1.2 MB. Done in the simulation thread, that costs about as
much as a step (``os.write`` to the page cache: ~0.3 ms here); on a worker it overlaps with the next
step on the machine's other core (the kernels and ``os.writev`` release the GIL).

Slots are reusable buffers (one frame each) owned by the sink. :meth:`BackgroundWriter.acquire` blocks
while every slot is in flight, so memory stays bounded and a slow disk slows the simulation down instead
of filling RAM. Jobs run in order. An exception on the worker is re-raised in the simulation thread at
its next call (and every call after); later jobs are skipped (their slots still come back). A process
killed with SIGKILL loses the queued jobs (at most one per slot) besides what the sink had not flushed.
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
        if not self._thread.is_alive():
            raise RuntimeError("BackgroundWriter: submit() after close()")
        self._jobs.put((job, slot, False))

    def wait(self) -> None:
        """Block until every job queued so far has run; raises the worker's error if it had one."""
        self._check()
        done = threading.Event()
        self._jobs.put((done.set, None, True))
        done.wait()
        self._check()

    def close(self) -> None:
        """Run the queued jobs, stop the worker, and raise its error if it had one."""
        if self._thread.is_alive():
            self._jobs.put(None)
            self._thread.join()
        self._check()

    # -- worker -----------------------------------------------------------------------------------

    def _run(self) -> None:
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

    @property
    def error(self) -> BaseException | None:
        """The worker's exception, if a job raised one."""
        return self._error

    def _check(self) -> None:
        if self._error is not None:
            raise self._error
