"""Seconds this process has spent compiling kernels (numba's compiler, not its cache loads).

numba fires a ``numba:compile`` event around each real compilation (a cache hit fires none); a listener
registered here adds up the outermost ones (a kernel's compile compiles the kernels it calls inside it).
:meth:`particleviz.Simulation.run` reports the difference over a run as ``RunSummary.compile_time``, so a
first run's one-off compile is not counted as simulation.
"""

from __future__ import annotations

from . import _numba_env  # noqa: F401  (checks NUMBA_NUM_THREADS before numba is imported)

# isort: split

import threading
import time

from numba.core import event

_lock = threading.Lock()
_total = [0.0]
#: perf_counter() when the last outermost compile ended (this module's import before any), and the depth
_last = [time.perf_counter()]
_depth = [0]


class _CompileListener(event.Listener):
    """Adds the wall time of every outermost ``numba:compile`` event to :data:`_total`."""

    def __init__(self) -> None:
        self._start = 0.0

    def on_start(self, event: event.Event) -> None:  # numba compiles under its global lock: no race
        if _depth[0] == 0:
            self._start = time.perf_counter()
        _depth[0] += 1

    def on_end(self, event: event.Event) -> None:
        _depth[0] -= 1
        if _depth[0] == 0:
            with _lock:
                _last[0] = time.perf_counter()
                _total[0] += _last[0] - self._start


event.register("numba:compile", _CompileListener())


def compile_seconds() -> float:
    """Wall-clock seconds spent compiling kernels since this module was imported (monotonic)."""
    with _lock:
        return _total[0]


def idle_seconds() -> float:
    """Seconds since the last compile ended (since this module's import if none has), 0 while one runs."""
    with _lock:
        return 0.0 if _depth[0] else time.perf_counter() - _last[0]
