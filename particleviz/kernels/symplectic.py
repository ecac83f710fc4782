"""The fused symplectic-Euler pass: folded gravity and drag and every built-in collider in one pass over
memory. Called by :class:`particleviz.integrators.SymplecticEuler`.

:func:`symplectic_euler_step` is the pass every scene takes: specialised at compile time on the
dimension, on unit masses, on the force accumulator and on the kind of each of up to ``FUSED_SLOTS``
colliders (``K0..K3``, codes below), applied in order to each particle right after its drift, with the
start-of-step position still in registers (so continuous detection needs no copy of the positions).
The per-particle pieces are ``@njit(inline="always")`` functions a compiled caller can reuse:
:func:`kick_drift` (the update) and :data:`~particleviz.kernels.contact.QUICK` (one collider kind's
detection); the response itself is :mod:`particleviz.kernels.contact`'s, the same function every path calls.

"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit, prange
from numba.extending import register_jitable

from . import contact
from ._compile import _JIT, copy_function, salted, source_salt, specialised
from .contact import (  # noqa: F401  (the kind codes are this module's names too)
    AXIS_PLANE_CODES,
    AXIS_REST_CODES,
    BOX,
    BOX_INSIDE,
    BOX_REST,
    INLINE_REST_CODES,
    KIND_CODES,
    NO_COLLIDER,
    PARAM_COLUMNS,
    PLANE,
    PLANE_X,
    PLANE_Y,
    PLANE_Z,
    QUICK,
    SPHERE,
    SPHERE_INSIDE,
    SPHERE_REST,
    axis_plane_rest_step,
    box_rest_step,
    event_search,
    near_box,
    near_sphere,
    plane_rest_step,
    plane_rests,
    quick_box,
    quick_sphere,
    resolve_particle,
    rest_short,
    sphere_rest_step,
    store,
)

# default values of the compile-time switches (only for reading the source; variants override them; the
# slots K0..K3 become detection functions of contact.QUICK)
UNIFORM = USE_F = DIM3 = True
COMPACT = 0
# Any: a slot holds whichever detection function the variant chose (None only in this source)
K0: Any = None
K1: Any = None
K2: Any = None
K3: Any = None

#: colliders one pass takes (more are resolved after the step)
FUSED_SLOTS = 4
#: particles per block of the fused pass: a block's detected particles are resolved right after it, while
#: its state (6 doubles a particle, ~100 kB here) is still in the L2 cache; resolved after the whole pass
#: they cost a cache miss each (measured: ~200-750 ns a particle on 10^6 drops, against ~40 ns)
EVENT_BLOCK = 2048
#: the inline resting path runs when more than 1/INLINE_REST of the particles rested in the last step on
#: the only collider, an axis plane (:func:`inline_rest_slots`; a ball or a box: :func:`rest_share`)
INLINE_REST = 16
#: a solid ball or box as the only collider takes the inline path at SOLID_SHARE times the plane's share
#: of resting particles (:func:`rest_share`)
SOLID_SHARE = 4
#: particles from which the pass takes the variant with the compacted resting step (switch COMPACT,
#: :func:`compact_flag`): a smaller state stays in the L2 cache (1 MB here) through the pass, where the
#: plain event pass is as quick, and the variant need not compile :func:`_rest_block` (3-6 s)
COMPACT_MIN = 20_000



@njit(inline="always", **_JIT)
def kick_drift(p0, p1, p2, v0, v1, v2, f0, f1, f2, g0, g1, g2, drag_k, im, moving, h):
    """One particle's symplectic-Euler update with folded gravity and drag; returns ``(x, v)`` components.

    v' = v + h (g + (F - k v) / m),  x' = p + h v'  (``p`` the start position, m; ``v`` m/s; ``F`` the
    accumulated force, N, 0 when none; ``g`` m/s^2; ``drag_k`` kg/s; ``im`` = 1/m, 1/kg). A pinned
    particle (``moving`` False) keeps p and v bit for bit (a select, not a multiply: its force may be
    inf/nan). 2-D: pass 0 for every third component.
    """
    f0 = -drag_k * v0 + f0
    f1 = -drag_k * v1 + f1
    f2 = -drag_k * v2 + f2
    w0 = (v0 + h * (g0 + f0 * im)) if moving else v0
    w1 = (v1 + h * (g1 + f1 * im)) if moving else v1
    w2 = (v2 + h * (g2 + f2 * im)) if moving else v2
    return ((p0 + h * w0) if moving else p0, (p1 + h * w1) if moving else p1, (p2 + h * w2) if moving else p2,
            w0, w1, w2)


@njit(inline="always", **_JIT)
def _load(Y, F, i, three, use_f):
    """Particle ``i``'s position, velocity and accumulated force (0 without ``use_f``; third components
    0 in 2-D): ``(p0, p1, p2, v0, v1, v2, f0, f1, f2)``."""
    return (Y[0, 0, i], Y[0, 1, i], Y[0, 2, i] if three else 0.0, Y[1, 0, i], Y[1, 1, i],
            Y[1, 2, i] if three else 0.0, F[0, i] if use_f else 0.0, F[1, i] if use_f else 0.0,
            (F[2, i] if three else 0.0) if use_f else 0.0)


@njit(inline="always", **_JIT)
def _row(C, j):
    return (C[j, 0], C[j, 1], C[j, 2], C[j, 3], C[j, 4], C[j, 5], C[j, 6], C[j, 7], C[j, 8], C[j, 9])


@salted(contact)
def _events(Y, F, inv_mass, free, g0, g1, g2, drag_k, h, lo, hi, inv_m0, C, codes, rest_speed, flags, three,
            uniform, use_f, solo, solid):
    """The event pass after :func:`symplectic_euler_step`'s detection: every flagged particle (its start
    state still in ``Y``) takes the same :func:`kick_drift` again, then
    :func:`~particleviz.kernels.contact.resolve_particle`, or, with ``solo`` (the only collider is a
    plane) for a particle resting or sliding on it, :func:`~particleviz.kernels.contact.plane_rest_step`,
    which gives the same result bit for bit without the event search (measured on a settled rain of
    10^6 drops: 11 against 60 M particle-steps/s), and with ``solid`` (SPHERE or BOX: the only collider
    is that solid) :func:`~particleviz.kernels.contact.rest_short`, which resolve_particle takes first
    anyway; those are counted as rested, and the others go on to resolve_particle's event search
    (the short way is not tried twice). Takes the particles ``lo`` to ``hi`` - 1 (one block of the fused
    pass, still in the cache). Returns ``(bad, rested)``: the non-finite count among them and how many
    rested."""
    m = codes.shape[0]
    c = (C[0, 0], C[0, 1], C[0, 2], C[0, 3], C[0, 4], C[0, 5], C[0, 6], C[0, 7], C[0, 8], C[0, 9])
    bad = 0
    rested = 0
    for i in range(lo, hi):
        if flags[i] == 0:
            continue
        flags[i] = 0
        im = inv_m0 if uniform == 1 else inv_mass[i]
        p0, p1, p2, u0, u1, u2, f0, f1, f2 = _load(Y, F, i, three, use_f)
        x0, x1, x2, w0, w1, w2 = kick_drift(p0, p1, p2, u0, u1, u2, f0, f1, f2, g0, g1, g2, drag_k, im, True,
                                            h)
        if solo:
            rests, phi_start = plane_rests(c, p0, p1, p2, u0, u1, u2, rest_speed)
            if rests:
                q = plane_rest_step(c, p0, p1, p2, x0, x1, x2, w0, w1, w2, phi_start, True)
                s = (True, q[0], q[1], q[2], q[3], q[4], q[5])
            else:
                s = (False, x0, x1, x2, w0, w1, w2)
        elif solid != NO_COLLIDER:  # resolve_particle's own first test, taken here to count it
            s = rest_short(codes, C, m, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1, w2, rest_speed)
        else:
            s = (False, x0, x1, x2, w0, w1, w2)
        if s[0]:
            r = (s[1], s[2], s[3], s[4], s[5], s[6], 1)
            rested += 1
        elif solo or solid != NO_COLLIDER:  # the short way was tried above: resolve_particle's other half
            r = event_search(codes, C, m, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1, w2, h, rest_speed)
        else:
            r = resolve_particle(codes, C, m, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1, w2, h, rest_speed)
        store(Y, i, r, three)
        total = r[0] + r[1] + r[2] + r[3] + r[4] + r[5]
        bad += 0 if total - total == 0.0 else 1
    return bad, rested


#: the collider kind of a :func:`_rest_block` copy (compile time: PLANE, SPHERE or BOX)
REST_KIND = PLANE


def _rest_block(Y, F, inv_mass, g0, g1, g2, drag_k, h, lo, hi, hits, inv_m0, C, rest_speed, flags, three,
                uniform, use_f):
    """Resting and sliding on the scene's only collider, row 0 of ``C`` (a plane, a solid ball or a solid
    box: REST_KIND), for the ``hits`` flagged particles of one block ``lo`` to ``hi`` - 1 of the fused
    pass: gathered into a compact scratch, stepped there in one vectorised loop (the event pass's kick
    and drift, then for a ball or box the exact test, :func:`~particleviz.kernels.contact.quick_sphere`
    or ``quick_box``, the pass having taken the cheap ``near_sphere`` or ``near_box``; then
    :func:`~particleviz.kernels.contact.plane_rests` and ``plane_rest_step``, or ``sphere_rest_step``,
    ``box_rest_step``: the operations of the event pass's short way, so the same numbers), and written
    back; those not detected after all get the collision-free step, and the others stay flagged, with
    their start state, for the event pass. Only the touching particles pay for the square roots and
    divisions, and none pays a scalar loop's latency (~40 ns a resting drop on a ball).

    One compiled copy a kind (:data:`REST_BLOCKS`), shared by every variant of the fused pass, with the
    dimension (``three``), mass code (``uniform``) and force switch (``use_f``) as runtime arguments:
    inlined into each variant it added 4-7 s to each one's compile. Returns ``(done, rested, bad)``: how
    many were resolved here (unflagged), how many of those rested and how many are not finite."""
    c = (C[0, 0], C[0, 1], C[0, 2], C[0, 3], C[0, 4], C[0, 5], C[0, 6], C[0, 7], C[0, 8], C[0, 9])
    idx = np.empty(hits + 1, np.int64)
    k = 0
    start = np.int64(lo)
    words = (np.int64(hi) - start) // 8
    for j in range(words):  # eight flags at a time (one load, as LLVM combines them): skip the empty ones
        b = start + 8 * j
        if (flags[b] | flags[b + 1] | flags[b + 2] | flags[b + 3] | flags[b + 4] | flags[b + 5] | flags[b + 6]
                | flags[b + 7]) != 0:
            for i in range(b, b + 8):  # branch-free compaction
                idx[k] = i
                k += flags[i]
    for i in range(start + 8 * words, np.int64(hi)):
        idx[k] = i
        k += flags[i]
    S = np.empty((10, hits))  # start position and velocity, inverse mass, force (every entry written)
    for k in range(hits):
        i = idx[k]
        S[0, k] = Y[0, 0, i]
        S[1, k] = Y[0, 1, i]
        S[2, k] = Y[0, 2, i] if three else 0.0
        S[3, k] = Y[1, 0, i]
        S[4, k] = Y[1, 1, i]
        S[5, k] = Y[1, 2, i] if three else 0.0
        S[6, k] = inv_m0 if uniform == 1 else inv_mass[i]
        S[7, k] = F[0, i] if use_f else 0.0
        S[8, k] = F[1, i] if use_f else 0.0
        S[9, k] = (F[2, i] if three else 0.0) if use_f else 0.0
    O = np.empty((7, hits))
    for k in range(hits):
        p0 = S[0, k]
        p1 = S[1, k]
        p2 = S[2, k]
        u0 = S[3, k]
        u1 = S[4, k]
        u2 = S[5, k]
        x0, x1, x2, w0, w1, w2 = kick_drift(p0, p1, p2, u0, u1, u2, S[7, k], S[8, k], S[9, k], g0, g1, g2,
                                            drag_k, S[6, k], True, h)
        if REST_KIND == PLANE:  # the pass's test was the exact one
            hit = True
            rests, phi_start = plane_rests(c, p0, p1, p2, u0, u1, u2, rest_speed)
            q = plane_rest_step(c, p0, p1, p2, x0, x1, x2, w0, w1, w2, phi_start, rests)
        elif REST_KIND == SPHERE:
            hit = quick_sphere(c, x0, x1, x2, p0, p1, p2)
            r = sphere_rest_step(c, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1, w2, rest_speed, hit)
            rests = r[0] & hit
            q = (r[1], r[2], r[3], r[4], r[5], r[6])
        else:
            hit = quick_box(c, x0, x1, x2, p0, p1, p2)
            r = box_rest_step(c, p0, p1, p2, u0, u1, u2, x0, x1, x2, w0, w1, w2, rest_speed, hit)
            rests = r[0] & hit
            q = (r[1], r[2], r[3], r[4], r[5], r[6])
        O[0, k] = q[0]
        O[1, k] = q[1]
        O[2, k] = q[2]
        O[3, k] = q[3]
        O[4, k] = q[4]
        O[5, k] = q[5]
        # 1: rested; 2: not detected after all (the collision-free end, unchanged); 0: to the event pass
        O[6, k] = 1.0 if rests else (0.0 if hit else 2.0)
    rested = 0
    done = 0
    bad = 0
    for k in range(hits):  # branch-free: a particle left to the event pass gets its start state back
        i = idx[k]
        out = O[6, k] != 0.0
        y = (O[0, k] if out else S[0, k], O[1, k] if out else S[1, k], O[2, k] if out else S[2, k],
             O[3, k] if out else S[3, k], O[4, k] if out else S[4, k], O[5, k] if out else S[5, k])
        store(Y, i, y, three)
        flags[i] = 0 if out else 1
        done += 1 if out else 0
        rested += 1 if O[6, k] == 1.0 else 0
        total = y[0] + y[1] + y[2] + y[3] + y[4] + y[5]
        bad += 0 if (total - total == 0.0) | (not out) else 1
    return done, rested, bad


#: kind code -> its compiled :func:`_rest_block` (salted with the sources it inlines, like the pass)
REST_BLOCKS = {kind: njit(**_JIT)(copy_function(_rest_block, f"_{name}{source_salt((contact,))}",
                                                {**globals(), "REST_KIND": kind}))
               for kind, name in ((PLANE, "plane"), (SPHERE, "sphere"), (BOX, "box"))}


def _solo_plane(flags: tuple[int, ...]) -> dict:
    """The globals of a variant that depend on its slots together: ``SOLO_PLANE`` (its only collider is a
    plane: the event pass then takes resting and sliding particles the short way,
    :func:`~particleviz.kernels.contact.plane_rest_step`), ``SOLO_AXIS`` and ``SOLO_CURVED`` (the only
    slot holds an inline-rest code, see below)."""
    k = flags[3:7]
    planes = (PLANE, PLANE_X, PLANE_Y, PLANE_Z, *AXIS_REST_CODES)
    alone = all(c == NO_COLLIDER for c in k[1:])
    solo = k[0] in planes and alone
    axis = AXIS_REST_CODES.index(k[0]) if solo and k[0] in AXIS_REST_CODES else -1
    curved = {SPHERE_REST: SPHERE, BOX_REST: BOX}.get(k[0], NO_COLLIDER) if alone else NO_COLLIDER
    solids = {SPHERE: SPHERE, SPHERE_REST: SPHERE, BOX: BOX, BOX_REST: BOX}
    solid = solids.get(k[0], NO_COLLIDER) if alone else NO_COLLIDER
    # the compacted resting step: a large scene (a small one stays in the cache anyway) whose lone plane,
    # ball or box has no inline-rest code on
    inline = axis >= 0 or curved != NO_COLLIDER
    compact = NO_COLLIDER if not flags[7] or inline else (PLANE if solo else solid)
    rest: dict[str, Any] = {"COMPACT_REST": compact}
    if compact != NO_COLLIDER:
        rest["REST_BLOCK"] = REST_BLOCKS[compact]
    if compact in (SPHERE, BOX):  # the pass's own test only passes candidates on: the exact one follows
        rest["K0"] = near_sphere if compact == SPHERE else near_box
    return {"SOLO_PLANE": solo, "SOLO_AXIS": axis, "SOLO_CURVED": curved, "SOLO_SOLID": solid, **rest}


@register_jitable
def inline_rest_due(count, n, share, on):
    """Whether the next step takes the inline resting path, from the last step's ``count`` of rested
    particles of ``n`` and whether it took it (``on``): more than ``1/share`` rested, or more than
    ``1/(2 share)`` while on. Plain Python from :func:`inline_rest_slots`, compiled inside
    ``run_symplectic``'s loop: one rule for both paths."""
    return count * share > n or (on and 2 * count * share > n)


def rest_share(code: int, share: int) -> int:
    """The share for :func:`inline_rest_due` of a scene whose only collider has the slot ``code``:
    ``share`` (the plane's) for an axis plane, ``share // SOLID_SHARE`` for a solid ball or box, whose
    resting particles the event pass's compacted step (:func:`_rest_block`) takes for less than the
    inline step costs every particle up to about a quarter of them resting (measured on 10^6 drops, one
    thread: at 10 % resting 0.37-0.45 of the collision-free step against 0.28-0.31 inline; at 30 % about
    even; at 50 % 0.18-0.20 against 0.24-0.30)."""
    return share // SOLID_SHARE if code in (SPHERE, BOX, SPHERE_REST, BOX_REST) else share


def compact_flag(n: int) -> int:
    """The fused pass's COMPACT switch for ``n`` particles: 1 from :data:`COMPACT_MIN` (the variant with
    the compacted resting step; the same numbers either way)."""
    return 1 if n >= COMPACT_MIN else 0


def inline_rest_slots(slots: tuple[int, ...], rested: Any, n: int, share: int) -> tuple[int, ...]:
    """The fused pass's slot codes for the next step: where the scene's only collider is an axis plane,
    a solid ball or a solid box (``contact.INLINE_REST_CODES``), its inline-rest code once more than
    ``1/share`` of the ``n`` particles rested in the last step, kept while more than ``1/(2 share)`` do
    (so that a count wavering at the threshold does not change the variant every step; a compiled run
    returns to Python at each change), else ``slots`` as they are. ``rested`` (int64 ``(2,)``): the last
    step's count, and whether the inline code was chosen (written here). The one rule both the
    per-step and the compiled paths follow (``run_symplectic`` applies it inside its loop)."""
    code = INLINE_REST_CODES.get(slots[0])
    share = rest_share(slots[0], share)
    on = code is not None and not any(slots[1:]) and inline_rest_due(int(rested[0]), n, share, rested[1] != 0)
    rested[1] = 1 if on else 0
    if code is None or not on:
        return slots
    return (code, *slots[1:])


SOLO_PLANE = False
#: the axis of the scene's only collider when it is an axis-aligned plane with the inline-rest code
#: (``contact.AXIS_REST_CODES``), else -1 (compile time): then resting and sliding on it are resolved
#: inline, branch-free (contact.axis_plane_rest_step)
SOLO_AXIS = -1
#: SPHERE or BOX when the only slot holds ``contact.SPHERE_REST`` or ``BOX_REST`` (compile time): then
#: resting and sliding on that solid are resolved inline, branch-free (contact.sphere_rest_step,
#: contact.box_rest_step), else NO_COLLIDER
SOLO_CURVED = NO_COLLIDER
#: SPHERE or BOX when the only collider is that solid, with either code (compile time; the event pass
#: counts the particles resting on it), else NO_COLLIDER
SOLO_SOLID = NO_COLLIDER
#: PLANE, SPHERE or BOX when the only collider is that and no inline-rest code is on (compile time): then
#: each block's detected particles first take :func:`_rest_block`, else NO_COLLIDER
COMPACT_REST = NO_COLLIDER
#: the variant's :data:`REST_BLOCKS` function (compile time; None where COMPACT_REST is NO_COLLIDER)
REST_BLOCK: Any = None


@specialised(("DIM3", "UNIFORM", "USE_F", "K0", "K1", "K2", "K3", "COMPACT"), size="n",
             choices={k: QUICK for k in ("K0", "K1", "K2", "K3")}, depends=(contact,), derive=_solo_plane)
def symplectic_euler_step(Y, F, inv_mass, free, g, drag_k, h, n, inv_m0, C, codes, rest_speed, flags, rested):
    """One symplectic-Euler step of the first ``n`` particles with up to four fused colliders, in place.

    Per particle: :func:`kick_drift`, then each slot's detection ``QUICK[K0..K3]`` (branch-free, so the
    loop vectorises). An undetected particle's new state is written; a detected one keeps its start
    state and is flagged in ``flags`` ``(cap,)`` uint8. The pass runs in blocks of EVENT_BLOCK particles;
    after each block, while its state is still in the cache, a serial pass over the block's flagged ones
    (:func:`_events`; first, with a lone plane, ball or box, :func:`_rest_block` for the resting ones)
    takes the kick and drift again and resolves their events with the one contact implementation
    (:func:`~particleviz.kernels.contact.resolve_particle`, the colliders' rows ``C`` ``(FUSED_SLOTS,
    PARAM_COLUMNS)`` with kind codes ``codes`` ``(k,)``). ``Y`` ``(2, dim, cap)``, ``F`` ``(dim, cap)``
    (read only if USE_F), ``inv_mass``/``free`` ``(cap,)`` (read as UNIFORM says; with 1 every particle
    is free with inverse mass ``inv_m0``), ``g`` ``(dim,)``. Compile-time switches: DIM3 (else 2-D),
    UNIFORM (the plan's ``mass_code``: 1 unit masses, 2 per-particle masses with none pinned, 0
    per-particle masses and free flags), USE_F, K0..K3. Every particle is independent, so the result is
    bit-identical for any thread count.

    When the only collider is an axis-aligned plane, particles resting or sliding on it are resolved
    either by the event pass's short path (slot code ``PLANE_X/Y/Z``) or inline, branch-free, for every
    particle (slot code ``PLANE_X/Y/Z_REST``: SOLO_AXIS), the same numbers either way (up to the sign of
    a zero); likewise a solid ball or box (``SPHERE_REST``, ``BOX_REST``: SOLO_CURVED), whose inline
    step takes the operations of the event pass's short way
    (:func:`~particleviz.kernels.contact.rest_short`), so the same numbers. Below that share of resting
    particles (:func:`rest_share`), a lone plane's, ball's or box's resting ones take
    :func:`_rest_block` (COMPACT_REST), and a lone ball or box is detected in the pass by the cheap
    ``near_sphere`` / ``near_box`` (the exact test follows there).
    ``rested[0]`` (int64, out) counts the particles that rested this step, from which the integrator
    picks the next step's code (:func:`inline_rest_slots`).

    Returns the number of particles whose new state is not finite (the watchdog needs no extra pass; an
    integer count, because a floating-point reduction would pin the loop to scalar order).
    """
    g0 = g[0]
    g1 = g[1]
    g2 = g[2] if DIM3 else 0.0
    c0 = _row(C, 0)
    c1 = _row(C, 1)
    c2 = _row(C, 2)
    c3 = _row(C, 3)
    bad = 0
    resting = 0
    # the switches as runtime values for REST_BLOCK (one compiled copy for all variants, not one for each)
    three = np.int64(DIM3) != 0
    mass_code = np.int64(UNIFORM)
    use_f = np.int64(USE_F) != 0
    # unsigned indices: numba then adds no negative-index wraparound, which keeps the loop vectorising
    size = np.uint64(n)
    block = np.uint64(EVENT_BLOCK)
    for b in prange((n + EVENT_BLOCK - 1) // EVENT_BLOCK):
        lo = np.uint64(b) * block
        hi = min(lo + block, size)
        hits = 0
        bad_b = 0
        rest_b = 0
        for i in range(lo, hi):
            if UNIFORM == 1:
                moving = True
                im = inv_m0
            elif UNIFORM == 2:  # per-particle masses, none pinned: no free flags to read or select on
                moving = True
                im = inv_mass[i]
            else:
                moving = free[i] > 0.0
                im = inv_mass[i]
            p0, p1, p2, v0, v1, v2, f0, f1, f2 = _load(Y, F, i, DIM3, USE_F)
            x0, x1, x2, w0, w1, w2 = kick_drift(p0, p1, p2, v0, v1, v2, f0, f1, f2, g0, g1, g2, drag_k, im,
                                                moving, h)
            hit = (K0(c0, x0, x1, x2, p0, p1, p2) | K1(c1, x0, x1, x2, p0, p1, p2)
                   | K2(c2, x0, x1, x2, p0, p1, p2) | K3(c3, x0, x1, x2, p0, p1, p2)) & moving
            if SOLO_AXIS >= 0:
                rests, x0, x1, x2, w0, w1, w2 = axis_plane_rest_step(c0, SOLO_AXIS, p0, p1, p2, v0, v1, v2,
                                                                     x0, x1, x2, w0, w1, w2, rest_speed, hit)
                rest_b += 1 if hit & rests else 0
                hit = hit & (not rests)
            elif SOLO_CURVED == SPHERE:
                rests, x0, x1, x2, w0, w1, w2 = sphere_rest_step(c0, p0, p1, p2, v0, v1, v2, x0, x1, x2, w0,
                                                                 w1, w2, rest_speed, hit)
                rest_b += 1 if hit & rests else 0
                hit = hit & (not rests)
            elif SOLO_CURVED == BOX:
                rests, x0, x1, x2, w0, w1, w2 = box_rest_step(c0, p0, p1, p2, v0, v1, v2, x0, x1, x2, w0, w1,
                                                              w2, rest_speed, hit)
                rest_b += 1 if hit & rests else 0
                hit = hit & (not rests)
            # a detected particle keeps its start state for the event pass
            x0 = p0 if hit else x0
            x1 = p1 if hit else x1
            x2 = p2 if hit else x2
            w0 = v0 if hit else w0
            w1 = v1 if hit else w1
            w2 = v2 if hit else w2
            Y[0, 0, i] = x0
            Y[0, 1, i] = x1
            Y[1, 0, i] = w0
            Y[1, 1, i] = w1
            if DIM3:
                Y[0, 2, i] = x2
                Y[1, 2, i] = w2
            flags[i] = 1 if hit else 0
            hits += 1 if hit else 0
            total = x0 + x1 + x2 + w0 + w1 + w2  # inf or nan if any component is
            bad_b += 0 if (total - total == 0.0) | hit else 1
        if COMPACT_REST != NO_COLLIDER:  # (nested: numba prunes a branch on constants only)
            if hits > 0:
                cr = REST_BLOCK(Y, F, inv_mass, g0, g1, g2, drag_k, h, lo, hi, np.int64(hits), inv_m0, C,
                                rest_speed, flags, three, mass_code, use_f)
                hits -= cr[0]
                rest_b += cr[1]
                bad_b += cr[2]
        if hits > 0:  # the block's detected particles, while its data are still in the cache
            e = _events(Y, F, inv_mass, free, g0, g1, g2, drag_k, h, lo, hi, inv_m0, C, codes, rest_speed,
                        flags, DIM3, UNIFORM, USE_F, SOLO_PLANE, SOLO_SOLID)
            bad_b += e[0]
            rest_b += e[1]
        bad += bad_b
        resting += rest_b
    rested[0] = resting
    return bad
