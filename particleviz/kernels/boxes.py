"""The box a set of float32 points fills, grown in one pass (the recorders' run bounds, ``RunBox``).

numpy's ``min(axis=0)`` over ``(N, 3)`` rows is a strided reduction: 11 ms for 10^5 float32 points here,
against 0.2 ms for :func:`box_of` (one vectorised pass, ``fastmath``) and 0.6 ms for :func:`grow_box` (a
careful pass that skips non-finite rows, for the batches where the fast one meets an inf). Both release
the GIL, so a recorder's worker thread runs them beside the simulation.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._compile import _JIT


@njit(cache=True, nogil=True, fastmath=True)
def box_of(P):
    """``(6,)`` float64 ``[min x, min y, min z, max x, max y, max z]`` of ``P`` (``(N, d)`` C-contiguous,
    d = 2 or 3; 2-D: z = 0), in one vectorisable pass. Rows with nan are skipped or not (fastmath); an inf
    shows in the result: callers check it is finite and else use :func:`grow_box`."""
    n, d = P.shape
    f = P.reshape(-1)
    lo0 = lo1 = lo2 = np.inf
    hi0 = hi1 = hi2 = -np.inf
    if d == 3:
        for i in range(n):
            x, y, z = f[3 * i], f[3 * i + 1], f[3 * i + 2]
            lo0, hi0 = min(lo0, x), max(hi0, x)
            lo1, hi1 = min(lo1, y), max(hi1, y)
            lo2, hi2 = min(lo2, z), max(hi2, z)
    else:
        lo2 = hi2 = 0.0
        for i in range(n):
            x, y = f[d * i], f[d * i + 1]
            lo0, hi0 = min(lo0, x), max(hi0, x)
            lo1, hi1 = min(lo1, y), max(hi1, y)
    out = np.empty(6)
    out[0], out[1], out[2], out[3], out[4], out[5] = lo0, lo1, lo2, hi0, hi1, hi2
    return out


@njit(**_JIT)
def grow_box(P, lower, upper):
    """Grow ``lower``/``upper`` (``(3,)`` float64, in place) by the finite rows of ``P`` (``(N, d)``,
    d = 2 or 3, float32 or float64; a 2-D row counts as z = 0); returns how many rows were finite."""
    n, d = P.shape
    lo0, lo1, lo2 = lower[0], lower[1], lower[2]
    hi0, hi1, hi2 = upper[0], upper[1], upper[2]
    count = 0
    for i in range(n):
        x = np.float64(P[i, 0])
        y = np.float64(P[i, 1])
        z = np.float64(P[i, 2]) if d > 2 else 0.0
        if (x - x) + (y - y) + (z - z) != 0.0:  # nan or inf somewhere in the row
            continue
        count += 1
        lo0, hi0 = min(lo0, x), max(hi0, x)
        lo1, hi1 = min(lo1, y), max(hi1, y)
        lo2, hi2 = min(lo2, z), max(hi2, z)
    if count:
        lower[0], lower[1], lower[2] = lo0, lo1, lo2
        upper[0], upper[1], upper[2] = hi0, hi1, hi2
    return count
