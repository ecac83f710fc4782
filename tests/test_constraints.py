"""Constraints (Witkin's Lagrange multipliers) against analytic truth and independent implementations.

- the solve against a dense numpy solve with finite-difference Jacobians (rods, wires, pins, fixed ends);
- constraint forces do no work on a velocity-consistent state; energy drift falls with the order;
- a bead on a vertical circular wire has the pendulum period 4 sqrt(R/g) K(sin^2(theta0/2));
- a double pendulum keeps its energy and rod lengths; a hanging chain settles into the catenary;
- every integrator honours constraints (implicit Euler with springs refuses clearly);
- bad input is refused with errors naming the problem; results do not depend on the thread count.
"""

from __future__ import annotations

import numpy as np
import pytest
from _slow import slow_except
from scipy.optimize import brentq
from scipy.special import ellipk

import particleviz as pv
from particleviz.scenes import load_scene

G = 9.81


# ---------------------------------------------------------------------------------------------- helpers
def constraint_force(system) -> np.ndarray:
    """``(N, dim)`` the constraint force at the current state: the accumulator with constraints minus the
    applied forces alone (numpy's own evaluation of the same forces, folded ones included)."""
    system.derivative()
    with_c = system.force_accumulator.copy()
    saved, system.constraints = system.constraints, []
    system.derivative()
    applied = system.force_accumulator.copy()
    system.constraints = saved
    return with_c - applied


def dense_reference(C_fn, q, qdot, w, Q, ks, kd, eps=1e-6):
    """lambda and J^T lambda from Witkin's equation with J and Jdot qdot by central differences of
    ``C_fn(q) -> (m,)`` (q, qdot, w, Q flat, particle-major). Rows with J W J^T zero are dropped."""
    m, nq = C_fn(q).size, q.size

    def jac(qq):
        J = np.zeros((m, nq))
        for k in range(nq):
            e = np.zeros(nq)
            e[k] = eps
            J[:, k] = (C_fn(qq + e) - C_fn(qq - e)) / (2 * eps)
        return J

    J = jac(q)
    h = 1e-5
    jdot_qdot = (jac(q + h * qdot) - jac(q - h * qdot)) @ qdot / (2 * h)
    A = J @ (w[:, None] * J.T)
    rhs = -jdot_qdot - J @ (w * Q) - ks * C_fn(q) - kd * (J @ qdot)
    keep = np.diag(A) > 1e-12
    lam = np.zeros(m)
    lam[keep] = np.linalg.lstsq(A[np.ix_(keep, keep)], rhs[keep], rcond=None)[0]
    return J.T @ lam


def bead_system(dim: int, theta0: float, radius: float = 1.0, feedback=(0.0, 0.0)):
    """One bead on a vertical circular wire of ``radius`` about the origin, at rest at ``theta0`` rad from
    the bottom (2-D: in the plane; 3-D: wire in the x-z plane)."""
    s = pv.ParticleSystem(dim=dim)
    if dim == 2:
        x0 = radius * np.array([np.sin(theta0), -np.cos(theta0)])
        s.add_force(pv.Gravity((0.0, -G)))
        s.add_particles(x0, masses=0.3)
        wire = s.add_constraint(pv.OnCircle([0], (0.0, 0.0), radius, feedback=feedback))
    else:
        x0 = radius * np.array([np.sin(theta0), 0.0, -np.cos(theta0)])
        s.add_force(pv.Gravity((0.0, 0.0, -G)))
        s.add_particles(x0, masses=0.3)
        wire = s.add_constraint(pv.OnCircle([0], (0.0, 0.0, 0.0), radius, normal=(0, 2.0, 0),
                                            feedback=feedback))
    return s, wire


def pendulum_energy(s) -> float:
    """Kinetic + gravitational energy (J) of a 2-D system with gravity (0, -G), by numpy."""
    x, v, m = s.positions, s.velocities, s.masses
    return float(0.5 * (m * (v**2).sum(axis=1)).sum() + G * (m * x[:, 1]).sum())


# ---------------------------------------------------------------------------------------------- the solve
def test_solve_matches_a_dense_finite_difference_solve():
    """Rods (one to a fixed particle, one between two fixed ones), a 3-D wire and pins, unequal masses,
    gravity and drag folded, a velocity-dependent spring: J^T lambda equals numpy's dense solve."""
    rng = np.random.default_rng(3)
    s = pv.ParticleSystem(dim=3)
    n = 7
    x = rng.normal(size=(n, 3))
    v = rng.normal(size=(n, 3))
    masses = rng.uniform(0.5, 2.0, n)
    s.add_particles(x, v, masses=masses, fixed=np.array([True, False, False, False, False, False, True]))
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    s.add_force(pv.ViscousDrag(0.3))
    s.add_force(pv.DampedSprings([[2, 4]], stiffness=7.0, damping=0.4, rest_lengths=0.5))
    ks, kd = 30.0, 4.0
    rods = pv.Rods([[0, 1], [1, 2], [2, 3], [0, 6]], lengths=[1.0, 1.2, 0.9, 2.0], feedback=(ks, kd))
    center, nrm, radius = np.array([0.1, -0.2, 0.3]), np.array([1.0, 2.0, 2.0]) / 3.0, 0.8
    wire = pv.OnCircle([4], center, radius, normal=nrm * 3.0, feedback=(ks, kd))
    pin_at = rng.normal(size=(1, 3))
    pins = pv.Pins([5], pin_at, feedback=(ks, kd))
    for c in (rods, wire, pins):
        s.add_constraint(c)
    s.constraint_solver.tolerance = 1e-14
    qc = constraint_force(s)
    free = ~s.fixed
    w = np.repeat(np.where(free, 1.0 / masses, 0.0), 3)
    q, qdot = s.positions.reshape(-1).copy(), s.velocities.reshape(-1).copy()
    saved, s.constraints = s.constraints, []
    s.derivative()
    Q = s.force_accumulator.reshape(-1).copy()
    s.constraints = saved

    def C_fn(qq):
        X = qq.reshape(n, 3)
        out = [np.linalg.norm(X[a] - X[b]) - L for (a, b), L in zip(rods.pairs, rods.lengths, strict=True)]
        r = X[4] - center
        out += [np.linalg.norm(r) - radius, nrm @ r]
        out += list(X[5] - pin_at[0])
        return np.array(out)

    ref = dense_reference(C_fn, q, qdot, w, Q, ks, kd).reshape(n, 3)
    np.testing.assert_allclose(qc[free], ref[free], rtol=1e-6, atol=1e-6 * np.abs(ref).max())
    assert s.constraint_solver.residual <= 1e-13


def test_constraint_forces_do_no_work_on_a_consistent_state():
    """lambda . J qdot = 0: with velocities in the null space of J (numpy's projection), the constraint
    force's power is zero to round-off, whatever the applied forces."""
    rng = np.random.default_rng(5)
    s = pv.ParticleSystem(dim=3)
    n = 12
    s.add_particles(np.cumsum(rng.normal(scale=0.3, size=(n, 3)), axis=0), masses=rng.uniform(0.5, 2, n))
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    s.add_force(pv.ForceField(lambda x, v, t: np.sin(x) * 3.0))
    rods = s.add_constraint(pv.Rods(np.stack([np.arange(n - 1), np.arange(1, n)], axis=1)))
    pins = s.add_constraint(pv.Pins([0]))
    s.constraint_solver.tolerance = 1e-14
    X = s.positions
    J = np.zeros((n - 1 + 3, 3 * n))
    for r, (a, b) in enumerate(rods.pairs):
        u = (X[a] - X[b]) / np.linalg.norm(X[a] - X[b])
        J[r, 3 * a:3 * a + 3], J[r, 3 * b:3 * b + 3] = u, -u
    J[n - 1:, 0:3] = np.eye(3)
    v = rng.normal(size=3 * n)
    v -= J.T @ np.linalg.lstsq(J @ J.T, J @ v, rcond=None)[0]  # project onto J v = 0
    s.velocities = v.reshape(n, 3)
    assert pins.rows == 3
    qc = constraint_force(s)
    power = float((qc * s.velocities).sum())
    assert np.abs(qc).max() > 1.0  # the constraints do push
    assert abs(power) < 1e-10 * np.abs(qc).max() * np.abs(v).max() * n


@pytest.mark.parametrize(("integrator", "order"), [("euler", 1), ("midpoint", 2), ("rk4", 4)])
def test_energy_drift_falls_with_the_integrator_order(integrator, order):
    """Feedback off and a tight tolerance: constraint forces add no energy of their own, so the largest
    energy error of a bead released at 90 degrees over 1 s is the integrator's, falling as dt^order."""
    drifts = []
    dts = (4e-3, 2e-3, 1e-3) if order > 1 else (1e-3, 5e-4, 2.5e-4)
    for dt in dts:
        s, _ = bead_system(2, np.pi / 2)
        s.constraint_solver.tolerance = 1e-14
        e0 = pendulum_energy(s)
        sim, worst = pv.Simulation(s, integrator, dt), 0.0
        for _ in range(int(round(1.0 / dt))):
            sim.step()
            worst = max(worst, abs(pendulum_energy(s) - e0))
        drifts.append(worst / (0.3 * G * 1.0))
    slopes = np.diff(np.log(drifts)) / np.diff(np.log(dts))
    assert np.all(np.abs(slopes - order) < 0.35), (drifts, slopes)


# ------------------------------------------------------------------------------------------ analytic truth
def upward_crossings(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Times where x crosses 0 upwards, by linear interpolation between samples."""
    k = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    return t[k] - x[k] * (t[k + 1] - t[k]) / (x[k + 1] - x[k])


# slow (6-12 s each over ten periods); test_bead_period_in_2d_matches_too keeps the period in the test line
@pytest.mark.parametrize("theta_deg", slow_except([], [10.0, 90.0, 170.0]))
def test_bead_on_a_vertical_wire_has_the_elliptic_integral_period(theta_deg):
    """T = 4 sqrt(R/g) K(m = sin^2(theta0/2)) for the large-amplitude pendulum of length R; over 10
    periods under RK4 the bead never leaves the wire by 1e-8 R (3-D: off the sphere and off the plane)."""
    radius, theta0 = 0.7, np.radians(theta_deg)
    period = 4.0 * np.sqrt(radius / G) * ellipk(np.sin(theta0 / 2) ** 2)
    s, _ = bead_system(3, theta0, radius)  # the defaults: no feedback, projection after each step
    sim = pv.Simulation(s, "rk4", 1e-3)
    steps = int(np.ceil(10.2 * period / sim.dt))
    t, xs, worst = np.empty(steps), np.empty(steps), 0.0
    for k in range(steps):
        sim.step()
        x = s.positions[0]
        t[k], xs[k] = s.time, x[0]
        worst = max(worst, abs(np.linalg.norm(x) - radius), abs(x[1]))
    crossings = upward_crossings(t, xs)
    assert len(crossings) >= 10
    measured = np.diff(crossings)
    np.testing.assert_allclose(measured, period, rtol=5e-8)  # measured: 3e-10 (10, 90 deg), 8e-9 (170)
    assert worst < 1e-8 * radius


def test_bead_period_in_2d_matches_too():
    radius, theta0 = 1.3, np.radians(120.0)
    period = 4.0 * np.sqrt(radius / G) * ellipk(np.sin(theta0 / 2) ** 2)
    s, _ = bead_system(2, theta0, radius)
    sim = pv.Simulation(s, "rk4", 1e-3)
    steps = int(3.2 * period / sim.dt)
    t, xs = np.empty(steps), np.empty(steps)
    for k in range(steps):
        sim.step()
        t[k], xs[k] = s.time, s.positions[0, 0]
    np.testing.assert_allclose(np.diff(upward_crossings(t, xs)), period, rtol=5e-8)


def run_double_pendulum(duration: float):
    sim = load_scene("pendulum").build(dt=1e-4)
    s = sim.system
    e0, u_min = pendulum_energy(s), -G * (1.0 * 1.0 + 1.0 * 2.0)  # hanging straight down: the lowest
    worst_e = worst_l = 0.0
    for _ in range(int(round(duration / 0.05))):
        sim.run(steps=500)
        worst_e = max(worst_e, abs(pendulum_energy(s) - e0) / (e0 - u_min))
        lengths = np.linalg.norm(np.diff(s.positions, axis=0), axis=1)
        worst_l = max(worst_l, float(np.abs(lengths - 1.0).max()))
    return s, worst_e, worst_l


@pytest.mark.slow  # ~9 s; test_projection's double pendulum holds rods and energy in the test line
def test_double_pendulum_keeps_energy_and_rod_lengths():
    """RK4 at dt = 1e-4 s over 2 s (the full 10 s is the slow test below): energy to 1e-6 of what the
    pendulum can spend, rods to 1e-9 of their length; and it is really swinging wildly."""
    s, worst_e, worst_l = run_double_pendulum(2.0)
    assert worst_e < 1e-6 and worst_l < 1e-9
    assert np.abs(s.velocities).max() > 1.0


@pytest.mark.slow
def test_double_pendulum_over_ten_seconds():
    _, worst_e, worst_l = run_double_pendulum(10.0)
    assert worst_e < 1e-6 and worst_l < 1e-9


@pytest.mark.slow  # ~9 s of RK4 on a tight tolerance; energy and rod lengths are checked in the test line
def test_double_pendulum_is_chaotic():
    """Two starts 1e-9 rad apart end far apart after 10 s at the scene's step (sensitive dependence)."""
    ends = []
    for theta2 in (160.0, 160.0 + np.degrees(1e-9)):
        sim = load_scene("pendulum").build(theta2=theta2)
        sim.run(duration=10.0)
        ends.append(sim.system.positions[2].copy())
    assert np.linalg.norm(ends[0] - ends[1]) > 0.1


def catenary_z(x: np.ndarray, half_span: float, length: float, height: float) -> np.ndarray:
    """The catenary of ``length`` through (+-half_span, height): z = height + c (cosh(x/c) - cosh(a/c)),
    with 2 c sinh(a/c) = length."""
    c = brentq(lambda c: 2.0 * c * np.sinh(half_span / c) - length, 1e-2 * half_span, 1e3 * length)
    return height + c * (np.cosh(x / c) - np.cosh(half_span / c))


@pytest.mark.slow  # ~19 s: 100 rods settling; the rods' solve and shorter chains are in the test line
def test_hanging_chain_of_100_rods_rests_on_the_catenary():
    """100 rods (3 m) between pins 2 m apart, released as a V in the vertical plane and slowed by drag,
    come to rest on the cosh through the pins within 1 % of the span (measured: well under that)."""
    links, span, height = 100, 2.0, 2.0
    s = pv.ParticleSystem(dim=3)
    xs = np.linspace(-span / 2, span / 2, links + 1)
    depth = np.sqrt((1.5) ** 2 - (span / 2) ** 2)
    z = height - depth * (1.0 - np.abs(xs) / (span / 2))  # a V of two 1.5 m legs
    idx = s.add_particles(np.stack([xs, np.zeros_like(xs), z], axis=1), masses=0.01)
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    s.add_force(pv.ViscousDrag(0.03))
    rods = s.add_constraint(pv.Rods(np.stack([idx[:-1], idx[1:]], axis=1), feedback=(400.0, 40.0)))
    s.add_constraint(pv.Pins([idx[0], idx[-1]], feedback=(400.0, 40.0)))
    sim = pv.Simulation(s, "rk4", 2e-3)
    sim.run(duration=6.0)
    assert s.kinetic_energy() < 1e-6 * 1.01 * G * span  # at rest
    x = s.positions
    truth = catenary_z(x[:, 0], span / 2, float(rods.lengths.sum()), height)
    err = np.abs(x[:, 2] - truth).max()
    assert err < 0.01 * span
    assert err < 1e-3 * span  # measured 3.7e-5 span after 6 s (3.2e-5 after 8 s)
    assert np.abs(x[:, 1]).max() < 1e-9 and np.abs(rods.stretch(s.positions)).max() < 1e-9
    np.testing.assert_allclose(x[[0, -1]], [[-1.0, 0, height], [1.0, 0, height]], atol=1e-9)


# ---------------------------------------------------------------------------------------------- integrators
@pytest.mark.parametrize("integrator", sorted(pv.INTEGRATORS))
def test_every_integrator_keeps_the_pendulum_on_its_rods(integrator):
    """With feedback every integrator holds the rods (to its truncation error) and its energy stays
    bounded; fixed particles do not move."""
    sim = load_scene("pendulum").build(integrator=integrator, dt=1e-3)
    s = sim.system
    e0 = pendulum_energy(s)
    sim.run(steps=1000)
    stretch = np.abs(s.constraints[0].stretch(s.positions)).max()
    order = pv.INTEGRATORS[integrator].order
    assert stretch < {1: 2e-2, 2: 1e-4}.get(order, 1e-7), stretch
    assert abs(pendulum_energy(s) - e0) < 0.1 * (e0 + 3 * G)
    assert np.array_equal(s.positions[0], [0.0, 0.0])


def test_symplectic_euler_sees_the_folded_gravity():
    """Gravity and drag are folded out of the force pass for symplectic Euler; the constraint solve must
    still balance them: a bead hanging at rest at the bottom of its wire stays there."""
    s, _ = bead_system(3, 0.0, feedback=(0.0, 0.0))
    s.add_force(pv.ViscousDrag(0.5))
    assert s.plan().g[2] == -G and s.plan().drag_k == 0.5 and s.plan().constrained
    pv.Simulation(s, "symplectic_euler", 1e-3).run(steps=2000)
    np.testing.assert_allclose(s.positions[0], [0.0, 0.0, -1.0], atol=1e-12)


def test_implicit_euler_refuses_constraints_with_springs():
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]]))
    s.add_force(pv.DampedSprings([[1, 2]], stiffness=100.0))
    s.add_constraint(pv.Rods([[0, 1]]))
    with pytest.raises(ValueError, match="implicit_euler cannot honour constraints together with spring"):
        pv.Simulation(s, "implicit_euler", 1e-3).step()


def test_rod_between_two_fixed_particles_and_pin_on_a_fixed_particle_are_inert():
    s = pv.ParticleSystem(dim=2)
    s.add_particles(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, -1.0]]), fixed=np.array([True, True, False]))
    s.add_force(pv.Gravity((0.0, -G)))
    # the first holds and is inert (a violated one stops the run: tests/test_fuzz_constraints.py)
    s.add_constraint(pv.Rods([[0, 1], [1, 2]], lengths=[1.0, 1.0]))
    s.add_constraint(pv.Pins([0], [[0.0, 0.0]]))
    pv.Simulation(s, "rk4", 1e-3).run(steps=100)
    assert np.all(np.isfinite(s.positions))
    np.testing.assert_allclose(s.positions, [[0.0, 0.0], [1.0, 0.0], [1.0, -1.0]], atol=1e-12)


def test_pins_hold_a_free_particle_and_release_when_removed():
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[0.0, 0.0, 1.0]]), masses=2.0)
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    pin = s.add_constraint(pv.Pins([0]))
    sim = pv.Simulation(s, "verlet", 1e-3)
    sim.run(steps=500)
    np.testing.assert_allclose(s.positions[0], [0, 0, 1.0], atol=1e-12)
    # Verlet folds gravity out of the accumulator: what is left there is the pin's force, -m g
    np.testing.assert_allclose(s.force_accumulator[0], [0.0, 0.0, 2.0 * G], atol=1e-9)
    s.remove_constraint(pin)
    sim.run(steps=500)
    assert s.positions[0, 2] == pytest.approx(1.0 - 0.5 * G * 0.5**2, rel=1e-9)


def test_removing_particles_reindexes_constraints():
    s = pv.ParticleSystem(dim=2)
    s.add_particles(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]))
    rods = s.add_constraint(pv.Rods([[0, 1], [1, 2], [2, 3]]))
    pins = s.add_constraint(pv.Pins([0, 3]))
    s.remove_particles([1])
    assert rods.pairs.tolist() == [[1, 2]] and pins.p.tolist() == [0, 2]
    s.derivative()  # still consistent
    assert s.constraint_solver.iterations >= 0


def test_a_capped_solve_stops_the_run_naming_the_step():
    """A solve that reaches max_iterations short of its tolerance is an error (before: a warning, and the
    run went on with wrong constraint forces)."""
    sim = load_scene("chain").build(links=60)
    s = sim.system
    s.constraint_solver.max_iterations = 2
    s.constraint_solver.warm_start = False
    s.constraint_solver.method = "cg"
    with pytest.raises(pv.errors.ConstraintError, match=r"at step 1 .*did not converge: CG stopped at "
                       r"max_iterations=2 .*raise system.constraint_solver.max_iterations") as info:
        sim.step()
    assert info.value.kind == "unconverged" and info.value.step == 1
    assert np.all(np.isfinite(s.positions))


# slow: the constraint solve's parallel variants compile for it alone (~8 s cold each)
@pytest.mark.parametrize("method", slow_except([], ["cg", "direct"]))
def test_results_do_not_depend_on_the_thread_count(method):
    """Above numba's parallel threshold (25 000 particles: 5000 short chains on pins) one and two
    threads give bit-identical states, with CG and with the L D L^T factorisation (both serial), the
    projection after each step included."""
    if pv.kernels.get_threads() < 1 or __import__("numba").config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread here")  # pragma: no cover

    def run(threads: int) -> np.ndarray:
        pv.set_threads(threads)
        try:
            chains, links = 5000, 4
            s = pv.ParticleSystem(dim=3)
            base = np.stack(np.meshgrid(np.arange(chains) * 0.1, [0.0], [0.0], indexing="ij"),
                            -1).reshape(-1, 3)
            x = np.concatenate([base + [0.0, 0.07 * k, 0.03 * k] for k in range(links + 1)])
            s.add_particles(x, masses=0.1)
            s.add_force(pv.Gravity((0.0, 0.0, -G)))
            ids = np.arange(chains * (links + 1)).reshape(links + 1, chains)
            pairs = np.concatenate([np.stack([ids[k], ids[k + 1]], 1) for k in range(links)])
            s.add_constraint(pv.Rods(pairs, feedback=(100.0, 20.0)))
            s.add_constraint(pv.Pins(ids[0]))
            s.constraint_solver.method = method
            pv.Simulation(s, "rk4", 1e-3).run(steps=3)
            assert s.constraint_solver.projections == 3
            return s.get_state()
        finally:
            pv.set_threads(1)

    assert np.array_equal(run(1), run(2))


@pytest.mark.slow
def test_a_cloth_factored_in_supernodes_does_not_depend_on_the_thread_count():
    """A wavy 160 x 160 cloth of rods (25,600 particles, above numba's parallel threshold; 50,880 rods,
    factored in supernodes): one and two threads give bit-identical states over 3 symplectic-Euler steps
    with the direct solve and the projection."""
    if pv.kernels.get_threads() < 1 or __import__("numba").config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread here")  # pragma: no cover
    from particleviz.bench import constraints as bench

    def run(threads: int) -> np.ndarray:
        pv.set_threads(threads)
        try:
            sim = bench._system_of(bench.cloth(160, spacing=1.0 / 160, wave=0.1), "direct")
            sim.run(steps=3)
            assert sim.system.constraint_solver._factor.supernodal
            assert sim.system.constraint_solver.projections == 3
            return sim.system.get_state()
        finally:
            pv.set_threads(1)

    assert np.array_equal(run(1), run(2))


# ---------------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("make", "error", "match"),
    [
        (lambda: pv.Rods([[0, 0]]), ValueError, "connects particle 0 to itself"),
        (lambda: pv.Rods([[0, 5]]), ValueError, "out of range"),
        (lambda: pv.Rods([[0, 1]], lengths=0.0), ValueError, "lengths must be > 0"),
        (lambda: pv.Rods([[0, 1]], lengths=[np.nan]), ValueError, "NaN"),
        (lambda: pv.Rods([[0.0, 1.0]]), TypeError, "integer particle indices"),
        (lambda: pv.Rods([0, 1]), ValueError, r"shape \(M, 2\)"),
        (lambda: pv.Rods([[0, 1]], feedback=(-1.0, 0.0)), ValueError, "feedback ks must be >= 0"),
        (lambda: pv.Rods([[0, 1]], feedback=3.0), ValueError, "feedback must be a pair"),
        (lambda: pv.OnCircle([0], (0, 0, 0), 0.0, normal=(0, 1, 0)), ValueError, "radius must be > 0"),
        (lambda: pv.OnCircle([0], (0, 0, 0), 1.0, normal=(0, 0, 0)), ValueError, "normal must be non-zero"),
        (lambda: pv.OnCircle([0], (0, 0, np.nan), 1.0, normal=(0, 1, 0)), ValueError, "center contains NaN"),
        (lambda: pv.OnCircle([0], (0, 0, 0), 1.0), ValueError, "normal is required in 3-D"),
        (lambda: pv.OnCircle([7], (0, 0, 0), 1.0, normal=(0, 1, 0)), ValueError, "OnCircle particles"),
        (lambda: pv.OnCircle([0], (0, 0, 1.0), 1.0, normal=(0, 1, 0)), ValueError, "at the circle's centre"),
        (lambda: pv.Pins([0, 0]), ValueError, "Pins particles"),
        (lambda: pv.Pins([1], [[0.0, np.nan, 0.0]]), ValueError, "Pins points contains NaN"),
        (lambda: pv.Pins([1], [[0.0, 0.0]]), ValueError, r"Pins points must have shape"),
    ],
)
def test_bad_constraints_are_refused_naming_the_problem(make, error, match):
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.0, 0.0, 1.0]]))
    with pytest.raises(error, match=match):
        s.add_constraint(make())
    assert s.constraints == []


def test_other_bad_uses_are_refused():
    s = pv.ParticleSystem(dim=2)
    s.add_particles(np.array([[0.0, 1.0], [1.0, 1.0], [1.0, 1.0]]))
    with pytest.raises(ValueError, match="normal must be None in 2-D"):
        s.add_constraint(pv.OnCircle([0], (0, 0), 1.0, normal=(0, 0, 1)))
    with pytest.raises(ValueError, match="same point; give lengths"):
        s.add_constraint(pv.Rods([[1, 2]]))
    with pytest.raises(TypeError, match="got the class Rods"):
        s.add_constraint(pv.Rods)
    with pytest.raises(TypeError, match="not a particleviz constraint"):
        s.add_constraint(pv.Gravity())
    rods = s.add_constraint(pv.Rods([[0, 1]]))
    with pytest.raises(ValueError, match="already in the system"):
        s.add_constraint(rods)
    with pytest.raises(ValueError, match="lengths must be > 0"):
        rods.lengths = [-1.0]
    with pytest.raises(ValueError, match="lengths must be > 0"):
        rods.lengths = 0.0
    with pytest.raises(ValueError, match="tolerance must be > 0"):
        pv.ConstraintSolver(tolerance=0.0)
    with pytest.raises(TypeError, match="constraint_solver must be a ConstraintSolver"):
        s.constraint_solver = 3
    s.remove_constraint(rods)
    with pytest.raises(ValueError, match="not in the system"):
        s.remove_constraint(rods)


# ---------------------------------------------------------------------------------------------- drawing
def test_scene_description_draws_rods_wires_and_pins():
    chain = load_scene("chain").build(links=10)
    info = chain.scene_info()
    assert info.springs.tolist() == [[k, k + 1] for k in range(10)]
    markers = [c for c in info.colliders if c.kind == "markers"]
    assert len(markers) == 1
    np.testing.assert_allclose(markers[0].params["points"], chain.system.positions[[0, -1]])
    bead = load_scene("bead").build()
    wires = [c for c in bead.scene_info().colliders if c.kind == "polyline"]
    assert len(wires) == 4 and all(c.params["closed"] for c in wires)
    for wire, constraint in zip(wires, bead.system.constraints, strict=True):
        pts = np.array(wire.params["points"])
        np.testing.assert_allclose(np.linalg.norm(pts - constraint.center, axis=1), constraint.radius)
        np.testing.assert_allclose(pts[:, 1], constraint.center[1])  # in the wire's x-z plane


@pytest.mark.parametrize("name", ["bead", "chain", "pendulum"])
def test_constraint_scenes_record_to_rrd_and_mcap(tmp_path, name):
    from particleviz.record import McapSink, RerunSink, load_recording

    sim = load_scene(name).build()
    sim.run(steps=40, every=20, sinks=[RerunSink(tmp_path / "a.rrd"), McapSink(tmp_path / "a.mcap")])
    for path in ("a.rrd", "a.mcap"):
        scene, frames = load_recording(tmp_path / path)
        assert [f.step for f in frames] == [0, 20, 40]
        kinds = sorted({c.kind for c in scene.colliders})
        assert kinds == {"bead": ["polyline"], "chain": ["markers"], "pendulum": []}[name]
        np.testing.assert_allclose(frames[-1].positions, sim.system.positions, atol=1e-5)


def test_viser_draws_wires_as_segments_and_pins_as_points():
    from particleviz.record._viser_scene import draw_collider

    calls = []

    class Scene:
        def add_line_segments(self, name, points, colors, thickness):
            calls.append(("segments", name, np.asarray(points)))

        def add_point_cloud(self, name, points, colors, point_size, point_shape):
            calls.append(("points", name, np.asarray(points)))

    bead = load_scene("bead").build()
    wire = next(c for c in bead.scene_info().colliders if c.kind == "polyline")
    draw_collider(Scene(), "/wire", wire, 3, np.zeros(3), 1.0)
    chain = load_scene("chain").build()
    pins = next(c for c in chain.scene_info().colliders if c.kind == "markers")
    draw_collider(Scene(), "/pins", pins, 3, np.zeros(3), 1.0)
    (_, _, seg), (_, _, pts) = calls
    assert seg.shape == (96, 2, 3)  # a closed loop of 96 points: 96 segments
    np.testing.assert_allclose(seg[-1, 1], seg[0, 0], atol=1e-6)
    np.testing.assert_allclose(pts, chain.system.positions[[0, -1]], atol=1e-6)


def test_the_docs_constraints_example_runs_and_keeps_the_rods(capsys):
    import re
    from pathlib import Path

    page = Path(__file__).resolve().parent.parent / "docs" / "constraints.md"
    code = re.search(r"```python\n(.*?)\n```", page.read_text(), re.S).group(1)
    namespace: dict = {}
    exec(compile(code, str(page), "exec"), namespace)
    system, rods = namespace["system"], namespace["rods"]
    assert system.time == pytest.approx(2.0)
    lengths = np.linalg.norm(np.diff(system.positions, axis=0), axis=1)
    np.testing.assert_allclose(lengths, 1.0, atol=1e-10)  # "[1. 1.] to ~1e-11"
    assert np.abs(rods.stretch(system.positions)).max() < 1e-10
    assert "iterations" in capsys.readouterr().out


def test_a_user_constraint_subclass_works_through_the_protocol():
    """A constraint written in numpy from the base class's docstring (a particle on the plane z = x tan a,
    C = n . x with J = n, Jdot qdot = 0) slides down that incline: its acceleration along the slope is
    g sin a (the free-fall answer for a frictionless incline)."""

    class OnIncline(pv.Constraint):
        def __init__(self, particle, angle):
            super().__init__(feedback=(100.0, 20.0))
            self.particle, self.n = particle, np.array([-np.sin(angle), 0.0, np.cos(angle)])

        rows = 1

        def fill(self, X, V, off, idx, J, C, rhs):
            i = self.particle
            idx[off] = (i, -1)
            J[off, 0], J[off, 1] = self.n, 0.0
            C[off] = self.n @ X[:, i]
            rhs[off] = -self.feedback[0] * C[off] - self.feedback[1] * (self.n @ V[:, i])

    a = np.radians(30.0)
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.zeros(3))
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    c = s.add_constraint(OnIncline(0, a))
    pv.Simulation(s, "rk4", 1e-3).run(duration=1.0)
    along = np.array([-np.cos(a), 0.0, -np.sin(a)])  # down the slope
    np.testing.assert_allclose(s.positions[0], 0.5 * G * np.sin(a) * along, rtol=1e-9, atol=1e-12)
    assert abs(c.values(s.positions)[0]) < 1e-12


@pytest.mark.timeout(60)
def test_live_page_shows_rods_wires_and_pins():
    """The real ViserSink over its websocket: the chain's rods as the line segments between the
    particles, its pins as a point cloud at the pins; the bead's wires as closed loops of segments."""
    from _viser_helpers import ViserClient, free_port

    from particleviz.record.viser_sink import ViserSink

    for name in ("chain", "bead"):
        sim = load_scene(name).build()
        sink = ViserSink(port=free_port(), open_message=False, keep_alive=True)
        try:
            sim.run(steps=4, every=2, sinks=[sink])
            client = ViserClient(sink.port)
            try:
                client.receive_until(lambda m: m["type"] == "ReplayDoneMessage")
                lines = {m["name"]: m for m in client.messages if m["type"] == "LineSegmentsMessage"}
                clouds = {m["name"]: m for m in client.messages if m["type"] == "PointCloudMessage"}
            finally:
                client.close()
        finally:
            sink.keep_alive = False
            sink.stop()
        x = sim.system.positions.astype(np.float32)
        if name == "chain":
            seg = lines["/springs"]["props"]["points"].reshape(-1, 2, 3)
            assert len(seg) == len(sim.system.constraints[0].pairs)
            pins = next(m for k, m in clouds.items() if "markers" in k)
            np.testing.assert_allclose(pins["props"]["points"].reshape(-1, 3), x[[0, -1]], atol=1e-3)
        else:
            wires = [m for k, m in lines.items() if "polyline" in k]
            assert len(wires) == 4
            for wire, c in zip(wires, sim.system.constraints, strict=True):
                seg = wire["props"]["points"].reshape(-1, 2, 3)
                np.testing.assert_allclose(np.linalg.norm(seg - c.center, axis=2), c.radius, rtol=1e-5)
