"""Exceptions raised by particleviz."""

from __future__ import annotations

import numpy as np


class StabilityError(RuntimeError):
    """The simulation state became non-finite (NaN or inf).

    Attributes:
        step: the step number whose result was non-finite (1 = the first step taken).
        time: simulated time in seconds at the start of that step.
        particles: indices of the offending particles (at most the first 20 are named in the message).
    """

    def __init__(self, step: int, time: float, particles: np.ndarray, hint: str = "") -> None:
        self.step = int(step)
        self.time = float(time)
        self.particles = np.asarray(particles, dtype=np.int64)
        shown = ", ".join(str(int(i)) for i in self.particles[:20])
        more = f" (+{len(self.particles) - 20} more)" if len(self.particles) > 20 else ""
        msg = (
            f"state became non-finite at step {self.step} (t = {self.time:.6g} s) "
            f"in {len(self.particles)} particle(s): {shown}{more}"
        )
        if hint:
            msg += f"; {hint}"
        super().__init__(msg)
