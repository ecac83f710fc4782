"""A fountain: particles born at a rate from a nozzle, bouncing on the ground and off a ball, then removed."""

from __future__ import annotations

import numpy as np

import particleviz as pv

DESCRIPTION = "particle fountain from an emitter (rate, lifetime) bouncing on a ground plane and a sphere"
DEFAULT_STEPS = 1200
DEFAULT_EVERY = 2
#: what the energy audit expects: "passive" (never gains energy), "conservative" or "driven"
ENERGY = "driven"
#: how `particleviz record-review` records this scene for recordings/review/
REVIEW = {"steps": 1200, "every": 6, "velocities": False,
          "note": "5 s, 40 frames/s (default every 2 writes 4.3 MB), positions only"}


def build(seed: int = 0, dt: float | None = None, integrator: str | None = None) -> pv.Simulation:
    system = pv.ParticleSystem(dim=3)
    system.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    system.add_force(pv.ViscousDrag(k=0.002))
    system.add_collider(pv.Plane(point=(0, 0, 0), normal=(0, 0, 1), restitution=0.55, friction=0.3))
    system.add_collider(pv.Sphere(center=(0.9, 0.0, 0.35), radius=0.35, restitution=0.7))
    nozzle = pv.Emitter(
        rate=400.0,
        position=pv.uniform_disc(center=(0.0, 0.0, 0.05), radius=0.04),
        velocity=pv.cone(direction=(0.25, 0.0, 1.0), speed=5.0, spread_deg=12.0, speed_jitter=0.1),
        lifetime=(2.5, 3.5),
        mass=0.01,
        seed=seed,
    )
    sim = pv.Simulation(
        system, integrator or "symplectic_euler", dt or 1 / 240, emitters=[nozzle], name="fountain",
        description=DESCRIPTION,
    )
    sim.radius, sim.color = 0.012, (40, 140, 255)
    sim.view_bounds = np.array([[-1.1, -1.95, 0.0], [2.8, 1.95, 1.5]])  # the jet (apex ~1.3 m), its splash
    return sim
