"""Stopping a command cleanly on SIGINT (Ctrl-C), SIGTERM or SIGHUP, and what it then says and returns.

``particleviz run`` stops at the next step boundary (:class:`StopRequest`), so every recording is
closed whole; ``particleviz sweep`` treats SIGTERM as Ctrl-C (:class:`TerminateAsInterrupt`). Either
exits with 128 + the signal's number.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from types import FrameType, TracebackType
from typing import TYPE_CHECKING, Any, TypeAlias

if TYPE_CHECKING:  # pragma: no cover
    from ..record.viser_sink import ViserSink

#: What ``signal.signal`` takes and returns: a function, ``SIG_DFL``/``SIG_IGN``, or ``None`` (a handler
#: not installed from Python).
_Handler: TypeAlias = Callable[[int, FrameType | None], Any] | int | signal.Handlers | None


class StopRequest:
    """SIGINT/SIGTERM/SIGHUP (the terminal or ssh session closed) while a run is going: stop cleanly at
    the next step boundary.

    The handler only sets a flag (and unpauses a paused live view); a controller that runs before every
    step raises ``KeyboardInterrupt`` there, so no sink is ever interrupted half-way through a frame and
    ``Simulation.run`` closes every recording. A second signal raises at once.
    """

    SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))

    def __init__(self, viewer: ViserSink | None = None) -> None:
        self.signum: int | None = None
        self.viewer = viewer
        self._previous: dict[int, _Handler] = {}

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._previous[s] = signal.signal(s, self.handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous.clear()

    def handle(self, signum: int, _frame: FrameType | None) -> None:
        """The signal handler: the first signal requests the stop, a second raises ``KeyboardInterrupt``."""
        if self.signum is not None:  # second signal: do not wait for the step boundary
            raise KeyboardInterrupt
        self.signum = signum
        interrupt = getattr(self.viewer, "interrupt", None)
        if callable(interrupt):
            interrupt()

    def check(self, _sim: object) -> None:
        """A simulation controller: raises ``KeyboardInterrupt`` once a stop was requested."""
        if self.signum is not None:
            raise KeyboardInterrupt


class TerminateAsInterrupt:
    """While in the block, SIGTERM raises ``KeyboardInterrupt`` as Ctrl-C does; ``signum`` says which
    signal stopped the block (``None``: none did, or Ctrl-C). Main thread only."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: _Handler = None

    def __enter__(self) -> TerminateAsInterrupt:
        self._previous = signal.signal(signal.SIGTERM, self.handle)
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        signal.signal(signal.SIGTERM, self._previous)

    def handle(self, signum: int, _frame: FrameType | None) -> None:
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
