"""The "Extending particleviz" page's examples (docs/extending.md) run as written: a force, a collider, an
integrator and a sink, each one class, and a scene that is one file dropped into particleviz/scenes/."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np

import particleviz
from particleviz.record import load_recording

ROOT = Path(__file__).resolve().parent.parent
PAGE = ROOT / "docs" / "extending.md"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)\n```", PAGE.read_text(), re.S)


def test_the_section_has_the_five_kinds_of_extension():
    blocks = _blocks()
    assert len(blocks) == 6  # force, collider, integrator, sink, all together, scene
    assert "class Wind(pv.Force)" in blocks[0] and "class Ceiling(pv.Collider)" in blocks[1]
    assert "@register" in blocks[2] and "class CentroidCSV(Sink)" in blocks[3]
    assert "DESCRIPTION" in blocks[5] and "def build(" in blocks[5]


def test_force_collider_integrator_and_sink_run_together(tmp_path):
    blocks = _blocks()
    # in a fresh process: registering "heun" must not leak into this test session's INTEGRATORS
    check = '''
import csv
rows = list(csv.DictReader(open("centroid.csv")))
assert len(rows) == 101 == summary.frames, len(rows)
assert system.positions[:, 2].max() <= 2.0 + 1e-12           # the ceiling holds
assert float(rows[-1]["x"]) > float(rows[0]["x"]) + 0.05      # the wind pushed the cloud along +x
assert "heun" in pv.INTEGRATORS and pv.make_integrator("heun").order == 2

# Heun is second order: halving dt divides the error of a free fall with wind by ~4
def error(dt):
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.zeros((1, 3)), velocities=np.array([[0.0, 0.0, 1.0]]))
    s.add_force(Wind((2.0, 0.0, 0.0), k=1.0))
    pv.Simulation(s, "heun", dt=dt).run(duration=1.0)
    exact = 2.0 * (1.0 - (1.0 - np.exp(-1.0)))  # x(t) = w (t - (1 - e^-t)) for k/m = 1
    return abs(s.positions[0, 0] - exact)
ratio = error(0.02) / error(0.01)
assert 3.6 < ratio < 4.4, ratio
print("ok", ratio)
'''
    script = tmp_path / "extending.py"
    script.write_text("\n\n".join(blocks[:5]) + "\n" + check)
    r = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert "ok" in r.stdout


def test_a_scene_is_one_file(tmp_path):
    scene_file = Path(particleviz.__file__).parent / "scenes" / "drizzle.py"
    assert not scene_file.exists()
    scene_file.write_text(_blocks()[5] + "\n")
    try:
        cli = [sys.executable, "-m", "particleviz"]
        listed = subprocess.run([*cli, "list"], capture_output=True, text=True, timeout=120)
        assert listed.returncode == 0 and re.search(r"^drizzle\s+a drizzle", listed.stdout, re.M), listed
        (tmp_path / "recordings").mkdir()
        demo = subprocess.run([sys.executable, str(ROOT / "demos" / "launch.py"), "drizzle", "--steps", "20"],
                              cwd=tmp_path, capture_output=True, text=True, timeout=300)
        assert demo.returncode == 0, demo.stderr
        scene, frames = load_recording(tmp_path / "recordings" / "drizzle.rrd")
        assert scene.name == "drizzle" and [f.step for f in frames] == list(range(21))
        review = subprocess.run([*cli, "record-review", "drizzle", "--out", str(tmp_path / "review")],
                                capture_output=True, text=True, timeout=300)
        assert review.returncode == 0, review.stderr
        scene, frames = load_recording(tmp_path / "review" / "drizzle.rrd")
        assert [f.step for f in frames] == list(range(0, 301, 10))
        assert np.all(frames[-1].positions[:, 2] >= -1e-6)
    finally:
        scene_file.unlink()


def test_a_collider_of_an_unknown_kind_is_simulated_and_skipped_with_one_warning_by_every_sink(tmp_path):
    import warnings

    import particleviz as pv
    from particleviz.record import McapSink, RerunSink
    from particleviz.record.base import ColliderInfo, drawable_colliders

    class Funnel(pv.Plane):
        def info(self) -> ColliderInfo:
            return ColliderInfo("funnel", {"apex": [0.0, 0.0, 0.0]})

    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.array([[0.0, 0.0, 1.0]]))
    s.add_force(pv.Gravity())
    s.add_collider(Funnel())
    s.add_collider(pv.Sphere((3.0, 0.0, 0.0), 0.5))
    sinks = [RerunSink(tmp_path / "f.rrd"), McapSink(tmp_path / "f.mcap")]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pv.Simulation(s, "symplectic_euler", dt=1e-3).run(steps=600, every=100, sinks=sinks)
        drawable = drawable_colliders(pv.Simulation(s, "rk4").scene_info().colliders, "viser")
    assert s.positions[0, 2] >= 0.0  # the funnel (a plane underneath) still holds the particle
    mine = [str(w.message) for w in caught if "funnel" in str(w.message)]
    assert len(mine) == 3 and {m.split(":")[0] for m in mine} == {"RerunSink", "McapSink", "viser"}, mine
    assert [i for i, _ in drawable] == [1]  # the sphere is still drawn
    for name in ("f.rrd", "f.mcap"):
        scene, frames = load_recording(tmp_path / name)
        assert len(frames) == 7 and [c.kind for c in scene.colliders] == ["funnel", "sphere"]
