"""Compiled contact kernels for the curved and box colliders (spheres, solid boxes).

One loop over particles, one branch per case, so the rules read as the notes state them:

- **A new impact**: the particle starts the step clearly on the allowed side (further than ``tol`` from
  the surface) and its path from ``Xprev`` to ``X`` reaches the surface at fraction ``s`` of the step
  (continuous detection: no tunnelling at any speed). The contact point is that entry point; restitution
  ``k_r`` applies to its normal velocity.
- **Sustained contact**: the particle starts the step on the surface (within ``tol``) or on the wrong
  side. The contact point is the closest surface point to where the step started; there is no bounce
  (``k_r = 0``): a particle sliding or resting on a surface is not impacting it.

Either way the particle is in contact with the surface's tangent plane at the contact point, exactly as
with a :class:`~particleviz.colliders.Plane`: the part of the step's displacement that goes into the
surface is removed (the end point is projected onto that plane, so the tangential motion of the whole
step is kept and the particle slides), and the velocity response is the notes' normal/tangential split
with Coulomb friction (``|v_T|`` shrinks by ``mu |dv_N|``, never reverses). On a concave surface (inside
a spherical container) the tangent plane lies outside the allowed region, so the end point is then moved
radially back onto the sphere. Particles with ``free == 0`` (pinned) are never touched, and a particle
that is not in contact keeps ``x`` and ``v`` bit for bit.

Shapes: ``X``, ``V``, ``Xprev`` are ``(dim, capacity)`` float64 (m, m/s), only the first ``n`` columns
live; ``free`` is ``(capacity,)``. Each kernel returns the number of particles it put back.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ._compile import _JIT, dual


@njit(inline="always", **_JIT)
def _respond(v0, v1, v2, nx, ny, nz, kr, mu, rest_speed):
    """The notes' response for a unit normal (nx, ny, nz) on the allowed side; returns the new velocity.

    Moving into the surface (v.N < 0): v' = v_T - k_r v_N, or v_N' = 0 when -v.N <= ``rest_speed``
    (resting contact), and friction shrinks |v_T| by mu |dv_N| without reversing it. Otherwise v is kept.

    Also returns the factor ``scale`` in [0, 1] by which friction shrank v_T (1 when it did not act).
    """
    vn = v0 * nx + v1 * ny + v2 * nz
    if vn >= 0.0:
        return v0, v1, v2, 1.0
    new_vn = -kr * vn if -vn > rest_speed else 0.0
    t0 = v0 - vn * nx
    t1 = v1 - vn * ny
    t2 = v2 - vn * nz
    vt = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    scale = max(0.0, 1.0 - mu * (new_vn - vn) / vt) if vt > 0.0 else 1.0
    return t0 * scale + new_vn * nx, t1 * scale + new_vn * ny, t2 * scale + new_vn * nz, scale


@dual(size="n")
def sphere_contact(X, V, Xprev, free, n, center, radius, inside, kr, mu, rest_speed, tol):
    """Contact with a sphere (a circle in 2-D) of ``radius`` (m) around ``center`` ``(dim,)``.

    ``inside=False``: a solid ball (particles stay outside); ``inside=True``: a container (they stay
    inside). ``tol`` (m): how close to the surface a step must start to count as sustained contact.
    """
    three = X.shape[0] == 3
    cx = center[0]
    cy = center[1]
    cz = center[2] if three else 0.0
    R = radius
    R2 = R * R
    count = 0
    for i in prange(n):
        if free[i] == 0.0:
            continue
        x0 = X[0, i]
        x1 = X[1, i]
        x2 = X[2, i] if three else 0.0
        p0 = Xprev[0, i]
        p1 = Xprev[1, i]
        p2 = Xprev[2, i] if three else 0.0
        q0 = p0 - cx
        q1 = p1 - cy
        q2 = p2 - cz
        r0 = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
        e0 = x0 - cx
        e1 = x1 - cy
        e2 = x2 - cz
        r1sq = e0 * e0 + e1 * e1 + e2 * e2
        end_bad = r1sq > R2 if inside else r1sq < R2
        start_gap = R - r0 if inside else r0 - R  # > 0 on the allowed side
        k_r = kr
        if start_gap > tol:
            # a new impact, if the path reaches the surface: |q + s D| = R for s in [0, 1]
            d0 = x0 - p0
            d1 = x1 - p1
            d2 = x2 - p2
            a = d0 * d0 + d1 * d1 + d2 * d2
            b = q0 * d0 + q1 * d1 + q2 * d2
            cc = r0 * r0 - R2
            if inside:
                if not end_bad:
                    continue  # a ball is convex: both ends inside means the whole path is
                s = (-b + np.sqrt(max(b * b - a * cc, 0.0))) / a  # leaving through the wall
            else:
                if b >= 0.0 or a == 0.0:
                    continue  # not moving towards the centre: the path cannot enter the ball
                disc = b * b - a * cc
                if disc < 0.0:
                    continue
                s = (-b - np.sqrt(disc)) / a
                if s > 1.0:
                    continue
            s = min(max(s, 0.0), 1.0)
            u0 = q0 + s * d0
            u1 = q1 + s * d1
            u2 = q2 + s * d2
        else:
            # sustained contact: the tangent plane at the surface point closest to the start
            if inside and not end_bad:
                continue
            k_r = 0.0
            u0 = q0
            u1 = q1
            u2 = q2
        ul = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        if ul == 0.0:  # exactly at the centre: any direction will do
            u0, u1, u2, ul = 1.0, 0.0, 0.0, 1.0
        u0 /= ul
        u1 /= ul
        u2 /= ul
        sign = -1.0 if inside else 1.0
        nx = sign * u0
        ny = sign * u1
        nz = sign * u2
        # remove the part of the step that went into the tangent plane at the contact point
        pen = (e0 - R * u0) * nx + (e1 - R * u1) * ny + (e2 - R * u2) * nz
        if pen < 0.0:
            e0 -= pen * nx
            e1 -= pen * ny
            e2 -= pen * nz
        elif not inside:
            continue  # above the tangent plane of a convex ball: the path never entered it
        vn_c = V[0, i] * nx + V[1, i] * ny + (V[2, i] * nz if three else 0.0)
        if not (k_r > 0.0 and -vn_c > rest_speed):  # a bounce keeps the normal at the point of impact
            k_r = 0.0
            # contact, no bounce: respond with the surface normal under where the particle ends (radially),
            # so its velocity ends tangent to the surface there. The tangent plane's own normal would leave a
            # velocity across the surface at the end point, of (1 - s) h v^2 / R: inward on a concave wall
            # (measured: the bead in a bowl gains energy), outward on a ball (measured: a sliding particle
            # leaves a frictionless ball 0.6 % too high at any dt)
            rl = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            if rl > 0.0:
                nx = sign * e0 / rl
                ny = sign * e1 / rl
                nz = sign * e2 / rl
        v0, v1, v2, scale = _respond(V[0, i], V[1, i], V[2, i] if three else 0.0, nx, ny, nz, k_r, mu,
                                     rest_speed)
        if scale < 1.0:
            # friction acts within the step: the tangential displacement from the contact point shrinks
            # by the factor v_T did, so a particle that static friction holds does not creep
            e0 = R * u0 + scale * (e0 - R * u0)
            e1 = R * u1 + scale * (e1 - R * u1)
            e2 = R * u2 + scale * (e2 - R * u2)
        if inside:
            # the tangent plane of a concave wall lies outside it: back onto the sphere, radially
            rl = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            if rl > R:
                e0 *= R / rl
                e1 *= R / rl
                e2 *= R / rl
        X[0, i] = cx + e0
        X[1, i] = cy + e1
        V[0, i] = v0
        V[1, i] = v1
        if three:
            X[2, i] = cz + e2
            V[2, i] = v2
        count += 1
    return count


@dual(size="n")
def solid_box_contact(X, V, Xprev, free, n, lower, upper, kr, mu, rest_speed, tol):
    """Contact with a solid axis-aligned box ``[lower, upper]`` (``(dim,)`` each, m); particles stay out.

    The contact face is the face the path enters through (a new impact) or the face the step starts on
    or nearest to (sustained contact); the end point's coordinate across that face is set to the face.
    """
    dim = X.shape[0]
    count = 0
    for i in prange(n):
        if free[i] == 0.0:
            continue
        # slab test of the path, and which face each end is nearest to (from inside) or beyond
        t_enter = -np.inf
        t_exit = np.inf
        enter_axis = 0
        enter_hi = False
        start_gap = -np.inf  # the box's signed distance at the start: max over faces of the outward gap
        outside_gap = 0.0
        start_axis = 0
        start_hi = False
        end_inside = True
        for d in range(dim):
            lo = lower[d]
            hi = upper[d]
            p = Xprev[d, i]
            x = X[d, i]
            if not (lo < x < hi):
                end_inside = False
            g_lo = lo - p
            g_hi = p - hi
            g = max(g_lo, g_hi)
            if g > 0.0:
                outside_gap += g * g
            if g > start_gap:
                start_gap = g
                start_axis = d
                start_hi = g_hi >= g_lo
            step = x - p
            if step == 0.0:
                if p < lo or p > hi:
                    t_enter = np.inf  # parallel to this slab and outside it: never inside
            else:
                t_lo = (lo - p) / step
                t_hi = (hi - p) / step
                near = min(t_lo, t_hi)
                if near > t_enter:
                    t_enter = near
                    enter_axis = d
                    enter_hi = step < 0.0
                t_exit = min(t_exit, max(t_lo, t_hi))
        if start_gap > 0.0:
            start_gap = np.sqrt(outside_gap)
        crosses = t_enter < t_exit and t_exit > 0.0 and t_enter <= 1.0
        k_r = kr
        if start_gap > tol:
            if not crosses:
                continue  # a new impact only where the path enters the box
            axis = enter_axis
            hi_face = enter_hi
        else:
            if not (end_inside or (crosses and start_gap >= -tol)):
                continue  # a particle deep inside that leaves the box is let go
            k_r = 0.0
            axis = start_axis
            hi_face = start_hi
        face = upper[axis] if hi_face else lower[axis]
        pen = (X[axis, i] - face) if hi_face else (face - X[axis, i])
        if pen >= 0.0:
            continue  # the end is already beyond the contact face
        X[axis, i] = face
        # the response with the face's outward normal, written per axis (dim may be 2)
        v0 = V[0, i]
        v1 = V[1, i]
        v2 = V[2, i] if dim == 3 else 0.0
        s = 1.0 if hi_face else -1.0
        nx = s if axis == 0 else 0.0
        ny = s if axis == 1 else 0.0
        nz = s if axis == 2 else 0.0
        v0, v1, v2, scale = _respond(v0, v1, v2, nx, ny, nz, k_r, mu, rest_speed)
        if scale < 1.0:
            # friction within the step: the tangential displacement from the contact point shrinks too
            t_c = max(t_enter, 0.0) if start_gap > tol else 0.0
            for d in range(dim):
                if d != axis:
                    contact = Xprev[d, i] + t_c * (X[d, i] - Xprev[d, i])
                    X[d, i] = contact + scale * (X[d, i] - contact)
        V[0, i] = v0
        V[1, i] = v1
        if dim == 3:
            V[2, i] = v2
        count += 1
    return count
