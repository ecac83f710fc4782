"""Baraff & Witkin's linearised backward Euler for stiff springs, with contact inside the solve."""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import kernels
from ..jacobian import SpringJacobian
from ..kernels import jacobian as jacobian_kernels
from ..records import FusedColliders
from ..validation import as_real
from .base import Integrator, register

#: how close (relative to the collider's feature size, or to 1 m) a particle must start the step to count
#: as touching (sustained contact: no restitution)
_TOUCH = 1e-6
#: how far (relative to the same size) a solved end position may lie inside a collider before the step
#: adds a contact for it and solves again
_SLACK = 1e-5
#: active-set passes (contacts added or released, then solved again) and friction rounds per step
_PASSES, _FRICTION_ROUNDS = 4, 2
#: tangential speed (m/s) below which friction's implicit drag counts as holding the particle
_STICK = 1e-4
#: Newton iterations after the contact solve, and the relative residual at which they stop (see
#: ImplicitEuler._newton)
_NEWTON = 3
_NEWTON_TOL = 1e-2
#: a second contact normal joins a particle's filter only if at least this much of it is orthogonal to the
#: normals already there (nearly parallel normals are one constraint)
_INDEPENDENT = 0.1


class _Rows:
    """One step's contact rows: particle, collider, unit normal, gap, target normal velocity, friction.

    A row asks n . (x+ - x0) = -gap (the particle ends the step on the collider's tangent plane) and
    n . v+ = target (0, or the bounce speed at a new impact).
    """

    def __init__(self, dim: int) -> None:
        self.pid = np.zeros(0, dtype=np.int64)
        self.cid = np.zeros(0, dtype=np.int64)
        self.normal = np.zeros((0, dim))
        self.gap = np.zeros(0)
        self.target = np.zeros(0)
        self.mu = np.zeros(0)

    def __len__(self) -> int:
        return int(self.pid.size)

    def add(self, pid, cid, normal, gap, target, mu) -> None:
        self.pid = np.concatenate([self.pid, pid])
        self.cid = np.concatenate([self.cid, np.full(pid.size, cid, dtype=np.int64)])
        self.normal = np.concatenate([self.normal, normal])
        self.gap = np.concatenate([self.gap, gap])
        self.target = np.concatenate([self.target, target])
        self.mu = np.concatenate([self.mu, np.full(pid.size, mu)])

    def keep(self, mask) -> None:
        for name in ("pid", "cid", "normal", "gap", "target", "mu"):
            setattr(self, name, getattr(self, name)[mask])

    def has(self, pid, cid) -> np.ndarray:
        """Which of the particles ``pid`` already have a row for collider ``cid``."""
        return np.isin(pid, self.pid[self.cid == cid])


@register
class ImplicitEuler(Integrator):
    """Baraff & Witkin's linearised backward Euler, for stiff springs, with contact inside the solve.

    Solves (M - h df/dv - h^2 df/dx) dv = h (f0 + h df/dx v0) with preconditioned conjugate gradients on
    matrix-free Jacobian products of the springs (every force's ``spring_terms()``, see
    :mod:`particleviz.jacobian`) and drag, then v += dv, x += h v. Fixed particles are filtered out of
    the solve. Forces without spring terms (fields, n-body, mouse spring) enter through f0 only.
    Unconditionally stable on the damped and undamped oscillator (it damps).

    **Contact** (Baraff & Witkin, *Large Steps in Cloth Simulation* §5.3, the filtered PCG). With
    colliders, contact is part of the solve, so the springs respond to it within the step (a collider
    pass after the step would push particles out and stretch the stiff springs, which is what made
    frame-sized steps gain energy). At the start of the step every collider's ``surface`` gives each free
    particle its signed distance phi and unit normal n; a particle is in contact when it touches
    (phi <= 1e-6 of the collider's feature size) or is predicted to cross the surface within the step
    (phi + h n . (v0 + h a0) < 0: speculative contact, caught before it penetrates). A contact row asks

    - n . v+ = t: t = 0 (resting, sliding, or an inelastic new impact), or at a new impact (the step
      started clear of the surface) on a collider with restitution k_r, t = k_r |n . v_hit| when that
      approach speed exceeds 2 h |g| (the Simulation's default ``rest_speed``; v_hit = v0 + h a0);
    - n . (x+ - x0) = -phi: the particle ends the step on the surface's tangent plane at its start
      point, neither sunk nor pushed out afterwards. As in Baraff & Witkin's position alteration y,
      x+ = x0 + h v+ + y with y along the normals (y = -(phi + h t) n), and y enters the right-hand side
      (h^2 df/dx y / h), so the springs feel the correction inside the solve. On a convex collider the
      tangent plane lies outside it, so the end point is on or outside the surface.

    The velocity change is filtered: S_i = I - sum n n^T over the particle's normals (one per collider,
    orthonormalised; a normal within ~6 degrees of one already there is dropped as the same constraint),
    and dv_i's constrained part is prescribed (z_i). A particle with normals spanning every direction,
    or held by static friction, has S_i = 0. Then an active set: a row whose constraint impulse
    lambda = n . (A dv - b) comes out negative (the collider would have to pull) is released, a particle
    whose solved end point lies inside a collider (deeper than 1e-5 of its size: a sphere's edge, a box
    corner, a contact the prediction missed) gets a row from ``surface`` at that end point, and the
    system is solved again (up to 4 passes, warm-started). **Friction** (Coulomb, the
    post-step rule |dv_T| <= mu |dv_N| with dv_N = lambda / m, made implicit): each contact gets a
    tangential drag block D_i = k_i S_i in the matrix, k_i = mu lambda_i / max(|v_T|, 1e-4 m/s) from
    the previous solve, so its impulse at that speed is mu lambda (regularised Coulomb; dissipative by
    construction and it never reverses v_T, where an explicit impulse -mu lambda v_T / |v_T| on a
    cloth particle anchored by stiff springs overshot and gained energy); 2 rounds, each a solve. The
    contacts the drag then holds below 1e-4 m/s are constrained in every direction (S_i = 0, Baraff &
    Witkin's static friction) and solved once more, so they stop exactly rather than creep. Then
    Newton iterations relinearise the springs at the end point with the same filter (see
    :meth:`_newton`). The collider pass
    after the step still runs (it finds nothing to do for particles the solve kept out).

    Limits: the contact is linearised at the step's start (a curved surface is its tangent plane for
    the step, so a particle sliding fast over a sphere ends slightly outside it and meets it again next
    step); a custom ``Simulation(rest_speed=...)`` is not seen by the solve's restitution rule; a
    collider that moves is not supported (none does). Without colliders, or with no particle in contact,
    the step is bit for bit the solve without contact.

    Constraints (``system.add_constraint``) enter through f0 like any explicit force, which is exact
    enough when no force has spring terms (the step is then symplectic Euler's). With springs the
    implicit spring response would bypass the constraint solve, so that combination raises ValueError.

    Args:
        tol: relative residual at which CG stops. max_iter: CG iteration cap.
    """

    name, order = "implicit_euler", 1
    projection = "shake"  # its update ends x += h v+, as symplectic Euler's
    contact_forces = False  # contact is the solve's own business (and the contact pass after it)

    def __init__(self, tol: float = 1e-8, max_iter: int = 500) -> None:
        super().__init__()
        self.tol = as_real(tol, "tol", positive=True)
        self.max_iter = int(max_iter)
        self.last_iterations = 0
        #: particles the last step's solve held in contact (rows after the active set)
        self.last_contacts = 0
        self._jacobian = SpringJacobian()

    def step(self, system, h, planes: FusedColliders | None = None) -> None:
        b = system.buffers()
        plan = system.plan()
        n, dim, t = system.n, system.dim, system.time
        Y = b.y
        acc, trial = self._buffers(system, 2)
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
        freec = np.ascontiguousarray(free)
        solve = (rhs, inv_p, diag, freec, si, sj, U, C, alpha, beta)
        self.last_iterations = kernels.implicit_pcg(*solve, self.tol, self.max_iter, dv)
        self.last_contacts = 0
        y = None
        # contact inside the solve only for the particles springs couple (pushing them out afterwards
        # stretches the springs); an uncoupled particle's step is symplectic Euler's, and the contact pass
        # after the step locates its impacts in time exactly
        coupled = np.zeros(n, bool)
        coupled[si[:m]] = True
        coupled[sj[:m]] = True
        self._coupled = coupled
        if system.colliders and coupled.any():
            # the solve without contact predicts where each particle goes: contacts are the particles
            # touching a collider at the start and those whose predicted path crosses it
            vpred = v0 + dv
            rows = self._detect(system, h, Y[0, :, :n], vpred, free)
            if rows:
                dv, y, filt = self._contact_solve(system, h, rows, solve, jac, v0, dv, vpred)
                if y is not None:
                    self._newton(system, h, jac, v0, dv, y, filt, solve, trial, acc[1])
        Y[1, :, :n] = np.where(free > 0.0, v0 + dv, v0)
        step = h * Y[1, :, :n] if y is None else h * Y[1, :, :n] + y
        Y[0, :, :n] += np.where(free > 0.0, step, 0.0)
        system.time = t + h

    # ------------------------------------------------------------------ contact
    @staticmethod
    def _scale(collider) -> float:
        size = collider.feature_size()
        return float(size[1]) if size is not None else 1.0

    @staticmethod
    def _rest_speed(system, h) -> float:
        return 2.0 * h * float(np.linalg.norm(system.plan().g))

    def _target(self, collider, vn_hit, new, rest) -> np.ndarray:
        """Normal velocity after the step: 0, or k_r |v_N| at a new impact faster than ``rest``."""
        speed = np.maximum(-vn_hit, 0.0)
        return np.where(new & (speed > rest), collider.restitution * speed, 0.0)

    def _detect(self, system, h, X, vpred, free) -> _Rows:
        """Rows for the particles touching a collider at the step's start or predicted to cross it
        (``vpred``: the velocities the solve without contact gives)."""
        rows = _Rows(system.dim)
        idx = np.flatnonzero((free > 0.0) & self._coupled)
        if idx.size == 0:
            return rows
        x0 = np.ascontiguousarray(X[:, idx].T)
        vpred = vpred[:, idx].T
        rest = self._rest_speed(system, h)
        for cid, collider in enumerate(system.colliders):
            phi, normal = collider.surface(x0)
            scale = self._scale(collider)
            vn = np.einsum("kd,kd->k", normal, vpred)
            touch = phi <= _TOUCH * scale
            hit = touch | (phi + h * vn < 0.0)
            if not np.any(hit):
                continue
            target = self._target(collider, vn[hit], ~touch[hit], rest)
            rows.add(idx[hit], cid, normal[hit], phi[hit], target, collider.friction)
        return rows

    def _violations(self, system, h, rows, x0, v, y, free, vpred) -> _Rows:
        """Add rows for free particles whose solved end point lies inside a collider they have no row for."""
        idx = np.flatnonzero((free > 0.0) & self._coupled)
        if idx.size == 0:
            return rows
        xe = x0 + h * v if y is None else x0 + h * v + y
        pts = np.ascontiguousarray(xe[:, idx].T)
        start = np.ascontiguousarray(x0[:, idx].T)
        rest = self._rest_speed(system, h)
        for cid, collider in enumerate(system.colliders):
            phi, normal = collider.surface(pts)
            scale = self._scale(collider)
            bad = (phi < -_SLACK * scale) & ~rows.has(idx, cid)
            if not np.any(bad):
                continue
            k = idx[bad]
            nrm = normal[bad]
            # linearised about the end point: phi(x) ~ phi_e + n . (x - x_e) = 0 asks n . (x - x0) = -gap
            gap = phi[bad] - np.einsum("kd,dk->k", nrm, xe[:, k] - x0[:, k])
            new = collider.signed_distance(start[bad]) > _TOUCH * scale
            target = self._target(collider, np.einsum("kd,dk->k", nrm, vpred[:, k]), new, rest)
            rows.add(k, cid, nrm, gap, target, collider.friction)
        return rows

    @staticmethod
    def _assemble(rows: _Rows, h, v0, n, dim, held=None):
        """Per-particle flags, filter S (dim, dim, n), dv's prescribed part z and position alteration y.

        Drops the rows whose normal is (nearly) parallel to one the particle already has. ``held`` (n,)
        bool: particles static friction holds in every direction (S = 0, v+ = its normal part).
        """
        con = np.zeros(n, dtype=np.bool_)
        S = np.zeros((dim, dim, n))
        vc = np.zeros((dim, n))
        y = np.zeros((dim, n))
        keep = np.ones(len(rows), dtype=bool)
        order = np.argsort(rows.pid, kind="stable")
        pids, starts, counts = np.unique(rows.pid[order], return_index=True, return_counts=True)
        eye = np.eye(dim)
        single = counts == 1
        r1 = order[starts[single]]
        p1 = pids[single]
        nn = rows.normal[r1]
        S[:, :, p1] = eye[:, :, None] - np.einsum("kd,ke->dek", nn, nn)
        vc[:, p1] = rows.target[r1] * nn.T
        y[:, p1] = -(rows.gap[r1] + h * rows.target[r1]) * nn.T
        for p, s0, cnt in zip(pids[~single], starts[~single], counts[~single], strict=True):
            basis: list[np.ndarray] = []
            use: list[int] = []
            for r in order[s0:s0 + cnt]:
                u = rows.normal[r].copy()
                for q in basis:
                    u -= (q @ u) * q
                norm = np.linalg.norm(u)
                if norm < _INDEPENDENT or len(basis) == dim:
                    keep[r] = False
                    continue
                basis.append(u / norm)
                use.append(r)
            N = rows.normal[use]  # (k, dim): n_k . v+ = t_k and n_k . y = -(gap_k + h t_k)
            G = N @ N.T
            vc[:, p] = N.T @ np.linalg.solve(G, rows.target[use])
            y[:, p] = N.T @ np.linalg.solve(G, -(rows.gap[use] + h * rows.target[use]))
            Q = np.array(basis)
            S[:, :, p] = eye - Q.T @ Q
        con[pids] = True
        if held is not None:
            S[:, :, held & con] = 0.0
        if not keep.all():
            rows.keep(keep)
        z = vc - v0 + np.einsum("dek,ek->dk", S, v0)  # v0 + dv has the constrained components vc
        return con, np.ascontiguousarray(S), z, y

    @staticmethod
    def _impulses(rows: _Rows, R) -> np.ndarray:
        """Each row's normal constraint impulse lambda (N s) from the residual R = A dv - b (dim, n)."""
        lam = np.einsum("kd,dk->k", rows.normal, R[:, rows.pid])
        order = np.argsort(rows.pid, kind="stable")
        pids, starts, counts = np.unique(rows.pid[order], return_index=True, return_counts=True)
        many = counts > 1
        for p, s0, cnt in zip(pids[many], starts[many], counts[many], strict=True):
            rs = order[s0:s0 + cnt]
            N = rows.normal[rs]
            lam[rs] = np.linalg.solve(N @ N.T, N @ R[:, p])
        return lam

    def _contact_solve(self, system, h, rows, solve, jac, v0, dv, vpred):
        """The filtered solve with the active set and friction; returns (dv, y) (y None: no contact)."""
        rhs, inv_p, diag, free, si, sj, U, C, alpha, beta = solve
        dim, n = v0.shape
        m = len(jac)
        x0 = system.buffers().y[0, :, :n]
        guess = dv.copy()  # warm start: the solve without contact
        iters = self.last_iterations
        R = np.empty((dim, n))
        friction = np.zeros(n)  # each contact's tangential drag coefficient (kg): D_i = k_i S_i
        held = np.zeros(n, dtype=bool)
        state: dict[str, Any] = {}

        def solve_once():
            nonlocal iters
            con, S, z, y = self._assemble(rows, h, v0, n, dim, held)
            D = np.ascontiguousarray(friction * S)
            kxy = jac.apply(y, jac.ks, np.zeros(m), n)
            # y enters through h^2 df/dx (y / h); friction -D v+ = -D (v0 + dv) puts -D v0 on the right
            b = np.where(free > 0.0, rhs - h * kxy - np.einsum("dek,ek->dk", D, v0), 0.0)
            p_inv = np.where(free > 0.0, 1.0 / (1.0 / np.where(free > 0.0, inv_p, 1.0)
                                               + np.einsum("ddk->dk", D)), 0.0)
            # the start: the last solution, its constrained components replaced by the prescribed ones
            # (S and z are zero away from the contacts: there the last solution itself)
            start = np.where(con, np.einsum("dek,ek->dk", S, guess) + z, guess)
            x = np.ascontiguousarray(np.where(free > 0.0, start, 0.0))
            iters += jacobian_kernels.implicit_filtered_pcg(b, p_inv, diag, free, con, S, D, si, sj, U, C,
                                                            alpha, beta, self.tol, self.max_iter, x)
            # normal impulses from the spring system alone: the friction block D has no normal part
            jacobian_kernels.implicit_apply(x, diag, free, si, sj, U, C, alpha, beta, n, R)
            R[:] -= np.where(free > 0.0, rhs - h * kxy, 0.0)
            guess[:] = x
            state.update(x=x, y=y, S=S, filt=(con, S, D))

        def active_set(passes):
            nonlocal rows
            for _ in range(passes):
                solve_once()
                release = self._impulses(rows, R) < 0.0
                before = len(rows)
                if release.any():
                    rows.keep(~release)
                    friction[:] = np.where(np.isin(np.arange(n), rows.pid), friction, 0.0)
                rows = self._violations(system, h, rows, x0, v0 + state["x"], state["y"], free, vpred)
                if not rows or (len(rows) == before and not release.any()):
                    return

        active_set(_PASSES)
        if rows and np.any(rows.mu > 0.0):
            for _ in range(_FRICTION_ROUNDS):
                # regularised Coulomb, implicit: a tangential drag whose impulse at the current tangential
                # speed is mu lambda (dissipative by construction, never reverses v_T); below _STICK m/s
                # the drag holds the particle (static friction: creep under _STICK m/s)
                cap = np.zeros(n)
                np.add.at(cap, rows.pid, rows.mu * np.maximum(self._impulses(rows, R), 0.0))
                v = v0 + state["x"]
                vt = np.einsum("dek,ek->dk", state["S"], v)
                speed = np.sqrt(np.einsum("dk,dk->k", vt, vt))
                friction[:] = cap / np.maximum(speed, _STICK)
                active_set(1)
                if not rows:
                    break
            if rows:
                # static friction (Baraff & Witkin: every direction constrained) for the contacts the drag
                # held below _STICK: they stop exactly instead of creeping
                vt = np.einsum("dek,ek->dk", state["S"], v0 + state["x"])
                held[:] = (friction > 0.0) & (np.sqrt(np.einsum("dk,dk->k", vt, vt)) < _STICK)
                if held.any():
                    friction[held] = 0.0
                    solve_once()
        if not rows:  # every row released: the solve without contact stands
            self.last_iterations = iters
            return dv, None, None
        self.last_iterations = iters
        self.last_contacts = int(np.unique(rows.pid).size)
        return state["x"], state["y"], state["filt"]

    def _newton(self, system, h, jac, v0, dv, y, filt, solve, trial, accel) -> None:
        """Newton iterations on backward Euler with the contacts held (dv in place).

        The linearised step is one Newton iteration from the step's start. At a contact the particle
        stops while its neighbours still move across the springs between them, and the linearised
        springs are soft across their direction (stiffness ks max(0, 1 - r/l)): the lengths grow by the
        square of that motion, which the linear solve does not see (energy gained at impact at 1/30 s).
        So the step relinearises at its end point and solves (A + D) delta = h f(x+, v+) - D v+ - M dv
        with the same filter (the contact rows stay as they are), until the filtered residual is below
        ``_NEWTON_TOL`` of max(h |f|, |M dv|) or delta < 1e-3 |dv| (_NEWTON iterations at most).
        """
        rhs, inv_p, diag, free, si, sj, U, C, alpha, beta = solve
        con, S, D = filt
        b = system.buffers()
        plan = system.plan()
        dim, n = v0.shape
        x0 = b.y[0, :, :n]
        mass = b.mass[:n]
        p_inv = np.empty((dim, n))
        for _ in range(_NEWTON):
            v = v0 + dv
            trial[0, :, :n] = np.where(free > 0.0, x0 + h * v + y, x0)
            trial[1, :, :n] = np.where(free > 0.0, v, v0)
            use_f = system.eval_forces(trial, system.time + h)
            kernels.accelerations(trial, b.force, b.inv_mass, b.free, plan.g, plan.drag_k, accel, n, use_f)
            f = accel[:, :n] * mass
            if not np.all(np.isfinite(f)):
                return
            g = np.where(free > 0.0, h * f - np.einsum("dek,ek->dk", D, v) - mass * dv, 0.0)
            g_free = np.where(con, np.einsum("dek,ek->dk", S, g), g)  # what the filter leaves of it
            scale = max(np.sqrt(np.sum((h * f) ** 2)), np.sqrt(np.sum((mass * dv) ** 2)))
            if np.sqrt(np.sum(g_free * g_free)) <= _NEWTON_TOL * scale:
                # converged as far as it pays: the linearised step's own error is O(h^2) (at the cloth
                # scene's 1/400 s the first check passes, where solving to the CG tolerance cost 4x the
                # step's time; at 1/30 s one or two iterations remain and hold the energy)
                return
            jk = jac.at(trial[0])
            alpha, beta = h * h * jk.ks, h * jk.kd
            kernels.implicit_preconditioner(diag, free, jk.si, jk.sj, jk.U, jk.C, alpha, beta, n, p_inv)
            p_inv = np.where(free > 0.0, 1.0 / (1.0 / np.where(free > 0.0, p_inv, 1.0)
                                                + np.einsum("ddk->dk", D)), 0.0)
            delta = np.zeros((dim, n))
            self.last_iterations += jacobian_kernels.implicit_filtered_pcg(
                np.ascontiguousarray(g), p_inv, diag, free, con, S, D, jk.si, jk.sj, jk.U, jk.C, alpha, beta,
                self.tol, self.max_iter, delta)
            dv += delta
            if np.sqrt(np.sum(delta * delta)) <= 1e-3 * np.sqrt(np.sum(dv * dv)):
                return
