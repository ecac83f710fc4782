"""Constraint rows and the Lagrange-multiplier solve (Witkin's *Constrained Dynamics*). Called by
:class:`particleviz.constraints.ConstraintSolver`.

A constraint row ``r`` touches at most two particles ``idx[r, 0]`` and ``idx[r, 1]`` (-1: none), with
Jacobian blocks ``J[r, k, :dim]`` = dC_r/dx_{idx[r, k]}. The row kernels write ``idx``, ``J``, the value
``C[r]`` and ``rhs[r] = -Jdot qdot - ks C - kd Cdot``; :func:`constraint_pcg` subtracts ``J W Q`` and solves
``J W J^T lam = rhs`` by Jacobi-preconditioned conjugate gradients on the matrix-free product, and
:func:`apply_constraint_forces` adds ``J^T lam`` into the force accumulator.

Everything runs serially: the products scatter into particles and the dot products sum in row order, so
the result is bit-identical for any thread count (a parallel scatter or reduction would not be).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._compile import _JIT


@njit(inline="always", **_JIT)
def _distance(X, i, j):
    """``|x_i - x_j|`` (m) for ``X`` ``(dim, N)``: the one computation of a rod's length."""
    dd = 0.0
    for k in range(X.shape[0]):
        dk = X[k, i] - X[k, j]
        dd += dk * dk
    return math.sqrt(dd)


@njit(**_JIT)
def rod_rows(X, V, a, b, length, ks, kd, off, idx, J, C, rhs):
    """Rows ``off .. off + M`` for rods ``|x_a - x_b| = L``: C = |d| - L, J_a = u = d/|d|, J_b = -u,
    Jdot qdot = (|dv|^2 - (u . dv)^2) / |d| (d = x_a - x_b, dv = v_a - v_b). Lengths in metres."""
    dim = X.shape[0]
    for r in range(a.shape[0]):
        i, j = a[r], b[r]
        row = off + r
        ln = _distance(X, i, j)
        inv = 1.0 / ln
        cd = 0.0
        vv = 0.0
        for k in range(dim):
            u = (X[k, i] - X[k, j]) * inv
            dv = V[k, i] - V[k, j]
            cd += u * dv
            vv += dv * dv
            J[row, 0, k] = u
            J[row, 1, k] = -u
        idx[row, 0] = i
        idx[row, 1] = j
        c = ln - length[r]
        C[row] = c
        rhs[row] = -(vv - cd * cd) * inv - ks * c - kd * cd


@njit(**_JIT)
def rod_values(X, a, b, length, off, C):
    """``C[off + r] = |x_a - x_b| - L`` for rods ``r`` alone (the bits :func:`rod_rows` writes), metres."""
    for r in range(a.shape[0]):
        C[off + r] = _distance(X, a[r], b[r]) - length[r]


@njit(**_JIT)
def projection_worst(C, movable, inv_scale, live, m):
    """``live = C`` on the rows the projection can move (``movable``), 0 elsewhere; returns the largest
    ``|live| * inv_scale`` (NaN when any is): the projection has converged at <= 1."""
    worst = 0.0
    bad = False
    for r in range(m):
        c = C[r] if movable[r] else 0.0
        live[r] = c
        v = abs(c) * inv_scale[r]
        if v > worst:
            worst = v
        elif v != v:
            bad = True
    return np.nan if bad else worst


@njit(**_JIT)
def circle_rows(X, V, p, center, normal, radius, ks, kd, off, idx, J, C, rhs):
    """Rows for particles ``p`` on the circle of ``radius`` about ``center`` (in 3-D in the plane through
    it with unit ``normal``): a sphere row C = |r| - R (r = x - c, J = r/|r|, Jdot qdot = (|v|^2 -
    (r^ . v)^2)/|r|) per particle, and in 3-D a plane row C = n . r (J = n, Jdot qdot = 0) after it."""
    dim = X.shape[0]
    per = 2 if dim == 3 else 1
    for q in range(p.shape[0]):
        i = p[q]
        row = off + per * q
        rr = 0.0
        for k in range(dim):
            rk = X[k, i] - center[k]
            rr += rk * rk
        ln = math.sqrt(rr)
        inv = 1.0 / ln
        cd = 0.0
        vv = 0.0
        for k in range(dim):
            u = (X[k, i] - center[k]) * inv
            v = V[k, i]
            cd += u * v
            vv += v * v
            J[row, 0, k] = u
            J[row, 1, k] = 0.0
        idx[row, 0] = i
        idx[row, 1] = -1
        c = ln - radius
        C[row] = c
        rhs[row] = -(vv - cd * cd) * inv - ks * c - kd * cd
        if dim == 3:
            row += 1
            c = 0.0
            cd = 0.0
            for k in range(3):
                c += normal[k] * (X[k, i] - center[k])
                cd += normal[k] * V[k, i]
                J[row, 0, k] = normal[k]
                J[row, 1, k] = 0.0
            idx[row, 0] = i
            idx[row, 1] = -1
            C[row] = c
            rhs[row] = -ks * c - kd * cd


@njit(**_JIT)
def pin_rows(X, V, p, points, ks, kd, off, idx, J, C, rhs):
    """``dim`` rows per pinned particle ``p[q]``: C = x_k - point_k, J = e_k, Jdot qdot = 0.
    ``points`` is ``(dim, K)``, metres."""
    dim = X.shape[0]
    for q in range(p.shape[0]):
        i = p[q]
        for k in range(dim):
            row = off + dim * q + k
            for m in range(dim):
                J[row, 0, m] = 0.0
                J[row, 1, m] = 0.0
            J[row, 0, k] = 1.0
            idx[row, 0] = i
            idx[row, 1] = -1
            c = X[k, i] - points[k, q]
            C[row] = c
            rhs[row] = -ks * c - kd * V[k, i]


@njit(**_JIT)
def _matvec(J, idx, w, x, U, out, m, dim):
    """out = J W J^T x (U: (dim, cap) scratch, zeroed here only where rows touch it)."""
    for r in range(m):
        for s in range(2):
            i = idx[r, s]
            if i >= 0:
                for k in range(dim):
                    U[k, i] = 0.0
    for r in range(m):
        xr = x[r]
        for s in range(2):
            i = idx[r, s]
            if i >= 0:
                for k in range(dim):
                    U[k, i] += J[r, s, k] * xr
    for r in range(m):
        acc = 0.0
        for s in range(2):
            i = idx[r, s]
            if i >= 0:
                wi = w[i]
                for k in range(dim):
                    acc += J[r, s, k] * wi * U[k, i]
        out[r] = acc


@njit(**_JIT)
def reduced_rhs(J, idx, rhs, Y, F, inv_mass, free, g, drag_k, m, b, inv_diag):
    """b = rhs - J W Q (``W Q``: each free particle's applied acceleration ``g + (F - drag_k v) / m``) and
    the Jacobi diagonal ``inv_diag = 1 / (J W J^T)_rr`` (0, and b = 0, for a row on fixed particles only);
    returns |b| (2-norm)."""
    dim = J.shape[2]
    nb = 0.0
    for r in range(m):
        acc = rhs[r]
        dg = 0.0
        for s in range(2):
            i = idx[r, s]
            if i >= 0 and free[i] > 0.0:
                wi = inv_mass[i]
                for k in range(dim):
                    jk = J[r, s, k]
                    acc -= jk * (g[k] + (F[k, i] - drag_k * Y[1, k, i]) * wi)
                    dg += jk * jk * wi
        if dg > 0.0:
            b[r] = acc
            inv_diag[r] = 1.0 / dg
        else:
            b[r] = 0.0
            inv_diag[r] = 0.0
        nb += b[r] * b[r]
    return math.sqrt(nb)


@njit(**_JIT)
def constraint_pcg(J, idx, rhs, Y, F, inv_mass, free, g, drag_k, lam, tol, max_iter, m, U, work):
    """Solve ``J W J^T lam = rhs - J W Q`` in place (``lam`` holds the initial guess) and return
    ``(iterations, |residual|, |b|)``.

    ``W Q`` is each free particle's applied acceleration ``g + (F - drag_k v) / m`` (folded gravity and
    drag included), 0 for a fixed one, whose inverse mass in ``W`` is 0 too. Rows that touch only fixed
    particles (zero diagonal) are dropped (lam = 0). Stops when ``|r| <= tol |b|`` (2-norms) or after
    ``max_iter`` iterations. ``work`` is ``(5, m)`` scratch: b, r, z, p, Ap.
    """
    dim = J.shape[2]
    b, res, z, p, ap = work[0], work[1], work[2], work[3], work[4]
    # rhs - J W Q and the Jacobi diagonal (kept in z until the loop)
    nb = reduced_rhs(J, idx, rhs, Y, F, inv_mass, free, g, drag_k, m, b, z)
    for r in range(m):
        if z[r] == 0.0:
            lam[r] = 0.0
    if nb == 0.0:
        for r in range(m):
            lam[r] = 0.0
        return 0, 0.0, 0.0
    w = np.empty(inv_mass.shape[0])  # W's diagonal per particle: 1/m, 0 for a fixed particle
    for r in range(m):
        for s in range(2):
            i = idx[r, s]
            if i >= 0:
                w[i] = inv_mass[i] if free[i] > 0.0 else 0.0
    inv_diag = z.copy()
    _matvec(J, idx, w, lam, U, ap, m, dim)
    rr = 0.0
    for r in range(m):
        res[r] = b[r] - ap[r]
        rr += res[r] * res[r]
    target = tol * nb
    it = 0
    if math.sqrt(rr) <= target:
        return 0, math.sqrt(rr), nb
    rz = 0.0
    for r in range(m):
        z[r] = inv_diag[r] * res[r]
        p[r] = z[r]
        rz += res[r] * z[r]
    while it < max_iter:
        it += 1
        _matvec(J, idx, w, p, U, ap, m, dim)
        pap = 0.0
        for r in range(m):
            pap += p[r] * ap[r]
        if not pap > 0.0:
            break
        alpha = rz / pap
        rr = 0.0
        for r in range(m):
            lam[r] += alpha * p[r]
            res[r] -= alpha * ap[r]
            rr += res[r] * res[r]
        if math.sqrt(rr) <= target:
            break
        rz_new = 0.0
        for r in range(m):
            z[r] = inv_diag[r] * res[r]
            rz_new += res[r] * z[r]
        beta = rz_new / rz
        rz = rz_new
        for r in range(m):
            p[r] = z[r] + beta * p[r]
    return it, math.sqrt(rr), nb


@njit(**_JIT)
def apply_constraint_forces(J, idx, lam, F, m):
    """F += J^T lam (newtons), row by row in order."""
    dim = J.shape[2]
    for r in range(m):
        lr = lam[r]
        for s in range(2):
            i = idx[r, s]
            if i >= 0:
                for k in range(dim):
                    F[k, i] += J[r, s, k] * lr


@njit(**_JIT)
def constraint_health(J, idx, lam, C, rhs, limit, Y, F, inv_mass, free, g, drag_k, m):
    """What :class:`~particleviz.constraints.ConstraintSolver` checks after a solve (before ``J^T lam`` is
    added: ``F`` holds the applied forces): returns ``(bad, fmax, fmax_row, load, over_row)``.

    - ``bad``: the first row whose multiplier or value is not finite (-1: none);
    - ``fmax``: the largest row force ``|lam_r| max_k |J_r,k|`` (newtons for unit Jacobian blocks) and its
      row ``fmax_row`` (rows on fixed particles only are skipped);
    - ``load``: the applied load on the constrained particles, ``sum_i m_i |a_i|`` over the free particles
      the rows touch (``a_i = g + (F_i - drag_k v_i) / m_i``), plus ``sum_r |b_r| / (J W J^T)_rr`` of the
      right-hand side (the velocity and feedback terms: what each row alone would have to carry);
    - ``over_row``: the first row with ``|C_r| > limit[r]`` (-1: none).
    """
    dim = J.shape[2]
    bad = -1
    over = -1
    fmax = 0.0
    frow = -1
    load = 0.0
    seen = np.zeros(inv_mass.shape[0], np.uint8)
    for r in range(m):
        if bad < 0 and not (math.isfinite(lam[r]) and math.isfinite(C[r])):
            bad = r
        if over < 0 and abs(C[r]) > limit[r]:
            over = r
        dg = 0.0
        acc = 0.0
        jmax = 0.0
        for s in range(2):
            i = idx[r, s]
            if i >= 0 and free[i] > 0.0:
                wi = inv_mass[i]
                jj = 0.0
                for k in range(dim):
                    jk = J[r, s, k]
                    jj += jk * jk
                    acc += jk * (g[k] + (F[k, i] - drag_k * Y[1, k, i]) * wi)
                dg += jj * wi
                jmax = max(jmax, math.sqrt(jj))
                if seen[i] == 0:
                    seen[i] = 1
                    aa = 0.0
                    for k in range(dim):
                        ak = g[k] + (F[k, i] - drag_k * Y[1, k, i]) * wi
                        aa += ak * ak
                    load += math.sqrt(aa) / wi
        if dg > 0.0:
            load += abs(rhs[r] - acc) / dg
            f = abs(lam[r]) * jmax
            if not f <= fmax:
                fmax = f
                frow = r
    return bad, fmax, frow, load, over


@njit(**_JIT)
def row_velocities(J, idx, V, m, out):
    """out[r] = J_r v (m/s for unit Jacobian blocks): each row's constraint velocity C-dot."""
    dim = J.shape[2]
    for r in range(m):
        acc = 0.0
        for s in range(2):
            i = idx[r, s]
            if i >= 0:
                for k in range(dim):
                    acc += J[r, s, k] * V[k, i]
        out[r] = acc


@njit(**_JIT)
def anderson_step(f, work, count, m, step):
    """Anderson acceleration of depth two (Walker and Ni, 2011) for the SHAKE projection's fixed-point
    iteration ``mu += f``, ``f = (J0 W J0^T)^-1 C(x(mu))``: ``step`` = the step to take from the newest
    correction ``f`` and the last two steps and changes of ``f``, kept in ``work`` ``(5, m)`` (rows: the
    last ``f``, the last step, the change of ``f`` before it, the step before that, scratch); ``count``:
    how many corrections came before ``f`` in this projection (0: ``step = f``). Returns the count for
    the next call. The coefficients are the least-squares fit of ``f`` by the changes of ``f`` (normal
    equations, one column when the two are nearly parallel), summed in row order: the same bits for any
    thread count. A slow mode that plain iteration leaves at 1/4 a step (a moving cloth late in its
    fall) is removed in one or two."""
    if count == 0:
        for i in range(m):
            step[i] = f[i]
            work[0, i] = f[i]
            work[1, i] = f[i]
        return 1
    a11 = a12 = a22 = r1 = r2 = 0.0
    for i in range(m):
        d1 = f[i] - work[0, i]
        work[4, i] = d1
        a11 += d1 * d1
        r1 += d1 * f[i]
        d2 = work[2, i]
        a12 += d1 * d2
        a22 += d2 * d2
        r2 += d2 * f[i]
    g1 = 0.0
    g2 = 0.0
    det = a11 * a22 - a12 * a12
    if count >= 2 and det > 1e-8 * a11 * a22:
        g1 = (r1 * a22 - r2 * a12) / det
        g2 = (r2 * a11 - r1 * a12) / det
    elif a11 > 0.0:
        g1 = r1 / a11
    for i in range(m):
        st = f[i] - g1 * (work[1, i] + work[4, i]) - g2 * (work[3, i] + work[2, i])
        work[2, i] = work[4, i]
        work[3, i] = work[1, i]
        work[0, i] = f[i]
        work[1, i] = st
        step[i] = st
    return count + 1


@njit(**_JIT)
def apply_correction(J, idx, mu, inv_mass, free, X, scale, V, v_scale, m):
    """X -= scale W J^T mu and, unless ``v_scale`` is 0, V -= v_scale W J^T mu (one pass), row by row in
    order (W = 1/m, 0 for a fixed particle): the mass-weighted step of a projection onto the constraints
    (positions, with the velocities' matching ``v_scale`` 1 / h; or velocities alone, ``X`` = V)."""
    three = J.shape[2] == 3  # (2-D or 3-D: the components spelled out, 90 -> 72 us a call on 9,940 rods)
    X0, X1, X2, V0, V1, V2 = X[0], X[1], X[-1], V[0], V[1], V[-1]
    for r in range(m):
        mr = mu[r] * scale
        mv = mu[r] * v_scale
        if mr != 0.0 or mv != 0.0:
            for s in range(2):
                i = idx[r, s]
                if i >= 0 and free[i] > 0.0:
                    wi = inv_mass[i] * mr
                    X0[i] -= J[r, s, 0] * wi
                    X1[i] -= J[r, s, 1] * wi
                    if three:
                        X2[i] -= J[r, s, 2] * wi
                    if v_scale != 0.0:
                        wv = inv_mass[i] * mv
                        V0[i] -= J[r, s, 0] * wv
                        V1[i] -= J[r, s, 1] * wv
                        if three:
                            V2[i] -= J[r, s, 2] * wv
