"""Split methods that use positions and accelerations separately: symplectic Euler, velocity Verlet."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .. import kernels
from ..contact import contact_table
from ..kernels import symplectic as sym
from ..records import FusedColliders
from .base import Integrator, register, stamp_valid


def pack_fused(colliders: FusedColliders, dim: int) -> tuple[tuple[int, ...], np.ndarray, np.ndarray]:
    """The kernel's form of ``colliders``: the kind code of each of the ``FUSED_SLOTS`` slots (0 = empty),
    their ``(FUSED_SLOTS, PARAM_COLUMNS)`` parameter rows and the codes of the filled slots as an array
    (see :func:`~particleviz.contact.contact_table`)."""
    items = colliders.items
    if len(items) > sym.FUSED_SLOTS:
        raise ValueError(f"a fused pass takes at most {sym.FUSED_SLOTS} colliders, got {len(items)}")
    codes, table = contact_table(items, dim, sym.FUSED_SLOTS)
    slots = tuple(int(c) for c in codes) + (sym.NO_COLLIDER,) * (sym.FUSED_SLOTS - len(items))
    return slots, table, codes


class SymplecticCarry(NamedTuple):
    """Symplectic Euler's ``rested`` (2,) int64: how many particles rested in the last step and whether
    it took the inline resting path, from which the next step's path is chosen
    (:func:`~particleviz.kernels.symplectic.inline_rest_slots`)."""

    rested: np.ndarray


class VerletCarry(NamedTuple):
    """Velocity Verlet's acceleration of the current state ``a`` (dim, capacity) m/s^2, and whether it
    is ``valid`` (the closing kick's evaluation is the next step's first)."""

    a: np.ndarray
    valid: bool


@register
class SymplecticEuler(Integrator):
    """Semi-implicit (symplectic) Euler: v += h a(x, v, t); x += h v. First order, energy bounded.

    Stable on the undamped oscillator for omega h < 2. Gravity and drag are folded into the update, and
    the built-in colliders (planes, spheres, boxes, up to four of them) are fused into the same pass over
    memory: one read and one write of x and v per particle per step, each collider applied to the
    particle right after its drift, with its start-of-step position for continuous detection.
    """

    name, order = "symplectic_euler", 1
    fuses_colliders = True
    projection = "shake"
    shake_rhs_weight = 0.5  # x1 = x0 + h v0 + h^2 a: C(x1) = O(h^3) when J a = -Jdot qdot / 2
    contact_forces = False  # its fused pass resolves contact by impulses (first order either way)

    #: the inline resting path runs when more than 1/INLINE_REST of the particles rested in the last step
    INLINE_REST = sym.INLINE_REST

    def __init__(self) -> None:
        super().__init__()
        self._packed: tuple | None = None
        self._rested = np.zeros(2, np.int64)

    def carry(self, system, h: float) -> SymplecticCarry:
        return SymplecticCarry(self._rested)

    def compiled(self):
        return self._compiled_as(SymplecticEuler, "symplectic_euler", "pack")

    def pack(self, colliders: FusedColliders, dim: int, cap: int) -> tuple:
        """The fused kernel's collider arguments for ``colliders`` in a ``dim``-D system of capacity
        ``cap``: ``(slots, table, codes, flags, rested)`` (packed once while the simulation hands the same
        record, which it does every step until the scene changes)."""
        if (self._packed is None or self._packed[0] is not colliders or self._packed[1] != dim
                or self._packed[5].shape[0] != cap):
            self._packed = (colliders, dim, *pack_fused(colliders, dim), np.zeros(cap, np.uint8),
                            self._rested)
        return self._packed[2:]

    def step(self, system, h, planes: FusedColliders | None = None) -> int:
        b = system.buffers()
        plan = system.plan()
        use_f = system.eval_forces(b.y, system.time)
        if planes is None:
            planes = FusedColliders.none()
        slots, table, codes, flags, rested = self.pack(planes, system.dim, system.capacity)
        # many particles rest on the only collider (an axis plane, a ball or a box): resolve them inline
        slots = sym.inline_rest_slots(slots, rested, b.n, self.INLINE_REST)
        kernel = kernels.symplectic_euler_step[(system.dim == 3, plan.mass_code, use_f, *slots,
                                                sym.compact_flag(b.n))]
        bad = kernel(b.y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k, h, b.n, plan.inv_m0, table, codes,
                     float(planes.rest_speed), flags, rested)
        system.time += h
        return int(bad)


@register
class Verlet(Integrator):
    """Velocity Verlet (kick–drift–kick): second order, time-reversible, energy bounded for omega h < 2.

    With constraints (and ``system.constraint_solver.projection`` on) the step is RATTLE: after the drift
    the positions are projected onto the constraints along their Jacobian at the start of the step (the
    half-step velocity corrected with them), the closing kick is evaluated there, and the end velocity is
    projected so that J v = 0: symplectic and time-reversible on the constraint manifold.

    Velocity-dependent forces (drag, damped springs, fields) are second order too: the closing kick
    evaluates them at the Euler-predicted end velocity v0 + h a0 (a Heun corrector on v), which for
    velocity-independent forces is exactly the usual a(x1). Two force evaluations per step either way.
    """

    name, order = "verlet", 2
    projection = "own"  # RATTLE inside the step (see step)

    def __init__(self) -> None:
        super().__init__()
        self._a_stamp: tuple | None = None

    def reset(self) -> None:
        self._a_stamp = None

    def compiled(self):
        return self._compiled_as(Verlet, "verlet", "_accel")

    def _on_realloc(self, system) -> None:
        self._a = np.zeros((system.dim, system.capacity))
        self._x0 = np.zeros((system.dim, system.capacity))
        self._a_stamp = None

    def carry(self, system, h: float) -> VerletCarry:
        self._buffers(system, 0)
        return VerletCarry(self._a, stamp_valid(self._a_stamp, (system.version, system.edits, system.time)))

    def restore(self, system, carried: VerletCarry) -> None:
        self._a_stamp = (system.version, system.edits, system.time) if carried.valid else None

    def _accel(self, system, t) -> None:
        b = system.buffers()
        plan = system.plan()
        use_f = system.eval_forces(b.y, t)
        kernels.accelerations(b.y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k,
                              self._a, system.n, use_f)

    def step(self, system, h, planes: FusedColliders | None = None) -> None:
        b = system.buffers()
        self._buffers(system, 0)
        n, t = system.n, system.time
        plan = system.plan()
        stamp = (system.version, system.edits, t)
        if not stamp_valid(self._a_stamp, stamp) or plan.velocity_dependent:
            self._accel(system, t)
        Y = b.y
        solver = system.projecting_solver()
        if solver is not None:
            np.copyto(self._x0[:, :n], Y[0, :, :n])
        kernels.velocity_verlet_kick_drift(Y, self._a, b.free, h, n)
        if solver is not None:  # RATTLE: C(x1) = 0 along J(x0), the half-step velocity corrected with it
            solver.project_positions(system, self._x0, h)
        if plan.velocity_dependent:
            v_half = Y[1, :, :n].copy()
            kernels.velocity_verlet_kick(Y, self._a, h, n)  # predicted v1 = v0 + h a0
            self._accel(system, t + h)
            Y[1, :, :n] = v_half
        else:
            self._accel(system, t + h)
        kernels.velocity_verlet_kick(Y, self._a, h, n)
        if solver is not None:  # RATTLE's second half: J(x1) v1 = 0
            solver.project_velocities(system)
        system.time = t + h
        self._a_stamp = (system.version, system.edits, system.time)


