"""Read the recorded per-particle velocities back (beside :func:`~particleviz.record.readers.load_recording`,
which reads positions, energies and the scene).

``load_velocities(path)`` returns ``{step: (N, dim) float32}`` in m/s: from an ``.rrd``, the
``velocities`` component of ``/particles`` (:class:`~particleviz.record.RerunSink`); from an ``.mcap``,
the ``vx``/``vy``/``vz`` fields of each ``/particles`` ``foxglove.PointCloud``
(:class:`~particleviz.record.McapSink`), keyed by the step of the frame's ``/energy`` message. Frames
recorded without velocities are absent; the read is :func:`~particleviz.record.readers.load_recording`'s.
"""

from __future__ import annotations

import os

import numpy as np

from ._files import VELOCITIES

__all__ = ["AUTO_MAX", "VELOCITIES", "load_velocities"]

#: the recorders' default (``velocities=None``) records velocities for frames of up to this many
#: particles: 12 bytes more per particle and frame, which for 10^5 drops doubles the file and, measured
#: with ``particleviz bench recording``, the recording's cost per step
AUTO_MAX = 20_000


def load_velocities(path: str | os.PathLike[str]) -> dict[int, np.ndarray]:
    """``{step: (N, dim) float32 velocities [m/s]}`` of a recording (``.rrd`` or ``.mcap``, by magic).

    Read by :func:`~particleviz.record.readers.load_recording` (``velocities=True``), so a damaged or
    cut file gives the velocities of its intact frames, checked as the positions are (an ``.rrd``'s
    ``velocities_crc32``, an MCAP's chunk CRCs), with its :class:`RecordingWarning`, and never kills
    the process.
    """
    from .readers import load_recording

    rec = load_recording(path, velocities=True)
    return {f.step: f.velocities for f in rec.frames if f.velocities is not None}
