"""What Rerun shows first when it opens an ``.rrd``: the blueprint it activates, and that blueprint's view.

An ``.rrd`` may hold several blueprints (the recorder sends a second one at close when the run left the
first one's frame). ``rerun.chunk.RrdReader.blueprints()`` lists them in no particular order; which one
the viewer opens with is said by the file's ``BlueprintActivationCommand`` messages, in file order: the
last one with ``make_active`` wins (else the last ``make_default``). Those messages are read here from the
file's own framing (``RRF2``: a 12-byte header, then messages of ``u64 kind, u64 length, payload``; kind
3 is the activation command, a protobuf ``{1: StoreId {2: recording_id}, 2: make_active, 3: make_default}``).
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
from rerun.chunk import RrdReader

#: Rerun's default vertical field of view of a 3-D view (``re_view_spatial``'s ``DEFAULT_FOV_Y``)
RERUN_FOV_Y_DEG = 55.0


def _varint(b: bytes, i: int) -> tuple[int, int]:
    shift = n = 0
    while True:
        c = b[i]
        i += 1
        n |= (c & 0x7F) << shift
        shift += 7
        if not c & 0x80:
            return n, i


def _fields(b: bytes) -> list[tuple[int, int | bytes]]:
    """(field number, value) of a protobuf message: varints as ints, length-delimited as bytes."""
    out: list[tuple[int, int | bytes]] = []
    i = 0
    while i < len(b):
        key, i = _varint(b, i)
        num, wire = key >> 3, key & 7
        if wire == 0:
            v, i = _varint(b, i)
            out.append((num, v))
        elif wire == 2:
            n, i = _varint(b, i)
            out.append((num, b[i : i + n]))
            i += n
        else:
            raise ValueError(f"unexpected wire type {wire}")
    return out


def activations(path) -> list[tuple[str, bool, bool]]:
    """``(blueprint recording id, make_active, make_default)`` of each activation command, file order."""
    data = Path(path).read_bytes()
    assert data[:4] == b"RRF2"
    out = []
    off = 12
    while off + 16 <= len(data):
        kind, length = struct.unpack("<QQ", data[off : off + 16])
        payload = data[off + 16 : off + 16 + length]
        off += 16 + length
        if kind == 0:  # end of stream (the footer follows)
            break
        if kind != 3:
            continue
        f = dict(_fields(payload))
        store = dict(_fields(f[1]))
        out.append((store[2].decode(), bool(f.get(2, 0)), bool(f.get(3, 0))))
    return out


def opening_blueprint(path):
    """The ``StoreEntry`` of the blueprint Rerun opens ``path`` with."""
    acts = activations(path)
    active = [a for a in acts if a[1]] or [a for a in acts if a[2]]
    assert active, f"{path}: no blueprint is activated"
    want = active[-1][0]
    (entry,) = [b for b in RrdReader(str(path)).blueprints() if b.recording_id == want]
    return entry


def blueprint_columns(path, store) -> dict[str, dict[str, list]]:
    """entity path -> {component: first row's values} of a blueprint store."""
    out: dict[str, dict[str, list]] = {}
    for c in RrdReader(str(path)).stream(store=store):
        rb = c.to_record_batch()
        cols = out.setdefault(c.entity_path, {})
        for name in rb.schema.names:
            if ":" in name:
                cols[name] = rb.column(name).to_pylist()[0]
    return out


def outside_opening_view(path, points: np.ndarray, dim: int) -> np.ndarray:
    """Boolean mask of the ``(K, dim)`` scene-coordinate ``points`` that Rerun's opening view of ``path``
    does not show.

    3-D: the points must lie in front of the eye, within half the vertical field of view (for a view
    about as wide as tall, :data:`RERUN_FOV_Y_DEG`, less 2.5° for a view up to 10 % narrower than tall) of
    the line from the eye to its look target. 2-D: inside the visual bounds, with y flipped (the
    recording draws +y up through a ``scale (1, -1, 1)`` transform).
    """
    bp = blueprint_columns(path, opening_blueprint(path))
    p = np.asarray(points, dtype=np.float64).reshape(-1, dim)
    if dim == 3:
        (eye,) = [v for k, v in bp.items() if k.endswith("/EyeControls3D")]
        pos = np.ravel(eye["EyeControls3D:position"])
        target = np.ravel(eye["EyeControls3D:look_target"])
        axis = (target - pos) / np.linalg.norm(target - pos)
        rel = p - pos
        dist = np.linalg.norm(rel, axis=1)
        cos = (rel @ axis) / np.maximum(dist, 1e-12)
        return cos < math.cos(math.radians(0.5 * RERUN_FOV_Y_DEG - 2.5))
    (bounds,) = [v for k, v in bp.items() if k.endswith("/VisualBounds2D")]
    (rng,) = bounds["VisualBounds2D:range"]
    (x0, x1), (y0, y1) = rng["x_range"], rng["y_range"]
    drawn_y = -p[:, 1]
    return (p[:, 0] < x0) | (p[:, 0] > x1) | (drawn_y < y0) | (drawn_y > y1)
