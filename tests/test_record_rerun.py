"""RerunSink: round trip through rerun's own chunk reader, crash safety, errors."""

from __future__ import annotations

import numpy as np
import pytest
import record_cases as rc
from rerun.chunk import RrdReader

from particleviz.record.readers import _list_values, load_recording, rrd_chunks
from particleviz.record.rerun_sink import RerunSink


def write(path, scene, frames, **kw):
    return rc.record(RerunSink(path, **kw), scene, frames)


def entity_rows(path, entity):
    """``(static_chunks, [(step, sim_time_ns, row values)])`` for one entity, via RrdReader.stream()."""
    static, rows = [], []
    for c in RrdReader(str(path)).stream():
        if c.entity_path != entity:
            continue
        rb = c.to_record_batch()
        if c.is_static:
            static.append(rb)
            continue
        data = [n for n in rb.schema.names if ":" in n]
        assert len(data) == 1, data
        steps = rb.column("step").to_pylist()
        times = rb.column("sim_time").cast("int64").to_pylist()
        rows.extend(zip(steps, times, _list_values(rb.column(data[0])), strict=True))
    return static, sorted(rows, key=lambda r: r[0])


@pytest.mark.parametrize("mode", ["columns", "log"])
@pytest.mark.parametrize("dim", [2, 3])
def test_round_trip_with_rerun_reader(tmp_path, dim, mode):
    path = tmp_path / "r.rrd"
    scene, frames = rc.scene(dim), rc.frames(40, dim)
    write(path, scene, frames, mode=mode, batch_frames=16)
    reader = RrdReader(str(path))
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    assert reader.recordings()[0].application_id == "particleviz"
    summary = reader.store().summary()  # needs the footer/manifest: the file is finalised
    kind = "Points3D" if dim == 3 else "Points2D"
    static, rows = entity_rows(path, "/particles")
    assert any(f"{kind}:radii" in rb.schema.names for rb in static)
    if dim == 2:  # drawn +y up in Rerun's 2-D view (which puts +y down); the data stay as recorded
        flips = [
            rb.column("Transform3D:scale").to_pylist()
            for rb in static
            if "Transform3D:scale" in rb.schema.names
        ]
        assert flips == [[[[1.0, -1.0, 1.0]]]]
    assert [r[0] for r in rows] == [f.step for f in frames]
    assert [r[1] for r in rows] == [round(f.time * 1e9) for f in frames]
    for (_s, _t, v), f in zip(rows, frames, strict=True):
        np.testing.assert_array_equal(v.reshape(-1, dim), f.positions.astype(np.float32))
    _static, springs = entity_rows(path, "/springs")
    assert len(springs) == len(frames)
    np.testing.assert_array_equal(
        springs[-1][2].reshape(-1, 2, dim), frames[-1].positions[scene.springs].astype(np.float32)
    )
    _static, ke = entity_rows(path, "/energy/kinetic")
    assert [float(v[0]) for _s, _t, v in ke] == [f.kinetic_energy for f in frames]
    _static, ms = entity_rows(path, "/timing/step_ms")
    np.testing.assert_allclose([float(v[0]) for _s, _t, v in ms], [1e3 * f.step_seconds for f in frames])
    for i, kind in enumerate(["plane", "sphere", "box"]):
        assert summary.count(f"/colliders/{i}_{kind} rows=1 static=True") == 1
    got_scene, got = load_recording(path)
    rc.assert_scene_equal(got_scene, scene)
    rc.assert_frames_equal(got, frames, time_tol=1e-9)


def test_no_springs_no_colliders(tmp_path):
    path = tmp_path / "plain.rrd"
    write(path, rc.scene(3, springs=False, colliders=False), rc.frames(3))
    summary = RrdReader(str(path)).store().summary()
    assert "/springs" not in summary and "/colliders" not in summary
    assert len(load_recording(path)[1]) == 3


def test_batches_are_bounded(tmp_path):
    path = tmp_path / "b.rrd"
    write(path, rc.scene(3), rc.frames(50, varying=False), batch_frames=8)
    _static, rows = entity_rows(path, "/particles")
    assert len(rows) == 50
    chunks = [c for c in rrd_chunks(path)[0] if c.entity_path == "/particles" and not c.is_static]
    assert max(c.num_rows for c in chunks) <= 8
    path2 = tmp_path / "m.rrd"
    write(path2, rc.scene(3), rc.frames(20, varying=False), max_batch_bytes=8 * 12 * 3)  # 3 frames of 8
    chunks = [c for c in rrd_chunks(path2)[0] if c.entity_path == "/particles" and not c.is_static]
    assert max(c.num_rows for c in chunks) <= 3 and sum(c.num_rows for c in chunks) == 20


def test_topology_change(tmp_path):
    path = tmp_path / "topo.rrd"
    frames = rc.frames(4, varying=False)
    frames[2].springs = np.array([[0, 3], [3, 4]])
    write(path, rc.scene(3), frames)
    _scene, got = load_recording(path)
    assert got[2].springs.tolist() == [[0, 3], [3, 4]] and got[1].springs is None
    _static, springs = entity_rows(path, "/springs")
    assert [len(v) // 6 for _s, _t, v in springs] == [3, 3, 2, 2]


def test_exception_in_loop_then_close_gives_complete_file(tmp_path):
    path = tmp_path / "exc.rrd"
    sink = RerunSink(path)
    with pytest.raises(RuntimeError, match="boom"):
        rc.write_until_failure(sink, count=10, fail_at=7)
    frames = rc.frames(10)
    RrdReader(str(path)).store()  # footer present
    _scene, got = load_recording(path)
    rc.assert_frames_equal(got, frames[:7], time_tol=1e-9)
    sink.close()  # idempotent


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_sigkill_salvage(tmp_path):
    path = str(tmp_path / "killed.rrd")
    flushed = rc.crash_run("rerun_sink", "RerunSink", path)
    with pytest.raises(Exception):  # noqa: B017 - no footer: the lazy store cannot open it
        RrdReader(path).store()
    scene, got = load_recording(path)
    assert scene.name == "synthetic" and len(scene.colliders) == 3
    assert len(got) >= flushed
    assert [f.step for f in got] == list(range(len(got)))
    np.testing.assert_array_equal(got[-1].positions, rc.projectile(50, got[-1].time, 3).astype(np.float32))


def test_truncated_file_salvage(tmp_path):
    """Cut a finished file at several points: everything before the cut that forms whole chunks survives."""
    path = tmp_path / "full.rrd"
    frames = rc.frames(60, varying=False)
    write(path, rc.scene(3), frames, batch_frames=5)
    data = path.read_bytes()
    counts = []
    for frac in (0.3, 0.6, 0.9):
        cut = tmp_path / f"cut{frac}.rrd"
        cut.write_bytes(data[: int(len(data) * frac)])
        _scene, got = load_recording(cut)
        counts.append(len(got))
        rc.assert_frames_equal(got, frames[: len(got)], time_tol=1e-9)
    assert counts == sorted(counts) and counts[-1] >= 40


@pytest.mark.parametrize("bad", ["/nonexistent-dir-xyz/out.rrd", "/proc/nonexistent-xyz/out.rrd"])
def test_unwritable_path_named(bad):
    with pytest.raises(OSError, match="nonexistent-"):
        RerunSink(bad)


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="mode"):
        RerunSink(tmp_path / "x.rrd", mode="fast")
    with pytest.raises(ValueError, match="batch_frames"):
        RerunSink(tmp_path / "x.rrd", batch_frames=0)


def test_the_recording_says_what_the_scene_is_and_what_its_colours_mean(tmp_path):
    """``/about`` holds the scene's description, integrator and dt; with a legend, hovering a particle
    in Rerun names its group (``class_ids`` into an ``AnnotationContext``), pins included."""
    import particleviz as pv

    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[0.0, 0, 1], [1, 0, 1], [2, 0, 1], [3, 0, 1]]))
    s.add_force(pv.Gravity())
    s.set_fixed([3])
    sim = pv.Simulation(s, "symplectic_euler", dt=1e-3, name="groups", description="two groups falling")
    sim.colors = np.array([[40, 200, 180], [40, 200, 180], [240, 200, 60], [240, 200, 60]], np.uint8)
    sim.legend = [("left group", (40, 200, 180)), ("right group", (240, 200, 60))]
    path = tmp_path / "groups.rrd"
    sim.run(steps=4, every=2, sinks=[RerunSink(path)])
    about, ids, labels = None, None, None
    for c in RrdReader(str(path)).stream():
        rb = c.to_record_batch()
        if c.entity_path == "/about":
            about = rb.column("TextDocument:text").to_pylist()[0][0]
        elif c.entity_path == "/particles" and "Points3D:class_ids" in rb.schema.names:
            ids = rb.column("Points3D:class_ids").to_pylist()[0]
        elif c.entity_path == "/particles" and "AnnotationContext:context" in rb.schema.names:
            labels = [d["class_description"]["info"]["label"]
                      for d in rb.column("AnnotationContext:context").to_pylist()[0][0]]
    assert about is not None and about.startswith("**groups**: two groups falling")
    assert "integrator `symplectic_euler` · dt = 1 ms · a frame every 2 steps (2 ms)" in about
    assert "- left group: rgb(40, 200, 180)\n- right group: rgb(240, 200, 60)\n- pinned" in about
    assert labels == ["left group", "right group", "pinned (fixed in place)"]
    assert ids == [0, 0, 1, 2]  # the pinned particle is drawn (and named) as pinned
    scene = load_recording(path).scene
    assert scene.description == "two groups falling" and scene.legend == sim.legend


def test_flush_puts_every_frame_written_so_far_in_the_file_with_its_energies(tmp_path):
    """``flush()`` returns with the frames' points and their scalars (sent by the side thread, in
    batches apart from the points) in the file: a copy taken while the sink is still open reads back
    every frame written so far, with its energies."""
    import shutil
    import warnings

    path, copy = tmp_path / "open.rrd", tmp_path / "copy.rrd"
    frames = rc.frames(30)
    sink = RerunSink(path, max_batch_bytes=8 * 12 * 3, flush_seconds=1e3)  # points batches of 3 frames
    sink.open(rc.scene(3))
    try:
        for f in frames[:20]:
            sink.write(f)
        sink.flush()
        assert sink.frames_flushed == 20
        shutil.copyfile(path, copy)
    finally:
        sink.close()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the copy has no footer: it is read as cut short
        got = load_recording(copy)
    assert [f.step for f in got.frames] == [f.step for f in frames[:20]]
    assert [g.kinetic_energy for g in got.frames] == [f.kinetic_energy for f in frames[:20]]
