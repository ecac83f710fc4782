"""Sparse LDL^T of ``A = J W J^T`` for the constraint solve. Called by
:class:`particleviz.constraints.ConstraintSolver` (its direct method).

The pattern of ``A`` (rows that share a free particle), its fill-reducing order and the pattern of ``L``
depend only on the topology (which rows touch which particles, which particles are fixed), so they are
made once per topology (:func:`ldlt_terms`, :func:`ldlt_etree`); every change of ``J`` or the masses then
costs one assembly (:func:`ldlt_assemble`) and one numeric factorisation (:func:`ldlt_factor`, the
up-looking algorithm of QDLDL: Stellato, Goulart, Banjac et al., OSQP), linear in the nonzeros of ``L``.
A chain's ``A`` is tridiagonal and a tree's is chordal, so a minimum-degree order leaves no fill and the
whole solve is linear time.

Matrices are stored as the upper triangle of the permuted ``P A P^T`` in compressed columns
(``Ap`` ``(m + 1,)``, ``Ai`` ``(nnz,)`` row indices, ``Ax`` ``(nnz,)`` values, the diagonal last in each
column); ``L`` is unit lower triangular in compressed columns (``Lp``, ``Li``, ``Lx``) and ``D`` its
diagonal. All loops are serial: the same bits for any thread count.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._compile import _JIT


@njit(**_JIT)
def ldlt_etree(m, Ap, Ai, parent, counts, work):
    """The elimination tree ``parent`` ``(m,)`` (-1: a root) and the nonzeros per column of ``L``
    ``counts`` ``(m,)`` of the upper-triangular pattern ``Ap``, ``Ai``; returns their sum."""
    for i in range(m):
        work[i] = -1
        counts[i] = 0
        parent[i] = -1
    for j in range(m):
        work[j] = j
        for p in range(Ap[j], Ap[j + 1]):
            i = Ai[p]
            while i != j and work[i] != j:
                if parent[i] == -1:
                    parent[i] = j
                counts[i] += 1
                work[i] = j
                i = parent[i]
    total = 0
    for i in range(m):
        total += counts[i]
    return total


@njit(**_JIT)
def ldlt_assemble(J, idx, w, term_r, term_kr, term_s, term_ks, term_p, term_e, dead_e, Ax):
    """``Ax`` = the entries of ``J W J^T``: entry ``term_e[t]`` gathers
    ``w[p] J[r, kr] . J[s, ks]`` for every term ``t`` (the rows ``r``, ``s`` sharing particle ``p``);
    the diagonal entries ``dead_e`` of rows on fixed particles only are 1 (their multiplier is 0)."""
    dim = J.shape[2]
    for e in range(Ax.shape[0]):
        Ax[e] = 0.0
    for t in range(term_r.shape[0]):
        r, s = term_r[t], term_s[t]
        kr, ks = term_kr[t], term_ks[t]
        dot = 0.0
        for k in range(dim):
            dot += J[r, kr, k] * J[s, ks, k]
        Ax[term_e[t]] += w[term_p[t]] * dot
    for e in range(dead_e.shape[0]):
        Ax[dead_e[e]] = 1.0


@njit(**_JIT)
def ldlt_factor(m, Ap, Ai, Ax, parent, Lp, Li, Lx, Dinv, marks, y_idx, stack, next_free, y):
    """The numeric ``L D L^T`` of the pattern :func:`ldlt_etree` analysed (``Lp`` its column starts; ``D``
    kept as its inverse ``Dinv``, all the solves use).
    Returns -1 on success, else the (permuted) column whose pivot is not positive: ``A`` is singular or
    not positive definite there."""
    for i in range(m):
        marks[i] = 0
        y[i] = 0.0
        next_free[i] = Lp[i]
    for k in range(m):
        ny = 0
        dk = 0.0
        for p in range(Ap[k], Ap[k + 1]):
            i = Ai[p]
            if i == k:
                dk = Ax[p]
                continue
            y[i] = Ax[p]
            if marks[i] == 0:  # walk up the tree to the first marked node: the pattern of L's row k
                marks[i] = 1
                stack[0] = i
                ns = 1
                j = parent[i]
                while j != -1 and j < k and marks[j] == 0:
                    marks[j] = 1
                    stack[ns] = j
                    ns += 1
                    j = parent[j]
                while ns > 0:
                    ns -= 1
                    y_idx[ny] = stack[ns]
                    ny += 1
        for q in range(ny - 1, -1, -1):
            c = y_idx[q]
            yc = y[c]
            end = next_free[c]
            for p in range(Lp[c], end):
                y[Li[p]] -= Lx[p] * yc
            lkc = yc * Dinv[c]
            Li[end] = k
            Lx[end] = lkc
            dk -= yc * lkc
            next_free[c] = end + 1
            y[c] = 0.0
            marks[c] = 0
        if not dk > 0.0:
            return k
        Dinv[k] = 1.0 / dk
    return -1


@njit(**_JIT)
def _solve_in_place(m, Lp, Li, Lx, Dinv, x):
    """``x = (L D L^T)^-1 x`` in the permuted order."""
    for j in range(m):
        xj = x[j]
        if xj != 0.0:
            for p in range(Lp[j], Lp[j + 1]):
                x[Li[p]] -= Lx[p] * xj
    for i in range(m):
        x[i] *= Dinv[i]
    for j in range(m - 1, -1, -1):
        s = x[j]
        for p in range(Lp[j], Lp[j + 1]):
            s -= Lx[p] * x[Li[p]]
        x[j] = s


@njit(**_JIT)
def _residual_in_place(m, Ap, Ai, Ax, b, x, r):
    """``r = b - A x`` (permuted order, ``A`` as its upper triangle); returns ``|r|^2``."""
    for i in range(m):
        r[i] = b[i]
    for j in range(m):
        xj = x[j]
        s = 0.0
        for p in range(Ap[j], Ap[j + 1]):
            i = Ai[p]
            a = Ax[p]
            s += a * x[i]
            if i != j:
                r[i] -= a * xj
        r[j] -= s
    rr = 0.0
    for i in range(m):
        rr += r[i] * r[i]
    return rr


@njit(**_JIT)
def ldlt_solve(m, perm, dead, Lp, Li, Lx, Dinv, Ap, Ai, Ax, b, x, tol, refinements, work):
    """``x = A^-1 b`` for ``P A P^T = L D L^T`` (``perm[i]``: the row of ``A`` at position ``i``; rows
    with ``dead[i]`` get 0), refined (``x += A^-1 (b - A x)``) up to ``refinements`` times until
    ``|b - A x| <= tol |b|`` or a refinement no longer halves the residual. ``work`` ``(3, m)``.
    Returns ``(|b - A x|, |b|)`` (2-norms, dead rows' right-hand sides taken as 0)."""
    bh, xh, rh = work[0], work[1], work[2]
    bb = 0.0
    for i in range(m):
        v = 0.0 if dead[i] else b[perm[i]]
        bh[i] = v
        xh[i] = v
        bb += v * v
    _solve_in_place(m, Lp, Li, Lx, Dinv, xh)
    rr = _residual_in_place(m, Ap, Ai, Ax, bh, xh, rh)
    tol2 = tol * tol * bb
    for _ in range(refinements):
        if rr <= tol2:
            break
        _solve_in_place(m, Lp, Li, Lx, Dinv, rh)
        for i in range(m):
            xh[i] += rh[i]
        before = rr
        rr = _residual_in_place(m, Ap, Ai, Ax, bh, xh, rh)
        if rr > 0.25 * before:  # at the round-off of an ill-conditioned A (a long chain): no further gain
            break
    for i in range(m):
        x[perm[i]] = xh[i]
    return np.sqrt(rr), np.sqrt(bb)
