"""Emitters: particles born at a rate with initial position/velocity distributions and a lifetime."""

from __future__ import annotations

import copy
import numbers
import os
from collections.abc import Callable

import numpy as np

from .validation import as_float_array, as_real, as_seed

Sampler = Callable[[np.random.Generator, int], np.ndarray]


def _returning(out: np.ndarray) -> Sampler:
    """A sampler that returns ``out`` (samples already drawn) whatever it is asked."""
    return lambda _rng, _k: out


def point(p, name: str = "p") -> Sampler:
    """Every sample at the point ``p`` (dim,)."""
    p = as_float_array(p, name)
    if p.ndim != 1 or p.shape[0] not in (2, 3):
        raise ValueError(f"{name} must be a point of 2 or 3 coordinates, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} contains NaN or inf: {p.tolist()}")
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
        self.rate = as_real(rate, "Emitter rate", nonnegative=True)
        self._position = position if callable(position) else point(position, "Emitter position")
        self._velocity = (velocity if callable(velocity) or velocity is None
                          else point(velocity, "Emitter velocity"))
        life = np.atleast_1d(as_float_array(lifetime, "Emitter lifetime"))
        if life.ndim != 1 or life.size not in (1, 2) or np.any(~np.isfinite(life)) or np.any(life <= 0):
            raise ValueError("Emitter lifetime must be > 0 seconds, a scalar or (min, max), "
                             f"got {lifetime!r}")
        if life[0] > life[-1]:
            raise ValueError(f"Emitter lifetime (min, max) must have min <= max, got {lifetime!r}")
        self.lifetime = (float(life[0]), float(life[-1]))
        self.mass = as_real(mass, "mass", positive=True)
        if max_particles is not None and (isinstance(max_particles, bool)
                                          or not isinstance(max_particles, numbers.Integral)
                                          or max_particles < 0):
            raise ValueError(f"max_particles must be None or an integer >= 0, got {max_particles!r}")
        self.max_particles = None if max_particles is None else int(max_particles)
        self.seed = as_seed(seed, "Emitter seed")
        self.rng = np.random.default_rng(seed)
        self._carry = 0.0
        self.emitted = 0
        # death times of this emitter's particles still alive (only tracked when max_particles is set):
        # the system removes a particle once its death time has passed, so counting the death times
        # still ahead counts this emitter's live particles whatever the others do
        self._deaths = np.zeros(0)

    def check(self, dim: int, dt: float) -> None:
        """Validate the emitter against a system of dimension ``dim`` stepped by ``dt`` seconds, before
        the first step: fixed points of the right length, samplers that return ``(k, dim)`` finite rows
        (probed on a copy of the generator, so the emitted stream is unchanged), and a rate whose step
        fits in memory."""
        for what, sampler in (("position", self._position), ("velocity", self._velocity)):
            if sampler is None:
                continue
            try:
                out = sampler(copy.deepcopy(self.rng), 2)
            except Exception:  # noqa: BLE001 - a sampler that needs the running simulation: checked per step
                continue
            self._sample(_returning(out), self.rng, 2, dim, what)
        self._check_memory(int(self.rate * dt + 1.0), dim)

    def _sample(self, sampler: Sampler, rng: np.random.Generator, k: int, dim: int, what: str) -> np.ndarray:
        out = as_float_array(sampler(rng, k), f"Emitter {what}")
        if out.shape != (k, dim):
            raise ValueError(f"Emitter {what}: the sampler returned shape {out.shape} for {k} particles in "
                             f"{dim}-D, expected ({k}, {dim})")
        if not np.all(np.isfinite(out)):
            raise ValueError(f"Emitter {what}: the sampler returned NaN or inf")
        return out

    def _check_memory(self, k: int, dim: int) -> None:
        """Refuse a step that would spawn more particles than the free memory holds (before allocating)."""
        need = k * _BYTES_PER_PARTICLE * (dim + 1)
        free = available_memory()
        if free is not None and need > free:
            raise MemoryError(
                f"Emitter(rate={self.rate:g}): one step would spawn {k:,} particles, needing about "
                f"{need / 1e9:.3g} GB, but only {free / 1e9:.3g} GB of memory is available; lower the rate "
                "or dt, or set max_particles")

    def snapshot(self) -> tuple:
        """What a reset restores: the generator's state, the fractional particle carried, the count
        emitted and the death times tracked."""
        return (copy.deepcopy(self.rng.bit_generator.state), self._carry, self.emitted, self._deaths.copy())

    def restore(self, state: tuple) -> None:
        """Put back a :meth:`snapshot`."""
        rng_state, self._carry, self.emitted, deaths = state
        self.rng.bit_generator.state = copy.deepcopy(rng_state)
        self._deaths = deaths.copy()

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
        dim = system.dim
        self._check_memory(k, dim)
        x = self._sample(self._position, self.rng, k, dim, "position")
        v = None if self._velocity is None else self._sample(self._velocity, self.rng, k, dim, "velocity")
        lo, hi = self.lifetime
        life = np.full(k, lo) if lo == hi else self.rng.uniform(lo, hi, k)
        system.add_particles(x, v, masses=self.mass, lifetime=life)
        self.emitted += k
        if self.max_particles is not None:
            self._deaths = np.concatenate([self._deaths, system.time + life])
        return k


#: bytes per spawned particle and coordinate, roughly: the state slots (x, v, f), the samples and the
#: geometric growth of the arrays (a copy while they grow)
_BYTES_PER_PARTICLE = 64


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (``MemAvailable``), or None when unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None
