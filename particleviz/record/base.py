"""The sink interface: what a simulation hands to a recorder or viewer (re-exported from
:mod:`particleviz.sink`, the leaf module the simulation imports, so the core never imports this package).

A sink never drives the physics. The simulation calls, in order:

1. ``sink.bind(controls)`` — optional hook, before anything is recorded, with the simulation's
   :class:`~particleviz.sink.Controls` (the live viewer takes ``mouse_grab()`` and ``request_reset()``);
2. ``sink.open(scene)`` — once, with the static :class:`SceneInfo` (colliders, spring topology, colours,
   radii: logged once, as static data);
3. ``sink.write(frame)`` — every ``every``-th step, with a :class:`Frame`;
4. ``sink.close()`` — always, also when the run raises (``StabilityError``, ``KeyboardInterrupt``), so
   files are finalised and hold every frame written before the failure.

The data types (:class:`SceneInfo`, :class:`Frame`, :class:`ColliderInfo`) and :class:`Sink` live in the
leaf module :mod:`particleviz.sink` and are re-exported here.

Sinks import their third-party library lazily (inside ``open`` or the module that defines them), so a
scene that records nothing never imports rerun, mcap or viser.
"""

from __future__ import annotations

from ..sink import PRIMITIVES, ColliderInfo, Controls, Frame, SceneInfo, Sink, drawable_colliders

__all__ = ["PRIMITIVES", "ColliderInfo", "Controls", "Frame", "SceneInfo", "Sink", "drawable_colliders"]
