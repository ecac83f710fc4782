"""Accuracy benchmark: the DOP853 integrator's order, the problems' truths, the sweep runners, end to end."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from butcher import order_condition_residuals, rooted_trees

import particleviz as pv
from particleviz.bench import accuracy, problems, sweep
from particleviz.integrators import DOP853


# ---------------------------------------------------------------------- DOP853
def test_rooted_tree_counts():
    counts = [sum(1 for t in rooted_trees(k)) for k in range(1, 9)]
    assert counts == [1, 2, 4, 8, 17, 37, 85, 200]  # cumulative A000081: 1, 1, 2, 4, 9, 20, 48, 115


def test_dop853_tableau_satisfies_order_conditions():
    A, b, c = DOP853.A, DOP853.b, DOP853.c
    assert np.allclose(A.sum(axis=1), c, atol=1e-15)
    assert order_condition_residuals(A, b, 8).max() < 1e-13  # all 200 trees to order 8
    assert order_condition_residuals(A, b, 9).max() > 1e-8  # and not order 9
    assert order_condition_residuals(A, b - DOP853.e, 5).max() < 1e-13  # embedded 5th order
    assert order_condition_residuals(A, b - DOP853.e3, 3).max() < 1e-13  # embedded 3rd order
    assert np.array_equal(A[-1], b) and c[-1] == 1.0  # FSAL


def _oscillator_error(steps: int, T: float = 4.0) -> float:
    s = problems.build_oscillator(0)
    truth = problems.oscillator_truth(0, False, T)
    integ = DOP853(rtol=1e30, atol=1e30)  # error control off: one substep per frame
    for _ in range(steps):
        integ.step(s, T / steps)
    return float(np.max(np.linalg.norm(s.positions - truth.positions, axis=1)))


def test_dop853_converges_with_order_8():
    steps = [12, 16, 24, 32]
    errs = [_oscillator_error(k) for k in steps]
    slopes = np.diff(np.log(errs)) / np.diff(np.log(1.0 / np.array(steps)))
    assert np.all(slopes > 7.3), (errs, slopes)
    assert np.all(slopes < 9.0), (errs, slopes)


@pytest.mark.parametrize("rtol", [1e-6, 1e-9])
def test_dop853_adaptive_meets_tolerance_on_kepler(rtol):
    s = problems.build_kepler(0)
    truth = problems.kepler_truth(0)
    integ = DOP853(rtol=rtol, atol=rtol)
    integ.step(s, problems.kepler_state()[2])
    err = np.max(np.linalg.norm(s.positions - truth.positions, axis=1))
    assert err < 1e3 * rtol
    assert integ.accepted > 10
    L = problems.angular_momentum(s)
    assert np.linalg.norm(L - truth.angular_momentum) / np.linalg.norm(truth.angular_momentum) < 1e3 * rtol


def test_dop853_in_a_simulation_and_fsal_after_edits():
    a = problems.build_chain(0, n=30)
    b = problems.build_chain(0, n=30)
    sa = pv.Simulation(a, DOP853(rtol=1e-8, atol=1e-8), dt=0.01)
    sb = pv.Simulation(b, DOP853(rtol=1e-8, atol=1e-8), dt=0.01)
    sa.run(steps=5)
    sb.run(steps=5)
    b.set_state(b.get_state())  # an edit: the cached first stage must be recomputed, identically
    sa.run(steps=5)
    sb.run(steps=5)
    assert np.array_equal(a.get_state(), b.get_state())


# ---------------------------------------------------------------------- problems
def test_analytic_truths_match_a_tight_dop853_run():
    probs = problems.problems()
    for name in ("projectile", "oscillator", "damped_oscillator", "kepler"):
        p = probs[name]
        s = p.build(1)
        DOP853(rtol=1e-12, atol=1e-12).step(s, p.T)
        truth = p.truth(1)
        assert np.max(np.linalg.norm(s.positions - truth.positions, axis=1)) < 1e-8, name
        assert abs(problems.system_energy(s) - truth.energy) < 1e-8 * max(1.0, abs(truth.energy)), name


@pytest.mark.parametrize("name", ["projectile", "oscillator", "damped_oscillator", "kepler", "chain"])
def test_numpy_rhs_equals_the_particleviz_derivative(name):
    p = problems.problems()[name]
    s = p.build(0)
    fun = p.numpy_rhs(s)
    y = s.get_state()
    assert np.allclose(fun(0.0, y), s.derivative(), rtol=1e-12, atol=1e-12)


def test_jac_sparsity_covers_the_finite_difference_jacobian():
    s = problems.build_chain(0, n=12)
    fun = problems.spring_rhs(s)
    y = s.get_state() + 1e-3 * np.random.default_rng(0).normal(size=s.state_size())
    J = np.zeros((y.size, y.size))
    f0 = fun(0.0, y)
    for k in range(y.size):
        yk = y.copy()
        yk[k] += 1e-7
        J[:, k] = (fun(0.0, yk) - f0) / 1e-7
    pattern = problems.jac_sparsity(s).toarray() != 0
    assert not np.any((np.abs(J) > 1e-6) & ~pattern)


# ---------------------------------------------------------------------- runners
def _square(task):
    return task["x"] ** 2


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity on this platform")
def test_default_jobs_follow_the_cpus_the_process_may_use():
    """A process pinned to one CPU (as taskset or a container's cpuset pins it) gets one worker by default,
    in the benches' --jobs too, not one per core of the machine."""
    code = ("from particleviz.bench import sweep, accuracy; import sys; "
            "print(sweep.default_jobs(), accuracy.parse_args([]).jobs)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         preexec_fn=lambda: os.sched_setaffinity(0, {min(os.sched_getaffinity(0))}))
    assert out.stdout.split() == ["1", "1"], out.stdout + out.stderr


def test_run_tasks_serial_and_processes_keep_order():
    tasks = [{"x": i} for i in range(7)]
    assert sweep.run_tasks(_square, tasks, jobs=1, progress=False) == [i * i for i in range(7)]
    assert sweep.run_tasks(_square, tasks, jobs=2, progress=False) == [i * i for i in range(7)]


def test_run_tasks_on_a_local_dask_cluster():
    import dask.distributed as distributed
    # in-process workers on a real TCP scheduler at 127.0.0.1 (what --scheduler ADDRESS connects to)
    with distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=2,
        processes=False,
        host="127.0.0.1",
        protocol="tcp",
        dashboard_address=None,
    ) as cluster:
        tasks = [{"x": i} for i in range(5)]
        assert sweep.run_tasks(_square, tasks, scheduler=cluster.scheduler_address, progress=False) == [
            0,
            1,
            4,
            9,
            16,
        ]
        # a real benchmark task through the cluster
        p = problems.problems()["oscillator"]
        task = {
            "problem": "oscillator",
            "method": "rk4",
            "param": 64,
            "seed": 0,
            "truth": p.truth(0),
            "repeats": 1,
        }
        (row,) = sweep.run_tasks(
            accuracy.accuracy_task, [task], scheduler=cluster.scheduler_address, progress=False
        )
    assert row["status"] == "ok" and 0 < row["pos_error"] < 1e-2 and row["force_evals"] == 4 * 64


def test_accuracy_task_rows():
    p = problems.problems()["kepler"]
    truth = p.truth(0)
    row = accuracy.accuracy_task(
        {
            "problem": "kepler",
            "method": "scipy:DOP853",
            "param": 1e-8,
            "seed": 0,
            "truth": truth,
            "repeats": 1,
        }
    )
    assert row["status"] == "ok" and row["family"] == "scipy" and row["pos_error"] < 1e-5
    assert row["rhs"] in ("numpy", "particleviz eval_derivative")
    assert row["angmom_error"] < 1e-6
    row = accuracy.accuracy_task(
        {"problem": "kepler", "method": "euler", "param": 64, "seed": 0, "truth": truth, "repeats": 1}
    )
    assert row["status"] in ("ok", "diverged")
    row = accuracy.accuracy_task(
        {
            "problem": "oscillator",
            "method": "verlet",
            "param": 100,
            "seed": 0,
            "truth": problems.problems()["oscillator"].truth(0),
            "repeats": 2,
        }
    )
    assert row["force_evals"] in (100, 101, 200, 201)  # verlet caches the acceleration between steps


def test_budget_stops_a_long_scipy_run():
    p = problems.problems()["chain"]
    system, seconds, nfev, status, kind = accuracy.run_scipy(p, 0, "RK45", 1e-10, budget=0.05)
    assert status == "timeout" and seconds < 2.0


@pytest.mark.slow  # the whole quick benchmark with its scipy references (~20 s)
def test_accuracy_benchmark_end_to_end(tmp_path):
    out = tmp_path / "acc"
    code = accuracy.main(
        [
            "--out",
            str(out),
            "--problems",
            "oscillator,kepler",
            "--methods",
            "rk4,dop853,scipy:DOP853",
            "--jobs",
            "1",
        ]
    )
    assert code == 0
    rows = list(csv.DictReader(open(out / "accuracy.csv")))
    assert {r["problem"] for r in rows} == {"oscillator", "kepler"}
    assert {r["method"] for r in rows} == {"rk4", "dop853", "scipy:DOP853"}
    ok = [r for r in rows if r["status"] == "ok"]
    assert len(ok) > 0.9 * len(rows)
    for r in ok:
        assert (
            float(r["wall_time"]) > 0 and int(r["force_evals"]) > 0 and math.isfinite(float(r["pos_error"]))
        )
    data = json.load(open(out / "accuracy.json"))
    assert len(data["rows"]) == len(rows) and data["meta"]["profile"] == "quick"
    # rk4's error falls with the fourth power of the step
    rk4 = sorted(
        (int(r["steps"]), float(r["pos_error"]))
        for r in ok
        if r["problem"] == "oscillator" and r["method"] == "rk4"
    )
    (s1, e1), (s2, e2) = rk4[2], rk4[3]
    assert 3.5 < math.log(e1 / e2) / math.log(s2 / s1) < 4.5
    import matplotlib.image as mpimg

    for name in ("oscillator", "kepler"):
        img = mpimg.imread(out / f"{name}.png")
        assert img.shape[0] > 100 and img.shape[1] > 100
    md = (out / "summary.md").read_text()
    assert "| 1e-06 |" in md and "## kepler" in md and "oscillator.png" in md


def test_bench_dispatch(capsys):
    from particleviz.bench import main

    assert main(["--help"]) == 0
    assert main(["nope"]) == 2
    assert main(["accuracy", "--help"]) == 0
    assert "particleviz bench accuracy" in capsys.readouterr().out
