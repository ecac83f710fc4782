"""ViserSink: served page, scene messages over the websocket, port handling, throttling, pause, picking."""

from __future__ import annotations

import math
import socket
import threading
import time
import types
import urllib.error

import numpy as np
import pytest
from _viser_helpers import ViserClient, fetch, free_port

from particleviz.record._viser_scene import PINNED_COLOR
from particleviz.record.base import ColliderInfo, Controls, Frame, SceneInfo
from particleviz.record.viser_sink import PACE_FAST, PACE_REALTIME, ViserSink, nearest_to_ray

pytestmark = pytest.mark.timeout(60)


def cloth(n: int = 6, dim: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """An n×n grid of particles (positions (n², dim)) and its structural springs (M, 2)."""
    g = np.stack(np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n)), -1).reshape(-1, 2)
    pos = g if dim == 2 else np.c_[g, np.full(len(g), 1.0)]
    idx = np.arange(n * n).reshape(n, n)
    springs = np.r_[np.c_[idx[:, :-1].ravel(), idx[:, 1:].ravel()], np.c_[idx[:-1].ravel(), idx[1:].ravel()]]
    return pos + 1e-4 / 3, springs  # offsets float16 cannot hold: checks float32 precision


@pytest.fixture
def sink():
    sinks: list[ViserSink] = []

    def make(**kw) -> ViserSink:
        kw.setdefault("open_message", False)
        kw.setdefault("realtime", False)  # these tests feed frames faster than real time on purpose
        s = ViserSink(port=kw.pop("port", free_port()), **kw)
        sinks.append(s)
        return s

    yield make
    for s in sinks:
        s.keep_alive = False
        s.close()
        s.stop()


def scene3(springs: np.ndarray) -> SceneInfo:
    return SceneInfo(
        "cloth",
        3,
        springs=springs,
        radius=0.02,
        colliders=[
            ColliderInfo("plane", {"point": (0.0, 0.0, 0.0), "normal": (0.0, 0.0, 1.0)}),
            ColliderInfo("sphere", {"center": (0.5, 0.5, 0.3), "radius": 0.2, "inside": False}),
            ColliderInfo("box", {"lower": (-1.0, -1.0, 0.0), "upper": (2.0, 2.0, 2.0), "inside": True}),
        ],
    )


def test_page_and_scene_messages(sink):
    pos, springs = cloth()
    s = sink()
    s.open(scene3(springs))
    assert s.server.get_host() == "127.0.0.1"
    assert s.url == f"http://127.0.0.1:{s.port}"
    s.write(Frame(0, 0.0, pos))
    s.flush()

    status, body = fetch(s.url + "/")
    assert status == 200 and "<html" in body.lower() and "viser" in body.lower()

    client = ViserClient(s.port)
    try:
        pc = client.receive_until(lambda m: m["type"] == "PointCloudMessage")
        assert pc["name"] == "/particles" and pc["props"]["precision"] == "float32"
        pts = pc["props"]["points"]
        assert pts.dtype == np.float32
        np.testing.assert_array_equal(pts.reshape(-1, 3), pos.astype(np.float32))
        types_seen = set(client.types())
        assert {"GridMessage", "LineSegmentsMessage", "IcosphereMessage", "BoxMessage"} <= types_seen
        lines = next(m for m in client.messages if m["type"] == "LineSegmentsMessage")
        assert lines["name"] == "/springs"
        segments = lines["props"]["points"].reshape(-1, 2, 3)
        np.testing.assert_array_equal(segments, pos.astype(np.float32)[springs])
        assert "GuiButtonMessage" in types_seen and "GuiSliderMessage" in types_seen

        moved = pos + np.array([0.0, 0.0, 0.25])
        s.write(Frame(1, 0.1, moved))
        s.flush()
        upd = client.receive_until(
            lambda m: m["type"] == "SceneNodeUpdateMessage" and m["name"] == "/particles"
        )
        np.testing.assert_array_equal(upd["updates"]["points"].reshape(-1, 3), moved.astype(np.float32))
        client.receive_until(lambda m: m["type"] == "SceneNodeUpdateMessage" and m["name"] == "/springs")
        # updated in place: the cloud was created once
        assert client.types().count("PointCloudMessage") == 1
    finally:
        client.close()


def test_2d_scene_drawn_at_z0(sink):
    pos, springs = cloth(dim=2)
    s = sink()
    s.open(SceneInfo("cloth2d", 2, springs=springs, colliders=[
        ColliderInfo("plane", {"point": (0.0, 0.0), "normal": (0.0, 1.0)}),
        ColliderInfo("sphere", {"center": (0.5, 0.5), "radius": 0.2, "inside": False}),
        ColliderInfo("box", {"lower": (-1.0, -1.0), "upper": (2.0, 2.0), "inside": True}),
    ]))  # fmt: skip
    s.write(Frame(0, 0.0, pos))
    s.flush()
    client = ViserClient(s.port)
    try:
        pc = client.receive_until(lambda m: m["type"] == "PointCloudMessage")
        pts = pc["props"]["points"].reshape(-1, 3)
        np.testing.assert_array_equal(pts[:, :2], pos.astype(np.float32))
        assert np.all(pts[:, 2] == 0.0)
        client.receive_until(lambda m: m["type"] == "ReplayDoneMessage")
        assert client.types().count("LineSegmentsMessage") >= 4  # springs + 3 collider outlines
    finally:
        client.close()


def test_busy_port_reports_the_real_one(sink):
    blocker = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    blocker.bind(("127.0.0.1", 0))
    blocker.listen(1)
    busy = blocker.getsockname()[1]
    try:
        s = sink(port=busy)
        assert s.port == busy  # before open: the requested one
        s.open(SceneInfo("t", 3))
        assert s.port != busy and s.port > busy
        assert s.url.endswith(f":{s.port}")
        assert fetch(s.url + "/")[0] == 200
    finally:
        blocker.close()


def test_write_is_throttled_and_cheap(sink):
    max_fps = 20.0
    s = sink(max_fps=max_fps)
    rng = np.random.default_rng(0)
    frames = [Frame(k, k * 1e-3, rng.random((2000, 3))) for k in range(1000)]
    s.open(SceneInfo("t", 3))
    t0 = time.perf_counter()
    worst = 0.0
    for f in frames:
        w0 = time.perf_counter()
        s.write(f)
        worst = max(worst, time.perf_counter() - w0)
    elapsed = time.perf_counter() - t0
    pushes = s.push_count
    assert elapsed < 1.0, f"1000 writes took {elapsed:.3f} s"
    assert pushes <= max_fps * elapsed + 1, (pushes, elapsed)
    # the newest frame reaches the browser without another write
    deadline = time.monotonic() + 2.0
    while (s._pending is not None or s._push_lock.locked()) and time.monotonic() < deadline:
        time.sleep(0.01)  # taken by the push thread, and its push finished
    assert s._pending is None
    np.testing.assert_array_equal(s._drawer.points.points, frames[-1].positions.astype(np.float32))


def test_pace_throttles_pushes_over_time(sink):
    max_fps = 25.0
    s = sink(max_fps=max_fps)
    s.open(SceneInfo("t", 3))
    pos = np.zeros((10, 3))
    t0 = time.perf_counter()
    k = 0
    while time.perf_counter() - t0 < 0.5:
        s.write(Frame(k, 0.0, pos + k))
        k += 1
        time.sleep(0.001)
    elapsed = time.perf_counter() - t0
    assert 3 <= s.push_count <= max_fps * elapsed + 1, (s.push_count, elapsed, k)


def test_pause_single_step_resume(sink):
    s = sink()
    s.open(SceneInfo("t", 3))
    done = []
    stop = threading.Event()

    def simulate():
        k = 0
        while not stop.is_set():
            s.write(Frame(k, k * 1e-3, np.zeros((3, 3)) + k))
            done.append(k)
            k += 1
            time.sleep(0.001)

    def settled(timeout: float = 2.0) -> int:
        """Number of completed writes once it stops changing (the writer is blocked)."""
        last, since = len(done), time.monotonic()
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            time.sleep(0.02)
            if len(done) != last:
                last, since = len(done), time.monotonic()
            elif time.monotonic() - since > 0.15:
                return last
        raise AssertionError("writer did not block")

    writer = threading.Thread(target=simulate, daemon=True)
    writer.start()
    try:
        time.sleep(0.05)
        s._pause()
        assert s.paused
        n0 = settled()
        assert s.write_count == n0 + 1  # one write is in progress, blocked
        s._single_step()
        assert settled() == n0 + 1
        s._single_step()
        s._single_step()
        assert settled() == n0 + 3
        # the frame we are paused on is on screen
        np.testing.assert_array_equal(s._drawer.points.points, np.full((3, 3), n0 + 3, np.float32))
        s._resume()
        time.sleep(0.1)
        assert len(done) > n0 + 10
    finally:
        stop.set()
        s.close()  # also releases a blocked writer
        writer.join(2.0)
    assert not writer.is_alive()


def test_single_step_while_running_pauses(sink):
    s = sink()
    s.open(SceneInfo("t", 3))
    s._single_step()
    assert s.paused
    s._toggle_pause()
    assert not s.paused


def test_realtime_pacing(sink):
    s = sink(realtime=True, speed=2.0)
    s.open(SceneInfo("t", 3))
    pos = np.zeros((4, 3))
    t0 = time.perf_counter()
    for k in range(51):  # 0.5 s of simulated time at speed 2 -> ~0.25 s wall
        s.write(Frame(k, k * 0.01, pos))
    elapsed = time.perf_counter() - t0
    assert 0.2 < elapsed < 0.6, elapsed
    s.realtime = False
    t0 = time.perf_counter()
    for k in range(51, 200):
        s.write(Frame(k, k * 0.01, pos))
    assert time.perf_counter() - t0 < 0.2


def ray_distance_brute(p, o, d):
    d = d / np.linalg.norm(d)
    s = max(float(np.dot(p - o, d)), 0.0)
    return float(np.linalg.norm(p - (o + s * d)))


def test_pick_particle_matches_brute_force(sink):
    rng = np.random.default_rng(42)
    pos = rng.normal(size=(300, 3))
    s = sink()
    s.open(SceneInfo("t", 3))
    assert s.pick_particle((0, 0, 5), (0, 0, -1)) is None  # no frame yet
    s.write(Frame(0, 0.0, pos))
    p32 = pos.astype(np.float32).astype(np.float64)
    for _ in range(200):
        o = rng.normal(size=3) * 4
        d = rng.normal(size=3)
        got = s.pick_particle(o, d)
        dist = np.array([ray_distance_brute(p, o, d) for p in p32])
        assert got is not None
        assert dist[got] <= dist.min() + 1e-9
    # max_distance: a ray far from everything picks nothing
    assert s.pick_particle((100, 100, 100), (1, 0, 0), max_distance=1.0) is None
    # points behind the ray origin are measured to the origin
    assert nearest_to_ray(np.array([[0, 0, -1.0], [0.5, 0, 3.0]]), (0, 0, 0), (0, 0, 1)) == 1
    two = np.array([[0, 0, 1.0], [5, 0, 0]])
    assert nearest_to_ray(two, (0, 0, 0), (0, 0, 1), candidates=[False, True]) == 1
    with pytest.raises(ValueError):
        nearest_to_ray(pos, (0, 0, 0), (0, 0, 0))


class FakeSpring:
    def __init__(self):
        self.grabbed, self.anchor, self.calls = None, None, []

    def grab(self, index, anchor):
        self.grabbed, self.anchor = index, np.array(anchor)
        self.calls.append("grab")

    def move(self, anchor):
        self.anchor = np.array(anchor)
        self.calls.append("move")

    def release(self):
        self.grabbed = None
        self.calls.append("release")


def test_click_grab_drag_release_and_reset(sink):
    pos, springs = cloth(n=5)
    resets = []
    fixed = np.zeros(len(pos), bool)
    fixed[0] = True  # a pinned corner cannot be grabbed
    spring = FakeSpring()
    s = sink(pick_radius=0.3)  # grid spacing 0.25
    s.bind(Controls(lambda stiffness, damping: spring, lambda: resets.append(1), lambda: fixed))
    s.open(SceneInfo("cloth", 3, springs=springs))
    s.write(Frame(0, 0.0, pos))
    s.flush()

    def click(origin, direction):
        s._on_scene_click(types.SimpleNamespace(ray_origin=origin, ray_direction=direction))

    target = pos[7]
    click(tuple(target + [0.05, 0, 3]), (0, 0, -1))
    assert s.grabbed == 7 and spring.grabbed == 7
    np.testing.assert_allclose(spring.anchor, target)
    client = ViserClient(s.port)
    try:
        tc = client.receive_until(lambda m: m["type"] == "TransformControlsMessage")
        assert tc["name"] == "/mouse/handle"
        client.receive_until(lambda m: m["type"] == "LineSegmentsMessage" and m["name"] == "/mouse/spring")
    finally:
        client.close()

    # dragging the handle moves the anchor
    def drag(phase, position):
        target_handle = types.SimpleNamespace(position=position)
        s._on_handle_update(types.SimpleNamespace(phase=phase, target=target_handle))

    drag("start", tuple(target))
    drag("update", (0.1, 0.2, 2.0))
    np.testing.assert_allclose(spring.anchor, (0.1, 0.2, 2.0))
    click((50, 50, 50), (1, 0, 0))  # clicks during a drag are ignored
    drag("end", (0.1, 0.2, 2.0))
    # a click right after a drag is the drag's own mouse-up: ignored too
    click((50, 50, 50), (1, 0, 0))
    assert s.grabbed == 7
    s._last_drag_end = -math.inf
    # clicking empty space lets go
    click((50, 50, 50), (1, 0, 0))
    assert s.grabbed is None and spring.grabbed is None and s._handle is None
    # pinned particle 0 is skipped: the nearest movable one is picked
    click(tuple(pos[0] + [0, 0, 3]), (0, 0, -1))
    assert s.grabbed not in (None, 0)
    s._reset()
    assert resets == [1] and s.grabbed is None


def test_bind_takes_the_simulations_mouse_grab(sink):
    import particleviz as pv
    from particleviz.mouse import MouseGrab

    system = pv.ParticleSystem(dim=2)
    pos, _ = cloth(n=3, dim=2)
    system.add_particles(pos)
    sim = pv.Simulation(system, "implicit_euler", dt=1e-3)
    s = sink()
    s.bind(sim)
    grab = s._spring
    # the spring is the simulation's (its control layer), not the sink's
    assert isinstance(grab, MouseGrab) and grab is sim.mouse_grab() and grab.spring in system.forces
    s.open(SceneInfo("t", 2))
    s.write(Frame(0, 0.0, pos))
    s.grab(4)
    assert grab.grabbed == 4
    s.move_anchor((0.3, 0.9, 5.0))  # z of a 2-D scene is dropped
    np.testing.assert_allclose(grab.anchor, (0.3, 0.9))
    s.release()
    assert grab.grabbed is None


def test_keep_alive_then_wait(sink):
    s = sink(keep_alive=True)
    s.open(SceneInfo("t", 3))
    s.write(Frame(0, 0.0, np.zeros((2, 3))))
    s.close()
    assert s.push_count >= 1
    assert fetch(s.url + "/")[0] == 200  # still serving after the run
    s.wait(timeout=0.05)
    with pytest.raises((urllib.error.URLError, ConnectionError, OSError)):
        fetch(s.url + "/", timeout=1.0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="port"):
        ViserSink(port=-1)
    with pytest.raises(ValueError, match="max_fps"):
        ViserSink(max_fps=-1)
    with pytest.raises(ValueError, match="speed"):
        ViserSink(speed=0)
    with pytest.raises(RuntimeError):
        ViserSink().write(Frame(0, 0.0, np.zeros((1, 3))))


def test_mouse_spring_is_capped_for_explicit_integrators():
    import particleviz as pv

    m, dt = 1e-3, 5e-3
    system = pv.ParticleSystem(dim=3)
    system.add_particles(np.zeros((4, 3)), masses=m)
    sim = pv.Simulation(system, "rk4", dt=dt)
    grab = sim.mouse_grab(stiffness=50.0, damping=2.0)
    grab.grab(2, (0.0, 0.0, 1.0))
    assert grab.grabbed == 2
    assert grab.spring.stiffness == pytest.approx(0.25 * m / dt**2)
    assert grab.spring.damping == pytest.approx(0.5 * m / dt)
    sim.integrator = pv.make_integrator("implicit_euler")
    grab.grab(1, (0.0, 0.0, 1.0))
    assert (grab.spring.stiffness, grab.spring.damping) == (50.0, 2.0)


def test_real_time_is_the_default_and_as_fast_as_possible_a_choice():
    s = ViserSink(port=free_port(), open_message=False)  # what `particleviz run SCENE --serve` makes
    assert s.realtime
    s.open(SceneInfo("t", 3))
    try:
        client = ViserClient(s.port)
        try:
            client.receive_until(lambda m: m["type"] == "ReplayDoneMessage")
            (pace,) = [m for m in client.messages if m["type"] == "GuiDropdownMessage"]
            assert pace["props"]["label"] == "Pace" and pace["value"] == PACE_REALTIME
            assert list(pace["props"]["options"]) == [PACE_REALTIME, PACE_FAST]
            speed = next(m for m in client.messages
                         if m["type"] == "GuiSliderMessage" and m["props"]["label"].startswith("Speed"))
            assert speed["value"] == 1.0 and not speed["props"]["disabled"]
        finally:
            client.close()
        pos = np.zeros((4, 3))
        t0 = time.perf_counter()
        for k in range(31):  # 0.3 s of simulated time at speed 1
            s.write(Frame(k, k * 0.01, pos))
        assert time.perf_counter() - t0 > 0.25, "the default paces to real time"
        s._gui["realtime"].value = PACE_FAST  # the page's choice, through viser's own update path
        assert not s.realtime and s._gui["speed"].disabled
        t0 = time.perf_counter()
        for k in range(31, 331):  # 3 s of simulated time
            s.write(Frame(k, k * 0.01, pos))
        assert time.perf_counter() - t0 < 0.5, "as fast as possible does not wait"
        s._gui["realtime"].value = PACE_REALTIME
        assert s.realtime and not s._gui["speed"].disabled
    finally:
        s.close()


def test_reset_clears_the_energy_plot_and_the_replay_history():
    """The issue's case on a real simulation: Reset mid-run; the run then goes its full length from the
    initial state, and neither the plot nor the replay holds the old run's samples."""
    from particleviz import scenes
    from particleviz.record.base import Sink

    sim = scenes.load_scene("pendulum").build()
    viewer = ViserSink(port=free_port(), open_message=False, keep_alive=True, realtime=False)

    class PressReset(Sink):  # presses the page's Reset button once, at frame 30 (step 600)
        keeps_frames = False

        def __init__(self) -> None:
            self.writes = 0

        def open(self, scene: SceneInfo) -> None:
            pass

        def write(self, frame: Frame) -> None:
            self.writes += 1
            if self.writes == 31:
                viewer._reset()

        def close(self) -> None:
            pass

    presser = PressReset()
    try:
        sim.run(steps=1000, every=20, sinks=[viewer, presser])
        assert sim.step_count == 1000, "the budget restarts at the reset: the run goes its full length"
        assert presser.writes == 1 + 30 + 50  # frame 0, 30 frames, then the full 50 frames again
        steps = [f.step for f in viewer.history.snapshot()]
        assert steps == list(range(20, 1001, 20)), "the replay holds only the run after the reset"
        client = ViserClient(viewer.port)
        try:
            client.receive_until(lambda m: m["type"] == "ReplayDoneMessage")
            (plot,) = [m["props"] for m in client.messages if m["type"] == "GuiUplotMessage"]
            t = np.asarray(plot["data"][0])
            assert np.all(np.diff(t) > 0), "the energy plot holds one run: its times only increase"
            assert len(t) == 50 and t[-1] == pytest.approx(1.0)
            status = " ".join(m["props"].get("_markdown", "") for m in client.messages
                              if m["type"] == "GuiMarkdownMessage")
            assert "The run is over** at step 1000, t = 1.0000 s" in status
        finally:
            client.close()
    finally:
        viewer.stop()


def test_pinned_particles_drawn_apart_at_their_size(sink):
    pos, springs = cloth(n=3)
    fixed = np.zeros(len(pos), bool)
    fixed[[0, 2]] = True
    s = sink()
    s.open(SceneInfo("cloth", 3, springs=springs, radius=0.05, color=(230, 90, 60), fixed=fixed))
    s.write(Frame(0, 0.0, pos))
    s.flush()
    client = ViserClient(s.port)
    try:
        pc = client.receive_until(lambda m: m["type"] == "PointCloudMessage" and m["name"] == "/particles")
        colors = np.asarray(pc["props"]["colors"]).reshape(-1, 3)
        assert (colors[fixed] == PINNED_COLOR).all() and (colors[~fixed] == (230, 90, 60)).all()
        # viser 1.1 draws a point of size p as a disc 2p across (see point_size_for): size r, diameter 2r
        assert pc["props"]["point_size"] == pytest.approx(0.05)
        client.receive_until(lambda m: m["type"] == "ReplayDoneMessage")
        help_text = " ".join(m["props"].get("_markdown", "") for m in client.messages
                             if m["type"] == "GuiMarkdownMessage")
        assert "Violet particles are pinned" in help_text
    finally:
        client.close()


def test_the_panel_says_what_the_scene_is_and_what_its_colours_mean(sink):
    """The live page's "About this scene": the description, integrator, dt and frame interval, and a
    labelled swatch per legend entry (pinned particles included) in exactly the colours drawn."""
    pos = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    colors = np.array([[40, 200, 180], [240, 200, 60], [40, 200, 180]], np.uint8)
    fixed = np.array([False, False, True])
    s = sink()
    s.open(SceneInfo("groups", 3, colors=colors, dt=2e-3, every=5, extra={"integrator": "verlet"},
                     fixed=fixed, description="two groups falling",
                     legend=[("left group", (40, 200, 180)), ("right group", (240, 200, 60))]))
    s.write(Frame(0, 0.0, pos))
    s.flush()
    client = ViserClient(s.port)
    try:
        pc = client.receive_until(lambda m: m["type"] == "PointCloudMessage" and m["name"] == "/particles")
        drawn = {tuple(c) for c in np.asarray(pc["props"]["colors"]).reshape(-1, 3).tolist()}
        client.receive_until(lambda m: m["type"] == "ReplayDoneMessage")
        text = " ".join(m["props"].get("_markdown", "") for m in client.messages
                        if m["type"] == "GuiMarkdownMessage")
        assert "**groups**: two groups falling" in text
        assert "integrator `verlet` · dt = 2 ms · a frame every 5 steps (10 ms)" in text
        swatches = {m["props"]["label"]: tuple(m["value"]) for m in client.messages
                    if m["type"] == "GuiRgbMessage"}
        assert swatches == {"left group": (40, 200, 180), "right group": (240, 200, 60),
                            "pinned (fixed in place)": PINNED_COLOR}
        assert set(swatches.values()) == drawn  # every colour on screen is named, and only those
        folders = [m["props"]["label"] for m in client.messages if m["type"] == "GuiFolderMessage"]
        assert "About this scene" in folders
    finally:
        client.close()
