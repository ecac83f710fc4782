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
def respond(v0, v1, v2, nx, ny, nz, kr, mu, rest_speed):
    """The notes' response for a unit normal (nx, ny, nz) on the allowed side, branch-free.

    Moving into the surface (v.N < 0): v' = v_T - k_r v_N, or v_N' = 0 when -v.N <= ``rest_speed``
    (resting contact), and friction shrinks |v_T| by mu |dv_N| without reversing it. Otherwise v is kept
    bit for bit. Returns ``(v0', v1', v2', scale)``: ``scale`` in [0, 1] is the factor by which friction
    shrank v_T (1 when it did not act).
    """
    vn = v0 * nx + v1 * ny + v2 * nz
    into = vn < 0.0
    new_vn = -kr * vn if -vn > rest_speed else 0.0
    t0 = v0 - vn * nx
    t1 = v1 - vn * ny
    t2 = v2 - vn * nz
    vt = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    scale = max(0.0, 1.0 - mu * (new_vn - vn) / vt) if (vt > 0.0) & into else 1.0
    return ((t0 * scale + new_vn * nx) if into else v0,
            (t1 * scale + new_vn * ny) if into else v1,
            (t2 * scale + new_vn * nz) if into else v2,
            scale)


_respond = respond  # the name before the per-particle functions were split out


@njit(inline="always", **_JIT)
def plane_particle(x0, x1, x2, v0, v1, v2, px, py, pz, nx, ny, nz, kr, mu, rest_speed, moving, h):
    """Point-plane contact of one particle after a symplectic-Euler drift, branch-free.

    Returns ``(x0, x1, x2, v0, v1, v2, hit)``. If (x - P).N < 0 the particle is put back on the plane;
    if it also moves into it (v.N < 0) then v' = v_T - k_r v_N, or v_N' = 0 below ``rest_speed``
    (resting contact), and friction shrinks |v_T| by mu |dv_N| without reversing it. Friction acts
    within the step: the step's tangential displacement (h v_T, the drift of symplectic Euler) shrinks
    by the same factor as v_T, so a particle that static friction holds does not creep. Untouched
    particles (and pinned ones: ``moving`` False) keep x and v bit for bit. 2-D: pass 0 for every third
    component.
    """
    dist = (x0 - px) * nx + (x1 - py) * ny + (x2 - pz) * nz
    vn = v0 * nx + v1 * ny + v2 * nz
    hit = (dist < 0.0) & moving
    pen = dist if hit else 0.0
    into = hit & (vn < 0.0)
    bounce = -kr * vn if -vn > rest_speed else 0.0
    new_vn = bounce if into else vn
    t0 = v0 - vn * nx
    t1 = v1 - vn * ny
    t2 = v2 - vn * nz
    vt = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    # one select for both conditions: two chained selects kept the per-particle-mass loop from
    # vectorising once the creep term was added (measured 24 against 40 M particle-steps/s)
    scale = max(0.0, 1.0 - mu * (new_vn - vn) / vt) if (vt > 0.0) & into else 1.0
    creep = h * (scale - 1.0)  # 0 unless friction acted
    return (
        x0 - pen * nx + creep * t0,
        x1 - pen * ny + creep * t1,
        x2 - pen * nz + creep * t2,
        (t0 * scale + new_vn * nx) if into else v0,
        (t1 * scale + new_vn * ny) if into else v1,
        (t2 * scale + new_vn * nz) if into else v2,
        hit,
    )


@njit(inline="always", **_JIT)
def sphere_particle(x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, cx, cy, cz, R, inside, kr, mu, rest_speed,
                    tol):
    """Contact of one particle with a sphere (circle in 2-D: pass 0 for every third component).

    ``x`` is where the step ends (m), ``p`` where it started, ``v`` the step's new velocity; ``inside``
    False for a solid ball, True for a container; ``tol`` (m) as in the module docstring. Returns
    ``(x0, x1, x2, v0, v1, v2, hit)``; ``hit`` False means x and v are returned bit for bit (so are
    pinned particles, ``moving`` False). Branch-free (every case computed, then selected), so a loop
    calling it vectorises; the rules are the module docstring's.
    """
    sign = -1.0 if inside else 1.0
    R2 = R * R
    q0 = p0 - cx
    q1 = p1 - cy
    q2 = p2 - cz
    r0sq = q0 * q0 + q1 * q1 + q2 * q2
    r0 = np.sqrt(r0sq)
    e0 = x0 - cx
    e1 = x1 - cy
    e2 = x2 - cz
    r1sq = e0 * e0 + e1 * e1 + e2 * e2
    end_bad = (r1sq > R2) if inside else (r1sq < R2)
    start_gap = (R - r0) if inside else (r0 - R)  # > 0 on the allowed side
    impact = start_gap > tol
    # a new impact, if the path reaches the surface: |q + s D| = R for s in [0, 1]
    d0 = x0 - p0
    d1 = x1 - p1
    d2 = x2 - p2
    a = d0 * d0 + d1 * d1 + d2 * d2
    b = q0 * d0 + q1 * d1 + q2 * d2
    disc = b * b - a * (r0sq - R2)
    root = np.sqrt(max(disc, 0.0))
    s = ((-b + root) if inside else (-b - root)) / a  # leaving through the wall / entering the ball
    if inside:
        reaches = end_bad  # a ball is convex: both ends inside means the whole path is
    else:
        # moving towards the centre, the line meets the sphere, and within this step
        reaches = (b < 0.0) & (a != 0.0) & (disc >= 0.0) & (s <= 1.0)
    # sustained contact (no impact): inside a container only when the end is outside it
    ok = moving & (reaches if impact else (end_bad | (not inside)))
    s = min(max(s, 0.0), 1.0)
    # the contact point: where the path enters (impact) or the surface point closest to the start
    u0 = (q0 + s * d0) if impact else q0
    u1 = (q1 + s * d1) if impact else q1
    u2 = (q2 + s * d2) if impact else q2
    ul = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    centre = ul == 0.0  # exactly at the centre: any direction will do
    inv = 1.0 / ul
    u0 = 1.0 if centre else u0 * inv
    u1 = 0.0 if centre else u1 * inv
    u2 = 0.0 if centre else u2 * inv
    nx = sign * u0
    ny = sign * u1
    nz = sign * u2
    # remove the part of the step that went into the tangent plane at the contact point
    pen = (e0 - R * u0) * nx + (e1 - R * u1) * ny + (e2 - R * u2) * nz
    push = pen < 0.0
    if not inside:
        ok = ok & push  # above the tangent plane of a convex ball: the path never entered it
    e0 = (e0 - pen * nx) if push else e0
    e1 = (e1 - pen * ny) if push else e1
    e2 = (e2 - pen * nz) if push else e2
    vn_c = v0 * nx + v1 * ny + v2 * nz
    bounce = impact & (kr > 0.0) & (-vn_c > rest_speed)  # a bounce keeps the normal at the point of impact
    k_r = kr if bounce else 0.0
    # contact, no bounce: respond with the surface normal under where the particle ends (radially), so
    # its velocity ends tangent to the surface there. The tangent plane's own normal would leave a
    # velocity across the surface at the end point, of (1 - s) h v^2 / R: inward on a concave wall
    # (measured: the bead in a bowl gains energy), outward on a ball (measured: a sliding particle leaves
    # a frictionless ball 0.6 % too high at any dt)
    rl = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    radial = (not bounce) & (rl > 0.0)
    inv_r = sign / rl
    nx = e0 * inv_r if radial else nx
    ny = e1 * inv_r if radial else ny
    nz = e2 * inv_r if radial else nz
    w0, w1, w2, scale = respond(v0, v1, v2, nx, ny, nz, k_r, mu, rest_speed)
    # friction acts within the step: the tangential displacement from the contact point shrinks by the
    # factor v_T did, so a particle that static friction holds does not creep
    fr = scale < 1.0
    e0 = (R * u0 + scale * (e0 - R * u0)) if fr else e0
    e1 = (R * u1 + scale * (e1 - R * u1)) if fr else e1
    e2 = (R * u2 + scale * (e2 - R * u2)) if fr else e2
    if inside:
        # the tangent plane of a concave wall lies outside it: back onto the sphere, radially
        rl = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        snap = R / rl if rl > R else 1.0
        e0 *= snap
        e1 *= snap
        e2 *= snap
    return (cx + e0 if ok else x0, cy + e1 if ok else x1, cz + e2 if ok else x2,
            w0 if ok else v0, w1 if ok else v1, w2 if ok else v2, ok)


@njit(inline="always", **_JIT)
def _box_axis(d, lo, hi, p, x, st):
    """One axis of the solid box's slab test for :func:`solid_box_particle`. ``st`` is the running state
    (in and out): the path's entry and exit fractions and the entry face, the face the start is nearest
    to or beyond (and the outside distance), whether the end is inside, and whether the path runs
    parallel to a slab outside it (``never``)."""
    (t_enter, t_exit, enter_axis, enter_hi, start_gap, outside_gap, start_axis, start_hi, end_inside,
     never) = st
    end_inside = end_inside & (lo < x) & (x < hi)
    g_lo = lo - p
    g_hi = p - hi
    g = max(g_lo, g_hi)
    outside_gap += g * g if g > 0.0 else 0.0
    better = g > start_gap
    start_gap = g if better else start_gap
    start_axis = d if better else start_axis
    start_hi = (g_hi >= g_lo) if better else start_hi
    step = x - p
    flat = step == 0.0
    never = never | (flat & ((p < lo) | (p > hi)))
    t_lo = (lo - p) / step
    t_hi = (hi - p) / step
    near = min(t_lo, t_hi)
    far = max(t_lo, t_hi)
    later = (not flat) & (near > t_enter)
    t_enter = near if later else t_enter
    enter_axis = d if later else enter_axis
    enter_hi = (step < 0.0) if later else enter_hi
    t_exit = t_exit if flat else min(t_exit, far)
    return (t_enter, t_exit, enter_axis, enter_hi, start_gap, outside_gap, start_axis, start_hi, end_inside,
            never)


@njit(inline="always", **_JIT)
def solid_box_particle(x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, lo0, lo1, lo2, hi0, hi1, hi2, kr, mu,
                       rest_speed, tol, three):
    """Contact of one particle with the solid box ``[lo, hi]`` (``three`` False: 2-D, the third
    components are ignored and returned as given). ``x`` the step's end (m), ``p`` its start, ``v`` the
    new velocity. Returns ``(x0, x1, x2, v0, v1, v2, hit)``, x and v bit for bit when ``hit`` is False.

    The contact face is the face the path enters through (a new impact) or the face the step starts on
    or nearest to (sustained contact); the end point's coordinate across that face is set to the face,
    the response uses the face's outward normal, and friction shrinks the tangential displacement from
    the contact point by the factor it shrank v_T. Branch-free, so a loop calling it vectorises.
    """
    st = _box_axis(0, lo0, hi0, p0, x0, (-np.inf, np.inf, 0, False, -np.inf, 0.0, 0, False, True, False))
    st = _box_axis(1, lo1, hi1, p1, x1, st)
    if three:
        st = _box_axis(2, lo2, hi2, p2, x2, st)
    (t_enter, t_exit, enter_axis, enter_hi, start_gap, outside_gap, start_axis, start_hi, end_inside,
     never) = st
    t_enter = np.inf if never else t_enter  # parallel to a slab and outside it: never inside
    start_gap = np.sqrt(outside_gap) if start_gap > 0.0 else start_gap
    crosses = (t_enter < t_exit) & (t_exit > 0.0) & (t_enter <= 1.0)
    impact = start_gap > tol
    # a new impact only where the path enters the box; a particle deep inside that leaves it is let go
    ok = moving & (crosses if impact else (end_inside | (crosses & (start_gap >= -tol))))
    axis = enter_axis if impact else start_axis
    hi_face = enter_hi if impact else start_hi
    on0 = axis == 0
    on1 = axis == 1
    on2 = axis == 2
    face = (hi0 if on0 else (hi1 if on1 else hi2)) if hi_face else (lo0 if on0 else (lo1 if on1 else lo2))
    xa = x0 if on0 else (x1 if on1 else x2)
    pen = (xa - face) if hi_face else (face - xa)
    ok = ok & (pen < 0.0)  # else the end is already beyond the contact face
    sgn = 1.0 if hi_face else -1.0
    w0, w1, w2, scale = respond(v0, v1, v2, sgn if on0 else 0.0, sgn if on1 else 0.0, sgn if on2 else 0.0,
                                kr if impact else 0.0, mu, rest_speed)
    # friction within the step: the tangential displacement from the contact point shrinks too
    fr = scale < 1.0
    t_c = max(t_enter, 0.0) if impact else 0.0
    c0 = p0 + t_c * (x0 - p0)
    c1 = p1 + t_c * (x1 - p1)
    c2 = p2 + t_c * (x2 - p2)
    y0 = face if on0 else ((c0 + scale * (x0 - c0)) if fr else x0)
    y1 = face if on1 else ((c1 + scale * (x1 - c1)) if fr else x1)
    y2 = (face if on2 else ((c2 + scale * (x2 - c2)) if fr else x2)) if three else x2
    return (y0 if ok else x0, y1 if ok else x1, y2 if ok else x2,
            w0 if ok else v0, w1 if ok else v1, (w2 if ok else v2) if three else v2, ok)


@njit(inline="always", **_JIT)
def _box_face(x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, d, bound, sgn, kr, mu, rest_speed):
    """One wall of a box container: the half-space ``sgn (x_d - bound) >= 0`` as a plane (see
    :func:`box_inside_particle`; :func:`respond` written out for the normal ``sgn e_d``, which keeps
    the compile time of six walls down). Returns the new state and whether the particle was put back."""
    on0 = d == 0
    on1 = d == 1
    on2 = d == 2
    xd = x0 if on0 else (x1 if on1 else x2)
    vd = v0 if on0 else (v1 if on1 else v2)
    hit = moving & ((xd - bound) * sgn < 0.0)
    vn = sgn * vd
    into = hit & (vn < 0.0)
    new_vn = -kr * vn if -vn > rest_speed else 0.0
    # the tangential part is v without its d-th component
    t0 = 0.0 if on0 else v0
    t1 = 0.0 if on1 else v1
    t2 = 0.0 if on2 else v2
    vt = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    scale = max(0.0, 1.0 - mu * (new_vn - vn) / vt) if (vt > 0.0) & into else 1.0
    fr = scale < 1.0
    nv = sgn * new_vn
    return ((bound if on0 else ((x0 + (scale - 1.0) * (x0 - p0)) if fr else x0)) if hit else x0,
            (bound if on1 else ((x1 + (scale - 1.0) * (x1 - p1)) if fr else x1)) if hit else x1,
            (bound if on2 else ((x2 + (scale - 1.0) * (x2 - p2)) if fr else x2)) if hit else x2,
            (nv if on0 else t0 * scale) if into else v0,
            (nv if on1 else t1 * scale) if into else v1,
            (nv if on2 else t2 * scale) if into else v2,
            hit)


@njit(inline="always", **_JIT)
def box_inside_particle(x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, lo0, lo1, lo2, hi0, hi1, hi2, kr, mu,
                        rest_speed, three):
    """Contact of one particle with a box container ``[lo, hi]``: each wall is a plane, taken in the
    order lower then upper, axis by axis. A particle beyond a wall is put on it, its velocity gets the
    plane response (normal +-e_d), and friction shrinks the step's tangential displacement (from the
    start ``p``) by the factor it shrank v_T. Returns ``(x0, x1, x2, v0, v1, v2, hit)``."""
    x0, x1, x2, v0, v1, v2, h0 = _box_face(x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, 0, lo0, 1.0, kr, mu,
                                           rest_speed)
    x0, x1, x2, v0, v1, v2, h1 = _box_face(x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, 0, hi0, -1.0, kr, mu,
                                           rest_speed)
    x0, x1, x2, v0, v1, v2, h2 = _box_face(x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, 1, lo1, 1.0, kr, mu,
                                           rest_speed)
    x0, x1, x2, v0, v1, v2, h3 = _box_face(x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, 1, hi1, -1.0, kr, mu,
                                           rest_speed)
    hit = h0 | h1 | h2 | h3
    if three:
        x0, x1, x2, v0, v1, v2, h4 = _box_face(x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, 2, lo2, 1.0, kr,
                                               mu, rest_speed)
        x0, x1, x2, v0, v1, v2, h5 = _box_face(x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, 2, hi2, -1.0, kr,
                                               mu, rest_speed)
        hit = hit | h4 | h5
    return x0, x1, x2, v0, v1, v2, hit


@dual(size="n")
def sphere_contact(X, V, Xprev, free, n, center, radius, inside, kr, mu, rest_speed, tol):
    """Contact with a sphere (a circle in 2-D) of ``radius`` (m) around ``center`` ``(dim,)``, after a step.

    ``inside=False``: a solid ball (particles stay outside); ``inside=True``: a container (they stay
    inside). ``tol`` (m): how close to the surface a step must start to count as sustained contact. The
    per-particle rule is :func:`sphere_particle` (the fused symplectic-Euler pass calls the same one).
    """
    three = X.shape[0] == 3
    cx = center[0]
    cy = center[1]
    cz = center[2] if three else 0.0
    count = 0
    for i in prange(n):
        x0, x1, x2, v0, v1, v2, hit = sphere_particle(
            X[0, i], X[1, i], X[2, i] if three else 0.0, V[0, i], V[1, i], V[2, i] if three else 0.0,
            Xprev[0, i], Xprev[1, i], Xprev[2, i] if three else 0.0, free[i] != 0.0,
            cx, cy, cz, radius, inside, kr, mu, rest_speed, tol)
        if hit:
            X[0, i] = x0
            X[1, i] = x1
            V[0, i] = v0
            V[1, i] = v1
            if three:
                X[2, i] = x2
                V[2, i] = v2
            count += 1
    return count


@dual(size="n")
def solid_box_contact(X, V, Xprev, free, n, lower, upper, kr, mu, rest_speed, tol):
    """Contact with a solid axis-aligned box ``[lower, upper]`` (``(dim,)`` each, m) after a step;
    particles stay out. The per-particle rule is :func:`solid_box_particle`."""
    three = X.shape[0] == 3
    lo2 = lower[2] if three else 0.0
    hi2 = upper[2] if three else 0.0
    count = 0
    for i in prange(n):
        x0, x1, x2, v0, v1, v2, hit = solid_box_particle(
            X[0, i], X[1, i], X[2, i] if three else 0.0, V[0, i], V[1, i], V[2, i] if three else 0.0,
            Xprev[0, i], Xprev[1, i], Xprev[2, i] if three else 0.0, free[i] != 0.0,
            lower[0], lower[1], lo2, upper[0], upper[1], hi2, kr, mu, rest_speed, tol, three)
        if hit:
            X[0, i] = x0
            X[1, i] = x1
            V[0, i] = v0
            V[1, i] = v1
            if three:
                X[2, i] = x2
                V[2, i] = v2
            count += 1
    return count
