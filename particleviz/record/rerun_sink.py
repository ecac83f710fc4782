"""Rerun ``.rrd`` recorder (no viewer is spawned).

Layout of the recording (application id ``particleviz``):

* timelines ``step`` (sequence) and ``sim_time`` (duration, seconds);
* ``/particles`` — ``Points3D`` (``Points2D`` for 2-D scenes): positions per frame and, beside them in
  the same rows, ``velocities`` (a ``Vector3D``/``Vector2D`` component, float32 m/s, one per point, so
  selecting or hovering a point shows its velocity; by default for scenes of up to 20,000 particles,
  ``velocities=True``/``False`` for any); radii (the scene's
  radius: Rerun's radii are radii, so the drawn diameter is 2r) and colours static, pinned particles
  (``SceneInfo.fixed``) in the viewers' shared ``PINNED_COLOR``;
* ``/springs`` — ``LineStrips3D``/``2D``, one 2-point strip per spring and frame, only with springs;
  ``/springs/topology`` — ``AnyValues(pairs=...)`` at the frames whose topology changed;
* ``/colliders/<i>_<kind>`` — static geometry: planes as a grid of lines sized to the scene (no normal
  arrow), spheres as solid ``Ellipsoids3D``, boxes as ``Boxes3D`` (2-D: a line, ``Ellipses2D``,
  ``Boxes2D``); containers (``inside``) as wireframes;
* ``/energy/kinetic``, ``/energy/potential``, ``/energy/total`` [J] and ``/timing/step_ms`` [ms] —
  ``Scalars`` with fixed colours and names (``SeriesLines``, static). A scene without potential energy
  (``SceneInfo.has_potential`` False) records only the kinetic series; the initial state (step 0, no
  step timed yet) has no step-time sample;
* recording property ``particleviz`` — ``AnyValues(scene=<SceneInfo as JSON>)`` (with the pins,
  :func:`~particleviz.record._files.scene_to_json`), for the reader;
* ``/particleviz/checksum`` — ``AnyValues(positions_crc32=..., time_crc32=..., energy_crc32=...,
  velocities_crc32=...)``: CRC-32s of each frame's float32 positions, of its step and ``sim_time``
  nanoseconds (int64), of its energies (float64, the potential only where recorded) and of its float32
  velocities (in batches that have them), so the reader finds damaged bytes (rrd itself has no
  checksum; :func:`~particleviz.record._files.row_crc32`);
* ``/about`` — a static markdown ``TextDocument``: the scene's name and description, integrator, dt and
  frame interval, and its colour legend (:func:`~particleviz.record._about.about_markdown`); with a
  legend (``SceneInfo.legend``, pinned particles) ``/particles`` also carries ``class_ids`` and an
  ``AnnotationContext``, so hovering a particle names its group;
* a default blueprint, laid out for what a reviewer looks at first: the motion (the spatial view, framed
  on ``SceneInfo.bounds`` by an initial eye / 2-D visual bounds; when the particles went beyond that box,
  ``close()`` sends a second blueprint, made active, framing the box of the whole run, resizes the planes'
  grids to it and rewrites the scene property with those ``bounds``); beside it the "about" text
  (small), then the energy (a large plot with a legend top right, where it hides no early or low
  samples), then the step time (a small one); side panels collapsed, the ``sim_time`` timeline active.

2-D scenes: Rerun's 2-D views draw +y downwards, so ``/particles``, ``/springs`` and ``/colliders`` carry
a static ``Transform3D(scale=(1, -1, 1))``: the data stay in the scene's coordinates (the reader and a
hover show them as recorded) and the picture has +y up, as in ``particleviz view``.

Frames are buffered (converted to float32 once; the simulation packs 3-D positions straight into the
batch buffer, :meth:`RerunSink.points_buffer`) and their points sent with ``send_columns`` as one
columnar batch of up to ``batch_frames`` frames / ``max_batch_bytes``; the per-frame scalars (energies,
step times, checksums) go in batches of up to ``batch_frames`` frames of their own, so a batch of points
holding one or two big frames does not cost five more ``send_columns`` calls. Every ``flush_seconds``
of wall time both batches are sent and the stream flushed to the file, so a killed process loses at most
the frames since the last flush. Rerun encodes and writes on its own threads; the batch buffers live in
Arrow-owned memory so those threads release them without Python's GIL (:func:`arrow_buffer_array`).
A side thread computes each batch's checksums and run box and does the periodic flushes, beside the
simulation (the CRC and box passes release the GIL). ``background=True``
additionally hands the point batches to a Python worker thread (:mod:`particleviz.record._background`,
at most ``inflight`` waiting); it only adds GIL hand-offs, so it is off by default.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..kernels import pack_points_f32
from ..paths import check_nonempty, check_overwrite
from ..validation import as_real
from ._about import about_markdown, legend_class_ids, legend_entries
from ._background import BackgroundWriter
from ._crc import crc32
from ._files import (
    check_writable,
    frame_points_f32,
    open_error,
    plane_basis,
    row_crc32,
    scene_to_json,
    unit,
    vec,
)
from ._guard import FifoPump
from ._viser_scene import particle_colors
from .base import Frame, SceneInfo, Sink, drawable_colliders
from .framing import RunBox
from .velocities import AUTO_MAX, VELOCITIES

MODES = ("columns", "log")

#: fixed (colour, line width in UI points) of the plotted series: told apart at a glance, light or dark theme
SERIES: dict[str, tuple[tuple[int, int, int], float]] = {
    "kinetic": ((230, 85, 30), 2.0),
    "potential": ((40, 120, 230), 2.0),
    "total": ((110, 110, 110), 2.5),
    "step_ms": ((150, 90, 200), 1.5),
}
#: batches whose checksums and run box the side thread may still owe (each keeps its buffer alive)
SIDE_BATCHES = 4
#: particles smaller than this share of the scene's extent are drawn at a fixed on-screen size instead
MIN_RADIUS_SHARE = 0.003
#: collider colours: a grey ground, a green ball, a gold box
PLANE_RGB, SPHERE_RGB, BOX_RGB = (140, 140, 150), (90, 190, 120), (200, 170, 70)
#: constraint guides: a dark wire, red pins
WIRE_RGB, PIN_RGB = (90, 90, 110), (210, 50, 50)


def _particle_colors(scene: SceneInfo) -> Any:
    """The particles' static colours: per particle when they differ (``scene.colors``, pinned particles
    in the viewers' shared pinned colour), else the one scene colour."""
    n = len(scene.fixed) if scene.fixed is not None else len(scene.colors) if scene.colors is not None else 0
    colors = particle_colors(scene, n) if n else scene.color
    return colors if isinstance(colors, np.ndarray) else [colors]


def _ui_px(points: float) -> float:
    """A radius in UI points (Rerun's convention: negative radii are screen-space)."""
    return -abs(points)


class RerunSink(Sink):
    """Record frames to a Rerun ``.rrd`` file.

    Args:
        path: output ``.rrd`` file (overwritten). Its directory must exist.
        batch_frames: frames buffered before one columnar ``send_columns`` batch is sent.
        flush_seconds: send the batch and flush the file at least this often (wall seconds).
        max_batch_bytes: bound of the buffered positions (and, separately, spring points), float32
            bytes. Each batch costs ~0.5 ms of Python on the simulation thread; bigger batches make
            bigger chunks, which cost Rerun's encoder (LZ4, on its own thread) more per byte and a
            bounded read (``load_recording(max_bytes=...)``, ``particleviz view``) more memory.
            Measured here (rain, 10^5 particles every 5th step, CPU per frame: simulation thread's
            extra / Rerun's and the side threads, against 2.76 ms of physics a frame): 1.10 / 2.93 ms
            at 3 MB, 0.84 / 2.78 at 6 MB, 0.79 / 2.79 at 12 MB (the default), 0.65 / 3.98 at 24 MB;
            the peak memory of an 8 MB-bounded read of 80 frames of 50,000 points was 31 MB at 3 MB,
            72 MB at 6 MB and 121 MB at 12 MB.
        mode: ``"columns"`` (batched ``send_columns``, the default, measured faster) or ``"log"``
            (one ``rr.log`` per entity and frame; kept for comparison, see ``particleviz.bench.recording``).
        overwrite: replace an existing file that is not a recording of this format (by default such a
            file is refused with ``FileExistsError``; an existing recording or an empty file is replaced).
        plane_size: edge length in metres of the grid drawn for a plane collider; None (default): sized
            to the scene's bounds (``SceneInfo.bounds``, :func:`particleviz.record.framing.plane_patch`).
        background: send batches to Rerun from a Python worker thread (columns mode; default False,
            see the module docstring).
        inflight: batches that may wait for the worker at once (each up to ``max_batch_bytes``).
        velocities: record each particle's velocity (float32, m/s) beside its position: True, False, or
            None (default): for scenes of up to :data:`~particleviz.record.velocities.AUTO_MAX`
            particles (columns mode only: 12 bytes per 3-D particle and frame, and one float32 pass).
    """

    keeps_frames = False  # write() copies what it keeps into its batch buffer

    wants_velocities = True

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        batch_frames: int = 64,
        flush_seconds: float = 1.0,
        max_batch_bytes: int = 12 << 20,
        mode: str = "columns",
        plane_size: float | None = None,
        overwrite: bool = False,
        background: bool = False,
        inflight: int = 2,
        velocities: bool | None = None,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if batch_frames < 1:
            raise ValueError(f"batch_frames must be >= 1, got {batch_frames!r}")
        check_nonempty(path, "RerunSink path")
        self.path = str(check_writable(path, "RerunSink"))
        check_overwrite(self.path, "rrd", "RerunSink", overwrite)
        flush_seconds = as_real(flush_seconds, "RerunSink flush_seconds", positive=True)
        self.batch_frames = int(batch_frames)
        self.flush_seconds = float(flush_seconds)
        self.max_batch_bytes = int(max_batch_bytes)
        self.mode = mode
        self._velocities = velocities
        self.wants_velocities = velocities is not False and mode == "columns"
        self.plane_size = None if plane_size is None else float(plane_size)
        if isinstance(inflight, bool) or not isinstance(inflight, int) or inflight < 1:
            raise ValueError(f"inflight must be a positive integer, got {inflight!r}")
        self.background, self.inflight = bool(background), inflight
        self._bg: BackgroundWriter | None = None
        #: the side thread (columns mode): the checksums and run box of each batch and the periodic
        #: flushes, so the simulation thread pays none of them (0.3-0.5 ms a 10^5-point frame, 50 ms a
        #: flush, here)
        self._side: BackgroundWriter | None = None
        self._rec: Any = None
        #: frames passed to ``write`` / frames known to be on disk (sent and flushed)
        self.frames_written = 0
        self.frames_flushed = 0
        # rerun is imported here, not in open(): the first import in a process takes ~0.4 s, which the
        # run's wall time (and its steps/s) counted; a rope's 1,500 steps themselves take ~0.2 s
        import rerun  # noqa: F401

    # -- Sink interface -------------------------------------------------------------------------------

    def open(self, scene: SceneInfo) -> None:
        import rerun as rr

        if scene.dim not in (2, 3):
            raise ValueError(f"scene.dim must be 2 or 3, got {scene.dim!r}")
        self._rr = rr
        from .framing import scene_box

        self._scene = scene
        self._dim = int(scene.dim)
        self._center, self._half = scene_box(scene)
        self._Points = rr.Points3D if self._dim == 3 else rr.Points2D
        self._Strips = rr.LineStrips3D if self._dim == 3 else rr.LineStrips2D
        self._arrow = _ArrowColumns(rr, self._dim)
        rec = rr.RecordingStream("particleviz", send_properties=True)
        # rerun writes into a pipe whose bytes a thread copies to the file: a failed write (disk full)
        # becomes one RecordingError at the next call instead of rerun's log lines and a late failure
        self._pump: FifoPump | None = None
        try:
            if FifoPump.available():
                self._pump = FifoPump(self.path, "RerunSink")
            rec.save(self._pump.fifo if self._pump else self.path, default_blueprint=self._blueprint())
        except OSError as exc:
            if self._pump is not None:
                self._pump.abandon()
            raise open_error(self.path, "RerunSink", exc) from None
        except Exception as exc:
            if self._pump is not None:
                self._pump.abandon()
            raise OSError(f"RerunSink: cannot write recording {self.path!r}: {exc}") from exc
        self._rec = rec
        self._rec_for_worker: Any = rec
        if self.mode == "log":
            rec.set_log_tick_enabled(False)
            rec.set_log_time_enabled(False)
        rec.send_property("particleviz", rr.AnyValues(scene=scene_to_json(scene)))
        rec.send_recording_name(scene.name)
        if self._dim == 3:
            rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        else:  # Rerun's 2-D views put +y down: flip the drawing, not the data
            for entity in ("particles", "springs", "colliders"):
                rec.log(entity, rr.Transform3D(scale=(1.0, -1.0, 1.0)), static=True)
        self._log_series_style()
        colors = _particle_colors(scene)
        ids = legend_class_ids(scene, colors) if isinstance(colors, np.ndarray) else None
        if ids is not None:  # the legend: hovering a particle names its group
            rec.log("particles", rr.AnnotationContext(
                [rr.ClassDescription(info=rr.AnnotationInfo(id=i, label=label, color=rgb))
                 for i, (label, rgb) in enumerate(legend_entries(scene))]), static=True)
        rec.log("particles", self._Points.from_fields(radii=[self._point_radius()], colors=colors,
                                                      class_ids=ids), static=True)
        about = rr.TextDocument(about_markdown(scene), media_type=rr.MediaType.MARKDOWN)
        rec.log("about", about, static=True)  # what the scene is, its integrator and dt, its colours
        self._pairs = np.asarray(scene.springs, dtype=np.int64).reshape(-1, 2)
        if len(self._pairs):
            self._log_spring_style()
        self._log_colliders()
        # static data goes through rerun's batcher, columns do not: flush now so the static chunks sit at
        # the front of the file and survive a truncation
        rec.flush()
        self._reset_batch()
        self._reset_series()
        #: CRC-32s of the frames' float32 positions / velocities, in frame order, not yet sent (the side
        #: thread's: :meth:`_check_batch` appends, :meth:`_send_series` takes)
        self._crcs: list[int] = []
        self._vel_crcs: list[int | None] = []
        self._crc_ready = threading.Condition()
        self._run_box = RunBox()
        self._last_flush = time.monotonic()
        self.frames_written = 0
        self.frames_flushed = 0
        if self.background and self.mode == "columns":
            self._bg = BackgroundWriter("particleviz-rerun", [object() for _ in range(self.inflight)])
        if self.mode == "columns":
            self._side = BackgroundWriter("particleviz-rerun-side", [object() for _ in range(SIDE_BATCHES)])
        self._flush_queued = False

    def write(self, frame: Frame) -> None:
        if self._rec is None:
            raise RuntimeError("RerunSink.write() before open() (or after close())")
        if self._pump is not None:
            self._pump.check()  # stop at the first failed write
        if frame.springs is not None:
            self._topology_changed(frame)
        if self.mode == "log":
            self._log_frame(frame)
        else:
            self._buffer_frame(frame)
        self.frames_written += 1
        now = time.monotonic()
        if now - self._last_flush >= self.flush_seconds:
            self._flush(wait=False)

    def flush(self) -> None:
        """Send the buffered frames and flush the file; returns when they are on disk."""
        self._flush(wait=True)

    def _flush(self, wait: bool) -> None:
        if self._rec is None:
            return
        self._send_batch()
        self._send_series()
        self._last_flush = time.monotonic()
        rec, count, pump = self._rec, self.frames_written, self._pump

        def job() -> None:
            try:
                rec.flush()
                if pump is not None:
                    pump.drain()
                self.frames_flushed = count
            finally:
                self._flush_queued = False

        side = self._side
        if wait:  # the side thread's queued checksums first, then the batches queued for a worker
            if side is not None:
                side.wait()
            self._run(job, wait=True)
        elif side is not None and self._bg is None:
            if not self._flush_queued:  # a periodic flush: beside the simulation, one at a time
                self._flush_queued = True
                side.submit(job)
        else:
            self._run(job)  # on the worker, after the batches queued for it
        if pump is not None:
            pump.check()

    def close(self) -> None:
        rec, bg, side = self._rec, self._bg, self._side
        if rec is None:
            return
        try:
            self._send_batch()
            self._send_series()
        finally:
            self._rec, self._bg, self._side = None, None, None
            try:
                try:
                    if bg is not None:
                        bg.close()  # runs the queued batches; raises the worker's error
                finally:
                    if side is not None:
                        side.close()  # the run box complete, the last periodic flush done
            finally:
                # the worker's reference too (its queue is done): the stream's __del__ (a flush) then
                # runs in this close, where a stopping CLI's signals only say "please wait", not during
                # the interpreter's teardown
                self._rec_for_worker = None
                self._widen_view(rec)
                rec.flush()
                rec.disconnect()
                if self._pump is not None:
                    self._pump.close()
            self.frames_flushed = self.frames_written
        if self._pump is not None:
            self._pump.check()

    def _widen_view(self, rec: Any) -> None:
        """At close, when the particles went beyond the opening view: a blueprint framing the whole run
        (made active, so Rerun opens with it), planes and the particle size re-sized to it, and the
        scene property's ``bounds`` widened to it (so ``particleviz view`` frames the run too)."""
        import warnings

        from .framing import scene_box

        scene = self._run_box.widened(self._scene)
        if scene is None:
            return
        radius = self._point_radius()
        self._scene, self._rec = scene, rec
        self._center, self._half = scene_box(scene)
        try:
            rec.send_blueprint(self._blueprint(), make_active=True, make_default=True)
            if self._point_radius() != radius:
                rec.log("particles", self._Points.from_fields(radii=[self._point_radius()]), static=True)
            self._log_colliders()
            rec.send_property("particleviz", self._rr.AnyValues(scene=scene_to_json(scene)))
        except Exception as exc:  # the frames are on disk: a view of only the start is no reason to fail
            warnings.warn(f"RerunSink: could not widen the view of {self.path!r} to the run: {exc}",
                          stacklevel=3)
        finally:
            self._rec = None

    def points_buffer(self, n: int) -> np.ndarray | None:
        """The batch buffer's rows for the next 3-D frame: the simulation packs its float32 positions
        there, so nothing is copied (see :class:`~particleviz.record.base.Sink`)."""
        if self._rec is None or self.mode != "columns" or self._dim != 3:
            return None
        self._make_room(n)
        assert self._pos_buf is not None
        return self._pos_buf[self._pos_used : self._pos_used + n]

    def _run(self, fn: Any, wait: bool = False) -> None:
        """Call ``fn()`` on the worker after the batches queued so far (directly without a worker)."""
        bg = self._bg
        if bg is None:
            fn()
            return
        bg.submit(fn)
        if wait:
            bg.wait()

    def outputs(self) -> list[str]:
        return [self.path]

    # -- per-frame data -------------------------------------------------------------------------------

    def _reset_batch(self) -> None:
        """A new batch of points (see :meth:`_reset_series` for the per-frame scalars)."""
        self._steps: list[int] = []
        self._times: list[float] = []
        self._lengths: list[int] = []
        self._pos_buf: np.ndarray | None = None
        self._vel_buf: np.ndarray | None = None  # the velocities, row for row beside _pos_buf
        self._vel_all = True  # every frame of the batch came with velocities
        self._vel_rows: list[bool] = []  # which frames of the batch did
        self._pos_used = 0
        self._spr_buf: np.ndarray | None = None
        self._spr_used = 0
        self._spr_rows: list[int] = []  # index of the frames that have springs
        self._spr_counts: list[int] = []

    def _reset_series(self) -> None:
        """A new batch of the per-frame scalars: energies, step times and checksums. They go to Rerun
        in batches of up to ``batch_frames`` frames, apart from the points (a batch of 10^5 points holds
        one or two frames, and each ``send_columns`` call costs ~0.2 ms of Python here)."""
        self._s_steps: list[int] = []
        self._s_times: list[float] = []
        self._ke: list[float] = []
        self._pe: list[float] = []
        self._ms: list[float] = []
        self._s_vel: bool | None = None  # the series' frames came with velocities (None: no frame yet)

    def _new_buf(self, rows_per_frame: int, rows: int) -> np.ndarray:
        """A float32 ``(cap, dim)`` batch buffer in memory Arrow owns (see :func:`arrow_buffer_array`)."""
        bytes_per_row = 4 * self._dim
        cap = max(rows, min(self.batch_frames * rows_per_frame, self.max_batch_bytes // bytes_per_row))
        return arrow_buffer_array(cap, self._dim)

    def _make_room(self, n: int) -> None:
        """Ensure the batch buffers take one more frame of ``n`` points (sending the batch if not)."""
        m = 2 * len(self._pairs)
        fits = (
            self._pos_buf is not None
            and self._pos_used + n <= len(self._pos_buf)
            and (m == 0 or (self._spr_buf is not None and self._spr_used + m <= len(self._spr_buf)))
        )
        if not fits and self._steps:
            self._send_batch()
        if self._velocities is None and n > AUTO_MAX:  # a big scene: positions only (see AUTO_MAX)
            self.wants_velocities = False
        if self._pos_buf is None or self._pos_used + n > len(self._pos_buf):
            self._pos_buf, self._pos_used = self._new_buf(n, n), 0
            self._vel_buf = self._new_buf(n, n) if self.wants_velocities else None
        if m and self._spr_buf is None:
            self._spr_buf = self._new_buf(m, m)

    def _buffer_frame(self, frame: Frame) -> None:
        pos = frame.positions
        n = len(pos)
        m = 2 * len(self._pairs)
        self._make_room(n)
        has_vel = self._vel_buf is not None and frame.velocities is not None
        if self._s_vel is not None and has_vel != self._s_vel:  # one velocity checksum column a batch
            self._send_series()  # (and the points before it)
            self._make_room(n)
        self._s_vel = has_vel
        assert self._pos_buf is not None
        dst = self._pos_buf[self._pos_used : self._pos_used + n]
        p32 = frame.points32
        if self._dim == 3:
            if not (p32 is not None and n and _same_data(p32, dst)):  # else packed there: points_buffer
                frame_points_f32(frame, dst)  # the single float32 pass (or a copy of the simulation's)
        else:
            with np.errstate(over="ignore", invalid="ignore"):  # a blowing-up run casts to inf: keep it
                dst[...] = pos if frame.points32 is None else frame.points32[:, :2]
        vel = self._vel_buf
        if vel is not None:
            if frame.velocities is None:
                self._vel_all = False
            else:
                rows = vel[self._pos_used : self._pos_used + n]
                if self._dim == 3:
                    pack_points_f32(frame.velocities, rows)
                else:
                    with np.errstate(over="ignore", invalid="ignore"):
                        rows[...] = frame.velocities
        self._vel_rows.append(has_vel)
        self._pos_used += n
        if m:
            assert self._spr_buf is not None
            np.take(dst, self._pairs.ravel(), axis=0, out=self._spr_buf[self._spr_used : self._spr_used + m])
            self._spr_used += m
            self._spr_rows.append(len(self._steps))
            self._spr_counts.append(len(self._pairs))
        self._lengths.append(n)
        self._steps.append(int(frame.step))
        self._times.append(float(frame.time))
        self._s_steps.append(int(frame.step))
        self._s_times.append(float(frame.time))
        self._ke.append(float(frame.kinetic_energy))
        self._pe.append(float(frame.potential_energy))
        self._ms.append(1e3 * float(frame.step_seconds))
        if len(self._steps) >= self.batch_frames:
            self._send_batch()
        if len(self._s_steps) >= self.batch_frames:
            self._send_series()

    def _send_batch(self) -> None:
        """Hand the buffered points to Rerun (on the worker when there is one) and start a new batch."""
        if not self._steps:
            return
        assert self._pos_buf is not None
        batch = _Batch(
            steps=np.asarray(self._steps, dtype=np.int64),
            times=np.asarray(self._times, dtype=np.float64),
            points=self._pos_buf[: self._pos_used],
            velocities=(self._vel_buf[: self._pos_used] if self._vel_buf is not None and self._vel_all
                        else None),
            lengths=self._lengths,
            springs=None if not self._spr_rows or self._spr_buf is None else self._spr_buf[: self._spr_used],
            spring_rows=np.asarray(self._spr_rows, dtype=np.intp),
            spring_counts=self._spr_counts,
        )
        # the checksums of its frames and the box where the view must reach at close: on the side
        # thread (the buffers are never written again; Rerun keeps zero-copy references to them until
        # it has written them)
        velocities = self._vel_buf[: self._pos_used] if self._vel_buf is not None else None
        has_vel = self._vel_rows
        if self._side is not None:
            token = self._side.acquire()
            self._side.submit(lambda: self._check_batch(batch.points, velocities, batch.lengths, has_vel),
                              token)
        else:
            self._check_batch(batch.points, velocities, batch.lengths, has_vel)
        self._reset_batch()
        bg = self._bg
        if bg is None:
            self._send(batch)
        else:
            token = bg.acquire()  # bounds the batches in flight
            bg.submit(lambda: self._send(batch), token)

    def _check_batch(self, points: np.ndarray, velocities: np.ndarray | None, lengths: list[int],
                     has_vel: list[bool]) -> None:
        """The CRC-32 of each frame's float32 positions and velocities (None: the frame has none),
        queued for the series in frame order, and the run box grown by the batch (the side thread; rrd
        has no checksum of its own: flipped bytes would pass)."""
        start = 0
        crcs: list[int] = []
        vel_crcs: list[int | None] = []
        for n, v in zip(lengths, has_vel, strict=True):
            crcs.append(crc32(points[start : start + n].data))
            vel = velocities[start : start + n] if v and velocities is not None else None
            vel_crcs.append(None if vel is None else crc32(vel.data))
            start += n
        with self._crc_ready:
            self._crcs += crcs
            self._vel_crcs += vel_crcs
            self._crc_ready.notify_all()
        self._run_box.add(points)

    def _send_series(self) -> None:
        """Hand the buffered per-frame scalars to Rerun, after the points of the same frames, once the
        side thread has the frames' checksums."""
        if not self._s_steps:
            return
        self._send_batch()
        # sent from this thread, once the side thread has the frames' checksums (it has, but for the
        # last batch, as a rule): one thread's sends reach the file in a fixed order, so a run's file
        # layout does not depend on thread timing
        k, side = len(self._s_steps), self._side
        with self._crc_ready:
            while len(self._crcs) < k:
                if side is not None and side.error is not None:
                    raise side.error
                self._crc_ready.wait(0.05)
            crcs, self._crcs = self._crcs[:k], self._crcs[k:]
            vel_crcs, self._vel_crcs = self._vel_crcs[:k], self._vel_crcs[k:]
        series = _Series(
            steps=np.asarray(self._s_steps, dtype=np.int64),
            times=np.asarray(self._s_times, dtype=np.float64),
            ke=np.asarray(self._ke),
            pe=np.asarray(self._pe),
            ms=np.asarray(self._ms),
            crcs=np.asarray(crcs, np.uint32),
            velocity_crcs=np.asarray(vel_crcs, np.uint32) if self._s_vel else None,
        )
        self._reset_series()
        self._send_scalars(series)

    def _time_index(self, steps: np.ndarray, seconds: np.ndarray) -> tuple[list[Any], np.ndarray]:
        """Rerun's time columns of these frames, and their ``sim_time`` as int64 nanoseconds: the
        nanoseconds Rerun stores for these seconds, made here so the checksum covers them."""
        rr = self._rr
        times = (seconds * 1e9).astype("timedelta64[ns]")
        return [rr.TimeColumn("step", sequence=steps), rr.TimeColumn("sim_time", duration=times)], times

    def _send(self, b: _Batch) -> None:
        """Rerun's side of one batch of points (the worker thread, or the caller without one)."""
        rr, rec = self._rr, self._rec_for_worker
        steps = b.steps
        idx, times = self._time_index(steps, b.times)
        columns = [self._arrow.points(b.points, b.lengths)]
        if b.velocities is not None:
            columns.append(self._arrow.vectors(b.velocities, b.lengths))
        rec.send_columns("particles", indexes=idx, columns=columns)
        if b.springs is not None:
            rows = b.spring_rows
            sidx = [
                rr.TimeColumn("step", sequence=steps[rows]),
                rr.TimeColumn("sim_time", duration=times[rows]),
            ]
            col = self._arrow.strips(b.springs, b.spring_counts)
            rec.send_columns("springs", indexes=sidx, columns=[col])

    def _send_scalars(self, b: _Series) -> None:
        """Rerun's side of one batch of per-frame scalars."""
        rr, rec = self._rr, self._rec_for_worker
        steps = b.steps
        idx, times = self._time_index(steps, b.times)
        ke = b.ke
        energies = [ke, b.pe] if self._scene.has_potential else [ke]
        sums = {"positions_crc32": b.crcs, "time_crc32": row_crc32(steps, times.view(np.int64)),
                "energy_crc32": row_crc32(*energies)}
        if b.velocity_crcs is not None:
            sums["velocities_crc32"] = b.velocity_crcs
        # the kinetic energy last: a file cut short keeps the frames whose kinetic energy arrived
        # (readers.load_recording), so every other part of those frames is in the file before it (one
        # thread's send_columns calls reach the file in order)
        ms = b.ms
        timed = ms > 0.0  # the initial state had no step: no 0 ms sample
        if timed.any():
            tidx = [
                rr.TimeColumn("step", sequence=steps[timed]),
                rr.TimeColumn("sim_time", duration=times[timed]),
            ]
            rec.send_columns("timing/step_ms", indexes=tidx, columns=rr.Scalars.columns(scalars=ms[timed]))
        rec.send_columns("particleviz/checksum", indexes=idx, columns=rr.AnyValues.columns(**sums))
        series = []
        if self._scene.has_potential:
            series += [("energy/potential", b.pe), ("energy/total", ke + b.pe)]
        for path, values in [*series, ("energy/kinetic", ke)]:
            rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(scalars=values))

    def _log_frame(self, frame: Frame) -> None:
        rr, rec = self._rr, self._rec
        rec.set_time("step", sequence=int(frame.step))
        rec.set_time("sim_time", duration=float(frame.time))
        pos = np.asarray(frame.positions, dtype=np.float32)
        self._run_box.add(pos)
        rec.log("particles", self._Points.from_fields(positions=pos))
        if len(self._pairs):
            rec.log("springs", self._Strips.from_fields(strips=pos[self._pairs]))
        ke, pe = float(frame.kinetic_energy), float(frame.potential_energy)
        rec.log("energy/kinetic", rr.Scalars(ke))
        if self._scene.has_potential:
            rec.log("energy/potential", rr.Scalars(pe))
            rec.log("energy/total", rr.Scalars(ke + pe))
        if frame.step_seconds > 0.0:
            rec.log("timing/step_ms", rr.Scalars(1e3 * float(frame.step_seconds)))

    def _topology_changed(self, frame: Frame) -> None:
        self._send_batch()  # strips of earlier frames use the old pairs
        assert frame.springs is not None
        new = np.asarray(frame.springs, dtype=np.int64).reshape(-1, 2)
        if len(new) and not len(self._pairs):
            self._run(self._log_spring_style)
        self._pairs = new
        self._spr_buf = None
        rr, rec = self._rr, self._rec
        idx = [
            rr.TimeColumn("step", sequence=[int(frame.step)]),
            rr.TimeColumn("sim_time", duration=[frame.time]),
        ]
        column = rr.AnyValues.columns(pairs=new.ravel()).partition([new.size])
        self._run(lambda: rec.send_columns("springs/topology", indexes=idx, columns=column))

    # -- static data ----------------------------------------------------------------------------------

    def _log_spring_style(self) -> None:
        radius = max(0.25 * self._scene.radius, 1e-4)
        self._rec_for_worker.log(
            "springs", self._Strips.from_fields(radii=[radius], colors=[(200, 200, 200)]), static=True
        )

    def _point_radius(self) -> float:
        """The particles' drawn radius: the scene's (metres), or 2.5 UI points when that would be under
        ~1 pixel in a view of the whole scene (rain: 0.02 m drops in a 10 m box)."""
        extent = 2.0 * float(self._half.max())
        return float(self._scene.radius) if self._scene.radius >= MIN_RADIUS_SHARE * extent else _ui_px(2.5)

    def _log_series_style(self) -> None:
        rr, rec = self._rr, self._rec
        names = ["kinetic"] + (["potential", "total"] if self._scene.has_potential else [])
        for name in names:
            rgb, width = SERIES[name]
            rec.log(
                f"energy/{name}",
                rr.SeriesLines(colors=[rgb], names=[f"{name} [J]"], widths=[width]),
                static=True,
            )
        rgb, width = SERIES["step_ms"]
        rec.log(
            "timing/step_ms", rr.SeriesLines(colors=[rgb], names=["step [ms]"], widths=[width]), static=True
        )

    def _blueprint(self) -> Any:
        import rerun.blueprint as rrb

        from .framing import eye, nice_cell

        scene, center, half = self._scene, self._center, self._half
        contents = ["/particles", "/springs", "/colliders/**"]
        spatial: rrb.Spatial3DView | rrb.Spatial2DView
        if self._dim == 3:
            has_plane = any(c.kind == "plane" for c in scene.colliders)
            spatial = rrb.Spatial3DView(
                origin="/",
                contents=contents,
                name=scene.name,
                eye_controls=rrb.EyeControls3D(
                    kind=rrb.components.Eye3DKind.Orbital,
                    position=eye(center, half, fov_deg=40.0).tolist(),  # with margin: the view is not square
                    look_target=center.tolist(),
                    eye_up=(0.0, 0.0, 1.0),
                ),
                # a ground plane draws its own grid; else Rerun's, at the scene's scale
                line_grid=rrb.LineGrid3D(visible=not has_plane, spacing=nice_cell(2.0 * float(half.max()))),
            )
        else:
            pad = 0.08 * float(half[:2].max())
            lo, hi = center[:2] - half[:2] - pad, center[:2] + half[:2] + pad
            spatial = rrb.Spatial2DView(
                origin="/",
                contents=contents,
                name=scene.name,
                visual_bounds=rrb.VisualBounds2D(
                    x_range=[lo[0], hi[0]], y_range=[-hi[1], -lo[1]]
                ),  # y flipped
            )
        return rrb.Blueprint(
            rrb.Horizontal(
                spatial,
                rrb.Vertical(
                    rrb.TextDocumentView(origin="/about", name="about"),
                    rrb.TimeSeriesView(
                        origin="/energy",
                        name="energy [J]",
                        # top right: bottom left hid the kinetic energy's rise and a potential's minimum
                        plot_legend=rrb.PlotLegend(corner=rrb.components.Corner2D.RightTop, visible=True),
                    ),
                    rrb.TimeSeriesView(
                        origin="/timing", name="step time [ms]", plot_legend=rrb.PlotLegend(visible=False)
                    ),
                    row_shares=[1, 3, 1],
                ),
                column_shares=[3, 2],
            ),
            rrb.BlueprintPanel(state="collapsed"),
            rrb.SelectionPanel(state="collapsed"),
            rrb.TimePanel(state="collapsed", timeline="sim_time"),
            collapse_panels=False,
        )

    def _log_colliders(self) -> None:
        from .framing import nice_cell, plane_patch

        rr, rec, dim = self._rr, self._rec, self._dim
        for i, c in drawable_colliders(self._scene.colliders, "RerunSink"):
            path = f"colliders/{i}_{c.kind}"
            p = c.params
            inside = bool(p.get("inside", False))
            if c.kind == "plane":
                point, n = vec(p, "point", dim), unit(vec(p, "normal", dim))
                foot, size = plane_patch(point, n, self._center, self._half)
                if self.plane_size is not None:
                    size = self.plane_size
                if dim == 2:
                    d = np.array([-n[1], n[0]])
                    seg = np.array([foot[:2] - 0.5 * size * d, foot[:2] + 0.5 * size * d])
                    rec.log(
                        path, rr.LineStrips2D([seg], colors=[PLANE_RGB], radii=[_ui_px(2.0)]), static=True
                    )
                else:
                    lines = int(min(round(size / nice_cell(size)), 40)) + 1
                    rec.log(
                        path,
                        rr.LineStrips3D(_grid(foot, n, size, lines), colors=[PLANE_RGB], radii=[_ui_px(1.0)]),
                        static=True,
                    )
            elif c.kind == "sphere":
                center, r = vec(p, "center", dim), float(p["radius"])
                if dim == 2:
                    rec.log(
                        path,
                        rr.Ellipses2D(centers=[center[:2]], half_sizes=[(r, r)], colors=[SPHERE_RGB]),
                        static=True,
                    )
                else:
                    rec.log(
                        path,
                        rr.Ellipsoids3D(
                            centers=[center],
                            half_sizes=[(r, r, r)],
                            colors=[SPHERE_RGB],
                            fill_mode="majorwireframe" if inside else "solid",
                        ),
                        static=True,
                    )
            elif c.kind in ("polyline", "markers"):
                self._log_guide(path, c)
            elif c.kind == "box":
                lo, hi = vec(p, "lower", dim), vec(p, "upper", dim)
                if dim == 2:
                    rec.log(
                        path,
                        rr.Boxes2D(
                            mins=[lo[:2]], sizes=[(hi - lo)[:2]], colors=[BOX_RGB], radii=[_ui_px(1.5)]
                        ),
                        static=True,
                    )
                else:
                    rec.log(
                        path,
                        rr.Boxes3D(
                            centers=[0.5 * (lo + hi)],
                            half_sizes=[0.5 * (hi - lo)],
                            colors=[BOX_RGB],
                            fill_mode="majorwireframe" if inside else "solid",
                        ),
                        static=True,
                    )

    def _log_guide(self, path: str, c: Any) -> None:
        """A constraint's guide: a wire as a line strip (closed when asked), pins as points."""
        rr, dim = self._rr, self._dim
        pts = np.array([vec({"p": q}, "p", dim) for q in c.params["points"]]).reshape(-1, 3)[:, :dim]
        if c.kind == "polyline":
            if c.params.get("closed", False) and len(pts):
                pts = np.vstack([pts, pts[:1]])
            strips = rr.LineStrips3D if dim == 3 else rr.LineStrips2D
            self._rec.log(path, strips([pts], colors=[WIRE_RGB], radii=[_ui_px(1.5)]), static=True)
        else:
            points = rr.Points3D if dim == 3 else rr.Points2D
            radius = 1.5 * self._point_radius()  # metres, or UI points when negative
            self._rec.log(path, points(pts, colors=[PIN_RGB], radii=[radius]), static=True)


@dataclass
class _Batch:
    """One columnar batch of points on its way to Rerun: time columns, float32 points and strips."""

    steps: np.ndarray
    times: np.ndarray
    points: np.ndarray
    velocities: np.ndarray | None  # float32, row for row with points (None: some frame had none)
    lengths: list[int]
    springs: np.ndarray | None
    spring_rows: np.ndarray
    spring_counts: list[int]


@dataclass
class _Series:
    """One columnar batch of per-frame scalars on its way to Rerun: energies, step times, checksums."""

    steps: np.ndarray
    times: np.ndarray
    ke: np.ndarray
    pe: np.ndarray
    ms: np.ndarray
    crcs: np.ndarray  # (frames,) uint32: CRC-32 of each frame's float32 positions
    velocity_crcs: np.ndarray | None  # (frames,) uint32: of its float32 velocities (None: without)


def arrow_buffer_array(rows: int, dim: int) -> np.ndarray:
    """An uninitialised ``(rows, dim)`` float32 numpy array whose memory is an Arrow buffer.

    Rerun keeps the arrays it is sent (zero copy) until its own threads have encoded and written them,
    then releases them there. Memory numpy owns can only be released holding Python's GIL, so each
    release waited for the simulation thread (measured: 10^5 particles every 5th step, 0.98-1.03 ms per
    step against 0.65-0.71 with Arrow-owned buffers, same run, 0.35 without a sink); memory Arrow's
    allocator owns is released without it.
    """
    import pyarrow as pa

    buf = pa.allocate_buffer(max(rows * dim * 4, 4))
    return np.frombuffer(buf, dtype=np.float32, count=rows * dim).reshape(rows, dim)


def _arrow_owner(a: np.ndarray) -> Any:
    """The ``pyarrow.Buffer`` ``a``'s memory belongs to, or None."""
    import pyarrow as pa

    base: Any = a
    while isinstance(base, np.ndarray):
        base = base.base
    if isinstance(base, memoryview):
        base = base.obj
    return base if isinstance(base, pa.Buffer) else None


def _same_data(a: np.ndarray, b: np.ndarray) -> bool:
    """True when ``a`` is ``b``'s memory (the simulation packed the frame into the offered buffer)."""
    return a.shape == b.shape and a.__array_interface__["data"][0] == b.__array_interface__["data"][0]


class _ArrowBatch:
    """A ready pyarrow array posing as a Rerun component batch (``ComponentBatchLike``)."""

    def __init__(self, array: Any, descriptor: Any) -> None:
        self._array, self._descriptor = array, descriptor

    def as_arrow_array(self) -> Any:
        return self._array

    def component_descriptor(self) -> Any:
        return self._descriptor


class _ArrowColumns:
    """Zero-copy ``ComponentColumn`` s of float32 positions / 2-point strips.

    ``rr.Points3D.columns(positions=...)`` re-validates and copies the array (~2 ms per 100k points);
    wrapping the float32 buffer as the component's own arrow type costs microseconds.
    """

    def __init__(self, rr: Any, dim: int) -> None:
        import pyarrow as pa

        self._rr, self._pa = rr, pa
        vtype = "rerun.components.Vector3D" if dim == 3 else "rerun.components.Vector2D"
        self._vel_desc = rr.ComponentDescriptor(VELOCITIES, component_type=vtype)
        batch = rr.components.Vector3DBatch if dim == 3 else rr.components.Vector2DBatch
        self._vel_type = batch(np.zeros((1, dim), np.float32)).as_arrow_array().type
        if dim == 3:
            self._pos_desc = rr.Points3D.descriptor_positions()
            self._pos_type = rr.components.Position3DBatch(np.zeros((1, 3), np.float32)).as_arrow_array().type
            self._strip_desc = rr.LineStrips3D.descriptor_strips()
            self._strip_type = (
                rr.components.LineStrip3DBatch([np.zeros((2, 3), np.float32)]).as_arrow_array().type
            )
        else:
            self._pos_desc = rr.Points2D.descriptor_positions()
            self._pos_type = rr.components.Position2DBatch(np.zeros((1, 2), np.float32)).as_arrow_array().type
            self._strip_desc = rr.LineStrips2D.descriptor_strips()
            self._strip_type = (
                rr.components.LineStrip2DBatch([np.zeros((2, 2), np.float32)]).as_arrow_array().type
            )

    def _flat(self, xyz: np.ndarray) -> Any:
        """A float32 Arrow array over ``xyz``'s memory, without a copy: a slice of its Arrow buffer when
        it lives in one (:func:`arrow_buffer_array`), else wrapping the numpy memory."""
        pa = self._pa
        owner = _arrow_owner(xyz)
        if owner is None:
            return pa.array(xyz.reshape(-1))
        offset = xyz.__array_interface__["data"][0] - owner.address
        return pa.Array.from_buffers(pa.float32(), xyz.size, [None, owner.slice(offset, xyz.nbytes)])

    def points(self, xyz: np.ndarray, lengths: list[int]) -> Any:
        """``xyz``: ``(sum(lengths), dim)`` float32 C-contiguous; one row per frame."""
        pa = self._pa
        arr = pa.FixedSizeListArray.from_arrays(self._flat(xyz), type=self._pos_type)
        return self._rr.ComponentColumn(self._pos_desc, _ArrowBatch(arr, self._pos_desc), lengths=lengths)

    def vectors(self, v: np.ndarray, lengths: list[int]) -> Any:
        """``v``: ``(sum(lengths), dim)`` float32 C-contiguous velocities, one row per frame."""
        arr = self._pa.FixedSizeListArray.from_arrays(self._flat(v), type=self._vel_type)
        return self._rr.ComponentColumn(self._vel_desc, _ArrowBatch(arr, self._vel_desc), lengths=lengths)

    def strips(self, ends: np.ndarray, counts: list[int]) -> Any:
        """``ends``: ``(2 * sum(counts), dim)`` float32 segment end points; ``counts`` strips per frame."""
        pa = self._pa
        inner = pa.FixedSizeListArray.from_arrays(self._flat(ends), type=self._strip_type.value_type)
        offsets = pa.array(np.arange(0, len(ends) + 1, 2, dtype=np.int32))
        arr = pa.ListArray.from_arrays(offsets, inner, type=self._strip_type)
        return self._rr.ComponentColumn(self._strip_desc, _ArrowBatch(arr, self._strip_desc), lengths=counts)


def _grid(point: np.ndarray, n: np.ndarray, size: float, lines: int = 21) -> np.ndarray:
    """``(2 * lines, 2, 3)`` segments of a square grid of edge ``size`` in the plane through ``point``."""
    u, v = plane_basis(n)
    s = np.linspace(-0.5 * size, 0.5 * size, lines)
    a = point + s[:, None] * u
    b = point + s[:, None] * v
    h = 0.5 * size
    return np.concatenate(
        [np.stack([a - h * v, a + h * v], axis=1), np.stack([b - h * u, b + h * u], axis=1)], axis=0
    )
