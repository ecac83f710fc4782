"""McapSink: round trip through the mcap library's own reader, crash safety, errors."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import record_cases as rc
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from particleviz.record.mcap_sink import McapSink
from particleviz.record.readers import load_recording, mcap_records

WRITERS = ["stream", "foxglove-sdk", "mcap"]


def write(path, scene, frames, **kw):
    return rc.record(McapSink(path, **kw), scene, frames)


def decoded(path, topics=None):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        out = []
        for schema, channel, message in reader.iter_messages(topics=topics):
            proto = None
            if channel.message_encoding == "protobuf":
                proto = DecoderFactory().decoder_for("protobuf", schema)(message.data)
            out.append((channel.topic, message, proto))
        meta = list(reader.iter_metadata())
    return summary, out, meta


@pytest.mark.parametrize("writer", WRITERS)
@pytest.mark.parametrize("dim", [2, 3])
def test_round_trip_with_mcap_reader(tmp_path, writer, dim):
    path = tmp_path / "r.mcap"
    scene, frames = rc.scene(dim), rc.frames(12, dim)
    before = time.time_ns()
    write(path, scene, frames, writer=writer)
    after = time.time_ns()
    summary, msgs, meta = decoded(path)
    assert summary is not None and summary.chunk_indexes and summary.statistics is not None
    topics = [t for t, _m, _p in msgs]
    assert (
        topics.count("/particles") == 12 and topics.count("/springs") == 12 and topics.count("/energy") == 12
    )
    assert topics.count("/colliders") == 1
    clouds = [(m, p) for t, m, p in msgs if t == "/particles"]
    t0 = clouds[0][0].log_time - round(frames[0].time * 1e9)  # the wall clock when the sink opened
    assert before <= t0 <= after
    for (m, p), f in zip(clouds, frames, strict=True):
        assert m.log_time == m.publish_time == t0 + round(f.time * 1e9)
        assert p.point_stride == 12 and [(x.name, x.offset) for x in p.fields] == [
            ("x", 0),
            ("y", 4),
            ("z", 8),
        ]
        xyz = np.frombuffer(p.data, np.float32).reshape(-1, 3)
        np.testing.assert_array_equal(xyz[:, :dim], f.positions.astype(np.float32))
        if dim == 2:
            assert not xyz[:, 2].any()
        assert p.timestamp.ToNanoseconds() == m.log_time
    energy = [json.loads(m.data) for t, m, _p in msgs if t == "/energy"]
    assert [e["step"] for e in energy] == [f.step for f in frames]
    assert [e["total"] for e in energy] == [f.total_energy for f in frames]
    springs = [p for t, _m, p in msgs if t == "/springs"]
    line = springs[-1].entities[0].lines[0]
    assert line.type == 2  # LINE_LIST
    pts = np.array([[q.x, q.y, q.z] for q in line.points])
    ends = pts[np.asarray(line.indices)].reshape(-1, 2, 3)[:, :, :dim]
    np.testing.assert_array_equal(ends, frames[-1].positions[scene.springs])
    colliders = next(p for t, _m, p in msgs if t == "/colliders")
    assert len(colliders.entities) == 3
    assert [m.name for m in meta] == ["particleviz.scene"]
    got_scene, got = load_recording(path)
    rc.assert_scene_equal(got_scene, scene)
    rc.assert_frames_equal(got, frames)


@pytest.mark.parametrize("background", [True, False])
def test_auto_writer_choice_and_thread_give_the_same_file_contents(tmp_path, background):
    """auto: the streaming writer without springs (uncompressed), the SDK with lz4 when springs repeat."""
    plain, sprung = tmp_path / "plain.mcap", tmp_path / "sprung.mcap"
    frames = rc.frames(30, varying=True)
    a = write(plain, rc.scene(3, springs=False), frames, background=background)
    b = write(sprung, rc.scene(3), frames, background=background)
    assert (a.chunk_writer, a.chunk_compression) == ("stream", "none")
    assert (b.chunk_writer, b.chunk_compression) == ("foxglove-sdk", "lz4")
    for path in (plain, sprung):
        _scene, got = load_recording(path)
        rc.assert_frames_equal(got, frames)
    assert a.frames_written == a.frames_flushed == 30


def test_no_springs_no_colliders(tmp_path):
    path = tmp_path / "plain.mcap"
    write(path, rc.scene(3, springs=False, colliders=False), rc.frames(3, varying=False))
    summary, msgs, _ = decoded(path)
    # 8 particles: a small scene, drawn as spheres too
    assert {c.topic for c in summary.channels.values()} == {"/particles", "/particle_spheres", "/energy"}
    assert len(msgs) == 9


@pytest.mark.parametrize("writer", WRITERS)
@pytest.mark.parametrize("compression,tag", [("lz4", "lz4"), ("zstd", "zstd"), ("none", "")])
def test_compression_and_chunk_index(tmp_path, writer, compression, tag):
    path = tmp_path / f"c_{compression}.mcap"
    frames = rc.frames(200, varying=False)
    if writer == "stream" and compression != "none":
        with pytest.raises(ValueError, match="uncompressed"):
            McapSink(path, compression=compression, writer=writer)
        return
    write(path, rc.scene(3), frames, compression=compression, chunk_size=4096, writer=writer)
    summary, msgs, _ = decoded(path, topics=["/particles"])
    assert len(summary.chunk_indexes) > 1, "small chunk_size must give several chunks"
    assert {c.compression for c in summary.chunk_indexes} == {tag}
    # every chunk holding messages has message indexes (the SDK may put only schemas in the first)
    assert sum(c.message_index_length > 0 for c in summary.chunk_indexes) >= len(summary.chunk_indexes) - 1
    assert len(msgs) == 200
    # the index lets a reader seek: a time window yields only its frames (0.1-0.2 s into the run)
    t0 = msgs[0][1].log_time
    with open(path, "rb") as f:
        window = list(
            make_reader(f).iter_messages(
                topics=["/particles"], starting_at=t0 + 100_000_000, ending_before=t0 + 200_000_000
            )
        )
    assert len(window) == 50  # frames every 2 ms


def test_topology_change(tmp_path):
    path = tmp_path / "topo.mcap"
    frames = rc.frames(4, varying=False)
    frames[2].springs = np.array([[0, 3], [3, 4]])
    write(path, rc.scene(3), frames)
    _scene, got = load_recording(path)
    assert got[2].springs.tolist() == [[0, 3], [3, 4]] and got[1].springs is None
    summary, msgs, _ = decoded(path, topics=["/springs"])
    line = msgs[-1][2].entities[0].lines[0]
    assert len(line.indices) == 4


def test_exception_in_loop_then_close_gives_complete_file(tmp_path):
    path = tmp_path / "exc.mcap"
    sink = McapSink(path)
    with pytest.raises(RuntimeError, match="boom"):
        rc.write_until_failure(sink, count=10, fail_at=7)
    frames = rc.frames(10)
    summary, msgs, _ = decoded(path, topics=["/particles"])
    assert summary is not None and summary.statistics is not None and len(msgs) == 7
    _scene, got = load_recording(path)
    rc.assert_frames_equal(got, frames[:7])
    sink.close()  # idempotent


@pytest.mark.parametrize("writer", ["foxglove-sdk", "stream"])
def test_sigkill_salvage(tmp_path, writer):
    path = str(tmp_path / "killed.mcap")
    flushed = rc.crash_run("mcap_sink", "McapSink", path, sink_args=f", writer={writer!r}",
                           springs=writer != "stream")
    records, complete = mcap_records(path)
    assert not complete
    with pytest.raises(Exception):  # noqa: B017 - the summary is gone; a seeking read must fail
        with open(path, "rb") as f:
            list(make_reader(f).iter_messages())
    scene, got = load_recording(path)
    assert scene.name == "synthetic" and len(scene.colliders) == 3
    assert len(got) >= flushed
    assert [f.step for f in got] == list(range(len(got)))
    np.testing.assert_array_equal(got[-1].positions, rc.projectile(50, got[-1].time, 3).astype(np.float32))


@pytest.mark.parametrize("bad", ["/nonexistent-dir-xyz/out.mcap", "/proc/nonexistent-xyz/out.mcap"])
def test_unwritable_path_named(bad):
    with pytest.raises(OSError, match="nonexistent-"):
        McapSink(bad)


def test_path_is_directory(tmp_path):
    with pytest.raises(IsADirectoryError, match=str(tmp_path)):
        McapSink(tmp_path)


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="compression"):
        McapSink(tmp_path / "x.mcap", compression="gzip")
    with pytest.raises(ValueError, match="writer"):
        McapSink(tmp_path / "x.mcap", writer="nope")
    with pytest.raises(ValueError, match="slots"):
        McapSink(tmp_path / "x.mcap", slots=0)
