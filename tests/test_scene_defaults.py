"""Scenes show what their description says at their default length, in recordings of proportionate size
(issue 23, item 4): the default rain lands, and no scene's default ``.rrd`` passes 50 MB.

Both run ``particleviz run SCENE`` with the scene's defaults and read the files back with the library's
reader.
"""

from __future__ import annotations

import numpy as np
import pytest

from particleviz import scenes
from particleviz.cli import main
from particleviz.record.readers import load_recording

#: the most a scene's default .rrd may weigh (Rerun's web viewer took ~50 s to load the old 116 MB rain)
MAX_DEFAULT_RRD = 50_000_000
#: a drop whose centre is this close to the ground (2.5 drop radii) has landed
ON_GROUND = 0.05


@pytest.mark.slow
def test_the_default_rain_has_landed_at_its_last_frame(tmp_path):
    rrd, mcap = tmp_path / "rain.rrd", tmp_path / "rain.mcap"
    assert main(["run", "rain", "--rrd", str(rrd), "--mcap", str(mcap), "--no-progress"]) == 0
    for path in (rrd, mcap):
        rec = load_recording(path)
        assert rec.complete
        last = rec.frames[-1]
        assert last.time == pytest.approx(scenes.load_scene("rain").DEFAULT_STEPS * 1e-3)
        z = last.positions[:, 2]
        assert len(z) == 10_000 and np.isfinite(z).all()
        landed = float(np.mean(z < ON_GROUND))
        assert landed >= 0.9, f"{path.name}: {landed:.1%} of the drops on the ground"
        first = rec.frames[0].positions[:, 2]
        assert np.mean(first < ON_GROUND) == 0.0  # they started in the air: the rain did fall
        assert path.stat().st_size <= MAX_DEFAULT_RRD


@pytest.mark.slow
@pytest.mark.parametrize("name", list(scenes.SCENES))
def test_every_scene_default_rrd_is_at_most_50_mb(tmp_path, name):
    path = tmp_path / f"{name}.rrd"
    assert main(["run", name, "--rrd", str(path), "--no-progress"]) == 0
    size = path.stat().st_size
    assert size <= MAX_DEFAULT_RRD, f"{name}: default .rrd is {size / 1e6:.1f} MB"
    rec = load_recording(path)
    module = scenes.load_scene(name)
    assert rec.complete and len(rec.frames) == module.DEFAULT_STEPS // module.DEFAULT_EVERY + 1


@pytest.mark.parametrize("name", list(scenes.SCENES))
def test_every_scene_says_what_it_shows_and_what_its_colours_mean(name):
    """The viewers' "about" panel shows the scene's description: every built-in scene gives its
    DESCRIPTION to the Simulation, and a scene that colours its particles names every colour."""
    module = scenes.load_scene(name)
    info = module.build(seed=0).scene_info()  # built, not run: cheap for every scene
    assert info.description == module.DESCRIPTION
    if info.colors is not None:
        named = {tuple(rgb) for _label, rgb in info.legend}
        used = {tuple(int(c) for c in rgb) for rgb in np.asarray(info.colors).reshape(-1, 3)}
        assert used <= named, f"{name}: colours {sorted(used - named)} are in no legend entry"
