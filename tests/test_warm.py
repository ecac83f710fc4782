"""``particleviz warm`` (issue 21): the kernels a scene's run uses are compiled once, visibly, into
numba's on-disk cache, so the scene's next run compiles nothing.

The truth is numba's own compile events in the later run (``particleviz run`` reports their time apart
from the run, from ``RunSummary.compile_time``), in a cache folder of the test's own that starts empty.
"""

from __future__ import annotations

import re

import pytest
from test_cli import assert_one_line_error, run_cli

from particleviz.cli import main


def test_an_unknown_scene_is_one_line(capsys):
    assert main(["warm", "rope", "nope"]) == 2
    assert_one_line_error(capsys.readouterr().err, "unknown scene 'nope'")


@pytest.mark.slow  # compiles the rope's kernels into an empty cache (~10-20 s)
@pytest.mark.timeout(600)
def test_after_warm_the_scene_runs_without_compiling(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    first = run_cli("warm", "rope", "--jobs", "1", timeout=500)
    assert first.returncode == 0, first.stderr
    line = re.search(r"\[1/1\] rope: ([0-9.]+) s, ([0-9.]+) s of it compiling", first.stdout)
    assert line and float(line.group(2)) > 0.5, first.stdout  # an empty cache: it compiled
    assert any((tmp_path / "cache").rglob("*.nbi")), "numba's index files are in the cache"
    run = run_cli("run", "rope", "--rrd", str(tmp_path / "rope.rrd"), "--no-progress", timeout=300)
    assert run.returncode == 0, run.stderr
    assert "compiling" not in run.stdout, run.stdout  # nothing left to compile
    again = run_cli("warm", "rope", "--jobs", "1", timeout=300)
    assert "[1/1] rope:" in again.stdout and "nothing left to compile" in again.stdout, again.stdout
