"""ParticleSystem: state layout, Witkin's solver interface, storage growth and removal, validation."""

from __future__ import annotations

import numpy as np
import pytest

import particleviz as pv


def random_scene(dim: int, n: int = 12, seed: int = 0) -> tuple[pv.ParticleSystem, dict]:
    """A system with gravity, drag, springs, a field and pinned particles, plus the raw parameters."""
    rng = np.random.default_rng(seed)
    s = pv.ParticleSystem(dim=dim)
    x = rng.normal(size=(n, dim))
    v = rng.normal(size=(n, dim))
    m = rng.uniform(0.5, 2.0, n)
    fixed = np.zeros(n, dtype=bool)
    fixed[[0, 5]] = True
    s.add_particles(x, v, masses=m, fixed=fixed)
    g = rng.normal(size=dim)
    pairs = np.array([[i, (i + 1) % n] for i in range(n)] + [[1, 7], [2, 9]])
    ks = rng.uniform(10, 50, len(pairs))
    kd = rng.uniform(0.1, 1.0, len(pairs))
    rest = rng.uniform(0.2, 1.0, len(pairs))
    s.add_force(pv.Gravity(g))
    s.add_force(pv.ViscousDrag(0.3))
    s.add_force(pv.DampedSprings(pairs, stiffness=ks, damping=kd, rest_lengths=rest))
    s.add_force(pv.ForceField(lambda x, v, t: -0.5 * x * np.cos(t) + 0.1 * v[:, ::-1]))
    s.time = 0.3
    return s, dict(g=g, pairs=pairs, ks=ks, kd=kd, rest=rest, m=m, fixed=fixed, drag=0.3)


def numpy_forces(x, v, t, p) -> np.ndarray:
    """Independent numpy evaluation of the forces of :func:`random_scene`."""
    f = p["m"][:, None] * p["g"] - p["drag"] * v
    a, b = p["pairs"][:, 0], p["pairs"][:, 1]
    for s, (i, j) in enumerate(zip(a, b, strict=True)):
        dx = x[i] - x[j]
        dv = v[i] - v[j]
        length = np.linalg.norm(dx)
        fa = -(p["ks"][s] * (length - p["rest"][s]) + p["kd"][s] * dv @ dx / length) * dx / length
        f[i] += fa
        f[j] -= fa
    f += -0.5 * x * np.cos(t) + 0.1 * v[:, ::-1]
    return f


@pytest.mark.parametrize("dim", [2, 3])
def test_derivative_is_v_and_f_over_m(dim):
    s, p = random_scene(dim)
    x0, v0 = s.positions.copy(), s.velocities.copy()
    v0[p["fixed"]] = 0.0  # fixed particles are stored at rest
    f = numpy_forces(x0, v0, 0.3, p)
    d = s.derivative().reshape(2, dim, s.n)
    free = ~p["fixed"]
    np.testing.assert_allclose(d[0].T[free], v0[free], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(d[1].T[free], (f / p["m"][:, None])[free], rtol=1e-11, atol=1e-11)
    assert np.all(d[0].T[p["fixed"]] == 0.0)
    assert np.all(d[1].T[p["fixed"]] == 0.0)
    # derivative() leaves the force accumulator with the total force (Witkin's derivEval)
    np.testing.assert_allclose(s.force_accumulator, f, rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("dim", [2, 3])
def test_set_state_get_state_is_a_noop(dim):
    s, _ = random_scene(dim)
    before = s.get_state()
    d_before = s.derivative()
    s.set_state(s.get_state())
    assert np.array_equal(s.get_state(), before)
    assert np.array_equal(s.derivative(), d_before)
    # get_state is a copy: changing it does not touch the system
    y = s.get_state()
    y[:] = 7.0
    assert np.array_equal(s.get_state(), before)


def test_state_layout_and_views():
    s = pv.ParticleSystem(dim=3)
    x = np.arange(12.0).reshape(4, 3)
    v = -np.arange(12.0).reshape(4, 3)
    s.add_particles(x, v)
    assert s.positions.shape == (4, 3) and s.velocities.shape == (4, 3)
    y = s.get_state()
    assert y.shape == (s.state_size(),) == (24,)
    # [x, v], coordinate-major: all x coordinates, then y, then z; then the velocities
    np.testing.assert_array_equal(y, np.concatenate([x.T.ravel(), v.T.ravel()]))
    # positions/velocities are views: writes go to the state
    s.positions[2, 1] = 100.0
    s.velocities[3] = [1.0, 2.0, 3.0]
    y = s.get_state().reshape(2, 3, 4)
    assert y[0, 1, 2] == 100.0
    np.testing.assert_array_equal(y[1, :, 3], [1.0, 2.0, 3.0])
    # set_state moves the views
    s.set_state(np.zeros(24))
    assert np.all(s.positions == 0.0) and np.all(s.velocities == 0.0)
    with pytest.raises(ValueError, match="state"):
        s.set_state(np.zeros(23))
    with pytest.raises(ValueError):
        s.masses[0] = 3.0  # read-only view


@pytest.mark.parametrize("dim", [2, 3])
def test_eval_derivative_fast_path_equals_derivative(dim):
    s, _ = random_scene(dim, n=40, seed=3)
    ref = s.derivative().reshape(2, dim, s.n)
    out = s.new_buffer()
    s.eval_derivative(s._y, s.time, out)
    np.testing.assert_allclose(out[:, :, : s.n], ref, rtol=1e-12, atol=1e-12)


def test_eval_derivative_folded_only_scene():
    """Only gravity and drag: the fast path folds them into coefficients (no accumulating forces)."""
    s = pv.ParticleSystem(dim=2)
    s.add_particles([[0.0, 1.0], [1.0, 2.0], [3.0, 4.0]], [[1.0, 0.0], [0.0, -2.0], [5.0, 5.0]],
                    masses=[1.0, 2.0, 4.0], fixed=np.array([False, False, True]))
    s.add_force(pv.Gravity((0.0, -9.81)))
    s.add_force(pv.Gravity((1.0, 0.0)))
    s.add_force(pv.ViscousDrag(0.5))
    s.add_force(pv.ViscousDrag(0.25))
    out = s.new_buffer()
    s.eval_derivative(s._y, 0.0, out)
    v = s.velocities
    m = np.array([1.0, 2.0, 4.0])
    expect_a = np.array([1.0, -9.81]) - 0.75 * v / m[:, None]
    expect_a[2] = 0.0
    np.testing.assert_allclose(out[1, :, :3].T, expect_a, rtol=1e-14)
    np.testing.assert_allclose(s.derivative().reshape(2, 2, 3), out[:, :, :3], rtol=1e-14)


def test_fixed_particles_never_move_under_every_integrator():
    for name in pv.INTEGRATORS:
        s = pv.ParticleSystem(dim=3)
        s.add_particles([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 0.0, -0.5]], [[1.0, 1.0, 1.0]] * 3,
                        fixed=np.array([True, False, True]))
        s.add_force(pv.Gravity())
        s.add_force(pv.DampedSprings([[0, 1], [1, 2]], 50.0, 0.5))
        s.add_force(pv.ForceField(lambda x, v, t: np.ones_like(x)))
        s.add_collider(pv.Plane())  # the third (fixed) particle is below the floor: it must stay there
        sim = pv.Simulation(s, name, dt=1e-3)
        sim.run(steps=50)
        np.testing.assert_array_equal(s.positions[[0, 2]], [[0.0, 0.0, 1.0], [0.0, 0.0, -0.5]], err_msg=name)
        assert np.all(s.velocities[[0, 2]] == 0.0), name
        assert not np.allclose(s.positions[1], [1.0, 0.0, 1.0]), name


KERNEL_MASK_XFAIL = pytest.mark.xfail(
    strict=True, reason="kernels multiply by the free mask (0 * inf = NaN) instead of selecting")


@pytest.mark.parametrize("name", [
    "implicit_euler",
    *[pytest.param(n)
      for n in ["euler", "symplectic_euler", "midpoint", "rk4", "verlet", "rk23", "rk45"]],
])
def test_fixed_particles_ignore_non_finite_forces(name):
    """An inverse-square attractor pinned at its own singularity: its force is inf, but it is fixed."""
    def field(x, v, t):
        r = x - x[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            return -r / np.sum(r * r, axis=1, keepdims=True) ** 1.5

    s = pv.ParticleSystem(dim=3)
    s.add_particles([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
                    fixed=np.array([True, False]))
    s.add_force(pv.ForceField(field, depends_on_velocity=False))
    d = s.derivative().reshape(2, 3, 2)
    assert np.all(d[:, :, 0] == 0.0)
    np.testing.assert_allclose(d[1, :, 1], [-1.0, 0.0, 0.0])
    with np.errstate(invalid="ignore"):
        pv.Simulation(s, name, dt=1e-3).run(steps=100)
    assert np.all(np.isfinite(s.get_state()))
    np.testing.assert_allclose(np.linalg.norm(s.positions[1]), 1.0, atol=1e-3)  # a circular orbit


def test_capacity_growth_keeps_data():
    s = pv.ParticleSystem(dim=3, capacity=2)
    rng = np.random.default_rng(1)
    xs, vs, ms, fx = [], [], [], []
    for k in range(1, 30):
        x, v = rng.normal(size=(k, 3)), rng.normal(size=(k, 3))
        m = rng.uniform(0.1, 3.0, k)
        f = rng.random(k) < 0.3
        idx = s.add_particles(x, v, masses=m, fixed=f)
        assert np.array_equal(idx, np.arange(sum(len(a) for a in xs), s.n))
        xs.append(x), vs.append(np.where(f[:, None], 0.0, v)), ms.append(m), fx.append(f)
    assert s.capacity >= s.n == sum(range(1, 30))
    np.testing.assert_array_equal(s.positions, np.concatenate(xs))
    np.testing.assert_array_equal(s.velocities, np.concatenate(vs))
    np.testing.assert_array_equal(s.masses, np.concatenate(ms))
    np.testing.assert_array_equal(s.fixed, np.concatenate(fx))


def test_remove_particles_keeps_order_and_remaps_springs():
    s = pv.ParticleSystem(dim=2)
    x = np.stack([np.arange(8.0), np.zeros(8)], axis=1)
    s.add_particles(x, masses=np.arange(1.0, 9.0))
    pairs = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 7], [0, 7], [2, 6]])
    ks = np.arange(1.0, 10.0)
    springs = s.add_force(pv.DampedSprings(pairs, stiffness=ks, damping=0.0))
    rest_before = springs.rest.copy()
    mouse = s.add_force(pv.MouseSpring())
    mouse.grab(6, (6.0, 1.0))
    s.remove_particles([3, 1])
    keep = np.array([0, 2, 4, 5, 6, 7])
    np.testing.assert_array_equal(s.positions, x[keep])
    np.testing.assert_array_equal(s.masses, np.arange(1.0, 9.0)[keep])
    old_to_new = {old: new for new, old in enumerate(keep)}
    expect = [(old_to_new[a], old_to_new[b], k, r)
              for (a, b), k, r in zip(pairs, ks, rest_before, strict=True)
              if a in old_to_new and b in old_to_new]
    np.testing.assert_array_equal(springs.pairs, [(a, b) for a, b, _, _ in expect])
    np.testing.assert_array_equal(springs.ks, [k for _, _, k, _ in expect])
    np.testing.assert_array_equal(springs.rest, [r for _, _, _, r in expect])
    assert mouse.grabbed == old_to_new[6]
    # the remapped springs still act on the right particles: compare with a fresh system
    s.positions = s.positions + np.random.default_rng(0).normal(scale=0.1, size=(6, 2))
    fresh = pv.ParticleSystem(dim=2)
    fresh.add_particles(s.positions, masses=s.masses)
    fresh.add_force(pv.DampedSprings([(a, b) for a, b, _, _ in expect], [k for _, _, k, _ in expect], 0.0,
                                     [r for _, _, _, r in expect]))
    s.remove_force(mouse)
    np.testing.assert_allclose(s.derivative(), fresh.derivative(), rtol=1e-14)
    with pytest.raises(ValueError, match="index"):
        s.remove_particles([6])


def test_particles_added_after_springs_get_no_spring_force():
    s = pv.ParticleSystem(dim=3)
    s.add_particles([[0.0, 0, 0], [2.0, 0, 0]])
    s.add_force(pv.DampedSprings([[0, 1]], stiffness=10.0, damping=0.0, rest_lengths=1.0))
    s.add_particles([[5.0, 5, 5]])
    d = s.derivative().reshape(2, 3, 3)
    np.testing.assert_allclose(d[1][:, 0], [10.0, 0, 0])
    np.testing.assert_allclose(d[1][:, 1], [-10.0, 0, 0])
    assert np.all(d[1][:, 2] == 0.0)


def test_energy_momentum_and_centre_of_mass():
    s = pv.ParticleSystem(dim=3)
    x = np.array([[0.0, 0, 1], [1.0, 2, 3]])
    v = np.array([[1.0, 0, 0], [0.0, 2, -1]])
    m = np.array([2.0, 3.0])
    s.add_particles(x, v, masses=m)
    s.add_force(pv.Gravity((0, 0, -10.0)))
    s.add_force(pv.DampedSprings([[0, 1]], stiffness=4.0, damping=1.0, rest_lengths=1.0))
    assert s.kinetic_energy() == pytest.approx(0.5 * 2 * 1 + 0.5 * 3 * 5)
    length = np.linalg.norm(x[1] - x[0])
    assert s.potential_energy() == pytest.approx(10.0 * (2 * 1 + 3 * 3) + 0.5 * 4 * (length - 1) ** 2)
    assert s.total_energy() == pytest.approx(s.kinetic_energy() + s.potential_energy())
    np.testing.assert_allclose(s.momentum(), m @ v)
    np.testing.assert_allclose(s.center_of_mass(), m @ x / m.sum())


def test_set_masses_and_set_fixed():
    s = pv.ParticleSystem(dim=2)
    s.add_particles([[0.0, 0.0], [1.0, 0.0]], [[1.0, 1.0], [2.0, 2.0]])
    s.add_force(pv.ForceField(lambda x, v, t: np.ones_like(x), depends_on_velocity=False))
    s.set_masses([2.0, 4.0])
    np.testing.assert_allclose(s.derivative().reshape(2, 2, 2)[1].T, [[0.5, 0.5], [0.25, 0.25]])
    s.set_fixed([1])
    assert s.fixed.tolist() == [False, True]
    assert np.all(s.velocities[1] == 0.0)
    assert np.all(s.derivative().reshape(2, 2, 2)[:, :, 1] == 0.0)
    s.set_fixed([1], False)
    assert s.fixed.tolist() == [False, False]
    with pytest.raises(ValueError, match="masses"):
        s.set_masses([1.0, -1.0])
    with pytest.raises(ValueError, match="index"):
        s.set_masses([1.0], indices=[2])
    with pytest.raises(ValueError, match="index"):
        s.set_masses([1.0], indices=[-1])
    with pytest.raises(ValueError, match="index"):
        s.set_fixed([2])
    with pytest.raises(ValueError):
        s.fixed[0] = True  # read-only: a silent no-op write would mislead


# ---------------------------------------------------------------------- validation
@pytest.mark.parametrize("dim", [0, 1, 4, 2.0, "3", True, None])
def test_bad_dim(dim):
    with pytest.raises(ValueError, match="dim"):
        pv.ParticleSystem(dim=dim)


@pytest.mark.parametrize("masses", [0.0, -1.0, np.nan, np.inf, [1.0, 0.0], [1.0, np.nan]])
def test_bad_masses(masses):
    s = pv.ParticleSystem(dim=3)
    with pytest.raises(ValueError, match="masses"):
        s.add_particles(np.zeros((2, 3)), masses=masses)
    assert s.n == 0


def test_bad_positions_and_velocities():
    s = pv.ParticleSystem(dim=3)
    with pytest.raises(ValueError, match="positions"):
        s.add_particles([[0.0, np.nan, 0.0]])
    with pytest.raises(ValueError, match="positions"):
        s.add_particles([[0.0, np.inf, 0.0]])
    with pytest.raises(ValueError, match="positions"):
        s.add_particles(np.zeros((2, 2)))  # 2-D points into a 3-D system
    with pytest.raises(ValueError, match="positions"):
        s.add_particles(np.zeros((2, 3, 1)))
    with pytest.raises(TypeError, match="positions"):
        s.add_particles([["a", "b", "c"]])
    with pytest.raises(ValueError, match="velocities"):
        s.add_particles(np.zeros((2, 3)), velocities=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="velocities"):
        s.add_particles(np.zeros((2, 3)), velocities=[[0.0, 0.0, np.nan]] * 2)
    with pytest.raises(ValueError, match="masses"):
        s.add_particles(np.zeros((2, 3)), masses=[1.0, 2.0, 3.0])
    with pytest.raises(TypeError, match="fixed"):
        s.add_particles(np.zeros((2, 3)), fixed=[0, 1])
    with pytest.raises(ValueError, match="lifetime"):
        s.add_particles(np.zeros((2, 3)), lifetime=-1.0)
    with pytest.raises(ValueError, match="lifetime"):
        s.add_particles(np.zeros((2, 3)), lifetime=[1.0, 2.0, 3.0])
    assert s.n == 0
    # a single point is accepted
    assert s.add_particles((1.0, 2.0, 3.0)).tolist() == [0]


def test_positions_setter_validates():
    s = pv.ParticleSystem(dim=2)
    s.add_particles(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="positions"):
        s.positions = np.zeros((2, 2))
    with pytest.raises(ValueError, match="velocities"):
        s.velocities = np.full((3, 2), np.nan)
    s.positions = np.ones((3, 2))
    assert np.all(s.positions == 1.0)


def test_add_force_and_collider_type_checks():
    s = pv.ParticleSystem(dim=3)
    with pytest.raises(TypeError):
        s.add_force(object())
    with pytest.raises(TypeError):
        s.add_collider(object())


@pytest.mark.parametrize("dim", [2, 3])
def test_frame_state_matches_the_energies_and_packs_float32(dim):
    """One pass for a recorded frame: the same energies as kinetic_energy()/potential_energy() (gravity
    from the mass moment, springs from their own term) and the positions as float32."""
    rng = np.random.default_rng(11)
    n = 1003  # not a multiple of the lane count
    s = pv.ParticleSystem(dim=dim)
    x, v = rng.normal(size=(n, dim)) * 50.0, rng.normal(size=(n, dim))
    s.add_particles(x, v, masses=rng.uniform(0.1, 3, n))
    s.set_fixed([0, 5])
    g = (0.0, -9.81) if dim == 2 else (0.3, 0.0, -9.81)
    s.add_force(pv.Gravity(g))
    s.add_force(pv.Gravity(g))  # two gravity forces: both folded into the moment
    s.add_force(pv.DampedSprings(np.stack([np.arange(0, 100), np.arange(1, 101)], 1), stiffness=30.0))
    out = np.full((n, 3), 7.0, np.float32)
    ke, pe = s.frame_state(out)
    assert ke == pytest.approx(s.kinetic_energy(), rel=1e-13)
    assert pe == pytest.approx(s.potential_energy(), rel=1e-12)
    x = s.positions
    np.testing.assert_array_equal(out[:, :dim], x.astype(np.float32))
    if dim == 2:
        assert not out[:, 2].any()
    # independent truth for the energies
    m = s.masses
    ke_ref = 0.5 * np.sum(m * np.sum(s.velocities**2, axis=1))
    assert ke == pytest.approx(ke_ref, rel=1e-12)


def test_frame_state_casts_like_float32():
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[1e300, -1e300, 0.5]]))
    s._y[0, 2, 0] = np.nan
    out = np.empty((1, 3), np.float32)
    ke, _pe = s.frame_state(out)
    assert out[0, 0] == np.inf and out[0, 1] == -np.inf and np.isnan(out[0, 2]) and ke == 0.0
