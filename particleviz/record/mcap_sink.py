"""MCAP recorder for Foxglove: point clouds, spring lines, collider geometry and energy plots.

Times: log time = publish time = the wall clock (ns since 1970, ``time.time_ns()``) when the sink opened
plus the simulated time, so Foxglove shows the run at the date it ran and plays it at simulated speed; a
frame whose simulated time goes back (a reset of a live run) follows 1 ms after the previous one, so log
times only increase. The simulated time itself [s] and the step are fields of every frame's ``/energy``
message (the Foxglove SDK writer sets publish time = log time, so publish time cannot carry it); the
step is also the MCAP ``sequence`` field with ``writer="mcap"`` and ``"stream"`` (the SDK numbers messages
itself). Message timestamps (``PointCloud.timestamp``, the scene entities') are the log times.

Topics:

* ``/particles`` — ``foxglove.PointCloud`` (protobuf), packed float32 x, y, z (stride 12; 2-D: z = 0)
  and, for scenes of up to 20,000 particles by default, float32 ``vx``/``vy``/``vz`` velocities [m/s]
  after them (stride 24; Foxglove can colour the points by any of them);
  a scene with per-particle colours (``SceneInfo.colors``, e.g. the galaxy's two discs) adds uint8
  ``red``/``green``/``blue``/``alpha`` fields (stride 16) to every frame of that many points;
* ``/particle_spheres`` — ``foxglove.SceneUpdate``: the particles as spheres of their radius (diameter
  2r, in their colours, pinned ones in the viewers' pinned colour), every frame, for small scenes only
  (at most :data:`SPHERES_MAX` particles, a fixed count): a ``PointCloud`` has no radius (Foxglove sizes
  its points in pixels), so three pendulum bobs would be default dots;
* ``/springs`` — ``foxglove.SceneUpdate`` with one ``LINE_LIST`` line, every frame, only when the scene
  has springs;
* ``/colliders`` — ``foxglove.SceneUpdate`` with one entity per collider and constraint guide (wires,
  pins), and one ``pinned`` entity of spheres (diameter 2.5 r) at the particles pinned in place
  (``SceneInfo.fixed``: the pendulum's pivot, the cloth's corners), once (at the first frame);
* ``/energy`` — JSON (with a JSON schema): ``step``, ``time`` [s], ``kinetic``, ``potential``, ``total``
  [J], ``step_ms`` [ms]; ``potential`` and ``total`` are null when no force of the scene has a potential
  (``SceneInfo.has_potential`` False: the Rerun recording leaves those series out, Foxglove plots a
  null as nothing);
* ``/spring_topology`` — JSON ``{"step", "pairs"}``, only when a frame carries a changed topology.

The full :class:`SceneInfo` is stored as MCAP metadata ``particleviz.scene`` (key ``scene``: JSON), so
:func:`particleviz.record.readers.load_recording` can rebuild it. When the particles went beyond the
scene's ``bounds``, ``close()`` writes that metadata again with ``bounds`` widened to the box of the whole
run (the later record wins), so ``particleviz view`` frames the whole run.

Files are chunked (lz4 for scenes with springs, else uncompressed: see ``McapSink``), with message indexes,
a chunk index and statistics in the summary. Uncompressed files are written by
:mod:`particleviz.record.mcap_stream` (the points go from the frame's float32 buffer to the file without a
copy in Python), compressed ones by the Foxglove SDK. Encoding and writing run on a worker thread
(:mod:`particleviz.record._background`), so the file is written while the next steps run.
Every ``flush_seconds`` of wall time the open chunk is finished and the file flushed, so a killed process
leaves a file whose complete chunks a non-seeking reader can salvage; ``close()`` writes the summary.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..kernels import pack_points_f32
from ..paths import check_nonempty, check_overwrite
from ..validation import as_real
from ._background import BackgroundWriter
from ._files import check_writable, frame_points_f32, open_error, quat_between, scene_to_json, unit, vec
from ._guard import GuardedFile
from .base import Frame, SceneInfo, Sink, drawable_colliders
from .framing import RunBox
from .mcap_encode import LineListEncoder, PointCloudEncoder, SphereListEncoder, descriptor_set
from .mcap_stream import byte_view
from .velocities import AUTO_MAX

COMPRESSIONS = ("auto", "lz4", "zstd", "none")
#: scenes of up to this many particles also get ``/particle_spheres`` (111 bytes a particle and frame)
SPHERES_MAX = 200
WRITERS = ("auto", "stream", "foxglove-sdk", "mcap")

ENERGY_SCHEMA = {
    "title": "particleviz.Energy",
    "type": "object",
    "properties": {
        "step": {"type": "integer"},
        "time": {"type": "number", "description": "simulated time [s]"},
        "kinetic": {"type": "number", "description": "J"},
        "potential": {"type": ["number", "null"], "description": "J; null: the scene has no potential"},
        "total": {"type": ["number", "null"], "description": "J; null: the scene has no potential"},
        "step_ms": {"type": "number", "description": "wall time of the physics step [ms]"},
    },
}
TOPOLOGY_SCHEMA = {
    "title": "particleviz.SpringTopology",
    "type": "object",
    "properties": {"step": {"type": "integer"}, "pairs": {"type": "array", "items": {"type": "integer"}}},
}


def _joined(parts: Sequence[Any]) -> bytes:
    return b"".join(byte_view(p) for p in parts)


class _StreamBackend:
    """:class:`~particleviz.record.mcap_stream.StreamingMcapWriter`: uncompressed chunks, payloads written
    from the frame's buffers without a copy (the fastest here; see the module docstring)."""

    def __init__(self, path: str, compression: str, chunk_size: int, crc: bool = True) -> None:
        from .mcap_stream import StreamingMcapWriter

        try:
            self._w = StreamingMcapWriter(path, chunk_size=chunk_size, crc=crc)
        except OSError as exc:
            raise open_error(path, "McapSink", exc) from None

    def channel(
        self, topic: str, schema_name: str, schema_encoding: str, schema: bytes, encoding: str
    ) -> int:
        sid = self._w.register_schema(schema_name, schema_encoding, schema)
        return self._w.register_channel(topic, encoding, sid)

    def write(self, channel: int, parts: Sequence[Any], t_ns: int, seq: int) -> None:
        self._w.add_message(channel, t_ns, parts, sequence=seq)

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._w.add_metadata(name, data)

    def flush(self) -> None:
        self._w.flush()

    def close(self) -> None:
        self._w.finish()


class _McapBackend:
    """``mcap.writer.Writer`` (pure Python) writing to an open binary file."""

    def __init__(self, path: str, compression: str, chunk_size: int) -> None:
        from mcap.writer import CompressionType, Writer

        comp = {"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD, "none": CompressionType.NONE}
        try:
            self._file = GuardedFile(path, "McapSink")  # keeps the first failed write (see _SdkBackend)
        except OSError as exc:
            raise open_error(path, "McapSink", exc) from None
        # a GuardedFile is a file by duck typing (write, tell), not an IO subclass
        self._w = Writer(self._file, chunk_size=chunk_size, compression=comp[compression])  # type: ignore[arg-type]
        self._w.start(profile="", library="particleviz")

    def channel(
        self, topic: str, schema_name: str, schema_encoding: str, schema: bytes, encoding: str
    ) -> int:
        sid = self._w.register_schema(name=schema_name, encoding=schema_encoding, data=schema)
        return self._w.register_channel(topic=topic, message_encoding=encoding, schema_id=sid)

    def write(self, channel: int, parts: Sequence[Any], t_ns: int, seq: int) -> None:
        self._file.check()
        self._w.add_message(channel, log_time=t_ns, data=_joined(parts), publish_time=t_ns, sequence=seq)
        self._file.check()

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._w.add_metadata(name, data)

    def flush(self) -> None:
        self._w.flush()

    def close(self) -> None:
        try:
            self._w.finish()
        finally:
            self._file.close()
        self._file.check()


class _SdkBackend:
    """``foxglove.open_mcap`` (Rust writer) in a private ``foxglove.Context``."""

    def __init__(self, path: str, compression: str, chunk_size: int) -> None:
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        comp = {"lz4": MCAPCompression.Lz4, "zstd": MCAPCompression.Zstd, "none": None}[compression]
        self._ctx = foxglove.Context()
        opts = MCAPWriteOptions(compression=comp, chunk_size=chunk_size, profile="")
        try:
            # the SDK writes into our file object: its first failed write (disk full) is kept and raised
            # once by write(), later ones are dropped (the SDK logged an error for every message)
            self._file = GuardedFile(path, "McapSink")
            self._w = foxglove.open_mcap(self._file, context=self._ctx, writer_options=opts)
        except OSError as exc:
            raise open_error(path, "McapSink", exc) from None
        except Exception as exc:  # the SDK raises its own error types for I/O failures
            raise OSError(f"McapSink: cannot write recording {path!r}: {exc}") from exc
        self._channels: list[Any] = []

    def channel(
        self, topic: str, schema_name: str, schema_encoding: str, schema: bytes, encoding: str
    ) -> int:
        import foxglove

        ch = foxglove.Channel(
            topic,
            schema=foxglove.Schema(name=schema_name, encoding=schema_encoding, data=schema),
            message_encoding=encoding,
            context=self._ctx,
        )
        self._channels.append(ch)
        return len(self._channels) - 1

    def write(self, channel: int, parts: Sequence[Any], t_ns: int, seq: int) -> None:
        self._file.check()
        self._channels[channel].log(_joined(parts), log_time=t_ns)
        self._file.check()

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._w.write_metadata(name, data)
        self._file.check()

    def flush(self) -> None:
        self._w.flush()
        self._file.check()

    def close(self) -> None:
        try:
            self._w.close()
        finally:
            self._file.close()
        self._file.check()


_BACKENDS = {"stream": _StreamBackend, "mcap": _McapBackend, "foxglove-sdk": _SdkBackend}


class _Slot:
    """One frame in flight to the writer thread: its float32 points and its small messages."""

    def __init__(self) -> None:
        self.xyz = np.zeros((0, 3), np.float32)
        self.vel = np.zeros((0, 3), np.float32)
        self.has_vel = False
        self.small: list[tuple[int, bytes]] = []

    def points(self, n: int) -> np.ndarray:
        if len(self.xyz) != n:
            self.xyz = np.empty((n, 3), np.float32)
        return self.xyz

    def velocities(self, n: int) -> np.ndarray:
        if len(self.vel) != n:
            self.vel = np.empty((n, 3), np.float32)
        return self.vel


class McapSink(Sink):
    """Record frames to an MCAP file that Foxglove opens (see the module docstring for the topics).

    Args:
        path: output ``.mcap`` file (overwritten). Its directory must exist.
        compression: chunk compression: ``"auto"`` (default) picks lz4 when the scene has springs and
            none otherwise, by measurement: 100 frames of a 24×24 cloth are 2.5 MB with lz4 against 5.1 MB
            without, at about the same time (4.2 vs 4.0 ms/frame), while 10^5 bare particles shrink only
            11 % (108 vs 121 MB) at 2.4x the time (4.9 vs 2.1 ms/frame). Also ``"lz4"``, ``"zstd"``
            (smallest, slowest) or ``"none"``.
        chunk_size: target uncompressed chunk size in bytes.
        flush_seconds: finish the open chunk and flush the file at most this often (wall seconds), so a
            killed process loses at most the frames since the last flush (plus the frames still queued
            for the writer thread, at most ``slots``).
        writer: ``"auto"`` (default): ``"stream"`` for uncompressed chunks (payloads streamed from the
            frame buffer, :mod:`particleviz.record.mcap_stream`; the fastest, see
            ``python -m particleviz.bench.mcap_writers``), ``"foxglove-sdk"`` (the SDK's Rust writer) for
            compressed ones; ``"mcap"`` is the pure-Python writer, kept for comparison.
        background: encode and write on a worker thread, so file writing overlaps with the next steps
            (default True); False writes inside ``write()``.
        slots: frames that may be in flight to the worker at once (memory: 12 bytes per point each).
        crc: write chunk CRCs with the streaming writer (default; the Foxglove SDK always does), so
            a reader finds damaged chunks: 0.25 ms per 1.2 MB frame on the worker thread here.
        overwrite: replace an existing file that is not a recording of this format (by default such a
            file is refused with ``FileExistsError``; an existing recording or an empty file is replaced).
        plane_size: edge length in metres of the square drawn for a plane collider; None (default): sized
            to the scene (``SceneInfo.bounds``, as in the Rerun recording).
        velocities: add each particle's velocity to the point cloud: True, False, or None (default): for
            scenes of up to :data:`~particleviz.record.velocities.AUTO_MAX` particles (12 bytes per
            particle and frame, interleaved with the positions in one copy on the writer thread).
    """

    keeps_frames = False  # write() copies what it needs before it returns

    wants_velocities = True

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        compression: str = "auto",
        chunk_size: int = 4 << 20,
        flush_seconds: float = 1.0,
        writer: str = "auto",
        background: bool = True,
        slots: int = 3,
        plane_size: float | None = None,
        overwrite: bool = False,
        crc: bool = True,
        velocities: bool | None = None,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")
        if writer not in WRITERS:
            raise ValueError(f"writer must be one of {WRITERS}, got {writer!r}")
        if writer == "stream" and compression not in ("auto", "none"):
            raise ValueError(f"writer 'stream' writes uncompressed chunks only, not {compression!r}")
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be positive, got {chunk_size!r}")
        if isinstance(slots, bool) or not isinstance(slots, int) or slots < 1:
            raise ValueError(f"slots must be a positive integer, got {slots!r}")
        check_nonempty(path, "McapSink path")
        self.path = str(check_writable(path, "McapSink"))
        check_overwrite(self.path, "mcap", "McapSink", overwrite)
        flush_seconds = as_real(flush_seconds, "McapSink flush_seconds", positive=True)
        self.compression = compression
        self.chunk_size = int(chunk_size)
        self.flush_seconds = float(flush_seconds)
        self.writer = writer
        self.background = bool(background)
        self.slots = slots
        self.plane_size = None if plane_size is None else float(plane_size)
        self.crc = bool(crc)
        self._velocities = velocities
        self.wants_velocities = velocities is not False
        self._backend: _McapBackend | _SdkBackend | _StreamBackend | None = None
        self._bg: BackgroundWriter | None = None
        self._pending: _Slot | None = None
        self._scene: SceneInfo | None = None
        self._last_t = 0
        self._t0 = 0  # ns: the wall clock at open, shifted on by a reset
        #: frames passed to ``write`` / frames in complete chunks flushed to the file
        self.frames_written = 0
        self.frames_flushed = 0
        self._frames_done = 0  # frames the writer has written (worker thread)

    # -- Sink interface -------------------------------------------------------------------------------

    def open(self, scene: SceneInfo) -> None:
        compression = self.compression
        if compression == "auto":  # float32 positions barely compress; repeated line lists do
            compression = "none" if self.writer == "stream" or not len(scene.springs) else "lz4"
        writer = self.writer
        if writer == "auto":  # the streaming writer needs POSIX writev/pwrite (not on Windows)
            writer = "stream" if compression == "none" and hasattr(os, "writev") else "foxglove-sdk"
        self.chunk_compression, self.chunk_writer = compression, writer
        b = (_StreamBackend(self.path, compression, self.chunk_size, self.crc) if writer == "stream"
             else _BACKENDS[writer](self.path, compression, self.chunk_size))
        self._backend, self._scene = b, scene
        self.frames_written = self.frames_flushed = self._frames_done = self._last_t = 0
        self._t0 = time.time_ns()
        self._run_box = RunBox()
        self._colliders_written = False
        self._has_potential = bool(scene.has_potential)
        b.metadata("particleviz.scene", {"scene": scene_to_json(scene)})
        pc_schema = descriptor_set("PointCloud")
        su_schema = descriptor_set("SceneUpdate")
        self._ch_points = b.channel("/particles", "foxglove.PointCloud", "protobuf", pc_schema, "protobuf")
        self._ch_energy = b.channel(
            "/energy", "particleviz.Energy", "jsonschema", json.dumps(ENERGY_SCHEMA).encode(), "json"
        )
        self._ch_colliders = (
            b.channel("/colliders", "foxglove.SceneUpdate", "protobuf", su_schema, "protobuf")
            if scene.colliders or scene.fixed is not None
            else None
        )
        self._ch_springs: int | None = None
        self._ch_topology: int | None = None
        self._points = PointCloudEncoder(colors=scene.colors)
        self._springs = self._spring_encoder(scene.springs)
        self._spheres: SphereListEncoder | None = None
        self._ch_spheres: int | None = None
        self._spheres_done = False  # decided at the first frame (or given up when the count changes)
        self._slot = _Slot()
        self._pending = None  # taken for the next frame, not yet submitted
        slots = [_Slot() for _ in range(self.slots)]
        self._bg = BackgroundWriter("particleviz-mcap", slots) if self.background else None
        self._last_flush = time.monotonic()

    def _spring_encoder(self, pairs: np.ndarray | None) -> LineListEncoder | None:
        if pairs is None or len(pairs) == 0:
            return None
        if self._ch_springs is None:
            self._ch_springs = self._call(
                lambda b: b.channel(
                    "/springs", "foxglove.SceneUpdate", "protobuf", descriptor_set("SceneUpdate"), "protobuf"
                )
            )
        radius = self._scene.radius if self._scene is not None else 0.02
        return LineListEncoder(pairs, thickness=max(0.25 * radius, 1e-4))

    def write(self, frame: Frame) -> None:
        if self._backend is None:
            raise RuntimeError("McapSink.write() before open() (or after close())")
        sim_ns = int(round(frame.time * 1e9)) if math.isfinite(frame.time) else 0
        t = self._t0 + sim_ns
        if self.frames_written and t <= self._last_t:  # simulated time went back (a reset): follow on
            self._t0 = self._last_t + 1_000_000 - sim_ns
            t = self._last_t + 1_000_000
        self._last_t = t
        seq = int(frame.step) & 0xFFFFFFFF
        if not self._colliders_written:
            self._write_colliders(t, frame.positions)
        bg = self._bg
        slot = self._take_slot()
        self._pending = None
        xyz = slot.points(len(frame.positions))
        p32 = frame.points32
        if p32 is None or (p32 is not xyz and p32.base is not xyz):  # else packed into it: points_buffer
            frame_points_f32(frame, xyz)
        if self._velocities is None and len(frame.positions) > AUTO_MAX:  # big: positions only
            self.wants_velocities = False
        slot.has_vel = self.wants_velocities and frame.velocities is not None
        if slot.has_vel:
            pack_points_f32(frame.velocities, slot.velocities(len(frame.positions)))
        small = slot.small
        small.clear()
        if frame.springs is not None:
            self._springs = self._spring_encoder(frame.springs)
            small.append(self._topology_message(frame))
        if not self._spheres_done or self._spheres is not None:
            self._sphere_message(small, xyz, t)
        if self._springs is not None and self._ch_springs is not None:
            small.append((self._ch_springs, self._springs.encode(frame.positions, t)))
        ke, pe = float(frame.kinetic_energy), float(frame.potential_energy)
        potential = (f'"potential":{_json_number(pe)},"total":{_json_number(ke + pe)},' if self._has_potential
                     else '"potential":null,"total":null,')
        energy = (
            f'{{"step":{int(frame.step)},"time":{_json_number(frame.time)},"kinetic":{_json_number(ke)},'
            f'{potential}"step_ms":{_json_number(1e3 * float(frame.step_seconds))}}}'
        )
        small.append((self._ch_energy, energy.encode()))
        if bg is None:
            self._write_slot(self._backend, slot, t, seq)
        else:
            backend = self._backend
            bg.submit(lambda: self._write_slot(backend, slot, t, seq), slot)
        self.frames_written += 1
        if time.monotonic() - self._last_flush >= self.flush_seconds:
            self._last_flush = time.monotonic()
            self._call(self._flush_now, wait=False)  # the worker flushes after the frames queued so far

    def _sphere_message(self, small: list[tuple[int, bytes]], xyz: np.ndarray, t: int) -> None:
        """The ``/particle_spheres`` message of a small scene of fixed size (see the module docstring)."""
        n = len(xyz)
        if not self._spheres_done:
            self._spheres_done = True
            scene = self._scene
            if scene is None or not 0 < n <= SPHERES_MAX:
                return
            from ._viser_scene import particle_colors

            self._spheres = SphereListEncoder(n, float(scene.radius), particle_colors(scene, n))
            self._ch_spheres = self._call(
                lambda b: b.channel("/particle_spheres", "foxglove.SceneUpdate", "protobuf",
                                    descriptor_set("SceneUpdate"), "protobuf"))
        enc = self._spheres
        if enc is None or self._ch_spheres is None:
            return
        if n != enc.n:  # the count changed (an emitter): spheres are for scenes of fixed size
            self._spheres = None
            return
        small.append((self._ch_spheres, enc.encode(xyz, t)))

    def points_buffer(self, n: int) -> np.ndarray | None:
        """The ``(n, 3)`` float32 buffer the next frame's positions go to (see :class:`Sink`)."""
        if self._backend is None:
            return None
        return self._take_slot().points(n)

    def _take_slot(self) -> _Slot:
        """The slot for the next frame: the one handed out by points_buffer, else a free one."""
        if self._pending is None:
            self._pending = self._bg.acquire() if self._bg is not None else self._slot
        return self._pending

    def flush(self) -> None:
        """Write every frame passed so far, finish the open chunk and flush the file (complete chunks
        survive a killed process); returns when that is done."""
        if self._backend is None:
            return
        self._last_flush = time.monotonic()
        self._call(self._flush_now)

    def close(self) -> None:
        b, bg = self._backend, self._bg
        if b is None:
            return
        try:
            if not self._colliders_written:
                self._write_colliders(self._last_t, None)
        finally:
            self._backend, self._bg = None, None

            def last() -> None:
                try:
                    self._widen_scene(b)
                finally:
                    b.close()

            if bg is None:
                last()
            else:
                # the summary is written on the worker after the queued frames (also after a writer
                # error), and close() waits for it even when this thread is interrupted (a second
                # Ctrl-C): the file is never left without its summary, nor written by two threads
                bg.close(last=last)  # raises a writer error (the first one)
        self.frames_flushed = self._frames_done

    def outputs(self) -> list[str]:
        return [self.path]

    # -- writer side (the worker thread, or write() itself without one) ------------------------------

    def _widen_scene(self, b: Any) -> None:
        """The scene metadata again, ``bounds`` widened to the whole run, when the particles left the
        scene's box (writer side, after the last frame)."""
        wide = None if self._scene is None else self._run_box.widened(self._scene)
        if wide is not None:
            b.metadata("particleviz.scene", {"scene": scene_to_json(wide)})

    def _write_slot(self, b: Any, slot: _Slot, t: int, seq: int) -> None:
        self._run_box.add(slot.xyz)  # where the particles went (the scene's bounds are widened at close)
        vel = slot.vel if slot.has_vel else None
        b.write(self._ch_points, self._points.parts(slot.xyz, t, vel), t, seq)
        for channel, data in slot.small:
            b.write(channel, (data,), t, seq)
        self._frames_done += 1

    def _flush_now(self, b: Any) -> None:
        done = self._frames_done
        b.flush()
        self.frames_flushed = done

    def _call(self, fn: Any, wait: bool = True) -> Any:
        """Run ``fn(backend)`` on the writer side, in order with the frames; wait for its result."""
        b, bg = self._backend, self._bg
        if bg is None:
            return fn(b)
        out: list[Any] = []
        bg.submit(lambda: out.append(fn(b)))
        if wait:
            bg.wait()
            return out[0]
        return None

    # -- static data ----------------------------------------------------------------------------------

    def _topology_message(self, frame: Frame) -> tuple[int, bytes]:
        if self._ch_topology is None:
            self._ch_topology = self._call(
                lambda b: b.channel(
                    "/spring_topology",
                    "particleviz.SpringTopology",
                    "jsonschema",
                    json.dumps(TOPOLOGY_SCHEMA).encode(),
                    "json",
                )
            )
        pairs = np.asarray(frame.springs, dtype=np.int64).ravel().tolist()
        return self._ch_topology, json.dumps({"step": int(frame.step), "pairs": pairs}).encode()

    def _write_colliders(self, t: int, positions: np.ndarray | None) -> None:
        self._colliders_written = True
        scene = self._scene
        if self._ch_colliders is None or scene is None or self._backend is None:
            return
        pinned = None
        if scene.fixed is not None and positions is not None and len(positions) == len(scene.fixed):
            pinned = np.asarray(positions, dtype=np.float64)[np.asarray(scene.fixed, dtype=bool)]
        data = collider_scene_update(scene, t, self.plane_size, pinned).SerializeToString()
        channel = self._ch_colliders
        self._call(lambda b: b.write(channel, (data,), t, 0), wait=False)


def collider_scene_update(
    scene: SceneInfo, t_ns: int, plane_size: float | None = None, pinned: np.ndarray | None = None
) -> Any:
    """``foxglove.SceneUpdate`` (protobuf object) with one entity per collider of ``scene``, and one
    ``pinned`` entity of red spheres of diameter 2.5 r at ``pinned`` ``(K, dim)`` (metres: where the
    particles pinned in place are) when given.

    Planes: a thin square ``CubePrimitive`` under the scene, of edge ``plane_size`` (None: sized to the
    scene's bounds, :func:`particleviz.record.framing.plane_patch`), no normal arrow (2-D: a
    ``LINE_STRIP`` segment in the xy-plane); spheres: ``SpherePrimitive`` (2-D: a line loop circle);
    boxes: ``CubePrimitive`` (2-D: a line loop rectangle). Inside-colliders are drawn translucent.
    """
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    from .framing import scene_box

    box = scene_box(scene)
    update = SceneUpdate()
    for i, c in drawable_colliders(scene.colliders, "McapSink"):
        e = update.entities.add()
        e.timestamp.FromNanoseconds(t_ns)
        e.frame_id = "world"
        e.id = f"collider_{i}_{c.kind}"
        alpha = 0.25 if c.params.get("inside", False) else 0.6
        if c.kind == "plane":
            _plane(e, scene.dim, c.params, box, plane_size)
        elif c.kind == "sphere":
            _sphere(e, scene.dim, c.params, alpha)
        elif c.kind == "polyline":
            pts = np.array([vec({"p": q}, "p", scene.dim) for q in c.params["points"]]).reshape(-1, 3)
            _loop(e, pts, (0.35, 0.35, 0.43, 1.0), closed=bool(c.params.get("closed", False)))
        elif c.kind == "markers":
            _markers(e, scene.dim, c.params, 0.04 * float(np.max(box[1])))
        else:
            _box(e, scene.dim, c.params, alpha)
    if pinned is not None and len(pinned):
        e = update.entities.add()
        e.timestamp.FromNanoseconds(t_ns)
        e.frame_id, e.id = "world", "pinned"
        _markers(e, scene.dim, {"points": np.asarray(pinned).tolist()}, 2.5 * float(scene.radius))
    return update


def _color(msg: Any, rgba: tuple[float, float, float, float]) -> None:
    msg.r, msg.g, msg.b, msg.a = rgba


def _pose(pose: Any, pos: np.ndarray, quat: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)) -> None:
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in pos)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = quat


def _loop(e: Any, pts: np.ndarray, rgba: tuple[float, float, float, float], closed: bool = True) -> None:
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive

    line = e.lines.add()
    line.type = LinePrimitive.LINE_LOOP if closed else LinePrimitive.LINE_STRIP
    line.thickness = 0.01
    _pose(line.pose, np.zeros(3))
    _color(line.color, rgba)
    for p in pts:
        q = line.points.add()
        q.x, q.y, q.z = float(p[0]), float(p[1]), float(p[2]) if len(p) > 2 else 0.0


def _plane(
    e: Any, dim: int, params: dict[str, Any], box: tuple[np.ndarray, np.ndarray], size: float | None
) -> None:
    from .framing import plane_patch

    p, n = vec(params, "point", dim), unit(vec(params, "normal", dim))
    foot, auto = plane_patch(p, n, *box)
    p, size = foot, auto if size is None else size
    grey = (0.6, 0.6, 0.6, 0.6)
    if dim == 2:
        d = np.array([-n[1], n[0], 0.0])
        _loop(e, np.array([p - 0.5 * size * d, p + 0.5 * size * d]), grey, closed=False)
    else:
        cube = e.cubes.add()
        thin = 1e-3 * size
        _pose(cube.pose, p - 0.5 * thin * n, quat_between((0.0, 0.0, 1.0), n))
        cube.size.x, cube.size.y, cube.size.z = size, size, thin
        _color(cube.color, grey)


def _sphere(e: Any, dim: int, params: dict[str, Any], alpha: float) -> None:
    c, r = vec(params, "center", dim), float(params["radius"])
    if dim == 2:
        a = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
        _loop(
            e,
            np.stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a), np.zeros_like(a)], 1),
            (0.4, 0.8, 0.5, 1.0),
        )
        return
    s = e.spheres.add()
    _pose(s.pose, c)
    s.size.x = s.size.y = s.size.z = 2 * r
    _color(s.color, (0.4, 0.8, 0.5, alpha))


def _markers(e: Any, dim: int, params: dict[str, Any], size: float) -> None:
    """Pins: a red ``SpherePrimitive`` of diameter ``size`` (metres) at each point."""
    for q in params["points"]:
        s = e.spheres.add()
        _pose(s.pose, vec({"p": q}, "p", dim))
        s.size.x = s.size.y = s.size.z = size
        _color(s.color, (0.82, 0.2, 0.2, 1.0))


def _box(e: Any, dim: int, params: dict[str, Any], alpha: float) -> None:
    lo, hi = vec(params, "lower", dim), vec(params, "upper", dim)
    if dim == 2:
        corners = np.array([[lo[0], lo[1], 0], [hi[0], lo[1], 0], [hi[0], hi[1], 0], [lo[0], hi[1], 0]])
        _loop(e, corners, (0.8, 0.7, 0.3, 1.0))
        return
    cube = e.cubes.add()
    _pose(cube.pose, 0.5 * (lo + hi))
    cube.size.x, cube.size.y, cube.size.z = (float(v) for v in hi - lo)
    _color(cube.color, (0.8, 0.7, 0.3, alpha))


__all__ = ["McapSink", "collider_scene_update"]


def _json_number(x: float) -> str:
    """A JSON number, or null for inf/nan (JSON has no non-finite numbers; Foxglove plots a gap)."""
    x = float(x)
    return repr(x) if math.isfinite(x) else "null"
