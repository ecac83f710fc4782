"""Drawing a particle scene in a viser server: shared by the live :class:`ViserSink` and the replay viewer.

Only this module and its two users touch viser's scene API. Coordinates: particleviz positions are
``(N, dim)`` metres; viser wants ``(N, 3)`` float32, so 2-D scenes are drawn in the plane z = 0.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np

from ._files import quat_between
from .base import ColliderInfo, SceneInfo, drawable_colliders
from .framing import nice_cell, plane_patch, radius_of, scene_box

#: colours (RGB uint8) of the static geometry: each collider kind its own, none grey like the ground
COLLIDER_COLOR = (150, 150, 160)  # planes (the ground's lines)
SPHERE_COLOR = (60, 170, 100)  # a green ball, opaque: it stands out under a grey cloth and the ground
BOX_COLOR = (210, 160, 40)
SPRING_COLOR = (90, 90, 100)
WIRE_COLOR, PIN_COLOR = (90, 90, 110), (210, 50, 50)  # constraint guides: wires and pins
MOUSE_COLOR = (240, 120, 20)
#: pinned particles (``SceneInfo.fixed``), in every viewer: a violet no scene's particles use, seen on
#: viser's white and Rerun's dark background alike
PINNED_COLOR = (150, 60, 230)
#: share of the page's width the GUI panel covers (380 of 1280 px); cameras frame the rest
PANEL_FRACTION = 0.3
#: opacity of solid (not container) spheres and boxes
SOLID_OPACITY = 0.95


def to_xyz32(positions: np.ndarray) -> np.ndarray:
    """``(N, dim)`` positions (dim 2 or 3) → C-contiguous ``(N, 3)`` float32 (z = 0 for 2-D)."""
    p = np.asarray(positions)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"positions must have shape (N, 2) or (N, 3), got {p.shape}")
    if p.shape[1] == 3:
        return np.ascontiguousarray(p, dtype=np.float32)
    out = np.zeros((p.shape[0], 3), dtype=np.float32)
    out[:, :2] = p
    return out


def pad3(v: Any) -> np.ndarray:
    """A length-2 or length-3 vector → float64 length 3 (z = 0 for 2-D)."""
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    return a if a.size == 3 else np.array([a[0], a[1], 0.0])


def point_size_for(radius: float) -> float:
    """viser's ``point_size`` that draws a point of ``radius`` metres at its true size (diameter 2r).

    viser 1.1's point shader (``client/src/ThreeAssets.tsx``) sets ``gl_PointSize = point_size / (tan(fov/2)
    · depth) · height`` pixels, while a ball of diameter D at that depth spans ``D / (2 tan(fov/2) ·
    depth) · height``; the "circle" shape fills the whole point square. So a point of size p is drawn as
    a disc of diameter 2p metres, and the radius itself is the size to pass.
    """
    return float(radius)


def particle_colors(scene: SceneInfo, n: int) -> np.ndarray | tuple[int, int, int]:
    """The colours of ``n`` particles of ``scene``: ``(n, 3)`` uint8 when they differ (``scene.colors``,
    pinned particles in :data:`PINNED_COLOR`), else the one RGB colour. Per-particle data of another
    length than ``n`` (emitters changed the count) is not used."""
    c, fixed = scene.colors, scene.fixed
    per = c is not None and len(c) == n
    pins = fixed is not None and len(fixed) == n and bool(np.any(fixed))
    if not per and not pins:
        r, g, b = scene.color
        return int(r), int(g), int(b)
    out = np.array(c, dtype=np.uint8) if per else np.tile(np.array(scene.color, np.uint8), (n, 1))
    if pins:
        out[np.asarray(fixed, dtype=bool)] = PINNED_COLOR
    return out


def spring_segments(xyz: np.ndarray, springs: np.ndarray) -> np.ndarray:
    """``(N, 3)`` points and ``(M, 2)`` index pairs → ``(M, 2, 3)`` float32 segment end points."""
    return xyz[np.asarray(springs, dtype=np.intp)]


def bounds(xyz: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (3,) and half-diagonal (metres, at least 0.5) of the finite points' bounding box."""
    finite = xyz[np.isfinite(xyz).all(axis=1)] if xyz.size else xyz
    if finite.shape[0] == 0:
        return np.zeros(3), 1.0
    lo, hi = finite.min(axis=0).astype(np.float64), finite.max(axis=0).astype(np.float64)
    return (lo + hi) / 2.0, max(0.5 * float(np.linalg.norm(hi - lo)), 0.5)


def quat_z_to(normal: Any) -> tuple[float, float, float, float]:
    """Unit quaternion ``(w, x, y, z)`` (viser's order) rotating +z onto ``normal`` (3,)."""
    x, y, z, w = quat_between((0.0, 0.0, 1.0), normal)
    return (w, x, y, z)


def _circle(center: np.ndarray, radius: float, n: int = 64) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    ring = np.stack(
        [center[0] + radius * np.cos(a), center[1] + radius * np.sin(a), np.zeros_like(a)], axis=1
    )
    return np.stack([ring[:-1], ring[1:]], axis=1)


def _rectangle(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    c = np.array(
        [[lo[0], lo[1], 0], [hi[0], lo[1], 0], [hi[0], hi[1], 0], [lo[0], hi[1], 0]], dtype=np.float64
    )
    return np.stack([c, np.roll(c, -1, axis=0)], axis=1)


def draw_collider(
    scene: Any,
    name: str,
    info: ColliderInfo,
    dim: int,
    center: np.ndarray,
    extent: float,
    half: np.ndarray | None = None,
) -> None:
    """Draw one collider once (static). ``center``/``extent``: the scene's box centre and half-diagonal
    (metres); ``half``: its half sizes (3,), to size planes (default: ``extent`` each way)."""
    p, thick = info.params, max(extent * 0.01, 1e-3)
    inside = bool(p.get("inside", False))
    if info.kind == "plane":
        point, normal = pad3(p["point"]), pad3(p["normal"])
        normal = normal / np.linalg.norm(normal)
        foot, size = plane_patch(point, normal, center, np.full(3, extent) if half is None else half)
        if dim == 2:
            tangent = np.array([-normal[1], normal[0], 0.0])
            seg = np.stack([foot - 0.5 * size * tangent, foot + 0.5 * size * tangent])[None]
            scene.add_line_segments(name, seg.astype(np.float32), COLLIDER_COLOR, thickness=2 * thick)
        else:
            cell = nice_cell(size)
            scene.add_grid(
                name,
                size,
                size,
                cell_size=cell,
                section_size=5 * cell,
                plane_color=(215, 215, 222),
                plane_opacity=0.35,
                wxyz=quat_z_to(normal),
                position=tuple(foot),
            )
    elif info.kind == "sphere":
        c, r = pad3(p["center"]), float(p["radius"])
        if dim == 2:
            scene.add_line_segments(name, _circle(c, r).astype(np.float32), SPHERE_COLOR, thickness=thick)
        else:
            scene.add_icosphere(
                name,
                radius=r,
                color=SPHERE_COLOR,
                subdivisions=3,
                position=tuple(c),
                wireframe=inside,
                opacity=None if inside else SOLID_OPACITY,
            )
    elif info.kind == "polyline":
        pts = np.array([pad3(q) for q in p["points"]]).reshape(-1, 3)
        if p.get("closed", False) and len(pts):
            pts = np.vstack([pts, pts[:1]])
        seg = np.stack([pts[:-1], pts[1:]], axis=1)
        scene.add_line_segments(name, seg.astype(np.float32), WIRE_COLOR, thickness=thick)
    elif info.kind == "markers":
        pts = np.array([pad3(q) for q in p["points"]]).reshape(-1, 3)
        # larger than a particle: a pin sits where its particle is
        scene.add_point_cloud(name, pts.astype(np.float32), PIN_COLOR, point_size=8 * thick,
                              point_shape="circle")
    elif info.kind == "box":
        lo, hi = pad3(p["lower"]), pad3(p["upper"])
        if dim == 2:
            scene.add_line_segments(name, _rectangle(lo, hi).astype(np.float32), BOX_COLOR, thickness=thick)
        else:
            scene.add_box(
                name,
                color=BOX_COLOR,
                dimensions=tuple(hi - lo),
                position=tuple((lo + hi) / 2),
                wireframe=inside,
                opacity=None if inside else SOLID_OPACITY,
            )


class SceneDrawer:
    """Owns the viser scene nodes of one particle scene and updates them in place.

    The static part (reference grid, colliders, camera) is drawn once, on the first :meth:`update`,
    when the particles' extent is known. Particles are one point cloud and springs one line-segments
    node, both updated in place (``handle.points = ...``), never removed and re-added.

    Args:
        server: a ``viser.ViserServer``.
        scene: static scene description.
        point_shading: viser point shading, ``"gradient"`` (sphere look) or ``"flat"`` (exact colour).
    """

    def __init__(self, server: Any, scene: SceneInfo, *, point_shading: str = "gradient") -> None:
        self.server = server
        self.scene = scene
        self.point_shading = point_shading
        self.lock = threading.RLock()
        self.points: Any = None
        self.lines: Any = None
        self.springs = np.asarray(scene.springs, dtype=np.intp).reshape(-1, 2)
        self.center, self.extent = np.zeros(3), 1.0
        self.half = np.full(3, 0.5)
        self._n = -1

    def _colors(self, n: int) -> np.ndarray | tuple[int, int, int]:
        return particle_colors(self.scene, n)

    def _draw_static(self, xyz: np.ndarray) -> None:
        s, scene = self.server.scene, self.scene
        self.center, self.half = scene_box(scene, xyz)
        self.extent = max(radius_of(self.half), 0.05)
        has_plane = any(c.kind == "plane" for c in scene.colliders)
        if scene.dim == 2 or not has_plane:  # 3-D: a ground reference at the bottom of the scene's box
            z = -1e-3 if scene.dim == 2 else float(self.center[2] - self.half[2])
            cell = nice_cell(2.0 * self.extent)
            s.add_grid(
                "/grid",
                4 * self.extent,
                4 * self.extent,
                cell_size=cell,
                section_size=5 * cell,
                position=(float(self.center[0]), float(self.center[1]), z),
            )
        for i, info in drawable_colliders(scene.colliders, "viser"):
            draw_collider(
                s, f"/colliders/{i}_{info.kind}", info, scene.dim, self.center, self.extent, self.half
            )
        self.set_camera()

    def set_camera(self) -> None:
        """Point the initial camera (and 'Reset View') at the scene: oblique for 3-D, along -z for 2-D.

        The scene is framed in the canvas left of the GUI panel (viser's camera has a 75° vertical field
        of view; the panel takes about :data:`PANEL_FRACTION` of a 1280 px wide page): the camera is
        moved sideways so the scene's centre sits in the middle of the free part, not under the panel.
        """
        from .framing import eye

        cam, c = self.server.initial_camera, self.center
        tan_v = math.tan(math.radians(37.5))
        aspect = 1.6  # a 1280 x 800 page
        free = 1.0 - PANEL_FRACTION
        if self.scene.dim == 2:  # looking down -z with +y up: the scene the right way up
            self.server.scene.set_up_direction("+y")
            hx, hy = max(float(self.half[0]), 0.05), max(float(self.half[1]), 0.05)
            d = max(1.15 * hy / tan_v, 1.15 * hx / (free * aspect * tan_v))
            shift = np.array([PANEL_FRACTION * aspect * tan_v * d, 0.0, 0.0])
            cam.position = tuple(float(v) for v in c + shift + np.array([0.0, 0.0, d]))
            cam.up = (0.0, 1.0, 0.0)
        else:
            self.server.scene.set_up_direction("+z")
            position = eye(c, self.half, fov_deg=55.0)
            forward = c - position
            d = float(np.linalg.norm(forward))
            right = np.cross(forward / d, (0.0, 0.0, 1.0))
            right /= max(float(np.linalg.norm(right)), 1e-12)
            shift = PANEL_FRACTION * aspect * tan_v * d * right
            cam.position = tuple(float(v) for v in position + shift)
            cam.up = (0.0, 0.0, 1.0)
        cam.look_at = tuple(float(v) for v in c + shift)

    def update(self, xyz: np.ndarray, springs: np.ndarray | None = None) -> None:
        """Show ``(N, 3)`` float32 points; ``springs`` ``(M, 2)`` replaces the spring topology when given."""
        with self.lock:
            if springs is not None:
                self.springs = np.asarray(springs, dtype=np.intp).reshape(-1, 2)
            n = xyz.shape[0]
            if self.points is None:
                self._draw_static(xyz)
                size = point_size_for(float(self.scene.radius))
                self.points = self.server.scene.add_point_cloud(
                    "/particles",
                    xyz,
                    self._colors(n),
                    point_size=size,
                    point_shape="circle",
                    precision="float32",
                    point_shading=self.point_shading,
                )
            elif n != self._n and self.points.colors.shape != (3,):
                with self.server.atomic():  # count changed (emitters): per-point colours and points together
                    colors = self._colors(n)
                    self.points.colors = np.broadcast_to(np.asarray(colors, np.uint8), (n, 3)).copy()
                    self.points.points = xyz
            else:
                self.points.points = xyz
            self._n = n
            m = self.springs.shape[0]
            if m and self.lines is None:
                self.lines = self.server.scene.add_line_segments(
                    "/springs",
                    spring_segments(xyz, self.springs),
                    SPRING_COLOR,
                    thickness=0.35 * float(self.scene.radius),
                )
            elif self.lines is not None:
                self.lines.points = (
                    spring_segments(xyz, self.springs) if m else np.zeros((0, 2, 3), np.float32)
                )


def sleep_until_interrupted(timeout: float | None) -> None:
    """Sleep ``timeout`` seconds (forever when None) or until Ctrl-C, whichever comes first."""
    deadline = math.inf if timeout is None else time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            time.sleep(min(0.2, max(deadline - time.monotonic(), 0.0)))
    except KeyboardInterrupt:
        pass
