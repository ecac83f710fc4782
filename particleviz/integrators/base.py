"""The integrator contract and the registry of integrator names.

Writing an integrator (a checklist, as scipy's ``OdeSolver`` has one):

1. Subclass :class:`Integrator` in a module of this package and decorate it with :func:`register`; give it
   a unique lower-case ``name`` and its ``order``. That is all: the package imports each of its modules,
   so the name works in ``Simulation(integrator=...)``, ``particleviz run --integrator`` and every test
   that runs all integrators.
2. Implement ``step(system, h, planes=None)``. It must

   - read the state only through ``system.buffers()`` (a :class:`~particleviz.system.StateBuffers`:
     ``y`` the ``(2, dim, capacity)`` phase space, ``force``, ``mass``, ``inv_mass``, ``free``, ``n``) and
     Witkin's derivative, ``system.eval_derivative(Y, t, out)`` (clear forces, apply forces, gather
     ``[v, f/m]``; pinned particles get 0), or the split pair ``system.eval_forces(Y, t)`` +
     ``system.plan()`` (gravity and drag folded into per-step coefficients);
   - write the new state into ``system.buffers().y[:, :, :n]`` (pinned particles must not move);
   - advance ``system.time`` by exactly ``h`` (adaptive methods take internal substeps, but each
     ``step`` ends at ``t + h``);
   - return ``None``, or the number of non-finite state entries when the update computed it anyway (the
     watchdog then skips its own pass);
   - if it caches anything between steps (a derivative, an acceleration), key it on
     ``(system.version, system.edits, system.time)``: ``version`` changes with the scene (particles,
     forces, colliders), ``edits`` with any write into the state between steps (controllers, collisions,
     a mouse drag). :func:`stamp_valid` compares two such stamps.

3. If it can take collisions into its own pass over memory, set ``fuses_colliders = True`` and honour
   the third argument of ``step``, then a :class:`~particleviz.records.FusedColliders` (every collider
   whose ``Collider.fused()`` gave a :class:`~particleviz.records.FusedCollider`, up to
   ``FusedColliders.capacity`` of them, in the scene's order). Otherwise the simulation resolves
   colliders after the step.
4. Optionally, ``compiled()`` names the compiled multi-step loop that runs exactly this ``step`` (a
   :class:`~particleviz.records.IntegratorRecord`, see :mod:`particleviz.compiled_run`); the default
   None keeps every step in Python, which is always correct. An integrator that carries anything between
   steps exposes it through ``carry()`` / ``restore(carry)`` (the compiled run reads and writes it there).
5. ``reset()`` forgets what is carried between steps; ``_buffers(system, k)`` gives ``k`` scratch state
   buffers, reallocated only when the capacity changes (override ``_on_realloc`` for others).
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from ..system import ParticleSystem

from ..records import CONTACT_TOL, FUSED_KINDS, FusedCollider, FusedColliders, IntegratorRecord, own_methods

__all__ = ["ALIASES", "CONTACT_TOL", "FUSED_KINDS", "INTEGRATORS", "FusedCollider", "FusedColliders",
           "Integrator", "make_integrator", "register", "stamp_valid"]

#: integrator name -> class, in registration order (see :func:`register`)
INTEGRATORS: dict[str, type[Integrator]] = {}
ALIASES = {"dopri5": "rk45", "dormand_prince": "rk45", "velocity_verlet": "verlet",
           "semi_implicit_euler": "symplectic_euler", "backward_euler": "implicit_euler"}


def stamp_valid(cached, now) -> bool:
    """Whether something cached at stamp ``(version, edits, t)`` still holds for ``now``.

    The simulation clock sets ``time = origin + steps * dt`` after each step, which can differ from the
    integrator's ``t + h`` in the last bit: times within 1e-12 (relative) count as the same instant.
    """
    return (cached is not None and cached[0] == now[0] and cached[1] == now[1]
            and abs(cached[2] - now[2]) <= 1e-12 * max(1.0, abs(now[2])))


class Integrator:
    """Base class: see the module docstring for the contract a subclass follows."""

    name: str = ""
    order: int = 0
    adaptive: bool = False
    #: True when the integrator takes every :class:`FusedCollider` into its own update (see step 3 of the
    #: module docstring); it then gets a :class:`FusedColliders`
    fuses_colliders: bool = False
    #: True when sustained contact with frictionless colliders enters the integrator's force evaluations
    #: as the unilateral constraint force (so sliding keeps the method's order); False where the method
    #: handles contact its own way (symplectic Euler's fused impulses, implicit Euler's filtered solve)
    contact_forces: bool = True
    #: True when the integrator runs ``system.contact`` (a :class:`~particleviz.contact.ContactPass`)
    #: around each of its own substeps and counts the particles it changed in ``last_contacts``
    #: (adaptive methods: impacts are then located within their error-controlled substeps); False: the
    #: simulation runs it around the whole step
    locates_contacts: bool = False
    last_contacts: int = 0
    #: how the simulation projects the state back onto the constraints after each step (see
    #: :meth:`~particleviz.constraints.ConstraintSolver.project`): ``"shake"`` for a step whose drift is
    #: ``x += h v`` with the velocity it ends with (symplectic Euler, implicit Euler): J is held at the
    #: start of the step and each position correction corrects that velocity too; ``"orthogonal"`` (J at
    #: the end point) otherwise; ``"own"``: the integrator projects inside its step (velocity Verlet's
    #: RATTLE). Whatever an integrator carries to the next step must be keyed on ``system.edits``, which
    #: the projection bumps
    projection: str = "orthogonal"
    #: with ``projection = "shake"``: the weight of the velocity term ``-Jdot qdot`` (and the feedback) in
    #: the multiplier solve's right-hand side during this integrator's steps. The SHAKE projection sets
    #: the end state whatever the multipliers were (they only choose where it starts), so the weight is
    #: free; 1/2 suits a drift ``x += h v+``, whose end point then lies on the constraints to second order
    #: in ``h`` (with 1 it is off by ``h^2/2 Jdot qdot``, which the projection's iterations remove)
    shake_rhs_weight: float = 1.0

    def __init__(self) -> None:
        self._cap = -1
        self._dim = -1
        self._bufs: list[np.ndarray] = []

    def _buffers(self, system: ParticleSystem, count: int) -> list[np.ndarray]:
        """Scratch state buffers ``(2, dim, capacity)``, reallocated only when the capacity changes."""
        if self._cap != system.capacity or self._dim != system.dim or len(self._bufs) != count:
            self._bufs = [system.new_buffer() for _ in range(count)]
            self._cap, self._dim = system.capacity, system.dim
            self._on_realloc(system)
        return self._bufs

    def _on_realloc(self, system) -> None:
        pass

    def reset(self) -> None:
        """Forget state carried between steps (cached derivatives, step-size guesses)."""

    def fresh(self) -> Integrator:
        """A copy of this integrator (same settings) with nothing carried between steps and no scratch
        buffers, for stepping another system."""
        clone = copy.deepcopy(self)
        clone.reset()
        clone._cap = -1  # private: the copy's own field; its buffers are then made for the system it steps
        return clone

    def compiled(self) -> IntegratorRecord | None:
        """The compiled loop that runs this integrator's steps, or None (default: steps run in Python)."""
        return None

    def carry(self, system: ParticleSystem, h: float) -> Any:
        """What this integrator carries from one step to the next, for a compiled run of steps of ``h``
        seconds on ``system`` to read (a NamedTuple of arrays and scalars; None: nothing)."""
        return None

    def restore(self, system: ParticleSystem, carried: Any) -> None:
        """Take back what a compiled run leaves: ``carried`` is :meth:`carry`'s record with the fields the
        run changed replaced."""

    def _compiled_as(self, cls: type, kind: str, *methods: str) -> IntegratorRecord | None:
        """``IntegratorRecord(kind)`` when this object's class keeps ``cls``'s own ``step`` and
        ``methods`` (a subclass that overrides one of them runs in Python)."""
        return IntegratorRecord(kind) if own_methods(self, cls, "step", *methods) else None

    def step(self, system: ParticleSystem, h: float,
             planes: FusedColliders | None = None) -> int | None:  # pragma: no cover
        """Advance ``system`` by ``h`` seconds. May return the number of non-finite state entries when
        the update computed it anyway (the watchdog then skips its own pass)."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def register(cls: type[Integrator]) -> type[Integrator]:
    """Class decorator: make ``cls`` available under ``cls.name``."""
    if not cls.name or cls.name != cls.name.lower():
        raise ValueError(f"{cls.__name__}.name must be a non-empty lower-case name, got {cls.name!r}")
    if cls.name in INTEGRATORS and INTEGRATORS[cls.name] is not cls:
        raise ValueError(f"integrator name {cls.name!r} is taken by {INTEGRATORS[cls.name].__name__}")
    INTEGRATORS[cls.name] = cls
    return cls


def make_integrator(spec) -> Integrator:
    """An :class:`Integrator` from a name (see ``INTEGRATORS``), a class or an instance (returned as is)."""
    if isinstance(spec, Integrator):
        return spec
    if isinstance(spec, type) and issubclass(spec, Integrator):
        return spec()
    if not isinstance(spec, str):
        raise TypeError(f"integrator must be a name or an Integrator, got {type(spec).__name__}")
    key = ALIASES.get(spec.lower(), spec.lower())
    if key not in INTEGRATORS:
        raise ValueError(f"unknown integrator {spec!r}; choose one of {', '.join(sorted(INTEGRATORS))}")
    return INTEGRATORS[key]()
