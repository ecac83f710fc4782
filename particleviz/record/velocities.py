"""Read the recorded per-particle velocities back (beside :func:`~particleviz.record.readers.load_recording`,
which reads positions, energies and the scene).

``load_velocities(path)`` returns ``{step: (N, dim) float32}`` in m/s: from an ``.rrd``, the
``velocities`` component of ``/particles`` (:class:`~particleviz.record.RerunSink`); from an ``.mcap``,
the ``vx``/``vy``/``vz`` fields of each ``/particles`` ``foxglove.PointCloud``
(:class:`~particleviz.record.McapSink`), keyed by the step of the frame's ``/energy`` message. Frames
recorded without velocities are absent.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["AUTO_MAX", "VELOCITIES", "load_velocities"]

#: the component of the ``.rrd``'s ``/particles`` that holds the velocities
VELOCITIES = "velocities"

#: the recorders' default (``velocities=None``) records velocities for frames of up to this many
#: particles: 12 bytes more per particle and frame, which for 10^5 drops doubles the file and, measured
#: with ``particleviz bench recording``, the recording's cost per step
AUTO_MAX = 20_000


def load_velocities(path: str | os.PathLike[str]) -> dict[int, np.ndarray]:
    """``{step: (N, dim) float32 velocities [m/s]}`` of a recording (``.rrd`` or ``.mcap``, by magic)."""
    p = Path(path)
    with open(p, "rb") as f:
        head = f.read(5)
    if head.startswith(b"\x89MCAP"):
        return _mcap(p)
    if head.startswith(b"RRF"):
        return _rrd(p)
    raise ValueError(f"{str(p)!r} is not a recording: it starts with {head!r}")


def _rrd(path: Path) -> dict[int, np.ndarray]:
    from rerun.chunk import RrdReader

    out: dict[int, np.ndarray] = {}
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path != "/particles" or chunk.is_static:
            continue
        rb = chunk.to_record_batch()
        if VELOCITIES not in rb.schema.names or "step" not in rb.schema.names:
            continue
        col = rb.column(VELOCITIES)
        dim = col.type.value_type.list_size
        flat = col.values.values.to_numpy(zero_copy_only=False).astype(np.float32)
        offsets = col.offsets.to_numpy()
        for step, a, b in zip(rb.column("step").to_numpy(), offsets[:-1], offsets[1:], strict=True):
            out[int(step)] = flat[a * dim : b * dim].reshape(-1, dim)
    return out


def _mcap(path: Path) -> dict[int, np.ndarray]:
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    dim = 3
    clouds: list[Any] = []
    steps: list[int] = []
    decoders = DecoderFactory()
    with open(path, "rb") as f:
        reader = make_reader(f)
        for meta in reader.iter_metadata():
            if meta.name == "particleviz.scene" and "scene" in meta.metadata:
                dim = int(json.loads(meta.metadata["scene"]).get("dim", 3))
        for schema, channel, m in reader.iter_messages(topics=["/particles", "/energy"]):
            if channel.topic == "/energy":
                steps.append(int(json.loads(m.data)["step"]))
            else:
                decode = decoders.decoder_for("protobuf", schema)
                if decode is None:
                    raise ValueError(f"{str(path)!r}: cannot decode /particles")
                clouds.append(decode(m.data))
    out: dict[int, np.ndarray] = {}
    for step, cloud in zip(steps, clouds, strict=False):
        offsets = {fl.name: int(fl.offset) for fl in cloud.fields}
        if "vx" not in offsets:
            continue
        stride = int(cloud.point_stride)
        rows = np.frombuffer(cloud.data, np.uint8).reshape(-1, stride)
        cols = [rows[:, offsets[k] : offsets[k] + 4].copy().view(np.float32).ravel()
                for k in ("vx", "vy", "vz")]
        out[step] = np.stack(cols[:dim], axis=1)
    return out
