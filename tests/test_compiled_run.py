"""Runs that stay in compiled code between frames (particleviz.compiled_run): the same results as step by
step, bit for bit; the same as an independent numpy implementation; fallbacks; the watchdog inside a chunk."""

from __future__ import annotations

import numpy as np
import pytest

import particleviz as pv
from particleviz import kernels
from particleviz.bench.numpy_contact import plane_contact
from particleviz.record import Sink

COMPILED = ["symplectic_euler", "euler", "midpoint", "rk4", "verlet", "rk23", "rk45", "dop853"]


class Frames(Sink):
    """Keeps (step, time, state) of every frame."""

    keeps_frames = True

    def __init__(self) -> None:
        self.frames: list = []

    def open(self, scene) -> None:
        pass

    def write(self, frame) -> None:
        self.frames.append((frame.step, frame.time, frame.positions.copy()))

    def close(self) -> None:
        pass


def scene(dim: int = 3, colliders: str = "plane") -> pv.ParticleSystem:
    """A hanging net: two spring sets (one with per-spring constants), per-particle masses, two pinned
    particles, gravity, drag and colliders the particles reach within a few hundred steps."""
    s = pv.ParticleSystem(dim=dim)
    k = 6
    g = np.stack(np.meshgrid(np.arange(k), np.arange(k), indexing="ij"), -1).reshape(-1, 2) * 0.1
    x = np.zeros((k * k, dim))
    x[:, 0], x[:, -1] = g[:, 0], 0.3 + g[:, 1]
    if dim == 3:
        x[:, 1] = 0.05 * np.sin(7 * g[:, 0])
    rng = np.random.default_rng(3)
    idx = s.add_particles(x, velocities=rng.normal(0, 0.3, (k * k, dim)),
                          masses=rng.uniform(0.05, 0.15, k * k))
    s.set_fixed([idx[k - 1], idx[-1]])
    grid = idx.reshape(k, k)
    pairs = np.concatenate([np.stack([grid[:-1].ravel(), grid[1:].ravel()], 1),
                            np.stack([grid[:, :-1].ravel(), grid[:, 1:].ravel()], 1)])
    s.add_force(pv.DampedSprings(pairs, stiffness=400.0, damping=0.3))
    diag = np.stack([grid[:-1, :-1].ravel(), grid[1:, 1:].ravel()], 1)
    s.add_force(pv.DampedSprings(diag, stiffness=rng.uniform(50, 150, len(diag)), damping=0.0))
    down = np.zeros(dim)
    down[-1] = -9.81
    s.add_force(pv.Gravity(down))
    s.add_force(pv.ViscousDrag(0.01))
    up = np.zeros(dim)
    up[-1] = 1.0
    if "plane" in colliders:
        s.add_collider(pv.Plane(point=0.25 * up, normal=up, restitution=0.3, friction=0.4))
    if "wall" in colliders:
        side = np.zeros(dim)
        side[0] = 1.0
        s.add_collider(pv.Plane(point=-0.02 * side, normal=side, restitution=0.5, friction=0.0))
    if "sphere" in colliders:
        c = np.full(dim, 0.25)
        c[-1] = 0.1
        s.add_collider(pv.Sphere(center=c, radius=0.12, restitution=0.2, friction=0.3))
    if "box" in colliders:
        s.add_collider(pv.Box(lower=np.full(dim, -0.5), upper=np.full(dim, 1.5), inside=True, restitution=0.4,
                              friction=0.2))
        lo = np.full(dim, 0.35)
        lo[-1] = 0.0
        s.add_collider(pv.Box(lower=lo, upper=lo + 0.1, restitution=0.1, friction=0.5))
    return s


def compiled_and_stepped(build, integrator, steps, every, dt=2e-3):
    """(compiled sim, its frames, step-by-step sim, its frames at the same steps)."""
    a, b = pv.Simulation(build(), integrator, dt), pv.Simulation(build(), integrator, dt)
    assert a.compiled_reason() is None
    sink = Frames()
    a.run(steps=steps, every=every, sinks=[sink])
    frames = [(0, b.system.time, b.system.positions.copy())]
    for k in range(1, steps + 1):
        b.step()
        if k % every == 0:
            frames.append((k, b.system.time, b.system.positions.copy()))
    return a, sink.frames, b, frames


def assert_same(a, fa, b, fb):
    assert len(fa) == len(fb)
    for (sa, ta, xa), (sb, tb, xb) in zip(fa, fb, strict=True):
        assert sa == sb and ta == tb
        assert np.array_equal(xa, xb)
    assert np.array_equal(a.system.get_state(), b.system.get_state())
    assert a.step_count == b.step_count and a.system.time == b.system.time
    assert a.system.force_evaluations == b.system.force_evaluations


@pytest.mark.parametrize("integrator", COMPILED)
def test_compiled_run_equals_step_by_step_bit_for_bit(integrator):
    a, fa, b, fb = compiled_and_stepped(lambda: scene(3, "plane"), integrator, 400, 37)
    assert_same(a, fa, b, fb)
    # the net came down onto the plane: contacts were resolved in the compiled chunks
    assert min(np.min(x[:, 2]) for _, _, x in fa) == pytest.approx(0.25, abs=1e-9)


# Under symplectic Euler the colliders are fused into the compiled loop, one loop variant per collider mix
# (the four-collider mixes ~30 s each to compile): those two are slow; the default run keeps the 2-D plane
# under symplectic Euler and every mix under the integrators that resolve contacts after the step.
_MIXES = [(3, "plane wall sphere box"), (2, "plane wall sphere box"), (2, "plane")]
_MIX_CASES = [pytest.param(d, c, i, marks=pytest.mark.slow) if i == "symplectic_euler" and "sphere" in c
              else (d, c, i) for d, c in _MIXES for i in ["symplectic_euler", "rk4", "verlet", "dop853"]]


@pytest.mark.parametrize("dim,colliders,integrator", _MIX_CASES)
def test_every_collider_and_2d_bit_for_bit(integrator, dim, colliders):
    a, fa, b, fb = compiled_and_stepped(lambda: scene(dim, colliders), integrator, 300, 50)
    assert_same(a, fa, b, fb)


def test_compiled_runs_do_not_step_in_python(monkeypatch):
    sim = pv.Simulation(scene(), "rk4", 2e-3)
    calls = []
    monkeypatch.setattr(sim, "step", lambda: calls.append(1))
    sim.run(steps=500, every=100, sinks=[Frames()])
    assert calls == [] and sim.step_count == 500


# ------------------------------------------------------------------ an independent numpy implementation
def numpy_model(s: pv.ParticleSystem):
    """Derivative (x, v) -> (v, a) of gravity + drag + damped springs from the formulas alone."""
    x0 = s.positions.copy()
    m = s.masses.copy()
    free = ~s.fixed
    g = sum(f.g for f in s.forces if isinstance(f, pv.Gravity))
    k = sum(f.k for f in s.forces if isinstance(f, pv.ViscousDrag))
    springs = [(f.pairs.copy(), np.broadcast_to(f.ks, len(f)).copy(), np.broadcast_to(f.kd, len(f)).copy(),
                f.rest.copy()) for f in s.forces if isinstance(f, pv.DampedSprings)]

    def accel(x, v):
        f = m[:, None] * g - k * v
        for pairs, ks, kd, rest in springs:
            d = x[pairs[:, 0]] - x[pairs[:, 1]]
            dv = v[pairs[:, 0]] - v[pairs[:, 1]]
            L = np.linalg.norm(d, axis=1)
            fa = -(ks * (L - rest) + kd * np.sum(dv * d, axis=1) / L)[:, None] * d / L[:, None]
            np.add.at(f, pairs[:, 0], fa)
            np.add.at(f, pairs[:, 1], -fa)
        return np.where(free[:, None], f / m[:, None], 0.0)

    return x0, s.velocities.copy(), free, accel


@pytest.mark.parametrize("integrator", ["symplectic_euler", "rk4", "verlet"])
def test_compiled_run_equals_independent_numpy(integrator):
    s = scene(3, colliders="")
    x, v, free, accel = numpy_model(s)
    h, steps = 2e-3, 300
    for _ in range(steps):
        if integrator == "symplectic_euler":
            v = v + h * accel(x, v)
            x = np.where(free[:, None], x + h * v, x)
        elif integrator == "verlet":  # kick-drift-kick with the Heun-corrected closing kick (see Verlet)
            a0 = accel(x, v)
            vh = v + 0.5 * h * a0
            x = np.where(free[:, None], x + h * vh, x)
            v = vh + 0.5 * h * accel(x, vh + 0.5 * h * a0)
        else:
            def f(x, v):
                return np.where(free[:, None], v, 0.0), accel(x, v)
            k1 = f(x, v)
            k2 = f(x + 0.5 * h * k1[0], v + 0.5 * h * k1[1])
            k3 = f(x + 0.5 * h * k2[0], v + 0.5 * h * k2[1])
            k4 = f(x + h * k3[0], v + h * k3[1])
            x = x + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            v = v + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    sim = pv.Simulation(s, integrator, h)
    assert sim.compiled_reason() is None
    sim.run(steps=steps)
    np.testing.assert_allclose(s.positions, x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.velocities, v, rtol=0, atol=1e-11)
    assert np.max(np.abs(s.positions - scene(3, colliders="").positions)) > 0.05  # it really moved


def test_compiled_symplectic_euler_with_a_plane_equals_numpy():
    """Symplectic Euler with the plane contact of the independent numpy reference
    (:mod:`particleviz.bench.numpy_contact`: located impacts, sustained contact, friction)."""
    s = scene(3, colliders="plane")
    plane = s.colliders[0]
    x, v, free, accel = numpy_model(s)
    h, steps = 2e-3, 400
    kr, mu, rest = plane.restitution, plane.friction, 2 * h * 9.81
    N, P = plane.normal, plane.point
    for _ in range(steps):
        x0, v0 = x, v
        v = np.where(free[:, None], v + h * accel(x, v), v)
        x = np.where(free[:, None], x + h * v, x)
        hit = np.flatnonzero(((x - P) @ N < 0) & free)
        x, v = x.copy(), v.copy()
        xi, vi = plane_contact(x0[hit].T, v0[hit].T, x[hit].T, v[hit].T, h, P, N, kr, mu, rest)
        x[hit], v[hit] = xi.T, vi.T
    sim = pv.Simulation(s, "symplectic_euler", h)
    sim.run(steps=steps)
    # the reference's kick rounds differently, and the net's stick-slip contact carries that round-off on
    # to ~3e-9 m over the 400 steps (on the same inputs the two agree to 1e-13: tests/test_kernels.py)
    np.testing.assert_allclose(s.positions, x, rtol=0, atol=1e-8)
    np.testing.assert_allclose(s.velocities, v, rtol=0, atol=1e-7)
    assert np.min(s.positions[:, 2]) == pytest.approx(0.25, abs=1e-9)  # particles rest on the plane


def test_compiled_dop853_matches_the_oscillator():
    """One mass on a pinned spring: x(t) = A cos(w t) exactly (DOP853 at tight tolerances)."""
    s = pv.ParticleSystem(dim=3)
    s.add_particles([[0.0, 0.0, 0.0], [1.3, 0.0, 0.0]], masses=[1.0, 0.5], fixed=[True, False])
    s.add_force(pv.DampedSprings([[0, 1]], stiffness=50.0, damping=0.0, rest_lengths=1.0))
    sim = pv.Simulation(s, pv.integrators.DOP853(rtol=1e-11, atol=1e-12), dt=0.05)
    assert sim.compiled_reason() is None
    sim.run(steps=40)
    w = np.sqrt(50.0 / 0.5)
    assert s.positions[1, 0] == pytest.approx(1.0 + 0.3 * np.cos(w * 2.0), abs=1e-9)


def test_one_and_two_threads_bit_identical():
    limit = pv.kernels.get_threads()
    try:
        runs = []
        for threads in (1, min(2, int(__import__("numba").config.NUMBA_NUM_THREADS))):
            kernels.set_threads(threads)
            sim = pv.Simulation(scene(3, "plane sphere"), "rk4", 2e-3)
            sim.run(steps=300)
            runs.append(sim.system.get_state())
        assert np.array_equal(runs[0], runs[1])
    finally:
        kernels.set_threads(limit)


# ------------------------------------------------------------------ what runs in Python
class Wind(pv.Force):
    def accumulate(self, X, V, t, F, n, system) -> None:
        F[0, :n] += 0.05


class StiffSprings(pv.DampedSprings):
    def accumulate(self, X, V, t, F, n, system) -> None:
        super().accumulate(X, V, t, F, n, system)


class Ceiling(pv.Plane):
    def resolve(self, X, V, Xprev, free, n, rest_speed) -> int:
        return super().resolve(X, V, Xprev, free, n, rest_speed)


@pytest.mark.parametrize("change,reason", [
    (lambda s, sim: s.add_force(pv.ForceField(lambda x, v, t: 0.01 * np.ones_like(x))), "ForceField"),
    (lambda s, sim: s.add_force(Wind()), "Wind"),
    (lambda s, sim: s.add_force(StiffSprings([[0, 1]], 10.0, 0.0)), "StiffSprings"),
    (lambda s, sim: s.add_collider(Ceiling(point=(0, 0, 5.0), normal=(0, 0, -1.0))), "Ceiling"),
    (lambda s, sim: sim.add_controller(lambda sim: None), "controllers"),
    (lambda s, sim: sim.emitters.append(pv.Emitter(rate=100.0, position=(0.2, 0.0, 0.8), seed=1)),
     "emitters"),
    (lambda s, sim: s.add_constraint(pv.Rods([[0, 1]])), "constraints"),
])
def test_falls_back_to_the_per_step_path(change, reason):
    runs = []
    for _ in range(2):
        s = scene(3, "plane")
        sim = pv.Simulation(s, "rk4", 2e-3)
        change(s, sim)
        runs.append(sim)
    a, b = runs
    assert reason in a.compiled_reason()
    a.run(steps=120)
    for _ in range(120):
        b.step()
    assert np.array_equal(a.system.get_state(), b.system.get_state())


def test_implicit_euler_runs_in_python():
    assert "implicit_euler" in pv.Simulation(scene(), "implicit_euler", 2e-3).compiled_reason()


class Trapdoor(pv.Collider):
    """A user collider that opts in to the fused pass as the plane z = 0.25 (``fused_plane``) but, after
    the step, resolves in its own way: it lets every particle through (no contact at all)."""

    kind = "plane"

    def __init__(self) -> None:
        super().__init__(0.3, 0.4)
        self.calls = 0

    def fused_plane(self):
        return np.array([0.0, 0.0, 0.25]), np.array([0.0, 0.0, 1.0])

    def resolve(self, X, V, Xprev, free, n, rest_speed) -> int:
        self.calls += 1
        return 0

    def info(self):
        from particleviz.sink import ColliderInfo

        return ColliderInfo("plane", {"point": [0.0, 0.0, 0.25], "normal": [0.0, 0.0, 1.0]})


class Drawer(pv.Box):
    def resolve(self, X, V, Xprev, free, n, rest_speed) -> int:
        return 0  # a container that holds nothing


@pytest.mark.parametrize("integrator", ["symplectic_euler", "rk4"])
def test_colliders_are_described_by_their_fused_record(integrator):
    """Symplectic Euler fuses what fused() describes, in the compiled loop as in step(); the others run
    a collider compiled after the step only when its resolve is a built-in one."""
    def build(collider):
        s = scene(3, "")
        s.add_collider(collider)
        return s

    if integrator == "symplectic_euler":  # fused as the plane it declared, compiled as step by step
        a, fa, b, fb = compiled_and_stepped(lambda: build(Trapdoor()), integrator, 400, 50)
        assert_same(a, fa, b, fb)
        assert a.system.colliders[0].calls == 0
        assert min(np.min(x[:, 2]) for _, _, x in fa) == pytest.approx(0.25, abs=1e-9)  # the net landed
    else:
        sim = pv.Simulation(build(Trapdoor()), integrator, 2e-3)
        assert "Trapdoor" in sim.compiled_reason()
        sim.run(steps=400)
        assert sim.system.colliders[0].calls == 400  # its own resolve ran after every step
        assert np.min(sim.system.positions[:, 2]) < 0.24  # and let the net through
    drawer = Drawer(lower=np.full(3, 0.0), upper=np.full(3, 0.5), inside=True)
    assert drawer.fused() is None  # not fused: its container response is its own
    assert "Drawer" in pv.Simulation(build(drawer), integrator, 2e-3).compiled_reason()


def test_loop_names_carry_the_sources_of_the_kernels_they_call():
    """numba's disk cache keys a loop on its own file: the loops' names carry a hash of the kernel
    modules they call, so an edit of one of them compiles new loops instead of loading stale ones."""
    from particleviz.kernels import _compile, step_loops

    salt = _compile.source_salt(step_loops._DEPENDS)
    assert len(salt) == 9
    for loop in (step_loops.run_fixed, step_loops.run_verlet, step_loops.run_embedded):
        assert loop.py_func.__qualname__.endswith(salt)
    assert step_loops.run_symplectic[(1, 1, 1, 1, 0, 0, 0, 0)].serial.py_func.__qualname__.endswith(salt)
    assert _compile.source_salt((step_loops,)) != salt


def test_held_mouse_spring_runs_compiled_and_bit_for_bit():
    def build():
        return scene(3, "plane")

    a, b = pv.Simulation(build(), "verlet", 2e-3), pv.Simulation(build(), "verlet", 2e-3)
    for sim in (a, b):
        sim.mouse_grab(40.0, 1.0).grab(7, (0.3, 0.4, 1.0))
    assert a.compiled_reason() is None
    a.run(steps=200)
    for _ in range(200):
        b.step()
    assert np.array_equal(a.system.get_state(), b.system.get_state())
    free = pv.Simulation(build(), "verlet", 2e-3)
    free.run(steps=200)
    assert a.system.positions[7, 2] > free.system.positions[7, 2] + 0.01  # the spring really pulled


def test_rest_lengths_changed_between_runs_are_seen():
    a, b = pv.Simulation(scene(), "rk4", 2e-3), pv.Simulation(scene(), "rk4", 2e-3)
    a.run(steps=50)
    for _ in range(50):
        b.step()
    for sim in (a, b):
        springs = sim.system.forces[0]
        springs.rest = springs.rest * 0.8
    a.run(steps=50)
    for _ in range(50):
        b.step()
    assert np.array_equal(a.system.get_state(), b.system.get_state())


# ------------------------------------------------------------------ the watchdog inside a chunk
def exploding(dim: int = 3) -> pv.ParticleSystem:
    s = pv.ParticleSystem(dim=dim)
    x = np.zeros((4, dim))
    x[:, 0] = [0.0, 1.0, 2.0, 3.0]
    x[3, 1] = 0.3
    s.add_particles(x, fixed=[True, False, False, False])
    s.add_force(pv.DampedSprings([[0, 1], [1, 2], [2, 3]], stiffness=1e5, damping=0.0, rest_lengths=0.9))
    return s


@pytest.mark.parametrize("integrator", ["euler", "symplectic_euler", "rk4", "verlet"])
def test_stability_error_inside_a_chunk_names_the_step_and_keeps_the_recording(integrator, tmp_path):
    dt = 0.03  # omega h ~ 13: every explicit method explodes within a few hundred steps
    with pytest.raises(pv.StabilityError) as per_step:
        sim = pv.Simulation(exploding(), integrator, dt)
        for _ in range(100_000):
            sim.step()
    path = tmp_path / "boom.mcap"
    sim = pv.Simulation(exploding(), integrator, dt)
    assert sim.compiled_reason() is None
    with pytest.raises(pv.StabilityError) as compiled:
        sim.run(steps=100_000, every=7, sinks=[pv.record.McapSink(str(path))])
    a, b = compiled.value, per_step.value
    assert (a.step, a.time, a.particles.tolist()) == (b.step, b.time, b.particles.tolist())
    assert a.step > 7 and sim.step_count == a.step
    assert a.time == (a.step - 1) * dt
    rec = pv.record.load_recording(path)
    assert rec.complete
    assert [f.step for f in rec.frames] == list(range(0, a.step, 7))
    assert rec.frames[-1].time == pytest.approx(rec.frames[-1].step * dt)


def test_adaptive_stability_error_matches_the_per_step_path():
    s = pv.ParticleSystem(dim=3)
    s.add_particles([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], fixed=[True, False])
    s.add_force(pv.DampedSprings([[0, 1]], stiffness=1.0, damping=0.0))
    s.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    a = pv.Simulation(s, "rk45", 0.01)
    a.run(steps=5)
    s._y[1, 0, 1] = np.inf  # an infinite velocity: the error estimate is never finite
    s.touch()
    with pytest.raises(pv.StabilityError) as info:
        a.run(steps=5)
    assert info.value.step == 6 and info.value.particles.tolist() == [1]


class ResetAt(Frames):
    """Asks for a reset (as a viewer thread does) the first time frame ``step`` is written."""

    def __init__(self, sim, step: int) -> None:
        super().__init__()
        self.sim, self.step, self.done = sim, step, False

    def write(self, frame) -> None:
        super().write(frame)
        if frame.step == self.step and not self.done:
            self.done = True
            self.sim.request_reset()


def test_reset_requests_are_honoured_between_chunks():
    runs = []
    for python in (False, True):
        sim = pv.Simulation(scene(), "rk4", 2e-3)
        if python:
            sim.add_controller(lambda sim: None)  # forces the per-step path
        sink = ResetAt(sim, 60)
        sim.run(steps=150, every=30, sinks=[sink])
        runs.append((sim, sink))
    (a, sa), (b, sb) = runs
    assert a.compiled_reason() is None and b.compiled_reason() is not None
    # the reset restarts the run's budget: 150 steps after it
    assert [f[0] for f in sa.frames] == [f[0] for f in sb.frames] == [0, 30, 60, 30, 60, 90, 120, 150]
    assert np.array_equal(a.system.get_state(), b.system.get_state())
    assert a.step_count == b.step_count == 150


def test_a_cloth_of_many_springs_steps_in_python_where_its_spring_pass_is_faster():
    """From MAX_SPRINGS springs the per-step spring passes beat the compiled loop's gather, in any order
    of the pairs; a smaller cloth runs compiled, with the bits of stepping one step at a time."""
    from particleviz.compiled_run import MAX_SPRINGS
    from particleviz.scenes.cloth import grid_springs

    def build(side, shuffle):
        g = grid_springs(side, side)
        pairs = np.concatenate([g["structural"], g["shear"], g["bend"]])
        if shuffle:
            pairs = pairs[np.random.default_rng(2).permutation(len(pairs))]
        s = pv.ParticleSystem()
        u = np.arange(side) * 0.05
        x = np.stack([*np.meshgrid(u, u), np.ones((side, side))], -1).reshape(-1, 3)
        s.add_particles(x + np.random.default_rng(1).normal(0, 1e-3, x.shape), masses=0.01)
        s.add_force(pv.DampedSprings(pairs, stiffness=300.0, damping=0.05))
        s.add_force(pv.Gravity((0, 0, -9.81)))
        s.set_fixed([0, side - 1])
        return s

    for shuffle in (False, True):
        big = pv.Simulation(build(24, shuffle), "verlet", 1e-3)
        assert len(big.system.forces[0]) > MAX_SPRINGS
        assert f"more than {MAX_SPRINGS} springs" in big.compiled_reason()
        assert len(build(14, shuffle).forces[0]) < MAX_SPRINGS
        a, fa, b, fb = compiled_and_stepped(lambda: build(14, shuffle), "verlet", 60, 20)  # noqa: B023
        assert_same(a, fa, b, fb)
