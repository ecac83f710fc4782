"""A rope: a chain of damped springs pinned at one end, swinging under gravity onto the ground."""

from __future__ import annotations

import numpy as np

import particleviz as pv

DESCRIPTION = "spring chain (rope) pinned at one end, swinging down and draping on the ground"
DEFAULT_STEPS = 1500
DEFAULT_EVERY = 3
#: what the energy audit expects: "passive" (never gains energy), "conservative" or "driven"
ENERGY = "passive"
#: how `particleviz record-review` records this scene for recordings/review/
REVIEW = {"note": "the scene's defaults"}

#: the parameters' types are build()'s annotations; their limits (see particleviz.params)
LIMITS = {"links": "[1, 10000]", "ks": "[0, inf)", "kd": "[0, inf)"}


def build(
    seed: int = 0,
    dt: float | None = None,
    integrator: str | None = None,
    links: int = 40,
    ks: float = 2000.0,
    kd: float = 0.5,
) -> pv.Simulation:
    """The rope: ``links`` springs over 2 m, link stiffness ``ks`` (N/m) and damping ``kd`` (kg/s)."""
    system = pv.ParticleSystem(dim=3)
    x = np.linspace(0.0, 2.0, links + 1)
    pos = np.stack([x, np.zeros_like(x), np.full_like(x, 2.2)], axis=1)
    idx = system.add_particles(pos, masses=0.05)
    system.set_fixed([idx[0]])
    pairs = np.stack([idx[:-1], idx[1:]], axis=1)
    system.add_force(pv.DampedSprings(pairs, stiffness=ks, damping=kd))
    system.add_force(pv.DampedSprings(np.stack([idx[:-2], idx[2:]], axis=1), stiffness=5.0, damping=0.05))
    system.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    system.add_force(pv.ViscousDrag(k=0.003))
    system.add_collider(pv.Plane(point=(0, 0, 0), normal=(0, 0, 1), restitution=0.1, friction=0.6))
    sim = pv.Simulation(system, integrator or "verlet", dt or 1 / 500, name="rope", description=DESCRIPTION)
    sim.radius, sim.color = 0.02, (200, 160, 40)
    sim.view_bounds = np.array([[-2.0, -0.5, 0.0], [2.0, 0.5, 2.2]])  # the arc the rope swings through
    return sim


def metrics(sim: pv.Simulation) -> dict[str, float]:
    """What a sweep reports for the rope (metres; stretch is a fraction of the rest length).

    - ``tip_height``: height of the free end;
    - ``lowest_height``: lowest particle's height;
    - ``max_stretch``: largest link elongation, (length - rest) / rest.
    """
    x = sim.system.positions
    links = next(f for f in sim.system.forces if isinstance(f, pv.DampedSprings))
    length = np.linalg.norm(x[links.si] - x[links.sj], axis=1)
    return {
        "tip_height": float(x[-1, 2]),
        "lowest_height": float(x[:, 2].min()),
        "max_stretch": float(np.max(length / links.rest - 1.0)),
    }
