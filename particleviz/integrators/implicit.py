"""Baraff & Witkin's linearised backward Euler for stiff springs."""

from __future__ import annotations

import numpy as np

from .. import kernels
from ..validation import as_real
from .base import FusedPlanes, Integrator, register


@register
class ImplicitEuler(Integrator):
    """Baraff & Witkin's linearised backward Euler, for stiff springs.

    Solves (M - h df/dv - h^2 df/dx) dv = h (f0 + h df/dx v0) with preconditioned conjugate gradients on
    matrix-free Jacobian products of the springs (and drag), then v += dv, x += h v. Fixed particles are
    filtered out of the solve. Forces without Jacobians (fields, n-body, mouse spring) enter through f0
    only. Unconditionally stable on the damped and undamped oscillator (it damps).

    Args:
        tol: relative residual at which CG stops. max_iter: CG iteration cap.
    """

    name, order = "implicit_euler", 1

    def __init__(self, tol: float = 1e-8, max_iter: int = 500) -> None:
        super().__init__()
        self.tol = as_real(tol, "tol", positive=True)
        self.max_iter = int(max_iter)
        self.last_iterations = 0

    def step(self, system, h, planes: FusedPlanes | None = None) -> None:
        b = system.buffers()
        plan = system.plan()
        n, dim, t = system.n, system.dim, system.time
        Y = b.y
        (acc,) = self._buffers(system, 1)
        a = acc[0]
        use_f = system.eval_forces(Y, t)
        kernels.accelerations(Y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k, a, n, use_f)
        free = b.free[:n]
        mass = b.mass[:n]
        f0 = np.where(free > 0.0, a[:, :n] * mass, 0.0)  # total force (fixed particles: 0)
        bad = ~np.all(np.isfinite(f0), axis=0)
        if bad.any():
            # a non-finite force poisons every CG dot product: take the explicit update instead, so the
            # non-finite values stay with the particles they came from and the watchdog names those
            Y[1, :, :n] += h * f0 / mass
            Y[0, :, :n] += np.where(free > 0.0, h * Y[1, :, :n], 0.0)
            system.time = t + h
            return
        si, sj, ptr, spr, sign, ks, kd, rest = self._merged_springs(system)
        m = si.size
        U = np.empty((dim, m))
        C = np.empty(m)
        kernels.spring_jacobian_cache(Y[0], si, sj, rest, U, C)
        v0 = np.ascontiguousarray(Y[1, :, :n])
        alpha, beta = h * h * ks, h * kd
        # rhs = h (f0 + h df/dx v0) = h (f0 - h Kx v0), filtered to free particles
        kxv = np.zeros((dim, n))
        if m:
            kernels.spring_jacobian_matvec(v0, kxv, ptr, spr, sign, si, sj, U, C, ks, np.zeros(m), n)
        rhs = np.where(free > 0.0, h * (f0 - h * kxv), 0.0)
        diag = mass + h * plan.drag_k
        inv_p = np.empty((dim, n))
        kernels.implicit_preconditioner(diag, free, si, sj, U, C, alpha, beta, n, inv_p)
        dv = np.empty((dim, n))
        self.last_iterations = kernels.implicit_pcg(rhs, inv_p, diag, np.ascontiguousarray(free), si, sj, U,
                                                    C, alpha, beta, self.tol, self.max_iter, dv)
        Y[1, :, :n] = np.where(free > 0.0, v0 + dv, v0)
        Y[0, :, :n] += np.where(free > 0.0, h * Y[1, :, :n], 0.0)
        system.time = t + h

    def _merged_springs(self, system):
        """All spring sets as one (indices and CSR cached until the topology changes; parameters fresh)."""
        from ..forces import DampedSprings

        sets = [s for s in system.forces if isinstance(s, DampedSprings) and len(s)]
        key = (system.version, system.n, tuple((id(s), len(s)) for s in sets))
        if getattr(self, "_merge_key", None) != key:
            n = system.n
            si = np.concatenate([s.si for s in sets]) if sets else np.zeros(0, dtype=np.int64)
            sj = np.concatenate([s.sj for s in sets]) if sets else np.zeros(0, dtype=np.int64)
            m = si.size
            ends = np.concatenate([si, sj])
            order = np.argsort(ends, kind="stable")
            spr = np.ascontiguousarray(np.concatenate([np.arange(m), np.arange(m)])[order])
            sign = np.ascontiguousarray(np.concatenate([np.ones(m), -np.ones(m)])[order])
            ptr = np.zeros(n + 1, dtype=np.int64)
            np.cumsum(np.bincount(ends, minlength=n), out=ptr[1:])
            self._merged = (np.ascontiguousarray(si), np.ascontiguousarray(sj), ptr, spr, sign)
            self._merge_key = key
        if len(sets) == 1:
            s = sets[0]
            params = (s.ks, s.kd, s.rest)
        elif sets:
            params = tuple(np.concatenate([getattr(s, a) for s in sets]) for a in ("ks", "kd", "rest"))
        else:
            params = (np.zeros(0), np.zeros(0), np.zeros(0))
        return (*self._merged, *params)


