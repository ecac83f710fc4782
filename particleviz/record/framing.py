"""Where a viewer's camera looks: the box a scene fills, a grid cell size, an eye position.

Shared by the recorders (Rerun's blueprint, the MCAP ground plane) and the viser pages, so every viewer
frames a scene the same way. All lengths in metres.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..sink import auto_bounds, pad_bounds
from .base import SceneInfo

__all__ = ["EYE_DIRECTION", "RunBox", "auto_bounds", "eye", "nice_cell", "pad_bounds", "plane_patch",
           "radius_of", "scene_box"]

#: the direction (from the scene's centre) an oblique 3-D camera looks from, before scaling
EYE_DIRECTION = np.array([1.0, -1.5, 0.8])


def scene_box(scene: SceneInfo, first: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(center, half_sizes)`` (3-vectors, metres) of what to frame: ``scene.bounds``, else the
    colliders and the ``first`` frame's positions, else a unit box. Each half size is at least 2 % of
    the largest (a flat scene still gets depth), and at least 0.05 m."""
    b = scene.bounds
    if b is None:
        b = auto_bounds(first if first is not None else np.zeros((0, 3)), scene.colliders)
    if b is None:
        return np.zeros(3), np.full(3, 1.0)
    b = np.asarray(b, dtype=np.float64).reshape(2, 3)
    center, half = 0.5 * (b[0] + b[1]), 0.5 * np.abs(b[1] - b[0])
    if scene.dim == 2:
        center[2], half[2] = 0.0, 0.0
        half[:2] = np.maximum(half[:2], max(0.02 * float(half[:2].max()), 0.05))
    else:
        half = np.maximum(half, max(0.02 * float(half.max()), 0.05))
    return center, half


def radius_of(half: np.ndarray) -> float:
    """Half-diagonal (metres) of a box with ``half`` sizes: the radius a camera must see."""
    return float(np.linalg.norm(half))


def eye(center: np.ndarray, half: np.ndarray, fov_deg: float = 55.0) -> np.ndarray:
    """An oblique camera position that sees a sphere around the box from :data:`EYE_DIRECTION`.

    ``fov_deg`` is the camera's smaller field of view; the scene's bounding sphere fills ~85 % of it.
    """
    r = radius_of(half)
    d = EYE_DIRECTION / np.linalg.norm(EYE_DIRECTION)
    dist = r / math.sin(math.radians(0.5 * fov_deg)) / 1.15
    return center + dist * d


def nice_cell(extent: float, cells: float = 10.0) -> float:
    """A 1-2-5 grid cell size (metres) giving about ``cells`` cells across ``extent`` metres."""
    raw = max(extent / cells, 1e-6)
    e = 10.0 ** math.floor(math.log10(raw))
    return next(m * e for m in (1.0, 2.0, 5.0, 10.0) if m * e >= raw * (1 - 1e-9))


def plane_patch(
    point: np.ndarray, normal: np.ndarray, center: np.ndarray, half: np.ndarray, margin: float = 1.3
) -> tuple[np.ndarray, float]:
    """Centre (3,) and edge length (metres) of the square of a plane drawn under a scene: the scene's
    centre projected onto the plane, ``margin`` × the scene's largest horizontal extent, rounded up to
    whole grid cells."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    foot = center - float(np.dot(center - point, n)) * n
    across = 2.0 * float(np.max(np.abs(half - np.dot(half, np.abs(n)) * np.abs(n))))
    size = margin * max(across, 2.0 * float(half.max()) * 0.5, 0.1)
    cell = nice_cell(size)
    return foot, cell * math.ceil(size / cell)


# ------------------------------------------------------------------------------------ the run's own box
class RunBox:
    """The box every recorded position of a run fell in: the recorders grow it batch by batch and, at
    close, widen their opening view to it when the particles went beyond it (a crawling worm, stars
    flung out of a galaxy).

    One compiled pass over each batch of points (:mod:`particleviz.kernels.boxes`: numpy's
    ``min(axis=0)`` over ``(N, 3)`` rows is ~50x slower), skipping non-finite rows (a blowing-up run).
    """

    def __init__(self) -> None:
        self.lower = np.full(3, np.inf)
        self.upper = np.full(3, -np.inf)

    def add(self, xyz: np.ndarray) -> None:
        """Grow the box by ``(N, d)`` points (d = 2 or 3, metres; 2-D points keep z = 0)."""
        from ..kernels.boxes import box_of, grow_box

        if not len(xyz):
            return
        b = box_of(np.ascontiguousarray(xyz))
        if np.isfinite(b).all():
            np.minimum(self.lower, b[:3], out=self.lower)
            np.maximum(self.upper, b[3:], out=self.upper)
        else:  # an inf (or a nan the fast pass kept): the careful pass over the finite rows
            grow_box(xyz, self.lower, self.upper)

    @property
    def empty(self) -> bool:
        return not bool(np.all(self.lower <= self.upper))

    def widened(self, scene: SceneInfo) -> SceneInfo | None:
        """``scene`` with ``bounds`` widened to hold its opening box (:func:`scene_box`) and every point
        recorded, or None when no recorded point lies outside that box (2-D: x and y only)."""
        if self.empty:
            return None
        center, half = scene_box(scene)
        k = 2 if scene.dim == 2 else 3
        tol = 1e-6 * max(float(np.max(half)), 1.0)
        if not (np.any(self.lower[:k] < center[:k] - half[:k] - tol)
                or np.any(self.upper[:k] > center[:k] + half[:k] + tol)):
            return None
        lo = np.minimum(center - half, self.lower)
        hi = np.maximum(center + half, self.upper)
        return dataclasses.replace(scene, bounds=np.stack([lo, hi]))
