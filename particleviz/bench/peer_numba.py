"""The hand-written numba reference of ``particleviz bench peers``: what a careful numba user writes for
the two scenes of :mod:`.peer_scenes`, with no particleviz code in the loop.

- rain: one pass per step over structure-of-arrays ``x``, ``v`` (3, n) and ``inv_m`` (n,), the ground
  plane z = 0 resolved with branch-free selects (the loop vectorises);
- cloth: a CSR gather (each particle sums its own springs, each spring evaluated at both of its ends:
  no scatter, no atomics, a fixed order), then a symplectic-Euler update pass.

The physics is particleviz's, written out for the axis-aligned plane: v += h (g + (-k v)/m);
x += h v; below the plane, x_z = 0 and, if moving into it, v_z' = -k_r v_z (0 below the rest speed),
|v_T| shrinks by mu |dv_z| without reversing, and the step's horizontal drift shrinks with it.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

from . import peer_scenes as sc
from ._jit import serial_and_parallel


def _rain_step(x, v, inv_m, h, g, k, kr, mu, rest):
    for i in prange(x.shape[1]):
        im = inv_m[i]
        v0 = v[0, i]
        v1 = v[1, i]
        v2 = v[2, i]
        v0 = v0 + h * (0.0 + (-k * v0) * im)
        v1 = v1 + h * (0.0 + (-k * v1) * im)
        v2 = v2 + h * (g + (-k * v2) * im)
        x0 = x[0, i] + h * v0
        x1 = x[1, i] + h * v1
        x2 = x[2, i] + h * v2
        hit = x2 < 0.0
        into = hit & (v2 < 0.0)
        bounce = -kr * v2 if -v2 > rest else 0.0
        new_vn = bounce if into else v2
        vt = np.sqrt(v0 * v0 + v1 * v1)
        scale = max(0.0, 1.0 - mu * (new_vn - v2) / vt) if (vt > 0.0) & into else 1.0
        creep = h * (scale - 1.0)
        x[0, i] = x0 + creep * v0
        x[1, i] = x1 + creep * v1
        x[2, i] = 0.0 if hit else x2
        v[0, i] = v0 * scale
        v[1, i] = v1 * scale
        v[2, i] = new_vn


def _cloth_forces(x, v, ptr, nbr, spr, rest, ks, kd, F):
    for i in prange(x.shape[1]):
        xi0 = x[0, i]
        xi1 = x[1, i]
        xi2 = x[2, i]
        vi0 = v[0, i]
        vi1 = v[1, i]
        vi2 = v[2, i]
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for p in range(ptr[i], ptr[i + 1]):
            j = nbr[p]
            d0 = xi0 - x[0, j]
            d1 = xi1 - x[1, j]
            d2 = xi2 - x[2, j]
            l2 = d0 * d0 + d1 * d1 + d2 * d2
            length = np.sqrt(l2)
            dvdx = (vi0 - v[0, j]) * d0 + (vi1 - v[1, j]) * d1 + (vi2 - v[2, j]) * d2
            s = -(ks * (length - rest[spr[p]]) * length + kd * dvdx) / l2
            a0 += s * d0
            a1 += s * d1
            a2 += s * d2
        F[0, i] = a0
        F[1, i] = a1
        F[2, i] = a2


def _cloth_update(x, v, F, free, inv_m, g, h):
    for i in prange(x.shape[1]):
        moving = free[i] > 0.0
        v0 = v[0, i] + h * (0.0 + F[0, i] * inv_m)
        v1 = v[1, i] + h * (0.0 + F[1, i] * inv_m)
        v2 = v[2, i] + h * (g + F[2, i] * inv_m)
        if moving:
            v[0, i] = v0
            v[1, i] = v1
            v[2, i] = v2
            x[0, i] += h * v0
            x[1, i] += h * v1
            x[2, i] += h * v2


_SERIAL, _PARALLEL = {}, {}
for _f in (_rain_step, _cloth_forces, _cloth_update):
    _SERIAL[_f.__name__], _PARALLEL[_f.__name__] = serial_and_parallel(_f)


def _kernels(threads: int) -> dict:
    numba.set_num_threads(threads)
    return _PARALLEL if threads > 1 else _SERIAL


class NumbaRain:
    """Scene A in hand-written numba; ``threads`` 1 runs the serial compile, more the parallel one."""

    name = "hand-written numba"
    max_threads = None

    def __init__(self, threads: int) -> None:
        self.step_fn = _kernels(threads)["_rain_step"]

    def load(self, state: sc.RainState) -> None:
        self.x = np.array(state.x, dtype=np.float64)  # a copy: the state stays the initial one
        self.v = np.array(state.v, dtype=np.float64)
        self.inv_m = 1.0 / state.m

    def warm(self) -> None:
        """Nothing: the setup is all in :meth:`load`."""

    def run(self, steps: int) -> None:
        for _ in range(steps):
            self.step_fn(self.x, self.v, self.inv_m, sc.RAIN_DT, sc.GRAVITY, sc.DRAG, sc.RESTITUTION,
                         sc.FRICTION, sc.REST_SPEED)

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        return self.x.copy(), self.v.copy()


class NumbaCloth:
    """The cloth in hand-written numba: CSR gather, then the update pass."""

    name = "hand-written numba"
    max_threads = None

    def __init__(self, threads: int) -> None:
        k = _kernels(threads)
        self.forces, self.update = k["_cloth_forces"], k["_cloth_update"]

    def load(self, state: sc.ClothState) -> None:
        self.x = state.x.copy()
        self.v = state.v.copy()
        self.F = np.zeros_like(self.x)
        self.ptr, self.nbr, self.spr = sc.csr(state.n, state.pairs)
        self.rest = state.rest.copy()
        self.free = state.free

    def warm(self) -> None:
        """Nothing: the setup is all in :meth:`load`."""

    def run(self, steps: int) -> None:
        for _ in range(steps):
            self.forces(self.x, self.v, self.ptr, self.nbr, self.spr, self.rest, sc.CLOTH_KS, sc.CLOTH_KD,
                        self.F)
            self.update(self.x, self.v, self.F, self.free, 1.0 / sc.CLOTH_MASS, sc.GRAVITY, sc.CLOTH_DT)

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        return self.x.copy(), self.v.copy()
