"""Issue 24, item 12: ``particleviz view`` holds a bounded amount of memory (a 1.1 GB MCAP took 3.6 GB).

A 48 MB MCAP (80 frames of 50 000 points; 96 MB as float64 positions) is read with an 8 MB bound in a
child process under ``tracemalloc``: the peak of traced memory stays far below the file's positions,
the frames kept fit the bound, and the command says it thinned them. An ``.rrd`` of the same frames is
decoded by rerun and pyarrow, whose memory ``tracemalloc`` does not see: there the child samples its
anonymous resident memory (``/proc/self/statm``: resident minus file-backed pages, so the file's
mapped pages do not count) while it reads.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import particleviz as pv
from particleviz.record import McapSink
from particleviz.record.base import Frame, SceneInfo

pytestmark = pytest.mark.timeout(120)

FRAMES, POINTS = 80, 50_000
BOUND_MB = 8.0
CHUNK_MB = 4.0  # McapSink's default chunk: the reader holds a chunk or two while it decodes one


def _write_big(sink) -> None:
    """FRAMES frames of POINTS random points, moved by 1 m a frame, into ``sink``."""
    sink.open(SceneInfo(name="big", dim=3))
    x = np.random.default_rng(0).random((POINTS, 3))
    for i in range(FRAMES):
        sink.write(Frame(step=i, time=i * 1e-3, positions=x + i, kinetic_energy=float(i),
                         potential_energy=0.0, step_seconds=0.0))
    sink.close()


@pytest.fixture(scope="module")
def big_mcap(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("big") / "big.mcap"
    _write_big(McapSink(path))
    return path


_CHILD = """
import json, sys, tracemalloc, warnings
import numpy as np
import mcap_protobuf.decoder, mcap.reader  # imported before the measurement
from particleviz.record import load_recording
bound = None if sys.argv[2] == "none" else int(float(sys.argv[2]) * 2**20)
tracemalloc.start()
rec = load_recording(sys.argv[1], max_bytes=bound)
_cur, peak = tracemalloc.get_traced_memory()
print(json.dumps({"peak": peak, "frames": [f.step for f in rec.frames], "stride": rec.stride,
                  "held": sum(f.positions.nbytes for f in rec.frames), "in_file": rec.frames_in_file,
                  "last": rec.frames[-1].positions[:2].tolist()}))
"""


@pytest.fixture(scope="module")
def big_rrd(tmp_path_factory) -> Path:
    from particleviz.record import RerunSink

    path = tmp_path_factory.mktemp("big") / "big.rrd"
    # chunks of 3 MB: a bounded read holds the bound plus about ten chunks being decoded (rerun's
    # reader, Arrow's copies), so the default 12 MB chunks would hide the thinning on a file this
    # small (measured: 121 MB peak against 214 MB unbounded; 31 MB with these chunks)
    _write_big(RerunSink(path, max_batch_bytes=3 << 20))
    return path


_RRD_CHILD = """
import json, os, sys, threading, time
import numpy as np, pyarrow, rerun.chunk  # imported before the measurement
from particleviz.record import load_recording
import particleviz.record._rrd_check
page = os.sysconf("SC_PAGE_SIZE")
def anon():
    with open("/proc/self/statm") as f:
        _size, resident, shared = map(int, f.read().split()[:3])
    return (resident - shared) * page
peak, done = [0], threading.Event()
def sample():
    while not done.is_set():
        peak[0] = max(peak[0], anon())
        time.sleep(0.001)
bound = None if sys.argv[2] == "none" else int(float(sys.argv[2]) * 2**20)
base = anon()
sampler = threading.Thread(target=sample)
sampler.start()
rec = load_recording(sys.argv[1], max_bytes=bound)
done.set()
sampler.join()
print(json.dumps({"peak": peak[0] - base, "frames": [f.step for f in rec.frames], "stride": rec.stride,
                  "held": sum(f.positions.nbytes for f in rec.frames), "in_file": rec.frames_in_file,
                  "last": rec.frames[-1].positions[:2].tolist()}))
"""


def _read_in_child(path: Path, bound_mb: float | None) -> dict:
    env = dict(os.environ, PYTHONPATH=str(Path(pv.__file__).parents[1]))
    bound = "none" if bound_mb is None else str(bound_mb)
    child = _RRD_CHILD if path.suffix == ".rrd" else _CHILD
    r = subprocess.run([sys.executable, "-c", child, str(path), bound],
                       capture_output=True, text=True, timeout=100, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout)


def test_a_bounded_read_keeps_its_peak_memory_bounded(big_mcap):
    full_positions = FRAMES * POINTS * 3 * 8  # what every frame as float64 takes: 96 MB
    got = _read_in_child(big_mcap, BOUND_MB)
    assert got["in_file"] == FRAMES and got["stride"] > 1
    assert got["held"] <= BOUND_MB * 2**20  # the frames kept fit the bound
    assert got["frames"] == list(range(0, FRAMES, got["stride"]))  # evenly thinned, in order
    # the whole read's peak: the bound plus a chunk or two being decoded, whatever the file's size
    # (measured here: 12.3 MB; with every frame kept it was 139 MB before, 92 MB now)
    assert got["peak"] < (BOUND_MB + 2 * CHUNK_MB) * 2**20 < full_positions / 4, got["peak"] / 2**20
    np.testing.assert_allclose(got["last"], (np.random.default_rng(0).random((POINTS, 3)) + got["frames"][-1])
                               [:2].astype(np.float32), rtol=0, atol=0)


@pytest.mark.skipif(not Path("/proc/self/statm").exists(), reason="needs Linux's /proc")
def test_a_bounded_rrd_read_keeps_its_peak_memory_bounded(big_rrd):
    """The ``.rrd`` reader held every decoded chunk and thinned at the end: its peak was about the
    whole file's decoded frames (77 MB of anonymous memory for an 8 MB bound on these 80 frames);
    it now keeps every k-th frame as the chunks stream, k doubled when the bound would be passed."""
    full_positions = FRAMES * POINTS * 3 * 8
    got = _read_in_child(big_rrd, BOUND_MB)
    assert got["in_file"] == FRAMES and got["stride"] > 1
    assert got["held"] <= BOUND_MB * 2**20
    assert got["frames"] == list(range(0, FRAMES, got["stride"]))
    # at most twice the least stride that fits (it cannot know the frame count in advance)
    least = -(-FRAMES // int(BOUND_MB * 2**20 // (POINTS * 3 * 8)))
    assert got["stride"] < 2 * least
    whole = _read_in_child(big_rrd, None)
    assert whole["stride"] == 1 and whole["frames"] == list(range(FRAMES))
    # the bound, a batch being decoded (RerunSink's 3 MB of float32 positions, Arrow's copies of it)
    # and rerun's own buffers; the whole read holds every decoded chunk (measured: 31 MB against
    # 164 MB unbounded; the old reader, which thinned at the end, peaked at 77 MB)
    assert got["peak"] < whole["peak"] / 3 and whole["peak"] > full_positions, (got["peak"] / 2**20,
                                                                               whole["peak"] / 2**20)
    np.testing.assert_allclose(got["last"], (np.random.default_rng(0).random((POINTS, 3)) + got["frames"][-1])
                               [:2].astype(np.float32), rtol=0, atol=0)


def test_an_unbounded_read_keeps_every_frame(big_mcap):
    got = _read_in_child(big_mcap, None)
    assert got["stride"] == 1 and got["frames"] == list(range(FRAMES))


def test_view_says_it_thins_a_large_recording(big_mcap, monkeypatch):
    from particleviz.cli.view import _read_recording, max_view_bytes

    monkeypatch.setenv("PARTICLEVIZ_VIEW_MAX_MB", str(BOUND_MB))
    bound = max_view_bytes()
    assert bound == int(BOUND_MB * 2**20)
    _scene, frames, problem, notes = _read_recording(big_mcap, bound)
    assert problem is None and 0 < len(frames) < FRAMES
    assert sum(f.positions.nbytes for f in frames) <= bound
    assert any(f"holds {FRAMES} frames" in n and "replaying one frame in" in n for n in notes), notes


def test_view_refuses_a_bad_memory_bound(monkeypatch):
    from particleviz.cli.errors import CliError
    from particleviz.cli.view import max_view_bytes

    for bad in ("0", "-1", "lots"):
        monkeypatch.setenv("PARTICLEVIZ_VIEW_MAX_MB", bad)
        with pytest.raises(CliError, match="PARTICLEVIZ_VIEW_MAX_MB|must be > 0"):
            max_view_bytes()


def test_view_max_memory_flag_thins_and_says_so(tmp_path, monkeypatch, capsys):
    """``particleviz view --max-memory MB`` bounds the replay (it wins over PARTICLEVIZ_VIEW_MAX_MB): a
    recording bigger than the bound is served thinned, and stderr says so; a bad bound is one line."""
    import particleviz.viewer
    from particleviz.cli import main

    frames, points, bound_mb = 40, 1000, 0.1  # 40 x 24 kB of float64 positions: ~1 MB, ten times the bound
    path = tmp_path / "small.mcap"
    sink = McapSink(path)
    sink.open(SceneInfo(name="small", dim=3))
    x = np.random.default_rng(1).random((points, 3))
    for i in range(frames):
        sink.write(Frame(step=i, time=i * 1e-3, positions=x + i, kinetic_energy=0.0, potential_energy=0.0,
                         step_seconds=0.0))
    sink.close()
    served: list = []

    class _Viewer:
        def wait(self) -> None:
            pass

    def fake_serve(recording, host, port):
        served.append(recording[1])
        return _Viewer()

    monkeypatch.setattr(particleviz.viewer, "serve_recording", fake_serve)
    monkeypatch.setenv("PARTICLEVIZ_VIEW_MAX_MB", "4096")  # the flag wins over the environment
    assert main(["view", str(path), "--max-memory", str(bound_mb)]) == 0
    err = capsys.readouterr().err
    kept = served[0]
    assert 0 < len(kept) < frames and sum(f.positions.nbytes for f in kept) <= bound_mb * 2**20
    stride = kept[1].step - kept[0].step
    assert [f.step for f in kept] == list(range(0, frames, stride))
    assert f"holds {frames} frames, more than {bound_mb:g} MB" in err and f"one frame in {stride}" in err, err

    assert main(["view", str(path), "--max-memory", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--max-memory" in err[0], err
