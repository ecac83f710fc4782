"""The direct solve of ``J W J^T lam = b`` for :class:`particleviz.constraints.ConstraintSolver`: a sparse
``L D L^T`` whose order and pattern are analysed once per topology (:mod:`particleviz.kernels.ldlt`).

The topology is which rows touch which free particles. For it, once: the terms of every entry of
``J W J^T`` (two rows sharing a particle), a fill-reducing order (approximate minimum degree), the
elimination tree and the pattern of ``L``. Then each new ``J`` (or new masses) costs an assembly and
a numeric factorisation, compiled and linear in the nonzeros of ``L``; every solve at the same state
reuses them. Measured (``particleviz bench constraints --only solvers``): a step of a moving 71 x 71
cloth of rods 21 ms against 450-550 ms with SuperLU's factorisation, which this replaced.
"""

from __future__ import annotations

import numpy as np

from . import kernels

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
        self._version: tuple | None = None
        self._topology: tuple | None = None
        self.factorisations = 0
        self.analyses = 0
        self.m = 0

    def _analyse(self, idx: np.ndarray, free: np.ndarray, m: int) -> None:
        r, kr, s, ks, p = _terms(idx, free, m)
        pos = _order(r, s, m) if m > 1 else np.zeros(m, np.int64)
        i, j = pos[r], pos[s]
        lo, hi = np.minimum(i, j), np.maximum(i, j)
        # entries in column-major order of the permuted upper triangle (the diagonal is last in its column)
        key = hi * m + lo
        live = np.unique(np.r_[key, np.arange(m) * (m + 1)])  # every diagonal, even of a dead row
        self.Ai = np.ascontiguousarray(live % m)
        cols = live // m
        self.Ap = np.ascontiguousarray(np.searchsorted(cols, np.arange(m + 1)).astype(np.int64))
        self.terms = (r, kr, s, ks, p, np.searchsorted(live, key).astype(np.int64))
        has = np.zeros(m, bool)
        has[r[r == s]] = True  # rows with a free particle
        dead_rows = np.flatnonzero(~has)
        self.dead_pos = np.ascontiguousarray(~has[np.argsort(pos)])
        self.dead_e = np.searchsorted(live, pos[dead_rows] * (m + 1)).astype(np.int64)
        self.perm = np.ascontiguousarray(np.argsort(pos).astype(np.int64))  # position -> row
        self.parent = np.zeros(m, np.int64)
        counts = np.zeros(m, np.int64)
        nnz = kernels.ldlt_etree(m, self.Ap, self.Ai, self.parent, counts, np.zeros(m, np.int64))
        self.Lp = np.zeros(m + 1, np.int64)
        np.cumsum(counts, out=self.Lp[1:])
        self.Li, self.Lx = np.zeros(nnz, np.int64), np.zeros(nnz)
        self.Ax = np.zeros(self.Ai.shape[0])
        self.Dinv = np.zeros(m)
        self._iwork = np.zeros((4, m), np.int64)
        self._fwork = np.zeros((3, m))
        self.m = m
        self.analyses += 1

    @property
    def nnz_L(self) -> int:
        """Nonzeros of ``L`` below the diagonal (the fill-in measure)."""
        return int(self.Lp[-1]) if self.m else 0

    def matrix(self, J: np.ndarray, idx: np.ndarray, w: np.ndarray, m: int, key: tuple) -> RowFactor:
        """The factored matrix for rows ``0..m`` (``w``: ``(capacity,)`` W's diagonal, 0 when fixed; ``key``
        changes whenever the particles or which are fixed do). Raises :class:`Singular`."""
        Jm, im = J[:m], idx[:m]
        topology = (key, m)
        if (self._J is not None and self._idx is not None and self._version == (key, m)
                and self._J.shape == Jm.shape and np.array_equal(self._idx, im)
                and self._w is not None and np.array_equal(self._J, Jm) and np.array_equal(self._w, w)):
            return self
        if topology != self._topology or self._idx is None or not np.array_equal(self._idx, im):
            self._analyse(im, (w > 0.0).astype(np.float64), m)
            self._topology = topology
        r, kr, s, ks, p, e = self.terms
        kernels.ldlt_assemble(J, idx, w, r, kr, s, ks, p, e, self.dead_e, self.Ax)
        iw, fw = self._iwork, self._fwork
        bad = kernels.ldlt_factor(m, self.Ap, self.Ai, self.Ax, self.parent, self.Lp, self.Li, self.Lx,
                                  self.Dinv, iw[0], iw[1], iw[2], iw[3], fw[0])
        if bad >= 0:
            self._J = None
            raise Singular(int(self.perm[bad]))
        self._J, self._idx, self._w, self._version = Jm.copy(), im.copy(), w.copy(), (key, m)
        self.factorisations += 1
        return self

    def solve(self, b: np.ndarray, out: np.ndarray, tol: float) -> tuple[float, float]:
        """``out = (J W J^T)^-1 b`` (rows on fixed particles only: 0), refined up to :data:`REFINEMENTS`
        times towards the relative residual ``tol``; returns ``(|b - A out|, |b|)``."""
        res, nb = kernels.ldlt_solve(self.m, self.perm, self.dead_pos, self.Lp, self.Li, self.Lx, self.Dinv,
                                     self.Ap, self.Ai, self.Ax, b, out, tol, REFINEMENTS, self._fwork)
        return float(res), float(nb)

    def forget(self) -> None:
        """Drop the numeric factorisation (the next :meth:`matrix` makes it again)."""
        self._J = None
