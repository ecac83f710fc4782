"""Stopping a command cleanly on SIGINT (Ctrl-C), SIGTERM or SIGHUP, and what it then says and returns.

``particleviz run`` stops at the next step or compiled chunk (:class:`StopRequest`), so every
recording is closed whole; ``particleviz sweep`` treats SIGTERM and SIGHUP as Ctrl-C
(:class:`TerminateAsInterrupt`). Either exits with 128 + the signal's number.
"""

from __future__ import annotations

import atexit
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from types import FrameType, TracebackType
from typing import TYPE_CHECKING, Any, TypeAlias

from ..record.base import Controls, Frame, SceneInfo, Sink

if TYPE_CHECKING:  # pragma: no cover
    from ..record.viser_sink import ViserSink

#: What ``signal.signal`` takes and returns: a function, ``SIG_DFL``/``SIG_IGN``, or ``None`` (a handler
#: not installed from Python).
_Handler: TypeAlias = Callable[[int, FrameType | None], Any] | int | signal.Handlers | None


class StopRequest:
    """SIGINT/SIGTERM/SIGHUP (the terminal or ssh session closed) while a run is going: stop cleanly at
    the next step boundary (the next compiled chunk's, at most ~0.2 s away, where the run takes them).

    The handler only sets a flag (and unpauses a paused live view); the run's ``check`` (see
    :meth:`~particleviz.Simulation.run`), called before every step or chunk, raises ``KeyboardInterrupt``
    there, so no sink is ever interrupted half-way through a frame and ``Simulation.run`` closes every
    recording. A second signal raises at once when it lands in a step (a slow force field, say), but never
    inside a sink nor once the run is stopping: while a sink opens, takes a frame or closes (between
    :meth:`bracket`'s two markers), and while a ``KeyboardInterrupt`` is already on its way to the close,
    a signal only says "please wait". So any number of signals leave whole files holding exactly the
    frames the command reports; only SIGKILL cuts them short.
    """

    SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))

    def __init__(self, viewer: ViserSink | None = None) -> None:
        self.signum: int | None = None
        self.viewer = viewer
        self._previous: dict[int, _Handler] = {}
        self._raised = False  # the handler raised its KeyboardInterrupt: the run is on its way out
        #: the main thread is inside a sink (open, a frame): a signal does not raise there (set by the
        #: markers of :meth:`bracket`)
        self.in_sinks = False
        #: the sinks are being closed (or are closed): a signal never raises again
        self.closing = False
        self._told = False  # "please wait" was said

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._previous[s] = signal.signal(s, self.handle)
        return self

    def __exit__(self, *exc: object) -> None:
        stopped = bool(self._previous) and self.signum is not None
        for s, handler in self._previous.items():
            # the command is on its way out after saying what the recordings hold: a signal from here on
            # (a supervisor's burst) must not end the process by the signal instead of 128 + the first's
            # number; an in-process caller of main() gets its own handlers back
            signal.signal(s, signal.SIG_IGN if stopped and EXITS_AFTER_COMMAND else handler)
        if stopped:
            _ignore_signals_at_exit()
        self._previous.clear()

    def handle(self, signum: int, _frame: FrameType | None) -> None:
        """The signal handler: the first signal requests the stop; a second raises ``KeyboardInterrupt``
        unless that would cut a sink short (see the class), in which case it says "please wait"."""
        if self.signum is None:
            self.signum = signum
            interrupt = getattr(self.viewer, "interrupt", None)
            if callable(interrupt):
                interrupt()
            return
        if self.stopping():
            self._say_wait()
            return
        self._raised = True  # second signal: do not wait for the step boundary
        raise KeyboardInterrupt

    def stopping(self) -> bool:
        """True when a signal must not raise: a sink is busy, the sinks are closing, or the stop's
        ``KeyboardInterrupt`` is already unwinding the run (raised by :meth:`check` or :meth:`handle`)."""
        return (self._raised or self.in_sinks or self.closing
                or isinstance(sys.exc_info()[1], KeyboardInterrupt))

    def _say_wait(self) -> None:
        if self._told:
            return
        self._told = True
        # os.write, not print: the handler may run inside a print to stderr (a reentrant call fails)
        try:
            os.write(2, b"particleviz: stopping: closing the recordings, please wait "
                        b"(SIGKILL would cut them short)\n")
        except OSError:
            pass

    def check(self, _sim: object) -> None:
        """``Simulation.run``'s check: raises ``KeyboardInterrupt`` once a stop was requested."""
        if self.signum is not None:
            raise KeyboardInterrupt

    def bracket(self, sinks: Sequence[Sink]) -> list[Sink]:
        """``sinks`` between two markers: from the first marker's call (bind, open, the frame's
        ``points_buffer`` and ``write``) to the last's, the main thread is inside the sinks and a signal
        does not raise; once the first marker is closed (``Simulation.run`` closes sinks in order), no
        signal raises any more."""
        return [_Marker(self, entering=True), *sinks, _Marker(self, entering=False)]


class _Marker(Sink):
    """A marker of :meth:`StopRequest.bracket`: the first one (``entering``) says the sinks are busy from
    here and, closed, that they are closing; the last one says every sink has had the call."""

    keeps_frames = False

    def __init__(self, stop: StopRequest, entering: bool) -> None:
        self._stop = stop
        self._entering = entering

    def bind(self, controls: Controls) -> None:
        self._stop.in_sinks = self._entering

    def open(self, scene: SceneInfo) -> None:
        self._stop.in_sinks = self._entering

    def points_buffer(self, n: int) -> None:
        if self._entering:  # the first call of a frame: other sinks may send batches here
            self._stop.in_sinks = True
        return None

    def write(self, frame: Frame) -> None:
        self._stop.in_sinks = self._entering

    def close(self) -> None:
        if self._entering:
            self._stop.closing = True


_IGNORE_AT_EXIT: list[bool] = []

#: True when the command is the process (``particleviz ...``, ``python -m particleviz``: ``main()`` was
#: called without arguments), so nothing runs after it but the interpreter's exit
EXITS_AFTER_COMMAND = False


def _ignore_signals_at_exit() -> None:
    """Once a run was stopped by a signal: ignore SIGINT/SIGTERM/SIGHUP while the interpreter tears itself
    down (an ``atexit`` hook, so a caller that goes on keeps its handlers). The files are closed and the
    message printed by then; the teardown of the native libraries takes a second or so, and a signal
    meanwhile would print a stray ``KeyboardInterrupt`` or end the process by the signal instead of
    exiting with 128 + the first signal's number."""
    if _IGNORE_AT_EXIT:
        return
    _IGNORE_AT_EXIT.append(True)

    def ignore() -> None:
        if threading.current_thread() is threading.main_thread():
            for s in StopRequest.SIGNALS:
                signal.signal(s, signal.SIG_IGN)

    atexit.register(ignore)


class TerminateAsInterrupt:
    """While in the block, SIGTERM and SIGHUP (the terminal or ssh session closed) raise
    ``KeyboardInterrupt`` as Ctrl-C does; ``signum`` says which signal stopped the block (``None``: none
    did, or Ctrl-C). Main thread only."""

    SIGNALS = tuple(getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n))

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, _Handler] = {}

    def __enter__(self) -> TerminateAsInterrupt:
        for s in self.SIGNALS:
            self._previous[s] = signal.signal(s, self.handle)
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous.clear()

    def handle(self, signum: int, _frame: FrameType | None) -> None:
        """The first SIGTERM/SIGHUP raises ``KeyboardInterrupt``; later ones are ignored, so they never
        interrupt the stop itself (a hangup often comes with a second one)."""
        if self.signum is None:
            self.signum = signum
            raise KeyboardInterrupt


def describe_stop(signum: int) -> str:
    """``interrupted`` (SIGINT) or ``stopped by SIGTERM`` (any other signal), for the messages."""
    return "interrupted" if signum == signal.SIGINT else f"stopped by {signal.Signals(signum).name}"


def stop_exit_status(signum: int) -> int:
    """The exit status of a command stopped by ``signum``: 128 + its number (130 for Ctrl-C)."""
    return 128 + int(signum)


def stop_viewer(viewer: ViserSink | None) -> None:
    """Stop a live view after a failure; an error while stopping it is not the one to report."""
    if viewer is not None:
        try:
            viewer.stop()
        except Exception:  # noqa: BLE001 - shutting down after a failure: report the failure, not this
            pass
