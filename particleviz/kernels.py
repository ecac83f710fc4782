"""Compiled array kernels (numba) for the force pass, fused integrator updates and colliders.

Pure functions over arrays: no particleviz imports, so the layers above stay readable.

Conventions (all float64):
- ``Y`` is a phase-space buffer of shape ``(2, dim, cap)``: ``Y[0]`` positions, ``Y[1]`` velocities, each
  coordinate a contiguous run (structure of arrays). Only the first ``n`` columns are live.
- ``F`` / ``A`` are ``(dim, cap)`` force / acceleration buffers.
- ``free`` is ``(cap,)``: 1.0 for a moving particle, 0.0 for a fixed (pinned) one.
- Springs are index arrays ``si, sj`` (int64, ``(M,)``) with per-spring ``ks, kd, rest`` (``(M,)``).

Spring forces are gathered per particle through a CSR adjacency (``csr_ptr``, ``csr_spring``,
``csr_sign``) so every particle's force is a sum in a fixed order: results are bit-identical whatever the
thread count. Loops marked ``prange`` run in parallel when numba's thread count is > 1.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

_JIT = dict(cache=True, nogil=True)


@njit(**_JIT)
def first_nonfinite(Y, n):
    """Index of the first particle whose position or velocity is not finite, or -1."""
    dim = Y.shape[1]
    for i in range(n):
        for s in range(2):
            for d in range(dim):
                if not np.isfinite(Y[s, d, i]):
                    return i
    return -1


@njit(**_JIT)
def accumulate_gravity(F, mass, g, n):
    """F += m g for the first n particles. g: (dim,) m/s^2."""
    for d in range(F.shape[0]):
        gd = g[d]
        for i in range(n):
            F[d, i] += mass[i] * gd


@njit(**_JIT)
def accumulate_drag(F, V, k, n):
    """F += -k v (viscous drag, k in kg/s)."""
    for d in range(F.shape[0]):
        for i in range(n):
            F[d, i] -= k * V[d, i]


@njit(**_JIT)
def spring_forces_per_spring(X, V, si, sj, ks, kd, rest, FS, damped):
    """Pass 1: FS[:, s] = Witkin's damped spring force on particle si[s] (the force on sj[s] is -FS).

    f_a = -[ks (|dx| - r) + kd (dv . dx) / |dx|] dx / |dx|, with dx = x_a - x_b, dv = v_a - v_b.
    A zero-length spring exerts no force (its direction is undefined). ``damped`` False skips the
    velocity reads (every kd is 0).
    """
    dim = X.shape[0]
    for s in prange(si.shape[0]):
        a = si[s]
        b = sj[s]
        l2 = 0.0
        dvdx = 0.0
        for d in range(dim):
            dx = X[d, a] - X[d, b]
            l2 += dx * dx
            if damped:
                dvdx += (V[d, a] - V[d, b]) * dx
        l = np.sqrt(l2)
        c = -(ks[s] * (l - rest[s]) + kd[s] * dvdx / l) / l if l > 0.0 else 0.0
        for d in range(dim):
            FS[d, s] = c * (X[d, a] - X[d, b])


@njit(**_JIT)
def gather_spring_forces(FS, F, csr_ptr, csr_spring, csr_sign, n):
    """Pass 2: F[:, i] += sum of signed per-spring forces of the springs at i, in a fixed order."""
    dim = F.shape[0]
    for i in prange(n):
        for d in range(dim):
            acc = 0.0
            for p in range(csr_ptr[i], csr_ptr[i + 1]):
                acc += csr_sign[p] * FS[d, csr_spring[p]]
            F[d, i] += acc


@njit(**_JIT)
def spring_energy(X, si, sj, ks, rest):
    """Potential energy sum 1/2 ks (|x_a - x_b| - r)^2 in joules."""
    dim = X.shape[0]
    e = 0.0
    for s in range(si.shape[0]):
        l2 = 0.0
        for d in range(dim):
            dx = X[d, si[s]] - X[d, sj[s]]
            l2 += dx * dx
        e += 0.5 * ks[s] * (np.sqrt(l2) - rest[s]) ** 2
    return e


@njit(**_JIT)
def spring_jacobian_cache(X, si, sj, rest, U, C):
    """Per-spring unit direction U (dim, M) and geometric factor C = max(0, 1 - r/l) (M,).

    The position Jacobian of spring (a, b) on a is  -ks [u u^T + (1 - r/l)(I - u u^T)]; the factor is
    clamped at 0 for compressed springs so the implicit system stays symmetric positive definite
    (Baraff & Witkin's usual definiteness fix). The damping term's position derivative is dropped.
    """
    dim = X.shape[0]
    for s in range(si.shape[0]):
        l2 = 0.0
        for d in range(dim):
            dx = X[d, si[s]] - X[d, sj[s]]
            U[d, s] = dx
            l2 += dx * dx
        l = np.sqrt(l2)
        if l > 0.0:
            for d in range(dim):
                U[d, s] /= l
            C[s] = max(0.0, 1.0 - rest[s] / l)
        else:
            for d in range(dim):
                U[d, s] = 0.0
            C[s] = 0.0


@njit(**_JIT)
def spring_jacobian_matvec(W, OUT, csr_ptr, csr_spring, csr_sign, si, sj, U, C, alpha, beta, n):
    """OUT[:, i] += sum over springs of (alpha K_x + beta K_v) (w_a - w_b) with the sign for i.

    With K_x = ks [u u^T + c (I - u u^T)] and K_v = kd u u^T (the negated Jacobians, both PSD),
    ``alpha = h^2, beta = h`` gives the spring part of (M - h df/dv - h^2 df/dx) w. ``ks`` and ``kd`` are
    folded in by the caller through ``alpha`` / ``beta`` arrays of shape (M,).
    """
    dim = W.shape[0]
    for i in prange(n):
        acc = np.zeros(dim)
        for p in range(csr_ptr[i], csr_ptr[i + 1]):
            s = csr_spring[p]
            a = si[s]
            b = sj[s]
            udw = 0.0
            for d in range(dim):
                udw += U[d, s] * (W[d, a] - W[d, b])
            ka = alpha[s]
            kb = beta[s]
            c = C[s]
            sign = csr_sign[p]
            for d in range(dim):
                dw = W[d, a] - W[d, b]
                along = udw * U[d, s]
                acc[d] += sign * ((ka + kb) * along + ka * c * (dw - along))
        for d in range(dim):
            OUT[d, i] += acc[d]


@njit(**_JIT)
def gather_derivative(Y, F, inv_mass, free, g, drag_k, DY, n, use_f):
    """DY = [free * v, free * (g + (F - drag_k v) / m)] for the first n particles.

    ``g`` (dim,) is the folded uniform gravity, ``drag_k`` the folded viscous drag coefficient (kg/s);
    ``use_f`` False skips reading F (no accumulating forces in the scene).
    """
    dim = Y.shape[1]
    for d in range(dim):
        gd = g[d]
        for i in range(n):
            v = Y[1, d, i]
            w = free[i]
            f = -drag_k * v
            if use_f:
                f += F[d, i]
            DY[0, d, i] = w * v
            DY[1, d, i] = w * (gd + f * inv_mass[i])


@njit(**_JIT)
def axpy_state(Y0, DY, h, OUT, n):
    """OUT = Y0 + h DY over the live part of (2, dim, cap) buffers."""
    dim = Y0.shape[1]
    for s in range(2):
        for d in range(dim):
            for i in range(n):
                OUT[s, d, i] = Y0[s, d, i] + h * DY[s, d, i]


@njit(**_JIT)
def rk4_combine(Y, K1, K2, K3, K4, h, n):
    """Y += h/6 (K1 + 2 K2 + 2 K3 + K4) in place."""
    dim = Y.shape[1]
    c = h / 6.0
    for s in range(2):
        for d in range(dim):
            for i in range(n):
                Y[s, d, i] += c * (K1[s, d, i] + 2.0 * K2[s, d, i] + 2.0 * K3[s, d, i] + K4[s, d, i])


@njit(**_JIT)
def symplectic_euler_fused(Y, F, inv_mass, free, g, drag_k, h, n, use_f, uniform, inv_m0,
                           plane_p, plane_n, plane_kr, plane_mu, rest_speed):
    """One fused symplectic-Euler step with folded gravity/drag and point-plane collisions.

    v += h (g + (F - k v)/m);  x += h v;  then for each plane (point P, unit normal N): if (x-P).N < 0
    put x back on the plane and, if moving into it (v.N < 0), respond v' = v_T - k_r v_N with friction
    reducing |v_T| by mu |dv_N| (never reversing it); an inward normal speed below ``rest_speed`` is
    zeroed instead of bounced (resting contact). Branch-free selects in the inner loop. ``uniform`` True
    means every particle is free with inverse mass ``inv_m0`` (no per-particle array reads).
    """
    dim = Y.shape[1]
    n_planes = plane_p.shape[0]
    for i in prange(n):
        if uniform:
            w = 1.0
            im = inv_m0
        else:
            w = free[i]
            im = inv_mass[i]
        x = np.empty(3)
        v = np.empty(3)
        for d in range(dim):
            vd = Y[1, d, i]
            f = -drag_k * vd
            if use_f:
                f += F[d, i]
            vd = vd + w * h * (g[d] + f * im)
            v[d] = vd
            x[d] = Y[0, d, i] + w * h * vd
        for p in range(n_planes):
            dist = 0.0
            vn = 0.0
            for d in range(dim):
                dist += (x[d] - plane_p[p, d]) * plane_n[p, d]
                vn += v[d] * plane_n[p, d]
            hit = dist < 0.0
            pen = min(dist, 0.0)
            into = hit and vn < 0.0
            bounce = -plane_kr[p] * vn if -vn > rest_speed else 0.0
            new_vn = bounce if into else vn
            dvn = new_vn - vn
            vt2 = 0.0
            for d in range(dim):
                t = v[d] - vn * plane_n[p, d]
                vt2 += t * t
            vt = np.sqrt(vt2)
            scale = max(0.0, 1.0 - plane_mu[p] * dvn / vt) if vt > 0.0 else 1.0
            scale = scale if into else 1.0
            for d in range(dim):
                x[d] -= pen * plane_n[p, d]
                t = v[d] - vn * plane_n[p, d]
                v[d] = t * scale + new_vn * plane_n[p, d]
        for d in range(dim):
            Y[0, d, i] = x[d]
            Y[1, d, i] = v[d]


@njit(**_JIT)
def nbody_gravity(X, mass, G, eps2, F, n):
    """F[:, i] += sum_j G m_i m_j (x_j - x_i) / (|x_j - x_i|^2 + eps^2)^(3/2) (Plummer softening).

    Direct O(N^2) sum, gathered per particle in a fixed order (deterministic).
    """
    dim = X.shape[0]
    for i in prange(n):
        acc = np.zeros(dim)
        for j in range(n):
            if j == i:
                continue
            r2 = eps2
            for d in range(dim):
                r2 += (X[d, j] - X[d, i]) ** 2
            w = mass[j] / (r2 * np.sqrt(r2))
            for d in range(dim):
                acc[d] += w * (X[d, j] - X[d, i])
        for d in range(dim):
            F[d, i] += G * mass[i] * acc[d]


@njit(**_JIT)
def nbody_energy(X, mass, G, eps2, n):
    """Softened gravitational potential energy -sum_{i<j} G m_i m_j / sqrt(r^2 + eps^2), joules."""
    dim = X.shape[0]
    e = 0.0
    for i in range(n):
        for j in range(i + 1, n):
            r2 = eps2
            for d in range(dim):
                r2 += (X[d, j] - X[d, i]) ** 2
            e -= G * mass[i] * mass[j] / np.sqrt(r2)
    return e


@njit(**_JIT)
def build_cell_list(X, n, cell, table_size):
    """Spatial hash of particles into cells of edge ``cell``: returns (start, order, keys).

    ``order`` lists particle indices sorted by hash bucket; bucket b holds order[start[b]:start[b+1]].
    ``keys`` (dim, n) are the integer cell coordinates.
    """
    dim = X.shape[0]
    keys = np.empty((dim, n), dtype=np.int64)
    bucket = np.empty(n, dtype=np.int64)
    count = np.zeros(table_size + 1, dtype=np.int64)
    for i in range(n):
        h = 0
        for d in range(dim):
            k = np.int64(np.floor(X[d, i] / cell))
            keys[d, i] = k
            h = h * 1000003 + k
        b = (h ^ (h >> 17)) & (table_size - 1)
        bucket[i] = b
        count[b + 1] += 1
    for b in range(table_size):
        count[b + 1] += count[b]
    start = count.copy()
    fill = count[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        b = bucket[i]
        order[fill[b]] = i
        fill[b] += 1
    return start, order, keys


@njit(**_JIT)
def soft_sphere_forces(X, V, start, order, keys, cell, table_size, stiffness, damping, diameter, F, n):
    """F += penalty contact forces between particles closer than ``diameter``; returns energy (J).

    f_i = sum_j [k (D - r) - c (dv . u)] u with u = (x_i - x_j)/r, only for r < D (local: a particle
    visits the 3^dim neighbouring cells of the spatial hash, each bucket once).
    """
    dim = X.shape[0]
    energy = 0.0
    nb = 3 ** dim
    for i in prange(n):
        acc = np.zeros(dim)
        seen = np.empty(nb, dtype=np.int64)
        nseen = 0
        e_i = 0.0
        for c in range(nb):
            h = 0
            rem = c
            for d in range(dim):
                off = rem % 3 - 1
                rem //= 3
                h = h * 1000003 + keys[d, i] + off
            b = (h ^ (h >> 17)) & (table_size - 1)
            dup = False
            for q in range(nseen):
                if seen[q] == b:
                    dup = True
            if dup:
                continue
            seen[nseen] = b
            nseen += 1
            for p in range(start[b], start[b + 1]):
                j = order[p]
                if j == i:
                    continue
                r2 = 0.0
                for d in range(dim):
                    r2 += (X[d, i] - X[d, j]) ** 2
                if r2 >= diameter * diameter or r2 == 0.0:
                    continue
                r = np.sqrt(r2)
                dvu = 0.0
                for d in range(dim):
                    dvu += (V[d, i] - V[d, j]) * (X[d, i] - X[d, j]) / r
                s = stiffness * (diameter - r) - damping * dvu
                for d in range(dim):
                    acc[d] += s * (X[d, i] - X[d, j]) / r
                e_i += 0.25 * stiffness * (diameter - r) ** 2
        for d in range(dim):
            F[d, i] += acc[d]
        energy += e_i
    return energy


@njit(**_JIT)
def rk_stage(Y0, K, coeffs, h, OUT, n):
    """OUT = Y0 + h sum_j coeffs[j] K[j] (only nonzero coefficients are read). K: (stages, 2, dim, cap)."""
    dim = Y0.shape[1]
    ns = coeffs.shape[0]
    for s in range(2):
        for d in range(dim):
            for i in range(n):
                acc = 0.0
                for j in range(ns):
                    c = coeffs[j]
                    if c != 0.0:
                        acc += c * K[j, s, d, i]
                OUT[s, d, i] = Y0[s, d, i] + h * acc


@njit(**_JIT)
def rk_error_norm(Y0, Y1, K, e, h, atol, rtol, n):
    """RMS over components of (h sum_j e_j K_j) / (atol + rtol max(|y0|, |y1|)) (Hairer's norm)."""
    dim = Y0.shape[1]
    ns = e.shape[0]
    total = 0.0
    for s in range(2):
        for d in range(dim):
            for i in range(n):
                err = 0.0
                for j in range(ns):
                    c = e[j]
                    if c != 0.0:
                        err += c * K[j, s, d, i]
                err *= h
                sc = atol + rtol * max(abs(Y0[s, d, i]), abs(Y1[s, d, i]))
                total += (err / sc) ** 2
    m = 2 * dim * n
    return np.sqrt(total / m) if m > 0 else 0.0


@njit(**_JIT)
def velocity_verlet_kick_drift(Y, A, free, h, n):
    """v += h/2 a; x += h v (free particles only; a is already zero for fixed ones)."""
    dim = Y.shape[1]
    for d in range(dim):
        for i in range(n):
            v = Y[1, d, i] + 0.5 * h * A[d, i]
            Y[1, d, i] = v
            Y[0, d, i] += h * free[i] * v


@njit(**_JIT)
def velocity_verlet_kick(Y, A, h, n):
    """v += h/2 a."""
    dim = Y.shape[1]
    for d in range(dim):
        for i in range(n):
            Y[1, d, i] += 0.5 * h * A[d, i]


@njit(**_JIT)
def accelerations(Y, F, inv_mass, free, g, drag_k, A, n, use_f):
    """A = free * (g + (F - drag_k v) / m)."""
    dim = Y.shape[1]
    for d in range(dim):
        gd = g[d]
        for i in range(n):
            f = -drag_k * Y[1, d, i]
            if use_f:
                f += F[d, i]
            A[d, i] = free[i] * (gd + f * inv_mass[i])
