"""The viser pages' side panel, shared by the live :class:`ViserSink` and the replay viewer.

* :class:`EnergyPlot` — kinetic, potential and total energy [J] against simulated time [s] (a uPlot
  chart, the same fixed colours as the Rerun recording), bounded in points;
* :class:`FrameHistory` — recorded frames kept in memory, bounded in bytes, for replay after a run;
* :class:`Timeline` — a frame slider, Play/Pause, "Replay from the start", speed and loop over a list of
  frames, drawing them with a :class:`~particleviz.record._viser_scene.SceneDrawer`;
* :func:`set_page_title` — the browser tab's title (viser 1.1 has no option for it).
"""

from __future__ import annotations

import bisect
import contextlib
import html
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ._viser_scene import SceneDrawer, to_xyz32
from .base import Frame, SceneInfo

#: series colours as CSS, matching the Rerun recording's (``rerun_sink.SERIES``)
ENERGY_CSS = {"kinetic": "rgb(230,85,30)", "potential": "rgb(40,120,230)", "total": "rgb(110,110,110)"}
#: the energy plot's marker of the frame on screen (after the run and in the replay): a ring on the top line
MARKER_CSS, MARKER_LABEL = "rgb(20,20,20)", "frame on screen"


def set_page_title(server: Any, title: str) -> Any:
    """Set the page's ``document.title`` to ``title`` (the tab shows the scene, not "Viser").

    viser 1.1 serves a fixed ``<title>Viser</title>`` and has no title option, but it renders GUI HTML
    with the browser's HTML parser, so an image that fails to load (an empty data URL) runs its
    ``onerror`` handler once per page load. Returns the (invisible) GUI handle.
    """
    js = "document.title=" + repr(str(title)).replace('"', "&quot;")
    return server.gui.add_html(
        f'<img src="data:," alt="" style="display:none" onerror="{html.escape(js, quote=False)}">'
    )


def add_about(server: Any, scene: SceneInfo) -> Any:
    """The panel's "About this scene" folder: :func:`~particleviz.record._about.about_markdown` (the
    scene, its integrator, dt and frame interval) and one colour swatch per legend entry (a read-only
    ``add_rgb``, labelled). Returns the folder handle."""
    from ._about import about_markdown, legend_entries

    gui = server.gui
    with gui.add_folder("About this scene") as folder:
        gui.add_markdown(about_markdown(scene, legend=False))
        for label, rgb in legend_entries(scene):
            r, g, b = (int(c) for c in rgb)
            gui.add_rgb(label, (r, g, b), disabled=True, hint="the colour of these particles")
    return folder


def frame_times(scene: SceneInfo, frames: Sequence[Frame]) -> np.ndarray:
    """Recorded times (s), or step-derived times when those are not non-decreasing."""
    times = np.array([f.time for f in frames], dtype=np.float64)
    if times.size and (not np.isfinite(times).all() or np.any(np.diff(times) < 0)):
        times = np.arange(times.size, dtype=np.float64) * scene.dt * scene.every
    return times


class EnergyPlot:
    """Energy against time in the GUI panel: kinetic, and potential and total when the scene has one.

    Args:
        server: the ``viser.ViserServer``.
        has_potential: plot potential and total energy as well (``SceneInfo.has_potential``).
        max_points: most points kept; when full, every second point is dropped (the whole run stays
            visible at half the resolution).
    """

    def __init__(self, server: Any, has_potential: bool = True, max_points: int = 2000) -> None:
        import viser.uplot as up

        self.has_potential = bool(has_potential)
        self.max_points = int(max_points)
        self._t: list[float] = []
        self._ke: list[float] = []
        self._pe: list[float] = []
        self._stride = 1  # keep every stride-th sample offered
        self._offered = 0
        self._lock = threading.Lock()  # add() runs on the simulation thread, show() on the push thread
        self._up = up
        #: index of the sample the frame marker sits on (None: no marker, as while the run goes on)
        self.marked: int | None = None
        names = ["kinetic"] + (["potential", "total"] if self.has_potential else [])
        self._lines = [up.Series(label="t [s]")] + [
            up.Series(label=f"{n} [J]", stroke=ENERGY_CSS[n], width=2) for n in names
        ]
        self.handle = server.gui.add_uplot(
            data=self._arrays(),
            series=self._series(),
            title="energy [J]",
            scales={"x": up.Scale(time=False, auto=True), "y": up.Scale(auto=True)},
            axes=(up.Axis(label="simulated time [s]"), up.Axis(label="J")),
            legend=up.Legend(show=True),
            aspect=1.4,
        )

    def _arrays(self) -> tuple[np.ndarray, ...]:
        with self._lock:
            return self._arrays_locked()

    def _series(self) -> tuple[Any, ...]:
        """The energy lines, then the frame marker: a series on the top line (total, or kinetic) with no
        line of its own whose only point drawn is the marked sample (uPlot's ``points.filter``)."""
        up = self._up
        marker = up.Series(
            label=MARKER_LABEL,
            stroke="rgba(0,0,0,0)",
            width=1,
            points=up.Series_Points(
                show=False, filter=() if self.marked is None else (self.marked,), size=11, width=2.5,
                stroke=MARKER_CSS, fill="rgba(255,255,255,0.9)",
            ),
        )
        return (*self._lines, marker)

    def _arrays_locked(self) -> tuple[np.ndarray, ...]:
        t = np.asarray(self._t if self._t else [0.0], dtype=np.float64)
        ke = np.asarray(self._ke if self._ke else [0.0], dtype=np.float64)
        if not self.has_potential:
            return t, ke, ke
        pe = np.asarray(self._pe if self._pe else [0.0], dtype=np.float64)
        return t, ke, pe, ke + pe, ke + pe

    def mark(self, t: float | None) -> None:
        """Put the frame marker on the sample nearest to simulated time ``t`` (s); None removes it."""
        with self._lock:
            if t is None or not self._t:
                index = None
            else:
                i = bisect.bisect_left(self._t, float(t))
                index = min(range(max(i - 1, 0), min(i + 1, len(self._t) - 1) + 1),
                            key=lambda j: abs(self._t[j] - float(t)))
            if index == self.marked:
                return
            self.marked = index
        with contextlib.suppress(Exception):
            self.handle.series = self._series()

    def clear(self) -> None:
        """Forget every sample (the simulation was reset) and send the empty plot."""
        with self._lock:
            self._t, self._ke, self._pe = [], [], []
            self._stride, self._offered = 1, 0
        self.mark(None)
        self.show()

    def add(self, t: float, kinetic: float, potential: float) -> None:
        """Offer one sample (s, J, J); kept when it falls on the current stride."""
        with self._lock:
            self._offered += 1
            if (self._offered - 1) % self._stride:
                return
            self._t.append(float(t))
            self._ke.append(float(kinetic))
            self._pe.append(float(potential))
            if len(self._t) >= self.max_points:
                self._t, self._ke, self._pe = self._t[::2], self._ke[::2], self._pe[::2]
                self._stride *= 2

    def set_frames(self, times: np.ndarray, frames: Sequence[Frame]) -> None:
        """Replace the data with every frame's energies (evenly thinned to ``max_points``)."""
        step = max(1, -(-len(frames) // self.max_points))
        with self._lock:
            self._t = [float(t) for t in times[::step]]
            self._ke = [float(f.kinetic_energy) for f in frames[::step]]
            self._pe = [float(f.potential_energy) for f in frames[::step]]
        self.show()

    def __len__(self) -> int:
        return len(self._t)

    def show(self) -> None:
        """Send the current data to the browser."""
        with contextlib.suppress(Exception):
            self.handle.data = self._arrays()


class FrameHistory:
    """Frames kept for replay, at most ``max_bytes`` of positions and ``max_frames`` frames.

    When either bound is reached every second frame is dropped and from then on only every second
    frame offered is kept (then every fourth, ...), so the history always spans the whole run, evenly.
    The first frame is always kept. Positions are stored as float32 ``(N, 3)``.
    """

    def __init__(self, max_bytes: int = 256 << 20, max_frames: int = 3000) -> None:
        self.max_bytes, self.max_frames = int(max_bytes), int(max_frames)
        self.frames: list[Frame] = []
        self._bytes = 0
        self._stride = 1
        self._offered = 0
        #: what the first thinning was for: "" (none yet), "frames" or "bytes"
        self.limit_hit = ""
        self._lock = threading.Lock()

    def add(self, frame: Frame) -> None:
        """Keep ``frame`` (a float32 copy of its positions) when it falls on the current stride."""
        self._offered += 1
        if (self._offered - 1) % self._stride:
            return
        xyz = np.array(to_xyz32(frame.positions), copy=True)
        kept = Frame(
            frame.step,
            frame.time,
            xyz,
            kinetic_energy=frame.kinetic_energy,
            potential_energy=frame.potential_energy,
            step_seconds=frame.step_seconds,
            springs=frame.springs,
        )
        with self._lock:
            self.frames.append(kept)
            self._bytes += xyz.nbytes
            while len(self.frames) > 1 and (
                self._bytes > self.max_bytes or len(self.frames) > self.max_frames
            ):
                if not self.limit_hit:
                    self.limit_hit = "bytes" if self._bytes > self.max_bytes else "frames"
                self.frames = self.frames[::2]
                self._bytes = sum(f.positions.nbytes for f in self.frames)
                self._stride *= 2

    def snapshot(self) -> list[Frame]:
        with self._lock:
            return list(self.frames)

    def clear(self) -> None:
        """Forget every frame (the simulation was reset: the replay starts from the reset)."""
        with self._lock:
            self.frames, self._bytes = [], 0
            self._stride, self._offered = 1, 0
            self.limit_hit = ""

    @property
    def nbytes(self) -> int:
        """Bytes of positions kept."""
        return self._bytes

    @property
    def thinned(self) -> bool:
        """True once frames were dropped to stay within the bounds."""
        return self._stride > 1

    def why_thinned(self) -> str:
        """Which bound thinned the history, for the page ("" when it was not thinned)."""
        if not self.thinned:
            return ""
        held = (f"{self.max_bytes / 2**20:.0f} MB" if self.max_bytes >= 2**20 else f"{self.max_bytes} bytes")
        bound = held if self.limit_hit == "bytes" else f"{self.max_frames} frames"
        return f"one frame in {self._stride} kept: the replay holds at most {bound}"


class Timeline:
    """Scrub and play a list of frames in a viser page.

    Args:
        server: the ``viser.ViserServer``; drawer: draws one frame; scene: its description.
        frames: the frames, in order (at least one).
        speed: playback speed, × recorded time; loop: restart at the end; max_fps: redraws per second.
        on_draw: called with (index, frame) after each redraw (e.g. to update a status line).
    """

    def __init__(
        self,
        server: Any,
        drawer: SceneDrawer,
        scene: SceneInfo,
        frames: Sequence[Frame],
        *,
        speed: float = 1.0,
        loop: bool = True,
        max_fps: float = 30.0,
        on_draw: Callable[[int, Frame], None] | None = None,
    ) -> None:
        if len(frames) == 0:
            raise ValueError("frames: no frame to show")
        self.server, self.drawer, self.scene, self.frames = server, drawer, scene, list(frames)
        self.times = frame_times(scene, self.frames)
        self.loop, self.speed = bool(loop), float(speed)
        self.max_fps = float(max_fps) if max_fps > 0 else 30.0
        self.on_draw = on_draw
        self._topo_at = [i for i, f in enumerate(self.frames) if f.springs is not None]
        self._lock = threading.RLock()
        self._index = -1
        self._playing = False
        self._ref: tuple[float, float] = (time.perf_counter(), float(self.times[0]))
        self._stop_event = threading.Event()
        self.gui: dict[str, Any] = {}
        self._build_gui()
        self._thread = threading.Thread(target=self._play_loop, name="viser-timeline", daemon=True)
        self._thread.start()

    @property
    def last(self) -> int:
        return len(self.frames) - 1

    @property
    def index(self) -> int:
        return self._index

    @property
    def playing(self) -> bool:
        return self._playing

    def label(self, index: int) -> str:
        """The status line for frame ``index``: its time, step and slider position (0-based, as the
        slider)."""
        f = self.frames[index]
        return f"**t** = {f.time:.4f} s &nbsp; **step** {f.step} &nbsp; frame {index}/{self.last}"

    def show(self, index: int) -> None:
        """Draw frame ``index`` (clamped) and move the slider there."""
        index = min(max(int(index), 0), self.last)
        with self._lock:
            if index != self._index:
                self._index = index
                frame = self.frames[index]
                k = bisect.bisect_right(self._topo_at, index) - 1
                springs = self.frames[self._topo_at[k]].springs if k >= 0 else self.scene.springs
                self.drawer.update(to_xyz32(frame.positions), springs)
                if self.on_draw is not None:
                    self.on_draw(index, frame)
            slider = self.gui.get("frame")
            if slider is not None and slider.value != index:
                slider.value = index  # calls _on_slider with client None: no redraw (index unchanged)

    def play(self) -> None:
        """Play from the current frame (from the start when at the end)."""
        with self._lock:
            if self._index >= self.last:
                self.show(0)
            self._ref = (time.perf_counter(), float(self.times[max(self._index, 0)]))
            self._playing = True
        self._sync_play_button()

    def replay(self) -> None:
        """Play from the first frame."""
        with self._lock:
            self.show(0)
            self._ref = (time.perf_counter(), float(self.times[0]))
            self._playing = True
        self._sync_play_button()

    def pause(self) -> None:
        with self._lock:
            self._playing = False
        self._sync_play_button()

    def stop(self) -> None:
        """Stop the play thread (idempotent)."""
        self._stop_event.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def _play_loop(self) -> None:
        period = 1.0 / self.max_fps
        while not self._stop_event.wait(period):
            with self._lock:
                if not self._playing:
                    continue
                t = self._ref[1] + (time.perf_counter() - self._ref[0]) * self.speed
                i = min(int(np.searchsorted(self.times, t, side="right")) - 1, self.last)
                if t > self.times[self.last] and self._index == self.last:
                    if self.loop:
                        self.show(0)
                        self._ref = (time.perf_counter(), float(self.times[0]))
                    else:
                        self._playing = False
                        self._sync_play_button()
                    continue
                self.show(max(i, 0))

    def _build_gui(self) -> None:
        gui, g = self.server.gui, self.gui
        g["frame"] = gui.add_slider(
            "Frame", min=0, max=max(self.last, 1), step=1, initial_value=0, disabled=self.last == 0
        )
        g["play"] = gui.add_button("Play")
        g["replay"] = gui.add_button("Replay from the start")
        g["speed"] = gui.add_slider(
            "Speed (× recorded)", min=0.05, max=4.0, step=0.05, initial_value=min(max(self.speed, 0.05), 4.0)
        )
        g["loop"] = gui.add_checkbox("Loop", self.loop)
        g["frame"].on_update(self._on_slider)
        g["play"].on_click(lambda _e: self.pause() if self._playing else self.play())
        g["replay"].on_click(lambda _e: self.replay())
        g["speed"].on_update(self._on_speed)
        g["loop"].on_update(lambda e: setattr(self, "loop", bool(e.target.value)))

    def _on_slider(self, event: Any) -> None:
        with self._lock:
            index = int(event.target.value)
            if index != self._index:
                self.show(index)
            if event.client is not None:  # a person scrubbed: keep playing from there
                self._ref = (time.perf_counter(), float(self.times[max(self._index, 0)]))

    def _on_speed(self, event: Any) -> None:
        with self._lock:
            self.speed = max(float(event.target.value), 1e-3)
            self._ref = (time.perf_counter(), float(self.times[max(self._index, 0)]))

    def _sync_play_button(self) -> None:
        button = self.gui.get("play")
        if button is not None:
            with contextlib.suppress(Exception):
                button.label = "Pause" if self._playing else "Play"
