"""Warp kernels of :mod:`.peer_warp` (a module of its own: Warp reads the annotations at import, so no
``from __future__ import annotations`` here, and importing it needs ``warp-lang``)."""

import warp as wp


@wp.kernel
def rain_step(x: wp.array(dtype=wp.vec3d), v: wp.array(dtype=wp.vec3d), inv_m: wp.array(dtype=wp.float64),
              h: wp.float64, g: wp.vec3d, k: wp.float64, kr: wp.float64, mu: wp.float64, rest: wp.float64):
    i = wp.tid()
    zero = wp.float64(0.0)
    one = wp.float64(1.0)
    im = inv_m[i]
    vi = v[i]
    vi = vi + h * (g + (-k * vi) * im)
    xi = x[i] + h * vi
    if xi[2] < zero:
        vn = vi[2]
        if vn < zero:
            new_vn = zero
            if -vn > rest:
                new_vn = -kr * vn
            vt = wp.sqrt(vi[0] * vi[0] + vi[1] * vi[1])
            scale = one
            if vt > zero:
                scale = wp.max(zero, one - mu * (new_vn - vn) / vt)
            creep = h * (scale - one)
            xi = wp.vec3d(xi[0] + creep * vi[0], xi[1] + creep * vi[1], xi[2])
            vi = wp.vec3d(vi[0] * scale, vi[1] * scale, new_vn)
        xi = wp.vec3d(xi[0], xi[1], zero)
    x[i] = xi
    v[i] = vi

@wp.kernel
def spring_forces(x: wp.array(dtype=wp.vec3d), v: wp.array(dtype=wp.vec3d), si: wp.array(dtype=wp.int32),
                  sj: wp.array(dtype=wp.int32), rest: wp.array(dtype=wp.float64), ks: wp.float64,
                  kd: wp.float64, f: wp.array(dtype=wp.vec3d)):
    s = wp.tid()
    a = si[s]
    b = sj[s]
    d = x[a] - x[b]
    l2 = wp.dot(d, d)
    length = wp.sqrt(l2)
    c = -(ks * (length - rest[s]) * length + kd * wp.dot(v[a] - v[b], d)) / l2
    wp.atomic_add(f, a, c * d)
    wp.atomic_sub(f, b, c * d)

@wp.kernel
def cloth_update(x: wp.array(dtype=wp.vec3d), v: wp.array(dtype=wp.vec3d), f: wp.array(dtype=wp.vec3d),
                 free: wp.array(dtype=wp.int32), g: wp.vec3d, im: wp.float64, h: wp.float64):
    i = wp.tid()
    if free[i] != 0:
        vi = v[i] + h * (g + f[i] * im)
        v[i] = vi
        x[i] = x[i] + h * vi
