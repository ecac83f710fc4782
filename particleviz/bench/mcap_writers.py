"""Benchmark: which MCAP writer is faster for ``foxglove.PointCloud`` frames?

Writes ``frames`` point clouds of ``points`` float32 (x, y, z) points (chunks uncompressed by default,
``--compression lz4`` to compare compressed writers) through

* ``mcap-protobuf``: ``mcap_protobuf.writer.Writer`` + ``foxglove_schemas_protobuf`` messages
  (``SerializeToString`` per frame);
* ``mcap-raw``: ``mcap.writer.Writer`` with the protobuf bytes assembled by hand (cached header + raw
  point bytes);
* ``foxglove-sdk``: ``foxglove.open_mcap`` + ``PointCloudChannel`` (Rust writer) in a private context;
* ``stream``: :class:`particleviz.record.mcap_stream.StreamingMcapWriter` (uncompressed only), the points
  written from their own buffer;
* ``McapSink[...]``: the sink itself with each backend (frames handed over as float64, as a simulation
  does), on its worker thread;

then checks every file opens with ``mcap.reader.make_reader``, has a summary with a chunk index and the
right message count, and decodes the last message. Prints wall seconds per writer (incl. close)::

    .venv/bin/python -m particleviz.bench.mcap_writers [--points 100000] [--frames 200]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from mcap.writer import CompressionType


def _frames(points: int, frames: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    base = rng.random((points, 3), dtype=np.float32)
    # a few distinct arrays, reused: generating data is not what we time
    return [base + np.float32(0.001 * k) for k in range(min(frames, 8))]


def write_mcap_protobuf(path: str, clouds: list[np.ndarray], frames: int, chunk_size: int, comp: str) -> None:
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
    from mcap_protobuf.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=_mcap_compression(comp))
        fields = [
            PackedElementField(name=n, offset=4 * i, type=PackedElementField.FLOAT32)
            for i, n in enumerate("xyz")
        ]
        for k in range(frames):
            msg = PointCloud(frame_id="world", point_stride=12, fields=fields)
            msg.pose.orientation.w = 1.0
            t = k * 1_000_000
            msg.timestamp.FromNanoseconds(t)
            msg.data = clouds[k % len(clouds)].tobytes()
            w.write_message("/particles", msg, log_time=t, publish_time=t)
        w.finish()


def write_mcap_raw(path: str, clouds: list[np.ndarray], frames: int, chunk_size: int, comp: str) -> None:
    from mcap.writer import Writer

    from ..record.mcap_encode import PointCloudEncoder, descriptor_set

    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=_mcap_compression(comp))
        w.start(profile="", library="particleviz-bench")
        sid = w.register_schema("foxglove.PointCloud", "protobuf", descriptor_set("PointCloud"))
        cid = w.register_channel("/particles", "protobuf", sid)
        enc = PointCloudEncoder(frame_id="world")
        for k in range(frames):
            t = k * 1_000_000
            w.add_message(cid, log_time=t, publish_time=t, data=enc.encode(clouds[k % len(clouds)], t))
        w.finish()


def write_foxglove_sdk(path: str, clouds: list[np.ndarray], frames: int, chunk_size: int, comp: str) -> None:
    import foxglove
    from foxglove.channels import PointCloudChannel
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions
    from foxglove.messages import (
        PackedElementField,
        PackedElementFieldNumericType,
        PointCloud,
        Pose,
        Quaternion,
        Timestamp,
        Vector3,
    )

    ctx = foxglove.Context()
    opts = MCAPWriteOptions(compression=MCAPCompression.Lz4 if comp == "lz4" else None, chunk_size=chunk_size)
    writer = foxglove.open_mcap(path, allow_overwrite=True, context=ctx, writer_options=opts)
    ch = PointCloudChannel("/particles", context=ctx)
    f32 = PackedElementFieldNumericType.Float32
    fields = [PackedElementField(name=n, offset=4 * i, type=f32) for i, n in enumerate("xyz")]
    pose = Pose(position=Vector3(x=0, y=0, z=0), orientation=Quaternion(x=0, y=0, z=0, w=1))
    for k in range(frames):
        t = k * 1_000_000
        msg = PointCloud(
            timestamp=Timestamp(sec=t // 1_000_000_000, nsec=t % 1_000_000_000),
            frame_id="world",
            pose=pose,
            point_stride=12,
            fields=fields,
            data=clouds[k % len(clouds)].tobytes(),
        )
        ch.log(msg, log_time=t)
    writer.close()


def write_stream(path: str, clouds: list[np.ndarray], frames: int, chunk_size: int, comp: str) -> None:
    from ..record.mcap_encode import PointCloudEncoder, descriptor_set
    from ..record.mcap_stream import StreamingMcapWriter

    w = StreamingMcapWriter(path, chunk_size=chunk_size, library="particleviz-bench")
    sid = w.register_schema("foxglove.PointCloud", "protobuf", descriptor_set("PointCloud"))
    cid = w.register_channel("/particles", "protobuf", sid)
    enc = PointCloudEncoder(frame_id="world")
    for k in range(frames):
        t = k * 1_000_000
        w.add_message(cid, t, enc.parts(clouds[k % len(clouds)], t))
    w.finish()


def _mcap_compression(comp: str) -> CompressionType:
    from mcap.writer import CompressionType

    return CompressionType.LZ4 if comp == "lz4" else CompressionType.NONE


def _sink(writer: str) -> Callable[[str, list[np.ndarray], int, int, str], None]:
    def write(path: str, clouds: list[np.ndarray], frames: int, chunk_size: int, comp: str) -> None:
        from ..record.base import Frame, SceneInfo
        from ..record.mcap_sink import McapSink

        sink = McapSink(path, chunk_size=chunk_size, writer=writer, compression=comp)
        sink.open(SceneInfo(name="bench", dim=3))
        for k in range(frames):
            sink.write(Frame(step=k, time=k * 1e-3, positions=clouds[k % len(clouds)]))
        sink.close()

    return write


WRITERS: dict[str, Callable[[str, list[np.ndarray], int, int, str], None]] = {
    "mcap-protobuf": write_mcap_protobuf,
    "mcap-raw": write_mcap_raw,
    "foxglove-sdk": write_foxglove_sdk,
    "stream": write_stream,
    "McapSink[mcap]": _sink("mcap"),
    "McapSink[sdk]": _sink("foxglove-sdk"),
    "McapSink[stream]": _sink("stream"),
}
STREAMING = ("stream", "McapSink[stream]")  # uncompressed only


def check_file(path: str, frames: int, points: int) -> str:
    """Open with the mcap reader; return a short description or raise AssertionError."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, "no summary"
        assert summary.chunk_indexes, "no chunk index"
        n_points = summary.statistics.channel_message_counts[
            next(c.id for c in summary.channels.values() if c.topic == "/particles")
        ]
        assert n_points == frames, n_points
        comp = {c.compression for c in summary.chunk_indexes}
        last = None
        for _schema, _channel, message, proto in reader.iter_decoded_messages(
            topics=["/particles"], starting_at=(frames - 1) * 1_000_000
        ):
            last = (message, proto)
        assert last is not None
        xyz = np.frombuffer(last[1].data, dtype=np.float32)
        assert xyz.size == 3 * points and last[1].point_stride == 12
        return f"{len(summary.chunk_indexes)} chunks, compression {sorted(comp)}"


def run(
    points: int = 100_000,
    frames: int = 200,
    chunk_size: int = 4 << 20,
    repeat: int = 2,
    compression: str = "none",
) -> dict:
    clouds = _frames(points, frames)
    clouds64 = [c.astype(np.float64) for c in clouds]  # what a simulation hands a sink
    results: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, fn in WRITERS.items():
            if compression != "none" and name in STREAMING:
                continue
            path = os.path.join(tmp, f"{name}.mcap")
            best = float("inf")
            for _ in range(repeat):
                if os.path.exists(path):
                    os.unlink(path)
                os.sync()  # untimed: earlier runs' write-back must not throttle this one
                t0 = time.perf_counter()
                fn(path, clouds64 if name.startswith("McapSink") else clouds, frames, chunk_size, compression)
                best = min(best, time.perf_counter() - t0)
            info = check_file(path, frames, points)
            results[name] = best
            mb = os.path.getsize(path) / 1e6
            print(f"{name:17s} {best:7.3f} s  {1e3 * best / frames:6.2f} ms/frame  {mb:7.1f} MB  {info}")
    return results


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--points", type=int, default=100_000)
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--chunk-size", type=int, default=4 << 20, help="bytes, uncompressed")
    p.add_argument("--repeat", type=int, default=2, help="best of this many runs")
    p.add_argument("--compression", choices=["none", "lz4"], default="none")
    a = p.parse_args(argv)
    print(
        f"{a.points} points x {a.frames} frames, {a.compression}, chunk_size {a.chunk_size} B "
        f"(best of {a.repeat})"
    )
    run(a.points, a.frames, a.chunk_size, a.repeat, a.compression)


if __name__ == "__main__":
    main()
