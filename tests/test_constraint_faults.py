"""Constraints that cannot be satisfied stop with a ConstraintError naming the constraint and the step;
bad input is refused when the constraint is added (issue #24, item 4). Each test failed before the fix."""

from __future__ import annotations

import numpy as np
import pytest

import particleviz as pv
from particleviz import advisor
from particleviz.errors import ConstraintError
from particleviz.scenes import load_scene


def test_collinear_rods_between_two_pins_stop_as_singular_at_the_first_step():
    s = pv.ParticleSystem(dim=2)
    s.add_particles(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), masses=1.0)
    s.add_force(pv.Gravity((0.0, -9.81)))
    s.add_constraint(pv.Pins([0, 2]))
    s.add_constraint(pv.Rods([[0, 1], [1, 2]]))
    sim = pv.Simulation(s, "rk4", 1e-3)
    with pytest.raises(ConstraintError, match=r"at step 1 .*system.constraints\[0\].*singular") as info:
        sim.run(duration=0.2)
    assert info.value.kind == "singular" and info.value.step == 1
    assert isinstance(info.value, pv.StabilityError)
    assert np.abs(s.positions).max() < 3.0  # before: the middle particle 1666 m up


@pytest.mark.parametrize("integrator", ["dop853", "symplectic_euler", "verlet"])
def test_a_rod_too_short_to_resolve_stops_when_its_direction_is_lost(integrator):
    """A 1e-300 m rod (found by the deep fuzz test): the projection puts both particles on one point, where
    the rod has no direction; the run stops there instead of returning an undefined constraint velocity."""
    s = pv.ParticleSystem(dim=2)
    s.add_particles(np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 0.0]]), masses=0.5)
    s.add_constraint(pv.Rods([[0, 1]], lengths=1e-300))
    sim = pv.Simulation(s, integrator, 1e-3)
    with pytest.raises(ConstraintError, match=r"at step 1 .*rod\(s\) 0 .*Jacobian is undefined") as info:
        sim.run(steps=3)
    assert info.value.kind == "non-finite" and info.value.step == 1
    assert np.all(np.isfinite(s.positions))  # (Verlet's closing kick has already read the undefined row)


@pytest.mark.parametrize("lengths", [[1.0, 1.5], None])
def test_duplicate_rods_are_refused_naming_both(lengths):
    s = pv.ParticleSystem(dim=2)
    s.add_particles(np.array([[0.0, 0.0], [1.0, 0.0]]))
    with pytest.raises(ValueError, match="rods 0 and 1 both join particles 0 and 1 .*"
                       + ("contradictory" if lengths else "redundant")):
        s.add_constraint(pv.Rods([[0, 1], [1, 0]], lengths=lengths))
    s.add_constraint(pv.Rods([[0, 1]]))
    with pytest.raises(ValueError, match=r"already joined by rod 0 of Rods \(system.constraints\[0\]\)"):
        s.add_constraint(pv.Rods([[1, 0]], lengths=1.5))
    with pytest.raises(ValueError, match="already pinned"):
        s.add_constraint(pv.Pins([0]))
        s.add_constraint(pv.Pins([0]))


def test_diverging_feedback_stops_before_the_state_overflows():
    sim = load_scene("pendulum").build(ks=1e12, kd=1e6)
    # (the projection after each step holds the rods for two steps more than the feedback alone did)
    with pytest.raises(ConstraintError, match=r"step \d .*Rods \(system.constraints\[0\]\).*feedback "
                       r"\(ks, kd\) = \(1e\+12, 1e\+06\).*leaving the constraints") as info:
        sim.run(steps=200)
    assert info.value.kind == "diverging" and np.all(np.isfinite(sim.system.positions))
    a = advisor.advise(load_scene("pendulum").build(ks=1e12, kd=1e6))
    assert not a.ok and "drift feedback" in a.message


def test_non_finite_feedback_is_refused():
    with pytest.raises(ValueError, match="feedback ks must be finite"):
        pv.Rods([[0, 1]], feedback=(np.inf, 0.0))


def test_a_constraint_object_belongs_to_one_system():
    rods = pv.Rods([[0, 1]])
    s1, s2 = pv.ParticleSystem(dim=2), pv.ParticleSystem(dim=2)
    s1.add_particles(np.array([[0.0, 0.0], [1.0, 0.0]]))
    s2.add_particles(np.array([[0.0, 0.0], [5.0, 0.0]]))
    s1.add_constraint(rods)
    with pytest.raises(ValueError, match="this Rods object is already in another system"):
        s2.add_constraint(rods)
    assert rods.lengths.tolist() == [1.0] and s2.constraints == []
    s1.remove_constraint(rods)
    s2.add_constraint(rods)  # free again once removed
    assert rods.lengths.tolist() == [5.0]


@pytest.mark.parametrize("normal", [(1e300, 1e300, 0.0), (1e-310, 1e-310, 0.0)])
def test_huge_or_tiny_oncircle_normal_is_normalised_safely(normal):
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[1.0, 0.0, 0.0]]))
    c = s.add_constraint(pv.OnCircle([0], (0, 0, 0), 1.0, normal=normal))
    np.testing.assert_allclose(c.normal, [np.sqrt(0.5), np.sqrt(0.5), 0.0], rtol=1e-15)


def test_infinite_oncircle_normal_is_refused():
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[1.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="OnCircle normal contains NaN or inf"):
        s.add_constraint(pv.OnCircle([0], (0, 0, 0), 1.0, normal=(np.inf, 0.0, 0.0)))


def test_check_pendulum_at_a_long_step_warns_and_the_run_stops_naming_the_rods(capsys):
    assert advisor.check_main(["pendulum", "--dt", "0.1"]) == 1
    out = capsys.readouterr().out
    assert "WARNING" in out and "unconditionally stable" not in out and "constrained motion" in out
    assert advisor.check_main(["pendulum"]) == 0
    # feedback alone (the projection off) cannot hold the rods at this step: the run stops naming them
    sim = load_scene("pendulum").build(dt=0.1, ks=100.0, kd=20.0)
    sim.system.constraint_solver.projection = False
    with pytest.raises(ConstraintError, match=r"at step \d+ .*Rods \(system.constraints\[0\]\) rod"):
        sim.run(steps=300)
    # with the projection (the default) the rods hold even at 0.31 rad per step
    sim = load_scene("pendulum").build(dt=0.1)
    sim.run(steps=300)
    assert np.abs(sim.system.constraints[0].stretch(sim.system.positions)).max() < 1e-11


def test_legitimate_scenes_stay_far_from_the_thresholds():
    """The measured margins (full runs in the report): force ratio <= 1.8 vs 1e4, violation <= 0.012 of
    the length scale vs 0.5; here a short run of each scene."""
    for name in ("pendulum", "bead", "chain"):
        sim = load_scene(name).build()
        sim.run(steps=300)
        solver = sim.system.constraint_solver
        assert solver.peak_force_ratio < 10.0, name
