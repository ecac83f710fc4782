"""Particles advected by a time-varying 2-D vector field (drag towards the local flow velocity)."""

from __future__ import annotations

import numpy as np

import particleviz as pv

DESCRIPTION = "2-D particles advected by a time-varying vortex field (ForceField, drag to the flow)"
DEFAULT_STEPS = 800
DEFAULT_EVERY = 2
#: what the energy audit expects: "passive" (never gains energy), "conservative" or "driven"
ENERGY = "driven"
#: how `particleviz record-review` records this scene for recordings/review/
REVIEW = {"steps": 800, "every": 8, "options": {"count": 2000}, "velocities": False,
          "note": "2,000 of the default 4,000 particles, 15 frames/s, positions only"}

#: the parameters' types are build()'s annotations; their limits (see particleviz.params)
LIMITS = {"count": "[1, 10000000]"}


def flow_velocity(x: np.ndarray, t: float) -> np.ndarray:
    """(N, 2) velocity in m/s of a divergence-free cellular flow whose cells drift and oscillate."""
    a = 0.6 * np.sin(0.7 * t)
    X, Y = x[:, 0] + 0.3 * t, x[:, 1]
    u = -np.pi * np.sin(np.pi * X) * np.cos(np.pi * (Y + a))
    v = np.pi * np.cos(np.pi * X) * np.sin(np.pi * (Y + a))
    return np.stack([u, v], axis=1) * 0.5


def build(
    seed: int = 0, dt: float | None = None, integrator: str | None = None, count: int = 4000
) -> pv.Simulation:
    rng = np.random.default_rng(seed)
    system = pv.ParticleSystem(dim=2)
    system.add_particles(rng.uniform([-2.0, -1.0], [2.0, 1.0], size=(count, 2)), masses=0.01)
    coupling = 0.2  # kg/s: response time m/k = 0.05 s
    system.add_force(pv.ForceField(lambda x, v, t: coupling * (flow_velocity(x, t) - v)))
    system.add_collider(pv.Box(lower=(-2.0, -1.0), upper=(2.0, 1.0), inside=True, restitution=0.5))
    sim = pv.Simulation(system, integrator or "rk4", dt or 1 / 120, name="flow", description=DESCRIPTION)
    sim.radius, sim.color = 0.01, (20, 170, 120)
    return sim
