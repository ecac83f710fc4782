"""A first run that does not wait for numba: kernels run as Python while another process compiles them.

numba compiles a kernel at its first call with new argument types and keeps the result in its on-disk
cache. A scene's first run on a machine waits 10-40 s for that (the rope's contact tree alone ~12 s),
where its Python code would have taken a few seconds. :func:`arm` changes what such a call does: the
first call that would compile starts ``spawn()`` (a process that compiles the same kernels into the
cache, by running the same scene), and every kernel not in the cache runs its own Python source instead
(numba's ``py_func``, with the kernels it calls in Python too: one implementation, run by the
interpreter). When that process has ended, each kernel's next call loads its compiled code from the
cache; one it did not compile is compiled here, as numba does unarmed. A kernel already in the cache
runs compiled throughout.

The interpreted code is the same algorithm with Python's float arithmetic, so it agrees with the
compiled one to rounding (not bit for bit: LLVM contracts and reassociates some sums). One interpreted
call that takes longer than :data:`SLOW_CALL` (a large scene) ends the interpreting: from then on the
run waits for the compiling process, which is then no slower than compiling here.
"""

from __future__ import annotations

import threading
import time
import types
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba.core.dispatcher import Dispatcher

#: seconds an interpreted call may take before the run stops interpreting and waits for the compiler
SLOW_CALL = 0.5
#: seconds between two looks into the cache for a kernel running interpreted
PROBE_EVERY = 0.5

#: numba's dispatcher class, untyped: what is patched and read here is outside numba's type stubs
_DISPATCHER: Any = Dispatcher
# numba's dispatcher calls this method for a call whose argument types have no compiled code yet
_original_compile_for_args = _DISPATCHER._compile_for_args  # private: the hook's fallback (numba's own)


@dataclass
class Background:
    """One armed run's compiling process and what ran interpreted meanwhile.

    ``spawn()`` starts the compiling process (a ``subprocess.Popen``); ``calls`` and ``seconds``: the
    interpreted kernel calls and their wall time; ``started``: ``time.perf_counter()`` when the process
    started (None before); ``returncode``: its exit status once it ended; ``waited``:
    seconds the run waited for it (after a slow interpreted call).
    """

    spawn: Callable[[], Any]
    process: Any = None
    started: float | None = None
    returncode: int | None = None
    calls: int = 0
    seconds: float = 0.0
    waited: float = 0.0
    slow: bool = False
    _done: threading.Event = field(default_factory=threading.Event)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _pending: dict[int, tuple[Callable, float]] = field(default_factory=dict)

    @property
    def compiling(self) -> bool:
        """Whether the compiling process was started and is still running."""
        return self.process is not None and not self._done.is_set()

    def entry(self, dispatcher: Dispatcher, args: tuple) -> Callable:
        """What numba's dispatcher calls with ``args`` when ``dispatcher`` has no compiled code for them."""
        pending = self._pending.get(id(dispatcher))
        if (pending is not None and time.perf_counter() < pending[1] and not self._done.is_set()
                and not self.slow):
            return pending[0]
        with self._lock:
            signature = tuple(dispatcher.typeof_pyval(a) for a in args)
            if self._done.is_set() or in_cache(dispatcher, signature):
                # compiled by now (or the compiler has ended): numba loads it from the cache, or compiles
                self._pending.pop(id(dispatcher), None)
                return _original_compile_for_args(dispatcher, *args)
            if self.process is None:
                self._start()
            if self.slow:
                self._wait()
                return _original_compile_for_args(dispatcher, *args)
            timed = pending[0] if pending is not None else self._timed(python_version(dispatcher))
            # look in the cache again after a while: the compiler writes each kernel as it finishes it
            self._pending[id(dispatcher)] = (timed, time.perf_counter() + PROBE_EVERY)
        return timed

    def _start(self) -> None:
        self.process = self.spawn()
        self.started = time.perf_counter()
        threading.Thread(target=self._watch, name="particleviz-compile-watch", daemon=True).start()

    def _watch(self) -> None:
        self.returncode = self.process.wait()
        self._done.set()

    def _wait(self) -> None:
        t0 = time.perf_counter()
        self._done.wait()
        self.waited += time.perf_counter() - t0

    def _timed(self, fn: Callable) -> Callable:
        def call(*args):
            t0 = time.perf_counter()
            try:
                with np.errstate(all="ignore"):  # numba's error_model="numpy": x/0 is inf, not a warning
                    return fn(*args)
            finally:
                spent = time.perf_counter() - t0
                self.calls += 1
                self.seconds += spent
                if spent > SLOW_CALL:
                    self.slow = True
        return call


_armed: list[Background] = []


def arm(spawn: Callable[[], Any]) -> Background:
    """From now on, a kernel call that would compile runs interpreted while ``spawn()``'s process
    compiles (started at the first such call); returns the run's :class:`Background` record."""
    disarm()
    background = Background(spawn)
    _armed.append(background)
    _install(_compile_for_args)
    return background


def disarm() -> None:
    """Back to numba's own behaviour: a call without compiled code compiles (the process keeps running)."""
    _armed.clear()
    _install(_original_compile_for_args)


def _install(hook: Callable) -> None:
    _DISPATCHER._compile_for_args = hook  # private: what a call without compiled code runs (see arm)


def _compile_for_args(self: Dispatcher, *args, **kws):
    if not _armed or kws or not _ours(self):
        return _original_compile_for_args(self, *args, **kws)
    return _armed[0].entry(self, args)


def _ours(dispatcher: Dispatcher) -> bool:
    return getattr(dispatcher.py_func, "__module__", "").startswith("particleviz.")


def in_cache(dispatcher: Any, signature: tuple) -> bool:
    """Whether numba's on-disk cache holds ``dispatcher`` compiled for ``signature`` (argument types)
    with this machine's code generator: the lookup numba's own ``compile`` makes before compiling. Where
    that cannot be asked (another numba's internals), True: the call then does what numba does."""
    try:
        if signature in dispatcher.overloads:
            return True
        cache = dispatcher._cache  # private: numba has no public "is this in the cache" (see above)
        key = cache._index_key(signature, dispatcher.targetctx.codegen())  # private: numba's index key
        return key in cache._cache_file._load_index()  # private: the index numba's compile reads first
    except Exception:  # noqa: BLE001 - numba's private cache API moved: fall back to numba's behaviour
        return True


# ---------------------------------------------------------------------------------- the Python versions
_functions: dict[int, types.FunctionType] = {}
_namespaces: dict[int, dict] = {}


def python_version(dispatcher: Any) -> types.FunctionType:
    """``dispatcher``'s Python function, calling the Python versions of the kernels it calls."""
    return _python_function(dispatcher.py_func)


def _python_function(fn: types.FunctionType) -> types.FunctionType:
    copy = _functions.get(id(fn))
    if copy is not None:
        return copy
    # the module's names, with its kernels (and its Python helpers, which may call kernels) as Python;
    # registered before they are filled, so kernels that call each other resolve
    namespace = _namespaces.get(id(fn.__globals__))
    fill = namespace is None
    if namespace is None:
        namespace = _namespaces[id(fn.__globals__)] = {}
    cells = None if fn.__closure__ is None else tuple(types.CellType() for _ in fn.__closure__)
    copy = types.FunctionType(fn.__code__, namespace, fn.__name__, fn.__defaults__, cells)
    copy.__qualname__, copy.__doc__ = fn.__qualname__, fn.__doc__
    _functions[id(fn)] = copy
    if fill:
        namespace.update({k: _python_value(v) for k, v in fn.__globals__.items()})
    for mine, theirs in zip(cells or (), fn.__closure__ or (), strict=True):
        try:
            mine.cell_contents = _python_value(theirs.cell_contents)
        except ValueError:  # an empty cell stays empty
            pass
    return copy


def _python_value(value: Any) -> Any:
    if isinstance(value, Dispatcher):
        return python_version(value)
    if isinstance(value, types.FunctionType) and value.__module__.startswith("particleviz.kernels"):
        return _python_function(value)
    return value
