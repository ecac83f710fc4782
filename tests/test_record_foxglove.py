"""What Foxglove shows of an MCAP (issue 23, "MCAP for Foxglove"): a run at the date it ran, particles at
their size, pins and pivots, and no zero series for energies a scene does not have.

Every check reads the file back with ``mcap``'s own reader and decodes the messages with the Foxglove
protobuf schemas stored in the file (``mcap_protobuf``'s decoder).
"""

from __future__ import annotations

import datetime
import json
import time

import numpy as np
import record_cases as rc
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from particleviz import scenes
from particleviz.record import McapSink
from particleviz.record._viser_scene import PINNED_COLOR
from particleviz.record.mcap_sink import SPHERES_MAX
from particleviz.record.readers import load_recording


def messages(path) -> dict[str, list[tuple[object, object]]]:
    """topic -> [(mcap message, decoded protobuf or parsed JSON)] in log-time order."""
    out: dict[str, list] = {}
    decoders = DecoderFactory()
    with open(path, "rb") as f:
        for schema, channel, m in make_reader(f).iter_messages(log_time_order=True):
            if channel.message_encoding == "protobuf":
                body = decoders.decoder_for("protobuf", schema)(m.data)
            else:
                body = json.loads(m.data)
            out.setdefault(channel.topic, []).append((m, body))
    return out


def test_log_times_are_the_wall_clock_of_the_run_and_increase(tmp_path):
    path = tmp_path / "pendulum.mcap"
    sim = scenes.load_scene("pendulum").build(seed=0)
    before = time.time_ns()
    sim.run(steps=200, every=20, sinks=[McapSink(path)])
    after = time.time_ns()
    msgs = messages(path)
    energy = msgs["/energy"]
    t0 = energy[0][0].log_time - round(energy[0][1]["time"] * 1e9)
    assert before <= t0 <= after, "log time 0 of the run is the wall clock when it started"
    assert datetime.datetime.fromtimestamp(t0 / 1e9).year == datetime.datetime.now().year  # not 1970
    # the simulated time is in the message; the log time is the start plus it
    assert [round(e["time"] * 1e9) for _m, e in energy] == [m.log_time - t0 for m, _e in energy]
    assert [e["step"] for _m, e in energy] == list(range(0, 201, 20))
    clouds = msgs["/particles"]
    times = [m.log_time for m, _c in clouds]
    assert times == [m.log_time for m, _e in energy] and np.all(np.diff(times) > 0)
    assert all(c.timestamp.ToNanoseconds() == m.log_time == m.publish_time for m, c in clouds)


def test_a_reset_keeps_log_times_increasing(tmp_path):
    """A live run reset to t = 0 (the frames' simulated time goes back): log times still increase, the
    messages keep the simulated times."""
    path = tmp_path / "reset.mcap"
    frames = rc.frames(6, varying=False)
    frames = frames + [rc.Frame(step=f.step, time=f.time, positions=f.positions) for f in frames[:3]]
    rc.record(McapSink(path), rc.scene(3), frames)
    energy = messages(path)["/energy"]
    assert np.all(np.diff([m.log_time for m, _e in energy]) > 0)
    assert [e["time"] for _m, e in energy] == [f.time for f in frames]


def test_flow_writes_no_zero_potential_or_total_series(tmp_path):
    path = tmp_path / "flow.mcap"
    sim = scenes.load_scene("flow").build(seed=0, count=200)
    sim.run(steps=4, every=2, sinks=[McapSink(path)])
    energy = [e for _m, e in messages(path)["/energy"]]
    assert len(energy) == 3
    assert all(e["potential"] is None and e["total"] is None for e in energy)
    assert all(isinstance(e["kinetic"], float) for e in energy)
    rec = load_recording(path)  # the library's reader still reads it
    assert rec.complete and len(rec.frames) == 3 and rec.scene.has_potential is False
    # and it says what the .rrd reader says of a scene without potential energy: 0, not NaN
    from particleviz.record import RerunSink

    rrd = tmp_path / "flow.rrd"
    scenes.load_scene("flow").build(seed=0, count=200).run(steps=4, every=2, sinks=[RerunSink(rrd)])
    from_rrd = load_recording(rrd).frames
    assert [f.potential_energy for f in rec.frames] == [f.potential_energy for f in from_rrd]
    assert [f.potential_energy for f in rec.frames] == [0.0, 0.0, 0.0]


def test_small_scenes_get_spheres_of_their_radius_and_the_pivot_is_marked(tmp_path):
    path = tmp_path / "pendulum.mcap"
    sim = scenes.load_scene("pendulum").build(seed=0)
    sink_frames: list[np.ndarray] = []

    class Keep(McapSink):
        def write(self, frame):
            sink_frames.append(np.asarray(frame.positions, dtype=np.float32).copy())
            super().write(frame)

    sim.run(steps=60, every=20, sinks=[Keep(path)])
    info = sim.scene_info()
    fixed = np.asarray(info.fixed)
    msgs = messages(path)
    spheres = msgs["/particle_spheres"]
    assert len(spheres) == len(sink_frames) == 4
    for (m, update), want in zip(spheres, sink_frames, strict=True):
        (entity,) = update.entities
        assert entity.timestamp.ToNanoseconds() == m.log_time
        got = np.array([[s.pose.position.x, s.pose.position.y, s.pose.position.z] for s in entity.spheres])
        np.testing.assert_array_equal(got[:, :2], want)  # the recorded float32 positions, 2-D: z = 0
        assert not got[:, 2].any()
        sizes = np.array([[s.size.x, s.size.y, s.size.z] for s in entity.spheres])
        np.testing.assert_allclose(sizes, 2 * info.radius)  # a diameter of 2r
        rgb = np.array([[s.color.r, s.color.g, s.color.b] for s in entity.spheres]) * 255
        np.testing.assert_allclose(rgb[fixed], np.broadcast_to(PINNED_COLOR, rgb[fixed].shape), atol=1.01)
        np.testing.assert_allclose(rgb[~fixed], np.broadcast_to(sim.color, rgb[~fixed].shape), atol=1.01)
    (colliders,) = msgs["/colliders"]
    pinned = [e for e in colliders[1].entities if e.id == "pinned"]
    assert len(pinned) == 1 and len(pinned[0].spheres) == int(fixed.sum())
    pivot = pinned[0].spheres[0].pose.position
    np.testing.assert_allclose([pivot.x, pivot.y], sink_frames[0][fixed][0], atol=1e-6)
    assert pinned[0].spheres[0].size.x > 2 * info.radius  # bigger than the particle it marks


def test_big_scenes_have_no_spheres(tmp_path):
    path = tmp_path / "rain.mcap"
    scenes.load_scene("rain").build(seed=0, count=SPHERES_MAX + 1).run(steps=2, sinks=[McapSink(path)])
    msgs = messages(path)
    assert "/particle_spheres" not in msgs and len(msgs["/particles"]) == 3
