"""The fused symplectic-Euler pass with folded gravity and drag and point-plane contact. Called by
:class:`particleviz.integrators.SymplecticEuler`."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ._compile import _JIT, specialised

# default values of the compile-time switches (only for reading the source; variants override them)
UNIFORM = USE_F = HAS_PLANE = True


@njit(inline="always", **_JIT)
def _plane_contact(x0, x1, x2, v0, v1, v2, px, py, pz, nx, ny, nz, kr, mu, rest_speed, moving, h):
    """The notes' point-plane response for one particle, branch-free; returns the new (x, v) components.

    If (x - P).N < 0 the particle is put back on the plane; if it also moves into it (v.N < 0) then
    v' = v_T - k_r v_N, or v_N' = 0 below ``rest_speed`` (resting contact), and friction shrinks |v_T|
    by mu |dv_N| without reversing it. Friction acts within the step: the step's tangential displacement
    (h v_T, the drift of symplectic Euler) shrinks by the same factor as v_T, so a particle that static
    friction holds does not creep. Untouched particles keep x and v bit for bit.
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
    )


@njit(**_JIT)
def symplectic_euler_fused(Y, F, inv_mass, free, g, drag_k, h, n, use_f, uniform, inv_m0,
                           plane_p, plane_n, plane_kr, plane_mu, rest_speed):
    """One fused symplectic-Euler step with folded gravity/drag and point-plane collisions.

    v += h (g + (F - k v)/m);  x += h v;  then for each plane (point P, unit normal N): if (x-P).N < 0
    put x back on the plane and, if moving into it (v.N < 0), respond v' = v_T - k_r v_N with friction
    reducing |v_T| by mu |dv_N| (never reversing it); an inward normal speed below ``rest_speed`` is
    zeroed instead of bounced (resting contact). Branch-free selects, scalars in registers (dim 2 or 3),
    one read and one write of x and v per particle. ``uniform`` True means every particle is free with
    inverse mass ``inv_m0`` (no per-particle array reads).
    """
    three = Y.shape[1] == 3
    g0 = g[0]
    g1 = g[1]
    g2 = g[2] if three else 0.0
    n_planes = plane_p.shape[0]
    for i in prange(n):
        w = 1.0 if uniform else free[i]
        im = inv_m0 if uniform else inv_mass[i]
        v0 = Y[1, 0, i]
        v1 = Y[1, 1, i]
        v2 = Y[1, 2, i] if three else 0.0
        f0 = -drag_k * v0
        f1 = -drag_k * v1
        f2 = -drag_k * v2
        if use_f:
            f0 += F[0, i]
            f1 += F[1, i]
            if three:
                f2 += F[2, i]
        moving = w > 0.0  # select, not multiply: a fixed particle stays put even if its force is inf/nan
        v0 = (v0 + h * (g0 + f0 * im)) if moving else v0
        v1 = (v1 + h * (g1 + f1 * im)) if moving else v1
        v2 = (v2 + h * (g2 + f2 * im)) if moving else v2
        x0 = (Y[0, 0, i] + h * v0) if moving else Y[0, 0, i]
        x1 = (Y[0, 1, i] + h * v1) if moving else Y[0, 1, i]
        x2 = ((Y[0, 2, i] + h * v2) if moving else Y[0, 2, i]) if three else 0.0
        for p in range(n_planes):
            nx = plane_n[p, 0]
            ny = plane_n[p, 1]
            nz = plane_n[p, 2] if three else 0.0
            px = plane_p[p, 0]
            py = plane_p[p, 1]
            pz = plane_p[p, 2] if three else 0.0
            x0, x1, x2, v0, v1, v2 = _plane_contact(x0, x1, x2, v0, v1, v2, px, py, pz, nx, ny, nz,
                                                    plane_kr[p], plane_mu[p], rest_speed, moving, h)
        Y[0, 0, i] = x0
        Y[0, 1, i] = x1
        Y[1, 0, i] = v0
        Y[1, 1, i] = v1
        if three:
            Y[0, 2, i] = x2
            Y[1, 2, i] = v2


@specialised(("UNIFORM", "USE_F", "HAS_PLANE"), size="n")
def symplectic_euler_fused3(Y, F, inv_mass, free, g, drag_k, h, n, inv_m0, plane_p, plane_n, kr, mu,
                            rest_speed):
    """The 3-D, at-most-one-plane specialisation of :func:`symplectic_euler_fused` (the common case).

    Compile-time switches: UNIFORM (every particle free, inverse mass ``inv_m0``: no per-particle
    reads), USE_F (add the accumulator F), HAS_PLANE (one plane P, N with k_r, mu). Straight-line code
    per particle so the loop vectorises. Returns the number of particles whose new state is not finite
    (the watchdog then needs no extra pass; an integer count, because a floating-point reduction would
    pin the loop to scalar order).
    """
    g0 = g[0]
    g1 = g[1]
    g2 = g[2]
    px = plane_p[0]
    py = plane_p[1]
    pz = plane_p[2]
    nx = plane_n[0]
    ny = plane_n[1]
    nz = plane_n[2]
    bad = 0
    for i in prange(n):
        if UNIFORM:
            moving = True
            im = inv_m0
        else:
            moving = free[i] > 0.0  # select, not multiply (a pinned particle's force may be inf/nan)
            im = inv_mass[i]
        v0 = Y[1, 0, i]
        v1 = Y[1, 1, i]
        v2 = Y[1, 2, i]
        f0 = -drag_k * v0
        f1 = -drag_k * v1
        f2 = -drag_k * v2
        if USE_F:
            f0 += F[0, i]
            f1 += F[1, i]
            f2 += F[2, i]
        v0 = (v0 + h * (g0 + f0 * im)) if moving else v0
        v1 = (v1 + h * (g1 + f1 * im)) if moving else v1
        v2 = (v2 + h * (g2 + f2 * im)) if moving else v2
        x0 = (Y[0, 0, i] + h * v0) if moving else Y[0, 0, i]
        x1 = (Y[0, 1, i] + h * v1) if moving else Y[0, 1, i]
        x2 = (Y[0, 2, i] + h * v2) if moving else Y[0, 2, i]
        if HAS_PLANE:
            x0, x1, x2, v0, v1, v2 = _plane_contact(x0, x1, x2, v0, v1, v2, px, py, pz, nx, ny, nz, kr, mu,
                                                    rest_speed, moving, h)
        Y[0, 0, i] = x0
        Y[0, 1, i] = x1
        Y[0, 2, i] = x2
        Y[1, 0, i] = v0
        Y[1, 1, i] = v1
        Y[1, 2, i] = v2
        total = x0 + x1 + x2 + v0 + v1 + v2  # inf or nan if any component is
        bad += 0 if total - total == 0.0 else 1
    return bad
