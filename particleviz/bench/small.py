"""``particleviz bench small``: small scenes, where Python's per-step cost used to dominate.

- **rope**: the rope scene with 20 links (21 particles, two spring sets, gravity, drag, a ground plane
  with friction): microseconds per step of ``Simulation.run`` (the steps between frames in one compiled
  call) against the per-step path (``Simulation.step`` in a Python loop, what ``run`` did before), for
  symplectic Euler, RK4 and Verlet at the scene's dt; and under RK4 against a hand-written numba loop of
  the same forces (:mod:`.peer_rope`), in interleaved rounds;
- **chain**: 200 particles hanging on damped springs (ks 2000 N/m, kd 0.5 kg/s, 10 g each, top pinned,
  pushed sideways), T = 1 s: the wall time to reach a final position error <= 1e-6 m (max over particles,
  against scipy DOP853 at rtol = atol = 1e-12) for particleviz DOP853 (compiled run, and the per-step
  Python path), scipy's DOP853 (``solve_ivp``) and diffrax's Dopri8 (JAX, float64, jit-compiled), each at
  the loosest tolerance rtol = atol = 10^(-k/2) that reaches it. "first call" includes compilation:
  diffrax's tracing and XLA compile; for particleviz a fresh process loading its compiled loop from
  numba's on-disk cache, after numba itself was started by a step of another scene, and also with that
  start-up counted (``--cold`` also measures a fresh process with an empty cache: a full compile).

Each figure is the best of ``--repeats``; all rows come from one run (the chain's timed runs
interleaved round by round). The rope also reports the thread's
CPU time per step (``time.thread_time``), which on a machine shared with other jobs excludes the time
the thread waited for a core. scipy and diffrax rows are skipped
with a message when the package is not installed (``pip install scipy jax diffrax``).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

import numpy as np

import particleviz as pv
from particleviz.bench.problems import build_chain

#: the issue's hanging chain: 200 particles, ks 2000 N/m, kd 0.5 kg/s, 10 g, T = 1 s
CHAIN = dict(n=200, ks=2000.0, kd=0.5, mass=0.01, T=1.0)
TARGET = 1e-6
TOLERANCES = [10.0 ** (-k / 2) for k in range(4, 23)]


# ---------------------------------------------------------------------------------------------- rope
def _per_step(fn, steps: int) -> tuple[float, float]:
    """(wall-clock, thread CPU) seconds per step of ``fn()``, which takes ``steps`` steps."""
    t0, c0 = time.perf_counter(), time.thread_time()
    fn()
    return (time.perf_counter() - t0) / steps, (time.thread_time() - c0) / steps


def rope_rows(repeats: int = 5, steps: int = 2000) -> list[dict]:
    """Per-step microseconds on the 21-particle rope: compiled ``run`` against the per-step path."""
    from particleviz.scenes import rope

    rows = []
    for name in ("symplectic_euler", "rk4", "verlet"):
        compiled, stepped = rope.build(integrator=name, links=20), rope.build(integrator=name, links=20)
        compiled.run(steps=50)  # compile (or load from the cache) and warm up
        for _ in range(50):
            stepped.step()
        best = {"c": np.inf, "s": np.inf, "c_cpu": np.inf, "s_cpu": np.inf}
        for _ in range(repeats):
            for key, fn in (("c", lambda sim=compiled: sim.run(steps=steps)),
                            ("s", lambda sim=stepped: [sim.step() for _ in range(steps)])):
                wall, cpu = _per_step(fn, steps)
                best[key], best[key + "_cpu"] = min(best[key], wall), min(best[key + "_cpu"], cpu)
        same = np.array_equal(compiled.system.get_state(), stepped.system.get_state())
        rows.append({"integrator": name, "compiled_us": best["c"] * 1e6, "per_step_us": best["s"] * 1e6,
                     "compiled_cpu_us": best["c_cpu"] * 1e6, "per_step_cpu_us": best["s_cpu"] * 1e6,
                     "bit_identical": same, "reason": compiled.compiled_reason()})
    return rows


def hand_written_rk4(repeats: int = 5, steps: int = 2000) -> dict:
    """The rope under RK4: particleviz's compiled ``run`` against the hand-written numba loop
    (:mod:`.peer_rope`), rounds interleaved: best microseconds per step of each (wall and thread CPU),
    and the largest position difference after 0.3 s, before the rope can reach the ground (where the
    two contact treatments differ)."""
    from particleviz.scenes import rope

    from . import peer_rope

    h = 1 / 500
    peer_rope.run(peer_rope.rope_arrays(20), h, 10)  # compile (or load from the cache)
    best = {"p": np.inf, "h": np.inf, "p_cpu": np.inf, "h_cpu": np.inf}
    for _ in range(repeats):
        sim = rope.build(integrator="rk4", links=20)
        sim.run(steps=50)  # its chunk size settles
        arrays = peer_rope.rope_arrays(20)
        for key, fn in (("p", lambda sim=sim: sim.run(steps=steps)),
                        ("h", lambda arrays=arrays: peer_rope.run(arrays, h, steps))):
            wall, cpu = _per_step(fn, steps)
            best[key], best[key + "_cpu"] = min(best[key], wall), min(best[key + "_cpu"], cpu)
    sim = rope.build(integrator="rk4", links=20)
    sim.run(steps=150)
    arrays = peer_rope.rope_arrays(20)
    peer_rope.run(arrays, h, 150)
    return {"particleviz_us": best["p"] * 1e6, "hand_us": best["h"] * 1e6,
            "particleviz_cpu_us": best["p_cpu"] * 1e6, "hand_cpu_us": best["h_cpu"] * 1e6,
            "difference_m": float(np.abs(arrays["x"].T - sim.system.positions).max())}


# ---------------------------------------------------------------------------------------------- chain
def chain_system(seed: int = 0) -> pv.ParticleSystem:
    p = {k: v for k, v in CHAIN.items() if k not in ("n", "T")}
    return build_chain(seed, n=int(CHAIN["n"]), **p)


def chain_reference(seed: int = 0) -> np.ndarray:
    """(n, 3) positions at T from scipy DOP853 at rtol = atol = 1e-12 on the numpy right-hand side."""
    from scipy.integrate import solve_ivp

    from particleviz.bench.problems import spring_rhs

    system = chain_system(seed)
    sol = solve_ivp(spring_rhs(system), (0.0, CHAIN["T"]), system.get_state(), method="DOP853", rtol=1e-12,
                    atol=1e-12)
    system.set_state(sol.y[:, -1])
    return system.positions.copy()


def _error(positions: np.ndarray, truth: np.ndarray) -> float:
    return float(np.max(np.linalg.norm(positions - truth, axis=1)))


def particleviz_run(tol: float, compiled: bool = True, seed: int = 0) -> tuple[float, np.ndarray]:
    """(seconds, end positions) of particleviz DOP853 over T: one frame of ``Simulation.run`` (compiled),
    or the integrator's Python step (``compiled=False``, the path before compiled runs)."""
    from particleviz.integrators import DOP853

    system = chain_system(seed)
    integ = DOP853(rtol=tol, atol=tol, max_substeps=10**8)
    sim = pv.Simulation(system, integ, dt=CHAIN["T"])
    t0 = time.perf_counter()
    if compiled:
        sim.run(steps=1)
    else:
        integ.step(system, CHAIN["T"])
    return time.perf_counter() - t0, system.positions.copy()


def scipy_run(tol: float, seed: int = 0) -> tuple[float, np.ndarray]:
    """(seconds, end positions) of scipy's DOP853 on the numpy right-hand side."""
    from scipy.integrate import solve_ivp

    from particleviz.bench.problems import spring_rhs

    system = chain_system(seed)
    fun, y0 = spring_rhs(system), system.get_state()
    t0 = time.perf_counter()
    sol = solve_ivp(fun, (0.0, CHAIN["T"]), y0, method="DOP853", rtol=tol, atol=tol)
    seconds = time.perf_counter() - t0
    system.set_state(sol.y[:, -1])
    return seconds, system.positions.copy()


def diffrax_solver(seed: int = 0):
    """``solve(tol) -> (first-call seconds, timer of a later call, end positions)`` with diffrax Dopri8
    (float64, jit-compiled; a new jit per tolerance, so the first call includes its compile)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import diffrax
    import jax.numpy as jnp

    system = chain_system(seed)
    springs = next(f for f in system.forces if isinstance(f, pv.DampedSprings))
    n, dim = system.n, system.dim
    plan = system.plan()
    si, sj = jnp.asarray(springs.si), jnp.asarray(springs.sj)
    ks, kd, rest = jnp.asarray(springs.ks), jnp.asarray(springs.kd), jnp.asarray(springs.rest)
    free = jnp.asarray((~system.fixed).astype(float))
    inv_m = jnp.asarray(1.0 / system.masses)
    g, drag = jnp.asarray(plan.g)[:, None], float(plan.drag_k)

    def f(t, y, args):
        x, v = y[0], y[1]
        dx = x[:, si] - x[:, sj]
        dv = v[:, si] - v[:, sj]
        length = jnp.sqrt(jnp.sum(dx * dx, axis=0))
        c = -(ks * (length - rest) + kd * jnp.sum(dv * dx, axis=0) / length) / length
        fs = c * dx
        force = -drag * v + jnp.zeros_like(x).at[:, si].add(fs).at[:, sj].add(-fs)
        return jnp.stack([v * free, (g + force * inv_m) * free])

    y0 = jnp.asarray(system.buffers().y[:, :, :n].copy())
    term = diffrax.ODETerm(f)

    def solve(tol: float):
        """(first-call seconds, a timer of one more call, end positions) at rtol = atol = tol."""

        @jax.jit
        def run(y):
            sol = diffrax.diffeqsolve(term, diffrax.Dopri8(), 0.0, CHAIN["T"], None, y,
                                      stepsize_controller=diffrax.PIDController(rtol=tol, atol=tol),
                                      saveat=diffrax.SaveAt(t1=True), max_steps=200_000)
            return sol.ys[-1]

        t0 = time.perf_counter()
        out = run(y0).block_until_ready()
        first = time.perf_counter() - t0

        def timer() -> float:
            t0 = time.perf_counter()
            run(y0).block_until_ready()
            return time.perf_counter() - t0

        return first, timer, np.asarray(out)[0].T.reshape(n, dim)

    return solve


_FRESH = """
import time
t0 = time.perf_counter()
import particleviz as pv
from particleviz.bench.small import particleviz_run
if {warm}:  # numba's own start-up (its registries, ~1 s) paid by a step of another scene first
    s = pv.ParticleSystem()
    s.add_particles([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    s.add_force(pv.DampedSprings([[0, 1]], 10.0, 0.1))
    pv.Simulation(s, "rk4", 1e-3).step()
t1 = time.perf_counter()
seconds, x = particleviz_run({tol!r})
print(seconds, t1 - t0)
"""


def fresh_process_seconds(tol: float, cache_dir: str | None = None, warm: bool = True) -> float:
    """Seconds of the first compiled chain run in a new Python process: the compiled loop loaded from
    numba's on-disk cache (with ``cache_dir``: an empty cache there, so it compiles); ``warm``: after
    numba's start-up was paid by one step of another scene, else including it."""
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    out = subprocess.run([sys.executable, "-c", _FRESH.format(tol=tol, warm=warm)], capture_output=True,
                         text=True, env=env, check=True)
    return float(out.stdout.split()[0])


def _fastest(run, truth: np.ndarray) -> tuple[float, float, float] | None:
    """(tol, seconds, error) at the loosest tolerance of TOLERANCES whose error is <= TARGET."""
    for tol in TOLERANCES:
        seconds, x = run(tol)
        err = _error(x, truth)
        if err <= TARGET:
            return tol, seconds, err
    return None


def _seconds(run: Callable[..., tuple[float, np.ndarray]], tol: float, **options: Any) -> Callable[[], float]:
    """A timer: the seconds of ``run(tol, **options)``."""
    return lambda: run(tol, **options)[0]


def chain_rows(repeats: int = 5, cold: bool = False) -> list[dict]:
    """Time to 1e-6 m on the chain for every solver available here (see the module docstring)."""
    try:
        import scipy  # noqa: F401
    except ImportError:
        print("chain: skipped, it needs scipy for the reference solution (pip install scipy)")
        return []
    truth = chain_reference()
    rows: list[dict[str, Any]] = []
    timers: list[Callable[[], float]] = []
    particleviz_run(1e-4)  # loads (or compiles) the compiled loop
    found = _fastest(lambda tol: particleviz_run(tol), truth)
    if found:
        tol, _, err = found
        row: dict[str, Any] = {"solver": "particleviz dop853, compiled run", "tol": tol, "error": err}
        row["first_call"] = min(fresh_process_seconds(tol) for _ in range(3))
        row["first_in_process"] = min(fresh_process_seconds(tol, warm=False) for _ in range(3))
        if cold:
            with tempfile.TemporaryDirectory() as tmp:
                row["cold_compile"] = fresh_process_seconds(tol, tmp)
        rows.append(row)
        timers.append(_seconds(particleviz_run, tol))
    found = _fastest(lambda tol: particleviz_run(tol, compiled=False), truth)
    if found:
        tol, _, err = found
        rows.append({"solver": "particleviz dop853, per-step path", "tol": tol, "error": err})
        timers.append(_seconds(particleviz_run, tol, compiled=False))
    found = _fastest(scipy_run, truth)
    if found:
        tol, _, err = found
        rows.append({"solver": "scipy DOP853 (solve_ivp)", "tol": tol, "error": err})
        timers.append(_seconds(scipy_run, tol))
    try:
        solve = diffrax_solver()
    except ImportError:
        print("chain: diffrax row skipped: jax/diffrax not installed (pip install jax diffrax)")
    else:
        for tol in TOLERANCES:
            first, timer, x = solve(tol)
            err = _error(x, truth)
            if err <= TARGET:
                rows.append({"solver": "diffrax Dopri8 (JAX, jit)", "tol": tol, "error": err,
                             "first_call": first})
                timers.append(timer)
                break
    # the timed runs interleaved, round by round, so every solver sees the same machine load
    for _ in range(repeats):
        for row, timer in zip(rows, timers, strict=True):
            row["seconds"] = min(row.get("seconds", np.inf), timer())
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="particleviz bench small", description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5, help="best of this many (default 5)")
    parser.add_argument("--steps", type=int, default=2000, help="rope steps per repeat (default 2000)")
    parser.add_argument("--cold", action="store_true", help="also time a fresh process with an empty cache")
    parser.add_argument("--skip-chain", action="store_true", help="only the rope")
    args = parser.parse_args(argv)
    print(f"rope, 21 particles, microseconds per step (best of {args.repeats} x {args.steps} steps)")
    print(f"{'':<18}{'wall clock':^37}{'CPU time of the thread':^37}")
    print(f"{'integrator':<18}" + f"{'compiled run':>14}{'per-step path':>15}{'ratio':>8}" * 2
          + "  bit-identical")
    for r in rope_rows(args.repeats, args.steps):
        print(f"{r['integrator']:<18}{r['compiled_us']:>14.2f}{r['per_step_us']:>15.2f}"
              f"{r['per_step_us'] / r['compiled_us']:>8.1f}{r['compiled_cpu_us']:>14.2f}"
              f"{r['per_step_cpu_us']:>15.2f}{r['per_step_cpu_us'] / r['compiled_cpu_us']:>8.1f}"
              f"  {r['bit_identical']}" + (f"  (not compiled: {r['reason']})" if r["reason"] else ""))
    print("(best of the repeats; CPU time excludes the time the thread waited for a core on a shared "
          "machine)")
    hw = hand_written_rk4(args.repeats, args.steps)
    print(f"\nrope under rk4 against a hand-written numba loop (bench/peer_rope.py; the same forces, "
          f"positions {hw['difference_m']:.1e} m apart after 0.3 s):")
    ratio, cpu_ratio = hw["particleviz_us"] / hw["hand_us"], hw["particleviz_cpu_us"] / hw["hand_cpu_us"]
    print(f"  particleviz compiled run {hw['particleviz_us']:.2f} us per step "
          f"(CPU {hw['particleviz_cpu_us']:.2f}), hand-written loop {hw['hand_us']:.2f} us "
          f"(CPU {hw['hand_cpu_us']:.2f}): {ratio:.2f}x (CPU {cpu_ratio:.2f}x)")
    if args.skip_chain:
        return 0
    print(f"\nchain, {CHAIN['n']} particles, ks {CHAIN['ks']:g} N/m, kd {CHAIN['kd']:g} kg/s, "
          f"{CHAIN['mass'] * 1e3:g} g, T = {CHAIN['T']:g} s: time to a position error <= {TARGET:g} m")
    print(f"{'solver':<36}{'rtol=atol':>10}{'error (m)':>11}{'seconds':>10}{'first call':>12}"
          f"{'+numba start':>14}{'cold':>8}")
    for r in chain_rows(args.repeats, args.cold):
        first = f"{r['first_call']:.4f}" if "first_call" in r else "-"
        start = f"{r['first_in_process']:.3f}" if "first_in_process" in r else "-"
        cold = f"{r['cold_compile']:.2f}" if "cold_compile" in r else "-"
        print(f"{r['solver']:<36}{r['tol']:>10.1e}{r['error']:>11.2e}{r['seconds']:>10.4f}{first:>12}"
              f"{start:>14}{cold:>8}")
    print("seconds: best of --repeats, compile excluded; first call: compile or cache load included "
          "(particleviz: a fresh process whose numba was started by another scene's step; "
          "+numba start: the same with numba's start-up; cold: with an empty numba cache)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
