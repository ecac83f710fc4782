"""Emitters: rates with fractional accumulation, lifetimes, caps, seeds, amortised growth, samplers."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

import particleviz as pv


def emitting(rate, dt, lifetime=100.0, dim=3, integrator="symplectic_euler", **kw):
    s = pv.ParticleSystem(dim=dim)
    em = pv.Emitter(rate=rate, position=np.zeros(dim), lifetime=lifetime, **kw)
    sim = pv.Simulation(s, integrator, dt=dt, emitters=[em])
    return s, em, sim


@pytest.mark.parametrize("rate, dt", [(3.0, 0.1), (7.3, 1 / 64), (1000.0, 1e-3), (0.25, 0.3), (60.0, 1 / 60)])
def test_rate_gives_expected_count_with_fractional_accumulation(rate, dt):
    s, em, sim = emitting(rate, dt)
    for k in range(1, 201):
        sim.step()
        expected = math.floor(rate * k * dt + 1e-9)  # particles born by the end of step k
        assert s.n == em.emitted == expected, (k, s.n, expected)


def test_lifetimes_remove_particles_at_the_right_time():
    dt = 1 / 64  # exact in binary: times are exact
    s, em, sim = emitting(rate=64.0, dt=dt, lifetime=0.25)  # one particle per step, each lives 16 steps
    for k in range(1, 100):
        sim.step()
        # born at the start of steps 1..k at t = (j - 1) dt, removed once t >= birth + 0.25
        born = np.arange(1, k + 1)
        alive = np.count_nonzero((born - 1) * dt + 0.25 > k * dt)
        assert s.n == alive, (k, s.n, alive)
    assert s.n == 15  # a 16-step life: born at the start of step j, removed at the end of step j + 15


def test_lifetime_range_is_respected():
    clock = {}
    # tag each particle with its birth time as its x velocity, to follow it through the compaction
    em = pv.Emitter(rate=200.0, position=(0.0, 0.0, 0.0), lifetime=(0.1, 0.3), seed=4,
                    velocity=lambda rng, k: np.tile([clock["sim"].system.time, 0.0, 0.0], (k, 1)))
    s = pv.ParticleSystem(dim=3)
    sim = clock["sim"] = pv.Simulation(s, "euler", dt=0.01, emitters=[em])
    ages_at_death = []
    prev = Counter()
    for _ in range(100):
        sim.step()
        now = Counter(s.velocities[:, 0].tolist())
        ages_at_death += [s.time - b for b, c in (prev - now).items() for _ in range(c)]
        prev = now
    ages = np.array(ages_at_death)
    assert len(ages) > 100
    assert ages.min() >= 0.1 - 1e-9 and ages.max() <= 0.3 + 0.01 + 1e-9
    assert ages.max() - ages.min() > 0.15  # really spread over the range


def test_max_particles_respected():
    s, em, sim = emitting(rate=1000.0, dt=0.01, lifetime=0.5, max_particles=25)
    counts = []
    for _ in range(200):
        sim.step()
        counts.append(s.n)
    assert max(counts) == 25
    assert counts[0] == 10 and counts[2] == 25
    # once the first batch expires (t = 0.5) the emitter refills up to the cap
    assert min(counts[60:]) >= 10


def test_max_particles_counts_only_this_emitters_particles():
    s = pv.ParticleSystem(dim=2)
    a = pv.Emitter(rate=100.0, position=(0.0, 0.0), lifetime=10.0, max_particles=5, seed=1)
    b = pv.Emitter(rate=100.0, position=(1.0, 0.0), lifetime=10.0, max_particles=7, seed=2)
    sim = pv.Simulation(s, "rk4", dt=0.01, emitters=[a, b])
    sim.run(steps=100)
    assert a.emitted == 5 and b.emitted == 7
    assert s.n == 12
    assert np.count_nonzero(s.positions[:, 0] == 0.0) == 5


def run_fountain(seed, steps=300):
    s = pv.ParticleSystem(dim=3)
    s.add_force(pv.Gravity())
    s.add_force(pv.ViscousDrag(0.01))
    s.add_collider(pv.Plane(restitution=0.4))
    em = pv.Emitter(rate=500.0, position=pv.uniform_disc((0.0, 0.0, 0.1), 0.2),
                    velocity=pv.cone((0.0, 0.0, 1.0), 5.0, 20.0, 0.1), lifetime=(0.2, 0.6), seed=seed)
    sim = pv.Simulation(s, "symplectic_euler", dt=2e-3, emitters=[em])
    sim.run(steps=steps)
    return s.get_state(), s.masses.copy()


def test_same_seed_is_bit_identical_and_different_seed_is_not():
    a, ma = run_fountain(7)
    b, mb = run_fountain(7)
    c, _ = run_fountain(8)
    assert a.size > 100
    assert np.array_equal(a, b) and np.array_equal(ma, mb)
    assert a.size != c.size or not np.array_equal(a, c)


def test_capacity_grows_amortised():
    s = pv.ParticleSystem(dim=3, capacity=4)
    em = pv.Emitter(rate=20000.0, position=(0.0, 0.0, 0.0), lifetime=1000.0)
    sim = pv.Simulation(s, "rk4", dt=1e-3, emitters=[em])  # 20 particles per step
    reallocations = 0
    integrator_reallocations = 0
    cap, buf = s.capacity, None
    for _ in range(1000):
        sim.step()
        if s.capacity != cap:
            reallocations += 1
            cap = s.capacity
        if sim.integrator._bufs[0] is not buf:
            integrator_reallocations += 1
            buf = sim.integrator._bufs[0]
    n = s.n
    assert n == 20000
    bound = math.ceil(math.log2(n / 4)) + 1
    assert reallocations <= bound, reallocations
    assert integrator_reallocations <= bound + 1
    assert s.capacity < 4 * n


def test_emitted_particles_get_sampled_state():
    s = pv.ParticleSystem(dim=3)
    em = pv.Emitter(rate=1000.0, position=pv.uniform_box((1.0, 2.0, 3.0), (2.0, 3.0, 4.0)),
                    velocity=pv.cone((0.0, 1.0, 0.0), 4.0, 10.0), lifetime=5.0, mass=0.3, seed=3)
    em.update(s, 1.0)
    assert s.n == 1000
    assert np.all((s.positions >= [1.0, 2.0, 3.0]) & (s.positions <= [2.0, 3.0, 4.0]))
    speed = np.linalg.norm(s.velocities, axis=1)
    np.testing.assert_allclose(speed, 4.0)
    angle = np.degrees(np.arccos(s.velocities[:, 1] / speed))
    assert angle.max() <= 10.0 + 1e-9 and angle.max() > 8.0
    np.testing.assert_array_equal(s.masses, 0.3)


def test_samplers():
    rng = np.random.default_rng(0)
    p = pv.point((1.0, 2.0))(rng, 3)
    np.testing.assert_array_equal(p, [[1.0, 2.0]] * 3)
    d = pv.uniform_disc((0.0, 0.0, 1.0), 2.0, normal=(1.0, 1.0, 0.0))(rng, 2000)
    nrm = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    np.testing.assert_allclose((d - [0.0, 0.0, 1.0]) @ nrm, 0.0, atol=1e-12)  # in the disc's plane
    r = np.linalg.norm(d - [0.0, 0.0, 1.0], axis=1)
    assert r.max() <= 2.0 and r.max() > 1.95
    assert np.mean(r < 2.0 / np.sqrt(2)) == pytest.approx(0.5, abs=0.05)  # uniform by area
    v2 = pv.cone((1.0, 0.0), 3.0, 30.0, speed_jitter=0.1)(rng, 1000)
    speed = np.linalg.norm(v2, axis=1)
    assert speed.min() >= 2.7 - 1e-12 and speed.max() <= 3.3 + 1e-12
    assert np.degrees(np.abs(np.arctan2(v2[:, 1], v2[:, 0]))).max() <= 30.0 + 1e-9


def test_emitters_work_in_2d():
    s = pv.ParticleSystem(dim=2)
    em = pv.Emitter(rate=50.0, position=(0.0, 1.0), velocity=pv.cone((0.0, 1.0), 2.0, 45.0), lifetime=0.5)
    s.add_force(pv.Gravity((0.0, -9.81)))
    sim = pv.Simulation(s, "verlet", dt=0.01, emitters=[em])
    sim.run(steps=100)
    assert s.n == 25
    assert np.all(np.isfinite(s.positions))


def test_emitter_validation():
    with pytest.raises(ValueError, match="rate"):
        pv.Emitter(rate=-1.0, position=(0, 0, 0))
    with pytest.raises(ValueError, match="lifetime"):
        pv.Emitter(rate=1.0, position=(0, 0, 0), lifetime=0.0)
    with pytest.raises(ValueError, match="lifetime"):
        pv.Emitter(rate=1.0, position=(0, 0, 0), lifetime=(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="mass"):
        pv.Emitter(rate=1.0, position=(0, 0, 0), mass=0.0)
    with pytest.raises(ValueError, match="max_particles"):
        pv.Emitter(rate=1.0, position=(0, 0, 0), max_particles=-3)
    s = pv.ParticleSystem(dim=2)
    em = pv.Emitter(rate=10.0, position=(0.0, 0.0, 0.0))  # 3-D emitter into a 2-D system
    with pytest.raises(ValueError, match="Emitter position.*2-D"):
        em.update(s, 1.0)
    with pytest.raises(ValueError, match="Emitter position.*2-D"):  # found at construction, not at a step
        pv.Simulation(s, dt=0.01, emitters=[em])


@pytest.mark.parametrize("integrator", list(pv.INTEGRATORS))
def test_a_scene_that_starts_empty_runs_under_every_integrator(integrator):
    s = pv.ParticleSystem(dim=3)
    s.add_force(pv.Gravity())
    s.add_collider(pv.Plane(restitution=0.2))
    s.add_collider(pv.Sphere((0.0, 0.0, 1.0), 0.5))
    em = pv.Emitter(rate=128.0, position=pv.uniform_box((-1, -1, 2), (1, 1, 3)), lifetime=0.5, seed=1)
    sim = pv.Simulation(s, integrator, dt=1 / 128, emitters=[em])  # one per step, each lives 64 steps
    sim.run(steps=100)
    assert s.n == 63 and em.emitted == 100
    assert np.all(s.positions[:, 2] >= -1e-12)
