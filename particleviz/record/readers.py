"""Read a recording written by :class:`RerunSink` (``.rrd``) or :class:`McapSink` (``.mcap``) back.

``load_recording(path)`` returns the static :class:`SceneInfo` and the list of :class:`Frame` s (sorted by
step) with step, time [s], positions ``(N, dim)`` float64 (holding float32 values: both formats store
float32), energies [J], ``step_seconds`` and, where the topology changed, ``springs``.

Truncated files (a killed writer) are salvaged: MCAP files without a summary are read front to back with
the ``mcap`` stream reader up to the first incomplete record; ``.rrd`` files are streamed chunk by chunk
with ``rerun.chunk.RrdReader`` and reading stops at the first damaged chunk.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Generator, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ._crc import crc32
from ._files import VELOCITIES, row_crc32, scene_from_json
from .base import Frame, SceneInfo

_RRD_MAGIC = b"RRF"
_MCAP_MAGIC = b"\x89MCAP"


class RecordingWarning(UserWarning):
    """A recording was read only in part: cut short (a killed or failed writer) or damaged."""


class Recording(tuple):
    """What :func:`load_recording` returns: unpacks as ``scene, frames``, and says whether the file was
    read whole.

    Attributes:
        scene: the static :class:`SceneInfo`.
        frames: the :class:`Frame` s, sorted by step (every frame intact in the file, contiguous).
        complete: False when the file was cut short or damaged and only its intact part was read.
        problem: why it is incomplete (None when complete).
        stride: 1, or k when only every k-th frame was kept to stay within ``max_bytes``.
        frames_in_file: how many frames the file holds (those kept, when ``stride`` is 1).
    """

    scene: SceneInfo
    frames: list[Frame]
    complete: bool
    problem: str | None
    stride: int
    frames_in_file: int

    def __new__(cls, scene: SceneInfo, frames: list[Frame], complete: bool = True,
                problem: str | None = None, *, stride: int = 1, frames_in_file: int | None = None
                ) -> Recording:
        self = super().__new__(cls, (scene, frames))
        self.scene, self.frames, self.complete, self.problem = scene, frames, bool(complete), problem
        self.stride = int(stride)
        self.frames_in_file = len(frames) if frames_in_file is None else int(frames_in_file)
        return self


def load_recording(path: str | os.PathLike[str], *, max_bytes: int | None = None,
                   velocities: bool = False) -> Recording:
    """Load a ``.rrd`` or ``.mcap`` recording (chosen by its magic bytes).

    Returns a :class:`Recording` (``scene, frames = load_recording(p)`` works). A file cut short or
    damaged gives its intact frames (for an ``.rrd``: every frame whose messages decode and whose
    positions match their CRC-32; for an MCAP: the frames of every chunk whose CRC holds, a damaged
    record length passed by finding the next whole chunk), ``complete=False`` and a
    :class:`RecordingWarning`; it never returns altered positions, and damaged bytes never kill the
    process (see :func:`rrd_read`).

    ``max_bytes`` bounds the frames' positions (float64, bytes): only every k-th frame is kept when all
    would not fit (``Recording.stride`` is k). Both formats are then read as they stream, so the whole
    read stays near that bound (an MCAP's k comes from its summary's message count; an ``.rrd`` says
    nowhere how many frames it holds, so k is doubled as the bound would be passed: at most twice the
    least k). A damaged ``.rrd`` read in child processes is held whole while it is read.

    ``velocities=True`` also gives each frame the velocities recorded with it (``Frame.velocities``,
    ``(N, dim)`` float32 m/s, None for a frame recorded without them or whose velocities fail their
    CRC-32), with the same checks as the positions.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is not a recording (empty, or neither format's magic bytes).
    """
    import warnings

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no recording at {str(p)!r}")
    with open(p, "rb") as f:
        head = f.read(8)
    if not head:
        raise ValueError(f"{str(p)!r} is not a recording: the file is empty")
    if max_bytes is not None and not max_bytes > 0:
        raise ValueError(f"max_bytes must be > 0, got {max_bytes!r}")
    if head.startswith(_MCAP_MAGIC):
        rec = _load_mcap(p, max_bytes=max_bytes, velocities=velocities)
    elif head.startswith(_RRD_MAGIC):
        rec = _load_rrd(p, max_bytes=max_bytes, velocities=velocities)
    else:
        raise ValueError(f"{str(p)!r} is not a recording: it starts with {head[:8]!r}, neither an .rrd "
                         "(RRF2) nor an .mcap (\\x89MCAP0) file")
    if not rec.complete:
        warnings.warn(f"{str(p)!r} is incomplete ({rec.problem}); read the intact part: "
                      f"{describe(rec.frames)}", RecordingWarning, stacklevel=2)
    return rec


# -- MCAP --------------------------------------------------------------------------------------------


def mcap_records(path: str | os.PathLike[str]) -> tuple[list[Any], bool]:
    """``(records, complete)``: the schema/channel/message/metadata records of an MCAP file (see
    :func:`mcap_read`)."""
    records, complete, _problem = mcap_read(path)
    return records, complete


def _summary_damaged(path: str | os.PathLike[str]) -> bool:
    """True when the MCAP's summary section fails the footer's ``summary_crc`` (a CRC-32 of the bytes
    from the summary's start through the footer's ``summary_offset_start``; 0 means not written).
    ``mcap``'s reader does not check it, and a damaged schema copy there made decoding fail."""

    size = os.path.getsize(path)
    footer = 8 + 1 + 8 + 20  # magic, opcode + length, summary_start, summary_offset_start, summary_crc
    if size < footer + 8:
        return False
    with open(path, "rb") as f:
        f.seek(size - footer)
        opcode, length, start, _offsets, crc = struct.unpack("<BQQQI", f.read(29))
        if opcode != 0x02 or length != 20 or start == 0 or crc == 0 or not 8 <= start < size - footer:
            return False
        f.seek(start)
        covered = f.read(size - footer - start + 1 + 8 + 16)  # through summary_offset_start
    return crc32(covered) != crc


def mcap_read(path: str | os.PathLike[str], *,
              use_summary: bool = True) -> tuple[list[Any], bool, str | None]:
    """``(records, complete, problem)``: the schema/channel/message/metadata records of an MCAP file.

    A file with a summary is read through ``mcap.reader.make_reader`` (seeking, indexed); otherwise, or
    when a chunk is damaged, the ``mcap`` stream reader goes front to back and stops at the first
    incomplete record or the first chunk whose CRC does not match; ``complete`` is then False and
    ``problem`` says why. Chunk CRCs are checked on both paths (a CRC of 0 means "not written"), and
    the summary against the footer's ``summary_crc``.
    """
    state: dict[str, Any] = {}
    out: list[Any] = []
    for rec in _mcap_records(path, use_summary, state):
        if rec is _RESTART:
            out.clear()
        else:
            out.append(rec)
    return out, state["complete"], state["problem"]


#: yielded by :func:`_mcap_records` when the indexed read failed and the records start over
_RESTART = object()


def _mcap_records(path: str | os.PathLike[str], use_summary: bool, state: dict[str, Any]) -> Iterator[Any]:
    """The records of :func:`mcap_read`, one at a time (so a reader can keep only what it needs);
    ``state`` gets ``complete``, ``problem`` and ``counts`` (messages per channel id, from the summary's
    statistics, when there are any) once the records are done."""
    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    problem = "cut short: no summary at the end"
    state.update(complete=False, problem=problem, counts=None)
    if use_summary and _summary_damaged(path):
        use_summary, problem = False, "damaged: the summary section fails its CRC"
    with open(path, "rb") as f:
        try:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary() if use_summary else None
        except Exception:
            summary = None
        if summary is not None and summary.chunk_indexes is not None:
            if summary.statistics is not None:
                state["counts"] = dict(summary.statistics.channel_message_counts)
            try:
                yield from summary.schemas.values()
                yield from summary.channels.values()
                yield from reader.iter_metadata()
            except Exception as exc:  # a damaged summary or metadata: read front to back
                problem = f"damaged: {exc}"
                yield _RESTART
            else:
                # chunk by chunk in file order (one chunk in memory at a time: mcap's iter_messages in
                # insertion order reads every chunk before the first message); a chunk that fails its
                # CRC or does not decode is skipped, so the intact chunks after it are still read
                lost: list[str] = []
                for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                    try:
                        f.seek(index.chunk_start_offset + 1 + 8)
                        chunk = Chunk.read(ReadDataStream(f))
                        records = [r for r in breakup_chunk(chunk, validate_crc=True)
                                   if isinstance(r, Message)]
                    except Exception as exc:
                        why = " ".join(str(exc).split())[:80]
                        lost.append(f"the chunk at byte {index.chunk_start_offset} ({why})")
                        continue
                    yield from records
                damaged = "; ".join(lost[:3]) + (f"; {len(lost) - 3} more" if len(lost) > 3 else "")
                state.update(complete=not lost, problem=f"damaged: {damaged}" if lost else None)
                return
    bad: list[str] = []
    yield from _walk_mcap(path, bad)
    if bad:
        problem = "damaged: " + "; ".join(bad[:3]) + (f"; {len(bad) - 3} more" if len(bad) > 3 else "")
    elif not use_summary and problem.startswith("cut short") and _has_footer(path):
        problem = "damaged: the summary section does not decode"
    state.update(complete=False, problem=problem)


def _walk_mcap(path: str | os.PathLike[str], bad: list[str]) -> Iterator[Any]:
    """The schema, channel, metadata and message records of an MCAP's data section, front to back
    (``mcap``'s stream reader stops at the first damaged chunk): a chunk that fails its CRC or a
    record that does not decode is skipped and named in ``bad``; a record whose length field is
    damaged (an unknown opcode, a length beyond the file or one that disagrees with the chunk's own
    fields) is passed by finding the next whole chunk (:func:`_next_chunk`). The walk ends at the
    data section's end or at a record cut short (a killed writer), where no whole chunk follows."""
    import io
    import mmap

    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Channel, Chunk, Message, Metadata, Schema
    from mcap.stream_reader import breakup_chunk

    readers = {Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read, Opcode.METADATA: Metadata.read}
    known = {int(op) for op in Opcode}
    with open(path, "rb") as f:
        if f.read(8)[:5] != _MCAP_MAGIC:
            return
        size = os.fstat(f.fileno()).st_size
        if size <= 8:
            return
        buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    with buf:
        at = 8
        while at + 9 <= size:
            op, length = struct.unpack_from("<BQ", buf, at)
            if op == Opcode.DATA_END:  # the summary repeats the schemas
                return
            whole = op in known and length <= size - at - 9
            if op == Opcode.CHUNK and whole:
                whole = _chunk_length(buf, at + 9, size) == length
            if not whole:
                after = _next_chunk(buf, at + 1, size)
                if after is None:  # nothing whole follows: the file was cut here
                    return
                bad.append(f"the record at byte {at} (its length field is damaged)")
                at = after
                continue
            body = bytes(buf[at + 9 : at + 9 + length])
            if op in readers or op in (Opcode.MESSAGE, Opcode.CHUNK):
                try:
                    stream = ReadDataStream(io.BytesIO(body))
                    if op == Opcode.CHUNK:
                        records = [r for r in breakup_chunk(Chunk.read(stream), validate_crc=True)
                                   if isinstance(r, Schema | Channel | Message | Metadata)]
                    elif op == Opcode.MESSAGE:
                        records = [Message.read(stream, length)]
                    else:
                        records = [readers[Opcode(op)](stream)]
                except Exception as exc:  # damaged: skip this record, read on
                    what = "chunk" if op == Opcode.CHUNK else "record"
                    bad.append(f"the {what} at byte {at} ({' '.join(str(exc).split())[:80]})")
                else:
                    yield from records
            at += 9 + length


#: the compressions a chunk may name (the MCAP spec's, and the empty string for none)
_COMPRESSIONS = (b"", b"lz4", b"zstd")


def _chunk_length(buf: Any, body: int, size: int) -> int | None:
    """The record length a chunk whose body starts at byte ``body`` has by its own fields (start and
    end time, sizes, CRC, compression, records length), or None where they do not fit the file."""
    fixed = 8 + 8 + 8 + 4 + 4  # start, end, uncompressed size, CRC, compression's length
    if body + fixed > size:
        return None
    (n,) = struct.unpack_from("<I", buf, body + fixed - 4)
    if n > 4 or body + fixed + n + 8 > size:
        return None
    if bytes(buf[body + fixed : body + fixed + n]) not in _COMPRESSIONS:
        return None
    (records,) = struct.unpack_from("<Q", buf, body + fixed + n)
    length = fixed + n + 8 + records
    return length if body + length <= size else None


def _next_chunk(buf: Any, start: int, size: int) -> int | None:
    """The offset of the first chunk record at or after ``start`` whose fields are consistent with
    each other and with the file (its CRC is checked when it is read), or None."""
    at = start
    while True:
        at = buf.find(b"\x06", at, size - 9)
        if at < 0:
            return None
        (length,) = struct.unpack_from("<Q", buf, at + 1)
        if _chunk_length(buf, at + 9, size) == length:
            return at
        at += 1


def _has_footer(path: str | os.PathLike[str]) -> bool:
    with open(path, "rb") as f:
        f.seek(max(0, os.path.getsize(path) - 8))
        return f.read(8) == _MCAP_MAGIC + b"0\r\n"


def load_mcap(path: str | os.PathLike[str]) -> tuple[SceneInfo, list[Frame]]:
    """Load an MCAP written by :class:`McapSink` (salvaging a truncated one)."""
    return _load_mcap(path)


def _load_mcap(path: str | os.PathLike[str], use_summary: bool = True,
               max_bytes: int | None = None, velocities: bool = False) -> Recording:
    """The recording, read as it streams: a ``/particles`` message is decoded when it arrives (kept as
    float32 until the end), and with ``max_bytes`` only every k-th one, k chosen at the first one so that
    the frames' float64 positions stay within ``max_bytes``."""
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap_protobuf.decoder import DecoderFactory

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    scene: SceneInfo | None = None
    state: dict[str, Any] = {}
    decoders = DecoderFactory()
    decode = None
    # kept cloud index -> (its rank among the clouds at its log time, log time [ns], sequence,
    # (n, 3) float32 positions, (n, 3) float32 velocities or None)
    clouds: dict[int, tuple[int, int, int, np.ndarray, np.ndarray | None]] = {}
    # log time [ns] -> (step, time [s], energies [J], step time [ms]) of the frames logged at that time
    energy: dict[int, list[tuple[int, float, float, float, float]]] = {}
    seen_at: dict[int, int] = {}  # log time [ns] -> clouds seen at that time
    topo: dict[int, Any] = {}
    n_clouds = 0
    stride = 1
    complete_override: str | None = None
    for r in _mcap_records(path, use_summary, state):
        if r is _RESTART:
            clouds.clear()
            energy.clear()
            topo.clear()
            n_clouds = 0
            continue
        if isinstance(r, Schema):
            schemas.setdefault(r.id, r)  # the first copy: the data section's, before the summary's
        elif isinstance(r, Channel):
            channels.setdefault(r.id, r)
        elif isinstance(r, Metadata):
            if r.name == "particleviz.scene" and "scene" in r.metadata:
                scene = scene_from_json(r.metadata["scene"])
        elif isinstance(r, Message):
            ch = channels.get(r.channel_id)
            if ch is None or complete_override is not None:
                continue
            if ch.topic == "/energy":
                e = _finite_or_nan(json.loads(r.data))
                energy.setdefault(int(r.log_time), []).append(
                    (int(e["step"]), float(e["time"]), float(e["kinetic"]), float(e["potential"]),
                     float(e["step_ms"])))
            elif ch.topic == "/spring_topology":
                d = json.loads(r.data)
                topo[int(d["step"])] = d["pairs"]
            elif ch.topic == "/particles":
                if decode is None:
                    try:
                        decode = decoders.decoder_for(ch.message_encoding, schemas.get(ch.schema_id))
                    except Exception as exc:  # a damaged schema: the data section holds the other copy
                        if use_summary:
                            return _load_mcap(path, use_summary=False, max_bytes=max_bytes,
                                              velocities=velocities)
                        raise ValueError(f"{str(path)!r}: the /particles schema does not decode ({exc})"
                                         ) from None
                    if decode is None:
                        raise ValueError(f"{str(path)!r}: cannot decode /particles ({ch.message_encoding})")
                    stride = _stride(path, len(r.data), (state.get("counts") or {}).get(ch.id), max_bytes)
                nth = seen_at.get(int(r.log_time), 0)
                seen_at[int(r.log_time)] = nth + 1
                if n_clouds % stride == 0:
                    try:
                        cloud = decode(r.data)
                        xyz = _cloud_xyz(cloud)
                        vel = _cloud_fields(cloud, ("vx", "vy", "vz")) if velocities else None
                    except Exception as exc:  # an undecodable point cloud: the file is damaged from here on
                        complete_override = f"damaged: /particles message {n_clouds} does not decode ({exc})"
                        continue
                    clouds[n_clouds] = (nth, int(r.log_time), int(r.sequence), xyz, vel)
                n_clouds += 1
    complete, problem = bool(state["complete"]), state["problem"]
    if complete_override is not None:
        complete, problem = False, complete_override
    # a frame's cloud and energy share their log time: pairing them by it (not by their counts), a
    # chunk lost in between cannot shift the energies (and steps) onto other frames
    def paired(nth: int, log_time: int) -> tuple[int, float, float, float, float] | None:
        at = energy.get(log_time, [])
        return at[nth] if nth < len(at) else None

    if not complete and not (problem or "").startswith("damaged"):  # cut short: the last frame may
        clouds = {i: c for i, c in clouds.items() if paired(c[0], c[1]) is not None}  # be cut
    dim = scene.dim if scene is not None else 3
    frames: list[Frame] = []
    for i in sorted(clouds):
        nth, log_time, seq, xyz, vel = clouds.pop(i)  # float32 dropped as its float64 frame is made
        got = paired(nth, log_time)
        if got is not None:
            step, t, ke, pe, ms = got
            if not getattr(scene, "has_potential", True):  # written as null: 0, as the .rrd reader says
                pe = 0.0
        elif not energy:  # a file without energies: the cloud's own fields
            step, t, ke, pe, ms = seq, log_time * 1e-9, 0.0, 0.0, 0.0
        else:  # its energy message was lost with a damaged chunk: no step to name it by
            continue
        springs = topo.get(step)
        frames.append(
            Frame(
                step=step,
                time=t,
                positions=xyz[:, :dim].astype(np.float64),
                kinetic_energy=ke,
                potential_energy=pe,
                step_seconds=1e-3 * ms,
                springs=None if springs is None else np.asarray(springs, dtype=np.int64).reshape(-1, 2),
                velocities=None if vel is None else vel[:, :dim],
            )
        )
    if scene is None:
        scene = SceneInfo(name=Path(path).stem, dim=dim)
    frames.sort(key=lambda fr: fr.step)
    return Recording(scene, frames, complete, problem, stride=stride, frames_in_file=n_clouds)


def _stride(path: str | os.PathLike[str], frame_bytes: int, count: int | None, max_bytes: int | None) -> int:
    """Keep every k-th frame so that the kept frames' float64 positions (twice their float32 bytes in
    the file) fit ``max_bytes``; ``count`` frames when the summary says, else as many as fit the file."""
    if max_bytes is None or frame_bytes <= 0:
        return 1
    n = count if count is not None else max(1, os.path.getsize(path) // frame_bytes)
    return _thin(n, 2 * frame_bytes, max_bytes)


def _thin(n: int, frame_bytes: int, max_bytes: int) -> int:
    """The least k such that one frame in k of ``n`` (``ceil(n / k)`` frames) fits ``max_bytes``."""
    fit = max(1, max_bytes // max(1, frame_bytes))
    return max(1, -(-n // fit))


def _cloud_xyz(cloud: Any) -> np.ndarray:
    """``(N, 3)`` float32 positions from a decoded ``foxglove.PointCloud`` (float32 x/y/z fields)."""
    stride = int(cloud.point_stride)
    offsets = {f.name: int(f.offset) for f in cloud.fields}
    if stride == 12 and [offsets.get(k) for k in "xyz"] == [0, 4, 8]:
        n = len(cloud.data) // 12
        return np.frombuffer(cloud.data, dtype=np.float32, count=3 * n).reshape(n, 3)
    xyz = _cloud_fields(cloud, ("x", "y", "z"), missing_ok=True)
    assert xyz is not None
    return xyz


def _cloud_fields(cloud: Any, names: tuple[str, ...], missing_ok: bool = False) -> np.ndarray | None:
    """``(N, len(names))`` float32 of the named float32 fields of a decoded ``foxglove.PointCloud``;
    None when a field is absent (zeros with ``missing_ok``)."""
    stride = int(cloud.point_stride)
    raw = np.frombuffer(cloud.data, dtype=np.uint8)
    n = raw.size // stride if stride else 0
    offsets = {f.name: int(f.offset) for f in cloud.fields}
    if not missing_ok and any(k not in offsets for k in names):
        return None
    rows = raw[: n * stride].reshape(n, stride)
    cols = [rows[:, offsets[k] : offsets[k] + 4].copy().view(np.float32).ravel() if k in offsets
            else np.zeros(n, np.float32) for k in names]
    return np.stack(cols, axis=1)


# -- Rerun -------------------------------------------------------------------------------------------


def rrd_chunks(path: str | os.PathLike[str]) -> tuple[list[Any], bool]:
    """``(chunks, complete)`` of an ``.rrd`` (see :func:`rrd_read`)."""
    chunks, complete, _problem = rrd_read(path)
    return chunks, complete


def rrd_read(path: str | os.PathLike[str]) -> tuple[list[Any], bool, str | None]:
    """``(chunks, complete, problem)``: the recording's chunks, read with rerun's own decoder.

    The file is walked and every message checked first (:mod:`._rrd_check`), so that rerun never sees
    bytes that make it abort the process. An intact file is then streamed in this process with
    ``rerun.chunk.RrdReader(...).stream()``; a file cut short (a killed writer) likewise, cut back to
    its whole messages in a temporary copy (rerun refuses a last message cut short). A damaged file
    (a message or the footer that does not check out, or one rerun refuses) is read without its
    damaged messages and its footer in a child process (:mod:`._rrd_worker`), so that damage the check
    missed cannot kill the caller either; ``complete`` is then False and ``problem`` lists the damage.
    """
    state: dict[str, Any] = {}
    chunks: list[Any] = []
    for c in _rrd_stream(path, state):
        if c is _RESTART:
            chunks.clear()
        else:
            chunks.append(c)
    return chunks, bool(state["complete"]), state["problem"]


def _rrd_stream(path: str | os.PathLike[str], state: dict[str, Any]) -> Iterator[Any]:
    """:func:`rrd_read`'s chunks one at a time, so a reader keeps only what it needs of each (an intact
    file's chunks are decoded as they stream); :data:`_RESTART` when rerun refused the file part way
    and the chunks start over from the child processes. ``state`` gets ``complete`` and ``problem``."""
    import tempfile

    from ._rrd_check import scan_rrd, write_messages

    scan = scan_rrd(path)
    cut = scan.cut if not scan.cut or scan.cut.startswith("cut") else f"cut short: {scan.cut}"
    damage = list(scan.damage)
    if scan.clean:
        with tempfile.TemporaryDirectory() as tmp:
            src = str(path)
            with open(path, "rb") as f:
                header_ok = f.read(len(scan.header)) == scan.header
            if scan.cut is not None or not header_ok:  # rerun refuses a last message cut short
                src = os.path.join(tmp, "prefix.rrd")
                write_messages(path, scan, scan.messages, src)
            error = yield from _stream_in_process(src)
        if error is None:
            state.update(complete=cut is None, problem=cut)
            return
        damage.append(f"rerun refuses the file ({error})")
        yield _RESTART
    chunks, lost = _read_in_child(path, scan)
    found = damage + lost
    shown = found[:4] + ([f"{len(found) - 4} more damaged messages"] if len(found) > 4 else [])
    problem = "damaged: " + "; ".join(shown) + (f"; {cut}" if cut else "")
    state.update(complete=False, problem=problem)
    yield from chunks


def _stream_in_process(src: str) -> Generator[Any, None, str | None]:
    """Yields the chunks of ``src`` (whose messages all checked out); returns rerun's error if it
    refused it part way (None when it read the whole file)."""
    import warnings

    from rerun.chunk import RrdReader

    stream: Iterator[Any] | None = None
    while True:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "RRD file has no footer/manifest" for salvaged files
                if stream is None:
                    stream = iter(RrdReader(src).stream())
                chunk = next(stream)
        except StopIteration:
            return None
        except (KeyboardInterrupt, SystemExit):
            raise
        except BaseException as exc:  # rerun's decoder may panic on damaged bytes (PanicException)
            return " ".join(str(exc).split())[:200]
        yield chunk


class _Chunk:
    """A chunk handed back by the child process: what the reader uses of ``rerun.chunk.Chunk``."""

    def __init__(self, entity_path: str, is_static: bool, batch: Any) -> None:
        self.entity_path, self.is_static, self._batch = entity_path, is_static, batch

    def to_record_batch(self) -> Any:
        return self._batch


#: how many times a damaged file's child process is started at most (each costs ~0.6 s)
_CHILD_RUNS = 12


def _read_in_child(path: str | os.PathLike[str], scan: Any) -> tuple[list[Any], list[str]]:
    """``(chunks, lost)``: the checked messages of a damaged ``.rrd`` decoded by rerun in child
    processes. A group of messages the child cannot read (an error, or the child died) is split in
    halves and read again, down to single messages, which are then lost (``lost`` says where)."""
    import subprocess
    import sys
    import tempfile

    import pyarrow as pa

    from . import _rrd_worker as worker
    from ._rrd_check import write_messages

    infos = [m for m in scan.messages if m.kind == 1]
    segments = [[m for m in scan.messages if m.kind != 1]]
    chunks: list[Any] = []
    lost: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:

        def run_child(groups: list[list[Any]], name: str) -> tuple[dict, dict, str]:
            files = []
            for i, group in enumerate(groups):
                files.append(os.path.join(tmp, f"{name}-{i}.rrd"))
                write_messages(path, scan, group, files[-1])
            out = os.path.join(tmp, f"{name}.out")
            proc = subprocess.run([sys.executable, "-I", worker.__file__, out, *files],
                                  stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, check=False)
            got, status = _child_output(out, pa)
            return got, status, _died(proc.returncode, proc.stderr)

        # first the store infos alone (a damaged one would fail every group), with everything
        got, status, died = run_child([[m] for m in infos] + [infos + segments[0]], "first")
        # (a store info alone holds no recording store: rerun says so when it decoded it)
        bad_infos = [i for i in range(len(infos))
                     if status.get(i) != "" and "No recording store" not in status.get(i, "-")]
        if len(bad_infos) == len(infos):  # none reads alone: keep them, the groups will tell
            bad_infos = []
        for i in bad_infos:
            lost.append(f"the message at byte {infos[i].offset} does not decode "
                        f"({status.get(i) or died})")
        if bad_infos:
            infos = [m for i, m in enumerate(infos) if i not in bad_infos]
        elif status.get(len(infos)) == "":
            chunks.extend(got.get(len(infos), []))
            segments = []
        for run in range(_CHILD_RUNS):
            if not segments:
                break
            got, status, died = run_child([infos + seg for seg in segments], f"run{run}")
            retry: list[list[Any]] = []
            for i, seg in enumerate(segments):
                if status.get(i) == "":
                    chunks.extend(got.get(i, []))
                elif i in status or i == len(status):  # this group failed (or the child died on it)
                    if len(seg) > 1:
                        retry.extend([seg[: len(seg) // 2], seg[len(seg) // 2 :]])
                    elif seg:
                        lost.append(f"the message at byte {seg[0].offset} does not decode "
                                    f"({status.get(i) or died})")
                else:  # not reached: the child died on an earlier group
                    retry.append(seg)
            segments = retry
        if segments:
            n = sum(len(s) for s in segments)
            lost.append(f"{n} messages left unread after {_CHILD_RUNS} attempts")
    return chunks, lost


def _died(returncode: int, stderr: bytes) -> str:
    lines = [ln for ln in stderr.decode(errors="replace").splitlines() if ln.strip()]
    first = next((ln for ln in lines if "panicked" in ln or "failed" in ln or "Error" in ln),
                 lines[0] if lines else "")
    how = f"signal {-returncode}" if returncode < 0 else f"exit status {returncode}"
    return f"rerun's decoder died: {how}" + (f", {' '.join(first.split())[:120]}" if first else "")


def _child_output(out: str, pa: Any) -> tuple[dict[int, list[Any]], dict[int, str]]:
    """The chunks per input file and the end status per file ("" read to its end, else the error)."""
    from . import _rrd_worker as worker

    got: dict[int, list[Any]] = {}
    status: dict[int, str] = {}
    if not os.path.exists(out):
        return got, status
    with open(out, "rb") as f:
        data = f.read()
    buf = pa.py_buffer(data)
    off, head = 0, worker.RECORD.size
    while off + head <= len(data):
        index, n_ep, static, n = worker.RECORD.unpack_from(data, off)
        off += head
        if n_ep == worker.DONE:
            if off + n > len(data):
                break
            status[index] = data[off : off + n].decode(errors="replace")
            off += n
            continue
        if off + n_ep + n > len(data):
            break  # the child died while writing this chunk
        ep = data[off : off + n_ep].decode()
        off += n_ep
        batch = pa.ipc.open_stream(buf.slice(off, n)).read_next_batch()
        off += n
        got.setdefault(index, []).append(_Chunk(ep, bool(static), batch))
    return got, status


def _list_values(col: Any) -> Iterator[np.ndarray]:
    """Per-row numpy arrays of a pyarrow ``list<...>`` column, nested lists flattened to scalars."""
    import pyarrow as pa

    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    offs = col.offsets.to_numpy().astype(np.int64)  # absolute into col.values
    flat = col.values
    while True:
        if pa.types.is_fixed_size_list(flat.type):
            offs = (offs + flat.offset) * flat.type.list_size
            flat = flat.values
        elif pa.types.is_list(flat.type) or pa.types.is_large_list(flat.type):
            offs = flat.offsets.to_numpy().astype(np.int64)[offs]
            flat = flat.values
        else:
            break
    values = flat.to_numpy(zero_copy_only=False)
    for a, b in zip(offs[:-1], offs[1:], strict=True):
        yield values[a:b]


def _column(rb: Any, suffix: str) -> Any | None:
    for name in rb.schema.names:
        if name == suffix or name.endswith(":" + suffix):
            return rb.column(name)
    return None


def load_rrd(path: str | os.PathLike[str]) -> tuple[SceneInfo, list[Frame]]:
    """Load an ``.rrd`` written by :class:`RerunSink` (salvaging a truncated one)."""
    return _load_rrd(path)


def _load_rrd(path: str | os.PathLike[str], max_bytes: int | None = None,
              velocities: bool = False) -> Recording:
    state: dict[str, Any] = {}
    scene: SceneInfo | None = None
    positions: dict[int, tuple[float, np.ndarray]] = {}
    thin = _Thinning(max_bytes)
    scalars: dict[str, dict[int, float]] = {}
    topo: dict[int, np.ndarray] = {}
    crcs: dict[int, int] = {}
    time_crcs: dict[int, int] = {}  # CRC-32 of (step, sim_time ns), per step
    energy_crcs: dict[int, int] = {}  # CRC-32 of (kinetic[, potential]) float64, per step
    nanos: dict[int, int] = {}  # the positions' sim_time as stored, ns
    vel: dict[int, np.ndarray] = {}  # flat float32 velocities, per step (with ``velocities`` only)
    vel_crcs: dict[int, int] = {}
    dim = 3
    for c in _rrd_stream(path, state):
        if c is _RESTART:  # rerun refused the file part way: its chunks start over
            for held in (positions, scalars, topo, crcs, time_crcs, energy_crcs, nanos, vel, vel_crcs):
                held.clear()
            thin = _Thinning(max_bytes)
            continue
        ep = c.entity_path
        rb = c.to_record_batch()
        if ep == "/__properties/particleviz":
            col = _column(rb, "scene")
            if col is not None and len(col):
                v = col[0].as_py()
                scene = scene_from_json(v[0] if isinstance(v, list) else v)
            continue
        if c.is_static or "step" not in rb.schema.names:
            continue
        steps = rb.column("step").to_numpy()
        if ep == "/particles":
            col = _column(rb, "positions")
            if col is None:
                continue
            if "Points2D" in str(rb.schema.names):
                dim = 2
            ns = (_nanoseconds(rb.column("sim_time")) if "sim_time" in rb.schema.names
                  else np.zeros(len(steps), np.int64))
            vcol = _column(rb, VELOCITIES) if velocities else None
            vels = _list_values(vcol) if vcol is not None else iter(())
            for s, t, v in zip(steps, ns, _list_values(col), strict=True):
                vs = next(vels, None)
                if not thin.keep(int(s), v, positions):
                    continue
                positions[int(s)] = (float(t) * 1e-9, v if max_bytes is None else v.copy())  # (copies:
                nanos[int(s)] = int(t)  # the chunk's buffers are then released)
                if vs is not None:
                    vel[int(s)] = vs if max_bytes is None else vs.copy()
        elif ep in ("/energy/kinetic", "/energy/potential", "/timing/step_ms"):
            col = _column(rb, "scalars")
            if col is None:
                continue
            d = scalars.setdefault(ep, {})
            for s, v in zip(steps, _list_values(col), strict=True):
                d[int(s)] = float(v[0]) if len(v) else 0.0
        elif ep == "/particleviz/checksum":
            for name, into in (("positions_crc32", crcs), ("time_crc32", time_crcs),
                               ("energy_crc32", energy_crcs), ("velocities_crc32", vel_crcs)):
                col = _column(rb, name)
                if col is None:  # time and energy checksums: recordings since 2026-12
                    continue
                for s, v in zip(steps, _list_values(col), strict=True):
                    if len(v):
                        into[int(s)] = int(v[0])
        elif ep == "/springs/topology":
            col = _column(rb, "pairs")
            if col is None:
                continue
            for s, v in zip(steps, _list_values(col), strict=True):
                topo[int(s)] = np.asarray(v, dtype=np.int64).reshape(-1, 2)
    complete, problem = bool(state["complete"]), state["problem"]
    if scene is not None:
        dim = scene.dim
    else:
        scene = SceneInfo(name=Path(path).stem, dim=dim)
    ke, pe, ms = (scalars.get(k, {}) for k in ("/energy/kinetic", "/energy/potential", "/timing/step_ms"))
    bad = [s for s in sorted(positions) if s in crcs
           and crc32(np.ascontiguousarray(positions[s][1], np.float32).data) != crcs[s]]
    if bad:  # damaged bytes that still decoded: drop exactly the frames that fail their checksum
        positions = {k: v for k, v in positions.items() if k not in set(bad)}
        complete = False
        problem = _join(problem, f"damaged: the positions of step{_steps(bad)} fail their CRC-32")
    timed = [s for s in sorted(positions) if s in time_crcs]
    sums = row_crc32(np.array(timed, np.int64), np.array([nanos[s] for s in timed], np.int64))
    bad_time = [s for s, crc in zip(timed, sums, strict=True) if crc != time_crcs[s]]
    if bad_time:  # the frame's step or time is damaged: it cannot be placed
        positions = {k: v for k, v in positions.items() if k not in set(bad_time)}
        bad += bad_time
        complete = False
        problem = _join(problem, f"damaged: the time of step{_steps(bad_time)} fails its CRC-32")
    potential = bool(pe) and getattr(scene, "has_potential", True)
    checked = [s for s in sorted(positions) if s in energy_crcs and s in ke and (s in pe or not potential)]
    energies = [ke] + ([pe] if potential else [])
    sums = row_crc32(*(np.array([e[s] for s in checked], np.float64) for e in energies))
    bad_energy = [s for s, crc in zip(checked, sums, strict=True) if crc != energy_crcs[s]]
    if bad_energy:  # keep the frame (its positions and time hold), its energies unknown
        ke = {k: v for k, v in ke.items() if k not in set(bad_energy)}
        pe = {k: v for k, v in pe.items() if k not in set(bad_energy)}
        complete = False
        problem = _join(problem, f"damaged: the energies of step{_steps(bad_energy)} fail their CRC-32")
    bad_vel = [s for s in sorted(vel) if s in positions and s in vel_crcs
               and crc32(np.ascontiguousarray(vel[s], np.float32).data) != vel_crcs[s]]
    if bad_vel:  # keep the frame, without its velocities
        vel = {k: v for k, v in vel.items() if k not in set(bad_vel)}
        complete = False
        problem = _join(problem, f"damaged: the velocities of step{_steps(bad_vel)} fail their CRC-32")
    if not complete and "damaged" not in (problem or ""):  # cut short: a last frame may be cut between
        # its messages; keep the frames whose every part arrived (potential energy where the scene has one)
        want_pe = bool(pe) and getattr(scene, "has_potential", True)
        positions = {s: v for s, v in positions.items()
                     if s in ke and (s in crcs or not crcs) and (s in pe or not want_pe)}
    # a frame whose checksum or energies were lost with a damaged message keeps its positions: they
    # come from a message that decoded whole (damage stays inside its message), energies become nan
    no_crc = sorted(set(positions) - set(crcs)) if crcs else []
    if no_crc and "damaged" in (problem or ""):
        problem = _join(problem, f"the checksum of step{_steps(no_crc)} is lost (kept unchecked)")
    parts = set(crcs) | set(ke)
    missing = sorted(parts - set(positions) - set(bad) - thin.dropped)
    if missing and (complete or "damaged" in (problem or "")):  # frames whose positions are not there
        complete = False
        problem = _join(problem, f"damaged: the positions of step{_steps(missing)} are lost")
    nan = float("nan")
    in_file, stride = thin.seen, thin.stride
    frames = [
        Frame(
            step=s,
            time=t,
            positions=v.reshape(-1, dim).astype(np.float64),
            kinetic_energy=ke.get(s, nan),  # nan: lost with a damaged message
            potential_energy=pe.get(s, 0.0 if not pe else nan),
            step_seconds=1e-3 * ms.get(s, 0.0),
            springs=topo.get(s),
            velocities=(vel[s].astype(np.float32).reshape(-1, dim)
                        if s in vel and vel[s].size == v.size else None),
        )
        for s, (t, v) in sorted(positions.items())
    ]
    return Recording(scene, frames, complete, problem, stride=stride, frames_in_file=in_file)


class _Thinning:
    """Which frames of an ``.rrd`` to keep within ``max_bytes`` of float64 positions, deciding as they
    stream (an ``.rrd`` says nowhere how many frames it holds): every k-th, k doubled, and the kept
    frames thinned to match, whenever the next kept frame would pass the bound."""

    def __init__(self, max_bytes: int | None) -> None:
        self.max_bytes = max_bytes
        self.stride = 1
        self.seen = 0  # positions rows met so far
        self.held = 0  # float64 bytes of the frames kept
        self.ordinal: dict[int, int] = {}  # kept step -> its rank among the rows
        self.dropped: set[int] = set()  # steps thinned out (not lost)

    def keep(self, step: int, flat: np.ndarray, kept: dict[int, Any]) -> bool:
        """Whether to keep the next row (step ``step``, float32 positions ``flat``); drops from ``kept``
        the frames a doubled stride leaves out."""
        i = self.seen
        self.seen += 1
        if self.max_bytes is None:
            return True
        size = 2 * flat.nbytes
        while i % self.stride == 0 and self.held and self.held + size > self.max_bytes:
            self.stride *= 2
            for s in [s for s, k in self.ordinal.items() if k % self.stride]:
                self.held -= 2 * kept.pop(s)[1].nbytes
                del self.ordinal[s]
                self.dropped.add(s)
        if i % self.stride:
            self.dropped.add(step)
            return False
        self.ordinal[step] = i
        self.held += size
        return True


def _steps(steps: list[int]) -> str:
    """``s 4, 6`` or `` 4`` for a message (at most 8 steps named)."""
    shown = ", ".join(str(s) for s in steps[:8]) + (f", ... ({len(steps)} in all)" if len(steps) > 8 else "")
    return f"s {shown}" if len(steps) > 1 else f" {shown}"


def _join(problem: str | None, more: str) -> str:
    return more if not problem else f"{problem}; {more}"


def _nanoseconds(col: Any) -> np.ndarray:
    """A pyarrow duration column as int64 nanoseconds (as Rerun stores it)."""
    import pyarrow as pa

    return col.cast(pa.int64()).to_numpy(zero_copy_only=False).astype(np.int64)


def describe(frames: Iterable[Frame]) -> str:
    """One line: frame count, step range, time range (for CLI output and test messages)."""
    fr = list(frames)
    if not fr:
        return "0 frames"
    return f"{len(fr)} frames, steps {fr[0].step}..{fr[-1].step}, t = {fr[0].time:g}..{fr[-1].time:g} s"


def _finite_or_nan(record: dict) -> dict:
    """JSON null (how McapSink writes a non-finite energy) back to nan."""
    return {k: (float("nan") if v is None else v) for k, v in record.items()}
