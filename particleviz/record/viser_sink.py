"""Live browser view of a running simulation, served by viser.

``ViserSink`` is a :class:`~particleviz.record.base.Sink`: add it to ``Simulation.run(sinks=[...])`` and
open the printed URL. Frames are pushed to the browser at most ``max_fps`` times per wall-clock second
from a background thread that always takes the newest frame, so ``write()`` costs microseconds and a
watching browser never slows the physics down. The page is titled with the scene's name; the GUI panel
has Pause/Resume, Single step, Reset, Release, the pace (real time, the default, or as fast as possible), a
speed slider and the energy plot (kinetic, potential, total [J] against simulated time [s]; Reset starts
it, and the replay history, again); clicking a particle grabs it with Witkin's
mouse spring (``particleviz.forces.MouseSpring``) and a draggable handle moves the spring's anchor.

With ``keep_alive`` (the CLI's ``--keep-serving``) the sink keeps the recorded frames in memory (bounded:
``history_bytes``, evenly thinned when full) and, when the run ends, the panel says the run is over,
hides the controls that no longer act (pause, step, reset, real time, dragging) and offers a frame
slider over the recorded frames, Play and "Replay from the start"; a ring on the energy plot marks the
frame on screen. Pinned particles (``SceneInfo.fixed``) are drawn in
:data:`~particleviz.record._viser_scene.PINNED_COLOR`, as in the Rerun recording.

viser is imported only when the sink opens.
"""

from __future__ import annotations

import contextlib
import io
import math
import threading
import time
import warnings
from typing import TYPE_CHECKING, Any

import numpy as np

from ._viser_panel import EnergyPlot, FrameHistory, Timeline, add_about, set_page_title
from ._viser_scene import MOUSE_COLOR, SceneDrawer, pad3, sleep_until_interrupted, to_xyz32
from .base import Frame, SceneInfo, Sink

if TYPE_CHECKING:  # pragma: no cover
    from ..sink import Controls

#: a simulation falling this far (seconds) behind real time is re-synchronised instead of bursting
_REALTIME_SLACK = 0.25
#: scene clicks this soon (seconds) after dragging the handle are the drag's own release, not a pick
_DRAG_CLICK_GUARD = 0.3
#: the energy plot is re-sent at most this often (seconds)
_PLOT_PERIOD = 0.25
#: the choices of the panel's "Pace" control
PACE_REALTIME, PACE_FAST = "real time", "as fast as possible"


def start_viser_server(host: str, port: int, *, quiet: bool = False) -> Any:
    """Start a ``viser.ViserServer`` on ``host:port`` (viser moves to the next free port when busy).

    ``quiet`` swallows viser's start-up banner. Read the real port with ``server.get_port()``.
    """
    import sys

    import viser

    from ..hosts import check_host, exposure_warning

    addresses = check_host(host)  # fails in seconds, in one line, where viser would hang
    out = io.StringIO() if quiet else None
    with contextlib.redirect_stdout(out) if out is not None else contextlib.nullcontext():
        server = viser.ViserServer(host=host, port=port, verbose=False)
    warning = exposure_warning(host, int(server.get_port()), addresses)
    if warning:
        print(warning, file=sys.stderr, flush=True)
    return server


def browse_url(host: str, port: int) -> str:
    """The http URL a browser on this machine should open for a server bound to ``host:port``."""
    shown = "localhost" if host in ("0.0.0.0", "::", "") else host
    if ":" in shown:
        shown = f"[{shown}]"
    return f"http://{shown}:{port}"


def nearest_to_ray(
    points: np.ndarray,
    origin: Any,
    direction: Any,
    max_distance: float | None = None,
    candidates: np.ndarray | None = None,
) -> int | None:
    """Index of the point nearest to the half-line ``origin + s·direction`` (s ≥ 0), or None.

    Args:
        points: ``(N, 3)`` positions in metres (non-finite rows are ignored).
        origin, direction: ray origin and (not necessarily unit) direction, length 3.
        max_distance: points farther than this (metres) from the ray are not picked.
        candidates: optional ``(N,)`` bool mask of the points that may be picked.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.shape[0] == 0:
        return None
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    norm = float(np.linalg.norm(d))
    if not norm > 0.0:
        raise ValueError("ray_direction must be a non-zero vector")
    d = d / norm
    w = pts - o
    s = np.maximum(w @ d, 0.0)  # behind the origin: distance to the origin itself
    dist2 = np.einsum("ij,ij->i", w, w) - s * (2.0 * (w @ d) - s)
    dist2 = np.where(np.isfinite(dist2), dist2, np.inf)
    if candidates is not None:
        dist2 = np.where(np.asarray(candidates, dtype=bool), dist2, np.inf)
    i = int(np.argmin(dist2))
    best = float(dist2[i])
    if not math.isfinite(best):
        return None
    if max_distance is not None and math.sqrt(max(best, 0.0)) > max_distance:
        return None
    return i


class ViserSink(Sink):
    """Serve a live, interactive 3-D view of the simulation in the browser (viser).

    Args:
        host: interface to bind; ``"127.0.0.1"`` (default) keeps the page private to this machine,
            ``"0.0.0.0"`` serves the network.
        port: requested TCP port; when busy, viser takes the next free one — read :attr:`port` / :attr:`url`.
        max_fps: most frame pushes to the browser per wall-clock second (``inf`` or 0: every frame).
        realtime: start with real-time pacing on (the default): ``write()`` sleeps so that simulated time
            advances at ``speed`` × wall-clock time. False: run as fast as the physics goes (the panel's
            "Pace" control switches between the two at any time).
        speed: real-time factor (1.0 = real time); also a GUI slider.
        open_message: print the URL when the server starts.
        keep_alive: ``close()`` keeps the page served after the run (see :meth:`wait`); the CLI's ``--serve``.
        start_paused: the first ``write()`` waits for Resume / Single step.
        mouse_stiffness, mouse_damping: the mouse spring's constants (N/m, N·s/m), passed to the
            simulation's ``mouse_grab()``; at each grab they are
            capped to 0.25 m/dt² and 0.5 m/dt for the grabbed particle's mass m (explicit integrators
            only), so that light particles stay stable.
        pick_radius: clicks farther than this (metres) from every particle pick nothing (release);
            None: 3 particle radii or 4 % of the scene size, whichever is larger.
        point_shading: ``"gradient"`` (sphere look) or ``"flat"`` (exact colours).
        history_bytes: with ``keep_alive``, most bytes of float32 positions kept for the replay after
            the run (12 bytes per particle and frame; default 256 MB: ~210 frames of 10^5 particles).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        *,
        max_fps: float = 30.0,
        realtime: bool = True,
        speed: float = 1.0,
        open_message: bool = True,
        keep_alive: bool = False,
        start_paused: bool = False,
        mouse_stiffness: float = 50.0,
        mouse_damping: float = 2.0,
        pick_radius: float | None = None,
        point_shading: str = "gradient",
        history_bytes: int = 256 << 20,
    ) -> None:
        if point_shading not in ("gradient", "flat"):
            raise ValueError(f"ViserSink point_shading must be 'gradient' or 'flat', got {point_shading!r}")
        if not isinstance(host, str) or not host.strip():
            raise ValueError(f"ViserSink host must be a non-empty string, got {host!r}")
        if not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"port must be an int in 0..65535, got {port!r}")
        if not max_fps >= 0:
            raise ValueError(f"max_fps must be >= 0, got {max_fps!r}")
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed!r}")
        self.host, self._requested_port = host, port
        self.max_fps, self.open_message, self.keep_alive = float(max_fps), open_message, keep_alive
        self.mouse_stiffness, self.mouse_damping = float(mouse_stiffness), float(mouse_damping)
        self.pick_radius, self.point_shading = pick_radius, point_shading
        self.server: Any = None
        self.scene_info: SceneInfo | None = None
        self.push_count = 0  #: frames actually sent to the browser
        self.write_count = 0  #: frames received from the simulation
        self._drawer: SceneDrawer | None = None
        self._controls: Controls | None = None
        self._spring: Any = None
        self._cond = threading.Condition()
        self._push_lock = threading.Lock()
        self._pending: Frame | None = None
        self._latest: Frame | None = None
        self._last_push = -math.inf
        self._stopping = False
        self._closed = False
        self._server_stopped = False
        self._pusher: threading.Thread | None = None
        self._paused = bool(start_paused)
        self._step_tokens = 0
        self._realtime, self._speed = bool(realtime), float(speed)
        self._rt_ref: tuple[float, float] | None = None  # (wall clock, sim time) pacing origin
        self._grabbed: int | None = None
        self._anchor: np.ndarray | None = None  # (3,) metres
        self._handle: Any = None
        self._mouse_line: Any = None
        self._drag_active = False
        self._last_drag_end = -math.inf
        self._gui: dict[str, Any] = {}
        self.energy: EnergyPlot | None = None
        self.history: FrameHistory | None = FrameHistory(max_bytes=history_bytes) if keep_alive else None
        self.timeline: Timeline | None = None  #: the replay controls, once the run is over
        self.finished = False
        self._last_plot = -math.inf

    # ----------------------------------------------------------------------------------------- properties
    @property
    def port(self) -> int:
        """The port really bound (after ``open``); before that the requested one."""
        return int(self.server.get_port()) if self.server is not None else self._requested_port

    @property
    def url(self) -> str:
        """http URL of the page (uses ``localhost`` when bound to all interfaces)."""
        return browse_url(self.host, self.port)

    @property
    def paused(self) -> bool:
        return self._paused

    @property
    def grabbed(self) -> int | None:
        """Index of the particle held by the mouse spring, or None."""
        return self._grabbed

    @property
    def speed(self) -> float:
        return self._speed

    @speed.setter
    def speed(self, value: float) -> None:
        if not value > 0:
            raise ValueError(f"speed must be > 0, got {value!r}")
        with self._cond:
            self._speed, self._rt_ref = float(value), None
            self._cond.notify_all()

    @property
    def realtime(self) -> bool:
        return self._realtime

    @realtime.setter
    def realtime(self, value: bool) -> None:
        with self._cond:
            self._realtime, self._rt_ref = bool(value), None
            self._cond.notify_all()

    # ---------------------------------------------------------------------------------------- sink hooks
    def bind(self, controls: Controls) -> None:
        """Keep the simulation's controls (for Reset) and take its mouse interaction
        (``Controls.mouse_grab``): the spring is the simulation's; the page only turns clicks and drags
        into grab/move/release."""
        self._controls = controls
        self._spring = controls.mouse_grab(self.mouse_stiffness, self.mouse_damping)

    def open(self, scene: SceneInfo) -> None:
        """Start the server (printing its URL), build the GUI and start the push thread."""
        if self.server is not None:
            raise RuntimeError("ViserSink is already open")
        self.scene_info = scene
        self.server = start_viser_server(self.host, self._requested_port, quiet=True)
        set_page_title(self.server, f"{scene.name} (live) · particleviz")
        self._drawer = SceneDrawer(self.server, scene, point_shading=self.point_shading)
        self._build_gui()
        self.energy = EnergyPlot(self.server, has_potential=scene.has_potential)
        add_about(self.server, scene)
        self.server.scene.on_click()(self._on_scene_click)
        self._pusher = threading.Thread(target=self._push_loop, name="viser-sink-push", daemon=True)
        self._pusher.start()
        if self.open_message:
            print(f"particleviz: live view at {self.url}  (scene {scene.name!r})", flush=True)

    def write(self, frame: Frame) -> None:
        """Hand a frame to the push thread (keeps only the newest); block while paused; pace if real-time."""
        if self.server is None:
            raise RuntimeError("ViserSink.write() before open()")
        self.write_count += 1
        last = self._latest
        if last is not None and frame.step < last.step:
            self._restarted()
        if self.energy is not None:
            self.energy.add(frame.time, frame.kinetic_energy, frame.potential_energy)
        if self.history is not None:
            self.history.add(frame)
        with self._cond:
            wake = self._pending is None  # else the push thread is throttling or busy: it will look again
            self._latest = self._pending = frame
            if wake:
                self._cond.notify_all()
            paused = self._paused
        if paused:
            self._wait_while_paused()
        if self._realtime:
            self._pace(frame.time)

    def _restarted(self) -> None:
        """The simulation went back to its initial state (Reset): the energy plot and the replay history
        start again, so neither shows the old run before the new one."""
        if self.energy is not None:
            self.energy.clear()
        if self.history is not None:
            self.history.clear()
        self._last_plot = -math.inf

    def flush(self) -> None:
        """Push the newest frame now, ignoring ``max_fps``; returns once the browser messages are queued."""
        with self._push_lock:
            with self._cond:
                frame, self._pending = self._pending, None
            if frame is not None:
                self._push(frame)

    def close(self) -> None:
        """Show the last frame, stop the push thread, and stop the server unless ``keep_alive``."""
        if self.server is None or self._closed:
            return
        with self._cond:
            self._stopping = self._closed = True
            self._cond.notify_all()
        if self._pusher is not None:
            self._pusher.join(timeout=5.0)
        self.flush()
        if self.energy is not None:
            self.energy.show()
        if not self.keep_alive:
            self.stop()
        else:
            self._after_run()

    def _after_run(self) -> None:
        """The run is over: say so, hide the live controls, offer the recorded frames."""
        self.finished = True
        self.release()
        for key in ("pause", "step", "reset", "release", "realtime", "speed", "help"):
            handle = self._gui.get(key)
            if handle is not None:
                with contextlib.suppress(Exception):
                    handle.visible = False
        frames = self.history.snapshot() if self.history is not None else []
        last = self._latest
        status = self._gui.get("status")
        if status is not None:
            where = f" at step {last.step}, t = {last.time:.4f} s" if last is not None else ""
            thinned = self.history.why_thinned() if self.history is not None else ""
            status.content = (f"**The run is over**{where}. Scrub or replay the {len(frames)} recorded frames"
                              + (f" ({thinned})" if thinned else "") + " below.")
        if not frames or self._drawer is None or self.scene_info is None:  # open() sets both
            return
        replay_status = self.server.gui.add_markdown("")

        def on_draw(index: int, frame: Frame) -> None:
            assert self.timeline is not None
            replay_status.content = self.timeline.label(index)
            if self.energy is not None:
                self.energy.mark(frame.time)

        self.timeline = Timeline(self.server, self._drawer, self.scene_info, frames, on_draw=on_draw)
        self.timeline.show(len(frames) - 1)  # where the run stopped

    def stop(self) -> None:
        """Stop the viser server (idempotent)."""
        with self._cond:
            self._stopping = self._closed = True
            self._cond.notify_all()
        if self.timeline is not None:
            self.timeline.stop()
        if self.server is not None and not self._server_stopped:
            self._server_stopped = True
            with contextlib.redirect_stdout(io.StringIO()):  # viser prints "Server stopped"
                self.server.stop()

    def wait(self, timeout: float | None = None) -> None:
        """Keep serving until Ctrl-C (or ``timeout`` seconds), then stop the server.

        For ``particleviz run SCENE --serve``: run with ``keep_alive=True``, then call ``wait()``.
        """
        if self.server is None or self._server_stopped:
            return
        if self.open_message:
            print(f"particleviz: run finished; still serving {self.url} — press Ctrl-C to stop", flush=True)
        try:
            sleep_until_interrupted(timeout)
        finally:
            self.stop()

    def interrupt(self) -> None:
        """Let a paused or real-time-paced ``write()`` return soon, so the run can be stopped.

        Safe to call from a signal handler: it takes no lock, only clears flags that the waiting loops
        re-check at least every 0.2 s (pause, and real-time pacing, are switched off).
        """
        self._paused, self._step_tokens, self._realtime = False, 0, False

    # ------------------------------------------------------------------------------------------- pushing
    def _push_loop(self) -> None:
        period = 1.0 / self.max_fps if 0.0 < self.max_fps < math.inf else 0.0
        while True:
            with self._cond:
                while self._pending is None and not self._stopping:
                    self._cond.wait()
                if self._stopping:
                    return
                delay = self._last_push + period - time.perf_counter()
                if delay > 0:  # throttle: wait, then take whatever frame is newest by then
                    self._cond.wait(delay)
                    if self._stopping:
                        return
                    if time.perf_counter() < self._last_push + period:
                        continue
            try:
                self.flush()
            except Exception as exc:  # a broken view must not kill the push thread silently
                warnings.warn(f"ViserSink push failed: {exc!r}", RuntimeWarning, stacklevel=1)

    def _push(self, frame: Frame) -> None:
        """Send one frame: points (float32, in place), springs, mouse line, status text."""
        assert self._drawer is not None
        self._last_push = time.perf_counter()  # throttle on push starts: max_fps pushes per second
        xyz = to_xyz32(frame.positions)
        with self._drawer.lock:
            self._drawer.update(xyz, frame.springs)
            self._update_mouse_line(xyz)
            status = self._gui.get("status")
            if status is not None and not self.finished:
                status.content = (
                    f"**t** = {frame.time:.4f} s &nbsp; **step** {frame.step} &nbsp; "
                    f"**N** = {xyz.shape[0]}" + (" &nbsp; *paused*" if self._paused else "")
                )
        if self.energy is not None and self._last_push - self._last_plot >= _PLOT_PERIOD:
            self._last_plot = self._last_push
            self.energy.show()
        self.push_count += 1

    # --------------------------------------------------------------------------------- pause / pacing
    def _wait_while_paused(self) -> None:
        self.flush()  # show the frame we stop on
        with self._cond:
            while self._paused and self._step_tokens == 0 and not self._closed:
                self._cond.wait(0.2)
            if self._paused and self._step_tokens > 0:
                self._step_tokens -= 1
            self._rt_ref = None

    def _pace(self, t: float) -> None:
        """Sleep so simulated time ``t`` (s) tracks wall time × speed; re-sync when far behind or rewound."""
        with self._cond:
            while self._realtime and not self._closed and not self._paused:
                now = time.perf_counter()
                if self._rt_ref is None or t < self._rt_ref[1]:
                    self._rt_ref = (now, t)
                    return
                delay = self._rt_ref[0] + (t - self._rt_ref[1]) / self._speed - now
                if delay <= 0:
                    if delay < -_REALTIME_SLACK:
                        self._rt_ref = (now, t)
                    return
                self._cond.wait(min(delay, 0.2))

    def _pause(self) -> None:
        """Pause: the next ``write()`` blocks until :meth:`_resume` or :meth:`_single_step`."""
        with self._cond:
            self._paused, self._step_tokens = True, 0
            self._cond.notify_all()
        self._sync_pause_button()

    def _resume(self) -> None:
        with self._cond:
            self._paused, self._step_tokens, self._rt_ref = False, 0, None
            self._cond.notify_all()
        self._sync_pause_button()

    def _toggle_pause(self) -> None:
        self._resume() if self._paused else self._pause()

    def _single_step(self) -> None:
        """Paused: let exactly one more frame through (``every`` steps), then stop again. Running: pause."""
        with self._cond:
            if self._paused:
                self._step_tokens += 1
                self._cond.notify_all()
                return
        self._pause()

    def _reset(self) -> None:
        """Release the mouse spring and ask the simulation to return to its initial state."""
        self.release()
        if self._controls is not None:
            self._controls.request_reset()
        with self._cond:
            self._rt_ref = None
            if self._paused:  # let the reset happen and show it
                self._step_tokens += 1
            self._cond.notify_all()

    # ------------------------------------------------------------------------------------------- picking
    def pick_particle(
        self, ray_origin: Any, ray_direction: Any, max_distance: float | None = None
    ) -> int | None:
        """Index of the particle in the newest frame nearest to the click ray, or None.

        ``ray_origin``/``ray_direction``: world coordinates (length 3; 2-D scenes live at z = 0).
        ``max_distance``: metres from the ray beyond which nothing is picked (None: no limit).
        """
        frame = self._latest
        if frame is None:
            return None
        return nearest_to_ray(to_xyz32(frame.positions), ray_origin, ray_direction, max_distance)

    def _pick_tolerance(self) -> float:
        if self.pick_radius is not None:
            return float(self.pick_radius)
        radius = self.scene_info.radius if self.scene_info is not None else 0.02
        extent = self._drawer.extent if self._drawer is not None else 1.0
        return max(3.0 * radius, 0.04 * extent)

    def _on_scene_click(self, event: Any) -> None:
        if self.finished:  # nothing to pull once the run is over
            return
        if self._drag_active or time.perf_counter() - self._last_drag_end < _DRAG_CLICK_GUARD:
            return
        frame = self._latest
        if frame is None:
            return
        movable = None
        fixed = self._controls.pinned() if self._controls is not None else None
        if fixed is not None and len(fixed) == len(frame.positions):
            movable = ~fixed  # pinned particles cannot be pulled
        idx = nearest_to_ray(
            to_xyz32(frame.positions), event.ray_origin, event.ray_direction, self._pick_tolerance(), movable
        )
        if idx is None or idx == self._grabbed:
            self.release()
            return
        try:
            self.grab(idx)
        except ValueError:  # the particle vanished between frame and click (emitters)
            self.release()

    def grab(self, index: int, anchor: Any = None) -> None:
        """Attach particle ``index`` to the mouse spring; ``anchor`` (dim,) defaults to its position."""
        frame = self._latest
        if anchor is None:
            if frame is None:
                raise RuntimeError("no frame yet: cannot grab a particle")
            anchor = frame.positions[index]
        dim = self.scene_info.dim if self.scene_info is not None else len(anchor)
        a3 = pad3(anchor)
        self._grabbed, self._anchor = int(index), a3
        if self._spring is not None:
            self._spring.grab(int(index), a3[:dim].copy())
        self._show_handle(a3)

    def move_anchor(self, anchor: Any) -> None:
        """Move the mouse spring's anchor to ``anchor`` (length dim or 3, metres)."""
        if self._grabbed is None:
            return
        dim = self.scene_info.dim if self.scene_info is not None else 3
        a3 = pad3(anchor)
        if dim == 2:
            a3[2] = 0.0
        self._anchor = a3
        if self._spring is not None:
            self._spring.move(a3[:dim].copy())

    def release(self) -> None:
        """Detach the mouse spring and hide the handle."""
        self._grabbed, self._anchor = None, None
        if self._spring is not None and self._spring.grabbed is not None:
            self._spring.release()
        drawer = self._drawer
        if drawer is None:
            return
        with drawer.lock:
            for name in ("_handle", "_mouse_line"):
                h = getattr(self, name)
                if h is not None:
                    with contextlib.suppress(Exception):
                        h.remove()
                    setattr(self, name, None)

    def _show_handle(self, a3: np.ndarray) -> None:
        if self.server is None or self._drawer is None:
            return
        with self._drawer.lock:
            if self._handle is None:
                dim = self.scene_info.dim if self.scene_info is not None else 3
                self._handle = self.server.scene.add_transform_controls(
                    "/mouse/handle",
                    scale=max(0.25 * self._drawer.extent, 0.05),
                    disable_rotations=True,
                    active_axes=(True, True, dim == 3),
                    position=tuple(float(v) for v in a3),
                )
                self._handle.on_update(self._on_handle_update)
            else:
                self._handle.position = tuple(float(v) for v in a3)
            if self._latest is not None:
                self._update_mouse_line(to_xyz32(self._latest.positions))

    def _on_handle_update(self, event: Any) -> None:
        """Handle dragged (``event.phase`` is "start", "update" or "end"): move the spring's anchor."""
        phase = getattr(event, "phase", "update")
        if phase == "start":
            self._drag_active = True
        elif phase == "end":
            self._drag_active, self._last_drag_end = False, time.perf_counter()
        self.move_anchor(np.asarray(event.target.position, dtype=np.float64))

    def _update_mouse_line(self, xyz: np.ndarray) -> None:
        i, a = self._grabbed, self._anchor
        if i is None or a is None or self.server is None or i >= xyz.shape[0]:
            return
        seg = np.stack([xyz[i], a.astype(np.float32)])[None]
        if self._mouse_line is None:
            r = self.scene_info.radius if self.scene_info is not None else 0.02
            self._mouse_line = self.server.scene.add_line_segments(
                "/mouse/spring", seg, MOUSE_COLOR, thickness=0.5 * r
            )
        else:
            self._mouse_line.points = seg

    # ----------------------------------------------------------------------------------------------- GUI
    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.set_panel_label(f"particleviz: {self.scene_info.name}" if self.scene_info else "particleviz")
        g = self._gui
        g["status"] = gui.add_markdown("waiting for the first frame…")
        g["pause"] = gui.add_button("Resume" if self._paused else "Pause")
        g["step"] = gui.add_button("Single step")
        g["reset"] = gui.add_button("Reset")
        g["release"] = gui.add_button("Release particle")
        g["realtime"] = gui.add_dropdown(
            "Pace",
            (PACE_REALTIME, PACE_FAST),
            initial_value=PACE_REALTIME if self._realtime else PACE_FAST,
            hint="real time: simulated time follows the clock (× speed); as fast as possible: no waiting",
        )
        g["speed"] = gui.add_slider(
            "Speed (× real time)", min=0.1, max=4.0, step=0.05, initial_value=min(max(self._speed, 0.1), 4.0),
            disabled=not self._realtime,
        )
        pinned = self.scene_info is not None and self.scene_info.fixed is not None
        g["help"] = gui.add_markdown(
            "Click a particle to grab it; drag the arrows to pull. Click empty space to let go."
            + (" Violet particles are pinned." if pinned else "")
        )
        g["pause"].on_click(lambda _e: self._toggle_pause())
        g["step"].on_click(lambda _e: self._single_step())
        g["reset"].on_click(lambda _e: self._reset())
        g["release"].on_click(lambda _e: self.release())
        g["realtime"].on_update(lambda e: self._set_pace(str(e.target.value)))
        g["speed"].on_update(lambda e: setattr(self, "speed", float(e.target.value)))

    def _set_pace(self, choice: str) -> None:
        """The "Pace" control: real time (the speed slider applies) or as fast as possible."""
        self.realtime = choice == PACE_REALTIME
        speed = self._gui.get("speed")
        if speed is not None:
            with contextlib.suppress(Exception):
                speed.disabled = not self._realtime

    def _sync_pause_button(self) -> None:
        button = self._gui.get("pause")
        if button is not None:
            with contextlib.suppress(Exception):
                button.label = "Resume" if self._paused else "Pause"
