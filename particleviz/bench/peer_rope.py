"""The hand-written numba rope of ``particleviz bench small``: what a careful numba user writes for the
rope scene under RK4, to measure particleviz's compiled run against.

The same physics as ``particleviz.scenes.rope`` (``links`` damped link springs and the softer springs
over two links, gravity, viscous drag, the first particle fixed) in one ``njit`` loop over the steps:
classic RK4 on ``(3, n)`` arrays, every force in one pass per stage, then the ground plane as a
projection: a particle below it is put back on it, its normal velocity reversed with the restitution
and its tangential velocity reduced by Coulomb friction (the impulse bound ``mu`` times the normal
impulse). That last part is what such a loop does, not particleviz's contact (impacts located in time,
sustained contact), so the two agree before the rope reaches the ground and differ after.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._jit import JIT


@njit(**JIT)
def _accelerations(x, v, inv_m, si, sj, rest, ks, kd, g, drag, a):
    """``a`` (3, n) m/s^2: springs, gravity and drag at ``(x, v)``; zero on fixed particles
    (``inv_m`` 0)."""
    n = x.shape[1]
    for i in range(n):
        for d in range(3):
            a[d, i] = -drag * v[d, i]
    for s in range(si.shape[0]):
        p, q = si[s], sj[s]
        d0, d1, d2 = x[0, p] - x[0, q], x[1, p] - x[1, q], x[2, p] - x[2, q]
        length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        dv = (v[0, p] - v[0, q]) * d0 + (v[1, p] - v[1, q]) * d1 + (v[2, p] - v[2, q]) * d2
        c = -(ks[s] * (length - rest[s]) + kd[s] * dv / length) / length
        a[0, p] += c * d0
        a[1, p] += c * d1
        a[2, p] += c * d2
        a[0, q] -= c * d0
        a[1, q] -= c * d1
        a[2, q] -= c * d2
    for i in range(n):
        for d in range(3):
            a[d, i] = a[d, i] * inv_m[i] + (g[d] if inv_m[i] > 0.0 else 0.0)


@njit(**JIT)
def _stage(x, v, kx, kv, c, xs, vs):
    """An RK4 stage's state: ``xs = x + c kx``, ``vs = v + c kv`` (3, n)."""
    for i in range(x.shape[1]):
        for d in range(3):
            xs[d, i] = x[d, i] + c * kx[d, i]
            vs[d, i] = v[d, i] + c * kv[d, i]


@njit(**JIT)
def rope_rk4(x, v, inv_m, si, sj, rest, ks, kd, g, drag, restitution, friction, h, steps):
    """``steps`` RK4 steps of ``h`` s on the rope, in place on ``x``, ``v`` (3, n)."""
    n = x.shape[1]
    k1x, k1v = np.empty((3, n)), np.empty((3, n))
    k2x, k2v = np.empty((3, n)), np.empty((3, n))
    k3x, k3v = np.empty((3, n)), np.empty((3, n))
    k4x, k4v = np.empty((3, n)), np.empty((3, n))
    xs, vs = np.empty((3, n)), np.empty((3, n))
    for _ in range(steps):
        k1x[:] = v
        _accelerations(x, v, inv_m, si, sj, rest, ks, kd, g, drag, k1v)
        _stage(x, v, k1x, k1v, 0.5 * h, xs, vs)
        k2x[:] = vs
        _accelerations(xs, vs, inv_m, si, sj, rest, ks, kd, g, drag, k2v)
        _stage(x, v, k2x, k2v, 0.5 * h, xs, vs)
        k3x[:] = vs
        _accelerations(xs, vs, inv_m, si, sj, rest, ks, kd, g, drag, k3v)
        _stage(x, v, k3x, k3v, h, xs, vs)
        k4x[:] = vs
        _accelerations(xs, vs, inv_m, si, sj, rest, ks, kd, g, drag, k4v)
        for i in range(n):
            if inv_m[i] == 0.0:
                continue
            for d in range(3):
                x[d, i] += h / 6.0 * (k1x[d, i] + 2.0 * k2x[d, i] + 2.0 * k3x[d, i] + k4x[d, i])
                v[d, i] += h / 6.0 * (k1v[d, i] + 2.0 * k2v[d, i] + 2.0 * k3v[d, i] + k4v[d, i])
            if x[2, i] < 0.0:  # the ground plane z = 0
                x[2, i] = 0.0
                vn = v[2, i]
                if vn < 0.0:
                    v[2, i] = -restitution * vn
                    bound = friction * (1.0 + restitution) * -vn
                    vt = np.sqrt(v[0, i] * v[0, i] + v[1, i] * v[1, i])
                    scale = 0.0 if vt <= bound else 1.0 - bound / vt
                    v[0, i] *= scale
                    v[1, i] *= scale


def rope_arrays(links: int = 20, ks: float = 2000.0, kd: float = 0.5) -> dict:
    """The rope scene's state and parameters as the loop's arrays (see ``particleviz.scenes.rope``)."""
    n = links + 1
    x = np.zeros((3, n))
    x[0] = np.linspace(0.0, 2.0, n)
    x[2] = 2.2
    inv_m = np.full(n, 1.0 / 0.05)
    inv_m[0] = 0.0
    idx = np.arange(n)
    si = np.concatenate([idx[:-1], idx[:-2]]).astype(np.int64)
    sj = np.concatenate([idx[1:], idx[2:]]).astype(np.int64)
    rest = np.abs(x[0, si] - x[0, sj])
    stiff = np.concatenate([np.full(links, ks), np.full(links - 1, 5.0)])
    damp = np.concatenate([np.full(links, kd), np.full(links - 1, 0.05)])
    return {"x": x, "v": np.zeros((3, n)), "inv_m": inv_m, "si": si, "sj": sj, "rest": rest, "ks": stiff,
            "kd": damp, "g": np.array([0.0, 0.0, -9.81]), "drag": 0.003, "restitution": 0.1,
            "friction": 0.6}


def run(arrays: dict, h: float, steps: int) -> None:
    """``steps`` steps of the loop on ``arrays`` (from :func:`rope_arrays`), in place."""
    a = arrays
    rope_rk4(a["x"], a["v"], a["inv_m"], a["si"], a["sj"], a["rest"], a["ks"], a["kd"], a["g"], a["drag"],
             a["restitution"], a["friction"], h, steps)
