"""End to end in a real browser (headless Debian chromium, software WebGL): every viewer shows the scene
in frame, and 2-D scenes the right way up.

* Rerun's own web viewer (``rerun --serve-web``, shipped in rerun-sdk) serving a fresh ``.rrd``;
* the live viser page after its run (``--keep-serving``) and the ``particleviz view`` replay page.

Each test measures pixels of the view area: drawn share and drawn box, the particles' colour, and for
2-D scenes where the particles are. Under CI (``CI=true``) a missing chromium fails; locally it skips.
``PARTICLEVIZ_SCREENSHOT_DIR=dir`` keeps the screenshots.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest
from _viser_helpers import free_port

from particleviz import scenes
from particleviz.record import RerunSink
from particleviz.record.base import ColliderInfo, Frame, SceneInfo
from particleviz.record.viser_sink import ViserSink
from particleviz.shots.capture import (
    capture,
    capture_virtual,
    near_colour,
    rerun_ready,
    rerun_view_region,
    viser_ready,
    viser_view_region,
)
from particleviz.shots.chromium import Browser, find_chromium
from particleviz.shots.pixels import save_small
from particleviz.viewer import serve_recording

# 300 s: three virtual-time budgets, then the real-time fallback, on a loaded machine
pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

W, H = 1280, 800
MAGENTA = (230, 20, 160)  # a colour no part of either viewer uses
CLOTH = (230, 90, 60)  # the cloth scene's particles
BALL = (60, 170, 100)  # viser's sphere; Rerun's is (90, 190, 120)


@pytest.fixture(scope="module")
def chromium() -> str:
    path = find_chromium()
    if path is None:
        msg = "chromium not found (Debian: apt-get install -y chromium)"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(msg)
        pytest.skip(msg)
    return path


def keep(name: str, img: np.ndarray) -> None:
    folder = os.environ.get("PARTICLEVIZ_SCREENSHOT_DIR")
    if folder:
        save_small(str(Path(folder) / f"{name}.png"), img)


def hue_mask(img: np.ndarray, region, rgb, tol: int = 90) -> np.ndarray:
    x0, y0, x1, y1 = region
    sub = img[y0:y1, x0:x1].astype(np.int16)
    return np.abs(sub - np.array(rgb, np.int16)).sum(axis=-1) <= tol


def upper_left_scene() -> tuple[SceneInfo, list[Frame]]:
    """A 2-D box [-2, 2] × [-1, 1] with magenta particles only in its upper-left quarter (x < 0, y > 0)."""
    rng = np.random.default_rng(1)
    pos = np.c_[rng.uniform(-1.8, -0.3, 300), rng.uniform(0.2, 0.9, 300)]
    box = ColliderInfo("box", {"lower": (-2, -1), "upper": (2, 1), "inside": True})
    bounds = np.array([[-2.0, -1.0, 0.0], [2.0, 1.0, 0.0]])
    scene = SceneInfo(
        "corner", 2, colliders=[box], radius=0.03, color=MAGENTA, bounds=bounds, has_potential=False
    )
    frames = [
        Frame(k, 0.01 * k, pos + [0.0, 0.001 * k], kinetic_energy=1.0 + k, step_seconds=1e-3)
        for k in range(4)
    ]
    return scene, frames


def box_pixels(img: np.ndarray, region) -> int:
    """Pixels in the box collider's colour (Rerun's or viser's) inside ``region``."""
    return int(sum(hue_mask(img, region, rgb, tol=60) for rgb in ((200, 170, 70), (210, 160, 40))).sum())


def assert_upper_left(img: np.ndarray, region) -> None:
    """The magenta particles sit left of and above the middle of the drawn scene (+y up)."""
    mask = hue_mask(img, region, MAGENTA)
    assert mask.sum() > 200, f"only {mask.sum()} particle pixels"
    ys, xs = np.nonzero(mask)
    drawn_x0, drawn_x1 = xs.min(), xs.max()
    # the box's outline spans the whole scene; its centre is the region's drawn centre of the box colour
    box = np.zeros_like(mask)
    for rgb in ((200, 170, 70), (210, 160, 40)):  # Rerun's and viser's box colours
        box |= hue_mask(img, region, rgb, tol=60)
    bys, bxs = np.nonzero(box)
    assert bxs.size > 100, "the box outline is not drawn"
    cx, cy = 0.5 * (bxs.min() + bxs.max()), 0.5 * (bys.min() + bys.max())
    assert drawn_x1 < cx and xs.mean() < cx, "particles must be left of the centre"
    assert ys.mean() < cy, "particles must be above the centre: +y up"
    assert drawn_x0 > bxs.min() - 2


# slow: Rerun's web viewer and the live page each take 30-65 s in software WebGL on this machine, the
# replay page 9-25 s
@pytest.mark.slow
def test_rerun_web_viewer_frames_the_cloth_and_draws_2d_up(chromium, tmp_path):
    cloth = tmp_path / "cloth.rrd"
    scenes.load_scene("cloth").build(seed=0, n=12).run(steps=120, every=6, sinks=[RerunSink(cloth)])
    corner = tmp_path / "corner.rrd"
    scene, frames = upper_left_scene()
    sink = RerunSink(corner)
    sink.open(scene)
    for f in frames:
        sink.write(f)
    sink.close()
    from particleviz.shots.rerun_web import RerunWebViewer

    region, ready = rerun_view_region(W, H), rerun_ready(W, H)
    with Browser(W, H) as browser:
        with RerunWebViewer(cloth) as viewer:
            img, cov = capture(browser, viewer.url, region, ready=ready, timeout=60.0)
        browser.blank()
        keep("rerun_cloth", img)
        assert ready(img), "Rerun did not load the recording (no energy plot)"
        assert cov.fraction > 0.03 and cov.bbox_fraction > 0.2, cov  # framed: not a speck in a 20 m grid
        assert hue_mask(img, region, CLOTH).sum() > 150, "the cloth's particles are not visible"
        assert hue_mask(img, region, (90, 190, 120)).sum() > 1500, "the sphere is not visible"
        with RerunWebViewer(corner) as viewer:
            img, cov = capture(browser, viewer.url, region, ready=ready, timeout=60.0)
        browser.blank()
    keep("rerun_corner", img)
    assert ready(img)
    assert_upper_left(img, region)


def _capture_viser(url, region, ready):
    """A viser page in virtual time, or, where that came back undrawn or never ran out, in real time
    (``capture_virtual``'s fallback: a blank page about one run in three here on a loaded machine)."""
    return capture_virtual(url, region, W, H, ready=ready)


@pytest.mark.slow
def test_viser_live_page_after_the_run(chromium):
    sim = scenes.load_scene("cloth").build(seed=0, n=12)
    sink = ViserSink(port=free_port(), open_message=False, keep_alive=True)
    try:
        sim.run(steps=60, every=6, sinks=[sink])
        region, page_ready = viser_view_region(W, H), viser_ready(W, H)

        def ready(img: np.ndarray) -> bool:  # drawn, connected (a lost connection greys the scene out)
            return page_ready(img) and hue_mask(img, region, CLOTH).sum() > 300

        img, cov = _capture_viser(sink.url + "/", region, ready)
    finally:
        sink.stop()
    keep("viser_live_cloth", img)
    assert ready(img), "page not drawn: no coloured scene, buttons or energy line"
    assert cov.fraction > 0.03 and cov.bbox_fraction > 0.2, cov
    assert hue_mask(img, region, CLOTH).sum() > 300
    assert near_colour(img, region, BALL, tol=80) > 800, "the sphere under the cloth is not visible"


@pytest.mark.slow
def test_viser_replay_page_2d_up_and_titled(chromium):
    scene, frames = upper_left_scene()
    viewer = serve_recording((scene, frames), "127.0.0.1", free_port(), autoplay=False, open_message=False)
    try:
        region, page_ready = viser_view_region(W, H), viser_ready(W, H)

        def ready(img: np.ndarray) -> bool:  # drawn, connected (a lost connection greys the scene out)
            # and the box's wireframe too: in virtual time it can arrive a frame after the particles
            return (page_ready(img) and hue_mask(img, region, MAGENTA).sum() > 200
                    and box_pixels(img, region) > 100)

        img, _cov = _capture_viser(viewer.url + "/", region, ready)
        with Browser(W, H) as browser:  # the tab's title, read from the page itself
            browser.open(viewer.url + "/")
            title = ""
            for _ in range(40):
                title = browser.evaluate("document.title")
                if title != "Viser":
                    break
                time.sleep(0.25)
    finally:
        viewer.stop()
    keep("viser_corner", img)
    assert ready(img)
    assert_upper_left(img, region)
    assert title == "corner (replay) · particleviz"


# ------------------------------------------------------------------------------ drawn particle size
SIZE_R = 0.15  # the pendulum's bobs
SIZE_X = (-1.2, 0.0, 1.2)  # three particles on the x axis of a 4 m × 2 m box


def size_scene() -> tuple[SceneInfo, list[Frame]]:
    """Three magenta particles of radius :data:`SIZE_R` inside the outline of a 4 m × 2 m box: the box
    is the ruler (metres per pixel) for the particles' drawn diameter."""
    pos = np.array([[x, 0.0] for x in SIZE_X])
    box = ColliderInfo("box", {"lower": (-2, -1), "upper": (2, 1), "inside": True})
    bounds = np.array([[-2.0, -1.0, 0.0], [2.0, 1.0, 0.0]])
    scene = SceneInfo("sizes", 2, colliders=[box], radius=SIZE_R, color=MAGENTA, bounds=bounds,
                      has_potential=False)
    frames = [Frame(k, 0.01 * k, pos, kinetic_energy=1.0 + k, step_seconds=1e-3) for k in range(4)]
    return scene, frames


def drawn_diameters(img: np.ndarray, region) -> list[float]:
    """The particles' drawn diameters in metres: each magenta blob's (runs of columns holding magenta:
    the particles sit side by side) mean of width and height in pixels, over the pixels per metre of the
    box outline's 4 m width."""
    box = hue_mask(img, region, (200, 170, 70), tol=60) | hue_mask(img, region, (210, 160, 40), tol=60)
    _bys, bxs = np.nonzero(box)  # Rerun's or viser's box colour
    assert bxs.size > 100, "the box outline is not drawn"
    px_per_m = (bxs.max() - bxs.min()) / 4.0
    x0, y0, x1, y1 = region
    sub = img[y0:y1, x0:x1].astype(np.int16)
    r, g, b = sub[..., 0], sub[..., 1], sub[..., 2]
    mask = (r - g > 50) & (b - g > 30)  # magenta's hue, shaded darker towards the rim (Rerun) or not
    cols = np.flatnonzero(mask.sum(axis=0) > 0)
    out = []
    for run in np.split(cols, np.flatnonzero(np.diff(cols) > 1) + 1) if cols.size else []:
        rows = np.flatnonzero(mask[:, run[0] : run[-1] + 1].any(axis=1))
        w, h = run[-1] - run[0] + 1, rows[-1] - rows[0] + 1
        if w * h >= 9:  # not a stray antialiased pixel
            out.append(0.5 * (w + h) / px_per_m)
    return out


def assert_true_size(img: np.ndarray, region, viewer: str) -> None:
    d = drawn_diameters(img, region)
    print(f"{viewer}: drawn diameters {[round(x, 4) for x in d]} m of particles r = {SIZE_R} m")
    assert len(d) == 3, f"{viewer}: {len(d)} particle blobs, want 3 ({d})"
    for di in d:  # diameter 2r within 10 %
        assert abs(di - 2 * SIZE_R) <= 0.1 * 2 * SIZE_R, f"{viewer}: drawn diameters {d} m, want {2 * SIZE_R}"


@pytest.mark.slow
def test_particles_drawn_at_their_diameter_in_viser(chromium):
    scene, frames = size_scene()
    viewer = serve_recording((scene, frames), "127.0.0.1", free_port(), autoplay=False, open_message=False,
                             point_shading="flat")
    try:
        region, page_ready = viser_view_region(W, H), viser_ready(W, H)

        def ready(img: np.ndarray) -> bool:
            return (page_ready(img) and hue_mask(img, region, MAGENTA).sum() > 200
                    and box_pixels(img, region) > 100)

        img, _cov = _capture_viser(viewer.url + "/", region, ready)
    finally:
        viewer.stop()
    keep("viser_sizes", img)
    assert ready(img)
    assert_true_size(img, region, "viser")


@pytest.mark.slow
def test_particles_drawn_at_their_diameter_in_rerun(chromium, tmp_path):
    path = tmp_path / "sizes.rrd"
    scene, frames = size_scene()
    sink = RerunSink(path)
    sink.open(scene)
    for f in frames:
        sink.write(f)
    sink.close()
    from particleviz.shots.rerun_web import RerunWebViewer

    region, ready = rerun_view_region(W, H), rerun_ready(W, H)
    with Browser(W, H) as browser, RerunWebViewer(path) as viewer:
        img, _cov = capture(browser, viewer.url, region, ready=ready, timeout=60.0)
    keep("rerun_sizes", img)
    assert ready(img), "Rerun did not load the recording (no energy plot)"
    assert_true_size(img, region, "Rerun")


# -- the live page's controls, pressed in the browser (issue 23) -----------------------------------------

_BUTTONS = "[...document.querySelectorAll('button')].map(b => b.innerText.trim())"


def _press(browser: Browser, label: str) -> None:
    """Click the page's button labelled ``label`` (its DOM element, as a user's click reaches it)."""
    ok = browser.evaluate(f"(() => {{ const b = [...document.querySelectorAll('button')]"
                          f".find(b => b.innerText.trim() === {label!r}); if (!b) return false; "
                          f"b.click(); return true; }})()")
    assert ok, f"no button {label!r} on the page: {browser.evaluate(_BUTTONS)}"


def _until(predicate, timeout: float = 20.0, what: str = "") -> None:
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


@pytest.mark.slow
def test_the_live_page_controls_pressed_in_the_browser(chromium):
    """Single step, Reset and the speed slider pressed on the live page in Chromium: Single step
    advances exactly one step, Reset restarts the run and clears the energy plot, and the slider
    (moved with the arrow keys, as a user's keyboard does) paces simulated time against the clock."""
    import threading

    import particleviz as pv

    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[0.0, 0.0, 100.0], [1.0, 0.0, 100.0]]))
    s.add_force(pv.Gravity())
    sim = pv.Simulation(s, "symplectic_euler", dt=1e-3)
    sink = ViserSink(port=free_port(), open_message=False, start_paused=True, realtime=True, speed=0.5)
    ran = threading.Thread(target=lambda: sim.run(steps=10**6, sinks=[sink]), daemon=True)
    ran.start()
    try:
        with Browser(W, H) as browser:
            _until(lambda: sink.server is not None, what="the server")
            browser.open(sink.url + "/")
            _until(lambda: "Single step" in (browser.evaluate(_BUTTONS) or []), 60, "the page's buttons")
            _until(lambda: sink.write_count == 1, what="the first frame (paused)")
            for presses in (1, 2, 3):
                _press(browser, "Single step")
                _until(lambda n=presses: sim.step_count == n, what=f"step {presses}")
            time.sleep(0.5)
            assert sim.step_count == 3, "Single step is one step, and the run stays paused"
            assert len(sink.energy) == 4  # the initial state and three steps
            _press(browser, "Reset")  # paused: the reset is shown, with at most the one step it lets go
            _until(lambda: sim.step_count <= 1 and len(sink.energy) <= 2, what="the reset")
            assert sim.system.positions[0, 2] > 100.0 - 1e-4  # back at the start (3 steps fell 6e-5 m)
            _press(browser, "Resume")
            # the click reaches the server over the websocket: on a loaded machine that takes a moment,
            # which a pace measured from the click would count as slowness
            _until(lambda: not sink.paused and sim.step_count > 5, what="the run resumed")

            def pace() -> float:  # simulated seconds per wall second, over 1.5 s
                t0, w0 = sim.system.time, time.monotonic()
                time.sleep(1.5)
                return (sim.system.time - t0) / (time.monotonic() - w0)

            slow = pace()
            assert slow == pytest.approx(0.5, rel=0.2), slow
            thumb = "document.querySelector('[role=slider]')"
            focused = browser.evaluate(
                f"(() => {{ {thumb}.focus(); return document.activeElement === {thumb}; }})()")
            assert focused, "the speed slider's thumb takes the keyboard"
            for _ in range(30):  # 30 steps of 0.05: 0.5 -> 2.0
                for kind in ("keyDown", "keyUp"):
                    browser.call("Input.dispatchKeyEvent", type=kind, key="ArrowRight", code="ArrowRight",
                                 windowsVirtualKeyCode=39)
            _until(lambda: sink.speed == pytest.approx(2.0), what=f"the speed slider at 2 (is {sink.speed})")
            fast = pace()
            assert fast == pytest.approx(2.0, rel=0.2), fast
    finally:
        sink.interrupt()
        sink.close()
        sink.stop()
        ran.join(10)
