"""N-body gravity: the blocked direct sum and the Barnes-Hut tree against an independent numpy O(N^2) sum,
across thread counts, and against conservation laws."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from _slow import slow_except

import particleviz as pv
from particleviz import kernels
from particleviz.kernels import nbody


@pytest.fixture(autouse=True)
def _serial_after():
    yield
    kernels.set_threads(1)


def numpy_gravity(x: np.ndarray, m: np.ndarray, G: float, eps: float):
    """Independent reference, vectorised numpy: forces ``(N, dim)``, potential energy (sum over i < j),
    and per particle the sum of the magnitudes of its pair forces (the scale of its round-off)."""
    d = x[None, :, :] - x[:, None, :]  # d[i, j] = x_j - x_i
    r2 = (d**2).sum(-1) + eps**2
    np.fill_diagonal(r2, np.inf)
    pair = G * m[:, None] * m[None, :] / r2**1.5
    f = (pair[:, :, None] * d).sum(1)
    scale = (pair * np.sqrt((d**2).sum(-1))).sum(1)
    iu = np.triu_indices(len(m), 1)
    e = -(G * m[:, None] * m[None, :] / np.sqrt(r2))[iu].sum()
    return f, e, scale


def forces(x, m, force: pv.NBodyGravity, threads: int = 1):
    kernels.set_threads(threads)
    s = pv.ParticleSystem(dim=x.shape[1])
    s.add_particles(x, masses=m)
    s.add_force(force)
    s.derivative()
    return s.force_accumulator.copy(), s.potential_energy()


def plummer(n: int, dim: int, seed: int):
    """A Plummer sphere (disc in 2-D) of total mass 1: a centrally concentrated cluster, as galaxies are."""
    rng = np.random.default_rng(seed)
    r = 1.0 / np.sqrt(rng.uniform(0.01, 1.0, n) ** (-2.0 / 3.0) - 1.0)
    u = rng.normal(size=(n, dim))
    x = u / np.linalg.norm(u, axis=1, keepdims=True) * r[:, None]
    return x, np.full(n, 1.0 / n) * rng.uniform(0.5, 1.5, n)


def relative_errors(f, f_ref):
    return np.linalg.norm(f - f_ref, axis=1) / np.linalg.norm(f_ref, axis=1)


# 2-D slow here and below: the 2-D sums and tree are compiles of their own (~15-25 s cold)
@pytest.mark.parametrize("dim", slow_except([3], [2, 3]))
@pytest.mark.parametrize("softening", [0.05, 0.0])  # the float32-seeded path, and the exact one
def test_direct_equals_numpy(dim, softening):
    rng = np.random.default_rng(dim)
    n = 203  # not a multiple of the 16 lanes
    x, m = rng.normal(size=(n, dim)), rng.uniform(0.1, 2.0, n)
    f, e = forces(x, m, pv.NBodyGravity(G=0.7, softening=softening))
    f_ref, e_ref, scale = numpy_gravity(x, m, 0.7, softening)
    assert np.max(np.linalg.norm(f - f_ref, axis=1) / scale) < 1e-13
    assert np.max(relative_errors(f, f_ref)) < 1e-12
    assert e == pytest.approx(e_ref, rel=1e-12)
    # Newton's third law: the forces sum to zero up to round-off of their sizes
    assert np.linalg.norm(f.sum(0)) < 1e-13 * scale.sum()


def test_direct_keeps_double_precision_at_astronomical_scales():
    """Solar-system units: r^2 ~ 1e23 m^2 is fine for the float32 seed; 1e40 m^2 is not, and is summed
    exactly."""
    rng = np.random.default_rng(3)
    for size, softening in ((3e11, 1e7), (3e20, 1e13)):
        x, m = rng.normal(size=(40, 3)) * size, rng.uniform(1e29, 2e30, 40)
        f, e = forces(x, m, pv.NBodyGravity(G=6.674e-11, softening=softening))
        f_ref, e_ref, _ = numpy_gravity(x, m, 6.674e-11, softening)
        assert np.max(relative_errors(f, f_ref)) < 1e-12
        assert e == pytest.approx(e_ref, rel=1e-12)
    assert nbody.newton_safe(1e14, 1e24) and not nbody.newton_safe(1e26, 1e42)
    assert not nbody.newton_safe(0.0, 1.0)


# slow: the parallel variants compile for these alone (the tree's ~23 s cold); test_kernels keeps a
# thread test in the test line
@pytest.mark.parametrize("method", [pytest.param("direct", marks=pytest.mark.slow),
                                    pytest.param("barnes_hut", marks=pytest.mark.slow)])
def test_one_and_two_threads_are_bit_identical(method):
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.fail("this check needs numba to see at least 2 cores")
    x, m = plummer(1500, 3, seed=4)
    f1, e1 = forces(x, m, pv.NBodyGravity(method=method), threads=1)
    f2, e2 = forces(x, m, pv.NBodyGravity(method=method), threads=2)
    assert np.array_equal(f1, f2) and e1 == e2
    variants = nbody.direct_sums if method == "direct" else nbody.tree_walk
    assert (True, True) in variants._compiled  # the parallel variant really ran


# 2-D slow: its tree kernels are a compile of their own (~25 s cold)
@pytest.mark.parametrize("dim", slow_except([3], [2, 3]))
def test_tree_error_falls_with_theta_and_stays_within_bound(dim):
    x, m = plummer(3000, dim, seed=5)
    f_ref, e_ref, _ = numpy_gravity(x, m, 1.0, 0.01)
    medians, p99s = [], []
    for theta in (0.8, 0.5, 0.3):
        f, e = forces(x, m, pv.NBodyGravity(softening=0.01, method="barnes_hut", theta=theta))
        err = relative_errors(f, f_ref)
        medians.append(np.median(err))
        p99s.append(np.percentile(err, 99))
        assert e == pytest.approx(e_ref, rel=0.05 * theta**2)
    assert medians[0] > medians[1] > medians[2] and p99s[0] > p99s[1] > p99s[2]
    # Bound at theta = 0.5. An accepted cell's monopole error relative to its own pull is of the order of
    # its quadrupole term, ~(s sqrt(dim)/2 / d)^2 with d > s/theta: <= 0.19 (3-D), 0.125 (2-D). Far cells
    # are a small part of the force and their errors partly cancel; on this cluster the 99th percentile
    # measured 3.8e-3 (3-D) and 2.7e-2 (2-D), the median 3.8e-4 and 4.4e-3. The bounds are ~2-3x those
    # (the data are seeded, so they catch a worse criterion or a wrong centre of mass, not noise).
    assert p99s[1] < (1e-2 if dim == 3 else 6e-2)
    assert medians[1] < (1.5e-3 if dim == 3 else 1e-2)


@pytest.mark.parametrize("dim", slow_except([3], [2, 3]))
def test_tree_with_tiny_theta_is_the_direct_sum(dim):
    x, m = plummer(700, dim, seed=6)
    x[:40] = x[0]  # 40 coincident bodies: more than a leaf holds in the finest cell
    f, e = forces(x, m, pv.NBodyGravity(softening=0.02, method="barnes_hut", theta=1e-6))
    f_ref, e_ref, scale = numpy_gravity(x, m, 1.0, 0.02)
    assert np.max(np.linalg.norm(f - f_ref, axis=1) / scale) < 1e-13
    assert e == pytest.approx(e_ref, rel=1e-12)


def test_direct_momentum_is_conserved_over_a_run():
    x, m = plummer(300, 3, seed=7)
    rng = np.random.default_rng(7)
    s = pv.ParticleSystem(dim=3)
    s.add_particles(x, rng.normal(size=x.shape) * 0.3, masses=m)
    s.add_force(pv.NBodyGravity(softening=0.05))
    p0 = s.momentum()
    pv.Simulation(s, "verlet", dt=1e-3).run(steps=200)
    np.testing.assert_allclose(s.momentum(), p0, atol=1e-14)


@pytest.mark.parametrize("method", ["direct", "barnes_hut"])
def test_kepler_orbit_conserves_energy(method):
    """Two bodies on an e = 0.5 ellipse (G M = 1, a = 1, period 2 pi): over two periods velocity Verlet
    keeps the energy to O(dt^2) and returns the light body to its start (no softening)."""
    M, m, a, e = 1.0, 1e-3, 1.0, 0.5
    r_p = a * (1 - e)
    mu = M + m
    v_p = np.sqrt(mu * (1 + e) / r_p)  # relative speed at pericentre (vis-viva, G = 1)
    x = np.array([[-m / mu * r_p, 0.0], [M / mu * r_p, 0.0]])
    v = np.array([[0.0, -m / mu * v_p], [0.0, M / mu * v_p]])
    s = pv.ParticleSystem(dim=2)
    s.add_particles(x, v, masses=[M, m])
    s.add_force(pv.NBodyGravity(G=1.0, softening=0.0, method=method))
    e0 = s.total_energy()
    assert e0 == pytest.approx(-M * m / (2 * a), rel=1e-12)
    period = 2 * np.pi * np.sqrt(a**3 / mu)
    steps = 4000
    energies = []
    sim = pv.Simulation(s, "verlet", dt=2 * period / steps)
    for _ in range(steps // 100):
        sim.run(steps=100)
        energies.append(s.total_energy())
    assert np.max(np.abs(np.array(energies) / e0 - 1)) < 2e-4
    np.testing.assert_allclose(s.positions[1], x[1], atol=2e-3)


def test_auto_switches_to_the_tree_at_the_measured_crossover():
    g = pv.NBodyGravity(method="auto")
    assert not g.uses_tree(g.AUTO_TREE_N - 1) and g.uses_tree(g.AUTO_TREE_N)
    assert pv.NBodyGravity().method == "direct" and not pv.NBodyGravity().uses_tree(10**6)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="method must be one of direct, barnes_hut, auto"):
        pv.NBodyGravity(method="fmm")
    with pytest.raises(ValueError, match="method"):
        pv.NBodyGravity(method=None)
    with pytest.raises(ValueError, match="theta must be > 0"):
        pv.NBodyGravity(method="barnes_hut", theta=0.0)
    with pytest.raises(ValueError, match=r"theta must be in \(0, 1\]"):
        pv.NBodyGravity(theta=1.5)
    with pytest.raises(TypeError, match="theta"):
        pv.NBodyGravity(theta="0.5")
    with pytest.raises(ValueError, match="theta must be finite"):
        pv.NBodyGravity(theta=np.nan)


def test_galaxy_scene_runs_with_the_tree():
    from particleviz.scenes import galaxy

    sims = [galaxy.build(stars=150, method=method, theta=0.3) for method in ("direct", "barnes_hut")]
    for sim in sims:
        sim.run(steps=20)
    x_direct, x_tree = (sim.system.positions for sim in sims)
    assert sims[1].system.n == 302
    # the two cores dominate: 20 steps of the tree at theta = 0.3 stay within 1e-4 m of the direct run
    assert np.max(np.abs(x_tree - x_direct)) < 1e-4
    with pytest.raises(ValueError, match="stars"):
        galaxy.build(stars=0)


def test_bench_nbody_prints_both_tables(capsys):
    from particleviz.bench import main

    assert main(["nbody", "--sizes", "400", "--direct-sizes", "200", "--thetas", "0.5", "--threads", "1",
                 "--repeats", "1", "--min-time", "0", "--no-run", "--no-asm"]) == 0
    out = capsys.readouterr().out
    assert "| 200 | 1 |" in out and "| 400 | 1 | barnes_hut | 0.5 |" in out


@pytest.mark.slow  # ~7 s of timing the sums at several sizes
def test_the_sums_vectorise():
    """The inner loops compile to packed instructions on whatever vector width this CPU has (AVX2 or
    AVX-512; the machines here have had both): the float32 seed's square roots and divides cover at least
    the kernel's lanes, float64 fused multiply-adds are packed, and no scalar square root or divide."""
    from particleviz.bench.nbody import packed_instructions

    for name, ops in packed_instructions().items():
        assert ops["vsqrtps lanes"] >= nbody.LANES and ops["vdivps lanes"] >= nbody.LANES, (name, ops)
        assert ops["vfmadd/vfnmadd...pd ymm/zmm"] > 0 and ops["scalar vsqrtsd/vdivsd"] == 0, (name, ops)
