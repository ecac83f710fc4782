"""Contact on curved surfaces and boxes, against analytic mechanics derived here (not from the code).

- A frictionless particle released at rest at angle theta0 from the top of a sphere keeps energy
  v^2 = 2 g R (cos theta0 - cos theta) while it slides, and leaves when gravity's normal part can no
  longer supply the centripetal force: v^2 / R = g cos theta, so cos theta = (2/3) cos theta0.
- A bead in a spherical bowl of radius R is a pendulum of length R: period
  T = 4 sqrt(R/g) K(sin^2(theta0/2)) (complete elliptic integral, parameter m), 2 pi sqrt(R/g) when small.
- Coulomb friction on a horizontal face decelerates at mu g, so a particle launched at v0 stops after
  v0^2 / (2 mu g) and never moves backwards.
"""

from __future__ import annotations

import numpy as np
import pytest
from _slow import slow_except
from scipy.special import ellipk

import particleviz as pv

G = 9.81


class ContactProbe(pv.Collider):
    """Wraps a collider and remembers how many particles its last ``resolve`` put back."""

    def __init__(self, collider) -> None:
        self.__dict__["collider"] = collider
        self.__dict__["last"] = 0

    def __getattr__(self, name):
        return getattr(self.collider, name)

    def resolve(self, *args):
        self.__dict__["last"] = self.collider.resolve(*args)
        return self.last


def one(x, v=(0.0, 0.0, 0.0), gravity=True) -> pv.ParticleSystem:
    s = pv.ParticleSystem(dim=len(x))
    s.add_particles(np.array([x], dtype=float), velocities=np.array([v], dtype=float))
    if gravity:
        g = np.zeros(len(x))
        g[-1] = -G
        s.add_force(pv.Gravity(g))
    return s


def test_issue_repro_a_particle_on_a_sphere_slides_off():
    s = one([0.0, 0.0, 0.5], [1.0, 0.0, 0.0])
    ball = pv.Sphere(center=(0, 0, 0), radius=0.5, restitution=0.0)
    s.add_collider(ball)
    pv.Simulation(s, "verlet", dt=1e-3).run(steps=100)
    # 0.1 s at ~1 m/s along the top: it moved ~0.1 m, on or outside the ball, and gravity turned its path
    assert s.positions[0, 0] == pytest.approx(0.1, rel=0.05)
    assert ball.signed_distance(s.positions)[0] >= -1e-12
    assert s.velocities[0, 2] < -0.1
    pv.Simulation(s, "verlet", dt=1e-3).run(steps=1000)
    assert s.positions[0, 2] < -1.0  # it left the sphere and fell past it


@pytest.mark.parametrize("collider", ["box", "plane"])
def test_issue_repro_a_particle_on_a_box_top_moves_like_on_a_plane(collider):
    s = one([0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    s.add_collider(pv.Box(lower=(-1, -1, -1), upper=(1, 1, 0)) if collider == "box"
                   else pv.Plane(point=(0, 0, 0), normal=(0, 0, 1)))
    pv.Simulation(s, "verlet", dt=1e-3).run(steps=500)
    assert s.positions[0, 0] == pytest.approx(0.5, abs=1e-9)
    assert s.positions[0, 2] == 0.0
    np.testing.assert_allclose(s.velocities[0], [1.0, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("integrator, tol", slow_except([("symplectic_euler", 0.01)], [
    ("symplectic_euler", 0.01), ("rk4", 0.003), ("verlet", 0.003), ("implicit_euler", 0.01)]))
def test_frictionless_particle_leaves_a_sphere_at_two_thirds_of_its_starting_height(integrator, tol):
    R, theta0, h = 1.0, 0.1, 1e-4
    s = one([R * np.sin(theta0), 0.0, R * np.cos(theta0)])
    ball = ContactProbe(pv.Sphere(center=(0, 0, 0), radius=R, restitution=0.0))
    s.add_collider(ball)
    sim = pv.Simulation(s, integrator, dt=h)
    e0 = s.kinetic_energy() + s.potential_energy()
    leave_height, energy_max = None, e0
    for _ in range(int(1.2 / h)):
        sim.step()
        if ball.last:
            leave_height = s.positions[0, 2]  # the last step on which the ball still pushed
            energy_max = max(energy_max, s.kinetic_energy() + s.potential_energy())
    assert leave_height is not None and s.positions[0, 2] < 0.0  # it left and fell past the equator
    assert leave_height / R == pytest.approx(2.0 / 3.0 * np.cos(theta0), rel=tol)
    # putting the particle back raises its potential energy by at most m g (penetration) per step;
    # measured: never above the start under symplectic/implicit Euler, 3e-5 m g R under RK4 and Verlet
    assert energy_max <= e0 + 1e-4 * G * R


@pytest.mark.parametrize("theta0", [0.05, 1.5])
@pytest.mark.parametrize("integrator", slow_except(["symplectic_euler"],
                                                   ["symplectic_euler", "rk4", "verlet"]))
def test_bead_in_a_spherical_bowl_swings_with_the_pendulum_period(integrator, theta0):
    R, h = 1.0, 1e-4
    period = 4.0 * np.sqrt(R / G) * ellipk(np.sin(theta0 / 2.0) ** 2)
    if theta0 < 0.1:
        assert period == pytest.approx(2 * np.pi * np.sqrt(R / G), rel=2e-4)  # the small-angle limit
    s = one([R * np.sin(theta0), 0.0, -R * np.cos(theta0)])
    bowl = pv.Sphere(center=(0, 0, 0), radius=R, inside=True, restitution=0.5)
    s.add_collider(bowl)
    sim = pv.Simulation(s, integrator, dt=h)
    e0 = s.kinetic_energy() + s.potential_energy()
    xs, energy_max = [], e0
    for _ in range(int(2.2 * period / h)):
        sim.step()
        xs.append(s.positions[0, 0])
        energy_max = max(energy_max, s.kinetic_energy() + s.potential_energy())
    x = np.array(xs)
    t = h * np.arange(1, x.size + 1)
    k = np.flatnonzero((x[:-1] > 0.0) & (x[1:] <= 0.0))  # one downward crossing of x = 0 per period
    crossings = t[k] + h * x[k] / (x[k] - x[k + 1])
    assert crossings.size == 2
    assert crossings[1] - crossings[0] == pytest.approx(period, rel=1e-3)
    assert bowl.signed_distance(s.positions)[0] == pytest.approx(0.0, abs=1e-12)  # on the wall
    assert energy_max <= e0 + 1e-12 * abs(e0)  # never gains


@pytest.mark.parametrize("integrator", ["symplectic_euler", "verlet", "rk4", "implicit_euler"])
@pytest.mark.parametrize("collider", ["box", "plane"])
def test_block_pushed_along_a_face_with_friction_stops_after_v2_over_2_mu_g(integrator, collider):
    mu, v0, h = 0.3, 2.0, 1e-4
    x0 = np.array([[x, y, 1.0] for x in (-0.5, -0.45) for y in (0.0, 0.05)])  # a 2x2 block of particles
    s = pv.ParticleSystem(dim=3)
    s.add_particles(x0, velocities=np.tile([v0, 0.0, 0.0], (4, 1)))
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    s.add_collider(pv.Box(lower=(-2, -2, 0), upper=(2, 2, 1.0), restitution=0.3, friction=mu)
                   if collider == "box" else pv.Plane((0, 0, 1.0), (0, 0, 1), restitution=0.3, friction=mu))
    sim = pv.Simulation(s, integrator, dt=h)
    stop_time = v0 / (mu * G)
    for _ in range(int(1.5 * stop_time / h)):
        sim.step()
        assert np.all(s.velocities[:, 0] >= 0.0)  # friction shrinks v_T, never reverses it
    np.testing.assert_allclose(s.positions[:, 0] - x0[:, 0], v0**2 / (2 * mu * G), rtol=1e-3)
    np.testing.assert_array_equal(s.positions[:, 2], 1.0)
    np.testing.assert_array_equal(s.velocities, 0.0)


@pytest.mark.parametrize("integrator", ["symplectic_euler", "verlet", "rk4", "implicit_euler", "rk45"])
@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_particle_resting_on_top_of_a_sphere_or_box_stays_for_seconds(integrator, shape):
    s = one([0.0, 0.0, 1.0])
    collider = (pv.Sphere(center=(0, 0, 0.5), radius=0.5, restitution=0.5, friction=0.2) if shape == "sphere"
                else pv.Box(lower=(-1, -1, 0), upper=(1, 1, 1.0), restitution=0.5, friction=0.2))
    s.add_collider(collider)
    sim = pv.Simulation(s, integrator, dt=1e-3)
    for _ in range(3000):
        sim.step()
        assert np.linalg.norm(s.velocities[0]) < 1e-6
        assert abs(s.positions[0, 2] - 1.0) < 1e-12


@pytest.mark.parametrize("integrator", ["symplectic_euler", "rk4"])
def test_static_friction_holds_without_creep(integrator):
    """mu = 1 > tan(20 deg): on the slope, in a bowl and on a sphere's flank the particle never moves."""
    angle = np.radians(20.0)
    normal = np.array([np.sin(angle), 0.0, np.cos(angle)])
    cases = [
        ([0.0, 0.0, 0.0], pv.Plane((0.0, 0.0, 0.0), normal, restitution=0.0, friction=1.0)),
        ((-normal).tolist(), pv.Sphere((0, 0, 0), 1.0, inside=True, restitution=0.0, friction=1.0)),
        (normal.tolist(), pv.Sphere((0, 0, 0), 1.0, restitution=0.0, friction=1.0)),
    ]
    for x, collider in cases:
        s = one(x)
        s.add_collider(collider)
        pv.Simulation(s, integrator, dt=1e-3).run(steps=2000)
        np.testing.assert_allclose(s.positions[0], x, atol=1e-12)
        assert np.linalg.norm(s.velocities[0]) < 1e-12


@pytest.mark.parametrize("shape", ["sphere", "bowl", "box"])
def test_restitution_keeps_e_squared_of_the_normal_kinetic_energy(shape):
    """A head-on impact at 3 m/s with e = 0.6 (no gravity): the kinetic energy after is e^2 of before."""
    e = 0.6
    collider, x, v = {
        "sphere": (pv.Sphere((0, 0, 0), 0.5, restitution=e), [0.0, 0.0, 0.5015], [0.0, 0.0, -3.0]),
        "bowl": (pv.Sphere((0, 0, 0), 0.5, inside=True, restitution=e), [0.0, 0.0, -0.4985],
                 [0.0, 0.0, -3.0]),
        "box": (pv.Box((-1, -1, -1), (1, 1, 0), restitution=e), [0.0, 0.0, 0.0015], [0.0, 0.0, -3.0]),
    }[shape]
    s = one(x, v, gravity=False)
    s.add_collider(collider)
    pv.Simulation(s, "symplectic_euler", dt=1e-3, rest_speed=0.0).run(steps=1)
    np.testing.assert_allclose(s.velocities[0], [0.0, 0.0, 3.0 * e], atol=1e-12)
    assert collider.signed_distance(s.positions)[0] >= -1e-12


def test_a_fast_particle_starting_on_a_sphere_does_not_pass_through_it():
    """1,000 m/s straight down from the top of a 5 cm ball in one step: it stays on the ball's top."""
    s = one([0.0, 0.0, 0.05], [0.0, 0.0, -1000.0], gravity=False)
    ball = pv.Sphere((0, 0, 0), 0.05, restitution=0.0)
    s.add_collider(ball)
    pv.Simulation(s, "symplectic_euler", dt=1e-3).run(steps=3)
    np.testing.assert_allclose(s.positions[0], [0.0, 0.0, 0.05], atol=1e-12)
    assert ball.signed_distance(s.positions)[0] >= -1e-12
