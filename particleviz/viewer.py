"""Replay a saved recording (.rrd or .mcap) in the browser with viser: a timeline over the frames.

``serve_recording(path)`` starts the server and returns a :class:`RecordingViewer`; ``view_main(path)``
does the same and blocks until Ctrl-C. The page is titled with the scene's name; its panel has the
status line (time, step, and the frame number the slider shows), a frame slider, Play/Pause, "Replay
from the start", a speed slider (× recorded time), a loop toggle, and the energy plot of the whole
recording, with a ring on the frame on screen. Particles, springs and colliders are drawn as in the live
view (pinned particles apart, when the recording says which: ``.rrd`` files do).
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .record._viser_panel import EnergyPlot, Timeline, add_about, frame_times, set_page_title
from .record._viser_scene import SceneDrawer, sleep_until_interrupted
from .record.base import Frame, SceneInfo
from .record.viser_sink import browse_url, start_viser_server


def _frame_times(scene: SceneInfo, frames: Sequence[Frame]) -> np.ndarray:
    """Recorded times (s), or step-derived times when those are not non-decreasing."""
    return frame_times(scene, frames)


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
        self.server = start_viser_server(host, port, quiet=True)
        self._stopped = False
        gui = self.server.gui
        gui.set_panel_label(f"particleviz replay: {scene.name}")
        self._title = set_page_title(self.server, f"{scene.name} (replay) · particleviz")
        self._status = gui.add_markdown("")
        self._drawer = SceneDrawer(self.server, scene, point_shading=point_shading)
        self.timeline = Timeline(
            self.server,
            self._drawer,
            scene,
            self.frames,
            speed=speed,
            loop=loop,
            max_fps=max_fps,
            on_draw=self._on_draw,
        )
        self.times = self.timeline.times
        self.energy: EnergyPlot | None = None
        self.energy = EnergyPlot(self.server, has_potential=scene.has_potential)
        self.energy.set_frames(self.times, self.frames)
        add_about(self.server, scene)
        self.timeline.show(0)
        if autoplay and len(self.frames) > 1:
            self.play()
        if open_message:
            print(
                f"particleviz: replaying {len(self.frames)} frames of {scene.name!r} at {self.url}",
                flush=True,
            )

    def _on_draw(self, index: int, _frame: Frame) -> None:
        self._status.content = self.timeline.label(index)
        if self.energy is not None:  # the marker on the energy plot follows the frame on screen
            self.energy.mark(float(self.times[index]))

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
        """Index of the frame on screen (the slider's value)."""
        return self.timeline.index

    @property
    def playing(self) -> bool:
        return self.timeline.playing

    @property
    def loop(self) -> bool:
        return self.timeline.loop

    @property
    def status(self) -> str:
        """The status line shown above the slider (markdown)."""
        return str(self._status.content)

    # ------------------------------------------------------------------------------------------ timeline
    def show(self, index: int) -> None:
        """Draw frame ``index`` (clamped to the recording) and move the slider there."""
        self.timeline.show(index)

    def play(self) -> None:
        """Play from the current frame (from the start when at the end)."""
        self.timeline.play()

    def pause(self) -> None:
        self.timeline.pause()

    # ---------------------------------------------------------------------------------------- lifecycle
    def stop(self) -> None:
        """Stop playback and the server (idempotent)."""
        if self._stopped:
            return
        self._stopped = True
        self.timeline.stop()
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
    max_bytes: int | None = None,
    **options: Any,
) -> RecordingViewer:
    """Serve a recording for replay in the browser and return the running viewer (call ``.stop()``).

    Args:
        source: path of a ``.rrd`` or ``.mcap`` file written by particleviz, or ``(scene, frames)``.
        host, port: where to serve; the real port is ``viewer.port`` (viser skips busy ports).
        max_bytes: read a file keeping at most this many bytes of positions (every k-th frame when
            all would not fit; see :func:`~particleviz.record.readers.load_recording`).
        options: passed to :class:`RecordingViewer` (``autoplay``, ``loop``, ``speed``, ``max_fps``,
            ``open_message``, ``point_shading``).
    """
    if isinstance(source, tuple):
        scene, frames = source
    else:
        path = Path(source)
        if not path.is_file():
            raise FileNotFoundError(f"recording {str(path)!r} does not exist")
        from .record.readers import load_recording

        scene, frames = load_recording(path, max_bytes=max_bytes)
    return RecordingViewer(scene, frames, host, port, **options)


def view_main(path: str | Path, host: str = "127.0.0.1", port: int = 8080) -> int:
    """Replay ``path`` in the browser until Ctrl-C; returns 0 (a CLI exit code)."""
    viewer = serve_recording(path, host, port)
    print("press Ctrl-C to stop", flush=True)
    viewer.wait()
    return 0
