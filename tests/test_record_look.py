"""What a reviewer sees in a recording: framing, series colours and names, 2-D orientation, groups.

Each check reads the file back with the format's own reader (rerun's ``RrdReader``, ``mcap``'s reader).
"""

from __future__ import annotations

import numpy as np
import pytest
from rerun.chunk import RrdReader

from particleviz import review, scenes
from particleviz.record import McapSink, RerunSink
from particleviz.record.framing import scene_box
from particleviz.record.readers import load_recording

#: small builds for the tests below that look at one named scene
SMALL = {"cloth": {"n": 8}, "flow": {"count": 200}, "galaxy": {"stars": 40}, "rain": {"count": 500}}


def build(name: str):
    return scenes.load_scene(name).build(seed=0, **SMALL.get(name, {}))


def static_columns(path, store=None) -> dict[str, dict[str, list]]:
    """entity path -> {component: first row's values} of the static chunks (recording or blueprint)."""
    reader = RrdReader(str(path))
    out: dict[str, dict[str, list]] = {}
    for c in reader.stream(store=store):
        if store is None and not c.is_static:
            continue
        rb = c.to_record_batch()
        cols = out.setdefault(c.entity_path, {})
        for name in rb.schema.names:
            if ":" in name:
                cols[name] = rb.column(name).to_pylist()[0]  # the (only) row's values
    return out


def first_message(path, topic: str) -> bytes:
    """The payload of the first message on ``topic``, through ``mcap``'s own reader."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages(topics=[topic]):
            return message.data
    raise AssertionError(f"no message on {topic}")


def temporal_steps(path, entity: str) -> list[int]:
    steps: list[int] = []
    for c in RrdReader(str(path)).stream():
        if c.entity_path == entity and not c.is_static:
            steps += c.to_record_batch().column("step").to_pylist()
    return sorted(steps)


@pytest.mark.parametrize("name", list(scenes.SCENES))
def test_every_scene_declares_a_frame_around_its_motion(name):
    sim = scenes.load_scene(name).build(seed=0, **review.REVIEW[name].options)  # its own small form
    info = sim.scene_info()
    assert info.bounds is not None and info.bounds.shape == (2, 3)
    lo, hi = info.bounds
    assert np.all(hi >= lo) and np.max(hi - lo) < 25.0, "a frame, not the 20 m default grid"
    x = np.asarray(sim.system.positions)
    if len(x):
        assert np.all(x >= lo[: x.shape[1]] - 1e-9) and np.all(x <= hi[: x.shape[1]] + 1e-9)


def test_rerun_blueprint_eye_frames_the_cloth_and_plane_is_sized(tmp_path):
    path = tmp_path / "cloth.rrd"
    sim = build("cloth")
    center, half = scene_box(sim.scene_info())  # as the sink sees it when the run starts
    sim.run(steps=6, every=2, sinks=[RerunSink(path)])
    bp = static_columns(path, RrdReader(str(path)).blueprints()[0])
    eye = next(v for k, v in bp.items() if k.endswith("/EyeControls3D"))
    target = np.ravel(eye["EyeControls3D:look_target"])
    position = np.ravel(eye["EyeControls3D:position"])
    np.testing.assert_allclose(target, center, atol=1e-6)
    r = float(np.linalg.norm(half))
    assert 1.2 * r < np.linalg.norm(position - target) < 4.0 * r  # the scene fills the view
    grid = next(v for k, v in bp.items() if k.endswith("/LineGrid3D"))
    assert grid["LineGrid3D:visible"] == [False]  # the ground plane draws the only grid
    static = static_columns(path)
    assert not [k for k in static if k.endswith("/normal")], "no stray normal arrow"
    strips = np.array([p for s in static["/colliders/1_plane"]["LineStrips3D:strips"] for p in s])
    assert np.ptp(strips[:, 0]) < 4.0 * 2 * half[0] and np.ptp(strips[:, 0]) >= 2 * half[0]
    assert static["/colliders/0_sphere"]["Ellipsoids3D:fill_mode"] == [3]  # FillMode.Solid


def test_energy_series_have_distinct_fixed_colours_and_names(tmp_path):
    path = tmp_path / "rope.rrd"
    build("rope").run(steps=9, every=3, sinks=[RerunSink(path)])
    static = static_columns(path)
    colours = {e: static[f"/energy/{e}"]["SeriesLines:colors"][0] for e in ("kinetic", "potential", "total")}
    names = {e: static[f"/energy/{e}"]["SeriesLines:names"][0] for e in colours}
    assert len(set(colours.values())) == 3
    rgb = {e: np.array([(c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255]) for e, c in colours.items()}
    a, b, c = rgb.values()
    assert min(np.abs(a - b).sum(), np.abs(b - c).sum(), np.abs(a - c).sum()) > 150  # far apart
    assert names == {"kinetic": "kinetic [J]", "potential": "potential [J]", "total": "total [J]"}
    assert temporal_steps(path, "/timing/step_ms")[0] == 3, "no 0 ms sample for the initial state"
    assert temporal_steps(path, "/energy/kinetic")[0] == 0


def test_flow_is_2d_up_the_right_way_and_has_no_empty_series(tmp_path):
    path = tmp_path / "flow.rrd"
    sim = build("flow")
    sim.run(steps=4, every=2, sinks=[RerunSink(path)])
    static = static_columns(path)
    for entity in ("/particles", "/colliders"):
        assert static[entity]["Transform3D:scale"] == [[1.0, -1.0, 1.0]]
    assert temporal_steps(path, "/energy/potential") == [] and temporal_steps(path, "/energy/total") == []
    assert temporal_steps(path, "/energy/kinetic") == [0, 2, 4]
    bp = static_columns(path, RrdReader(str(path)).blueprints()[0])
    bounds = next(v for k, v in bp.items() if k.endswith("/VisualBounds2D"))
    (rng,) = bounds["VisualBounds2D:range"]
    (x0, x1), (y0, y1) = rng["x_range"], rng["y_range"]
    assert x0 < -2.0 < 2.0 < x1 and y0 < -1.0 < 1.0 < y1  # the whole box, flipped y is symmetric here
    scene, frames = load_recording(path)  # the data are as simulated, not flipped
    np.testing.assert_allclose(frames[-1].positions, sim.system.positions, atol=1e-6)
    assert scene.has_potential is False


def test_galaxy_groups_coloured_apart_in_both_files(tmp_path):
    sim = build("galaxy")
    rrd, mcap = tmp_path / "g.rrd", tmp_path / "g.mcap"
    sim.run(steps=4, every=2, sinks=[RerunSink(rrd), McapSink(mcap)])
    colors = np.asarray(sim.scene_info().colors)
    stars = 40
    assert len({tuple(c) for c in colors[:stars]}) == 1 and tuple(colors[0]) != tuple(colors[stars + 1])
    static = static_columns(rrd)
    packed = np.array(static["/particles"]["Points3D:colors"], dtype=np.uint64)
    assert len(set(packed.tolist())) == 4  # two discs and two cores
    assert sim.scene_info().radius >= 0.04  # big enough to see in a 13 m frame
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

    cloud = PointCloud.FromString(first_message(mcap, "/particles"))
    assert cloud.point_stride == 28 and [f.name for f in cloud.fields][3:] == [
        "red",
        "green",
        "blue",
        "alpha",
        "vx",  # the velocities follow the colour
        "vy",
        "vz",
    ]
    rows = np.frombuffer(cloud.data, np.uint8).reshape(-1, 28)
    np.testing.assert_array_equal(rows[:, 12:15], colors)
    _scene, frames = load_recording(mcap)
    np.testing.assert_allclose(frames[-1].positions, sim.system.positions, atol=1e-4)


def test_mcap_plane_has_no_arrow_and_is_sized_to_the_scene(tmp_path):
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    path = tmp_path / "c.mcap"
    sim = build("cloth")
    sim.run(steps=2, every=2, sinks=[McapSink(path)])
    update = SceneUpdate.FromString(first_message(path, "/colliders"))
    plane = next(e for e in update.entities if e.id.endswith("plane"))
    assert len(plane.arrows) == 0
    assert 1.6 <= plane.cubes[0].size.x <= 4.0  # the 1.6 m cloth, not a 20 m square


@pytest.mark.parametrize("background", [True, False])
def test_rerun_worker_thread_records_exactly_the_simulated_positions(tmp_path, background):
    path = tmp_path / f"rain{background}.rrd"
    sim = build("rain")
    sink = RerunSink(path, background=background, max_batch_bytes=3 * 500 * 12)  # 3 frames a batch
    sim.run(steps=50, every=5, sinks=[sink])
    assert sink.frames_flushed == sink.frames_written == 11
    _scene, frames = load_recording(path)
    assert [f.step for f in frames] == list(range(0, 51, 5))
    np.testing.assert_array_equal(frames[-1].positions, sim.system.positions.astype(np.float32))


def test_tiny_particles_get_a_visible_on_screen_size(tmp_path):
    rain, galaxy = tmp_path / "rain.rrd", tmp_path / "galaxy.rrd"
    build("rain").run(steps=1, sinks=[RerunSink(rain)])  # 0.02 m drops in a 10 m box: under a pixel
    build("galaxy").run(steps=1, sinks=[RerunSink(galaxy)])  # 0.05 m stars in a 13 m frame: drawn as is
    assert static_columns(rain)["/particles"]["Points3D:radii"] == [-2.5]  # UI points
    assert static_columns(galaxy)["/particles"]["Points3D:radii"] == [pytest.approx(0.05)]


def test_rerun_batch_buffers_live_in_arrow_memory(tmp_path):
    """Rerun's threads release what they were sent without waiting for the GIL (see arrow_buffer_array)."""
    from particleviz.record.rerun_sink import _arrow_owner

    sim = build("rain")
    sink = RerunSink(tmp_path / "a.rrd")
    sink.open(sim.scene_info(5))
    try:
        buf = sink.points_buffer(500)
        assert buf.shape == (500, 3) and buf.dtype == np.float32 and _arrow_owner(buf) is not None
    finally:
        sink.close()


def test_energy_legend_sits_top_right(tmp_path):
    """Bottom left (Rerun's place for it here) the legend hid the kinetic energy's rise from 0 and the
    pendulum's potential minimum; the blueprint puts it top right."""
    import rerun.blueprint as rrb

    path = tmp_path / "pendulum.rrd"
    build("pendulum").run(steps=40, every=20, sinks=[RerunSink(path)])
    bp = static_columns(path, RrdReader(str(path)).blueprints()[0])
    legends = {k: v for k, v in bp.items() if k.endswith("/PlotLegend")}
    corners = [v.get("PlotLegend:corner") for v in legends.values() if v.get("PlotLegend:visible") == [True]]
    assert corners == [[rrb.components.Corner2D.RightTop.value]], legends


def test_pinned_particles_coloured_apart_and_read_back(tmp_path):
    """The pendulum's pivot (a fixed particle) in the pinned colour in the .rrd, named in its scene, and
    so drawn apart by the replay too."""
    from _viser_helpers import ViserClient, free_port

    from particleviz.record._viser_scene import PINNED_COLOR
    from particleviz.viewer import serve_recording

    sim = build("pendulum")
    path = tmp_path / "pendulum.rrd"
    sim.run(steps=40, every=20, sinks=[RerunSink(path)])
    fixed = np.asarray(sim.system.fixed)
    assert fixed.tolist() == [True, False, False]
    packed = np.array(static_columns(path)["/particles"]["Points2D:colors"], dtype=np.uint64)
    rgb = np.stack([(packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255], axis=1)
    assert (rgb[fixed] == PINNED_COLOR).all() and (rgb[~fixed] == sim.color).all()
    scene, frames = load_recording(path)
    assert scene.fixed is not None and scene.fixed.tolist() == fixed.tolist()
    viewer = serve_recording(path, "127.0.0.1", free_port(), autoplay=False, open_message=False)
    try:
        client = ViserClient(viewer.port)
        try:
            pc = client.receive_until(
                lambda m: m["type"] == "PointCloudMessage" and m["name"] == "/particles")
            colors = np.asarray(pc["props"]["colors"]).reshape(-1, 3)
            assert (colors[fixed] == PINNED_COLOR).all() and (colors[~fixed] == sim.color).all()
        finally:
            client.close()
    finally:
        viewer.stop()


def test_pinned_particles_are_named_in_the_mcap_scene_too(tmp_path):
    """The MCAP's scene metadata carries the pins as the .rrd's does: its reader gives them back."""
    from particleviz.record import McapSink

    sim = build("pendulum")
    path = tmp_path / "pendulum.mcap"
    sim.run(steps=40, every=20, sinks=[McapSink(path)])
    scene, frames = load_recording(path)
    assert len(frames) == 3
    assert scene.fixed is not None and scene.fixed.tolist() == np.asarray(sim.system.fixed).tolist()
