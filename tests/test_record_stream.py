"""The streaming MCAP writer and the sinks' background writer, checked with mcap's own readers."""

from __future__ import annotations

import struct
import threading
import zlib

import numpy as np
import pytest
import record_cases as rc
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.stream_reader import CRCValidationError, StreamReader

import particleviz as pv
from particleviz.record._background import BackgroundWriter
from particleviz.record.mcap_sink import McapSink
from particleviz.record.mcap_stream import StreamingMcapWriter
from particleviz.record.readers import load_recording, mcap_records


def _write_sample(path, crc=False, chunk_size=3000):
    """50 float32 payloads on /a (two parts each), a channel added mid-file, metadata; returns payloads."""
    w = StreamingMcapWriter(path, chunk_size=chunk_size, crc=crc)
    sid = w.register_schema("raw", "", b"")
    a = w.register_channel("/a", "raw", sid)
    w.add_metadata("meta", {"k": "v"})
    payloads = []
    b = None
    for k in range(50):
        arr = np.arange(k, k + 100, dtype=np.float32)
        w.add_message(a, 1000 * k, [b"hd", arr], sequence=k)
        payloads.append(b"hd" + arr.tobytes())
        if k == 20:
            b = w.register_channel("/b", "json", 0)
        if b is not None and k > 20:
            w.add_message(b, 1000 * k + 1, [b'{"k":%d}' % k])
    w.finish()
    return payloads


@pytest.mark.parametrize("crc", [False, True])
def test_indexed_read_back(tmp_path, crc):
    path = tmp_path / "s.mcap"
    payloads = _write_sample(path, crc=crc)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        stats = summary.statistics
        assert stats.message_count == 79 and stats.channel_count == 2 and stats.metadata_count == 1
        assert stats.chunk_count == len(summary.chunk_indexes) > 5
        assert (stats.message_start_time, stats.message_end_time) == (0, 49001)
        by_topic = {c.id: c.topic for c in summary.channels.values()}
        assert {by_topic[c]: n for c, n in stats.channel_message_counts.items()} == {"/a": 50, "/b": 29}
        got = [(c.topic, m.log_time, m.sequence, m.data) for _s, c, m in reader.iter_messages()]
        assert [d for t, _lt, _q, d in got if t == "/a"] == payloads
        assert [q for t, _lt, q, _d in got if t == "/a"] == list(range(50))
        assert [m.name for m in reader.iter_metadata()] == ["meta"]
        # the chunk and message indexes let a reader seek to a time window
        window = [m.log_time for _s, _c, m in reader.iter_messages(starting_at=30000, ending_before=32000)]
        assert window == [30000, 30001, 31000, 31001]
    with open(path, "rb") as f:  # front to back, CRCs checked where written
        records = list(StreamReader(f, validate_crcs=True).records)
    assert type(records[-1]).__name__ == "Footer"
    with open(path, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if type(r).__name__ == "Chunk"]
    assert len(chunks) == len(summary.chunk_indexes)
    for c in chunks:
        assert c.uncompressed_size == len(c.data) and c.compression == ""
        assert c.uncompressed_crc == (zlib.crc32(c.data) if crc else 0)
    raw = path.read_bytes()
    # the footer's CRC covers the summary through the footer's summary_offset_start field (MCAP spec)
    summary_start, offset_start, summary_crc = struct.unpack("<QQI", raw[-8 - 20 : -8])
    assert zlib.crc32(raw[summary_start : -8 - 4]) == summary_crc


def test_chunk_crc_detects_corruption(tmp_path):
    path = tmp_path / "crc.mcap"
    payloads = _write_sample(path, crc=True)
    raw = bytearray(path.read_bytes())
    at = raw.find(payloads[10])
    raw[at + 7] ^= 0xFF  # one flipped byte in a payload
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(raw))
    with open(bad, "rb") as f, pytest.raises(CRCValidationError):
        list(make_reader(f, validate_crcs=True).iter_messages())
    # without CRCs (the default) the same corruption goes unnoticed: the price of not reading every byte
    nocrc = tmp_path / "nocrc.mcap"
    payloads = _write_sample(nocrc, crc=False)
    raw = bytearray(nocrc.read_bytes())
    raw[raw.find(payloads[10]) + 7] ^= 0xFF
    nocrc.write_bytes(bytes(raw))
    with open(nocrc, "rb") as f:
        assert len(list(make_reader(f, validate_crcs=True).iter_messages())) == 79


def test_open_chunk_is_lost_flushed_chunks_salvaged(tmp_path):
    """A process that dies with a chunk open: the stream reader keeps every flushed chunk, stops there."""
    path = tmp_path / "cut.mcap"
    w = StreamingMcapWriter(path, chunk_size=1 << 30)
    a = w.register_channel("/a", "raw", 0)
    for k in range(5):
        w.add_message(a, k, [bytes([k]) * 100])
    w.flush()
    for k in range(5, 9):
        w.add_message(a, k, [bytes([k]) * 100])
    snapshot = path.read_bytes()  # what a SIGKILL now would leave on disk
    w.finish()
    cut = tmp_path / "snapshot.mcap"
    cut.write_bytes(snapshot)
    got = []
    with open(cut, "rb") as f, pytest.raises(McapError):
        for rec in StreamReader(f).records:
            if type(rec).__name__ == "Message":
                got.append(rec.log_time)
    assert got == [0, 1, 2, 3, 4]
    records, complete = mcap_records(cut)
    assert not complete and sum(type(r).__name__ == "Message" for r in records) == 5
    with open(path, "rb") as f:  # the finished file has all nine
        assert len(list(make_reader(f).iter_messages())) == 9


def test_overwrites_and_rejects_unknown_ids(tmp_path):
    path = tmp_path / "o.mcap"
    path.write_bytes(b"old contents " * 1000)
    w = StreamingMcapWriter(path)
    with pytest.raises(ValueError, match="schema id"):
        w.register_channel("/x", "raw", 7)
    with pytest.raises(ValueError, match="channel id"):
        w.add_message(3, 0, [b"x"])
    with pytest.raises(ValueError, match="chunk_size"):
        StreamingMcapWriter(tmp_path / "z.mcap", chunk_size=0)
    a = w.register_channel("/a", "raw", 0)
    w.finish()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == 0 and [c.topic for c in summary.channels.values()] == ["/a"]
    with pytest.raises(ValueError, match="after finish"):
        w.add_message(a, 0, [b"x"])


def test_empty_and_multidimensional_payloads(tmp_path):
    path = tmp_path / "e.mcap"
    w = StreamingMcapWriter(path)
    a = w.register_channel("/a", "raw", 0)
    grid = np.arange(12, dtype=np.float32).reshape(4, 3)
    w.add_message(a, 1, [np.zeros((0, 3), np.float32), grid, b""])
    w.finish()
    with open(path, "rb") as f:
        (_s, _c, m), = make_reader(f).iter_messages()
    assert m.data == grid.tobytes()


# -- the background writer -----------------------------------------------------------------------


def test_background_jobs_in_order_and_bounded():
    done, gate = [], threading.Event()
    bg = BackgroundWriter("t", ["s1", "s2"])
    a = bg.acquire()
    bg.submit(lambda: (gate.wait(5), done.append(1)), a)
    b = bg.acquire()
    bg.submit(lambda: done.append(2), b)
    got = []
    taker = threading.Thread(target=lambda: got.append(bg.acquire()))
    taker.start()
    taker.join(0.2)
    assert taker.is_alive() and not got  # both slots in flight: acquire blocks
    gate.set()
    taker.join(5)
    assert got and got[0] in ("s1", "s2")
    bg.wait()
    assert done == [1, 2]
    bg.close()
    with pytest.raises(RuntimeError, match="after close"):
        bg.submit(lambda: None)


def test_background_error_reaches_the_caller_and_later_jobs_are_skipped():
    ran = []
    bg = BackgroundWriter("t", ["s"])

    def fail():
        raise OSError(28, "No space left on device")

    bg.submit(fail, bg.acquire())
    bg.submit(lambda: ran.append("after"))
    with pytest.raises(OSError, match="No space"):
        bg.wait()
    with pytest.raises(OSError, match="No space"):
        bg.acquire()
    with pytest.raises(OSError, match="No space"):
        bg.close()
    assert ran == [] and bg.error is not None


def test_sink_write_error_stops_the_run_and_keeps_earlier_frames(tmp_path, monkeypatch):
    """A failing disk (here: the 6th point cloud write) surfaces as the run's error; the file is closed
    with its summary and holds the frames written before."""
    from particleviz.record import mcap_stream

    real = mcap_stream.StreamingMcapWriter.add_message
    calls = {"clouds": 0}

    def flaky(self, channel_id, log_time, parts, **kw):
        if channel_id == 1:  # /particles is the first channel
            calls["clouds"] += 1
            if calls["clouds"] == 6:
                raise OSError(28, "No space left on device")
        return real(self, channel_id, log_time, parts, **kw)

    monkeypatch.setattr(mcap_stream.StreamingMcapWriter, "add_message", flaky)
    system = pv.ParticleSystem(dim=3)
    system.add_particles(rc.projectile(40, 0.0, 3), np.zeros((40, 3)))
    system.add_force(pv.Gravity((0, 0, -9.81)))
    sim = pv.Simulation(system, "symplectic_euler", 1e-3)
    path = tmp_path / "full.mcap"
    with pytest.raises(OSError, match="No space"):
        sim.run(steps=50, sinks=[McapSink(path)])
    assert sim.step_count < 50  # stopped by the error, not at the end
    _scene, frames = load_recording(path)
    assert [f.step for f in frames] == [0, 1, 2, 3, 4]
    with open(path, "rb") as f:
        assert make_reader(f).get_summary() is not None


def test_simulation_packs_into_the_sinks_buffer(tmp_path):
    """points_buffer: the frame's float32 positions are the sink's own slot; the file matches the state."""
    seen = []

    class Probe(McapSink):
        def write(self, frame):
            seen.append(frame.points32.base is self._pending.xyz or frame.points32 is self._pending.xyz)
            super().write(frame)

    rng = np.random.default_rng(2)
    system = pv.ParticleSystem(dim=3)
    system.add_particles(rng.normal(size=(300, 3)), rng.normal(size=(300, 3)))
    sim = pv.Simulation(system, "symplectic_euler", 1e-3)
    path = tmp_path / "p.mcap"
    sim.run(steps=9, sinks=[Probe(path)], every=3)
    assert seen == [True] * 4
    _scene, frames = load_recording(path)
    np.testing.assert_array_equal(frames[-1].positions, system.positions.astype(np.float32))


def test_jobs_run_on_the_worker_while_the_caller_goes_on():
    started, release, names = threading.Event(), threading.Event(), []

    def job():
        names.append(threading.current_thread().name)
        started.set()
        release.wait(10)

    bg = BackgroundWriter("particleviz-test", [1])
    bg.submit(job, bg.acquire())
    assert started.wait(10)  # the job is running and submit() has already returned to us
    release.set()
    bg.close()
    assert names == ["particleviz-test"]


def test_flush_returns_with_every_frame_in_complete_chunks(tmp_path):
    path = tmp_path / "f.mcap"
    sink = McapSink(path, flush_seconds=1e9)
    sink.open(rc.scene(3, springs=False))
    frames = rc.frames(7, varying=False)
    for f in frames:
        sink.write(f)
    sink.flush()
    assert sink.frames_flushed == 7
    records, complete = mcap_records(path)  # read while the sink is still open: no summary yet
    assert not complete
    # points, spheres (8 particles: a small scene) and energy; colliders once
    assert sum(type(r).__name__ == "Message" for r in records) == 3 * 7 + 1
    sink.close()
    _scene, got = load_recording(path)
    rc.assert_frames_equal(got, frames)


def _rerun_clouds(path, **kw):
    """{log_time: (N, 3) float32} of /particles as decoded by rerun's own (Rust) MCAP reader."""
    import pyarrow as pa
    from rerun.chunk import McapReader

    out = {}
    for chunk in McapReader(str(path), timeline_type="duration_ns", **kw).stream():
        if chunk.entity_path != "/particles":
            continue
        rb = chunk.to_record_batch()
        if "Points3D:positions" not in rb.schema.names:
            continue
        times = rb.column("message_log_time").cast(pa.int64()).to_pylist()  # duration[ns] -> ns
        for t, cell in zip(times, rb.column("Points3D:positions").to_pylist(), strict=True):
            out[t] = np.asarray(cell, dtype=np.float32)
    return out


def test_second_reader_rerun_decodes_the_streamed_point_clouds(tmp_path):
    """An independent implementation (rerun's MCAP reader, with its Foxglove decoder) reads the summary,
    the chunks and every point cloud the streaming writer wrote, also from a truncated copy."""
    from rerun.chunk import McapReader

    rng = np.random.default_rng(5)
    system = pv.ParticleSystem(dim=3)
    system.add_particles(rng.normal(size=(700, 3)), rng.normal(size=(700, 3)))
    system.add_force(pv.Gravity((0, 0, -9.81)))
    sim = pv.Simulation(system, "symplectic_euler", 1e-3)
    path = tmp_path / "r.mcap"
    sink = McapSink(path, chunk_size=40_000)
    sim.run(steps=30, sinks=[sink], every=3)
    assert sink.chunk_writer == "stream"
    info = McapReader(str(path), timeline_type="duration_ns").info()
    assert info.summary_source == "embedded" and info.statistics_present
    assert info.chunks.count > 1 and info.message_count == 2 * 11
    clouds = _rerun_clouds(path)
    _scene, frames = load_recording(path)
    t0 = min(clouds)  # log times: the wall clock at the start plus the simulated time (frame 0 at t = 0)
    assert sorted(clouds) == [t0 + round(f.time * 1e9) for f in frames]
    for f in frames:
        np.testing.assert_array_equal(clouds[t0 + round(f.time * 1e9)], f.positions)
    np.testing.assert_array_equal(clouds[max(clouds)], system.positions.astype(np.float32))
    # a file cut inside its last chunk (what SIGKILL leaves): rerun's recovery keeps the complete chunks
    raw = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[: len(raw) // 2])
    recovered = _rerun_clouds(cut, recover=True)
    assert 0 < len(recovered) < len(clouds)
    for t, xyz in recovered.items():
        np.testing.assert_array_equal(xyz, clouds[t])


def test_rerun_recovers_the_flushed_chunks_of_a_file_with_an_open_chunk(tmp_path):
    """What SIGKILL leaves mid-chunk (the open chunk's placeholder length): rerun's recovery keeps exactly
    the frames flushed before, as mcap's stream reader does."""
    path = tmp_path / "open.mcap"
    sink = McapSink(path, flush_seconds=1e9, background=False)
    sink.open(rc.scene(3, springs=False, colliders=False))
    frames = rc.frames(9, varying=False)
    for f in frames[:5]:
        sink.write(f)
    sink.flush()
    for f in frames[5:]:
        sink.write(f)
    snapshot = tmp_path / "snapshot.mcap"
    snapshot.write_bytes(path.read_bytes())
    sink.close()
    recovered = _rerun_clouds(snapshot, recover=True)
    t0 = min(recovered)  # log times: the wall clock at the start plus the simulated time (frame 0 at t = 0)
    assert sorted(recovered) == [t0 + round(f.time * 1e9) for f in frames[:5]]
    for f in frames[:5]:
        np.testing.assert_array_equal(recovered[t0 + round(f.time * 1e9)], f.positions.astype(np.float32))
    _scene, got = load_recording(snapshot)
    rc.assert_frames_equal(got, frames[:5])
