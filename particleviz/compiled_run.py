"""Runs that stay in compiled code between frames: the compiled scene program and its runner.

When a scene uses only built-in forces, colliders and integrators, :meth:`Simulation.run` advances all
the steps between two frames in one call of a compiled loop (:mod:`particleviz.kernels.step_loops`)
instead of one Python call per kernel per step. Every part of the scene opts in through a protocol
method that returns a small typed record, or None when it must run in Python:

- ``Force.compiled(n)``: :class:`SpringSet` (``DampedSprings``) or :class:`MouseRecord`
  (``MouseSpring``); gravity and drag are already folded into the force plan (``Force.folded``);
- colliders: the same :class:`~particleviz.records.FusedCollider` record ``Collider.fused()`` gives
  the fused symplectic-Euler pass (one typed description of a collider for both). Under symplectic Euler
  the colliders the simulation fuses run in the compiled loop through the very step kernel
  ``Simulation.step`` calls; every collider resolved after the step (all of them under the other
  integrators, a fifth one under symplectic Euler) must give ``Collider.contact_record()`` (the built-in
  ones that keep their own ``resolve``);
- ``Integrator.compiled()``: :class:`IntegratorRecord` (symplectic Euler, Euler, midpoint, RK4, Verlet,
  RK23, RK45, DOP853; implicit Euler runs in Python).

:func:`why_not` is the one place that says whether the next steps can run compiled (one line per
condition); everything it refuses runs the per-step path unchanged. A compiled run is the per-step path
bit for bit: the loops call the same kernels in the same order, count the same force evaluations, keep
the simulation's clock (``t = origin + steps * dt``), carry the integrators' state between steps and
frames (Verlet's acceleration, the adaptive substep and first-same-as-last stage), and stop at the first
step whose state is not finite, which raises the same :class:`~particleviz.errors.StabilityError`.
"""

from __future__ import annotations

import time as _time
from typing import TYPE_CHECKING

import numpy as np

from .errors import StabilityError
from .records import FusedColliders, MouseRecord, SpringSet

if TYPE_CHECKING:  # pragma: no cover
    from .simulation import Simulation

#: particles from which a run steps in Python again: there the per-step kernels (specialised at compile
#: time, threaded) are faster than the compiled loop's serial ones and Python's per-step cost is small
MAX_PARTICLES = 20_000
#: wall-clock seconds a compiled chunk may last before control returns to Python (Ctrl-C, reset
#: requests, progress)
MAX_CHUNK_SECONDS = 0.2


def why_not(sim: Simulation) -> str | None:
    """Why the next steps of ``sim`` cannot run compiled, or None when they can. One line per condition."""
    system = sim.system
    if sim.controllers:
        return "controllers run before every step"
    if sim.emitters:
        return "emitters run before every step"
    if system.plan().constrained:
        return "constraints are enforced in Python"
    if system.n > MAX_PARTICLES:
        return f"more than {MAX_PARTICLES} particles: the per-step kernels are faster"
    if sim.integrator.compiled() is None:
        return f"integrator {sim.integrator.name!r} runs in Python"
    for force in system.plan().accumulating:
        if force.compiled(system.n) is None:
            return f"force {type(force).__name__} runs in Python"
    for collider in sim._post_colliders:  # the fused ones run in the step kernel, as step() runs them
        if collider.contact_record() is None:
            return f"collider {type(collider).__name__} runs in Python"
    return None


# ---------------------------------------------------------------------------------------------- program
def pack_forces(system, n: int) -> tuple:
    """The force pass of ``system`` as the compiled loops' ``prog = (I, Fl, S, FS)``.

    ``I`` (int64) starts with a header (``kernels.step_loops.H_*``: where each segment starts, and the
    number of operations), then the segments: operation kinds (0 spring set, 1 mouse spring) and their
    set or mouse number, spring-set offsets, endpoints ``si``/``sj``, per set (damped, uniform_k), the
    CSR row pointers (n+1 per set), per-set offsets into the neighbour lists, ``nbr``/``spr`` (3-D) and
    ``csr_spring`` (2-D) lists, mouse particles. ``Fl`` (float64): ``rest``, ``ks``, ``kd``, per set
    (ks0, kd0), ``csr_sign``, per mouse (anchor..., ks, kd). Segment order follows the system's force
    pass, so the compiled pass sums in the same order as the per-step one.
    """
    from .kernels import step_loops as km

    dim = system.dim
    ops, oarg, sets, mice = [], [], [], []
    for force in system.plan().accumulating:
        rec = force.compiled(n)
        if isinstance(rec, SpringSet):
            ops.append(0)
            oarg.append(len(sets))
            sets.append(rec)
        elif isinstance(rec, MouseRecord):
            ops.append(1)
            oarg.append(len(mice))
            mice.append(rec)
        else:  # pragma: no cover - why_not refused the scene
            raise TypeError(f"{type(force).__name__}.compiled() returned {type(rec).__name__}")
    soff = np.concatenate([[0], np.cumsum([s.si.size for s in sets], dtype=np.int64)])
    poff = np.concatenate([[0], np.cumsum([s.csr_spring.size for s in sets], dtype=np.int64)])
    ints = {
        km.H_OPS: ops, km.H_OARG: oarg, km.H_SOFF: soff,
        km.H_SI: [s.si for s in sets], km.H_SJ: [s.sj for s in sets],
        km.H_SFLAG: [[int(s.damped), int(s.uniform_k)] for s in sets],
        km.H_PTR: [s.csr_ptr for s in sets], km.H_POFF: poff,
        km.H_NBR: [s.nbr for s in sets], km.H_SPR: [s.spr for s in sets],
        km.H_CSPR: [s.csr_spring for s in sets], km.H_MIDX: [r.index for r in mice],
    }
    floats = {
        km.H_REST: [s.rest for s in sets], km.H_KS: [s.ks for s in sets], km.H_KD: [s.kd for s in sets],
        km.H_SK0: [[s.ks0, s.kd0] for s in sets], km.H_CSGN: [s.csr_sign for s in sets],
        km.H_MPAR: [[*r.anchor, r.stiffness, r.damping] for r in mice],
    }

    def flat(parts, dtype) -> np.ndarray:
        arrays = [np.asarray(p, dtype).ravel() for p in parts] if len(parts) else []
        return np.concatenate(arrays) if arrays else np.zeros(0, dtype)

    header = np.zeros(km.HEADER, np.int64)
    int_parts, at = [], km.HEADER
    for key, parts in ints.items():
        seg = flat(parts, np.int64)
        header[key] = at
        int_parts.append(seg)
        at += seg.size
    float_parts, at = [], 0
    for key, parts in floats.items():
        seg = flat(parts, np.float64)
        header[key] = at
        float_parts.append(seg)
        at += seg.size
    header[km.H_NOPS] = len(ops)
    m = int(soff[-1])
    I = np.ascontiguousarray(np.concatenate([header, *int_parts]))
    Fl = np.ascontiguousarray(np.concatenate([np.zeros(0), *float_parts]))
    return I, Fl, np.zeros(m), np.zeros((dim, m))


def _collider_program(sim: Simulation) -> tuple:
    """The adapter to the simulation's collider split (``Simulation._prepare``), from the colliders'
    :class:`~particleviz.integrators.FusedCollider` records.

    Returns ``(slots, table, codes, fused_rest_speed, cols)``: the fused pass's slot kind codes, its
    parameter rows and the codes of its filled slots (``pack_fused`` of what ``Simulation.step`` hands
    the integrator, converted as ``SymplecticEuler.step`` converts it; empty under the non-fusing
    integrators) and its rest speed, and the colliders resolved after the step as the contact table
    ``cols = (codes, rows)`` that ``Simulation.step`` hands the contact pass.
    """
    from .integrators.symplectic import pack_fused

    dim = sim.system.dim
    fused = sim._fused  # what Simulation.step hands the integrator (None under the non-fusing ones)
    if fused is None:
        fused = FusedColliders.none()
    slots, table, codes = pack_fused(fused, dim)
    return slots, table, codes, float(fused.rest_speed), contact_arrays(sim._contact, sim.system)


def contact_arrays(contact, system) -> tuple:
    """A :class:`~particleviz.contact.ContactPass` as the compiled loops' ``cols`` (see
    :mod:`particleviz.kernels.step_loops`): its tables and its own buffers (empty tables without one)."""
    from .kernels.contact import PARAM_COLUMNS

    none = (np.zeros(0, np.int64), np.zeros((0, PARAM_COLUMNS)))
    if contact is None:
        codes, table, smooth = *none, none
    else:
        codes, table, smooth = contact.codes, contact.table, contact.smooth or none
    cap = system.capacity
    if contact is not None and contact.active.shape[0] != cap:
        contact.active = np.zeros(cap, np.int64)
        contact.pushing = np.zeros(cap, np.uint8)
    active = contact.active if contact is not None else np.zeros(cap, np.int64)
    pushing = contact.pushing if contact is not None else np.zeros(cap, np.uint8)
    return (codes, table, smooth[0], smooth[1], active, pushing, np.zeros(1, np.int64))


class Program:
    """A scene compiled for :func:`advance`: the force program, the colliders and the integrator's loop,
    built once per change of the scene (or of a force's parameters: ``system.edits``)."""

    def __init__(self, sim: Simulation) -> None:
        system = sim.system
        self.kind = sim.integrator.compiled().kind
        self.n = system.n
        self.prog = pack_forces(system, system.n)
        codes, self.table, self.fcodes, self.fused_rest_speed, self.cols = _collider_program(sim)
        self.flags_buf = np.zeros(system.capacity, np.uint8)
        packed = getattr(sim.integrator, "_packed", None)  # the per-step path's count, shared
        self.rested = packed[6] if packed is not None and len(packed) > 6 else np.zeros(1, np.int64)
        plan = system.plan()
        #: the switches of the step kernel variant (and of its run_symplectic loop), as
        #: SymplecticEuler.step picks them: 3-D, the mass code, the accumulator written, the slot kinds
        self.flags = (int(system.dim == 3), plan.mass_code, int(bool(plan.accumulating)), *codes)
        self.need_prev = bool(sim._needs_prev)
        #: 1 when the last chunk's contacts bumped ``system.edits`` (see Simulation._advance)
        self.bumped = 0
        dim, cap = system.dim, system.capacity
        self.XP = np.zeros((2, dim, cap))
        if self.kind in ("euler", "midpoint", "rk4"):
            self.K = np.zeros((5, 2, dim, cap))
        elif self.kind == "verlet":
            self.VH = np.zeros((dim, cap))


def advance(sim: Simulation, program: Program, steps: int) -> int:
    """Advance ``sim`` by up to ``steps`` steps in one compiled call; returns the steps taken (all of
    them unless a step's state became non-finite, which raises :class:`StabilityError` as the per-step
    path does, after the state, clock and counters were brought up to that step)."""
    from .integrators.base import stamp_valid
    from .kernels import step_loops as ms

    system, integ = sim.system, sim.integrator
    b = system.buffers()
    n, dt = system.n, sim.dt
    plan = system.plan()
    origin, cstep, _ = sim._clock
    step0, t0 = sim.step_count, system.time
    stats = np.zeros(7, np.int64)
    fstats = np.zeros(2)
    kind, prog, cols = program.kind, program.prog, program.cols
    rest_speed = float(sim.rest_speed)
    start = _time.perf_counter()
    if kind == "symplectic_euler":
        loop = ms.run_symplectic[program.flags].serial
        status = loop(b.y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k, n, plan.inv_m0, prog,
                      program.table, program.fcodes, program.flags_buf, program.rested,
                      program.fused_rest_speed, cols,
                      program.need_prev, program.XP,
                      rest_speed, dt, steps, stats)
    elif kind in ("euler", "midpoint", "rk4"):
        method = ("euler", "midpoint", "rk4").index(kind)
        status = ms.run_fixed(method, b.y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k, n, prog, cols,
                              program.need_prev, program.XP, program.K, rest_speed, dt, steps, stats)
    elif kind == "verlet":
        integ._buffers(system, 0)
        valid = stamp_valid(integ._a_stamp, (system.version, system.edits, t0))
        status = ms.run_verlet(b.y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k, n, prog,
                               plan.velocity_dependent, valid, integ._a, program.VH, cols, program.need_prev,
                               program.XP, rest_speed, dt, steps, stats)
    else:
        if integ._h is None:  # Hairer's starting step, as the first per-step call takes it
            integ._h = integ._initial_step(system, dt)
        bufs = integ._buffers(system, integ._n_buffers)
        dop = kind == "dop853"
        tmp, y1 = bufs[0], bufs[1]
        E5, E3 = (bufs[2], bufs[3]) if dop else (tmp, y1)
        e5, e3 = (integ._e5, integ._e3) if dop else (integ.e, integ.e)
        valid = stamp_valid(integ._fsal_stamp, (system.version, system.edits, t0))
        status = ms.run_embedded(dop, b.y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k, n, prog,
                                 integ.c, np.ascontiguousarray(integ.A), integ.b, integ.e, e5, e3,
                                 float(integ.error_order), integ._K, tmp, y1, E5, E3, integ.rtol, integ.atol,
                                 integ.max_substeps, valid, float(integ._h), cols, program.need_prev,
                                 program.XP, rest_speed, t0, float(origin), cstep, step0, dt, steps, stats,
                                 fstats)
    elapsed = _time.perf_counter() - start
    done = int(stats[0])
    system.force_evaluations += int(stats[1])
    program.bumped = 1 if stats[2] else 0
    if program.bumped:
        system.edits += 1  # collision responses wrote into the state: cached derivatives are stale
    if done:
        sim.step_count = step0 + done
        system.time = origin + (sim.step_count - cstep) * dt
        sim.last_step_seconds = elapsed / done
    carried = (system.version, system.edits, system.time) if stats[3] == 0 and not stats[6] else None
    if kind == "verlet":
        integ._a_stamp = carried
    elif kind in ("embedded", "dop853"):
        integ._h = float(fstats[1])
        integ.accepted += int(stats[4])
        integ.rejected += int(stats[5])
        if status != 2 and status != 3:
            integ._fsal_stamp = carried
        else:  # the failing step changed the state mid-frame, as the per-step path leaves it
            integ._fsal_stamp = None
    if status == 1:
        t_fail = t0 if done == 1 else origin + (step0 + done - 1 - cstep) * dt
        y = system._y[:, :, :n]
        idx = np.flatnonzero(~np.all(np.isfinite(y), axis=(0, 1)))
        raise StabilityError(sim.step_count, t_fail, idx,
                             hint=f"try a smaller dt than {dt:g} s or integrator='implicit_euler'")
    if status == 2:
        raise RuntimeError(f"{integ.name}: step size underflow at t = {fstats[0]:.9g} s")
    if status == 3:
        raise RuntimeError(f"{integ.name}: more than {integ.max_substeps} substeps in one frame at "
                           f"t = {float(fstats[0])}")
    return done
