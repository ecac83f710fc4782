"""Ctrl-C (or SIGTERM) again and again while ``particleviz run`` stops: the recordings still close whole.

The first signal stops the run at the next step boundary; every later one, while the run unwinds and the
recordings are being closed, may only say "please wait": the MCAP gets its summary and footer (the ``mcap``
library's own reader lists every message), the .rrd is complete, and both hold exactly the frames the
command says it wrote. Each run is a real ``python -m particleviz`` process in its own session, sent the
signals with ``os.killpg`` as a terminal's Ctrl-C is. Issue #24, item 6.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import pytest
from _slow import slow_except

from particleviz.record import load_recording

pytestmark = pytest.mark.timeout(180)

EVERY = 2
#: rain's full 10^5 drops: 1.2 MB a frame, so closing takes long enough to be hit by a second signal
COUNT = 100_000
CLOSED = re.compile(r"after (\d+) steps .*recordings closed: (\d+) frames? \(steps 0\.\.(\d+)\)")


def _child() -> None:
    """SIGINT back to its default in the child (a non-interactive shell may pass it on ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _start(tmp_path: Path) -> tuple[subprocess.Popen[str], Path, Path]:
    mcap, rrd = tmp_path / "x.mcap", tmp_path / "x.rrd"
    proc = subprocess.Popen(
        [sys.executable, "-m", "particleviz", "run", "rain", "--set", f"count={COUNT}", "--duration", "1000",
         "--every", str(EVERY), "--no-progress", "--mcap", str(mcap), "--rrd", str(rrd)],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
        start_new_session=True, preexec_fn=_child,
    )
    deadline = time.monotonic() + 120
    while not (mcap.exists() and mcap.stat().st_size > 12 * COUNT * 10):  # ~10 frames are on their way
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            out, err = proc.communicate()
            raise AssertionError(f"the run did not start recording: exit {proc.returncode}\n{out}\n{err}")
        time.sleep(0.02)
    return proc, mcap, rrd


def _mcap_library_view(path: Path) -> tuple[int, int | None]:
    """``(messages on /particles, the summary's count of them)`` by the ``mcap`` library's own reader
    (``None``: no summary); AssertionError when the reader cannot read the file."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        try:
            summary = make_reader(f).get_summary()
            f.seek(0)
            count = sum(1 for _s, _c, _m in make_reader(f).iter_messages(topics=["/particles"]))
        except Exception as exc:  # noqa: BLE001 - the library raises its own types for a cut-short file
            what = f"{type(exc).__name__}: {exc}"
            raise AssertionError(f"the mcap library cannot read {path}: {what}") from None
    if summary is None or summary.statistics is None:
        return count, None
    ids = [c.id for c in summary.channels.values() if c.topic == "/particles"]
    return count, sum(summary.statistics.channel_message_counts.get(i, 0) for i in ids)


def _check(proc: subprocess.Popen[str], mcap: Path, rrd: Path, err: str | None = None) -> None:
    """The command's last message against the files; ``err``: its stderr (default: read it now)."""
    if err is None:
        _out, err = proc.communicate(timeout=120)
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if "recordings closed" in ln]
    assert len(lines) == 1, err
    # the status of the signal the message names (the first one handled; a SIGINT pending together with
    # the first SIGTERM is handled first), also when later ones land while the interpreter tears down
    first = signal.SIGINT if "interrupted" in lines[0] else signal.SIGTERM
    assert proc.returncode == 128 + first, (proc.returncode, err)
    m = CLOSED.search(lines[0])
    assert m, lines[0]
    steps, frames, last = map(int, m.groups())
    assert last == EVERY * (frames - 1) and last <= steps, lines[0]

    count, in_summary = _mcap_library_view(mcap)
    assert in_summary is not None, f"{mcap} has no summary (CLI: {lines[0]})"
    assert count == in_summary == frames, (count, in_summary, lines[0])
    for path in (mcap, rrd):
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # an incomplete recording warns
            rec = load_recording(path)
        assert rec.complete, (path, rec.problem)
        assert [f.step for f in rec.frames] == list(range(0, last + 1, EVERY)), (path, lines[0])


# one delay in the test line (~3 s each, real processes); the others after it
@pytest.mark.parametrize("delay", slow_except([0.06], [0.0, 0.02, 0.06, 0.3]),
                         ids=["at-once", "20ms", "60ms", "300ms"])
def test_ctrl_c_twice_keeps_both_recordings_whole(tmp_path, delay):
    proc, mcap, rrd = _start(tmp_path)
    try:
        os.killpg(proc.pid, signal.SIGINT)
        time.sleep(delay)
        os.killpg(proc.pid, signal.SIGINT)
        _check(proc, mcap, rrd)
        assert proc.returncode == 128 + signal.SIGINT
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_burst_of_ctrl_c_and_sigterm_while_stopping_keeps_both_recordings_whole(tmp_path):
    """A supervisor's SIGTERM, then Ctrl-C and SIGTERM every 5 ms while the run stops and the recordings
    close, until the command says what they hold (the scope of the promise: signals after its last
    message land in the interpreter's own exit)."""
    proc, mcap, rrd = _start(tmp_path)
    lines: list[str] = []
    assert proc.stderr is not None
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr or ()), daemon=True)
    reader.start()
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        sent = 1
        deadline = time.monotonic() + 60
        while proc.poll() is None and not any("recordings closed" in ln for ln in lines):
            assert time.monotonic() < deadline, lines
            try:
                os.killpg(proc.pid, signal.SIGINT if sent % 3 else signal.SIGTERM)
            except ProcessLookupError:
                break
            sent += 1
            time.sleep(0.005)
        proc.wait(timeout=120)
        reader.join(timeout=10)
        assert sent >= 2, "no second signal was sent while the run stopped"
        _check(proc, mcap, rrd, "".join(lines))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# -- the sinks' own close, interrupted in-process (Ctrl-C delivered to the main thread) ----------------


def _interrupt_main_in(seconds: float) -> threading.Timer:
    """SIGINT to the main thread after ``seconds`` (pthread_kill: the main thread itself gets it, so a
    blocking ``join`` there is woken up and raises ``KeyboardInterrupt``)."""
    main = threading.main_thread().ident
    assert main is not None
    timer = threading.Timer(seconds, signal.pthread_kill, (main, signal.SIGINT))
    timer.start()
    return timer


@pytest.fixture
def ctrl_c_raises():
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_background_writer_close_runs_every_job_when_interrupted(ctrl_c_raises):
    from particleviz.record._background import BackgroundWriter

    done: list[str] = []
    bg = BackgroundWriter("t", [object()])
    bg.submit(lambda: (time.sleep(0.5), done.append("slow")))
    bg.submit(lambda: done.append("after"))
    timer = _interrupt_main_in(0.1)
    try:
        with pytest.raises(KeyboardInterrupt):
            bg.close()
    finally:
        timer.cancel()
        timer.join()
    assert done == ["slow", "after"]  # the worker ran to the end before the interrupt came out
    bg.close()  # a second close does nothing


def test_background_writer_close_runs_the_last_job_also_after_an_error():
    from particleviz.record._background import BackgroundWriter

    done: list[str] = []
    bg = BackgroundWriter("t", [object()])
    bg.submit(lambda: 1 / 0)
    bg.submit(lambda: done.append("skipped"))
    with pytest.raises(ZeroDivisionError):
        bg.close(last=lambda: done.append("last"))
    assert done == ["last"]


def test_mcap_sink_close_interrupted_still_writes_every_frame_and_the_summary(tmp_path, ctrl_c_raises):
    import numpy as np

    from particleviz.record.base import Frame, SceneInfo
    from particleviz.record.mcap_sink import McapSink

    path = tmp_path / "i.mcap"
    sink = McapSink(path, slots=3)
    sink.open(SceneInfo("t", 3))
    sink.write(Frame(0, 0.0, np.zeros((50, 3))))
    assert sink._bg is not None
    sink._bg.submit(lambda: time.sleep(0.5))  # a slow disk: the next frames wait in the queue
    for k in range(1, 4):
        sink.write(Frame(k, 0.01 * k, np.full((50, 3), float(k))))
    timer = _interrupt_main_in(0.1)
    try:
        with pytest.raises(KeyboardInterrupt):
            sink.close()
    finally:
        timer.cancel()
        timer.join()
    count, in_summary = _mcap_library_view(path)
    assert count == in_summary == 4
    rec = load_recording(path)
    assert rec.complete and [f.step for f in rec.frames] == [0, 1, 2, 3]
    sink.close()  # closed: a second close does nothing



def test_a_closed_rerun_sink_lets_go_of_its_stream(tmp_path, monkeypatch):
    """The RerunSink drops every reference to its ``RecordingStream`` in ``close``, so the stream's
    ``__del__`` (a flush) runs inside the close, where a stopping CLI's second Ctrl-C only says "please
    wait", and not later, between the closing message and the exit, where it printed a stray
    ``KeyboardInterrupt`` traceback (seen once in the 60 ms case above on a loaded machine)."""
    import gc

    import rerun as rr

    import particleviz as pv

    alive: set[int] = set()
    init, delete = rr.RecordingStream.__init__, rr.RecordingStream.__del__

    def counted_init(self, *args, **kwargs):
        init(self, *args, **kwargs)
        alive.add(id(self))

    def counted_del(self):
        alive.discard(id(self))
        delete(self)

    monkeypatch.setattr(rr.RecordingStream, "__init__", counted_init)
    monkeypatch.setattr(rr.RecordingStream, "__del__", counted_del)
    system = pv.ParticleSystem(dim=3)
    system.add_particles([[0.0, 0.0, 1.0]], masses=1.0)
    system.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    sink = pv.record.RerunSink(str(tmp_path / "closed.rrd"))
    sim = pv.Simulation(system, integrator="symplectic_euler", dt=1e-3)
    gc.disable()  # only reference counting may free it, i.e. the close itself, not a later collection
    try:
        sim.run(steps=4, every=2, sinks=[sink])
        assert not alive, "a RecordingStream outlived the sink's close"
    finally:
        gc.enable()
    assert len(load_recording(sink.path).frames) == 3
