"""Plain data the compiled path reads: what each part of a scene gives when it opts into a compiled run.

This module imports nothing of the package (numpy only), so every layer can name these records without
importing the layer that produces or consumes them:

- :class:`FusedCollider` (``Collider.fused()`` / ``Collider.contact_record()``) and :class:`FusedColliders`
  (what a fusing integrator's step gets), with :data:`FUSED_KINDS` and :data:`CONTACT_TOL`;
- :class:`SpringSet` (``DampedSprings.compiled(n)``) and :class:`MouseRecord` (``MouseSpring.compiled(n)``);
- :class:`IntegratorRecord` (``Integrator.compiled()``).

:func:`own_methods` is the one rule for whether an object's record describes it: a subclass that overrides
one of the methods a record stands for runs in Python.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

#: the collider kinds the contact kernels know, and what each kind's :class:`FusedCollider` fields hold
FUSED_KINDS = {
    "plane": "point P (a), unit normal N towards the allowed side (b)",
    "sphere": "centre (a), radius; a solid ball (particles stay outside)",
    "sphere_inside": "centre (a), radius; a spherical container (particles stay inside)",
    "box": "lower (a), upper (b) corners; a solid axis-aligned box",
    "box_inside": "lower (a), upper (b) corners; an axis-aligned container (each wall a plane)",
}

#: distance from a surface, relative to the collider's own size (a sphere's radius, a box's shortest side;
#: 1 m for a plane), within which a slow particle is held by the sustained-contact force
CONTACT_TOL = 1e-9


class FusedCollider(NamedTuple):
    """A collider described for the contact kernels: its kind and parameters (see :data:`FUSED_KINDS`).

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


@dataclass(frozen=True)
class FusedColliders:
    """The colliders an integrator fuses into its pass, in the scene's order, and the resting speed.

    ``items``: :class:`FusedCollider` records (at most :attr:`capacity`); ``rest_speed`` (m/s): normal
    approach speeds below it are resting contact (zeroed, not bounced).
    """

    items: tuple[FusedCollider, ...]
    rest_speed: float

    #: colliders one fused pass takes; the simulation resolves any further ones after the step
    capacity: ClassVar[int] = 4

    @classmethod
    def none(cls) -> FusedColliders:
        """No colliders."""
        return cls((), 0.0)


class SpringSet(NamedTuple):
    """One ``DampedSprings`` object, as the compiled force pass reads it (views, not copies).

    ``si``, ``sj`` (M,) int64 endpoints; ``rest`` m, ``ks`` N/m, ``kd`` kg/s (M,); ``damped`` (any kd > 0),
    ``uniform_k`` with ``ks0``, ``kd0``; the per-particle CSR lists: ``csr_ptr`` (n+1,), ``nbr``/``spr``
    (int32, 3-D gather), ``csr_spring``/``csr_sign`` (2-D gather).
    """

    si: np.ndarray
    sj: np.ndarray
    rest: np.ndarray
    ks: np.ndarray
    kd: np.ndarray
    damped: bool
    uniform_k: bool
    ks0: float
    kd0: float
    csr_ptr: np.ndarray
    nbr: np.ndarray
    spr: np.ndarray
    csr_spring: np.ndarray
    csr_sign: np.ndarray


class MouseRecord(NamedTuple):
    """Witkin's mouse spring: particle ``particle`` (-1: none held) pulled to ``anchor`` (dim,) m with
    ``stiffness`` N/m and ``damping`` kg/s."""

    particle: int
    anchor: np.ndarray
    stiffness: float
    damping: float


class IntegratorRecord(NamedTuple):
    """Which compiled loop runs an integrator: ``kind`` one of ``symplectic_euler``, ``euler``,
    ``midpoint``, ``rk4``, ``verlet``, ``embedded`` (RK23/RK45), ``dop853``."""

    kind: str


def own_methods(obj: object, cls: type, *names: str) -> bool:
    """True when ``obj``'s class uses ``cls``'s own ``names`` (a subclass that overrides one of them is
    not what the compiled record describes)."""
    return all(getattr(type(obj), name) is getattr(cls, name) for name in names)
