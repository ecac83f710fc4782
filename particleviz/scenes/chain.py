"""A hanging chain of rigid rods between two pins (:class:`particleviz.Rods` and :class:`particleviz.Pins`).

Released as a horizontal arc, the chain falls, swings and, slowed by air drag, settles into the catenary
through its two end points (tests/test_constraints.py checks the shape against the cosh).
"""

from __future__ import annotations

import numpy as np

import particleviz as pv

DESCRIPTION = "hanging chain of rigid rods between two pins: swings and settles into a catenary"
DEFAULT_STEPS = 3000
DEFAULT_EVERY = 10
#: what the energy audit expects: "passive" (never gains energy), "conservative" or "driven"
ENERGY = "passive"
#: how `particleviz record-review` records this scene for recordings/review/
REVIEW = {"note": "the scene's defaults"}

#: the parameters' types are build()'s annotations; their limits (see particleviz.params)
LIMITS = {"links": "[1, 10000]", "span": "(0, inf)", "length": "(0, inf)", "drag": "[0, inf)"}
#: conditions on several parameters, checked before build()
REQUIRES = [("length > span", "the chain must be longer than the distance between its pins")]


def arc(links: int, span: float, length: float, height: float) -> np.ndarray:
    """``(links + 1, 3)`` points of a horizontal circular arc of ``length`` m from (-span/2, 0, height)
    to (span/2, 0, height), bulging towards +y, equally spaced along the arc."""
    from scipy.optimize import brentq

    half = 0.5 * span
    # arc of radius R and half-angle a: R sin a = half, 2 R a = length
    a = brentq(lambda t: length * np.sin(t) / (2.0 * t) - half, 1e-9, np.pi - 1e-9)
    r = half / np.sin(a)
    phi = np.linspace(-a, a, links + 1)
    return np.stack([r * np.sin(phi), r * (np.cos(phi) - np.cos(a)), np.full_like(phi, height)], axis=1)


def build(
    seed: int = 0,
    dt: float | None = None,
    integrator: str | None = None,
    links: int = 40,
    span: float = 2.0,
    length: float = 3.0,
    drag: float = 0.02,
) -> pv.Simulation:
    """``links`` rods, total ``length`` m, pinned at both ends ``span`` m apart at 2.5 m; 1 kg in all;
    per-particle air drag ``drag`` (kg/s)."""
    system = pv.ParticleSystem(dim=3)
    x = arc(links, span, length, 2.5)
    idx = system.add_particles(x, masses=1.0 / (links + 1))
    system.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    system.add_force(pv.ViscousDrag(k=drag))
    system.add_constraint(pv.Rods(np.stack([idx[:-1], idx[1:]], axis=1)))
    system.add_constraint(pv.Pins([idx[0], idx[-1]]))
    sim = pv.Simulation(system, integrator or "rk4", dt or 2e-3, name="chain", description=DESCRIPTION)
    sim.radius, sim.color = 0.04, (120, 120, 140)
    sag = 0.5 * length
    sim.view_bounds = np.array([[-0.5 * span - 0.1, -sag, 2.5 - sag - 0.1], [0.5 * span + 0.1, sag, 2.6]])
    return sim


def metrics(sim: pv.Simulation) -> dict[str, float]:
    """``lowest_height`` (m), ``max_stretch`` (largest relative rod length error)."""
    s = sim.system
    rods = s.constraints[0]
    return {"lowest_height": float(s.positions[:, 2].min()),
            "max_stretch": float(np.abs(rods.stretch(s.positions)).max())}
