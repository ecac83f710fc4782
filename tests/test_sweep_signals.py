"""A sweep's process stopped by a hangup or killed outright (issue #24, item 11), with real processes.

SIGHUP (the terminal closed: the whole process group gets it) stops a sweep as SIGTERM does: the workers
stopped, every finished run's row kept, a folder ``--resume`` finishes. After SIGKILL of the sweep's
process, its worker processes notice it is gone and exit instead of running the runs queued for them
(writing recordings nobody gives a row); ``--resume`` then finishes with every run's row once.
"""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from particleviz import cli

GRID = ["--grid", "ks=1000,1100,1200,1300,1400,1500,1600,1700"]
ARGS = ["rope", *GRID, "--set", "links=4", "--steps", "3000", "--jobs", "2", "--no-plot"]


def table(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _start(out: Path, err: Path, *extra: str) -> subprocess.Popen[str]:
    """The sweep in a session of its own (so its process group can be signalled as a terminal would),
    its stderr to the file ``err`` (a pipe would stay open as long as any orphaned worker lives)."""
    cmd = [sys.executable, "-m", "particleviz", "sweep", *ARGS, "--no-progress", *extra, "--out", str(out)]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    with open(err, "w") as stderr:
        return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=stderr, text=True,
                                start_new_session=True, env=env)


def _wait_for_rows(proc: subprocess.Popen[str], out: Path, err: Path) -> list[psutil.Process]:
    """Wait until the table has a finished row; the sweep's child processes then (its workers)."""
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        if (out / "results.csv").exists() and table(out / "results.csv"):
            break
        assert proc.poll() is None, err.read_text()
        time.sleep(0.05)
    else:
        pytest.fail("no finished run in 240 s")
    return psutil.Process(proc.pid).children(recursive=True)


def _survivors(procs: list[psutil.Process], wait: float = 60.0) -> list[psutil.Process]:
    """Those of ``procs`` still running after up to ``wait`` seconds (then killed: none is left behind)."""
    _, alive = psutil.wait_procs(procs, timeout=wait)
    running = []
    for p in alive:
        try:
            if p.status() != psutil.STATUS_ZOMBIE:
                running.append(p)
                p.kill()
        except psutil.NoSuchProcess:
            pass
    return running


def _resume_and_check(out: Path, before: list[dict[str, str]], capsys, *extra: str) -> list[dict[str, str]]:
    """``--resume`` in this process: every run has one row, the rows finished before kept as they were."""
    assert cli.main(["sweep", *ARGS, *extra, "--resume", "--out", str(out)]) == 0
    assert f"({8 - len(before)} run now, {len(before)} finished before)" in capsys.readouterr().out
    rows = table(out / "results.csv")
    assert [r["ks"] for r in rows] == [str(k) for k in range(1000, 1800, 100)]
    assert len({r["key"] for r in rows}) == 8 and [r["outcome"] for r in rows] == ["ok"] * 8
    by_key = {r["key"]: r for r in rows}
    for row in before:
        assert by_key[row["key"]] == row
    return rows


@pytest.mark.slow  # spawned workers running real runs: ~20 s
def test_sighup_stops_the_sweep_like_sigterm_and_resume_finishes_it(tmp_path, capsys):
    out, log = tmp_path / "out", tmp_path / "stderr.txt"
    proc = _start(out, log)
    workers: list[psutil.Process] = []
    try:
        workers = _wait_for_rows(proc, out, log)
        os.killpg(proc.pid, signal.SIGHUP)  # the terminal closed: the sweep and its workers get it
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
        survivors = _survivors(workers)
    err = log.read_text()
    assert proc.returncode == 128 + signal.SIGHUP, err
    assert f"sweep stopped by SIGHUP; {out / 'results.csv'} holds every finished run" in err
    assert "--resume" in err
    assert "Traceback" not in err
    assert survivors == []
    before = table(out / "results.csv")
    assert 1 <= len(before) < 8 and all(r["outcome"] == "ok" for r in before)
    _resume_and_check(out, before, capsys)


@pytest.mark.slow  # spawned workers running real runs: ~20 s
def test_workers_exit_when_the_sweep_is_killed_and_resume_finishes_it(tmp_path, capsys):
    out, log = tmp_path / "out", tmp_path / "stderr.txt"
    proc = _start(out, log, "--record", "every")
    workers: list[psutil.Process] = []
    try:
        workers = _wait_for_rows(proc, out, log)
        assert workers
        proc.kill()  # SIGKILL: no handler runs, the workers are not told
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        survivors = _survivors(workers)  # (and killed: none is left behind, whatever the outcome)
    # the old workers ran the runs queued for them, then waited for more for good
    assert survivors == []
    before = table(out / "results.csv")
    assert 1 <= len(before) < 8
    rows = _resume_and_check(out, before, capsys, "--record", "every")
    # every run's recording, each named by its row, and no recording without a row
    assert sorted(f"runs/{p.name}" for p in (out / "runs").iterdir()) == sorted(r["recording"] for r in rows)


def test_terminate_as_interrupt_takes_sighup_and_raises_once():
    from particleviz.cli.stop import TerminateAsInterrupt

    before = signal.getsignal(signal.SIGHUP)
    with TerminateAsInterrupt() as stop:
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(5)  # the handler raises here, long before the end
        # a second hangup (or SIGTERM) while the sweep stops is not another interrupt
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGHUP)
        time.sleep(0.1)
    assert stop.signum == signal.SIGHUP
    assert signal.getsignal(signal.SIGHUP) == before
