"""Rain: many particles under gravity and drag onto a ground plane (the speed benchmark's scene)."""

from __future__ import annotations

import numpy as np

import particleviz as pv

DESCRIPTION = "rain of 100,000 particles under gravity and drag onto a ground plane (symplectic Euler)"
DEFAULT_STEPS = 500
DEFAULT_EVERY = 5
#: what the energy audit expects: "passive" (never gains energy), "conservative" or "driven"
ENERGY = "passive"
#: how the quick energy audit (`particleviz bench energy --quick`, the tests) builds it
ENERGY_QUICK = {"count": 10_000}
#: how `particleviz record-review` records this scene for recordings/review/
REVIEW = {"steps": 2000, "every": 25, "options": {"count": 1500},
          "note": "1,500 of 100,000 drops (one full frame is 1.2 MB), 2 s"}

#: the parameters' types are build()'s annotations; their limits (see particleviz.params)
LIMITS = {"count": "[1, 10000000]"}


def make_rain(count: int, seed: int = 0, dim: int = 3) -> pv.ParticleSystem:
    """``count`` unit-mass drops in a 10 m box above the ground, gravity, drag k = 0.1 kg/s, a plane."""
    rng = np.random.default_rng(seed)
    system = pv.ParticleSystem(dim=dim, capacity=count)
    lower, upper = np.zeros(dim), np.full(dim, 10.0)
    lower[-1] = 1.0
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
    seed: int = 0, dt: float | None = None, integrator: str | None = None, count: int = 100_000
) -> pv.Simulation:
    sim = pv.Simulation(make_rain(count, seed), integrator or "symplectic_euler", dt or 1e-3, name="rain")
    sim.radius, sim.color = 0.02, (90, 150, 240)
    return sim
