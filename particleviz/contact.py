"""The contact work around a step: what the simulation (and an adaptive integrator, per substep) runs.

The model and its one implementation are in :mod:`particleviz.kernels.contact`; this object only holds
a scene's contact tables and buffers and calls the kernels in order:

1. :meth:`ContactPass.begin` before a step: the particles in sustained contact with a frictionless
   collider (on its surface, not moving across it), whose constraint force then enters every force
   evaluation of the step (:meth:`ContactPass.forces`, called by ``ParticleSystem.eval_forces``);
2. the integrator's step;
3. :meth:`ContactPass.finish`: those still pushed back on the surface, then every particle whose step
   crossed a built-in collider resolved with its impacts located in time (from the step's start state).

Symplectic Euler takes step 3 into its own fused pass and needs none of this (its colliders are fused);
the simulation hands ``ContactPass`` to the system as ``system.contact`` for every other integrator.
"""

from __future__ import annotations

import numpy as np

from .kernels import contact as kernels
from .records import CONTACT_TOL, FusedCollider


def contact_table(items, dim: int, rows: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The contact kernels' form of the :class:`FusedCollider` records ``items``: their kind codes
    ``(k,)`` int64 and parameter rows ``(max(k, rows), PARAM_COLUMNS)`` (see
    :mod:`particleviz.kernels.contact`; rows past ``k`` are zero). A plane whose normal is +-1 along an
    axis takes that axis's code; 2-D vectors get a third component of 0 (a box's third bounds -inf and
    +inf, so they never bind)."""
    items = tuple(items)
    codes = np.zeros(len(items), dtype=np.int64)
    table = np.zeros((max(len(items), rows or 0), kernels.PARAM_COLUMNS))
    for j, c in enumerate(items):
        c.check()
        if len(c.a) != dim:
            raise ValueError(f"fused {c.kind} has {len(c.a)}-D vectors, the system is {dim}-D")
        codes[j] = kernels.KIND_CODES[c.kind]
        if c.kind == "plane":
            axes = np.flatnonzero(np.asarray(c.b) != 0.0)
            if len(axes) == 1 and abs(c.b[axes[0]]) == 1.0:
                codes[j] = kernels.AXIS_PLANE_CODES[axes[0]]
        table[j, :dim] = c.a
        table[j, 3:3 + dim] = c.b
        if dim == 2 and c.kind.startswith("box"):
            table[j, 2], table[j, 5] = -np.inf, np.inf
        size = (c.radius if c.kind.startswith("sphere") else
                float(np.min(np.asarray(c.b) - np.asarray(c.a))) if c.kind.startswith("box") else 1.0)
        table[j, 6:] = (c.radius, c.restitution, c.friction, c.tol if c.tol > 0 else CONTACT_TOL * size)
    return codes, table


class ContactPass:
    """The built-in colliders resolved after a step, as contact tables for the kernels.

    Args:
        records: the colliders' :class:`~particleviz.integrators.FusedCollider` records, in scene order.
        dim: 2 or 3. rest_speed: normal speed (m/s) below which an approach is sustained contact.
        forces: whether sustained contact with the frictionless ones is a force inside the step (the
            integrator's ``contact_forces``).
    """

    def __init__(self, records: list[FusedCollider], dim: int, rest_speed: float, forces: bool) -> None:
        self.codes, self.table = contact_table(records, dim)
        smooth = [r for r in records if r.friction == 0.0] if forces else []
        self.smooth = contact_table(smooth, dim) if smooth else None
        self.rest_speed = float(rest_speed)
        self.active = np.zeros(0, np.int64)  # per particle: 1 + the collider it rests on, or 0
        self.pushing = np.zeros(0, np.uint8)  # whether its force pushed in the last evaluation
        #: particles in sustained contact since the last :meth:`begin`
        self.count = 0

    def begin(self, Y: np.ndarray, free: np.ndarray, n: int, h: float) -> int:
        """Mark the particles in sustained contact at the state ``Y`` ``(2, dim, cap)`` for a step of ``h``
        seconds; returns how many."""
        self.count = 0
        if self.smooth is None:
            return 0
        cap = Y.shape[2]
        if self.active.shape[0] != cap:
            self.active = np.zeros(cap, np.int64)
            self.pushing = np.zeros(cap, np.uint8)
        self.pushing[:n] = 0
        self.count = int(kernels.mark_sustained(Y, free, n, *self.smooth, self.rest_speed, h, self.active))
        return self.count

    def forces(self, Y: np.ndarray, F: np.ndarray, inv_mass: np.ndarray, free: np.ndarray, g: np.ndarray,
               drag_k: float, n: int, use_f: bool) -> bool:
        """Add the sustained-contact forces at the state ``Y`` into the accumulator ``F`` ``(dim, cap)``
        (N); returns whether ``F`` holds forces."""
        if not self.count or self.smooth is None:
            return use_f
        return bool(kernels.sustained_contact_forces(Y, F, inv_mass, free, g, drag_k, n, *self.smooth,
                                                     self.active, self.pushing, use_f))

    def finish(self, Y0: np.ndarray, Y: np.ndarray, free: np.ndarray, n: int, h: float) -> int:
        """After a step of ``h`` seconds from ``Y0`` to ``Y`` (in place): hold what the sustained-contact
        force still pushes, then resolve every crossing; returns how many particles were changed."""
        changed = 0
        if self.count and self.smooth is not None:
            changed += int(kernels.hold_on_surface(Y, n, *self.smooth, self.active, self.pushing))
        if self.codes.shape[0]:
            changed += int(kernels.resolve_contacts(Y0, Y, free, n, self.codes, self.table, self.rest_speed,
                                                    h))
        return changed
