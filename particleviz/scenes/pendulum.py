"""A double pendulum of two rigid rods (Witkin's constrained dynamics): chaotic, and its energy plotted.

The pivot is a fixed particle; the rods are :class:`particleviz.Rods` with the defaults: no drift
feedback, the state projected back onto the rods after every step (``system.constraint_solver``). Under
RK4 at the scene's 1 ms step the total energy stays within ~1e-9 of its start over 10 s (the recording's
energy plot is flat) while the lower bob's path is chaotic.
"""

from __future__ import annotations

import numpy as np

import particleviz as pv

DESCRIPTION = "double pendulum of two rigid rods (Lagrange-multiplier constraints): chaotic, energy conserved"
DEFAULT_STEPS = 10000
DEFAULT_EVERY = 20
#: what the energy audit expects: "passive" (never gains energy), "conservative" or "driven"
ENERGY = "conservative"
#: how `particleviz record-review` records this scene for recordings/review/
REVIEW = {"note": "the scene's defaults"}

#: the parameters' types are build()'s annotations; their limits (see particleviz.params)
LIMITS = {"length": "(0, inf)", "ks": "[0, inf)", "kd": "[0, inf)"}


def build(
    seed: int = 0,
    dt: float | None = None,
    integrator: str | None = None,
    theta1: float = 120.0,
    theta2: float = 160.0,
    length: float = 1.0,
    ks: float = 0.0,
    kd: float = 0.0,
) -> pv.Simulation:
    """Two rods of ``length`` m and two 1 kg bobs, released at rest at angles ``theta1``, ``theta2``
    (degrees from straight down); drift feedback ``ks`` (1/s^2), ``kd`` (1/s), off by default (the
    projection after each step holds the rods)."""
    t1, t2 = np.radians(theta1), np.radians(theta2)
    p1 = length * np.array([np.sin(t1), -np.cos(t1)])
    p2 = p1 + length * np.array([np.sin(t2), -np.cos(t2)])
    system = pv.ParticleSystem(dim=2)
    system.add_particles(np.array([[0.0, 0.0], p1, p2]), masses=1.0, fixed=np.array([True, False, False]))
    system.add_force(pv.Gravity((0.0, -9.81)))
    system.add_constraint(pv.Rods([[0, 1], [1, 2]], feedback=(ks, kd)))
    sim = pv.Simulation(system, integrator or "rk4", dt or 1e-3, name="pendulum", description=DESCRIPTION)
    sim.radius, sim.color = 0.15, (200, 80, 60)
    reach = 2.0 * length + 0.1
    sim.view_bounds = np.array([[-reach, -reach, 0.0], [reach, reach, 0.0]])
    return sim


def metrics(sim: pv.Simulation) -> dict[str, float]:
    """What a sweep reports: ``energy`` (J, zero at the pivot's height), ``max_stretch`` (largest relative
    rod length error) and the lower bob's position ``x2``, ``y2`` (m)."""
    s = sim.system
    rods = s.constraints[0]
    return {"energy": s.total_energy(), "max_stretch": float(np.abs(rods.stretch(s.positions)).max()),
            "x2": float(s.positions[2, 0]), "y2": float(s.positions[2, 1])}
