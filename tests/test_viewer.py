"""Replay viewer: served page, frame slider, playback, spring topology changes, loading files."""

from __future__ import annotations

import importlib
import time

import numpy as np
import pytest
from _viser_helpers import ViserClient, fetch, free_port

from particleviz.record.base import ColliderInfo, Frame, SceneInfo
from particleviz.viewer import RecordingViewer, serve_recording

pytestmark = pytest.mark.timeout(60)


def recording(n_frames: int = 20, dt: float = 0.05) -> tuple[SceneInfo, list[Frame]]:
    """A falling 3-particle chain; frame 10 on drops one spring."""
    springs = np.array([[0, 1], [1, 2]])
    scene = SceneInfo(
        "chain",
        3,
        springs=springs,
        colliders=[ColliderInfo("plane", {"point": (0, 0, 0), "normal": (0, 0, 1)})],
        dt=dt,
    )
    base = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0], [1.0, 0.0, 1.0]])
    frames = [
        Frame(k, k * dt, base - [0, 0, 0.01 * k], springs=springs[:1] if k == 10 else None)
        for k in range(n_frames)
    ]
    return scene, frames


@pytest.fixture
def viewers():
    made: list[RecordingViewer] = []

    def make(source, **kw) -> RecordingViewer:
        kw.setdefault("open_message", False)
        v = serve_recording(source, "127.0.0.1", free_port(), **kw)
        made.append(v)
        return v

    yield make
    for v in made:
        v.stop()


def points_of(m) -> np.ndarray:
    return (m["props"]["points"] if "props" in m else m["updates"]["points"]).reshape(-1, 3)


def test_serves_page_and_scrubs(viewers):
    scene, frames = recording()
    v = viewers((scene, frames), autoplay=False)
    assert v.server.get_host() == "127.0.0.1" and not v.playing
    assert fetch(v.url + "/")[0] == 200
    client = ViserClient(v.get_port())
    try:
        pc = client.receive_until(lambda m: m["type"] == "PointCloudMessage")
        np.testing.assert_array_equal(points_of(pc), frames[0].positions.astype(np.float32))
        slider = client.receive_until(
            lambda m: m["type"] == "GuiSliderMessage" and m["props"]["label"] == "Frame"
        )
        assert slider["props"]["max"] == len(frames) - 1
        assert "GridMessage" in client.types() and "LineSegmentsMessage" in client.types()

        v.show(5)
        assert v.frame_index == 5
        upd = client.receive_until(
            lambda m: m["type"] == "SceneNodeUpdateMessage" and m["name"] == "/particles"
        )
        np.testing.assert_array_equal(points_of(upd), frames[5].positions.astype(np.float32))
        client.receive_until(lambda m: m["type"] == "GuiUpdateMessage" and m["updates"].get("value") == 5)
    finally:
        client.close()


def test_spring_topology_follows_the_timeline(viewers):
    scene, frames = recording()
    v = viewers((scene, frames), autoplay=False)
    lines = v._drawer.lines
    assert lines.points.shape == (2, 2, 3)
    v.show(12)
    assert lines.points.shape == (1, 2, 3)
    v.show(3)  # scrubbing back restores the scene's topology
    assert lines.points.shape == (2, 2, 3)
    v.show(10_000)  # clamped
    assert v.frame_index == len(frames) - 1


def test_plays_and_stops_at_the_end(viewers):
    scene, frames = recording(n_frames=20, dt=0.05)  # 0.95 s recorded
    v = viewers((scene, frames), speed=4.0, loop=False)
    assert v.playing
    deadline = time.monotonic() + 3.0
    seen = set()
    while v.playing and time.monotonic() < deadline:
        seen.add(v.frame_index)
        time.sleep(0.01)
    assert not v.playing and v.frame_index == len(frames) - 1
    assert len(seen) >= 3  # it moved through intermediate frames
    v.play()  # from the end: restarts at 0
    assert v.playing and v.frame_index == 0
    v.pause()
    assert not v.playing


def test_loops(viewers):
    scene, frames = recording(n_frames=10, dt=0.02)
    v = viewers((scene, frames), speed=4.0, loop=True)
    deadline = time.monotonic() + 3.0
    reached_end = False
    while time.monotonic() < deadline:
        if v.frame_index == len(frames) - 1:
            reached_end = True
        elif reached_end and v.frame_index < 3:
            break
        time.sleep(0.005)
    else:
        pytest.fail("did not loop back to the start")
    assert v.playing


def test_rejects_empty_and_missing(tmp_path):
    with pytest.raises(ValueError, match="frames"):
        serve_recording((SceneInfo("t", 3), []), port=free_port(), open_message=False)
    with pytest.raises(FileNotFoundError):
        serve_recording(tmp_path / "nope.rrd", port=free_port())


@pytest.mark.parametrize("kind", ["rrd", "mcap"])
def test_replays_a_recorded_file(viewers, tmp_path, kind):
    readers = importlib.import_module("particleviz.record.readers")
    if kind == "rrd":
        sink_mod = importlib.import_module("particleviz.record.rerun_sink")
        sink = sink_mod.RerunSink(tmp_path / "r.rrd")
    else:
        sink_mod = importlib.import_module("particleviz.record.mcap_sink")
        sink = sink_mod.McapSink(tmp_path / "r.mcap")
    scene, frames = recording(n_frames=6)
    scene.description, scene.extra = "a falling chain", {"integrator": "rk4"}
    scene.colors = np.array([[200, 0, 0], [200, 0, 0], [0, 0, 200]], np.uint8)
    scene.legend = [("links", (200, 0, 0)), ("end", (0, 0, 200))]
    sink.open(scene)
    for f in frames:
        sink.write(f)
    sink.close()
    path = tmp_path / f"r.{kind}"
    loaded_scene, loaded = readers.load_recording(path)
    assert len(loaded) == len(frames)
    assert loaded_scene.description == scene.description and loaded_scene.legend == scene.legend
    v = viewers(path, autoplay=False)
    client = ViserClient(v.get_port())
    try:
        pc = client.receive_until(lambda m: m["type"] == "PointCloudMessage")
        np.testing.assert_allclose(points_of(pc), frames[0].positions, atol=1e-6)
        # the replay's "About this scene", from the scene the file carries
        client.receive_until(lambda m: m["type"] == "GuiRgbMessage" and m["props"]["label"] == "end")
        text = " ".join(m["props"].get("_markdown", "") for m in client.messages
                        if m["type"] == "GuiMarkdownMessage")
        assert "**chain**: a falling chain" in text and "integrator `rk4` · dt = 50 ms" in text
        swatches = {m["props"]["label"]: tuple(m["value"]) for m in client.messages
                    if m["type"] == "GuiRgbMessage"}
        assert swatches == dict(scene.legend)
    finally:
        client.close()
    v.show(len(frames) - 1)
    np.testing.assert_allclose(v._drawer.points.points, frames[-1].positions, atol=1e-6)
