"""Colliders: the surfaces particles stay on one side of, as in Witkin's notes.

A collider is a signed distance ``phi`` (> 0 on the allowed side) with its unit normal; the contact model
(classification by velocity, impacts located in time on the step's path, sustained contact, restitution
and Coulomb friction from the normal/tangential split) is written once, in
:mod:`particleviz.kernels.contact`, and every path calls it: the fused symplectic-Euler pass, the pass
after every other integrator's step, and the compiled multi-step runs.

The protocol a collider follows (``Collider`` has a default for all but ``resolve``):

- ``fused() -> FusedCollider | None``: the collider as one of the kinds the contact kernels know
  (``FUSED_KINDS``: plane, sphere, sphere_inside, box, box_inside) with its parameters. Every built-in
  collider gives one, and the simulation then hands it to the one contact implementation (fused into
  symplectic Euler's pass, or after the step with the step's start state, so impacts are located in
  time). None (the default) keeps ``resolve``: any collider works;
- ``resolve(X, V, Xprev, free, n, rest_speed) -> contacts`` on ``(dim, capacity)`` buffers, after the
  step (``Xprev`` the positions at its start when ``needs_previous_positions``, else None): a user
  collider's own response. The built-in colliders' ``resolve`` calls the contact kernel with what it is
  given (a straight path from ``Xprev`` with the end velocity); the simulation does not call it for them;
- ``surface(points) -> (phi, normal)``, ``signed_distance(points)``; ``info()`` gives the static
  description for sinks; ``feature_size()`` the length the step advisor compares the travel per step with.
"""

from __future__ import annotations

import numpy as np

from .contact import contact_table
from .kernels import contact as contact_kernels
from .records import FusedCollider
from .sink import ColliderInfo
from .validation import as_real, as_vector


def _resolve_with_kernel(record: FusedCollider, X, V, Xprev, free, n: int, rest_speed: float) -> int:
    """A built-in collider's ``resolve``: the contact kernel on the path from ``Xprev`` (or from ``X``:
    the particle responds where it is) to ``X``, taken as straight at the velocity ``V``."""
    dim = X.shape[0]
    codes, table = contact_table((record,), dim)
    start = X if Xprev is None else Xprev
    Y0 = np.stack([start, V])
    Y = np.stack([X, V])
    # the step's length, as far as a straight path at speed |V| tells it (any positive value works for a
    # particle that did not move: its path is then a point)
    travel = np.sqrt(np.sum((X[:, :n] - start[:, :n]) ** 2, axis=0))
    speed = np.sqrt(np.sum(V[:, :n] ** 2, axis=0))
    moved = speed > 0
    h = float(np.median(travel[moved] / speed[moved])) if np.any(moved) else 0.0
    count = contact_kernels.resolve_contacts(Y0, Y, np.ascontiguousarray(free), n, codes, table, rest_speed,
                                             h if h > 0 else 1e-12)
    X[:, :n] = Y[0, :, :n]
    V[:, :n] = Y[1, :, :n]
    return int(count)


class Collider:
    """Base class: restitution k_r in [0, 1] and friction coefficient mu >= 0."""

    kind = ""
    needs_previous_positions = False

    def __init__(self, restitution: float, friction: float) -> None:
        self.restitution = as_real(restitution, "restitution", nonnegative=True)
        if self.restitution > 1.0:
            raise ValueError(f"restitution must be in [0, 1], got {self.restitution}")
        self.friction = as_real(friction, "friction", nonnegative=True)

    def resolve(self, X: np.ndarray, V: np.ndarray, Xprev: np.ndarray | None, free: np.ndarray, n: int,
                rest_speed: float) -> int:  # pragma: no cover - interface
        """Put back every free particle among the first ``n`` that ended the step on the wrong side and
        respond to its velocity; returns how many. ``X``, ``V``, ``Xprev`` are ``(dim, capacity)``
        buffers (``Xprev``: where each particle started the step, or None unless
        ``needs_previous_positions``)."""
        raise NotImplementedError

    def info(self) -> ColliderInfo:  # pragma: no cover - interface
        """The static description sinks draw (kind and parameters)."""
        raise NotImplementedError

    def signed_distance(self, points: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        """``(K,)`` signed distances (m) of ``(K, dim)`` points to the surface: > 0 on the allowed side."""
        raise NotImplementedError

    def surface(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(phi, normal)`` of ``(K, dim)`` points: the signed distance ``phi`` ``(K,)`` (m, > 0 on the
        allowed side, as :meth:`signed_distance`) and the unit normal ``(K, dim)`` of the nearest surface
        point, pointing to the allowed side (the gradient of ``phi``). Contact-aware solvers (implicit
        Euler's filtered solve, the sustained-contact force) read it. The default differentiates
        :meth:`signed_distance` numerically; the built-in colliders give it in closed form."""
        p = np.asarray(points, dtype=np.float64)
        phi = np.asarray(self.signed_distance(p), dtype=np.float64)
        eps = 1e-7 * max(1.0, float(np.max(np.abs(p))) if p.size else 1.0)
        grad = np.empty_like(p)
        for d in range(p.shape[-1]):
            q = p.copy()
            q[..., d] += eps
            grad[..., d] = (np.asarray(self.signed_distance(q)) - phi) / eps
        norm = np.linalg.norm(grad, axis=-1, keepdims=True)
        return phi, np.divide(grad, norm, out=np.zeros_like(grad), where=norm > 0)

    def feature_size(self) -> tuple[str, float] | None:
        """``(what, metres)``: the collider's smallest feature a fast particle could step over (the
        stability advisor compares it with a step's travel); None for an unbounded one."""
        return None

    def fused_plane(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(point, normal)`` when this collider is a half-space the contact kernels may take as a plane
        (the default :meth:`fused` then describes it); None otherwise (resolved after the step)."""
        return None

    def fused(self) -> FusedCollider | None:
        """This collider as a :class:`~particleviz.integrators.FusedCollider` (a kind of
        ``FUSED_KINDS`` and its parameters) when a fusing integrator (``Integrator.fuses_colliders``)
        may take it into its own pass over memory; None to be resolved after the step by
        :meth:`resolve` (the default, and the fallback for any collider a kernel does not know).

        Opting in promises that the fused response equals what :meth:`resolve` does after the step.
        The default derives a plane from :meth:`fused_plane`. The built-in colliders return None when a
        subclass overrides ``resolve`` (its own response then runs).
        """
        plane = self.fused_plane()
        if plane is None:
            return None
        return FusedCollider("plane", np.asarray(plane[0], dtype=np.float64),
                             np.asarray(plane[1], dtype=np.float64), 0.0, self.restitution, self.friction)

    def contact_record(self) -> FusedCollider | None:
        """The record the simulation hands the one contact implementation instead of calling
        :meth:`resolve` after the step: only where ``resolve`` *is* that kernel (the built-in colliders
        that keep their own ``resolve``). None (the default): ``resolve`` runs, and the scene steps in
        Python."""
        return None

    def _resolve_is(self, cls: type, *helpers: str) -> bool:
        """Whether ``resolve`` (and the ``helpers`` it calls) are still ``cls``'s own (a subclass that
        overrides one of them is not fused, nor run in the compiled multi-step loops)."""
        return all(getattr(type(self), name) is getattr(cls, name) for name in ("resolve", *helpers))

    def check_dim(self, dim: int) -> None:
        for name, vec in self._vectors().items():
            if vec.shape != (dim,):
                raise ValueError(f"{type(self).__name__} {name} has {vec.shape[0]} components, the system "
                                 f"is {dim}-D")

    def _vectors(self) -> dict[str, np.ndarray]:
        return {}


class Plane(Collider):
    """The half-space (x - P) . N >= 0.

    Args:
        point: P, a point on the plane (m). normal: N, pointing to the allowed side (normalised here).
        restitution: k_r in [0, 1]. friction: mu >= 0 (Coulomb-like, per collision impulse).
    """

    kind = "plane"

    def __init__(self, point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), restitution: float = 0.5,
                 friction: float = 0.0) -> None:
        super().__init__(restitution, friction)
        p = np.asarray(point, dtype=np.float64)
        nrm = np.asarray(normal, dtype=np.float64)
        self.point = as_vector(p, p.shape[0] if p.ndim == 1 else -1, "point")
        nrm = as_vector(nrm, self.point.shape[0], "normal")
        length = np.linalg.norm(nrm)
        if length == 0:
            raise ValueError("normal must be non-zero")
        self.normal = nrm / length

    def _vectors(self):
        return {"point": self.point, "normal": self.normal}

    @property
    def needs_previous_positions(self) -> bool:  # type: ignore[override]
        """With friction, the step's start tells how far the particle slid during it (see resolve)."""
        return self.friction > 0.0

    def fused_plane(self) -> tuple[np.ndarray, np.ndarray]:
        return self.point, self.normal

    def fused(self) -> FusedCollider | None:
        return super().fused() if self._resolve_is(Plane) else None

    def signed_distance(self, points) -> np.ndarray:
        """``(K,)`` distances in metres of ``(K, dim)`` points; < 0 means on the wrong side."""
        return np.einsum("kd,d->k", np.asarray(points, dtype=np.float64) - self.point, self.normal)

    def surface(self, points) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(points, dtype=np.float64)
        return self.signed_distance(p), np.broadcast_to(self.normal, p.shape).copy()

    def _record(self) -> FusedCollider:
        return FusedCollider("plane", self.point, self.normal, 0.0, self.restitution, self.friction)

    def resolve(self, X, V, Xprev, free, n, rest_speed) -> int:
        return _resolve_with_kernel(self._record(), X, V, Xprev, free, n, rest_speed)

    def contact_record(self) -> FusedCollider | None:
        return self.fused() if self._resolve_is(Plane) else None

    def info(self) -> ColliderInfo:
        return ColliderInfo("plane", {"point": self.point.tolist(), "normal": self.normal.tolist()})


class Sphere(Collider):
    """A sphere (circle in 2-D) of ``radius`` around ``center``.

    ``inside=False``: a solid ball, particles stay outside. ``inside=True``: a container, particles stay
    inside. Continuous detection along each particle's path during the step.
    """

    kind = "sphere"
    needs_previous_positions = True

    def __init__(self, center=(0.0, 0.0, 0.0), radius: float = 1.0, inside: bool = False,
                 restitution: float = 0.5, friction: float = 0.0) -> None:
        super().__init__(restitution, friction)
        c = np.asarray(center, dtype=np.float64)
        self.center = as_vector(c, c.shape[0] if c.ndim == 1 else -1, "center")
        self.radius = as_real(radius, "radius", positive=True)
        self.inside = bool(inside)

    def _vectors(self):
        return {"center": self.center}

    def feature_size(self) -> tuple[str, float]:
        return ("sphere radius", self.radius)

    def signed_distance(self, points) -> np.ndarray:
        r = np.linalg.norm(np.asarray(points) - self.center, axis=-1)
        return self.radius - r if self.inside else r - self.radius

    def surface(self, points) -> tuple[np.ndarray, np.ndarray]:
        q = np.asarray(points, dtype=np.float64) - self.center
        r = np.linalg.norm(q, axis=-1, keepdims=True)
        u = np.divide(q, r, out=np.zeros_like(q), where=r > 0)
        u[r[..., 0] == 0, 0] = 1.0  # at the centre any direction will do
        r = r[..., 0]
        return (self.radius - r, -u) if self.inside else (r - self.radius, u)

    def fused(self) -> FusedCollider | None:
        if not self._resolve_is(Sphere):
            return None
        kind = "sphere_inside" if self.inside else "sphere"
        return FusedCollider(kind, self.center, np.zeros_like(self.center),
                             self.radius, self.restitution, self.friction)

    def _record(self) -> FusedCollider:
        return FusedCollider("sphere_inside" if self.inside else "sphere", self.center,
                             np.zeros_like(self.center), self.radius, self.restitution, self.friction)

    def resolve(self, X, V, Xprev, free, n, rest_speed) -> int:
        return _resolve_with_kernel(self._record(), X, V, Xprev, free, n, rest_speed)

    def contact_record(self) -> FusedCollider | None:
        return self.fused() if self._resolve_is(Sphere) else None

    def info(self) -> ColliderInfo:
        return ColliderInfo("sphere", {"center": self.center.tolist(), "radius": self.radius,
                                       "inside": self.inside})


class Box(Collider):
    """An axis-aligned box [lower, upper].

    ``inside=False``: a solid block, particles stay outside (continuous detection: a particle whose path
    crosses the box is stopped at its entry face). ``inside=True``: a container, particles stay inside
    (each face acts as a plane).
    """

    kind = "box"

    def __init__(self, lower=(-1.0, -1.0, -1.0), upper=(1.0, 1.0, 1.0), inside: bool = False,
                 restitution: float = 0.5, friction: float = 0.0) -> None:
        super().__init__(restitution, friction)
        lo = np.asarray(lower, dtype=np.float64)
        self.lower = as_vector(lo, lo.shape[0] if lo.ndim == 1 else -1, "lower")
        self.upper = as_vector(upper, self.lower.shape[0], "upper")
        if np.any(self.upper <= self.lower):
            raise ValueError("Box upper must be greater than lower on every axis")
        self.inside = bool(inside)

    def _vectors(self):
        return {"lower": self.lower, "upper": self.upper}

    @property
    def needs_previous_positions(self) -> bool:  # type: ignore[override]
        """Solid: continuous detection; container: each face is a plane, which needs the start for
        friction."""
        return not self.inside or self.friction > 0.0

    def feature_size(self) -> tuple[str, float]:
        return ("box side", float(np.min(self.upper - self.lower)))

    def signed_distance(self, points) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64)
        below, above = self.lower - p, p - self.upper
        if self.inside:
            return -np.max(np.maximum(below, above), axis=-1)
        outside = np.sqrt(np.sum(np.maximum(np.maximum(below, above), 0.0) ** 2, axis=-1))
        inner = np.max(np.maximum(below, above), axis=-1)
        return np.where(inner > 0, outside, inner)

    def surface(self, points) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(points, dtype=np.float64)
        below, above = self.lower - p, p - self.upper
        gap = np.maximum(below, above)  # per axis: > 0 outside that slab
        axis = np.argmax(gap, axis=-1)
        rows = np.arange(p.shape[0])
        face = np.zeros_like(p)  # outward normal of the face whose slab gap is largest
        face[rows, axis] = np.where(above[rows, axis] >= below[rows, axis], 1.0, -1.0)
        if self.inside:
            return -gap[rows, axis], -face
        out = np.maximum(gap, 0.0) * np.where(above >= below, 1.0, -1.0)
        dist = np.linalg.norm(out, axis=-1)
        inside = dist == 0.0
        normal = np.where(inside[:, None], face, out / np.where(inside, 1.0, dist)[:, None])
        return np.where(inside, gap[rows, axis], dist), normal

    def _record(self) -> FusedCollider:
        return FusedCollider("box_inside" if self.inside else "box", self.lower, self.upper, 0.0,
                             self.restitution, self.friction)

    def fused(self) -> FusedCollider | None:
        return self._record() if self._resolve_is(Box) else None

    def resolve(self, X, V, Xprev, free, n, rest_speed) -> int:
        return _resolve_with_kernel(self._record(), X, V, Xprev, free, n, rest_speed)

    def contact_record(self) -> FusedCollider | None:
        return self.fused() if self._resolve_is(Box) else None

    def info(self) -> ColliderInfo:
        return ColliderInfo("box", {"lower": self.lower.tolist(), "upper": self.upper.tolist(),
                                    "inside": self.inside})
