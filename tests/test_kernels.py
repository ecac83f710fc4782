"""Compiled kernels against independent numpy reference code, and bit-identical across runs and threads."""

from __future__ import annotations

import numpy as np
import pytest
from _slow import slow_except

import particleviz as pv
from particleviz import kernels
from particleviz.bench.numpy_contact import plane_contact
from particleviz.scenes.cloth import grid_springs

H = 1e-3


@pytest.fixture(autouse=True)
def _serial_after():
    yield
    kernels.set_threads(1)


def rain_system(n: int, seed: int, masses=1.0, fixed_every: int = 0) -> pv.ParticleSystem:
    rng = np.random.default_rng(seed)
    s = pv.ParticleSystem(dim=3, capacity=n)
    x = rng.uniform((-5, -5, -0.02), (5, 5, 0.05), (n, 3))  # many start at or below the ground
    v = rng.normal(0.0, 2.0, (n, 3))
    fixed = np.zeros(n, dtype=bool)
    if fixed_every:
        fixed[::fixed_every] = True
    s.add_particles(x, v, masses=masses, fixed=fixed)
    s.add_force(pv.Gravity((0.3, -0.2, -9.81)))
    s.add_force(pv.ViscousDrag(0.15))
    s.add_collider(pv.Plane((0.0, 0.0, 0.01), (0.1, 0.0, 1.0), restitution=0.4, friction=0.3))
    return s


def numpy_rain_step(x, v, m, fixed, g, k, p, nrm, kr, mu, rest):
    """Reference symplectic Euler with plain numpy, then the point-plane contact of
    :mod:`particleviz.bench.numpy_contact` (written apart from the kernels)."""
    free = ~fixed
    a = g[:, None] - k * v / m
    x0, v0 = x, v
    v = np.where(free, v + H * a, v)
    x = np.where(free, x + H * v, x)
    hit = np.flatnonzero((nrm @ (x - p[:, None]) < 0) & free)
    x, v = x.copy(), v.copy()
    x[:, hit], v[:, hit] = plane_contact(x0[:, hit], v0[:, hit], x[:, hit], v[:, hit], H, p, nrm, kr, mu,
                                         rest)
    return x, v


# per-particle masses slow: a fused variant of their own (~10 s cold); test_fused checks them too
@pytest.mark.parametrize("uniform", slow_except([True], [True, False]))
def test_fused_rain_matches_numpy_reference(uniform):
    n = 3000
    masses = 1.0 if uniform else np.random.default_rng(5).uniform(0.5, 2.0, n)
    s = rain_system(n, seed=2, masses=masses, fixed_every=0 if uniform else 7)
    sim = pv.Simulation(s, "symplectic_euler", H, rest_speed=0.05)
    plane = s.colliders[0]
    x = s.positions.T.copy()
    v = s.velocities.T.copy()
    m = s.masses.copy()
    fixed = s.fixed.copy()
    g = np.array([0.3, -0.2, -9.81])
    for _ in range(200):
        sim.step()
        x, v = numpy_rain_step(x, v, m, fixed, g, 0.15, plane.point, plane.normal, 0.4, 0.3, 0.05)
    assert s.plan().uniform is uniform
    # the reference rounds the kick differently (a = g - k v / m); sliding contact carries that round-off
    # on at ~1e-12 m a step (on the same inputs the two agree to 1e-13: see the test below)
    np.testing.assert_allclose(s.positions.T, x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s.velocities.T, v, rtol=0, atol=1e-11)
    assert np.any(plane.signed_distance(s.positions) < 1e-9)  # contacts really happened


def cloth_system(n: int, seed: int) -> tuple[pv.ParticleSystem, pv.DampedSprings]:
    rng = np.random.default_rng(seed)
    s = pv.ParticleSystem(dim=3, capacity=n * n)
    u = np.arange(n) * 0.05
    gx, gy = np.meshgrid(u, u)
    pos = np.stack([gx.ravel(), gy.ravel(), np.ones(n * n)], axis=1) + rng.normal(0, 0.004, (n * n, 3))
    s.add_particles(pos, rng.normal(0, 0.05, (n * n, 3)), masses=rng.uniform(0.5, 1.5, n * n))
    sp = grid_springs(n, n)
    pairs = np.concatenate([sp["structural"], sp["shear"], sp["bend"]])
    m = len(pairs)
    springs = s.add_force(
        pv.DampedSprings(pairs, stiffness=rng.uniform(50, 150, m), damping=rng.uniform(0.0, 0.5, m))
    )
    s.add_force(pv.Gravity((0, 0, -9.81)))
    s.set_fixed([0, n - 1])
    return s, springs


def numpy_spring_forces(x, v, i, j, ks, kd, rest):
    dx = x[:, i] - x[:, j]
    dv = v[:, i] - v[:, j]
    length = np.linalg.norm(dx, axis=0)
    f = -(ks * (length - rest) + kd * np.einsum("dm,dm->m", dv, dx) / length) / length * dx
    out = np.zeros_like(x)
    for d in range(3):
        out[d] = np.bincount(i, f[d], minlength=x.shape[1]) - np.bincount(j, f[d], minlength=x.shape[1])
    return out


def test_cloth_springs_match_numpy_reference():
    s, springs = cloth_system(20, seed=4)
    sim = pv.Simulation(s, "symplectic_euler", H)
    x, v = s.positions.T.copy(), s.velocities.T.copy()
    m, free = s.masses.copy(), ~s.fixed
    g = np.array([0.0, 0.0, -9.81])
    for _ in range(100):
        sim.step()
        f = numpy_spring_forces(x, v, springs.si, springs.sj, springs.ks, springs.kd, springs.rest)
        v = np.where(free, v + H * (g[:, None] + f / m), v)
        x = np.where(free, x + H * v, x)
    np.testing.assert_allclose(s.positions.T, x, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(s.velocities.T, v, rtol=1e-10, atol=1e-12)


def test_uniform_spring_parameters_take_the_scalar_kernel_and_agree():
    s1, sp1 = cloth_system(12, seed=1)
    sp1.ks = np.full(len(sp1), 80.0)  # per-entry copies are refreshed by the rebuild below
    sp1.kd = np.full(len(sp1), 0.2)
    sp1._rebuild(s1.n)
    assert sp1._uniform_k
    f_fast = np.zeros((3, s1.capacity))
    sp1.accumulate(s1._y[0], s1._y[1], 0.0, f_fast, s1.n, s1)
    ref = numpy_spring_forces(s1.positions.T, s1.velocities.T, sp1.si, sp1.sj, sp1.ks, sp1.kd, sp1.rest)
    np.testing.assert_allclose(f_fast[:, : s1.n], ref, rtol=1e-11, atol=1e-12)


def trajectory(build, integrator: str, steps: int, threads: int) -> np.ndarray:
    kernels.set_threads(threads)
    sim = pv.Simulation(build(), integrator, H)
    for _ in range(steps):
        sim.step()
    return sim.system.get_state()


# slow (their own parallel variants, 4-9 s each cold): the default run keeps
# test_cloth_one_and_two_threads_bit_identical below (the parallel fused pass and spring gather)
@pytest.mark.parametrize("integrator", [pytest.param("symplectic_euler", marks=pytest.mark.slow),
                                        pytest.param("rk4", marks=pytest.mark.slow),
                                        pytest.param("verlet", marks=pytest.mark.slow)])
def test_one_and_two_threads_are_bit_identical(integrator):
    n = kernels.PARALLEL_MIN + 5000  # large enough that the parallel variants really run

    def build():
        s = rain_system(n, seed=9, masses=np.linspace(0.5, 1.5, n), fixed_every=11)
        pairs = np.stack([np.arange(0, n - 1, 2), np.arange(1, n, 2)], axis=1)
        s.add_force(pv.DampedSprings(pairs, stiffness=20.0, damping=0.1))
        return s

    one = trajectory(build, integrator, 20, threads=1)
    again = trajectory(build, integrator, 20, threads=1)
    two = trajectory(build, integrator, 20, threads=2)
    assert np.array_equal(one, again)
    assert np.array_equal(one, two)


def test_cloth_one_and_two_threads_bit_identical():
    def build():
        return cloth_system(160, seed=3)[0]  # 25,600 particles, ~150k springs: parallel gather

    assert np.array_equal(
        trajectory(build, "symplectic_euler", 10, 1), trajectory(build, "symplectic_euler", 10, 2)
    )


@pytest.mark.parametrize("damped, uniform_k", [(True, True), (True, False), (False, False)])
def test_spring_scatter_equals_the_csr_gather_bit_for_bit(damped, uniform_k):
    """One thread takes the serial scatter, more threads the CSR gather: on a random network (pairs in
    no particular order, either end first, shared ends) the two must give the same bits, and both the
    numpy reference to round-off."""
    rng = np.random.default_rng(11)
    n, m = 300, 1500
    pairs = rng.integers(0, n, (m, 2))
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    x = rng.normal(size=(n, 3))
    s = pv.ParticleSystem(capacity=n)
    s.add_particles(x, rng.normal(size=(n, 3)))
    ks = 50.0 if uniform_k else rng.uniform(10.0, 100.0, len(pairs))
    kd = (0.3 if uniform_k else rng.uniform(0.0, 0.5, len(pairs))) if damped else 0.0
    springs = s.add_force(pv.DampedSprings(pairs, stiffness=ks, damping=kd, rest_lengths=0.5))
    X, V = s._y[0], s._y[1]
    springs._rebuild(n)
    assert springs._damped == damped and springs._uniform_k == uniform_k
    assert not springs._by_runs  # no runs to speak of: the scatter and the gather, not the run pass
    scattered = np.full((3, n), np.nan)
    kernels.scatter_spring_forces[(damped, uniform_k)].serial(
        X, V, springs.si, springs.sj, springs._rest, springs.ks, springs.kd, springs._ks0, springs._kd0,
        scattered, n)
    S = np.zeros(len(pairs))
    kernels.spring_scalars[(damped, uniform_k)](X, V, springs.si, springs.sj, springs._rest, springs.ks,
                                                springs.kd, springs._ks0, springs._kd0, S)
    gathered = np.full((3, n), np.nan)
    kernels.gather_spring_scalars[(True,)].serial(X, gathered, springs.csr_ptr, springs._nbr, springs._spr,
                                                  S, n)
    assert np.array_equal(scattered, gathered)
    ref = numpy_spring_forces(s.positions.T, s.velocities.T, springs.si, springs.sj, springs.ks, springs.kd,
                              springs.rest)
    np.testing.assert_allclose(scattered, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def mixed_run_network(rng, side: int = 30) -> np.ndarray:
    """Springs in runs of every kind: a grid cloth's rows, columns, diagonals and bends (runs with
    b = a + o, o > 0), the same stretch reversed (o < 0, a descending tail that is no run), runs of
    2-3 springs, and random singletons sharing their particles."""
    n = side * side
    g = grid_springs(side, side)
    grid = np.concatenate([g["structural"], g["shear"], g["bend"]])
    reversed_ = grid[200:700, ::-1]
    short = np.concatenate([np.stack([np.arange(k, k + 3), np.arange(k, k + 3) + 5], 1)
                            for k in (11, 97, 400)])
    single = rng.integers(0, n, (300, 2))
    pairs = np.concatenate([grid, reversed_, grid[::-1][:300], short, single])
    return pairs[pairs[:, 0] != pairs[:, 1]]


def test_spring_runs_cover_every_spring_once_in_runs_of_consecutive_ends():
    rng = np.random.default_rng(5)
    pairs = mixed_run_network(rng)
    starts, lengths = kernels.spring_runs(pairs[:, 0], pairs[:, 1])
    assert starts[0] == 0 and lengths.sum() == len(pairs)
    assert np.array_equal(starts[1:], np.cumsum(lengths)[:-1])
    for s0, length in zip(starts, lengths, strict=True):
        k = np.arange(length)
        assert np.array_equal(pairs[s0 + k, 0], pairs[s0, 0] + k)
        assert np.array_equal(pairs[s0 + k, 1], pairs[s0, 1] + k)
    # maximal: no run continues into the next one
    ends = starts[1:] - 1
    assert np.all((pairs[starts[1:], 0] != pairs[ends, 0] + 1) | (pairs[starts[1:], 1] != pairs[ends, 1] + 1))


@pytest.mark.parametrize("damped, uniform_k", [(True, True), (True, False), (False, False)])
def test_spring_runs_pass_gives_the_scatters_bits_for_any_blocks_and_threads(damped, uniform_k):
    """The run-by-run pass, whatever the particle blocks (1, 2, 3, 7) and threads, gives the serial
    scatter's bits; added to other forces it gives the CSR gather's (the sum formed first)."""
    rng = np.random.default_rng(12)
    side = 30
    n = side * side
    pairs = mixed_run_network(rng, side)
    s = pv.ParticleSystem(capacity=n)
    s.add_particles(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)))
    ks = 50.0 if uniform_k else rng.uniform(10.0, 100.0, len(pairs))
    kd = (0.3 if uniform_k else rng.uniform(0.0, 0.5, len(pairs))) if damped else 0.0
    springs = s.add_force(pv.DampedSprings(pairs, stiffness=ks, damping=kd, rest_lengths=0.5))
    springs._rebuild(n)
    assert springs._by_runs and springs._damped == damped and springs._uniform_k == uniform_k
    X, V = s._y[0], s._y[1]
    scattered = np.full((3, n), np.nan)
    kernels.scatter_spring_forces[(damped, uniform_k)].serial(
        X, V, springs.si, springs.sj, springs._rest, springs.ks, springs.kd, springs._ks0, springs._kd0,
        scattered, n)
    kernel = kernels.run_spring_forces[(damped, uniform_k)]
    for variant, blocks in [(kernel.serial, 1), (kernel.serial, 3), (kernel.parallel, 2),
                            (kernel.parallel, 7)]:
        kernels.set_threads(2 if variant is kernel.parallel else 1)
        out = np.full((3, n), np.nan)
        variant(X, V, springs.si, springs.sj, springs._rest, springs.ks, springs.kd, springs._ks0,
                springs._kd0, springs._run_starts, springs._run_lengths, out, n, blocks)
        assert np.array_equal(out, scattered), blocks
    S = np.zeros(len(springs))
    kernels.spring_scalars[(damped, uniform_k)](X, V, springs.si, springs.sj, springs._rest, springs.ks,
                                                springs.kd, springs._ks0, springs._kd0, S)
    base = rng.normal(size=(3, n))
    gathered = base.copy()
    kernels.gather_spring_scalars[(False,)].serial(X, gathered, springs.csr_ptr, springs._nbr, springs._spr,
                                                   S, n)
    for threads in (1, 2):
        kernels.set_threads(threads)
        added = base.copy()
        springs.accumulate(X, V, 0.0, added, n, s)
        assert np.array_equal(added, gathered)
    kernels.set_threads(1)
    ref = numpy_spring_forces(s.positions.T, s.velocities.T, springs.si, springs.sj, springs.ks, springs.kd,
                              springs.rest)
    np.testing.assert_allclose(scattered, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def test_set_threads_rejects_zero():
    with pytest.raises(ValueError, match="threads"):
        kernels.set_threads(0)


def test_count_nonfinite_counts_entries():
    Y = np.zeros((2, 3, 10))
    Y[0, 1, 3] = np.nan
    Y[1, 2, 7] = np.inf
    assert kernels.count_nonfinite(Y, 10) == 2
    assert kernels.count_nonfinite(Y, 3) == 0


@pytest.mark.parametrize("dim", [2, 3])
def test_pack_points_f32_matches_numpy_cast(dim):
    rng = np.random.default_rng(4)
    state = rng.normal(size=(2, dim, 517)) * 1e3
    view = state[0, :, :500].T  # the transposed, strided view a frame hands out
    out = np.full((500, 3), 9.0, np.float32)
    kernels.pack_points_f32(view, out)
    np.testing.assert_array_equal(out[:, :dim], view.astype(np.float32))
    assert dim == 3 or not out[:, 2].any()


@pytest.mark.parametrize("mu", [0.0, 0.3, 1.0])
def test_contact_kernel_equals_the_numpy_plane_reference_on_the_same_inputs(mu):
    """One step's end states (collision-free end below a tilted plane): resting, sliding and impacting
    particles, with and without friction, through the kernel and the independent numpy reference."""
    from particleviz.contact import contact_table
    from particleviz.kernels import contact
    from particleviz.records import FusedCollider

    rng = np.random.default_rng(1)
    h, g = 2e-3, np.array([0.3, -0.2, -9.81])
    point, normal = np.array([0.0, 0.0, 0.25]), np.array([0.1, 0.0, 1.0]) / np.hypot(0.1, 1.0)
    k = 3000
    p = rng.uniform(-1, 1, (3, k))
    p -= np.outer(normal, normal @ (p - point[:, None]))  # on the plane ...
    lift = np.where(rng.random(k) < 0.5, 0.0, rng.uniform(-1e-12, 1e-3, k))
    p += np.outer(normal, lift)  # ... or just above (or below, by round-off)
    u = rng.normal(0, 1, (3, k)) * rng.choice([1e-3, 1e-1, 1.0, 5.0], size=k)
    w = u + h * g[:, None]
    x = p + h * w
    idx = np.flatnonzero(normal @ (x - point[:, None]) < 0)
    assert idx.size > k // 3
    rest = 2 * h * 9.81
    xr, vr = plane_contact(p[:, idx], u[:, idx], x[:, idx], w[:, idx], h, point, normal, 0.4, mu, rest)
    codes, table = contact_table([FusedCollider("plane", point, normal, 0.0, 0.4, mu)], 3)
    for c, i in enumerate(idx):
        r = contact.resolve_particle(codes, table, 1, *p[:, i], *u[:, i], *x[:, i], *w[:, i], h, rest)
        np.testing.assert_allclose(r[:3], xr[:, c], rtol=0, atol=1e-13)
        np.testing.assert_allclose(r[3:6], vr[:, c], rtol=0, atol=1e-13)


@pytest.mark.parametrize("kind", ["sphere", "sphere_inside", "box"])
def test_a_start_on_the_surface_takes_the_event_search_result(kind):
    """resolve_particle's short way for one collider and a start on or in its surface (a particle resting
    or sliding on a ball or a box) against the event search it skips: bit for bit for a start in the
    surface; within 1e-6 m for a start on it or within ON_SURFACE (64 ulps) off it, where sustained
    contact leaves a particle and the search finds the surface a few 1e-8 s into the step; impacts
    (faster than rest_speed into it) take the search either way, bit for bit."""
    from particleviz.contact import contact_table
    from particleviz.kernels import contact
    from particleviz.records import FusedCollider

    rng = np.random.default_rng(7)
    h, g, rest = 1e-3, np.array([0.0, 0.0, -9.81]), 2e-3 * 9.81
    if kind == "box":
        item = FusedCollider("box", np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 0.0]), 0.0, 0.5, 0.3)
    else:
        item = FusedCollider(kind, np.array([0.2, -0.1, 0.3]), np.zeros(3), 1.5, 0.5, 0.3)
    codes1, t1 = contact_table([item], 3)
    exact = near = impacts = 0
    for _ in range(3000):
        if kind == "box":
            p = np.array([rng.uniform(-0.9, 0.9), rng.uniform(-0.9, 0.9), 0.0])
        else:
            d = rng.normal(size=3)
            d[2] = abs(d[2])
            p = item.a + 1.5 * d / np.linalg.norm(d)  # on the ball, within round-off
        p = p + rng.choice([0.0, -1e-9, 1e-15, -1e-15, 5e-14]) * (1.0 if kind != "sphere_inside" else -1.0)
        u = rng.normal(0, 0.5, 3)
        phi, *n = contact.surface(codes1[0], t1, 0, *p)
        n = np.array(n)
        u -= (u @ n) * n * rng.choice([1.0, 1.0 - 1e-15, 1.0 + 1e-15])  # along the surface, within round-off
        if rng.random() < 0.2:
            u -= 1.0 * n  # an impact at 1 m/s
        w = u + h * g
        x = p + h * w
        a = contact.resolve_particle(codes1, t1, 1, *p, *u, *x, *w, h, rest)
        b = contact.event_search(codes1, t1, 1, *p, *u, *x, *w, h, rest)
        un = u @ n
        if phi < 0.0 or un < -rest:
            assert a == b, (p, u, a, b)
            exact += 1
            impacts += un < -rest
        else:  # the search finds the surface a few 1e-8 s in: measured up to 2.5e-7 m (container)
            np.testing.assert_allclose(a[:6], b[:6], rtol=0, atol=1e-6)
            near += 1
    assert exact > 500 and near > 500 and impacts > 300, (exact, near, impacts)
