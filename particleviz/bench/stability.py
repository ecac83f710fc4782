"""Stability: measured limits beside theory and the advisor, stiffness sweeps, long runs, collision stress.

    particleviz bench stability [--out DIR] [--full] [--jobs N] [--scheduler ADDR]

Sections (each a list of rows in ``stability.json`` / ``stability.csv``, summarised in ``stability.md``):

- ``oscillator``: the largest stable omega*dt on the undamped oscillator (x'' = -x, one particle on a
  zero-rest-length spring) for every integrator, by bisection on simulated runs (unstable = the largest
  amplitude in the last quarter of the run is more than twice that of the first quarter, or non-finite),
  at two run lengths N and 4N: a limit that shrinks with the run length (explicit Euler, midpoint) means
  unstable at every dt. Printed beside theory and the advisor's prediction. The adaptive pairs are run
  with their error control switched off (rtol = atol = 1e30: one substep per frame).
- ``cloth``: a pinned cloth under gravity (no colliders) for spring stiffness 1e2..1e6 N/m: the largest
  stable dt of each integrator by bisection (unstable = non-finite, or total energy rising more than
  m g L above its start within the run: the system is passive, so its true energy never rises), beside
  the advisor's prediction; implicit Euler is then run at 4x the largest explicit limit and at 1/30 s.
- ``drift``: energy drift of symplectic Euler, Verlet and RK4 over 1e6 steps (--full; quick: 2e4) on the
  oscillator (omega dt = 0.1) and the Kepler orbit (1000 steps per period).
- ``momentum``: a free cloth with internal forces only (springs), random velocities: change of total
  momentum and of the centre of mass's uniform motion, relative to sum m|v|, for every integrator.
- ``collisions``: 1e5 particles fired at up to 1000 m/s at planes, spheres and boxes (solid and
  containers): particles ending a step inside a collider (tolerance 1e-9 m), lost, duplicated or
  non-finite particles — all must be 0.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import particleviz as pv

from ..advisor import fastest_mode, stability_limit
from .sweep import default_jobs, run_tasks

INTEGRATORS = ["euler", "symplectic_euler", "midpoint", "verlet", "rk4", "implicit_euler"]
THEORY = {
    "euler": 0.0,
    "midpoint": 0.0,
    "symplectic_euler": 2.0,
    "verlet": 2.0,
    "rk4": 2 * math.sqrt(2),
    "implicit_euler": math.inf,
}
THEORY_TEXT = {
    "euler": "unstable for any dt",
    "midpoint": "unstable for any dt",
    "symplectic_euler": "2",
    "verlet": "2",
    "rk4": "2√2 = 2.828",
    "implicit_euler": "unbounded",
    "rk45": "\\|R(iy)\\| slightly > 1 for small y (weakly unstable); \\|R\\| ≤ 1 + 1e-9 up to 0.997",
    "dop853": "\\|R(iy)\\| ≤ 1 up to 5.96",
}


def make(name: str):
    from particleviz.integrators import DOP853, EmbeddedRK

    if name == "dop853":
        return DOP853(rtol=1e30, atol=1e30)
    if name in ("rk45", "rk23"):
        cls = type(pv.make_integrator(name))
        assert issubclass(cls, EmbeddedRK)  # the adaptive pairs take tolerances
        return cls(rtol=1e30, atol=1e30)
    return pv.make_integrator(name)


# ---------------------------------------------------------------------- oscillator limits
def oscillator_system(x0: float = 1.0, v0: float = 0.0, omega: float = 1.0, c: float = 0.0):
    s = pv.ParticleSystem(dim=2, capacity=2)
    s.add_particles([[0.0, 0.0], [x0, 0.0]], [[0.0, 0.0], [v0, 0.0]], masses=1.0, fixed=[True, False])
    s.add_force(pv.DampedSprings([[0, 1]], stiffness=omega * omega, damping=c, rest_lengths=0.0))
    return s


def oscillator_grows(name: str, a: float, steps: int) -> bool:
    """True when ``steps`` steps of omega*dt = ``a`` on x'' = -x grow the amplitude (see module docs)."""
    s = oscillator_system()
    integ = make(name)
    q = max(steps // 4, 1)
    first = last = 0.0
    Y = s.buffers().y
    with np.errstate(all="ignore"):
        for k in range(steps):
            integ.step(s, a)
            r = math.hypot(Y[0, 0, 1], Y[1, 0, 1])
            if not math.isfinite(r) or r > 1e6:
                return True
            if k < q:
                first = max(first, r)
            elif k >= steps - q:
                last = max(last, r)
    return last > 2.0 * first


def bisect_limit(grows, lo: float, hi: float, iterations: int) -> float:
    """Largest value in [lo, hi] (log bisection) for which ``grows`` is False; 0 / inf at the ends."""
    if grows(lo):
        return 0.0
    if not grows(hi):
        return math.inf
    for _ in range(iterations):
        mid = math.sqrt(lo * hi)
        if grows(mid):
            hi = mid
        else:
            lo = mid
    return lo


def oscillator_task(task: dict) -> dict:
    name, n = task["integrator"], task["steps"]
    t0 = time.perf_counter()
    if name == "implicit_euler":  # no bisection: it does not blow up at any step, so test a ladder
        grid = [0.1, 1.0, 10.0, 100.0, 1000.0]
        unstable = [a for a in grid if oscillator_grows(name, a, n)]
        m1 = m4 = math.inf if not unstable else min(unstable)
    else:
        m1 = bisect_limit(lambda a: oscillator_grows(name, a, n), 1e-3, 1e3, task["iterations"])
        m4 = bisect_limit(lambda a: oscillator_grows(name, a, 4 * n), 1e-3, 1e3, task["iterations"])
    predicted = stability_limit(make(name), 1.0, 0.0)
    shrinks = math.isfinite(m1) and m1 > 0 and m4 < 0.9 * m1
    measured = 0.0 if shrinks or m1 == 0.0 else m4
    return {
        "section": "oscillator",
        "integrator": name,
        "steps": n,
        "limit_N": m1,
        "limit_4N": m4,
        "measured": measured,
        "theory": THEORY.get(name, predicted),
        "theory_text": THEORY_TEXT.get(name, ""),
        "predicted": predicted,
        "shrinks_with_N": shrinks,
        "seconds": time.perf_counter() - t0,
    }


# ---------------------------------------------------------------------- cloth stiffness sweep
def cloth_system(ks: float, n: int, seed: int = 0):
    from .problems import build_cloth

    return build_cloth(seed, n=n, ks=ks, kd=0.8, colliders=False)


def cloth_unstable(name: str, ks: float, dt: float, n: int, steps: int) -> bool:
    s = cloth_system(ks, n)
    integ = pv.make_integrator(name)
    e0 = s.total_energy()
    scale = float(s.masses.sum() * 9.81 * 1.6)
    Y = s.buffers().y
    with np.errstate(all="ignore"):
        for k in range(steps):
            integ.step(s, dt)
            if (k % 10) == 9 or k == steps - 1:
                if not np.all(np.isfinite(Y[:, :, : s.n])):
                    return True
                e = s.total_energy()
                if not math.isfinite(e) or e > e0 + scale:
                    return True
    return False


def cloth_task(task: dict) -> dict:
    name, ks, n, steps = task["integrator"], task["ks"], task["n"], task["steps"]
    t0 = time.perf_counter()
    s = cloth_system(ks, n)
    modes = fastest_mode(s)
    predicted = stability_limit(pv.make_integrator(name), modes.omega_max, modes.damping)
    if modes.drag_rate > 0:
        predicted = min(predicted, stability_limit(pv.make_integrator(name), 0.0, modes.drag_rate))
    if name == "implicit_euler":
        measured = math.nan  # tested at the explicit methods' limits afterwards
    else:
        measured = bisect_limit(
            lambda dt: cloth_unstable(name, ks, dt, n, steps), 1e-7, 0.1, task["iterations"]
        )
    return {
        "section": "cloth",
        "integrator": name,
        "ks": ks,
        "n": n,
        "steps": steps,
        "measured_dt": measured,
        "predicted_dt": predicted,
        "omega_max": modes.omega_max,
        "damping": modes.damping,
        "ratio": predicted / measured if measured and math.isfinite(measured) else math.nan,
        "seconds": time.perf_counter() - t0,
    }


def implicit_check_task(task: dict) -> dict:
    ks, n, steps, dt = task["ks"], task["n"], task["steps"], task["dt"]
    t0 = time.perf_counter()
    unstable = cloth_unstable("implicit_euler", ks, dt, n, steps)
    return {
        "section": "cloth_implicit",
        "integrator": "implicit_euler",
        "ks": ks,
        "n": n,
        "steps": steps,
        "dt": dt,
        "stable": not unstable,
        "why": task["why"],
        "seconds": time.perf_counter() - t0,
    }


# ---------------------------------------------------------------------- long-run energy drift
def drift_task(task: dict) -> dict:
    from .problems import build_kepler, kepler_state

    name, problem, steps = task["integrator"], task["problem"], task["steps"]
    if problem == "oscillator":
        s = oscillator_system(1.0, 0.0)
        dt = 0.1
    else:
        s = build_kepler(0)
        dt = kepler_state()[2] / 1000
    integ = pv.make_integrator(name)
    e0 = s.total_energy()
    samples = 200
    every = max(steps // samples, 1)
    trace = []
    t0 = time.perf_counter()
    worst = 0.0
    for k in range(1, steps + 1):
        integ.step(s, dt)
        if k % every == 0 or k == steps:
            rel = (s.total_energy() - e0) / abs(e0)
            worst = max(worst, abs(rel))
            trace.append((k, rel))
    return {
        "section": "drift",
        "problem": problem,
        "integrator": name,
        "steps": steps,
        "dt": dt,
        "max_rel_energy_error": worst,
        "final_rel_energy_error": trace[-1][1],
        "trace": trace,
        "seconds": time.perf_counter() - t0,
    }


# ---------------------------------------------------------------------- momentum with internal forces
def momentum_task(task: dict) -> dict:
    from .problems import build_cloth

    name, steps = task["integrator"], task["steps"]
    s = pv.ParticleSystem(dim=3, capacity=64)
    tmp = build_cloth(0, n=8, ks=200.0, kd=0.2, colliders=False, pins=False)
    rng = np.random.default_rng(7)
    s.add_particles(
        tmp.positions, rng.normal(scale=0.5, size=(tmp.n, 3)), masses=rng.uniform(0.005, 0.02, tmp.n)
    )
    for f in tmp.forces:
        if isinstance(f, pv.DampedSprings):
            s.add_force(pv.DampedSprings(f.pairs, stiffness=f.ks, damping=f.kd, rest_lengths=f.rest))
    integ = pv.make_integrator(name)
    if name == "implicit_euler":
        integ = pv.ImplicitEuler(tol=1e-12)
    p0 = s.momentum()
    c0 = s.center_of_mass()
    M = float(s.masses.sum())
    scale0 = float(np.sum(s.masses * np.linalg.norm(s.velocities, axis=1)))
    dt = 2e-4 if name in ("euler", "midpoint") else 2e-3  # stable steps: round-off scales with the state
    worst_p = worst_c = 0.0
    for k in range(1, steps + 1):
        integ.step(s, dt)
        scale = max(scale0, float(np.sum(s.masses * np.linalg.norm(s.velocities, axis=1))))
        worst_p = max(worst_p, float(np.linalg.norm(s.momentum() - p0)) / scale)
        drift = s.center_of_mass() - (c0 + p0 / M * k * dt)
        worst_c = max(worst_c, float(np.linalg.norm(drift)) * M / (scale * k * dt))
    return {
        "section": "momentum",
        "integrator": name,
        "steps": steps,
        "dt": dt,
        "max_rel_momentum_change": worst_p,
        "max_rel_com_drift": worst_c,
    }


# ---------------------------------------------------------------------- collision stress
def collision_scene(kind: str, n: int, seed: int = 0):
    """``n`` particles fired at up to 1000 m/s at one collider; masses tag identities (all distinct)."""
    rng = np.random.default_rng(9000 + seed)
    s = pv.ParticleSystem(dim=3, capacity=n)
    speed = rng.uniform(0, 1000.0, (n, 1))
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    collider: pv.Collider
    if kind == "plane":
        x = rng.uniform(-5, 5, (n, 3))
        x[:, 2] = rng.uniform(0, 5, n)
        direction[:, 2] = -np.abs(direction[:, 2])  # downwards
        collider = pv.Plane(point=(0, 0, 0), normal=(0, 0, 1), restitution=0.5, friction=0.2)
    elif kind in ("sphere", "box"):
        x = rng.normal(size=(n, 3))
        x *= (rng.uniform(1.05, 5.0, n) / np.linalg.norm(x, axis=1))[:, None]
        if kind == "box":
            x *= 1.0 + 0.75 * (np.max(np.abs(x), axis=1, keepdims=True) < 1.05)  # start outside the box
        aim = -x / np.linalg.norm(x, axis=1, keepdims=True) + 0.4 * direction  # roughly at the centre
        direction = aim / np.linalg.norm(aim, axis=1, keepdims=True)
        collider = (
            pv.Sphere(center=(0, 0, 0), radius=1.0, restitution=0.5, friction=0.2)
            if kind == "sphere"
            else pv.Box(lower=(-1, -1, -1), upper=(1, 1, 1), restitution=0.5, friction=0.2)
        )
    elif kind == "sphere_container":
        x = rng.normal(size=(n, 3))
        x *= (rng.uniform(0, 4.9, n) / np.linalg.norm(x, axis=1))[:, None]
        collider = pv.Sphere(center=(0, 0, 0), radius=5.0, inside=True, restitution=0.5, friction=0.2)
    elif kind == "box_container":
        x = rng.uniform(-4.9, 4.9, (n, 3))
        collider = pv.Box(lower=(-5, -5, -5), upper=(5, 5, 5), inside=True, restitution=0.5, friction=0.2)
    else:
        raise ValueError(kind)
    masses = 1.0 + np.arange(n) * 1e-6
    s.add_particles(x, direction * speed, masses=masses)
    s.add_force(pv.Gravity((0, 0, -9.81)))
    s.add_collider(collider)
    return s, collider


def collision_task(task: dict) -> dict:
    kind, name, n, steps = task["collider"], task["integrator"], task["particles"], task["steps"]
    s, collider = collision_scene(kind, n)
    tags = s.masses.copy()
    sim = pv.Simulation(s, name, dt=1e-3)
    inside_total = 0
    worst_depth = 0.0
    max_jump = 0.0
    nonfinite = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        xprev = s.positions.copy()
        vmax = float(np.max(np.linalg.norm(s.velocities, axis=1)))
        sim.step()
        d = collider.signed_distance(s.positions)
        inside = d < -1e-9
        inside_total += int(np.count_nonzero(inside))
        worst_depth = max(worst_depth, float(-d.min()) if d.size else 0.0)
        nonfinite += int(np.count_nonzero(~np.all(np.isfinite(s.positions), axis=1)))
        jump = np.linalg.norm(s.positions - xprev, axis=1)
        max_jump = max(max_jump, float(jump.max() / ((vmax + 9.81e-3) * 1e-3 + 1e-12)))
    same = s.n == n and np.array_equal(np.sort(s.masses), np.sort(tags))
    return {
        "section": "collisions",
        "collider": kind,
        "integrator": name,
        "particles": n,
        "steps": steps,
        "inside_after_step": inside_total,
        "worst_penetration": max(worst_depth, 0.0),
        "lost_or_duplicated": 0 if same else abs(s.n - n) or -1,
        "nonfinite": nonfinite,
        "max_jump_over_vdt": max_jump,
        "seconds": time.perf_counter() - t0,
    }


# ---------------------------------------------------------------------- the whole benchmark
def stability_task(task: dict) -> dict | list:
    return {
        "oscillator": oscillator_task,
        "cloth": cloth_task,
        "cloth_implicit": implicit_check_task,
        "drift": drift_task,
        "momentum": momentum_task,
        "collisions": collision_task,
    }[task["section"]](task)


def build_tasks(full: bool) -> list[dict]:
    tasks: list[dict[str, Any]] = []
    for name in INTEGRATORS + ["rk45", "dop853"]:
        tasks.append(
            {"section": "oscillator", "integrator": name, "steps": 8000 if full else 2000, "iterations": 24}
        )
    for ks in np.geomspace(1e2, 1e6, 9) if full else np.geomspace(1e2, 1e6, 5):
        for name in INTEGRATORS:
            tasks.append(
                {
                    "section": "cloth",
                    "integrator": name,
                    "ks": float(ks),
                    "n": 12 if full else 8,
                    "steps": 400 if full else 200,
                    "iterations": 16 if full else 12,
                }
            )
    for problem in ("oscillator", "kepler"):
        for name in ("symplectic_euler", "verlet", "rk4"):
            tasks.append(
                {
                    "section": "drift",
                    "problem": problem,
                    "integrator": name,
                    "steps": 10**6 if full else 20_000,
                }
            )
    for name in INTEGRATORS:
        tasks.append({"section": "momentum", "integrator": name, "steps": 500 if full else 200})
    for kind in ("plane", "sphere", "box", "sphere_container", "box_container"):
        for name in ("symplectic_euler", "rk4"):
            tasks.append(
                {
                    "section": "collisions",
                    "collider": kind,
                    "integrator": name,
                    "particles": 100_000,
                    "steps": 100 if full else 20,
                }
            )
    weight = {"drift": 4, "cloth": 3, "oscillator": 2}
    tasks.sort(key=lambda t: -weight.get(t["section"], 0))
    return tasks


def implicit_tasks(cloth_rows: list[dict]) -> list[dict]:
    tasks = []
    for ks in sorted({r["ks"] for r in cloth_rows}):
        rows = [r for r in cloth_rows if r["ks"] == ks and r["integrator"] != "implicit_euler"]
        best = max((r["measured_dt"] for r in rows if math.isfinite(r["measured_dt"])), default=1e-3)
        n, steps = rows[0]["n"], rows[0]["steps"]
        for dt, why in ((4 * best, "4x the largest explicit limit"), (1 / 30, "a 1/30 s frame")):
            tasks.append(
                {"section": "cloth_implicit", "ks": ks, "n": n, "steps": steps, "dt": dt, "why": why}
            )
    return tasks


def _fmt(x: float) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    if math.isinf(x):
        return "∞"
    return f"{x:.4g}"


def summary_markdown(rows: list[dict], meta: dict) -> str:
    L = [
        "# Stability benchmark",
        "",
        f"Profile: {meta['profile']}; {meta['machine']}; {meta['elapsed']:.0f} s.",
        "",
        "## Undamped oscillator: largest stable ω·dt",
        "",
        "Bisection on simulated runs (amplitude doubling between the first and last quarter). "
        "Runs of N and 4N "
        "steps: a limit that shrinks with the run length means the method gains energy at every dt. "
        "'advisor' is `particleviz.advisor.stability_limit` "
        "(spectral radius of the measured one-step map).",
        "",
        "| integrator | theory | measured (N) | measured (4N) | verdict | advisor | measured / theory |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in (r for r in rows if r["section"] == "oscillator"):
        verdict = (
            "unstable at every dt (limit shrinks with run length)"
            if r["shrinks_with_N"] or r["measured"] == 0
            else (
                "stable at every dt tested (up to ω·dt = 1000)"
                if math.isinf(r["measured"])
                else f"ω·dt < {r['measured']:.4g}"
            )
        )
        th = r["theory"]
        ratio = r["measured"] / th if th and math.isfinite(th) and math.isfinite(r["measured"]) else math.nan
        L.append(
            f"| {r['integrator']} | {r['theory_text'] or _fmt(th)} | {_fmt(r['limit_N'])} "
            f"| {_fmt(r['limit_4N'])} "
            f"| {verdict} | {_fmt(r['predicted'])} | {_fmt(ratio)} |"
        )
    L += [
        "",
        "(rk45 and dop853 are run with error control off: one substep per frame; 'theory' is their "
        "stability polynomial on the imaginary axis, which the advisor evaluates.)",
        "",
        "## Cloth stiffness sweep: largest stable dt [s]",
        "",
        "Pinned cloth under gravity, no colliders, kd = 0.8 kg/s for every ks. Measured by bisection on runs "
        "of the stated length; predicted by the advisor from the scene (fastest mode + the integrator's "
        "one-step map).",
        "",
        "![cloth limits](cloth_limits.png)",
        "",
    ]
    cloth = [r for r in rows if r["section"] == "cloth"]
    ks_list = sorted({r["ks"] for r in cloth})
    names = [n for n in INTEGRATORS if n != "implicit_euler"]
    L.append(
        "| ks [N/m] | ω_max [rad/s] | "
        + " | ".join(f"{n} measured / advisor" for n in names)
        + " | implicit_euler |"
    )
    L.append("|---" * (len(names) + 3) + "|")
    imp = [r for r in rows if r["section"] == "cloth_implicit"]
    for ks in ks_list:
        cells = []
        om = ""
        for n in names:
            found = next((r for r in cloth if r["ks"] == ks and r["integrator"] == n), None)
            if found:
                om = f"{found['omega_max']:.4g}"
                cells.append(f"{_fmt(found['measured_dt'])} / {_fmt(found['predicted_dt'])}")
            else:
                cells.append("—")
        ir = [r for r in imp if r["ks"] == ks]
        icell = "; ".join(
            f"{'stable' if r['stable'] else 'UNSTABLE'} at {r['dt']:.3g} s ({r['why']})" for r in ir
        )
        L.append(f"| {ks:.3g} | {om} | " + " | ".join(cells) + f" | {icell} |")
    groups = ((("symplectic_euler", "verlet", "rk4"), "symplectic Euler, Verlet, RK4"),
              (("euler", "midpoint"), "explicit Euler, midpoint"))
    for group, label in groups:
        ratios = [r["ratio"] for r in cloth if r["integrator"] in group and math.isfinite(r["ratio"])]
        if ratios:
            L += [
                "",
                f"Advisor prediction / measured limit, {label} ({len(ratios)} cases): median "
                f"{np.median(ratios):.3f}, range {min(ratios):.3f}–{max(ratios):.3f}.",
            ]
    L += [
        "",
        "Explicit Euler and midpoint are stable only through damping; near their asymptotic limit (the "
        "advisor's figure) the growth per step is tiny, so a finite run measures a larger limit (as on the "
        "oscillator, where it shrinks with the run length). The advisor's figure is the safe one.",
    ]
    L += [
        "",
        "## Long runs: energy drift",
        "",
        "![energy drift](energy_drift.png)",
        "",
        "| problem | integrator | steps | dt | max \\|ΔE/E₀\\| | final ΔE/E₀ |",
        "|---|---|---|---|---|---|",
    ]
    for r in (r for r in rows if r["section"] == "drift"):
        L.append(
            f"| {r['problem']} | {r['integrator']} | {r['steps']} | {r['dt']:.4g} | "
            f"{r['max_rel_energy_error']:.3e} | {r['final_rel_energy_error']:.3e} |"
        )
    L += [
        "",
        "## Momentum with internal forces only (free cloth, springs)",
        "",
        "| integrator | steps | max \\|ΔP\\| / Σm\\|v\\| | max centre-of-mass drift (relative) |",
        "|---|---|---|---|",
    ]
    for r in (r for r in rows if r["section"] == "momentum"):
        L.append(
            f"| {r['integrator']} | {r['steps']} | {r['max_rel_momentum_change']:.2e} "
            f"| {r['max_rel_com_drift']:.2e} |"
        )
    L += [
        "",
        "## Collision stress (10⁵ particles, up to 1000 m/s, dt = 1 ms)",
        "",
        "| collider | integrator | steps | inside after a step | worst penetration [m] | lost/duplicated | "
        "non-finite | max \\|Δx\\| / (v_max dt) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in (r for r in rows if r["section"] == "collisions"):
        L.append(
            f"| {r['collider']} | {r['integrator']} | {r['steps']} | {r['inside_after_step']} | "
            f"{r['worst_penetration']:.2e} | {r['lost_or_duplicated']} | {r['nonfinite']} | "
            f"{r['max_jump_over_vdt']:.3f} |"
        )
    return "\n".join(L) + "\n"


def plot_outputs(rows: list[dict], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    cloth = [r for r in rows if r["section"] == "cloth"]
    if cloth:
        fig, ax = plt.subplots(figsize=(7, 4.8))
        cmap = plt.get_cmap("tab10")
        for i, name in enumerate(n for n in INTEGRATORS if n != "implicit_euler"):
            rr = sorted((r for r in cloth if r["integrator"] == name), key=lambda r: r["ks"])
            ks = [r["ks"] for r in rr]
            ax.loglog(ks, [r["measured_dt"] for r in rr], "o-", color=cmap(i), label=f"{name} measured")
            ax.loglog(ks, [r["predicted_dt"] for r in rr], "x--", color=cmap(i), alpha=0.7)
        imp = [r for r in rows if r["section"] == "cloth_implicit" and r["stable"]]
        if imp:
            ax.loglog(
                [r["ks"] for r in imp], [r["dt"] for r in imp], "k*", ms=9, label="implicit_euler stable"
            )
        ax.set_xlabel("spring stiffness ks [N/m]")
        ax.set_ylabel("largest stable dt [s] (x--: advisor)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(out / "cloth_limits.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    drift = [r for r in rows if r["section"] == "drift"]
    if drift:
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        for ax, problem in zip(axes, ("oscillator", "kepler"), strict=True):
            for r in (r for r in drift if r["problem"] == problem):
                k, e = zip(*r["trace"], strict=True)
                ax.loglog(k, np.maximum(np.abs(e), 1e-17), label=r["integrator"])
            ax.set_title(problem)
            ax.set_xlabel("step")
            ax.set_ylabel("|E - E0| / |E0|")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
        fig.tight_layout()
        paths.append(out / "energy_drift.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def write_outputs(rows: list[dict], meta: dict, out: Path) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "stability.json", "csv": out / "stability.csv", "md": out / "stability.md"}
    with open(paths["json"], "w") as fh:
        json.dump(
            {"meta": meta, "rows": rows},
            fh,
            indent=1,
            default=lambda o: o.item() if hasattr(o, "item") else str(o),
        )
    keys = sorted({k for r in rows for k in r if k != "trace"})
    with open(paths["csv"], "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in keys})
    for p in plot_outputs(rows, out):
        paths[p.stem] = p
    paths["md"].write_text(summary_markdown(rows, meta))
    return paths


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="particleviz bench stability", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="bench-out/stability")
    p.add_argument("--full", action="store_true")
    p.add_argument("--jobs", type=int, default=default_jobs())
    p.add_argument("--scheduler", default=None)
    p.add_argument(
        "--sections", default=None, help="comma-separated subset: oscillator,cloth,drift,momentum,collisions"
    )
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    tasks = build_tasks(a.full)
    if a.sections:
        want = set(a.sections.split(","))
        tasks = [t for t in tasks if t["section"] in want]
    rows = run_tasks(stability_task, tasks, jobs=a.jobs, scheduler=a.scheduler, label="stability")
    cloth = [r for r in rows if r["section"] == "cloth"]
    if cloth:
        rows += run_tasks(
            stability_task, implicit_tasks(cloth), jobs=a.jobs, scheduler=a.scheduler, label="implicit checks"
        )
    order = ["oscillator", "cloth", "cloth_implicit", "drift", "momentum", "collisions"]
    rows.sort(key=lambda r: order.index(r["section"]))
    meta = {
        "profile": "full" if a.full else "quick",
        "jobs": a.jobs,
        "scheduler": a.scheduler,
        "machine": f"{platform.machine()} {os.cpu_count()} cores, python {platform.python_version()}",
        "elapsed": time.perf_counter() - t0,
    }
    paths = write_outputs(rows, meta, Path(a.out))
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    bad = [
        r
        for r in rows
        if r["section"] == "collisions"
        and (r["inside_after_step"] or r["lost_or_duplicated"] or r["nonfinite"])
    ]
    bad += [r for r in rows if r["section"] == "cloth_implicit" and not r["stable"]]
    for r in bad:
        print(f"FAILED CHECK: {r}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
