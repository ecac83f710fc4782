"""The energy audit: no passive scene gains energy, and the audit itself can tell when one does."""

from __future__ import annotations

import numpy as np
import pytest

import particleviz as pv
from particleviz import review
from particleviz.bench import energy
from particleviz.scenes import SCENES, load_scene


def test_every_builtin_scene_declares_what_its_energy_does():
    kinds = {name: energy.energy_class(load_scene(name)) for name in SCENES}  # undeclared: "driven"
    assert set(kinds.values()) <= {"passive", "conservative", "driven"}, kinds
    assert energy.audited_scenes() == {n: k for n, k in kinds.items() if k != "driven"}
    # a scene with an emitter, a controller (actuation) or a driving field must not claim to be passive:
    # read from the scene as built (small, as for review), not from a table of names
    for name in SCENES:
        sim = load_scene(name).build(seed=0, **review.REVIEW[name].options)
        driving = [f for f in sim.system.forces if isinstance(f, pv.ForceField)]
        if sim.emitters or sim.controllers or driving:
            assert kinds[name] == "driven", (name, kinds[name])


def test_passive_builtin_scenes_never_gain_energy():
    passive, conservative = energy.audit_scenes(quick=True)
    audited = energy.audited_scenes()
    assert [t.name for t in passive] == [n for n, k in audited.items() if k == "passive"]
    assert [t.name for t in conservative] == [n for n, k in audited.items() if k == "conservative"]
    for trace in passive:
        assert trace.rise <= energy.RISE_BOUND, (trace.name, trace.rise)
        assert trace.total[-1] <= trace.total[0], trace.name  # it ends no higher than it started
    for trace in conservative:  # e.g. the galaxy: Verlet keeps the energy of the n-body system
        assert abs(trace.drift) < 1e-3, (trace.name, trace.drift)


# the plane in the default run; the sphere and the box each compile their own fused cloth variant (~10 s)
@pytest.mark.parametrize("collider", [c if c == "plane" else pytest.param(c, marks=pytest.mark.slow)
                                      for c in energy.CLOTH_COLLIDERS])
def test_falling_cloth_never_gains_energy_on_any_collider(collider):
    for integrator in energy.CLOTH_INTEGRATORS:
        trace = energy.energy_trace(energy.falling_cloth(collider, integrator), steps=1000, every=20)
        assert trace.rise <= energy.RISE_BOUND, (collider, integrator, trace.rise)
        assert trace.total[-1] < trace.total[0] - 0.05 * trace.scale  # the landing took energy out


def test_the_audit_flags_a_scene_that_gains_energy():
    """A spring whose rest length a controller keeps stretching is driven: the audit must see its rise."""
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[0.0, 0, 0], [1.0, 0, 0]]), masses=0.1)
    springs = s.add_force(pv.DampedSprings(np.array([[0, 1]]), stiffness=50.0, damping=0.0))
    sim = pv.Simulation(s, "rk4", dt=1e-3, name="pumped")

    def pump(sm: pv.Simulation) -> None:
        springs.rest = np.array([1.0 + 0.3 * np.sin(20.0 * sm.system.time)])

    sim.add_controller(pump)
    trace = energy.energy_trace(sim, steps=2000)
    assert trace.rise > energy.RISE_BOUND


@pytest.mark.slow  # the whole quick bench, every scene and cloth (~11 s); the audit's parts are tested above
def test_bench_energy_command_prints_the_table_and_writes_the_plots(tmp_path, capsys):
    status = energy.main(["--quick", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert status == 0
    assert "cloth on sphere" in out and "GAINS" not in out
    import matplotlib.image as mpimg

    for name in ("energy_scenes.png", "energy_cloths.png"):
        img = mpimg.imread(tmp_path / name)
        assert img.shape[0] > 100 and img.shape[1] > 300
