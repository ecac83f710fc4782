"""Issue 11 on the command line, each case a real ``particleviz`` process: outputs that would destroy an
input or each other, bad hosts, a full disk (a file-size limit set in the child), errors in the user's
scene code, and ``view`` of a cut-short file. (SIGHUP is in ``test_cli.py``'s interrupt test.)"""

from __future__ import annotations

import os
import re
import resource
import signal
import subprocess
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from _viser_helpers import free_port
from test_cli import CONSOLE, assert_one_line_error, cli_in_process, run_cli

from particleviz.record import load_recording

pytestmark = pytest.mark.timeout(90)

SCENE = '''\
import numpy as np
import particleviz as pv

DESCRIPTION = "four particles falling"
DEFAULT_STEPS = 30


def build(seed=0, dt=None, integrator=None):
    s = pv.ParticleSystem(dim=3)
    s.add_particles(np.c_[np.arange(4.0), np.zeros(4), np.ones(4)])
    s.add_force(pv.Gravity())
    {extra}
    return pv.Simulation(s, integrator or "symplectic_euler", dt or 0.01, name="fall")
'''


def scene_file(tmp_path: Path, extra: str = "", name: str = "my.py") -> Path:
    p = tmp_path / name
    p.write_text(SCENE.replace("{extra}", extra))
    return p


# -- 2. outputs ----------------------------------------------------------------------------------------


def test_the_scene_file_is_never_overwritten(tmp_path):
    scene = scene_file(tmp_path)
    text = scene.read_text()
    for flag in ("--rrd", "--mcap"):
        r = cli_in_process("run", str(scene), flag, str(scene), cwd=tmp_path)
        assert r.returncode == 2
        assert_one_line_error(r.stderr, flag, "is the scene file", "my.py")
    r = cli_in_process("run", "my.py", "--rrd", "./my.py", cwd=tmp_path)  # spelled differently: the same file
    assert r.returncode == 2 and "is the scene file" in r.stderr
    assert scene.read_text() == text


@pytest.mark.parametrize("rrd, mcap", [("same.out", "same.out"), ("dup.rrd", "./dup.rrd"),
                                       ("dup.rrd", "sub/../dup.rrd")])
def test_two_outputs_on_one_file_are_refused(tmp_path, rrd, mcap):
    (tmp_path / "sub").mkdir()
    r = cli_in_process("run", "rope", "--steps", "5", "--rrd", rrd, "--mcap", mcap, cwd=tmp_path)
    assert r.returncode == 2
    assert_one_line_error(r.stderr, "--mcap", "--rrd", "same file")
    assert not list(tmp_path.glob("*.out")) and not list(tmp_path.glob("*.rrd"))  # nothing written


@pytest.mark.slow  # ~6 s of real processes; test_view_refuses_a_file_that_is_not_a_recording stays
def test_a_file_that_is_not_a_recording_needs_force(tmp_path):
    scene = str(scene_file(tmp_path))
    notes = tmp_path / "notes.rrd"
    notes.write_text("my notes, not a recording\n")
    r = cli_in_process("run", scene, "--steps", "5", "--rrd", str(notes), cwd=tmp_path)
    assert r.returncode == 2
    assert_one_line_error(r.stderr, "refusing to overwrite", "notes.rrd", "--force")
    assert notes.read_text() == "my notes, not a recording\n"
    r = cli_in_process("run", scene, "--steps", "5", "--rrd", str(notes), "--force", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert len(load_recording(notes)[1]) == 6
    r = cli_in_process("run", scene, "--steps", "5", "--rrd", str(notes), cwd=tmp_path)  # now a recording
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("args, needle", [
    (["--rrd", ""], "--rrd: the output path is empty"),
    (["--mcap", " "], "--mcap: the output path is empty"),
    (["--seed", "-1"], "--seed: a seed must be >= 0, got -1"),
    (["--threads", "99"], "--threads: threads must be 1.."),
    (["--serve", "--host", "8.8.8.8"], "--host: host '8.8.8.8': 8.8.8.8 is not an address of this machine"),
    (["--serve", "--host", "999.1.1.1"], "--host: host '999.1.1.1': not a valid IPv4 address"),
])
def test_bad_arguments_fail_at_once_in_one_line(tmp_path, args, needle):
    t0 = time.monotonic()
    r = run_cli("run", "rope", "--steps", "5", *args, cwd=tmp_path, timeout=20)
    assert r.returncode == 2
    assert_one_line_error(r.stderr, needle)
    assert time.monotonic() - t0 < 10
    assert not (tmp_path / "recordings").exists()


# -- 4. disk full --------------------------------------------------------------------------------------


def _file_size_limit(limit: int):
    def apply() -> None:  # in the child: a write past the limit fails with EFBIG instead of killing
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


@pytest.mark.parametrize("scene, limit, outputs", [
    ("fountain", 300_000, ("mcap", "rrd")),  # MCAP by the streaming writer; the .rrd through its pipe
    ("cloth", 1_500_000, ("mcap",)),  # springs: lz4 chunks by the Foxglove SDK
])
def test_a_full_disk_stops_the_run_in_one_line_and_keeps_the_frames(tmp_path, scene, limit, outputs):
    files = {kind: tmp_path / f"out.{kind}" for kind in outputs}
    args = [a for kind, p in files.items() for a in (f"--{kind}", str(p))]
    r = subprocess.run([CONSOLE, "run", scene, "--steps", "20000", "--every", "2", "--flush-seconds", "0.2",
                        "--no-progress", *args], cwd=tmp_path, capture_output=True, text=True, timeout=80,
                       preexec_fn=_file_size_limit(limit))
    assert r.returncode == 1, r.stderr
    line = assert_one_line_error(r.stderr, "no space left on device", "the run stopped at step")
    assert any(str(p) in line.split(": no space")[0] for p in files.values()), line  # names the file
    stopped = int(re.search(r"stopped at step (\d+)", line).group(1))
    assert stopped < 20000
    incomplete = 0
    for p in files.values():
        assert p.stat().st_size <= limit
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            rec = load_recording(p)  # the library's own reader
        # the file that failed has no summary and says so; another output closed cleanly
        assert rec.complete == (not caught), (p, rec.problem)
        incomplete += not rec.complete
        steps = [f.step for f in rec.frames]
        assert len(steps) >= 5, (p, steps)
        assert steps == list(range(0, 2 * len(steps), 2)), steps  # every frame from 0 on, no gap
        assert steps[-1] <= stopped
        assert all(np.isfinite(f.positions).all() for f in rec.frames)
    assert incomplete >= 1


# -- 6. errors in user code ----------------------------------------------------------------------------


def test_an_error_in_build_shows_the_users_traceback(tmp_path):
    scene = scene_file(tmp_path, extra='count = int("twelve")  # the user\'s bug', name="bad.py")
    r = cli_in_process("run", str(scene), "--rrd", "x.rrd", cwd=tmp_path)
    assert r.returncode == 1
    assert "Traceback" in r.stderr and 'bad.py", line 12, in build' in r.stderr
    assert "count = int(\"twelve\")" in r.stderr
    assert "particleviz/cli/" not in r.stderr  # only the user's frames
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("particleviz: error: scene bad: build() raised ValueError: invalid literal"), last
    assert not (tmp_path / "x.rrd").exists()
    r = subprocess.run([CONSOLE, "run", str(scene)], cwd=tmp_path, capture_output=True, text=True,
                       timeout=60, env={**os.environ, "PARTICLEVIZ_DEBUG": "1"})
    assert r.returncode == 1 and "particleviz/cli/" in r.stderr  # the whole traceback


def test_an_error_in_a_force_field_names_the_step_and_what_was_recorded(tmp_path):
    extra = ('def field(x, v, t):\n'
             '        if t > 0.185:\n'
             '            raise KeyError("wind speed")  # the user\'s bug, at step 20\n'
             '        return np.zeros_like(x)\n'
             '    s.add_force(pv.ForceField(field))')
    scene = scene_file(tmp_path, extra=extra, name="windy.py")
    r = cli_in_process("run", str(scene), "--steps", "50", "--rrd", "w.rrd", cwd=tmp_path)
    assert r.returncode == 1
    assert 'windy.py", line 14, in field' in r.stderr and "KeyError: 'wind speed'" in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert re.search(r"KeyError at step 20 \(t = 0\.19 s\).*recordings closed: 20 frames \(steps 0\.\.19\)"
                     r" to w\.rrd", last), last
    rec = load_recording(tmp_path / "w.rrd")
    assert rec.complete and [f.step for f in rec.frames] == list(range(20))


# -- 5. view of a damaged file -------------------------------------------------------------------------


@pytest.mark.slow  # a rain run of 1.2 MB frames and a viewer process (~22 s)
def test_view_says_a_file_is_incomplete(tmp_path):
    # rain of 10^5 drops: 1.2 MB frames, so the file has several chunks
    r = run_cli("run", "rain", "--set", "count=100000", "--steps", "30", "--every", "3", "--mcap", "r.mcap",
                cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = (tmp_path / "r.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(0.75 * len(data))])
    port = free_port()
    p = subprocess.Popen([CONSOLE, "view", str(cut), "--port", str(port)], cwd=tmp_path, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
    try:
        first = p.stderr.readline()  # printed before the page is served
    finally:
        p.send_signal(signal.SIGINT)
        try:
            p.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
    assert first.startswith("particleviz: warning:") and "cut.mcap" in first and "incomplete" in first, first
    assert re.search(r"read the intact part: \d+ frames, steps 0\.\.", first), first


def test_view_refuses_a_file_that_is_not_a_recording(tmp_path):
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"\x00" * 100)
    r = run_cli("view", str(junk), cwd=tmp_path, timeout=20)
    assert r.returncode == 2
    assert_one_line_error(r.stderr, "is not a recording")
