"""How the kernels are compiled: numba settings, serial/parallel pairs, compile-time switches, threads.

:func:`dual` compiles a kernel twice (serial and ``parallel=True``) and picks by the loop's length and the
thread count; :func:`specialised` compiles a kernel per combination of boolean switches that are
compile-time constants. The conventions of the kernels themselves are in :mod:`particleviz.kernels`.
"""

from __future__ import annotations

from . import _numba_env  # noqa: F401  (checks NUMBA_NUM_THREADS before numba is imported)

# isort: split

import hashlib
import inspect
import types
from typing import Literal, TypedDict

import numba
import numpy as np
from numba import njit

from . import _cache_load

_cache_load.install()


class _JitSettings(TypedDict):
    """The keyword arguments of :data:`_JIT`, typed as ``njit`` expects them (a plain ``dict[str, object]``
    matches none of its overloads)."""

    cache: bool
    nogil: bool
    error_model: Literal["python", "numpy"]


# error_model="numpy": no ZeroDivisionError checks inside loops (they block vectorisation; measured 3.7x on
# the fused symplectic-Euler pass). Every division here is guarded or intended to give inf/nan.
_JIT: _JitSettings = {"cache": True, "nogil": True, "error_model": "numpy"}

def leaf(fn):
    """``njit`` with the package's settings and without numba's reference counting (``_nrt=False``), for
    helpers that take arrays and allocate none (the contact event path's geometry): numba increfs and
    decrefs an array argument around each call, two atomic operations that cost ~4-8 ns a call here and
    keep LLVM from inlining small callees. Measured on one landing drop's event search: 1.45 against
    0.87 us, the same numbers bit for bit. A function that allocates cannot be a leaf, nor call one
    that does."""
    return njit(_nrt=False, **_JIT)(fn)  # type: ignore[call-overload]  # numba's stubs omit _nrt


#: particles (or springs) below which a kernel runs serially even when more threads are allowed: a
#: parallel launch costs ~15 us with two threads here, the cost of ~20k particle updates
PARALLEL_MIN = 20_000
_threads = [1]


def set_threads(count: int) -> None:
    """Threads the compiled kernels may use (1 = serial), at most ``NUMBA_NUM_THREADS`` (the cores numba
    found). Results do not depend on it."""
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)):
        raise TypeError(f"threads must be an integer, got {type(count).__name__} {count!r}")
    count = int(count)
    limit = thread_limit()
    if not 1 <= count <= limit:
        raise ValueError(f"threads must be 1..{limit} (the cores numba may use here), got {count}")
    numba.set_num_threads(count)
    _threads[0] = count


def thread_limit() -> int:
    """The most threads the kernels may use: ``NUMBA_NUM_THREADS`` (the cores numba found)."""
    # set by numba.config at import (through globals()), so the checker does not see it
    return int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]


def get_threads() -> int:
    return _threads[0]


def runs_parallel(work: int) -> bool:
    """Whether a kernel with ``work`` iterations runs its parallel variant: more than one thread allowed
    and at least :data:`PARALLEL_MIN` of work (the one rule every dual kernel follows)."""
    return _threads[0] > 1 and work >= PARALLEL_MIN


def copy_function(fn, suffix: str, namespace: dict | None = None):
    """A copy of ``fn`` named with ``suffix`` appended (so numba's on-disk cache keeps it apart from
    ``fn``), reading its globals from ``namespace`` (default: ``fn``'s own module globals)."""
    g = types.FunctionType(fn.__code__, fn.__globals__ if namespace is None else namespace,
                           fn.__name__ + suffix, fn.__defaults__, fn.__closure__)
    g.__qualname__ = fn.__qualname__ + suffix
    g.__doc__ = fn.__doc__
    return g


def source_salt(modules) -> str:
    """``"_"`` and 8 hex digits of a hash of the sources of ``modules`` ("" for none): put into a compiled
    function's name, so numba's on-disk cache (which keys a function on its own file only) sees edits of
    the helpers it calls from those modules."""
    if not modules:
        return ""
    return "_" + hashlib.sha1(b"".join(inspect.getsource(m).encode() for m in modules)).hexdigest()[:8]


def salted(*depends):
    """Decorator: ``njit`` (with the package's settings) under a name that carries :func:`source_salt` of
    ``depends`` (the modules whose kernels ``fn`` calls), so editing one of them recompiles ``fn``."""
    return lambda fn: njit(**_JIT)(copy_function(fn, source_salt(depends)))


class _DualKernel:
    """A kernel compiled twice, serial and parallel; calls pick by the problem size and thread count."""

    def __init__(self, fn, size) -> None:
        self.py_func = fn
        self.serial = njit(**_JIT)(fn)
        self.parallel = njit(parallel=True, **_JIT)(copy_function(fn, "_parallel"))
        self._size = size
        self.__doc__ = fn.__doc__
        self.__name__ = fn.__name__

    def __call__(self, *args):
        if runs_parallel(self._size(args)):
            return self.parallel(*args)
        return self.serial(*args)


def _loop_size(fn, size: str, weight: int):
    """``args -> work`` for a kernel whose loop runs over its argument ``size``: that argument's value
    when it is a count, its length when it is an array; times ``weight`` (work per iteration)."""
    index = list(inspect.signature(fn).parameters).index(size)

    def work(args) -> int:
        value = args[index]
        return weight * (value.shape[0] if hasattr(value, "shape") else int(value))

    return work


def dual(size: str, weight: int = 1):
    """Decorator: compile ``fn`` serial and parallel; its loop runs over the argument named ``size`` (a
    count, or an array whose length is the count), each iteration ``weight`` units of work."""
    return lambda fn: _DualKernel(fn, _loop_size(fn, size, weight))


#: one character a switch value in a variant's name (digits, then letters: a kind code may exceed 9)
_DIGITS = "0123456789abcdefghijklmnopqrstuvwxyz"


class _SpecialisedKernel:
    """A kernel whose switches are compile-time constants (module-level names in its globals).

    ``kernel[flags](*args)`` runs the variant for ``flags`` (a tuple of bools or small ints 0..35, in the
    order of ``names``),
    compiled on first use and cached on disk under its own name. Constant switches let LLVM drop the
    unused branches and vectorise the straight-line rest (measured 1.5-2x over runtime switches).
    """

    def __init__(self, fn, names: tuple[str, ...], size, choices: dict | None = None, depends=(),
                 derive=None) -> None:
        self.py_func = fn
        self.names = names
        self._size = size
        self._choices = choices or {}
        self._derive = derive
        # numba's on-disk cache only sees the kernel's own file: the source of the modules its inline
        # helpers come from goes into the variants' names, so editing them recompiles
        self._salt = source_salt(depends)
        self._variants: dict[tuple[int, ...], _DualKernel] = {}
        self.__doc__ = fn.__doc__

    def __getitem__(self, flags: tuple[int, ...]) -> _DualKernel:
        flags = tuple(int(f) for f in flags)  # bools become 0/1; small ints (a kind code) are kept
        kernel = self._variants.get(flags)
        if kernel is None:
            if any(not 0 <= f < len(_DIGITS) for f in flags):
                raise ValueError(f"compile-time switches are 0..{len(_DIGITS) - 1}, got {flags}")
            consts = dict(zip(self.names, flags, strict=True))
            for name, table in self._choices.items():  # a code that selects an object (e.g. a function)
                consts[name] = table[consts[name]]
            if self._derive is not None:  # globals that depend on all the switches together
                consts.update(self._derive(flags))
            tag = "_" + "".join(_DIGITS[f] for f in flags) + self._salt
            fn = copy_function(self.py_func, tag, {**self.py_func.__globals__, **consts})
            kernel = self._variants[flags] = _DualKernel(fn, self._size)
        return kernel


def specialised(names: tuple[str, ...], size: str, weight: int = 1, choices: dict | None = None,
                depends=(), derive=None):
    """Decorator: compile-time switches ``names`` (bools or digits, read as globals inside the kernel);
    ``size`` and ``weight`` as for :func:`dual`. ``choices`` maps a switch name to a sequence: the
    switch's code then selects that entry as the global (e.g. the inline function to call in a slot, so
    only the chosen code is compiled). ``derive(flags) -> dict``: more globals chosen from all the
    switches together (e.g. the variant of another specialised kernel to call). ``depends``: modules
    whose source the kernel's helpers come from (their edits then invalidate the on-disk cache too)."""
    return lambda fn: _SpecialisedKernel(fn, names, _loop_size(fn, size, weight), choices, depends, derive)
