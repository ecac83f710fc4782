"""Work against error: every integrator (and scipy's solve_ivp as the peer) on problems with known truth.

    particleviz bench accuracy [--out DIR] [--full] [--jobs N] [--scheduler ADDR] [--problems a,b]

For every problem of :mod:`particleviz.bench.problems` and every method over a sweep of steps (fixed-step
integrators) or tolerances (adaptive ones, atol = rtol), it measures the wall time (best of repeats), the
force evaluations (``system.force_evaluations``; scipy's ``nfev``), the largest position error at the end
time (Euclidean, metres) and the energy error (|E(T) - E_true(T)| / |E_true|). scipy (RK45, DOP853,
LSODA, Radau — the latter two within a time budget) integrates the same equations: its right-hand side is
whichever is faster of (a) ``system.eval_derivative`` of the same particleviz system (the compiled force
pass, reshaped in place, no copy in) and (b) an equivalent vectorised numpy function; the one used is
recorded per row (``rhs``). Radau gets the Jacobian's sparsity pattern on spring problems.

Outputs in DIR (default ``bench-out/accuracy``): ``accuracy.csv``, ``accuracy.json`` (every point plus
metadata), ``<problem>.png`` (log-log error against wall time, one curve per method, scipy dashed) and
``summary.md`` (for error targets 1e-3, 1e-6, 1e-9 the fastest method and its time relative to scipy's
fastest), with a head-to-head re-timing on the chain: the fastest particleviz configuration reaching
error <= 1e-6 against scipy's DOP853 at its fastest such configuration, interleaved, best of 5, serially.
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

from .problems import Problem, Truth, angular_momentum, jac_sparsity, problems, system_energy
from .sweep import default_jobs, run_tasks

FIXED = ["euler", "symplectic_euler", "midpoint", "verlet", "rk4", "implicit_euler"]
ADAPTIVE = ["rk23", "rk45", "dop853"]
SCIPY = ["RK45", "DOP853", "LSODA", "Radau"]
TARGETS = (1e-3, 1e-6, 1e-9)
#: a position error (m) above which a finite run counts as diverged (the scenes are a few metres across)
DIVERGED = 1e2


class BudgetExceeded(Exception):
    """A run took longer than its time budget."""


def make_integrator(name: str, rtol: float | None = None):
    from particleviz.integrators import DOP853, INTEGRATORS, EmbeddedRK

    table = dict(INTEGRATORS)
    table.setdefault("dop853", DOP853)
    cls = table[name]
    if rtol is not None:
        if not issubclass(cls, EmbeddedRK):
            raise TypeError(f"{name} takes no tolerance: it is not an adaptive method")
        return cls(rtol=rtol, atol=rtol, max_substeps=10**8)
    return cls()


# ---------------------------------------------------------------------- running one configuration
def _finite(system) -> bool:
    return bool(np.all(np.isfinite(system.buffers().y[:, :, : system.n])))


def run_particleviz(problem: Problem, seed: int, method: str, param: float, budget: float = math.inf):
    """Integrate ``problem`` with a particleviz integrator: (system, seconds, force evaluations, status).

    ``param`` is the number of steps (fixed-step methods, or frames for collider problems) or rtol.
    """
    from particleviz import Simulation, StabilityError

    system = problem.build(seed)
    adaptive = method in ADAPTIVE
    integ = make_integrator(method, param if adaptive else None)
    T = problem.T
    ev0 = system.force_evaluations
    status = "ok"
    t0 = time.perf_counter()
    try:
        if problem.colliders:
            if not adaptive:
                steps = int(param)
            elif problem.frame_dt is None:
                raise ValueError(f"problem {problem.name} has colliders but no frame_dt")
            else:
                steps = max(1, int(round(T / problem.frame_dt)))
            sim = Simulation(system, integ, dt=T / steps)
            chunk = 64
            done = 0
            while done < steps:
                k = min(chunk, steps - done)
                sim.run(steps=k)
                done += k
                if time.perf_counter() - t0 > budget:
                    raise BudgetExceeded
        elif adaptive:
            integ.step(system, T)
        else:
            steps = int(param)
            h = T / steps
            step = integ.step
            for k in range(steps):
                step(system, h)
                if (k & 255) == 255:
                    if time.perf_counter() - t0 > budget:
                        raise BudgetExceeded
                    if not _finite(system):
                        break
    except StabilityError:
        status = "diverged"
    except BudgetExceeded:
        status = "timeout"
    except (RuntimeError, FloatingPointError, ValueError) as exc:
        status = f"failed: {exc}"[:200]
    seconds = time.perf_counter() - t0
    if status == "ok" and not _finite(system):
        status = "diverged"
    return system, seconds, system.force_evaluations - ev0, status


_RHS_CACHE: dict = {}


def scipy_rhs(problem: Problem, seed: int, system):
    """(fun, kind): the faster of the particleviz force pass and the numpy function for this problem."""
    n, dim = system.n, system.dim
    out = system.new_buffer()
    if system.capacity != n:
        raise ValueError("benchmark systems are built with capacity == n")

    def pv_fun(t, y):
        system.eval_derivative(y.reshape(2, dim, n), t, out)
        return out.reshape(-1).copy()

    key = (problem.name, seed)
    candidates = {"particleviz eval_derivative": pv_fun}
    if problem.numpy_rhs is not None:
        candidates["numpy"] = problem.numpy_rhs(system)
    if key not in _RHS_CACHE:
        y0 = system.get_state()
        timing: dict[str, float] = {}
        for kind, fun in candidates.items():
            fun(0.0, y0)
            best = math.inf
            for _ in range(3):
                t0 = time.perf_counter()
                for _ in range(100):
                    fun(0.0, y0)
                best = min(best, (time.perf_counter() - t0) / 100)
            timing[kind] = best
        _RHS_CACHE[key] = min(timing, key=timing.__getitem__)
    kind = _RHS_CACHE[key]
    return candidates[kind], kind


def run_scipy(
    problem: Problem,
    seed: int,
    method: str,
    rtol: float,
    budget: float = math.inf,
    rtol_atol: float | None = None,
):
    """solve_ivp on the same equations; returns (system at the end state, seconds, nfev, status, rhs kind)."""
    from scipy.integrate import solve_ivp

    system = problem.build(seed)
    fun, kind = scipy_rhs(problem, seed, system)
    start = time.perf_counter()
    calls = [0]

    def counted(t, y):
        calls[0] += 1
        if (calls[0] & 63) == 0 and time.perf_counter() - start > budget:
            raise BudgetExceeded
        return fun(t, y)

    y0 = system.get_state()
    options = {}
    if method in ("Radau", "BDF") and problem.name in ("chain",):
        options["jac_sparsity"] = jac_sparsity(system)
    atol = rtol if rtol_atol is None else rtol_atol
    status = "ok"
    start = time.perf_counter()
    try:
        sol = solve_ivp(counted, (0.0, problem.T), y0, method=method, rtol=rtol, atol=atol, **options)
        seconds = time.perf_counter() - start
        if not sol.success:
            status = f"failed: {sol.message}"[:200]
        y_end = sol.y[:, -1]
        nfev = int(sol.nfev)
    except BudgetExceeded:
        seconds = time.perf_counter() - start
        status, y_end, nfev = "timeout", y0, calls[0]
    system.set_state(y_end)
    system.time = problem.T
    return system, seconds, nfev, status, kind


# ---------------------------------------------------------------------- one task = one configuration
def _errors(system, truth: Truth) -> dict:
    x = system.positions
    pos_err = float(np.max(np.linalg.norm(x - truth.positions, axis=1)))
    energy = system_energy(system)
    e_err = abs(energy - truth.energy) / max(abs(truth.energy), 1e-300)
    out = {"pos_error": pos_err, "energy_error": float(e_err)}
    if truth.angular_momentum is not None:
        L = angular_momentum(system)
        scale = max(float(np.linalg.norm(truth.angular_momentum)), 1e-300)
        out["angmom_error"] = float(np.linalg.norm(L - truth.angular_momentum) / scale)
    return out


_WARM: set = set()


def accuracy_task(task: dict) -> dict:
    """Run one configuration (best of ``repeats``) and return its row."""
    probs = problems(task.get("full", False))
    problem = probs[task["problem"]]
    truth: Truth = task["truth"]
    method, param, seed = task["method"], task["param"], task.get("seed", 0)
    is_scipy = method.startswith("scipy:")
    budget = float(task.get("budget", 60.0))
    repeats = int(task.get("repeats", 3))
    row = {
        "problem": problem.name,
        "method": method,
        "family": "scipy" if is_scipy else "particleviz",
        "seed": seed,
        "rhs": "",
        "steps": "",
        "dt": "",
        "rtol": "",
    }
    adaptive = is_scipy or method in ADAPTIVE
    if adaptive:
        row["rtol"] = param
        if problem.colliders:
            row["dt"] = problem.frame_dt
    else:
        row["steps"] = int(param)
        row["dt"] = problem.T / int(param)
    # warm-up (compiled kernels, caches) on a short run, untimed
    if (problem.name, method) not in _WARM:
        short = Problem(**{**problem.__dict__, "T": problem.T * 1e-3})
        if is_scipy:
            run_scipy(short, seed, method[6:], 1e-3, budget=5.0)
        else:
            run_particleviz(short, seed, method, 1e-3 if adaptive else 2, budget=5.0)
        _WARM.add((problem.name, method))
    best: tuple[Any, float, int, str] | None = None
    times: list[float] = []
    for _ in range(max(1, repeats)):
        if is_scipy:
            system, seconds, evals, status, kind = run_scipy(problem, seed, method[6:], param, budget=budget)
            row["rhs"] = kind
        else:
            system, seconds, evals, status = run_particleviz(problem, seed, method, param, budget=budget)
            row["rhs"] = "particleviz"
        times.append(seconds)
        if best is None or seconds < best[1]:
            best = (system, seconds, evals, status)
        if status != "ok" or sum(times) > float(task.get("repeat_budget", 2.0)):
            break
    assert best is not None  # the loop ran at least once
    system, seconds, evals, status = best
    row.update({"wall_time": min(times), "repeats": len(times), "force_evals": int(evals), "status": status})
    if status == "ok":
        row.update(_errors(system, truth))
        if not row["pos_error"] < DIVERGED:  # finite but blown up: not a point on the work-precision curve
            row["status"] = "diverged"
    else:
        row.update({"pos_error": math.nan, "energy_error": math.nan})
    if truth.angular_momentum is not None:
        row.setdefault("angmom_error", math.nan)
    return row


# ---------------------------------------------------------------------- references
def _cached_reference(problem: Problem, seed: int, cache_dir: Path | None, tag: str, compute) -> Truth:
    """The end state from ``cache_dir/reference_{tag}.npz`` when present, else ``compute()`` (which
    returns ``(system, source)``) saved there."""
    path = cache_dir / f"reference_{tag}.npz" if cache_dir else None
    system = problem.build(seed)
    if path is not None and path.exists():
        data = np.load(path)
        if data["y"].size == system.state_size():
            system.set_state(data["y"])
            return Truth(system.positions.copy(), system_energy(system), source=str(data["source"]))
    system, source = compute()
    if path is not None:
        np.savez(path, y=system.get_state(), source=source)
    return Truth(system.positions.copy(), system_energy(system), source=source)


def chain_reference(problem: Problem, seed: int, cache_dir: Path | None) -> Truth:
    """scipy DOP853 at rtol = atol = 1e-12 on the particleviz right-hand side (cached in ``cache_dir``)."""

    def compute():
        sys_end, seconds, nfev, status, kind = run_scipy(problem, seed, "DOP853", 1e-12)
        if status != "ok":
            raise RuntimeError(f"chain reference failed: {status}")
        return sys_end, f"scipy DOP853 rtol=atol=1e-12 ({nfev} evaluations, {seconds:.1f} s, rhs: {kind})"

    return _cached_reference(problem, seed, cache_dir, f"chain_seed{seed}_T{problem.T:g}", compute)


def cloth_reference(problem: Problem, seed: int, cache_dir: Path | None) -> Truth:
    """RK4 at a step 8x smaller than the smallest benchmarked one."""
    steps = 8 * max(problem.steps)

    def compute():
        system, seconds, _, status = run_particleviz(problem, seed, "rk4", steps)
        if status != "ok":
            raise RuntimeError(f"cloth reference failed: {status}")
        return system, f"rk4, {steps} steps (dt = {problem.T / steps:.3g} s), {seconds:.1f} s"

    return _cached_reference(problem, seed, cache_dir, f"cloth_seed{seed}_steps{steps}", compute)


def truth_for(problem: Problem, seed: int, cache_dir: Path | None) -> Truth:
    if problem.truth is not None:
        return problem.truth(seed)
    if problem.name == "chain":
        return chain_reference(problem, seed, cache_dir)
    if problem.name == "cloth":
        return cloth_reference(problem, seed, cache_dir)
    raise ValueError(f"no truth for {problem.name}")


# ---------------------------------------------------------------------- the sweep
def _fixed_params(problem: Problem, method: str, full: bool) -> list[int]:
    steps = list(problem.steps)
    cap = {"implicit_euler": 4096 if not full else 16384}.get(method)
    if problem.name == "cloth" and method in ("euler", "midpoint"):
        cap = 2000 if not full else 8000
    if cap:
        steps = [s for s in steps if s <= cap]
    if problem.name == "cloth" and method == "implicit_euler":
        steps = sorted({*steps, 125, 250})
    return steps


def _adaptive_params(problem: Problem, method: str) -> list[float]:
    rtols = list(problem.rtols)
    floor = {
        "rk23": 1e-9,
        "scipy:RK45": 1e-11,
        "rk45": 1e-11,
        "scipy:LSODA": 1e-11,
        "scipy:Radau": 1e-10,
    }.get(method, 0.0)
    return [r for r in rtols if r >= floor]


def build_tasks(probs: dict[str, Problem], truths: dict, full: bool, seeds=(0,), methods=None) -> list[dict]:
    tasks = []
    budget = 120.0 if full else 8.0
    for name, problem in probs.items():
        for seed in seeds:
            truth = truths[(name, seed)]
            base = {
                "problem": name,
                "full": full,
                "seed": seed,
                "truth": truth,
                "budget": budget,
                "repeats": 3,
            }
            for m in FIXED:
                if methods and m not in methods:
                    continue
                for steps in _fixed_params(problem, m, full):
                    tasks.append({**base, "method": m, "param": steps})
            for m in ADAPTIVE:
                if methods and m not in methods:
                    continue
                for rtol in _adaptive_params(problem, m):
                    tasks.append({**base, "method": m, "param": rtol})
            if problem.scipy:
                for sm in SCIPY:
                    m = "scipy:" + sm
                    if methods and m not in methods and sm not in methods:
                        continue
                    for rtol in _adaptive_params(problem, m):
                        tasks.append({**base, "method": m, "param": rtol})
    # expensive first, for load balance
    weight = {"chain": 3, "cloth": 2}
    tasks.sort(key=lambda t: -weight.get(t["problem"], 0))
    return tasks


# ---------------------------------------------------------------------- summaries
def fastest(rows: list[dict], target: float, family: str | None = None, method: str | None = None):
    ok = [
        r
        for r in rows
        if r["status"] == "ok"
        and r["pos_error"] <= target
        and (family is None or r["family"] == family)
        and (method is None or r["method"] == method)
    ]
    return min(ok, key=lambda r: r["wall_time"]) if ok else None


def _label(r: dict) -> str:
    if r is None:
        return "—"
    p = f"rtol {r['rtol']:.0e}" if r["rtol"] != "" else f"{r['steps']} steps"
    return f"{r['method']} ({p})"


def _param(row: dict):
    return row["rtol"] if row["rtol"] != "" else row["steps"]


def head_to_head(
    problem: Problem, truth: Truth, pv_rows: list[dict], sp_rows: list[dict], repeats: int = 5
) -> dict:
    """Re-time candidate configurations interleaved in this process (best of ``repeats`` each).

    The sweep's times are noisy when jobs share the cores; here every candidate that reached the target
    is run again, round-robin, and the fastest of each side is compared.
    """

    def run(row):
        if row["family"] == "scipy":
            s, t, ev, st, kind = run_scipy(problem, row["seed"], row["method"][6:], row["rtol"])
        else:
            s, t, ev, st = run_particleviz(problem, row["seed"], row["method"], _param(row))
            kind = "particleviz"
        return s, t, ev, kind

    cands = pv_rows + sp_rows
    for r in cands:  # warm
        run(r)
    times: dict[int, list[float]] = {id(r): [] for r in cands}
    last = {}
    for _ in range(repeats):
        for r in cands:
            s, t, ev, kind = run(r)
            times[id(r)].append(t)
            last[id(r)] = (s, ev, kind)

    def best(rows):
        r = min(rows, key=lambda r: min(times[id(r)]))
        s, ev, kind = last[id(r)]
        return r, min(times[id(r)]), _errors(s, truth)["pos_error"], ev, kind

    pr, pt, pe, pev, _ = best(pv_rows)
    sr, st, se, sev, skind = best(sp_rows)
    out = {
        "problem": problem.name,
        "particleviz": _label(pr),
        "scipy": _label(sr),
        "particleviz_time": pt,
        "scipy_time": st,
        "particleviz_error": pe,
        "scipy_error": se,
        "particleviz_evals": pev,
        "scipy_evals": sev,
        "scipy_rhs": skind,
        "speedup": st / pt,
        "repeats": repeats,
        "candidates": [_label(r) for r in cands],
    }
    same = [r for r in pv_rows if r["method"] == "dop853"]
    if same:
        dr, dt, de, dev, _ = best(same)
        out.update(
            {
                "dop853": _label(dr),
                "dop853_time": dt,
                "dop853_error": de,
                "dop853_evals": dev,
                "dop853_speedup": st / dt,
            }
        )
    return out


def write_outputs(rows: list[dict], meta: dict, out: Path, probs: dict[str, Problem]) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    keys = [
        "problem",
        "method",
        "family",
        "seed",
        "steps",
        "dt",
        "rtol",
        "wall_time",
        "repeats",
        "force_evals",
        "pos_error",
        "energy_error",
        "angmom_error",
        "status",
        "rhs",
    ]
    paths = {"csv": out / "accuracy.csv", "json": out / "accuracy.json", "md": out / "summary.md"}
    with open(paths["csv"], "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in keys})
    with open(paths["json"], "w") as fh:
        json.dump({"meta": meta, "rows": rows}, fh, indent=1, default=_json_default)
    for name in probs:
        paths[f"png:{name}"] = plot_problem(rows, name, out / f"{name}.png", probs[name])
    paths["md"].write_text(summary_markdown(rows, meta, probs, out))
    return paths


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def plot_problem(rows: list[dict], name: str, path: Path, problem: Problem) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5.2))
    methods = sorted({r["method"] for r in rows if r["problem"] == name})
    cmap = plt.get_cmap("tab20")
    for i, m in enumerate(methods):
        pts = sorted(
            (
                (r["wall_time"], max(r["pos_error"], 1e-16))
                for r in rows
                if r["problem"] == name
                and r["method"] == m
                and r["status"] == "ok"
                and np.isfinite(r["pos_error"])
            ),
            key=lambda p: p[0],
        )
        if not pts:
            continue
        t, e = zip(*pts, strict=True)
        scipy_curve = m.startswith("scipy:")
        ax.loglog(
            t,
            e,
            "--" if scipy_curve else "-",
            marker="s" if scipy_curve else "o",
            ms=3.5,
            color=cmap(i % 20),
            label=m,
        )
    for tgt in TARGETS:
        ax.axhline(tgt, color="0.8", lw=0.8, zorder=0)
    lo, hi = ax.get_ylim()
    ax.set_ylim(max(lo, 1e-16), min(hi, 10 * DIVERGED))
    ax.set_xlabel("wall time [s] (best of repeats)")
    ax.set_ylabel("max position error at T [m]")
    ax.set_title(f"{name}: {problem.description}"[:110], fontsize=8)
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def summary_markdown(rows: list[dict], meta: dict, probs: dict[str, Problem], out: Path) -> str:
    lines = [
        "# Accuracy benchmark (work against error)",
        "",
        f"Profile: {meta['profile']}; jobs {meta['jobs']}"
        f"{'; scheduler ' + meta['scheduler'] if meta.get('scheduler') else ''}; "
        f"{meta['machine']}; {meta['elapsed']:.0f} s.",
        "",
        "Error = largest Euclidean position error of any particle at the end time T, in metres. "
        "Times are wall seconds, best of repeats, measured in the same run. scipy's right-hand side "
        "is the faster of the particleviz force pass (`system.eval_derivative`) and a vectorised "
        "numpy function (column `rhs` of the CSV).",
        "",
    ]
    for name, problem in probs.items():
        lines += [
            f"## {name}",
            "",
            f"{problem.description}. Truth: {meta['truth'].get(name, problem.reference)}.",
            "",
            f"![{name}]({name}.png)",
            "",
            "| error target | fastest method | time [s] | force evals | scipy's fastest | scipy time [s] "
            "| time / scipy's |",
            "|---|---|---|---|---|---|---|",
        ]
        prow = [r for r in rows if r["problem"] == name]
        for tgt in TARGETS:
            best = fastest(prow, tgt)
            sp = fastest(prow, tgt, family="scipy")
            bpv = fastest(prow, tgt, family="particleviz")
            ratio = f"{bpv['wall_time'] / sp['wall_time']:.2f} (particleviz's best)" if bpv and sp else "—"
            lines.append(
                f"| {tgt:.0e} | {_label(best)} | {best['wall_time']:.4f} | {best['force_evals']} | "
                f"{_label(sp)} | {sp['wall_time']:.4f} | {ratio} |"
                if best and sp
                else f"| {tgt:.0e} | {_label(best)} | {best['wall_time']:.4f} | {best['force_evals']} "
                "| — | — | — |"
                if best
                else f"| {tgt:.0e} | not reached | | | {_label(sp)} | | |"
            )
        okrows = [r for r in prow if r["status"] == "ok"]
        if okrows:
            low = min(okrows, key=lambda r: r["pos_error"])
            bad = sum(r["status"] != "ok" for r in prow)
            lines += ["", f"Smallest error reached: {low['pos_error']:.2e} m by {_label(low)}; "
                      f"{bad} of {len(prow)} runs diverged, timed out or failed."]
        lines.append("")
    h2h = meta.get("head_to_head")
    if h2h:
        verdict = "met" if h2h["speedup"] > 1 and h2h["particleviz_error"] <= 1e-6 else "NOT met"
        lines += [
            "## Goal: chain, error <= 1e-6, particleviz vs scipy DOP853 (re-timed head to head)",
            "",
            f"Interleaved in one process, best of {h2h['repeats']}: **{h2h['particleviz']}** "
            f"{h2h['particleviz_time']:.4f} s ({h2h['particleviz_evals']} force evaluations, error "
            f"{h2h['particleviz_error']:.2e} m) against **{h2h['scipy']}** {h2h['scipy_time']:.4f} s "
            f"({h2h['scipy_evals']} evaluations, error {h2h['scipy_error']:.2e} m, rhs: {h2h['scipy_rhs']}) "
            f"— particleviz is **{h2h['speedup']:.2f}x** faster: goal {verdict}."
            + (
                f" Same method on both sides: particleviz {h2h['dop853']} {h2h['dop853_time']:.4f} s "
                f"({h2h['dop853_evals']} evaluations, error {h2h['dop853_error']:.2e} m), "
                f"{h2h['dop853_speedup']:.2f}x faster than scipy's DOP853."
                if "dop853" in h2h
                else ""
            ),
            "",
            "Candidates re-timed (every scipy DOP853 tolerance that reached 1e-6, particleviz's "
            "three fastest and its best dop853): " + ", ".join(h2h["candidates"]) + ".",
            "",
        ]
    rec = meta.get("recommendation")
    if rec:
        lines += ["## Which integrator for what accuracy (chain)", "", rec, ""]
    return "\n".join(lines)


def recommendation(rows: list[dict], problem: str = "chain") -> str:
    prow = [r for r in rows if r["problem"] == problem and r["family"] == "particleviz"]
    out = []
    for tgt in TARGETS:
        b = fastest(prow, tgt)
        if b:
            how = f"rtol {b['rtol']:.0e}" if b["rtol"] != "" else f"{b['dt']:.3g} s steps"
            out.append(
                f"- error ~{tgt:.0e} m: `{b['method']}` ({how}, "
                f"{b['wall_time'] * 1e3:.0f} ms, {b['force_evals']} force passes)"
            )
        else:
            out.append(f"- error ~{tgt:.0e} m: not reached by any particleviz integrator in this sweep")
    out.append(
        "- stiff springs at large frame steps (error ~1e-2 and worse, stability first): `implicit_euler`"
    )
    return "\n".join(out)


# ---------------------------------------------------------------------- command line
def parse_args(argv):
    p = argparse.ArgumentParser(prog="particleviz bench accuracy", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="bench-out/accuracy", help="output folder")
    p.add_argument("--full", action="store_true", help="the full profile (longer sweeps)")
    p.add_argument("--jobs", type=int, default=default_jobs(), help="local worker processes")
    p.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler")
    p.add_argument("--problems", default=None, help="comma-separated subset of problems")
    p.add_argument("--methods", default=None, help="comma-separated subset of methods")
    p.add_argument("--seeds", default="0", help="comma-separated seeds")
    p.add_argument("--no-head-to-head", action="store_true")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    t0 = time.perf_counter()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    probs = problems(a.full)
    if a.problems:
        want = a.problems.split(",")
        unknown = [w for w in want if w not in probs]
        if unknown:
            print(f"unknown problem(s) {unknown}; choose from {', '.join(probs)}", file=sys.stderr)
            return 2
        probs = {k: v for k, v in probs.items() if k in want}
    methods = a.methods.split(",") if a.methods else None
    seeds = [int(s) for s in a.seeds.split(",")]
    truths = {}
    for name, problem in probs.items():
        for seed in seeds:
            truths[(name, seed)] = truth_for(problem, seed, out)
    tasks = build_tasks(probs, truths, a.full, seeds, methods)
    print(
        f"accuracy: {len(tasks)} configurations on {len(probs)} problems, "
        f"{'dask ' + a.scheduler if a.scheduler else str(a.jobs) + ' process(es)'}",
        file=sys.stderr,
    )
    rows = run_tasks(accuracy_task, tasks, jobs=a.jobs, scheduler=a.scheduler, label="accuracy")
    order = {m: i for i, m in enumerate(FIXED + ADAPTIVE + ["scipy:" + s for s in SCIPY])}
    rows.sort(
        key=lambda r: (
            list(probs).index(r["problem"]),
            order.get(r["method"], 99),
            r["seed"],
            -(r["steps"] or 0) if r["steps"] != "" else -math.log10(r["rtol"]),
        )
    )
    meta = {
        "profile": "full" if a.full else "quick",
        "jobs": a.jobs,
        "scheduler": a.scheduler,
        "machine": f"{platform.machine()} {os.cpu_count()} cores, python {platform.python_version()}",
        "truth": {name: truths[(name, seeds[0])].source for name in probs},
    }
    if "chain" in probs and not a.no_head_to_head:
        chain_rows = [r for r in rows if r["problem"] == "chain" and r["seed"] == seeds[0]]
        ok = [r for r in chain_rows if r["status"] == "ok" and r["pos_error"] <= 1e-6]
        pv_ok = sorted((r for r in ok if r["family"] == "particleviz"), key=lambda r: r["wall_time"])
        pv_cands = pv_ok[:3] + [r for r in pv_ok[3:] if r["method"] == "dop853"][:2]
        sp_cands = [r for r in ok if r["method"] == "scipy:DOP853"]
        if pv_cands and sp_cands:
            meta["head_to_head"] = head_to_head(
                probs["chain"], truths[("chain", seeds[0])], pv_cands, sp_cands
            )
        meta["recommendation"] = recommendation(rows)
    meta["elapsed"] = time.perf_counter() - t0
    paths = write_outputs(rows, meta, out, probs)
    print(f"wrote {paths['csv']}, {paths['json']}, {paths['md']} and {len(probs)} plots in {out}")
    h = meta.get("head_to_head")
    if h:
        print(
            f"chain, error <= 1e-6: {h['particleviz']} {h['particleviz_time']:.4f} s vs {h['scipy']} "
            f"{h['scipy_time']:.4f} s -> {h['speedup']:.2f}x"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
