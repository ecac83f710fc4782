"""Rain: many particles under gravity and drag onto a ground plane (the speed benchmark's scene)."""

from __future__ import annotations

import numpy as np

import particleviz as pv

DESCRIPTION = ("rain of 10,000 drops from 1-10 m under gravity and drag onto a ground plane, landing and "
               "settling within its 3 s (symplectic Euler)")
#: 3 s: a drop from 10 m lands at 1.4 s and has stopped bouncing (restitution 0.3) by ~2.7 s (measured:
#: 74 % of the drops on the ground at 2 s, 98 % at 2.5 s, all at 3 s)
DEFAULT_STEPS = 3000
#: 40 frames/s: 121 frames of 10^4 drops, 24 MB of .rrd and 28 MB of .mcap with their velocities
DEFAULT_EVERY = 25
#: what the energy audit expects: "passive" (never gains energy), "conservative" or "driven"
ENERGY = "passive"
#: how the quick energy audit (`particleviz bench energy --quick`, the tests) builds it
ENERGY_QUICK = {"count": 10_000}
#: how `particleviz record-review` records this scene for recordings/review/
REVIEW = {"steps": 2000, "every": 25, "options": {"count": 1500}, "velocities": False,
          "note": "1,500 of the default 10,000 drops, 2 s, positions only"}

#: the parameters' types are build()'s annotations; their limits (see particleviz.params)
LIMITS = {"count": "[1, 10000000]"}


def make_rain(
    count: int, seed: int = 0, dim: int = 3, heights: tuple[float, float] = (1.0, 10.0)
) -> pv.ParticleSystem:
    """``count`` unit-mass drops over a 10 m square (2-D: a 10 m line) at ``heights`` (m, lowest and
    highest) above the ground, velocities N(0, 1 m/s) per axis, gravity, drag k = 0.1 kg/s, a plane."""
    rng = np.random.default_rng(seed)
    system = pv.ParticleSystem(dim=dim, capacity=count)
    lower, upper = np.zeros(dim), np.full(dim, 10.0)
    lower[-1], upper[-1] = heights
    vel = rng.normal(0.0, 1.0, (count, dim))
    system.add_particles(rng.uniform(lower, upper, (count, dim)), vel)
    g = np.zeros(dim)
    g[-1] = -9.81
    system.add_force(pv.Gravity(g))
    system.add_force(pv.ViscousDrag(k=0.1))
    normal = np.zeros(dim)
    normal[-1] = 1.0
    system.add_collider(pv.Plane(point=np.zeros(dim), normal=normal, restitution=0.3, friction=0.2))
    return system


def build(
    seed: int = 0, dt: float | None = None, integrator: str | None = None, count: int = 10_000
) -> pv.Simulation:
    """``count`` drops (the speed benchmarks use 10^5 through :func:`make_rain`)."""
    sim = pv.Simulation(make_rain(count, seed), integrator or "symplectic_euler", dt or 1e-3, name="rain",
                        description=DESCRIPTION)
    sim.radius, sim.color = 0.02, (90, 150, 240)
    # where the drops go in 3 s: they fall from 1-10 m and, at N(0, 1 m/s) sideways, spread ~4 m beyond
    # the 10 m square they start over
    sim.view_bounds = np.array([[-4.0, -4.0, 0.0], [14.0, 14.0, 10.0]])
    return sim
