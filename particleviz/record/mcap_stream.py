"""A streaming MCAP writer for big, uncompressed messages: payloads go from the caller's buffers straight
into the file, never copied in Python.

Why a writer of our own: a 10^5-particle frame is a 1.2 MB ``foxglove.PointCloud``. ``mcap.writer.Writer``
copies such a payload four times (message record, chunk buffer, chunk record, file) while holding the GIL,
and the Foxglove SDK needs it as one ``bytes`` object and buffers every chunk again (measured by
``python -m particleviz.bench.mcap_writers``). Here each message is one ``os.writev`` of
``[record header, *parts]`` into the open chunk (the GIL is released during the system call), and the
chunk's header is written as a placeholder and patched with ``os.pwrite`` when the chunk ends.

The layout is the MCAP spec's (https://mcap.dev/spec): magic, header, schema and channel records
(between chunks), chunks of message records, each followed by its message indexes, metadata records, then
data end, a summary (schemas, channels, statistics, chunk indexes, metadata indexes), summary offsets, the
footer and the magic. Every record except the chunk and message headers is serialised by ``mcap.records``
itself.

Crash behaviour: a chunk still open when the process dies keeps its placeholder length (2^64 - 1), so a
reader that salvages a truncated file (``mcap.stream_reader.StreamReader``) stops there; every chunk ended
by :meth:`StreamingMcapWriter.flush` before the kill is complete.

CRCs are optional (``crc=True``): a chunk CRC of 0 means "not computed" in the spec, and computing it reads
every payload byte once more (zlib-ng's CRC-32, ~10 GB/s here: :mod:`particleviz.record._crc`).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from typing import Any

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from ._crc import crc32

MAGIC = bytes((137, 77, 67, 65, 80, 48, 13, 10))
#: chunk record: opcode, record length, start time, end time, uncompressed size, CRC, compression
#: (a length-prefixed string, here empty), records length
_CHUNK = struct.Struct("<BQQQQIIQ")
#: message record: opcode, record length, channel id, sequence, log time, publish time
_MESSAGE = struct.Struct("<BQHIQQ")
_UNFINISHED = (1 << 64) - 1  # record length of a chunk still being written

Buffer = bytes | bytearray | memoryview | Any  # anything with the buffer protocol (numpy arrays too)


def byte_view(buf: Buffer) -> memoryview:
    """A flat byte view of any C-contiguous buffer (numpy arrays of any shape, empty ones included)."""
    view = memoryview(buf)
    if view.nbytes == 0:
        return memoryview(b"")
    return view if view.ndim == 1 and view.format == "B" else view.cast("B")


def _serialise(*records: McapRecord) -> bytes:
    builder = RecordBuilder()
    for r in records:
        r.write(builder)
    return builder.end()


class StreamingMcapWriter:
    """Write an MCAP file whose message payloads are streamed from the caller's buffers.

    Args:
        path: output file (created or truncated; must be a regular, seekable file).
        chunk_size: a chunk ends once its records reach this many bytes.
        crc: compute the chunk CRCs (CRC-32 over every record byte) instead of writing 0.
        profile, library: the header's fields.

    Not thread-safe: one thread writes (``McapSink`` runs it on its background writer).
    """

    # the open chunk's state, set by _open_chunk
    _records: int
    _chunk_t0: int
    _chunk_t1: int
    _chunk_crc: int

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_size: int = 4 << 20,
        crc: bool = False,
        profile: str = "",
        library: str = "particleviz",
    ) -> None:
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be positive, got {chunk_size!r}")
        if not (hasattr(os, "writev") and hasattr(os, "pwrite")):
            raise OSError("StreamingMcapWriter needs os.writev and os.pwrite (POSIX); use the Foxglove SDK")
        self.path = os.fspath(path)
        self.chunk_size = int(chunk_size)
        self.crc = bool(crc)
        # replace an old regular file by a new one rather than truncating it: ext4 flushes a file that was
        # truncated and rewritten when it is closed (auto_da_alloc), measured here as ~0.1 s at close
        # for a 240 MB recording
        if os.path.isfile(self.path) and not os.path.islink(self.path):
            os.unlink(self.path)
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        self._pos = 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._messages = 0
        self._t_first: int | None = None
        self._t_last = 0
        self._chunk_at: int | None = None  # file offset of the open chunk's opcode
        self.error: OSError | None = None  # the first failed write (the writer stops there)
        self._write(MAGIC + _serialise(Header(profile=profile, library=library)))

    # -- registration and data --------------------------------------------------------------------

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a schema (written between chunks, so the open chunk ends first); returns its id (>= 1)."""
        schema = Schema(id=len(self._schemas) + 1, data=bytes(data), encoding=encoding, name=name)
        self._schemas.append(schema)
        self._between_chunks(_serialise(schema))
        return schema.id

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str] | None = None
    ) -> int:
        """Add a channel (between chunks, as schemas); returns its id (>= 1)."""
        if schema_id != 0 and not 1 <= schema_id <= len(self._schemas):
            raise ValueError(f"unknown schema id {schema_id!r}")
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            metadata=dict(metadata or {}),
            schema_id=schema_id,
        )
        self._channels.append(channel)
        self._counts[channel.id] = 0
        self._between_chunks(_serialise(channel))
        return channel.id

    def add_message(
        self,
        channel_id: int,
        log_time: int,
        parts: Sequence[Buffer],
        *,
        publish_time: int | None = None,
        sequence: int = 0,
    ) -> None:
        """Append one message whose payload is the concatenation of ``parts`` (bytes-like objects,
        C-contiguous numpy arrays included), written without copying them. Times in ns."""
        if channel_id not in self._counts:
            raise ValueError(f"unknown channel id {channel_id!r}")
        views = [byte_view(p) for p in parts]
        size = sum(len(v) for v in views)
        t = int(log_time)
        head = _MESSAGE.pack(
            Opcode.MESSAGE,
            22 + size,
            channel_id,
            sequence & 0xFFFFFFFF,
            t,
            t if publish_time is None else int(publish_time),
        )
        if self._chunk_at is None:
            self._open_chunk(t)
        self._index[channel_id].append((t, self._records))
        crc = self._chunk_crc
        if self.crc:
            crc = crc32(head, crc)
            for v in views:
                crc = crc32(v, crc)
        self._write(head, *views)
        self._chunk_crc = crc
        self._records += len(head) + size
        self._chunk_t0 = min(self._chunk_t0, t)
        self._chunk_t1 = max(self._chunk_t1, t)
        self._counts[channel_id] += 1
        self._messages += 1
        self._t_first = t if self._t_first is None else min(self._t_first, t)
        self._t_last = max(self._t_last, t)
        if self._records >= self.chunk_size:
            self._end_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record (between chunks) with its index in the summary."""
        record = _serialise(Metadata(name=name, metadata=dict(data)))
        self._end_chunk()
        self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(record), name=name))
        self._write(record)

    def flush(self) -> None:
        """End the open chunk: every message added so far is then in a complete chunk on the file."""
        self._end_chunk()

    def finish(self) -> None:
        """End the data section, write the summary, footer and magic, and close the file."""
        if self._fd is None:
            return
        if self.error is not None:  # the file was cut back to its last whole message: nothing more fits
            os.close(self._fd)
            self._fd = None
            return
        try:
            self._end_chunk()
            self._write(_serialise(DataEnd(data_section_crc=0)))
            self._write_summary()
        finally:
            os.close(self._fd)
            self._fd = None

    # -- chunks -----------------------------------------------------------------------------------

    def _open_chunk(self, t: int) -> None:
        self._chunk_at = self._pos
        self._records = 0
        self._chunk_t0 = self._chunk_t1 = t
        self._chunk_crc = 0
        self._index: dict[int, list[tuple[int, int]]] = {c: [] for c in self._counts}
        self._write(_CHUNK.pack(Opcode.CHUNK, _UNFINISHED, t, t, 0, 0, 0, _UNFINISHED))

    def _end_chunk(self) -> None:
        start = self._chunk_at
        if start is None:
            return
        assert self._fd is not None
        n = self._records
        try:
            os.pwrite(
                self._fd,
                _CHUNK.pack(Opcode.CHUNK, _CHUNK.size - 9 + n, self._chunk_t0, self._chunk_t1, n,
                            self._chunk_crc, 0, n),
                start,
            )
        except OSError as exc:
            self._failed(exc)
        self._chunk_at = None
        offsets: dict[int, int] = {}
        indexes = bytearray()
        for channel_id, entries in self._index.items():
            if entries:
                offsets[channel_id] = self._pos + len(indexes)
                indexes += _serialise(MessageIndex(channel_id=channel_id, records=entries))
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=self._chunk_t0,
                message_end_time=self._chunk_t1,
                chunk_start_offset=start,
                chunk_length=_CHUNK.size + n,
                message_index_offsets=offsets,
                message_index_length=len(indexes),
                compression="",
                compressed_size=n,
                uncompressed_size=n,
            )
        )
        self._write(bytes(indexes))

    def _between_chunks(self, record: bytes) -> None:
        self._end_chunk()
        self._write(record)

    # -- summary ----------------------------------------------------------------------------------

    def _write_summary(self) -> None:
        start = self._pos
        body = bytearray()
        offsets: list[SummaryOffset] = []
        stats = Statistics(
            attachment_count=0,
            channel_count=len(self._channels),
            channel_message_counts=dict(self._counts),
            chunk_count=len(self._chunk_indexes),
            message_count=self._messages,
            message_end_time=self._t_last,
            message_start_time=self._t_first or 0,
            metadata_count=len(self._metadata_indexes),
            schema_count=len(self._schemas),
        )
        groups: list[tuple[int, Sequence[McapRecord]]] = [
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [stats]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        for opcode, records in groups:
            if records:
                data = _serialise(*records)
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=start + len(body),
                                             group_length=len(data)))
                body += data
        offset_start = start + len(body)
        body += _serialise(*offsets)
        # the footer's CRC covers the summary through the footer's summary_offset_start field
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 20, start, offset_start)
        crc = crc32(footer_head, crc32(body))
        footer = _serialise(Footer(summary_start=start, summary_offset_start=offset_start, summary_crc=crc))
        self._write(bytes(body), footer, MAGIC)

    # -- file -------------------------------------------------------------------------------------

    def _failed(self, exc: OSError) -> None:
        """A write failed (disk full, file-size limit): cut the file back to its last whole record, end
        the open chunk there, and raise a :class:`~particleviz.errors.RecordingError` naming the file
        (and again at every later call). Every message written before the failure stays readable."""
        from ..errors import RecordingError

        if self.error is None:
            ours = isinstance(exc, RecordingError)
            self.error = exc if ours else RecordingError(self.path, exc, "McapSink")
            fd = self._fd
            try:
                if fd is not None:
                    start = self._chunk_at
                    if start is not None and self._records == 0:  # an empty chunk: drop its header
                        self._pos = start
                    os.ftruncate(fd, self._pos)  # shrinking needs no space
                    if start is not None and self._records:
                        n = self._records  # the chunk's whole messages; the header's bytes exist already
                        os.pwrite(fd, _CHUNK.pack(Opcode.CHUNK, _CHUNK.size - 9 + n, self._chunk_t0,
                                                  self._chunk_t1, n, self._chunk_crc, 0, n), start)
            except OSError:
                pass
            self._chunk_at = None
        raise self.error

    def _write(self, *bufs: Buffer) -> None:
        fd = self._fd
        if fd is None:
            raise ValueError("StreamingMcapWriter: write after finish()")
        if self.error is not None:
            raise self.error
        try:
            self._write_all(fd, bufs)
        except OSError as exc:
            self._failed(exc)

    def _write_all(self, fd: int, bufs: Sequence[Buffer]) -> None:
        views = [byte_view(b) for b in bufs]
        size = sum(len(v) for v in views)
        left = size
        while True:
            done = os.writev(fd, views)
            left -= done
            if left <= 0:
                break
            # a short write (a signal, a full disk about to fail): go on from where it stopped
            rest = []
            for v in views:
                if done >= len(v):
                    done -= len(v)
                else:
                    rest.append(v[done:])
                    done = 0
            views = rest
        self._pos += size
