"""A rope: a chain of damped springs pinned at one end, swinging under gravity onto the ground."""

from __future__ import annotations

import numpy as np

import particleviz as pv

DESCRIPTION = "spring chain (rope) pinned at one end, swinging down and draping on the ground"
DEFAULT_STEPS = 1500
DEFAULT_EVERY = 3


def build(
    seed: int = 0, dt: float | None = None, integrator: str | None = None, links: int = 40
) -> pv.Simulation:
    system = pv.ParticleSystem(dim=3)
    x = np.linspace(0.0, 2.0, links + 1)
    pos = np.stack([x, np.zeros_like(x), np.full_like(x, 2.2)], axis=1)
    idx = system.add_particles(pos, masses=0.05)
    system.set_fixed([idx[0]])
    pairs = np.stack([idx[:-1], idx[1:]], axis=1)
    system.add_force(pv.DampedSprings(pairs, stiffness=2000.0, damping=0.5))
    system.add_force(pv.DampedSprings(np.stack([idx[:-2], idx[2:]], axis=1), stiffness=5.0, damping=0.05))
    system.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    system.add_force(pv.ViscousDrag(k=0.003))
    system.add_collider(pv.Plane(point=(0, 0, 0), normal=(0, 0, 1), restitution=0.1, friction=0.6))
    sim = pv.Simulation(system, integrator or "verlet", dt or 1 / 500, name="rope")
    sim.radius, sim.color = 0.02, (200, 160, 40)
    sim.view_bounds = np.array([[-2.0, -0.5, 0.0], [2.0, 0.5, 2.2]])  # the arc the rope swings through
    return sim
