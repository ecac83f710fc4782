"""The sink interface: what a simulation hands to a recorder or viewer.

A sink never drives the physics. The simulation calls, in order:

1. ``sink.bind(simulation)`` — optional hook, before anything is recorded (the live viewer uses it to
   take the simulation's ``mouse_grab()`` controls and to reach ``simulation.reset()``);
2. ``sink.open(scene)`` — once, with the static :class:`SceneInfo` (colliders, spring topology, colours,
   radii: logged once, as static data);
3. ``sink.write(frame)`` — every ``every``-th step, with a :class:`Frame`;
4. ``sink.close()`` — always, also when the run raises (``StabilityError``, ``KeyboardInterrupt``), so
   files are finalised and hold every frame written before the failure.

The data types (:class:`SceneInfo`, :class:`Frame`, :class:`ColliderInfo`) live in the leaf module
:mod:`particleviz.frames` and are re-exported here.

Sinks import their third-party library lazily (inside ``open`` or the module that defines them), so a
scene that records nothing never imports rerun, mcap or viser.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..frames import PRIMITIVES, ColliderInfo, Frame, SceneInfo, drawable_colliders

if TYPE_CHECKING:  # pragma: no cover
    from ..simulation import Simulation


class Sink:
    """Base class for recorders and viewers. Subclasses override ``open``, ``write`` and ``close``."""

    #: set True by sinks that need ``Frame.velocities``
    wants_velocities: bool = False
    #: False for sinks that consume a frame's arrays inside ``write()`` and never keep them: when no sink
    #: keeps frames, the simulation hands out views of its state instead of copying it every frame
    keeps_frames: bool = True

    def bind(self, simulation: Simulation) -> None:
        """Called once before ``open``; the default does nothing."""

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


__all__ = ["PRIMITIVES", "ColliderInfo", "Frame", "SceneInfo", "Sink", "drawable_colliders"]
