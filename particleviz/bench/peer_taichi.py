"""Taichi (CPU, float64) versions of the two scenes of :mod:`.peer_scenes`, written as a Taichi user
writes them: ``ti.Vector.field`` state, one kernel per step, the plane response with ``if``; the cloth
per spring with atomic adds into a force field (Taichi's ``mass_spring`` examples), then an update loop.

Needs ``pip install taichi`` (``particleviz[peers]``). Call :func:`init` once per process, before any
other use: Taichi fixes its thread count (``cpu_max_num_threads``) there.
"""

# no `from __future__ import annotations`: Taichi reads the kernels' annotations as objects
from typing import Any

import numpy as np

from . import peer_scenes as sc

_ti = None


def init(threads: int):
    """Import and initialise Taichi on the CPU with float64 and ``threads`` threads; returns the module."""
    global _ti
    import taichi as ti

    ti.init(arch=ti.cpu, default_fp=ti.f64, cpu_max_num_threads=int(threads), log_level=ti.WARN)
    _ti = ti
    return ti


def version() -> str:
    import taichi as ti

    return ".".join(map(str, ti.__version__))


class TaichiRain:
    name = "Taichi"
    max_threads = None
    x: Any  # a Taichi field, made by load()

    def __init__(self, threads: int) -> None:
        self.threads = threads
        self.ti = _ti or init(threads)

    def load(self, state: sc.RainState) -> None:
        ti = self.ti
        n = state.n
        if not hasattr(self, "x") or self.x.shape[0] != n:
            self.x = ti.Vector.field(3, ti.f64, n)
            self.v = ti.Vector.field(3, ti.f64, n)
            self.inv_m = ti.field(ti.f64, n)
            self.step = _rain_kernel(ti, self.x, self.v, self.inv_m)
        self.x.from_numpy(np.ascontiguousarray(state.x.T))
        self.v.from_numpy(np.ascontiguousarray(state.v.T))
        self.inv_m.from_numpy(1.0 / state.m)

    def warm(self) -> None:
        """Nothing: the setup is all in :meth:`load`."""

    def run(self, steps: int) -> None:
        for _ in range(steps):
            self.step(sc.RAIN_DT, sc.GRAVITY, sc.DRAG, sc.RESTITUTION, sc.FRICTION, sc.REST_SPEED)
        self.ti.sync()

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        return self.x.to_numpy().T.copy(), self.v.to_numpy().T.copy()


def _rain_kernel(ti, x, v, inv_m):
    @ti.kernel
    # Taichi's kernel annotations are its own type objects (of the module passed in), not Python types
    def step(h: ti.f64, g: ti.f64, k: ti.f64, kr: ti.f64, mu: ti.f64, rest: ti.f64):  # type: ignore[name-defined]
        for i in x:
            im = inv_m[i]
            vi = v[i]
            vi = vi + h * (ti.Vector([0.0, 0.0, g]) + (-k * vi) * im)
            xi = x[i] + h * vi
            if xi[2] < 0.0:
                vn = vi[2]
                if vn < 0.0:
                    new_vn = 0.0
                    if -vn > rest:
                        new_vn = -kr * vn
                    vt = ti.sqrt(vi[0] * vi[0] + vi[1] * vi[1])
                    scale = 1.0
                    if vt > 0.0:
                        scale = ti.max(0.0, 1.0 - mu * (new_vn - vn) / vt)
                    creep = h * (scale - 1.0)
                    xi[0] += creep * vi[0]
                    xi[1] += creep * vi[1]
                    vi = ti.Vector([vi[0] * scale, vi[1] * scale, new_vn])
                xi[2] = 0.0
            x[i] = xi
            v[i] = vi

    return step


class TaichiCloth:
    name = "Taichi"
    max_threads = None
    x: Any  # a Taichi field, made by load()

    def __init__(self, threads: int) -> None:
        self.threads = threads
        self.ti = _ti or init(threads)

    def load(self, state: sc.ClothState) -> None:
        ti = self.ti
        n, m = state.n, state.springs
        if not hasattr(self, "x") or self.x.shape[0] != n:
            self.x = ti.Vector.field(3, ti.f64, n)
            self.v = ti.Vector.field(3, ti.f64, n)
            self.f = ti.Vector.field(3, ti.f64, n)
            self.free = ti.field(ti.i32, n)
            self.si = ti.field(ti.i32, m)
            self.sj = ti.field(ti.i32, m)
            self.rest = ti.field(ti.f64, m)
            self.step = _cloth_kernel(ti, self.x, self.v, self.f, self.free, self.si, self.sj, self.rest)
        self.x.from_numpy(np.ascontiguousarray(state.x.T))
        self.v.from_numpy(np.ascontiguousarray(state.v.T))
        self.free.from_numpy(state.free.astype(np.int32))
        self.si.from_numpy(state.pairs[:, 0].astype(np.int32))
        self.sj.from_numpy(state.pairs[:, 1].astype(np.int32))
        self.rest.from_numpy(state.rest)

    def warm(self) -> None:
        """Nothing: the setup is all in :meth:`load`."""

    def run(self, steps: int) -> None:
        for _ in range(steps):
            self.step(sc.CLOTH_DT, sc.GRAVITY, sc.CLOTH_KS, sc.CLOTH_KD, 1.0 / sc.CLOTH_MASS)
        self.ti.sync()

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        return self.x.to_numpy().T.copy(), self.v.to_numpy().T.copy()


def _cloth_kernel(ti, x, v, f, free, si, sj, rest):
    @ti.kernel
    # Taichi's kernel annotations are its own type objects (of the module passed in), not Python types
    def step(h: ti.f64, g: ti.f64, ks: ti.f64, kd: ti.f64, im: ti.f64):  # type: ignore[name-defined]
        for i in f:
            f[i] = ti.Vector([0.0, 0.0, 0.0])
        for s in si:
            a = si[s]
            b = sj[s]
            d = x[a] - x[b]
            l2 = d.dot(d)
            length = ti.sqrt(l2)
            c = -(ks * (length - rest[s]) * length + kd * (v[a] - v[b]).dot(d)) / l2
            f[a] += c * d
            f[b] -= c * d
        for i in x:
            if free[i] != 0:
                vi = v[i] + h * (ti.Vector([0.0, 0.0, g]) + f[i] * im)
                v[i] = vi
                x[i] = x[i] + h * vi

    return step
