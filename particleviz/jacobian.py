"""The springs' Jacobian, once: what implicit Euler solves with and what the stability advisor probes.

Every force that offers :meth:`~particleviz.forces.Force.spring_terms` contributes its springs; they are
merged into one set with a per-particle CSR adjacency (cached until the topology changes), and at a
state X the negated Jacobians of Witkin's damped spring are, per spring with unit direction u and
c = max(0, 1 - rest / |dx|),

    K_x = ks [u u^T + c (I - u u^T)]   (stiffness, -df/dx)      K_v = kd u u^T   (damping, -df/dv)

both positive semi-definite. :meth:`SpringJacobian.apply` gives sum_springs (alpha K_x + beta K_v) dw
gathered per particle in a fixed order (deterministic for any thread count).
"""

from __future__ import annotations

import numpy as np

from . import kernels
from .forces import SpringTerms


class SpringJacobian:
    """The merged springs of a system and their Jacobian at a state (see the module docstring).

    Attributes: ``si``, ``sj`` (M,) endpoints; ``ks``, ``kd``, ``rest`` (M,) fresh each :meth:`update`;
    ``ptr``, ``spr``, ``sign``: the CSR adjacency (particle i's springs are ``spr[ptr[i]:ptr[i+1]]``,
    ``sign`` +1 where i is the spring's first end); ``U`` (dim, M) and ``C`` (M,) after :meth:`at`.
    """

    def __init__(self) -> None:
        self._key: tuple | None = None
        self.si = self.sj = np.zeros(0, dtype=np.int64)

    def __len__(self) -> int:
        return int(self.si.size)

    def update(self, system) -> SpringJacobian:
        """Merge the spring terms of ``system``'s forces (topology cached; parameters always fresh)."""
        terms = [t for t in (f.spring_terms() for f in system.forces) if t is not None and t.si.size]
        key = (system.version, system.n, tuple((id(t.si), t.si.size) for t in terms))
        if key != self._key:
            n = system.n
            si = np.concatenate([t.si for t in terms]) if terms else np.zeros(0, dtype=np.int64)
            sj = np.concatenate([t.sj for t in terms]) if terms else np.zeros(0, dtype=np.int64)
            m = si.size
            ends = np.concatenate([si, sj])
            order = np.argsort(ends, kind="stable")
            self.spr = np.ascontiguousarray(np.concatenate([np.arange(m), np.arange(m)])[order])
            self.sign = np.ascontiguousarray(np.concatenate([np.ones(m), -np.ones(m)])[order])
            self.ptr = np.zeros(n + 1, dtype=np.int64)
            np.cumsum(np.bincount(ends, minlength=n), out=self.ptr[1:])
            self.si, self.sj = np.ascontiguousarray(si), np.ascontiguousarray(sj)
            self._key = key
        self.ks, self.kd, self.rest = _params(terms)
        return self

    def at(self, X: np.ndarray) -> SpringJacobian:
        """Evaluate u and c of every spring at positions ``X`` ``(dim, >= n)``."""
        m = self.si.size
        self.U = np.empty((X.shape[0], m))
        self.C = np.empty(m)
        kernels.spring_jacobian_cache(X, self.si, self.sj, self.rest, self.U, self.C)
        return self

    def apply(self, W: np.ndarray, alpha: np.ndarray, beta: np.ndarray, n: int,
              out: np.ndarray | None = None) -> np.ndarray:
        """``out += sum_springs (alpha K_x + beta K_v) (w_a - w_b)`` (signed per end) for ``W`` (dim, >= n);
        ``alpha``, ``beta`` (M,) weights (e.g. ``h^2 ks`` and ``h kd``). Returns ``out`` (dim, n)."""
        if out is None:
            out = np.zeros((W.shape[0], n))
        if self.si.size:
            kernels.spring_jacobian_matvec(np.ascontiguousarray(W), out, self.ptr, self.spr, self.sign,
                                           self.si, self.sj, self.U, self.C, alpha, beta, n)
        return out


def _params(terms: list[SpringTerms]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if len(terms) == 1:
        return terms[0].ks, terms[0].kd, terms[0].rest
    if terms:
        ks, kd, rest = (np.ascontiguousarray(np.concatenate([getattr(t, a) for t in terms]))
                        for a in ("ks", "kd", "rest"))
        return ks, kd, rest
    return np.zeros(0), np.zeros(0), np.zeros(0)
