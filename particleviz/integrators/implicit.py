"""Baraff & Witkin's linearised backward Euler for stiff springs."""

from __future__ import annotations

import numpy as np

from .. import kernels
from ..jacobian import SpringJacobian
from ..validation import as_real
from .base import FusedPlanes, Integrator, register


@register
class ImplicitEuler(Integrator):
    """Baraff & Witkin's linearised backward Euler, for stiff springs.

    Solves (M - h df/dv - h^2 df/dx) dv = h (f0 + h df/dx v0) with preconditioned conjugate gradients on
    matrix-free Jacobian products of the springs (every force's ``spring_terms()``, see
    :mod:`particleviz.jacobian`) and drag, then v += dv, x += h v. Fixed particles are filtered out of
    the solve. Forces without spring terms (fields, n-body, mouse spring) enter through f0 only.
    Unconditionally stable on the damped and undamped oscillator (it damps).

    Constraints (``system.add_constraint``) enter through f0 like any explicit force, which is exact
    enough when no force has spring terms (the step is then symplectic Euler's). With springs the
    implicit spring response would bypass the constraint solve, so that combination raises ValueError.

    Args:
        tol: relative residual at which CG stops. max_iter: CG iteration cap.
    """

    name, order = "implicit_euler", 1
    contact_forces = False  # contact is the solve's own business (and the contact pass after it)

    def __init__(self, tol: float = 1e-8, max_iter: int = 500) -> None:
        super().__init__()
        self.tol = as_real(tol, "tol", positive=True)
        self.max_iter = int(max_iter)
        self.last_iterations = 0
        self._jacobian = SpringJacobian()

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
        jac = self._jacobian.update(system).at(Y[0])
        si, sj, U, C, m = jac.si, jac.sj, jac.U, jac.C, len(jac)
        if m and plan.constrained:
            raise ValueError("implicit_euler cannot honour constraints together with spring forces (the "
                             "implicit spring response is not projected onto the constraints); use rk4, "
                             "verlet or symplectic_euler, or pin particles with set_fixed")
        v0 = np.ascontiguousarray(Y[1, :, :n])
        alpha, beta = h * h * jac.ks, h * jac.kd
        # rhs = h (f0 + h df/dx v0) = h (f0 - h Kx v0), filtered to free particles
        kxv = jac.apply(v0, jac.ks, np.zeros(m), n)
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
