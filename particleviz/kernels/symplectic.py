"""The fused symplectic-Euler pass: folded gravity and drag and every built-in collider in one pass over
memory. Called by :class:`particleviz.integrators.SymplecticEuler`.

:func:`symplectic_euler_step` is the pass every scene takes: specialised at compile time on the
dimension, on unit masses, on the force accumulator and on the kind of each of up to ``FUSED_SLOTS``
colliders (``K0..K3``, codes below), applied in order to each particle right after its drift, with the
start-of-step position still in registers (so continuous detection needs no copy of the positions).
The per-particle pieces are ``@njit(inline="always")`` functions a compiled caller can reuse:
:func:`kick_drift` (the update) and ``COLLIDE[kind]`` (one collider's response, one function per kind,
over the functions of :mod:`particleviz.kernels.contact`). A caller picks the function in Python (a
compile-time choice), so only the code of the kinds a scene uses is compiled.

"""

from __future__ import annotations

from numba import njit, prange

from . import contact
from ._compile import _JIT, specialised
from .contact import (
    axis_plane_particle,
    box_inside_particle,
    plane_particle,
    solid_box_particle,
    sphere_particle,
)

# default values of the compile-time switches (only for reading the source; variants override them; the
# slots K0..K3 become functions of COLLIDE)
UNIFORM = USE_F = DIM3 = True
K0 = K1 = K2 = K3 = None

#: fused-collider kind codes (the ``K0..K3`` switches of :func:`symplectic_euler_step`)
NO_COLLIDER, PLANE, SPHERE, SPHERE_INSIDE, BOX, BOX_INSIDE, PLANE_X, PLANE_Y, PLANE_Z = range(9)
KIND_CODES = {"plane": PLANE, "sphere": SPHERE, "sphere_inside": SPHERE_INSIDE, "box": BOX,
              "box_inside": BOX_INSIDE}
#: a plane whose normal is +-1 along one axis takes the code of that axis (fewer operations, same result)
AXIS_PLANE_CODES = (PLANE_X, PLANE_Y, PLANE_Z)
#: colliders one pass takes (more are resolved after the step)
FUSED_SLOTS = 4
#: columns of a collider's parameter row: a (point / centre / lower, 3), b (normal / upper, 3), radius,
#: restitution, friction, tol (m: start-of-step distance that counts as sustained contact)
PARAM_COLUMNS = 10



@njit(inline="always", **_JIT)
def kick_drift(p0, p1, p2, v0, v1, v2, f0, f1, f2, g0, g1, g2, drag_k, im, moving, h):
    """One particle's symplectic-Euler update with folded gravity and drag; returns ``(x, v)`` components.

    v' = v + h (g + (F - k v) / m),  x' = p + h v'  (``p`` the start position, m; ``v`` m/s; ``F`` the
    accumulated force, N, 0 when none; ``g`` m/s^2; ``drag_k`` kg/s; ``im`` = 1/m, 1/kg). A pinned
    particle (``moving`` False) keeps p and v bit for bit (a select, not a multiply: its force may be
    inf/nan). 2-D: pass 0 for every third component.
    """
    f0 = -drag_k * v0 + f0
    f1 = -drag_k * v1 + f1
    f2 = -drag_k * v2 + f2
    w0 = (v0 + h * (g0 + f0 * im)) if moving else v0
    w1 = (v1 + h * (g1 + f1 * im)) if moving else v1
    w2 = (v2 + h * (g2 + f2 * im)) if moving else v2
    return ((p0 + h * w0) if moving else p0, (p1 + h * w1) if moving else p1, (p2 + h * w2) if moving else p2,
            w0, w1, w2)


@njit(inline="always", **_JIT)
def no_collider(c, x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, h, rest_speed, three):
    """An empty slot: ``(x, v)`` unchanged."""
    return x0, x1, x2, v0, v1, v2


@njit(inline="always", **_JIT)
def plane_collide(c, x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, h, rest_speed, three):
    """:func:`~particleviz.kernels.contact.plane_particle` with the row ``c`` = (P, N, -, k_r, mu, -)."""
    r = plane_particle(x0, x1, x2, v0, v1, v2, c[0], c[1], c[2], c[3], c[4], c[5], c[7], c[8], rest_speed,
                       moving, h)
    return r[0], r[1], r[2], r[3], r[4], r[5]


def _axis_plane_collide(axis: int):
    @njit(inline="always", **_JIT)
    def collide(c, x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, h, rest_speed, three):
        r = axis_plane_particle(x0, x1, x2, v0, v1, v2, c[axis], c[3 + axis], c[7], c[8], rest_speed, moving,
                                h, axis)
        return r[0], r[1], r[2], r[3], r[4], r[5]

    collide.__doc__ = (f":func:`~particleviz.kernels.contact.axis_plane_particle` along axis {axis}, ``c`` = "
                       "(P, N, -, k_r, mu, -) with N = +-1 along that axis.")
    return collide


plane_x_collide, plane_y_collide, plane_z_collide = (_axis_plane_collide(a) for a in range(3))


@njit(inline="always", **_JIT)
def sphere_collide(c, x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, h, rest_speed, three):
    """A solid ball: :func:`~particleviz.kernels.contact.sphere_particle`, ``c`` = (centre, -, R, k_r,
    mu, tol)."""
    r = sphere_particle(x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, c[0], c[1], c[2], c[6], False, c[7], c[8],
                        rest_speed, c[9])
    return r[0], r[1], r[2], r[3], r[4], r[5]


@njit(inline="always", **_JIT)
def sphere_inside_collide(c, x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, h, rest_speed, three):
    """A spherical container: as :func:`sphere_collide` with ``inside=True``."""
    r = sphere_particle(x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, c[0], c[1], c[2], c[6], True, c[7], c[8],
                        rest_speed, c[9])
    return r[0], r[1], r[2], r[3], r[4], r[5]


@njit(inline="always", **_JIT)
def box_collide(c, x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, h, rest_speed, three):
    """A solid box: :func:`~particleviz.kernels.contact.solid_box_particle`, ``c`` = (lower, upper, -,
    k_r, mu, tol)."""
    r = solid_box_particle(x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, c[0], c[1], c[2], c[3], c[4], c[5],
                           c[7], c[8], rest_speed, c[9], three)
    return r[0], r[1], r[2], r[3], r[4], r[5]


@njit(inline="always", **_JIT)
def box_inside_collide(c, x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, h, rest_speed, three):
    """A box container: :func:`~particleviz.kernels.contact.box_inside_particle`, ``c`` = (lower,
    upper, -, k_r, mu, -)."""
    r = box_inside_particle(x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, c[0], c[1], c[2], c[3], c[4], c[5],
                            c[7], c[8], rest_speed, three)
    return r[0], r[1], r[2], r[3], r[4], r[5]


#: kind code -> the inline response function of that kind; every one has the signature
#: ``(c, x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, h, rest_speed, three) -> (x0, x1, x2, v0, v1, v2)``
COLLIDE = (no_collider, plane_collide, sphere_collide, sphere_inside_collide, box_collide, box_inside_collide,
           plane_x_collide, plane_y_collide, plane_z_collide)


@njit(inline="always", **_JIT)
def _row(C, j):
    return (C[j, 0], C[j, 1], C[j, 2], C[j, 3], C[j, 4], C[j, 5], C[j, 6], C[j, 7], C[j, 8], C[j, 9])


@specialised(("DIM3", "UNIFORM", "USE_F", "K0", "K1", "K2", "K3"), size="n",
             choices={k: COLLIDE for k in ("K0", "K1", "K2", "K3")}, depends=(contact,))
def symplectic_euler_step(Y, F, inv_mass, free, g, drag_k, h, n, inv_m0, C, rest_speed):
    """One symplectic-Euler step of the first ``n`` particles with up to four fused colliders, in place.

    Per particle: :func:`kick_drift`, then for each slot (in order) the response ``COLLIDE[K0..K3]``
    of its collider kind (``no_collider`` for an empty slot), then one write of x and v. ``Y`` ``(2,
    dim, cap)``, ``F`` ``(dim, cap)`` (read only if USE_F), ``inv_mass``/``free`` ``(cap,)`` (read
    as UNIFORM says; with 1 every particle is free with inverse mass ``inv_m0``), ``g`` ``(dim,)``,
    ``C`` ``(FUSED_SLOTS, PARAM_COLUMNS)`` the colliders' parameter rows (rows of empty slots are
    ignored). Compile-time switches: DIM3 (else 2-D), UNIFORM (the plan's ``mass_code``: 1 unit masses,
    2 per-particle masses with none pinned, 0 per-particle masses and free flags), USE_F, K0..K3.
    Straight-line code per particle, so the loop vectorises; every particle is independent, so the
    result is bit-identical for any thread count.

    Returns the number of particles whose new state is not finite (the watchdog needs no extra pass; an
    integer count, because a floating-point reduction would pin the loop to scalar order).
    """
    g0 = g[0]
    g1 = g[1]
    g2 = g[2] if DIM3 else 0.0
    c0 = _row(C, 0)
    c1 = _row(C, 1)
    c2 = _row(C, 2)
    c3 = _row(C, 3)
    bad = 0
    for i in prange(n):
        if UNIFORM == 1:
            moving = True
            im = inv_m0
        elif UNIFORM == 2:  # per-particle masses, none pinned: no free flags to read or select on
            moving = True
            im = inv_mass[i]
        else:
            moving = free[i] > 0.0
            im = inv_mass[i]
        p0 = Y[0, 0, i]
        p1 = Y[0, 1, i]
        p2 = Y[0, 2, i] if DIM3 else 0.0
        v0 = Y[1, 0, i]
        v1 = Y[1, 1, i]
        v2 = Y[1, 2, i] if DIM3 else 0.0
        f0 = F[0, i] if USE_F else 0.0
        f1 = F[1, i] if USE_F else 0.0
        f2 = (F[2, i] if DIM3 else 0.0) if USE_F else 0.0
        x0, x1, x2, v0, v1, v2 = kick_drift(p0, p1, p2, v0, v1, v2, f0, f1, f2, g0, g1, g2, drag_k, im,
                                            moving, h)
        x0, x1, x2, v0, v1, v2 = K0(c0, x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, h, rest_speed, DIM3)
        x0, x1, x2, v0, v1, v2 = K1(c1, x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, h, rest_speed, DIM3)
        x0, x1, x2, v0, v1, v2 = K2(c2, x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, h, rest_speed, DIM3)
        x0, x1, x2, v0, v1, v2 = K3(c3, x0, x1, x2, v0, v1, v2, p0, p1, p2, moving, h, rest_speed, DIM3)
        Y[0, 0, i] = x0
        Y[0, 1, i] = x1
        Y[1, 0, i] = v0
        Y[1, 1, i] = v1
        if DIM3:
            Y[0, 2, i] = x2
            Y[1, 2, i] = v2
        total = x0 + x1 + x2 + v0 + v1 + v2  # inf or nan if any component is
        bad += 0 if total - total == 0.0 else 1
    return bad
