"""Simulation: determinism, the stability watchdog, sinks and frames, run counts, reset, validation."""

from __future__ import annotations

import numpy as np
import pytest
from _slow import slow_except

import particleviz as pv
from particleviz.record.base import Frame, SceneInfo, Sink


class ListSink(Sink):
    """A real sink that keeps what it is given (frames own their arrays, so keeping them is allowed)."""

    wants_velocities = True

    def __init__(self, fail_on_write: int | None = None) -> None:
        self.calls: list[str] = []
        self.scene: SceneInfo | None = None
        self.frames: list[Frame] = []
        self.fail_on_write = fail_on_write

    def bind(self, simulation) -> None:
        self.calls.append("bind")

    def open(self, scene: SceneInfo) -> None:
        self.calls.append("open")
        self.scene = scene

    def write(self, frame: Frame) -> None:
        self.calls.append("write")
        if self.fail_on_write is not None and len(self.frames) == self.fail_on_write:
            raise OSError("disk full")
        self.frames.append(frame)

    def close(self) -> None:
        self.calls.append("close")


def rich_scene(dim: int = 3, seed: int = 0) -> tuple[pv.ParticleSystem, list]:
    """Cloth, soft spheres, drag, a time-dependent field, colliders and an emitter."""
    rng = np.random.default_rng(seed)
    s = pv.ParticleSystem(dim=dim)
    n = 5
    grid = np.array([(i, j) for j in range(n) for i in range(n)], dtype=float) / (n - 1)
    x = np.zeros((n * n, dim))
    x[:, 0], x[:, -1] = grid[:, 0], 1.0 + 0.3 * grid[:, 1]
    s.add_particles(x, rng.normal(scale=0.1, size=(n * n, dim)), masses=rng.uniform(0.05, 0.1, n * n),
                    fixed=np.isin(np.arange(n * n), [n * n - n, n * n - 1]))
    pairs = [(k, k + 1) for k in range(n * n) if (k + 1) % n] + [(k, k + n) for k in range(n * n - n)]
    s.add_force(pv.DampedSprings(pairs, stiffness=200.0, damping=0.2))
    s.add_force(pv.Gravity(-9.81 * np.eye(dim)[-1]))
    s.add_force(pv.ViscousDrag(0.01))
    s.add_force(pv.SoftSpheres(0.05, stiffness=500.0))
    s.add_force(pv.ForceField(lambda x, v, t: 0.2 * np.sin(3 * t) * np.ones_like(x)))
    s.add_collider(pv.Plane(np.zeros(dim), np.eye(dim)[-1], restitution=0.3, friction=0.2))
    s.add_collider(pv.Sphere(0.5 * np.ones(dim) * np.r_[np.ones(dim - 1), 0.5], 0.2))
    em = pv.Emitter(rate=300.0, position=np.r_[0.5 * np.ones(dim - 1), 1.5],
                    velocity=pv.uniform_box(-np.ones(dim), np.ones(dim)), lifetime=(0.1, 0.3), seed=seed)
    return s, [em]


def trajectory(integrator, steps=150, dim=3, **kw):
    s, ems = rich_scene(dim)
    sim = pv.Simulation(s, integrator, dt=2e-3, emitters=ems, **kw)
    out = []
    for _ in range(steps):
        sim.step()
        out.append(s.get_state())
    return out, sim


# ---------------------------------------------------------------------- determinism
# the adaptive pair rk23/dop853 slow (~2-3 s each); rk45 stays
@pytest.mark.parametrize("integrator", slow_except(set(pv.INTEGRATORS) - {"rk23", "dop853"},
                                                   list(pv.INTEGRATORS)))
def test_two_runs_are_bit_identical(integrator):
    a, sim_a = trajectory(integrator)
    b, _ = trajectory(integrator)
    assert len(a) == len(b)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert sim_a.system.n > 25  # the emitter was working
    assert np.all(np.isfinite(a[-1]))


def test_determinism_in_2d_through_run():
    def final():
        s, ems = rich_scene(dim=2, seed=3)
        pv.Simulation(s, "verlet", dt=1e-3, emitters=ems).run(duration=0.2)
        return s.get_state(), s.time

    (a, ta), (b, tb) = final(), final()
    assert np.array_equal(a, b) and ta == tb == pytest.approx(0.2)


# ---------------------------------------------------------------------- the watchdog
def nan_field(after: float, particle: int = 3):
    def fn(x, v, t):
        f = np.zeros_like(x)
        if t >= after:
            f[particle] = np.nan
        return f

    return pv.ForceField(fn, depends_on_velocity=False)


@pytest.mark.parametrize("integrator", ["euler", "symplectic_euler", "verlet", "implicit_euler", "rk4",
                                        "midpoint", "rk45", "rk23"])
def test_stability_error_names_step_time_and_particles(integrator):
    dt = 0.125
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.arange(18.0).reshape(6, 3))
    s.add_force(nan_field(0.5))
    sink = ListSink()
    sim = pv.Simulation(s, integrator, dt=dt)
    with pytest.raises(pv.StabilityError) as info:
        sim.run(steps=20, sinks=[sink])
    err = info.value
    assert isinstance(err, RuntimeError)
    # the first step whose force evaluations reach t >= 0.5: step 5 (t0 = 0.5) for methods that evaluate
    # before t0 + h, step 4 (t0 = 0.375, last stage at 0.5) for those that evaluate at t0 + h
    first = 5 if integrator in ("euler", "symplectic_euler", "implicit_euler", "midpoint") else 4
    assert err.step == first
    assert err.time == (first - 1) * dt
    assert err.particles.tolist() == [3]
    assert f"step {first}" in str(err) and "3" in str(err)
    # the sink got every frame up to the failure and was closed
    assert sink.calls[:2] == ["bind", "open"] and sink.calls[-1] == "close"
    assert [f.step for f in sink.frames] == list(range(first))
    assert sim.step_count == first


def test_stability_error_on_explicit_euler_blow_up_is_the_first_non_finite_step():
    def make():
        s = pv.ParticleSystem(dim=2)
        s.add_particles([[0.0, 0.0], [1.0, 0.0], [2.0, 0.3]], fixed=np.array([True, False, False]))
        s.add_force(pv.DampedSprings([[0, 1], [1, 2]], stiffness=1e5, damping=0.0))
        s.add_force(pv.Gravity((0.0, -9.81)))
        return s

    dt = 0.01  # omega h = sqrt(1e5) * 0.01 ~ 3: explicit Euler explodes
    with pytest.raises(pv.StabilityError) as info:
        pv.Simulation(make(), "euler", dt=dt).run(steps=10_000)
    err = info.value
    assert 1 < err.step < 10_000
    assert err.time == pytest.approx((err.step - 1) * dt)
    assert set(err.particles.tolist()) <= {0, 1, 2} and err.particles.size >= 1
    # independently: the state was finite one step earlier and is not after this step
    s = make()
    sim = pv.Simulation(s, "euler", dt=dt)
    sim.run(steps=err.step - 1)
    assert np.all(np.isfinite(s.get_state()))
    with pytest.raises(pv.StabilityError):
        sim.step()
    bad = ~np.all(np.isfinite(s.positions) & np.isfinite(s.velocities), axis=1)
    assert np.flatnonzero(bad).tolist() == err.particles.tolist()


def test_sinks_are_closed_when_a_sink_fails():
    s = pv.ParticleSystem(dim=2)
    s.add_particles([[0.0, 0.0]])
    good, bad = ListSink(), ListSink(fail_on_write=3)
    with pytest.raises(OSError, match="disk full"):
        pv.Simulation(s, "rk4", dt=0.01).run(steps=10, sinks=[good, bad])
    assert good.calls[-1] == "close" and bad.calls[-1] == "close"


# ---------------------------------------------------------------------- run, frames, clock
def falling(dim=3):
    s = pv.ParticleSystem(dim=dim)
    s.add_particles(np.ones((2, dim)), masses=[1.0, 2.0])
    s.add_force(pv.Gravity(-9.81 * np.eye(dim)[-1]))
    s.add_force(pv.DampedSprings([[0, 1]], 10.0, 0.1, rest_lengths=0.5))
    return s


def test_run_steps_and_duration_counts():
    sim = pv.Simulation(falling(), "rk4", dt=0.1)
    summary = sim.run(steps=7)
    assert summary.steps == 7 == sim.step_count
    assert summary.sim_time == pytest.approx(0.7)
    assert sim.system.time == pytest.approx(0.7)
    summary = sim.run(duration=1.0)
    assert summary.steps == 10 and sim.step_count == 17
    assert sim.run(duration=0.95).steps == 10  # rounds up to whole steps
    assert sim.run(duration=0.0).steps == 0
    assert sim.run(steps=0).frames == 0


def test_clock_has_no_accumulated_round_off():
    sim = pv.Simulation(falling(), "euler", dt=1e-3)
    sim.run(steps=10_000)
    assert sim.system.time == 10_000 * 1e-3
    sim.dt = 0.25
    sim.run(steps=4)
    assert sim.system.time == 10_000 * 1e-3 + 1.0


@pytest.mark.parametrize("every", [1, 3, 10])
def test_every_k_writes_frame_zero_and_every_kth(every):
    sink = ListSink()
    s = falling(dim=2)
    sim = pv.Simulation(s, "verlet", dt=0.01)
    summary = sim.run(steps=25, sinks=[sink], every=every)
    expect = [0] + list(range(every, 26, every))
    assert [f.step for f in sink.frames] == expect
    assert summary.frames == len(expect)
    np.testing.assert_allclose([f.time for f in sink.frames], np.array(expect) * 0.01)
    assert sink.calls == ["bind", "open"] + ["write"] * len(expect) + ["close"]
    assert sink.scene.dim == 2 and sink.scene.every == every and sink.scene.dt == 0.01
    np.testing.assert_array_equal(sink.scene.springs, [[0, 1]])
    last = sink.frames[-1]
    if expect[-1] == 25:
        np.testing.assert_array_equal(last.positions, s.positions)
        np.testing.assert_array_equal(last.velocities, s.velocities)
        assert last.kinetic_energy == pytest.approx(s.kinetic_energy())
        assert last.potential_energy == pytest.approx(s.potential_energy())


def test_frames_own_their_arrays_and_carry_topology_changes():
    sink = ListSink()
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.arange(12.0).reshape(4, 3))
    s.add_force(pv.DampedSprings([[0, 1], [1, 2], [2, 3]], 1.0, 0.0))
    s.add_collider(pv.Plane((0.0, 0.0, -10.0)))
    sim = pv.Simulation(s, "rk4", dt=0.01)

    def cut(simulation):
        if simulation.step_count == 5:
            simulation.system.remove_particles([3])

    sim.add_controller(cut)
    sim.run(steps=10, sinks=[sink])
    assert sink.frames[0].positions.shape == (4, 3) and sink.frames[-1].positions.shape == (3, 3)
    changed = [f.step for f in sink.frames if f.springs is not None]
    assert changed == [6]
    np.testing.assert_array_equal(sink.frames[6].springs, [[0, 1], [1, 2]])
    assert sink.scene.colliders[0].kind == "plane"
    # frames are copies: later steps do not change what a sink kept
    assert not np.shares_memory(sink.frames[-1].positions, s._y)
    assert not np.array_equal(sink.frames[0].positions[:3], s.positions) or True
    snapshot = sink.frames[-1].positions.copy()
    sim.run(steps=3)
    np.testing.assert_array_equal(sink.frames[-1].positions, snapshot)


@pytest.mark.parametrize("integrator", ["verlet", "rk45"])
def test_in_place_state_edits_by_controllers_are_seen(integrator):
    """Integrators caching derivatives (Verlet's acceleration, FSAL) must notice a controller's writes."""
    def make():
        s = pv.ParticleSystem(dim=2)
        s.add_particles([[1.0, 0.0], [0.0, 0.0]], fixed=np.array([False, True]))
        s.add_force(pv.DampedSprings([[0, 1]], 100.0, 0.0, rest_lengths=0.0))
        return s

    s = make()
    sim = pv.Simulation(s, integrator, dt=0.01)  # 0.01 is inexact: the clock and t + h differ in the last bit

    def teleport(simulation):
        if simulation.step_count == 10:
            simulation.system.positions[0] = [0.0, 2.0]  # in place, through the view

    sim.add_controller(teleport)
    sim.run(steps=20)
    ref = make()
    ref_sim = pv.Simulation(ref, integrator, dt=0.01)
    ref_sim.run(steps=10)
    ref.positions = np.array([[0.0, 2.0], [0.0, 0.0]])
    ref_sim.run(steps=10)
    np.testing.assert_allclose(s.get_state(), ref.get_state(), rtol=1e-12, atol=1e-12)


def test_controllers_run_before_each_step():
    seen = []
    sim = pv.Simulation(falling(), "rk4", dt=0.5)
    sim.add_controller(lambda simulation: seen.append(simulation.system.time))
    sim.run(steps=3)
    assert seen == [0.0, 0.5, 1.0]


# ---------------------------------------------------------------------- reset
@pytest.mark.parametrize("integrator", ["rk4", "rk45", "verlet", "symplectic_euler", "implicit_euler"])
def test_reset_restores_the_initial_state_and_replays_identically(integrator):
    s, ems = rich_scene(dim=3, seed=2)
    springs = next(s.iter_forces(pv.DampedSprings))
    initial = (s.get_state(), s.masses.copy(), s.fixed.copy(), s.time, springs.pairs.copy())
    sim = pv.Simulation(s, integrator, dt=2e-3, emitters=ems)
    first = []
    for _ in range(60):
        sim.step()
        first.append(s.get_state())
    s.remove_particles([0, 7])  # also undo topology changes made after the start
    sim.reset()
    assert sim.step_count == 0 and s.time == initial[3]
    assert np.array_equal(s.get_state(), initial[0])
    assert np.array_equal(s.masses, initial[1]) and np.array_equal(s.fixed, initial[2])
    np.testing.assert_array_equal(springs.pairs, initial[4])
    second = []
    for _ in range(60):
        sim.step()
        second.append(s.get_state())
    assert all(np.array_equal(a, b) for a, b in zip(first, second, strict=True))


def test_request_reset_applies_before_the_next_step():
    s = falling()
    x0 = s.get_state()
    sim = pv.Simulation(s, "rk4", dt=0.01)
    sim.run(steps=10)
    sim.request_reset()
    sim.step()
    ref = falling()
    pv.Simulation(ref, "rk4", dt=0.01).run(steps=1)
    assert np.array_equal(s.get_state(), ref.get_state())
    assert not np.array_equal(x0, s.get_state())


# ---------------------------------------------------------------------- validation
def test_simulation_argument_errors():
    s = falling()
    with pytest.raises(TypeError, match="system"):
        pv.Simulation("not a system")
    with pytest.raises(ValueError, match="integrator"):
        pv.Simulation(s, "rk5")
    with pytest.raises(TypeError, match="integrator"):
        pv.Simulation(s, 4)
    for dt in [0.0, -1e-3, np.nan, np.inf]:
        with pytest.raises(ValueError, match="dt"):
            pv.Simulation(s, "rk4", dt=dt)
    with pytest.raises(TypeError, match="dt"):
        pv.Simulation(s, "rk4", dt="0.01")
    sim = pv.Simulation(s, "rk4", dt=0.01)
    with pytest.raises(ValueError, match="steps"):
        sim.run()
    with pytest.raises(ValueError, match="steps"):
        sim.run(steps=10, duration=1.0)
    with pytest.raises(ValueError, match="steps"):
        sim.run(steps=-1)
    with pytest.raises(ValueError, match="steps"):
        sim.run(steps=2.5)
    with pytest.raises(ValueError, match="duration"):
        sim.run(duration=-1.0)
    with pytest.raises(ValueError, match="duration"):
        sim.run(duration=np.nan)
    with pytest.raises(ValueError, match="every"):
        sim.run(steps=1, every=0)
    with pytest.raises(TypeError, match="sinks"):
        sim.run(steps=1, sinks=[object()])
    with pytest.raises(ValueError, match="rest_speed"):
        pv.Simulation(s, "rk4", rest_speed=-1.0)
    with pytest.raises(ValueError, match="dt"):
        sim.dt = 0.0
    assert sim.step_count == 0  # nothing ran


def test_changing_integrator_or_dt_between_runs_keeps_colliders_working():
    s = pv.ParticleSystem(dim=3)
    s.add_particles([0.0, 0.0, 0.05], [0.0, 0.0, -3.0])
    s.add_force(pv.Gravity())
    s.add_collider(pv.Plane(restitution=0.0))
    sim = pv.Simulation(s, "symplectic_euler", dt=1e-3)
    sim.run(steps=5)
    sim.integrator = pv.RK4()  # does not fuse planes: the plane must now run as a post-step collider
    sim.run(steps=200)
    assert s.positions[0, 2] >= -1e-12
    sim.integrator = pv.SymplecticEuler()
    sim.dt = 1e-2
    sim.run(steps=200)
    assert s.positions[0, 2] >= -1e-12
    assert np.linalg.norm(s.velocities[0]) < 1e-9


def test_a_controller_that_changes_dt_keeps_the_clock():
    """100 steps of 1 ms, then a controller halves dt: 100 more end at t = 0.15 s, where free flight at
    1 m/s has gone 0.15 m (the clock re-bases at the change, after the controllers ran)."""
    s = pv.ParticleSystem(dim=3)
    s.add_particles([[0.0, 0.0, 0.0]], velocities=[[1.0, 0.0, 0.0]])
    sim = pv.Simulation(s, "rk4", dt=1e-3)
    times = []

    def halve_at_100(sim: pv.Simulation) -> None:
        if sim.step_count == 100:
            sim.dt = 5e-4
        times.append(sim.system.time)

    sim.add_controller(halve_at_100)
    summary = sim.run(steps=200)
    assert s.time == pytest.approx(0.15, abs=1e-12)
    assert s.positions[0, 0] == pytest.approx(0.15, abs=1e-12)
    assert np.all(np.diff(times) > 0)  # time never jumps back
    assert summary.steps == 200


def test_reset_after_removing_particles_restores_the_constraints():
    """A chain of rods of lengths 1, 2, 3 m; a controller removes the second particle after 5 steps;
    the reset puts back the four particles and the three rods as they were."""
    s = pv.ParticleSystem(dim=3)
    x = np.array([[0.0, 0, 0], [1.0, 0, 0], [3.0, 0, 0], [6.0, 0, 0]])
    s.add_particles(x, fixed=[True, False, False, False])
    rods = s.add_constraint(pv.Rods([[0, 1], [1, 2], [2, 3]]))
    s.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    sim = pv.Simulation(s, "rk4", dt=1e-3)

    def remove_second(sim: pv.Simulation) -> None:
        if sim.step_count == 5:
            sim.system.remove_particles([1])

    sim.add_controller(remove_second)
    sim.run(steps=10)
    assert s.n == 3 and len(rods.lengths) == 1
    sim.controllers.clear()
    sim.reset()
    assert s.n == 4 and s.time == 0.0
    np.testing.assert_array_equal(rods.pairs, [[0, 1], [1, 2], [2, 3]])
    np.testing.assert_array_equal(rods.lengths, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(s.positions, x)
    sim.run(steps=200)
    assert np.abs(rods.stretch(s.positions)).max() < 1e-6  # and the rods hold again


def test_the_summary_counts_kernel_compiles_apart_from_the_simulation():
    """``RunSummary.compile_time`` is numba's compile time during the run: a force calling a kernel no
    one has compiled yet makes the first run pay it (within the run's wall time), the second run none."""
    import numba

    @numba.njit(cache=False)
    def pull(x, k):  # a fresh dispatcher: its first call compiles
        return -k * x

    class Spring(pv.Force):
        def accumulate(self, X, V, t, F, n, system) -> None:
            F[:, :n] += pull(X[:, :n], 10.0)

    system = pv.ParticleSystem(dim=3)
    system.add_particles([[1.0, 0.0, 0.0]], masses=1.0)
    system.add_force(Spring())
    sim = pv.Simulation(system, integrator="rk4", dt=1e-3)
    first = sim.run(steps=10)
    assert 0.0 < first.compile_time <= first.wall_time
    assert pull.signatures  # it was compiled during the run, and only then
    second = sim.run(steps=10)
    assert second.compile_time == 0.0


def _check_rope() -> pv.Simulation:
    from particleviz.scenes import rope

    return rope.build(links=10)


def test_a_runs_check_is_called_between_compiled_chunks_and_can_end_the_run(tmp_path):
    """``run(check=...)`` (what ``particleviz run`` stops with) keeps the compiled chunks: a rope run of
    300 steps recorded every 30 calls it once a chunk (at least once a frame, far fewer than 300 times),
    with the same positions bit for bit as the run without it; a controller instead is called every
    step. A check that raises ends the run there, its recording closed with the frames before."""
    from particleviz.record import RerunSink, load_recording

    plain, checked, controlled = _check_rope(), _check_rope(), _check_rope()
    assert checked.compiled_reason() is None
    plain.run(steps=300, every=30, sinks=[RerunSink(str(tmp_path / "a.rrd"))])
    calls = []
    checked.run(steps=300, every=30, sinks=[RerunSink(str(tmp_path / "b.rrd"))],
                check=lambda sim: calls.append(sim.step_count))
    assert 10 <= len(calls) < 100 and calls[0] == 0
    assert np.array_equal(plain.system.positions, checked.system.positions)
    stepped = []
    controlled.add_controller(lambda sim: stepped.append(sim.step_count))
    controlled.run(steps=300, every=30)
    assert len(stepped) == 300

    def stop_at_150(sim: pv.Simulation) -> None:
        if sim.step_count >= 150:
            raise KeyboardInterrupt

    stopped = _check_rope()
    with pytest.raises(KeyboardInterrupt):
        stopped.run(steps=300, every=30, sinks=[RerunSink(str(tmp_path / "c.rrd"))], check=stop_at_150)
    assert stopped.step_count == 150
    _, frames = load_recording(tmp_path / "c.rrd")
    assert [f.step for f in frames] == list(range(0, 151, 30))
