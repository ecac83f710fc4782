"""Miller's crawling worm: springs whose rest lengths follow a travelling wave, with directional friction.

After G. Miller, "The motion dynamics of snakes and worms" (SIGGRAPH 1988): a chain of masses joined by
springs; a contraction wave runs from tail to head, and ground friction is much stronger against backward
motion than forward (like setae), so the worm inches forward.
"""

from __future__ import annotations

import numpy as np

import particleviz as pv
from particleviz.forces import Force

DESCRIPTION = "Miller's crawling worm: rest lengths follow a travelling wave, directional ground friction"
DEFAULT_STEPS = 3000
DEFAULT_EVERY = 10
#: what the energy audit expects: "passive" (never gains energy), "conservative" or "driven"
ENERGY = "driven"
#: how `particleviz record-review` records this scene for recordings/review/
REVIEW = {"note": "the scene's defaults"}

#: the parameters' types are build()'s annotations; their limits (see particleviz.params)
LIMITS = {"segments": "[1, 10000]"}


class DirectionalFriction(Force):
    """Viscous ground friction that depends on the direction of motion along the body.

    For particle i with body direction d_i (unit, tail to head, horizontal) and velocity v_i:
    f = -c_forward (v.d) d if v.d > 0 else -c_backward (v.d) d, plus -c_side times the horizontal
    sideways velocity. Only particles within ``contact_height`` of the ground (z = 0) feel it.
    Coefficients in kg/s.
    """

    def __init__(self, c_forward: float, c_backward: float, c_side: float, contact_height: float) -> None:
        self.c_forward, self.c_backward, self.c_side = c_forward, c_backward, c_side
        self.contact_height = contact_height

    def accumulate(self, X, V, t, F, n, system) -> None:
        x, v = X[:, :n], V[:, :n]
        d = np.zeros_like(x)
        d[:, 1:-1] = x[:, :-2] - x[:, 2:]  # index 0 is the head
        d[:, 0] = x[:, 0] - x[:, 1]
        d[:, -1] = x[:, -2] - x[:, -1]
        d[2] = 0.0
        d /= np.maximum(np.linalg.norm(d, axis=0), 1e-12)
        s = np.einsum("dn,dn->n", v, d)
        along = np.where(s > 0, self.c_forward, self.c_backward) * s * d
        side = v - s * d
        side[2] = 0.0
        touching = x[2] <= self.contact_height
        F[:, :n] -= (along + self.c_side * side) * touching


def build(
    seed: int = 0, dt: float | None = None, integrator: str | None = None, segments: int = 16
) -> pv.Simulation:
    system = pv.ParticleSystem(dim=3)
    r0 = 0.05
    x = -np.arange(segments + 1) * r0  # head at x = 0, body along -x
    pos = np.stack([x, np.zeros_like(x), np.full_like(x, 0.0)], axis=1)
    idx = system.add_particles(pos, masses=0.02)
    pairs = np.stack([idx[:-1], idx[1:]], axis=1)
    muscles = system.add_force(pv.DampedSprings(pairs, stiffness=60.0, damping=0.4, rest_lengths=r0))
    # a softer second-neighbour spring keeps the body from folding
    system.add_force(pv.DampedSprings(np.stack([idx[:-2], idx[2:]], axis=1), stiffness=5.0, damping=0.05))
    system.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    system.add_force(DirectionalFriction(c_forward=0.02, c_backward=2.0, c_side=1.0, contact_height=1e-3))
    system.add_collider(pv.Plane(point=(0, 0, 0), normal=(0, 0, 1), restitution=0.0, friction=0.0))

    amplitude, omega, wavelength = 0.3, 2 * np.pi * 1.5, 8.0  # 30 % contraction, 1.5 Hz, 8 segments
    phase = 2 * np.pi * np.arange(segments) / wavelength

    def muscle_wave(sim: pv.Simulation) -> None:
        # wave travels from tail (high index) to head (index 0)
        muscles.rest = r0 * (1.0 - amplitude * 0.5 * (1.0 + np.sin(omega * sim.system.time + phase)))

    sim = pv.Simulation(system, integrator or "symplectic_euler", dt or 1 / 1000, name="worm",
                        description=DESCRIPTION)
    sim.add_controller(muscle_wave)
    sim.radius, sim.color = 0.012, (220, 100, 160)
    sim.view_bounds = np.array([[-0.85, -0.1, 0.0], [0.4, 0.1, 0.05]])  # the body and its 3 s crawl (~0.3 m)
    return sim
