"""The integrator contract, the registry of integrator names, and the fused-collider data types.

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
   the third argument of ``step``, then a :class:`FusedColliders` (every collider whose
   ``Collider.fused()`` gave a :class:`FusedCollider`, up to ``FusedColliders.capacity`` of them, in the
   scene's order); or, for point-plane collisions only, set ``fuses_planes = True`` and honour a
   :class:`FusedPlanes`. Otherwise the simulation resolves colliders after the step.
4. Optionally, ``compiled()`` names the compiled multi-step loop that runs exactly this ``step`` (a
   :class:`~particleviz.multistep.IntegratorRecord`, see :mod:`particleviz.multistep`); the default None
   keeps every step in Python, which is always correct.
5. ``reset()`` forgets what is carried between steps; ``_buffers(system, k)`` gives ``k`` scratch state
   buffers, reallocated only when the capacity changes (override ``_on_realloc`` for others).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: integrator name -> class, in registration order (see :func:`register`)
INTEGRATORS: dict[str, type[Integrator]] = {}
ALIASES = {"dopri5": "rk45", "dormand_prince": "rk45", "velocity_verlet": "verlet",
           "semi_implicit_euler": "symplectic_euler", "backward_euler": "implicit_euler"}


class FusedPlanes(NamedTuple):
    """Point-plane colliders handed to an integrator that fuses them into its update.

    ``points`` and ``normals`` ``(k, dim)`` (m; unit normals towards the allowed side), ``restitution``
    and ``friction`` ``(k,)``, and ``rest_speed`` (m/s): approach speeds below it are resting contact.
    """

    points: np.ndarray
    normals: np.ndarray
    restitution: np.ndarray
    friction: np.ndarray
    rest_speed: float

    @classmethod
    def none(cls, dim: int = 3) -> FusedPlanes:
        """No planes (the arrays are empty)."""
        return cls(np.zeros((0, dim)), np.zeros((0, dim)), np.zeros(0), np.zeros(0), 0.0)


#: the collider kinds an integrator may fuse, and what each kind's :class:`FusedCollider` fields hold
FUSED_KINDS = {
    "plane": "point P (a), unit normal N towards the allowed side (b)",
    "sphere": "centre (a), radius; a solid ball (particles stay outside)",
    "sphere_inside": "centre (a), radius; a spherical container (particles stay inside)",
    "box": "lower (a), upper (b) corners; a solid axis-aligned box",
    "box_inside": "lower (a), upper (b) corners; an axis-aligned container (each wall a plane)",
}


class FusedCollider(NamedTuple):
    """A collider described for a fused integrator pass: its kind and parameters (see :data:`FUSED_KINDS`).

    ``a`` and ``b`` are ``(dim,)`` vectors (m; ``b`` a unit normal for a plane, unused for a sphere),
    ``radius`` (m, spheres), ``restitution`` k_r in [0, 1], ``friction`` mu >= 0 and ``tol`` (m): how
    close to the surface a slow particle is held by the sustained-contact force (0: :data:`CONTACT_TOL`
    times the collider's size). The response is the one contact implementation,
    :mod:`particleviz.kernels.contact`, whichever path calls it.
    """

    kind: str
    a: np.ndarray
    b: np.ndarray
    radius: float = 0.0
    restitution: float = 0.0
    friction: float = 0.0
    tol: float = 0.0

    def check(self) -> FusedCollider:
        """Raise ``ValueError`` naming the problem if this is not a valid record; return it."""
        if self.kind not in FUSED_KINDS:
            raise ValueError(f"FusedCollider kind must be one of {', '.join(FUSED_KINDS)}, got {self.kind!r}")
        a, b = np.asarray(self.a, dtype=np.float64), np.asarray(self.b, dtype=np.float64)
        if a.ndim != 1 or a.shape != b.shape or a.shape[0] not in (2, 3):
            raise ValueError(f"FusedCollider {self.kind}: a and b must be (dim,) vectors of one dim, 2 or 3, "
                             f"got {a.shape} and {b.shape}")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            raise ValueError(f"FusedCollider {self.kind}: a and b must be finite")
        if self.kind.startswith("sphere") and not self.radius > 0:
            raise ValueError(f"FusedCollider {self.kind}: radius must be > 0, got {self.radius}")
        if not 0.0 <= self.restitution <= 1.0 or not self.friction >= 0.0 or not self.tol >= 0.0:
            raise ValueError(f"FusedCollider {self.kind}: need restitution in [0, 1], friction >= 0 and "
                             f"tol >= 0, got {self.restitution}, {self.friction}, {self.tol}")
        return self


class FusedColliders(NamedTuple):
    """The colliders an integrator fuses into its pass, in the scene's order, and the resting speed.

    ``items``: :class:`FusedCollider` records (at most :attr:`capacity`); ``rest_speed`` (m/s): normal
    approach speeds below it are resting contact (zeroed, not bounced).
    """

    items: tuple[FusedCollider, ...]
    rest_speed: float

    #: colliders one fused pass takes; the simulation resolves any further ones after the step
    capacity = 4

    @classmethod
    def none(cls) -> FusedColliders:
        return cls((), 0.0)

    @classmethod
    def from_planes(cls, planes: FusedPlanes) -> FusedColliders:
        """The same planes as a :class:`FusedPlanes` (for callers that still pass one)."""
        items = tuple(FusedCollider("plane", np.asarray(p, dtype=np.float64),
                                    np.asarray(nrm, dtype=np.float64), 0.0, float(kr), float(mu))
                      for p, nrm, kr, mu in zip(planes.points, planes.normals, planes.restitution,
                                                planes.friction, strict=True))
        return cls(items, float(planes.rest_speed))


#: distance from a surface, relative to the collider's own size (a sphere's radius, a box's shortest side;
#: 1 m for a plane), within which a slow particle is held by the sustained-contact force
CONTACT_TOL = 1e-9


def contact_table(items, dim: int, rows: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The contact kernels' form of the :class:`FusedCollider` records ``items``: their kind codes
    ``(k,)`` int64 and parameter rows ``(max(k, rows), PARAM_COLUMNS)`` (see
    :mod:`particleviz.kernels.contact`; rows past ``k`` are zero). A plane whose normal is +-1 along an
    axis takes that axis's code; 2-D vectors get a third component of 0 (a box's third bounds -inf and
    +inf, so they never bind)."""
    from ..kernels import contact

    items = tuple(items)
    codes = np.zeros(len(items), dtype=np.int64)
    table = np.zeros((max(len(items), rows or 0), contact.PARAM_COLUMNS))
    for j, c in enumerate(items):
        c.check()
        if len(c.a) != dim:
            raise ValueError(f"fused {c.kind} has {len(c.a)}-D vectors, the system is {dim}-D")
        codes[j] = contact.KIND_CODES[c.kind]
        if c.kind == "plane":
            axes = np.flatnonzero(np.asarray(c.b) != 0.0)
            if len(axes) == 1 and abs(c.b[axes[0]]) == 1.0:
                codes[j] = contact.AXIS_PLANE_CODES[axes[0]]
        table[j, :dim] = c.a
        table[j, 3:3 + dim] = c.b
        if dim == 2 and c.kind.startswith("box"):
            table[j, 2], table[j, 5] = -np.inf, np.inf
        size = (c.radius if c.kind.startswith("sphere") else
                float(np.min(np.asarray(c.b) - np.asarray(c.a))) if c.kind.startswith("box") else 1.0)
        table[j, 6:] = (c.radius, c.restitution, c.friction, c.tol if c.tol > 0 else CONTACT_TOL * size)
    return codes, table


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
    #: True when the integrator can take point-plane collisions into its own fused update
    fuses_planes: bool = False
    #: True when the integrator takes every :class:`FusedCollider` into its own update (see step 3 of the
    #: module docstring); it then gets a :class:`FusedColliders`, never a :class:`FusedPlanes`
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

    def __init__(self) -> None:
        self._cap = -1
        self._dim = -1

    def _buffers(self, system, count: int) -> list[np.ndarray]:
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

    def compiled(self):
        """The compiled loop that runs this integrator's steps, or None (default: steps run in Python)."""
        return None

    def _compiled_as(self, cls: type, kind: str, *methods: str):
        """``IntegratorRecord(kind)`` when this object's class keeps ``cls``'s own ``step`` and
        ``methods`` (a subclass that overrides one of them runs in Python)."""
        from ..multistep import IntegratorRecord, own_methods

        return IntegratorRecord(kind) if own_methods(self, cls, "step", *methods) else None

    def step(self, system, h: float, planes: FusedPlanes | None = None) -> int | None:  # pragma: no cover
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
