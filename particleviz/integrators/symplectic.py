"""Split methods that use positions and accelerations separately: symplectic Euler, velocity Verlet."""

from __future__ import annotations

import numpy as np

from .. import kernels
from ..kernels import symplectic as sym
from .base import FusedColliders, FusedPlanes, Integrator, register, stamp_valid


def pack_fused(colliders: FusedColliders, dim: int) -> tuple[tuple[int, ...], np.ndarray]:
    """The kernel's form of ``colliders``: the kind code of each of the ``FUSED_SLOTS`` slots (0 = empty)
    and their ``(FUSED_SLOTS, PARAM_COLUMNS)`` parameter rows (see :mod:`particleviz.kernels.symplectic`).

    A 2-D record's vectors are padded with a 0 third component (unused by the 2-D kernel).
    """
    items = colliders.items
    if len(items) > sym.FUSED_SLOTS:
        raise ValueError(f"a fused pass takes at most {sym.FUSED_SLOTS} colliders, got {len(items)}")
    codes = [sym.NO_COLLIDER] * sym.FUSED_SLOTS
    table = np.zeros((sym.FUSED_SLOTS, sym.PARAM_COLUMNS))
    for j, c in enumerate(items):
        c.check()
        if len(c.a) != dim:
            raise ValueError(f"fused {c.kind} has {len(c.a)}-D vectors, the system is {dim}-D")
        codes[j] = sym.KIND_CODES[c.kind]
        if c.kind == "plane":
            axes = np.flatnonzero(np.asarray(c.b) != 0.0)
            if len(axes) == 1 and abs(c.b[axes[0]]) == 1.0:
                codes[j] = sym.AXIS_PLANE_CODES[axes[0]]
        table[j, :dim] = c.a
        table[j, 3:3 + dim] = c.b
        table[j, 6:] = (c.radius, c.restitution, c.friction, c.tol)
    return tuple(codes), table


@register
class SymplecticEuler(Integrator):
    """Semi-implicit (symplectic) Euler: v += h a(x, v, t); x += h v. First order, energy bounded.

    Stable on the undamped oscillator for omega h < 2. Gravity and drag are folded into the update, and
    the built-in colliders (planes, spheres, boxes, up to four of them) are fused into the same pass over
    memory: one read and one write of x and v per particle per step, each collider applied to the
    particle right after its drift, with its start-of-step position for continuous detection.
    """

    name, order = "symplectic_euler", 1
    fuses_planes = True
    fuses_colliders = True

    def __init__(self) -> None:
        super().__init__()
        self._packed: tuple | None = None

    def compiled(self):
        return self._compiled_as(SymplecticEuler, "symplectic_euler", "_pack")

    def _pack(self, colliders: FusedColliders, dim: int) -> tuple[tuple[int, ...], np.ndarray]:
        # the simulation hands the same record every step until the scene changes: pack it once
        if self._packed is None or self._packed[0] is not colliders or self._packed[1] != dim:
            self._packed = (colliders, dim, *pack_fused(colliders, dim))
        return self._packed[2], self._packed[3]

    def step(self, system, h, planes: FusedColliders | FusedPlanes | None = None) -> int:
        b = system.buffers()
        plan = system.plan()
        use_f = system.eval_forces(b.y, system.time)
        if planes is None:
            planes = FusedColliders.none()
        elif isinstance(planes, FusedPlanes):
            planes = FusedColliders.from_planes(planes)
        codes, table = self._pack(planes, system.dim)
        kernel = kernels.symplectic_euler_step[(system.dim == 3, plan.mass_code, use_f, *codes)]
        bad = kernel(b.y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k, h, b.n, plan.inv_m0, table,
                     float(planes.rest_speed))
        system.time += h
        return int(bad)


@register
class Verlet(Integrator):
    """Velocity Verlet (kick–drift–kick): second order, time-reversible, energy bounded for omega h < 2.

    Velocity-dependent forces (drag, damped springs, fields) are second order too: the closing kick
    evaluates them at the Euler-predicted end velocity v0 + h a0 (a Heun corrector on v), which for
    velocity-independent forces is exactly the usual a(x1). Two force evaluations per step either way.
    """

    name, order = "verlet", 2

    def __init__(self) -> None:
        super().__init__()
        self._a_stamp = None

    def reset(self) -> None:
        self._a_stamp = None

    def compiled(self):
        return self._compiled_as(Verlet, "verlet", "_accel")

    def _on_realloc(self, system) -> None:
        self._a = np.zeros((system.dim, system.capacity))
        self._a_stamp = None

    def _accel(self, system, t) -> None:
        b = system.buffers()
        plan = system.plan()
        use_f = system.eval_forces(b.y, t)
        kernels.accelerations(b.y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k,
                              self._a, system.n, use_f)

    def step(self, system, h, planes: FusedPlanes | None = None) -> None:
        b = system.buffers()
        self._buffers(system, 0)
        n, t = system.n, system.time
        plan = system.plan()
        stamp = (system.version, system.edits, t)
        if not stamp_valid(self._a_stamp, stamp) or plan.velocity_dependent:
            self._accel(system, t)
        Y = b.y
        kernels.velocity_verlet_kick_drift(Y, self._a, b.free, h, n)
        if plan.velocity_dependent:
            v_half = Y[1, :, :n].copy()
            kernels.velocity_verlet_kick(Y, self._a, h, n)  # predicted v1 = v0 + h a0
            self._accel(system, t + h)
            Y[1, :, :n] = v_half
        else:
            self._accel(system, t + h)
        kernels.velocity_verlet_kick(Y, self._a, h, n)
        system.time = t + h
        self._a_stamp = (system.version, system.edits, system.time)


