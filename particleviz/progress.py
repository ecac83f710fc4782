"""A minimal progress bar on stderr for long runs (``Simulation.run(progress=True)``)."""

from __future__ import annotations

import sys
import time as _time


class Progress:
    """Steps done of ``total``, with the rate in steps per second, redrawn at most every 0.2 s."""

    def __init__(self, total: int) -> None:
        self.total = max(total, 1)
        self.t0 = _time.perf_counter()
        self.last = 0.0

    def update(self, k: int) -> None:
        """``k`` steps are done."""
        now = _time.perf_counter()
        if now - self.last < 0.2 and k < self.total:
            return
        self.last = now
        frac = k / self.total
        width = 30
        filled = int(width * frac)
        rate = k / max(now - self.t0, 1e-9)
        sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {k}/{self.total} steps "
                         f"{rate:,.0f} steps/s")
        sys.stderr.flush()

    def close(self) -> None:
        """End the bar's line."""
        sys.stderr.write("\n")
        sys.stderr.flush()
