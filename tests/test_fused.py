"""The fused symplectic-Euler pass with every built-in collider.

Two checks: against an independent numpy reference (kick and drift written out, then the point-plane
contact of :mod:`particleviz.bench.numpy_contact`, which finds crossings by bisection where the kernel
samples and takes bracketed Newton steps) on scenes of at most one plane, and against the post-step
contact pass (nothing fused: the kernel's detection and event pass against the pass every other
integrator takes) on every scene, where most particles touch a surface during the steps. Both to 1e-12.
"""

from __future__ import annotations

import numpy as np
import pytest

import particleviz as pv
from particleviz import kernels
from particleviz.bench.numpy_contact import plane_contact
from particleviz.integrators import FusedCollider, FusedColliders, SymplecticEuler
from particleviz.kernels import _compile

H = 1e-2
STEPS = 6
N = 96


# --------------------------------------------------------------------------- the reference
def reference_run(system: pv.ParticleSystem, steps: int, h: float, rest: float, g, drag, springs=None):
    """Symplectic Euler in numpy: v += h (g + (F - k v)/m); x += h v; then the plane's contact (at most
    one plane: the reference has no event ordering between colliders). Returns (x, v, touched)."""
    x = system.positions.T.copy()
    v = system.velocities.T.copy()
    m = system.masses.copy()
    free = ~system.fixed
    planes = system.colliders
    assert len(planes) <= 1 and all(isinstance(c, pv.Plane) for c in planes)
    touched = 0
    for _ in range(steps):
        force = np.zeros_like(x)
        if springs is not None:
            pairs, ks, kd = springs
            for i, j in pairs:  # Hooke + damping along the spring, rest length 1
                dx, dv = x[:, i] - x[:, j], v[:, i] - v[:, j]
                length = np.linalg.norm(dx)
                f = -(ks * (length - 1.0) + kd * (dv @ dx) / length) * dx / length
                force[:, i] += f
                force[:, j] -= f
        x0, v0 = x.copy(), v.copy()
        v = np.where(free, v + h * (g[:, None] + (force - drag * v) / m), v)
        x = np.where(free, x + h * v, x)
        for c in planes:
            hit = np.flatnonzero(free & (c.normal @ (x - c.point[:, None]) < 0.0))
            x[:, hit], v[:, hit] = plane_contact(x0[:, hit], v0[:, hit], x[:, hit], v[:, hit], h, c.point,
                                                 c.normal, c.restitution, c.friction, rest)
            touched += hit.size
    return x.T, v.T, touched


# --------------------------------------------------------------------------- scenes
def collider(name: str, dim: int):
    z = np.zeros(dim)
    up = np.eye(dim)[-1]
    return {
        "plane": lambda: pv.Plane(z, up, restitution=0.5, friction=0.3),
        "wall": lambda: pv.Plane(-0.6 * np.eye(dim)[0], np.eye(dim)[0], restitution=0.8, friction=0.0),
        "slope": lambda: pv.Plane(-0.6 * np.ones(dim) / dim, np.ones(dim) / np.sqrt(dim), restitution=0.2,
                                  friction=0.6),
        "sphere": lambda: pv.Sphere(0.05 * np.ones(dim), 0.5, inside=False, restitution=0.6, friction=0.3),
        "bowl": lambda: pv.Sphere(0.05 * np.ones(dim), 0.9, inside=True, restitution=0.4, friction=0.2),
        "box": lambda: pv.Box(-0.4 * np.ones(dim), 0.3 * np.ones(dim), restitution=0.5, friction=0.4),
        "container": lambda: pv.Box(-0.8 * np.ones(dim), 0.8 * np.ones(dim), inside=True, restitution=0.5,
                                    friction=0.3),
    }[name]()


def scene(dim: int, colliders: list[str], masses: str, seed: int = 0, springs: bool = False):
    """``N`` particles around the colliders' surfaces: a third exactly on one (sustained contact), the
    rest moving towards them fast enough to hit during the steps (new impacts)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.9, 0.9, (N, dim))
    v = rng.normal(0.0, 3.0, (N, dim)) - 2.0 * x  # mostly towards the centre, through the surfaces
    cs = [collider(c, dim) for c in colliders]
    for k in range(N // 3):  # on a surface
        c = cs[k % len(cs)] if cs else None
        if isinstance(c, pv.Plane):
            x[k] -= ((x[k] - c.point) @ c.normal) * c.normal
        elif isinstance(c, pv.Sphere):
            u = x[k] - c.center
            x[k] = c.center + c.radius * u / np.linalg.norm(u)
        elif isinstance(c, pv.Box):
            x[k, -1] = c.upper[-1]
            x[k, :-1] = np.clip(x[k, :-1], c.lower[:-1] + 0.01, c.upper[:-1] - 0.01)
    system = pv.ParticleSystem(dim=dim, capacity=N)
    m = {"unit": 1.0, "mass": rng.uniform(0.5, 1.5, N), "pinned": 1.0, "free_mass": rng.uniform(0.5, 1.5, N)}[
        masses]
    system.add_particles(x, v, masses=m)
    if masses in ("mass", "pinned"):
        system.set_fixed(np.arange(3, N, 11))
    g = -9.81 * np.eye(dim)[-1]
    system.add_force(pv.Gravity(g))
    system.add_force(pv.ViscousDrag(0.05))
    spring_spec = None
    if springs:
        pairs = np.stack([np.arange(0, N - 1, 2), np.arange(1, N, 2)], axis=1)
        system.add_force(pv.DampedSprings(pairs, stiffness=50.0, damping=0.1, rest_lengths=1.0))
        spring_spec = (pairs, 50.0, 0.1)
    for c in cs:
        system.add_collider(c)
    return system, g, spring_spec


def run_fused(system, steps=STEPS, integrator="symplectic_euler"):
    sim = pv.Simulation(system, integrator, H, rest_speed=0.05)
    for _ in range(steps):
        sim.step()
    return sim


# (dim, colliders, masses). The default run covers the fused pass with few compiled variants (each costs
# 1-8 s to compile once, the 3-D mix of four kinds 25-45 s, shared by the tests below that use it): every
# kind in one pass in 3-D, none or one plane, unit masses (the uniform path), per-particle masses and
# pinned particles. The slow set takes two and three planes (axis-aligned and general), 2-D, every kind
# in one pass in 2-D, the bowl with a slope or a plane, and each kind alone; test_colliders checks the
# bowl's geometry and 2-D in the fused pass in the default run.
SLOT = pytest.mark.slow
CASES = [
    (3, [], "unit"), (3, [], "mass"),
    (3, ["plane"], "unit"), (3, ["plane"], "pinned"),
    pytest.param(3, ["plane", "wall"], "mass", marks=SLOT),
    pytest.param(3, ["plane", "wall", "slope"], "mass", marks=SLOT),
    pytest.param(3, ["plane", "slope"], "free_mass", marks=SLOT),
    pytest.param(2, ["plane"], "free_mass", marks=SLOT),
    (3, ["plane", "sphere", "box", "container"], "mass"),
    pytest.param(3, ["slope", "bowl"], "pinned", marks=SLOT),
    pytest.param(2, ["plane", "bowl"], "pinned", marks=SLOT),
    pytest.param(2, ["plane", "sphere", "box", "container"], "mass", marks=SLOT),
    pytest.param(3, ["plane"], "mass", marks=SLOT), pytest.param(3, ["sphere"], "mass", marks=SLOT),
    pytest.param(3, ["sphere"], "unit", marks=SLOT), pytest.param(3, ["bowl"], "mass", marks=SLOT),
    pytest.param(3, ["box"], "mass", marks=SLOT), pytest.param(3, ["container"], "mass", marks=SLOT),
    pytest.param(2, ["plane"], "mass", marks=SLOT), pytest.param(2, ["sphere"], "mass", marks=SLOT),
    pytest.param(2, ["box"], "mass", marks=SLOT), pytest.param(2, ["container"], "pinned", marks=SLOT),
]


def _case_id(case) -> str:
    d, c, m = case.values if hasattr(case, "values") else case
    return f"{d}d-{'+'.join(c) or 'none'}-{m}"


class PostStepEuler(SymplecticEuler):
    """The same integrator with nothing fused: every collider resolves after the step."""

    name = "symplectic_euler"  # not registered; only used as an instance
    fuses_colliders = False


@pytest.mark.parametrize("dim,names,masses", CASES, ids=[_case_id(c) for c in CASES])
def test_fused_step_equals_the_reference(dim, names, masses):
    system, g, _ = scene(dim, names, masses)
    # the mass switch of the kernel variant: 1 unit masses, 2 per-particle masses none pinned, 0 pins
    assert system.plan().mass_code == {"unit": 1, "free_mass": 2}.get(masses, 0)
    x0, v0 = system.positions.copy(), system.velocities.copy()
    twin, _, _ = scene(dim, names, masses)
    sim = run_fused(system)
    assert len(sim.step_plan().post_colliders) == 0  # all fused: no post-step pass, no copy of the state
    assert not sim.step_plan().needs_prev
    post = run_fused(twin, integrator=PostStepEuler())
    assert len(post.step_plan().post_colliders) == len(names)
    np.testing.assert_allclose(system.positions, twin.positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(system.velocities, twin.velocities, rtol=0, atol=1e-12)
    if len(names) <= 1 and all(c in ("plane", "wall", "slope") for c in names):
        system0 = pv.ParticleSystem(dim=dim, capacity=N)
        system0.add_particles(x0, v0, masses=system.masses)
        system0.set_fixed(np.flatnonzero(system.fixed))
        for c in system.colliders:
            system0.add_collider(c)
        x_ref, v_ref, touched = reference_run(system0, STEPS, H, 0.05, g, 0.05)
        if names:
            assert touched > N // 4  # the scene really exercises contact
        scale = 1.0 + np.max(np.abs(x_ref))
        np.testing.assert_allclose(system.positions, x_ref, rtol=0, atol=1e-12 * scale)
        v_scale = 1.0 + np.max(np.abs(v_ref))
        np.testing.assert_allclose(system.velocities, v_ref, rtol=0, atol=1e-12 * v_scale)
    fixed = system.fixed
    np.testing.assert_array_equal(system.positions[fixed], x0[fixed])  # pinned particles never move


def test_accumulated_forces_with_fused_colliders_equal_the_reference():
    system, g, springs = scene(3, ["plane"], "mass", seed=2, springs=True)
    x0, v0 = system.positions.copy(), system.velocities.copy()
    run_fused(system)
    system0 = pv.ParticleSystem(dim=3, capacity=N)
    system0.add_particles(x0, v0, masses=system.masses)
    system0.set_fixed(np.flatnonzero(system.fixed))
    for c in system.colliders:
        system0.add_collider(c)
    x_ref, v_ref, touched = reference_run(system0, STEPS, H, 0.05, g, 0.05, springs)
    assert touched > N // 4
    np.testing.assert_allclose(system.positions, x_ref, rtol=0, atol=1e-11)
    np.testing.assert_allclose(system.velocities, v_ref, rtol=0, atol=1e-11)


# the bowl's mix slow as in CASES above (a fused variant of its own, ~20 s to compile)
@pytest.mark.parametrize("names", [["plane"], pytest.param(["slope", "bowl"], marks=SLOT),
                                   ["plane", "sphere", "box", "container"]])
def test_fused_and_post_step_colliders_agree(names):
    """The model says they agree whenever each collider sees the step as the drift left it. Where two
    planes meet (a corner), the fused plane shrinks the drift's tangential part h v_T (its definition)
    and the post-step plane the displacement an earlier collider already changed: they differ there."""
    a, _, _ = scene(3, names, "mass", seed=1)
    b, _, _ = scene(3, names, "mass", seed=1)
    sim_a = run_fused(a)
    sim_b = run_fused(b, integrator=PostStepEuler())
    assert len(sim_a.step_plan().post_colliders) == 0 and len(sim_b.step_plan().post_colliders) == len(names)
    np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.velocities, b.velocities, rtol=0, atol=1e-12)


@pytest.mark.slow  # compiles the parallel fused variant (~40 s cold); test_kernels keeps a thread test
def test_one_and_two_threads_are_bit_identical(monkeypatch):
    monkeypatch.setattr(_compile, "PARALLEL_MIN", 0)  # run the parallel variant at this small size
    results = []
    for threads in (1, 2):
        system, _, _ = scene(3, ["slope", "bowl"], "mass", seed=3)
        kernels.set_threads(threads)
        try:
            run_fused(system)
        finally:
            kernels.set_threads(1)
        results.append((system.positions.copy(), system.velocities.copy()))
    assert np.array_equal(results[0][0], results[1][0]) and np.array_equal(results[0][1], results[1][1])


def test_more_colliders_than_slots_and_user_colliders_run_after_the_step():
    class Bounce(pv.Collider):
        """A user collider (not fusable): mirrors any particle below z = -0.7."""

        kind = "plane"

        def __init__(self):
            super().__init__(1.0, 0.0)
            self.calls = 0

        def resolve(self, X, V, Xprev, free, n, rest_speed):
            self.calls += 1
            below = np.flatnonzero((X[2, :n] < -0.7) & (free[:n] > 0))
            X[2, below] = -1.4 - X[2, below]
            V[2, below] = np.abs(V[2, below])
            return below.size

    class MySphere(pv.Sphere):
        def resolve(self, X, V, Xprev, free, n, rest_speed):  # overridden: must not be fused
            return super().resolve(X, V, Xprev, free, n, rest_speed)

    names = ["plane", "sphere", "box", "container", "wall"]
    system, _, _ = scene(3, names, "mass", seed=4)
    bounce = system.add_collider(Bounce()) or system.colliders[-1]
    system.add_collider(MySphere((0.5, 0.5, 0.5), 0.2))
    class MyPlane(pv.Plane):
        def resolve(self, X, V, Xprev, free, n, rest_speed):
            return super().resolve(X, V, Xprev, free, n, rest_speed)

    assert Bounce().fused() is None and MySphere().fused() is None and MyPlane().fused() is None
    assert pv.Plane().fused().kind == "plane" and pv.Box(inside=True).fused().kind == "box_inside"
    sim = run_fused(system)
    kinds = [r.kind for r in sim.step_plan().fused.items]
    assert kinds == ["plane", "sphere", "box", "box_inside"]  # the first four, in the scene's order
    assert [type(c).__name__ for c in sim.step_plan().post_colliders] == ["Plane", "Bounce", "MySphere"]
    assert sim.step_plan().needs_prev  # the post-step sphere needs the start positions
    assert bounce.calls == STEPS  # the user collider ran after every step


def test_fused_records_are_validated():
    from particleviz.kernels import symplectic

    assert FusedColliders.capacity == symplectic.FUSED_SLOTS  # what the simulation hands = what fits
    with pytest.raises(ValueError, match="kind"):
        FusedCollider("torus", np.zeros(3), np.zeros(3)).check()
    with pytest.raises(ValueError, match="radius"):
        FusedCollider("sphere", np.zeros(3), np.zeros(3), radius=0.0).check()
    with pytest.raises(ValueError, match="restitution"):
        FusedCollider("plane", np.zeros(3), np.eye(3)[2], restitution=2.0).check()
    system, _, _ = scene(2, [], "unit")
    bad = FusedColliders((FusedCollider("plane", np.zeros(3), np.eye(3)[2]),), 0.0)
    with pytest.raises(ValueError, match="3-D vectors, the system is 2-D"):
        SymplecticEuler().step(system, H, bad)


def test_the_watchdog_names_the_step_and_particle_in_a_fused_sphere_scene():
    system, _, _ = scene(3, ["plane", "sphere", "box", "container"], "mass")
    sim = run_fused(system, steps=1)
    system._y[1, 0, 7] = np.inf
    with pytest.raises(pv.StabilityError) as info:
        sim.step()
    assert info.value.step == 2 and 7 in list(info.value.particles)


# 2-D slow: four fused variants of its own (~6 s cold)
@pytest.mark.parametrize("dim", [pytest.param(2, marks=SLOT), 3])
def test_axis_plane_code_equals_the_general_plane(dim):
    """A plane whose normal is +-1 along an axis takes a shorter code path (PLANE_X/Y/Z): on the same
    state it must give what the general plane gives (== on every component: the same numbers, up to
    the sign of a zero), for each axis and both signs, with per-particle masses and pins."""
    from particleviz.integrators.symplectic import pack_fused
    from particleviz.kernels import symplectic as sym

    rng = np.random.default_rng(7)
    n = 400
    for axis in range(dim):
        for sign in (1.0, -1.0):
            normal = sign * np.eye(dim)[axis]
            point = 0.1 * rng.normal(size=dim)
            plane = FusedCollider("plane", point, normal, restitution=0.5, friction=0.3)
            rec = FusedColliders((plane,), 0.05)
            codes, table, filled = pack_fused(rec, dim)
            assert codes[0] == sym.AXIS_PLANE_CODES[axis]
            general = (sym.PLANE,) + codes[1:]
            Y = np.zeros((2, dim, n))
            Y[0] = point[:, None] + rng.normal(0.0, 0.05, (dim, n))  # about half just behind the plane
            Y[1] = rng.normal(0.0, 2.0, (dim, n))
            Y[1, axis, : n // 4] = 0.0  # resting contact: no normal speed
            inv_mass = 1.0 / rng.uniform(0.5, 1.5, n)
            free = np.ones(n)
            free[::13] = 0.0
            g = -9.81 * normal
            out = []
            for c in (codes, general, (sym.NO_COLLIDER,) * len(codes)):
                Yc = Y.copy()
                kernels.symplectic_euler_step[(dim == 3, False, False, *c, sym.compact_flag(n))](
                    Yc, np.zeros((dim, n)), inv_mass, free, g, 0.1, 1e-2, n, 1.0, table,
                    filled if c[0] != sym.NO_COLLIDER else filled[:0], 0.05, np.zeros(n, np.uint8),
                    np.zeros(1, np.int64))
                out.append(Yc)
            touched = np.any(out[1] != out[2], axis=(0, 1))
            assert touched.sum() > n // 4  # the plane acted on many particles
            np.testing.assert_array_equal(out[0], out[1])
