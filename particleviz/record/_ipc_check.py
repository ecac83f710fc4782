"""Check the Arrow IPC metadata of an ``.rrd`` message where pyarrow is lenient and arrow-rs (inside
rerun's decoder) panics, aborting the process.

Found by flipping every bit of one message of a recording (9,712 flips): 41 of the flips that pyarrow's
full validation accepts made rerun 0.41 abort (SIGABRT), with two panics inside arrow-rs 58:

- ``FloatingPoint type with precision of <UNKNOWN 64> not supported``: a type enum out of range in the
  schema, which pyarrow reads as some other type;
- ``the offset of the new Buffer cannot exceed the existing length``: a record batch buffer whose
  length or offset lies beyond the message body. pyarrow never reads that buffer: it skips a validity
  bitmap when the null count is 0.

So every message's flatbuffer ``Message`` is walked here. For a schema, every field's type tag and
enums are checked, children included. For a record batch, every buffer must lie inside the body, and
every node's counts must be in range. Arrow's ``Message.fbs`` and ``Schema.fbs`` give the layout.
"""

from __future__ import annotations

import struct
from typing import Any

#: Arrow's ``Type`` union: the highest tag (LargeListView)
_MAX_TYPE = 26
_FLOAT, _INT, _DECIMAL, _DATE, _TIME, _TIMESTAMP, _INTERVAL, _UNION, _DURATION = 3, 2, 7, 8, 9, 10, 11, 14, 18
#: the allowed values of each type table's enum fields: tag -> ((field index, struct format, values),)
_ENUMS: dict[int, tuple[tuple[int, str, frozenset[int]], ...]] = {
    _FLOAT: ((0, "<h", frozenset({0, 1, 2})),),  # precision: HALF, SINGLE, DOUBLE
    _INT: ((0, "<i", frozenset({8, 16, 32, 64})),),  # bitWidth
    _DECIMAL: ((2, "<i", frozenset({32, 64, 128, 256})),),  # bitWidth
    _DATE: ((0, "<h", frozenset({0, 1})),),  # DAY, MILLISECOND
    _TIME: ((0, "<h", frozenset({0, 1, 2, 3})), (1, "<i", frozenset({32, 64}))),
    _TIMESTAMP: ((0, "<h", frozenset({0, 1, 2, 3})),),
    _INTERVAL: ((0, "<h", frozenset({0, 1, 2})),),
    _UNION: ((0, "<h", frozenset({0, 1})),),
    _DURATION: ((0, "<h", frozenset({0, 1, 2, 3})),),
}
#: ``Message.header`` kinds: Schema, DictionaryBatch, RecordBatch
_SCHEMA, _DICTIONARY, _RECORD_BATCH = 1, 2, 3
_MAX_DEPTH = 64


class _Buf:
    """Bounds-checked little-endian reads of one flatbuffer."""

    def __init__(self, data: bytes) -> None:
        self.data = data

    def read(self, fmt: str, pos: int) -> Any:
        if pos < 0 or pos + struct.calcsize(fmt) > len(self.data):
            raise ValueError(f"read at {pos} beyond the metadata ({len(self.data)} bytes)")
        return struct.unpack_from(fmt, self.data, pos)[0]

    def table(self, pos: int) -> tuple[int, tuple[int, ...]]:
        """``(pos, field offsets)`` of the table at ``pos``."""
        vt = pos - self.read("<i", pos)
        size = self.read("<H", vt)
        if size < 4 or size % 2:
            raise ValueError(f"vtable size {size}")
        return pos, tuple(self.read("<H", vt + 4 + 2 * k) for k in range((size - 4) // 2))

    def field(self, table: tuple[int, tuple[int, ...]], index: int) -> int | None:
        pos, offsets = table
        return pos + offsets[index] if index < len(offsets) and offsets[index] else None

    def deref(self, pos: int) -> int:
        return pos + self.read("<I", pos)

    def vector(self, pos: int) -> tuple[int, int]:
        """``(start, length)`` of the vector that the offset field at ``pos`` points to."""
        at = self.deref(pos)
        return at + 4, self.read("<I", at)


def check_ipc_metadata(kind: str, metadata: bytes, body_size: int) -> str | None:
    """None when the flatbuffer ``Message`` ``metadata`` (of a ``kind`` "schema" or "record batch"
    message whose body has ``body_size`` bytes) is within what arrow-rs accepts, else why not."""
    buf = _Buf(metadata)
    try:
        message = buf.table(buf.deref(0))
        tag_at, header_at, length_at = (buf.field(message, k) for k in (1, 2, 3))
        tag = buf.read("<B", tag_at) if tag_at is not None else 0
        if header_at is None:
            return "a message without a header"
        header = buf.table(buf.deref(header_at))
        if tag == _SCHEMA:
            fields_at = buf.field(header, 1)
            if fields_at is not None:
                _check_fields(buf, fields_at, 0)
        elif tag in (_RECORD_BATCH, _DICTIONARY):
            if tag == _DICTIONARY:  # DictionaryBatch: id, data (a RecordBatch), isDelta
                data_at = buf.field(header, 1)
                if data_at is None:
                    return "a dictionary batch without data"
                header = buf.table(buf.deref(data_at))
            declared = buf.read("<q", length_at) if length_at is not None else 0
            if not 0 <= declared <= body_size:
                return f"body length {declared} beyond the body ({body_size} bytes)"
            return _check_batch(buf, header, declared)
        else:
            return f"unknown message header type {tag}"
    except (ValueError, struct.error, RecursionError) as exc:
        return f"malformed IPC metadata ({exc})"
    return None


def _check_batch(buf: _Buf, batch: tuple[int, tuple[int, ...]], body: int) -> str | None:
    length_at, nodes_at, buffers_at = (buf.field(batch, k) for k in (0, 1, 2))
    rows = buf.read("<q", length_at) if length_at is not None else 0
    if rows < 0:
        return f"negative row count {rows}"
    if nodes_at is not None:
        start, count = buf.vector(nodes_at)
        for k in range(count):  # FieldNode: length, null_count (int64 each)
            n, nulls = buf.read("<q", start + 16 * k), buf.read("<q", start + 16 * k + 8)
            if n < 0 or not 0 <= nulls <= n:
                return f"field node {k}: length {n}, null count {nulls}"
    if buffers_at is not None:
        start, count = buf.vector(buffers_at)
        for k in range(count):  # Buffer: offset, length (int64 each)
            off, size = buf.read("<q", start + 16 * k), buf.read("<q", start + 16 * k + 8)
            if off < 0 or size < 0 or off + size > body:
                return f"buffer {k} at {off}, {size} bytes, beyond the body ({body} bytes)"
    return None


def _check_fields(buf: _Buf, vector_at: int, depth: int) -> None:
    """Every ``Field`` of the vector at ``vector_at`` and its children: raises ValueError on a type tag
    or an enum value that arrow-rs does not know."""
    if depth > _MAX_DEPTH:
        raise ValueError("fields nested too deep")
    start, count = buf.vector(vector_at)
    for k in range(count):
        field = buf.table(buf.deref(start + 4 * k))
        tag_at, type_at, children_at = (buf.field(field, j) for j in (2, 3, 5))
        tag = buf.read("<B", tag_at) if tag_at is not None else 0
        if not 0 < tag <= _MAX_TYPE:
            raise ValueError(f"field {k}: type tag {tag}")
        if type_at is None:
            raise ValueError(f"field {k}: no type table")
        table = buf.table(buf.deref(type_at))
        for index, fmt, allowed in _ENUMS.get(tag, ()):
            at = buf.field(table, index)
            value = buf.read(fmt, at) if at is not None else min(allowed)  # absent: the default
            if value not in allowed:
                raise ValueError(f"field {k}: type {tag} has the value {value} (allowed {sorted(allowed)})")
        if children_at is not None:
            _check_fields(buf, children_at, depth + 1)
