"""Two disc galaxies on a collision course under softened mutual gravity (n-body)."""

from __future__ import annotations

import numpy as np

import particleviz as pv

DESCRIPTION = "two disc galaxies colliding under softened n-body gravity (NBodyGravity, velocity Verlet)"
DEFAULT_STEPS = 1500
DEFAULT_EVERY = 5
#: what the energy audit expects: "passive" (never gains energy), "conservative" or "driven"
ENERGY = "conservative"
#: how `particleviz record-review` records this scene for recordings/review/
REVIEW = {"steps": 1500, "every": 10, "velocities": False, "note": "3 s, 50 frames/s, positions only"}

#: the parameters' types are build()'s annotations; their limits (see particleviz.params)
LIMITS = {"stars": "[1, 1000000]", "method": ["direct", "barnes_hut", "auto"], "theta": "(0, 1]"}


def disc(rng: np.random.Generator, count: int, core_mass: float, radius: float, G: float):
    """Positions and velocities of ``count`` stars on circular orbits around a core at the origin."""
    r = radius * np.sqrt(rng.uniform(0.04, 1.0, count))
    phi = rng.uniform(0, 2 * np.pi, count)
    pos = np.stack([r * np.cos(phi), r * np.sin(phi), rng.normal(0, 0.02 * radius, count)], axis=1)
    speed = np.sqrt(G * core_mass / r)
    vel = np.stack([-speed * np.sin(phi), speed * np.cos(phi), np.zeros(count)], axis=1)
    return pos, vel


#: (stars, core) colours of the left and the right galaxy: teal and gold, apart from the energy plot's
#: orange and blue and the pins' red
GALAXY_COLORS = (((40, 200, 180), (0, 110, 100)), ((240, 200, 60), (150, 110, 0)))


def build(
    seed: int = 0,
    dt: float | None = None,
    integrator: str | None = None,
    stars: int = 400,
    method: str = "direct",
    theta: float = 0.5,
) -> pv.Simulation:
    """``stars`` per disc (each disc's stars weigh 4 kg in all, so the discs keep their dynamics at any
    count); ``method`` and ``theta`` as for :class:`particleviz.NBodyGravity`: ``--set stars=50000 --set
    method='barnes_hut'`` runs a 10^5-star collision with the tree."""
    if isinstance(stars, bool) or not isinstance(stars, (int, np.integer)) or stars < 1:
        raise ValueError(f"stars must be a positive integer, got {stars!r}")
    gravity = pv.NBodyGravity(G=1.0, softening=0.1, method=method, theta=theta)
    rng = np.random.default_rng(seed)
    G, core = 1.0, 100.0
    system = pv.ParticleSystem(dim=3)
    for offset, drift, tilt in (
        ((-4.0, -2.5, 0.0), (1.0, 0.0, 0.0), 0.0),
        ((4.0, 2.5, 0.0), (-1.0, 0.0, 0.0), 0.6),
    ):
        pos, vel = disc(rng, stars, core, 1.5, G)
        c, s = np.cos(tilt), np.sin(tilt)
        rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        system.add_particles(pos @ rot.T + offset, vel @ rot.T + drift, masses=4.0 / stars)
        system.add_particles(np.array([offset]), np.array([drift]), masses=core)
    system.add_force(gravity)
    sim = pv.Simulation(system, integrator or "verlet", dt or 2e-3, name="galaxy", description=DESCRIPTION)
    # drawing: each galaxy its own colour (stars, then a darker core), stars big enough to see at 12 m
    colors = np.empty((system.n, 3), np.uint8)
    for k, (star_c, core_c) in enumerate(GALAXY_COLORS):
        first = k * (stars + 1)
        colors[first : first + stars], colors[first + stars] = star_c, core_c
    sim.radius, sim.color, sim.colors = 0.05, (250, 220, 150), colors
    sim.legend = [(f"{what}, galaxy {k + 1} ({side})", rgb)
                  for k, (side, pair) in enumerate(zip(("left", "right"), GALAXY_COLORS, strict=True))
                  for what, rgb in zip(("stars", "core"), pair, strict=True)]
    sim.view_bounds = np.array([[-6.5, -4.5, -2.0], [6.5, 4.5, 2.0]])  # both discs and their tidal tails
    return sim
