"""Compiled multi-step loops: many steps of a whole scene (forces, integrator, colliders, watchdog) in one
call, for :mod:`particleviz.compiled_run`.

Each loop is the per-step path's sequence of kernel calls written once more in compiled code: it calls the
very kernels the per-step path calls (the serial variants of the derivative gather, the state axpy, the
Runge–Kutta stages and combination, the accelerations, the Verlet kicks, the fused symplectic-Euler pass,
the contact kernels, and the adaptive step-size controller of :mod:`.adaptive`) in the same order, so a
compiled run equals a step-by-step run bit for bit and each integrator's arithmetic exists once (the
loops own only the control flow, the buffer copies and the counters; one exception: DOP853's combined
error norm, :func:`.adaptive.dop853_error` here, is still written out in ``DOP853._attempt`` too). The
symplectic-Euler loop calls the
very variant of :func:`~particleviz.kernels.symplectic.symplectic_euler_step` the per-step path calls
(per particle ``kick_drift`` then ``COLLIDE[K0..K3]``, the slot functions chosen in Python): one
``run_symplectic`` variant per step variant, and no second compile of the inlined collider code. The
spring passes are written out here over all spring sets at once (the same arithmetic as
:mod:`.springs`, without a call and array slices per set: measured 2.0 against 0.5 us per force pass of
the 21-particle rope).

The scene comes as two tuples of arrays (see :mod:`particleviz.compiled_run` for how they are built):

- ``prog`` (the force program, after gravity and drag were folded into ``g`` and ``drag_k``):
  ``(I, Fl, S, FS)``, everything packed into one int64 and one float64 array (a call passes four arrays,
  not twenty: measured 1.3 us less per RK4 step of the rope), laid out by
  :func:`particleviz.compiled_run.pack_forces`: operation ``o`` is a spring set (0) or a mouse spring (1),
  in the order the system's force pass runs them; ``S`` (M,) and ``FS`` (dim, M) are scratch.
- ``cols`` (the colliders resolved after the step, ``ContactPass``'s arrays): ``(codes, C, scodes, SC,
  active, pushing, count)``: the contact table of :mod:`.contact` (kind codes and parameter rows, from
  the colliders' ``FusedCollider`` records), handed to :func:`.contact.resolve_contacts` with the state
  at the start of each step; the frictionless ones' table for the sustained-contact forces, its
  per-particle buffers and the count of particles in contact (a 1-element array), as
  ``Simulation.step`` runs them.

The adaptive loop starts a step at ``t = origin + (step - cstep) * dt`` (the simulation's clock; the first
step at ``t0``); the others never read the time (the built-in forces do not). Every loop stops after the
first step whose state is not finite, and writes its counters into ``stats`` (int64): ``[0]`` steps
done, ``[1]`` force evaluations, ``[2]`` steps with collider contacts, ``[3]`` 1 if the last step had
contacts, and, for the adaptive loop, ``[4]`` accepted and ``[5]`` rejected substeps, ``[6]`` 1 if a
step was handed on non-finite (the first stage is not carried on).
The return value is 0 (all steps done), 1 (the last step done is non-finite), 2 (step-size underflow) or
3 (too many substeps); ``fstats[0]`` is then the time the adaptive loop had reached.

Every loop's name carries a hash of the sources of the kernel modules it calls (``salted`` /
``specialised(depends=...)`` of :mod:`._compile`): numba's on-disk cache keys a function on its own file
only, so without it an edit of a kernel these loops call (in another file) would leave a stale compiled
loop in the cache.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from . import adaptive, contact, springs, state, symplectic
from ._compile import _JIT, salted, specialised
from .adaptive import (
    FRAME_DONE,
    NONFINITE,
    UNDERFLOW,
    dop853_error,
    poison_nonfinite,
    substep_control,
    substep_trial,
)
from .contact import resolve_contacts
from .springs import _spring_scalar
from .state import (
    accelerations,
    axpy_state,
    count_nonfinite,
    dual_error_norm,
    gather_derivative,
    rk4_combine,
    rk_error_norm,
    rk_stage,
    velocity_verlet_kick,
    velocity_verlet_kick_drift,
)
from .symplectic import INLINE_REST, inline_rest_due, rest_share, symplectic_euler_step

# the serial variants of the per-step kernels (a compiled loop never launches threads)
_rk4_combine = rk4_combine.serial
_rk_stage = rk_stage.serial
_accelerations = accelerations.serial
_axpy_state = axpy_state.serial
_gather_derivative = gather_derivative.serial
_nonfinite = count_nonfinite.serial
_resolve_contacts = resolve_contacts.serial
_mark_sustained = contact.mark_sustained
_sustained_forces = contact.sustained_contact_forces
_hold_on_surface = contact.hold_on_surface
# the adaptive controller, as EmbeddedRK.step calls it
_substep_trial = substep_trial
_substep_control = substep_control
_poison_nonfinite = poison_nonfinite
_dop853_error = dop853_error


#: the kernel modules whose kernels the loops call (their sources salt the loops' names)
_DEPENDS = (adaptive, contact, springs, state, symplectic)
#: default of the compile-time global of each ``run_symplectic`` variant (only for reading the source):
#: the serial variant of ``symplectic_euler_step`` with the same switches
STEP: Any = None
#: whether the variant's only collider has an inline-rest code, and whether the variant uses it: the
#: loop then stops (status :data:`SWITCH_STATUS`) when the rested count says the other variant is due
REST_SWITCH = False
REST_INLINE = False
#: the share of resting particles at which the variant's collider takes the inline path (the rule of
#: ``symplectic.inline_rest_slots``)
REST_SHARE = INLINE_REST
#: ``run_symplectic``'s status when it stopped to hand over to the variant with (without) the inline
#: resting path: the caller continues with the remaining steps
SWITCH_STATUS = 4


# the header of the packed force program ``I`` (see :func:`particleviz.compiled_run.pack_forces`): offsets of
# the int64 segments in I, of the float64 segments in Fl, and the number of force operations
H_OPS, H_OARG, H_SOFF, H_SI, H_SJ, H_SFLAG, H_PTR, H_POFF, H_NBR, H_SPR, H_CSPR, H_MIDX = range(12)
H_REST, H_KS, H_KD, H_SK0, H_CSGN, H_MPAR = range(12, 18)
H_NOPS = 18
HEADER = 19


@salted(springs)
def _springs3(X, V, F, n, I, Fl, S, a, b, damped, uniform_k, ks0, kd0, p0, q0, first):
    """One spring set in 3-D: ``springs.spring_scalars`` then ``springs.gather_spring_scalars``, the same
    arithmetic in the same order (the per-spring scalar is the same inline function), over the set's
    springs ``[a, b)`` of the packed program."""
    o_si, o_sj, o_nbr, o_spr = I[H_SI], I[H_SJ], I[H_NBR], I[H_SPR]
    f_rest, f_ks, f_kd = I[H_REST], I[H_KS], I[H_KD]
    for s in range(a, b):
        S[s] = _spring_scalar(X, V, I[o_si + s], I[o_sj + s], Fl[f_rest + s],
                              ks0 if uniform_k else Fl[f_ks + s], kd0 if uniform_k else Fl[f_kd + s],
                              damped)[0]
    for i in range(n):
        xi0 = X[0, i]
        xi1 = X[1, i]
        xi2 = X[2, i]
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for p in range(I[p0 + i], I[p0 + i + 1]):
            j = I[o_nbr + q0 + p]
            c = S[a + I[o_spr + q0 + p]]
            a0 += c * (xi0 - X[0, j])
            a1 += c * (xi1 - X[1, j])
            a2 += c * (xi2 - X[2, j])
        if first:
            F[0, i] = a0
            F[1, i] = a1
            F[2, i] = a2
        else:
            F[0, i] += a0
            F[1, i] += a1
            F[2, i] += a2


@njit(**_JIT)
def _springs2(X, V, F, n, I, Fl, FS, a, b, damped, p0, q0):
    """One spring set in 2-D: ``springs.spring_forces_per_spring`` then ``gather_spring_forces``."""
    dim = X.shape[0]
    o_si, o_sj, o_cspr = I[H_SI], I[H_SJ], I[H_CSPR]
    f_rest, f_ks, f_kd, f_csgn = I[H_REST], I[H_KS], I[H_KD], I[H_CSGN]
    for s in range(a, b):
        i = I[o_si + s]
        j = I[o_sj + s]
        l2 = 0.0
        dvdx = 0.0
        for d in range(dim):
            dx = X[d, i] - X[d, j]
            l2 += dx * dx
            if damped:
                dvdx += (V[d, i] - V[d, j]) * dx
        length = np.sqrt(l2)
        c = (-(Fl[f_ks + s] * (length - Fl[f_rest + s]) + Fl[f_kd + s] * dvdx / length) / length
             if length > 0.0 else 0.0)
        for d in range(dim):
            FS[d, s] = c * (X[d, i] - X[d, j])
    for i in range(n):
        for d in range(dim):
            acc = 0.0
            for p in range(I[p0 + i], I[p0 + i + 1]):
                acc += Fl[f_csgn + q0 + p] * FS[d, a + I[o_cspr + q0 + p]]
            F[d, i] += acc


@njit(**_JIT)
def _forces(Y, F, n, prog):
    """The system's force pass (``ParticleSystem.eval_forces``) at state buffer Y; returns use_f."""
    I, Fl, S, FS = prog
    nops = I[H_NOPS]
    if nops == 0:
        return False
    X = Y[0]
    V = Y[1]
    dim = X.shape[0]
    for o in range(nops):
        first = o == 0
        k = I[I[H_OARG] + o]
        if I[I[H_OPS] + o] == 0:
            a = I[I[H_SOFF] + k]
            b = I[I[H_SOFF] + k + 1]
            damped = I[I[H_SFLAG] + 2 * k] != 0
            p0 = I[H_PTR] + k * (n + 1)
            q0 = I[I[H_POFF] + k]
            if dim == 3:
                _springs3(X, V, F, n, I, Fl, S, a, b, damped, I[I[H_SFLAG] + 2 * k + 1] != 0,
                          Fl[I[H_SK0] + 2 * k], Fl[I[H_SK0] + 2 * k + 1], p0, q0, first)
            else:
                if first:
                    for d in range(dim):
                        for i in range(n):
                            F[d, i] = 0.0
                _springs2(X, V, F, n, I, Fl, FS, a, b, damped, p0, q0)
        else:
            if first:
                for d in range(dim):
                    for i in range(n):
                        F[d, i] = 0.0
            i = I[I[H_MIDX] + k]
            if 0 <= i < n:
                m0 = I[H_MPAR] + k * (dim + 2)
                kk = Fl[m0 + dim]
                cc = Fl[m0 + dim + 1]
                for d in range(dim):
                    F[d, i] += kk * (Fl[m0 + d] - X[d, i]) - cc * V[d, i]
    return True


@salted(contact)
def _forces_c(Y, F, n, prog, inv_mass, free, g, drag_k, cols):
    """``ParticleSystem.eval_forces``: the force pass, then (with particles in sustained contact) the
    contact forces of :func:`.contact.sustained_contact_forces`; returns use_f."""
    use_f = _forces(Y, F, n, prog)
    if cols[6][0] > 0:
        use_f = _sustained_forces(Y, F, inv_mass, free, g, drag_k, n, cols[2], cols[3], cols[4], cols[5],
                                  use_f)
    return use_f


@salted(contact)
def _begin_contact(Y, free, n, cols, rest_speed, h):
    """``ContactPass.begin``: the particles in sustained contact at the start of a step of ``h`` s."""
    if cols[2].shape[0] > 0:
        for i in range(n):
            cols[5][i] = 0
        cols[6][0] = _mark_sustained(Y, free, n, cols[2], cols[3], rest_speed, h, cols[4])


@salted(contact, state)
def _derivative(Y, DY, F, inv_mass, free, g, drag_k, n, prog, cols):
    """``ParticleSystem.eval_derivative``: the force pass and the sustained-contact forces, then the
    gather ``[v, f/m]`` (the serial variant of ``state.gather_derivative`` it calls)."""
    use_f = _forces_c(Y, F, n, prog, inv_mass, free, g, drag_k, cols)
    _gather_derivative(Y, F, inv_mass, free, g, drag_k, DY, n, use_f)


@salted(contact)
def _finish_contact(Y0, Y, free, n, cols, rest_speed, h):
    """``ContactPass.finish``: the particles still in sustained contact held on the surface, then the one
    contact pass over the step of ``h`` seconds from ``Y0``; returns how many particles changed."""
    contacts = 0
    if cols[6][0] > 0:
        contacts += _hold_on_surface(Y, n, cols[2], cols[3], cols[4], cols[5])
    if cols[0].shape[0] > 0:
        contacts += _resolve_contacts(Y0, Y, free, n, cols[0], cols[1], rest_speed, h)
    return contacts


@salted(contact)
def _after_step(Y, XP, free, n, cols, rest_speed, h, stats):
    """``ContactPass.finish`` (the particles still in sustained contact held on the surface, then the one
    contact pass from the start state ``XP``), the contact counters; returns the watchdog's non-finite
    count."""
    contacts = _finish_contact(XP, Y, free, n, cols, rest_speed, h)
    stats[3] = 1 if contacts > 0 else 0
    stats[2] += stats[3]
    return _nonfinite(Y, n)


@njit(**_JIT)
def _save_start(Y, XP, n, need_prev):
    """The state at the start of the step (only when a collider after the step reads it)."""
    if need_prev:
        for s in range(2):
            for d in range(Y.shape[1]):
                for i in range(n):
                    XP[s, d, i] = Y[s, d, i]


def _step_variant(flags: tuple[int, ...]) -> dict:
    """The globals of the ``run_symplectic`` variant ``flags``: ``STEP``, the step kernel's same variant,
    ``REST_SWITCH``/``REST_INLINE`` (whether its only collider can take the inline resting path, and
    whether this variant does) and ``REST_SHARE`` (:func:`~particleviz.kernels.symplectic.rest_share`)."""
    slots = tuple(flags[3:7])
    rest_codes = tuple(contact.INLINE_REST_CODES.values())
    alone = not any(slots[1:])
    inline = alone and slots[0] in rest_codes
    switch = inline or (alone and slots[0] in contact.INLINE_REST_CODES)
    return {"STEP": symplectic_euler_step[flags].serial, "REST_SWITCH": switch, "REST_INLINE": inline,
            "REST_SHARE": rest_share(slots[0], INLINE_REST)}


@specialised(("DIM3", "UNIFORM", "USE_F", "K0", "K1", "K2", "K3", "COMPACT"), size="n", depends=_DEPENDS,
             derive=_step_variant)
def run_symplectic(Y, F, inv_mass, free, g, drag_k, n, inv_m0, prog, C, fcodes, flags, rested,
                   fused_rest_speed, cols, need_prev, XP, rest_speed, dt, steps, stats):
    """Symplectic Euler: the force pass, the fused step ``STEP`` (``symplectic_euler_step`` with the
    switches of this variant: the dimension, unit masses, whether the force pass writes the accumulator
    (USE_F, known when the program is built) and the kind of each fused collider, its rows ``C``), then
    the colliders after it; as ``Simulation.step`` does (the force pass of the built-in forces does not
    read the time). Run through ``run_symplectic[flags].serial``. Where the only collider can be resolved
    inline (REST_SWITCH), the loop returns :data:`SWITCH_STATUS` after the step whose rested count calls
    for the other variant, as ``SymplecticEuler.step`` would switch: the caller goes on with it."""
    post = cols[0].shape[0] > 0
    for k in range(steps):
        _save_start(Y, XP, n, need_prev)
        _begin_contact(Y, free, n, cols, rest_speed, dt)
        _forces(Y, F, n, prog)
        stats[1] += 1
        bad = STEP(Y, F, inv_mass, free, g, drag_k, dt, n, inv_m0, C, fcodes, fused_rest_speed, flags, rested)
        if post:  # the step's own count is stale once a collider moved particles after it
            bad = _after_step(Y, XP, free, n, cols, rest_speed, dt, stats)
        else:
            stats[3] = 0
        stats[0] = k + 1
        if bad:
            return 1
        if REST_SWITCH and k + 1 < steps:  # the rule of symplectic.inline_rest_slots
            if inline_rest_due(rested[0], n, REST_SHARE, REST_INLINE) != REST_INLINE:
                return SWITCH_STATUS
    return 0


@salted(*_DEPENDS)
def run_fixed(method, Y, F, inv_mass, free, g, drag_k, n, prog, cols, need_prev, XP, K, rest_speed, dt,
              steps, stats):
    """Euler (method 0), midpoint (1) and RK4 (2) from Witkin's derivative; ``K`` (5, 2, dim, cap)."""
    h = dt
    for k in range(steps):
        _save_start(Y, XP, n, need_prev)
        _begin_contact(Y, free, n, cols, rest_speed, dt)
        if method == 0:
            _derivative(Y, K[0], F, inv_mass, free, g, drag_k, n, prog, cols)
            _axpy_state(Y, K[0], h, Y, n)
            stats[1] += 1
        elif method == 1:
            _derivative(Y, K[0], F, inv_mass, free, g, drag_k, n, prog, cols)
            _axpy_state(Y, K[0], 0.5 * h, K[1], n)
            _derivative(K[1], K[0], F, inv_mass, free, g, drag_k, n, prog, cols)
            _axpy_state(Y, K[0], h, Y, n)
            stats[1] += 2
        else:
            _derivative(Y, K[0], F, inv_mass, free, g, drag_k, n, prog, cols)
            _axpy_state(Y, K[0], 0.5 * h, K[4], n)
            _derivative(K[4], K[1], F, inv_mass, free, g, drag_k, n, prog, cols)
            _axpy_state(Y, K[1], 0.5 * h, K[4], n)
            _derivative(K[4], K[2], F, inv_mass, free, g, drag_k, n, prog, cols)
            _axpy_state(Y, K[2], h, K[4], n)
            _derivative(K[4], K[3], F, inv_mass, free, g, drag_k, n, prog, cols)
            _rk4_combine(Y, K[0], K[1], K[2], K[3], h, n)
            stats[1] += 4
        bad = _after_step(Y, XP, free, n, cols, rest_speed, dt, stats)
        stats[0] = k + 1
        if bad:
            return 1
    return 0


@salted(*_DEPENDS)
def run_verlet(Y, F, inv_mass, free, g, drag_k, n, prog, velocity_dependent, a_valid, A, VH, cols,
               need_prev, XP, rest_speed, dt, steps, stats):
    """Velocity Verlet as ``integrators.Verlet.step`` (its acceleration ``A`` carried between steps
    while valid: ``a_valid`` at the start, then whenever the last step had no contacts)."""
    dim = Y.shape[1]
    h = dt
    valid = a_valid
    for k in range(steps):
        _save_start(Y, XP, n, need_prev)
        _begin_contact(Y, free, n, cols, rest_speed, dt)
        if not valid or velocity_dependent:
            use_f = _forces_c(Y, F, n, prog, inv_mass, free, g, drag_k, cols)
            _accelerations(Y, F, inv_mass, free, g, drag_k, A, n, use_f)
            stats[1] += 1
        velocity_verlet_kick_drift(Y, A, free, h, n)
        if velocity_dependent:
            for d in range(dim):
                for i in range(n):
                    VH[d, i] = Y[1, d, i]
            velocity_verlet_kick(Y, A, h, n)
            use_f = _forces_c(Y, F, n, prog, inv_mass, free, g, drag_k, cols)
            _accelerations(Y, F, inv_mass, free, g, drag_k, A, n, use_f)
            for d in range(dim):
                for i in range(n):
                    Y[1, d, i] = VH[d, i]
        else:
            use_f = _forces_c(Y, F, n, prog, inv_mass, free, g, drag_k, cols)
            _accelerations(Y, F, inv_mass, free, g, drag_k, A, n, use_f)
        stats[1] += 1
        velocity_verlet_kick(Y, A, h, n)
        bad = _after_step(Y, XP, free, n, cols, rest_speed, dt, stats)
        valid = stats[3] == 0
        stats[0] = k + 1
        if bad:
            return 1
    return 0


@salted(*_DEPENDS)
def run_embedded(dop853, Y, F, inv_mass, free, g, drag_k, n, prog, c, A, b, e, e5, e3, q, K, tmp, y1,
                 E5, E3, rtol, atol, max_substeps, fsal_valid, hs0, cols, need_prev, XP, rest_speed, t0,
                 origin, cstep, step0, dt, steps, stats, fstats):
    """``integrators.embedded.EmbeddedRK.step`` (RK23/RK45 with ``e``; DOP853 with ``e5``/``e3`` and
    its 13th evaluation) for each step, its substeps clipped and controlled by the very functions of
    :mod:`.adaptive` the per-step path calls; ``fstats[1]`` carries the substep size ``_h`` in and out."""
    dim = Y.shape[1]
    stages = c.shape[0]
    last_stage = stages - 1
    h = dt
    hstate = hs0
    valid = fsal_valid
    for k in range(steps):
        t = t0 if k == 0 else origin + float(step0 + k - cstep) * dt
        _save_start(Y, XP, n, need_prev)
        t_end = t + h
        hs = min(hstate, h)
        _begin_contact(Y, free, n, cols, rest_speed, hs)
        if not valid or cols[6][0] > 0:
            _derivative(Y, K[0], F, inv_mass, free, g, drag_k, n, prog, cols)
            stats[1] += 1
        frame_contacts = 0
        nonfinite = 0
        just_rejected = False
        done = False
        poisoned = False
        for _ in range(max_substeps):
            proposal = hs
            hs, last = _substep_trial(t, t_end, hs)
            # one trial substep
            top = last_stage if dop853 else stages
            for s in range(1, top):
                _rk_stage(Y, K, A[s, :s], hs, tmp, n)
                _derivative(tmp, K[s], F, inv_mass, free, g, drag_k, n, prog, cols)
                stats[1] += 1
            if dop853:
                _rk_stage(Y, K, A[last_stage, :last_stage], hs, y1, n)
                r5, r3 = dual_error_norm(Y, y1, K, e5, e3, hs, atol, rtol, E5, E3, n)
                err = _dop853_error(r5, r3)
            else:
                _rk_stage(Y, K, b, hs, y1, n)
                err = rk_error_norm(Y, y1, K, e, hs, atol, rtol, n)
            accepted, outcome, t_next, hs_next, hstate, just_rejected, nonfinite = _substep_control(
                err, q, t, t_end, hs, proposal, last, just_rejected, nonfinite, hstate)
            if accepted:
                # contact within the substep, located on its own path (as EmbeddedRK.step)
                changed = _finish_contact(Y, y1, free, n, cols, rest_speed, hs)
                frame_contacts += changed
                if dop853:
                    _derivative(y1, K[0], F, inv_mass, free, g, drag_k, n, prog, cols)
                    stats[1] += 1
                else:
                    for s2 in range(2):
                        for d in range(dim):
                            for i in range(n):
                                K[0, s2, d, i] = K[last_stage, s2, d, i]
                for s2 in range(2):
                    for d in range(dim):
                        for i in range(n):
                            Y[s2, d, i] = y1[s2, d, i]
                t = t_next
                stats[4] += 1
                _begin_contact(Y, free, n, cols, rest_speed, hs)
                if cols[6][0] > 0 or changed > 0:  # FSAL no longer holds
                    _derivative(Y, K[0], F, inv_mass, free, g, drag_k, n, prog, cols)
                    stats[1] += 1
                hs = hs_next
                if outcome == FRAME_DONE:
                    done = True
                    break
            else:
                stats[5] += 1
                hs = hs_next
                if outcome == NONFINITE:
                    # hand a non-finite state to the watchdog (NaN where a stage derivative was)
                    _poison_nonfinite(Y, y1, K, n)
                    poisoned = True
                    stats[6] = 1
                    done = True
                    break
                if outcome == UNDERFLOW:
                    stats[0] = k
                    fstats[0] = t
                    fstats[1] = hstate
                    return 2
        if not done:
            stats[0] = k
            fstats[0] = t
            fstats[1] = hstate
            return 3
        stats[3] = 1 if frame_contacts > 0 else 0
        stats[2] += stats[3]
        bad = _nonfinite(Y, n)
        valid = stats[3] == 0 and not poisoned
        stats[0] = k + 1
        if bad:
            fstats[1] = hstate
            return 1
    fstats[1] = hstate
    return 0
