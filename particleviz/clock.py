"""The simulation clock and the one place a non-finite state becomes a :class:`StabilityError`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import StabilityError


@dataclass(frozen=True)
class Clock:
    """Simulated time as ``origin + (step - origin_step) * dt``, not a running sum, so it has no
    accumulated round-off; re-based (a new clock) whenever dt changes.

    Attributes:
        origin: time (s) at step ``origin_step``. origin_step: the step count there. dt: step (s).
    """

    origin: float
    origin_step: int
    dt: float

    def time(self, step: int) -> float:
        """Simulated time (s) after ``step`` steps."""
        return self.origin + (step - self.origin_step) * self.dt


def stability_error(step: int, t: float, y: np.ndarray, dt: float) -> StabilityError:
    """The error for a state ``y`` ``(2, dim, n)`` that became non-finite in step ``step`` (started at
    ``t`` seconds, of ``dt`` seconds): it names the step, the time and the particles, with the usual
    advice."""
    idx = np.flatnonzero(~np.all(np.isfinite(y), axis=(0, 1)))
    return StabilityError(step, t, idx, hint=f"try a smaller dt than {dt:g} s or integrator='implicit_euler'")
