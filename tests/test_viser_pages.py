"""The viser pages as a reviewer meets them: title, energy plot, visible colliders, the page after the
run, frame numbering. Checked through the websocket messages the browser gets (viser's own protocol)."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from _viser_helpers import ViserClient, free_port

from particleviz.record._viser_panel import MARKER_LABEL, FrameHistory
from particleviz.record._viser_scene import SPHERE_COLOR
from particleviz.record.base import ColliderInfo, Frame, SceneInfo
from particleviz.record.viser_sink import ViserSink
from particleviz.viewer import serve_recording

pytestmark = pytest.mark.timeout(60)


def scene(has_potential: bool = True) -> SceneInfo:
    return SceneInfo(
        "cloth",
        3,
        colliders=[
            ColliderInfo("sphere", {"center": (0.0, 0.0, 0.5), "radius": 0.3, "inside": False}),
            ColliderInfo("plane", {"point": (0.0, 0.0, 0.0), "normal": (0.0, 0.0, 1.0)}),
        ],
        bounds=np.array([[-1.0, -1.0, 0.0], [1.0, 1.0, 1.2]]),
        has_potential=has_potential,
    )


def frames(count: int = 12) -> list[Frame]:
    base = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0], [0.0, 0.5, 1.0]])
    return [
        Frame(2 * k, 0.01 * k, base - [0, 0, 0.02 * k], kinetic_energy=0.1 * k,
              potential_energy=1.0 - 0.1 * k, step_seconds=1e-3 if k else 0.0)
        for k in range(count)
    ]  # fmt: skip


def gui_props(client: ViserClient, kind: str) -> list[dict]:
    return [m["props"] for m in client.messages if m["type"] == kind]


def markdown_texts(client: ViserClient) -> str:
    """Every markdown text the page shows or was updated to (viser keeps it as ``_markdown``)."""
    out = [m["props"].get("_markdown", "") for m in client.messages if m["type"] == "GuiMarkdownMessage"]
    out += [m["updates"]["_markdown"] for m in client.messages
            if m["type"] == "GuiUpdateMessage" and "_markdown" in m.get("updates", {})]  # fmt: skip
    return " ".join(out)


def all_messages(client: ViserClient) -> list[dict]:
    client.receive_until(lambda m: m["type"] == "ReplayDoneMessage")
    return client.messages


def test_live_page_title_energy_plot_and_visible_sphere():
    s = ViserSink(port=free_port(), open_message=False)
    s.open(scene())
    try:
        for f in frames():
            s.write(f)
        s.flush()
        s.energy.show()
        client = ViserClient(s.port)
        try:
            msgs = all_messages(client)
            html = " ".join(p["content"] for p in gui_props(client, "GuiHtmlMessage"))
            assert "document.title=" in html and "cloth (live)" in html
            (plot,) = gui_props(client, "GuiUplotMessage")
            labels = [ser.get("label") for ser in plot["series"]]
            assert labels == ["t [s]", "kinetic [J]", "potential [J]", "total [J]", MARKER_LABEL]
            assert len({ser.get("stroke") for ser in plot["series"][1:4]}) == 3
            assert plot["series"][4]["points"]["filter"] == []  # while the run goes on: no frame marker
            # the newest data: 12 samples, total = kinetic + potential (the marker rides on the total)
            updates = [m for m in msgs if m["type"] == "GuiUpdateMessage" and "data" in m.get("updates", {})]
            data = updates[-1]["updates"]["data"] if updates else plot["data"]
            t, ke, pe, total, marker = (np.asarray(a) for a in data)
            assert len(t) == 12
            np.testing.assert_allclose(total, ke + pe)
            np.testing.assert_allclose(marker, total)
            ball = next(m for m in msgs if m["type"] == "IcosphereMessage")
            assert tuple(ball["props"]["color"]) == SPHERE_COLOR and ball["props"]["opacity"] >= 0.9
            grid = next(m for m in msgs if m["type"] == "GridMessage")
            assert grid["props"]["width"] <= 4.0  # sized to the 2 m scene, not 20 m
        finally:
            client.close()
    finally:
        s.close()


def test_no_potential_no_potential_series():
    s = ViserSink(port=free_port(), open_message=False)
    s.open(scene(has_potential=False))
    try:
        client = ViserClient(s.port)
        try:
            all_messages(client)
            (plot,) = gui_props(client, "GuiUplotMessage")
            assert [ser.get("label") for ser in plot["series"]] == ["t [s]", "kinetic [J]", MARKER_LABEL]
        finally:
            client.close()
    finally:
        s.close()


def test_after_the_run_the_page_says_so_and_offers_the_recorded_frames():
    s = ViserSink(port=free_port(), open_message=False, keep_alive=True)
    s.open(scene())
    recorded = frames()
    try:
        for f in recorded:
            s.write(f)
        s.close()  # the run ended; the page stays up
        assert s.finished and s.timeline is not None
        client = ViserClient(s.port)
        try:
            msgs = all_messages(client)
            text = markdown_texts(client)
            assert "The run is over" in text and "12 recorded frames" in text
            sliders = {p["label"]: p for p in gui_props(client, "GuiSliderMessage")}
            assert sliders["Frame"]["max"] == 11 and s.timeline.gui["frame"].value == 11  # where it stopped
            buttons = {p["label"]: p for p in gui_props(client, "GuiButtonMessage")}
            assert "Replay from the start" in buttons
            hidden = {m["uuid"] for m in msgs if m["type"] == "GuiUpdateMessage"
                      and m["updates"].get("visible") is False}  # fmt: skip
            live = {s._gui[k]._impl.uuid for k in ("pause", "step", "reset", "realtime", "speed")}
            assert live <= hidden, "the controls that no longer act are hidden"
        finally:
            client.close()
        tl = s.timeline
        tl.replay()
        assert tl.index == 0 and tl.playing
        deadline = time.monotonic() + 5
        while tl.index < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert tl.index >= 3, "replay advances"
        tl.pause()
        tl.show(5)
        np.testing.assert_allclose(s._drawer.points.points, recorded[5].positions.astype(np.float32))
        s._on_scene_click(None)  # after the run, clicks grab nothing (and do not fail)
        assert s.grabbed is None
    finally:
        s.stop()


def test_history_is_bounded_and_spans_the_run():
    h = FrameHistory(max_bytes=10 * 3 * 12, max_frames=1000)  # ten frames of three points
    for f in frames(100):
        h.add(f)
    kept = h.snapshot()
    assert 5 <= len(kept) <= 10 and h.nbytes <= 10 * 3 * 12 and h.thinned
    steps = [f.step for f in kept]
    assert steps[0] == 0 and steps[-1] >= 2 * 100 - 2 * 16  # the whole run, evenly thinned
    assert len(set(np.diff(steps))) == 1
    assert h.why_thinned().endswith("at most 360 bytes"), h.why_thinned()  # the bound that was hit
    by_count = FrameHistory(max_bytes=1 << 30, max_frames=20)
    for f in frames(100):
        by_count.add(f)
    assert by_count.why_thinned().endswith("at most 20 frames"), by_count.why_thinned()


def test_replay_label_matches_the_slider():
    v = serve_recording((scene(), frames()), "127.0.0.1", free_port(), autoplay=False, open_message=False)
    try:
        for i in (0, 5, 11):
            v.show(i)
            m = re.search(r"frame (\d+)/(\d+)", v.status)
            assert m and int(m.group(1)) == i == v.timeline.gui["frame"].value and int(m.group(2)) == 11
    finally:
        v.stop()


def test_view_help_describes_the_command():
    import subprocess
    import sys

    cmd = [sys.executable, "-c", "from particleviz.cli import main; main()", "view", "--help"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=True).stdout
    assert "Replay a recording written by particleviz" in out and "frame slider" in out


def marker_of(m: dict, uuid: str) -> list[int] | None:
    """The frame-marker indices a message gives the energy plot ``uuid`` (None: it sets none)."""
    if m.get("uuid") != uuid:
        return None
    if m["type"] == "GuiUplotMessage":
        return m["props"]["series"][-1]["points"]["filter"]
    if m["type"] == "GuiUpdateMessage" and "series" in m.get("updates", {}):
        return m["updates"]["series"][-1]["points"]["filter"]
    return None


def marker_filters(client: ViserClient, uuid: str) -> list[list[int]]:
    """The energy plot's frame-marker indices the page got, in order (creation, then updates)."""
    return [f for f in (marker_of(m, uuid) for m in client.messages) if f is not None]


def test_energy_plot_marks_the_frame_on_screen_after_the_run_and_in_the_replay():
    recorded = frames()
    s = ViserSink(port=free_port(), open_message=False, keep_alive=True, realtime=False)
    s.open(scene())
    try:
        for f in recorded:
            s.write(f)
        s.close()
        uuid = s.energy.handle._impl.uuid
        client = ViserClient(s.port)
        try:
            all_messages(client)
            assert marker_filters(client, uuid)[-1] == [11]  # where the run stopped
            s.timeline.show(4)  # scrubbing moves the marker to the frame's sample
            client.receive_until(lambda m: m["type"] == "GuiUpdateMessage" and marker_of(m, uuid) == [4])
            plot = next(m for m in client.messages if m["type"] == "GuiUplotMessage")
            t = np.asarray(plot["props"]["data"][0])
            assert t[4] == recorded[4].time
        finally:
            client.close()
    finally:
        s.stop()
    v = serve_recording((scene(), recorded), "127.0.0.1", free_port(), autoplay=False, open_message=False)
    try:
        v.show(7)
        client = ViserClient(v.port)
        try:
            all_messages(client)
            assert marker_filters(client, v.energy.handle._impl.uuid)[-1] == [7]
        finally:
            client.close()
    finally:
        v.stop()
