"""Serial and parallel numba compiles of a benchmark's own kernels (the reference and bound kernels of
:mod:`.speed` and :mod:`.peer_numba`; particleviz's kernels have their own machinery in
``particleviz.kernels._compile``)."""

from __future__ import annotations

import types
from typing import TYPE_CHECKING

from numba import njit

if TYPE_CHECKING:
    from ..kernels._compile import _JitSettings

JIT: _JitSettings = {"cache": True, "nogil": True, "error_model": "numpy"}


def serial_and_parallel(fn):
    """``(serial, parallel)`` numba compiles of ``fn``, whose loop is a ``prange``.

    The parallel one is compiled from a copy of ``fn`` under another qualified name: numba's on-disk
    cache keys a function by its name and signature, not by ``parallel=``, so two compiles of one
    function would share (and overwrite) one cache entry and one of them would run the other's code.
    """
    copy = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__ + "_parallel", fn.__defaults__,
                              fn.__closure__)
    copy.__qualname__ = fn.__qualname__ + "_parallel"
    return njit(**JIT)(fn), njit(parallel=True, **JIT)(copy)
