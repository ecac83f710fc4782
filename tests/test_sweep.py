"""Scene parameters (`run --set`, `list --params`) and sweeps (`particleviz sweep`), end to end.

The sweeps run in real worker processes: a spawned local pool, and a Dask cluster of a scheduler and two
workers started here as separate processes on 127.0.0.1.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from particleviz import cli
from particleviz.record import load_recording
from particleviz.sweep import run_one

ROPE_GRID = ["--grid", "ks=1000,2000", "--grid", "kd=0.1,0.5,2.0", "--integrator", "verlet,symplectic_euler"]


def sweep(*args: str) -> int:
    return cli.main(["sweep", *args, "--no-plot"])


def table(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def without_wall_time(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]


# ---------------------------------------------------------------------------------------- run --set
def test_set_reaches_build(tmp_path, capsys):
    finals = {}
    for ks in ("2000.0", "300"):
        rrd = tmp_path / f"rope-{ks}.rrd"
        assert cli.main(["run", "rope", "--set", f"ks={ks}", "--set", "links=10", "--steps", "300",
                         "--rrd", str(rrd), "--no-progress"]) == 0
        assert capsys.readouterr().out.startswith(f"rope, ks={ks}, links=10: 11 particles")
        _, frames = load_recording(rrd)
        finals[ks] = frames[-1].positions
    assert finals["2000.0"].shape == (11, 3)
    # a softer rope stretches further: 2 m long at rest, measurably longer than the stiff one after 0.6 s
    length = {ks: np.linalg.norm(np.diff(x, axis=0), axis=1).sum() for ks, x in finals.items()}
    assert length["300"] > length["2000.0"] + 0.02 and length["2000.0"] > 2.0


def test_set_default_values_change_nothing(tmp_path, capsys):
    paths = [tmp_path / "a.rrd", tmp_path / "b.rrd"]
    assert cli.main(["run", "rope", "--steps", "60", "--rrd", str(paths[0]), "--no-progress"]) == 0
    assert cli.main(["run", "rope", "--set", "ks=2000.0", "--set", "kd=0.5", "--set", "links=40",
                     "--steps", "60", "--rrd", str(paths[1]), "--no-progress"]) == 0
    a, b = (load_recording(p)[1][-1].positions for p in paths)
    np.testing.assert_array_equal(a, b)


def test_set_on_a_users_scene_file(tmp_path, capsys):
    scene = tmp_path / "my_scene.py"
    scene.write_text(
        "from particleviz.scenes import rope\n"
        "DESCRIPTION = 'a rope of k links'\n"
        "def build(seed=0, dt=None, integrator=None, k=5, label='plain'):\n"
        "    assert isinstance(label, str)\n"
        "    return rope.build(seed, dt, integrator, links=k)\n"
    )
    rc = cli.main(["run", str(scene), "--set", "k=3", "--set", "label=fancy", "--steps", "5",
                   "--rrd", str(tmp_path / "m.rrd"), "--no-progress"])
    assert rc == 0
    assert "my_scene, k=3, label='fancy': 4 particles" in capsys.readouterr().out
    assert cli.main(["list", "--params", str(scene)]) == 0
    assert capsys.readouterr().out.splitlines() == ["k = 5", "label = 'plain'"]


def test_set_unknown_name_is_one_line_listing_the_parameters(tmp_path, capsys):
    rc = cli.main(["run", "rope", "--set", "stiffness=3", "--rrd", str(tmp_path / "x.rrd")])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("particleviz: error: --set stiffness: scene rope has no parameter 'stiffness'")
    assert "links=40, ks=2000.0, kd=0.5" in err
    assert not (tmp_path / "x.rrd").exists()
    assert cli.main(["run", "rope", "--set", "seed=3"]) == 2
    assert "use --seed" in capsys.readouterr().err


def test_list_params(capsys):
    assert cli.main(["list", "--params", "rope"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines == ["links: int = 40, in [1, 10000]", "ks: float = 2000.0, in [0, inf)",
                     "kd: float = 0.5, in [0, inf)"]
    assert cli.main(["list", "--params", "cloth"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        "n: int = 24, in [2, 500]", "ks: float = 800.0, in [0, inf)", "kd: float = 0.8, in [0, inf)"]
    assert cli.main(["list", "--params", "nosuchscene"]) == 2


# ---------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "args, expected",
    [
        (["--grid", "ks"], "--grid 'ks': expected NAME=VALUE"),
        (["--grid", "ks=1,,2"], "no empty value"),
        (["--grid", "stiff=1,2"], "--grid stiff: scene rope has no parameter 'stiff'"),
        (["--seeds", "9-0"], "--seeds '9-0': range 9-0 runs backwards"),
        (["--seeds", "a-b"], "--seeds 'a-b': expected integers"),
        (["--integrator", "verlet,nope"], "--integrator nope:"),
        (["--dt", "0"], "--dt '0': each dt must be a positive number"),
        (["--record", "all"], "--record: invalid choice: 'all'"),
    ],
)
def test_bad_sweep_arguments_are_one_line(tmp_path, capsys, args, expected):
    rc = sweep("rope", *args, "--steps", "5", "--out", str(tmp_path / "out"))
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and expected in err, err
    assert not (tmp_path / "out").exists()


def test_unknown_metric(tmp_path, capsys):
    # a scene without metrics(): refused before anything runs
    assert sweep("fountain", "--metric", "height", "--steps", "5", "--out", str(tmp_path / "f")) == 2
    assert "--metric height: scene fountain defines no metrics(sim)" in capsys.readouterr().err
    assert not (tmp_path / "f").exists()
    # the rope's metrics are known once a run returned them: the table is kept, the error says how to go on
    out = tmp_path / "r"
    assert sweep("rope", "--set", "links=4", "--metric", "height", "--steps", "5", "--jobs", "1",
                 "--out", str(out)) == 2
    err = capsys.readouterr().err
    last = err.splitlines()[-1]
    assert last.startswith("particleviz: error: --metric height: not a column") and "tip_height" in last
    assert len(table(out / "results.csv")) == 1
    assert sweep("rope", "--set", "links=4", "--metric", "tip_height", "--steps", "5", "--resume",
                 "--out", str(out)) == 0
    assert "(0 run now, 1 finished before)" in capsys.readouterr().out


def test_unwritable_out_and_an_existing_sweep(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert sweep("rope", "--grid", "ks=1000", "--steps", "5", "--out", str(blocker / "sub")) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"particleviz: error: --out {blocker / 'sub'}: not writable")
    assert err.count("\n") == 1
    out = tmp_path / "out"
    assert sweep("rope", "--grid", "ks=1000", "--steps", "5", "--jobs", "1", "--out", str(out)) == 0
    capsys.readouterr()
    assert sweep("rope", "--grid", "ks=1000", "--steps", "5", "--out", str(out)) == 2
    assert "pass --resume to continue it or --overwrite" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------- the cluster
@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """A Dask scheduler and two single-threaded workers, each its own process, all on 127.0.0.1."""
    pytest.importorskip("dask.distributed")
    from dask.distributed import Client

    folder = tmp_path_factory.mktemp("dask")
    sched_file = folder / "scheduler.json"
    scheduler = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    procs = []
    logs = []

    def start(cmd, name):
        log = open(folder / f"{name}.log", "wb")
        logs.append(log)
        procs.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=folder))

    try:
        start([*scheduler, "--host", "127.0.0.1", "--port", "0", "--dashboard-address", "127.0.0.1:0",
               "--scheduler-file", str(sched_file)], "scheduler")
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert sched_file.exists(), (folder / "scheduler.log").read_text()
        for i in range(2):
            start([sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file", str(sched_file),
                   "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny", "--no-dashboard",
                   "--local-directory", str(folder / f"w{i}")], f"worker{i}")
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=90)
        yield address
    finally:
        for group in (procs[1:], procs[:1]):  # the workers first, while their scheduler is up
            for p in group:
                p.terminate()
            for p in group:
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        for log in logs:
            log.close()


@pytest.mark.slow  # ~11 s with its local cluster
def test_rope_sweep_is_the_same_locally_and_on_a_dask_cluster(tmp_path, capsys, dask_cluster):
    local, remote = tmp_path / "local", tmp_path / "dask"
    assert sweep("rope", *ROPE_GRID, "--steps", "150", "--jobs", "2", "--out", str(local)) == 0
    out = capsys.readouterr().out
    assert "12 runs: 12 ok, 0 unstable, 0 error (12 run now, 0 finished before)" in out
    assert sweep("rope", *ROPE_GRID, "--steps", "150", "--scheduler", dask_cluster, "--out", str(remote)) == 0
    capsys.readouterr()
    a, b = table(local / "results.csv"), table(remote / "results.csv")
    assert len(a) == 12
    assert without_wall_time(a) == without_wall_time(b)
    assert [r["wall_time_s"] for r in a] != [r["wall_time_s"] for r in b]  # the column compared away
    # grid order: ks outermost, then kd, then the integrator
    order = [(r["ks"], r["kd"], r["integrator"]) for r in a]
    assert order == [(ks, kd, i) for ks in ("1000", "2000") for kd in ("0.1", "0.5", "2.0")
                     for i in ("verlet", "symplectic_euler")]
    assert [r["run"] for r in a] == [str(i) for i in range(12)]
    for r in a:
        assert r["outcome"] == "ok" and r["steps"] == "150" and r["dt"] == "0.002" and r["seed"] == "0"
        assert float(r["energy_peak"]) >= max(float(r["energy_final"]), float(r["energy_initial"]))
        assert float(r["max_stretch"]) > 0 and 0 < float(r["lowest_height"]) <= float(r["tip_height"])
    # the parameters reached build(): stiffer or more damped ropes end with other energies
    assert len({r["energy_final"] for r in a}) == 12
    import pyarrow.parquet as pq

    parquet = pq.read_table(local / "results.parquet").to_pylist()
    assert [p["energy_final"] for p in parquet] == [float(r["energy_final"]) for r in a]
    assert [p["ks"] for p in parquet] == [1000] * 6 + [2000] * 6


def test_a_users_scene_file_on_the_cluster_with_recordings(tmp_path, capsys, dask_cluster):
    scene = tmp_path / "short_rope.py"
    scene.write_text(
        "from particleviz.scenes import rope\n"
        "DESCRIPTION = 'a short rope'\nDEFAULT_STEPS = 40\n"
        "def build(seed=0, dt=None, integrator=None, k=2000.0):\n"
        "    return rope.build(seed, dt, integrator, links=6, ks=k)\n"
        "def metrics(sim):\n"
        "    return {'tip_z': sim.system.positions[-1, 2]}\n"
    )
    out = tmp_path / "out"
    assert sweep(str(scene), "--grid", "k=500,2000", "--record", "every", "--every", "4",
                 "--scheduler", dask_cluster, "--out", str(out)) == 0
    capsys.readouterr()
    rows = table(out / "results.csv")
    assert [r["outcome"] for r in rows] == ["ok", "ok"] and [r["steps"] for r in rows] == ["40", "40"]
    for r in rows:  # recorded on a worker, shipped back, frames 0, 4, ..., 40
        scene_info, frames = load_recording(out / r["recording"])
        assert [f.step for f in frames] == list(range(0, 41, 4))
        assert float(r["tip_z"]) == pytest.approx(frames[-1].positions[-1, 2], abs=1e-5)


def test_run_one_loads_a_shipped_scene_without_its_file(tmp_path):
    source = ("from particleviz.scenes import rope\n"
              "def build(seed=0, dt=None, integrator=None):\n"
              "    return rope.build(seed, dt, integrator, links=4)\n")
    task = {"scene": str(tmp_path / "gone" / "elsewhere.py"), "scene_source": source, "params": {},
            "seed": 0, "integrator": None, "dt": None, "steps": 10, "duration": None, "every": 1}
    result = run_one(task)
    assert result["outcome"] == "ok", result["message"]
    assert result["integrator"] == "verlet" and result["steps"] == 10


# ---------------------------------------------------------------------------------------- resume
COUNTING = """
import os
from particleviz.scenes import rope
DESCRIPTION = 'a rope that counts its builds'
def build(seed=0, dt=None, integrator=None, ks=2000.0, kd=0.5):
    with open({marker!r}, 'a') as f:
        f.write(f'{{ks}} {{kd}} {{os.getpid()}}\\n')
    return rope.build(seed, dt, integrator, links=8, ks=ks, kd=kd)
"""


@pytest.mark.slow  # ~10 s of worker processes; the slow SIGTERM test below resumes a sweep too
def test_resume_redoes_nothing_finished(tmp_path, capsys):
    marker = tmp_path / "builds.txt"
    scene = tmp_path / "counting.py"
    scene.write_text(COUNTING.format(marker=str(marker)))
    out = tmp_path / "out"
    args = [str(scene), "--grid", "ks=1000,2000", "--seeds", "0,7", "--steps", "30",
            "--record", "every", "--jobs", "2", "--out", str(out)]
    assert sweep(*args) == 0
    capsys.readouterr()
    builds = marker.read_text().splitlines()
    assert len(builds) == 4
    assert str(os.getpid()) not in {line.split()[2] for line in builds}  # built in worker processes
    first = (out / "results.csv").read_text()
    rrds = sorted((out / "runs").glob("*.rrd"))
    assert len(rrds) == 4
    mtimes = {p: p.stat().st_mtime_ns for p in rrds}

    # rerun as is: nothing runs again, nothing is rewritten but the table, which stays the same
    assert sweep(*args, "--resume") == 0
    assert "4 runs: 4 ok, 0 unstable, 0 error (0 run now, 4 finished before)" in capsys.readouterr().out
    assert len(marker.read_text().splitlines()) == 4
    assert {p: p.stat().st_mtime_ns for p in rrds} == mtimes
    assert (out / "results.csv").read_text() == first

    # an interrupted sweep: only 2 rows made it to the table; resuming runs exactly the other 2
    lines = first.splitlines(keepends=True)
    (out / "results.csv").write_text("".join([lines[0], lines[1], lines[4]]))
    assert sweep(*args, "--resume") == 0
    assert "(2 run now, 2 finished before)" in capsys.readouterr().out
    assert len(marker.read_text().splitlines()) == 6
    kept = {table(out / "results.csv")[i]["recording"] for i in (0, 3)}
    assert len(kept) == 2
    for p in rrds:
        assert (p.stat().st_mtime_ns == mtimes[p]) == (f"runs/{p.name}" in kept)
    again = table(out / "results.csv")
    old = list(csv.DictReader(lines))
    assert without_wall_time(again) == without_wall_time(old)
    assert [again[i]["wall_time_s"] for i in (0, 3)] == [old[i]["wall_time_s"] for i in (0, 3)]
    assert [r["seed"] for r in again] == ["0", "7", "0", "7"]


# ---------------------------------------------------------------------------------------- failures
#: the rope, with no annotations (so nothing checks its parameters before build()) and build() failing
FAILING_ROPE = """
from particleviz.scenes import rope
DESCRIPTION = "the rope, failing in build() for links='x'"
metrics = rope.metrics
def build(seed=0, dt=None, integrator=None, ks=2000.0, links=40):
    if links == "x":
        raise TypeError("links must be a number")
    return rope.build(seed, dt, integrator, links=links, ks=ks)
"""


@pytest.mark.slow  # ~4 s; the error-row tests of test_sweep_faults stay in the test line
def test_an_unstable_corner_is_rows_and_the_sweep_completes(tmp_path, capsys):
    out = tmp_path / "out"
    scene = tmp_path / "failing_rope.py"
    scene.write_text(FAILING_ROPE)
    rc = cli.main(["sweep", str(scene), "--grid", "ks=2000,2e6", "--grid", "links=8,'x'", "--steps", "200",
                   "--jobs", "2", "--metric", "max_stretch", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    if importlib.util.find_spec("matplotlib") is not None:  # the plot leaves the failed runs out
        assert f"wrote {out / 'summary.png'}" in text
        assert (out / "summary.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "4 runs: 1 ok, 1 unstable, 2 error" in text
    assert "non-finite at step" in text
    rows = table(out / "results.csv")
    assert [(r["ks"], r["links"], r["outcome"]) for r in rows] == [
        ("2000", "8", "ok"), ("2000", "x", "error"),
        ("2000000.0", "8", "unstable"), ("2000000.0", "x", "error"),
    ]
    ok, bad, unstable, _ = rows
    assert ok["fail_step"] == "" and ok["energy_final"] != "" and ok["max_stretch"] != ""
    step, t = int(unstable["fail_step"]), float(unstable["fail_time"])
    assert 1 < step <= 200 and t == pytest.approx((step - 1) * 0.002)
    assert f"at step {step} " in unstable["message"]
    assert unstable["energy_final"] == "" and unstable["max_stretch"] == ""
    assert float(unstable["energy_peak"]) > 1e3 * float(ok["energy_peak"])  # it was blowing up
    assert bad["message"].startswith("TypeError:")


@pytest.mark.slow  # ~9-11 s: a sweep that records
def test_record_best_keeps_only_the_best_run(tmp_path, capsys):
    out = tmp_path / "out"
    assert sweep("rope", "--grid", "ks=300,1000,4000", "--set", "links=8", "--steps", "120", "--jobs", "2",
                 "--record", "best", "--metric", "max_stretch", "--out", str(out)) == 0
    text = capsys.readouterr().out
    rows = table(out / "results.csv")
    stretch = [float(r["max_stretch"]) for r in rows]
    best = int(np.argmin(stretch))
    assert best == 2  # the stiffest rope stretches least
    assert [bool(r["recording"]) for r in rows] == [i == best for i in range(3)]
    assert list((out / "runs").iterdir()) == [out / rows[best]["recording"]]
    assert f"best (smallest max_stretch): run {best}" in text
    _, frames = load_recording(out / rows[best]["recording"])
    assert frames[-1].step == 120
    # --maximize on the same table: nothing runs, the recording moves to the most stretched rope
    assert sweep("rope", "--grid", "ks=300,1000,4000", "--set", "links=8", "--steps", "120", "--record",
                 "best", "--metric", "max_stretch", "--maximize", "--resume", "--out", str(out)) == 0
    assert "(0 run now, 3 finished before)" in capsys.readouterr().out
    rows = table(out / "results.csv")
    assert [bool(r["recording"]) for r in rows] == [True, False, False]
    assert len(list((out / "runs").iterdir())) == 1


@pytest.mark.slow  # four pools of fresh processes: ~10 s
def test_a_run_that_kills_its_worker_process_is_one_error_row(tmp_path, capsys):
    scene = tmp_path / "fragile.py"
    scene.write_text(
        "import os, signal\n"
        "from particleviz.scenes import rope\n"
        "def build(seed=0, dt=None, integrator=None, k=1):\n"
        "    if k == 2:\n"
        "        os.kill(os.getpid(), signal.SIGKILL)  # like a segfault or the OOM killer\n"
        "    return rope.build(seed, dt, integrator, links=4)\n"
    )
    out = tmp_path / "out"
    assert sweep(str(scene), "--grid", "k=1,2,3", "--steps", "10", "--jobs", "2", "--out", str(out)) == 0
    capsys.readouterr()
    rows = table(out / "results.csv")
    assert [r["outcome"] for r in rows] == ["ok", "error", "ok"]
    assert "worker process running it died" in rows[1]["message"]


@pytest.mark.slow  # real runs long enough to be stopped half-way: ~20 s
def test_sigterm_stops_the_sweep_and_resume_finishes_it(tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "particleviz", "sweep", "rope", "--grid", "ks=500,1000,1500,2000,2500,3000",
           "--steps", "10000", "--jobs", "1", "--no-plot", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:  # the table has a first finished row
        if (out / "results.csv").exists() and len(table(out / "results.csv")) >= 1:
            break
        time.sleep(0.05)
    proc.terminate()
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "sweep stopped by SIGTERM" in err and "--resume" in err
    finished = len(table(out / "results.csv"))
    assert 1 <= finished < 6
    rc = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=300)
    assert rc.returncode == 0, rc.stderr
    assert f"({6 - finished} run now, {finished} finished before)" in rc.stdout
    assert [r["outcome"] for r in table(out / "results.csv")] == ["ok"] * 6
