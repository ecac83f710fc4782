"""What each step of a scene must do, decided once per change of the scene: a pure function of the system,
the integrator and dt (pay only for what the scene uses).

:func:`plan_step` splits the colliders: a fusing integrator (``Integrator.fuses_colliders``) gets every
collider whose ``fused()`` describes it, up to ``FusedColliders.capacity``, in the scene's order; the
others are resolved after the step — the built-in ones (``Collider.contact_record()``) together by the
one contact implementation (:class:`~particleviz.contact.ContactPass`, the earliest impact first, from
the step's start state), a user collider by its own ``resolve`` after them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .contact import ContactPass
from .records import FusedColliders

if TYPE_CHECKING:  # pragma: no cover
    from .colliders import Collider
    from .integrators.base import Integrator
    from .system import ParticleSystem


@dataclass(frozen=True)
class StepPlan:
    """The per-step plan of one scene.

    Attributes:
        key: what the plan depends on: ``(system.version, id(integrator), dt)``; a new key, a new plan.
        rest_speed: normal speed (m/s) below which an approach is resting contact, not a bounce.
        fused: the colliders the integrator takes into its own pass (None: none).
        post_colliders: every collider resolved after the step, in scene order.
        contact: the built-in ones among them as contact tables (None: none).
        user_colliders: those whose own ``resolve`` runs after the contact pass.
        needs_prev: whether the step must keep a copy of its start state (a contact pass around the whole
            step, or a user collider that reads where each particle started).
    """

    key: tuple
    rest_speed: float
    fused: FusedColliders | None
    post_colliders: tuple[Collider, ...]
    contact: ContactPass | None
    user_colliders: tuple[Collider, ...]
    needs_prev: bool


def plan_key(system: ParticleSystem, integrator: Integrator, dt: float) -> tuple:
    """The key a :class:`StepPlan` of these inputs carries."""
    return (system.version, id(integrator), dt)


def default_rest_speed(system: ParticleSystem, dt: float) -> float:
    """``2 dt |g|`` (m/s) from the scene's folded gravity: resting particles then settle exactly."""
    return 2.0 * dt * float(np.linalg.norm(system.plan().g))


def plan_step(system: ParticleSystem, integrator: Integrator, dt: float,
              rest_speed: float | None = None) -> StepPlan:
    """The :class:`StepPlan` of ``system`` stepped by ``integrator`` at ``dt`` seconds; ``rest_speed``
    (m/s) overrides :func:`default_rest_speed`."""
    speed = default_rest_speed(system, dt) if rest_speed is None else float(rest_speed)
    fused: list = []  # (collider, FusedCollider)
    if integrator.fuses_colliders:
        for c in system.colliders:
            record = c.fused()
            if record is not None and len(fused) < FusedColliders.capacity:
                fused.append((c, record))
    taken = [c for c, _ in fused]
    post = tuple(c for c in system.colliders if not any(c is t for t in taken))
    records = [(c, c.contact_record()) for c in post]
    builtin = [r for _, r in records if r is not None]
    contact = ContactPass(builtin, system.dim, speed, integrator.contact_forces) if builtin else None
    user = tuple(c for c, r in records if r is None)
    # the start state is copied only for a contact pass after the whole step (an integrator that locates
    # contacts runs it per substep from its own buffers) or a user collider that reads it
    needs_prev = ((contact is not None and not integrator.locates_contacts)
                  or any(c.needs_previous_positions for c in user))
    return StepPlan(plan_key(system, integrator, dt), speed,
                    FusedColliders(tuple(r for _, r in fused), speed) if fused else None,
                    post, contact, user, needs_prev)
