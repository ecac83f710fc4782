"""What a simulation hands to sinks: the static scene description and the per-frame data (a leaf module).

:class:`ColliderInfo` (a collider as a drawing primitive), :class:`SceneInfo` (what a sink logs once) and
:class:`Frame` (one recorded step). Nothing here imports the rest of particleviz, so colliders, the
simulation and every sink can use these types without importing each other.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np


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
            None: viewers use the colliders and the first frame.
        has_potential: False when no force of the scene reports a potential energy (then recorders
            plot no potential and no total, which would repeat the kinetic energy).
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
