"""Colliders: a pass after each integration step, as in Witkin's notes.

Detection uses the signed distance to the surface (for a plane the sign of (x - P) . N) and, for the
velocity response, the check N . v < 0 (moving into the surface). The response splits v into its normal
part v_N = (N . v) N and tangential part v_T = v - v_N and sets

    v' = v_T' - k_r v_N,    |v_T'| = max(0, |v_T| - mu |dv_N|)      (friction never reverses v_T)

then puts the particle back on the surface. A normal approach speed below ``rest_speed`` is zeroed rather
than bounced, so resting contact settles (no perpetual micro-bounce, no sinking). Spheres and boxes use
continuous detection: the segment from the position before the step to the one after is tested, so fast
particles cannot tunnel through them; they are placed at the time-of-impact point.

The internal protocol: ``resolve(X, V, Xprev, free, n, rest_speed) -> contacts`` on ``(dim, capacity)``
buffers; ``info()`` gives the static description for sinks; ``signed_distance(points)`` is > 0 on the
allowed side.
"""

from __future__ import annotations

import numpy as np

from .record.base import ColliderInfo
from .validation import as_real, as_vector

_INF = np.inf


def _respond(V: np.ndarray, idx: np.ndarray, normal: np.ndarray, kr: float, mu: float, rest: float) -> None:
    """Velocity response for particles ``idx`` with unit normals ``normal`` (dim, k) pointing outward."""
    v = V[:, idx]
    vn = np.einsum("dk,dk->k", v, normal)
    vt = v - vn * normal
    into = vn < 0.0
    new_vn = np.where(into, np.where(-vn > rest, -kr * vn, 0.0), vn)
    dvn = new_vn - vn
    vt_mag = np.sqrt(np.einsum("dk,dk->k", vt, vt))
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where((vt_mag > 0) & into, np.maximum(0.0, 1.0 - mu * dvn / vt_mag), 1.0)
    V[:, idx] = vt * scale + new_vn * normal


class Collider:
    """Base class: restitution k_r in [0, 1] and friction coefficient mu >= 0."""

    kind = ""
    needs_previous_positions = False

    def __init__(self, restitution: float, friction: float) -> None:
        self.restitution = as_real(restitution, "restitution", nonnegative=True)
        if self.restitution > 1.0:
            raise ValueError(f"restitution must be in [0, 1], got {self.restitution}")
        self.friction = as_real(friction, "friction", nonnegative=True)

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

    def signed_distance(self, points) -> np.ndarray:
        """``(K,)`` distances in metres of ``(K, dim)`` points; < 0 means on the wrong side."""
        return np.einsum("kd,d->k", np.asarray(points, dtype=np.float64) - self.point, self.normal)

    def resolve(self, X, V, Xprev, free, n, rest_speed) -> int:
        x = X[:, :n]
        # written out rather than `normal @ x`: BLAS's threaded gemv is slow and erratic on a busy machine
        dist = sum(self.normal[d] * (x[d] - self.point[d]) for d in range(x.shape[0]))
        idx = np.flatnonzero((dist < 0.0) & (free[:n] > 0))
        if idx.size == 0:
            return 0
        X[:, idx] -= dist[idx] * self.normal[:, None]
        _respond(V, idx, np.repeat(self.normal[:, None], idx.size, axis=1), self.restitution, self.friction,
                 rest_speed)
        return int(idx.size)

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

    def signed_distance(self, points) -> np.ndarray:
        r = np.linalg.norm(np.asarray(points) - self.center, axis=-1)
        return self.radius - r if self.inside else r - self.radius

    def resolve(self, X, V, Xprev, free, n, rest_speed) -> int:
        c, R = self.center[:, None], self.radius
        x, xp = X[:, :n], Xprev[:, :n]
        rel = x - c
        r2 = np.einsum("dn,dn->n", rel, rel)
        movable = free[:n] > 0
        if self.inside:
            cand = np.flatnonzero((r2 > R * R) & movable)
        else:
            relp = xp - c
            rp2 = np.einsum("dn,dn->n", relp, relp)
            # endpoint inside, or the segment dips into the ball although both ends are outside
            D = x - xp
            a = np.einsum("dn,dn->n", D, D)
            b = np.einsum("dn,dn->n", relp, D)
            with np.errstate(divide="ignore", invalid="ignore"):
                s_close = np.clip(-b / a, 0.0, 1.0)
            s_close = np.where(a > 0, s_close, 0.0)
            closest = relp + s_close * D
            dmin2 = np.einsum("dn,dn->n", closest, closest)
            cand = np.flatnonzero(((r2 < R * R) | ((dmin2 < R * R) & (rp2 >= R * R))) & movable)
        if cand.size == 0:
            return 0
        xc, xpc = x[:, cand], xp[:, cand]
        D = xc - xpc
        relp = xpc - c
        a = np.einsum("dk,dk->k", D, D)
        b = np.einsum("dk,dk->k", relp, D)
        cc = np.einsum("dk,dk->k", relp, relp) - R * R
        disc = np.maximum(b * b - a * cc, 0.0)
        sq = np.sqrt(disc)
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.inside:
                s = (-b + sq) / a  # leaving the container through its wall
                ok = (cc <= 0.0) & (a > 0)
            else:
                s = (-b - sq) / a  # entering the ball
                ok = (cc >= 0.0) & (a > 0)
        s = np.where(ok, np.clip(s, 0.0, 1.0), 1.0)
        pos = xpc + s * D
        # where the path start was already on the wrong side, project radially from the end point
        pos = np.where(ok, pos, xc)
        rel = pos - c
        rl = np.sqrt(np.einsum("dk,dk->k", rel, rel))
        degenerate = rl == 0.0  # exactly at the centre: any direction will do
        rl[degenerate] = 1.0
        outward = rel / rl
        outward[0, degenerate] = 1.0
        X[:, cand] = c + R * outward
        normal = -outward if self.inside else outward
        _respond(V, cand, normal, self.restitution, self.friction, rest_speed)
        return int(cand.size)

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
    needs_previous_positions = True

    def __init__(self, lower=(-1.0, -1.0, -1.0), upper=(1.0, 1.0, 1.0), inside: bool = False,
                 restitution: float = 0.5, friction: float = 0.0) -> None:
        super().__init__(restitution, friction)
        lo = np.asarray(lower, dtype=np.float64)
        self.lower = as_vector(lo, lo.shape[0] if lo.ndim == 1 else -1, "lower")
        self.upper = as_vector(upper, self.lower.shape[0], "upper")
        if np.any(self.upper <= self.lower):
            raise ValueError("Box upper must be greater than lower on every axis")
        self.inside = bool(inside)
        self.needs_previous_positions = not self.inside

    def _vectors(self):
        return {"lower": self.lower, "upper": self.upper}

    def signed_distance(self, points) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64)
        below, above = self.lower - p, p - self.upper
        if self.inside:
            return -np.max(np.maximum(below, above), axis=-1)
        outside = np.sqrt(np.sum(np.maximum(np.maximum(below, above), 0.0) ** 2, axis=-1))
        inner = np.max(np.maximum(below, above), axis=-1)
        return np.where(inner > 0, outside, inner)

    def resolve(self, X, V, Xprev, free, n, rest_speed) -> int:
        if self.inside:
            return self._resolve_container(X, V, free, n, rest_speed)
        return self._resolve_solid(X, V, Xprev, free, n, rest_speed)

    def _resolve_container(self, X, V, free, n, rest_speed) -> int:
        total = 0
        dim = self.lower.shape[0]
        movable = free[:n] > 0
        for d in range(dim):
            for bound, sign in ((self.lower[d], 1.0), (self.upper[d], -1.0)):
                idx = np.flatnonzero(((X[d, :n] - bound) * sign < 0.0) & movable)
                if idx.size == 0:
                    continue
                X[d, idx] = bound
                normal = np.zeros((dim, idx.size))
                normal[d] = sign
                _respond(V, idx, normal, self.restitution, self.friction, rest_speed)
                total += idx.size
        return total

    def _resolve_solid(self, X, V, Xprev, free, n, rest_speed) -> int:
        lo, hi = self.lower[:, None], self.upper[:, None]
        x, xp = X[:, :n], Xprev[:, :n]
        movable = free[:n] > 0
        inside_end = np.all((x > lo) & (x < hi), axis=0)
        # slab test of the path segment
        D = x - xp
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (lo - xp) / D
            t2 = (hi - xp) / D
        in_slab = (xp >= lo) & (xp <= hi)
        t_near = np.where(D == 0, np.where(in_slab, -_INF, _INF), np.minimum(t1, t2))
        t_far = np.where(D == 0, np.where(in_slab, _INF, -_INF), np.maximum(t1, t2))
        t_enter = t_near.max(axis=0)
        t_exit = t_far.min(axis=0)
        start_outside = ~np.all((xp > lo) & (xp < hi), axis=0)
        crossing = start_outside & (t_enter <= t_exit) & (t_enter >= 0.0) & (t_enter <= 1.0) & (t_exit > 0.0)
        cand = np.flatnonzero((crossing | inside_end) & movable)
        if cand.size == 0:
            return 0
        dim = self.lower.shape[0]
        cross = crossing[cand]
        axis = np.where(cross, t_near[:, cand].argmax(axis=0), 0)
        pos = xp[:, cand] + np.clip(t_enter[cand], 0.0, 1.0) * D[:, cand]
        sign = np.where(D[axis, cand] > 0, -1.0, 1.0)  # entering through the face facing the motion
        # particles that started inside: leave through the nearest face
        stuck = ~cross
        if np.any(stuck):
            xs = x[:, cand[stuck]]
            gaps = np.concatenate([xs - lo, hi - xs])  # distance to each of the 2*dim faces
            face = gaps.argmin(axis=0)
            axis[stuck] = face % dim
            sign[stuck] = np.where(face < dim, -1.0, 1.0)
            pos[:, stuck] = xs
        k = np.arange(cand.size)
        pos[axis, k] = np.where(sign < 0, self.lower[axis], self.upper[axis])
        X[:, cand] = pos
        normal = np.zeros((dim, cand.size))
        normal[axis, k] = sign
        _respond(V, cand, normal, self.restitution, self.friction, rest_speed)
        return int(cand.size)

    def info(self) -> ColliderInfo:
        return ColliderInfo("box", {"lower": self.lower.tolist(), "upper": self.upper.tolist(),
                                    "inside": self.inside})
