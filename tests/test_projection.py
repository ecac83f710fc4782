"""Constraints that never drift (issue #20): the projection onto the constraints after each step, under
the defaults (no feedback), against analytic answers and an independent Lagrangian ODE.

- double pendulum: rods to 1e-9 m, energy to 1e-3 of what it can spend, no upward trend (verlet,
  symplectic Euler); RK4 converges at fourth order to the angles' ODE solved by scipy;
- conical pendulum at 80 degrees: Omega^2 = g / (L cos theta);
- bead on a circular wire at 170 degrees: |C| <= 1e-9 R, bounded energy;
- RATTLE (velocity Verlet with the projection) is time-reversible; fixed particles and pins hold;
- the projection's settings and figures; a projection or a solve that cannot converge stops the run.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.special import ellipk

import particleviz as pv
from particleviz.errors import ConstraintError

G = 9.81
THETA1, THETA2 = np.radians(120.0), np.radians(160.0)


# ---------------------------------------------------------------------------------------------- scenes
def double_pendulum(integrator: str, dt: float, projection: bool = True) -> pv.Simulation:
    """Two 1 m rods, two 1 kg bobs, released at rest at 120 and 160 degrees; everything default."""
    p1 = np.array([np.sin(THETA1), -np.cos(THETA1)])
    p2 = p1 + np.array([np.sin(THETA2), -np.cos(THETA2)])
    s = pv.ParticleSystem(dim=2)
    s.add_particles(np.array([[0.0, 0.0], p1, p2]), masses=1.0, fixed=np.array([True, False, False]))
    s.add_force(pv.Gravity((0.0, -G)))
    s.add_constraint(pv.Rods([[0, 1], [1, 2]]))
    s.constraint_solver.projection = projection
    return pv.Simulation(s, integrator, dt)


def energy_2d(s) -> float:
    x, v, m = s.positions, s.velocities, s.masses
    return float(0.5 * (m * (v**2).sum(axis=1)).sum() + G * (m * x[:, 1]).sum())


def run_double_pendulum(integrator: str, dt: float, duration: float, sample: int = 20):
    """``(worst rod error m, energy errors / what the pendulum can spend, sampled every `sample` steps)``."""
    sim = double_pendulum(integrator, dt)
    s = sim.system
    e0, u_min = energy_2d(s), -G * 3.0
    worst, errors = 0.0, []
    for _ in range(int(round(duration / dt)) // sample):
        sim.run(steps=sample)
        worst = max(worst, float(np.abs(np.linalg.norm(np.diff(s.positions, axis=0), axis=1) - 1.0).max()))
        errors.append((energy_2d(s) - e0) / (e0 - u_min))
    return worst, np.array(errors)


def lagrangian_double_pendulum(t_end: float) -> np.ndarray:
    """The bobs' positions ``(2, 2)`` at ``t_end`` from the angles' equations of motion (unit lengths and
    masses), solved by scipy's DOP853 at rtol 1e-12: independent of particleviz."""
    def rhs(t, y):
        a, b, wa, wb = y
        d = a - b
        den = 3.0 - np.cos(2.0 * d)
        acc_a = (-3 * G * np.sin(a) - G * np.sin(a - 2 * b)
                 - 2 * np.sin(d) * (wb**2 + wa**2 * np.cos(d))) / den
        acc_b = 2 * np.sin(d) * (2 * wa**2 + 2 * G * np.cos(a) + wb**2 * np.cos(d)) / den
        return [wa, wb, acc_a, acc_b]

    sol = solve_ivp(rhs, (0.0, t_end), [THETA1, THETA2, 0.0, 0.0], method="DOP853", rtol=1e-12, atol=1e-12)
    a, b = sol.y[0, -1], sol.y[1, -1]
    p1 = np.array([np.sin(a), -np.cos(a)])
    return np.array([p1, p1 + [np.sin(b), -np.cos(b)]])


def conical(integrator: str, dt: float, theta_deg: float = 80.0, length: float = 0.9):
    """A bob on a rod from a fixed pivot, set circling at the conical pendulum's Omega = sqrt(g / (L cos
    theta)); returns the simulation and Omega."""
    th = np.radians(theta_deg)
    omega = np.sqrt(G / (length * np.cos(th)))
    r = length * np.sin(th)
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[0.0, 0.0, 0.0], [r, 0.0, -length * np.cos(th)]]),
                    np.array([[0.0, 0.0, 0.0], [0.0, omega * r, 0.0]]), fixed=np.array([True, False]))
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    s.add_constraint(pv.Rods([[0, 1]]))
    return pv.Simulation(s, integrator, dt), omega


def bead(theta_deg: float = 170.0, radius: float = 0.7):
    th = np.radians(theta_deg)
    s = pv.ParticleSystem(dim=3)
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    s.add_particles(radius * np.array([np.sin(th), 0.0, -np.cos(th)]), masses=0.3)
    wire = s.add_constraint(pv.OnCircle([0], (0.0, 0.0, 0.0), radius, normal=(0.0, 1.0, 0.0)))
    return s, wire, 4.0 * np.sqrt(radius / G) * ellipk(np.sin(th / 2) ** 2)


# ---------------------------------------------------------------------------------------------- done-when
@pytest.mark.parametrize("integrator", ["verlet", "symplectic_euler"])
def test_double_pendulum_defaults_hold_rods_and_energy(integrator):
    """2 s at 0.5 ms with nothing set (the full 20 s is the slow test below)."""
    worst, errors = run_double_pendulum(integrator, 5e-4, 2.0)
    assert worst < 1e-9  # measured ~1e-12 m
    assert np.abs(errors).max() < 1e-3  # measured 7e-6 (verlet), 4.3e-4 (symplectic Euler)


@pytest.mark.slow
@pytest.mark.parametrize("integrator", ["verlet", "symplectic_euler"])
def test_double_pendulum_over_twenty_seconds_has_no_energy_trend(integrator):
    """The last 5 s no higher than the first 5 s, to within a tenth of the 1e-3 budget.

    The pendulum is chaotic: which 5 s hold the largest error of a bounded oscillation is chance. Started
    1e-13 to 1e-10 rad apart, runs gave last-5-s maxima from 0.83 to 1.05 times the first 5 s'
    (symplectic Euler, 5.4e-4) and 0.78 to 1.22 (Verlet, 1.3e-5); over 100 s their 10-s maxima stayed
    within 5.4-5.9e-4 and 0.8-1.6e-5. A drift shows as a rise of the order of the budget: Verlet without
    the projection gains 4e-2 in these 20 s."""
    worst, errors = run_double_pendulum(integrator, 5e-4, 20.0)
    quarter = len(errors) // 4
    assert worst < 1e-9 and np.abs(errors).max() < 1e-3  # measured 1.3e-5 / 5.8e-4
    assert np.abs(errors[-quarter:]).max() <= np.abs(errors[:quarter]).max() + 1e-4


@pytest.mark.parametrize(("integrator", "bound"), [("verlet", 1e-4), ("symplectic_euler", 1e-3)])
def test_conical_pendulum_circles_at_the_analytic_rate(integrator, bound):
    """80 degrees, 1 ms, defaults: the mean angular velocity (a line fitted to the unwrapped azimuth over
    3 s, ~4 turns) is Omega to ``bound``, and the rod holds to 1e-9 m (measured: 1e-5 and 1e-5, 3e-14 m)."""
    sim, omega = conical(integrator, 1e-3)
    s = sim.system
    t, phi, worst = [0.0], [0.0], 0.0
    for _ in range(3000):
        sim.step()
        x = s.positions[1]
        t.append(s.time)
        phi.append(np.arctan2(x[1], x[0]))
        worst = max(worst, abs(np.linalg.norm(x) - 0.9))
    rate = np.polyfit(t, np.unwrap(phi), 1)[0]
    assert abs(rate / omega - 1.0) < bound
    assert worst < 1e-9


def _bead_run(periods: float):
    s, wire, period = bead()
    sim = pv.Simulation(s, "verlet", 1e-3)
    e0 = s.kinetic_energy() + 0.3 * G * s.positions[0, 2]
    worst, errors = 0.0, []
    for _ in range(int(periods * period / 1e-3) // 10):
        sim.run(steps=10)
        worst = max(worst, float(np.abs(wire.values(s.positions)).max()))
        errors.append((s.kinetic_energy() + 0.3 * G * s.positions[0, 2] - e0) / (0.3 * G * 1.4))
    return worst / 0.7, np.array(errors)


def test_bead_at_170_degrees_stays_on_its_wire_with_bounded_energy():
    """Verlet at 1 ms over 2 periods (the 100 periods of the issue are the slow test below)."""
    worst, errors = _bead_run(2.0)
    assert worst <= 1e-9  # measured 8e-13
    assert np.abs(errors).max() < 1e-4  # measured 7e-6


@pytest.mark.slow
def test_bead_at_170_degrees_over_a_hundred_periods():
    worst, errors = _bead_run(100.0)
    quarter = len(errors) // 4
    assert worst <= 1e-9 and np.abs(errors).max() < 1e-4
    assert np.abs(errors[-quarter:]).max() <= 1.01 * np.abs(errors[:quarter]).max()  # no trend


# ---------------------------------------------------------------------------------------------- accuracy
def test_rk4_with_the_projection_is_fourth_order_against_the_lagrangian_ode():
    """RK4 (projected after each step, defaults) against the angles' ODE after 1 s: the error falls as
    dt^4 (4 ms -> 2 ms: 16x), and is no larger than without the projection."""
    truth = lagrangian_double_pendulum(1.0)
    errors = {}
    for projection in (True, False):
        for dt in (4e-3, 2e-3):
            sim = double_pendulum("rk4", dt, projection)
            sim.run(steps=int(round(1.0 / dt)))
            errors[projection, dt] = float(np.abs(sim.system.positions[1:] - truth).max())
    slope = np.log2(errors[True, 4e-3] / errors[True, 2e-3])
    assert abs(slope - 4.0) < 0.4, errors
    assert errors[True, 2e-3] <= 1.05 * errors[False, 2e-3], errors


@pytest.mark.parametrize("integrator", ["rk45", "dop853"])
def test_embedded_pairs_are_as_accurate_with_the_projection(integrator):
    """The projection invalidates the first-same-as-last stage (bumps system.edits): against the
    Lagrangian ODE after 1 s at 10 ms frames, rk45 is as accurate as without the projection (measured
    2.2e-8 m with, 5.5e-8 without) and dop853 stays at its round-off-level 1e-11 (1.4e-11 with, 4.7e-12
    without; keeping the stale stage instead changes neither figure by more than 3 %)."""
    truth = lagrangian_double_pendulum(1.0)
    errors = {}
    for projection in (True, False):
        sim = double_pendulum(integrator, 1e-2, projection)
        sim.run(steps=100)
        errors[projection] = float(np.abs(sim.system.positions[1:] - truth).max())
    assert errors[True] <= max(1.05 * errors[False], 1e-10), errors


def test_rattle_is_time_reversible():
    """Velocity Verlet with the projection is RATTLE: run 1 s, reverse the velocities, run 1 s, and the
    double pendulum is back where it started to round-off amplified by the chaos (measured 3e-12 m; the
    projection after the whole step instead gave 1.6e-6 m)."""
    sim = double_pendulum("verlet", 1e-3)
    s = sim.system
    x0 = s.positions.copy()
    sim.run(steps=1000)
    s.velocities = -s.velocities
    sim.run(steps=1000)
    assert np.abs(s.positions - x0).max() < 1e-9


def test_feedback_alone_drifts_where_the_projection_holds():
    """The same run with the projection off (feedback (0, 0), the old defaults) stretches the rods."""
    stretch = {}
    for projection in (True, False):
        sim = double_pendulum("symplectic_euler", 5e-4, projection)
        sim.run(steps=2000)
        stretch[projection] = float(np.abs(sim.system.constraints[0].stretch(sim.system.positions)).max())
    assert stretch[True] < 1e-11 and stretch[False] > 1e-3, stretch


# ---------------------------------------------------------------------------------------------- fixed, pins
@pytest.mark.parametrize("integrator", ["verlet", "symplectic_euler", "rk4"])
def test_projection_leaves_fixed_particles_and_puts_pinned_ones_on_their_pins(integrator):
    """A 6-rod chain from a fixed particle to a pinned one: the fixed particle never moves, the pinned
    one stays on its point to round-off, every rod holds."""
    s = pv.ParticleSystem(dim=3)
    x = np.stack([np.linspace(0.0, 1.2, 7), np.zeros(7), 0.3 * np.sin(np.linspace(0.0, np.pi, 7))], axis=1)
    s.add_particles(x, masses=np.linspace(0.5, 2.0, 7), fixed=np.array([True] + [False] * 6))
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    rods = s.add_constraint(pv.Rods(np.stack([np.arange(6), np.arange(1, 7)], axis=1)))
    s.add_constraint(pv.Pins([6]))
    sim = pv.Simulation(s, integrator, 2e-3)
    sim.run(steps=300)
    assert np.array_equal(s.positions[0], x[0])
    np.testing.assert_allclose(s.positions[6], x[6], atol=1e-14)
    assert np.abs(rods.stretch(s.positions)).max() < 1e-11
    assert np.abs(s.velocities[1:6]).max() > 0.1  # it does swing


# ---------------------------------------------------------------------------------------------- settings
def test_projection_reports_its_figures_and_its_cap_stops_the_run():
    sim = double_pendulum("symplectic_euler", 1e-2)
    solver = sim.system.constraint_solver
    sim.run(steps=5)
    stats = solver.stats()
    assert stats["projections"] == 5 and stats["projection_iterations"] >= 2
    assert stats["projection_violation"] <= 1e-12 and stats["velocity_violation"] < 1e-12
    solver.projection_max_iterations = 1
    with pytest.raises(ConstraintError, match=r"at step 6 .*Rods \(system.constraints\[0\]\) rod.*projection "
                       r"onto the constraints did not converge: after 1 Newton iterations") as info:
        sim.run(steps=5)
    assert info.value.kind == "unconverged"
    with pytest.raises(ValueError, match="projection_tolerance must be > 0"):
        pv.ConstraintSolver(projection_tolerance=0.0)
    with pytest.raises(ValueError, match="method must be one of auto, cg, direct"):
        solver.method = "lu"


def test_direct_and_cg_solves_give_the_same_motion_and_auto_switches_on_a_long_chain():
    """A 6 x 6 cloth of rods under symplectic Euler: the direct solve and CG agree to 1e-10 m; a 300-rod
    hanging chain needs more CG iterations than auto allows and is then factorised."""
    from particleviz.bench import constraints as bench

    ends = {}
    for method in ("direct", "cg"):
        sim = bench.build(bench.cloth(6), "rods", "symplectic_euler", 2e-3)
        sim.system.constraint_solver.method = method
        sim.run(steps=50)
        ends[method] = sim.system.positions.copy()
        assert sim.system.constraint_solver.stats()["factorisations"] > 0 or method == "cg"
    np.testing.assert_allclose(ends["direct"], ends["cg"], atol=1e-10)
    sim = bench.build(bench.rope(300, 1.0), "rods", "symplectic_euler", 1e-3)
    solver = sim.system.constraint_solver
    sim.run(steps=3)
    assert solver.method == "auto" and solver.stats()["factorisations"] > 0
    assert np.abs(sim.system.constraints[0].stretch(sim.system.positions)).max() < 1e-11


def test_empty_rods_are_zero_rods():
    s = pv.ParticleSystem(dim=2)
    s.add_particles(np.array([[0.0, 0.0], [1.0, 0.0]]))
    s.add_force(pv.Gravity((0.0, -G)))
    rods = s.add_constraint(pv.Rods([]))
    assert rods.rows == 0 and rods.pairs.shape == (0, 2)
    pv.Simulation(s, "verlet", 1e-3).run(steps=10)
    np.testing.assert_allclose(s.positions[:, 1], -0.5 * G * 0.01**2)
