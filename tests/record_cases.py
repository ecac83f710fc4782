"""Synthetic scenes and frames shared by the recording tests (no physics needed)."""

from __future__ import annotations

import numpy as np

from particleviz.record.base import ColliderInfo, Frame, SceneInfo

G = 9.81


def scene(dim: int = 3, springs: bool = True, colliders: bool = True, name: str = "synthetic") -> SceneInfo:
    z = (0.0,) * dim
    up = (0.0,) * (dim - 1) + (1.0,)
    cols = [
        ColliderInfo("plane", {"point": z, "normal": up}),
        ColliderInfo("sphere", {"center": (0.5,) * dim, "radius": 0.25, "inside": False}),
        ColliderInfo("box", {"lower": (-2.0,) * dim, "upper": (2.0,) * dim, "inside": True}),
    ]
    pairs = np.array([[0, 1], [1, 2], [2, 0]]) if springs else np.zeros((0, 2), np.int64)
    return SceneInfo(
        name=name,
        dim=dim,
        springs=pairs,
        colliders=cols if colliders else [],
        radius=0.03,
        dt=1e-3,
        every=2,
        extra={"integrator": "symplectic_euler", "seed": 7},
    )


def record(sink, scene: SceneInfo, frames: list[Frame]):
    """Open ``sink`` on ``scene``, write ``frames``, close it; returns the sink."""
    sink.open(scene)
    for f in frames:
        sink.write(f)
    sink.close()
    return sink


def projectile(n: int, t: float, dim: int) -> np.ndarray:
    """Analytic free-fall positions of ``n`` particles launched from a line, at time ``t``."""
    i = np.arange(n, dtype=np.float64)
    x0 = np.zeros((n, dim))
    x0[:, 0] = 0.1 * i
    v0 = np.zeros((n, dim))
    v0[:, 0] = 1.0 + 0.01 * i
    v0[:, -1] = 3.0
    g = np.zeros(dim)
    g[-1] = -G
    return x0 + v0 * t + 0.5 * g * t * t


def frames(count: int, dim: int = 3, varying: bool = True, dt: float = 1e-3, every: int = 2) -> list[Frame]:
    """``count`` frames, steps 0, every, 2 every, ...; the particle count varies when ``varying``."""
    out = []
    for k in range(count):
        step = k * every
        t = step * dt
        n = 5 + (k % 4) * 3 if varying else 8
        out.append(
            Frame(
                step=step,
                time=t,
                positions=projectile(n, t, dim),
                kinetic_energy=1.0 + k,
                potential_energy=-0.5 * k,
                step_seconds=1e-4 * (k + 1),
            )
        )
    return out


def write_until_failure(sink, dim: int = 3, count: int = 10, fail_at: int = 7) -> list[Frame]:
    """Open ``sink``, write frames until an exception at frame ``fail_at``, close it in ``finally``
    (as ``Simulation.run`` does); re-raises the ``RuntimeError("boom")``. Returns all the frames made."""
    sink.open(scene(dim))
    made = frames(count)
    try:
        for k, f in enumerate(made):
            if k == fail_at:
                raise RuntimeError("boom")
            sink.write(f)
    finally:
        sink.close()
    return made


def assert_frames_equal(got: list[Frame], want: list[Frame], *, time_tol: float = 0.0) -> None:
    assert [f.step for f in got] == [f.step for f in want]
    np.testing.assert_allclose([f.time for f in got], [f.time for f in want], rtol=0, atol=time_tol)
    for g, w in zip(got, want, strict=True):
        assert g.positions.shape == w.positions.shape
        np.testing.assert_array_equal(g.positions, w.positions.astype(np.float32).astype(np.float64))
        assert g.kinetic_energy == w.kinetic_energy
        assert g.potential_energy == w.potential_energy
        np.testing.assert_allclose(g.step_seconds, w.step_seconds, rtol=1e-12)


def assert_scene_equal(got: SceneInfo, want: SceneInfo) -> None:
    assert got.name == want.name and got.dim == want.dim
    np.testing.assert_array_equal(got.springs, np.asarray(want.springs).reshape(-1, 2))
    assert [c.kind for c in got.colliders] == [c.kind for c in want.colliders]
    for g, w in zip(got.colliders, want.colliders, strict=True):
        for key, value in w.params.items():
            np.testing.assert_allclose(np.asarray(g.params[key], dtype=float), np.asarray(value, dtype=float))
    assert got.radius == want.radius and tuple(got.color) == tuple(want.color)
    assert got.dt == want.dt and got.every == want.every and got.extra == want.extra


CRASH_CHILD = r"""
import sys, time
sys.path[:0] = [{root!r}, {tests!r}]
import record_cases as rc
from particleviz.record.{module} import {cls}
sink = {cls}({path!r}, flush_seconds=0.1{sink_args})
sink.open(rc.scene(3, springs={springs}))
last = -1
for k in range(100000):
    sink.write(rc.frames(1)[0].__class__(step=k, time=k * 1e-3, positions=rc.projectile(50, k * 1e-3, 3),
                                           kinetic_energy=float(k)))
    if sink.frames_flushed != last:
        last = sink.frames_flushed
        print(last, flush=True)
    time.sleep(0.005)
"""


def crash_run(module: str, cls: str, path: str, min_flushed: int = 30, timeout: float = 30.0,
              sink_args: str = "", springs: bool = True) -> int:
    """Run a child writing frames through ``cls`` and SIGKILL it once ``min_flushed`` frames are flushed.

    ``sink_args`` is appended to the sink's constructor call (e.g. ``", writer='stream'"``).

    Returns the child's last reported ``frames_flushed`` (frames that must survive the kill).
    """
    import os
    import signal
    import subprocess
    import sys
    import time

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    code = CRASH_CHILD.format(root=root, tests=os.path.join(root, "tests"), module=module, cls=cls, path=path,
                              sink_args=sink_args, springs=springs)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    last, deadline = 0, time.monotonic() + timeout
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            last = int(line)
            if last >= min_flushed or time.monotonic() > deadline:
                break
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    assert last >= min_flushed, f"child reported only {last} flushed frames"
    return last
