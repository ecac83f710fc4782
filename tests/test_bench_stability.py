"""Stability benchmark: measured limits against theory, stiffness sweep, drift, momentum, collision stress."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from particleviz.bench import stability


@pytest.mark.parametrize(
    "name,theory", [("symplectic_euler", 2.0), ("verlet", 2.0), ("rk4", 2 * math.sqrt(2))]
)
def test_oscillator_limit_by_bisection_within_a_few_percent(name, theory):
    measured = stability.bisect_limit(lambda a: stability.oscillator_grows(name, a, 1500), 1e-2, 1e2, 18)
    assert measured == pytest.approx(theory, rel=0.02)


@pytest.mark.parametrize("name", ["euler", "midpoint"])
def test_unstable_methods_limit_shrinks_with_run_length(name):
    short = stability.bisect_limit(lambda a: stability.oscillator_grows(name, a, 500), 1e-3, 1e2, 14)
    long = stability.bisect_limit(lambda a: stability.oscillator_grows(name, a, 4000), 1e-3, 1e2, 14)
    assert long < 0.85 * short
    assert stability.oscillator_grows(name, 0.5, 4000)


def test_implicit_euler_is_stable_at_huge_steps():
    for a in (1.0, 100.0, 1000.0):
        assert not stability.oscillator_grows("implicit_euler", a, 300)


def test_oscillator_task_row_has_theory_measured_and_advisor():
    row = stability.oscillator_task({"integrator": "verlet", "steps": 800, "iterations": 14})
    assert row["measured"] == pytest.approx(2.0, rel=0.01)
    assert row["predicted"] == pytest.approx(2.0, rel=1e-6)
    row = stability.oscillator_task({"integrator": "euler", "steps": 400, "iterations": 10})
    assert row["measured"] == 0.0 and row["predicted"] == 0.0


def test_cloth_implicit_stable_where_every_explicit_method_diverges():
    ks, n, steps = 1e5, 6, 120
    dt = 2e-3  # several times every explicit limit at this stiffness (rk4's is ~3e-4 s)
    for name in ("euler", "symplectic_euler", "midpoint", "verlet", "rk4"):
        assert stability.cloth_unstable(name, ks, dt, n, steps), name
    assert not stability.cloth_unstable("implicit_euler", ks, dt, n, steps)
    assert not stability.cloth_unstable("implicit_euler", ks, 1 / 30, n, steps)


def test_energy_drift_symplectic_bounded_rk4_drifts():
    rows = {
        name: stability.drift_task({"problem": "oscillator", "integrator": name, "steps": 4000})
        for name in ("symplectic_euler", "verlet", "rk4")
    }
    # symplectic methods: bounded oscillation of O(h) / O(h^2) at omega h = 0.1
    assert rows["symplectic_euler"]["max_rel_energy_error"] < 0.06
    assert rows["verlet"]["max_rel_energy_error"] < 3e-3
    # RK4 loses energy monotonically: the final error is (almost) its largest
    rk4 = rows["rk4"]
    assert rk4["final_rel_energy_error"] < 0
    assert abs(rk4["final_rel_energy_error"]) > 0.99 * rk4["max_rel_energy_error"]


@pytest.mark.parametrize("name", ["euler", "symplectic_euler", "midpoint", "verlet", "rk4", "implicit_euler"])
def test_momentum_with_internal_forces_only(name):
    row = stability.momentum_task({"integrator": name, "steps": 60})
    assert row["max_rel_momentum_change"] < 1e-12
    assert row["max_rel_com_drift"] < 1e-10


# symplectic Euler fuses each collider kind into its own compiled variant (7-14 s each): the default run
# keeps it on the plane and RK4 on every kind
@pytest.mark.parametrize("name,kind", [
    pytest.param(n, k, marks=pytest.mark.slow) if n == "symplectic_euler" and k != "plane" else (n, k)
    for n in ("symplectic_euler", "rk4")
    for k in ("plane", "sphere", "box", "sphere_container", "box_container")])
def test_collision_stress_nothing_inside_lost_or_duplicated(kind, name):
    row = stability.collision_task({"collider": kind, "integrator": name, "particles": 20_000, "steps": 6})
    assert row["inside_after_step"] == 0
    assert row["lost_or_duplicated"] == 0
    assert row["nonfinite"] == 0
    assert row["max_jump_over_vdt"] <= 1.0 + 1e-9


@pytest.mark.slow  # ~5 s warm, but ~30 s with an empty numba cache: its own per-particle-mass variants
def test_collision_stress_full_size():
    """The issue's figure: 1e5 particles at up to 1000 m/s."""
    for kind in ("plane", "sphere", "box", "sphere_container", "box_container"):
        row = stability.collision_task(
            {"collider": kind, "integrator": "symplectic_euler", "particles": 100_000, "steps": 20}
        )
        assert row["inside_after_step"] == 0 and row["lost_or_duplicated"] == 0


@pytest.mark.slow  # ~5-8 s: the whole small benchmark; its tasks are tested above
def test_stability_benchmark_end_to_end_small(tmp_path, monkeypatch):
    """The whole pipeline with a trimmed task list: files written and parsed back."""
    real = stability.build_tasks

    def small(full):
        tasks = real(full)
        keep = []
        for t in tasks:
            if t["section"] == "oscillator" and t["integrator"] in ("verlet", "euler", "implicit_euler"):
                keep.append({**t, "steps": 400, "iterations": 10})
            elif (
                t["section"] == "cloth"
                and t["ks"] in (1e2, 1e4)
                and t["integrator"] in ("rk4", "implicit_euler")
            ):
                keep.append({**t, "n": 5, "steps": 60, "iterations": 6})
            elif t["section"] == "drift" and t["integrator"] == "verlet":
                keep.append({**t, "steps": 500})
            elif t["section"] == "momentum" and t["integrator"] == "rk4":
                keep.append({**t, "steps": 20})
            elif t["section"] == "collisions" and t["integrator"] == "rk4" and t["collider"] == "sphere":
                keep.append({**t, "particles": 2000, "steps": 3})
        return keep

    monkeypatch.setattr(stability, "build_tasks", small)
    out = tmp_path / "stab"
    assert stability.main(["--out", str(out), "--jobs", "1"]) == 0
    data = json.load(open(out / "stability.json"))
    sections = {r["section"] for r in data["rows"]}
    assert sections == {"oscillator", "cloth", "cloth_implicit", "drift", "momentum", "collisions"}
    assert all(r["stable"] for r in data["rows"] if r["section"] == "cloth_implicit")
    md = (out / "stability.md").read_text()
    assert "verlet" in md and "largest stable ω·dt" in md
    assert (out / "cloth_limits.png").stat().st_size > 1000 and (
        out / "energy_drift.png"
    ).stat().st_size > 1000
    rows = (out / "stability.csv").read_text().splitlines()
    assert len(rows) == len(data["rows"]) + 1
    osc = {r["integrator"]: r for r in data["rows"] if r["section"] == "oscillator"}
    assert osc["verlet"]["measured"] == pytest.approx(2.0, rel=0.02)
    assert np.isinf(osc["implicit_euler"]["measured"])
