"""The README's API tour runs as written and does what it says."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from particleviz.record import load_recording

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_opens_with_the_two_command_lines():
    text = README.read_text()
    block = re.match(r"```sh\n(.*?)\n```", text, re.S)
    assert block, "README must open with a fenced shell block"
    lines = block.group(1).splitlines()
    assert len(lines) == 2
    assert "demos/" in lines[0] and "pytest" in lines[1]
    ci = (README.parent / ".ci" / "run").read_text()
    assert lines[1] in ci.splitlines()  # CI calls exactly the README's test command


def test_readme_api_tour_runs(tmp_path, monkeypatch):
    code = re.search(r"```python\n(.*?)\n```", README.read_text(), re.S).group(1)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "recordings").mkdir()
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    system, summary = namespace["system"], namespace["summary"]
    assert summary.steps == 3000 and abs(system.time - 3.0) < 1e-12
    assert np.all(system.positions[:, 2] >= -1e-9)  # the ground plane holds
    assert np.array_equal(system.positions[0], [0.0, 0.0, 2.0])  # the pinned end never moved
    for name in ("rope.rrd", "rope.mcap"):
        scene, frames = load_recording(tmp_path / "recordings" / name)
        assert len(frames) == 601 and frames[-1].step == 3000
        np.testing.assert_allclose(frames[-1].positions, system.positions, atol=1e-5)  # float32 on disk
