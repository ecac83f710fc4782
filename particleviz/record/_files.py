"""Helpers shared by the file sinks and the reader: path checks, the scene's JSON form, float32 points."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ._crc import crc32
from .base import ColliderInfo, Frame, SceneInfo

#: format tag stored beside the scene description; bump when the layout changes
FORMAT = "particleviz-recording/1"

#: the component of the ``.rrd``'s ``/particles`` that holds the velocities (written by the
#: ``RerunSink``, read by ``load_recording(velocities=True)``)
VELOCITIES = "velocities"


def row_crc32(*columns: np.ndarray) -> np.ndarray:
    """``(frames,)`` uint32: for each frame, the CRC-32 of its values in ``columns`` (each ``(frames,)``,
    int64 or float64) as little-endian 8-byte words in that order (what the reader recomputes)."""
    rows = np.stack([np.ascontiguousarray(c).view("<u8") for c in columns], axis=1)
    return np.fromiter((crc32(r.data) for r in rows), dtype=np.uint32, count=len(rows))


def frame_points_f32(frame: Frame, out: np.ndarray) -> np.ndarray:
    """Fill ``out`` ((N, 3) float32 C-contiguous) with the frame's positions (z = 0 in 2-D); returns it.

    A memory copy of ``frame.points32`` when the simulation packed it, else one compiled pass over
    ``frame.positions`` (any strides): numpy's strided float64 -> float32 assignment took 0.42 ms at
    10^5 points here, the compiled pass 0.14 ms.
    """
    if frame.points32 is not None:
        np.copyto(out, frame.points32)
    else:
        from ..kernels import pack_points_f32

        pack_points_f32(np.asarray(frame.positions, dtype=np.float64), out)
    return out


def check_writable(path: str | os.PathLike[str], what: str) -> Path:
    """Fail early, naming ``path``, when a recording cannot be created there.

    Raises ``FileNotFoundError`` when the directory does not exist, ``IsADirectoryError`` when the path is
    a directory and ``PermissionError`` when the directory (or an existing file) is not writable.
    """
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise IsADirectoryError(f"{what}: cannot write recording {str(p)!r}: it is a directory")
    if not parent.is_dir():
        raise FileNotFoundError(
            f"{what}: cannot write recording {str(p)!r}: directory {str(parent)!r} does not exist"
        )
    if (p.exists() and not os.access(p, os.W_OK)) or not os.access(parent, os.W_OK):
        raise PermissionError(f"{what}: cannot write recording {str(p)!r}: permission denied")
    return p


def open_error(path: str | os.PathLike[str], what: str, exc: OSError) -> OSError:
    """Re-raise an ``OSError`` from opening ``path`` with a message that names it."""
    err = type(exc)(exc.errno, f"{what}: cannot write recording {str(path)!r}: {exc.strerror or exc}")
    err.filename = str(path)
    return err


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def scene_to_json(scene: SceneInfo) -> str:
    """The scene as one JSON document (springs as a flat index list, colours as nested lists)."""
    springs = np.asarray(scene.springs, dtype=np.int64).reshape(-1, 2)
    doc = {
        "format": FORMAT,
        "name": scene.name,
        "dim": int(scene.dim),
        "springs": springs.ravel().tolist(),
        "colliders": [{"kind": c.kind, "params": _jsonable(c.params)} for c in scene.colliders],
        "radius": float(scene.radius),
        "color": [int(c) for c in scene.color],
        "colors": None if scene.colors is None else np.asarray(scene.colors, dtype=np.uint8).tolist(),
        "dt": float(scene.dt),
        "every": int(scene.every),
        "extra": _jsonable(scene.extra),
        "bounds": None if scene.bounds is None else np.asarray(scene.bounds, dtype=np.float64).tolist(),
        "has_potential": bool(scene.has_potential),
        "description": str(scene.description),
        "legend": [[str(label), [int(c) for c in rgb]] for label, rgb in scene.legend],
    }
    if scene.fixed is not None:  # the pinned particles, as their count and indices
        fixed = np.asarray(scene.fixed, dtype=bool).reshape(-1)
        doc["fixed"] = {"n": int(fixed.size), "indices": np.flatnonzero(fixed).tolist()}
    return json.dumps(doc, separators=(",", ":"))


def scene_from_json(text: str) -> SceneInfo:
    """Inverse of :func:`scene_to_json` (vectors come back as lists, springs as ``(M, 2)`` int64)."""
    doc = json.loads(text)
    colors = doc.get("colors")
    pins = doc.get("fixed")
    fixed = None
    if isinstance(pins, dict) and int(pins.get("n", 0)) > 0:  # absent in recordings made before pins
        fixed = np.zeros(int(pins["n"]), dtype=bool)
        fixed[np.asarray(pins.get("indices", []), dtype=np.int64)] = True
    red, green, blue = (int(c) for c in doc.get("color", (70, 130, 230)))
    return SceneInfo(
        name=doc["name"],
        dim=int(doc["dim"]),
        springs=np.asarray(doc.get("springs", []), dtype=np.int64).reshape(-1, 2),
        colliders=[ColliderInfo(c["kind"], dict(c["params"])) for c in doc.get("colliders", [])],
        radius=float(doc.get("radius", 0.02)),
        color=(red, green, blue),
        colors=None if colors is None else np.asarray(colors, dtype=np.uint8).reshape(-1, 3),
        dt=float(doc.get("dt", 1e-3)),
        every=int(doc.get("every", 1)),
        extra=dict(doc.get("extra", {})),
        bounds=None if doc.get("bounds") is None else np.asarray(doc["bounds"], np.float64).reshape(2, 3),
        has_potential=bool(doc.get("has_potential", True)),
        fixed=fixed,
        description=str(doc.get("description", "")),
        legend=[(str(label), (int(r), int(g), int(b))) for label, (r, g, b) in doc.get("legend", [])],
    )


def vec(params: dict[str, Any], key: str, dim: int) -> np.ndarray:
    """``params[key]`` as a float64 vector of length 3 (2-D vectors get z = 0)."""
    v = np.zeros(3)
    a = np.asarray(params[key], dtype=np.float64).ravel()
    v[: min(dim, a.size, 3)] = a[: min(dim, 3)]
    return v


def unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if n == 0.0:
        raise ValueError("collider normal must be non-zero")
    return v / n


def quat_between(a, n) -> tuple[float, float, float, float]:
    """Unit quaternion ``(x, y, z, w)`` rotating the direction ``a`` onto the direction ``n`` (3-vectors)."""
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    n = np.asarray(n, dtype=np.float64) / np.linalg.norm(n)
    c = float(np.dot(a, n))
    if c < -1.0 + 1e-12:  # opposite: a half turn about any axis perpendicular to a
        p = np.cross(a, np.eye(3)[int(np.argmin(np.abs(a)))])
        p /= np.linalg.norm(p)
        return (float(p[0]), float(p[1]), float(p[2]), 0.0)
    axis = np.cross(a, n)
    q = np.array([axis[0], axis[1], axis[2], 1.0 + c])
    q /= np.linalg.norm(q)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane with unit normal ``n`` (3-vectors)."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)
