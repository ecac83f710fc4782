"""The frames a run hands its sinks, built from the system's state (one pass; copies only for sinks that
keep frames)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from .sink import Frame, Sink

if TYPE_CHECKING:  # pragma: no cover
    from .system import ParticleSystem


def read_only(view: np.ndarray) -> np.ndarray:
    """A read-only view of ``view``."""
    out = view.view()
    out.flags.writeable = False
    return out


def _c_copy(a: np.ndarray) -> np.ndarray:
    return a.copy()  # C order, as np.copy's order="K" would not give for the (N, dim) transposed views


class FrameSource:
    """Builds :class:`~particleviz.sink.Frame` objects of ``system`` for a set of sinks.

    The float32 positions are packed in the same pass as the energies (``system.frame_state``), straight
    into the first sink's own buffer when it offers one (``Sink.points_buffer``); the float64 arrays are
    read-only views of the state unless a sink keeps frames (``Sink.keeps_frames``); the spring topology
    is sent again only when it changed (particles removed with their springs).
    """

    def __init__(self, system: ParticleSystem) -> None:
        self.system = system
        self._points32 = np.zeros((0, 3), np.float32)  # float32 positions of the frame, reused
        self._spring_count = -1

    def segment_sets(self) -> list[np.ndarray]:
        """What forces and constraints (rods) draw as lines, one ``(M, 2)`` array each."""
        owners = [*self.system.forces, *self.system.constraints]
        return [seg for seg in (o.segments() for o in owners) if seg is not None]

    def spring_pairs(self) -> np.ndarray:
        """``(M, 2)`` all springs and rods of the system, for drawing."""
        sets = self.segment_sets()
        return np.concatenate(sets) if sets else np.zeros((0, 2), dtype=np.int64)

    def opened(self, springs: int) -> None:
        """The sinks were opened with a scene of ``springs`` segments."""
        self._spring_count = springs

    def _points_buffer(self, sinks: Sequence[Sink], n: int) -> np.ndarray:
        for sink in sinks:  # a sink may offer its own buffer: then nothing is copied for it
            points32 = sink.points_buffer(n)
            if points32 is not None:
                if (points32.shape != (n, 3) or points32.dtype != np.float32
                        or not points32.flags.c_contiguous):
                    raise ValueError(f"{type(sink).__name__}.points_buffer({n}) must return an ({n}, 3) "
                                     f"C-contiguous float32 array, got {points32.dtype} {points32.shape}")
                return points32
        if len(self._points32) < n:
            self._points32 = np.empty((max(n, self.system.capacity), 3), np.float32)
        return self._points32[:n]

    def frame(self, sinks: Sequence[Sink], step: int, step_seconds: float) -> Frame:
        """The frame of the state now, after ``step`` steps of which the last took ``step_seconds``."""
        system = self.system
        want_v = any(s.wants_velocities for s in sinks)
        copy = any(s.keeps_frames for s in sinks)
        springs = None
        count = sum(len(seg) for seg in self.segment_sets())
        if count != self._spring_count:  # the topology changed (particles removed with their springs)
            springs = self.spring_pairs()
            self._spring_count = count
        points32 = self._points_buffer(sinks, system.n)
        kinetic, potential = system.frame_state(points32)
        keep = _c_copy if copy else read_only  # copies for sinks that keep frames, else read-only views
        positions = keep(system.positions)
        velocities = keep(system.velocities) if want_v else None
        points32 = keep(points32)
        return Frame(step=step, time=system.time, positions=positions, velocities=velocities,
                     kinetic_energy=kinetic, potential_energy=potential, step_seconds=step_seconds,
                     springs=springs, points32=points32)
