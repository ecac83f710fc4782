"""A scene file dropped into particleviz/scenes/ is a built-in scene everywhere, with no other edit:
``particleviz list``, the energy audit (by the ``ENERGY`` it declares), the review set and the
screenshots take their scenes from the discovery, not from a list of names."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

import particleviz
from particleviz import scenes

pytestmark = pytest.mark.timeout(240)

NAME = "zz_dropped_in_test_scene"

SCENE = f'''"""A handful of damped drops onto the ground (written by tests/test_scene_discovery.py)."""

import particleviz as pv
from particleviz.scenes.rain import make_rain

DESCRIPTION = "a handful of drops onto the ground, dropped in by a test"
DEFAULT_STEPS = 300
ENERGY = "passive"
ENERGY_QUICK = {{"count": 50}}
REVIEW = {{"every": 10}}


def build(seed=0, dt=None, integrator=None, count: int = 200) -> pv.Simulation:
    return pv.Simulation(make_rain(count, seed), integrator or "symplectic_euler", dt or 1e-3, name="{NAME}")
'''

CHECK = f'''
import json, sys
from pathlib import Path
from particleviz import review
from particleviz.bench import energy
from particleviz.shots.__main__ import scenes_to_shoot

name, out = "{NAME}", Path(sys.argv[1])
passive, conservative = energy.audit_scenes(quick=True)
trace = next(t for t in passive if t.name == name)
code = review.main(["--out", str(out), name])  # record-review NAME (with no names: every one of REVIEW)
print(json.dumps({{
    "audited": energy.audited_scenes().get(name), "rise": trace.rise, "bound": energy.RISE_BOUND,
    "review": list(review.REVIEW), "review_code": code, "shots": scenes_to_shoot([]),
    "files": sorted(p.name for p in out.iterdir()),
}}))
'''


@pytest.fixture
def dropped_scene():
    """``NAME.py`` written into the installed particleviz/scenes/ for one test, removed afterwards
    (also when the test fails). Only subprocesses see it: this session discovered its scenes earlier."""
    folder = Path(particleviz.__file__).parent / "scenes"
    path = folder / f"{NAME}.py"
    assert not path.exists(), f"{path} left over from an interrupted run: remove it"
    try:
        path.write_text(SCENE)
        yield NAME
    finally:
        path.unlink(missing_ok=True)
        for cached in (folder / "__pycache__").glob(f"{NAME}.*.pyc"):
            cached.unlink(missing_ok=True)


def test_a_dropped_in_scene_is_listed_audited_reviewed_and_screenshotted(dropped_scene, tmp_path):
    # this session discovered its scenes before the file was written; the subprocesses see it too
    every = sorted({*scenes.SCENES, dropped_scene})
    listed = subprocess.run([sys.executable, "-m", "particleviz", "list"], capture_output=True, text=True,
                            timeout=120)
    assert listed.returncode == 0, listed.stderr
    names = [line.split()[0] for line in listed.stdout.splitlines() if line.strip()]
    assert names == every, names  # every built-in one, and the new one
    assert re.search(rf"^{dropped_scene}\s+a handful of drops", listed.stdout, re.M)

    script = tmp_path / "check.py"
    script.write_text(CHECK)
    out = tmp_path / "review"
    r = subprocess.run([sys.executable, str(script), str(out)], capture_output=True, text=True, timeout=200)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["audited"] == "passive" and got["rise"] <= got["bound"], got  # audited by its declaration
    assert got["review"] == got["shots"] == every, got
    assert got["review_code"] == 0 and got["files"] == [f"{dropped_scene}.rrd"], got
