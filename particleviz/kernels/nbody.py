"""Softened n-body gravity at the arithmetic limit: a blocked direct sum and a Barnes-Hut tree code.

Called by :class:`particleviz.forces.NBodyGravity`. Both methods return per-particle sums
``a_i = sum_j m_j (x_j - x_i) / (|x_j - x_i|^2 + eps^2)^(3/2)`` (m^-2 kg ... times G gives m/s^2) and
potentials ``phi_i = sum_{j != i} m_j / sqrt(|x_j - x_i|^2 + eps^2)``; the force is ``G m_i a_i`` and the
potential energy ``-G/2 sum_i m_i phi_i``.

**Blocked direct sum.** Positions and masses are copied into padded structure-of-arrays vectors. Targets
are taken ``LANES`` at a time; for each source ``j`` (ascending) every lane adds its own term, so a lane's
sum runs over ``j = 0 .. n-1`` in the same order as a plain scalar loop and the lanes are independent:
the lane loop vectorises (packed ``vsqrtps``/``vdivps`` and ``vfmadd...pd`` on ``ymm``, ``zmm`` with
AVX-512) with no reordering of any sum. Parallel runs split the target blocks between threads, so results are
bit-identical for any thread count.

**Inverse square root.** ``1/sqrt(r2)`` is seeded in float32 (one correctly rounded ``sqrt`` and divide,
packed 8-wide) and refined by two Newton steps in float64, ``y <- y (3/2 - r2 y^2 / 2)``: the seed's
relative error (< 6e-8) becomes ~1e-15 after one step and float64 round-off (a few ulp) after the second.
The float32 seed needs ``r2`` inside float32's normal range, so this path (``NEWTON``) is taken only when
``eps^2 >= 1e-30`` and the squared extent of the system is <= 1e30; otherwise the exact
``sqrt``/divide path runs. The only fast-math flag is ``contract`` (a*b+c fused into one FMA), which
fixes each lane's operations at compile time and reorders nothing.

**Barnes-Hut.** Particles are sorted by their Morton key (21 bits per axis, stable sort: deterministic),
a compressed octree (quadtree in 2-D) is built over the sorted order (a cell with one non-empty child is
shrunk to it, so there are fewer than 2N nodes; a leaf holds at most ``LEAF`` particles), and each node
carries its mass, centre of mass and cell. Targets are taken in groups of ``GROUP`` consecutive sorted
particles: a group walks the tree once, depth first, and accepts a node as a monopole when the distance
from the group's bounding box to the node's centre of mass exceeds ``s/theta + delta`` (``s`` the cell's
edge, ``delta`` the offset of the centre of mass from the cell's centre, Barnes 1994) and the cell does
not overlap the group's box; otherwise it opens the node (a leaf: its particles). Every member of the
group sums the same interaction list in the same order, vectorised over the members as above, so the
result does not depend on the thread count either. ``theta -> 0`` opens every node and gives the direct
sum (in another order, so equal to round-off). Measured with ``particleviz bench nbody``: leaves and
groups of 16 were the fastest of 8/16/32/64 on a 10^5-body galaxy.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ._compile import _JIT, _JitSettings, copy_function, get_threads

#: targets per block of the direct sum; 16 = four ymm registers per value
LANES = 16
#: at most this many particles in a leaf of the tree
LEAF = 16
#: targets sharing one interaction list (consecutive in Morton order), a multiple of 4
GROUP = 16
#: bits of the Morton key per axis (21 * 3 = 63 fit an int64)
LEVELS = 21
#: compile-time switch, replaced per variant: float32-seeded Newton inverse square root
NEWTON = True


class _FastSettings(_JitSettings):
    fastmath: set[str]


#: fused multiply-add only; no reassociation (sums keep their order)
_FAST: _FastSettings = {**_JIT, "fastmath": {"contract"}}
#: pair interactions below which a kernel stays serial (a parallel launch costs ~15 us here)
_PARALLEL_PAIRS = 40_000


def _with_newton(fn, newton: bool, suffix: str = ""):
    """A copy of ``fn`` whose global ``NEWTON`` is the constant ``newton`` (numba compiles it in), under
    its own name so numba's on-disk cache keeps every variant."""
    return copy_function(fn, ("_newton" if newton else "_exact") + suffix,
                         {**fn.__globals__, "NEWTON": bool(newton)})


class _Variants:
    """A kernel compiled serial and parallel for ``NEWTON`` True and False (a compile-time constant)."""

    def __init__(self, fn) -> None:
        self.py_func = fn
        self.__doc__ = fn.__doc__
        self._compiled: dict[tuple[bool, bool], object] = {}

    def get(self, newton: bool, parallel: bool):
        key = (bool(newton), bool(parallel))
        kernel = self._compiled.get(key)
        if kernel is None:
            if key[1]:
                kernel = njit(parallel=True, **_FAST)(_with_newton(self.py_func, key[0], "_parallel"))
            else:
                kernel = njit(**_FAST)(_with_newton(self.py_func, key[0]))
            self._compiled[key] = kernel
        return kernel


def _parallel(pairs: float) -> bool:
    return get_threads() > 1 and pairs >= _PARALLEL_PAIRS


@njit(**_JIT)
def pack_soa(X, mass, n, multiple):
    """Padded copies ``(xs, ys, zs, ms)`` of the first ``n`` positions (z = 0 in 2-D) and masses, length
    rounded up to ``multiple`` (padding: mass 0 at the origin), and the squared extent (m^2) of the
    bounding box's diagonal."""
    dim = X.shape[0]
    npad = max(multiple, (n + multiple - 1) // multiple * multiple)
    xs = np.zeros(npad)
    ys = np.zeros(npad)
    zs = np.zeros(npad)
    ms = np.zeros(npad)
    extent2 = 0.0
    for d in range(dim):
        lo = np.inf
        hi = -np.inf
        for i in range(n):
            lo = min(lo, X[d, i])
            hi = max(hi, X[d, i])
        if n > 0:
            extent2 += (hi - lo) ** 2
    for i in range(n):
        xs[i] = X[0, i]
        ys[i] = X[1, i]
        if dim == 3:
            zs[i] = X[2, i]
        ms[i] = mass[i]
    return xs, ys, zs, ms, extent2


@njit(**_JIT)
def newton_safe(eps2: float, extent2: float) -> bool:
    """Whether every ``r2 = d^2 + eps^2`` of this evaluation lies in float32's normal range, so the
    float32-seeded inverse square root keeps float64 accuracy."""
    return eps2 >= 1e-30 and extent2 + eps2 <= 1e30 and np.isfinite(extent2)


@njit(**_FAST)
def _rsqrt_newton(r2):
    """1/sqrt(r2) to float64 round-off: float32 seed, two Newton steps (r2 in float32's normal range)."""
    y = np.float64(np.float32(1.0) / np.sqrt(np.float32(r2)))
    h = 0.5 * r2
    y = y * (1.5 - h * y * y)
    return y * (1.5 - h * y * y)


def _direct_sums(xs, ys, zs, ms, eps2, n, ax, ay, az):
    """ax/ay/az[i] = sum_j m_j (x_j - x_i) / (r_ij^2 + eps2)^(3/2) for i < n, in ascending j (padded
    arrays of length a multiple of LANES; coincident pairs with eps2 = 0 contribute nothing)."""
    nb = (n + LANES - 1) // LANES
    for b in prange(nb):
        i0 = b * LANES
        xi = xs[i0 : i0 + LANES]
        yi = ys[i0 : i0 + LANES]
        zi = zs[i0 : i0 + LANES]
        sx = np.zeros(LANES)
        sy = np.zeros(LANES)
        sz = np.zeros(LANES)
        for j in range(n):
            xj = xs[j]
            yj = ys[j]
            zj = zs[j]
            mj = ms[j]
            for q in range(LANES):
                dx = xj - xi[q]
                dy = yj - yi[q]
                dz = zj - zi[q]
                r2 = eps2 + dx * dx + dy * dy + dz * dz
                if NEWTON:
                    y = _rsqrt_newton(r2)
                    w = mj * (y * y * y) if r2 > 0.0 else 0.0
                else:
                    w = mj / (r2 * np.sqrt(r2)) if r2 > 0.0 else 0.0
                sx[q] += w * dx
                sy[q] += w * dy
                sz[q] += w * dz
        ax[i0 : i0 + LANES] = sx
        ay[i0 : i0 + LANES] = sy
        az[i0 : i0 + LANES] = sz


def _direct_potentials(xs, ys, zs, ms, eps2, n, phi):
    """phi[i] = sum_{j != i} m_j / sqrt(r_ij^2 + eps2) for i < n, in ascending j (pairs with r2 = 0
    contribute nothing)."""
    nb = (n + LANES - 1) // LANES
    for b in prange(nb):
        i0 = b * LANES
        xi = xs[i0 : i0 + LANES]
        yi = ys[i0 : i0 + LANES]
        zi = zs[i0 : i0 + LANES]
        s = np.zeros(LANES)
        for j in range(n):
            xj = xs[j]
            yj = ys[j]
            zj = zs[j]
            mj = ms[j]
            for q in range(LANES):
                dx = xj - xi[q]
                dy = yj - yi[q]
                dz = zj - zi[q]
                r2 = eps2 + dx * dx + dy * dy + dz * dz
                if NEWTON:
                    y = _rsqrt_newton(r2)
                else:
                    y = 1.0 / np.sqrt(r2)
                s[q] += mj * y if (r2 > 0.0 and j != i0 + q) else 0.0
        phi[i0 : i0 + LANES] = s


direct_sums = _Variants(_direct_sums)
direct_potentials = _Variants(_direct_potentials)


@njit(**_JIT)
def scatter_forces(F, G, mass, ax, ay, az, order, n):
    """F[:, order[k]] += G m a_k for k < n (``order`` maps the kernel's order to particle indices)."""
    dim = F.shape[0]
    for k in range(n):
        i = order[k]
        g = G * mass[i]
        F[0, i] += g * ax[k]
        F[1, i] += g * ay[k]
        if dim == 3:
            F[2, i] += g * az[k]


@njit(**_JIT)
def potential_energy(G, mass, phi, order, n):
    """-G/2 sum_k m_order[k] phi_k (J), summed in k order."""
    e = 0.0
    for k in range(n):
        e += mass[order[k]] * phi[k]
    return -0.5 * G * e


_sums_newton = njit(**_FAST)(_with_newton(_direct_sums, True))
_sums_exact = njit(**_FAST)(_with_newton(_direct_sums, False))
_potentials_newton = njit(**_FAST)(_with_newton(_direct_potentials, True))
_potentials_exact = njit(**_FAST)(_with_newton(_direct_potentials, False))


@njit(**_JIT)
def _direct_serial(X, mass, G, eps2, F, n):
    """The whole serial direct sum in one compiled call (a 2-body step pays no Python in between)."""
    xs, ys, zs, ms, extent2 = pack_soa(X, mass, n, LANES)
    ax = np.empty_like(xs)
    ay = np.empty_like(xs)
    az = np.empty_like(xs)
    if newton_safe(eps2, extent2):
        _sums_newton(xs, ys, zs, ms, eps2, n, ax, ay, az)
    else:
        _sums_exact(xs, ys, zs, ms, eps2, n, ax, ay, az)
    scatter_forces(F, G, mass, ax, ay, az, np.arange(n), n)


@njit(**_JIT)
def _direct_serial_energy(X, mass, G, eps2, n):
    xs, ys, zs, ms, extent2 = pack_soa(X, mass, n, LANES)
    phi = np.empty_like(xs)
    if newton_safe(eps2, extent2):
        _potentials_newton(xs, ys, zs, ms, eps2, n, phi)
    else:
        _potentials_exact(xs, ys, zs, ms, eps2, n, phi)
    return potential_energy(G, mass, phi, np.arange(n), n)


def nbody_direct(X, mass, G: float, eps2: float, F, n: int) -> None:
    """F[:, :n] += softened gravitational forces (N), blocked direct sum (see the module docstring).

    X: ``(dim, cap)`` positions (m); mass: ``(cap,)`` kg; G: N m^2/kg^2; eps2: softening^2 (m^2).
    """
    if n < 2:
        return
    if not _parallel(float(n) * n):
        _direct_serial(X, mass, G, eps2, F, n)
        return
    xs, ys, zs, ms, extent2 = pack_soa(X, mass, n, LANES)
    ax = np.empty_like(xs)
    ay = np.empty_like(xs)
    az = np.empty_like(xs)
    direct_sums.get(newton_safe(eps2, extent2), True)(xs, ys, zs, ms, eps2, n, ax, ay, az)
    scatter_forces(F, G, mass, ax, ay, az, np.arange(n), n)


def nbody_direct_energy(X, mass, G: float, eps2: float, n: int) -> float:
    """Softened potential energy -sum_{i<j} G m_i m_j / sqrt(r^2 + eps^2) (J), blocked direct sum."""
    if n < 2:
        return 0.0
    if not _parallel(float(n) * n):
        return float(_direct_serial_energy(X, mass, G, eps2, n))
    xs, ys, zs, ms, extent2 = pack_soa(X, mass, n, LANES)
    phi = np.empty_like(xs)
    direct_potentials.get(newton_safe(eps2, extent2), True)(xs, ys, zs, ms, eps2, n, phi)
    return float(potential_energy(G, mass, phi, np.arange(n), n))


# ----------------------------------------------------------------------------------------------- tree


@njit(**_JIT)
def build_tree(X, mass, n, theta, leaf):
    """Sort by Morton key and build the compressed tree (see the module docstring).

    Returns ``(order, sx, sy, sz, sm, nodes, links)``: ``order`` the particle index of each sorted slot;
    ``sx..sm`` sorted positions (z = 0 in 2-D) and masses, padded to a multiple of ``GROUP``; per node (in
    depth-first order) ``nodes[k]`` = centre of mass (3), mass, squared opening radius
    ``(s/theta + delta)^2``, cell's low corner (3), high corner (3), 0; ``links[k]`` = first and end of its
    sorted range, the next node after its subtree, 1 for a leaf.
    """
    dim = X.shape[0]
    nbits = LEVELS
    lo = np.zeros(3)
    side = 0.0
    for d in range(dim):
        a = np.inf
        b = -np.inf
        for i in range(n):
            a = min(a, X[d, i])
            b = max(b, X[d, i])
        lo[d] = a
        side = max(side, b - a)
    if side <= 0.0:
        side = 1.0
    side *= 1.0 + 1e-9
    scale = (1 << nbits) / side
    top = (1 << nbits) - 1
    q = np.zeros((3, n), dtype=np.int64)
    keys = np.zeros(n, dtype=np.int64)
    for i in range(n):
        key = 0
        for d in range(dim):
            cq = np.int64((X[d, i] - lo[d]) * scale)
            # numpy's stubs want one type for min/max; numba types 0, top and cq all int64
            cq = min(max(cq, 0), top)  # type: ignore[arg-type]
            q[d, i] = cq
        for bit in range(nbits - 1, -1, -1):
            for d in range(dim):
                key = (key << 1) | ((q[d, i] >> bit) & 1)
        keys[i] = key
    order = np.argsort(keys, kind="mergesort")
    npad = max(GROUP, (n + GROUP - 1) // GROUP * GROUP)
    sx = np.zeros(npad)
    sy = np.zeros(npad)
    sz = np.zeros(npad)
    sm = np.zeros(npad)
    skeys = np.empty(n, dtype=np.int64)
    sq = np.zeros((3, n), dtype=np.int64)
    for k in range(n):
        i = order[k]
        sx[k] = X[0, i]
        sy[k] = X[1, i]
        if dim == 3:
            sz[k] = X[2, i]
        sm[k] = mass[i]
        skeys[k] = keys[i]
        for d in range(dim):
            sq[d, k] = q[d, i]
    cap = 2 * n + 1
    first = np.empty(cap, dtype=np.int64)
    last = np.empty(cap, dtype=np.int64)
    parent = np.empty(cap, dtype=np.int64)
    level_of = np.empty(cap, dtype=np.int64)
    is_leaf = np.zeros(cap, dtype=np.bool_)
    stack_first = np.empty(cap, dtype=np.int64)
    stack_last = np.empty(cap, dtype=np.int64)
    stack_level = np.empty(cap, dtype=np.int64)
    stack_parent = np.empty(cap, dtype=np.int64)
    nchild = 1 << dim
    top_s = 0
    stack_first[0], stack_last[0], stack_level[0], stack_parent[0] = 0, n, 0, -1
    top_s = 1
    nnodes = 0
    while top_s > 0:
        top_s -= 1
        f, e, level, par = stack_first[top_s], stack_last[top_s], stack_level[top_s], stack_parent[top_s]
        # shrink the cell while every particle falls into the same child (compression)
        while level < nbits:
            shift = dim * (nbits - 1 - level)
            if (skeys[f] >> shift) & (nchild - 1) != (skeys[e - 1] >> shift) & (nchild - 1):
                break
            level += 1
        k = nnodes
        nnodes += 1
        first[k], last[k], parent[k], level_of[k] = f, e, par, level
        if e - f <= leaf:
            is_leaf[k] = True
            continue
        if level >= nbits:  # more than ``leaf`` particles in one finest cell: leaves of ``leaf`` each
            for c in range((e - f - 1) // leaf, -1, -1):
                stack_first[top_s], stack_last[top_s] = f + c * leaf, min(e, f + (c + 1) * leaf)
                stack_level[top_s], stack_parent[top_s] = nbits, k
                top_s += 1
            continue
        shift = dim * (nbits - 1 - level)
        # children in digit order; pushed in reverse so the first child is visited next
        bounds = np.empty(nchild + 1, dtype=np.int64)
        p = f
        for c in range(nchild):
            bounds[c] = p
            while p < e and (skeys[p] >> shift) & (nchild - 1) == c:
                p += 1
        bounds[nchild] = e
        for c in range(nchild - 1, -1, -1):
            if bounds[c + 1] > bounds[c]:
                stack_first[top_s], stack_last[top_s] = bounds[c], bounds[c + 1]
                stack_level[top_s], stack_parent[top_s] = level + 1, k
                top_s += 1
    size = np.ones(nnodes, dtype=np.int64)
    for k in range(nnodes - 1, 0, -1):
        size[parent[k]] += size[k]
    nodes = np.zeros((nnodes, 12))
    links = np.zeros((nnodes, 4), dtype=np.int64)
    for k in range(nnodes):
        m = 0.0
        mx = 0.0
        my = 0.0
        mz = 0.0
        for p in range(first[k], last[k]):
            m += sm[p]
            mx += sm[p] * sx[p]
            my += sm[p] * sy[p]
            mz += sm[p] * sz[p]
        cell = side / (1 << level_of[k])
        ccell = np.zeros(3)
        for d in range(dim):
            corner = lo[d] + (sq[d, first[k]] >> (nbits - level_of[k])) * cell
            nodes[k, 5 + d] = corner
            nodes[k, 8 + d] = corner + cell
            ccell[d] = corner + 0.5 * cell
        if m > 0.0:
            com = (mx / m, my / m, mz / m)
        else:  # massless cell: its centre (it contributes nothing)
            com = (ccell[0], ccell[1], ccell[2])
        nodes[k, 0], nodes[k, 1], nodes[k, 2], nodes[k, 3] = com[0], com[1], com[2], m
        delta = np.sqrt((com[0] - ccell[0]) ** 2 + (com[1] - ccell[1]) ** 2 + (com[2] - ccell[2]) ** 2)
        nodes[k, 4] = (cell / theta + delta) ** 2
        links[k, 0], links[k, 1], links[k, 2], links[k, 3] = first[k], last[k], k + size[k], is_leaf[k]
    return order, sx, sy, sz, sm, nodes, links


@njit(**_JIT)
def interaction_list(t0, t1, sx, sy, sz, sm, nodes, links, lst):
    """The sources the targets ``[t0, t1)`` (sorted slots) interact with: one depth-first walk of the tree
    accepting a node when its centre of mass is farther than ``sqrt(rcrit2)`` from the group's bounding box
    and its cell does not overlap that box, else opening it (a leaf: its particles).

    ``lst`` is a ``(cap, 5)`` buffer (x, y, z, m, sorted slot or -1 for a node), grown by doubling when
    full; returns ``(lst, count)``.
    """
    a0 = b0 = sx[t0]
    a1 = b1 = sy[t0]
    a2 = b2 = sz[t0]
    for p in range(t0 + 1, t1):
        a0, b0 = min(a0, sx[p]), max(b0, sx[p])
        a1, b1 = min(a1, sy[p]), max(b1, sy[p])
        a2, b2 = min(a2, sz[p]), max(b2, sz[p])
    count = 0
    node = 0
    nnodes = nodes.shape[0]
    while node < nnodes:
        dx = max(a0 - nodes[node, 0], 0.0, nodes[node, 0] - b0)
        dy = max(a1 - nodes[node, 1], 0.0, nodes[node, 1] - b1)
        dz = max(a2 - nodes[node, 2], 0.0, nodes[node, 2] - b2)
        overlap = (nodes[node, 5] <= b0 and nodes[node, 8] >= a0 and nodes[node, 6] <= b1
                   and nodes[node, 9] >= a1 and nodes[node, 7] <= b2 and nodes[node, 10] >= a2)
        accept = not overlap and dx * dx + dy * dy + dz * dz > nodes[node, 4]
        if not accept and links[node, 3] == 0:
            node += 1
            continue
        f = links[node, 0]
        e = links[node, 1]
        need = 1 if accept else e - f
        if count + need > lst.shape[0]:
            grown = np.empty((max(2 * lst.shape[0], count + need), 5))
            grown[:count] = lst[:count]
            lst = grown
        if accept:
            for c in range(4):
                lst[count, c] = nodes[node, c]
            lst[count, 4] = -1.0
            count += 1
        else:
            for p in range(f, e):
                lst[count, 0], lst[count, 1], lst[count, 2], lst[count, 3] = sx[p], sy[p], sz[p], sm[p]
                lst[count, 4] = float(p)
                count += 1
        node = links[node, 2]
    return lst, count


def _list_forces(lst, count, xi, yi, zi, ids, eps2, ox, oy, oz):
    """ox/oy/oz[q] = sum over the list (in order) of m (x_s - x_q) / (r^2 + eps2)^(3/2), for GROUP targets;
    a source with the target's own slot id, or at r2 = 0, contributes nothing."""
    sx = np.zeros(GROUP)
    sy = np.zeros(GROUP)
    sz = np.zeros(GROUP)
    for s in range(count):
        xj = lst[s, 0]
        yj = lst[s, 1]
        zj = lst[s, 2]
        mj = lst[s, 3]
        jid = lst[s, 4]
        for q in range(GROUP):
            dx = xj - xi[q]
            dy = yj - yi[q]
            dz = zj - zi[q]
            r2 = eps2 + dx * dx + dy * dy + dz * dz
            if NEWTON:
                y = _rsqrt_newton(r2)
                w = mj * (y * y * y)
            else:
                w = mj / (r2 * np.sqrt(r2))
            w = w if (r2 > 0.0 and jid != ids[q]) else 0.0
            sx[q] += w * dx
            sy[q] += w * dy
            sz[q] += w * dz
    ox[:] = sx
    oy[:] = sy
    oz[:] = sz


def _list_potentials(lst, count, xi, yi, zi, ids, eps2, out):
    """out[q] = sum over the list (in order) of m / sqrt(r^2 + eps2) for GROUP targets (own slot and r2 = 0
    excluded)."""
    acc = np.zeros(GROUP)
    for s in range(count):
        xj = lst[s, 0]
        yj = lst[s, 1]
        zj = lst[s, 2]
        mj = lst[s, 3]
        jid = lst[s, 4]
        for q in range(GROUP):
            dx = xj - xi[q]
            dy = yj - yi[q]
            dz = zj - zi[q]
            r2 = eps2 + dx * dx + dy * dy + dz * dz
            if NEWTON:
                y = _rsqrt_newton(r2)
            else:
                y = 1.0 / np.sqrt(r2)
            acc[q] += mj * y if (r2 > 0.0 and jid != ids[q]) else 0.0
    out[:] = acc


_list_forces_newton = njit(**_FAST)(_with_newton(_list_forces, True))
_list_forces_exact = njit(**_FAST)(_with_newton(_list_forces, False))
_list_potentials_newton = njit(**_FAST)(_with_newton(_list_potentials, True))
_list_potentials_exact = njit(**_FAST)(_with_newton(_list_potentials, False))


#: target groups per parallel work item (the interaction-list buffer is allocated once per item)
_CHUNK = 16


def _tree_walk(sx, sy, sz, sm, nodes, links, eps2, ax, ay, az, phi, with_force):
    """Per sorted slot: ax/ay/az (sum m r / (r^2+eps2)^(3/2)) when ``with_force``, else phi (sum m /
    sqrt(r^2+eps2)). Groups of ``GROUP`` consecutive slots (Morton order) share one interaction list,
    summed in list order for every member (see the module docstring)."""
    n = links[0, 1]
    ngroups = (n + GROUP - 1) // GROUP
    for c in prange((ngroups + _CHUNK - 1) // _CHUNK):
        lst = np.empty((1024, 5))
        xi = np.empty(GROUP)
        yi = np.empty(GROUP)
        zi = np.empty(GROUP)
        ids = np.empty(GROUP)
        sxa = np.empty(GROUP)
        sya = np.empty(GROUP)
        sza = np.empty(GROUP)
        for g in range(c * _CHUNK, min(ngroups, (c + 1) * _CHUNK)):
            t0 = g * GROUP
            cnt = min(n, t0 + GROUP) - t0
            lst, count = interaction_list(t0, t0 + cnt, sx, sy, sz, sm, nodes, links, lst)
            for q in range(GROUP):
                p = t0 + min(q, cnt - 1)
                xi[q], yi[q], zi[q] = sx[p], sy[p], sz[p]
                ids[q] = float(t0 + q) if q < cnt else -2.0
                sxa[q] = 0.0
                sya[q] = 0.0
                sza[q] = 0.0
            if with_force:
                if NEWTON:
                    _list_forces_newton(lst, count, xi, yi, zi, ids, eps2, sxa, sya, sza)
                else:
                    _list_forces_exact(lst, count, xi, yi, zi, ids, eps2, sxa, sya, sza)
                for q in range(cnt):
                    ax[t0 + q] = sxa[q]
                    ay[t0 + q] = sya[q]
                    az[t0 + q] = sza[q]
            else:
                if NEWTON:
                    _list_potentials_newton(lst, count, xi, yi, zi, ids, eps2, sxa)
                else:
                    _list_potentials_exact(lst, count, xi, yi, zi, ids, eps2, sxa)
                for q in range(cnt):
                    phi[t0 + q] = sxa[q]


tree_walk = _Variants(_tree_walk)


def _tree(X, mass, n, eps2, theta, with_force):
    tree = build_tree(X, mass, n, float(theta), LEAF)
    order, sx = tree[0], tree[1]
    ax = np.zeros_like(sx)
    ay = np.zeros_like(sx)
    az = np.zeros_like(sx)
    phi = np.zeros_like(sx)
    extent2 = 0.0
    for d in range(X.shape[0]):
        extent2 += float(np.ptp(X[d, :n])) ** 2
    kernel = tree_walk.get(newton_safe(eps2, extent2), _parallel(float(n) * 500.0))
    kernel(*tree[1:], eps2, ax, ay, az, phi, with_force)
    return order, ax, ay, az, phi


def nbody_tree(X, mass, G: float, eps2: float, theta: float, F, n: int) -> None:
    """F[:, :n] += softened gravitational forces (N) by Barnes-Hut with opening angle ``theta`` (> 0)."""
    if n < 2:
        return
    order, ax, ay, az, _ = _tree(X, mass, n, eps2, theta, True)
    scatter_forces(F, G, mass, ax, ay, az, order, n)


def nbody_tree_energy(X, mass, G: float, eps2: float, theta: float, n: int) -> float:
    """Softened potential energy (J) with the same tree and opening angle as :func:`nbody_tree`."""
    if n < 2:
        return 0.0
    order, _, _, _, phi = _tree(X, mass, n, eps2, theta, False)
    return float(potential_energy(G, mass, phi, order, n))
