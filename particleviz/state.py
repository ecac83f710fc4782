"""ParticleState: a copy of the arrays of a particle system that change as it runs (what a reset restores)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ParticleState:
    """The live part of a :class:`~particleviz.system.ParticleSystem`'s state, copied.

    Attributes:
        y: ``(2, dim, n)`` positions (m, ``y[0]``) and velocities (m/s, ``y[1]``).
        mass: ``(n,)`` kg. free: ``(n,)`` 1.0 for a moving particle, 0.0 for a pinned one.
        death: ``(n,)`` simulated time (s) at which each particle expires (inf: never).
        time: simulated time (s).
    """

    y: np.ndarray
    mass: np.ndarray
    free: np.ndarray
    death: np.ndarray
    time: float

    @property
    def n(self) -> int:
        """Number of particles."""
        return int(self.y.shape[2])

    def copy(self) -> ParticleState:
        """An independent copy (the arrays are copied)."""
        return ParticleState(self.y.copy(), self.mass.copy(), self.free.copy(), self.death.copy(), self.time)
