"""The ``particleviz`` command end to end: list, run, view, serve, errors, user scenes, crash safety.

Runs that only check what a command writes and prints call the CLI's entry point, ``cli.main``, in this
process (:func:`cli_in_process`: no interpreter start and no second load of the compiled kernels), as
the argument-error cases do; whatever needs a process of its own (signals, exit codes of the console
script, a terminal, a live server) runs the installed console script or ``python -m particleviz``.
Servers bind 127.0.0.1 only.
"""

from __future__ import annotations

import os
import pty
import queue
import re
import select
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from _viser_helpers import ViserClient, fetch, free_port

from particleviz import cli, scenes
from particleviz.record import load_recording
from particleviz.record.readers import mcap_records


def rrd_finalised(path: Path) -> bool:
    """True when the .rrd ends with its footer/manifest (written by a clean close), False when cut short."""
    import warnings

    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            RrdReader(str(path)).store()
        except Exception:  # noqa: BLE001 - rerun raises its own error types
            return False
    return True

pytestmark = pytest.mark.timeout(90)

BIN = Path(sys.executable).parent
CONSOLE = shutil.which("particleviz", path=str(BIN)) or str(BIN / "particleviz")
URL = re.compile(r"http://127\.0\.0\.1:(\d+)")

STIFF_SCENE = '''\
"""A stiff spring under explicit Euler with a large step: the state overflows within ~150 steps."""
import particleviz as pv

DESCRIPTION = "stiff spring, explicit Euler: unstable on purpose"
DEFAULT_STEPS = 1000
DEFAULT_EVERY = 1


def build(seed=0, dt=None, integrator=None):
    system = pv.ParticleSystem(dim=3)
    system.add_particles([[0.0, 0.0, 1.0], [1.2, 0.0, 1.0]], masses=1.0)
    system.add_force(pv.DampedSprings([[0, 1]], stiffness=1e6, damping=0.0, rest_lengths=1.0))
    return pv.Simulation(system, integrator or "euler", dt or 0.01, name="stiff")
'''

BALL_SCENE = '''\
"""A user's own 2-D scene: a row of balls dropped onto a floor."""
import numpy as np
import particleviz as pv

DESCRIPTION = "balls bouncing on a floor (user scene)"
DEFAULT_STEPS = 40
DEFAULT_EVERY = 4


def build(seed=0, dt=None, integrator=None):
    rng = np.random.default_rng(seed)
    system = pv.ParticleSystem(dim=2)
    system.add_particles(np.c_[np.linspace(-1, 1, 12), 1.0 + rng.uniform(0, 0.5, 12)])
    system.add_force(pv.Gravity((0.0, -9.81)))
    system.add_collider(pv.Plane(point=(0, 0), normal=(0, 1), restitution=0.8))
    sim = pv.Simulation(system, integrator or "symplectic_euler", dt or 1e-2, name="balls")
    sim.radius = 0.05
    return sim
'''


# -- helpers ------------------------------------------------------------------------------------------


def run_cli(*args: str, cwd: Path | None = None, timeout: float = 60.0, module: bool = False):
    cmd = [sys.executable, "-m", "particleviz", *args] if module else [CONSOLE, *args]
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)


def cli_in_process(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """``particleviz *args`` through ``cli.main`` in this process, in ``cwd``: the exit status and what
    it printed, as :func:`run_cli` returns them (warnings go to pytest, not to ``stderr``)."""
    import contextlib
    import io

    import numba

    out, err, here, threads = io.StringIO(), io.StringIO(), os.getcwd(), numba.get_num_threads()
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = cli.main(list(args))
    finally:
        os.chdir(here)
        numba.set_num_threads(threads)  # a run sets the kernels' thread count
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())


def assert_one_line_error(stderr: str, *needles: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, f"expected one stderr line, got:\n{stderr}"
    assert "Traceback" not in stderr
    line = lines[0]
    assert line.startswith("particleviz: "), line
    for n in needles:
        assert n in line, f"{n!r} not in {line!r}"
    return line


def _default_signals() -> None:
    """In the child: SIGINT back to its default. A shell that starts a job in the background without job
    control (as a CI runner may) passes SIGINT on ignored, and Python then never turns it into
    KeyboardInterrupt, so the Ctrl-C the tests send would be lost."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Live:
    """A running ``particleviz`` subprocess whose stdout lines are collected by a thread."""

    def __init__(self, *args: str, cwd: Path | None = None) -> None:
        self.proc = subprocess.Popen(
            [CONSOLE, *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            stdin=subprocess.DEVNULL, preexec_fn=_default_signals,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line)

    def wait_line(self, pattern: str, timeout: float = 30.0) -> re.Match:
        deadline = time.monotonic() + timeout
        for line in self.seen:
            if m := re.search(pattern, line):
                return m
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    break
                continue
            self.seen.append(line)
            if m := re.search(pattern, line):
                return m
        raise AssertionError(f"no line matching {pattern!r}; stdout so far: {self.seen}; "
                             f"exit {self.proc.poll()}")

    def stop(self, sig: int = signal.SIGINT, timeout: float = 30.0) -> tuple[int, str]:
        self.proc.send_signal(sig)
        try:
            _out, err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise
        return self.proc.returncode, err

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)


@pytest.fixture
def live():
    made: list[Live] = []

    def make(*args: str, cwd: Path | None = None) -> Live:
        p = Live(*args, cwd=cwd)
        made.append(p)
        return p

    yield make
    for p in made:
        p.kill()


def wait_for_frames(path: Path, count: int, timeout: float = 30.0) -> int:
    """Poll a recording being written until the reader salvages at least ``count`` frames."""
    deadline = time.monotonic() + timeout
    got = 0
    while time.monotonic() < deadline:
        if path.exists() and path.stat().st_size > 0:
            try:
                got = len(load_recording(path)[1])
            except Exception:  # noqa: BLE001 - the writer may not have written a header yet
                got = 0
            if got >= count:
                return got
        time.sleep(0.1)
    raise AssertionError(f"{path}: only {got} frames after {timeout} s")


def assert_consecutive(frames, every: int) -> None:
    assert [f.step for f in frames] == list(range(0, every * len(frames), every))
    assert all(np.isfinite(f.positions).all() for f in frames)


def check_served(port: int, frame_slider: int | None = None) -> None:
    """The page loads over HTTP and the websocket delivers the particles (and the replay slider)."""
    status, body = fetch(f"http://127.0.0.1:{port}/")
    assert status == 200 and "<html" in body.lower()
    client = ViserClient(port)
    try:
        client.receive_until(lambda m: m["type"] == "PointCloudMessage" and m["name"] == "/particles")

        def particles(m) -> bool:  # the cloud, or a later in-place update (a replay plays on its own)
            if m.get("name") != "/particles":
                return False
            if m["type"] == "PointCloudMessage":
                return m["props"]["points"].size > 0
            return m["type"] == "SceneNodeUpdateMessage" and np.size(m["updates"].get("points", ())) > 0

        client.receive_until(particles, timeout=10.0)
        if frame_slider is not None:
            slider = client.receive_until(
                lambda m: m["type"] == "GuiSliderMessage" and m["props"]["label"] == "Frame"
            )
            assert slider["props"]["max"] == frame_slider
    finally:
        client.close()


# -- list, entry points, progress -----------------------------------------------------------------------


def test_list_console_script_and_module():
    a = run_cli("list")
    b = run_cli("list", module=True)
    assert a.returncode == b.returncode == 0 and a.stderr == "" and a.stdout == b.stdout
    lines = a.stdout.splitlines()
    assert [line.split()[0] for line in lines] == list(scenes.SCENES)
    for line in lines:
        name, description = line.split(None, 1)
        assert len(description) > 20 and description == scenes.load_scene(name).DESCRIPTION


def test_help_exits_zero():
    r = run_cli("run", "--help")
    assert r.returncode == 0 and "--steps" in r.stdout and "--keep-serving" in r.stdout


def test_progress_bar_on_a_terminal(tmp_path):
    master, slave = pty.openpty()
    proc = subprocess.Popen([CONSOLE, "run", "worm", "--steps", "3000", "--rrd", str(tmp_path / "w.rrd")],
                            stdout=subprocess.PIPE, stderr=slave, text=True)
    os.close(slave)
    err = b""
    while True:  # until the child closes the terminal (a cold run may compile for a minute in silence)
        ready, _, _ = select.select([master], [], [], 5)
        if not ready:
            if proc.poll() is not None:
                break
            continue
        try:
            chunk = os.read(master, 4096)
        except OSError:  # EIO: the child closed the terminal
            break
        if not chunk:
            break
        err += chunk
    os.close(master)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert b"3000/3000 steps" in err and b"steps/s" in err
    assert "done: 3000 steps" in out


# -- run --------------------------------------------------------------------------------------------------


def test_run_default_output_and_summary(tmp_path):
    r = cli_in_process("run", "worm", "--steps", "30", "--every", "5", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""  # no progress bar when stderr is not a terminal
    out = r.stdout
    assert re.search(r"done: 30 steps, 0\.03 s simulated in [\d.]+ s wall .*, 7 frames", out), out
    assert re.search(r"wrote recordings/worm\.rrd \([\d.]+ KB\)", out), out
    scene, frames = load_recording(tmp_path / "recordings" / "worm.rrd")
    assert scene.name == "worm" and len(scene.springs) > 0
    assert_consecutive(frames, 5)
    assert len(frames) == 7


def test_run_options_rrd_and_mcap(tmp_path):
    rrd, mcap = tmp_path / "out" / "f.rrd", tmp_path / "out" / "f.mcap"  # out/ is created
    r = cli_in_process("run", "fountain", "--duration", "0.1", "--dt", "0.005", "--integrator", "rk4",
                       "--seed", "3", "--every", "2", "--rrd", str(rrd), "--mcap", str(mcap))
    assert r.returncode == 0, r.stderr
    assert "integrator rk4, dt 0.005 s, 0.1 s" in r.stdout
    assert f"wrote {rrd} (" in r.stdout and f"wrote {mcap} (" in r.stdout
    (s1, f1), (s2, f2) = load_recording(rrd), load_recording(mcap)
    for scene, frames in ((s1, f1), (s2, f2)):
        assert scene.dt == 0.005 and scene.every == 2 and scene.extra["integrator"] == "rk4"
        assert_consecutive(frames, 2)
        assert len(frames) == 11 and abs(frames[-1].time - 0.1) < 1e-9
    for a, b in zip(f1, f2, strict=True):
        np.testing.assert_array_equal(a.positions, b.positions)
    # the seed reaches the scene: another seed, other particles
    r = cli_in_process("run", "fountain", "--steps", "20", "--dt", "0.005", "--seed", "4", "--rrd", str(rrd))
    assert r.returncode == 0, r.stderr
    other = load_recording(rrd)[1]
    assert other[-1].positions.shape == f1[10].positions.shape
    assert not np.array_equal(other[-1].positions, f1[10].positions)


def test_user_scene_file(tmp_path):
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "balls.py").write_text(BALL_SCENE)
    r = cli_in_process("run", "scenes/balls.py", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "balls: 12 particles" in r.stdout and "wrote recordings/balls.rrd" in r.stdout
    scene, frames = load_recording(tmp_path / "recordings" / "balls.rrd")
    assert scene.name == "balls" and scene.dim == 2 and scene.radius == 0.05
    assert_consecutive(frames, 4)  # the file's DEFAULT_STEPS / DEFAULT_EVERY
    assert len(frames) == 11 and frames[-1].positions.shape == (12, 2)
    assert frames[-1].positions[:, 1].min() >= -1e-9  # the floor collider is there


# a user's scene that leaves a file open: only the interpreter's exit flushes what it wrote
LOGGING_SCENE = BALL_SCENE.replace(
    'DESCRIPTION = "balls', 'LOG = open("scene.log", "w")  # never closed\nDESCRIPTION = "balls').replace(
    "    sim.radius = 0.05", "    LOG.write(f'built with seed {seed}\\n')\n    sim.radius = 0.05")


@pytest.mark.parametrize("module", [False, True])
def test_the_command_ends_with_its_status_and_whole_outputs(tmp_path, module):
    """The console script and ``python -m particleviz`` end the process right after the command
    (:func:`particleviz.cli.entry`): status, output and recording as with a normal exit. A user's scene
    file still gets the normal exit, so a file it left open is flushed."""
    r = run_cli("run", "rope", "--steps", "40", "--every", "10", "--rrd", "r.rrd", cwd=tmp_path,
                module=module)
    assert r.returncode == 0, r.stderr
    assert r.stdout.rstrip().endswith("KB)") and "done: 40 steps" in r.stdout
    assert len(load_recording(tmp_path / "r.rrd")[1]) == 5
    bad = run_cli("run", "no_such_scene", cwd=tmp_path, module=module)
    assert bad.returncode == 2 and "unknown scene" in bad.stderr
    (tmp_path / "noisy_scene.py").write_text(LOGGING_SCENE)
    r = run_cli("run", "noisy_scene.py", "--seed", "7", "--rrd", "l.rrd", cwd=tmp_path, module=module)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "scene.log").read_text() == "built with seed 7\n"


def run_stiff(tmp_path: Path, out: Path) -> tuple[int, str]:
    scene_file = tmp_path / "stiff.py"
    scene_file.write_text(STIFF_SCENE)
    r = cli_in_process("run", str(scene_file), f"--{out.suffix[1:]}", str(out))
    assert r.returncode == 1
    warning, *rest = r.stderr.strip().splitlines()
    # the step-size advisor saw it coming before the run started
    assert warning.startswith("particleviz: warning:") and "unstable" in warning, warning
    line = assert_one_line_error("\n".join(rest), "non-finite", str(out))
    m = re.search(r"at step (\d+) \(t = ([\d.e+-]+) s\)", line)
    assert m, line
    step, t = int(m.group(1)), float(m.group(2))
    assert 10 < step < 1000 and t == pytest.approx((step - 1) * 0.01, rel=1e-5)
    assert f"recorded {step} frames (steps 0..{step - 1})" in line
    return step, line


def test_stability_error_exits_with_step_and_keeps_frames(tmp_path):
    rrd = tmp_path / "stiff.rrd"
    step, _line = run_stiff(tmp_path, rrd)
    assert rrd_finalised(rrd)  # closed properly: the footer is there
    _scene, frames = load_recording(rrd)
    assert [f.step for f in frames] == list(range(step))  # every frame up to the failure
    np.testing.assert_allclose(frames[0].positions, [[0.0, 0.0, 1.0], [1.2, 0.0, 1.0]], rtol=1e-7)


def test_stability_error_mcap_is_readable(tmp_path):
    mcap = tmp_path / "stiff.mcap"
    step, _line = run_stiff(tmp_path, mcap)
    assert mcap_records(mcap)[1]  # closed properly: the summary is there
    _scene, frames = load_recording(mcap)
    assert [f.step for f in frames] == list(range(step))


# -- argument errors --------------------------------------------------------------------------------------


def _error_cases(tmp: Path) -> list[tuple[list[str], str]]:
    (tmp / "a_file").write_text("x")
    (tmp / "a_dir").mkdir()
    (tmp / "notes.txt").write_text("x")
    (tmp / "garbage.rrd").write_bytes(b"not a recording at all")
    (tmp / "broken.py").write_text("def build(:\n")
    (tmp / "nobuild.py").write_text("DESCRIPTION = 'nothing'\n")
    (tmp / "raises.py").write_text("raise RuntimeError('scene file exploded')\n")
    (tmp / "wrongtype.py").write_text("def build(seed=0, dt=None, integrator=None):\n    return 42\n")
    return [
        ([], "required"),
        (["frobnicate"], "invalid choice"),
        (["run"], "required"),
        (["run", "nope"], "unknown scene 'nope'"),
        (["run", "missing.py"], "scene file not found"),
        (["run", str(tmp / "broken.py")], "SyntaxError"),
        (["run", str(tmp / "nobuild.py")], "does not define build"),
        (["run", str(tmp / "raises.py")], "scene file exploded"),
        (["run", str(tmp / "wrongtype.py")], "must return a particleviz.Simulation"),
        (["run", "worm", "--steps", "0"], "--steps"),
        (["run", "worm", "--steps", "many"], "--steps"),
        (["run", "worm", "--steps", "5", "--duration", "1"], "not allowed"),
        (["run", "worm", "--duration", "inf"], "--duration"),
        (["run", "worm", "--dt", "-1"], "--dt"),
        (["run", "worm", "--every", "0"], "--every"),
        (["run", "worm", "--integrator", "leapfrog2000"], "unknown integrator"),
        (["run", "worm", "--port", "70000"], "port"),
        (["run", "worm", "--frobnicate"], "unrecognized"),
        (["run", "worm", "--keep-serving", "--rrd", str(tmp / "k.rrd")], "--keep-serving needs --serve"),
        (["run", "worm", "--rrd", str(tmp / "a_file" / "x.rrd")], "a_file is not a directory"),
        (["run", "worm", "--mcap", str(tmp / "a_file" / "sub" / "x.mcap")], "cannot create folder"),
        (["run", "worm", "--rrd", str(tmp / "a_dir")], "is a directory"),
        (["run", "worm", "--mcap", "/proc/nonexistent-pv/x.mcap"], "/proc/nonexistent-pv"),
        (["run", "worm", "--rrd", "/proc/version"], "not writable"),
        (["view"], "required"),
        (["view", str(tmp / "missing.rrd")], "recording not found"),
        (["view", str(tmp / "notes.txt")], "expected a .rrd or .mcap"),
        (["view", str(tmp / "garbage.rrd")], "is not a recording"),
        (["view", str(tmp / "x.rrd"), "--port", "0"], "--port"),
    ]


def test_argument_errors_are_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for argv, needle in _error_cases(tmp_path):
        code = cli.main(argv)
        captured = capsys.readouterr()
        assert code == 2, (argv, code, captured.err)
        assert_one_line_error(captured.err, needle)
        assert not (tmp_path / "recordings").exists(), argv  # a failing command leaves nothing behind
    assert {p.name for p in tmp_path.rglob("*.*")} == {"notes.txt", "garbage.rrd", "broken.py", "nobuild.py",
                                                      "raises.py", "wrongtype.py"}


@pytest.mark.parametrize(
    "args, needle",
    [
        (["run", "no-such-scene"], "unknown scene"),
        (["run", "worm", "--steps", "-3"], "--steps"),
        (["run", "worm", "--rrd", "/proc/nonexistent-pv/x.rrd"], "/proc/nonexistent-pv"),
        (["view", "nowhere.mcap"], "recording not found"),
    ],
)
def test_errors_in_a_real_process(tmp_path, args, needle):
    r = run_cli(*args, cwd=tmp_path)
    assert r.returncode == 2 and r.stdout == ""
    assert_one_line_error(r.stderr, needle)


# -- serve and view ---------------------------------------------------------------------------------------


def test_run_serve_keep_serving(tmp_path, live):
    rrd = tmp_path / "served.rrd"
    p = live("run", "cloth", "--steps", "10", "--serve", "--port", str(free_port()), "--keep-serving",
             "--rrd", str(rrd))
    port = int(p.wait_line(r"still serving " + URL.pattern).group(1))
    assert any("live view at" in line for line in p.seen)
    assert any("done: 10 steps" in line for line in p.seen)
    check_served(port)
    from particleviz.scenes import cloth

    # the file is complete while the page stays up: frame 0 and every DEFAULT_EVERY-th of the 10 steps
    assert len(load_recording(rrd)[1]) == 10 // cloth.DEFAULT_EVERY + 1
    code, err = p.stop(signal.SIGINT)
    assert code == 0 and "Traceback" not in err


def test_run_serve_without_keep_serving_exits(tmp_path):
    r = run_cli("run", "worm", "--steps", "20", "--serve", "--port", str(free_port()), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert URL.search(r.stdout) and "done: 20 steps" in r.stdout
    assert not (tmp_path / "recordings").exists()  # --serve alone records nothing


# .rrd slow (~10 s; the .rrd reader is tested in-process in test_record_rerun)
@pytest.mark.parametrize("suffix", [pytest.param(".rrd", marks=pytest.mark.slow), ".mcap"])
def test_view_replays_with_a_timeline(tmp_path, live, suffix):
    path = tmp_path / f"rope{suffix}"
    r = run_cli("run", "rope", "--steps", "30", "--every", "3", f"--{suffix[1:]}", str(path))
    assert r.returncode == 0, r.stderr
    p = live("view", str(path), "--port", str(free_port()))
    port = int(p.wait_line(r"replaying 11 frames of 'rope' at " + URL.pattern).group(1))
    check_served(port, frame_slider=10)
    code, err = p.stop(signal.SIGINT)
    assert code == 0 and "Traceback" not in err


# -- crash safety -----------------------------------------------------------------------------------------


# SIGINT in the default run; SIGTERM and SIGHUP take the same path and are slow (~4 s each)
@pytest.mark.parametrize("sig", [signal.SIGINT, pytest.param(signal.SIGTERM, marks=pytest.mark.slow),
                                 pytest.param(signal.SIGHUP, marks=pytest.mark.slow)])
def test_interrupted_run_closes_its_files(tmp_path, live, sig):
    rrd, mcap = tmp_path / "i.rrd", tmp_path / "i.mcap"
    p = live("run", "fountain", "--steps", "1000000", "--every", "3", "--flush-seconds", "0.2",
             "--rrd", str(rrd), "--mcap", str(mcap))
    wait_for_frames(rrd, 20)
    code, err = p.stop(sig)
    assert code == 128 + sig
    line = assert_one_line_error(err, "recordings closed", str(rrd), str(mcap))
    assert ("interrupted" if sig == signal.SIGINT else f"stopped by {signal.Signals(sig).name}") in line
    m = re.search(r"after (\d+) steps .*: (\d+) frames \(steps 0\.\.(\d+)\)", line)
    assert m, line
    steps, count, last = map(int, m.groups())
    assert last == 3 * (count - 1) and steps - 3 < last <= steps
    assert rrd_finalised(rrd), "the .rrd was not finalised"
    assert mcap_records(mcap)[1], "the .mcap has no summary"
    for path in (rrd, mcap):
        _scene, frames = load_recording(path)
        assert len(frames) == count  # every frame written before the interrupt survives
        assert_consecutive(frames, 3)


# ~15 s; the sink-level SIGKILL salvage (test_record_rerun, test_record_stream) and the interrupted
# CLI runs stay in the README's test line
@pytest.mark.slow
def test_sigkill_loses_at_most_the_unflushed_frames_and_view_opens_the_file(tmp_path, live):
    rrd, mcap = tmp_path / "k.rrd", tmp_path / "k.mcap"
    p = live("run", "fountain", "--steps", "1000000", "--every", "3", "--flush-seconds", "0.2",
             "--rrd", str(rrd), "--mcap", str(mcap))
    seen_rrd = wait_for_frames(rrd, 30)
    seen_mcap = wait_for_frames(mcap, 30)
    time.sleep(0.5)  # at least two more flush periods go by
    before = {rrd: len(load_recording(rrd)[1]), mcap: len(load_recording(mcap)[1])}
    p.proc.send_signal(signal.SIGKILL)
    p.proc.wait(timeout=10)
    assert p.proc.returncode == -signal.SIGKILL
    assert not rrd_finalised(rrd) and not mcap_records(mcap)[1]  # really cut short: no footer / summary
    counts = {}
    for path, seen in ((rrd, seen_rrd), (mcap, seen_mcap)):
        _scene, frames = load_recording(path)
        assert len(frames) >= before[path] > seen  # what was on disk survives, and the file kept growing
        assert_consecutive(frames, 3)
        counts[path] = len(frames)
    v = live("view", str(rrd), "--port", str(free_port()))
    port = int(v.wait_line(rf"replaying {counts[rrd]} frames of 'fountain' at " + URL.pattern).group(1))
    check_served(port, frame_slider=counts[rrd] - 1)
    code, err = v.stop(signal.SIGINT)
    assert code == 0 and "Traceback" not in err


def test_stop_request_unblocks_a_paused_live_view():
    """Ctrl-C while the browser has the run paused: the handler lets write() return, the next step stops."""
    from particleviz.record.base import Frame, SceneInfo
    from particleviz.record.viser_sink import ViserSink

    sink = ViserSink(port=free_port(), start_paused=True, open_message=False)
    sink.open(SceneInfo("t", 3))
    try:
        writer = threading.Thread(target=sink.write, args=(Frame(0, 0.0, np.zeros((3, 3))),), daemon=True)
        writer.start()
        writer.join(0.5)
        assert writer.is_alive() and sink.paused  # blocked: paused
        stop = cli.StopRequest(sink)
        stop.handle(signal.SIGINT, None)
        writer.join(2.0)
        assert not writer.is_alive() and not sink.paused
        with pytest.raises(KeyboardInterrupt):
            stop.check(None)
        with pytest.raises(KeyboardInterrupt):  # a second Ctrl-C does not wait for the step boundary
            stop.handle(signal.SIGINT, None)
    finally:
        sink.close()


def test_a_serve_only_run_says_nothing_was_recorded_to_a_file():
    """After a --serve run without --rrd/--mcap, an interrupt said "recordings closed: 4975 frames"
    though no file was written (issue 23, item 9): now it says no recording file took them."""
    from particleviz.cli.run import _Recorders
    from particleviz.record.base import Frame, SceneInfo

    served = _Recorders(files=[], viewer=object())  # type: ignore[arg-type]  (only its presence counts)
    served.tally.open(SceneInfo("s", 3))
    for k in range(3):
        served.tally.write(Frame(k, 0.0, np.zeros((1, 3))))
    assert served.written() == "no recording file (3 frames (steps 0..2) to the live view only)"
    recorded = _Recorders(files=[])
    assert recorded.written() == "no recording file (no frame)"
