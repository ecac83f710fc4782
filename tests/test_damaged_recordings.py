"""Issue 24, items 7, 8 and 15: a damaged recording gives every intact frame, says it is damaged, and
never kills the process that reads it; ``view`` and ``run`` name a directory as one; a bad
``NUMBA_NUM_THREADS`` is one line.

The truth for "intact frames" is the undamaged file read by the libraries' own readers (rerun's
``RrdReader``, ``mcap``'s reader); the damage is one flipped bit or byte, placed where the trial that
filed the issue found it: the footer, a message's kind, an Arrow IPC body length (rerun aborted the
process), the MCAP summary's schema copy.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from test_cli import assert_one_line_error, cli_in_process, run_cli

import particleviz as pv
from particleviz.record import McapSink, RerunSink, load_recording
from particleviz.record._rrd_check import _fields, scan_rrd
from particleviz.record.readers import RecordingWarning

pytestmark = pytest.mark.timeout(120)

FRAMES = 21


def _sim() -> pv.Simulation:
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.random.default_rng(1).random((20, 3)))
    s.add_force(pv.Gravity())
    return pv.Simulation(s, "symplectic_euler", dt=1e-3)


def _record(tmp_path: Path, suffix: str, steps: int = 2 * (FRAMES - 1)) -> Path:
    path = tmp_path / f"whole{suffix}"
    # a batch a frame: every frame's positions in messages of their own
    sink = RerunSink(path, flush_seconds=1e-6) if suffix == ".rrd" else McapSink(path, chunk_size=2048)
    _sim().run(steps=steps, every=2, sinks=[sink])
    return path


def _damaged(tmp_path: Path, src: Path, edit) -> Path:
    data = bytearray(src.read_bytes())
    edit(data)
    out = tmp_path / f"damaged{src.suffix}"
    out.write_bytes(bytes(data))
    return out


def _read(path: Path):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rec = load_recording(path)
    return rec, [w for w in caught if issubclass(w.category, RecordingWarning)]


def _assert_intact(got, whole, lost: set[int] = frozenset()) -> None:
    """``got`` holds every frame of ``whole`` but those of ``lost``, with exactly its positions and
    times, and its energies or nan (an energy lost with a damaged message) but never another value."""
    want = [f for f in whole.frames if f.step not in lost]
    assert [f.step for f in got.frames] == [f.step for f in want]
    for a, b in zip(got.frames, want, strict=True):
        np.testing.assert_array_equal(a.positions, b.positions)
        assert a.time == b.time, (a.step, a.time, b.time)
        for e in ("kinetic_energy", "potential_energy"):
            assert np.isnan(getattr(a, e)) or getattr(a, e) == getattr(b, e), (a.step, e)


def _messages(path: Path):
    """``(offset, kind, length)`` of the messages, and the footer (End) message's offset."""
    scan = scan_rrd(path)
    assert scan.clean and scan.footer is not None
    return [(m.offset, m.kind, m.length) for m in scan.messages], scan.footer.offset


def _arrow_ipc(data: bytes | bytearray, off: int, length: int) -> tuple[dict, bytes]:
    import pyarrow as pa

    fields = _fields(bytes(data[off + 16 : off + 16 + length]))
    raw = pa.Codec("lz4_raw").decompress(fields[5][1], decompressed_size=fields[3][1]).to_pybytes()
    return fields, raw


def _entity(raw: bytes) -> str:
    import pyarrow as pa

    meta = pa.ipc.open_stream(raw).schema.metadata or {}
    return meta.get(b"rerun:entity_path", b"").decode()


def _encode(fields: dict) -> bytes:
    def varint(n: int) -> bytes:
        out = bytearray()
        while True:
            out.append((n & 0x7F) | (0x80 if n > 0x7F else 0))
            n >>= 7
            if not n:
                return bytes(out)

    out = b""
    for num, (wire, v) in fields.items():
        out += varint(num << 3 | wire)
        out += varint(v) if wire == 0 else (varint(len(v)) + bytes(v) if wire == 2 else bytes(v))
    return out


def _with_huge_body_length(data: bytearray, off: int, length: int) -> bytearray:
    """The file with the message at ``off`` re-encoded so that its Arrow record batch declares a body
    2**48 bytes longer than it is (one flipped bit of the IPC metadata: what made rerun abort)."""
    import pyarrow as pa

    fields, raw = _arrow_ipc(data, off, length)
    reader = pa.ipc.MessageReader.open_stream(raw)
    body = None
    for m in reader:
        if m.type == "record batch":
            body = m.body.size
    assert body
    at = raw.rfind(struct.pack("<q", body))
    assert at > 0
    bad = bytearray(raw)
    bad[at + 6] ^= 0x01
    fields[5] = (2, pa.Codec("lz4_raw").compress(bytes(bad)).to_pybytes())
    payload = _encode(fields)
    data = data[:off] + struct.pack("<QQ", 2, len(payload)) + payload + data[off + 16 + length :]
    return data[: _footer_offset(data)]  # without the footer (as a killed writer leaves it): rerun then
    #                                      decodes every message, where the old reader aborted


def _footer_offset(data: bytearray) -> int:
    off = 12
    while off < len(data):
        kind, length = struct.unpack_from("<QQ", data, off)
        if kind == 0:
            return off
        off += 16 + length
    return off


def _positions_messages(path: Path) -> list[tuple[int, int]]:
    data = path.read_bytes()
    msgs, _ = _messages(path)
    return [(o, n) for o, k, n in msgs if k == 2 and _entity(_arrow_ipc(data, o, n)[1]) == "/particles"]


# -- item 7: the intact frames of a damaged .rrd ---------------------------------------------------------


def test_a_flipped_bit_in_the_rrd_footer_keeps_every_frame(tmp_path):
    whole_path = _record(tmp_path, ".rrd")
    whole = load_recording(whole_path)
    assert whole.complete and len(whole.frames) == FRAMES
    _, footer = _messages(whole_path)
    bad = _damaged(tmp_path, whole_path, lambda d: d.__setitem__(footer + 60, d[footer + 60] ^ 0x10))
    got, warned = _read(bad)
    _assert_intact(got, whole)  # was 0 of 21 frames
    assert not got.complete and "damaged" in got.problem and warned


def test_a_flipped_bit_in_a_message_kind_keeps_every_frame_and_says_so(tmp_path):
    whole_path = _record(tmp_path, ".rrd")
    whole = load_recording(whole_path)
    off, _n = _positions_messages(whole_path)[FRAMES // 2]
    bad = _damaged(tmp_path, whole_path, lambda d: d.__setitem__(off, d[off] ^ 0x01))  # kind 2 -> 3
    got, warned = _read(bad)
    _assert_intact(got, whole)  # was complete=True with 0 frames and no warning
    assert not got.complete and "damaged kind" in got.problem and warned


def test_a_damaged_positions_message_loses_its_frame_only(tmp_path):
    whole_path = _record(tmp_path, ".rrd")
    whole = load_recording(whole_path)
    off, n = _positions_messages(whole_path)[5]
    data = bytearray(whole_path.read_bytes())
    lost = {int(s) for s in _steps_of(data, off, n)}
    bad = _damaged(tmp_path, whole_path, lambda d: d.__setitem__(slice(off + 16 + n // 2, off + 20 + n // 2),
                                                                  b"\xff\xff\xff\xff"))
    got, warned = _read(bad)
    _assert_intact(got, whole, lost)  # the frames after the damage are there too
    assert not got.complete and warned and len(lost) == 1


def _with_flipped_value(data: bytearray, off: int, length: int, value: bytes, bit: int) -> bytearray:
    """The file with bit ``bit`` of ``value`` (bytes found once in the message at ``off``'s Arrow IPC)
    flipped and the message re-encoded as the writer would (so the damage decodes)."""
    import pyarrow as pa

    fields, raw = _arrow_ipc(data, off, length)
    at = raw.find(value)
    assert at >= 0 and raw.find(value, at + 1) < 0
    bad = bytearray(raw)
    bad[at + bit // 8] ^= 1 << (bit % 8)
    fields[3] = (0, len(bad))
    fields[5] = (2, pa.Codec("lz4_raw").compress(bytes(bad)).to_pybytes())
    payload = _encode(fields)
    return data[:off] + struct.pack("<QQ", 2, len(payload)) + payload + data[off + 16 + length :]


def _entity_messages(path: Path, entity: str) -> list[tuple[int, int]]:
    data = path.read_bytes()
    msgs, _ = _messages(path)
    return [(o, n) for o, k, n in msgs if k == 2 and _entity(_arrow_ipc(data, o, n)[1]) == entity]


def test_a_flipped_bit_in_an_energy_is_found_and_the_frame_kept(tmp_path):
    """The energies had no checksum: a flipped mantissa bit came back as a slightly different energy,
    ``complete=True``; now the energy is nan, the frame (positions and time) kept, and the file is
    named damaged."""
    whole_path = _record(tmp_path, ".rrd")
    whole = load_recording(whole_path)
    data = bytearray(whole_path.read_bytes())
    off, n = _entity_messages(whole_path, "/energy/kinetic")[FRAMES // 2]
    (step,) = _steps_of(data, off, n)
    frame = next(f for f in whole.frames if f.step == step)
    value = struct.pack("<d", frame.kinetic_energy)
    bad = tmp_path / "energy.rrd"
    bad.write_bytes(bytes(_with_flipped_value(data, off, n, value, bit=3)))  # a low mantissa bit
    got, warned = _read(bad)
    _assert_intact(got, whole)  # every frame, none altered
    kept = next(f for f in got.frames if f.step == step)
    assert np.isnan(kept.kinetic_energy)
    assert not got.complete and warned and f"energies of step {step} fail" in got.problem


def test_a_flipped_bit_in_a_frame_time_loses_that_frame_only(tmp_path):
    """The frame times had no checksum: a flipped bit in a ``/particles`` row's ``sim_time`` moved the
    frame in time, silently; now that one frame is dropped and named."""
    whole_path = _record(tmp_path, ".rrd")
    whole = load_recording(whole_path)
    data = bytearray(whole_path.read_bytes())
    off, n = _positions_messages(whole_path)[FRAMES // 2]
    (step,) = _steps_of(data, off, n)
    frame = next(f for f in whole.frames if f.step == step)
    value = struct.pack("<q", int(round(frame.time * 1e9)))
    bad = tmp_path / "time.rrd"
    bad.write_bytes(bytes(_with_flipped_value(data, off, n, value, bit=0)))
    got, warned = _read(bad)
    _assert_intact(got, whole, {step})
    assert not got.complete and warned and f"time of step {step} fails" in got.problem


def test_a_flipped_bit_in_a_velocity_drops_that_frame_velocities_only(tmp_path):
    """``load_velocities`` read with rerun's own reader, unchecked (and a damaged file could abort it);
    it now reads through ``load_recording``: the frame keeps its positions, loses its velocities."""
    from particleviz.record.velocities import load_velocities

    whole_path = _record(tmp_path, ".rrd")
    whole = load_recording(whole_path)
    whole_v = load_velocities(whole_path)
    assert sorted(whole_v) == [f.step for f in whole.frames]
    data = bytearray(whole_path.read_bytes())
    off, n = _positions_messages(whole_path)[FRAMES // 2]
    (step,) = _steps_of(data, off, n)
    value = whole_v[step].tobytes()  # the frame's float32 velocities, found once in its message
    bad = tmp_path / "velocity.rrd"  # a low mantissa bit of particle 5's v_z
    bad.write_bytes(bytes(_with_flipped_value(data, off, n, value, bit=8 * (5 * 12 + 8) + 3)))
    got, warned = _read(bad)
    _assert_intact(got, whole)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        got_v = load_velocities(bad)
    assert any(f"velocities of step {step} fail" in str(w.message) for w in caught)
    assert sorted(got_v) == sorted(set(whole_v) - {step})
    for s, v in got_v.items():
        np.testing.assert_array_equal(v, whole_v[s])


def test_checksums_sent_apart_from_their_points_still_find_the_damaged_frame(tmp_path):
    """``RerunSink`` sends the points in batches of a few big frames and the per-frame scalars
    (energies, checksums) in batches of up to ``batch_frames`` frames, the checksums computed on a side
    thread: here every batch of points holds one frame, the 21 frames' scalars one batch. The reader
    checks every frame's positions and velocities against its checksum (a checksum paired with another
    frame fails), and a flipped bit in one frame's positions is found in exactly that frame."""
    from particleviz.record.velocities import load_velocities

    path = tmp_path / "apart.rrd"
    sink = RerunSink(path, max_batch_bytes=20 * 12, flush_seconds=1e3)
    _sim().run(steps=2 * (FRAMES - 1), every=2, sinks=[sink])
    whole = load_recording(path)
    assert whole.complete and len(whole.frames) == FRAMES
    assert sorted(load_velocities(path)) == [f.step for f in whole.frames]  # every frame's checked
    frames = _positions_messages(path)[1:]  # after the static radii and colours
    assert len(frames) == FRAMES  # a batch of points a frame
    assert len(_entity_messages(path, "/energy/kinetic")) == 2  # the series' static style, one batch
    data = bytearray(path.read_bytes())
    off, n = frames[7]
    (step,) = _steps_of(data, off, n)
    frame = next(f for f in whole.frames if f.step == step)
    bad = tmp_path / "positions.rrd"  # a low mantissa bit of particle 5's z
    value = frame.positions.astype(np.float32).tobytes()
    bad.write_bytes(bytes(_with_flipped_value(data, off, n, value, bit=8 * (5 * 12 + 8) + 3)))
    got, warned = _read(bad)
    assert warned and not got.complete and f"positions of step {step} fail" in got.problem
    _assert_intact(got, whole, {step})


def _steps_of(data: bytearray, off: int, n: int) -> list[int]:
    import pyarrow as pa

    _f, raw = _arrow_ipc(data, off, n)
    table = pa.ipc.open_stream(raw).read_all()
    return table.column("step").to_pylist()


# -- item 8: a damaged .rrd never kills the caller -------------------------------------------------------

_CHILD = """
import json, sys, warnings
warnings.simplefilter("ignore")
from particleviz.record import load_recording
rec = load_recording(sys.argv[1])
print(json.dumps({"steps": [f.step for f in rec.frames], "complete": rec.complete, "problem": rec.problem}))
"""


def _load_in_child(path: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(Path(pv.__file__).parents[1]))
    return subprocess.run([sys.executable, "-c", _CHILD, str(path)], capture_output=True, text=True,
                          timeout=100, env=env)


def test_an_arrow_body_length_rerun_would_allocate_does_not_kill_the_reader(tmp_path):
    whole_path = _record(tmp_path, ".rrd")
    whole = load_recording(whole_path)
    off, n = _positions_messages(whole_path)[7]
    data = bytearray(whole_path.read_bytes())
    lost = set(_steps_of(data, off, n))
    bad = tmp_path / "abort.rrd"
    bad.write_bytes(bytes(_with_huge_body_length(data, off, n)))
    r = _load_in_child(bad)  # the old reader died here with SIGABRT ("memory allocation ... failed")
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert out["steps"] == [f.step for f in whole.frames if f.step not in lost]
    assert not out["complete"] and "does not decode" in out["problem"]
    got = load_recording(bad)  # and in this very process
    _assert_intact(got, whole, lost)


_MANY = """
import json, sys, warnings
warnings.simplefilter("ignore")
from particleviz.record import load_recording
for p in sys.argv[1:]:
    rec = load_recording(p)
    print(json.dumps({"path": p, "steps": [f.step for f in rec.frames], "complete": rec.complete,
                      "problem": rec.problem}), flush=True)
"""


@pytest.mark.slow  # 30 damaged files, most read through the child decoder (~60 s)
@pytest.mark.timeout(400)
def test_random_bit_flips_never_kill_the_reader_nor_alter_positions(tmp_path):
    whole_path = _record(tmp_path, ".rrd")
    whole = load_recording(whole_path)
    steps = [f.step for f in whole.frames]
    data = whole_path.read_bytes()
    rng = np.random.default_rng(24)
    paths, flips = [], {}
    for i in range(30):
        at, bit = int(rng.integers(len(data))), int(rng.integers(8))
        bad = bytearray(data)
        bad[at] ^= 1 << bit
        p = tmp_path / f"flip{i}.rrd"
        p.write_bytes(bytes(bad))
        paths.append(str(p))
        flips[str(p)] = (at, bit)
    env = dict(os.environ, PYTHONPATH=str(Path(pv.__file__).parents[1]))
    r = subprocess.run([sys.executable, "-c", _MANY, *paths], capture_output=True, text=True, timeout=380,
                       env=env)
    done = [json.loads(line) for line in r.stdout.splitlines()]
    assert r.returncode == 0, (flips[paths[len(done)]] if len(done) < len(paths) else None, r.stderr[-1500:])
    lossless = 0
    for out in done:
        where = flips[out["path"]]
        assert set(out["steps"]) <= set(steps), where
        if out["steps"] != steps:
            assert not out["complete"] and out["problem"], (where, out)
        lossless += out["steps"] == steps
        got = load_recording(out["path"])  # the same in this process, with exactly the original positions
        _assert_intact(got, whole, set(steps) - set(out["steps"]))
    assert lossless >= len(done) // 2  # most single flips lose no frame (the old reader lost them all)


def _ipc_stream_with(patch) -> tuple[bytes, bytes]:
    """An Arrow IPC stream of one float64 column without nulls (as a recording's energies are), and the
    same stream with ``patch(buf, metadata_of_kind)`` applied to its flatbuffer metadata in place."""
    import pyarrow as pa

    batch = pa.record_batch([pa.array([1.0, 2.0, 3.0])], names=["x"])
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, batch.schema) as writer:
        writer.write_batch(batch)
    raw = sink.getvalue().to_pybytes()
    patched = bytearray(raw)
    for message in pa.ipc.MessageReader.open_stream(raw):
        meta = message.metadata.to_pybytes()
        at = raw.index(meta)
        fixed = bytearray(meta)
        patch(fixed, message.type)
        patched[at:at + len(meta)] = fixed
    return raw, bytes(patched)


def _ipc_messages(stream: bytes) -> list[tuple[str, bytes, int]]:
    import pyarrow as pa

    return [(m.type, m.metadata.to_pybytes(), m.body.size if m.body is not None else 0)
            for m in pa.ipc.MessageReader.open_stream(stream)]


def test_ipc_metadata_that_pyarrow_accepts_and_rerun_aborts_on_is_damage():
    """The two panics inside rerun's arrow-rs that a bit-flip search found (see _ipc_check): a buffer
    beyond the body, which pyarrow never reads (the validity bitmap of a column without nulls), and a
    FloatingPoint precision out of range. pyarrow reads and fully validates both streams; the check
    names both; an intact stream passes."""
    import pyarrow as pa

    from particleviz.record._ipc_check import _Buf, check_ipc_metadata

    def long_validity(meta: bytearray, kind: str) -> None:
        if kind == "record batch":
            buf = _Buf(bytes(meta))
            batch = buf.table(buf.deref(buf.field(buf.table(buf.deref(0)), 2)))
            start, count = buf.vector(buf.field(batch, 2))
            assert count >= 2 and buf.read("<q", start + 8) == 0  # no nulls: an empty validity bitmap
            struct.pack_into("<q", meta, start + 8, 1 << 54)

    def bad_precision(meta: bytearray, kind: str) -> None:
        if kind == "schema":
            buf = _Buf(bytes(meta))
            schema = buf.table(buf.deref(buf.field(buf.table(buf.deref(0)), 2)))
            start, _count = buf.vector(buf.field(schema, 1))
            field = buf.table(buf.deref(start))
            float_type = buf.table(buf.deref(buf.field(field, 3)))
            at = buf.field(float_type, 0)
            assert buf.read("<h", at) == 2  # DOUBLE
            struct.pack_into("<h", meta, at, 64)

    for patch, words in ((long_validity, "beyond the body"), (bad_precision, "has the value 64")):
        raw, bad = _ipc_stream_with(patch)
        assert all(check_ipc_metadata(*m) is None for m in _ipc_messages(raw))
        for batch in pa.ipc.open_stream(bad):  # pyarrow is lenient about both
            batch.validate(full=True)
        problems = [check_ipc_metadata(*m) for m in _ipc_messages(bad)]
        assert any(p is not None and words in p for p in problems), problems


# -- item 7: the MCAP summary's schema copy ---------------------------------------------------------------


def test_a_flipped_byte_in_the_mcap_summary_schema_keeps_every_frame(tmp_path):
    whole_path = _record(tmp_path, ".mcap")
    whole = load_recording(whole_path)
    assert whole.complete and len(whole.frames) == FRAMES
    data = whole_path.read_bytes()
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]
    op, length = struct.unpack_from("<BQ", data, summary_start)
    assert op == 0x03  # the summary opens with the schemas
    at = None
    while data[summary_start] == 0x03:  # the point cloud's schema: id u16, then name, encoding, data
        name_len = struct.unpack_from("<I", data, summary_start + 11)[0]
        name = data[summary_start + 15 : summary_start + 15 + name_len]
        if name == b"foxglove.PointCloud":
            enc = summary_start + 15 + name_len
            body = enc + 4 + struct.unpack_from("<I", data, enc)[0] + 4
            at = body + 40  # inside its FileDescriptorSet
        summary_start += 9 + struct.unpack_from("<Q", data, summary_start + 1)[0]
    assert at is not None
    bad = _damaged(tmp_path, whole_path, lambda d: d.__setitem__(at, d[at] ^ 0xFF))
    got, warned = _read(bad)  # raised DecodeError / TypeError before
    _assert_intact(got, whole)
    assert not got.complete and "summary" in got.problem and warned


# -- the command line ------------------------------------------------------------------------------------


def test_view_of_a_file_with_no_intact_frame_says_it_is_damaged(tmp_path):
    whole_path = _record(tmp_path, ".rrd", steps=4)
    data = bytearray(whole_path.read_bytes())
    for off, n in reversed(_positions_messages(whole_path)):  # every frame's positions damaged
        data = _with_huge_body_length(data, off, n)
    bad = tmp_path / "none.rrd"
    bad.write_bytes(bytes(data))
    r = run_cli("view", str(bad), cwd=tmp_path, timeout=60)
    assert r.returncode == 2
    line = assert_one_line_error(r.stderr, "holds no intact frame", "damaged")
    assert "not a particleviz recording" not in line


def test_view_and_run_name_a_directory_as_one(tmp_path):
    d = tmp_path / "recs"
    d.mkdir()
    r = cli_in_process("view", str(d), cwd=tmp_path)
    assert r.returncode == 2
    assert_one_line_error(r.stderr, "is a directory with no recording")
    (d / "a.rrd").write_bytes(b"x")
    (d / "b.mcap").write_bytes(b"y")
    r = cli_in_process("view", str(d), cwd=tmp_path)
    assert r.returncode == 2
    assert_one_line_error(r.stderr, "is a directory with 2 recordings", "a.rrd", "b.mcap")
    r = cli_in_process("run", str(d), cwd=tmp_path)
    assert r.returncode == 2
    line = assert_one_line_error(r.stderr, "is a directory")
    assert "not found" not in line


def test_view_of_a_directory_with_one_recording_replays_it(tmp_path):
    from particleviz.cli.view import _recording_path

    d = tmp_path / "recs"
    d.mkdir()
    (d / "only.mcap").write_bytes(b"x")
    (d / "notes.txt").write_text("not a recording")
    assert _recording_path(d) == d / "only.mcap"


@pytest.mark.parametrize("value", ["0", "-3"])
def test_a_bad_numba_num_threads_is_one_line_even_for_list(tmp_path, value):
    env = dict(os.environ, NUMBA_NUM_THREADS=value)
    for cmd in ([sys.executable, "-m", "particleviz", "list"],):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path)
        assert r.returncode == 2, r.stderr
        assert_one_line_error(r.stderr, f"NUMBA_NUM_THREADS={value}", "at least 1")


def _mcap_cut_short(tmp_path: Path):
    """``(whole, cut, chunks)``: a recording read whole, its file as a killed writer leaves it (no
    summary, the end cut) and the ``(offset, length)`` of that file's whole chunk records."""
    whole_path = _record(tmp_path, ".mcap")
    whole = load_recording(whole_path)
    data = whole_path.read_bytes()
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]
    cut = bytearray(data[: summary_start - 20])
    chunks, off = [], 8
    while off + 9 <= len(cut):
        op, length = struct.unpack_from("<BQ", cut, off)
        if off + 9 + length > len(cut):
            break
        if op == 0x06:
            chunks.append((off, length))
        off += 9 + length
    assert len(chunks) >= 4
    return whole, cut, chunks


def test_a_damaged_chunk_in_an_mcap_cut_short_loses_that_chunk_only(tmp_path):
    whole, cut, chunks = _mcap_cut_short(tmp_path)
    at, length = chunks[len(chunks) // 2]
    cut[at + 9 + length - 40] ^= 0xFF  # inside the chunk's records: its CRC no longer matches
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(bytes(cut))
    got, warned = _read(bad)
    assert not got.complete and "damaged" in got.problem and warned
    lost = {f.step for f in whole.frames} - {f.step for f in got.frames}
    assert lost and len(lost) < FRAMES // 2
    assert max(lost) < got.frames[-1].step  # frames after the damaged chunk are read (were lost)
    _assert_intact(got, whole, lost | {f.step for f in whole.frames if f.step > got.frames[-1].step})


@pytest.mark.parametrize("edit", ["beyond the file", "longer", "shorter"])
def test_a_damaged_chunk_length_in_an_mcap_cut_short_loses_that_chunk_only(tmp_path, edit):
    """A chunk's record length is not covered by its CRC: a damaged one used to end the front-to-back
    read there, losing every intact chunk after it; now the next whole chunk is found."""
    whole, cut, chunks = _mcap_cut_short(tmp_path)
    at, length = chunks[len(chunks) // 2]
    undamaged = tmp_path / "undamaged_cut.mcap"
    undamaged.write_bytes(bytes(cut))
    ref = load_recording(undamaged)
    damaged = {"beyond the file": 1 << 40, "longer": length + 7, "shorter": length - 7}[edit]
    struct.pack_into("<Q", cut, at + 1, damaged)
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(bytes(cut))
    got, warned = _read(bad)
    assert not got.complete and "length field is damaged" in got.problem and warned
    lost = {f.step for f in ref.frames} - {f.step for f in got.frames}
    assert lost and len(lost) < FRAMES // 4  # the frames of the one damaged chunk
    after = [f.step for f in ref.frames if f.step > max(lost)]
    assert after and after == [f.step for f in got.frames if f.step > max(lost)]  # were all lost
    _assert_intact(got, whole, lost | {f.step for f in whole.frames if f.step > ref.frames[-1].step})
