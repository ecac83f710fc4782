"""Particle-particle forces: soft-sphere contact through a hash grid (:class:`particleviz.forces.SoftSpheres`)
and the first n-body gather, kept as ``particleviz bench nbody``'s baseline (``NBodyGravity`` now uses
:mod:`particleviz.kernels.nbody`, which sums in the same order and vectorises)."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ._compile import _JIT, dual


@dual(size="n", weight=64)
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
        h = np.int64(0)  # the hash is int64 arithmetic (numba typed the literal 0 so too)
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


@dual(size="n", weight=8)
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
