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
def _spring_scalar_of(d0, d1, d2, w0, w1, w2, rest, k, c, damped):
    """Witkin's damped spring as one scalar S, with f_a = S (x_a - x_b): from ``d = x_a - x_b`` (m) and
    ``w = v_a - v_b`` (m/s), S = -[k (L - r) L + c (w . d)] / L^2 (N/m; one division), 0 for a
    zero-length spring; ``damped`` (a compile-time constant) False leaves ``w`` unread."""
    l2 = d0 * d0 + d1 * d1 + d2 * d2
    length = np.sqrt(l2)
    f = k * (length - rest) * length
    if damped:
        f += c * (w0 * d0 + w1 * d1 + w2 * d2)
    return -f / l2 if l2 > 0.0 else 0.0


@njit(inline="always", **_JIT)
def _spring_scalar(X, V, a, b, rest, k, c, damped):
    """One spring's scalar S (:func:`_spring_scalar_of`) and x_a - x_b: ``(S, d0, d1, d2)``."""
    d0 = X[0, a] - X[0, b]
    d1 = X[1, a] - X[1, b]
    d2 = X[2, a] - X[2, b]
    w0 = V[0, a] - V[0, b] if damped else 0.0
    w1 = V[1, a] - V[1, b] if damped else 0.0
    w2 = V[2, a] - V[2, b] if damped else 0.0
    return _spring_scalar_of(d0, d1, d2, w0, w1, w2, rest, k, c, damped), d0, d1, d2


@njit(inline="always", **_JIT)
def _add_spring(F, a, b, S, d0, d1, d2, to_a, to_b):
    """One spring's force into F: S d at particle a (if ``to_a``), S (-d) at b (if ``to_b``)."""
    if to_a:
        F[0, a] += S * d0
        F[1, a] += S * d1
        F[2, a] += S * d2
    if to_b:
        F[0, b] += S * -d0
        F[1, b] += S * -d1
        F[2, b] += S * -d2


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
    where one thread does all the work (measured 150 against 100 M springs/s, 256^2 cloth, before the
    run pass, :func:`run_spring_forces`, took large grid cloths); the gather is what parallelises.
    Compile-time switches as for :func:`spring_scalars`.
    """
    F[:, :n] = 0.0
    for s in range(si.shape[0]):
        a = si[s]
        b = sj[s]
        S, d0, d1, d2 = _spring_scalar(X, V, a, b, rest[s], ks0 if UNIFORM_K else ks[s],
                                       kd0 if UNIFORM_K else kd[s], DAMPED)
        _add_spring(F, a, b, S, d0, d1, d2, True, True)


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


#: springs per chunk of a run: a chunk's scalars and differences stay in L1 between its two ends' passes
RUN_CHUNK = 128
#: runs shorter than this go spring by spring (a chunk's set-up would cost more than it saves)
SHORT_RUN = 4
#: share of the springs in runs of at least SHORT_RUN from which ``DampedSprings`` takes
#: :func:`run_spring_forces` (measured on a 256^2 cloth with every spring in a run: 1.4-2x the scatter on
#: one thread, 3x the gather on two; with no runs at all it is 0.7x the scatter and 0.5x the gather)
RUN_SHARE = 0.5
#: springs from which the run pass is taken at all: below, the set and its particles stay in L1/L2 and
#: the serial scatter is faster (grid cloths, one thread, scatter / run pass time: 0.60 at 58 springs,
#: 0.84 at 1,378, 0.91 at 3,218, 1.17 at 5,826, 1.76 at 23,938)
RUN_MIN_SPRINGS = 4096


def spring_runs(si: np.ndarray, sj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The springs split into runs: maximal stretches s0, s0+1, ..., s0+L-1 along which ``si`` and ``sj``
    (``(M,)``) both go up by one (a grid cloth's rows, columns and diagonals). Returns ``starts`` and
    ``lengths``, int64 ``(R,)``, covering every spring once, in order."""
    m = si.shape[0]
    cut = np.ones(m, dtype=bool)
    cut[1:] = (si[1:] != si[:-1] + 1) | (sj[1:] != sj[:-1] + 1)
    starts = np.flatnonzero(cut).astype(np.int64)
    return starts, np.diff(np.append(starts, m)).astype(np.int64)


@njit(**_JIT)
def _add_end(F, a, S, D0, D1, D2, lo, hi, sign):
    """F[:, a + k] += S[k] * (sign * D[:, k]) for k in [lo, hi): one end of a run's chunk (contiguous, so
    it vectorises; within one end every particle appears once). ``sign`` is +1.0 or -1.0, and
    -1.0 * d is exactly -d: the terms are the scatter's."""
    f0 = F[0, a + lo:a + hi]
    f1 = F[1, a + lo:a + hi]
    f2 = F[2, a + lo:a + hi]
    s = S[lo:hi]
    e0 = D0[lo:hi]
    e1 = D1[lo:hi]
    e2 = D2[lo:hi]
    for k in range(hi - lo):
        f0[k] += s[k] * (sign * e0[k])
        f1[k] += s[k] * (sign * e1[k])
        f2[k] += s[k] * (sign * e2[k])


@specialised(("DAMPED", "UNIFORM_K"), size="n")
def run_spring_forces(X, V, si, sj, rest, ks, kd, ks0, kd0, starts, lengths, F, n, blocks):
    """F[:, :n] = the springs' forces, evaluated run by run (``starts``, ``lengths`` from
    :func:`spring_runs`): contiguous loads, and each spring's square root and division once, vectorised.

    The particles are cut into ``blocks`` equal ranges [p0, p1), one loop iteration each (in parallel
    when the variant is); each sets F[:, p0:p1]. Each particle receives its springs' terms S (x_i - x_j)
    in ascending spring order, starting from 0: the order and terms of :func:`scatter_spring_forces`
    and :func:`gather_spring_scalars`, so the three give the same bits, whatever ``blocks``. In a run
    with b = a + o, a particle meets the run at most once as an a end (spring k) and once as a b end
    (spring k - o): for o > 0 the b ends of a chunk are added first, for o < 0 the a ends. A spring with
    an end outside the block is evaluated for the end inside it (both blocks compute its scalar, with
    the same bits). Compile-time switches as for :func:`spring_scalars`.
    """
    for blk in prange(blocks):
        S = np.empty(RUN_CHUNK)
        D0 = np.empty(RUN_CHUNK)
        D1 = np.empty(RUN_CHUNK)
        D2 = np.empty(RUN_CHUNK)
        p0 = blk * n // blocks
        p1 = (blk + 1) * n // blocks
        F[:, p0:p1] = 0.0
        for r in range(starts.shape[0]):
            s0 = starts[r]
            length = lengths[r]
            a0 = si[s0]
            b0 = sj[s0]
            if length < SHORT_RUN:
                for s in range(s0, s0 + length):
                    a = si[s]
                    b = sj[s]
                    in_a = p0 <= a < p1
                    in_b = p0 <= b < p1
                    if in_a or in_b:
                        c, d0, d1, d2 = _spring_scalar(X, V, a, b, rest[s], ks0 if UNIFORM_K else ks[s],
                                                       kd0 if UNIFORM_K else kd[s], DAMPED)
                        _add_spring(F, a, b, c, d0, d1, d2, in_a, in_b)
                continue
            # the springs k of the run whose a end (b end) lies in the block, and the span covering both
            ka0, ka1 = max(0, p0 - a0), min(length, p1 - a0)
            kb0, kb1 = max(0, p0 - b0), min(length, p1 - b0)
            lo, hi = length, 0
            if ka0 < ka1:
                lo, hi = ka0, ka1
            if kb0 < kb1:
                lo, hi = min(lo, kb0), max(hi, kb1)
            if lo >= hi:
                continue
            for q in range(lo, hi, RUN_CHUNK):
                cl = min(RUN_CHUNK, hi - q)
                a = a0 + q
                b = b0 + q
                s = s0 + q
                xa0, xa1, xa2 = X[0, a:a + cl], X[1, a:a + cl], X[2, a:a + cl]
                xb0, xb1, xb2 = X[0, b:b + cl], X[1, b:b + cl], X[2, b:b + cl]
                va0, va1, va2 = V[0, a:a + cl], V[1, a:a + cl], V[2, a:a + cl]
                vb0, vb1, vb2 = V[0, b:b + cl], V[1, b:b + cl], V[2, b:b + cl]
                r_ = rest[s:s + cl]
                k_ = ks[s:s + cl]
                c_ = kd[s:s + cl]
                for k in range(cl):
                    d0 = xa0[k] - xb0[k]
                    d1 = xa1[k] - xb1[k]
                    d2 = xa2[k] - xb2[k]
                    w0 = va0[k] - vb0[k] if DAMPED else 0.0
                    w1 = va1[k] - vb1[k] if DAMPED else 0.0
                    w2 = va2[k] - vb2[k] if DAMPED else 0.0
                    S[k] = _spring_scalar_of(d0, d1, d2, w0, w1, w2, r_[k], ks0 if UNIFORM_K else k_[k],
                                             kd0 if UNIFORM_K else c_[k], DAMPED)
                    D0[k] = d0
                    D1[k] = d1
                    D2[k] = d2
                ja0, ja1 = max(ka0 - q, 0), min(ka1 - q, cl)
                jb0, jb1 = max(kb0 - q, 0), min(kb1 - q, cl)
                # the end whose particles meet the run's lower-numbered springs first (b for o > 0)
                b_first = b0 > a0
                if b_first:
                    _add_end(F, b, S, D0, D1, D2, jb0, jb1, -1.0)
                    _add_end(F, a, S, D0, D1, D2, ja0, ja1, 1.0)
                else:
                    _add_end(F, a, S, D0, D1, D2, ja0, ja1, 1.0)
                    _add_end(F, b, S, D0, D1, D2, jb0, jb1, -1.0)
