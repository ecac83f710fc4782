"""Force objects against independent numpy formulas; potential energies; energy = -work."""

from __future__ import annotations

import numpy as np
import pytest
from _slow import slow_except

import particleviz as pv


def system_with(x, v=None, m=1.0, dim=None) -> pv.ParticleSystem:
    x = np.asarray(x, dtype=float)
    s = pv.ParticleSystem(dim=dim or x.shape[1])
    s.add_particles(x, v, masses=m)
    return s


def forces_of(s: pv.ParticleSystem) -> np.ndarray:
    s.derivative()
    return s.force_accumulator.copy()


def fd_gradient(s: pv.ParticleSystem, h: float = 1e-6) -> np.ndarray:
    """Central finite-difference gradient of the potential energy with respect to positions."""
    x0 = s.positions.copy()
    grad = np.zeros_like(x0)
    for i in range(x0.shape[0]):
        for d in range(x0.shape[1]):
            xp, xm = x0.copy(), x0.copy()
            xp[i, d] += h
            xm[i, d] -= h
            s.positions = xp
            ep = s.potential_energy()
            s.positions = xm
            em = s.potential_energy()
            grad[i, d] = (ep - em) / (2 * h)
    s.positions = x0
    return grad


def witkin_springs(x, v, pairs, ks, kd, rest) -> np.ndarray:
    f = np.zeros_like(x)
    for s, (a, b) in enumerate(pairs):
        dx, dv = x[a] - x[b], v[a] - v[b]
        length = np.linalg.norm(dx)
        fa = -(ks[s] * (length - rest[s]) + kd[s] * (dv @ dx) / length) * dx / length
        f[a] += fa
        f[b] -= fa
    return f


# ---------------------------------------------------------------------- uniform forces
@pytest.mark.parametrize("dim", [2, 3])
def test_gravity_and_drag(dim):
    rng = np.random.default_rng(0)
    x, v, m = rng.normal(size=(7, dim)), rng.normal(size=(7, dim)), rng.uniform(0.5, 3, 7)
    g = rng.normal(size=dim)
    s = system_with(x, v, m)
    s.add_force(pv.Gravity(g))
    s.add_force(pv.ViscousDrag(0.7))
    np.testing.assert_allclose(forces_of(s), m[:, None] * g - 0.7 * v, rtol=1e-14)
    # gravity's potential: -sum m g . x
    assert s.potential_energy() == pytest.approx(-np.sum(m * (x @ g)), rel=1e-13)


def test_gravity_energy_is_minus_work():
    rng = np.random.default_rng(1)
    s = system_with(rng.normal(size=(4, 3)), m=rng.uniform(1, 2, 4))
    s.add_force(pv.Gravity((0.3, -1.0, -9.81)))
    np.testing.assert_allclose(fd_gradient(s), -forces_of(s), rtol=1e-6, atol=1e-6)


def test_uniform_force_validation():
    s = pv.ParticleSystem(dim=2)
    with pytest.raises(ValueError, match="g"):
        s.add_force(pv.Gravity((0.0, 0.0, -9.81)))  # 3 components in 2-D
    with pytest.raises(ValueError, match="g"):
        pv.ParticleSystem(dim=3).add_force(pv.Gravity((0.0, np.nan, 1.0)))
    with pytest.raises(ValueError, match="k"):
        pv.ViscousDrag(-1.0)
    with pytest.raises(TypeError, match="k"):
        pv.ViscousDrag("0.1")


# ---------------------------------------------------------------------- springs
@pytest.mark.parametrize("dim", [2, 3])
def test_damped_springs_match_witkin_formula(dim):
    rng = np.random.default_rng(2)
    n = 9
    x, v = rng.normal(size=(n, dim)), rng.normal(size=(n, dim))
    pairs = np.array([[0, 1], [1, 2], [2, 0], [3, 4], [4, 8], [8, 3], [5, 6], [6, 7], [0, 8]])
    ks, kd, rest = rng.uniform(1, 100, 9), rng.uniform(0, 5, 9), rng.uniform(0.1, 2, 9)
    s = system_with(x, v)
    sp = s.add_force(pv.DampedSprings(pairs, stiffness=ks, damping=kd, rest_lengths=rest))
    f = forces_of(s)
    np.testing.assert_allclose(f, witkin_springs(x, v, pairs, ks, kd, rest), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-12)  # internal forces: zero net force
    np.testing.assert_allclose(sp.lengths(s._y[0]), np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1))
    length = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    assert s.potential_energy() == pytest.approx(np.sum(0.5 * ks * (length - rest) ** 2), rel=1e-12)


def test_single_spring_equal_and_opposite_scalar_parameters():
    x = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0]])
    v = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    s = system_with(x, v)
    s.add_force(pv.DampedSprings([[0, 1]], stiffness=10.0, damping=2.0, rest_lengths=4.0))
    f = forces_of(s)
    # by hand: dx = x0 - x1 = (-3, -4, 0), |dx| = 5, dv = (1, -1, 0), dv.dx = 1, ks (5 - 4) + kd * 1/5 = 10.4
    f1 = -10.4 * np.array([-3.0, -4.0, 0.0]) / 5.0
    np.testing.assert_allclose(f[0], f1, rtol=1e-14)
    np.testing.assert_allclose(f[1], -f1, rtol=1e-14)


def test_rest_lengths_none_is_length_when_added():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(5, 3))
    s = system_with(x)
    pairs = [[0, 1], [1, 2], [3, 4], [0, 4]]
    sp = s.add_force(pv.DampedSprings(pairs, stiffness=[1.0, 2.0, 3.0, 4.0], damping=0.0))
    np.testing.assert_allclose(sp.rest, [np.linalg.norm(x[a] - x[b]) for a, b in pairs], rtol=1e-15)
    np.testing.assert_allclose(forces_of(s), 0.0, atol=1e-12)  # springs at rest exert nothing
    assert s.potential_energy() == pytest.approx(0.0, abs=1e-20)
    # later motion does not change the rest length
    s.positions = x * 2
    np.testing.assert_allclose(sp.rest, [np.linalg.norm(x[a] - x[b]) for a, b in pairs], rtol=1e-15)


def test_rest_can_be_changed_between_steps():
    s = system_with([[0.0, 0.0], [1.0, 0.0]])
    sp = s.add_force(pv.DampedSprings([[0, 1]], stiffness=5.0, damping=0.0))
    sp.rest = [2.0]
    np.testing.assert_allclose(forces_of(s), [[-5.0, 0.0], [5.0, 0.0]])
    with pytest.raises(ValueError, match="rest"):
        sp.rest = [-1.0]


def test_spring_energy_is_minus_work():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(6, 3))
    s = system_with(x)
    s.add_force(pv.DampedSprings([[0, 1], [1, 2], [2, 3], [3, 4], [4, 5], [5, 0], [0, 3]],
                                 stiffness=rng.uniform(5, 50, 7), damping=0.0,
                                 rest_lengths=rng.uniform(0.5, 1.5, 7)))
    np.testing.assert_allclose(fd_gradient(s), -forces_of(s), rtol=1e-6, atol=1e-6)


def test_spring_validation():
    s = system_with(np.zeros((3, 3)) + np.arange(3)[:, None])
    with pytest.raises(ValueError, match="pairs"):
        s.add_force(pv.DampedSprings([[0, 0]]))
    with pytest.raises(ValueError, match="pairs"):
        s.add_force(pv.DampedSprings([[0, 3]]))
    with pytest.raises(ValueError, match="pairs"):
        s.add_force(pv.DampedSprings([[-1, 2]]))
    with pytest.raises(ValueError, match="pairs"):
        pv.DampedSprings([0, 1, 2])
    with pytest.raises(TypeError, match="pairs"):
        pv.DampedSprings([[0.0, 1.0]])
    with pytest.raises(ValueError, match="stiffness"):
        pv.DampedSprings([[0, 1]], stiffness=-1.0)
    with pytest.raises(ValueError, match="stiffness"):
        pv.DampedSprings([[0, 1], [1, 2]], stiffness=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="damping"):
        pv.DampedSprings([[0, 1]], damping=np.nan)
    with pytest.raises(ValueError, match="rest_lengths"):
        pv.DampedSprings([[0, 1]], rest_lengths=-0.5)
    assert s.forces == []  # nothing half-added


def test_zero_length_spring_exerts_no_force():
    s = system_with([[1.0, 1.0], [1.0, 1.0]])
    s.add_force(pv.DampedSprings([[0, 1]], stiffness=10.0, damping=3.0, rest_lengths=0.5))
    assert np.all(np.isfinite(forces_of(s)))


# ---------------------------------------------------------------------- fields and the mouse
def test_force_field_receives_state_and_time():
    seen = {}

    def fn(x, v, t):
        seen["args"] = (x.copy(), v.copy(), t)
        return 2.0 * x - v

    x, v = np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([[0.5, 0.0], [0.0, 0.5]])
    s = system_with(x, v)
    s.add_force(pv.ForceField(fn))
    s.time = 1.25
    np.testing.assert_allclose(forces_of(s), 2.0 * x - v)
    np.testing.assert_array_equal(seen["args"][0], x)
    np.testing.assert_array_equal(seen["args"][1], v)
    assert seen["args"][2] == 1.25


@pytest.mark.parametrize("shape", [(3,), (3, 3), (2, 2), (3, 2, 1)])
def test_force_field_shape_errors(shape):
    s = system_with(np.zeros((3, 2)))
    s.add_force(pv.ForceField(lambda x, v, t: np.zeros(shape)))
    with pytest.raises(ValueError, match="shape"):
        s.derivative()


def test_force_field_needs_callable_and_potential():
    with pytest.raises(TypeError):
        pv.ForceField(3.0)
    s = system_with([[1.0, 2.0, 2.0]])
    s.add_force(pv.ForceField(lambda x, v, t: -4.0 * x, potential=lambda x: 2.0 * np.sum(x**2)))
    assert s.potential_energy() == pytest.approx(18.0)
    np.testing.assert_allclose(fd_gradient(s), -forces_of(s), rtol=1e-6)


def test_mouse_spring():
    x = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    v = np.array([[0.0, 0.0, 0.0], [1.0, -2.0, 0.5]])
    s = system_with(x, v)
    mouse = s.add_force(pv.MouseSpring(stiffness=20.0, damping=3.0))
    assert mouse.grabbed is None
    np.testing.assert_array_equal(forces_of(s), 0.0)
    mouse.grab(1, (2.0, 0.0, 1.0))
    f = forces_of(s)
    np.testing.assert_allclose(f[1], 20.0 * (np.array([2.0, 0.0, 1.0]) - x[1]) - 3.0 * v[1])
    assert np.all(f[0] == 0.0)
    mouse.move((0.0, 0.0, 0.0))
    np.testing.assert_allclose(forces_of(s)[1], 20.0 * -x[1] - 3.0 * v[1])
    np.testing.assert_allclose(mouse.anchor, 0.0)
    mouse.release()
    assert mouse.grabbed is None
    np.testing.assert_array_equal(forces_of(s), 0.0)
    with pytest.raises(ValueError, match="index"):
        mouse.grab(5, (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="anchor"):
        mouse.grab(0, (0.0, 0.0))
    mouse.grab(0, (1.0, 0.0, 0.0))
    s.remove_particles([0])
    assert mouse.grabbed is None


# ---------------------------------------------------------------------- n-body
def nbody_numpy(x, m, G, eps):
    n = len(m)
    f = np.zeros_like(x)
    e = 0.0
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            r = x[j] - x[i]
            f[i] += G * m[i] * m[j] * r / (r @ r + eps**2) ** 1.5
            if j > i:
                e -= G * m[i] * m[j] / np.sqrt(r @ r + eps**2)
    return f, e


# 2-D slow: the 2-D direct sum is a compile of its own (~16 s cold)
@pytest.mark.parametrize("dim", slow_except([3], [2, 3]))
def test_nbody_matches_direct_sum(dim):
    rng = np.random.default_rng(5)
    x, m = rng.normal(size=(25, dim)), rng.uniform(0.1, 2.0, 25)
    s = system_with(x, m=m)
    s.add_force(pv.NBodyGravity(G=0.7, softening=0.1))
    f_ref, e_ref = nbody_numpy(x, m, 0.7, 0.1)
    f = forces_of(s)
    np.testing.assert_allclose(f, f_ref, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-11)  # Newton's third law
    assert s.potential_energy() == pytest.approx(e_ref, rel=1e-12)


def test_nbody_energy_is_minus_work_and_momentum_is_conserved():
    rng = np.random.default_rng(6)
    x, v, m = rng.normal(size=(6, 3)), rng.normal(size=(6, 3)) * 0.3, rng.uniform(0.5, 2.0, 6)
    s = system_with(x, v, m)
    s.add_force(pv.NBodyGravity(G=1.0, softening=0.2))
    np.testing.assert_allclose(fd_gradient(s), -forces_of(s), rtol=1e-5, atol=1e-7)
    p0 = s.momentum()
    e0 = s.total_energy()
    pv.Simulation(s, "rk4", dt=1e-3).run(steps=500)
    np.testing.assert_allclose(s.momentum(), p0, atol=1e-12)
    assert s.total_energy() == pytest.approx(e0, rel=1e-6)


# ---------------------------------------------------------------------- soft spheres
def soft_spheres_numpy(x, v, radius, k, c):
    n = len(x)
    f = np.zeros_like(x)
    e = 0.0
    diameter = 2 * radius
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            d = x[i] - x[j]
            r = np.linalg.norm(d)
            if r >= diameter or r == 0:
                continue
            u = d / r
            f[i] += (k * (diameter - r) - c * ((v[i] - v[j]) @ u)) * u
            if j > i:
                e += 0.5 * k * (diameter - r) ** 2
    return f, e


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_soft_spheres_grid_equals_brute_force(dim, seed):
    rng = np.random.default_rng(seed)
    n = 300
    # a cloud straddling the origin (negative cell coordinates) with many overlaps
    x = rng.uniform(-1.5, 1.0, size=(n, dim)) * (1.0 if dim == 2 else 0.6) - 0.3
    v = rng.normal(size=(n, dim))
    radius = 0.06
    s = system_with(x, v)
    s.add_force(pv.SoftSpheres(radius, stiffness=500.0, damping=2.0))
    f_ref, e_ref = soft_spheres_numpy(x, v, radius, 500.0, 2.0)
    assert np.count_nonzero(np.any(f_ref != 0, axis=1)) > n // 4  # the test really has contacts
    f = forces_of(s)
    np.testing.assert_allclose(f, f_ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-9)
    assert s.potential_energy() == pytest.approx(e_ref, rel=1e-12)


def test_soft_spheres_one_pair_no_double_counting():
    s = system_with([[-0.05, -7.0], [0.05, -7.0], [5.0, 5.0]])
    s.add_force(pv.SoftSpheres(radius=0.1, stiffness=100.0))
    f = forces_of(s)
    # overlap 0.2 - 0.1 = 0.1: |f| = k * 0.1 = 10 N, once per particle
    np.testing.assert_allclose(f, [[-10.0, 0.0], [10.0, 0.0], [0.0, 0.0]], atol=1e-12)
    assert s.potential_energy() == pytest.approx(0.5 * 100.0 * 0.1**2)


def test_soft_spheres_energy_is_minus_work():
    rng = np.random.default_rng(7)
    s = system_with(rng.uniform(-0.2, 0.2, size=(10, 3)))
    s.add_force(pv.SoftSpheres(radius=0.1, stiffness=50.0))
    np.testing.assert_allclose(fd_gradient(s, h=1e-7), -forces_of(s), rtol=1e-5, atol=1e-6)


def test_spatial_force_validation():
    with pytest.raises(ValueError, match="radius"):
        pv.SoftSpheres(0.0)
    with pytest.raises(ValueError, match="stiffness"):
        pv.SoftSpheres(0.1, stiffness=-1.0)
    with pytest.raises(ValueError, match="G"):
        pv.NBodyGravity(G=-1.0)
    with pytest.raises(ValueError, match="softening"):
        pv.NBodyGravity(softening=np.nan)
