"""Kernels over the whole state: derivative gather, Runge–Kutta stages, Verlet kicks, watchdog, energies
and the frame pass. Called by the system, the integrators and the simulation."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ._compile import _JIT, dual


@dual(size="n")
def count_nonfinite(Y, n):
    """Number of (particle, component) entries of the live state that are not finite (vectorises)."""
    dim = Y.shape[1]
    bad = 0
    for s in range(2):
        for d in range(dim):
            for i in prange(n):
                y = Y[s, d, i]
                bad += 0 if y - y == 0.0 else 1
    return bad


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


@dual(size="n")
def gather_derivative(Y, F, inv_mass, free, g, drag_k, DY, n, use_f):
    """DY = [free * v, free * (g + (F - drag_k v) / m)] for the first n particles.

    ``g`` (dim,) is the folded uniform gravity, ``drag_k`` the folded viscous drag coefficient (kg/s);
    ``use_f`` False skips reading F (no accumulating forces in the scene).
    """
    dim = Y.shape[1]
    for d in range(dim):
        gd = g[d]
        for i in prange(n):
            v = Y[1, d, i]
            w = free[i]
            f = -drag_k * v
            if use_f:
                f += F[d, i]
            # select, not multiply: a fixed particle's derivative is 0 even if its force is inf/nan
            DY[0, d, i] = v if w > 0.0 else 0.0
            DY[1, d, i] = (gd + f * inv_mass[i]) if w > 0.0 else 0.0


@dual(size="n")
def axpy_state(Y0, DY, h, OUT, n):
    """OUT = Y0 + h DY over the live part of (2, dim, cap) buffers."""
    dim = Y0.shape[1]
    for s in range(2):
        for d in range(dim):
            for i in prange(n):
                OUT[s, d, i] = Y0[s, d, i] + h * DY[s, d, i]


@dual(size="n")
def rk4_combine(Y, K1, K2, K3, K4, h, n):
    """Y += h/6 (K1 + 2 K2 + 2 K3 + K4) in place."""
    dim = Y.shape[1]
    c = h / 6.0
    for s in range(2):
        for d in range(dim):
            for i in prange(n):
                Y[s, d, i] += c * (K1[s, d, i] + 2.0 * K2[s, d, i] + 2.0 * K3[s, d, i] + K4[s, d, i])


@dual(size="n")
def rk_stage(Y0, K, coeffs, h, OUT, n):
    """OUT = Y0 + h sum_j coeffs[j] K[j] over the live part; K: (stages, 2, dim, cap).

    Stage-outer loop order: one contiguous (SIMD) axpy pass per nonzero coefficient, measured ~8x faster
    than a per-element reduction over the stages at a few hundred particles.
    """
    dim = Y0.shape[1]
    for s in range(2):
        for d in range(dim):
            for i in prange(n):
                OUT[s, d, i] = Y0[s, d, i]
    for j in range(coeffs.shape[0]):
        c = coeffs[j] * h
        if c != 0.0:
            for s in range(2):
                for d in range(dim):
                    for i in prange(n):
                        OUT[s, d, i] += c * K[j, s, d, i]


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
def dual_error_norm(Y0, Y1, K, e5, e3, h, atol, rtol, E5, E3, n):
    """(RMS of the e5 estimate, RMS of the e3 estimate), each scaled by atol + rtol max(|y0|, |y1|).

    ``E5``, ``E3`` are (2, dim, cap) scratch buffers for the two error vectors (K: (stages, 2, dim, cap)).
    """
    dim = Y0.shape[1]
    for s in range(2):
        for d in range(dim):
            for i in range(n):
                E5[s, d, i] = 0.0
                E3[s, d, i] = 0.0
    for j in range(e5.shape[0]):
        c5 = e5[j]
        c3 = e3[j]
        for s in range(2):
            for d in range(dim):
                for i in range(n):
                    k = K[j, s, d, i]
                    E5[s, d, i] += c5 * k
                    E3[s, d, i] += c3 * k
    s5 = 0.0
    s3 = 0.0
    for s in range(2):
        for d in range(dim):
            for i in range(n):
                sc = atol + rtol * max(abs(Y0[s, d, i]), abs(Y1[s, d, i]))
                s5 += (E5[s, d, i] / sc) ** 2
                s3 += (E3[s, d, i] / sc) ** 2
    m = 2 * dim * n
    if m == 0:
        return 0.0, 0.0
    return h * np.sqrt(s5 / m), h * np.sqrt(s3 / m)


@njit(**_JIT)
def velocity_verlet_kick_drift(Y, A, free, h, n):
    """v += h/2 a; x += h v (free particles only; a is already zero for fixed ones)."""
    dim = Y.shape[1]
    for d in range(dim):
        for i in range(n):
            v = Y[1, d, i] + 0.5 * h * A[d, i]
            Y[1, d, i] = v
            if free[i] > 0.0:
                Y[0, d, i] += h * v


@njit(**_JIT)
def velocity_verlet_kick(Y, A, h, n):
    """v += h/2 a."""
    dim = Y.shape[1]
    for d in range(dim):
        for i in range(n):
            Y[1, d, i] += 0.5 * h * A[d, i]


@dual(size="n")
def accelerations(Y, F, inv_mass, free, g, drag_k, A, n, use_f):
    """A = free * (g + (F - drag_k v) / m)."""
    dim = Y.shape[1]
    for d in range(dim):
        gd = g[d]
        for i in prange(n):
            f = -drag_k * Y[1, d, i]
            if use_f:
                f += F[d, i]
            A[d, i] = (gd + f * inv_mass[i]) if free[i] > 0.0 else 0.0


@njit(**_JIT)
def kinetic_energy(Y, mass, n):
    """sum 1/2 m |v|^2 over the first n particles, joules (serial: a fixed summation order)."""
    three = Y.shape[1] == 3
    e = 0.0
    for i in range(n):
        v2 = Y[1, 0, i] * Y[1, 0, i] + Y[1, 1, i] * Y[1, 1, i]
        if three:
            v2 += Y[1, 2, i] * Y[1, 2, i]
        e += mass[i] * v2
    return 0.5 * e


@njit(**_JIT)
def gravity_energy(X, mass, g, n):
    """-sum m g . x over the first n particles, joules (zero at the origin)."""
    three = X.shape[0] == 3
    g0 = g[0]
    g1 = g[1]
    g2 = g[2] if three else 0.0
    e = 0.0
    for i in range(n):
        gx = g0 * X[0, i] + g1 * X[1, i]
        if three:
            gx += g2 * X[2, i]
        e -= mass[i] * gx
    return e


@njit(**_JIT, fastmath={"reassoc"})
def frame_pass(Y, mass, n, out):
    """Everything a recorded frame needs from the state, in one pass over it.

    Packs the positions of the first ``n`` particles into ``out`` ((>= n, 3) float32 C-contiguous, z = 0
    in 2-D; out-of-range and non-finite values become +-inf / nan as a float32 cast does) and returns
    ``(kinetic, mx, my, mz)``: the kinetic energy sum 1/2 m |v|^2 in joules and the mass moment
    sum m x in kg m (uniform gravity's potential energy is -g . sum m x).

    The sums may be reassociated (``fastmath={"reassoc"}``, nothing else: nan and inf propagate), so
    the compiler splits them into vector-wide partial sums: a fixed order for the compiled code,
    independent of the call, and 3x faster than explicit lanes (0.21 against 0.66 ms at 10^5 particles
    here), which do not vectorise.
    """
    three = Y.shape[1] == 3
    f = out.reshape(-1)
    ke = 0.0
    mx = 0.0
    my = 0.0
    mz = 0.0
    for i in range(n):
        x0 = Y[0, 0, i]
        x1 = Y[0, 1, i]
        x2 = Y[0, 2, i] if three else 0.0
        v0 = Y[1, 0, i]
        v1 = Y[1, 1, i]
        v2 = Y[1, 2, i] if three else 0.0
        f[3 * i] = np.float32(x0)
        f[3 * i + 1] = np.float32(x1)
        f[3 * i + 2] = np.float32(x2)
        m = mass[i]
        ke += m * (v0 * v0 + v1 * v1 + v2 * v2)
        mx += m * x0
        my += m * x1
        mz += m * x2
    return 0.5 * ke, mx, my, mz


@njit(**_JIT)
def pack_points_f32(P, out):
    """Positions ``P`` (N, dim) float64, any strides, into ``out`` (N, 3) float32 C-contiguous (z = 0 in
    2-D), for frames that did not come from :func:`frame_pass`. Casts as :func:`frame_pass` does.
    """
    n = P.shape[0]
    three = P.shape[1] == 3
    for i in range(n):
        out[i, 0] = np.float32(P[i, 0])
        out[i, 1] = np.float32(P[i, 1])
        out[i, 2] = np.float32(P[i, 2]) if three else np.float32(0.0)
