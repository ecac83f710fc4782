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

import types

import numba
import numpy as np
from numba import njit, prange

# error_model="numpy": no ZeroDivisionError checks inside loops (they block vectorisation; measured 3.7x on
# the fused symplectic-Euler pass). Every division here is guarded or intended to give inf/nan.
_JIT = dict(cache=True, nogil=True, error_model="numpy")

#: particles (or springs) below which a kernel runs serially even when more threads are allowed: a
#: parallel launch costs ~15 us with two threads here, the cost of ~20k particle updates
PARALLEL_MIN = 20_000
_threads = [1]


def set_threads(count: int) -> None:
    """Threads the compiled kernels may use (1 = serial), at most ``NUMBA_NUM_THREADS`` (the cores numba
    found). Results do not depend on it."""
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)):
        raise TypeError(f"threads must be an integer, got {type(count).__name__} {count!r}")
    count = int(count)
    limit = int(numba.config.NUMBA_NUM_THREADS)
    if not 1 <= count <= limit:
        raise ValueError(f"threads must be 1..{limit} (the cores numba may use here), got {count}")
    numba.set_num_threads(count)
    _threads[0] = count


def get_threads() -> int:
    return _threads[0]


def _renamed(fn, suffix: str):
    """A copy of ``fn`` under another qualified name, so numba's on-disk cache keeps both variants."""
    g = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__ + suffix, fn.__defaults__, fn.__closure__)
    g.__qualname__ = fn.__qualname__ + suffix
    g.__doc__ = fn.__doc__
    return g


class _DualKernel:
    """A kernel compiled twice, serial and parallel; calls pick by the problem size and thread count."""

    def __init__(self, fn, size) -> None:
        self.py_func = fn
        self.serial = njit(**_JIT)(fn)
        self.parallel = njit(parallel=True, **_JIT)(_renamed(fn, "_parallel"))
        self._size = size
        self.__doc__ = fn.__doc__
        self.__name__ = fn.__name__

    def __call__(self, *args):
        if _threads[0] > 1 and self._size(args) >= PARALLEL_MIN:
            return self.parallel(*args)
        return self.serial(*args)


def dual(size):
    """Decorator: compile ``fn`` serial and parallel; ``size(args)`` is the loop length."""
    return lambda fn: _DualKernel(fn, size)


class _SpecialisedKernel:
    """A kernel whose boolean switches are compile-time constants (module-level names in its globals).

    ``kernel[flags](*args)`` runs the variant for ``flags`` (a tuple of bools in the order of ``names``),
    compiled on first use and cached on disk under its own name. Constant switches let LLVM drop the
    unused branches and vectorise the straight-line rest (measured 1.5-2x over runtime switches).
    """

    def __init__(self, fn, names: tuple[str, ...], size) -> None:
        self.py_func = fn
        self.names = names
        self._size = size
        self._variants: dict[tuple[bool, ...], _DualKernel] = {}
        self.__doc__ = fn.__doc__

    def __getitem__(self, flags: tuple[bool, ...]) -> _DualKernel:
        flags = tuple(bool(f) for f in flags)
        kernel = self._variants.get(flags)
        if kernel is None:
            consts = dict(zip(self.names, flags, strict=True))
            tag = "_" + "".join("1" if f else "0" for f in flags)
            g = dict(self.py_func.__globals__)
            g.update(consts)
            fn = types.FunctionType(self.py_func.__code__, g, self.py_func.__name__ + tag,
                                    self.py_func.__defaults__, self.py_func.__closure__)
            fn.__qualname__ = self.py_func.__qualname__ + tag
            kernel = self._variants[flags] = _DualKernel(fn, self._size)
        return kernel


def specialised(names: tuple[str, ...], size):
    """Decorator: compile-time boolean switches ``names`` (read as globals inside the kernel)."""
    return lambda fn: _SpecialisedKernel(fn, names, size)


# default values of the compile-time switches (only for reading the source; variants override them)
UNIFORM = USE_F = HAS_PLANE = DAMPED = UNIFORM_K = ASSIGN = True


@dual(size=lambda a: a[1])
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


@dual(size=lambda a: a[2].shape[0])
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


@dual(size=lambda a: a[5])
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


@dual(size=lambda a: a[11])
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


@dual(size=lambda a: a[7])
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


@dual(size=lambda a: a[4])
def axpy_state(Y0, DY, h, OUT, n):
    """OUT = Y0 + h DY over the live part of (2, dim, cap) buffers."""
    dim = Y0.shape[1]
    for s in range(2):
        for d in range(dim):
            for i in prange(n):
                OUT[s, d, i] = Y0[s, d, i] + h * DY[s, d, i]


@dual(size=lambda a: a[6])
def rk4_combine(Y, K1, K2, K3, K4, h, n):
    """Y += h/6 (K1 + 2 K2 + 2 K3 + K4) in place."""
    dim = Y.shape[1]
    c = h / 6.0
    for s in range(2):
        for d in range(dim):
            for i in prange(n):
                Y[s, d, i] += c * (K1[s, d, i] + 2.0 * K2[s, d, i] + 2.0 * K3[s, d, i] + K4[s, d, i])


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


@dual(size=lambda a: a[5] * 64)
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


@dual(size=lambda a: a[11] * 8)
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


@dual(size=lambda a: a[5])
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


@dual(size=lambda a: a[7])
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


@specialised(("UNIFORM", "USE_F", "HAS_PLANE"), size=lambda a: a[7])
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


@specialised(("DAMPED", "UNIFORM_K"), size=lambda a: a[2].shape[0])
def spring_scalars(X, V, si, sj, rest, ks, kd, ks0, kd0, S):
    """Pass 1, per spring: S[s] with f_a = S[s] (x_a - x_b) and f_b = S[s] (x_b - x_a).

    S = -[ks (L - r) L + kd (dv . dx)] / L^2 (Witkin's damped spring with one division), 0 for a
    zero-length spring. Each spring's square root and division are done once, not at both ends.
    Compile-time switches: DAMPED (read velocities), UNIFORM_K (scalars ``ks0``, ``kd0``).
    """
    for s in prange(si.shape[0]):
        a = si[s]
        b = sj[s]
        d0 = X[0, a] - X[0, b]
        d1 = X[1, a] - X[1, b]
        d2 = X[2, a] - X[2, b]
        l2 = d0 * d0 + d1 * d1 + d2 * d2
        length = np.sqrt(l2)
        c = (ks0 if UNIFORM_K else ks[s]) * (length - rest[s]) * length
        if DAMPED:
            dvdx = (V[0, a] - V[0, b]) * d0 + (V[1, a] - V[1, b]) * d1 + (V[2, a] - V[2, b]) * d2
            c += (kd0 if UNIFORM_K else kd[s]) * dvdx
        S[s] = -c / l2 if l2 > 0.0 else 0.0


@specialised(("ASSIGN",), size=lambda a: a[6])
def gather_spring_scalars(X, F, ptr, nbr, spr, S, n):
    """Pass 2, per particle: F[:, i] (+)= sum over its springs of S[s] (x_i - x_j), in CSR order.

    ``ptr`` (n+1,), ``nbr`` and ``spr`` (int32) list each particle's neighbour and spring. A fixed
    summation order per particle keeps results bit-identical whatever the thread count. Measured 1.24x the
    one-pass gather that evaluated every spring at both ends (107 vs 86 M springs/s, 256^2 cloth).
    ASSIGN writes F instead of adding (the accumulator then needs no clearing pass).
    """
    for i in prange(n):
        xi0 = X[0, i]
        xi1 = X[1, i]
        xi2 = X[2, i]
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for p in range(ptr[i], ptr[i + 1]):
            j = nbr[p]
            c = S[spr[p]]
            a0 += c * (xi0 - X[0, j])
            a1 += c * (xi1 - X[1, j])
            a2 += c * (xi2 - X[2, j])
        if ASSIGN:
            F[0, i] = a0
            F[1, i] = a1
            F[2, i] = a2
        else:
            F[0, i] += a0
            F[1, i] += a1
            F[2, i] += a2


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


#: partial sums per reduction in :func:`frame_pass`: independent lanes let the packing loop vectorise
#: in spite of the float sums (which would otherwise pin it to scalar order), in a fixed order
_LANES = 8


@njit(**_JIT)
def frame_pass(Y, mass, n, out):
    """Everything a recorded frame needs from the state, in one pass over it.

    Packs the positions of the first ``n`` particles into ``out`` ((>= n, 3) float32 C-contiguous, z = 0
    in 2-D; out-of-range and non-finite values become +-inf / nan as a float32 cast does) and returns
    ``(kinetic, mx, my, mz)``: the kinetic energy sum 1/2 m |v|^2 in joules and the mass moment
    sum m x in kg m (uniform gravity's potential energy is -g . sum m x). Summed in ``_LANES``
    interleaved partial sums, then the lanes in order: a fixed order, independent of the call.
    """
    three = Y.shape[1] == 3
    ke = np.zeros(_LANES)
    mx = np.zeros(_LANES)
    my = np.zeros(_LANES)
    mz = np.zeros(_LANES)
    blocks = n // _LANES
    for b in range(blocks + 1):
        top = _LANES if b < blocks else n - blocks * _LANES
        for k in range(top):
            i = b * _LANES + k
            x0 = Y[0, 0, i]
            x1 = Y[0, 1, i]
            x2 = Y[0, 2, i] if three else 0.0
            v0 = Y[1, 0, i]
            v1 = Y[1, 1, i]
            v2 = Y[1, 2, i] if three else 0.0
            out[i, 0] = np.float32(x0)
            out[i, 1] = np.float32(x1)
            out[i, 2] = np.float32(x2)
            m = mass[i]
            ke[k] += m * (v0 * v0 + v1 * v1 + v2 * v2)
            mx[k] += m * x0
            my[k] += m * x1
            mz[k] += m * x2
    e = 0.0
    sx = 0.0
    sy = 0.0
    sz = 0.0
    for k in range(_LANES):
        e += ke[k]
        sx += mx[k]
        sy += my[k]
        sz += mz[k]
    return 0.5 * e, sx, sy, sz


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


@njit(**_JIT)
def _implicit_matvec(W, OUT, diag, free, si, sj, U, C, alpha, beta, n):
    """OUT = filtered (M + h k_drag + h Kv + h^2 Kx) W (the Baraff–Witkin system), (dim, n) arrays.

    Each spring's product is computed once and scattered to both ends in spring order (serial, so the
    sums have a fixed order).
    """
    dim = W.shape[0]
    for d in range(dim):
        for i in range(n):
            OUT[d, i] = diag[i] * W[d, i]
    for s in range(si.shape[0]):
        a = si[s]
        b = sj[s]
        udw = 0.0
        for d in range(dim):
            udw += U[d, s] * (W[d, a] - W[d, b])
        ka = alpha[s]
        kab = ka + beta[s]
        kc = ka * C[s]
        for d in range(dim):
            along = udw * U[d, s]
            f = kab * along + kc * ((W[d, a] - W[d, b]) - along)
            OUT[d, a] += f
            OUT[d, b] -= f
    for i in range(n):
        if free[i] == 0.0:
            for d in range(dim):
                OUT[d, i] = 0.0


@njit(**_JIT)
def _dot2(A, B, n):
    dim = A.shape[0]
    s = 0.0
    for d in range(dim):
        for i in range(n):
            s += A[d, i] * B[d, i]
    return s


@njit(**_JIT)
def implicit_pcg(b, inv_p, diag, free, si, sj, U, C, alpha, beta, tol, max_iter, x):
    """Jacobi-preconditioned CG for the Baraff–Witkin system; solution into x (dim, n). Returns iterations.

    Serial with fixed-order dot products: the solve is deterministic. Stops when |r| <= tol |b|.
    """
    dim, n = b.shape
    r = b.copy()
    for d in range(dim):
        for i in range(n):
            x[d, i] = 0.0
    bnorm = np.sqrt(_dot2(b, b, n))
    if bnorm == 0.0:
        return 0
    z = r * inv_p
    p = z.copy()
    ap = np.empty_like(b)
    rz = _dot2(r, z, n)
    it = 0
    while it < max_iter:
        it += 1
        _implicit_matvec(p, ap, diag, free, si, sj, U, C, alpha, beta, n)
        pap = _dot2(p, ap, n)
        if pap <= 0.0:
            break
        a = rz / pap
        rr = 0.0
        for d in range(dim):
            for i in range(n):
                x[d, i] += a * p[d, i]
                r[d, i] -= a * ap[d, i]
                rr += r[d, i] * r[d, i]
        if np.sqrt(rr) <= tol * bnorm:
            break
        rz_new = 0.0
        for d in range(dim):
            for i in range(n):
                z[d, i] = r[d, i] * inv_p[d, i]
                rz_new += r[d, i] * z[d, i]
        beta_cg = rz_new / rz
        for d in range(dim):
            for i in range(n):
                p[d, i] = z[d, i] + beta_cg * p[d, i]
        rz = rz_new
    return it


@njit(**_JIT)
def implicit_preconditioner(diag, free, si, sj, U, C, alpha, beta, n, out):
    """Jacobi preconditioner 1 / diag(A) (0 for fixed particles) of the Baraff–Witkin matrix."""
    dim = U.shape[0]
    for d in range(dim):
        for i in range(n):
            out[d, i] = diag[i]
    for s in range(si.shape[0]):
        for d in range(dim):
            uu = U[d, s] * U[d, s]
            w = (alpha[s] + beta[s]) * uu + alpha[s] * C[s] * (1.0 - uu)
            out[d, si[s]] += w
            out[d, sj[s]] += w
    for d in range(dim):
        for i in range(n):
            out[d, i] = 1.0 / out[d, i] if free[i] > 0.0 else 0.0
