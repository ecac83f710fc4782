"""Energy audit: a passive scene never gains energy (``particleviz bench energy``).

For every built-in scene that declares ``ENERGY = "passive"`` (no emitter, no actuation, no driving
field) the total energy E = kinetic + potential (gravity, springs, every force that has a potential) is
read every few steps. A passive scene can only lose energy: forces that do work on it are conservative
or dissipative, and the collision response removes (1 - e^2) of the normal kinetic energy, friction
removes tangential energy, and putting a particle back on a surface changes its potential energy by at
most m g (penetration depth). The audit reports each run's start, peak and end and its *rise*,

    rise = (max_t E(t) - E(0)) / S,    S = max(E(0) - min_t U(t), max_t K(t))

where S, the energy the scene has to spend (its initial kinetic energy plus the largest drop of
potential energy along the run), makes the figure independent of where the potential's zero lies. The
bound is a rise of at most 1 % of S. The *rebound*, the largest local rise max_t (E(t) - min_{s<=t} E(s)),
is reported too: putting particles back on a surface does work against the springs that pull them into
it, O(dt^2) per step, so a cloth pressed onto a sphere at a frame-sized step can gain back some of the
energy it lost while staying below its start. Scenes declared ``"conservative"`` (the galaxy) report
their drift (E(end) - E(0)) / S instead. Also audited: a 16 x 16 damped cloth falling onto a sphere, a
solid box and a plane under symplectic Euler, Verlet, RK4 and implicit Euler at dt = 5e-4 s.

``particleviz bench energy [--out DIR] [--quick]`` prints the table and writes one PNG of E(t) per run
group (``energy_scenes.png``, ``energy_cloths.png``) into ``DIR`` (default ``bench-out/``).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import particleviz as pv

#: the largest rise of total energy a passive run may show, as a fraction of its energy scale S
RISE_BOUND = 0.01
CLOTH_COLLIDERS = ("sphere", "box", "plane")
CLOTH_INTEGRATORS = ("symplectic_euler", "verlet", "rk4", "implicit_euler")


@dataclass
class EnergyTrace:
    """Energies (J) of one run, sampled every ``every`` steps: ``time`` (s), ``kinetic``, ``potential``."""

    name: str
    integrator: str
    time: np.ndarray
    kinetic: np.ndarray
    potential: np.ndarray

    @property
    def total(self) -> np.ndarray:
        return self.kinetic + self.potential

    @property
    def scale(self) -> float:
        """S = max(E(0) - min_t U(t), max_t K(t)): the energy the run has to spend (J); the second term
        matters only for a driven run, whose kinetic energy may exceed what it started with."""
        return float(max(self.total[0] - self.potential.min(), self.kinetic.max()))

    @property
    def rise(self) -> float:
        """(max_t E - E(0)) / S: how far the total energy ever rose above its start, relative."""
        return float((self.total.max() - self.total[0]) / self.scale)

    @property
    def rebound(self) -> float:
        """max_t (E(t) - min_{s <= t} E(s)) / S: the largest local rise, even one that stays below E(0)."""
        return float(np.max(self.total - np.minimum.accumulate(self.total)) / self.scale)

    @property
    def drift(self) -> float:
        """(E(end) - E(0)) / S."""
        return float((self.total[-1] - self.total[0]) / self.scale)


def energy_trace(sim: pv.Simulation, steps: int, every: int = 10) -> EnergyTrace:
    """Run ``sim`` for ``steps`` steps and read its energies at the start and every ``every`` steps."""
    s = sim.system
    t, ke, pe = [s.time], [s.kinetic_energy()], [s.potential_energy()]
    for k in range(1, steps + 1):
        sim.step()
        if k % every == 0 or k == steps:
            t.append(s.time)
            ke.append(s.kinetic_energy())
            pe.append(s.potential_energy())
    return EnergyTrace(sim.name, sim.integrator.name, np.array(t), np.array(ke), np.array(pe))


def falling_cloth(collider: str, integrator: str, n: int = 16, dt: float = 5e-4) -> pv.Simulation:
    """A damped ``n`` x ``n`` cloth (1 m, 1 kg, ks = 500 N/m, kd = 0.1 N s/m) dropped free onto ``collider``.

    ``collider``: ``"sphere"`` (r = 0.3 m), ``"box"`` (a 0.6 m solid block) or ``"plane"`` (the ground),
    each frictional (mu = 0.4) and non-bouncing, with the ground (z = 0) under the sphere and the box;
    the cloth starts 0.3 m above the collider's top.
    """
    from particleviz.scenes.cloth import make_cloth

    system = pv.ParticleSystem(dim=3)
    make_cloth(system, n, size=1.0, height=0.9, stiffness=500.0, damping=0.1, mass=1.0)
    system.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    shapes: dict[str, Callable[[], object]] = {
        "sphere": lambda: pv.Sphere(center=(0.0, 0.1, 0.3), radius=0.3, restitution=0.0, friction=0.4),
        "box": lambda: pv.Box(lower=(-0.3, -0.2, 0.0), upper=(0.3, 0.4, 0.6), restitution=0.0, friction=0.4),
        "plane": lambda: pv.Plane(point=(0.0, 0.0, 0.6), normal=(0.0, 0.0, 1.0), restitution=0.0,
                                  friction=0.4),
    }
    if collider not in shapes:
        raise ValueError(f"collider must be one of {', '.join(shapes)}, got {collider!r}")
    system.add_collider(shapes[collider]())
    if collider != "plane":  # the ground, for what slides off
        system.add_collider(pv.Plane(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), restitution=0.0,
                                     friction=0.4))
    return pv.Simulation(system, integrator, dt, name=f"cloth on {collider}")


def energy_class(module) -> str:
    """A scene module's declared ``ENERGY``; a scene that declares none is ``"driven"`` (not audited)."""
    return str(getattr(module, "ENERGY", "driven"))


def audited_scenes() -> dict[str, str]:
    """name -> ``"passive"`` or ``"conservative"`` for every built-in scene the audit runs, as discovered
    in ``particleviz/scenes/`` (a scene file dropped there is audited by what it declares)."""
    from particleviz.scenes import SCENES, load_scene

    kinds = {name: energy_class(load_scene(name)) for name in SCENES}
    return {name: kind for name, kind in kinds.items() if kind in ("passive", "conservative")}


def audit_scenes(quick: bool = False) -> tuple[list[EnergyTrace], list[EnergyTrace]]:
    """Traces of every passive and every conservative built-in scene at its defaults (``quick``: at most
    300 steps, and each scene built with its ``ENERGY_QUICK`` options, e.g. the rain with 10^4 drops)."""
    from particleviz.scenes import default_steps, load_scene

    passive: list[EnergyTrace] = []
    conservative: list[EnergyTrace] = []
    for name, kind in audited_scenes().items():
        module = load_scene(name)
        sim = module.build(**dict(getattr(module, "ENERGY_QUICK", {}))) if quick else module.build()
        steps = default_steps(module)
        if quick:
            steps = min(steps, 300)
        trace = energy_trace(sim, steps, every=max(1, steps // 200))
        trace.name = name  # the scene's name, whatever its Simulation is called
        (passive if kind == "passive" else conservative).append(trace)
    return passive, conservative


def audit_cloths(quick: bool = False) -> list[EnergyTrace]:
    """Traces of the falling cloth on each collider under each integrator (1.5 s; ``quick``: 0.5 s)."""
    steps = 1000 if quick else 3000
    return [energy_trace(falling_cloth(c, i), steps, every=20)
            for c in CLOTH_COLLIDERS for i in CLOTH_INTEGRATORS]


def _table(traces: list[EnergyTrace], conservative: bool = False) -> list[str]:
    head = "drift / S" if conservative else "rise / S"
    lines = [f"{'run':<18} {'integrator':<17} {'E start J':>11} {'E peak J':>11} {'E end J':>11} "
             f"{'S J':>10} {head:>10} {'rebound/S':>10}  verdict"]
    for tr in traces:
        figure = tr.drift if conservative else tr.rise
        verdict = "reported" if conservative else ("ok" if tr.rise <= RISE_BOUND else "GAINS ENERGY")
        lines.append(f"{tr.name:<18} {tr.integrator:<17} {tr.total[0]:>11.4g} {tr.total.max():>11.4g} "
                     f"{tr.total[-1]:>11.4g} {tr.scale:>10.4g} {figure:>+10.2e} {tr.rebound:>10.2e}  "
                     f"{verdict}")
    return lines


def _plot(traces: list[EnergyTrace], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(tr.name for tr in traces))
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.2), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        for tr in (t for t in traces if t.name == name):
            ax.plot(tr.time, tr.total, label=tr.integrator, lw=1.2)
        ax.set_title(name)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("total energy (J)")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="particleviz bench energy", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="bench-out", help="folder for the PNG plots (default bench-out/)")
    parser.add_argument("--quick", action="store_true", help="shorter runs (as the tests do)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    passive, conservative = audit_scenes(args.quick)
    cloths = audit_cloths(args.quick)
    print("passive built-in scenes (bound: rise <= 1 % of S)")
    print("\n".join(_table(passive)))
    print("\nconservative built-in scenes (drift reported)")
    print("\n".join(_table(conservative, conservative=True)))
    print("\ncloth falling onto each collider, dt = 5e-4 s (bound: rise <= 1 % of S)")
    print("\n".join(_table(cloths)))
    _plot(passive + conservative, out / "energy_scenes.png", "built-in scenes: total energy")
    _plot(cloths, out / "energy_cloths.png", "16x16 cloth falling onto a collider: total energy")
    print(f"\nwrote {out / 'energy_scenes.png'} and {out / 'energy_cloths.png'}")
    failed = [tr for tr in passive + cloths if tr.rise > RISE_BOUND]
    return 1 if failed else 0
