"""Split methods that use positions and accelerations separately: symplectic Euler, velocity Verlet."""

from __future__ import annotations

import numpy as np

from .. import kernels
from .base import FusedPlanes, Integrator, register, stamp_valid


@register
class SymplecticEuler(Integrator):
    """Semi-implicit (symplectic) Euler: v += h a(x, v, t); x += h v. First order, energy bounded.

    Stable on the undamped oscillator for omega h < 2. Gravity and drag are folded into the update and
    point-plane collisions can be fused into the same pass over memory (one read and one write of x and v
    per particle per step).
    """

    name, order = "symplectic_euler", 1
    fuses_planes = True
    _origin, _up = np.zeros(3), np.array([0.0, 0.0, 1.0])

    def compiled(self):
        return self._compiled_as(SymplecticEuler, "symplectic_euler")

    def step(self, system, h, planes: FusedPlanes | None = None) -> int | None:
        b = system.buffers()
        plan = system.plan()
        use_f = system.eval_forces(b.y, system.time)
        n = b.n
        planes = planes if planes is not None else FusedPlanes.none(system.dim)
        count = len(planes.points)
        if system.dim == 3 and count <= 1:
            # the common case, specialised at compile time so the pass vectorises
            one = count == 1
            kernel = kernels.symplectic_euler_fused3[(plan.uniform, use_f, one)]
            point, normal = (planes.points[0], planes.normals[0]) if one else (self._origin, self._up)
            kr, mu = (float(planes.restitution[0]), float(planes.friction[0])) if one else (0.0, 0.0)
            bad = kernel(b.y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k, h, n, plan.inv_m0, point,
                         normal, kr, mu, planes.rest_speed)
            system.time += h
            return int(bad)
        kernels.symplectic_euler_fused(b.y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k, h, n, use_f,
                                       plan.uniform, plan.inv_m0, planes.points, planes.normals,
                                       planes.restitution, planes.friction, planes.rest_speed)
        system.time += h
        return None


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


