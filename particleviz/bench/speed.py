"""``particleviz bench speed``: particleviz against straightforward in-place numpy, measured in one run.

Workloads (float64, deterministic):

- **rain**: N particles under gravity and drag onto a ground plane (restitution and friction),
  symplectic Euler — particle-steps per second, and the fraction of the memory-traffic bound: the rate
  of a same-bytes streaming pass (:func:`streaming_rate`: reads and writes x and v, 96 B per particle,
  trivial arithmetic) over the same arrays, measured in the same run (a STREAM-style triad is reported
  beside it for reference);
- **scene A rain** (issue 10, :mod:`.peer_scenes`): unit and per-particle masses (0.5-1.5 kg), without
  a collider (the "no-collision step") and with a plane, a sphere or a box under the same mid-fall state
  — each collider's rate as a ratio to the no-collision step, and as a fraction of the streaming pass
  that moves the same bytes (104 B with per-particle masses: the inverse mass too);
- **cloth**: an n-by-n grid with structural, shear and bend springs and two pinned corners under
  gravity, symplectic Euler — spring evaluations per second; the numpy peer scatters spring forces
  with ``np.bincount``;
- **marginal costs** on rain at 10^5: bare integration, + gravity, + drag, + plane, + springs, and
  ``Simulation.step`` against a direct kernel call (the framework's own overhead);
- **recording every step** at 10^5: each sink's paired overhead (:mod:`particleviz.bench.recording`);
- **JIT**: compile time of a cold on-disk cache against a warm one (fresh processes).

Every ratio compares figures measured in the same run; each figure is the best of ``repeats``.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit, prange

import particleviz as pv
from particleviz import kernels
from particleviz.scenes.cloth import grid_springs
from particleviz.scenes.rain import make_rain

from ._jit import serial_and_parallel
from .numpy_contact import plane_contact

#: fraction of the rain that rests on the ground in the "settled" benchmark state
SETTLED_FRACTION = 0.5

#: rounds per repeat where a row and its bound are timed round-robin: each block is short (~10 ms at 10^6
#: particles), and on a shared machine a block is often preempted, so best-of needs more chances than 5
#: for every one of the figures in a ratio to have had a clean block
ROUND_ROBIN = 3

H = 1e-3
G = -9.81
DRAG = 0.1
KR, MU = 0.3, 0.2


# --------------------------------------------------------------------------- memory bandwidth
@njit(cache=True, parallel=True, error_model="numpy")
def _triad(a, b, c, s):
    for i in prange(a.size):
        a[i] = b[i] + s * c[i]


def stream_triad(n: int, repeats: int) -> float:
    """Best triad bandwidth a = b + s c in bytes/s of real memory traffic.

    Counted as 32 B per element, not STREAM's 24: the store to ``a`` first reads each cache line
    (write-allocate). The rain update reads and rewrites x and v in place, so its 96 B per particle-step
    have no such hidden read, and the two figures compare like with like.
    """
    a, b, c = np.zeros(n), np.random.default_rng(0).random(n), np.random.default_rng(1).random(n)
    _triad(a, b, c, 3.0)
    best = _best(lambda: _triad(a, b, c, 3.0), repeats)
    return 32.0 * n / best


# --------------------------------------------------------------------------- same-bytes streaming pass
# Benchmark helpers, not particleviz kernels: the bound the step is measured against. They use the
# layout of particleviz's state (a (2, 3, n) phase-space buffer), not its code.
# straight-line per component (no inner loop over d), as the step's kernel is written, so that the pass
# vectorises as well as the step does and stays a bound on it
def _stream_unit(Y, s, t, h, n):
    for i in prange(n):
        v0 = Y[1, 0, i] * s + t
        v1 = Y[1, 1, i] * s + t
        v2 = Y[1, 2, i] * s + t
        Y[1, 0, i] = v0
        Y[1, 1, i] = v1
        Y[1, 2, i] = v2
        Y[0, 0, i] = Y[0, 0, i] + h * v0
        Y[0, 1, i] = Y[0, 1, i] + h * v1
        Y[0, 2, i] = Y[0, 2, i] + h * v2


def _stream_masses(Y, inv_mass, s, t, h, n):
    for i in prange(n):
        c = t * inv_mass[i]
        v0 = Y[1, 0, i] * s + c
        v1 = Y[1, 1, i] * s + c
        v2 = Y[1, 2, i] * s + c
        Y[1, 0, i] = v0
        Y[1, 1, i] = v1
        Y[1, 2, i] = v2
        Y[0, 0, i] = Y[0, 0, i] + h * v0
        Y[0, 1, i] = Y[0, 1, i] + h * v1
        Y[0, 2, i] = Y[0, 2, i] + h * v2


_STREAM = {}
for _masses, _fn in ((False, _stream_unit), (True, _stream_masses)):
    _STREAM[False, _masses], _STREAM[True, _masses] = serial_and_parallel(_fn)

#: bytes per particle the streaming pass (and the rain step) reads and writes: x and v read and written
#: (6 doubles each way), plus the inverse mass read with per-particle masses (the scenes pin nothing, so
#: the step reads no free flags: ``ForcePlan.mass_code`` 2)
STREAM_BYTES = {False: 96, True: 104}


def streaming_pass(Y: np.ndarray, inv_mass: np.ndarray | None, h: float = H, parallel: bool = False) -> None:
    """One same-bytes pass over ``Y`` (2, 3, n) in place: v = s v + c, x += h v, with s = 1 - 1e-6 and
    c = 1e-6 (times ``inv_mass`` when given, the (n,) per-particle inverse masses): the bytes of a
    symplectic-Euler step with folded forces, and no more arithmetic than it takes to touch them."""
    n = Y.shape[2]
    if inv_mass is None:
        _STREAM[parallel, False](Y, 1.0 - 1e-6, 1e-6, h, n)
    else:
        _STREAM[parallel, True](Y, inv_mass, 1.0 - 1e-6, 1e-6, h, n)


def _parallel(n: int, threads: int) -> bool:
    """Whether the streaming pass runs its parallel compile: as particleviz's kernels decide, with more
    than one thread and at least ``kernels.PARALLEL_MIN`` particles."""
    return threads > 1 and n >= kernels.PARALLEL_MIN


def _streaming_block(n: int, masses: bool, parallel: bool, inner: int) -> Callable[[], None]:
    """``inner`` streaming passes over fresh arrays of ``n`` particles (compiled by a first call)."""
    rng = np.random.default_rng(2)
    Y = rng.normal(0.0, 1.0, (2, 3, n))
    inv_mass = 1.0 / rng.uniform(0.5, 1.5, n) if masses else None

    def block() -> None:
        for _ in range(inner):
            streaming_pass(Y, inv_mass, parallel=parallel)

    streaming_pass(Y, inv_mass, parallel=parallel)
    return block


def streaming_rate(n: int, masses: bool, threads: int, repeats: int, inner: int | None = None) -> float:
    """Best particles/s of :func:`streaming_pass` over ``n`` particles with ``threads`` threads."""
    kernels.set_threads(threads)
    inner = inner or _inner_for(n)
    t = _best(_streaming_block(n, masses, _parallel(n, threads), inner), repeats) / inner
    kernels.set_threads(1)
    return n / t


# --------------------------------------------------------------------------- numpy peers
#: the rain's ground plane z = 0
GROUND_POINT, GROUND_NORMAL = np.zeros(3), np.array([0.0, 0.0, 1.0])


class NumpyRain:
    """Rain in hand-written in-place numpy on (3, N) arrays: the same physics as particleviz (the
    plane's contact from :mod:`particleviz.bench.numpy_contact`)."""

    def __init__(self, system: pv.ParticleSystem, rest_speed: float) -> None:
        self.x = np.ascontiguousarray(system.positions.T)
        self.v = np.ascontiguousarray(system.velocities.T)
        self.tmp = np.empty_like(self.x)
        self.x0 = np.empty_like(self.x)
        self.v0 = np.empty_like(self.v)
        self.rest = rest_speed

    def step(self) -> None:
        x, v, tmp = self.x, self.v, self.tmp
        np.copyto(self.x0, x)
        np.copyto(self.v0, v)
        v *= 1.0 - H * DRAG  # drag, unit masses
        v[2] += H * G
        np.multiply(v, H, out=tmp)
        x += tmp
        idx = np.flatnonzero(x[2] < 0.0)
        if idx.size:
            xi, vi = plane_contact(self.x0[:, idx], self.v0[:, idx], x[:, idx], v[:, idx], H, GROUND_POINT,
                                   GROUND_NORMAL, KR, MU, self.rest)
            x[:, idx] = xi
            v[:, idx] = vi


class NumpyCloth:
    """Cloth springs in numpy: per-spring forces, ``np.bincount`` scatter, symplectic Euler update."""

    def __init__(self, system: pv.ParticleSystem, springs: pv.DampedSprings) -> None:
        self.x = np.ascontiguousarray(system.positions.T)
        self.v = np.ascontiguousarray(system.velocities.T)
        self.i, self.j = springs.si, springs.sj
        self.ks, self.kd, self.rest = springs.ks, springs.kd, springs.rest
        self.free = (~system.fixed).astype(np.float64)
        self.n = system.n

    def step(self) -> None:
        x, v, i, j, n = self.x, self.v, self.i, self.j, self.n
        dx = x[:, i] - x[:, j]
        dv = v[:, i] - v[:, j]
        length = np.sqrt(np.einsum("dm,dm->m", dx, dx))
        c = -(self.ks * (length - self.rest) + self.kd * np.einsum("dm,dm->m", dv, dx) / length) / length
        f = dx * c
        for d in range(3):
            # float64 (weighted counts); numpy's stubs type every bincount as intp
            force: np.ndarray = np.bincount(i, f[d], minlength=n) - np.bincount(j, f[d], minlength=n)
            if d == 2:
                force += G  # unit masses
            v[d] += H * force * self.free
        x += H * v * self.free


# --------------------------------------------------------------------------- scenes
def make_cloth(n: int) -> tuple[pv.ParticleSystem, pv.DampedSprings]:
    """An n-by-n unit-mass cloth, 1 cm spacing, all springs in one object, two pinned corners, gravity."""
    system = pv.ParticleSystem(dim=3, capacity=n * n)
    u = np.arange(n) * 0.01
    gx, gy = np.meshgrid(u, u)
    system.add_particles(np.stack([gx.ravel(), gy.ravel(), np.ones(n * n)], axis=1))
    s = grid_springs(n, n)
    springs = system.add_force(
        pv.DampedSprings(
            np.concatenate([s["structural"], s["shear"], s["bend"]]), stiffness=50.0, damping=0.05
        )
    )
    system.add_force(pv.Gravity((0.0, 0.0, G)))
    system.set_fixed([0, n - 1])
    return system, springs


# --------------------------------------------------------------------------- timing helpers
def _best(fn: Callable[[], object], repeats: int, inner: int = 1) -> float:
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(inner):
            fn()
        best = min(best, (time.perf_counter() - t) / inner)
    return best


def _inner_for(n: int) -> int:
    return max(1, int(2e6 // max(n, 1)))


def _sim_step_time(sim: pv.Simulation, repeats: int, inner: int) -> float:
    sim.step()  # compile / plan
    return _best(sim.step, repeats, inner)


# --------------------------------------------------------------------------- sections
def rain_state(n: int, settled: bool, seed: int = 1) -> pv.ParticleSystem:
    """The rain scene, either all airborne or with ``SETTLED_FRACTION`` of the drops resting on the ground.

    The numpy peer only touches particles below the plane, so its cost depends on how many are in
    contact; both states are measured so neither side is flattered.
    """
    system = make_rain(n, seed=seed)
    if settled:
        k = int(SETTLED_FRACTION * n)
        y = system.buffers().y
        y[0, 2, :k] = 0.0
        y[1, :, :k] = 0.0
    return system


def bench_rain(sizes: list[int], threads: list[int], repeats: int) -> list[dict]:
    """Rain airborne and settled: numpy against particleviz, and particleviz against the streaming pass
    of the same bytes (unit masses: 96 B per particle-step) at the same size and threads, the two timed
    round-robin."""
    rows = []
    for settled in (False, True):
        for n in sizes:
            inner = _inner_for(n)
            kernels.set_threads(1)
            peer = NumpyRain(rain_state(n, settled), rest_speed=2 * H * abs(G))
            peer.step()
            t_np = _best(peer.step, repeats, inner)
            del peer
            for th in threads:
                kernels.set_threads(th)
                sim = pv.Simulation(rain_state(n, settled), "symplectic_euler", H, name="rain")
                sim.step()  # compile / plan
                stream = _streaming_block(n, False, _parallel(n, th), inner)
                t_pv = t_stream = np.inf
                for _ in range(ROUND_ROBIN * repeats):  # round-robin: the same load for step and bound
                    t_stream = min(t_stream, _best(stream, 1) / inner)
                    t_pv = min(t_pv, _best(sim.step, 1, inner))
                bound = n / t_stream
                rows.append(
                    {
                        "workload": "rain",
                        "state": "settled" if settled else "airborne",
                        "size": n,
                        "threads": th,
                        "numpy_per_s": n / t_np,
                        "particleviz_per_s": n / t_pv,
                        "speedup": t_np / t_pv,
                        "stream_per_s": bound,
                        "bound_fraction": (n / t_pv) / bound,
                    }
                )
                del sim
    kernels.set_threads(1)
    return rows


def _round_robin(timers: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Each timer's best time (s) over ``ROUND_ROBIN * repeats`` rounds, one call of each a round, so a
    change in the machine's load between them does not skew their ratios."""
    best = dict.fromkeys(timers, np.inf)
    for _ in range(ROUND_ROBIN * repeats):
        for name, fn in timers.items():
            best[name] = min(best[name], _best(fn, 1))
    return best


#: scene A's colliders in the order of the table; "none" is the no-collision step the others are against
SCENE_A_COLLIDERS = ("none", "plane", "sphere", "box")
#: the issue-10 targets: each collider's rate over the no-collision step's, measured in the same run
SCENE_A_TARGETS = {"plane": 0.90, "sphere": 0.60, "box": 0.60}


def bench_scene_a(sizes: list[int], threads: list[int], repeats: int, seed: int = 1) -> list[dict]:
    """Scene A rain (:mod:`.peer_scenes`) through ``Simulation.run``: unit and per-particle masses, with
    no collider, a plane, a sphere and a box, from the same mid-fall state.

    Each row: ``particleviz_per_s`` (particle-steps/s, best of ``ROUND_ROBIN * repeats`` rounds),
    ``ratio_to_no_collision`` (over the row with ``collider`` "none" of the same masses, size and
    threads) and ``bound_fraction`` (over ``stream_per_s``, the streaming pass of the same bytes:
    :data:`STREAM_BYTES`). The streaming
    pass and the four scenes of a group are timed round-robin, one block each per round, so a change in
    the machine's load between them does not skew their ratios.
    """
    from . import peer_scenes as sc

    rows = []
    for n in sizes:
        inner = _inner_for(n)
        for th in threads:
            kernels.set_threads(th)
            for masses in (False, True):
                timers: dict[str, Callable[[], object]] = {
                    "stream": _streaming_block(n, masses, _parallel(n, th), inner)}
                for collider in SCENE_A_COLLIDERS:
                    sim = sc.rain_simulation(sc.rain_state(n, seed, masses, collider), collider, masses)
                    sim.run(steps=1)  # compile / plan
                    timers[collider] = functools.partial(sim.run, steps=inner)
                best = _round_robin(timers, repeats)
                rates = {name: n * inner / t for name, t in best.items()}
                del timers
                for collider in SCENE_A_COLLIDERS:
                    rows.append({
                        "workload": "scene A rain",
                        "masses": "per-particle" if masses else "unit",
                        "collider": collider,
                        "size": n,
                        "threads": th,
                        "particleviz_per_s": rates[collider],
                        "ratio_to_no_collision": rates[collider] / rates["none"],
                        "target_ratio": SCENE_A_TARGETS.get(collider),
                        "stream_bytes": STREAM_BYTES[masses],
                        "stream_per_s": rates["stream"],
                        "bound_fraction": rates[collider] / rates["stream"],
                    })
    kernels.set_threads(1)
    return rows


def scene_a_default(quick: bool) -> list[int]:
    """Scene A's particle counts when none are given: 20,000 with ``--quick``, else 10^6."""
    return [20_000] if quick else [1_000_000]


#: the shares of touching drops of :func:`bench_touching` (issue 25: 1 %, 10 % and 50 %)
TOUCHING_SHARES = (0.0, 0.01, 0.1, 0.5)
#: issue 25's target for a ball and a box at 10 % touching (ratio to the no-collision step)
TOUCHING_TARGET = 0.60


def bench_touching(n: int, shares: Sequence[float], threads: list[int], repeats: int, steps: int = 10
                   ) -> list[dict]:
    """The fused step with a lone plane, ball or box where a fixed share of the ``n`` drops touches it
    (:func:`~particleviz.bench.peer_scenes.touching_state`), against the same drops without a collider,
    through ``Simulation.run`` of ``steps`` steps (short enough that no falling drop lands). The four
    scenes of a share are timed round-robin, best of ``ROUND_ROBIN * repeats`` rounds. Each row:
    ``collider``, ``share``, ``threads``, ``particleviz_per_s`` and ``ratio_to_no_collision``."""
    from . import peer_scenes as sc

    rows = []
    for th in threads:
        kernels.set_threads(th)
        for share in shares:
            timers: dict[str, Callable[[], object]] = {}
            for collider in SCENE_A_COLLIDERS:
                sim = sc.rain_simulation(sc.touching_state(n, share, collider), collider, True)
                sim.run(steps=1)  # compile / plan
                timers[collider] = functools.partial(sim.run, steps=steps)
            best = _round_robin(timers, repeats)
            del timers
            for collider in SCENE_A_COLLIDERS:
                rows.append({"workload": "touching", "collider": collider, "share": share, "size": n,
                             "threads": th, "particleviz_per_s": n * steps / best[collider],
                             "ratio_to_no_collision": best["none"] / best[collider]})
    kernels.set_threads(1)
    return rows


def touching_markdown(rows: list[dict]) -> str:
    """:func:`bench_touching`'s table: one line a share and thread count, the colliders' ratios."""
    lines = [
        "Drops touching a lone collider (resting and sliding on it; the others 1-3 m above it), "
        "per-particle masses, `Simulation.run`; the fused step with the collider over the step without "
        f"one, same run (issue 25's target for the ball and the box at 10 %: ≥ {TOUCHING_TARGET:.2f}):",
        "",
        "| size | threads | touching | no collider /s | plane | ball | box |",
        "|---|---|---|---|---|---|---|",
    ]
    groups: dict[tuple, dict[str, dict]] = {}
    for r in rows:
        groups.setdefault((r["size"], r["threads"], r["share"]), {})[r["collider"]] = r
    for (size, th, share), g in groups.items():
        lines.append(f"| {size:,} | {th} | {100 * share:g} % | {_fmt_rate(g['none']['particleviz_per_s'])} | "
                     + " | ".join(f"{g[c]['ratio_to_no_collision']:.2f}" for c in ("plane", "sphere", "box"))
                     + " |")
    return "\n".join(lines)


def bench_cloth(sizes: list[int], threads: list[int], repeats: int) -> list[dict]:
    rows = []
    for n in sizes:
        system, springs = make_cloth(n)
        m = len(springs)
        inner = max(1, int(5e5 // m))
        kernels.set_threads(1)
        peer = NumpyCloth(system, springs)
        peer.step()
        t_np = _best(peer.step, repeats, inner)
        for th in threads:
            kernels.set_threads(th)
            s2, _ = make_cloth(n)
            sim = pv.Simulation(s2, "symplectic_euler", H, name="cloth")
            t_pv = _sim_step_time(sim, repeats, inner)
            rows.append(
                {
                    "workload": "cloth",
                    "size": n * n,
                    "grid": n,
                    "springs": m,
                    "threads": th,
                    "numpy_per_s": m / t_np,
                    "particleviz_per_s": m / t_pv,
                    "speedup": t_np / t_pv,
                }
            )
    kernels.set_threads(1)
    return rows


def bench_marginal(n: int, repeats: int) -> list[dict]:
    """Per-step cost of rain at ``n`` as features are added, relative to the bare integration."""
    inner = _inner_for(n)
    kernels.set_threads(1)

    def rain(gravity=True, drag=True, plane=True, springs=False) -> pv.ParticleSystem:
        rng = np.random.default_rng(3)
        system = pv.ParticleSystem(dim=3, capacity=n)
        system.add_particles(rng.uniform((0, 0, 1), (10, 10, 10), (n, 3)), rng.normal(0, 1, (n, 3)))
        if gravity:
            system.add_force(pv.Gravity((0, 0, G)))
        if drag:
            system.add_force(pv.ViscousDrag(DRAG))
        if plane:
            system.add_collider(pv.Plane((0, 0, 0), (0, 0, 1), KR, MU))
        if springs:
            pairs = np.stack([np.arange(0, n - 1, 2), np.arange(1, n, 2)], axis=1)
            system.add_force(pv.DampedSprings(pairs, stiffness=10.0, damping=0.01))
        return system

    configs = [
        ("bare integration (no forces)", dict(gravity=False, drag=False, plane=False)),
        ("+ gravity", dict(gravity=True, drag=False, plane=False)),
        ("+ drag", dict(gravity=True, drag=True, plane=False)),
        ("+ ground plane", dict(gravity=True, drag=True, plane=True)),
        ("+ springs (n/2 pairs)", dict(gravity=True, drag=True, plane=True, springs=True)),
    ]
    rows = []
    base = None
    for label, cfg in configs:
        sim = pv.Simulation(rain(**cfg), "symplectic_euler", H)
        t = _sim_step_time(sim, repeats, inner)
        if base is None:
            base = t
        rows.append({"config": label, "ms_per_step": t * 1e3, "relative": t / base})
    # the framework's own overhead: Simulation.step against a direct call of the same kernel
    sim = pv.Simulation(rain(), "symplectic_euler", H)
    sim.step()
    t_direct = _best(_direct_fused_step(sim), repeats, inner)
    t_sim = _best(sim.step, repeats, inner)
    assert base is not None  # configs is not empty
    rows.append(
        {
            "config": "direct kernel call, same scene",
            "ms_per_step": t_direct * 1e3,
            "relative": t_direct / base,
        }
    )
    rows.append(
        {"config": "Simulation.step, same scene", "ms_per_step": t_sim * 1e3, "relative": t_sim / base}
    )
    return rows


def _direct_fused_step(sim: pv.Simulation) -> Callable[[], None]:
    """INTERNALS: a call of the fused symplectic-Euler kernel on ``sim``'s scene, with the kernel's
    signature, variant switches and the simulation's private buffers as ``SymplecticEuler.step`` uses
    them today. The one place where ``bench speed`` depends on kernel internals (the marginal-cost row
    "direct kernel call"); everything else measures the public API. Update it when the kernel changes."""
    from particleviz.integrators import FusedColliders, SymplecticEuler
    from particleviz.kernels.symplectic import compact_flag

    system, plan = sim.system, sim.system.plan()
    integrator = sim.integrator
    assert isinstance(integrator, SymplecticEuler)  # the scene of this row runs "symplectic_euler"
    colliders = sim.step_plan().fused or FusedColliders.none()  # what SymplecticEuler fuses
    slots, table, codes, flags, rested = integrator.pack(colliders, system.dim, system.capacity)
    fused = kernels.symplectic_euler_step[(system.dim == 3, plan.mass_code, False, *slots,
                                           compact_flag(system.n))]
    rest = float(colliders.rest_speed)
    b = system.buffers()

    def direct() -> None:
        fused(b.y, b.force, b.inv_mass, b.free, plan.g, plan.drag_k, H, system.n,
              plan.inv_m0, table, codes, rest, flags, rested)

    return direct


def bench_busy(n: int, repeats: int) -> list[dict]:
    """Rain at ``n`` with 1 and 2 threads, idle and while another process keeps one core busy.

    This is the measurement behind the default of one thread: a parallel kernel waits for its slowest
    thread, so on a shared machine it can fall below the serial one.
    """
    rows = []
    inner = _inner_for(n)
    for busy in (False, True):
        hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
        try:
            if hog is not None:
                time.sleep(0.5)
            for th in (1, 2):
                kernels.set_threads(th)
                sim = pv.Simulation(rain_state(n, True), "symplectic_euler", H)
                rows.append(
                    {
                        "busy": busy,
                        "threads": th,
                        "particleviz_per_s": n / _sim_step_time(sim, repeats, inner),
                    }
                )
        finally:
            if hog is not None:
                hog.kill()
                hog.wait()
    kernels.set_threads(1)
    return rows


def bench_jit() -> dict:
    """Seconds for a fresh process to import and take one rain and one cloth step, cold vs warm cache."""
    code = (
        "import time; t=time.perf_counter(); import particleviz as pv; "
        "from particleviz.bench.speed import make_cloth; from particleviz.scenes.rain import make_rain; "
        "pv.Simulation(make_rain(1000), 'symplectic_euler', 1e-3).step(); "
        "pv.Simulation(make_cloth(8)[0], 'symplectic_euler', 1e-3).step(); "
        "print(time.perf_counter()-t)"
    )
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("cold_cache_s", "warm_cache_s"):
            res = subprocess.run(
                [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
            )
            out[label] = float(res.stdout.strip().splitlines()[-1])
    return out


# --------------------------------------------------------------------------- report
def _fmt_rate(x: float) -> str:
    return f"{x / 1e6:,.1f} M"


def markdown(result: dict) -> str:
    lines = [
        "Memory bound: a streaming pass that reads and writes the same bytes as the step (x and v: 96 B "
        "per particle; 104 B with per-particle masses), trivial arithmetic, same arrays and threads, "
        "measured in this run. For reference, a triad a = b + s c "
        f"({result['triad_elements']:,} doubles, 32 B/element with write-allocate): "
        + ", ".join(f"{th} thread(s) {bw / 1e9:.1f} GB/s" for th, bw in result["bandwidth"].items()),
        "",
        f"Rain: 'airborne' = every drop in the air; 'settled' = {SETTLED_FRACTION:.0%} resting on the "
        "ground.",
        "",
        "| workload | size | threads | numpy /s | particleviz /s | speed-up | of streaming bound |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in result["rain"]:
        lines.append(
            f"| rain {r['state']} (particle-steps) | {r['size']:,} | {r['threads']} | "
            f"{_fmt_rate(r['numpy_per_s'])} | "
            f"{_fmt_rate(r['particleviz_per_s'])} | {r['speedup']:.1f}x | {100 * r['bound_fraction']:.0f}% |"
        )
    for r in result["cloth"]:
        lines.append(
            f"| cloth {r['grid']}² (spring evals, {r['springs']:,} springs) | {r['size']:,} | "
            f"{r['threads']} | {_fmt_rate(r['numpy_per_s'])} | {_fmt_rate(r['particleviz_per_s'])} | "
            f"{r['speedup']:.1f}x | |"
        )
    if result.get("scene_a"):
        lines += ["", scene_a_markdown(result["scene_a"])]
    if result.get("touching"):
        lines += ["", touching_markdown(result["touching"])]
    if result.get("marginal"):
        lines += [
            "",
            f"Marginal costs, rain at {result['marginal_n']:,} particles, 1 thread:",
            "",
            "| scene | ms/step | relative to bare |",
            "|---|---|---|",
        ]
        for r in result["marginal"]:
            lines.append(f"| {r['config']} | {r['ms_per_step']:.3f} | {r['relative']:.2f} |")
    if result.get("recording"):
        from . import recording

        lines += ["", recording.markdown(result["recording"])]
    if result.get("busy"):
        lines += [
            "",
            f"Threads on a shared machine, rain settled at {result['busy_n']:,} (particle-steps/s):",
            "",
            "| machine | 1 thread | 2 threads |",
            "|---|---|---|",
        ]
        for busy in (False, True):
            r = {row["threads"]: row["particleviz_per_s"] for row in result["busy"] if row["busy"] == busy}
            label = "another process busy on one core" if busy else "idle"
            lines.append(f"| {label} | {_fmt_rate(r[1])} | {_fmt_rate(r[2])} |")
    if result.get("jit"):
        j = result["jit"]
        lines += [
            "",
            f"JIT: a fresh process imports and takes its first rain and cloth steps in "
            f"{j['cold_cache_s']:.1f} s with a cold numba cache, {j['warm_cache_s']:.1f} s with a warm one.",
        ]
    return "\n".join(lines)


def scene_a_markdown(rows: list[dict]) -> str:
    """The scene A table: rate, ratio to the no-collision step (with the issue's target), % of the
    streaming pass of the same bytes."""
    lines = [
        "Scene A rain (issue 10): mid-fall, 30 % resting on the ground, gravity, drag, restitution 0.5, "
        "friction 0.2, symplectic Euler, dt = 1e-3 s, `Simulation.run`; 'none' = the same step without "
        "collisions; ratios and bounds measured in the same run:",
        "",
        "| masses | collider | size | threads | particle-steps/s | vs no-collision (target) | "
        "streaming pass /s | of streaming bound |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        target = f" (≥ {r['target_ratio']:.2f})" if r["target_ratio"] else ""
        lines.append(
            f"| {r['masses']} | {r['collider']} | {r['size']:,} | {r['threads']} | "
            f"{_fmt_rate(r['particleviz_per_s'])} | {r['ratio_to_no_collision']:.2f}{target} | "
            f"{_fmt_rate(r['stream_per_s'])} ({r['stream_bytes']} B) | {100 * r['bound_fraction']:.0f}% |"
        )
    return "\n".join(lines)


def run(
    quick: bool = False,
    threads: list[int] | None = None,
    repeats: int = 5,
    sinks: bool = True,
    jit: bool = True,
    rain_sizes: list[int] | None = None,
    cloth_sizes: list[int] | None = None,
    scene_a_sizes: list[int] | None = None,
) -> dict:
    threads = threads or [1, 2]
    if rain_sizes is None:
        rain_sizes = [10_000, 100_000] if quick else [100_000, 200_000, 1_000_000, 10_000_000]
    if cloth_sizes is None:
        cloth_sizes = [32, 64] if quick else [64, 128, 256]
    triad_n = 2_000_000 if quick else 8_000_000
    bandwidth = {}
    for th in threads:
        kernels.set_threads(th)
        bandwidth[th] = stream_triad(triad_n, repeats)
    kernels.set_threads(1)
    result: dict[str, Any] = {"triad_elements": triad_n, "bandwidth": bandwidth,
                              "load_average": os.getloadavg()}
    result["rain"] = bench_rain(rain_sizes, threads, repeats)
    if scene_a_sizes is None:
        scene_a_sizes = scene_a_default(quick)
    result["scene_a"] = bench_scene_a(scene_a_sizes, threads, repeats)
    result["touching"] = bench_touching(scene_a_sizes[0], TOUCHING_SHARES, threads, repeats)
    result["cloth"] = bench_cloth(cloth_sizes, threads, repeats)
    result["marginal_n"] = 10_000 if quick else 100_000
    result["marginal"] = bench_marginal(result["marginal_n"], repeats)
    if sinks:  # recording every step: paired runs with and without each sink (bench.recording)
        from . import recording

        result["recording"] = recording.run(result["marginal_n"], steps=100, rounds=max(3, repeats))
    result["busy_n"] = 100_000 if quick else 1_000_000
    result["busy"] = bench_busy(result["busy_n"], repeats)
    if jit:
        result["jit"] = bench_jit()
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="particleviz bench speed", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (seconds, for tests)")
    parser.add_argument("--threads", default="1,2", help="comma-separated thread counts (default 1,2)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-sinks", action="store_true", help="skip the recording rows")
    parser.add_argument("--no-jit", action="store_true", help="skip the compile-time measurement")
    parser.add_argument("--rain-sizes", help="comma-separated particle counts (default 1e5,2e5,1e6,1e7)")
    parser.add_argument("--cloth-sizes", help="comma-separated grid sides (default 64,128,256)")
    parser.add_argument("--scene-a-sizes",
                        help="comma-separated particle counts of scene A rain (default 1e6)")
    parser.add_argument("--touching-only", action="store_true",
                        help="only the rows of drops touching a lone plane, ball or box (at the first of "
                             "--scene-a-sizes)")
    parser.add_argument("--out", help="folder for speed.json and speed.md")
    args = parser.parse_args(argv)
    threads = [int(t) for t in args.threads.split(",")]

    def sizes(text: str | None) -> list[int] | None:
        return None if text is None else [int(float(x)) for x in text.split(",")]

    if args.touching_only:
        n = (sizes(args.scene_a_sizes) or scene_a_default(args.quick))[0]
        result: dict[str, Any] = {"touching": bench_touching(n, TOUCHING_SHARES, threads, args.repeats)}
        text = touching_markdown(result["touching"])
    else:
        result = run(args.quick, threads, args.repeats, not args.no_sinks, not args.no_jit,
                     sizes(args.rain_sizes), sizes(args.cloth_sizes), sizes(args.scene_a_sizes))
        text = markdown(result)
    print(text)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "speed.json").write_text(json.dumps(result, indent=2, default=float))
        (out / "speed.md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
