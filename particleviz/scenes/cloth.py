"""A square cloth pinned at two corners, falling onto a sphere: structural, shear and bend springs."""

from __future__ import annotations

import numpy as np

import particleviz as pv

DESCRIPTION = "hanging cloth (structural/shear/bend springs, two pinned corners) falling onto a sphere"
DEFAULT_STEPS = 1200
DEFAULT_EVERY = 4
#: what the energy audit expects: "passive" (never gains energy), "conservative" or "driven"
ENERGY = "passive"
#: how `particleviz record-review` records this scene for recordings/review/
REVIEW = {"steps": 1200, "every": 16, "options": {"n": 16},
          "note": "16x16 cloth instead of 24x24: each frame stores every spring"}

#: the parameters' types are build()'s annotations; their limits (see particleviz.params)
LIMITS = {"n": "[2, 500]", "ks": "[0, inf)", "kd": "[0, inf)"}


def grid_springs(nx: int, ny: int) -> dict[str, np.ndarray]:
    """Index pairs of a nx-by-ny particle grid (row-major): structural, shear and bend springs."""
    idx = np.arange(nx * ny).reshape(ny, nx)
    structural = np.concatenate(
        [
            np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], axis=1),
            np.stack([idx[:-1, :].ravel(), idx[1:, :].ravel()], axis=1),
        ]
    )
    shear = np.concatenate(
        [
            np.stack([idx[:-1, :-1].ravel(), idx[1:, 1:].ravel()], axis=1),
            np.stack([idx[:-1, 1:].ravel(), idx[1:, :-1].ravel()], axis=1),
        ]
    )
    bend = np.concatenate(
        [
            np.stack([idx[:, :-2].ravel(), idx[:, 2:].ravel()], axis=1),
            np.stack([idx[:-2, :].ravel(), idx[2:, :].ravel()], axis=1),
        ]
    )
    return {"structural": structural, "shear": shear, "bend": bend}


def make_cloth(
    system: pv.ParticleSystem,
    n: int,
    size: float,
    height: float,
    stiffness: float,
    damping: float,
    mass: float,
) -> np.ndarray:
    """Add an n-by-n horizontal cloth of side ``size`` metres at ``height``; returns its indices."""
    u = np.linspace(-size / 2, size / 2, n)
    gx, gy = np.meshgrid(u, u)
    pos = np.stack([gx.ravel(), gy.ravel(), np.full(n * n, height)], axis=1)
    idx = system.add_particles(pos, masses=mass / (n * n))
    springs = grid_springs(n, n)
    system.add_force(
        pv.DampedSprings(
            np.concatenate([springs["structural"], springs["shear"]]), stiffness=stiffness, damping=damping
        )
    )
    system.add_force(pv.DampedSprings(springs["bend"], stiffness=stiffness * 0.2, damping=damping * 0.2))
    return idx


def build(
    seed: int = 0,
    dt: float | None = None,
    integrator: str | None = None,
    n: int = 24,
    ks: float = 800.0,
    kd: float = 0.8,
) -> pv.Simulation:
    """An ``n``-by-``n`` cloth of 0.5 kg; structural and shear springs of stiffness ``ks`` (N/m) and
    damping ``kd`` (kg/s), bend springs at a fifth of both."""
    system = pv.ParticleSystem(dim=3)
    idx = make_cloth(system, n, size=1.6, height=1.2, stiffness=ks, damping=kd, mass=0.5)
    system.set_fixed([idx[0], idx[n - 1]])  # two corners of the first row
    system.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    system.add_force(pv.ViscousDrag(k=0.002))
    system.add_collider(pv.Sphere(center=(0.0, 0.25, 0.55), radius=0.35, restitution=0.0, friction=0.4))
    system.add_collider(pv.Plane(point=(0, 0, 0), normal=(0, 0, 1), restitution=0.0, friction=0.5))
    # implicit Euler takes the stiff springs at large steps; a loose CG tolerance is plenty for cloth. At
    # 1/400 s rather than a frame-sized 1/200 s: putting particles back on the sphere does work against
    # the cloth's tension, O(dt^2) (bench energy: a local energy rebound of 0.44 J at 1/200, 0.12 J here)
    sim = pv.Simulation(system, integrator or pv.ImplicitEuler(tol=1e-5), dt or 1 / 400, name="cloth",
                        description=DESCRIPTION)
    sim.radius, sim.color = 0.01, (230, 90, 60)
    sim.view_bounds = np.array([[-0.9, -0.95, 0.0], [0.9, 0.9, 1.2]])  # the cloth as it drapes to the ground
    return sim


def metrics(sim: pv.Simulation) -> dict[str, float]:
    """What a sweep reports for the cloth (metres; stretch is a fraction of the rest length).

    - ``lowest_height``: lowest particle's height (how far the cloth sags past the sphere);
    - ``mean_height``: mean particle height;
    - ``max_stretch``: largest elongation of a structural or shear spring, (length - rest) / rest;
    - ``mean_stretch``: mean of |length - rest| / rest over those springs.
    """
    x = sim.system.positions
    springs = next(f for f in sim.system.forces if isinstance(f, pv.DampedSprings))
    length = np.linalg.norm(x[springs.si] - x[springs.sj], axis=1)
    return {
        "lowest_height": float(x[:, 2].min()),
        "mean_height": float(x[:, 2].mean()),
        "max_stretch": float(np.max(length / springs.rest - 1.0)),
        "mean_stretch": float(np.mean(np.abs(length / springs.rest - 1.0))),
    }
