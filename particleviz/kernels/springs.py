"""Damped-spring forces (Witkin's model): per-spring passes and per-particle gathers in CSR order, and
the springs' energy. Called by :class:`particleviz.forces.DampedSprings`."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ._compile import _JIT, dual, specialised

# default values of the compile-time switches (only for reading the source; variants override them)
UNIFORM = DAMPED = UNIFORM_K = ASSIGN = True


@dual(size="si")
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


@dual(size="n")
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


@njit(inline="always", **_JIT)
def _spring_scalar(X, V, a, b, rest, k, c, damped):
    """One spring's scalar S with f_a = S (x_a - x_b), and x_a - x_b: ``(S, d0, d1, d2)``.

    S = -[k (L - r) L + c (dv . dx)] / L^2 (Witkin's damped spring with one division), 0 for a
    zero-length spring; ``damped`` (a compile-time constant) False skips the velocity reads.
    """
    d0 = X[0, a] - X[0, b]
    d1 = X[1, a] - X[1, b]
    d2 = X[2, a] - X[2, b]
    l2 = d0 * d0 + d1 * d1 + d2 * d2
    length = np.sqrt(l2)
    f = k * (length - rest) * length
    if damped:
        dvdx = (V[0, a] - V[0, b]) * d0 + (V[1, a] - V[1, b]) * d1 + (V[2, a] - V[2, b]) * d2
        f += c * dvdx
    return (-f / l2 if l2 > 0.0 else 0.0), d0, d1, d2


@specialised(("DAMPED", "UNIFORM_K"), size="si")
def spring_scalars(X, V, si, sj, rest, ks, kd, ks0, kd0, S):
    """Pass 1, per spring: S[s] with f_a = S[s] (x_a - x_b) and f_b = S[s] (x_b - x_a).

    S as in :func:`_spring_scalar`. Each spring's square root and division are done once, not at both
    ends. Compile-time switches: DAMPED (read velocities), UNIFORM_K (scalars ``ks0``, ``kd0``).
    """
    for s in prange(si.shape[0]):
        S[s] = _spring_scalar(X, V, si[s], sj[s], rest[s], ks0 if UNIFORM_K else ks[s],
                              kd0 if UNIFORM_K else kd[s], DAMPED)[0]


@specialised(("DAMPED", "UNIFORM_K"), size="si")
def scatter_spring_forces(X, V, si, sj, rest, ks, kd, ks0, kd0, F, n):
    """One serial pass over the springs that writes F[:, :n] (the accumulator's first writer).

    F is zeroed, then for s = 0, 1, ... the spring force S[s] (x_a - x_b) (S as in
    :func:`spring_scalars`) is added at a = si[s] and its negative at b = sj[s]. Every particle thus
    receives its springs' terms in ascending spring order, the order of :func:`gather_spring_scalars`
    with ASSIGN over the CSR lists built in ascending spring order, and the same terms (x_b - x_a is
    exactly -(x_a - x_b)): the two give the same bits. One pass with no per-particle lists is faster
    where one thread does all the work (measured 150 against 100 M springs/s, 256^2 cloth); the gather
    is what parallelises. Compile-time switches as for :func:`spring_scalars`.
    """
    for i in range(n):
        F[0, i] = 0.0
        F[1, i] = 0.0
        F[2, i] = 0.0
    for s in range(si.shape[0]):
        a = si[s]
        b = sj[s]
        S, d0, d1, d2 = _spring_scalar(X, V, a, b, rest[s], ks0 if UNIFORM_K else ks[s],
                                       kd0 if UNIFORM_K else kd[s], DAMPED)
        F[0, a] += S * d0
        F[1, a] += S * d1
        F[2, a] += S * d2
        F[0, b] += S * -d0
        F[1, b] += S * -d1
        F[2, b] += S * -d2


@specialised(("ASSIGN",), size="n")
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
