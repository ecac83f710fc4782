"""Interaction with a running simulation: Witkin's mouse spring, owned by the simulation's controls.

A viewer (``ViserSink``) only turns clicks and drags into calls of :class:`MouseGrab`; the force itself
belongs to the simulation (``Simulation.mouse_grab()``), so a sink never adds physics of its own.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from .forces import MouseSpring
from .validation import as_real

if TYPE_CHECKING:  # pragma: no cover
    from .simulation import Simulation


class MouseGrab:
    """Grab one particle with Witkin's mouse spring, move the spring's anchor, let go.

    Args:
        simulation: the simulation whose system gets the :class:`~particleviz.forces.MouseSpring`.
        stiffness, damping: the spring's constants (N/m, N s/m). At each grab they are capped to
            0.25 m/dt^2 and 0.5 m/dt for the grabbed particle's mass m, so explicit integrators stay
            stable (omega dt <= 0.5); implicit Euler takes them as given.
    """

    def __init__(self, simulation: Simulation, stiffness: float = 50.0, damping: float = 2.0) -> None:
        self.simulation = simulation
        self.stiffness = as_real(stiffness, "stiffness", nonnegative=True)
        self.damping = as_real(damping, "damping", nonnegative=True)
        self.spring = MouseSpring(stiffness=self.stiffness, damping=self.damping)
        simulation.system.add_force(self.spring)

    @property
    def grabbed(self) -> int | None:
        """Index of the particle held, or None."""
        return self.spring.grabbed

    @property
    def anchor(self) -> np.ndarray | None:
        """The anchor ``(dim,)`` in metres, or None."""
        return self.spring.anchor

    def grab(self, index: int, anchor: Any) -> None:
        """Attach particle ``index`` to the spring with its anchor at ``anchor`` ``(dim,)`` m."""
        self._tune(int(index))
        self.spring.grab(int(index), anchor)

    def move(self, anchor: Any) -> None:
        """Move the anchor to ``anchor`` ``(dim,)`` m."""
        self.spring.move(anchor)

    def release(self) -> None:
        """Let go (nothing happens when nothing is held)."""
        if self.spring.grabbed is not None:
            self.spring.release()

    def _tune(self, index: int) -> None:
        sim = self.simulation
        spring = self.spring
        spring.stiffness, spring.damping = self.stiffness, self.damping
        if sim.integrator.name.startswith("implicit"):
            return  # implicit steps are stable at the full constants (measured on the cloth scene)
        m, dt = float(sim.system.masses[index]), float(sim.dt)
        if m > 0 and dt > 0:
            spring.stiffness = min(self.stiffness, 0.25 * m / dt**2)
            spring.damping = min(self.damping, 0.5 * m / dt)
