"""Sparse LDL^T of ``A = J W J^T`` for the constraint solve. Called by
:class:`particleviz.constraints.ConstraintSolver` (its direct method).

The pattern of ``A`` (rows that share a free particle), its fill-reducing order, the pattern of ``L`` and
its supernodes depend only on the topology (which rows touch which particles, which particles are
fixed), so they are made once per topology (:func:`ldlt_etree`, :func:`ldlt_pattern`); every change of
``J`` or the masses then costs one assembly (:func:`ldlt_assemble`) and one numeric factorisation
(:func:`ldlt_factor`, left-looking and supernodal as in CHOLMOD: Chen, Davis, Hager, Rajamanickam,
ACM TOMS 35(3), 2008), linear in the nonzeros of ``L``. The columns of ``L`` that share one row pattern
(a supernode: most of the work on a cloth is in the separators, 16 to 40 columns wide) are one dense
panel, so the inner loops run over contiguous values with no index per entry. A chain's ``A`` is
tridiagonal and a tree's is chordal, so a minimum-degree order leaves no fill and the whole solve is
linear time.

Matrices are stored as the upper triangle of the permuted ``P A P^T`` in compressed columns
(``Ap`` ``(m + 1,)``, ``Ai`` ``(nnz,)`` row indices, ``Ax`` ``(nnz,)`` values, the diagonal last in each
column); ``L`` is unit lower triangular and ``D`` its diagonal. All loops are serial: the same bits for any
thread count.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from ._compile import _JIT, copy_function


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
def ldlt_postorder(m, parent, head, sibling, stack, rank):
    """``rank`` ``(m,)``: every node's place in a postorder of the elimination tree ``parent`` (children
    in ascending order, each subtree contiguous and just before its root). Reordering by it keeps the
    fill of ``L`` and makes a supernode's columns, and a parent's last child, adjacent."""
    for j in range(m):
        head[j] = -1
    for j in range(m - 1, -1, -1):
        p = parent[j]
        if p != -1:
            sibling[j] = head[p]
            head[p] = j
    k = 0
    for j in range(m):
        if parent[j] != -1:
            continue
        top = 0
        stack[0] = j
        while top >= 0:
            p = stack[top]
            c = head[p]
            if c == -1:
                top -= 1
                rank[p] = k
                k += 1
            else:
                head[p] = sibling[c]
                top += 1
                stack[top] = c


@njit(**_JIT)
def ldlt_pattern(m, Ap, Ai, parent, Lp, Li, marks, stack, next_free):
    """The row indices ``Li`` of ``L`` (ascending in each column; ``Lp`` the column starts
    :func:`ldlt_etree` counted): row ``k`` of ``L`` is the part of the elimination tree reached from the
    entries of ``A``'s column ``k``."""
    for i in range(m):
        marks[i] = -1
        next_free[i] = Lp[i]
    for k in range(m):
        marks[k] = k
        for p in range(Ap[k], Ap[k + 1]):
            i = Ai[p]
            ns = 0
            while i != k and marks[i] != k:
                marks[i] = k
                stack[ns] = i
                ns += 1
                i = parent[i]
            for q in range(ns):
                c = stack[q]
                Li[next_free[c]] = k
                next_free[c] += 1


@njit(**_JIT)
def _columns_into(Lx, out, n, src, stride, count, D, d0, sign, scaled):
    """``out[:n] = sign * sum_k c_k Lx[src + k stride:][:n]`` for ``k < count`` (``sign`` 0: the sum
    replaces ``out``; -1: it is subtracted from it), the block product of an update or a solve: with
    ``scaled`` ``c_k = Lx[src + k stride] D[d0 + k]`` (each column's first entry times its pivot), else
    ``c_k = D[d0 + k]``. Four columns a pass, so ``out`` is loaded and stored once per four, over views
    from 0 (numba then drops its negative-index wraparound and the loop vectorises)."""
    if sign == 0:
        for i in range(n):
            out[i] = 0.0
        sign = 1.0
    k = 0
    while k + 4 <= count:
        o = src + k * stride
        c0 = sign * D[d0 + k]
        c1 = sign * D[d0 + k + 1]
        c2 = sign * D[d0 + k + 2]
        c3 = sign * D[d0 + k + 3]
        if scaled:
            c0, c1, c2, c3 = c0 * Lx[o], c1 * Lx[o + stride], c2 * Lx[o + 2 * stride], c3 * Lx[o + 3 * stride]
        l0 = Lx[o:o + n]
        l1 = Lx[o + stride:o + stride + n]
        l2 = Lx[o + 2 * stride:o + 2 * stride + n]
        l3 = Lx[o + 3 * stride:o + 3 * stride + n]
        for i in range(n):
            out[i] += l0[i] * c0 + l1[i] * c1 + l2[i] * c2 + l3[i] * c3
        k += 4
    while k < count:
        o = src + k * stride
        c0 = sign * D[d0 + k] * (Lx[o] if scaled else 1.0)
        if c0 != 0.0:
            l0 = Lx[o:o + n]
            for i in range(n):
                out[i] += l0[i] * c0
        k += 1


@njit(**_JIT)
def _columns_into4(Lx, out, n, src, stride, count, D, d0, sign, ostride):
    """Four columns of :func:`_columns_into` (``scaled``) at once: ``out[t ostride:][:n]`` for ``t < 4``
    gets the product whose coefficients are row ``src + t`` of the ``count`` columns (the rows below
    start at ``src`` for all four: column ``t``'s first ``t`` entries lie above its diagonal). Each entry
    takes the same operations in the same order as in :func:`_columns_into`, so the same bits, but the
    four source columns are loaded once per four target columns (a factorisation moves half the data)."""
    o0 = out[0:n]
    o1 = out[ostride:ostride + n]
    o2 = out[2 * ostride:2 * ostride + n]
    o3 = out[3 * ostride:3 * ostride + n]
    if sign == 0:
        for i in range(n):
            o0[i] = 0.0
            o1[i] = 0.0
            o2[i] = 0.0
            o3[i] = 0.0
        sign = 1.0
    k = 0
    while k + 4 <= count:
        o = src + k * stride
        p = o + stride
        q = p + stride
        r = q + stride
        e0 = sign * D[d0 + k]
        e1 = sign * D[d0 + k + 1]
        e2 = sign * D[d0 + k + 2]
        e3 = sign * D[d0 + k + 3]
        a00, a01, a02, a03 = e0 * Lx[o], e0 * Lx[o + 1], e0 * Lx[o + 2], e0 * Lx[o + 3]
        a10, a11, a12, a13 = e1 * Lx[p], e1 * Lx[p + 1], e1 * Lx[p + 2], e1 * Lx[p + 3]
        a20, a21, a22, a23 = e2 * Lx[q], e2 * Lx[q + 1], e2 * Lx[q + 2], e2 * Lx[q + 3]
        a30, a31, a32, a33 = e3 * Lx[r], e3 * Lx[r + 1], e3 * Lx[r + 2], e3 * Lx[r + 3]
        l0 = Lx[o:o + n]
        l1 = Lx[p:p + n]
        l2 = Lx[q:q + n]
        l3 = Lx[r:r + n]
        for i in range(n):
            x0 = l0[i]
            x1 = l1[i]
            x2 = l2[i]
            x3 = l3[i]
            o0[i] += x0 * a00 + x1 * a10 + x2 * a20 + x3 * a30
            o1[i] += x0 * a01 + x1 * a11 + x2 * a21 + x3 * a31
            o2[i] += x0 * a02 + x1 * a12 + x2 * a22 + x3 * a32
            o3[i] += x0 * a03 + x1 * a13 + x2 * a23 + x3 * a33
        k += 4
    while k < count:  # (as _columns_into's last columns: a zero coefficient adds nothing)
        o = src + k * stride
        e = sign * D[d0 + k]
        l0 = Lx[o:o + n]
        for t in range(4):
            c = e * Lx[o + t]
            if c != 0.0:
                ot = out[t * ostride:t * ostride + n]
                for i in range(n):
                    ot[i] += l0[i] * c
        k += 1


@njit(**_JIT)
def ldlt_schedule(ns, first, Rp, Ri, super_of, head, link, pos, relpos, starts, pair_d, pair_p1, pair_p2,
                  rel_at, rel, count_only):
    """The updates of the left-looking supernodal factorisation, in its order (symbolic: made once per
    topology): for each supernode ``s`` the pairs ``starts[s]..starts[s + 1]``, each a supernode
    ``d`` below it in the elimination tree whose rows ``pair_p1[q]..pair_p2[q]`` (of d's row list) are
    columns of ``s``; ``rel[rel_at[q]:]`` holds the place in ``s``'s row list of each of d's rows from
    ``pair_p1[q]`` on. Each ``s`` finds its pairs on a linked list (``head``, ``link``; ``pos[d]`` the
    first row of ``d`` not yet used; ``relpos`` ``(m,)`` a row's place in the current row list), as
    CHOLMOD does. With ``count_only`` nothing but ``starts`` is written; returns ``(pairs, rel entries)``."""
    for s in range(ns):
        head[s] = -1
    q = 0
    nrel = 0
    for s in range(ns):
        last = first[s + 1]
        r0 = Rp[s]
        nr = Rp[s + 1] - r0
        if not count_only:
            for i in range(nr):
                relpos[Ri[r0 + i]] = i
        starts[s] = q
        d = head[s]
        while d != -1:
            after = link[d]
            rd0 = Rp[d]
            nrd = Rp[d + 1] - rd0
            p1 = pos[d]
            p2 = p1
            while p2 < nrd and Ri[rd0 + p2] < last:
                p2 += 1
            if not count_only:
                pair_d[q] = d
                pair_p1[q] = p1
                pair_p2[q] = p2
                rel_at[q] = nrel
                for ii in range(nrd - p1):
                    rel[nrel + ii] = relpos[Ri[rd0 + p1 + ii]]
            q += 1
            nrel += nrd - p1
            pos[d] = p2
            if p2 < nrd:
                t = super_of[Ri[rd0 + p2]]
                link[d] = head[t]
                head[t] = d
            d = after
        if nr > last - first[s]:
            pos[s] = last - first[s]
            t = super_of[Ri[r0 + last - first[s]]]
            link[s] = head[t]
            head[t] = s
    starts[ns] = q
    return q, nrel


@njit(**_JIT)
def ldlt_factor(ns, first, Rp, Xp, Lx, Ax, to_panel, D, Dinv, starts, pair_d, pair_p1, pair_p2, rel_at, rel,
                C):
    """The numeric ``L D L^T`` (left-looking, supernodal): supernode ``s`` is the columns
    ``first[s]..first[s + 1]`` of ``L``, which share a row list (``Rp[s]``: its start; its own columns
    first); its values are a dense column-major panel at ``Lx[Xp[s]:]``, one column per column of ``L``
    and one row per entry of the row list. ``A``'s entry ``e`` goes to ``Lx[to_panel[e]]``.

    Each supernode takes the updates :func:`ldlt_schedule` lists for it, four columns at a time into
    ``C`` ``(>= 4 x the longest row list,)`` and subtracted at the rows' places the schedule holds; then
    its panel is factored dense, in blocks of four columns. Blocked or not, every entry takes the same
    operations in the same order (:func:`_columns_into4`), so the same bits. ``D`` and its inverse
    ``Dinv`` ``(m,)``.
    Returns -1 on success, else the (permuted) column whose pivot is not positive: ``A`` is singular or
    not positive definite there."""
    for e in range(Lx.shape[0]):
        Lx[e] = 0.0
    for e in range(Ax.shape[0]):
        Lx[to_panel[e]] = Ax[e]
    quarter = C.shape[0] // 4
    for s in range(ns):
        f, last = first[s], first[s + 1]
        w = last - f
        nr = Rp[s + 1] - Rp[s]
        base = Xp[s]
        for q in range(starts[s], starts[s + 1]):
            d = pair_d[q]
            fd = first[d]
            wd = first[d + 1] - fd
            nrd = Rp[d + 1] - Rp[d]
            bd = Xp[d]
            p1 = pair_p1[q]
            ncol = pair_p2[q] - p1
            nrow = nrd - p1
            places = rel[rel_at[q]:rel_at[q] + nrow]
            # column jj of the update (rows ii >= jj of d from p1): sum_k L[ii, k] D[k] L[jj, k] over d's
            # columns k, into C, then subtracted from s's column at those rows' places; four columns at
            # once (C's four parts a quarter of it apart), then one at a time
            jj = 0
            while jj + 4 <= ncol:
                n = nrow - jj
                _columns_into4(Lx, C, n, bd + p1 + jj, nrd, wd, D, fd, 0.0, quarter)
                for t in range(4):
                    tb = base + places[jj + t] * nr  # (the rows of s's own columns are those, in order)
                    rv = places[jj + t:nrow]
                    ct = C[t * quarter + t:t * quarter + n]
                    for ii in range(n - t):
                        Lx[tb + rv[ii]] -= ct[ii]
                jj += 4
            while jj < ncol:
                n = nrow - jj
                _columns_into(Lx, C, n, bd + p1 + jj, nrd, wd, D, fd, 0.0, True)
                tb = base + places[jj] * nr
                rv = places[jj:nrow]
                for ii in range(n):
                    Lx[tb + rv[ii]] -= C[ii]
                jj += 1
        block = -4  # the panel itself, dense and left-looking: column j from columns k < j
        for j in range(w):
            n = nr - j
            cj = base + j * nr + j
            target = Lx[cj:cj + n]
            if j % 4 == 0 and 0 < j and j + 4 <= w:
                # columns j..j+3 from the columns k < j at once (the block also writes the six entries
                # above its diagonals, which are put back), then each from those of the four before it
                u1, u2, u3 = Lx[cj + nr], Lx[cj + 2 * nr], Lx[cj + 2 * nr + 1]
                u4, u5, u6 = Lx[cj + 3 * nr], Lx[cj + 3 * nr + 1], Lx[cj + 3 * nr + 2]
                _columns_into4(Lx, Lx[cj:], n, base + j, nr, j, D, f, -1.0, nr)
                Lx[cj + nr], Lx[cj + 2 * nr], Lx[cj + 2 * nr + 1] = u1, u2, u3
                Lx[cj + 3 * nr], Lx[cj + 3 * nr + 1], Lx[cj + 3 * nr + 2] = u4, u5, u6
                block = j
            if j < block + 4:
                if j > block:
                    _columns_into(Lx, target, n, base + block * nr + j, nr, j - block, D, f + block, -1.0,
                                  True)
            else:
                _columns_into(Lx, target, n, base + j, nr, j, D, f, -1.0, True)
            dj = target[0]
            if not dj > 0.0:
                return f + j
            inv = 1.0 / dj
            D[f + j] = dj
            Dinv[f + j] = inv
            for i in range(1, n):
                target[i] *= inv
    return -1


@njit(**_JIT)
def _columns_dot_minus(Lx, vec, n, src, stride, count, out):
    """``out[k] -= Lx[src + k stride:][:n] . vec[:n]`` for ``k < count``: the transposed block product
    of a solve, four columns a pass (four running sums; ``vec`` loaded once per four)."""
    k = 0
    while k + 4 <= count:
        o = src + k * stride
        s0 = s1 = s2 = s3 = 0.0
        l0 = Lx[o:o + n]
        l1 = Lx[o + stride:o + stride + n]
        l2 = Lx[o + 2 * stride:o + 2 * stride + n]
        l3 = Lx[o + 3 * stride:o + 3 * stride + n]
        for i in range(n):
            b = vec[i]
            s0 += l0[i] * b
            s1 += l1[i] * b
            s2 += l2[i] * b
            s3 += l3[i] * b
        out[k] -= s0
        out[k + 1] -= s1
        out[k + 2] -= s2
        out[k + 3] -= s3
        k += 4
    while k < count:
        o = src + k * stride
        s0 = 0.0
        l0 = Lx[o:o + n]
        for i in range(n):
            s0 += l0[i] * vec[i]
        out[k] -= s0
        k += 1


@njit(**_JIT)
def _solve_in_place(ns, first, Rp, Ri, Xp, Lx, Dinv, x, below):
    """``x = (L D L^T)^-1 x`` in the permuted order (``L`` as :func:`ldlt_factor` stores it). Per
    supernode: its triangular block, then the rows below it as one dense product through ``below``
    ``(>= the longest row list,)`` (one indexed access per row, not per entry; four columns a pass)."""
    for s in range(ns):
        f, w = first[s], first[s + 1] - first[s]
        r0, nr, base = Rp[s], Rp[s + 1] - Rp[s], Xp[s]
        nb = nr - w
        if w == 1:  # a lone column (half the supernodes of a cloth): its entries straight into the rows
            xk = x[f]
            if xk != 0.0:
                col = Lx[base + 1:base + nr]
                rows = Ri[r0 + 1:r0 + nr]
                for i in range(nb):
                    x[rows[i]] -= col[i] * xk
            continue
        xb = x[f:f + w]
        for k in range(w):
            xk = xb[k]
            if xk != 0.0:
                block = Lx[base + k * nr + k + 1:base + k * nr + w]
                for i in range(w - k - 1):
                    xb[k + 1 + i] -= block[i] * xk
        if nb == 0:
            continue
        _columns_into(Lx, below, nb, base + w, nr, w, x, f, 0.0, False)
        rows = Ri[r0 + w:r0 + nr]
        for i in range(nb):
            x[rows[i]] -= below[i]
    for i in range(x.shape[0]):
        x[i] *= Dinv[i]
    for s in range(ns - 1, -1, -1):
        f, w = first[s], first[s + 1] - first[s]
        r0, nr, base = Rp[s], Rp[s + 1] - Rp[s], Xp[s]
        nb = nr - w
        if w == 1:
            col = Lx[base + 1:base + nr]
            rows = Ri[r0 + 1:r0 + nr]
            sm = 0.0  # (summed first, then subtracted: the bits of the general path)
            for i in range(nb):
                sm += col[i] * x[rows[i]]
            x[f] -= sm
            continue
        xb = x[f:f + w]
        if nb > 0:
            rows = Ri[r0 + w:r0 + nr]
            for i in range(nb):
                below[i] = x[rows[i]]
            _columns_dot_minus(Lx, below, nb, base + w, nr, w, xb)
        for k in range(w - 1, -1, -1):
            sm = xb[k]
            block = Lx[base + k * nr + k + 1:base + k * nr + w]
            for i in range(w - k - 1):
                sm -= block[i] * xb[k + 1 + i]
            xb[k] = sm


@njit(**_JIT)
def ldlt_factor_columns(m, Ap, Ai, Ax, parent, Lp, Li, Lx, Dinv, marks, y_idx, stack, next_free, y):
    """The numeric ``L D L^T`` column by column (the up-looking algorithm of QDLDL: Stellato, Goulart,
    Banjac et al., OSQP), ``L`` in compressed columns (``Lp`` the column starts :func:`ldlt_etree`
    counted, ``Li``, ``Lx``); ``D`` kept as its inverse ``Dinv``. For patterns whose supernodes are a
    few columns wide (chains, trees), where it is 2-4x faster than :func:`ldlt_factor`.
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
def _solve_columns(m, Lp, Li, Lx, Dinv, x):
    """``x = (L D L^T)^-1 x`` in the permuted order, ``L`` as :func:`ldlt_factor_columns` stores it."""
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
    """``r = b - A x`` (permuted order, ``A`` as its upper triangle, each column's diagonal last); returns
    ``|r|^2``."""
    for i in range(m):
        r[i] = b[i]
    for j in range(m):  # the diagonal is the last entry of its column
        xj = x[j]
        d = Ap[j + 1] - 1
        s = 0.0
        for p in range(Ap[j], d):
            i = Ai[p]
            a = Ax[p]
            s += a * x[i]
            r[i] -= a * xj
        r[j] -= s + Ax[d] * xj
    rr = 0.0
    for i in range(m):
        rr += r[i] * r[i]
    return rr


@njit(**_JIT)
def _solve_columns_inverse(ns, first, Rp, Ri, Xp, Lx, Dinv, x, below):
    """:func:`_solve_columns` called as :func:`_solve_in_place` is (``Rp``, ``Ri``: ``L``'s column
    starts and rows)."""
    _solve_columns(x.shape[0], Rp, Ri, Lx, Dinv, x)


#: the inverse a variant of :func:`_refined_solve` applies (bound per variant, see :func:`_variant`)
_INVERSE: Any = None


def _refined_solve(m, perm, dead, ns, first, Rp, Ri, Xp, Lx, Dinv, Ap, Ai, Ax, b, x, tol, refinements, work):
    """``x = A^-1 b`` for ``P A P^T = L D L^T``, refined (``x += A^-1 (b - A x)``) up to ``refinements``
    times until ``|b - A x| <= tol |b|`` or a refinement no longer halves the residual (``refinements``
    < 0: the solve alone, its residual not formed, returned as -1). ``perm[i]``: the
    row of ``A`` at position ``i``; rows with ``dead[i]`` get 0. ``L`` is in supernodes as
    :func:`ldlt_factor` stores it (:data:`ldlt_solve_panels`) or in compressed columns as
    :func:`ldlt_factor_columns` does (:data:`ldlt_solve_columns`: ``Rp``, ``Ri``, ``Lx`` its column
    starts, rows and values; ``ns``, ``first``, ``Xp`` unused). ``work`` ``(4, m)``.
    Returns ``(|b - A x|, |b|)`` (2-norms, dead rows' right-hand sides taken as 0)."""
    bh, xh, rh, below = work[0], work[1], work[2], work[3]
    bb = 0.0
    for i in range(m):
        v = 0.0 if dead[i] else b[perm[i]]
        bh[i] = v
        xh[i] = v
        bb += v * v
    _INVERSE(ns, first, Rp, Ri, Xp, Lx, Dinv, xh[:m], below)
    if refinements < 0:
        for i in range(m):
            x[perm[i]] = xh[i]
        return -1.0, np.sqrt(bb)
    rr = _residual_in_place(m, Ap, Ai, Ax, bh, xh, rh)
    tol2 = tol * tol * bb
    for _ in range(refinements):
        if rr <= tol2:
            break
        _INVERSE(ns, first, Rp, Ri, Xp, Lx, Dinv, rh[:m], below)
        for i in range(m):
            xh[i] += rh[i]
        before = rr
        rr = _residual_in_place(m, Ap, Ai, Ax, bh, xh, rh)
        if rr > 0.25 * before:  # at the round-off of an ill-conditioned A (a long chain): no further gain
            break
    for i in range(m):
        x[perm[i]] = xh[i]
    return np.sqrt(rr), np.sqrt(bb)


def _variant(inverse, suffix: str):
    """:func:`_refined_solve` compiled with ``inverse`` bound, under its own name (numba caches it so): a
    scene compiles only the form of L it uses (the supernodal solve alone took 3.6 s to compile for a
    chain, which never calls it)."""
    return njit(**_JIT)(copy_function(_refined_solve, suffix, {**_refined_solve.__globals__,
                                                               "_INVERSE": inverse}))


ldlt_solve_panels = _variant(_solve_in_place, "_panels")
ldlt_solve_columns = _variant(_solve_columns_inverse, "_columns")
