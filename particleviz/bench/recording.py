"""Benchmark: cost of recording every step, against the cost of one physics step.

For ``N`` particles (default 100 000, 3-D) it times

* one fused numpy symplectic-Euler step on ``(N, 3)`` float64 (``v += h g; x += h v``, in place), and
* ``sink.write(frame)`` of each file sink, amortised over ``frames`` frames including ``open`` and
  ``close`` (so batching, compression and the final flush are all paid for),

and prints one table row per sink: milliseconds per frame and the ratio to one step (target: <= 1)::

    .venv/bin/python -m particleviz.bench.recording [--particles 100000] [--frames 100]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable

import numpy as np

from ..record.base import Frame, SceneInfo, Sink


def symplectic_step_seconds(n: int, repeat: int = 50) -> float:
    """Best wall seconds of one in-place symplectic-Euler step of ``n`` 3-D particles under gravity."""
    rng = np.random.default_rng(0)
    x = rng.random((n, 3))
    v = rng.random((n, 3))
    tmp = np.empty_like(x)
    hg = np.array([0.0, 0.0, -9.81e-3])
    h = 1e-3
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        v += hg
        np.multiply(v, h, out=tmp)
        x += tmp
        best = min(best, time.perf_counter() - t0)
    return best


def projectile_frames(n: int, frames: int, distinct: int = 8) -> list[np.ndarray]:
    """A few ``(n, 3)`` float64 position arrays of a particle cloud in free fall (reused cyclically)."""
    rng = np.random.default_rng(1)
    x0 = rng.normal(size=(n, 3))
    v0 = rng.normal(size=(n, 3))
    g = np.array([0.0, 0.0, -9.81])
    return [x0 + v0 * t + 0.5 * g * t * t for t in np.linspace(0.0, 0.1, min(frames, distinct))]


def time_sink(
    make: Callable[[str], Sink], suffix: str, n: int, frames: int, repeat: int = 1
) -> tuple[float, float]:
    """``(seconds per frame, file MB)`` of ``make(path)`` writing ``frames`` frames (incl. open/close).

    Best of ``repeat`` runs; dirty pages are synced (untimed) before each run so that one sink's
    write-back does not throttle the next one's.
    """
    best = (float("inf"), 0.0)
    for _ in range(repeat):
        os.sync()
        best = min(best, _time_sink_once(make, suffix, n, frames))
    return best


def _time_sink_once(make: Callable[[str], Sink], suffix: str, n: int, frames: int) -> tuple[float, float]:
    positions = projectile_frames(n, frames)
    scene = SceneInfo(name="bench", dim=3)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench" + suffix)
        sink = make(path)
        t0 = time.perf_counter()
        sink.open(scene)
        for k in range(frames):
            sink.write(
                Frame(
                    step=k,
                    time=k * 1e-3,
                    positions=positions[k % len(positions)],
                    kinetic_energy=1.0,
                    potential_energy=2.0,
                    step_seconds=1e-3,
                )
            )
        sink.close()
        dt = time.perf_counter() - t0
        return dt / frames, os.path.getsize(path) / 1e6


def sinks() -> dict[str, tuple[Callable[[str], Sink], str]]:
    from ..record.mcap_sink import McapSink
    from ..record.rerun_sink import RerunSink

    return {
        "RerunSink (send_columns, <=3 MB batches)": (lambda p: RerunSink(p), ".rrd"),
        "RerunSink (send_columns, 32-frame batches)": (
            lambda p: RerunSink(p, batch_frames=32, max_batch_bytes=1 << 30),
            ".rrd",
        ),
        "RerunSink (rr.log per frame)": (lambda p: RerunSink(p, mode="log"), ".rrd"),
        "McapSink (foxglove-sdk, lz4)": (lambda p: McapSink(p), ".mcap"),
        "McapSink (mcap, lz4)": (lambda p: McapSink(p, writer="mcap"), ".mcap"),
        "McapSink (foxglove-sdk, zstd)": (lambda p: McapSink(p, compression="zstd"), ".mcap"),
        "McapSink (foxglove-sdk, none)": (lambda p: McapSink(p, compression="none"), ".mcap"),
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--particles", type=int, default=100_000)
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--repeat", type=int, default=3, help="best of this many runs per sink")
    a = p.parse_args(argv)
    step = symplectic_step_seconds(a.particles)
    for make, suffix in sinks().values():  # warm up: library imports are not a per-frame cost
        time_sink(make, suffix, 100, 3)
    print(f"{a.particles} particles, {a.frames} frames, 3-D, best of {a.repeat}")
    print(f"{'what':44s} {'ms/frame':>9s} {'x step':>7s} {'MB':>8s}")
    print(f"{'numpy symplectic Euler step':44s} {1e3 * step:9.3f} {1.0:7.2f} {'':>8s}")
    for name, (make, suffix) in sinks().items():
        per_frame, mb = time_sink(make, suffix, a.particles, a.frames, a.repeat)
        print(f"{name:44s} {1e3 * per_frame:9.3f} {per_frame / step:7.2f} {mb:8.1f}")


if __name__ == "__main__":
    main()
