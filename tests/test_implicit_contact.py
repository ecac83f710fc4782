"""Contact inside implicit Euler's solve (Baraff & Witkin's filtered PCG): issue 19, item 3.

A 12x12 cloth (0.9 m, ks 1500 N/m, two pinned corners) falling onto a sphere or a box gained energy at
frame-sized steps when the collider pushed particles out after the solve (peak 4.5x / 28x its start at
1/30 s, 2.0x / 7.1x at 1/60). With contact in the solve the peak stays at the start (measured 1.000000).
"""

from __future__ import annotations

import numpy as np
import pytest

import particleviz as pv
from particleviz.scenes.cloth import make_cloth


def _cloth(collider, dt, n=12):
    s = pv.ParticleSystem(dim=3)
    idx = make_cloth(s, n, size=0.9, height=1.2, stiffness=1500.0, damping=0.8, mass=0.5)
    s.set_fixed([idx[0], idx[n - 1]])
    s.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    s.add_force(pv.ViscousDrag(k=0.002))
    s.add_collider(collider)
    return pv.Simulation(s, pv.ImplicitEuler(tol=1e-5), dt)


def _energy(s):
    return s.kinetic_energy() + s.potential_energy()


COLLIDERS = {
    "sphere": lambda: pv.Sphere(center=(0.0, 0.0, 0.55), radius=0.35, restitution=0.0, friction=0.4),
    "box": lambda: pv.Box(lower=(-0.25, -0.25, 0.0), upper=(0.25, 0.25, 0.8), restitution=0.0, friction=0.4),
}


@pytest.mark.parametrize("kind", ["sphere", "box"])
@pytest.mark.parametrize("hz", [30, 60])
def test_cloth_onto_collider_gains_no_energy_and_rests(kind, hz):
    collider = COLLIDERS[kind]()
    sim = _cloth(collider, 1.0 / hz)
    s = sim.system
    e0 = peak = _energy(s)
    tail = []
    for k in range(2 * hz):
        sim.step()
        peak = max(peak, _energy(s))
        if k >= 2 * hz - hz // 4:
            tail.append(s.positions.copy())
    assert peak <= 1.01 * e0  # measured 1.000000 (before: 4.5x / 28x at 1/30, 2.0x / 7.1x at 1/60)
    phi = collider.signed_distance(s.positions[~s.fixed])
    assert phi.min() > -1e-4  # no particle deeper than 0.1 mm inside (measured 0: on or outside)
    assert np.sum(phi < 1e-3) >= 8  # still lying on it (measured 12-18 particles within 1 mm)
    jitter = np.max(np.abs(np.diff(np.array(tail), axis=0)))
    assert jitter < 1e-3  # at rest: < 1 mm per step over the last 0.25 s (measured <= 3e-4 m)


def test_resting_particle_on_plane_stays_at_rest():
    s = pv.ParticleSystem(dim=3)
    s.add_particles([[0.0, 0.0, 0.0]], masses=1.0)
    s.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    s.add_collider(pv.Plane(point=(0, 0, 0), normal=(0, 0, 1), restitution=0.5))
    sim = pv.Simulation(s, "implicit_euler", 1 / 30)
    for _ in range(60):
        sim.step()
        assert abs(s.positions[0, 2]) < 1e-12  # no sink, no bounce
        assert np.all(np.abs(s.velocities[0]) < 1e-12)
    # a particle no spring couples is left to the located-impact pass after the step (its step is
    # symplectic Euler's): nothing in the solve
    assert sim.integrator.last_contacts == 0


def test_sliding_frictionless_keeps_tangential_velocity():
    s = pv.ParticleSystem(dim=3)
    s.add_particles([[0.0, 0.0, 0.0]], velocities=[[1.5, -0.5, 0.0]], masses=1.0)
    s.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    s.add_collider(pv.Plane(point=(0, 0, 0), normal=(0, 0, 1), restitution=0.0, friction=0.0))
    sim = pv.Simulation(s, "implicit_euler", 1 / 30)
    for _ in range(30):
        sim.step()
    np.testing.assert_allclose(s.velocities[0], [1.5, -0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(s.positions[0], [1.5, -0.5, 0.0], atol=1e-9)


def test_friction_stops_a_slider_within_coulomb():
    """Coulomb: on a plane with mu, a slider decelerates at mu g and stops (no reversal, no creep)."""
    s = pv.ParticleSystem(dim=3)
    s.add_particles([[0.0, 0.0, 0.0]], velocities=[[1.0, 0.0, 0.0]], masses=1.0)
    s.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    s.add_collider(pv.Plane(point=(0, 0, 0), normal=(0, 0, 1), restitution=0.0, friction=0.5))
    sim = pv.Simulation(s, "implicit_euler", 1 / 60)
    sim.step()
    assert s.velocities[0, 0] == pytest.approx(1.0 - 0.5 * 9.81 / 60, rel=1e-3)
    for _ in range(59):
        sim.step()
    assert abs(s.velocities[0, 0]) < 1e-3
    # v^2 / (2 mu g) less backward Euler's half step of travel (v0 h / 2): measured 0.0962 m
    assert s.positions[0, 0] == pytest.approx(1.0 / (2 * 0.5 * 9.81) - 0.5 / 60, rel=0.05)
    assert abs(s.positions[0, 2]) < 1e-12


def test_ball_dropped_on_plane_does_not_sink_and_bounces():
    """A new impact: restitution still applies (in the solve), the ball never goes below the plane."""
    s = pv.ParticleSystem(dim=3)
    s.add_particles([[0.0, 0.0, 1.0]], masses=1.0)
    s.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    s.add_collider(pv.Plane(point=(0, 0, 0), normal=(0, 0, 1), restitution=0.8))
    sim = pv.Simulation(s, "implicit_euler", 1 / 60)
    zmin, vmax_up = np.inf, 0.0
    for _ in range(60):
        sim.step()
        zmin = min(zmin, s.positions[0, 2])
        vmax_up = max(vmax_up, s.velocities[0, 2])
    assert zmin >= 0.0
    assert 0.7 * np.sqrt(2 * 9.81) < vmax_up < 0.9 * np.sqrt(2 * 9.81)


def test_no_colliders_bit_identical_to_plain_solve():
    """Without colliders the step is the contact-free solve bit for bit (same kernel, same order)."""
    from particleviz.kernels import jacobian as jk

    def run(sim):
        for _ in range(20):
            sim.step()
        return sim.system.positions.copy(), sim.system.velocities.copy()

    def cloth():
        s = pv.ParticleSystem(dim=3)
        idx = make_cloth(s, 8, size=0.9, height=1.2, stiffness=1500.0, damping=0.8, mass=0.5)
        s.set_fixed([idx[0], idx[7]])
        s.add_force(pv.Gravity((0.0, 0.0, -9.81)))
        return pv.Simulation(s, pv.ImplicitEuler(tol=1e-5), 1 / 30)

    x, v = run(cloth())
    # the reference: the pre-contact step, written out (rhs, Jacobi preconditioner, implicit_pcg)
    ref = cloth()
    s, integ = ref.system, ref.integrator
    for _ in range(20):
        b, plan, n = s.buffers(), s.plan(), s.n
        a = np.empty((s.dim, s.capacity))
        use_f = s.eval_forces(b.y, s.time)
        pv.kernels.accelerations(b.y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k, a, n, use_f)
        free, mass = b.free[:n], b.mass[:n]
        f0 = np.where(free > 0.0, a[:, :n] * mass, 0.0)
        jac = integ._jacobian.update(s).at(b.y[0])
        v0 = np.ascontiguousarray(b.y[1, :, :n])
        h = 1 / 30
        al, be = h * h * jac.ks, h * jac.kd
        kxv = jac.apply(v0, jac.ks, np.zeros(len(jac)), n)
        rhs = np.where(free > 0.0, h * (f0 - h * kxv), 0.0)
        diag = mass + h * plan.drag_k
        inv_p = np.empty((s.dim, n))
        jk.implicit_preconditioner(diag, free, jac.si, jac.sj, jac.U, jac.C, al, be, n, inv_p)
        dv = np.empty((s.dim, n))
        jk.implicit_pcg(rhs, inv_p, diag, np.ascontiguousarray(free), jac.si, jac.sj, jac.U, jac.C, al, be,
                        1e-5, 500, dv)
        b.y[1, :, :n] = np.where(free > 0.0, v0 + dv, v0)
        b.y[0, :, :n] += np.where(free > 0.0, h * b.y[1, :, :n], 0.0)
        s.time += h
    assert np.array_equal(x, s.positions) and np.array_equal(v, s.velocities)


def test_frictionless_particle_leaves_a_sphere_at_two_thirds_of_its_starting_height():
    """Released near the top of a frictionless sphere, the particle leaves at cos(theta) = 2/3
    cos(theta0) and flies a parabola: where it crosses z = -R/2 against that analytic answer
    (implicit Euler is first order: 1.4e-4 R measured at 1 ms), and no energy gained on the way."""
    from particleviz.bench.contact import leave_sphere

    result = leave_sphere("implicit_euler", 1e-3, theta0_deg=10.0)
    assert result["err_R"] < 1e-3
    R, theta0, h = 1.0, 0.1, 1e-3
    s = pv.ParticleSystem(dim=3)
    s.add_particles([[R * np.sin(theta0), 0.0, R * np.cos(theta0)]], masses=1.0)
    s.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    s.add_collider(pv.Sphere(center=(0, 0, 0), radius=R, restitution=0.0))
    sim = pv.Simulation(s, "implicit_euler", dt=h)
    e0 = s.kinetic_energy() + s.potential_energy()
    emax = e0
    for _ in range(int(1.2 / h)):
        sim.step()
        emax = max(emax, s.kinetic_energy() + s.potential_energy())
    assert s.positions[0, 2] < 0.0  # it left
    assert emax <= e0 + 1e-12 * abs(e0)
