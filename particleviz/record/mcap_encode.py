"""Fast protobuf encoding of the Foxglove messages the MCAP sink writes.

The per-frame messages (``foxglove.PointCloud`` and the springs ``foxglove.SceneUpdate``) are assembled
from a header serialised once with ``foxglove_schemas_protobuf`` plus the bulk arrays (float32 points,
packed once by a compiled pass) — protobuf accepts fields in any order, so the changing fields
(timestamp, point data) simply follow the cached ones. No Python loop runs per point.
"""

from __future__ import annotations

import numpy as np


def varint(n: int) -> bytes:
    """Protobuf base-128 varint of a non-negative int."""
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def field_bytes(number: int, payload: bytes | bytearray | memoryview) -> bytes:
    """A length-delimited field (wire type 2): tag, length, payload."""
    return varint((number << 3) | 2) + varint(len(payload)) + bytes(payload)


def timestamp_field(number: int, t_ns: int) -> bytes:
    """A ``google.protobuf.Timestamp`` submessage field for ``t_ns`` nanoseconds (>= 0)."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    body = b""
    if sec:
        body += b"\x08" + varint(sec)
    if nsec:
        body += b"\x10" + varint(nsec)
    return varint((number << 3) | 2) + varint(len(body)) + body


def descriptor_set(name: str) -> bytes:
    """Serialised ``FileDescriptorSet`` of ``foxglove.<name>`` (the MCAP protobuf schema data)."""
    import importlib

    from mcap_protobuf.schema import build_file_descriptor_set

    mod = importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2")
    return build_file_descriptor_set(getattr(mod, name)).SerializeToString()


class PointCloudEncoder:
    """Encodes positions as a ``foxglove.PointCloud`` with packed float32 x, y, z.

    ``point_stride`` is 12 bytes, fields ``x``/``y``/``z`` at offsets 0/4/8; 2-D input packs z = 0.
    :meth:`parts` returns the message as three pieces (header, the points themselves, timestamp) so a
    streaming writer can send the points from the caller's buffer without joining them.

    ``colors`` (``(N, 3)`` uint8, per particle, e.g. one colour per galaxy) adds ``red``/``green``/
    ``blue``/``alpha`` uint8 fields at offsets 12..15 (stride 16: Foxglove's "RGBA (separate fields)"
    colour mode) to frames of exactly N points; other frames stay xyz-only. Those frames are interleaved
    in one copy, so this is for scenes of fixed, moderate size (the colour costs 4 bytes per point).

    Velocities (``parts(..., vel=...)``, ``(N, 3)`` float32 m/s) add float32 ``vx``/``vy``/``vz`` fields
    after the others (offsets 12/16/20, stride 24; after the colour: 16/20/24, stride 28), interleaved in
    one copy likewise.
    """

    def __init__(self, frame_id: str = "world", colors: np.ndarray | None = None) -> None:
        from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
        from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

        msg = PointCloud(frame_id=frame_id, point_stride=12)
        msg.pose.orientation.w = 1.0
        for i, n in enumerate("xyz"):
            msg.fields.append(PackedElementField(name=n, offset=4 * i, type=PackedElementField.FLOAT32))
        self._header = msg.SerializeToString()
        self._rgba: np.ndarray | None = None
        if colors is not None and len(colors):
            c = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
            self._rgba = np.concatenate([c, np.full((len(c), 1), 255, np.uint8)], axis=1)
            msg.point_stride = 16
            for i, n in enumerate(("red", "green", "blue", "alpha")):
                msg.fields.append(PackedElementField(name=n, offset=12 + i, type=PackedElementField.UINT8))
            self._header_rgba = msg.SerializeToString()
            self._rows = np.zeros(len(c), dtype=[("xyz", "<f4", (3,)), ("rgba", "u1", (4,))])
            self._rows["rgba"] = self._rgba
        self._msg, self._PEF = msg, PackedElementField
        self._heads: dict[tuple[bool, bool], bytes] = {}
        self._n = -1
        self._head = b""
        self._key: tuple[bool, bool] = (False, False)
        self._vrows: dict[tuple[int, bool], np.ndarray] = {}
        self._xyz = np.zeros((0, 3), np.float32)

    def _header_for(self, coloured: bool, with_v: bool) -> bytes:
        """The serialised header (fields, stride) of frames with/without colour and velocity fields."""
        key = (coloured, with_v)
        if key not in self._heads:
            msg = type(self._msg)()
            msg.CopyFrom(self._msg)
            del msg.fields[3:]
            offset = 12
            if coloured:
                for i, n in enumerate(("red", "green", "blue", "alpha")):
                    msg.fields.append(self._PEF(name=n, offset=12 + i, type=self._PEF.UINT8))
                offset = 16
            if with_v:
                for i, n in enumerate(("vx", "vy", "vz")):
                    msg.fields.append(self._PEF(name=n, offset=offset + 4 * i, type=self._PEF.FLOAT32))
                offset += 12
            msg.point_stride = offset
            self._heads[key] = msg.SerializeToString()
        return self._heads[key]

    def parts(
        self, xyz: np.ndarray, t_ns: int, vel: np.ndarray | None = None
    ) -> tuple[bytes, np.ndarray, bytes]:
        """``xyz``: ``(N, 3)`` float32 C-contiguous points in metres; time in ns; ``vel``: optional
        ``(N, 3)`` float32 velocities (m/s). The message bytes are ``b"".join(parts)`` (``xyz`` is
        returned as is, not copied, unless coloured or with velocities: then the interleaved rows, valid
        until the next call)."""
        if xyz.dtype != np.float32 or xyz.ndim != 2 or xyz.shape[1] != 3 or not xyz.flags.c_contiguous:
            raise ValueError(f"xyz must be (N, 3) C-contiguous float32, got {xyz.dtype} {xyz.shape}")
        n = len(xyz)
        coloured = self._rgba is not None and n == len(self._rgba)
        if vel is not None:
            return self._parts_v(xyz, vel, t_ns, coloured)
        if n != self._n or self._key != (coloured, False):
            head = self._header_rgba if coloured else self._header
            self._head = head + varint((6 << 3) | 2) + varint((16 if coloured else 12) * n)
            self._n, self._key = n, (coloured, False)
        if coloured:
            self._rows["xyz"] = xyz
            return self._head, self._rows.view(np.uint8), timestamp_field(1, t_ns)
        return self._head, xyz, timestamp_field(1, t_ns)

    def _parts_v(
        self, xyz: np.ndarray, vel: np.ndarray, t_ns: int, coloured: bool
    ) -> tuple[bytes, np.ndarray, bytes]:
        n = len(xyz)
        if vel.shape != (n, 3):
            raise ValueError(f"vel must be ({n}, 3) like xyz, got {vel.shape}")
        rows = self._vrows.get((n, coloured))
        if rows is None:
            fields = [("xyz", "<f4", (3,))] + ([("rgba", "u1", (4,))] if coloured else [])
            rows = np.zeros(n, dtype=[*fields, ("v", "<f4", (3,))])
            if coloured:
                rows["rgba"] = self._rgba
            self._vrows = {(n, coloured): rows}  # one size at a time (emitters change it)
        rows["xyz"] = xyz
        rows["v"] = vel
        if n != self._n or self._key != (coloured, True):
            self._head = (self._header_for(coloured, True) + varint((6 << 3) | 2)
                          + varint(rows.dtype.itemsize * n))
            self._n, self._key = n, (coloured, True)
        return self._head, rows.view(np.uint8), timestamp_field(1, t_ns)

    def encode(self, positions: np.ndarray, t_ns: int) -> bytes:
        """``(N, dim)`` positions in metres (any float dtype and strides); returns the message bytes."""
        from ..kernels import pack_points_f32
        from .mcap_stream import byte_view

        n = len(positions)
        if self._xyz.shape[0] != n:
            self._xyz = np.empty((n, 3), np.float32)
        pack_points_f32(np.asarray(positions, dtype=np.float64), self._xyz)
        head, xyz, ts = self.parts(self._xyz, t_ns)
        return b"".join((head, byte_view(xyz), ts))


class LineListEncoder:
    """Encodes spring segments as a ``foxglove.SceneUpdate`` with one ``LINE_LIST`` ``LinePrimitive``.

    The primitive's ``points`` are the particles that take part in a spring (each once) and its
    ``indices`` (cached) name the segment end points, so a frame costs 29 bytes per sprung particle.
    """

    #: ``Point3`` as a packed ``points`` field: tag, len, then x/y/z doubles each behind a tag
    _DT = np.dtype(
        [
            ("tag", "u1"),
            ("len", "u1"),
            ("tx", "u1"),
            ("x", "<f8"),
            ("ty", "u1"),
            ("y", "<f8"),
            ("tz", "u1"),
            ("z", "<f8"),
        ]
    )

    def __init__(
        self,
        pairs: np.ndarray,
        *,
        entity_id: str = "springs",
        frame_id: str = "world",
        thickness: float = 0.005,
        color: tuple[float, float, float, float] = (0.9, 0.9, 0.9, 1.0),
    ) -> None:
        from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
        from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity

        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        self.used, inverse = np.unique(pairs.ravel(), return_inverse=True)
        line = LinePrimitive(type=LinePrimitive.LINE_LIST, thickness=thickness, scale_invariant=False)
        line.pose.orientation.w = 1.0
        line.color.r, line.color.g, line.color.b, line.color.a = color
        line.indices.extend(inverse.astype(np.uint32).tolist())
        self._line_head = line.SerializeToString()
        self._entity_head = SceneEntity(frame_id=frame_id, id=entity_id).SerializeToString()
        self._pts = np.zeros(len(self.used), self._DT)
        self._pts["tag"] = (5 << 3) | 2
        self._pts["len"] = 27
        self._pts["tx"], self._pts["ty"], self._pts["tz"] = 0x09, 0x11, 0x19

    def encode(self, positions: np.ndarray, t_ns: int) -> bytes:
        """``positions``: ``(N, dim)`` metres of all particles; returns SceneUpdate bytes."""
        p = positions[self.used]
        self._pts["x"] = p[:, 0]
        self._pts["y"] = p[:, 1]
        if p.shape[1] > 2:
            self._pts["z"] = p[:, 2]
        line = self._line_head + self._pts.tobytes()
        entity = b"".join(
            (self._entity_head, timestamp_field(1, t_ns), varint((11 << 3) | 2), varint(len(line)), line)
        )
        return varint((2 << 3) | 2) + varint(len(entity)) + entity


class SphereListEncoder:
    """Encodes particles as a ``foxglove.SceneUpdate`` of one entity with a ``SpherePrimitive`` per
    particle, of diameter ``2 * radius`` (metres), so Foxglove draws small scenes at their true size
    (a ``PointCloud``'s points have a size in pixels only).

    Each sphere is a fixed 111-byte record (pose with position and identity orientation, size, colour:
    every field written, colour channels kept >= 1/255 so none is left out), serialised once by
    ``foxglove_schemas_protobuf``; a frame writes its float64 x, y, z into the records' slots, three
    numpy assignments. ``colors``: ``(N, 3)`` uint8 per particle, or one RGB for all.
    """

    _MARK = (1.2345678901, -2.3456789012, 3.4567890123)  # placeholders, found by their bytes in a record

    def __init__(
        self,
        n: int,
        radius: float,
        colors: np.ndarray | tuple[int, int, int],
        *,
        entity_id: str = "particles",
        frame_id: str = "world",
    ) -> None:
        from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity

        c = np.broadcast_to(np.asarray(colors, dtype=np.float64).reshape(-1, 3), (n, 3))
        rgb = np.maximum(c / 255.0, 1.0 / 255.0)
        records = []
        for k in range(n):
            e = SceneEntity()
            s = e.spheres.add()
            s.pose.position.x, s.pose.position.y, s.pose.position.z = self._MARK
            s.pose.orientation.w = 1.0
            s.size.x = s.size.y = s.size.z = 2.0 * float(radius)
            s.color.r, s.color.g, s.color.b = (float(v) for v in rgb[k])
            s.color.a = 1.0
            records.append(e.SerializeToString())
        sizes = {len(r) for r in records}
        if len(sizes) > 1:  # pragma: no cover - every field is non-zero, so the length is fixed
            raise AssertionError(f"sphere records of unequal length: {sizes}")
        width = sizes.pop() if records else 0
        self._rows = np.frombuffer(b"".join(records), np.uint8).reshape(n, width).copy()
        if n:
            head = records[0]
            self._at = [head.index(np.float64(v).tobytes()) for v in self._MARK]
        self._entity_head = SceneEntity(frame_id=frame_id, id=entity_id).SerializeToString()
        self.n = n

    def encode(self, xyz: np.ndarray, t_ns: int) -> bytes:
        """``xyz``: ``(n, 3)`` positions in metres (2-D: z = 0); returns the SceneUpdate bytes."""
        if len(xyz) != self.n:
            raise ValueError(f"expected {self.n} points, got {len(xyz)}")
        rows = self._rows
        for k, at in enumerate(getattr(self, "_at", [])):
            rows[:, at : at + 8] = np.ascontiguousarray(xyz[:, k], dtype="<f8").view(np.uint8).reshape(-1, 8)
        entity = self._entity_head + timestamp_field(1, t_ns) + rows.tobytes()
        return varint((2 << 3) | 2) + varint(len(entity)) + entity
