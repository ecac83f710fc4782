"""File writing that fails once, clearly: the first failed write (disk full, file-size limit, I/O error)
becomes one :class:`~particleviz.errors.RecordingError` naming the file; later writes are dropped
instead of failing again, so no writer (our own, the Foxglove SDK's, rerun's) floods the log.

* :class:`GuardedFile` — a seekable binary file object for writers that take one (the Foxglove SDK).
* :class:`FifoPump` — for writers that only take a path (rerun's ``save``): they write into a named
  pipe, and a thread copies the pipe into the real file with a :class:`GuardedFile`. rerun's file
  writer then never sees a failed write (it logged errors and could hang in ``flush`` after one), and
  the sink raises the error at its next call.
"""

from __future__ import annotations

import os
import select
import tempfile
import threading
import time
from typing import Any

from ..errors import RecordingError


class GuardedFile:
    """A binary file opened for writing (created or truncated), whose first failed write is kept.

    Args:
        path: the file.
        what: who writes it, for the error message (``"RerunSink"``).

    ``write`` never raises: after a failure it drops the data and returns its length; :meth:`check`
    raises the kept :class:`RecordingError` (``error``).
    """

    def __init__(self, path: str | os.PathLike[str], what: str) -> None:
        self.path, self.what = os.fspath(path), what
        self.error: RecordingError | None = None
        # a new file rather than a truncated one (as StreamingMcapWriter: ext4 flushes a truncated and
        # rewritten file at close)
        if os.path.isfile(self.path) and not os.path.islink(self.path):
            os.unlink(self.path)
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        self._pos = 0  # the writer's idea of the position (kept up after a failure too)

    def write(self, data: Any) -> int:
        view = memoryview(data).cast("B")
        n = len(view)
        if self.error is None and self._fd is not None:
            try:
                done = 0
                while done < n:
                    done += os.pwrite(self._fd, view[done:], self._pos + done)
            except OSError as exc:
                self.fail(exc)
        self._pos += n
        return n

    def splice_from(self, rfd: int, count: int) -> int:
        """Move up to ``count`` bytes waiting in the pipe ``rfd`` to the end of what was written
        (``os.splice``: no copy through this process; Linux). Returns how many left the pipe (0: the
        writer closed its end). After a failed write the bytes are read and dropped, so the writer
        never blocks."""
        if self.error is None and self._fd is not None:
            try:
                n = os.splice(rfd, self._fd, count, offset_dst=self._pos)
                self._pos += n
                return n
            except OSError as exc:
                self.fail(exc)
        data = os.read(rfd, count)
        self._pos += len(data)
        return len(data)

    def fail(self, exc: OSError) -> None:
        """Keep ``exc`` as the file's error (the first one wins)."""
        if self.error is None:
            self.error = exc if isinstance(exc, RecordingError) else RecordingError(self.path, exc, self.what)

    def check(self) -> None:
        """Raise the first write error, if there was one."""
        if self.error is not None:
            raise self.error

    # the file-object protocol the Foxglove SDK uses
    def seek(self, offset: int, whence: int = 0) -> int:
        if whence == 0:
            self._pos = offset
        elif whence == 1:
            self._pos += offset
        else:
            self._pos = (os.fstat(self._fd).st_size if self._fd is not None else self._pos) + offset
        return self._pos

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def readable(self) -> bool:
        return False

    @property
    def closed(self) -> bool:
        return self._fd is None

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class FifoPump:
    """A named pipe whose bytes a thread copies into ``path`` through a :class:`GuardedFile`.

    Give :attr:`fifo` to a writer that wants a path; call :meth:`start` right after the writer opened
    it (opening a pipe's ends blocks until both are open, so the thread opens its end first),
    :meth:`drain` to wait until everything written so far reached the file, :meth:`close` once the
    writer closed its end. :func:`available` says whether named pipes exist here (not on Windows).
    """

    def __init__(self, path: str | os.PathLike[str], what: str) -> None:
        self.file = GuardedFile(path, what)
        self._dir = tempfile.mkdtemp(prefix="particleviz-")
        self.fifo = os.path.join(self._dir, "stream.rrd")
        os.mkfifo(self.fifo, 0o600)
        self._busy = False
        self._rfd: int | None = None
        self._opened = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"particleviz-{what}-file", daemon=True)
        self._thread.start()

    @staticmethod
    def available() -> bool:
        return hasattr(os, "mkfifo")

    def _run(self) -> None:
        try:
            self._rfd = os.open(self.fifo, os.O_RDONLY)  # blocks until the writer opens its end
        except OSError as exc:
            self.file.fail(exc)
            self._opened.set()
            return
        self._opened.set()
        _widen_pipe(self._rfd)
        splice = hasattr(os, "splice")  # Linux: the kernel moves the bytes, none pass through Python
        poller = select.poll()
        poller.register(self._rfd, select.POLLIN)  # (a closed writer's end reports POLLHUP)
        while True:
            try:
                poller.poll()  # until there are bytes, or the writer closed its end
                self._busy = True
                if splice:
                    moved = self.file.splice_from(self._rfd, 1 << 20)
                else:
                    data = os.read(self._rfd, 1 << 20)
                    moved = len(data)
                    self.file.write(data)  # after a failure: drops the data, so the writer never blocks
            except OSError as exc:
                self.file.fail(exc)
                break
            finally:
                self._busy = False
            if not moved:
                break

    def abandon(self) -> None:
        """The writer failed to open the pipe: release the thread waiting for it."""
        if not self._opened.is_set():
            try:
                os.close(os.open(self.fifo, os.O_WRONLY | os.O_NONBLOCK))
            except OSError:
                pass
        self.close()

    def pending(self) -> int:
        """Bytes written into the pipe that the thread has not read yet."""
        import fcntl
        import termios

        if self._rfd is None:
            return 0
        buf = fcntl.ioctl(self._rfd, termios.FIONREAD, b"\0\0\0\0")
        return int.from_bytes(buf, "little")

    def drain(self, timeout: float = 60.0) -> None:
        """Wait until every byte written into the pipe so far is in the file (or failed)."""
        end = time.monotonic() + timeout
        while (self._busy or self.pending()) and self._thread.is_alive() and time.monotonic() < end:
            time.sleep(0.0005)

    def check(self) -> None:
        self.file.check()

    def close(self, timeout: float = 60.0) -> None:
        """Wait for the writer's end to close (end of stream), close the file, remove the pipe."""
        self._thread.join(timeout)
        if self._rfd is not None and not self._thread.is_alive():
            os.close(self._rfd)
            self._rfd = None
        self.file.close()
        try:
            os.unlink(self.fifo)
            os.rmdir(self._dir)
        except OSError:
            pass


#: the pipe's capacity the pump asks for (Linux, bytes): the kernel default of 64 KiB made the writer and
#: the pump trade ~20 wake-ups for each 1.2 MB frame of 10^5 points; 1 MiB is Linux's default limit for
#: unprivileged processes (``/proc/sys/fs/pipe-max-size``). 0 leaves the default.
PIPE_BYTES = 1 << 20


def _widen_pipe(fd: int) -> None:
    """Ask for a pipe of :data:`PIPE_BYTES` (``F_SETPIPE_SZ``, Linux only; refused sizes are left)."""
    import fcntl

    setsize = getattr(fcntl, "F_SETPIPE_SZ", None)
    if not PIPE_BYTES or setsize is None:
        return
    try:
        fcntl.fcntl(fd, setsize, PIPE_BYTES)
    except OSError:  # above the system's limit: keep what the pipe has
        pass
