"""Loading a kernel from numba's on-disk cache without numba's full target refresh.

Before every cache load numba calls ``target_context.refresh()``: it starts numba's runtime (NRT) and
imports and installs every lowering registry numba has (``numba.np.arraymath``, ``linalg``, the typed
containers, ...). The registries are what *compiling* needs, and numba's compiler refreshes the context
itself before it compiles (``numba.core.compiler``), so a process that only loads cached kernels pays
for them for nothing: 0.5 s of a warm ``particleviz run rope`` (measured 2.5 -> 2.0 s wall, three
interleaved rounds), most of its time before the first step.

:func:`install` makes a cache load start the runtime only (the loaded code calls into it) and then load
as numba does. A load that fails that way is retried through numba's own path, refresh included, so the
worst case is numba's behaviour.
"""

from __future__ import annotations

from typing import Any

from numba.core import caching
from numba.core.runtime import rtsys

_CACHE: Any = caching.Cache  # numba's cache class, untyped: the method patched here is private
_numba_load_overload = _CACHE.load_overload


def _load_overload(self: Any, sig: Any, target_context: Any) -> Any:
    """``Cache.load_overload`` with the runtime started instead of the full refresh (see the module)."""
    try:
        rtsys.initialize(target_context)
        with self._guard_against_spurious_io_errors():
            return self._load_overload(sig, target_context)
    except Exception:  # noqa: BLE001 - numba's internals moved or a registry was needed: numba's own path
        pass
    return _numba_load_overload(self, sig, target_context)


def install() -> None:
    """Make numba's cache loads skip the registry refresh (idempotent)."""
    _CACHE.load_overload = _load_overload
