"""Check an ``.rrd`` file's framing and every message before rerun's decoder sees it.

rerun 0.41's decoder aborts the whole process on some damaged bytes (a flipped bit in an Arrow IPC
body length makes it allocate petabytes: ``memory allocation failed``, SIGABRT), and it gives up on the
whole file at the first bad message or a bad footer. So the reader walks the file itself first:

* the framing (``RRF2`` file header of 12 bytes; messages ``u64 kind, u64 length, payload``; an ``End``
  message of kind 0 holding the footer, then a 32-byte stream footer ending in ``RRF2FOOT``);
* each payload against its kind's protobuf shape (1 ``SetStoreInfo``, 2 ``ArrowMsg``, 3
  ``BlueprintActivationCommand``), and for an ``ArrowMsg`` its LZ4 block and Arrow IPC stream, decoded
  and validated with pyarrow (which refuses lengths beyond the data instead of allocating them), and
  its IPC metadata walked where pyarrow is lenient and rerun's arrow-rs panics (:mod:`._ipc_check`).

Measured on a 500-frame rope recording (0.9 MB): the check takes ~16 ms beside ~30 ms for the read
itself, where reading in a child process (the other way to keep a panic away from the caller) added
0.6 s to every read. A message with a damaged kind whose payload has another kind's shape is kept with
that kind; after a damaged length the walk resynchronises on the next message that checks out.
"""

from __future__ import annotations

import mmap
import os
import struct
from dataclasses import dataclass, field
from typing import Any

from ._ipc_check import check_ipc_metadata

HEADER = 12
FOOTER = 32
_FOOT_MAGIC = b"RRF2FOOT"
#: rerun 0.41's file header: ``RRF2``, the writer's version, options (LZ4, protobuf)
_HEADER_OPTIONS = b"\x01\x02\x00\x00"
#: the fields (number: wire type) each message kind may carry; 2 = length-delimited, 0 = varint
_SHAPES: dict[int, dict[int, int]] = {
    1: {1: 2, 2: 2},  # SetStoreInfo: row id, store info
    2: {1: 2, 2: 0, 3: 0, 4: 0, 5: 2, 6: 2, 7: 0},  # ArrowMsg: store id, compression, size, encoding,
    #                                                 payload, chunk id, is_static
    3: {1: 2, 2: 0, 3: 0},  # BlueprintActivationCommand: blueprint id, make active, make default
}
_REQUIRED = {1: (2,), 2: (1, 5), 3: (1,)}
_LZ4_MAX_RATIO = 255  # an LZ4 block never expands by more than this


@dataclass
class RrdMessage:
    """One message of the file: where it is and the kind it is read as."""

    offset: int  # of its 16-byte header
    kind: int
    length: int  # of its payload


@dataclass
class RrdScan:
    """What :func:`scan_rrd` found.

    ``messages`` are the messages that check out (kinds repaired where the payload says so);
    ``damage`` describes every message dropped or repaired; ``cut`` is set when the file ends inside a
    message (a killed writer); ``footer`` is the ``End`` message when it and the stream footer are whole.
    """

    header: bytes
    size: int
    messages: list[RrdMessage] = field(default_factory=list)
    damage: list[str] = field(default_factory=list)
    cut: str | None = None
    footer: RrdMessage | None = None

    @property
    def clean(self) -> bool:
        """No message was dropped or repaired (the file may still be cut short)."""
        return not self.damage


def _varint(b: bytes | memoryview, i: int) -> tuple[int, int]:
    r = s = 0
    while True:
        if i >= len(b) or s > 63:
            raise ValueError("bad varint")
        c = b[i]
        i += 1
        r |= (c & 0x7F) << s
        s += 7
        if c < 0x80:
            return r, i


def _fields(b: bytes | memoryview) -> dict[int, tuple[int, Any]]:
    """The top-level protobuf fields of ``b``: number -> (wire type, value); ValueError if malformed."""
    i, out = 0, {}
    while i < len(b):
        tag, i = _varint(b, i)
        num, wire = tag >> 3, tag & 7
        v: Any
        if wire == 0:
            v, i = _varint(b, i)
        elif wire == 2:
            n, i = _varint(b, i)
            if i + n > len(b):
                raise ValueError("field runs past the message")
            v, i = b[i : i + n], i + n
        elif wire == 1:
            v, i = b[i : i + 8], i + 8
        elif wire == 5:
            v, i = b[i : i + 4], i + 4
        else:
            raise ValueError(f"wire type {wire}")
        if i > len(b):
            raise ValueError("field runs past the message")
        out[num] = (wire, v)
    return out


def check_payload(kind: int, payload: bytes | memoryview) -> str | None:
    """None when ``payload`` is a well-formed message of ``kind``, else why not."""
    shape = _SHAPES.get(kind)
    if shape is None:
        return f"unknown message kind {kind}"
    try:
        fields = _fields(payload)
    except ValueError as exc:
        return f"not a protobuf message ({exc})"
    for num, (wire, _v) in fields.items():
        if shape.get(num) != wire:
            return f"unexpected field {num}"
    if any(num not in fields for num in _REQUIRED[kind]):
        return "a required field is missing"
    if kind == 2:
        return _check_arrow(fields)
    return None


def _check_arrow(fields: dict[int, tuple[int, Any]]) -> str | None:
    import pyarrow as pa

    body = fields[5][1]
    compression = fields.get(2, (0, 1))[1]
    encoding = fields.get(4, (0, 1))[1]
    if encoding != 1:
        return f"unknown encoding {encoding}"
    try:
        if compression == 2:  # LZ4 block, its decompressed size in field 3
            size = fields.get(3, (0, 0))[1]
            if not 0 < size <= _LZ4_MAX_RATIO * len(body) + 64:
                return f"implausible decompressed size {size}"
            raw = pa.Codec("lz4_raw").decompress(body, decompressed_size=size)
        elif compression in (0, 1):
            raw = pa.py_buffer(bytes(body))
        else:
            return f"unknown compression {compression}"
        schema = None
        for message in pa.ipc.MessageReader.open_stream(raw):  # one pass: each message checked, then read
            # what pyarrow tolerates and arrow-rs panics on (an abort of the whole process)
            problem = check_ipc_metadata(message.type, message.metadata.to_pybytes(),
                                         message.body.size if message.body is not None else 0)
            if problem is not None:
                return f"Arrow payload does not check out: {problem}"
            if message.type == "schema":
                schema = pa.ipc.read_schema(message)
            elif schema is None:
                return "a record batch before its schema"
            else:
                pa.ipc.read_record_batch(message, schema).validate(full=True)
    except Exception as exc:  # pyarrow refuses: lengths beyond the data, bad offsets, bad LZ4 block
        return f"Arrow payload does not decode ({' '.join(str(exc).split())[:120]})"
    return None


def _footer_at(data: Any, off: int, size: int) -> RrdMessage | None:
    """The ``End`` message at ``off`` when it and the stream footer close the file exactly."""
    kind, length = struct.unpack_from("<QQ", data, off)
    if kind == 0 and off + 16 + length + FOOTER == size and bytes(data[size - 12 : size - 4]) == _FOOT_MAGIC:
        return RrdMessage(off, 0, length)
    return None


def _whole_message(data: Any, off: int, size: int, kinds: tuple[int, ...] = (1, 2, 3)) -> RrdMessage | None:
    """A message starting at ``off`` whose payload checks out as one of ``kinds`` (the header's own
    kind first), or None."""
    if off + 16 > size:
        return None
    kind, length = struct.unpack_from("<QQ", data, off)
    if off + 16 + length > size:
        return None
    payload = memoryview(data)[off + 16 : off + 16 + length]
    try:
        for k in sorted(kinds, key=lambda k: k != kind):
            if check_payload(k, payload) is None:
                return RrdMessage(off, k, length)
        return None
    finally:
        payload.release()


def _resync(data: Any, start: int, size: int) -> int | None:
    """The offset of the next message at or after ``start`` whose header and payload check out, or of
    the footer; None when there is none."""
    tags = [struct.pack("<Q", k) for k in (2, 1, 3, 0)]
    pos = start
    while pos + 16 <= size:
        hits = [h for h in (data.find(t, pos) for t in tags) if h >= 0]
        if not hits:
            return None
        at = min(hits)
        if at + 16 > size:
            return None
        if _footer_at(data, at, size) is not None:
            return at
        m = _whole_message(data, at, size, kinds=(1, 2, 3))
        if m is not None and struct.unpack_from("<Q", data, at)[0] == m.kind:
            return at
        pos = at + 1
    return None


def scan_rrd(path: str | os.PathLike[str]) -> RrdScan:
    """Walk ``path``'s framing and check every message (see the module's docstring)."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        if size < HEADER:
            return RrdScan(header=f.read(), size=size, cut="shorter than the file header")
        data = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    try:
        return _scan(data, size)
    finally:
        data.close()


def _scan(data: Any, size: int) -> RrdScan:
    header = bytes(data[:HEADER])
    if header[8:12] != _HEADER_OPTIONS:
        header = header[:8] + _HEADER_OPTIONS
    scan = RrdScan(header=header, size=size)
    off = HEADER
    while off < size:
        if off + 16 > size:
            scan.cut = f"the last {size - off} bytes are a cut message header"
            break
        kind, length = struct.unpack_from("<QQ", data, off)
        if kind == 0 and length < size:
            scan.footer = _footer_at(data, off, size)
            if scan.footer is not None:
                break
            if off + 16 + length + FOOTER > size:
                scan.cut = "cut short inside its footer"
                break
        if kind in _SHAPES and off + 16 + length > size and _resync(data, off + 1, size) is None:
            scan.cut = f"cut short: {off + 16 + length - size} bytes of a last message missing"
            break
        msg = _whole_message(data, off, size)
        if msg is not None:
            if msg.kind != kind:
                scan.damage.append(f"the message at byte {off} has a damaged kind ({kind}, "
                                   f"read as {msg.kind})")
            scan.messages.append(msg)
            off += 16 + msg.length
            continue
        nxt = _resync(data, off + 1, size)
        what = (f"the message at byte {off} does not decode"
                + (f" ({check_payload(kind, data[off + 16 : off + 16 + length])})"
                   if kind in _SHAPES and off + 16 + length <= size else " (damaged header)"))
        if nxt is None:
            scan.damage.append(f"{what}; nothing after it could be read")
            break
        scan.damage.append(f"{what}; {nxt - off} bytes skipped")
        off = nxt
    return scan


def write_messages(src: str | os.PathLike[str], scan: RrdScan, messages: list[RrdMessage],
                   dst: str | os.PathLike[str]) -> None:
    """Write an ``.rrd`` of ``messages`` (read from ``src``, kinds as ``scan`` read them) to ``dst``,
    without a footer (rerun then streams it front to back)."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        g.write(scan.header)
        for m in messages:
            f.seek(m.offset + 16)
            g.write(struct.pack("<QQ", m.kind, m.length))
            g.write(f.read(m.length))
