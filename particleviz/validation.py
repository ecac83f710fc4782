"""Argument checks shared by the public constructors: each error names the argument and the problem."""

from __future__ import annotations

import numbers

import numpy as np


def as_float_array(value, name: str) -> np.ndarray:
    """``value`` as a float64 array; refuses complex, boolean, string and other non-real data."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nested sequences
        raise ValueError(f"{name} must be a regular numeric array ({exc})") from None
    if raw.dtype.kind == "c":
        raise TypeError(f"{name} must be real numbers, got complex values ({raw.dtype})")
    if raw.dtype.kind == "b":
        raise TypeError(f"{name} must be real numbers, got booleans")
    if raw.dtype.kind not in "iuf":
        try:
            return np.asarray(raw, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"{name} must be numeric, got {type(value).__name__} of {raw.dtype}") from exc
    return raw.astype(np.float64, copy=False)


def as_points(value, dim: int, name: str, count: int | None = None) -> np.ndarray:
    """``(K, dim)`` float64 array from ``value`` (a single ``(dim,)`` point becomes ``(1, dim)``)."""
    arr = as_float_array(value, name)
    if arr.ndim == 1 and arr.shape[0] == dim and count in (None, 1):
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{name} must have shape (N, {dim}), got {arr.shape}")
    if count is not None and arr.shape[0] != count:
        raise ValueError(f"{name} must have {count} rows, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
        raise ValueError(f"{name} contains NaN or inf (rows {bad[:10].tolist()})")
    return arr


def as_vector(value, dim: int, name: str) -> np.ndarray:
    """``(dim,)`` finite float64 vector."""
    arr = as_float_array(value, name)
    if arr.shape != (dim,):
        raise ValueError(f"{name} must have shape ({dim},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def _finite_per_item(value, count: int, name: str) -> np.ndarray:
    """``(count,)`` finite float64 array from a scalar or a ``(count,)`` array."""
    arr = as_float_array(value, name)
    if arr.ndim == 0:
        if not np.isfinite(arr):  # checked even when count is 0
            raise ValueError(f"{name} contains NaN or inf")
        arr = np.full(count, float(arr))
    if arr.shape != (count,):
        raise ValueError(f"{name} must be a scalar or have shape ({count},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def _scalar_or(arr: np.ndarray, value) -> np.ndarray:
    """``arr``, or the scalar ``value`` as a 1-element array when ``arr`` is empty (so a bad scalar is
    refused even for zero items)."""
    return arr if arr.size or np.ndim(value) else np.atleast_1d(np.asarray(value, dtype=np.float64))


def as_positive_per_particle(value, count: int, name: str) -> np.ndarray:
    """``(count,)`` float64 array, every entry finite and > 0."""
    arr = _finite_per_item(value, count, name)
    probe = _scalar_or(arr, value)
    if np.any(probe <= 0):
        bad = np.flatnonzero(probe <= 0)
        raise ValueError(f"{name} must be > 0 (got {probe[bad[0]]} at index {bad[0]})")
    return arr


def as_masses(value, count: int, name: str = "masses") -> np.ndarray:
    """``(count,)`` masses in kg: finite, > 0 and large enough that the inverse mass is finite."""
    arr = as_positive_per_particle(value, count, name)
    probe = _scalar_or(arr, value)
    tiny = np.finfo(np.float64).tiny
    if np.any(probe < tiny):
        bad = int(np.flatnonzero(probe < tiny)[0])
        raise ValueError(f"{name} must be >= {tiny:.3g} kg so that 1/mass is finite "
                         f"(got {probe[bad]!r} at index {bad})")
    return arr


def as_nonnegative_per_item(value, count: int, name: str) -> np.ndarray:
    """``(count,)`` float64 array, every entry finite and >= 0."""
    arr = _finite_per_item(value, count, name)
    probe = _scalar_or(arr, value)
    if np.any(probe < 0):
        bad = np.flatnonzero(probe < 0)
        raise ValueError(f"{name} must be >= 0 (got {probe[bad[0]]} at index {bad[0]})")
    return arr


def as_bool_per_particle(value, count: int, name: str) -> np.ndarray:
    """``(count,)`` bool array from a bool or a ``(count,)`` bool array."""
    arr = np.asarray(value)
    if arr.dtype != np.bool_:
        raise TypeError(f"{name} must be bool or an array of bool, got {arr.dtype}")
    return np.broadcast_to(arr, (count,)).copy() if arr.ndim == 0 else _checked_shape(arr, count, name)


def _checked_shape(arr: np.ndarray, count: int, name: str) -> np.ndarray:
    if arr.shape != (count,):
        raise ValueError(f"{name} must be a scalar or have shape ({count},), got {arr.shape}")
    return arr


def as_real(value, name: str, *, positive: bool = False, nonnegative: bool = False) -> float:
    """A finite Python float, optionally > 0 or >= 0."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    x = float(value)
    if not np.isfinite(x):
        raise ValueError(f"{name} must be finite, got {x}")
    if positive and x <= 0:
        raise ValueError(f"{name} must be > 0, got {x}")
    if nonnegative and x < 0:
        raise ValueError(f"{name} must be >= 0, got {x}")
    return x


def as_int(value, name: str, *, minimum: int | None = None, maximum: int | None = None) -> int:
    """A Python int (not bool, not a float or string) within ``[minimum, maximum]``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    x = int(value)
    if minimum is not None and x < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {x}")
    if maximum is not None and x > maximum:
        raise ValueError(f"{name} must be <= {maximum}, got {x}")
    return x


def as_seed(value, name: str = "seed") -> int | None:
    """A random seed: None or an integer >= 0 (numpy's generators refuse negative seeds)."""
    if value is None:
        return None
    return as_int(value, name, minimum=0)
