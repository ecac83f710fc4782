"""Colliders: response formula, friction, resting contact, no wrong-side endings, no tunnelling."""

from __future__ import annotations

import numpy as np
import pytest

import particleviz as pv

FUSED_AND_NOT = ["symplectic_euler", "rk4", "verlet", "rk45", "euler", "midpoint", "implicit_euler"]


def one_particle(x, v, dim=None, gravity=None) -> pv.ParticleSystem:
    x = np.asarray(x, dtype=float)
    s = pv.ParticleSystem(dim=dim or x.shape[-1])
    s.add_particles(x, v)
    if gravity is not None:
        s.add_force(pv.Gravity(gravity))
    return s


def hand_response(v, normal, kr, mu):
    """Witkin's response with friction, by hand: v' = v_T' - k_r v_N, |v_T'| = max(0, |v_T| - mu |dv_N|)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    vn = v @ n
    vt = v - vn * n
    dvn = (1 + kr) * abs(vn)
    speed_t = np.linalg.norm(vt)
    vt_new = vt * max(0.0, speed_t - mu * dvn) / speed_t if speed_t > 0 else vt
    return vt_new - kr * vn * n


# ---------------------------------------------------------------------- the response formula
@pytest.mark.parametrize("integrator", FUSED_AND_NOT)
@pytest.mark.parametrize("kr, mu", [(0.5, 0.0), (0.8, 0.1), (0.3, 0.25), (0.5, 5.0), (1.0, 0.0), (0.0, 0.0)])
def test_plane_response_matches_hand_computation(integrator, kr, mu):
    normal = np.array([0.3, -0.2, 1.0])
    nhat = normal / np.linalg.norm(normal)
    point = np.array([0.1, 0.2, -0.3])
    v = np.array([3.0, 1.0, -6.0])
    assert v @ nhat < 0
    dt = 1e-3
    # start just above the plane: one step of free flight (no forces) crosses it
    x = point + 0.5 * dt * abs(v @ nhat) * nhat
    s = one_particle(x, v)
    s.add_collider(pv.Plane(point, normal, restitution=kr, friction=mu))
    pv.Simulation(s, integrator, dt=dt).run(steps=1)
    np.testing.assert_allclose(s.velocities[0], hand_response(v, normal, kr, mu), rtol=1e-7, atol=1e-7)
    assert (s.positions[0] - point) @ nhat >= -1e-12


@pytest.mark.parametrize("integrator", ["symplectic_euler", "rk4"])
def test_friction_reduces_but_never_reverses_tangential_velocity(integrator):
    v = np.array([2.0, -1.0, -3.0])
    speeds = []
    for mu in [0.0, 0.05, 0.1, 0.2, 0.5, 1.0, 10.0]:
        s = one_particle([0.0, 0.0, 1e-4], v)
        s.add_collider(pv.Plane(restitution=0.5, friction=mu))
        pv.Simulation(s, integrator, dt=1e-3).run(steps=1)
        vt = s.velocities[0, :2]
        # still in the original tangential direction (or stopped), never reversed
        assert vt @ v[:2] >= 0.0
        assert np.linalg.norm(np.cross(np.append(vt, 0), np.append(v[:2], 0))) < 1e-12
        speeds.append(np.linalg.norm(vt))
        assert s.velocities[0, 2] == pytest.approx(1.5)
    assert np.all(np.diff(speeds) <= 0) and speeds[0] > speeds[-1] == 0.0
    assert speeds[0] == pytest.approx(np.sqrt(5.0))


@pytest.mark.parametrize("integrator", ["symplectic_euler", "rk4"])
def test_restitution_one_keeps_normal_speed_zero_kills_it(integrator):
    for kr, expect in [(1.0, 4.0), (0.0, 0.0)]:
        s = one_particle([0.5, 1e-4], [1.0, -4.0])
        s.add_collider(pv.Plane((0.0, 0.0), (0.0, 1.0), restitution=kr))
        pv.Simulation(s, integrator, dt=1e-3).run(steps=1)
        np.testing.assert_allclose(s.velocities[0], [1.0, expect], atol=1e-12)


def test_elastic_bounces_conserve_energy():
    """Restitution 1 on a bouncing ball: it keeps coming back to its drop height."""
    s = one_particle([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], gravity=(0.0, 0.0, -9.81))
    s.add_collider(pv.Plane(restitution=1.0))
    sim = pv.Simulation(s, "verlet", dt=1e-4)
    peaks, z = [], []
    for _ in range(40000):  # 4 s: four bounces of 0.9 s
        sim.step()
        z.append(s.positions[0, 2])
    z = np.array(z)
    peaks = [z[i] for i in range(1, len(z) - 1) if z[i - 1] < z[i] >= z[i + 1]]
    assert len(peaks) >= 3
    np.testing.assert_allclose(peaks, 1.0, atol=2e-3)


# ---------------------------------------------------------------------- resting contact
@pytest.mark.parametrize("integrator", ["symplectic_euler", "rk4", "verlet", "rk45", "implicit_euler"])
@pytest.mark.parametrize("dim", [2, 3])
def test_resting_contact_settles_without_jitter_or_sinking(integrator, dim):
    g = (0.0, -9.81) if dim == 2 else (0.0, 0.0, -9.81)
    up = np.eye(dim)[dim - 1]
    s = one_particle(0.5 * up + 0.1, 0.3 * np.eye(dim)[0], gravity=g)
    s.add_collider(pv.Plane(np.zeros(dim), up, restitution=0.5, friction=0.5))
    sim = pv.Simulation(s, integrator, dt=1e-3)
    sim.run(steps=3000)  # drop 0.6 m, bounce a few times, come to rest
    h0 = s.positions[0] @ up
    heights, speeds = [], []
    for _ in range(1000):
        sim.step()
        heights.append(s.positions[0] @ up)
        speeds.append(np.linalg.norm(s.velocities[0]))
    heights = np.array(heights)
    assert np.max(speeds) < 1e-9
    assert heights.min() >= -1e-12
    assert np.all(heights == h0)  # no jitter, no creeping down
    assert abs(h0) < 1e-12


# symplectic Euler slow: its compiled run is a loop variant per collider kind (10-20 s each to compile);
# the other integrators resolve the same contacts after the step, in the default run
@pytest.mark.parametrize("integrator", [pytest.param("symplectic_euler", marks=pytest.mark.slow), "rk4",
                                        "verlet", "rk45"])
@pytest.mark.parametrize("shape", ["box_top", "bowl", "crate_floor"])
def test_resting_contact_on_boxes_and_spheres(integrator, shape):
    collider = {
        "box_top": pv.Box((-1, -1, -1), (1, 1, 0), restitution=0.5, friction=0.5),
        "bowl": pv.Sphere((0, 0, 1), 1.0, inside=True, restitution=0.3, friction=0.5),
        "crate_floor": pv.Box((-1, -1, 0), (1, 1, 2), inside=True, restitution=0.5, friction=0.5),
    }[shape]
    s = one_particle([0.0, 0.0, 0.5], [0.1, 0.0, 0.0], gravity=(0.0, 0.0, -9.81))
    s.add_collider(collider)
    sim = pv.Simulation(s, integrator, dt=1e-3)
    sim.run(steps=4000)
    x0 = s.positions[0].copy()
    for _ in range(500):
        sim.step()
        assert np.array_equal(s.positions[0], x0)
        assert np.linalg.norm(s.velocities[0]) < 1e-9
    assert collider.signed_distance(s.positions)[0] >= -1e-12


def test_resting_on_a_tilted_plane_with_friction_stays_put():
    """A particle on a 20-degree slope with mu = 1 > tan(20 deg) must not creep into the plane."""
    angle = np.radians(20.0)
    normal = np.array([np.sin(angle), 0.0, np.cos(angle)])
    s = one_particle([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], gravity=(0.0, 0.0, -9.81))
    plane = s.add_collider(pv.Plane((0.0, 0.0, 0.0), normal, restitution=0.0, friction=1.0))
    sim = pv.Simulation(s, "symplectic_euler", dt=1e-3)
    sim.run(steps=2000)
    assert plane.signed_distance(s.positions)[0] >= -1e-12
    assert np.linalg.norm(s.positions[0]) < 1e-2


# ---------------------------------------------------------------------- never on the wrong side
def random_cloud(rng, n, dim, speed_max):
    dirs = rng.normal(size=(n, dim))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    speeds = 10.0 ** rng.uniform(-2, np.log10(speed_max), n)
    return dirs * speeds[:, None]


def colliders_for(dim):
    z = np.zeros(dim)
    one = np.ones(dim)
    up = np.eye(dim)[dim - 1]
    return [
        ("plane", pv.Plane(z - 0.5 * up, up + 0.3 * np.eye(dim)[0], restitution=0.7, friction=0.2),
         lambda rng, n: rng.uniform(-1, 1, (n, dim)) + up),
        ("sphere_out", pv.Sphere(z, 0.3, inside=False, restitution=0.5, friction=0.1),
         lambda rng, n: _shell(rng, n, dim, 0.35, 2.0)),
        ("sphere_in", pv.Sphere(z, 1.0, inside=True, restitution=0.9),
         lambda rng, n: _shell(rng, n, dim, 0.0, 0.95)),
        ("box_out", pv.Box(-0.2 * one, 0.3 * one, inside=False, restitution=0.5, friction=0.3),
         lambda rng, n: _outside_box(rng, n, dim, -0.2, 0.3)),
        ("box_in", pv.Box(-one, 2 * one, inside=True, restitution=0.8, friction=0.1),
         lambda rng, n: rng.uniform(-0.9, 1.9, (n, dim))),
    ]


def _shell(rng, n, dim, r0, r1):
    d = rng.normal(size=(n, dim))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * rng.uniform(r0, r1, n)[:, None]


def _outside_box(rng, n, dim, lo, hi):
    pts = rng.uniform(-1.5, 1.5, (4 * n, dim))
    out = ~np.all((pts >= lo) & (pts <= hi), axis=1)
    return pts[out][:n]


# 2-D symplectic Euler slow: a fused variant per collider kind (5-15 s each to compile); the default run
# keeps it in 3-D and the other integrators in 2-D
@pytest.mark.parametrize("dim,integrator", [
    pytest.param(2, "symplectic_euler", marks=pytest.mark.slow), (3, "symplectic_euler"),
    (2, "rk4"), (3, "rk4"), (2, "verlet"), (3, "verlet")])
@pytest.mark.parametrize("which", ["plane", "sphere_out", "sphere_in", "box_out", "box_in"])
def test_no_particle_ends_a_step_on_the_wrong_side(dim, integrator, which):
    rng = np.random.default_rng(hash((dim, integrator, which)) % 2**32)
    name, collider, sampler = next(c for c in colliders_for(dim) if c[0] == which)
    n = 400
    x = sampler(rng, n)
    v = random_cloud(rng, n, dim, 1e4)
    assert np.all(collider.signed_distance(x) >= 0)
    s = pv.ParticleSystem(dim=dim)
    s.add_particles(x, v)
    s.add_force(pv.Gravity(-9.81 * np.eye(dim)[dim - 1]))
    s.add_collider(collider)
    sim = pv.Simulation(s, integrator, dt=1e-3)
    for _ in range(40):
        sim.step()
        d = collider.signed_distance(s.positions)
        assert d.min() >= -1e-9, (name, d.min(), np.argmin(d))


def test_fast_particles_do_not_tunnel_through_a_thin_box():
    # a 1 mm wall; particles move 10 m per step
    s = pv.ParticleSystem(dim=3)
    y = np.linspace(-0.4, 0.4, 9)
    x = np.stack([np.full(9, -5.0), y, np.zeros(9)], axis=1)
    s.add_particles(x, np.tile([1e4, 0.0, 0.0], (9, 1)))
    wall = s.add_collider(pv.Box((0.0, -0.5, -0.5), (1e-3, 0.5, 0.5), restitution=0.5))
    pv.Simulation(s, "rk4", dt=1e-3).run(steps=1)
    # reflected at the entry face after 0.5 ms, then 0.5 ms back at 5 km/s
    np.testing.assert_allclose(s.positions[:, 0], -2.5, atol=1e-9)
    np.testing.assert_allclose(s.velocities, np.tile([-5e3, 0.0, 0.0], (9, 1)), rtol=1e-12)
    assert np.all(wall.signed_distance(s.positions) >= 0)
    pv.Simulation(s, "rk4", dt=1e-3).run(steps=3)
    assert np.all(s.positions[:, 0] < 0)  # and they stay on the near side


# 2-D slow: its compiled loop is a variant of its own (~7 s cold)
@pytest.mark.parametrize("dim", [pytest.param(2, marks=pytest.mark.slow), 3])
def test_fast_particles_do_not_tunnel_through_a_small_sphere(dim):
    s = pv.ParticleSystem(dim=dim)
    offsets = np.linspace(-0.009, 0.009, 7)
    x = np.zeros((7, dim))
    x[:, 0] = -3.0
    x[:, 1] = offsets
    s.add_particles(x, np.tile(np.eye(dim)[0] * 6e3, (7, 1)))
    ball = s.add_collider(pv.Sphere(np.zeros(dim), 0.01, restitution=0.0))
    pv.Simulation(s, "symplectic_euler", dt=1e-3).run(steps=1)
    assert np.all(ball.signed_distance(s.positions) >= -1e-12)
    # by hand: the path enters at e = (-sqrt(R^2 - y^2), y); the rest of the step, (3, y) - e, loses its
    # part along the normal e / R there and goes on in the tangent plane (the particle slides off)
    e = np.zeros((7, dim))
    e[:, 0] = -np.sqrt(0.01**2 - offsets**2)
    e[:, 1] = offsets
    normal = e / 0.01
    rest = x + np.eye(dim)[0] * 6.0 - e
    expected = e + rest - np.sum(rest * normal, axis=1, keepdims=True) * normal
    np.testing.assert_allclose(s.positions, expected, rtol=1e-9, atol=1e-12)
    assert s.positions[3, 0] == pytest.approx(-0.01)  # head-on: stopped at the entry point
    np.testing.assert_allclose(ball.signed_distance(s.positions[3:4]), 0.0, atol=1e-12)
    # a particle that misses the sphere flies on
    s2 = pv.ParticleSystem(dim=dim)
    s2.add_particles(np.eye(dim)[1] * 0.02 - 3 * np.eye(dim)[0], np.eye(dim)[0] * 6e3)
    s2.add_collider(pv.Sphere(np.zeros(dim), 0.01))
    pv.Simulation(s2, "rk4", dt=1e-3).run(steps=1)
    assert s2.positions[0, 0] == pytest.approx(3.0)


def test_sphere_response_uses_the_surface_normal():
    # head-on at 45 degrees on the unit circle: the normal at the contact is (-1, -1)/sqrt(2)
    s = pv.ParticleSystem(dim=2)
    p = -np.array([1.0, 1.0]) / np.sqrt(2) * 1.0001
    s.add_particles(p, [2.0, 0.0])
    s.add_collider(pv.Sphere((0.0, 0.0), 1.0, restitution=1.0))
    pv.Simulation(s, "rk4", dt=1e-3).run(steps=1)
    contact = np.array([-np.sqrt(1.0 - p[1] ** 2), p[1]])  # where the horizontal path enters the circle
    # the impact is located in time: reflected there, the particle flies the rest of the step away
    v_out = hand_response(np.array([2.0, 0.0]), contact, 1.0, 0.0)
    tau = (contact[0] - p[0]) / 2.0
    np.testing.assert_allclose(s.positions[0], contact + (1e-3 - tau) * v_out, atol=1e-12)
    np.testing.assert_allclose(s.velocities[0], v_out, atol=1e-12)
    np.testing.assert_allclose(s.velocities[0], [0.0, -2.0], atol=2e-3)


def test_box_container_keeps_particles_in_and_reflects():
    s = pv.ParticleSystem(dim=3)
    s.add_particles([0.99, 0.5, 0.5], [5.0, -3.0, 1.0])
    box = s.add_collider(pv.Box((0, 0, 0), (1, 1, 1), inside=True, restitution=0.5))
    pv.Simulation(s, "rk4", dt=1e-2).run(steps=1)
    np.testing.assert_allclose(s.velocities[0], [-2.5, -3.0, 1.0])
    # it reaches the wall x = 1 after 2 ms and flies back at 2.5 m/s for the other 8 ms
    np.testing.assert_allclose(s.positions[0], [1.0 - 2.5 * 8e-3, 0.5 - 3e-2, 0.5 + 1e-2], atol=1e-12)
    assert box.signed_distance(s.positions)[0] >= 0


def test_particles_inside_a_solid_box_are_pushed_out_through_the_nearest_face():
    s = pv.ParticleSystem(dim=2)
    s.add_particles([[0.1, 0.5], [0.5, 0.95]], [[0.0, 0.0], [0.0, 0.0]])
    s.add_collider(pv.Box((0.0, 0.0), (1.0, 1.0)))
    pv.Simulation(s, "rk4", dt=1e-3).run(steps=1)
    np.testing.assert_allclose(s.positions, [[0.0, 0.5], [0.5, 1.0]])


@pytest.mark.slow  # the compiled run of a plane, sphere and box with pins is its own loop variant (~17 s)
def test_colliders_ignore_fixed_particles():
    s = pv.ParticleSystem(dim=3)
    s.add_particles([[0.0, 0.0, -1.0], [0.0, 0.0, 0.05], [5.0, 0.0, 0.0]], fixed=np.array([True, True, True]))
    s.add_force(pv.Gravity())
    s.add_collider(pv.Plane())
    s.add_collider(pv.Sphere((0.0, 0.0, 0.0), 0.1))
    s.add_collider(pv.Box((4.0, -1.0, -1.0), (6.0, 1.0, 1.0)))
    before = s.positions.copy()
    for name in ["symplectic_euler", "rk4"]:
        pv.Simulation(s, name, dt=1e-3).run(steps=5)
        np.testing.assert_array_equal(s.positions, before)


# ---------------------------------------------------------------------- validation and description
def test_invalid_colliders():
    with pytest.raises(ValueError, match="normal"):
        pv.Plane(normal=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="normal"):
        pv.Plane(normal=(0.0, np.nan, 1.0))
    with pytest.raises(ValueError, match="normal"):
        pv.Plane(point=(0.0, 0.0), normal=(0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="restitution"):
        pv.Plane(restitution=1.5)
    with pytest.raises(ValueError, match="restitution"):
        pv.Sphere(restitution=-0.1)
    with pytest.raises(ValueError, match="friction"):
        pv.Box(friction=-1.0)
    with pytest.raises(ValueError, match="upper"):
        pv.Box((0.0, 0.0, 0.0), (1.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="upper"):
        pv.Box((0.0, 0.0), (1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="radius"):
        pv.Sphere(radius=0.0)
    with pytest.raises(TypeError, match="restitution"):
        pv.Plane(restitution="0.5")
    s2 = pv.ParticleSystem(dim=2)
    for c in [pv.Plane(), pv.Sphere(), pv.Box()]:  # 3-D defaults
        with pytest.raises(ValueError, match="2-D"):
            s2.add_collider(c)
    assert s2.colliders == []
    s3 = pv.ParticleSystem(dim=3)
    with pytest.raises(ValueError, match="3-D"):
        s3.add_collider(pv.Sphere((0.0, 0.0), 1.0))


def test_signed_distance_and_info():
    plane = pv.Plane((0.0, 0.0, 1.0), (0.0, 0.0, 2.0))
    np.testing.assert_allclose(plane.signed_distance([[0.0, 5.0, 3.0], [1.0, 1.0, 0.0]]), [2.0, -1.0])
    np.testing.assert_allclose(plane.normal, [0.0, 0.0, 1.0])
    assert plane.info().kind == "plane" and plane.info().params["normal"] == [0.0, 0.0, 1.0]
    ball = pv.Sphere((1.0, 0.0), 2.0)
    np.testing.assert_allclose(ball.signed_distance([[1.0, 3.0], [1.0, 0.5]]), [1.0, -1.5])
    cup = pv.Sphere((1.0, 0.0), 2.0, inside=True)
    np.testing.assert_allclose(cup.signed_distance([[1.0, 3.0], [1.0, 0.5]]), [-1.0, 1.5])
    box = pv.Box((0.0, 0.0), (1.0, 2.0))
    np.testing.assert_allclose(box.signed_distance([[0.5, 1.0], [4.0, 6.0], [-1.0, 1.0]]), [-0.5, 5.0, 1.0])
    crate = pv.Box((0.0, 0.0), (1.0, 2.0), inside=True)
    np.testing.assert_allclose(crate.signed_distance([[0.5, 1.0], [1.5, 1.0]]), [0.5, -0.5])
    assert crate.info().params == {"lower": [0.0, 0.0], "upper": [1.0, 2.0], "inside": True}
