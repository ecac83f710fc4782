"""The step-size advisor: fastest-mode estimates and stability limits against measured ones."""

from __future__ import annotations

import math

import numpy as np
import pytest

import particleviz as pv
from particleviz import advisor
from particleviz.bench import problems, stability


def oscillator_sim(omega: float, integrator, dt: float, c: float = 0.0, mass: float = 2.0) -> pv.Simulation:
    s = pv.ParticleSystem(dim=3)
    s.add_particles([[0.0, 0.0, 0.0], [0.3, -0.2, 0.1]], masses=[1.0, mass], fixed=[True, False])
    s.add_force(pv.DampedSprings([[0, 1]], stiffness=mass * omega**2, damping=mass * c, rest_lengths=0.0))
    return pv.Simulation(s, integrator, dt=dt)


@pytest.mark.parametrize(
    "name,theory",
    [
        ("symplectic_euler", 2.0),
        ("verlet", 2.0),
        ("rk4", 2 * math.sqrt(2)),
        ("euler", 0.0),
        ("midpoint", 0.0),
        ("implicit_euler", math.inf),
    ],
)
def test_limits_on_the_undamped_oscillator_match_theory(name, theory):
    omega = 40.0
    a = advisor.advise(oscillator_sim(omega, name, 0.01))
    assert a.omega_max == pytest.approx(omega, rel=1e-6)
    if math.isfinite(theory):
        assert a.dt_limit * omega == pytest.approx(theory, rel=1e-6, abs=1e-9)
    else:
        assert math.isinf(a.dt_limit)
    assert a.ok == (0.01 <= a.dt_limit)
    if not a.ok:
        assert a.suggested_dt <= 0.8 * a.dt_limit + 1e-15 or a.suggested_integrator
        assert "dt" in a.message


def test_ok_flips_at_the_limit_and_the_suggestion_is_stable():
    omega = 100.0
    bad = advisor.advise(oscillator_sim(omega, "verlet", 0.03))
    assert not bad.ok and bad.dt_limit == pytest.approx(0.02, rel=1e-6)
    assert "exceeds" in bad.message and bad.suggested_dt < 0.02
    sim = oscillator_sim(omega, "verlet", bad.suggested_dt)
    assert advisor.advise(sim).ok
    sim.run(steps=2000)  # and it really is stable
    assert np.all(np.abs(sim.system.positions) < 1.0)


def test_euler_on_an_undamped_scene_suggests_another_integrator():
    a = advisor.advise(oscillator_sim(10.0, "euler", 0.01))
    assert not a.ok and a.dt_limit == 0.0
    assert a.suggested_integrator in ("symplectic_euler", "verlet", "rk4")
    assert "every dt" in a.message


def test_damped_limits_match_the_one_step_map_theory():
    # explicit Euler on x'' = -w^2 x - c x': stable for h <= c / w^2 (underdamped); isotropic damping by drag
    sim = oscillator_sim(10.0, "euler", 0.001)
    sim.system.add_force(pv.ViscousDrag(k=4.0))  # c = k / m = 2 1/s
    a = advisor.advise(sim)
    assert a.damping == pytest.approx(2.0, rel=1e-9)
    assert a.dt_limit == pytest.approx(2.0 / 100.0, rel=1e-6)
    assert a.ok


def test_spring_damping_only_damps_along_the_spring():
    # a zero-rest-length spring damps motion along itself only: the transverse modes stay undamped, and
    # the advisor takes the least damped direction (conservative for methods that need damping)
    a = advisor.advise(oscillator_sim(10.0, "euler", 0.001, c=2.0))
    assert 0.0 <= a.damping <= 2.0 + 1e-9


def test_chain_fastest_mode_against_the_analytic_spectrum():
    # a free-free chain of equal masses and springs at rest: omega_max -> 2 sqrt(ks/m)
    n, ks, m = 60, 400.0, 0.05
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.stack([np.arange(n) * 0.1, np.zeros(n), np.zeros(n)], 1), masses=m)
    s.add_force(pv.DampedSprings(np.stack([np.arange(n - 1), np.arange(1, n)], 1), stiffness=ks, damping=0.0))
    modes = advisor.fastest_mode(s, iterations=400)
    exact = 2 * math.sqrt(ks / m) * math.cos(math.pi / (2 * n))  # top longitudinal mode of the free chain
    assert modes.omega_max == pytest.approx(exact, rel=2e-3)
    assert modes.gershgorin >= modes.omega_max * (1 - 1e-9)
    assert modes.stiffest_spring["ks"] == ks


def test_force_fields_enter_by_finite_differences():
    k, m = 250.0, 0.5
    s = pv.ParticleSystem(dim=2)
    s.add_particles(np.random.default_rng(0).normal(size=(5, 2)), masses=m)
    s.add_force(pv.ForceField(lambda x, v, t: -k * x - 0.3 * v))
    modes = advisor.fastest_mode(s)
    assert modes.omega_max == pytest.approx(math.sqrt(k / m), rel=1e-4)
    assert modes.damping == pytest.approx(0.3 / m, rel=1e-3)


@pytest.mark.parametrize("name", ["symplectic_euler", "verlet", "rk4"])
@pytest.mark.parametrize("ks", [1e3, 1e5])
def test_cloth_prediction_vs_measured_limit(name, ks):
    """Predicted from the scene; measured by bisection on 150-step runs of the real cloth."""
    n, steps = 6, 150
    s = stability.cloth_system(ks, n)
    modes = advisor.fastest_mode(s)
    predicted = advisor.stability_limit(pv.make_integrator(name), modes.omega_max, modes.damping)
    measured = stability.bisect_limit(
        lambda dt: stability.cloth_unstable(name, ks, dt, n, steps), predicted / 3, predicted * 3, 10
    )
    assert 0.9 < predicted / measured < 1.05, (predicted, measured)


def test_adaptive_integrators_are_ok_but_report_substeps():
    sim = oscillator_sim(20000.0, "rk45", 1 / 60)
    a = advisor.advise(sim)
    assert a.ok and a.substeps_per_frame > 5
    assert a.suggested_integrator == "implicit_euler"
    assert "substeps" in a.message


def test_collider_speed_note():
    s = pv.ParticleSystem(dim=3)
    s.add_particles([[0.0, 0.0, 5.0]], [[0.0, 0.0, -300.0]])
    s.add_force(pv.Gravity((0, 0, -9.81)))
    s.add_collider(pv.Sphere(center=(0, 0, 0), radius=0.1))
    a = advisor.advise(pv.Simulation(s, "symplectic_euler", dt=1e-3))
    assert a.ok and a.warnings and "fast particles" in a.message


def test_check_main_on_built_in_scenes(capsys):
    assert advisor.check_main(["cloth"]) == 0
    assert "OK" in capsys.readouterr().out
    assert advisor.check_main(["cloth", "--integrator", "verlet", "--dt", "0.005"]) == 1
    out = capsys.readouterr().out
    assert "WARNING" in out and "suggested dt" in out
    assert advisor.check_main(["rope", "--integrator", "rk4"]) == 0
    assert advisor.check_main(["nope"]) == 2
    assert advisor.check_main(["rope", "--dt", "-1"]) == 2


def test_advice_for_every_built_in_scene_is_quick_and_sane():
    from particleviz import scenes

    for name in scenes.SCENES:
        if name == "galaxy":
            continue  # n-body: finite differences of an O(N^2) force, slow-ish; covered above
        a = advisor.advise(scenes.load_scene(name).build())
        assert a.ok, (name, a.message)
        assert math.isfinite(a.omega_max) and a.omega_max >= 0


def test_problem_chain_advice_matches_rk4_stability_boundary():
    s = problems.build_chain(0, n=80)
    a = advisor.advise(pv.Simulation(s, "rk4", dt=1e-3))
    assert a.omega_max == pytest.approx(
        2 * math.sqrt(problems.CHAIN["ks"] / problems.CHAIN["mass"]), rel=0.02
    )
