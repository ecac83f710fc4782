"""Beads on vertical circular wires (:class:`particleviz.OnCircle`): pendulums without rods.

Four wires of the same radius side by side, each with one bead released at rest at a larger angle
(30, 90, 150 and 175 degrees from the bottom): the period grows with the amplitude as the complete
elliptic integral says, 4 sqrt(R/g) K(sin^2(theta0/2)) (tests/test_constraints.py checks it).
"""

from __future__ import annotations

import numpy as np

import particleviz as pv

DESCRIPTION = "beads on vertical circular wires: pendulum periods grow with the amplitude (elliptic K)"
DEFAULT_STEPS = 6000
DEFAULT_EVERY = 20
#: what the energy audit expects: "passive" (never gains energy), "conservative" or "driven"
ENERGY = "conservative"
#: how `particleviz record-review` records this scene for recordings/review/
REVIEW = {"note": "the scene's defaults"}

#: the parameters' types are build()'s annotations; their limits (see particleviz.params)
LIMITS = {"radius": "(0, inf)", "ks": "[0, inf)", "kd": "[0, inf)"}

AMPLITUDES = (30.0, 90.0, 150.0, 175.0)


def build(
    seed: int = 0,
    dt: float | None = None,
    integrator: str | None = None,
    radius: float = 0.5,
    ks: float = 0.0,
    kd: float = 0.0,
) -> pv.Simulation:
    """One bead (0.1 kg) per wire of ``radius`` m about (0, y_k, 1 m), wires in x-z planes 0.4 m apart,
    released at the angles of ``AMPLITUDES``; drift feedback ``ks`` (1/s^2), ``kd`` (1/s), off by default
    (the projection after each step keeps the beads on their wires)."""
    system = pv.ParticleSystem(dim=3)
    system.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    for k, amp in enumerate(AMPLITUDES):
        center = np.array([0.0, 0.4 * (k - 1.5), 1.0])
        a = np.radians(amp)
        x = center + radius * np.array([np.sin(a), 0.0, -np.cos(a)])
        i = system.add_particles(x, masses=0.1)
        system.add_constraint(pv.OnCircle(i, center, radius, normal=(0.0, 1.0, 0.0), feedback=(ks, kd)))
    sim = pv.Simulation(system, integrator or "rk4", dt or 1e-3, name="bead", description=DESCRIPTION)
    sim.radius, sim.color = 0.04, (220, 120, 40)
    sim.view_bounds = np.array([[-radius - 0.1, -0.8, 0.9 - radius], [radius + 0.1, 0.8, 1.1 + radius]])
    return sim


def metrics(sim: pv.Simulation) -> dict[str, float]:
    """``energy`` (J) and ``max_violation``: the largest distance of a bead off its wire (m)."""
    s = sim.system
    off = max(float(np.abs(c.values(s.positions)).max()) for c in s.constraints)
    return {"energy": s.total_energy(), "max_violation": off}
