"""Contact with the built-in colliders: one implementation, called by every path.

The model is the one of ``shared/CONTACT.md`` (Witkin's notes: classify by velocity, respond with the
normal/tangential split), with impacts located in time:

1. The integrator takes its step as if there were no collider: ``(p, u) -> (x, w)`` over ``h`` seconds.
2. **Detection** (:data:`QUICK`, branch-free, every particle): the end point is on the wrong side of a
   collider, or, for a solid ball or box, the straight path from ``p`` to ``x`` enters it (so a fast
   particle cannot tunnel through). A particle that is not detected keeps ``x`` and ``w`` bit for bit.
3. **Events** (:func:`resolve_particle`, only detected particles): the step's path is the cubic Hermite
   interpolant of ``(p, u, x, w)`` (exact under constant forces, third-order otherwise). The first time
   ``tau`` where it crosses a surface (``phi(x(t)) = 0`` going negative, over all colliders) is found by
   sampling and Newton's method kept in the bracket, to round-off. There the velocity's normal part
   ``v_N = n . v`` decides:

   - **impact**, ``v_N < -rest_speed``: ``v+ = v_T - e v_N n`` with Coulomb friction on the impulse,
     ``dv_T = -min(mu (1 + e) |v_N|, |v_T|) v_T/|v_T|``; the rest of the step, ``h - tau``, follows the
     same cubic's acceleration and jerk from ``(x(tau), v+)``, and is searched for the next event (a fast
     particle in a container may hit two walls in a step; at most :data:`MAX_EVENTS`);
   - **sustained contact** (resting or sliding), ``v_N >= -rest_speed``: the path is followed to the end
     of the step and the end point is put back on the surface along the normal there; the velocity loses
     its part into the surface, and friction shrinks the tangential velocity by ``mu`` times that normal
     change (never reversing it) and the tangential displacement since the contact point by the same
     factor, so a particle that static friction holds does not creep.

   No position tolerance takes part in the classification: a particle starting on the surface at speed
   is an impact, one resting on it is contact, at any distance from the origin.

Colliders are rows of the table ``C`` ``(k, PARAM_COLUMNS)`` with kind codes ``codes`` ``(k,)``: columns
``a`` (0:3: a plane's point, a sphere's centre, a box's lower corner), ``b`` (3:6: a plane's unit normal
towards the allowed side, a box's upper corner), radius (6), restitution (7), friction (8), and column 9
unused. 2-D scenes pass 0 for every third component (a 2-D box's third bounds are -inf and +inf).
Shapes: ``Y0``, ``Y`` ``(2, dim, capacity)`` float64 (m, m/s), the first ``n`` columns live; ``free``
``(capacity,)`` (0 = pinned: never touched).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ._compile import _JIT, dual, leaf

#: collider kind codes (the fused pass's compile-time slots ``K0..K3`` and the ``codes`` of a table)
NO_COLLIDER, PLANE, SPHERE, SPHERE_INSIDE, BOX, BOX_INSIDE, PLANE_X, PLANE_Y, PLANE_Z = range(9)
KIND_CODES = {"plane": PLANE, "sphere": SPHERE, "sphere_inside": SPHERE_INSIDE, "box": BOX,
              "box_inside": BOX_INSIDE}
#: a plane whose normal is +-1 along one axis takes the code of that axis (a cheaper detection)
AXIS_PLANE_CODES = (PLANE_X, PLANE_Y, PLANE_Z)
#: the fused pass's slot codes for such a plane as the scene's only collider with resting and sliding
#: resolved inline (the symplectic-Euler integrator picks them when many particles rest; tables never
#: hold them)
PLANE_X_REST, PLANE_Y_REST, PLANE_Z_REST = 9, 10, 11
AXIS_REST_CODES = (PLANE_X_REST, PLANE_Y_REST, PLANE_Z_REST)
#: the same for a solid ball or box as the scene's only collider (:func:`sphere_rest_step`,
#: :func:`box_rest_step`)
SPHERE_REST, BOX_REST = 12, 13
#: a fused slot's kind code -> the code that resolves resting and sliding on it inline, for the kinds
#: that have one (when it is the scene's only collider)
INLINE_REST_CODES = {PLANE_X: PLANE_X_REST, PLANE_Y: PLANE_Y_REST, PLANE_Z: PLANE_Z_REST, SPHERE: SPHERE_REST,
                     BOX: BOX_REST}
#: columns of a collider's parameter row (see the module docstring)
PARAM_COLUMNS = 10
#: impacts one particle may take within one step (more are treated as sustained contact)
MAX_EVENTS = 16
#: points at which each remaining piece of a step's path is sampled for a crossing
SAMPLES = 4
#: a start within this relative distance (of |x| + the radius) of a ball's or a box's surface, moving
#: along it within this fraction of its speed, is on the surface (64 ulps: what sustained contact's
#: projection leaves, on either side)
ON_SURFACE = 64 * 2.220446049250313e-16


#: integer arguments the event path passes as constants, typed int64 (numba compiles a callee again for
#: each literal integer it is called with: a first run compiled surface, feature, the Hermite pieces and
#: the no-energy-gain check three or four times over)
ROW0 = np.int64(0)
AXIS0, AXIS1, AXIS2 = np.int64(0), np.int64(1), np.int64(2)


# --------------------------------------------------------------------------- geometry
# The event-path helpers (surface, feature, the path's Hermite pieces, the sustained-contact tests) are
# calls, not numba-inlined: numba types and lowers every inlined copy again, and those copies were ~15 %
# of a first run's compile (77.7 -> 65.9 s over the twelve order tests, cold); scene A's contact rows
# measured the same within noise. The per-particle detection below stays inline, in the vectorised loop.
@leaf
def surface(kind, C, j, x0, x1, x2):
    """``(phi, n0, n1, n2)``: signed distance (m, > 0 on the allowed side) of the point ``x`` from the
    collider in row ``j`` of ``C`` and the unit normal of its nearest surface point, towards the allowed
    side. Box edges and corners take the direction from the nearest point (a sphere of radius 0). A ball
    and a box normalise with one division, as :func:`sphere_rest_step` and :func:`box_rest_step` do."""
    if kind == SPHERE or kind == SPHERE_INSIDE:
        q0 = x0 - C[j, 0]
        q1 = x1 - C[j, 1]
        q2 = x2 - C[j, 2]
        r = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
        ir = 1.0 / r if r > 0.0 else 0.0
        if r > 0.0:
            u0, u1, u2 = q0 * ir, q1 * ir, q2 * ir
        else:  # at the centre any direction will do
            u0, u1, u2 = 1.0, 0.0, 0.0
        if kind == SPHERE:
            return r - C[j, 6], u0, u1, u2
        return C[j, 6] - r, -u0, -u1, -u2
    if kind == BOX:
        g0 = max(C[j, 0] - x0, x0 - C[j, 3])
        g1 = max(C[j, 1] - x1, x1 - C[j, 4])
        g2 = max(C[j, 2] - x2, x2 - C[j, 5])
        s0 = 1.0 if x0 - C[j, 3] >= C[j, 0] - x0 else -1.0
        s1 = 1.0 if x1 - C[j, 4] >= C[j, 1] - x1 else -1.0
        s2 = 1.0 if x2 - C[j, 5] >= C[j, 2] - x2 else -1.0
        if g0 <= 0.0 and g1 <= 0.0 and g2 <= 0.0:  # inside: the nearest face
            if g0 >= g1 and g0 >= g2:
                return g0, s0, 0.0, 0.0
            if g1 >= g2:
                return g1, 0.0, s1, 0.0
            return g2, 0.0, 0.0, s2
        o0 = s0 * max(g0, 0.0)
        o1 = s1 * max(g1, 0.0)
        o2 = s2 * max(g2, 0.0)
        d = np.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
        idd = 1.0 / d if d > 0.0 else 0.0
        return d, o0 * idd, o1 * idd, o2 * idd
    if kind == BOX_INSIDE:  # the nearest wall
        best = x0 - C[j, 0]
        n0, n1, n2 = 1.0, 0.0, 0.0
        w = C[j, 3] - x0
        if w < best:
            best, n0, n1, n2 = w, -1.0, 0.0, 0.0
        w = x1 - C[j, 1]
        if w < best:
            best, n0, n1, n2 = w, 0.0, 1.0, 0.0
        w = C[j, 4] - x1
        if w < best:
            best, n0, n1, n2 = w, 0.0, -1.0, 0.0
        w = x2 - C[j, 2]
        if w < best:
            best, n0, n1, n2 = w, 0.0, 0.0, 1.0
        w = C[j, 5] - x2
        if w < best:
            best, n0, n1, n2 = w, 0.0, 0.0, -1.0
        return best, n0, n1, n2
    # planes (general and axis-aligned: the row holds the full normal)
    return ((x0 - C[j, 0]) * C[j, 3] + (x1 - C[j, 1]) * C[j, 4] + (x2 - C[j, 2]) * C[j, 5],
            C[j, 3], C[j, 4], C[j, 5])


@leaf
def feature(kind, C, j, w, x0, x1, x2):
    """:func:`surface` of one feature of collider ``j``: for a box container its wall ``w`` (0..5: the
    lower then upper wall of x, y, z) as a plane, so that the event search sees each wall apart (the
    nearest-wall distance has a kink at every corner); for every other kind the collider itself."""
    if kind == BOX_INSIDE:
        axis = w // 2
        xa = x0 if axis == 0 else (x1 if axis == 1 else x2)
        sgn = 1.0 if w % 2 == 0 else -1.0
        return ((xa - C[j, axis]) if w % 2 == 0 else (C[j, 3 + axis] - xa),
                sgn if axis == 0 else 0.0, sgn if axis == 1 else 0.0, sgn if axis == 2 else 0.0)
    return surface(kind, C, j, x0, x1, x2)


# --------------------------------------------------------------------------- detection (branch-free)
@njit(inline="always", **_JIT)
def quick_none(c, x0, x1, x2, p0, p1, p2):
    """An empty slot: never detects."""
    return False


@njit(inline="always", **_JIT)
def quick_plane(c, x0, x1, x2, p0, p1, p2):
    """The end point is below the plane ``c`` = (P, N, ...)."""
    return (x0 - c[0]) * c[3] + (x1 - c[1]) * c[4] + (x2 - c[2]) * c[5] < 0.0


def _quick_axis_plane(axis: int):
    @njit(inline="always", **_JIT)
    def quick(c, x0, x1, x2, p0, p1, p2):
        xa = x0 if axis == 0 else (x1 if axis == 1 else x2)
        return (xa - c[axis]) * c[3 + axis] < 0.0

    quick.__doc__ = f":func:`quick_plane` for a plane whose normal is +-1 along axis {axis}."
    return quick


quick_plane_x, quick_plane_y, quick_plane_z = (_quick_axis_plane(a) for a in range(3))


@njit(inline="always", **_JIT)
def quick_sphere(c, x0, x1, x2, p0, p1, p2):
    """The straight path from ``p`` to ``x`` comes closer than the radius to the centre (a solid ball)."""
    q0 = p0 - c[0]
    q1 = p1 - c[1]
    q2 = p2 - c[2]
    d0 = x0 - p0
    d1 = x1 - p1
    d2 = x2 - p2
    dd = d0 * d0 + d1 * d1 + d2 * d2
    t = -(q0 * d0 + q1 * d1 + q2 * d2) / dd if dd > 0.0 else 0.0
    t = min(max(t, 0.0), 1.0)
    e0 = q0 + t * d0
    e1 = q1 + t * d1
    e2 = q2 + t * d2
    return e0 * e0 + e1 * e1 + e2 * e2 < c[6] * c[6]


@njit(inline="always", **_JIT)
def quick_sphere_inside(c, x0, x1, x2, p0, p1, p2):
    """The end point is outside the spherical container (a ball is convex: so is the path, nearly)."""
    e0 = x0 - c[0]
    e1 = x1 - c[1]
    e2 = x2 - c[2]
    return e0 * e0 + e1 * e1 + e2 * e2 > c[6] * c[6]


@njit(inline="always", **_JIT)
def _slab(lo, hi, p, d, t_in, t_out):
    """One axis of the Liang–Barsky clip of the path ``p + t d``, ``t`` in [0, 1], to ``[lo, hi]``."""
    flat = d == 0.0
    a = (lo - p) / d
    b = (hi - p) / d
    near = min(a, b)
    far = max(a, b)
    outside = (p < lo) | (p > hi)
    t_in = (np.inf if outside else t_in) if flat else max(t_in, near)
    t_out = t_out if flat else min(t_out, far)
    return t_in, t_out


@njit(inline="always", **_JIT)
def quick_box(c, x0, x1, x2, p0, p1, p2):
    """The straight path from ``p`` to ``x`` meets the solid box ``c`` = (lower, upper, ...)."""
    t_in, t_out = _slab(c[0], c[3], p0, x0 - p0, 0.0, 1.0)
    t_in, t_out = _slab(c[1], c[4], p1, x1 - p1, t_in, t_out)
    t_in, t_out = _slab(c[2], c[5], p2, x2 - p2, t_in, t_out)
    return t_in < t_out


@njit(inline="always", **_JIT)
def quick_box_inside(c, x0, x1, x2, p0, p1, p2):
    """The end point is outside the box container."""
    return ((x0 < c[0]) | (x0 > c[3]) | (x1 < c[1]) | (x1 > c[4])) | ((x2 < c[2]) | (x2 > c[5]))


@njit(inline="always", **_JIT)
def near_sphere(c, x0, x1, x2, p0, p1, p2):
    """A cheap superset of :func:`quick_sphere` (no division, no square root): the path's midpoint is
    nearer the centre than the radius plus half the path's L1 length, which bounds every point of the
    path's distance from the midpoint. For a pass that then takes the exact test on the few it passes."""
    m0 = 0.5 * (p0 + x0) - c[0]
    m1 = 0.5 * (p1 + x1) - c[1]
    m2 = 0.5 * (p2 + x2) - c[2]
    reach = c[6] + 0.5 * (abs(x0 - p0) + abs(x1 - p1) + abs(x2 - p2))
    return m0 * m0 + m1 * m1 + m2 * m2 <= reach * reach * (1.0 + 1e-12)


@njit(inline="always", **_JIT)
def near_box(c, x0, x1, x2, p0, p1, p2):
    """A cheap superset of :func:`quick_box` (no division): the path's bounding box meets the box."""
    return (((min(p0, x0) <= c[3]) & (max(p0, x0) >= c[0])) & ((min(p1, x1) <= c[4]) & (max(p1, x1) >= c[1]))
            & ((min(p2, x2) <= c[5]) & (max(p2, x2) >= c[2])))


#: kind code -> its detection, ``(c, x0, x1, x2, p0, p1, p2) -> bool`` (``c`` the row as a tuple)
QUICK = (quick_none, quick_plane, quick_sphere, quick_sphere_inside, quick_box, quick_box_inside,
         quick_plane_x, quick_plane_y, quick_plane_z, quick_plane_x, quick_plane_y, quick_plane_z,
         quick_sphere, quick_box)


@njit(inline="always", **_JIT)
def detect(codes, C, m, x0, x1, x2, p0, p1, p2):
    """Whether any of the ``m`` colliders of the table detects the step from ``p`` to ``x`` (runtime
    kinds: the post-step pass; the fused pass calls :data:`QUICK` with compile-time kinds)."""
    for j in range(m):
        c = (C[j, 0], C[j, 1], C[j, 2], C[j, 3], C[j, 4], C[j, 5], C[j, 6], C[j, 7], C[j, 8], C[j, 9])
        k = codes[j]
        if k == PLANE or k == PLANE_X or k == PLANE_Y or k == PLANE_Z:
            hit = quick_plane(c, x0, x1, x2, p0, p1, p2)
        elif k == SPHERE:
            hit = quick_sphere(c, x0, x1, x2, p0, p1, p2)
        elif k == SPHERE_INSIDE:
            hit = quick_sphere_inside(c, x0, x1, x2, p0, p1, p2)
        elif k == BOX:
            hit = quick_box(c, x0, x1, x2, p0, p1, p2)
        elif k == BOX_INSIDE:
            hit = quick_box_inside(c, x0, x1, x2, p0, p1, p2)
        else:
            hit = False
        if hit:
            return True
    return False


# --------------------------------------------------------------------------- events (detected particles)
@leaf
def _at(c0, c1, c2, c3, s):
    """A cubic ``c0 + c1 s + c2 s^2 + c3 s^3`` and its derivative at ``s``."""
    return c0 + s * (c1 + s * (c2 + s * c3)), c1 + s * (2.0 * c2 + s * 3.0 * c3)


@leaf
def _phi_on_path(kind, C, j, w, P, s):
    """phi of feature ``w`` of collider ``j`` at time ``s`` of the path ``P`` (3, 4): rows x, y, z;
    columns c0..c3."""
    x0 = P[0, 0] + s * (P[0, 1] + s * (P[0, 2] + s * P[0, 3]))
    x1 = P[1, 0] + s * (P[1, 1] + s * (P[1, 2] + s * P[1, 3]))
    x2 = P[2, 0] + s * (P[2, 1] + s * (P[2, 2] + s * P[2, 3]))
    return feature(kind, C, j, w, x0, x1, x2)[0]


@leaf
def _phi_slope_on_path(kind, C, j, w, P, s):
    """:func:`_phi_on_path` and its rate ``dphi/ds = n . x'(s)`` (``n`` the feature's normal there)."""
    x0, v0 = _at(P[0, 0], P[0, 1], P[0, 2], P[0, 3], s)
    x1, v1 = _at(P[1, 0], P[1, 1], P[1, 2], P[1, 3], s)
    x2, v2 = _at(P[2, 0], P[2, 1], P[2, 2], P[2, 3], s)
    phi, n0, n1, n2 = feature(kind, C, j, w, x0, x1, x2)
    return phi, n0 * v0 + n1 * v1 + n2 * v2


#: the bracket width (relative to its end) at which a crossing is located: a few ulps
ROOT_WIDTH = 4e-16
#: a ball's phi round-off, relative to its radius
PHI_NOISE = 8 * 2.220446049250313e-16


@leaf
def _root(kind, C, j, w, P, a, fa, b, fb):
    """The crossing in ``[a, b]`` (``fa >= 0 > fb``), by Newton's method on phi along the path kept inside
    the bracket (bisection where a step leaves it); returns a time on the allowed side (phi >= 0) within
    :data:`ROOT_WIDTH` (relative) of the root. Each step moves at least half that width, so a converged
    iterate steps across the root and closes the bracket: ~4 evaluations a crossing where the Illinois
    method took ~20 (50 drops landing on a plane). From a start exactly on the surface (``fa == 0``):
    the start itself when the path is not moving away from the surface there, else bisection to where it
    comes back (resting particles take the first answer at once)."""
    if fa == 0.0:
        x0, v0 = _at(P[0, 0], P[0, 1], P[0, 2], P[0, 3], a)
        x1, v1 = _at(P[1, 0], P[1, 1], P[1, 2], P[1, 3], a)
        x2, v2 = _at(P[2, 0], P[2, 1], P[2, 2], P[2, 3], a)
        n0, n1, n2 = feature(kind, C, j, w, x0, x1, x2)[1:]
        if v0 * n0 + v1 * n1 + v2 * n2 <= 0.0:
            return a
        for _ in range(64):
            mid = 0.5 * (a + b)
            if not a < mid < b:
                break
            if _phi_on_path(kind, C, j, w, P, mid) >= 0.0:
                a = mid
            else:
                b = mid
        return a
    # a ball's phi = r - R cancels: it is known to round-off of R, and a point on the allowed side within
    # that of the surface is the crossing (bisecting on further took ~12 more steps of noise); a plane's
    # or a box's phi has no such floor, and is bisected to the bracket width
    noise = PHI_NOISE * abs(C[j, 6]) if kind == SPHERE or kind == SPHERE_INSIDE else 0.0
    s = (a * fb - b * fa) / (fb - fa)  # the secant's crossing starts the iteration
    if not (a < s < b):
        s = 0.5 * (a + b)
    last = b - a
    for _ in range(200):
        fs, slope = _phi_slope_on_path(kind, C, j, w, P, s)
        if fs >= 0.0:
            a = s
            if fs <= noise:
                break
        else:
            b = s
        if b - a <= ROOT_WIDTH * b:
            break
        step = -fs / slope
        # converged (or a zero slope): step across the root by at least the bracket's width or phi's noise
        least = max(0.5 * ROOT_WIDTH * b, noise / abs(slope))
        if not abs(step) > least:
            step = least if fs >= 0.0 else -least
        # bisect where Newton leaves the bracket or does not halve its step
        if not (a < s + step < b) or abs(step) > 0.5 * last:
            step = 0.5 * (a + b) - s
        last = abs(step)
        s += step
    return a


@leaf
def _chord_inside(kind, C, j, P, a, b):
    """A time in ``(a, b)`` where the straight chord between the path's points at ``a`` and ``b`` is
    inside the solid ball or box ``j`` (its deepest point), or -1 if the chord misses it."""
    q0 = P[0, 0] + a * (P[0, 1] + a * (P[0, 2] + a * P[0, 3]))
    q1 = P[1, 0] + a * (P[1, 1] + a * (P[1, 2] + a * P[1, 3]))
    q2 = P[2, 0] + a * (P[2, 1] + a * (P[2, 2] + a * P[2, 3]))
    d0 = P[0, 0] + b * (P[0, 1] + b * (P[0, 2] + b * P[0, 3])) - q0
    d1 = P[1, 0] + b * (P[1, 1] + b * (P[1, 2] + b * P[1, 3])) - q1
    d2 = P[2, 0] + b * (P[2, 1] + b * (P[2, 2] + b * P[2, 3])) - q2
    c = (C[j, 0], C[j, 1], C[j, 2], C[j, 3], C[j, 4], C[j, 5], C[j, 6], C[j, 7], C[j, 8], C[j, 9])
    if kind == SPHERE:
        if not quick_sphere(c, q0 + d0, q1 + d1, q2 + d2, q0, q1, q2):
            return -1.0
        dd = d0 * d0 + d1 * d1 + d2 * d2
        t = -((q0 - c[0]) * d0 + (q1 - c[1]) * d1 + (q2 - c[2]) * d2) / dd if dd > 0.0 else 0.0
    else:
        t_in, t_out = _slab(c[0], c[3], q0, d0, 0.0, 1.0)
        t_in, t_out = _slab(c[1], c[4], q1, d1, t_in, t_out)
        t_in, t_out = _slab(c[2], c[5], q2, d2, t_in, t_out)
        if not t_in < t_out:
            return -1.0
        t = 0.5 * (t_in + t_out)
    t = min(max(t, 0.0), 1.0)
    s = a + t * (b - a)
    return s if a < s < b else -1.0


@leaf
def _first_crossing(kind, C, j, w, P, L, from_surface):
    """The earliest time in ``[0, L]`` at which the path ``P`` crosses into feature ``w`` of collider
    ``j`` (phi going negative), or -1. ``from_surface``: the path starts on this collider's surface
    moving away (right
    after an impact), so a start at phi ~ 0 from round-off is not a crossing."""
    fa = _phi_on_path(kind, C, j, w, P, 0.0)
    if fa < 0.0:
        if not from_surface:
            return 0.0
        fa = 0.0
    a = 0.0
    for k in range(1, SAMPLES + 1):
        b = L * k / SAMPLES
        fb = _phi_on_path(kind, C, j, w, P, b)
        if fb < 0.0:
            return _root(kind, C, j, w, P, a, fa, b, fb)
        if kind == SPHERE or kind == BOX:
            # a solid the piece's chord passes through between two samples (a fast particle and a small
            # ball or thin box): the cubic where the chord is deepest inside brackets the entry
            s_in = _chord_inside(kind, C, j, P, a, b)
            if s_in > 0.0:
                fs = _phi_on_path(kind, C, j, w, P, s_in)
                if fs < 0.0:
                    return _root(kind, C, j, w, P, a, fa, s_in, fs)
        a, fa = b, fb
    return -1.0


@njit(inline="always", **_JIT)
def _slide(mu, a0, a1, a2, y0, y1, y2, w0, w1, w2, m0, m1, m2, below):
    """Sustained contact's response at the end point ``y`` already on the surface (normal ``m`` there;
    ``below``: the end point was behind it), from the contact point ``a``: the velocity ``w`` loses its
    part into the surface, friction ``mu`` shrinks the tangential velocity by mu times that change (never
    reversing it) and the tangential displacement since ``a`` by the same factor; a particle static
    friction holds stays at ``a``. Branch-free. Returns ``(x0, x1, x2, v0, v1, v2)``."""
    vn = w0 * m0 + w1 * m1 + w2 * m2
    into = below & (vn < 0.0)
    vi = vn if into else 0.0
    t0 = w0 - vi * m0
    t1 = w1 - vi * m1
    t2 = w2 - vi * m2
    vt = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    scale = max(0.0, 1.0 - mu * (-vn) / vt) if (vt > 0.0) & into else 1.0
    stuck = (scale == 0.0) & (vt > 0.0)
    f = 1.0 - scale  # 0 unless friction acted
    d0 = y0 - a0
    d1 = y1 - a1
    d2 = y2 - a2
    dn = d0 * m0 + d1 * m1 + d2 * m2
    return (a0 if stuck else y0 - f * (d0 - dn * m0), a1 if stuck else y1 - f * (d1 - dn * m1),
            a2 if stuck else y2 - f * (d2 - dn * m2), scale * t0, scale * t1, scale * t2)


@njit(inline="always", **_JIT)
def plane_sustained(c, xc0, xc1, xc2, x0, x1, x2, v0, v1, v2, active):
    """:func:`_sustained` for the plane row ``c`` (P, N, -, k_r, mu, -), branch-free (the fused pass
    inlines it for resting and sliding particles, so they need no event pass): the end point back on the
    plane, the velocity into it removed, friction on v_T and on the displacement since ``xc``, and a
    particle static friction holds left where it touched. ``active`` False returns the input unchanged
    (a mask, not a branch: the loop that calls it keeps vectorising; measured 25 against 110 M
    particle-steps/s with the result selected outside). Returns ``(x0, x1, x2, v0, v1, v2)``."""
    n0 = c[3]
    n1 = c[4]
    n2 = c[5]
    phi = (x0 - c[0]) * n0 + (x1 - c[1]) * n1 + (x2 - c[2]) * n2
    below = (phi < 0.0) & active
    pen = phi if below else 0.0
    phi_c = (xc0 - c[0]) * n0 + (xc1 - c[1]) * n1 + (xc2 - c[2]) * n2
    return _slide(c[8], xc0 - phi_c * n0, xc1 - phi_c * n1, xc2 - phi_c * n2, x0 - pen * n0, x1 - pen * n1,
                  x2 - pen * n2, v0, v1, v2, n0, n1, n2, below)


@njit(inline="always", **_JIT)
def plane_rests(c, p0, p1, p2, u0, u1, u2, rest_speed):
    """Whether a step from ``(p, u)`` that ends below the plane ``c`` is sustained contact from its start
    (the particle starts on or behind the plane, not moving away, slower than ``rest_speed``): the one
    case the fused pass resolves inline with :func:`plane_sustained`. Returns ``(rests, phi_start)``."""
    phi = (p0 - c[0]) * c[3] + (p1 - c[1]) * c[4] + (p2 - c[2]) * c[5]
    un = u0 * c[3] + u1 * c[4] + u2 * c[5]
    return (phi <= 0.0) & (un <= 0.0) & (un >= -rest_speed), phi


@njit(inline="always", **_JIT)
def plane_rest_step(c, p0, p1, p2, x0, x1, x2, w0, w1, w2, phi_start, active):
    """What :func:`resolve_particle` gives a particle for which :func:`plane_rests` holds and the plane
    is the scene's only collider: the collision-free end (moved out with the start, if the start was
    behind the plane) through :func:`plane_sustained` (as ``_settle`` does for a single collider).
    ``active`` False: the input unchanged."""
    sh = min(phi_start, 0.0) if active else 0.0
    xc0 = p0 - sh * c[3]
    xc1 = p1 - sh * c[4]
    xc2 = p2 - sh * c[5]
    return plane_sustained(c, xc0, xc1, xc2, x0 - sh * c[3], x1 - sh * c[4], x2 - sh * c[5], w0, w1, w2,
                           active)


@njit(inline="always", **_JIT)
def axis_plane_rest_step(c, axis, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1, w2, rest_speed, active):
    """:func:`plane_rests` and :func:`plane_rest_step` for a plane whose normal is ``s = c[3 + axis]``
    (+-1) times the unit vector of ``axis`` (a compile-time constant): the same operations with the
    products by the normal's zero components left out, so the same numbers up to the sign of a zero.
    The fused pass computes it for every particle, branch-free, when such a plane is the scene's only
    collider (the ground nearly always is). Returns ``(rests, x0, x1, x2, v0, v1, v2)``: where
    ``rests`` and ``active``, the resolved state, else the input unchanged."""
    s = c[3 + axis]
    pa = c[axis]
    qa = p0 if axis == 0 else (p1 if axis == 1 else p2)
    ua = u0 if axis == 0 else (u1 if axis == 1 else u2)
    phi_start = (qa - pa) * s
    un = ua * s
    rests = (phi_start <= 0.0) & (un <= 0.0) & (un >= -rest_speed)
    on = rests & active
    sh = min(phi_start, 0.0) if on else 0.0
    # the start point (moved out if it was behind the plane) and the end, along the axis
    xca = qa - sh * s
    xa = (x0 if axis == 0 else (x1 if axis == 1 else x2)) - sh * s
    phi = (xa - pa) * s
    below = (phi < 0.0) & on
    pen = phi if below else 0.0
    ya = xa - pen * s
    wa = w0 if axis == 0 else (w1 if axis == 1 else w2)
    vn = wa * s
    into = below & (vn < 0.0)
    vi = vn if into else 0.0
    ta = wa - vi * s
    t0 = ta if axis == 0 else w0
    t1 = ta if axis == 1 else w1
    t2 = ta if axis == 2 else w2
    vt = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    scale = max(0.0, 1.0 - c[8] * (-vn) / vt) if (vt > 0.0) & into else 1.0
    stuck = (scale == 0.0) & (vt > 0.0)
    phi_c = (xca - pa) * s
    f = 1.0 - scale
    da = ya - xca
    dn = da * s
    out_a = (xca - phi_c * s) if stuck else (ya - f * (da - dn * s))
    o0 = out_a if axis == 0 else (p0 if stuck else (x0 - f * (x0 - p0)))
    o1 = out_a if axis == 1 else (p1 if stuck else (x1 - f * (x1 - p1)))
    o2 = out_a if axis == 2 else (p2 if stuck else (x2 - f * (x2 - p2)))
    return rests, o0, o1, o2, scale * t0, scale * t1, scale * t2


@njit(inline="always", **_JIT)
def _on_surface(phi, un, p0, p1, p2, u0, u1, u2, size, rest_speed):
    """Whether a start ``p`` (velocity ``u``) at signed distance ``phi`` from a ball's or box's surface
    (``un`` = u . n there, ``size`` the collider's radius or 0) is sustained contact from the start: in
    the solid, or on its surface within :data:`ON_SURFACE` and not moving away, and not moving into it
    faster than ``rest_speed``. A start within ON_SURFACE outside is what sustained contact's projection
    leaves (|phi| ~ 1e-15 R, v.n ~ 1e-16 |v|); the event search would find the surface a few 1e-8 s into
    the step (measured: at most 2.5e-7 m apart at the step's end)."""
    on = (phi < 0.0) | ((phi <= ON_SURFACE * (abs(p0) + abs(p1) + abs(p2) + size))
                        & (un <= ON_SURFACE * (abs(u0) + abs(u1) + abs(u2))))
    return on & (un >= -rest_speed)


@njit(inline="always", **_JIT)
def sphere_settle(c, a0, a1, a2, x0, x1, x2, w0, w1, w2, active):
    """Sustained contact with the solid ball ``c`` from the contact point ``a`` to the end of the step
    ``(x, w)``: an end inside the ball goes back on it along its radius, then :func:`_slide` with the
    normal there. Branch-free; ``active`` False (or an end outside): the end unchanged. Returns ``(x0,
    x1, x2, v0, v1, v2)``."""
    e0 = x0 - c[0]
    e1 = x1 - c[1]
    e2 = x2 - c[2]
    re = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    ie = 1.0 / re if re > 0.0 else 0.0
    m0 = e0 * ie if re > 0.0 else 1.0
    m1 = e1 * ie
    m2 = e2 * ie
    depth = re - c[6]
    below = active & (depth < 0.0)
    pen = depth if below else 0.0
    return _slide(c[8], a0, a1, a2, x0 - pen * m0, x1 - pen * m1, x2 - pen * m2, w0, w1, w2, m0, m1, m2,
                  below)


@njit(inline="always", **_JIT)
def sphere_rest_step(c, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1, w2, rest_speed, active):
    """Resting and sliding on the solid ball ``c`` (centre, -, radius, k_r, mu) when it is the only
    collider: what :func:`resolve_particle` gives a step from ``(p, u)`` to the collision-free end
    ``(x, w)`` that starts in sustained contact (:func:`_on_surface`), branch-free (the fused pass
    computes it for every particle; the event passes' :func:`rest_short` takes the same operations, and
    for a start in the ball the event search gives the same numbers bit for bit). The start and the end
    move out along the start's normal by its depth, then :func:`sphere_settle`. Three square roots and
    three divisions. Returns ``(rests, x0, x1, x2, v0, v1, v2)``: where ``rests`` and ``active`` the
    resolved state, else the input unchanged."""
    q0 = p0 - c[0]
    q1 = p1 - c[1]
    q2 = p2 - c[2]
    rp = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
    ip = 1.0 / rp if rp > 0.0 else 0.0  # as surface() normalises
    n0 = q0 * ip if rp > 0.0 else 1.0  # at the centre any direction will do
    n1 = q1 * ip
    n2 = q2 * ip
    phi = rp - c[6]
    rests = _on_surface(phi, u0 * n0 + u1 * n1 + u2 * n2, p0, p1, p2, u0, u1, u2, abs(c[6]), rest_speed)
    go = rests & active
    sh = phi if go else 0.0
    r = sphere_settle(c, p0 - sh * n0, p1 - sh * n1, p2 - sh * n2, x0 - sh * n0, x1 - sh * n1, x2 - sh * n2,
                      w0, w1, w2, go)
    return (rests, r[0] if go else x0, r[1] if go else x1, r[2] if go else x2, r[3] if go else w0,
            r[4] if go else w1, r[5] if go else w2)


@njit(inline="always", **_JIT)
def _box_gaps(c, x0, x1, x2):
    """Per axis, how far ``x`` is outside the box ``c``'s slab (``g``, < 0 inside) and the side it is
    nearer (``s``, +-1): ``(g0, g1, g2, s0, s1, s2)``."""
    return (max(c[0] - x0, x0 - c[3]), max(c[1] - x1, x1 - c[4]), max(c[2] - x2, x2 - c[5]),
            1.0 if x0 - c[3] >= c[0] - x0 else -1.0, 1.0 if x1 - c[4] >= c[1] - x1 else -1.0,
            1.0 if x2 - c[5] >= c[2] - x2 else -1.0)


@njit(inline="always", **_JIT)
def box_settle(c, a0, a1, a2, x0, x1, x2, w0, w1, w2, active):
    """:func:`sphere_settle` for the solid box ``c`` (lower, upper, -, k_r, mu): an end inside the box
    goes back out through its nearest face (outside and on a face is the allowed side), then
    :func:`_slide` with that face's normal. Branch-free; returns ``(x0, x1, x2, v0, v1, v2)``."""
    h0, h1, h2, t0, t1, t2 = _box_gaps(c, x0, x1, x2)
    below = active & (h0 < 0.0) & (h1 < 0.0) & (h2 < 0.0)
    bx0 = (h0 >= h1) & (h0 >= h2)
    bx1 = (not bx0) & (h1 >= h2)
    m0 = t0 if bx0 else 0.0
    m1 = t1 if bx1 else 0.0
    m2 = 0.0 if bx0 | bx1 else t2
    pen = max(h0, max(h1, h2)) if below else 0.0
    return _slide(c[8], a0, a1, a2, x0 - pen * m0, x1 - pen * m1, x2 - pen * m2, w0, w1, w2, m0, m1, m2,
                  below)


@njit(inline="always", **_JIT)
def box_rest_step(c, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1, w2, rest_speed, active):
    """:func:`sphere_rest_step` for the solid box ``c``: the start's distance and normal as
    :func:`surface` gives them (the nearest face inside, the direction from the nearest point outside),
    then :func:`box_settle`. Two square roots and two divisions. Returns ``(rests, x0, x1, x2, v0, v1,
    v2)``."""
    g0, g1, g2, s0, s1, s2 = _box_gaps(c, p0, p1, p2)
    inside = (g0 <= 0.0) & (g1 <= 0.0) & (g2 <= 0.0)
    ax0 = (g0 >= g1) & (g0 >= g2)
    ax1 = (not ax0) & (g1 >= g2)
    o0 = s0 * max(g0, 0.0)
    o1 = s1 * max(g1, 0.0)
    o2 = s2 * max(g2, 0.0)
    d = np.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
    idd = 1.0 / d if d > 0.0 else 0.0  # as surface() normalises
    phi = max(g0, max(g1, g2)) if inside else d
    n0 = (s0 if ax0 else 0.0) if inside else o0 * idd
    n1 = (s1 if ax1 else 0.0) if inside else o1 * idd
    n2 = (0.0 if ax0 | ax1 else s2) if inside else o2 * idd
    rests = _on_surface(phi, u0 * n0 + u1 * n1 + u2 * n2, p0, p1, p2, u0, u1, u2, 0.0, rest_speed)
    go = rests & active
    sh = phi if go else 0.0
    r = box_settle(c, p0 - sh * n0, p1 - sh * n1, p2 - sh * n2, x0 - sh * n0, x1 - sh * n1, x2 - sh * n2, w0,
                   w1, w2, go)
    return (rests, r[0] if go else x0, r[1] if go else x1, r[2] if go else x2, r[3] if go else w0,
            r[4] if go else w1, r[5] if go else w2)


@leaf
def _sphere_settle_call(c, a0, a1, a2, x0, x1, x2, w0, w1, w2):
    """:func:`sphere_settle` as a call, for :func:`_sustained` (inlined there it cost 3.5 s of a cold
    compile; a call costs less than the sustained step)."""
    return sphere_settle(c, a0, a1, a2, x0, x1, x2, w0, w1, w2, True)


@leaf
def _box_settle_call(c, a0, a1, a2, x0, x1, x2, w0, w1, w2):
    """:func:`box_settle` as a call (see :func:`_sphere_settle_call`)."""
    return box_settle(c, a0, a1, a2, x0, x1, x2, w0, w1, w2, True)


@leaf
def _sustained(kind, C, j, xc0, xc1, xc2, x0, x1, x2, v0, v1, v2, rest_speed):
    """Sustained contact with collider ``j`` from the contact point ``xc`` to the end of the step ``(x,
    v)``: the end point back on the surface along its normal, the velocity without its part into the
    surface, friction on the tangential velocity and on the tangential displacement since ``xc``."""
    c = (C[j, 0], C[j, 1], C[j, 2], C[j, 3], C[j, 4], C[j, 5], C[j, 6], C[j, 7], C[j, 8], C[j, 9])
    if kind == PLANE or kind == PLANE_X or kind == PLANE_Y or kind == PLANE_Z:
        return plane_sustained(c, xc0, xc1, xc2, x0, x1, x2, v0, v1, v2, True)
    if kind == SPHERE:  # the fused pass's and the short way's function (the same numbers)
        return _sphere_settle_call(c, xc0, xc1, xc2, x0, x1, x2, v0, v1, v2)
    if kind == BOX:
        return _box_settle_call(c, xc0, xc1, xc2, x0, x1, x2, v0, v1, v2)
    phi, n0, n1, n2 = surface(kind, C, j, x0, x1, x2)
    if phi >= 0.0:
        return x0, x1, x2, v0, v1, v2
    x0 -= phi * n0
    x1 -= phi * n1
    x2 -= phi * n2
    if kind == SPHERE_INSIDE:  # the normal where the particle now is (radial); SPHERE returned above
        n0, n1, n2 = surface(kind, C, j, x0, x1, x2)[1:]
    vn = v0 * n0 + v1 * n1 + v2 * n2
    if vn >= 0.0:
        return x0, x1, x2, v0, v1, v2
    t0 = v0 - vn * n0
    t1 = v1 - vn * n1
    t2 = v2 - vn * n2
    vt = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    mu = C[j, 8]
    scale = max(0.0, 1.0 - mu * (-vn) / vt) if vt > 0.0 else 1.0
    if scale == 0.0 and vt > 0.0:  # static friction holds: the particle stays where it touched
        phi_c, m0, m1, m2 = surface(kind, C, j, xc0, xc1, xc2)
        return xc0 - phi_c * m0, xc1 - phi_c * m1, xc2 - phi_c * m2, 0.0, 0.0, 0.0
    if scale < 1.0:
        d0 = x0 - xc0
        d1 = x1 - xc1
        d2 = x2 - xc2
        dn = d0 * n0 + d1 * n1 + d2 * n2
        x0 -= (1.0 - scale) * (d0 - dn * n0)
        x1 -= (1.0 - scale) * (d1 - dn * n1)
        x2 -= (1.0 - scale) * (d2 - dn * n2)
        if kind == SPHERE_INSIDE:  # along the tangent plane of a concave wall is outside it: back on it
            phi_f, f0, f1, f2 = surface(kind, C, j, x0, x1, x2)
            if phi_f < 0.0:
                x0 -= phi_f * f0
                x1 -= phi_f * f1
                x2 -= phi_f * f2
    return x0, x1, x2, scale * t0, scale * t1, scale * t2


@leaf
def _settle(codes, C, m, xc0, xc1, xc2, x0, x1, x2, v0, v1, v2, rest_speed):
    """:func:`_sustained` with every collider the end point is on the wrong side of (a corner where two
    surfaces meet; twice, so the second does not undo the first; once for a single collider)."""
    for _ in range(2 if m > 1 else 1):
        for j in range(m):
            x0, x1, x2, v0, v1, v2 = _sustained(codes[j], C, j, xc0, xc1, xc2, x0, x1, x2, v0, v1, v2,
                                                rest_speed)
    return x0, x1, x2, v0, v1, v2


@leaf
def _hermite(P, d, p, u, x, w, ih):
    """Row ``d`` of the path: the cubic Hermite interpolant of ``(p, u)`` at 0 and ``(x, w)`` at 1/ih."""
    slope = (x - p) * ih
    P[d, 0] = p
    P[d, 1] = u
    P[d, 2] = (3.0 * slope - 2.0 * u - w) * ih
    P[d, 3] = (u + w - 2.0 * slope) * ih * ih


@leaf
def _restart(P, d, x, v, s):
    """Row ``d`` of the path restarted at its time ``s`` from position ``x`` and velocity ``v`` with the
    same acceleration and jerk there."""
    P[d, 2] = P[d, 2] + 3.0 * P[d, 3] * s
    P[d, 0] = x
    P[d, 1] = v


@leaf
def _no_energy_gain(kind, C, j, w, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1, w2, h, y0, y1, y2, v0, v1, v2,
                    events):
    """An impact never adds energy: with the step's mean acceleration ``a = (w - u)/h`` as the field,
    the particle's energy ``|v|^2/2 - a.x`` after the contact (``y``, ``v``) may not exceed that of the
    collision-free end ``(x, w)``; where it would (a first-order integrator's end state is not on the
    path the impact was located on), the outgoing normal speed at collider ``j`` is reduced to match.
    Where the located impact is exact (constant forces under rk4, Verlet, midpoint) this changes
    nothing beyond round-off. Returns ``(y0, y1, y2, v0, v1, v2, events)``."""
    ih = 1.0 / h
    a0 = (w0 - u0) * ih
    a1 = (w1 - u1) * ih
    a2 = (w2 - u2) * ih
    free_e = 0.5 * (w0 * w0 + w1 * w1 + w2 * w2) - (a0 * x0 + a1 * x1 + a2 * x2)
    new_e = 0.5 * (v0 * v0 + v1 * v1 + v2 * v2) - (a0 * y0 + a1 * y1 + a2 * y2)
    excess = new_e - free_e
    if not excess > 0.0:
        return y0, y1, y2, v0, v1, v2, events
    n0, n1, n2 = feature(kind, C, j, w, y0, y1, y2)[1:]
    vn = v0 * n0 + v1 * n1 + v2 * n2
    if vn <= 0.0:
        return y0, y1, y2, v0, v1, v2, events
    cut = vn - np.sqrt(max(vn * vn - 2.0 * excess, 0.0))
    return y0, y1, y2, v0 - cut * n0, v1 - cut * n1, v2 - cut * n2, events


@leaf
def rest_short(codes, C, m, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1, w2, rest_speed):
    """:func:`resolve_particle`'s short way: with one collider, a ball (solid or container) or a box, and
    a start in it or on its surface (:func:`_on_surface`: a particle resting or sliding there) not moving
    into it faster than ``rest_speed``, sustained contact from the start; skipping the event search is
    most of a sliding particle's step. For a lone solid ball or box this is what the fused pass's
    :func:`sphere_rest_step` and :func:`box_rest_step` compute (the same operations, so the same
    numbers), and what the event search gives for a start inside. Returns ``(rests, x0, x1, x2, v0, v1,
    v2)``, the input end where it does not apply."""
    kind = codes[0] if m == 1 else NO_COLLIDER
    if kind == SPHERE or kind == SPHERE_INSIDE or kind == BOX:
        phi, n0, n1, n2 = surface(kind, C, ROW0, p0, p1, p2)
        size = abs(C[0, 6]) if kind != BOX else 0.0
        if _on_surface(phi, u0 * n0 + u1 * n1 + u2 * n2, p0, p1, p2, u0, u1, u2, size, rest_speed):
            if phi != 0.0:  # in it, or outside within round-off: from the surface point
                p0, p1, p2 = p0 - phi * n0, p1 - phi * n1, p2 - phi * n2
                x0, x1, x2 = x0 - phi * n0, x1 - phi * n1, x2 - phi * n2
            r = _settle(codes, C, m, p0, p1, p2, x0, x1, x2, w0, w1, w2, rest_speed)
            return True, r[0], r[1], r[2], r[3], r[4], r[5]
    return False, x0, x1, x2, w0, w1, w2


@njit(**_JIT)
def resolve_particle(codes, C, m, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1, w2, h, rest_speed):
    """The events of one detected particle's step (see the module docstring): from the start ``(p, u)``
    and the collision-free end ``(x, w)`` of a step of ``h`` seconds, the end state with every impact
    located in time and sustained contact applied. Returns ``(x0, x1, x2, v0, v1, v2, events)``:
    ``events`` the number of responses (0: the input end state, bit for bit)."""
    q = rest_short(codes, C, m, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1, w2, rest_speed)
    if q[0]:
        return q[1], q[2], q[3], q[4], q[5], q[6], 1
    return event_search(codes, C, m, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1, w2, h, rest_speed)


@njit(**_JIT)
def event_search(codes, C, m, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1, w2, h, rest_speed):
    """:func:`resolve_particle` without its short way for a start on the surface: every impact located
    along the step's path, then sustained contact (the same arguments and result)."""
    P = np.empty((3, 4))
    ih = 1.0 / h
    _hermite(P, AXIS0, p0, u0, x0, w0, ih)
    _hermite(P, AXIS1, p1, u1, x1, w1, ih)
    _hermite(P, AXIS2, p2, u2, x2, w2, ih)
    L = h
    last = np.int64(-1)
    last_w = np.int64(-1)
    events = np.int64(0)
    impacts = 0
    for _ in range(MAX_EVENTS):
        first = np.inf
        jf = np.int64(-1)
        wf = np.int64(0)
        for j in range(m):
            for w in range(6 if codes[j] == BOX_INSIDE else 1):
                s = _first_crossing(codes[j], C, j, w, P, L, j == last and w == last_w)
                if 0.0 <= s < first:
                    first, jf, wf = s, np.int64(j), np.int64(w)
        if jf < 0:
            break
        events += 1
        kind = codes[jf]
        xa0, va0 = _at(P[0, 0], P[0, 1], P[0, 2], P[0, 3], first)
        xa1, va1 = _at(P[1, 0], P[1, 1], P[1, 2], P[1, 3], first)
        xa2, va2 = _at(P[2, 0], P[2, 1], P[2, 2], P[2, 3], first)
        phi, n0, n1, n2 = feature(kind, C, jf, wf, xa0, xa1, xa2)
        if phi < 0.0:  # started the step inside: the contact point is the nearest surface point
            xa0 -= phi * n0
            xa1 -= phi * n1
            xa2 -= phi * n2
        vn = va0 * n0 + va1 * n1 + va2 * n2
        if vn >= -rest_speed:  # sustained contact for the rest of the step
            if impacts == 0:  # the path's end is the collision-free end itself (no round-off)
                xe0, ve0, xe1, ve1, xe2, ve2 = x0, w0, x1, w1, x2, w2
            else:
                xe0, ve0 = _at(P[0, 0], P[0, 1], P[0, 2], P[0, 3], L)
                xe1, ve1 = _at(P[1, 0], P[1, 1], P[1, 2], P[1, 3], L)
                xe2, ve2 = _at(P[2, 0], P[2, 1], P[2, 2], P[2, 3], L)
            if phi < 0.0:  # the whole step from the surface point
                xe0 -= phi * n0
                xe1 -= phi * n1
                xe2 -= phi * n2
            r = _settle(codes, C, m, xa0, xa1, xa2, xe0, xe1, xe2, ve0, ve1, ve2, rest_speed)
            if impacts == 0:
                return r[0], r[1], r[2], r[3], r[4], r[5], events
            return _no_energy_gain(codes[last], C, last, last_w, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1,
                                   w2, h, r[0], r[1], r[2], r[3], r[4], r[5], events)
        # an impact: reflect with restitution, Coulomb friction on the impulse
        kr = C[jf, 7]
        mu = C[jf, 8]
        t0 = va0 - vn * n0
        t1 = va1 - vn * n1
        t2 = va2 - vn * n2
        vt = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        cut = min(mu * (1.0 + kr) * (-vn), vt)
        f = (1.0 - cut / vt) if vt > 0.0 else 1.0
        nv = -kr * vn
        # the rest of the path: from the impact, the same acceleration and jerk
        _restart(P, AXIS0, xa0, f * t0 + nv * n0, first)
        _restart(P, AXIS1, xa1, f * t1 + nv * n1, first)
        _restart(P, AXIS2, xa2, f * t2 + nv * n2, first)
        L -= first
        last = jf
        last_w = wf
        impacts += 1
    if events == 0:
        return x0, x1, x2, w0, w1, w2, 0
    xe0, ve0 = _at(P[0, 0], P[0, 1], P[0, 2], P[0, 3], L)
    xe1, ve1 = _at(P[1, 0], P[1, 1], P[1, 2], P[1, 3], L)
    xe2, ve2 = _at(P[2, 0], P[2, 1], P[2, 2], P[2, 3], L)
    r = _settle(codes, C, m, xe0, xe1, xe2, xe0, xe1, xe2, ve0, ve1, ve2, rest_speed)
    return _no_energy_gain(codes[last], C, last, last_w, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1, w2,
                           h, r[0], r[1], r[2], r[3], r[4], r[5], events)


@njit(inline="always", **_JIT)
def store(Y, i, r, three):
    """Write the state ``r`` = (x0, x1, x2, v0, v1, v2, ...) of particle ``i`` into ``Y`` (its third
    components only when ``three``)."""
    Y[0, 0, i] = r[0]
    Y[0, 1, i] = r[1]
    Y[1, 0, i] = r[3]
    Y[1, 1, i] = r[4]
    if three:
        Y[0, 2, i] = r[2]
        Y[1, 2, i] = r[5]


# --------------------------------------------------------------------------- the post-step pass
@dual(size="n")
def resolve_contacts(Y0, Y, free, n, codes, C, rest_speed, h):
    """Contact for every live particle after a step of ``h`` seconds from ``Y0`` to ``Y`` (in place),
    with the colliders of the table ``(codes, C)``; returns how many particles had events. The pass
    every integrator but the fused symplectic Euler takes (and the compiled runs of them)."""
    three = Y.shape[1] == 3
    m = codes.shape[0]
    solo = m == 1 and (codes[0] == PLANE or codes[0] == PLANE_X or codes[0] == PLANE_Y or codes[0] == PLANE_Z)
    c = (C[0, 0], C[0, 1], C[0, 2], C[0, 3], C[0, 4], C[0, 5], C[0, 6], C[0, 7], C[0, 8], C[0, 9]) if m else (
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    count = 0
    for i in prange(n):
        if free[i] == 0.0:
            continue
        x0 = Y[0, 0, i]
        x1 = Y[0, 1, i]
        x2 = Y[0, 2, i] if three else 0.0
        p0 = Y0[0, 0, i]
        p1 = Y0[0, 1, i]
        p2 = Y0[0, 2, i] if three else 0.0
        if not detect(codes, C, m, x0, x1, x2, p0, p1, p2):
            continue
        u0, u1, u2 = Y0[1, 0, i], Y0[1, 1, i], Y0[1, 2, i] if three else 0.0
        w0, w1, w2 = Y[1, 0, i], Y[1, 1, i], Y[1, 2, i] if three else 0.0
        rests = False
        phi_start = 0.0
        if solo:  # resting or sliding on the only collider, a plane: the short path, bit for bit the same
            rests, phi_start = plane_rests(c, p0, p1, p2, u0, u1, u2, rest_speed)
        if rests:
            q = plane_rest_step(c, p0, p1, p2, x0, x1, x2, w0, w1, w2, phi_start, True)
            r = (q[0], q[1], q[2], q[3], q[4], q[5], 1)
        else:
            r = resolve_particle(codes, C, m, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1, w2, h, rest_speed)
        if r[6] > 0:
            store(Y, i, r, three)
            count += 1
    return count


# --------------------------------------------------------------------------- sustained contact as a force
@leaf
def _curvature(kind, C, j, x0, x1, x2, v0, v1, v2, n0, n1, n2):
    """``v^T H v`` of collider ``j`` at ``x`` (H the Hessian of phi): ``|v_T|^2 / r`` on a solid ball,
    ``-|v_T|^2 / r`` inside a spherical container, 0 on planes and box faces."""
    if kind != SPHERE and kind != SPHERE_INSIDE:
        return 0.0
    q0 = x0 - C[j, 0]
    q1 = x1 - C[j, 1]
    q2 = x2 - C[j, 2]
    r = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
    vn = v0 * n0 + v1 * n1 + v2 * n2
    vt2 = max(v0 * v0 + v1 * v1 + v2 * v2 - vn * vn, 0.0)
    return vt2 / r if kind == SPHERE else -vt2 / r


@leaf
def _face_contact(kind, n0, n1, n2):
    """Whether the nearest feature is a surface sustained contact can follow: not a box's edge or corner
    (its normal is then not along an axis), which is left to the impact model."""
    if kind != BOX:
        return True
    return ((n0 == 0.0) + (n1 == 0.0) + (n2 == 0.0)) >= 2


#: the sustained-contact force holds a particle on a curved surface only while a step moves it at most
#: this fraction of the radius along it (|v_T| h <= R / 10): faster, its circular motion is not resolved
#: by the step (a particle sliding at 10 km/s around a 1 m container at 1 ms is omega h = 10, past
#: rk4's stability limit) and the impulse model (first order, never unstable) takes it
CURVE_STEP = 0.1


@leaf
def _resolved(kind, C, j, v0, v1, v2, n0, n1, n2, h):
    """Whether a step of ``h`` s resolves the motion along collider ``j``'s curvature (see CURVE_STEP)."""
    if kind != SPHERE and kind != SPHERE_INSIDE:
        return True
    vn = v0 * n0 + v1 * n1 + v2 * n2
    vt2 = max(v0 * v0 + v1 * v1 + v2 * v2 - vn * vn, 0.0)
    return vt2 * h * h <= (CURVE_STEP * C[j, 6]) ** 2


@leaf
def mark_sustained(Y, free, n, codes, C, rest_speed, h, active):
    """The particles in sustained contact at the start of a step, for :func:`sustained_contact_forces`:
    ``active[i]`` (int64, ``(cap,)``) becomes ``j + 1`` for the first collider ``j`` whose surface the
    free particle ``i`` is within ``C[j, 9]`` (m) of, moving across it slower than ``rest_speed`` (on a
    face: a box's edges and corners are left to the impact model; on a sphere: a step of ``h`` s
    resolves its motion along it, :data:`CURVE_STEP`), else 0. Decided once per step, so every stage
    of the step sees the same constraint. Returns how many are active."""
    three = Y.shape[1] == 3
    m = codes.shape[0]
    count = 0
    for i in range(n):
        active[i] = 0
        if free[i] == 0.0:
            continue
        x0, x1, x2 = Y[0, 0, i], Y[0, 1, i], Y[0, 2, i] if three else 0.0
        v0, v1, v2 = Y[1, 0, i], Y[1, 1, i], Y[1, 2, i] if three else 0.0
        for j in range(m):
            phi, n0, n1, n2 = surface(codes[j], C, j, x0, x1, x2)
            if (phi <= C[j, 9] and abs(v0 * n0 + v1 * n1 + v2 * n2) <= rest_speed
                    and _face_contact(codes[j], n0, n1, n2)
                    and _resolved(codes[j], C, j, v0, v1, v2, n0, n1, n2, h)):
                active[i] = j + 1
                count += 1
                break
    return count


@leaf
def sustained_contact_forces(Y, F, inv_mass, free, g, drag_k, n, codes, C, active, pushing, use_f):
    """Sustained contact as a unilateral constraint (CONTACT.md section 3): every particle ``i`` marked
    by :func:`mark_sustained` (``active[i] = j + 1``) gets the normal force ``lambda n`` of collider ``j``
    at the state ``Y``, ``lambda = -(n . f + m v^T H v)`` (``f`` every applied force, folded gravity
    ``g`` and drag ``drag_k`` included), kept only while it pushes (``lambda >= 0``), added into the
    accumulator ``F`` ``(dim, cap)``. The particle then follows the surface with the integrator's own
    order, and leaves it where ``lambda`` would turn negative. ``pushing[i]`` (uint8) records whether
    the force pushed in this evaluation (the last one of a step tells :func:`hold_on_surface`).
    ``use_f``: whether ``F`` already holds forces (else it is cleared first). Colliders must be
    frictionless (friction is the impact model's). Returns whether ``F`` holds forces now."""
    three = Y.shape[1] == 3
    if not use_f:
        for d in range(F.shape[0]):
            for i in range(n):
                F[d, i] = 0.0
    g2 = g[2] if three else 0.0
    for i in range(n):
        if active[i] == 0:
            continue
        j = active[i] - 1
        kind = codes[j]
        mass = 1.0 / inv_mass[i]
        x0, x1, x2 = Y[0, 0, i], Y[0, 1, i], Y[0, 2, i] if three else 0.0
        v0, v1, v2 = Y[1, 0, i], Y[1, 1, i], Y[1, 2, i] if three else 0.0
        f0 = F[0, i] + mass * g[0] - drag_k * v0
        f1 = F[1, i] + mass * g[1] - drag_k * v1
        f2 = (F[2, i] if three else 0.0) + mass * g2 - drag_k * v2
        n0, n1, n2 = surface(kind, C, j, x0, x1, x2)[1:]
        lam = -(f0 * n0 + f1 * n1 + f2 * n2) - mass * _curvature(kind, C, j, x0, x1, x2, v0, v1, v2, n0, n1,
                                                                  n2)
        pushing[i] = 1 if lam > 0.0 else 0
        if lam > 0.0:
            F[0, i] += lam * n0
            F[1, i] += lam * n1
            if three:
                F[2, i] += lam * n2
    return True


@leaf
def hold_on_surface(Y, n, codes, C, active, pushing):
    """After the step: every particle the sustained-contact force still pushed (``active``, ``pushing``)
    is put back on its collider's surface along the normal and its velocity across it removed (C = 0,
    C-dot = 0: the drift of an integrator's own error, O(h^(p+1)) a step, both ways). Particles whose
    force stopped pushing are leaving and are let go. Returns how many were held."""
    three = Y.shape[1] == 3
    count = 0
    for i in range(n):
        if active[i] == 0 or pushing[i] == 0:
            continue
        j = active[i] - 1
        x0, x1, x2 = Y[0, 0, i], Y[0, 1, i], Y[0, 2, i] if three else 0.0
        phi, n0, n1, n2 = surface(codes[j], C, j, x0, x1, x2)
        x0 -= phi * n0
        x1 -= phi * n1
        x2 -= phi * n2
        n0, n1, n2 = surface(codes[j], C, j, x0, x1, x2)[1:]
        v0, v1, v2 = Y[1, 0, i], Y[1, 1, i], Y[1, 2, i] if three else 0.0
        vn = v0 * n0 + v1 * n1 + v2 * n2
        Y[0, 0, i] = x0
        Y[0, 1, i] = x1
        Y[1, 0, i] = v0 - vn * n0
        Y[1, 1, i] = v1 - vn * n1
        if three:
            Y[0, 2, i] = x2
            Y[1, 2, i] = v2 - vn * n2
        count += 1
    return count
