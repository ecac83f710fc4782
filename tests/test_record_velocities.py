"""Per-particle velocities in both recordings (issue 23): read back equal to the simulation's, as float32.

The truth is the simulation's own velocities at each recorded step (a sink that keeps every frame's
copy); the files are read with :func:`particleviz.record.velocities.load_velocities` (the library's
reader, over rerun's ``RrdReader`` and ``mcap``'s reader with the Foxglove schema) and, for positions,
the same reader.
"""

from __future__ import annotations

import numpy as np
import pytest

from particleviz import scenes
from particleviz.record import McapSink, RerunSink
from particleviz.record.base import Sink
from particleviz.record.readers import load_recording
from particleviz.record.velocities import load_velocities


class Truth(Sink):
    """Keeps each frame's velocities (float64, copied)."""

    wants_velocities = True

    def open(self, scene):
        self.v: dict[int, np.ndarray] = {}

    def write(self, frame):
        self.v[frame.step] = np.array(frame.velocities, dtype=np.float64)

    def close(self):
        pass


@pytest.mark.parametrize("name,options", [("pendulum", {}), ("galaxy", {"stars": 40}), ("worm", {})])
def test_velocities_read_back_equal_to_the_simulation(tmp_path, name, options):
    rrd, mcap = tmp_path / f"{name}.rrd", tmp_path / f"{name}.mcap"
    truth = Truth()
    sim = scenes.load_scene(name).build(seed=0, **options)
    sim.run(steps=40, every=10, sinks=[RerunSink(rrd), McapSink(mcap), truth])
    assert sorted(truth.v) == [0, 10, 20, 30, 40]
    assert any(np.abs(v).max() > 0 for v in truth.v.values())  # something moves
    for path in (rrd, mcap):
        got = load_velocities(path)
        assert sorted(got) == sorted(truth.v), path.name
        for step, want in truth.v.items():
            assert got[step].dtype == np.float32
            np.testing.assert_array_equal(got[step], want.astype(np.float32), err_msg=f"{path.name} {step}")
        rec = load_recording(path)  # the positions still read back (the cloud's stride changed)
        assert rec.complete and [f.step for f in rec.frames] == sorted(truth.v)
        np.testing.assert_array_equal(rec.frames[-1].positions, sim.system.positions.astype(np.float32))


def test_velocities_can_be_left_out(tmp_path):
    rrd, mcap = tmp_path / "p.rrd", tmp_path / "p.mcap"
    sim = scenes.load_scene("pendulum").build(seed=0)
    sim.run(steps=20, every=10, sinks=[RerunSink(rrd, velocities=False), McapSink(mcap, velocities=False)])
    assert load_velocities(rrd) == {} and load_velocities(mcap) == {}
    assert len(load_recording(mcap).frames) == 3


def test_big_scenes_record_positions_only_by_default(tmp_path):
    """Above AUTO_MAX particles the default leaves velocities out (they would double file and cost)."""
    from particleviz.record.velocities import AUTO_MAX

    rrd, mcap = tmp_path / "r.rrd", tmp_path / "r.mcap"
    sim = scenes.load_scene("rain").build(seed=0, count=AUTO_MAX + 1)
    sim.run(steps=2, sinks=[RerunSink(rrd), McapSink(mcap)])
    assert load_velocities(rrd) == {} and load_velocities(mcap) == {}
    assert [len(f.positions) for f in load_recording(mcap).frames] == [AUTO_MAX + 1] * 3
