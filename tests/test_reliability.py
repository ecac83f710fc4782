"""Issue 11 through the API: masks, validation at construction, outputs that would destroy each other,
hosts, memory, damaged recordings and errors in user code. The command-line cases are in
``test_reliability_cli.py``."""

from __future__ import annotations

import time
import warnings

import numpy as np
import pytest

import particleviz as pv
from particleviz.hosts import HostError, check_host, exposure_warning, reachable_urls
from particleviz.record import McapSink, RerunSink, ViserSink, load_recording
from particleviz.record.readers import RecordingWarning

pytestmark = pytest.mark.timeout(60)


def line_of(n: int = 5) -> pv.ParticleSystem:
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.c_[np.arange(n, dtype=float), np.zeros(n), np.linspace(0.0, 2.0, n)])
    return s


# -- 1. boolean masks ----------------------------------------------------------------------------------


def test_set_fixed_with_a_mask_pins_exactly_the_selected_particles():
    s = line_of(5)
    mask = s.positions[:, 2] > 1.0  # particles 3 and 4
    s.set_fixed(mask)
    assert s.fixed.tolist() == [False, False, False, True, True]  # not 0 and 1 (mask read as indices)
    s.set_fixed(mask, False)
    assert not s.fixed.any()


def test_remove_particles_with_a_mask_removes_exactly_the_true_entries():
    s = line_of(4)
    x = s.positions.copy()
    s.remove_particles(np.array([False, False, True, False]))
    assert s.n == 3
    np.testing.assert_array_equal(s.positions, x[[0, 1, 3]])


def test_set_masses_with_a_mask():
    s = line_of(4)
    s.set_masses(5.0, indices=np.array([True, False, True, False]))
    assert s.masses.tolist() == [5.0, 1.0, 5.0, 1.0]
    s.set_masses([2.0, 3.0], indices=np.array([False, True, False, True]))
    assert s.masses.tolist() == [5.0, 2.0, 5.0, 3.0]


@pytest.mark.parametrize("call, exc, needle", [
    (lambda s: s.set_fixed(np.ones(3, bool)), ValueError, r"indices: a boolean mask must have shape \(4,\)"),
    (lambda s: s.set_fixed([1.7]), TypeError, "indices must be integer"),
    (lambda s: s.set_fixed(np.array([1.0])), TypeError, "indices must be integer"),
    (lambda s: s.set_fixed([4]), ValueError, "indices: particle index 4 out of range 0..3"),
    (lambda s: s.set_fixed([-1]), ValueError, "indices: particle index -1 out of range"),
    (lambda s: s.set_fixed(True), TypeError, "indices must be particle indices or a boolean mask"),
    (lambda s: s.set_fixed([[0, 1]]), ValueError, "indices must be one-dimensional"),
    (lambda s: s.set_fixed(["a"]), TypeError, "indices"),
    (lambda s: s.remove_particles(np.zeros(5, bool)), ValueError, "indices: a boolean mask"),
    (lambda s: s.remove_particles([0.0]), TypeError, "indices must be integer"),
    (lambda s: s.set_masses(5.0, indices=np.ones(2, bool)), ValueError, "indices: a boolean mask"),
    (lambda s: s.set_masses([1.0, 2.0], indices=[1, 1]), ValueError, "indices: particle index 1 is repeated"),
    (lambda s: s.set_fixed([1], fixed="yes"), TypeError, "fixed must be True or False"),
])
def test_bad_selections_are_refused_naming_the_argument(call, exc, needle):
    s = line_of(4)
    with pytest.raises(exc, match=needle):
        call(s)
    assert not s.fixed.any() and s.n == 4 and (s.masses == 1.0).all()  # nothing half-done


def test_mouse_spring_grab_refuses_a_float_index():
    s = line_of(3)
    spring = s.add_force(pv.MouseSpring())
    with pytest.raises(TypeError, match="index"):
        spring.grab(1.7, (0.0, 0.0, 0.0))
    spring.grab(np.int64(1), (0.0, 0.0, 0.0))
    assert spring.grabbed == 1


# -- 9. validation at construction ---------------------------------------------------------------------


def test_construction_errors_name_the_argument_and_the_object():
    s = pv.ParticleSystem(dim=3)
    with pytest.raises(TypeError, match=r"Simulation emitters\[0\] must be a particleviz Emitter, got str"):
        pv.Simulation(s, emitters=["e"])
    with pytest.raises(ValueError, match="Emitter position contains NaN"):
        pv.Emitter(rate=1.0, position=(0.0, np.nan, 0.0))
    with pytest.raises(ValueError, match="Emitter position.*2-D"):  # at construction, not at the first step
        pv.Simulation(pv.ParticleSystem(dim=2), emitters=[pv.Emitter(rate=1.0, position=(0, 0, 0))])
    plus_one = pv.Emitter(rate=100.0, position=lambda rng, k: np.zeros((k + 1, 3)))
    with pytest.raises(ValueError, match=r"Emitter position: the sampler returned shape \(3, 3\) for 2"):
        pv.Simulation(s, emitters=[plus_one])
    with pytest.raises(ValueError, match=r"Emitter lifetime \(min, max\) must have min <= max"):
        pv.Emitter(rate=1.0, position=(0, 0, 0), lifetime=(2, 1))
    with pytest.raises(ValueError, match="Emitter seed must be >= 0, got -1"):
        pv.Emitter(rate=1.0, position=(0, 0, 0), seed=-1)
    with pytest.raises(ValueError, match="ParticleSystem: capacity must be an integer >= 0, got -5"):
        pv.ParticleSystem(capacity=-5)
    with pytest.raises(TypeError, match="positions must be real numbers, got complex"):
        s.add_particles(np.array([[1 + 2j, 0, 0]]))
    with pytest.raises(ValueError, match="masses must be >= .* so that 1/mass is finite"):
        s.add_particles([0.0, 0.0, 0.0], masses=1e-320)
    with pytest.raises(TypeError, match="threads must be an integer, got str"):
        pv.set_threads("2")
    with pytest.raises(ValueError, match=r"threads must be 1\.\.\d+"):
        pv.set_threads(99)
    with pytest.raises(ValueError, match="ViserSink point_shading must be 'gradient' or 'flat', got 'bogus'"):
        ViserSink(point_shading="bogus")
    g = pv.Gravity()
    s.add_force(g)
    with pytest.raises(ValueError, match="add_force: this Gravity object is already in the system"):
        s.add_force(g)
    with pytest.raises(TypeError, match=r"add_force: got the class Gravity.*add_force\(Gravity\(\.\.\.\)\)"):
        s.add_force(pv.Gravity)
    assert pv.get_threads() == 1  # the refused calls changed nothing


@pytest.mark.parametrize("sink", [RerunSink, McapSink])
def test_flush_seconds_must_be_positive(tmp_path, sink):
    with pytest.raises(ValueError, match=f"{sink.__name__} flush_seconds must be > 0"):
        sink(tmp_path / "x.out", flush_seconds=0)


def test_an_absurd_emitter_rate_is_refused_before_allocating():
    s = pv.ParticleSystem(dim=3)
    t0 = time.perf_counter()
    with pytest.raises(MemoryError, match=r"Emitter\(rate=1e\+12\): one step would spawn .* GB"):
        pv.Simulation(s, dt=1e-3, emitters=[pv.Emitter(rate=1e12, position=(0, 0, 0))])
    em = pv.Emitter(rate=10.0, position=(0, 0, 0))
    sim = pv.Simulation(s, dt=1e-3, emitters=[em])
    em.rate = 1e13  # raised later, between steps
    with pytest.raises(MemoryError, match="memory is available"):
        sim.step()
    assert s.n == 0 and time.perf_counter() - t0 < 5


# -- 2. outputs ----------------------------------------------------------------------------------------


def small_sim() -> pv.Simulation:
    s = line_of(4)
    s.add_force(pv.Gravity())
    return pv.Simulation(s, "symplectic_euler", dt=1e-3)


def test_two_sinks_on_one_path_are_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=r"sinks\[1\] \(RerunSink\) 'dup.rrd' and sinks\[0\].*same file"):
        small_sim().run(steps=5, sinks=[RerunSink("dup.rrd"), RerunSink("./dup.rrd")])
    assert not (tmp_path / "dup.rrd").exists()  # refused before anything was written
    with pytest.raises(ValueError, match="same file"):
        small_sim().run(steps=5, sinks=[RerunSink("same.out"), McapSink(tmp_path / "same.out")])
    sink = McapSink("one.mcap")
    with pytest.raises(ValueError, match="the same McapSink object is given twice"):
        small_sim().run(steps=5, sinks=[sink, sink])


@pytest.mark.parametrize("sink, other", [(RerunSink, McapSink), (McapSink, RerunSink)])
def test_a_file_that_is_not_a_recording_of_the_format_is_not_overwritten(tmp_path, sink, other):
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    with pytest.raises(FileExistsError, match="refusing to overwrite .*notes.txt.*not a"):
        sink(notes)
    assert notes.read_text() == "my notes\n"
    other_kind = tmp_path / "other.rec"
    small_sim().run(steps=3, sinks=[other(other_kind)])
    with pytest.raises(FileExistsError, match="recording"):
        sink(other_kind)
    small_sim().run(steps=3, sinks=[sink(notes, overwrite=True)])
    assert len(load_recording(notes)[1]) == 4
    small_sim().run(steps=5, sinks=[sink(notes)])  # a recording of the format is replaced
    assert len(load_recording(notes)[1]) == 6


def test_an_empty_path_is_refused():
    with pytest.raises(ValueError, match="RerunSink path: the output path is empty"):
        RerunSink("")


# -- 3. hosts ------------------------------------------------------------------------------------------


def test_a_host_that_is_not_on_this_machine_fails_in_seconds():
    t0 = time.perf_counter()
    with pytest.raises(HostError, match="'8.8.8.8': 8.8.8.8 is not an address of this machine"):
        check_host("8.8.8.8")  # a local bind attempt: no packet is sent
    with pytest.raises(HostError, match="'999.1.1.1': not a valid IPv4 address"):
        check_host("999.1.1.1")
    with pytest.raises(HostError):
        ViserSink(host="8.8.8.8", port=0).open(pv.record.SceneInfo(name="x", dim=3))
    assert time.perf_counter() - t0 < 5
    assert check_host("127.0.0.1") == ["127.0.0.1"]


def test_a_network_host_warns_with_the_urls_it_answers_at():
    assert exposure_warning("127.0.0.1", 8080) is None
    line = exposure_warning("0.0.0.0", 8123)  # checked without serving: only 127.0.0.1 is served in tests
    assert line is not None and "reachable from other machines" in line
    urls = reachable_urls("0.0.0.0", 8123)
    assert urls[0] == "http://127.0.0.1:8123" and all(u in line for u in urls)
    assert "localhost" not in line


# -- 5. damaged recordings -----------------------------------------------------------------------------


def record(tmp_path, suffix: str, steps: int = 200, every: int = 2):
    path = tmp_path / f"r{suffix}"
    sink = (RerunSink if suffix == ".rrd" else McapSink)(path, flush_seconds=1e-6, chunk_size=4096) \
        if suffix == ".mcap" else RerunSink(path, flush_seconds=1e-6)
    sim = small_sim()
    sim.run(steps=steps, every=every, sinks=[sink])
    return path, load_recording(path)


@pytest.mark.parametrize("content", [b"", b"hello, this is not a recording" * 10])
@pytest.mark.parametrize("suffix", [".rrd", ".mcap"])
def test_a_file_that_is_not_a_recording_raises(tmp_path, content, suffix):
    p = tmp_path / f"junk{suffix}"
    p.write_bytes(content)
    with pytest.raises(ValueError, match="is not a recording"):
        load_recording(p)


@pytest.mark.parametrize("suffix", [".rrd", ".mcap"])
def test_a_truncated_recording_says_so_and_returns_its_intact_front(tmp_path, suffix):
    path, whole = record(tmp_path, suffix)
    assert whole.complete and whole.problem is None and len(whole.frames) == 101
    data = path.read_bytes()
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(data[: int(0.75 * len(data))])
    with pytest.warns(RecordingWarning, match="incomplete"):
        got = load_recording(cut)
    assert not got.complete and got.problem
    assert 0 < len(got.frames) < 101
    assert [f.step for f in got.frames] == list(range(0, 2 * len(got.frames), 2))  # contiguous
    for a, b in zip(got.frames, whole.frames, strict=False):
        np.testing.assert_array_equal(a.positions, b.positions)


def test_flipped_bytes_in_an_mcap_are_reported_never_read_as_positions(tmp_path):
    path, whole = record(tmp_path, ".mcap")
    data = bytearray(path.read_bytes())
    # flip bytes inside the point data of a chunk in the middle of the file
    start = data.find(b"\x00\x00\x80\x3f", len(data) // 2)  # a float32 1.0 (an x coordinate)
    assert start > 0
    data[start + 3] ^= 0x40
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        got = load_recording(bad)
    assert not got.complete and "damaged" in got.problem and "crc" in got.problem.lower()
    assert any(issubclass(w.category, RecordingWarning) for w in caught)
    assert len(got.frames) < len(whole.frames)
    originals = {f.step: f for f in whole.frames}
    for a in got.frames:  # what is returned is exactly right
        b = originals[a.step]
        assert (a.time, a.kinetic_energy) == (b.time, b.kinetic_energy)
        np.testing.assert_array_equal(a.positions, b.positions)
    # only the damaged chunk's frames are lost: the intact chunks after it are read (issue 24, item 7)
    lost = sorted(set(originals) - {f.step for f in got.frames})
    assert got.frames[-1].step == whole.frames[-1].step
    assert lost == list(range(lost[0], lost[-1] + 1, 2)) and len(lost) < len(whole.frames) // 4


# -- 6. errors in user code ----------------------------------------------------------------------------


def test_an_error_in_a_force_field_keeps_its_type_names_the_step_and_closes_the_files(tmp_path):
    sim = small_sim()
    sim.dt = 0.01

    def field(x, v, t):
        if t > 0.185:  # the 20th step starts at t = 0.19
            raise KeyError("wind")
        return np.zeros_like(x)

    sim.system.add_force(pv.ForceField(field))
    out = tmp_path / "f.mcap"
    with pytest.raises(KeyError, match="wind") as info:
        sim.run(steps=50, sinks=[McapSink(out)])
    assert info.value.particleviz_step[0] == 20
    assert any("step 20" in note for note in info.value.__notes__)
    got = load_recording(out)
    assert got.complete and [f.step for f in got.frames] == list(range(20))


def test_flipped_bytes_in_an_rrd_are_reported_never_read_as_positions(tmp_path):
    path = tmp_path / "f.rrd"
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.random.default_rng(0).random((50, 3)))
    s.add_force(pv.Gravity())
    sink = RerunSink(path, flush_seconds=1e-6)  # a batch a frame: positions stored as they are
    pv.Simulation(s, "symplectic_euler", dt=1e-3).run(steps=100, every=2, sinks=[sink])
    whole = load_recording(path)
    assert whole.complete and len(whole.frames) == 51
    data = bytearray(path.read_bytes())
    at = data.find(whole.frames[30].positions.astype(np.float32)[7].tobytes())
    assert at > 0  # the frame's float32 positions, as stored
    data[at + 1] ^= 0x04  # a small change of one coordinate: still a plausible number
    bad = tmp_path / "flipped.rrd"
    bad.write_bytes(bytes(data))
    with pytest.warns(RecordingWarning, match="step 60 fail their CRC-32"):
        got = load_recording(bad)
    # exactly the damaged frame is dropped: the intact frames after it are kept (issue 24, item 7)
    assert not got.complete and [f.step for f in got.frames] == [s for s in range(0, 101, 2) if s != 60]
    originals = {f.step: f for f in whole.frames}
    for a in got.frames:
        np.testing.assert_array_equal(a.positions, originals[a.step].positions)


def test_an_adaptive_integrator_that_cannot_keep_its_tolerance_stops_naming_the_step(tmp_path):
    """rk45's substep cap used to raise a plain RuntimeError that named no step; it is a StabilityError
    (StepSizeError) naming the step, the state stays finite and the recording readable."""
    from particleviz.errors import StepSizeError
    from particleviz.integrators import RK45

    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[0.0, 0.0, 1.0]]))

    def field(x, v, t):  # a spring of 1e10 N/m from t = 0.185 s, inside the 19th step (0.18 to 0.19 s)
        return -1e10 * (x - [0.0, 0.0, 1.0]) - v if t > 0.185 else np.tile([0.0, 0.0, -9.81], (len(x), 1))

    s.add_force(pv.ForceField(field))
    sim = pv.Simulation(s, RK45(max_substeps=50), dt=0.01)
    out = tmp_path / "stiff.mcap"
    with pytest.raises(StepSizeError, match=r"rk45 could not keep its tolerance in step 19 \(t = 0\.18 s\)"
                       r": it took more than max_substeps=50 substeps at t = 0\.185") as info:
        sim.run(steps=50, sinks=[McapSink(out)])
    assert isinstance(info.value, pv.StabilityError) and info.value.step == 19
    assert np.isfinite(s.positions).all() and sim.step_count == 18
    got = load_recording(out)
    assert got.complete and [f.step for f in got.frames] == list(range(19))


@pytest.mark.parametrize("compiled", [True, False])
def test_a_stiff_spring_under_rk45_stops_with_the_same_error_compiled_or_not(compiled):
    from particleviz.errors import StepSizeError
    from particleviz.integrators import RK45

    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[0.0, 0.0, 0.0], [1.1, 0.0, 0.0]]))
    s.add_force(pv.DampedSprings([(0, 1)], stiffness=1e9, damping=0.0, rest_lengths=1.0))
    sim = pv.Simulation(s, RK45(max_substeps=20), dt=0.01)
    with pytest.raises(StepSizeError, match=r"in step 1 \(t = 0 s\).*max_substeps=20") as info:
        if compiled:
            sim.run(steps=10)
        else:
            sim.step()
    assert info.value.kind == "substeps" and info.value.step == 1 and sim.step_count == 0
