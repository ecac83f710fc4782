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
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from .clock import Clock, stability_error
from .errors import StepSizeError
from .records import FusedColliders, MouseRecord, SpringSet

if TYPE_CHECKING:  # pragma: no cover
    from .contact import ContactPass
    from .integrators.base import Integrator
    from .step_plan import StepPlan
    from .system import ParticleSystem

#: particles from which a run steps in Python again: there the per-step kernels (specialised at compile
#: time, threaded) are faster than the compiled loop's serial ones and Python's per-step cost is small
MAX_PARTICLES = 20_000
#: springs (all sets, 3-D) from which a run steps in Python: the per-step spring passes (the scatter,
#: the run pass) are specialised and vectorised, the compiled loop's gather is not. Measured on grid
#: cloths under symplectic Euler, one thread, compiled / per-step time, springs listed row by row: 0.90
#: at 1,038 springs, 1.12 at 1,766, 1.49 at 3,218, 1.79 at 5,826; shuffled: 0.90, 1.18, 1.30, 1.50
MAX_SPRINGS = 1_500
#: wall-clock seconds a compiled chunk may last before control returns to Python (Ctrl-C, reset
#: requests, progress)
MAX_CHUNK_SECONDS = 0.2


def why_not(system: ParticleSystem, integrator: Integrator, plan: StepPlan, *, controllers: bool = False,
            emitters: bool = False) -> str | None:
    """Why the next steps of ``system`` under ``integrator`` and ``plan`` cannot run compiled, or None
    when they can. One line per condition; ``controllers``/``emitters``: the simulation has some."""
    if controllers:
        return "controllers run before every step"
    if emitters:
        return "emitters run before every step"
    if system.plan().constrained:
        return "constraints are enforced in Python"
    if system.n > MAX_PARTICLES:
        return f"more than {MAX_PARTICLES} particles: the per-step kernels are faster"
    if integrator.compiled() is None:
        return f"integrator {integrator.name!r} runs in Python"
    springs = 0
    for force in system.plan().accumulating:
        rec = force.compiled(system.n)
        if rec is None:
            return f"force {type(force).__name__} runs in Python"
        springs += rec.si.size if isinstance(rec, SpringSet) else 0
    if system.dim == 3 and springs > MAX_SPRINGS:
        return f"more than {MAX_SPRINGS} springs: the per-step spring pass is faster"
    for collider in plan.post_colliders:  # the fused ones run in the step kernel, as step() runs them
        if collider.contact_record() is None:
            return f"collider {type(collider).__name__} runs in Python"
    return None


# ---------------------------------------------------------------------------------------------- program
def pack_forces(system: ParticleSystem, n: int) -> tuple:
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
    ops: list[int] = []
    oarg: list[int] = []
    sets: list[SpringSet] = []
    mice: list[MouseRecord] = []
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
        km.H_CSPR: [s.csr_spring for s in sets], km.H_MIDX: [r.particle for r in mice],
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


def contact_arrays(contact: ContactPass | None, system: ParticleSystem) -> tuple:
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
    built once per change of the scene (or of a force's parameters: ``system.edits``).

    Args:
        system, integrator: the scene and what steps it. plan: their
            :class:`~particleviz.step_plan.StepPlan` (what the integrator fuses, the contact pass after
            the step).
    """

    def __init__(self, system: ParticleSystem, integrator: Integrator, plan: StepPlan) -> None:
        from .integrators.symplectic import pack_fused

        record = integrator.compiled()
        if record is None:  # pragma: no cover - why_not refused the scene
            raise ValueError(f"integrator {integrator.name!r} has no compiled loop")
        self.kind = record.kind
        self.n = system.n
        self.prog = pack_forces(system, system.n)
        #: the fused pass's slot kind codes, its parameter rows and the codes of its filled slots (as
        #: SymplecticEuler.step packs what the plan fuses; empty under the non-fusing integrators)
        fused = plan.fused if plan.fused is not None else FusedColliders.none()
        codes, self.table, self.fcodes = pack_fused(fused, system.dim)
        self.fused_rest_speed = float(fused.rest_speed)
        #: the colliders resolved after the step, as the contact pass's arrays
        self.cols = contact_arrays(plan.contact, system)
        self.rest_speed = float(plan.rest_speed)
        self.flags_buf = np.zeros(system.capacity, np.uint8)
        forces = system.plan()
        #: the switches of the step kernel variant (and of its run_symplectic loop), as
        #: SymplecticEuler.step picks them: 3-D, the mass code, the accumulator written, the slot kinds
        self.flags = (int(system.dim == 3), forces.mass_code, int(bool(forces.accumulating)), *codes)
        self.need_prev = bool(plan.needs_prev)
        #: 1 when the last chunk's contacts bumped ``system.edits`` (see Simulation._advance)
        self.bumped = 0
        dim, cap = system.dim, system.capacity
        self.XP = np.zeros((2, dim, cap))
        if self.kind in ("euler", "midpoint", "rk4"):
            self.K = np.zeros((5, 2, dim, cap))
        elif self.kind == "verlet":
            self.VH = np.zeros((dim, cap))


class Chunk(NamedTuple):
    """What one :func:`advance` did: ``steps`` taken, their wall-clock ``seconds``, and the error that
    ended it early (a :class:`~particleviz.errors.StabilityError` or the adaptive step's
    ``RuntimeError``), for the caller to raise once it has counted the steps."""

    steps: int
    seconds: float
    error: Exception | None


def _run_loop(program: Program, system: ParticleSystem, integrator: Any, carried: Any, clock: Clock,
              step0: int, steps: int, stats: np.ndarray, fstats: np.ndarray) -> int:
    """One call of the integrator's compiled loop over up to ``steps`` steps; returns its status."""
    from .kernels import step_loops as ms

    b = system.buffers()
    n, dt, t0 = system.n, clock.dt, system.time
    plan = system.plan()
    kind, prog, cols = program.kind, program.prog, program.cols
    rest_speed = program.rest_speed
    if kind == "symplectic_euler":
        from .kernels.symplectic import INLINE_REST, compact_flag, inline_rest_slots

        done = 0
        while True:  # a variant stops where the rested count calls for the other (SWITCH_STATUS)
            slots = inline_rest_slots(program.flags[3:], carried.rested, n, INLINE_REST)
            loop = ms.run_symplectic[(*program.flags[:3], *slots, compact_flag(n))].serial
            status = loop(b.y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k, n, plan.inv_m0, prog,
                          program.table, program.fcodes, program.flags_buf, carried.rested,
                          program.fused_rest_speed, cols, program.need_prev, program.XP,
                          rest_speed, dt, steps - done, stats)
            done += int(stats[0])
            stats[0] = done
            if status != ms.SWITCH_STATUS:
                return status
    if kind in ("euler", "midpoint", "rk4"):
        method = ("euler", "midpoint", "rk4").index(kind)
        return ms.run_fixed(method, b.y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k, n, prog, cols,
                            program.need_prev, program.XP, program.K, rest_speed, dt, steps, stats)
    if kind == "verlet":
        return ms.run_verlet(b.y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k, n, prog,
                             plan.velocity_dependent, carried.valid, carried.a, program.VH, cols,
                             program.need_prev, program.XP, rest_speed, dt, steps, stats)
    c = carried
    return ms.run_embedded(kind == "dop853", b.y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k, n, prog,
                           integrator.c, np.ascontiguousarray(integrator.A), integrator.b, integrator.e,
                           c.e5, c.e3, float(integrator.error_order), c.K, c.tmp, c.y1, c.E5, c.E3,
                           integrator.rtol, integrator.atol, integrator.max_substeps, c.fsal_valid,
                           float(c.h), cols, program.need_prev, program.XP, rest_speed, t0,
                           float(clock.origin), clock.origin_step, step0, dt, steps, stats, fstats)


def advance(program: Program, system: ParticleSystem, integrator: Any, clock: Clock, step0: int,
            steps: int) -> Chunk:
    """Advance ``system`` by up to ``steps`` steps of ``clock.dt`` in one compiled call, from step count
    ``step0``. All of them are taken unless a step's state became non-finite or the adaptive step
    failed; either way the state, ``system.time`` (from ``clock``), the force-evaluation count and what
    the integrator carries (``carry``/``restore``) are brought up to the last step taken, and the error
    is returned in the :class:`Chunk`, not raised."""
    t0 = system.time
    dt = clock.dt
    stats = np.zeros(7, np.int64)
    fstats = np.zeros(2)
    carried = integrator.carry(system, dt)
    start = _time.perf_counter()
    status = _run_loop(program, system, integrator, carried, clock, step0, steps, stats, fstats)
    elapsed = _time.perf_counter() - start
    done = int(stats[0])
    system.force_evaluations += int(stats[1])
    program.bumped = 1 if stats[2] else 0
    if program.bumped:
        system.edits += 1  # collision responses wrote into the state: cached derivatives are stale
    if done:
        system.time = clock.time(step0 + done)
    # what a step carries on holds only after a step without contacts whose state was handed on finite
    holds = bool(stats[3] == 0 and not stats[6])
    if program.kind == "verlet":
        integrator.restore(system, carried._replace(valid=holds))
    elif program.kind in ("embedded", "dop853"):
        fsal = holds and status not in (2, 3)  # a failed frame changed the state mid-frame
        integrator.restore(system, carried._replace(h=float(fstats[1]), fsal_valid=fsal,
                                                    accepted=int(stats[4]), rejected=int(stats[5])))
    error: Exception | None = None
    if status == 1:
        t_fail = t0 if done == 1 else clock.time(step0 + done - 1)
        error = stability_error(step0 + done, t_fail, system.buffers().y[:, :, :system.n], dt)
    elif status in (2, 3):  # the step after the last one done failed
        t_fail = t0 if done == 0 else clock.time(step0 + done)
        error = StepSizeError("underflow" if status == 2 else "substeps", integrator.name, float(fstats[0]),
                              integrator.max_substeps, step0 + done + 1, t_fail)
    return Chunk(done, elapsed, error)
