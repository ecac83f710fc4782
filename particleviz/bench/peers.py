"""``particleviz bench peers``: particleviz against a hand-written numba reference, Taichi and Warp on the
issue-10 scenes (:mod:`.peer_scenes`), float64, each tool in its own process, interleaved, in one run.

- **rain** (scene A): 10⁶ particles with masses 0.5-1.5 kg, gravity, drag, ground plane with restitution
  0.5 and friction 0.2, symplectic Euler at dt = 1e-3 s, started mid-fall with 30 % resting on the
  ground; particle-steps per second.
- **cloth**: 256² particles of 1 g, structural, shear and bend springs (ks = 1000 N/m, kd = 0.1 kg/s),
  two pinned corners, gravity, symplectic Euler at dt = 1e-4 s; spring evaluations per second.

For every scene and thread count, each tool runs in a fresh process (a subprocess per tool per
configuration; over ``rounds`` rounds in rotating order, best kept). A worker builds the scene from the
shared seed, runs ``check_steps`` steps (this includes compiling) and saves the final state, then times
``repeats`` runs of ``steps`` steps, each from the same initial state (after the tool's one-off
warm-up: nothing for the peers, whose setup is their ``load``; particleviz's first step, which takes
the snapshot ``Simulation.reset`` returns to, timed apart as ``warm_s``), and keeps the best. The parent
compares every tool's checked state with particleviz's (same thread count) and reports the largest
difference in position and velocity: the tools compute the same physics, so the rates compare like
with like. One exception: on the rain the peers keep the previous contact model (a drop that ends a
step below the ground is put back on it and reflected there), while particleviz locates the impact in
the step; the drops that land during the check differ by part of a step's travel (2.5e-3 m measured),
the rest to round-off.

particleviz runs through its public API (``pv.ParticleSystem``, forces, colliders, ``Simulation.run``),
as a user's script does. Taichi and Warp are optional (``pip install 'particleviz[peers]'``); a tool that
is not installed gets a row that says so. Warp runs CPU kernels on one thread, so it has no 2-thread
figure.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from . import peer_scenes as sc

#: tool -> (what it needs importable, label in the table)
TOOLS = {
    "particleviz": (None, "particleviz `Simulation.run`"),
    "numba": (None, "hand-written numba (SoA, branch-free contact; CSR gather)"),
    "taichi": ("taichi", "Taichi (CPU, f64)"),
    "warp": ("warp", "Warp (CPU, f64)"),
}
SCENES = ("rain", "cloth")
#: per-scene unit of work: particle-steps (rain), spring evaluations (cloth)
UNITS = {"rain": "particle-steps/s", "cloth": "spring evaluations/s"}

FULL: dict[str, Any] = dict(rain_n=1_000_000, cloth_side=256, steps={"rain": 20, "cloth": 40},
            check_steps={"rain": 20, "cloth": 40}, repeats=3, rounds=2)
QUICK: dict[str, Any] = dict(rain_n=20_000, cloth_side=24, steps={"rain": 20, "cloth": 20},
             check_steps={"rain": 40, "cloth": 40}, repeats=2, rounds=1)
WORKER_TIMEOUT_S = 900


# --------------------------------------------------------------------------- particleviz, public API
class ParticlevizRain:
    """Scene A as a particleviz user runs it: :func:`peer_scenes.rain_simulation` then ``sim.run``."""

    max_threads = None

    def __init__(self, threads: int) -> None:
        import particleviz as pv

        pv.set_threads(threads)

    def load(self, state: sc.RainState) -> None:
        self.sim = sc.rain_simulation(state, "plane", masses=True)

    def warm(self) -> None:
        """One step before the timer: a new Simulation's first step takes a snapshot of the state (for
        ``reset``), 0.1-0.5 s at 10^6 particles here, a one-off cost like the peers' setup; its time
        is reported as ``warm_s``."""
        self.sim.run(steps=1)

    def run(self, steps: int) -> None:
        self.sim.run(steps=steps)

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        s = self.sim.system
        return s.positions.T.copy(), s.velocities.T.copy()


class ParticlevizCloth(ParticlevizRain):
    """The cloth as a particleviz user runs it: :func:`peer_scenes.cloth_simulation` then ``sim.run``."""

    # a runner loads its own scene's state only (the rain's base class takes a RainState)
    def load(self, state: sc.ClothState) -> None:  # type: ignore[override]
        self.sim = sc.cloth_simulation(state)


def _runner(tool: str, scene: str, threads: int):
    """The runner object of ``tool`` for ``scene`` (imports the tool)."""
    if tool == "particleviz":
        return (ParticlevizRain if scene == "rain" else ParticlevizCloth)(threads)
    if tool == "numba":
        from . import peer_numba

        return (peer_numba.NumbaRain if scene == "rain" else peer_numba.NumbaCloth)(threads)
    if tool == "taichi":
        from . import peer_taichi

        peer_taichi.init(threads)
        return (peer_taichi.TaichiRain if scene == "rain" else peer_taichi.TaichiCloth)(threads)
    if tool == "warp":
        from . import peer_warp

        return (peer_warp.WarpRain if scene == "rain" else peer_warp.WarpCloth)(threads)
    raise ValueError(f"unknown tool {tool!r}; choose from {', '.join(TOOLS)}")


def tool_version(tool: str) -> str:
    """The version string of ``tool`` (imports it)."""
    if tool == "particleviz":
        import particleviz

        return particleviz.__version__
    if tool == "numba":
        import numba

        return numba.__version__
    if tool == "taichi":
        from . import peer_taichi

        return peer_taichi.version()
    from . import peer_warp

    return peer_warp.version()


def installed(tool: str) -> bool:
    need = TOOLS[tool][0]
    return need is None or importlib.util.find_spec(need) is not None


def max_threads(tool: str) -> int | None:
    """The most threads ``tool``'s CPU backend uses (None: as many as asked)."""
    return 1 if tool == "warp" else None


# --------------------------------------------------------------------------- the worker (own process)
def work(spec: dict) -> dict:
    """Run one tool on one scene in this process (see the module docstring); returns the result dict."""
    scene, size, seed = spec["scene"], int(spec["size"]), int(spec["seed"])
    state = sc.rain_state(size, seed) if scene == "rain" else sc.cloth_state(size, seed)
    units = state.springs if isinstance(state, sc.ClothState) else state.n
    t0 = time.perf_counter()
    runner = _runner(spec["tool"], scene, int(spec["threads"]))
    runner.load(state)
    runner.run(int(spec["check_steps"]))
    x, v = runner.result()
    first = time.perf_counter() - t0
    if spec.get("check_path"):
        np.save(spec["check_path"], np.stack([x, v]))
    steps, best, best_cpu, wall, cpu = int(spec["steps"]), np.inf, np.inf, 0.0, 0.0
    setup = np.inf
    for _ in range(int(spec["repeats"])):
        runner.load(state)
        t = time.perf_counter()
        runner.warm()
        setup = min(setup, time.perf_counter() - t)
        t, c = time.perf_counter(), time.process_time()
        runner.run(steps)
        dt, dc = time.perf_counter() - t, time.process_time() - c
        best, best_cpu, wall, cpu = min(best, dt), min(best_cpu, dc), wall + dt, cpu + dc
    # cores_used: the process's CPU seconds over wall seconds in the timed runs (all its threads), which
    # shows how many cores a tool really kept busy (e.g. ~1 for Warp's CPU backend); rate_per_cpu_s: work
    # per CPU second of the process, which other processes taking the CPU do not lower (sharing the
    # memory bus still does); for one thread it is the figure to compare on a busy machine
    return {"status": "ok", "rate": units * steps / best, "seconds_per_step": best / steps,
            "rate_per_cpu_s": units * steps / best_cpu, "first_run_s": first, "warm_s": setup,
            "cores_used": cpu / wall,
            "version": tool_version(spec["tool"]), "units": units}


def _spawn(spec: dict, folder: Path) -> dict:
    """Run :func:`work` for ``spec`` in a fresh Python process; its result, or an error row."""
    out = folder / "result.json"
    out.unlink(missing_ok=True)
    cmd = [sys.executable, "-m", "particleviz.bench.peers", "--worker", json.dumps(spec),
           "--result", str(out)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=WORKER_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return {"status": "error", "message": f"worker timed out after {WORKER_TIMEOUT_S} s"}
    if proc.returncode != 0 or not out.exists():
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        return {"status": "error", "message": f"worker exited with {proc.returncode}: " + " | ".join(tail)}
    return json.loads(out.read_text())


# --------------------------------------------------------------------------- the comparison
def run(quick: bool = False, threads: list[int] | None = None, tools: list[str] | None = None,
        rain_n: int | None = None, cloth_side: int | None = None, rounds: int | None = None,
        repeats: int | None = None, seed: int = 0, log=None) -> dict:
    """Measure every tool on both scenes at every thread count; returns the JSON-ready result.

    ``rows``: one per (scene, tool, threads) with ``status`` "ok" (``rate`` in units of the scene per
    second, ``cores_used`` CPU over wall seconds of the timed runs, ``max_dx`` m and ``max_dv`` m/s
    against particleviz's state after ``check_steps`` steps),
    "missing" (not installed), "unsupported" (more threads than the tool uses) or "error".
    """
    cfg = dict(QUICK if quick else FULL)
    threads = threads or [1, 2]
    tools = tools or list(TOOLS)
    for t in tools:
        if t not in TOOLS:
            raise ValueError(f"unknown tool {t!r}; choose from {', '.join(TOOLS)}")
    for th in threads:
        if isinstance(th, bool) or not isinstance(th, int) or th < 1:
            raise ValueError(f"threads must be positive integers, got {th!r}")
    sizes = {"rain": rain_n or cfg["rain_n"], "cloth": cloth_side or cfg["cloth_side"]}
    rounds = rounds or cfg["rounds"]
    repeats = repeats or cfg["repeats"]
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    rows: list[dict] = []
    versions: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="pv-peers-") as tmp:
        folder = Path(tmp)
        for scene in SCENES:
            for th in threads:
                best: dict[str, dict] = {}
                checks: dict[str, Path] = {}
                for rnd in range(rounds):
                    order = tools[rnd % len(tools):] + tools[:rnd % len(tools)]
                    for tool in order:
                        if not installed(tool):
                            best[tool] = {"status": "missing", "message": f"{TOOLS[tool][0]} not installed: "
                                          "pip install 'particleviz[peers]'"}
                            continue
                        limit = max_threads(tool)
                        if limit is not None and th > limit:
                            why = f"runs CPU kernels on {limit} thread: no {th}-thread figure"
                            best[tool] = {"status": "unsupported", "message": why}
                            continue
                        check = folder / f"{scene}-{tool}-{th}.npy" if rnd == 0 else None
                        spec = {"tool": tool, "scene": scene, "size": sizes[scene], "threads": th,
                                "steps": cfg["steps"][scene], "check_steps": cfg["check_steps"][scene],
                                "repeats": repeats, "seed": seed,
                                "check_path": str(check) if check else None}
                        res = _spawn(spec, folder)
                        log(f"  {scene} {tool} {th} thread(s) round {rnd + 1}: "
                            + (f"{res['rate'] / 1e6:.1f} M {UNITS[scene]}" if res["status"] == "ok"
                               else res["message"]))
                        if res["status"] == "ok":
                            versions[tool] = res["version"]
                            if check is not None:
                                checks[tool] = check
                            prev = best.get(tool)
                            if prev is None or prev["status"] != "ok" or res["rate"] > prev["rate"]:
                                best[tool] = res
                        elif tool not in best:
                            best[tool] = res
                ref = np.load(checks["particleviz"]) if "particleviz" in checks else None
                for tool in tools:
                    row = {"scene": scene, "size": sizes[scene], "tool": tool, "threads": th, **best[tool]}
                    if ref is not None and tool in checks:
                        state = np.load(checks[tool])
                        row["max_dx"] = float(np.max(np.abs(state[0] - ref[0])))
                        row["max_dv"] = float(np.max(np.abs(state[1] - ref[1])))
                    rows.append(row)
                for path in checks.values():
                    path.unlink(missing_ok=True)
    return {"config": {"sizes": sizes, "threads": threads, "tools": tools, "rounds": rounds,
                       "repeats": repeats, "steps": cfg["steps"], "check_steps": cfg["check_steps"],
                       "seed": seed, "quick": quick, "load_average": os.getloadavg()},
            "versions": versions, "rows": rows}


# --------------------------------------------------------------------------- report
def _find(result: dict, scene: str, tool: str, th: int) -> dict | None:
    for r in result["rows"]:
        if (r["scene"], r["tool"], r["threads"]) == (scene, tool, th):
            return r
    return None


def _rate(row: dict | None) -> str:
    if row is None:
        return ""
    return f"{row['rate'] / 1e6:,.0f} M" if row["status"] == "ok" else "—"


def _label(result: dict, tool: str) -> str:
    label = TOOLS[tool][1]
    version = result["versions"].get(tool)
    if tool in ("taichi", "warp") and version:
        name, rest = label.split(" ", 1)
        return f"{name} {version} {rest}"
    return label


def _size_label(scene: str, size: int) -> str:
    if scene == "cloth":
        return f"cloth {size}²"
    exp = int(round(np.log10(size)))
    return f"rain 10{str(exp).translate(str.maketrans('0123456789', '⁰¹²³⁴⁵⁶⁷⁸⁹'))}" if 10**exp == size \
        else f"rain {size:,}"


def markdown(result: dict) -> str:
    """The comparison table, the ratios of particleviz to each peer, and the notes on skipped rows."""
    cfg = result["config"]
    threads, tools = cfg["threads"], cfg["tools"]
    th_label = " / ".join(str(t) for t in threads)
    head = ["tool"] + [f"{_size_label(s, cfg['sizes'][s])}, {UNITS[s]}, {th_label} threads" for s in SCENES]
    steps = cfg["check_steps"]
    head.append(f"max \\|Δx\\| m, \\|Δv\\| m/s vs particleviz (rain after {steps['rain']} steps; "
                f"cloth after {steps['cloth']})")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    notes = []
    for tool in tools:
        cells = [_label(result, tool)]
        diffs = []
        for scene in SCENES:
            rows = [_find(result, scene, tool, th) for th in threads]
            cells.append(" / ".join(_rate(r) for r in rows))
            ok = [r for r in rows if r and "max_dx" in r]
            if tool == "particleviz":
                diffs.append("reference")
            elif ok:
                diffs.append(f"{max(r['max_dx'] for r in ok):.1e}, {max(r['max_dv'] for r in ok):.1e}")
            else:
                diffs.append("—")
            for r in rows:
                if r and r["status"] != "ok":
                    note = f"{_label(result, tool)}: {r['message']}"
                    if note not in notes:
                        notes.append(note)
        cells.append("reference" if tool == "particleviz" else "; ".join(diffs))
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "particleviz ÷ each peer, same run (> 1: particleviz is faster):", ""]
    cols = [f"{s} {th} thread{'s' if th > 1 else ''}" for s in SCENES for th in threads]
    lines += ["| peer | " + " | ".join(cols) + " |", "|" + "---|" * (len(cols) + 1)]
    for tool in tools:
        if tool == "particleviz":
            continue
        cells = [_label(result, tool)]
        for s in SCENES:
            for th in threads:
                mine, peer = _find(result, s, "particleviz", th), _find(result, s, tool, th)
                if mine and peer and mine["status"] == "ok" and peer["status"] == "ok":
                    cells.append(f"{mine['rate'] / peer['rate']:.2f}×")
                else:
                    cells.append("—")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Per CPU second of each worker process (other processes taking the CPU do not lower "
              "it; sharing the memory bus does), and the cores each tool kept busy in its timed runs "
              f"(CPU seconds over wall seconds), {th_label} threads:", "",
              "| tool | " + " | ".join(f"{s}, per CPU second | {s}, cores used" for s in SCENES) + " |",
              "|---|" + "---|---|" * len(SCENES)]
    for tool in tools:
        cells = [_label(result, tool)]
        for scene in SCENES:
            rows = [_find(result, scene, tool, th) for th in threads]
            shown = [r if r and r["status"] == "ok" else None for r in rows]
            cells.append(" / ".join(f"{r['rate_per_cpu_s'] / 1e6:,.0f} M" if r else "—" for r in shown))
            cells.append(" / ".join(f"{r['cores_used']:.1f}" if r else "—" for r in shown))
        lines.append("| " + " | ".join(cells) + " |")
    warm = {s: [r["warm_s"] for r in result["rows"] if r["tool"] == "particleviz" and r["scene"] == s
                and r["status"] == "ok"] for s in SCENES}
    if any(warm.values()):
        notes.append("particleviz: the first step of a new Simulation (which takes the snapshot `reset` "
                     "returns to) is timed apart, not in the rates: "
                     + ", ".join(f"{s} {min(w):.3f}-{max(w):.3f} s" for s, w in warm.items() if w))
    if notes:
        lines += [""] + [f"- {n}" for n in notes]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="particleviz bench peers", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help=f"small scenes (rain {QUICK['rain_n']:,}, cloth {QUICK['cloth_side']}²)")
    parser.add_argument("--threads", default="1,2", help="comma-separated thread counts (default 1,2)")
    parser.add_argument("--tools", default=",".join(TOOLS),
                        help=f"comma-separated subset of {','.join(TOOLS)}")
    parser.add_argument("--rain-n", type=lambda s: int(float(s)), help="rain particles (default 1e6)")
    parser.add_argument("--cloth-side", type=int, help="cloth grid side (default 256)")
    parser.add_argument("--rounds", type=int, help="interleaved rounds per configuration (default 2)")
    parser.add_argument("--repeats", type=int, help="timed runs per worker, best kept (default 3)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="bench-out", help="folder for peers.json and peers.md")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--result", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        res = work(json.loads(args.worker))
        Path(args.result).write_text(json.dumps(res))
        return 0
    try:
        threads = [int(t) for t in args.threads.split(",")]
    except ValueError:
        parser.error(f"--threads must be comma-separated integers, got {args.threads!r}")
    tools = [t.strip() for t in args.tools.split(",") if t.strip()]
    unknown = [t for t in tools if t not in TOOLS]
    if unknown:
        parser.error(f"unknown tool(s) {', '.join(unknown)}; choose from {', '.join(TOOLS)}")
    for name in ("rounds", "repeats", "rain_n", "cloth_side"):
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    result = run(args.quick, threads, tools, args.rain_n, args.cloth_side, args.rounds, args.repeats,
                 args.seed)
    text = markdown(result)
    print(text)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "peers.json").write_text(json.dumps(result, indent=2))
    (out / "peers.md").write_text(text + "\n")
    print(f"\nwrote {out / 'peers.json'} and {out / 'peers.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
