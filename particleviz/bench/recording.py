"""Benchmark: what recording costs inside a real run, against the run without a sink.

The scene is the speed benchmark's rain at ``N`` particles (default 100 000, 3-D, gravity, drag, a ground
plane, symplectic Euler, one kernel thread). Each round times ``steps`` steps of ``Simulation.run``

* with no sink (the step alone), then
* with each sink recording every ``every``-th step (default 5, the rain scene's ``DEFAULT_EVERY``;
  ``--every 1`` records every step), open and close included,

on a fresh copy of the same initial state. The rounds are paired: a sink's overhead is its run minus the
sink-free run of the same round, so a machine that slows down between rounds (this one is shared) shifts
both. Untimed before every run: the previous file is deleted and ``os.sync()`` flushes dirty pages, so no
run pays for another's write-back. One untimed warm-up round first (imports, JIT, first-touch pages).

Also timed, as floors: the one pass over the state a frame needs (``ParticleSystem.frame_state``:
float32 positions and both energies), an ``os.write`` of the 12 bytes per particle a frame holds, and
rerun's own encoder on ready float32 arrays (``send_columns`` + ``flush``, no simulation)::

    .venv/bin/python -m particleviz.bench.recording [--particles 100000] [--steps 200] [--rounds 5]
        [--every 5] [--busy]

The overhead is reported per step, in steps, and as a fraction of the sink-free run of the same round
(the issue's targets: at most 15 % for ``.rrd`` and 5 % for MCAP at the default interval on a quiet
machine, at most 1.5x with another process keeping one core busy). ``--busy`` starts such a process (a
Python busy loop) for the timed rounds.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

import numpy as np

from .. import kernels
from ..record.base import Sink
from ..simulation import Simulation
from ..system import ParticleSystem

G, DRAG, KR, MU, H = -9.81, 0.05, 0.5, 0.2, 1e-3


def rain(n: int, seed: int = 3) -> Simulation:
    """The benchmark scene: ``n`` drops in a 10 m box above a ground plane, symplectic Euler."""
    from ..colliders import Plane
    from ..forces import Gravity, ViscousDrag

    rng = np.random.default_rng(seed)
    system = ParticleSystem(dim=3, capacity=n)
    system.add_particles(rng.uniform((0, 0, 1), (10, 10, 10), (n, 3)), rng.normal(0, 1, (n, 3)))
    system.add_force(Gravity((0, 0, G)))
    system.add_force(ViscousDrag(DRAG))
    system.add_collider(Plane((0, 0, 0), (0, 0, 1), KR, MU))
    sim = Simulation(system, "symplectic_euler", H, name="rain")
    sim.step()  # plans and compiles
    return sim


def sinks() -> dict[str, tuple[Callable[[str], Sink], str]]:
    """The recorders compared: name -> (factory taking a path, file suffix)."""
    from ..record.mcap_sink import McapSink
    from ..record.rerun_sink import RerunSink

    return {
        "RerunSink (default)": (lambda p: RerunSink(p), ".rrd"),
        "RerunSink (Python worker thread)": (lambda p: RerunSink(p, background=True), ".rrd"),
        "McapSink (default: stream writer, worker thread)": (lambda p: McapSink(p), ".mcap"),
        "McapSink (stream writer, no thread)": (lambda p: McapSink(p, background=False), ".mcap"),
        "McapSink (foxglove-sdk, uncompressed, thread)": (
            lambda p: McapSink(p, writer="foxglove-sdk", compression="none"),
            ".mcap",
        ),
    }


def _cpu() -> float:
    """CPU seconds of the whole process so far (every thread, also the ones that ended)."""
    return time.process_time()


def _timed_run(n: int, steps: int, sink: Sink | None, every: int = 1) -> tuple[float, float, float]:
    """Seconds per step of one run: wall time, the simulation thread's CPU time, and the CPU time of
    the process's other threads (the sink's: its worker, Rerun's encoder, the file pump)."""
    sim = rain(n)
    c0, m0, t0 = _cpu(), time.thread_time(), time.perf_counter()
    sim.run(steps=steps, every=every, sinks=[sink] if sink is not None else [])
    wall, main = time.perf_counter() - t0, time.thread_time() - m0
    return wall / steps, main / steps, (_cpu() - c0 - main) / steps


def _fresh(path: str) -> str:
    if os.path.exists(path):
        os.unlink(path)
    os.sync()
    return path


def paired_rounds(n: int, steps: int, rounds: int, tmp: str, every: int = 1
                  ) -> dict[str, list[tuple[float, float, float]]]:
    """Seconds per step of every configuration (wall, simulation thread's CPU, other threads' CPU),
    one entry per round (after one warm-up round)."""
    configs: dict[str, tuple[Callable[[str], Sink], str] | None] = {"step alone (no sink)": None, **sinks()}
    times: dict[str, list[tuple[float, float, float]]] = {name: [] for name in configs}
    for r in range(rounds + 1):
        for name, made in configs.items():
            sink = None
            if made is not None:
                make, suffix = made
                sink = make(_fresh(os.path.join(tmp, "bench" + suffix)))
            else:
                os.sync()
            t = _timed_run(n, steps, sink, every)
            if r > 0:
                times[name].append(t)
    return times


def floors(n: int, repeat: int, tmp: str) -> dict[str, float]:
    """Seconds per frame of the parts every recorder of ``n`` points pays (best of ``repeat``)."""
    sim = rain(n)
    out = np.empty((n, 3), np.float32)
    best_pass = min(_clock(lambda: sim.system.frame_state(out), 50) for _ in range(repeat))
    path = _fresh(os.path.join(tmp, "floor.bin"))
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
    try:
        best_write = min(_clock(lambda: os.write(fd, out.data), 100) for _ in range(repeat))
    finally:
        os.close(fd)
    return {
        "frame pass (float32 positions + energies)": best_pass,
        "os.write of one frame (12 B/particle)": best_write,
        "rerun encoder alone (ready float32 arrays)": _rerun_alone(out, 100, tmp),
    }


def _clock(fn: Callable[[], object], k: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(k):
        fn()
    return (time.perf_counter() - t0) / k


def _rerun_alone(points: np.ndarray, frames: int, tmp: str) -> float:
    import rerun as rr

    from ..record.rerun_sink import _ArrowColumns

    rec = rr.RecordingStream("particleviz-bench")
    rec.save(_fresh(os.path.join(tmp, "alone.rrd")))
    cols = _ArrowColumns(rr, 3)
    n = len(points)
    t0 = time.perf_counter()
    for k in range(frames):
        idx = [rr.TimeColumn("step", sequence=[k])]
        rec.send_columns("particles", indexes=idx, columns=[cols.points(points, [n])])
    rec.flush()
    t = (time.perf_counter() - t0) / frames
    rec.disconnect()
    return t


def busy_process() -> subprocess.Popen:
    """Another process keeping one core busy (a Python busy loop), as on a shared machine."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL)


def run(n: int = 100_000, steps: int = 200, rounds: int = 5, every: int = 1, busy: bool = False) -> dict:
    kernels.set_threads(1)
    hog = busy_process() if busy else None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            times = paired_rounds(n, steps, rounds, tmp, every)
            floor = floors(n, 3, tmp)
    finally:
        if hog is not None:
            hog.terminate()
            hog.wait()
    runs = times["step alone (no sink)"]
    bare = [r[0] for r in runs]
    bare_main = [r[1] for r in runs]
    per_frame = steps / (steps // every + 1)  # steps per frame written (frame 0 included)
    rows = []
    for name, rs in times.items():
        ts = [r[0] for r in rs]
        over = [t - b for t, b in zip(ts, bare, strict=True)]
        rows.append(
            {
                "config": name,
                "ms_per_step": 1e3 * statistics.median(ts),
                "overhead_ms": 1e3 * statistics.median(over),
                "overhead_steps": statistics.median(o / b for o, b in zip(over, bare, strict=True)),
                #: the run with the sink over the run without, paired per round: 1.15 = 15 % overhead
                "ratio": statistics.median(t / b for t, b in zip(ts, bare, strict=True)),
                #: CPU the sink costs the simulation thread, per frame written (paired per round), and
                #: what the process's other threads spent per frame: with two cores the run keeps the
                #: simulation's pace while the latter stays below the physics of a frame
                "sim_thread_ms_per_frame": 1e3 * per_frame * statistics.median(
                    r[1] - b for r, b in zip(rs, bare_main, strict=True)),
                "other_threads_ms_per_frame": 1e3 * per_frame * statistics.median(r[2] for r in rs),
            }
        )
    return {"particles": n, "steps": steps, "rounds": rounds, "every": every, "busy": busy, "rows": rows,
            "floors_ms": {k: 1e3 * v for k, v in floor.items()},
            #: the simulation thread's CPU per frame written in the sink-free run: the physics of a frame
            "physics_ms_per_frame": 1e3 * per_frame * statistics.median(bare_main)}


def markdown(result: dict) -> str:
    every = result.get("every", 1)
    what = "every step" if every == 1 else f"every {every}th step"
    busy = ", another process keeping one core busy" if result.get("busy") else ""
    lines = [
        f"Recording {what}, rain at {result['particles']:,} particles, symplectic Euler, 1 kernel "
        f"thread{busy}; median of {result['rounds']} paired rounds of {result['steps']} steps:",
        "",
        "| configuration | ms per step | overhead, ms per step | run time vs no sink "
        "| simulation thread, +ms CPU per frame | other threads, ms CPU per frame |",
        "|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        lines.append(
            f"| {r['config']} | {r['ms_per_step']:.3f} | {r['overhead_ms']:.3f} | {r['ratio']:.3f}x "
            f"| {r['sim_thread_ms_per_frame']:.3f} | {r['other_threads_ms_per_frame']:.3f} |"
        )
    if "physics_ms_per_frame" in result:
        lines += ["", f"Physics of a frame (the sink-free run's simulation thread): "
                  f"{result['physics_ms_per_frame']:.3f} ms CPU."]
    lines += ["", "Floors (ms per frame, best of 3):", ""]
    lines += [f"- {k}: {v:.3f}" for k, v in result["floors_ms"].items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--particles", type=int, default=100_000)
    p.add_argument("--steps", type=int, default=200, help="steps per timed run")
    p.add_argument("--rounds", type=int, default=5, help="paired rounds (medians are reported)")
    p.add_argument("--every", type=int, default=5, help="record every k-th step (default 5: rain's default)")
    p.add_argument("--busy", action="store_true", help="keep one core busy with another process meanwhile")
    a = p.parse_args(argv)
    print(markdown(run(a.particles, a.steps, a.rounds, a.every, a.busy)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
