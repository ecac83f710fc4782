"""The sweep faults of the adversarial review (issue #24), each reproduced end to end: the files a sweep
may touch, what ``--resume`` keeps, one sweep per folder, lost Dask clusters, runs that exit, absurd
sizes, bad ``--out``/``--seeds`` and a full disk.
"""

from __future__ import annotations

import csv
import errno
import io
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from particleviz import cli
from particleviz.sweep import SweepError, run_sweep
from particleviz.sweep.plan import SweepPlan


def sweep(*args: str) -> int:
    return cli.main(["sweep", *args, "--no-plot"])


def table(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


ROPE = ["rope", "--set", "links=4", "--steps", "5", "--jobs", "1"]


# ------------------------------------------------------------------------------ 1. the user's files
@pytest.mark.slow  # 6-8 s of sweeps; the resume and error-row tests stay in the test line
def test_record_best_leaves_recordings_it_did_not_write(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["rope", "--grid", "ks=300,4000", "--set", "links=4", "--steps", "20", "--jobs", "1",
            "--record", "best", "--metric", "max_stretch", "--out", str(out)]
    assert sweep(*args) == 0
    first = {p.name for p in (out / "runs").iterdir()}
    assert len(first) == 1
    precious = out / "runs" / "precious_experiment.rrd"
    precious.write_bytes(b"the user's own recording")
    # the best run moves (--maximize): the sweep's old recording goes, the user's stays
    assert sweep(*args, "--maximize", "--resume") == 0
    capsys.readouterr()
    assert precious.read_bytes() == b"the user's own recording"
    names = {p.name for p in (out / "runs").iterdir()}
    assert "precious_experiment.rrd" in names and not first & names and len(names) == 2
    rows = table(out / "results.csv")
    assert [bool(r["recording"]) for r in rows] == [True, False]
    assert json.loads((out / "sweep.json").read_text())["files"].count(rows[0]["recording"]) == 1


def test_a_folder_that_is_not_a_sweep_is_refused_and_left_as_it_is(tmp_path, capsys):
    out = tmp_path / "experiments"
    (out / "runs").mkdir(parents=True)
    (out / "summary.png").write_bytes(b"my own plot")
    (out / "sweep.json").write_text('{"my": "settings"}')
    (out / "runs" / "precious_experiment.rrd").write_bytes(b"mine")
    before = tree(out)
    for extra in ([], ["--resume"], ["--overwrite"]):
        assert sweep(*ROPE, "--out", str(out), *extra) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1, err
        assert f"--out {out}: not empty and not a particleviz sweep" in err
        assert tree(out) == before
    with pytest.raises(SweepError, match="not a particleviz sweep"):
        run_sweep("rope", out=out, set_params={"links": 4}, steps=5, jobs=1, progress=False, plot=False)
    assert tree(out) == before
    # an empty folder is fine
    empty = tmp_path / "empty"
    empty.mkdir()
    assert sweep(*ROPE, "--out", str(empty)) == 0


@pytest.mark.slow  # 6-8 s of sweeps; the resume and error-row tests stay in the test line
def test_overwrite_deletes_only_the_sweeps_own_files(tmp_path, capsys):
    out = tmp_path / "out"
    assert sweep(*ROPE, "--grid", "ks=300,4000", "--record", "every", "--out", str(out)) == 0
    ours = [r["recording"] for r in table(out / "results.csv")]
    (out / "notes.txt").write_text("keep me")
    (out / "runs" / "precious_experiment.rrd").write_bytes(b"mine")
    assert sweep(*ROPE, "--grid", "ks=1000", "--out", str(out), "--overwrite") == 0
    capsys.readouterr()
    assert (out / "notes.txt").read_text() == "keep me"
    assert (out / "runs" / "precious_experiment.rrd").read_bytes() == b"mine"
    assert not any((out / r).exists() for r in ours)
    assert [r["ks"] for r in table(out / "results.csv")] == ["1000"]


# ------------------------------------------------------------------------------ 5. resume
def test_run_keys_name_the_scene():
    a, b = (SweepPlan(scene=s, scene_source=None, grid={}).tasks()[0]["key"] for s in ("rope", "pendulum"))
    assert a != b and json.loads(a)["scene"] == "rope"


@pytest.mark.slow  # 6-8 s of sweeps; the resume and error-row tests stay in the test line
def test_resume_without_sweep_json_takes_no_rows_of_another_scene(tmp_path, capsys):
    out = tmp_path / "out"
    assert sweep("pendulum", "--steps", "5", "--jobs", "1", "--out", str(out)) == 0
    pendulum = table(out / "results.csv")
    (out / "sweep.json").unlink()
    capsys.readouterr()
    assert sweep("rope", "--steps", "5", "--jobs", "1", "--resume", "--out", str(out)) == 0
    captured = capsys.readouterr()
    assert "(1 run now, 0 finished before)" in captured.out
    rows = table(out / "results.csv")
    assert len(rows) == 1 and json.loads(rows[0]["key"])["scene"] == "rope"
    assert rows[0]["energy_final"] != pendulum[0]["energy_final"]
    assert table(out / "results-unused-1.csv") == pendulum  # kept, as written
    assert "moved to results-unused-1.csv" in captured.err


LABELLED = """
from particleviz.scenes import rope
def build(seed=0, dt=None, integrator=None, label='x'):
    sim = rope.build(seed, dt, integrator, links=3)
    sim.label = label
    return sim
def metrics(sim):
    return {'tag': sim.label, 'flag': True, 'count': 1, 'none': 'None'}
"""


def test_resumed_rows_keep_their_values_and_types(tmp_path, capsys):
    scene = tmp_path / "labelled.py"
    scene.write_text(LABELLED)
    out = tmp_path / "out"
    args = [str(scene), "--grid", "label='None','1','True'", "--steps", "3", "--jobs", "1", "--out", str(out)]
    assert sweep(*args) == 0
    written = (out / "results.csv").read_text()
    rows = table(out / "results.csv")
    assert [r["label"] for r in rows] == ["None", "1", "True"] == [r["tag"] for r in rows]
    assert sweep(*args, "--resume") == 0
    assert "(0 run now, 3 finished before)" in capsys.readouterr().out
    assert (out / "results.csv").read_text() == written  # not a cell changed
    result = run_sweep(str(scene), {"label": ["None", "1", "True"]}, out=out, steps=3, resume=True,
                       progress=False, plot=False)
    assert result.executed == 0
    for row, label in zip(result.rows, ["None", "1", "True"], strict=True):
        assert row["label"] == label and type(row["label"]) is str
        assert row["tag"] == label and type(row["tag"]) is str
        assert row["flag"] is True and type(row["count"]) is int and row["none"] == "None"


CLASHING = """
from particleviz.scenes import rope
def build(seed=0, dt=None, integrator=None, both=True):
    sim = rope.build(seed, dt, integrator, links=3)
    sim.both = both
    return sim
def metrics(sim):
    return {'key': 1.5, 'metric_key': 2.5} if sim.both else {'key': 1.5}
"""


def test_a_metric_named_like_a_column_never_overwrites_another(tmp_path, capsys):
    scene = tmp_path / "clashing.py"
    scene.write_text(CLASHING)
    out = tmp_path / "out"
    assert sweep(str(scene), "--grid", "both=True,False", "--steps", "3", "--jobs", "1",
                 "--out", str(out)) == 0
    both, alone = table(out / "results.csv")
    assert both["outcome"] == "error" and "'key' and 'metric_key'" in both["message"]
    assert both["metric_key"] == ""
    assert alone["outcome"] == "ok" and alone["metric_key"] == "1.5"
    assert json.loads(alone["key"])["params"] == {"both": False}  # the run's key, not the metric


@pytest.mark.slow  # 6-8 s of sweeps; the resume and error-row tests stay in the test line
def test_resumes_with_other_grids_lose_no_rows(tmp_path, capsys):
    out = tmp_path / "out"
    base = ["rope", "--set", "links=3", "--steps", "3", "--jobs", "1", "--out", str(out)]
    assert sweep(*base, "--grid", "ks=1000,2000") == 0
    assert sweep(*base, "--grid", "ks=3000", "--resume") == 0
    assert sweep(*base, "--grid", "ks=4000", "--resume") == 0
    capsys.readouterr()
    assert [r["ks"] for r in table(out / "results-unused-1.csv")] == ["1000", "2000"]
    assert [r["ks"] for r in table(out / "results-unused-2.csv")] == ["3000"]
    assert [r["ks"] for r in table(out / "results.csv")] == ["4000"]


def test_a_second_sweep_on_the_folder_fails_at_once_naming_the_first(tmp_path, capsys):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "particleviz", "sweep", "rope", "--grid", "ks=500,1000", "--steps", "200000",
           "--jobs", "1", "--no-plot", "--no-progress", "--out", str(out)]
    first = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                             env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    try:
        lock = out / ".particleviz-sweep.lock"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if lock.exists() and lock.read_text().strip() == str(first.pid):
                break
            assert first.poll() is None, first.stderr.read() if first.stderr else ""
            time.sleep(0.05)
        assert sweep("rope", "--grid", "ks=500,1000", "--steps", "5", "--resume", "--out", str(out)) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1
        assert f"--out {out}: another sweep (pid {first.pid}) is running in it" in err
        assert first.poll() is None  # the first one goes on
    finally:
        first.send_signal(signal.SIGTERM)
        first.communicate(timeout=60)


def test_a_sweep_that_holds_the_lock_before_its_sweep_json_is_named_not_called_a_user_folder(tmp_path,
                                                                                            capsys):
    """The first sweep takes the lock, then writes sweep.json: a second one in between was told the
    folder is "not a particleviz sweep" (seen on a loaded machine). The lock is held here by another open
    file description, which ``flock`` treats as another holder even in this process."""
    import fcntl

    out = tmp_path / "out"
    out.mkdir()
    (out / "runs").mkdir()
    fd = os.open(out / ".particleviz-sweep.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.write(fd, b"4242\n")
        assert sweep("rope", "--grid", "ks=500", "--steps", "5", "--out", str(out)) == 2
        err = capsys.readouterr().err
        assert f"--out {out}: another sweep (pid 4242) is running in it" in err, err
        assert sorted(p.name for p in out.iterdir()) == [".particleviz-sweep.lock", "runs"]
    finally:
        os.close(fd)


@pytest.mark.slow  # ~5 s of sweeps; resumed rows keep their values in the test line
def test_resume_runs_again_the_rows_of_an_infrastructure_failure(tmp_path, capsys):
    out = tmp_path / "out"
    args = [*ROPE, "--grid", "ks=1000,2000", "--out", str(out)]
    assert sweep(*args) == 0
    rows = table(out / "results.csv")
    # as an earlier version wrote a lost scheduler's runs: error rows
    rows[1].update(outcome="error", energy_final="", message="Dask task failed: CancelledError: lost")
    with open(out / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    assert sweep(*args, "--resume") == 0
    assert "(1 run now, 1 finished before)" in capsys.readouterr().out
    assert [r["outcome"] for r in table(out / "results.csv")] == ["ok", "ok"]
    from particleviz.sweep.execute import is_infrastructure_error

    assert is_infrastructure_error({"outcome": "error", "message": "Dask task failed: KilledWorker"})
    assert not is_infrastructure_error({"outcome": "error", "message": "TypeError: bad"})


SLOW = """
import time
from particleviz.scenes import rope
def build(seed=0, dt=None, integrator=None, k=0):
    time.sleep(1.5)
    return rope.build(seed, dt, integrator, links=3)
"""


def _start_cluster(folder: Path) -> tuple[list[subprocess.Popen], str]:
    sched_file = folder / "scheduler.json"
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--dashboard-address", "127.0.0.1:0", "--scheduler-file",
                               str(sched_file)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              cwd=folder)]
    deadline = time.monotonic() + 60
    while not sched_file.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    address = json.loads(sched_file.read_text())["address"]
    procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads",
                                   "1", "--no-nanny", "--no-dashboard", "--death-timeout", "5",
                                   "--local-directory", str(folder / "w")], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, cwd=folder))
    from dask.distributed import Client

    with Client(address, timeout="30s") as client:
        client.wait_for_workers(1, timeout=90)
    return procs, address


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait(timeout=30)


@pytest.mark.slow  # two Dask clusters and a lost scheduler: ~1 min
def test_a_lost_scheduler_leaves_runs_unfinished_and_resume_finishes_them(tmp_path, capsys):
    pytest.importorskip("dask.distributed")
    scene = tmp_path / "slow.py"
    scene.write_text(SLOW)
    out = tmp_path / "out"
    (tmp_path / "c1").mkdir()
    (tmp_path / "c2").mkdir()
    procs, address = _start_cluster(tmp_path / "c1")
    try:
        def kill_the_scheduler_after_a_row() -> None:
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                if (out / "results.csv").exists() and len(table(out / "results.csv")) >= 1:
                    break
                time.sleep(0.05)
            procs[0].kill()

        killer = threading.Thread(target=kill_the_scheduler_after_a_row)
        killer.start()
        args = [str(scene), "--grid", "k=1,2,3,4,5,6", "--steps", "3", "--out", str(out)]
        rc = sweep(*args, "--scheduler", address)
        killer.join()
        err = capsys.readouterr().err
        assert rc == 1, err
        rows = table(out / "results.csv")
        assert 1 <= len(rows) < 6 and {r["outcome"] for r in rows} == {"ok"}  # no error rows
        assert f"{6 - len(rows)} of 6 runs unfinished" in err and "--resume" in err
    finally:
        _stop(procs)
    procs, address = _start_cluster(tmp_path / "c2")
    try:
        assert sweep(*args, "--scheduler", address, "--resume") == 0
        assert f"({6 - len(rows)} run now, {len(rows)} finished before)" in capsys.readouterr().out
        assert [r["outcome"] for r in table(out / "results.csv")] == ["ok"] * 6
    finally:
        _stop(procs)


# -------------------------------------------------------------------------- 9. --scheduler, a wrong address
LINKS = ["rope", "--set", "links=4", "--steps", "5"]


class SilentListener:
    """A TCP listener on 127.0.0.1 that accepts connections (``accepted`` counts them) and never answers."""

    def __init__(self) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.address = f"tcp://127.0.0.1:{self.server.getsockname()[1]}"
        self.accepted = threading.Semaphore(0)
        self.held: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.server.accept()
            except OSError:  # closed
                return
            self.held.append(conn)
            self.accepted.release()

    def close(self) -> None:
        self.server.close()
        for conn in self.held:
            conn.close()


@pytest.fixture
def silent():
    listener = SilentListener()
    yield listener
    listener.close()


@pytest.mark.timeout(120)  # the old code waited for the handshake for good
def test_a_silent_scheduler_address_fails_within_the_timeout(tmp_path, capsys, monkeypatch, silent):
    monkeypatch.setattr("particleviz.sweep.scheduler.CONNECT_TIMEOUT", 1.0)
    out = tmp_path / "out"
    assert sweep(*LINKS, "--scheduler", silent.address, "--out", str(out)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert (f"--scheduler {silent.address}: {silent.address[6:]} accepts connections but gave no Dask "
            "handshake within 1 s: is it a Dask scheduler's address?") in err
    assert not out.exists()


@pytest.mark.timeout(120)
def test_sigterm_while_connecting_says_nothing_was_written(tmp_path, capsys, monkeypatch, silent):
    monkeypatch.setattr("particleviz.sweep.scheduler.CONNECT_TIMEOUT", 60.0)
    out = tmp_path / "out"

    def terminate_once_waiting_for_the_handshake() -> None:
        for _ in range(2):  # the probe's plain connection, then Dask's (which waits for an answer)
            silent.accepted.acquire()
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=terminate_once_waiting_for_the_handshake, daemon=True).start()
    assert sweep(*LINKS, "--scheduler", silent.address, "--out", str(out)) == 128 + signal.SIGTERM
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert f"sweep stopped by SIGTERM; before any run: nothing was written to {out}" in err
    assert "--resume" not in err and not out.exists()


def test_a_refused_scheduler_port_says_so(tmp_path, capsys):
    with socket.create_server(("127.0.0.1", 0)) as probe:
        port = probe.getsockname()[1]  # free, and nothing listens there once closed
    out = tmp_path / "out"
    assert sweep(*LINKS, "--scheduler", f"tcp://127.0.0.1:{port}", "--out", str(out)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert (f"--scheduler tcp://127.0.0.1:{port}: connection refused at 127.0.0.1:{port}: no Dask scheduler "
            "listens there") in err
    assert "Timed out" not in err and not out.exists()


@pytest.mark.parametrize("text, why", [("garbage\n", "not JSON"), ('{"address": 5}', 'no "address" text'),
                                       ("[1, 2]", 'no "address" text'), ("\xff\xfe", "not JSON")])
def test_a_garbage_scheduler_file_is_named_as_such(tmp_path, capsys, text, why):
    file = tmp_path / "scheduler.json"
    file.write_text(text, encoding="latin-1")
    assert sweep(*LINKS, "--scheduler", str(file), "--out", str(tmp_path / "out")) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert f"--scheduler {file}: not a Dask scheduler file ({why}" in err
    assert "AssertionError" not in err and not (tmp_path / "out").exists()


@pytest.mark.parametrize("address, why", [
    ("127.0.0.1", "no such file, and not a scheduler address (missing port number"),
    ("tcp://127.0.0.1:99999", "not a scheduler address (no host or port"),
    ("foo://x", "not a scheduler address (unknown address scheme 'foo'"),
])
def test_a_malformed_scheduler_address_is_named(tmp_path, capsys, address, why):
    assert sweep(*LINKS, "--scheduler", address, "--out", str(tmp_path / "out")) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--scheduler {address}: {why}" in err, err


# ------------------------------------------------------------------------------ 11. a hangup
class ClosedTerminal(io.StringIO):
    """stderr after the terminal closed: every write fails with EIO."""

    def write(self, text: str) -> int:
        raise OSError(errno.EIO, "Input/output error")

    def isatty(self) -> bool:
        return True


def test_a_closed_terminal_only_loses_the_progress_text(tmp_path):
    # after a hangup the bar's writes fail: that must not replace the stop (or the sweep) by an OSError
    result = run_sweep("rope", {"ks": [1000, 2000]}, out=tmp_path / "out", set_params={"links": 3}, steps=3,
                       jobs=1, plot=False, stream=ClosedTerminal())
    assert [r["outcome"] for r in result.rows] == ["ok", "ok"]
    assert len(table(tmp_path / "out" / "results.csv")) == 2


# ------------------------------------------------------------------------------ 10. runs that exit
EXITING = """
import sys
from particleviz.scenes import rope
def build(seed=0, dt=None, integrator=None, k=1):
    if k == 2:
        sys.exit(4)
    if k == 3:
        raise KeyboardInterrupt
    return rope.build(seed, dt, integrator, links=3)
"""


def test_a_run_that_exits_or_interrupts_is_its_own_error_row(tmp_path, capsys):
    scene = tmp_path / "exiting.py"
    scene.write_text(EXITING)
    out = tmp_path / "out"
    args = [str(scene), "--grid", "k=1,2,3,4", "--steps", "3", "--jobs", "2", "--out", str(out)]
    assert sweep(*args) == 0
    assert "4 runs: 2 ok, 0 unstable, 2 error" in capsys.readouterr().out
    rows = table(out / "results.csv")
    assert [r["outcome"] for r in rows] == ["ok", "error", "error", "ok"]
    assert rows[1]["message"] == "SystemExit: 4" and rows[2]["message"] == "KeyboardInterrupt"
    assert sweep(*args, "--resume") == 0
    assert "(0 run now, 4 finished before)" in capsys.readouterr().out


# ------------------------------------------------------------------------------ 13. sizes
def test_an_absurd_sweep_is_refused_naming_its_size(tmp_path, capsys):
    out = tmp_path / "out"
    t0 = time.monotonic()
    assert sweep("rope", "--seeds", "0-100000000", "--out", str(out)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "100,000,001 seeds" in err and "at most 1,000,000 runs" in err
    ks = ",".join(str(1000 + i) for i in range(1001))
    assert sweep("rope", "--grid", f"ks={ks}", "--seeds", "0-999", "--out", str(out)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the sweep is 1,001,000 runs (1001 ks x 1000 seeds)" in err
    assert time.monotonic() - t0 < 30 and not out.exists()


@pytest.mark.slow  # ~3.5 s: a sweep on more workers than CPUs
def test_jobs_above_the_cpus_are_capped_with_a_note(tmp_path, capsys):
    cpus = len(os.sched_getaffinity(0))
    assert sweep("rope", "--grid", f"ks={','.join(str(1000 + i) for i in range(cpus + 1))}",
                 "--set", "links=3", "--steps", "3", "--jobs", "1000", "--out", str(tmp_path / "out")) == 0
    err = capsys.readouterr().err
    notes = [line for line in err.splitlines() if "--jobs 1000" in line]
    assert notes == [f"particleviz: note: --jobs 1000: capped at {cpus}, the CPUs this process may use "
                     "(more processes than CPUs only share them, each with its own memory)"]
    assert f"on {cpus} local process(es)" in err


# ------------------------------------------------------------------------------ 15. --out, --seeds, disk
def test_an_empty_out_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert sweep(*ROPE, "--out", "") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out '': an empty path" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("seeds, bad", [("-1", "-1"), ("-3-2", "-3"), ("0,-5", "-5")])
def test_negative_seeds_are_refused_as_run_refuses_them(tmp_path, capsys, seeds, bad):
    assert cli.main(["run", "rope", "--seed", bad, "--steps", "1", "--rrd", str(tmp_path / "x.rrd")]) == 2
    assert f"a seed must be >= 0, got {bad}" in capsys.readouterr().err
    assert sweep(*ROPE, f"--seeds={seeds}", "--out", str(tmp_path / "out")) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"a seed must be >= 0, got {bad}" in err
    assert not (tmp_path / "out").exists()
    with pytest.raises(SweepError, match=f"a seed must be >= 0, got {bad}"):
        run_sweep("rope", out=tmp_path / "api", seeds=[int(bad)], progress=False)


def test_a_full_disk_names_the_file_and_leaves_no_temporary_file(tmp_path, capsys):
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    out = tmp_path / "out"
    assert sweep(*ROPE, "--grid", "ks=1000", "--out", str(out)) == 0
    before = (out / "results.csv").read_text()
    tmp = out / ".results.csv.tmp"
    tmp.symlink_to("/dev/full")  # every write to the table's temporary file: ENOSPC, as on a full disk
    capsys.readouterr()
    assert sweep(*ROPE, "--grid", "ks=1000,2000", "--resume", "--out", str(out)) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert f"sweep stopped: {out / 'results.csv'}: No space left on device [Errno 28]" in err
    assert "--resume" in err
    assert not os.path.lexists(tmp)
    assert (out / "results.csv").read_text() == before
