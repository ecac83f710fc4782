"""The opening view covers where the particles go, not only where they start (issue 23, item 3).

Checked from the files: the blueprint Rerun opens an ``.rrd`` with (:mod:`_rrd_views`, from the file's
own activation commands and ``RrdReader``) against every recorded position read back with
:func:`load_recording`; the scene's ``bounds`` read back from the ``.rrd`` and the ``.mcap``; and the
camera ``particleviz view`` points at a recording.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from _rrd_views import activations, blueprint_columns, outside_opening_view
from _slow import slow_except

import particleviz as pv
from particleviz import scenes
from particleviz.record import McapSink, RerunSink
from particleviz.record.readers import load_recording

#: small forms of the big scenes (the framing depends on where particles go, not on how many there are)
SMALL = {"cloth": {"n": 8}, "flow": {"count": 200}, "galaxy": {"stars": 60}, "rain": {"count": 300}}


def thrown(dim: int) -> pv.Simulation:
    """Two particles thrown sideways at 4 m/s from the origin: no declared bounds, so the opening view is
    the first frame's box; they fly 2 m out of it in 0.5 s."""
    system = pv.ParticleSystem(dim=dim)
    x = np.zeros((2, dim))
    x[1, 0] = 0.2
    v = np.zeros((2, dim))
    v[:, 0] = 4.0
    v[:, 1] = 1.0
    system.add_particles(x, v)
    return pv.Simulation(system, "symplectic_euler", 1e-3, name="thrown")


def all_positions(path) -> tuple[pv.record.base.SceneInfo, np.ndarray]:
    scene, frames = load_recording(path)
    return scene, np.concatenate([f.positions for f in frames])


def inside(bounds: np.ndarray, p: np.ndarray) -> bool:
    d = p.shape[1]
    return bool(np.all(p >= bounds[0, :d] - 1e-6) and np.all(p <= bounds[1, :d] + 1e-6))


# 2-D slow: its compiled variants are this test's alone (~6 s cold)
@pytest.mark.parametrize("dim", slow_except([3], [2, 3]))
def test_a_run_that_leaves_its_first_frame_opens_framed_on_the_whole_run(tmp_path, dim):
    rrd, mcap = tmp_path / "t.rrd", tmp_path / "t.mcap"
    sim = thrown(dim)
    sim.run(steps=500, every=10, sinks=[RerunSink(rrd), McapSink(mcap)])
    scene, p = all_positions(rrd)
    assert np.ptp(p[:, 0]) > 1.9  # they did fly
    assert not outside_opening_view(rrd, p, dim).any()
    # the blueprint written at open (the file's first activation) frames only the start: the test can fail
    acts = activations(rrd)
    assert len(acts) == 2 and acts[-1][1], "a second blueprint, made active, at close"
    from rerun.chunk import RrdReader

    (first,) = [b for b in RrdReader(str(rrd)).blueprints() if b.recording_id == acts[0][0]]
    cols = blueprint_columns(rrd, first)
    if dim == 3:
        (eye,) = [v for k, v in cols.items() if k.endswith("/EyeControls3D")]
        target = np.ravel(eye["EyeControls3D:look_target"])
        assert target[0] < 0.5, "the opening blueprint looked at the start"
    # the scene read back from either file says where the run went
    assert inside(scene.bounds, p)
    mscene, mp = all_positions(mcap)
    assert inside(mscene.bounds, mp) and mscene.bounds[1, 0] >= p[:, 0].max() - 1e-6


def test_a_run_that_stays_in_its_frame_keeps_one_blueprint(tmp_path):
    path = tmp_path / "p.rrd"
    scenes.load_scene("pendulum").build(seed=0).run(steps=40, every=20, sinks=[RerunSink(path)])
    assert len(activations(path)) == 1
    _scene, p = all_positions(path)
    assert not outside_opening_view(path, p, 2).any()


def viser_hidden(viewer, p: np.ndarray) -> np.ndarray:
    """Mask of the points the replay's initial camera does not show in the canvas left of the panel
    (viser: 75° vertical field of view; a 1280 x 800 page, the panel over its right PANEL_FRACTION)."""
    from particleviz.record._viser_scene import PANEL_FRACTION

    cam = viewer.server.initial_camera
    pos, target, up = (np.asarray(v, dtype=float) for v in (cam.position, cam.look_at, cam.up))
    fwd = (target - pos) / np.linalg.norm(target - pos)
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    upv = np.cross(right, fwd)
    p3 = np.zeros((len(p), 3))
    p3[:, : p.shape[1]] = p
    rel = p3 - pos
    depth = rel @ fwd
    tan_v = math.tan(math.radians(37.5))
    tan_h = 1.6 * tan_v
    x, y = (rel @ right) / depth, (rel @ upv) / depth
    return (depth <= 0) | (np.abs(y) > tan_v) | (x < -tan_h) | (x > tan_h * (1 - 2 * PANEL_FRACTION))


@pytest.mark.parametrize("suffix", [".rrd", ".mcap"])
def test_the_replay_camera_frames_the_whole_run(tmp_path, suffix):
    from _viser_helpers import free_port

    from particleviz.viewer import serve_recording

    path = tmp_path / f"t{suffix}"
    thrown(3).run(steps=500, every=50, sinks=[RerunSink(path) if suffix == ".rrd" else McapSink(path)])
    _scene, p = all_positions(path)
    viewer = serve_recording(path, "127.0.0.1", free_port(), autoplay=False, open_message=False)
    try:
        assert not viser_hidden(viewer, p).any()
        assert viser_hidden(viewer, p + np.array([30.0, 0.0, 0.0])).all()  # the check can fail
    finally:
        viewer.stop()


@pytest.mark.slow
@pytest.mark.parametrize("name", list(scenes.SCENES))
def test_every_scene_opens_framed_on_its_whole_default_run(tmp_path, name):
    """Each built-in scene over its default length (small particle counts): every recorded position lies
    in the view Rerun opens with."""
    module = scenes.load_scene(name)
    sim = module.build(seed=0, **SMALL.get(name, {}))
    path = tmp_path / f"{name}.rrd"
    sim.run(steps=module.DEFAULT_STEPS, every=module.DEFAULT_EVERY, sinks=[RerunSink(path)])
    scene, p = all_positions(path)
    hidden = outside_opening_view(path, p, scene.dim)
    assert not hidden.any(), f"{name}: {hidden.sum()} of {len(p)} recorded positions outside the view"
