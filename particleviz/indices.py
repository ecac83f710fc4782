"""Particle selections: integer indices or a boolean mask of length N (the numpy convention).

Every API that takes particle indices (``set_fixed``, ``remove_particles``, ``set_masses(indices=...)``,
``MouseSpring.grab`` ...) goes through :func:`as_indices`, so a mask is never read as the indices 0 and 1
and a float, an out-of-range index or a wrong-length mask is refused with a message naming the argument.
"""

from __future__ import annotations

import numbers

import numpy as np


def as_indices(value, n: int, name: str = "indices", *, unique: bool = False) -> np.ndarray:
    """``(K,)`` int64 particle indices in ``0..n-1`` from integer indices or a boolean mask.

    Args:
        value: an integer, a sequence/array of integers, or a boolean array of shape ``(n,)`` (selects
            the particles whose entry is True, in index order).
        n: the number of particles.
        name: the argument's name, for error messages.
        unique: refuse repeated indices (where a repeat would be ambiguous, e.g. one value per index).

    Raises:
        TypeError: ``value`` is not integers nor a boolean mask (floats, strings, a lone ``True``).
        ValueError: a mask of the wrong shape, an index out of range, a nested shape, or a repeat when
            ``unique``.
    """
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be particle indices or a boolean mask of length {n}, got {value!r}")
    if isinstance(value, numbers.Integral):
        arr = np.asarray([int(value)], dtype=np.int64)
    else:
        try:
            arr = np.asarray(value)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"{name} must be particle indices or a boolean mask, got "
                            f"{type(value).__name__}") from exc
        if arr.dtype == np.bool_:
            if arr.shape != (n,):
                raise ValueError(f"{name}: a boolean mask must have shape ({n},) (one entry per particle), "
                                 f"got {arr.shape}")
            return np.flatnonzero(arr).astype(np.int64)
        if arr.size == 0:
            if arr.ndim > 1:
                raise ValueError(f"{name} must be one-dimensional, got shape {arr.shape}")
            return np.zeros(0, dtype=np.int64)
        if arr.dtype == object:
            if not all(isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))
                       for v in arr.ravel()):
                raise TypeError(f"{name} must be integer particle indices, got {arr.dtype} values")
            arr = arr.astype(np.int64)
        if not np.issubdtype(arr.dtype, np.integer):
            raise TypeError(f"{name} must be integer particle indices or a boolean mask, got {arr.dtype}"
                            + (f" (e.g. {arr.ravel()[0]!r})" if arr.size else ""))
        if arr.ndim > 1:
            raise ValueError(f"{name} must be one-dimensional, got shape {arr.shape}")
        too_big = np.issubdtype(arr.dtype, np.unsignedinteger) and int(arr.max()) > np.iinfo(np.int64).max
        if too_big:
            raise ValueError(f"{name}: particle index {int(arr.max())} out of range 0..{n - 1}")
        arr = arr.astype(np.int64).ravel()
    if arr.size:
        lo, hi = int(arr.min()), int(arr.max())
        if lo < 0 or hi >= n:
            bad = lo if lo < 0 else hi
            raise ValueError(f"{name}: particle index {bad} out of range 0..{n - 1}"
                             if n else f"{name}: particle index {bad} given, but there are no particles")
    if unique and arr.size > 1:
        uniq, counts = np.unique(arr, return_counts=True)
        if np.any(counts > 1):
            raise ValueError(f"{name}: particle index {int(uniq[counts > 1][0])} is repeated")
    return arr
