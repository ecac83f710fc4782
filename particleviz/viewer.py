"""Replay a saved recording (.rrd or .mcap) in the browser with viser: a timeline over the frames.

``serve_recording(path)`` starts the server and returns a :class:`RecordingViewer`; ``view_main(path)``
does the same and blocks until Ctrl-C. The GUI has a frame slider, Play/Pause, a speed slider
(× recorded time) and a loop toggle. Particles, springs and colliders are drawn as in the live view.
"""

from __future__ import annotations

import bisect
import contextlib
import io
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .record._viser_scene import SceneDrawer, sleep_until_interrupted, to_xyz32
from .record.base import Frame, SceneInfo
from .record.viser_sink import browse_url, start_viser_server


def _frame_times(scene: SceneInfo, frames: Sequence[Frame]) -> np.ndarray:
    """Recorded times (s), or step-derived times when those are not non-decreasing."""
    times = np.array([f.time for f in frames], dtype=np.float64)
    if times.size and (not np.isfinite(times).all() or np.any(np.diff(times) < 0)):
        times = np.arange(times.size, dtype=np.float64) * scene.dt * scene.every
    return times


class RecordingViewer:
    """A viser server replaying ``frames`` of ``scene``.

    Behaves like the viser server for the usual calls (``get_port()``, ``stop()``) and adds the
    timeline: :meth:`show` a frame, :meth:`play` / :meth:`pause`, :attr:`frame_index`.

    Args:
        scene: static description (colliders, springs, colours, radius).
        frames: the recorded frames, in order (at least one).
        host, port: where to serve (viser moves to the next free port when ``port`` is busy).
        autoplay: start playing at once; loop: restart at the end instead of stopping.
        speed: playback speed, × recorded time. max_fps: most frame updates per second while playing.
        open_message: print the URL.
    """

    def __init__(
        self,
        scene: SceneInfo,
        frames: Sequence[Frame],
        host: str = "127.0.0.1",
        port: int = 8080,
        *,
        autoplay: bool = True,
        loop: bool = True,
        speed: float = 1.0,
        max_fps: float = 30.0,
        open_message: bool = True,
        point_shading: str = "gradient",
    ) -> None:
        if len(frames) == 0:
            raise ValueError("frames: the recording holds no frame to show")
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed!r}")
        self.scene, self.frames, self.host = scene, list(frames), host
        self.times = _frame_times(scene, self.frames)
        self.loop, self.speed = bool(loop), float(speed)
        self.max_fps = float(max_fps) if max_fps > 0 else 30.0
        # spring topology changes: frame index -> springs in force from that frame on
        self._topo_at = [i for i, f in enumerate(self.frames) if f.springs is not None]
        self.server = start_viser_server(host, port, quiet=True)
        self._drawer = SceneDrawer(self.server, scene, point_shading=point_shading)
        self._lock = threading.RLock()
        self._index = -1
        self._playing = False
        self._ref: tuple[float, float] = (time.perf_counter(), float(self.times[0]))
        self._stop_event = threading.Event()
        self._stopped = False
        self._build_gui()
        self.show(0)
        self._thread = threading.Thread(target=self._play_loop, name="viser-replay", daemon=True)
        self._thread.start()
        if autoplay and len(self.frames) > 1:
            self.play()
        if open_message:
            print(
                f"particleviz: replaying {len(self.frames)} frames of {scene.name!r} at {self.url}",
                flush=True,
            )

    # -------------------------------------------------------------------------------------------- access
    def get_port(self) -> int:
        """The port really bound."""
        return int(self.server.get_port())

    @property
    def port(self) -> int:
        return self.get_port()

    @property
    def url(self) -> str:
        return browse_url(self.host, self.get_port())

    @property
    def frame_index(self) -> int:
        """Index of the frame on screen."""
        return self._index

    @property
    def playing(self) -> bool:
        return self._playing

    # ------------------------------------------------------------------------------------------ timeline
    def show(self, index: int) -> None:
        """Draw frame ``index`` (clamped to the recording) and move the slider there."""
        index = min(max(int(index), 0), len(self.frames) - 1)
        with self._lock:
            if index != self._index:
                self._index = index
                self._draw(index)
            slider = self._gui.get("frame")
            if slider is not None and slider.value != index:
                slider.value = index  # calls _on_slider with client None: no redraw (index unchanged)

    def _draw(self, index: int) -> None:
        frame = self.frames[index]
        k = bisect.bisect_right(self._topo_at, index) - 1
        springs = self.frames[self._topo_at[k]].springs if k >= 0 else self.scene.springs
        self._drawer.update(to_xyz32(frame.positions), springs)
        status = self._gui.get("status")
        if status is not None:
            status.content = (
                f"**t** = {frame.time:.4f} s &nbsp; **step** {frame.step} &nbsp; "
                f"frame {index + 1}/{len(self.frames)}"
            )

    def play(self) -> None:
        """Play from the current frame (from the start when at the end)."""
        with self._lock:
            if self._index >= len(self.frames) - 1:
                self.show(0)
            self._ref = (time.perf_counter(), float(self.times[self._index]))
            self._playing = True
        self._sync_play_button()

    def pause(self) -> None:
        with self._lock:
            self._playing = False
        self._sync_play_button()

    def _play_loop(self) -> None:
        period = 1.0 / self.max_fps
        while not self._stop_event.wait(period):
            with self._lock:
                if not self._playing:
                    continue
                t = self._ref[1] + (time.perf_counter() - self._ref[0]) * self.speed
                last = len(self.frames) - 1
                i = min(int(np.searchsorted(self.times, t, side="right")) - 1, last)
                if t > self.times[last] and self._index == last:
                    if self.loop:
                        self.show(0)
                        self._ref = (time.perf_counter(), float(self.times[0]))
                    else:
                        self._playing = False
                        self._sync_play_button()
                    continue
                self.show(max(i, 0))

    # ----------------------------------------------------------------------------------------------- GUI
    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.set_panel_label(f"particleviz replay: {self.scene.name}")
        self._gui: dict[str, Any] = {}
        g = self._gui
        g["status"] = gui.add_markdown("")
        g["frame"] = gui.add_slider("Frame", min=0, max=max(len(self.frames) - 1, 1), step=1, initial_value=0)
        g["play"] = gui.add_button("Play")
        g["speed"] = gui.add_slider(
            "Speed (× recorded)", min=0.05, max=4.0, step=0.05, initial_value=self.speed
        )
        g["loop"] = gui.add_checkbox("Loop", self.loop)
        g["frame"].on_update(self._on_slider)
        g["play"].on_click(lambda _e: self.pause() if self._playing else self.play())
        g["speed"].on_update(self._on_speed)
        g["loop"].on_update(lambda e: setattr(self, "loop", bool(e.target.value)))

    def _on_slider(self, event: Any) -> None:
        with self._lock:
            index = int(event.target.value)
            if index != self._index:
                self.show(index)
            if event.client is not None:  # a person scrubbed: keep playing from there
                self._ref = (time.perf_counter(), float(self.times[self._index]))

    def _on_speed(self, event: Any) -> None:
        with self._lock:
            self.speed = max(float(event.target.value), 1e-3)
            self._ref = (time.perf_counter(), float(self.times[max(self._index, 0)]))

    def _sync_play_button(self) -> None:
        button = self._gui.get("play")
        if button is not None:
            with contextlib.suppress(Exception):
                button.label = "Pause" if self._playing else "Play"

    # ---------------------------------------------------------------------------------------- lifecycle
    def stop(self) -> None:
        """Stop playback and the server (idempotent)."""
        if self._stopped:
            return
        self._stopped = True
        self._stop_event.set()
        self._thread.join(timeout=2.0)
        with contextlib.redirect_stdout(io.StringIO()):
            self.server.stop()

    def wait(self, timeout: float | None = None) -> None:
        """Serve until Ctrl-C (or ``timeout`` seconds), then stop."""
        try:
            sleep_until_interrupted(timeout)
        finally:
            self.stop()


def serve_recording(
    source: str | Path | tuple[SceneInfo, Sequence[Frame]],
    host: str = "127.0.0.1",
    port: int = 8080,
    **options: Any,
) -> RecordingViewer:
    """Serve a recording for replay in the browser and return the running viewer (call ``.stop()``).

    Args:
        source: path of a ``.rrd`` or ``.mcap`` file written by particleviz, or ``(scene, frames)``.
        host, port: where to serve; the real port is ``viewer.port`` (viser skips busy ports).
        options: passed to :class:`RecordingViewer` (``autoplay``, ``loop``, ``speed``, ``max_fps``,
            ``open_message``, ``point_shading``).
    """
    if isinstance(source, tuple):
        scene, frames = source
    else:
        path = Path(source)
        if not path.is_file():
            raise FileNotFoundError(f"recording {str(path)!r} does not exist")
        from .record.readers import load_recording  # type: ignore[import-not-found]

        scene, frames = load_recording(path)
    return RecordingViewer(scene, frames, host, port, **options)


def view_main(path: str | Path, host: str = "127.0.0.1", port: int = 8080) -> int:
    """Replay ``path`` in the browser until Ctrl-C; returns 0 (a CLI exit code)."""
    viewer = serve_recording(path, host, port)
    print("press Ctrl-C to stop", flush=True)
    viewer.wait()
    return 0
