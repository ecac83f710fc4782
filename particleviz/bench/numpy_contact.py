"""Point–plane contact in plain numpy, written from ``shared/CONTACT.md`` apart from the kernels.

The numpy peers of the speed benchmark use it, and the tests use it as an independent reference for
:mod:`particleviz.kernels.contact` (a different root finder: vectorised bisection on the cubic, where
the kernel samples and takes bracketed Newton steps). The model, for a plane ``(x - P) . N >= 0``:

- the step's path is the cubic Hermite interpolant of ``(p, u)`` at 0 and ``(x, w)`` at ``h``;
- where it first crosses the plane, a normal velocity below ``-rest`` is an impact: reflected with
  restitution ``kr`` and Coulomb friction ``min(mu (1 + kr) |v_N|, |v_T|)`` on the impulse, then the rest
  of the step on the same acceleration and jerk; on one plane a second crossing in the same step is
  always slower than ``rest`` (coming back within ``h`` takes an outgoing speed below ``g h / 2``);
- otherwise sustained contact: the end of the path put back on the plane, its velocity into it removed
  and friction ``mu |dv_N|`` on the tangential velocity and on the tangential displacement since the
  contact point (static friction: the particle stays where it touched);
- an impact never adds energy ``|v|^2/2 - a . x`` (``a = (w - u)/h``) over the collision-free end.

Arrays are ``(dim, k)`` (m, m/s), one column per particle.
"""

from __future__ import annotations

import numpy as np


def _cubic(p, u, x, w, h):
    slope = (x - p) / h
    return p, u, (3.0 * slope - 2.0 * u - w) / h, (u + w - 2.0 * slope) / (h * h)


def _eval(c, s):
    c0, c1, c2, c3 = c
    return c0 + s * (c1 + s * (c2 + s * c3)), c1 + s * (2.0 * c2 + s * 3.0 * c3)


def _first_root(c, nrm, point, L, leaving):
    """Per column: the first time in [0, L] the path ``c`` goes below the plane (bisection to round-off
    in a bracket found by four samples), ``nan`` where it does not; ``leaving``: columns that start on
    the plane moving away (their start is not a crossing)."""
    def phi(s):
        return np.einsum("d,dk->k", nrm, _eval(c, s)[0] - point[:, None])

    k = c[0].shape[1]
    f0 = phi(np.zeros(k))
    root = np.where((f0 < 0.0) & ~leaving, 0.0, np.nan)
    lo = np.zeros(k)
    hi = np.full(k, np.nan)
    open_ = np.isnan(root)
    for q in range(1, 5):
        s = L * q / 4.0
        f = phi(s)
        new = open_ & (f < 0.0)
        hi = np.where(new, s, hi)
        open_ &= ~new
        lo = np.where(open_, s, lo)
    todo = np.isnan(root) & ~np.isnan(hi)
    a, b = lo.copy(), np.where(todo, hi, lo)
    for _ in range(80):
        mid = 0.5 * (a + b)
        below = phi(mid) < 0.0
        b = np.where(todo & below, mid, b)
        a = np.where(todo & ~below, mid, a)
    return np.where(todo, a, root)


def plane_contact(p, u, x, w, h, point, normal, kr, mu, rest):
    """The end state ``(x, v)`` ``(dim, k)`` of each column's step from ``(p, u)`` whose collision-free
    end ``(x, w)`` is below the plane (columns above it come back unchanged)."""
    point = np.asarray(point, dtype=np.float64)
    nrm = np.asarray(normal, dtype=np.float64)
    c = _cubic(p, u, x, w, h)
    k = p.shape[1]
    L = np.full(k, float(h))
    tau = _first_root(c, nrm, point, L, np.zeros(k, bool))
    hit = ~np.isnan(tau)
    out_x, out_v = x.copy(), w.copy()
    if not np.any(hit):
        return out_x, out_v
    t1 = np.where(hit, tau, 0.0)
    xa, va = _eval(c, t1)
    # a step that starts below the plane: the contact point is the nearest point on it
    da = nrm @ (xa - point[:, None])
    inside0 = hit & (da < 0.0)
    shift = np.where(inside0, da, 0.0) * nrm[:, None]
    xa = xa - shift
    vn = nrm @ va
    impact = hit & (vn < -rest)
    # impacts: reflect, friction on the impulse, restart the path there
    vt = va - vn * nrm[:, None]
    vt_mag = np.linalg.norm(vt, axis=0)
    cut = np.minimum(mu * (1.0 + kr) * (-vn), vt_mag)
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(vt_mag > 0.0, 1.0 - cut / vt_mag, 1.0)
    v_plus = f * vt - kr * vn * nrm[:, None]
    c2 = c[2] + 3.0 * c[3] * t1
    c_rest = (xa, v_plus, c2, c[3])
    L2 = h - t1
    tau2 = _first_root(c_rest, nrm, point, L2, impact)
    again = impact & ~np.isnan(tau2)  # back on the plane within the step: sustained from there
    # where sustained contact starts: the first crossing (no impact) or the second one
    t_s = np.where(again, np.where(again, tau2, 0.0), t1)
    path_s = tuple(np.where(again, cr, co) for cr, co in zip(c_rest, c, strict=True))
    len_s = np.where(again, L2, h)
    xc = np.where(again, _eval(path_s, t_s)[0], xa)
    xe, ve = _eval(path_s, len_s)
    xe = np.where(again, xe, xe - shift)
    sustained = hit & (~impact | again)
    free_end = impact & ~again
    xf, vf = _eval(c_rest, L2)
    out_x = np.where(free_end, xf, out_x)
    out_v = np.where(free_end, vf, out_v)
    # sustained contact: back on the plane, no velocity into it, friction (no creep)
    dist = nrm @ (xe - point[:, None])
    below = dist < 0.0
    ys = np.where(below, xe - dist * nrm[:, None], xe)
    vne = nrm @ ve
    into = below & (vne < 0.0)
    vte = ve - vne * nrm[:, None]
    vte_mag = np.linalg.norm(vte, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(into & (vte_mag > 0.0), np.maximum(0.0, 1.0 - mu * (-vne) / vte_mag), 1.0)
    d = ys - xc
    d_t = d - (nrm @ d) * nrm[:, None]
    ys = np.where(into & (scale < 1.0), ys - (1.0 - scale) * d_t, ys)
    vs = np.where(into, scale * vte, ve)
    stuck = into & (scale == 0.0) & (vte_mag > 0.0)
    xc_on = xc - (nrm @ (xc - point[:, None])) * nrm[:, None]
    ys = np.where(stuck, xc_on, ys)
    vs = np.where(stuck, 0.0, vs)
    out_x = np.where(sustained, ys, out_x)
    out_v = np.where(sustained, vs, out_v)
    # an impact never adds energy over the collision-free end
    a = (w - u) / h
    free_e = 0.5 * np.sum(w * w, axis=0) - np.sum(a * x, axis=0)
    new_e = 0.5 * np.sum(out_v * out_v, axis=0) - np.sum(a * out_x, axis=0)
    excess = np.where(impact, new_e - free_e, 0.0)
    vn_out = nrm @ out_v
    clamp = (excess > 0.0) & (vn_out > 0.0)
    cut_n = vn_out - np.sqrt(np.maximum(vn_out * vn_out - 2.0 * np.where(clamp, excess, 0.0), 0.0))
    out_v = np.where(clamp, out_v - cut_n * nrm[:, None], out_v)
    return out_x, out_v
