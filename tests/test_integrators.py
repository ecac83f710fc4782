"""Integrators: convergence order against analytic solutions, energy behaviour, stability limits."""

from __future__ import annotations

import numpy as np
import pytest
from _slow import slow_except

import particleviz as pv

G3 = np.array([0.0, 0.0, -9.81])


# ---------------------------------------------------------------------- problems with exact solutions
def projectile(dim: int, m: float = 2.0, k: float = 1.5) -> pv.ParticleSystem:
    """One particle under gravity and linear drag: m v' = m g - k v."""
    s = pv.ParticleSystem(dim=dim)
    s.add_particles(np.array([0.5, -1.0, 2.0])[:dim], np.array([3.0, 1.0, 5.0])[:dim], masses=m)
    s.add_force(pv.Gravity(G3[-dim:] if dim == 3 else np.array([0.0, -9.81])))
    s.add_force(pv.ViscousDrag(k))
    return s


def projectile_exact(t, x0, v0, g, m, k):
    """v = v_inf + (v0 - v_inf) e^{-kt/m}, x = x0 + v_inf t + (v0 - v_inf) (m/k) (1 - e^{-kt/m}).

    v_inf = m g / k is the terminal velocity.
    """
    v_inf = m * g / k
    e = np.exp(-k * t / m)
    return x0 + v_inf * t + (v0 - v_inf) * (m / k) * (1.0 - e), v_inf + (v0 - v_inf) * e


def oscillator(dim: int = 3, ks: float = 4.0, m: float = 1.0, drag: float = 0.0, kd: float = 0.0,
               x0=None, v0=None) -> pv.ParticleSystem:
    """A particle on a zero-rest-length spring to a fixed anchor at the origin: m x'' = -ks x (- c x')."""
    s = pv.ParticleSystem(dim=dim)
    x0 = np.array([1.0, 0.5, -0.3])[:dim] if x0 is None else np.asarray(x0, float)
    v0 = np.array([0.2, -1.0, 0.7])[:dim] if v0 is None else np.asarray(v0, float)
    s.add_particles([np.zeros(dim), x0], [np.zeros(dim), v0], masses=[1.0, m], fixed=np.array([True, False]))
    s.add_force(pv.DampedSprings([[0, 1]], stiffness=ks, damping=kd, rest_lengths=0.0))
    if drag:
        s.add_force(pv.ViscousDrag(drag))
    return s


def oscillator_exact(t, x0, v0, ks, m, c):
    """Underdamped m x'' + c x' + ks x = 0."""
    gamma = c / (2 * m)
    wd = np.sqrt(ks / m - gamma**2)
    a, b = x0, (v0 + gamma * x0) / wd
    e = np.exp(-gamma * t)
    x = e * (a * np.cos(wd * t) + b * np.sin(wd * t))
    v = -gamma * x + e * wd * (-a * np.sin(wd * t) + b * np.cos(wd * t))
    return x, v


def end_error(make, exact, integrator, dt: float, T: float, p: int = -1) -> float:
    s = make()
    x0, v0 = s.positions[p].copy(), s.velocities[p].copy()
    pv.Simulation(s, integrator, dt=dt).run(steps=int(round(T / dt)))
    assert s.time == pytest.approx(T, rel=1e-12)
    x, v = exact(T, x0, v0)
    return max(np.abs(s.positions[p] - x).max(), np.abs(s.velocities[p] - v).max())


def slope(dts, errs) -> float:
    return float(np.polyfit(np.log(dts), np.log(errs), 1)[0])


ORDERS = {"euler": 1, "symplectic_euler": 1, "midpoint": 2, "verlet": 2, "rk4": 4, "implicit_euler": 1}
DTS = {1: [0.04, 0.02, 0.01, 0.005], 2: [0.04, 0.02, 0.01, 0.005], 4: [0.1, 0.05, 0.025, 0.0125]}


@pytest.mark.parametrize("name", list(ORDERS))
# 2-D slow: a compiled-loop variant per integrator (~3-10 s cold each); the 2-D spring below stays
@pytest.mark.parametrize("dim", slow_except([3], [2, 3]))
def test_order_projectile_with_drag(name, dim):
    m, k = 2.0, 1.5
    g = G3 if dim == 3 else np.array([0.0, -9.81])
    dts = DTS[ORDERS[name]]
    errs = [end_error(lambda: projectile(dim, m, k), lambda t, x0, v0: projectile_exact(t, x0, v0, g, m, k),
                      name, dt, 1.0) for dt in dts]
    assert np.all(np.diff(errs) < 0), errs
    assert slope(dts, errs) == pytest.approx(ORDERS[name], abs=0.15), errs


@pytest.mark.parametrize("name", list(ORDERS))
@pytest.mark.parametrize("damped", ["undamped", "drag", "spring_damping"])
def test_order_oscillator(name, damped):
    ks, m = 4.0, 1.0
    if damped == "spring_damping":  # 1-D motion along x: the spring's own damping is exactly -kd v
        def make():
            return oscillator(dim=2, ks=ks, m=m, kd=0.8, x0=[1.0, 0.0], v0=[0.3, 0.0])
    else:
        def make():
            return oscillator(dim=3, ks=ks, m=m, drag=0.8 if damped == "drag" else 0.0)
    c = 0.0 if damped == "undamped" else 0.8
    dts = DTS[ORDERS[name]]
    errs = [end_error(make, lambda t, x0, v0: oscillator_exact(t, x0, v0, ks, m, c), name, dt, 2.0)
            for dt in dts]
    assert np.all(np.diff(errs) < 0), errs
    assert slope(dts, errs) == pytest.approx(ORDERS[name], abs=0.15), errs


@pytest.mark.parametrize("cls", [pv.RK45, pv.RK23])
def test_adaptive_error_follows_tolerance(cls):
    ks, m = 4.0, 1.0
    errs = []
    rtols = [1e-3, 1e-5, 1e-7]
    for rtol in rtols:
        integ = cls(rtol=rtol, atol=1e-12)
        err = end_error(lambda: oscillator(ks=ks, m=m),
                        lambda t, x0, v0: oscillator_exact(t, x0, v0, ks, m, 0.0), integ, 1.0, 4.0)
        errs.append(err)
        assert err < 50 * rtol, (rtol, err)  # |y| ~ 1: the global error tracks the tolerance
        assert integ.accepted >= 4
    assert errs[0] > errs[1] > errs[2]


@pytest.mark.parametrize("name", ["rk45", "rk23"])
def test_adaptive_step_advances_exactly_dt(name):
    m, k = 2.0, 1.5
    s = projectile(3, m, k)
    x0, v0 = s.positions[0].copy(), s.velocities[0].copy()
    integ = pv.make_integrator(name)
    integ.rtol = 1e-9
    for dt in [0.3, 0.01, 0.7, 0.05]:
        t0 = s.time
        integ.step(s, dt)
        assert s.time == t0 + dt
        x, v = projectile_exact(s.time, x0, v0, G3, m, k)
        np.testing.assert_allclose(s.positions[0], x, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(s.velocities[0], v, rtol=1e-6, atol=1e-7)
    # and through the simulation clock
    sim = pv.Simulation(projectile(2), name, dt=0.125)
    sim.run(steps=8)
    assert sim.system.time == 1.0


def test_adaptive_substeps_shrink_with_tolerance():
    counts = []
    for rtol in [1e-4, 1e-8]:
        integ = pv.RK45(rtol=rtol, atol=1e-12)
        pv.Simulation(oscillator(), integ, dt=0.5).run(steps=4)
        counts.append(integ.accepted)
    assert counts[1] > 3 * counts[0]


# ---------------------------------------------------------------------- energy behaviour
def oscillator_energy(s: pv.ParticleSystem) -> float:
    return s.total_energy()


def energies(name, omega_h: float, steps: int, ks: float = 4.0, m: float = 1.0) -> np.ndarray:
    s = oscillator(ks=ks, m=m)
    sim = pv.Simulation(s, name, dt=omega_h / np.sqrt(ks / m))
    e = [s.total_energy()]
    for _ in range(steps):
        sim.step()
        e.append(s.total_energy())
    return np.array(e)


def test_explicit_euler_gains_energy_by_one_plus_wh_squared():
    # forward Euler on x'' = -w^2 x multiplies the energy by exactly 1 + (w h)^2 every step
    e = energies("euler", 0.05, 400)
    np.testing.assert_allclose(e[1:] / e[:-1], 1 + 0.05**2, rtol=1e-10)


def test_midpoint_gains_energy_slowly():
    # |R(i z)|^2 = 1 + z^4 / 4 for the explicit midpoint rule
    e = energies("midpoint", 0.2, 200)
    np.testing.assert_allclose(e[1:] / e[:-1], 1 + 0.2**4 / 4, rtol=1e-10)


def test_implicit_euler_loses_energy():
    # linearised backward Euler is exact backward Euler on a linear spring: energy / (1 + (w h)^2)
    e = energies("implicit_euler", 0.05, 400)
    np.testing.assert_allclose(e[1:] / e[:-1], 1 / (1 + 0.05**2), rtol=1e-7)


@pytest.mark.parametrize("name, omega_h, bound", [("symplectic_euler", 0.1, 0.06), ("verlet", 0.1, 3e-3),
                                                   ("symplectic_euler", 1.0, 1.2), ("verlet", 1.0, 0.4)])
def test_symplectic_methods_keep_energy_bounded(name, omega_h, bound):
    periods = 1000
    steps = int(periods * 2 * np.pi / omega_h)
    e = energies(name, omega_h, steps)
    rel = np.abs(e - e[0]) / e[0]
    assert rel.max() < bound
    # no drift: the error envelope over the last ten periods equals the one over the first ten
    ten = int(10 * 2 * np.pi / omega_h)
    assert rel[-ten:].max() == pytest.approx(rel[:ten].max(), rel=0.05)
    assert abs(e[-ten:].mean() - e[:ten].mean()) / e[0] < 0.05 * bound + 1e-12


# ---------------------------------------------------------------------- stability limits
def amplitude_after(name, omega_h: float, steps: int = 2000, ks: float = 4.0) -> float:
    """Largest |x| reached (inf when the state blew up) on the undamped oscillator."""
    s = oscillator(ks=ks)
    sim = pv.Simulation(s, name, dt=omega_h / np.sqrt(ks))
    amp = 0.0
    try:
        for _ in range(steps):
            sim.step()
            amp = max(amp, float(np.abs(s.positions[1]).max()))
            if amp > 1e12:
                return np.inf
    except pv.StabilityError:
        return np.inf
    return amp


@pytest.mark.parametrize("name, stable, unstable", [("symplectic_euler", 1.95, 2.05), ("verlet", 1.95, 2.05),
                                                     ("rk4", 2.8, 2.9)])
def test_stability_limits(name, stable, unstable):
    assert amplitude_after(name, stable) < 20.0
    assert amplitude_after(name, unstable) == np.inf


def test_rk4_decays_below_its_limit():
    s = oscillator()
    x0 = np.abs(s.positions[1]).max()
    pv.Simulation(s, "rk4", dt=2.8 / 2.0).run(steps=500)
    assert np.abs(s.positions[1]).max() < 1e-3 * x0  # |R(2.8 i)| ~ 0.93


@pytest.mark.parametrize("name", ["euler", "midpoint"])
def test_explicit_euler_and_midpoint_blow_up_undamped(name):
    assert amplitude_after(name, 0.5, steps=5000) == np.inf


def test_implicit_euler_stable_at_huge_steps():
    amp = amplitude_after("implicit_euler", 100.0, steps=200)
    assert amp < 1.5
    s = oscillator(ks=1e4)
    pv.Simulation(s, "implicit_euler", dt=1.0).run(steps=50)
    assert np.all(np.abs(s.positions[1]) < 1e-3)


# ---------------------------------------------------------------------- stiff structures
def cloth(n: int = 5, ks: float = 1e4, kd: float = 1.0, m: float = 0.01, dim: int = 3) -> pv.ParticleSystem:
    """An n x n cloth with structural and shear springs, two corners pinned, under gravity."""
    s = pv.ParticleSystem(dim=dim)
    ij = np.array([(i, j) for j in range(n) for i in range(n)], dtype=float)
    x = np.zeros((n * n, dim))
    x[:, 0] = ij[:, 0] / (n - 1)
    x[:, 1] = ij[:, 1] / (n - 1)
    fixed = np.zeros(n * n, dtype=bool)
    fixed[[n * (n - 1), n * n - 1]] = True
    s.add_particles(x, masses=m, fixed=fixed)
    pairs = []
    for j in range(n):
        for i in range(n):
            k = j * n + i
            if i + 1 < n:
                pairs.append((k, k + 1))
            if j + 1 < n:
                pairs.append((k, k + n))
            if i + 1 < n and j + 1 < n:
                pairs.append((k, k + n + 1))
                pairs.append((k + 1, k + n))
    s.add_force(pv.DampedSprings(pairs, stiffness=ks, damping=kd))
    s.add_force(pv.Gravity((0.0, 0.0, -9.81) if dim == 3 else (0.0, -9.81)))
    return s


def chain(n: int = 8, ks: float = 1e4, kd: float = 2.0, m: float = 0.01) -> pv.ParticleSystem:
    """A 2-D horizontal chain pinned at one end, falling under gravity."""
    s = pv.ParticleSystem(dim=2)
    x = np.stack([np.linspace(0, 1, n), np.zeros(n)], axis=1)
    s.add_particles(x, masses=m, fixed=np.arange(n) == 0)
    s.add_force(pv.DampedSprings([(i, i + 1) for i in range(n - 1)], stiffness=ks, damping=kd))
    s.add_force(pv.Gravity((0.0, -9.81)))
    return s


@pytest.mark.parametrize("make", [cloth, chain])
def test_implicit_euler_stiff_structure_stays_finite(make):
    s = make()
    # omega = sqrt(ks/m) = 1000 rad/s: explicit methods need dt < ~1e-3; implicit Euler takes 2e-2
    sim = pv.Simulation(s, "implicit_euler", dt=2e-2)
    sim.run(steps=100)
    assert np.all(np.isfinite(s.positions))
    # it hangs below its pins, springs near their rest lengths (stretched by at most m g / ks each)
    springs = next(s.iter_forces(pv.DampedSprings))
    assert np.all(np.abs(springs.lengths(s._y[0]) - springs.rest) < 0.05)
    assert s.kinetic_energy() < 1e-2
    with pytest.raises(pv.StabilityError):
        pv.Simulation(make(), "euler", dt=2e-2).run(steps=300)


@pytest.mark.parametrize("make", [lambda: cloth(4, ks=300.0, kd=0.5, m=0.05),
                                  lambda: chain(6, ks=300.0, kd=0.5, m=0.05)])
def test_implicit_euler_converges_first_order_to_rk4(make):
    T = 0.2
    ref = make()
    pv.Simulation(ref, "rk4", dt=2.5e-4).run(steps=int(round(T / 2.5e-4)))
    dts = [4e-3, 2e-3, 1e-3]
    errs = []
    for dt in dts:
        s = make()
        pv.Simulation(s, "implicit_euler", dt=dt).run(steps=int(round(T / dt)))
        errs.append(np.abs(s.positions - ref.positions).max())
    assert errs[0] > errs[1] > errs[2]
    assert slope(dts, errs) == pytest.approx(1.0, abs=0.2), errs


def test_implicit_euler_cg_converges_and_respects_tolerance():
    s = cloth(4)
    integ = pv.ImplicitEuler(tol=1e-10)
    pv.Simulation(s, integ, dt=1e-2).run(steps=3)
    assert 0 < integ.last_iterations < integ.max_iter


# ---------------------------------------------------------------------- plumbing
def test_make_integrator():
    for name, cls in pv.INTEGRATORS.items():
        assert isinstance(pv.make_integrator(name), cls)
        assert isinstance(pv.make_integrator(name.upper()), cls)
    assert isinstance(pv.make_integrator("dopri5"), pv.RK45)
    inst = pv.RK4()
    assert pv.make_integrator(inst) is inst
    assert isinstance(pv.make_integrator(pv.Verlet), pv.Verlet)
    with pytest.raises(ValueError, match="integrator"):
        pv.make_integrator("leapfrogg")
    with pytest.raises(TypeError, match="integrator"):
        pv.make_integrator(3)
    with pytest.raises(ValueError, match="rtol"):
        pv.RK45(rtol=0.0)
    assert set(pv.INTEGRATORS) >= {"euler", "symplectic_euler", "midpoint", "rk4", "verlet", "implicit_euler",
                                   "rk45", "rk23"}


@pytest.mark.parametrize("name", list(pv.INTEGRATORS))
def test_time_dependent_force_sees_stage_times(name):
    """x'' = cos(t) from rest: x = 1 - cos(t). Every method must pass the right t to the forces."""
    s = pv.ParticleSystem(dim=2)
    s.add_particles([[0.0, 0.0]])
    s.add_force(pv.ForceField(lambda x, v, t: np.full_like(x, np.cos(t)), depends_on_velocity=False))
    pv.Simulation(s, name, dt=1e-3).run(steps=1000)
    np.testing.assert_allclose(s.positions[0], 1 - np.cos(1.0), rtol=2e-3)
    np.testing.assert_allclose(s.velocities[0], np.sin(1.0), rtol=2e-3)


@pytest.mark.parametrize("name", list(pv.INTEGRATORS))
def test_integrators_agree_on_a_mixed_3d_scene(name):
    """Springs, drag, gravity, field and pins: every method converges to the same trajectory."""
    def make():
        s = cloth(3, ks=50.0, kd=0.2, m=0.2)
        s.add_force(pv.ViscousDrag(0.05))
        s.add_force(pv.ForceField(lambda x, v, t: 0.1 * np.sin(t) * np.ones_like(x)))
        return s

    ref = make()
    pv.Simulation(ref, "rk4", dt=1e-3).run(steps=300)
    s = make()
    pv.Simulation(s, name, dt=1e-3).run(steps=300)
    tol = {1: 2e-2, 2: 1e-4}.get(ORDERS.get(name, 4), 1e-6)
    np.testing.assert_allclose(s.positions, ref.positions, atol=tol)


def test_verlet_and_fsal_reuse_their_last_evaluation():
    """Velocity Verlet: one force pass per step; Dormand-Prince: six per substep (first same as last)."""
    s = oscillator()
    pv.Simulation(s, "verlet", dt=0.01).run(steps=100)  # 0.01 * k is inexact: the cache must survive it
    assert s.force_evaluations == 101
    s = oscillator(drag=0.1)  # velocity-dependent: the acceleration at the new velocity is needed
    pv.Simulation(s, "verlet", dt=0.01).run(steps=100)
    assert s.force_evaluations == 200
    s = oscillator()
    integ = pv.RK45(rtol=1e-8)
    pv.Simulation(s, integ, dt=0.01).run(steps=100)
    # one for the initial step-size guess, one for the first stage, then six per attempted substep
    assert s.force_evaluations == 2 + 6 * (integ.accepted + integ.rejected)
