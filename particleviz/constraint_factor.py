"""The direct solve of ``J W J^T lam = b`` for :class:`particleviz.constraints.ConstraintSolver`: a sparse
``L D L^T`` whose order and pattern are analysed once per topology (:mod:`particleviz.kernels.ldlt`).

The topology is which rows touch which free particles. For it, once: the terms of every entry of
``J W J^T`` (two rows sharing a particle), a fill-reducing order (approximate minimum degree, then
postordered along its elimination tree), the pattern of ``L`` and, where the work per nonzero is high
enough (:data:`SUPERNODAL_SWITCH`: cloths, not chains or trees), its relaxed supernodes. Then each new
``J`` (or new masses) costs an assembly and a numeric factorisation, compiled and linear in the
nonzeros of ``L``; every solve at the same state reuses them. Measured by stepping (symplectic Euler,
solve and projection, interleaved with the previous code in one session): a moving 71 x 71 cloth of
rods 1.55-1.7x faster in supernodes than column by column, a 224 x 224 one 2-2.3x.
"""

from __future__ import annotations

import numpy as np

from . import kernels

#: CHOLMOD's relaxed supernodes: merge into the parent when the merged width is at most the first of a pair
#: and the explicit zeros at most the second share of the merged panel
RELAX = ((4, 1.0), (16, 0.8), (48, 0.1), (1 << 62, 0.05))

#: supernodes when the factorisation's work per nonzero of L (sum of squared column counts over nnz(L)) is at
#: least this, else column by column (CHOLMOD makes the same switch at 40; measured here on a symplectic-Euler
#: step: chains (1.0) and trees (1.8) 10-20 % faster by columns, wavy cloths of rods faster in supernodes
#: from 112 rods (7.8, 30 %) to 9,940 (40, 20 % in that run; 1.5x against the columns code alone))
SUPERNODAL_SWITCH = 4.0

#: a direct solve is refined (``x += A^-1 (b - A x)``) up to this many times towards the tolerance
REFINEMENTS = 2


class Singular(ArithmeticError):
    """``J W J^T`` has a pivot that is not positive: singular (or not positive definite)."""

    def __init__(self, row: int) -> None:
        super().__init__(f"J W J^T is singular at row {row}")
        self.row = row


def _terms(idx: np.ndarray, free: np.ndarray, m: int) -> tuple[np.ndarray, ...]:
    """``(r, kr, s, ks, p)``, one per pair of incidences ``r <= s`` (rows ``r``, ``s`` on slots
    ``kr``, ``ks`` of free particle ``p``, a row with itself included)."""
    rows, slots = np.nonzero(idx[:m] >= 0)
    parts = idx[rows, slots]
    keep = free[parts] != 0.0
    rows, slots, parts = rows[keep], slots[keep], parts[keep]
    order = np.lexsort((rows, parts))
    rows, slots, parts = rows[order], slots[order], parts[order]
    starts = np.flatnonzero(np.r_[True, parts[1:] != parts[:-1]]) if parts.size else np.zeros(0, np.int64)
    counts = np.diff(np.r_[starts, parts.size])
    out: list[list[np.ndarray]] = [[], [], [], [], []]
    for d in np.unique(counts):
        first = starts[counts == d]
        a, b = np.triu_indices(int(d))
        ia = (first[:, None] + a[None, :]).ravel()
        ib = (first[:, None] + b[None, :]).ravel()
        for k, part in enumerate((rows[ia], slots[ia], rows[ib], slots[ib], parts[ia])):
            out[k].append(part)
    return tuple(np.concatenate(o).astype(np.int64) if o else np.zeros(0, np.int64) for o in out)


def _order(r: np.ndarray, s: np.ndarray, m: int) -> np.ndarray:
    """``(m,)`` the position of every row in a fill-reducing order of the pattern ``(r, s)``: SuiteSparse's
    approximate minimum degree (AMD, as shipped in ``qdldl``), taken from one factorisation of a
    diagonally dominant matrix with that pattern (the order depends on the pattern only). Measured on
    a moving 71 x 71 cloth of rods (9,940 rows): 180k nonzeros in ``L`` against 295k with SuperLU's
    multiple minimum degree, and a factorisation 2.6x faster."""
    import qdldl
    from scipy.sparse import coo_matrix

    off = r != s
    degree = np.bincount(np.r_[r[off], s[off]], minlength=m).astype(np.float64)
    rr = np.r_[r[off], s[off], np.arange(m)]
    cc = np.r_[s[off], r[off], np.arange(m)]
    vals = np.r_[-np.ones(2 * int(off.sum())), degree + 1.0]
    A = coo_matrix((vals, (rr, cc)), shape=(m, m)).tocsc()
    position_to_row = np.asarray(qdldl.Solver(A).factors()[2], dtype=np.int64)
    return np.ascontiguousarray(np.argsort(position_to_row).astype(np.int64))


class RowFactor:
    """``J W J^T`` for rows ``0..m`` factored as ``P A P^T = L D L^T``, kept while ``J``, ``idx`` (bit for
    bit) and the masses are the ones it was made from; the analysis is kept while the topology is.

    ``factorisations`` and ``analyses`` count the numeric factorisations and the topologies analysed.
    """

    def __init__(self) -> None:
        self._J: np.ndarray | None = None
        self._idx: np.ndarray | None = None
        self._w: np.ndarray | None = None
        self._w_token: object = None
        self._version: tuple | None = None
        self._topology: tuple | None = None
        self._tokens: set[tuple] = set()
        self.factorisations = 0
        self.analyses = 0
        self.m = 0

    def _analyse(self, idx: np.ndarray, free: np.ndarray, m: int) -> None:
        r, kr, s, ks, p = _terms(idx, free, m)
        pos = _order(r, s, m) if m > 1 else np.zeros(m, np.int64)
        iw = np.zeros((4, m), np.int64)
        counts = np.zeros(m, np.int64)
        self.parent = np.zeros(m, np.int64)
        self._pattern(pos, r, s, m, counts, iw[0])
        # the same order postordered along its elimination tree: the same L, its supernodes contiguous
        kernels.ldlt_postorder(m, self.parent, iw[0], iw[1], iw[2], iw[3])
        pos = np.ascontiguousarray(iw[3][pos])
        live, key = self._pattern(pos, r, s, m, counts, iw[0])
        self.terms = (r, kr, s, ks, p, np.searchsorted(live, key).astype(np.int64))
        has = np.zeros(m, bool)
        has[r[r == s]] = True  # rows with a free particle
        dead_rows = np.flatnonzero(~has)
        self.dead_pos = np.ascontiguousarray(~has[np.argsort(pos)])
        self.dead_e = np.searchsorted(live, pos[dead_rows] * (m + 1)).astype(np.int64)
        self.perm = np.ascontiguousarray(np.argsort(pos).astype(np.int64))  # position -> row
        self.Lp = np.zeros(m + 1, np.int64)
        np.cumsum(counts, out=self.Lp[1:])
        nnz = int(self.Lp[-1])
        self.supernodal = float(np.dot(counts, counts)) >= SUPERNODAL_SWITCH * max(nnz, 1)
        if self.supernodal:
            Li = np.zeros(nnz, np.int64)
            kernels.ldlt_pattern(m, self.Ap, self.Ai, self.parent, self.Lp, Li, iw[0], iw[1], iw[2])
            self._supernodes(m, counts, Li, live // m)
        else:  # compressed columns, in the slots the solve shares (Rp, Ri, Lx)
            self.Rp, self.Ri, self.Lx = self.Lp, np.zeros(nnz, np.int64), np.zeros(nnz)
            self.ns, self.first, self.Xp = 0, np.zeros(1, np.int64), np.zeros(1, np.int64)
            self._iwork = np.zeros((4, m), np.int64)
        self.Ax = np.zeros(self.Ai.shape[0])
        self.D, self.Dinv = np.zeros(m), np.zeros(m)
        self._fwork = np.zeros((4, m))
        self.m = m
        self.analyses += 1

    def _pattern(self, pos: np.ndarray, r: np.ndarray, s: np.ndarray, m: int, counts: np.ndarray,
                 work: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The upper triangle's pattern ``Ap``, ``Ai`` of ``P A P^T`` for the order ``pos`` (row -> place),
        its elimination tree ``parent`` and ``L``'s nonzeros per column ``counts``; returns the sorted
        entry keys ``live`` and the key of every term pair."""
        i, j = pos[r], pos[s]
        lo, hi = np.minimum(i, j), np.maximum(i, j)
        # entries in column-major order of the permuted upper triangle (the diagonal is last in its column)
        key = hi * m + lo
        live = np.unique(np.r_[key, np.arange(m) * (m + 1)])  # every diagonal, even of a dead row
        self.Ai = np.ascontiguousarray(live % m)
        self.Ap = np.ascontiguousarray(np.searchsorted(live // m, np.arange(m + 1)).astype(np.int64))
        kernels.ldlt_etree(m, self.Ap, self.Ai, self.parent, counts, work)
        return live, key

    def _supernodes(self, m: int, counts: np.ndarray, Li: np.ndarray, cols: np.ndarray) -> None:
        """Group the columns of ``L`` into supernodes and lay out their panels (see
        :func:`kernels.ldlt_factor`); ``cols`` ``(nnz,)`` the column of each stored entry of ``A``.

        Fundamental supernodes first (a column whose pattern is its parent's plus the parent itself joins
        the parent's), then relaxed as CHOLMOD does: a supernode merges into its parent when they are
        adjacent and the explicit zeros that adds stay below :data:`RELAX` of the merged panel."""
        parent = self.parent
        joins = np.zeros(m, bool)
        joins[1:] = (parent[:-1] == np.arange(1, m)) & (counts[1:] == counts[:-1] - 1)
        first = np.r_[np.flatnonzero(~joins), m]
        first = self._relaxed(first, counts)
        ns = first.size - 1
        self.first = np.ascontiguousarray(first.astype(np.int64))
        self.super_of = np.ascontiguousarray(np.repeat(np.arange(ns), np.diff(first)).astype(np.int64))
        width = np.diff(self.first)
        last = self.first[1:] - 1
        below = counts[last]
        # row lists: a supernode's own columns, then the rows below its last column (ascending)
        starts = self.Lp[last]
        pieces = np.repeat(starts - np.r_[0, np.cumsum(below)[:-1]], below) + np.arange(int(below.sum()))
        sup = np.r_[self.super_of, np.repeat(np.arange(ns), below)]
        rows = np.r_[np.arange(m), Li[pieces]]
        order = np.lexsort((rows, sup))
        self.Ri = np.ascontiguousarray(rows[order].astype(np.int64))
        nr = width + below
        self.Rp = np.zeros(ns + 1, np.int64)
        np.cumsum(nr, out=self.Rp[1:])
        self.Xp = np.zeros(ns + 1, np.int64)
        np.cumsum(nr * width, out=self.Xp[1:])
        self.Lx = np.zeros(int(self.Xp[-1]))
        # where each stored entry of A (row lo <= column hi of the upper triangle) goes: L's column lo,
        # row hi
        lo, hi = self.Ai, cols
        s = self.super_of[lo]
        keys = sup[order] * m + self.Ri
        place = np.searchsorted(keys, s * m + hi) - self.Rp[s]
        self.to_panel = np.ascontiguousarray((self.Xp[s] + (lo - self.first[s]) * nr[s] + place)
                                             .astype(np.int64))
        self.ns = ns
        self._C = np.zeros(4 * int(nr.max()))  # (four columns of an update at once)
        # the updates' order and the rows' places, for every numeric factorisation of this topology
        iw, relpos = np.zeros((3, ns), np.int64), np.zeros(m, np.int64)
        self.starts = np.zeros(ns + 1, np.int64)
        tree = (ns, self.first, self.Rp, self.Ri, self.super_of, iw[0], iw[1], iw[2], relpos, self.starts)
        none = np.zeros(0, np.int64)
        pairs, nrel = kernels.ldlt_schedule(*tree, none, none, none, none, none, True)
        self.pair_d, self.pair_p1, self.pair_p2, self.rel_at = (np.zeros(int(pairs), np.int64)
                                                                for _ in range(4))
        self.rel = np.zeros(int(nrel), np.int64)
        kernels.ldlt_schedule(*tree, self.pair_d, self.pair_p1, self.pair_p2, self.rel_at, self.rel, False)

    def _relaxed(self, first: np.ndarray, counts: np.ndarray) -> np.ndarray:
        """The column starts ``first`` ``(ns + 1,)`` of fundamental supernodes merged into their parents
        (top down, so a merged parent can take its next child) where :data:`RELAX` allows."""
        ns = first.size - 1
        last = first[1:] - 1
        top = self.parent[last]
        up = np.where(top >= 0, np.searchsorted(first, top, side="right") - 1, -1)
        width = np.diff(first).tolist()
        below = counts[last].tolist()
        exact = np.add.reduceat(counts + 1, first[:-1]).tolist() if ns else []
        keep = [True] * ns
        for j in range(ns - 2, -1, -1):
            if up[j] != j + 1:
                continue
            t = j + 1  # a head: merges only ever extend the group above downwards
            c = width[j] + width[t]
            panel = c * (c + below[t]) - c * (c - 1) // 2
            zeros = panel - exact[j] - exact[t]
            if any(c <= cols and zeros <= share * panel for cols, share in RELAX):
                width[j], below[j], exact[j] = c, below[t], exact[j] + exact[t]
                keep[t] = False
        return first[np.r_[np.flatnonzero(keep), ns]]

    @property
    def nnz_L(self) -> int:
        """Nonzeros of ``L`` below the diagonal (the fill-in measure)."""
        return int(self.Lp[-1]) if self.m else 0

    def matrix(self, J: np.ndarray, idx: np.ndarray, w: np.ndarray, m: int, key: tuple,
               token: tuple | None = None, weights_token: object = None) -> RowFactor:
        """The factored matrix for rows ``0..m`` (``w``: ``(capacity,)`` W's diagonal, 0 when fixed; ``key``
        changes whenever the particles or which are fixed do). ``token``: the caller's name for the
        contents of ``J`` and ``idx`` (a new one whenever it writes them): a token seen with the current
        factorisation skips comparing them; ``weights_token`` likewise for ``w``. Raises
        :class:`Singular`."""
        Jm, im = J[:m], idx[:m]
        topology = (key, m)
        same_w = self._w is not None and ((weights_token is not None and weights_token == self._w_token)
                                          or np.array_equal(self._w, w))
        if self._J is not None and self._idx is not None and same_w and self._version == topology:
            if token is not None and token in self._tokens:
                return self
            if self._J.shape == Jm.shape and np.array_equal(self._idx, im) and np.array_equal(self._J, Jm):
                if token is not None:
                    self._tokens.add(token)
                return self
        if topology != self._topology or self._idx is None or not np.array_equal(self._idx, im):
            self._analyse(im, (w > 0.0).astype(np.float64), m)
            self._topology = topology
        r, kr, s, ks, p, e = self.terms
        kernels.ldlt_assemble(J, idx, w, r, kr, s, ks, p, e, self.dead_e, self.Ax)
        if self.supernodal:
            bad = kernels.ldlt_factor(self.ns, self.first, self.Rp, self.Xp, self.Lx, self.Ax, self.to_panel,
                                      self.D, self.Dinv, self.starts, self.pair_d, self.pair_p1, self.pair_p2,
                                      self.rel_at, self.rel, self._C)
        else:
            iw = self._iwork
            bad = kernels.ldlt_factor_columns(m, self.Ap, self.Ai, self.Ax, self.parent, self.Lp, self.Ri,
                                              self.Lx, self.Dinv, iw[0], iw[1], iw[2], iw[3], self._fwork[0])
        if bad >= 0:
            self._J = None
            raise Singular(int(self.perm[bad]))
        self._J, self._idx, self._w, self._version = Jm.copy(), im.copy(), w.copy(), (key, m)
        self._w_token = weights_token
        self._tokens = {token} if token is not None else set()
        self.factorisations += 1
        return self

    def solve(self, b: np.ndarray, out: np.ndarray, tol: float, refine: bool = True) -> tuple[float, float]:
        """``out = (J W J^T)^-1 b`` (rows on fixed particles only: 0), refined up to :data:`REFINEMENTS`
        times towards the relative residual ``tol``; returns ``(|b - A out|, |b|)``. With ``refine``
        False the solve alone, for an iteration that corrects its own error (a Newton step): the residual
        is not formed (a pass over A) and comes back as -1."""
        solve = kernels.ldlt_solve_panels if self.supernodal else kernels.ldlt_solve_columns
        res, nb = solve(self.m, self.perm, self.dead_pos, self.ns, self.first, self.Rp, self.Ri, self.Xp,
                        self.Lx, self.Dinv, self.Ap, self.Ai, self.Ax, b, out, tol,
                        REFINEMENTS if refine else -1, self._fwork)
        return float(res), float(nb)

    def forget(self) -> None:
        """Drop the numeric factorisation (the next :meth:`matrix` makes it again)."""
        self._J = None
        self._tokens = set()
