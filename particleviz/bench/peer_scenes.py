"""The two scenes of the peer comparison (issue 10), as plain arrays every tool starts from.

- **Scene A, rain**: ``n`` particles with masses uniform in 0.5-1.5 kg (or unit masses) under gravity
  and viscous drag (k = 0.1 kg/s) falling onto the ground plane z = 0 (restitution 0.5, friction 0.2),
  symplectic Euler at dt = 1e-3 s, float64. The state is "mid-fall": ``SETTLED`` of the particles (a
  random subset, so the contact branch is not a contiguous block) rest on the surface and slide on it
  (horizontal speeds ~0.5 m/s, which friction slows), the rest fall from up to 2 m above it at up to
  5 m/s, so within a timed run particles land, bounce, rest and slide.
- **Cloth 256²**: a grid of 1 g particles 1 cm apart with structural, shear and bend springs
  (ks = 1000 N/m, kd = 0.1 kg/s, rest lengths from the flat grid), two pinned corners, gravity,
  symplectic Euler at dt = 1e-4 s. The free particles start displaced by a seeded 1 mm jitter so every
  spring pulls from the first step (a flat grid at rest would make a correctness check near-trivial).

Every tool gets the same arrays from the same seed. :func:`rain_system` and :func:`cloth_system` build
the same scenes as a particleviz user would, through the public API.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import particleviz as pv
from particleviz.scenes.cloth import grid_springs

#: scene A's physics (SI units)
RAIN_DT = 1e-3
GRAVITY = -9.81
DRAG = 0.1  # kg/s
RESTITUTION = 0.5
FRICTION = 0.2
#: the normal speed (m/s) below which contact is resting, not a bounce: particleviz's default 2 dt |g|
REST_SPEED = 2.0 * RAIN_DT * abs(GRAVITY)
#: fraction of the rain resting on the surface at the start
SETTLED = 0.3

#: the cloth's physics (SI units)
CLOTH_DT = 1e-4
CLOTH_KS = 1000.0  # N/m
CLOTH_KD = 0.1  # kg/s
CLOTH_MASS = 1e-3  # kg per particle
CLOTH_SPACING = 0.01  # m
CLOTH_JITTER = 1e-3  # m


@dataclass
class RainState:
    """Scene A's initial state: ``x``, ``v`` (3, n) in m and m/s (structure of arrays), ``m`` (n,) kg."""

    x: np.ndarray
    v: np.ndarray
    m: np.ndarray

    @property
    def n(self) -> int:
        return self.x.shape[1]


@dataclass
class ClothState:
    """The cloth: ``x``, ``v`` (3, n); ``pairs`` (M, 2) int64 springs; ``rest`` (M,) m; ``pinned`` indices."""

    x: np.ndarray
    v: np.ndarray
    pairs: np.ndarray
    rest: np.ndarray
    pinned: np.ndarray
    side: int

    @property
    def n(self) -> int:
        return self.x.shape[1]

    @property
    def springs(self) -> int:
        return self.pairs.shape[0]

    @property
    def free(self) -> np.ndarray:
        """``(n,)`` 1.0 for a moving particle, 0.0 for a pinned one."""
        w = np.ones(self.n)
        w[self.pinned] = 0.0
        return w


# --------------------------------------------------------------------------- surfaces of scene A
#: the sphere variant (for `bench speed`): a large ball whose top is near z = 0 under the 10 m square
SPHERE_RADIUS = 50.0
SPHERE_CENTER = (5.0, 5.0, -SPHERE_RADIUS)
#: the box variant: a solid slab whose top face is z = 0
BOX_LOWER, BOX_UPPER = (-1.0, -1.0, -1.0), (11.0, 11.0, 0.0)
SURFACES = ("plane", "sphere", "box", "none")


def surface_height(surface: str, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Height (m) of the ground of ``surface`` above (x, y); 0 for the plane, the box and ``none``."""
    if surface not in SURFACES:
        raise ValueError(f"surface must be one of {SURFACES}, got {surface!r}")
    if surface == "sphere":
        cx, cy, cz = SPHERE_CENTER
        return cz + np.sqrt(SPHERE_RADIUS**2 - (x - cx) ** 2 - (y - cy) ** 2)
    return np.zeros_like(x)


def _over_the_square(rng: np.random.Generator, n: int, surface: str):
    """``x``, ``v`` (3, n) to fill (x and y already drawn uniform over the 10 m square) and the ground
    height of ``surface`` under each drop (m)."""
    x = np.empty((3, n))
    v = np.empty((3, n))
    x[0] = rng.uniform(0.0, 10.0, n)
    x[1] = rng.uniform(0.0, 10.0, n)
    return x, v, surface_height(surface, x[0], x[1])


def rain_state(n: int, seed: int = 0, masses: bool = True, surface: str = "plane") -> RainState:
    """Scene A at mid-fall (see the module docstring): ``n`` particles over the 10 m square [0, 10]².

    ``masses`` False gives unit masses (the fast case of particleviz's older benchmark); ``surface``
    says which ground the settled particles rest on ("none" keeps the same state for the step without
    collisions).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    rng = np.random.default_rng(seed)
    x, v, ground = _over_the_square(rng, n, surface)
    settled = rng.random(n) < SETTLED
    x[2] = np.where(settled, ground, ground + rng.uniform(0.0, 2.0, n))
    v[0] = np.where(settled, rng.normal(0.0, 0.5, n), rng.normal(0.0, 1.0, n))
    v[1] = np.where(settled, rng.normal(0.0, 0.5, n), rng.normal(0.0, 1.0, n))
    v[2] = np.where(settled, 0.0, -rng.uniform(0.0, 5.0, n))
    m = rng.uniform(0.5, 1.5, n) if masses else np.ones(n)
    return RainState(x, v, m)


def touching_state(n: int, share: float, surface: str, seed: int = 1) -> RainState:
    """Scene A with exactly ``share`` of the ``n`` drops touching ``surface`` (resting on it, sliding
    along it at ~0.5 m/s, their velocity tangent to it) and the others 1-3 m above it, falling at up to
    1 m/s, so none lands within ~0.3 s: the share of touching drops stays what it says through a timed
    run (``rain_state``'s drops land as it runs). Per-particle masses, as rain_state."""
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"share must be in [0, 1], got {share!r}")
    rng = np.random.default_rng(seed)
    x, v, ground = _over_the_square(rng, n, surface)
    touch = np.zeros(n, bool)
    touch[rng.permutation(n)[: int(round(share * n))]] = True
    x[2] = np.where(touch, ground, ground + rng.uniform(1.0, 3.0, n))
    v[0] = rng.normal(0.0, 0.5, n)
    v[1] = rng.normal(0.0, 0.5, n)
    v[2] = np.where(touch, 0.0, -rng.uniform(0.0, 1.0, n))
    if surface == "sphere":
        normal = x - np.array(SPHERE_CENTER)[:, None]
        normal /= np.linalg.norm(normal, axis=0)
        v = np.where(touch, v - (v * normal).sum(axis=0) * normal, v)
    return RainState(x, v, rng.uniform(0.5, 1.5, n))


def rain_system(state: RainState, surface: str = "plane", masses: bool = True) -> pv.ParticleSystem:
    """Scene A as a particleviz user writes it: particles, gravity, drag and the ground collider."""
    system = pv.ParticleSystem(dim=3, capacity=state.n)
    system.add_particles(state.x.T, state.v.T)
    if masses:
        system.set_masses(state.m)
    system.add_force(pv.Gravity((0.0, 0.0, GRAVITY)))
    system.add_force(pv.ViscousDrag(k=DRAG))
    if surface == "plane":
        system.add_collider(pv.Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), restitution=RESTITUTION,
                                     friction=FRICTION))
    elif surface == "sphere":
        system.add_collider(pv.Sphere(SPHERE_CENTER, SPHERE_RADIUS, restitution=RESTITUTION,
                                      friction=FRICTION))
    elif surface == "box":
        system.add_collider(pv.Box(BOX_LOWER, BOX_UPPER, restitution=RESTITUTION, friction=FRICTION))
    elif surface != "none":
        raise ValueError(f"surface must be one of {SURFACES}, got {surface!r}")
    return system


def rain_simulation(state: RainState, surface: str = "plane", masses: bool = True) -> pv.Simulation:
    return pv.Simulation(rain_system(state, surface, masses), "symplectic_euler", RAIN_DT, name="rain")


# --------------------------------------------------------------------------- cloth
def cloth_state(side: int, seed: int = 0) -> ClothState:
    """The ``side``-by-``side`` cloth (see the module docstring), grid in the plane z = 1 m."""
    if isinstance(side, bool) or not isinstance(side, (int, np.integer)) or side < 3:
        raise ValueError(f"cloth side must be an integer >= 3, got {side!r}")
    n = side * side
    u = np.arange(side) * CLOTH_SPACING
    gx, gy = np.meshgrid(u, u)
    grid = np.stack([gx.ravel(), gy.ravel(), np.ones(n)])
    s = grid_springs(side, side)
    pairs = np.concatenate([s["structural"], s["shear"], s["bend"]]).astype(np.int64)
    rest = np.sqrt(((grid[:, pairs[:, 0]] - grid[:, pairs[:, 1]]) ** 2).sum(axis=0))
    pinned = np.array([0, side - 1], dtype=np.int64)
    x = grid + np.random.default_rng(seed).normal(0.0, CLOTH_JITTER, (3, n))
    x[:, pinned] = grid[:, pinned]
    return ClothState(x, np.zeros((3, n)), pairs, rest, pinned, side)


def cloth_system(state: ClothState) -> pv.ParticleSystem:
    """The cloth as a particleviz user writes it (the layout of ``particleviz.bench.speed.make_cloth``)."""
    system = pv.ParticleSystem(dim=3, capacity=state.n)
    system.add_particles(state.x.T, state.v.T, masses=CLOTH_MASS)
    system.add_force(pv.DampedSprings(state.pairs, stiffness=CLOTH_KS, damping=CLOTH_KD,
                                      rest_lengths=state.rest))
    system.add_force(pv.Gravity((0.0, 0.0, GRAVITY)))
    system.set_fixed(state.pinned)
    return system


def cloth_simulation(state: ClothState) -> pv.Simulation:
    return pv.Simulation(cloth_system(state), "symplectic_euler", CLOTH_DT, name="cloth")


def csr(n: int, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-particle adjacency of ``pairs`` (M, 2): ``ptr`` (n+1,), neighbour ``nbr`` and spring ``spr``
    (2M,), each particle's springs in ascending spring order."""
    i, j = pairs[:, 0], pairs[:, 1]
    owner = np.concatenate([i, j])
    other = np.concatenate([j, i])
    spring = np.concatenate([np.arange(len(i)), np.arange(len(i))])
    order = np.lexsort((spring, owner))
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(owner, minlength=n), out=ptr[1:])
    return ptr, other[order].astype(np.int64), spring[order].astype(np.int64)
