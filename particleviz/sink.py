"""The sink interface and what a simulation hands to sinks (a leaf module).

A sink never drives the physics. The simulation calls, in order:

1. ``sink.bind(controls)`` — optional hook, before anything is recorded, with the simulation's
   :class:`Controls` (the live viewer takes the mouse interaction and the reset request from it);
2. ``sink.open(scene)`` — once, with the static :class:`SceneInfo` (colliders, spring topology, colours,
   radii: logged once, as static data);
3. ``sink.write(frame)`` — every ``every``-th step, with a :class:`Frame`;
4. ``sink.close()`` — always, also when the run raises (``StabilityError``, ``KeyboardInterrupt``), so
   files are finalised and hold every frame written before the failure.

:class:`ColliderInfo` is a collider as a drawing primitive. Nothing here imports the rest of particleviz,
so colliders, the simulation and every sink can use these types without importing each other; the
sinks themselves live in :mod:`particleviz.record` and import their third-party library lazily, so a
scene that records nothing never imports rerun, mcap or viser.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .mouse import MouseGrab


@dataclass(frozen=True)
class ColliderInfo:
    """Static description of one collider, for drawing: one of the drawing primitives every sink maps.

    ``kind`` is ``"plane"`` (params ``point``, ``normal``), ``"sphere"`` (``center``, ``radius``,
    ``inside``) or ``"box"`` (``lower``, ``upper``, ``inside``); constraints draw their guides with
    ``"polyline"`` (``points`` ``(K, dim)``, ``closed``: a wire) and ``"markers"`` (``points``
    ``(K, dim)``: pins). All lengths in metres, vectors of length ``dim``. A new collider describes
    itself with these primitives and needs no sink edits; a sink given any other kind warns once and
    skips it (:func:`drawable_colliders`).
    """

    kind: str
    params: dict[str, Any]


#: the drawing primitives every sink draws (colliders, and the guides of constraints)
PRIMITIVES = ("plane", "sphere", "box", "polyline", "markers")
_warned_kinds: set[tuple[str, str]] = set()


def drawable_colliders(colliders: list[ColliderInfo], sink: str) -> list[tuple[int, ColliderInfo]]:
    """``(index, info)`` of the colliders a sink can draw; an unknown kind is skipped with one warning
    per sink class and kind (a recording must not fail on a collider it cannot picture)."""
    out = []
    for i, c in enumerate(colliders):
        if c.kind in PRIMITIVES:
            out.append((i, c))
        elif (sink, c.kind) not in _warned_kinds:
            _warned_kinds.add((sink, c.kind))
            warnings.warn(f"{sink}: collider kind {c.kind!r} is not a drawing primitive "
                          f"({', '.join(PRIMITIVES)}); it is simulated but not drawn", stacklevel=3)
    return out


@dataclass
class SceneInfo:
    """Static scene description, sent once when a sink opens.

    Attributes:
        name: scene name (used for the recording id / topic prefixes).
        dim: 2 or 3.
        springs: ``(M, 2)`` int array of particle index pairs drawn as line segments (may be empty).
            Indices refer to the particle order of each frame's ``positions``.
        colliders: static geometry: colliders, then the constraints' guides (wires, pins).
        radius: particle radius in metres used for drawing (scalar).
        color: default RGB colour, 3 uint8.
        colors: optional ``(N, 3)`` uint8 per-particle colours, when the particle count is fixed.
        dt: integrator step in seconds; ``every``: frames are written every ``every`` steps.
        extra: free-form metadata (integrator name, seed, ...), all JSON-serialisable.
        bounds: optional ``(2, 3)`` float64 ``[lower, upper]`` corners in metres of the box the scene's
            motion fills (2-D: z = 0): what viewers frame their camera on and size ground planes by.
            None: viewers use the colliders and the first frame. The recorders store, at close, the box
            of the whole run when the particles went beyond it (so a recording read back frames them).
        has_potential: False when no force of the scene reports a potential energy (then recorders
            plot no potential and no total, which would repeat the kinetic energy).
        fixed: optional ``(N,)`` bool, True for the particles pinned in place (``ParticleSystem.fixed``)
            when the scene opened; viewers draw those apart (their own colour). None: no particle is pinned.
            Like ``colors`` it applies only while the particle count is N.
        description: one line saying what the scene shows (a built-in scene's ``DESCRIPTION``), shown
            with the integrator and dt in both viewers' "about" panel; "" for none.
        legend: ``[(label, (r, g, b)), ...]``: what the particle colours mean, shown in both viewers
            (the particles whose colour is an entry's are that entry's group); empty for none.
    """

    name: str
    dim: int
    springs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    colliders: list[ColliderInfo] = field(default_factory=list)
    radius: float = 0.02
    color: tuple[int, int, int] = (70, 130, 230)
    colors: np.ndarray | None = None
    dt: float = 1e-3
    every: int = 1
    extra: dict[str, Any] = field(default_factory=dict)
    bounds: np.ndarray | None = None
    has_potential: bool = True
    fixed: np.ndarray | None = None
    description: str = ""
    legend: list[tuple[str, tuple[int, int, int]]] = field(default_factory=list)


@dataclass
class Frame:
    """One recorded instant.

    Attributes:
        step: integrator step number (0 = initial state).
        time: simulated time in seconds.
        positions: ``(N, dim)`` float64. A copy owned by the frame when any sink keeps frames
            (``Sink.keeps_frames``, the default); otherwise a read-only view of the state, valid only
            during ``write()`` (the file sinks encode it at once, so no copy is made for them).
        velocities: ``(N, dim)`` float64 (copy or view as above), or None when no sink asked for them.
        kinetic_energy, potential_energy: joules.
        step_seconds: wall-clock seconds the last step took (physics only, not recording).
        springs: ``(M, 2)`` int array when the topology changed since the scene was opened, else None.
        points32: ``(N, 3)`` float32 C-contiguous copy of the positions (z = 0 in 2-D), as recorders
            store them, when the simulation packed it (in the same pass over the state as the energies);
            copy or view as ``positions``. None for frames built by hand: use
            :func:`particleviz.record.frame_points_f32`, which handles both.
    """

    step: int
    time: float
    positions: np.ndarray
    velocities: np.ndarray | None = None
    kinetic_energy: float = 0.0
    potential_energy: float = 0.0
    step_seconds: float = 0.0
    springs: np.ndarray | None = None
    points32: np.ndarray | None = None

    @property
    def total_energy(self) -> float:
        return self.kinetic_energy + self.potential_energy


# ------------------------------------------------------------------------------------------- the scene box
def pad3(v: object) -> np.ndarray:
    """The first three components of ``v`` as a float64 3-vector (a 2-D point gets z = 0)."""
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    out = np.zeros(3)
    out[: min(a.size, 3)] = a[:3]
    return out


def auto_bounds(positions: np.ndarray, colliders: Iterable[ColliderInfo]) -> np.ndarray | None:
    """``(2, 3)`` box around the finite ``positions`` ((N, dim), metres) and the finite colliders.

    Planes are infinite and do not count; a container box (``inside``) bounds the scene by itself. None
    when there is nothing finite to frame.
    """
    boxes: list[np.ndarray] = []
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim == 2 and p.shape[0]:
        p = p[np.isfinite(p).all(axis=1)]
        if p.shape[0]:
            boxes.append(np.stack([pad3(p.min(axis=0)), pad3(p.max(axis=0))]))
    for c in colliders:
        if c.kind == "sphere":
            ctr, r = pad3(c.params["center"]), float(c.params["radius"])
            if len(np.asarray(c.params["center"]).ravel()) == 2:
                boxes.append(np.stack([ctr - [r, r, 0], ctr + [r, r, 0]]))
            else:
                boxes.append(np.stack([ctr - r, ctr + r]))
        elif c.kind == "box":
            boxes.append(np.stack([pad3(c.params["lower"]), pad3(c.params["upper"])]))
        elif c.kind in ("polyline", "markers") and len(c.params["points"]):
            pts = np.array([pad3(q) for q in c.params["points"]])
            boxes.append(np.stack([pts.min(axis=0), pts.max(axis=0)]))
    if not boxes:
        return None
    b = np.stack(boxes)
    return np.stack([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])


def pad_bounds(bounds: object) -> np.ndarray:
    """``(2, dim)`` lower/upper corners (dim 2 or 3) as ``(2, 3)`` float64 (z = 0 in 2-D)."""
    b = np.asarray(bounds, dtype=np.float64)
    if b.ndim != 2 or b.shape[0] != 2 or b.shape[1] not in (2, 3):
        raise ValueError(f"view_bounds must have shape (2, dim), got {b.shape}")
    return np.stack([pad3(b[0]), pad3(b[1])])


# ------------------------------------------------------------------------------------------------ sinks
class Controls:
    """What a sink may do to the simulation it records: take the mouse interaction and ask for a reset
    (both safe from another thread). A sink gets this in ``bind``, never the simulation itself."""

    def __init__(self, mouse_grab: Callable[[float, float], MouseGrab], request_reset: Callable[[], None],
                 pinned: Callable[[], np.ndarray]) -> None:
        self._mouse_grab = mouse_grab
        self._request_reset = request_reset
        self._pinned = pinned

    def pinned(self) -> np.ndarray:
        """``(N,)`` bool: the particles that cannot be pulled (pinned) now."""
        return np.asarray(self._pinned(), dtype=bool)

    def mouse_grab(self, stiffness: float = 50.0, damping: float = 2.0) -> MouseGrab:
        """The simulation's mouse interaction (Witkin's mouse spring; see ``Simulation.mouse_grab``)."""
        return self._mouse_grab(stiffness, damping)

    def request_reset(self) -> None:
        """Ask for a reset to the initial state before the next step."""
        self._request_reset()


class Sink:
    """Base class for recorders and viewers. Subclasses override ``open``, ``write`` and ``close``."""

    #: set True by sinks that need ``Frame.velocities``
    wants_velocities: bool = False
    #: False for sinks that consume a frame's arrays inside ``write()`` and never keep them: when no sink
    #: keeps frames, the simulation hands out views of its state instead of copying it every frame
    keeps_frames: bool = True

    def bind(self, controls: Controls) -> None:
        """Called once before ``open`` with what the sink may do to the simulation; the default does
        nothing."""

    def open(self, scene: SceneInfo) -> None:
        raise NotImplementedError

    def write(self, frame: Frame) -> None:
        raise NotImplementedError

    def points_buffer(self, n: int) -> np.ndarray | None:
        """Optional: an ``(n, 3)`` float32 C-contiguous buffer for the next frame's positions.

        The simulation packs the next frame's ``points32`` straight into the first sink's buffer (no copy)
        and passes that same array as ``frame.points32`` to every sink. Only valid until that ``write()``.
        The default, None, means the sink takes ``frame.points32`` as it comes.
        """
        return None

    def flush(self) -> None:
        """Make everything written so far durable on disk (default: nothing to do)."""

    def close(self) -> None:
        raise NotImplementedError

    def outputs(self) -> list[str]:
        """Paths of files this sink wrote (for the run summary); viewers return []."""
        return []
