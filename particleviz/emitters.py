"""Emitters: particles born at a rate with initial position/velocity distributions and a lifetime."""

from __future__ import annotations

import numbers
from collections.abc import Callable

import numpy as np

from .validation import as_real

Sampler = Callable[[np.random.Generator, int], np.ndarray]


def point(p) -> Sampler:
    """Every sample at the point ``p`` (dim,)."""
    p = np.asarray(p, dtype=np.float64)
    return lambda rng, k: np.broadcast_to(p, (k, p.shape[0])).copy()


def uniform_box(lower, upper) -> Sampler:
    """Uniform in the axis-aligned box [lower, upper] (metres, or m/s for velocities)."""
    lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    return lambda rng, k: rng.uniform(lo, hi, size=(k, lo.shape[0]))


def uniform_disc(center, radius: float, normal=(0.0, 0.0, 1.0)) -> Sampler:
    """Uniform on a disc of ``radius`` around ``center`` perpendicular to ``normal`` (3-D)."""
    c = np.asarray(center, dtype=np.float64)
    nrm = np.asarray(normal, dtype=np.float64)
    nrm = nrm / np.linalg.norm(nrm)
    a = np.cross(nrm, [1.0, 0.0, 0.0] if abs(nrm[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(nrm, a)

    def sample(rng: np.random.Generator, k: int) -> np.ndarray:
        r = radius * np.sqrt(rng.random(k))
        phi = rng.uniform(0, 2 * np.pi, k)
        return c + (r * np.cos(phi))[:, None] * a + (r * np.sin(phi))[:, None] * b

    return sample


def cone(direction, speed: float, spread_deg: float, speed_jitter: float = 0.0) -> Sampler:
    """Velocities within ``spread_deg`` of ``direction`` (uniform on the spherical cap; in 2-D the arc),
    with speed ``speed * (1 + U(-jitter, jitter))`` m/s."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    dim = d.shape[0]
    cos_max = np.cos(np.radians(spread_deg))

    def sample(rng: np.random.Generator, k: int) -> np.ndarray:
        s = speed * (1.0 + rng.uniform(-speed_jitter, speed_jitter, k))
        if dim == 2:
            ang = np.arctan2(d[1], d[0]) + rng.uniform(-np.radians(spread_deg), np.radians(spread_deg), k)
            return s[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        cz = rng.uniform(cos_max, 1.0, k)
        sz = np.sqrt(1.0 - cz * cz)
        phi = rng.uniform(0, 2 * np.pi, k)
        a = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(d, a)
        dirs = cz[:, None] * d + (sz * np.cos(phi))[:, None] * a + (sz * np.sin(phi))[:, None] * b
        return s[:, None] * dirs

    return sample


class Emitter:
    """Spawns particles at ``rate`` per second; each lives ``lifetime`` seconds, then is removed.

    Args:
        rate: particles per second (fractional rates accumulate across steps).
        position: a sampler ``(rng, k) -> (k, dim)`` (see :func:`point`, :func:`uniform_box`,
            :func:`uniform_disc`) or a fixed point.
        velocity: a sampler (see :func:`cone`) or a fixed vector; default zero.
        lifetime: seconds, a scalar or ``(min, max)`` for a uniform spread.
        mass: kg per particle.
        max_particles: the emitter pauses while this many of its own particles are alive.
        seed: seed of the emitter's own random generator (runs are reproducible).
    """

    def __init__(self, rate: float, position, velocity=None, lifetime=2.0, mass: float = 1.0,
                 max_particles: int | None = None, seed: int | None = 0) -> None:
        self.rate = as_real(rate, "rate", nonnegative=True)
        self._position = position if callable(position) else point(position)
        self._velocity = velocity if callable(velocity) or velocity is None else point(velocity)
        life = np.atleast_1d(np.asarray(lifetime, dtype=np.float64))
        if life.size not in (1, 2) or np.any(~np.isfinite(life)) or np.any(life <= 0):
            raise ValueError("lifetime must be > 0 seconds, a scalar or (min, max)")
        self.lifetime = (float(life[0]), float(life[-1]))
        self.mass = as_real(mass, "mass", positive=True)
        if max_particles is not None and (isinstance(max_particles, bool)
                                          or not isinstance(max_particles, numbers.Integral)
                                          or max_particles < 0):
            raise ValueError(f"max_particles must be None or an integer >= 0, got {max_particles!r}")
        self.max_particles = None if max_particles is None else int(max_particles)
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self._carry = 0.0
        self.emitted = 0
        # death times of this emitter's particles still alive (only tracked when max_particles is set):
        # the system removes a particle once its death time has passed, so counting the death times
        # still ahead counts this emitter's live particles whatever the others do
        self._deaths = np.zeros(0)

    def alive(self, system) -> int:
        """How many of this emitter's particles are alive (needs ``max_particles``; else all emitted)."""
        if self.max_particles is None:
            return self.emitted
        self._deaths = self._deaths[self._deaths > system.time]
        return int(self._deaths.size)

    def update(self, system, dt: float) -> int:
        """Spawn this step's particles into ``system``; returns how many were spawned."""
        self._carry += self.rate * dt
        # the tolerance keeps accumulated round-off from losing a particle when rate * t is an integer
        k = int(self._carry + 1e-9)
        self._carry -= k
        if self.max_particles is not None:
            k = max(0, min(k, self.max_particles - self.alive(system)))
        if k == 0:
            return 0
        x = np.asarray(self._position(self.rng, k), dtype=np.float64)
        v = None if self._velocity is None else np.asarray(self._velocity(self.rng, k), dtype=np.float64)
        lo, hi = self.lifetime
        life = np.full(k, lo) if lo == hi else self.rng.uniform(lo, hi, k)
        system.add_particles(x, v, masses=self.mass, lifetime=life)
        self.emitted += k
        if self.max_particles is not None:
            self._deaths = np.concatenate([self._deaths, system.time + life])
        return k
