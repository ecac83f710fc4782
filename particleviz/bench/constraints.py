"""Rigid rods (Lagrange-multiplier constraints) against stiff springs: work against accuracy, and the
solve's cost as the number of constraints grows.

Two problems, each released at rest and run for a fixed time:

- **rope**: 20 links of 5 cm (1 m, 1 kg in all), one end fixed, released horizontal under gravity, 1 s;
- **cloth**: a 10 x 10 grid (structural links of 10 cm, 1 kg), two opposite corners fixed, released
  horizontal, 0.25 s (a sheet of rods alone is a mechanism: once it folds, after ~0.4 s, its motion is
  so sensitive that no step size converges to the reference).

Each is modelled by :class:`particleviz.Rods` (feedback (ks, kd) = (400, 40)) under RK4, Verlet and
symplectic Euler, and by :class:`particleviz.DampedSprings` of stiffness ks (swept; damping 2 % of
critical per link) under implicit Euler and, where stable, Verlet and RK4. For every run: wall time
(min of ``repeats``), the largest stretch ``max |len / L - 1|`` over the run (sampled every step) and the
largest distance at the end from a fine reference (rods, RK4 at ``REFERENCE_DT``; metres). Then the solve
alone: a symplectic-Euler step (one force evaluation) with and without the rods, one cold solve, and
the CG iterations, for cloths of rods with 10^2 ... 10^5 constraints.

Then, for the solver choice (issue #20): one symplectic-Euler step (the multiplier solve and the
projection onto the constraints) with CG, the L D L^T factorisation and ``auto``, on flat and wavy cloths
of 10^3 to 10^5 rods, hanging chains of 10^3 to 10^5 rods and hanging binary trees of 10^3 to 10^5 rods,
beside scipy's own SuperLU factor-and-solve of the same J W J^T in the same run; and the drift of a
double pendulum (rod error, energy error, first and last quarter) under every integrator with and
without the projection.

``particleviz bench constraints [--quick] [--out DIR] [--only solvers|drift] [--drift-seconds S]``
prints the tables and writes ``constraints_work_accuracy.png`` and ``constraints_scaling.png``.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import particleviz as pv

G = 9.81
ROD_FEEDBACK = (400.0, 40.0)
REFERENCE_DT = 2.5e-5


@dataclass
class Problem:
    """Particles ``x`` ``(N, 3)`` m, links ``pairs`` ``(M, 2)``, fixed mask, mass per particle (kg), and
    the simulated time ``duration`` (s)."""

    name: str
    x: np.ndarray
    pairs: np.ndarray
    fixed: np.ndarray
    mass: float
    duration: float
    #: symplectic-Euler steps (1 ms) :func:`solver_costs` runs before it times the next ones
    settle_steps: int = 2


def rope(links: int = 20, duration: float = 1.0) -> Problem:
    x = np.stack([np.linspace(0.0, 1.0, links + 1), np.zeros(links + 1), np.zeros(links + 1)], axis=1)
    pairs = np.stack([np.arange(links), np.arange(1, links + 1)], axis=1)
    fixed = np.zeros(links + 1, bool)
    fixed[0] = True
    return Problem("rope", x, pairs, fixed, 1.0 / (links + 1), duration)


def cloth(n: int = 10, duration: float = 0.25, spacing: float = 0.1, wave: float = 0.0) -> Problem:
    """An ``n`` x ``n`` grid in the horizontal plane, structural links only, diagonally opposite corners
    fixed (two corners of one edge would make that edge a taut chain of rods: infinite tension).

    ``wave`` > 0 (metres) drapes it over ``z = wave sin(3 pi u) sin(2 pi v)`` (``u``, ``v`` in 0..1 across
    the sheet): no two rods are then at right angles, as in a cloth in motion, so every pair of rods
    sharing a particle couples in J W J^T (a flat sheet's perpendicular rods leave zeros that a
    factorisation dropping zeros exploits and a moving cloth never has)."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    u, v = i.ravel() / max(n - 1, 1), j.ravel() / max(n - 1, 1)
    z = wave * np.sin(3.0 * np.pi * u) * np.sin(2.0 * np.pi * v)
    x = np.stack([i.ravel() * spacing, j.ravel() * spacing, z], axis=1)
    ids = np.arange(n * n).reshape(n, n)
    pairs = np.concatenate([np.stack([ids[:-1].ravel(), ids[1:].ravel()], 1),
                            np.stack([ids[:, :-1].ravel(), ids[:, 1:].ravel()], 1)])
    fixed = np.zeros(n * n, bool)
    fixed[[ids[0, 0], ids[n - 1, n - 1]]] = True
    return Problem("wavy" if wave > 0.0 else "cloth", x, pairs, fixed, 1.0 / (n * n), duration)


def moving_cloth(n: int, steps: int = 120) -> Problem:
    """The wavy ``n`` x ``n`` cloth of :func:`cloth` timed after ``steps`` of its fall (1 ms): its rods
    then turn further each step, and the projection iterates 3-4x as often as in its first steps."""
    p = cloth(n, spacing=1.0 / n, wave=0.1)
    return Problem("moving", p.x, p.pairs, p.fixed, p.mass, p.duration, settle_steps=steps)


def build(problem: Problem, model: str, integrator: str, dt: float, ks: float = 0.0) -> pv.Simulation:
    """``model`` ``"rods"`` or ``"springs"`` (stiffness ``ks`` N/m, 2 % of critical damping per link)."""
    s = pv.ParticleSystem(dim=3)
    s.add_particles(problem.x, masses=problem.mass, fixed=problem.fixed)
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    if model == "rods":
        s.add_constraint(pv.Rods(problem.pairs, feedback=ROD_FEEDBACK))
    else:
        kd = 0.02 * 2.0 * np.sqrt(ks * problem.mass / 2.0)
        s.add_force(pv.DampedSprings(problem.pairs, stiffness=ks, damping=kd))
    return pv.Simulation(s, integrator, dt, name=problem.name)


@dataclass
class Run:
    problem: str
    model: str
    integrator: str
    dt: float
    ks: float
    seconds: float
    stretch: float
    error: float


def _lengths(s: pv.ParticleSystem, pairs: np.ndarray) -> np.ndarray:
    x = s.positions
    return np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)


def run_once(problem: Problem, model: str, integrator: str, dt: float, ks: float = 0.0
             ) -> tuple[float, float, np.ndarray]:
    """``(wall seconds, max stretch, final positions)``; raises StabilityError when it blows up."""
    sim = build(problem, model, integrator, dt, ks)
    rest = _lengths(sim.system, problem.pairs)
    steps = int(round(problem.duration / dt))
    sim.step()  # compile and plan outside the timing
    sim.reset()
    stretch, seconds = 0.0, 0.0
    for _ in range(steps):
        t0 = time.perf_counter()
        sim.step()
        seconds += time.perf_counter() - t0
        stretch = max(stretch, float(np.abs(_lengths(sim.system, problem.pairs) / rest - 1.0).max()))
    return seconds, stretch, sim.system.positions.copy()


def reference(problem: Problem, dt: float) -> np.ndarray:
    return run_once(problem, "rods", "rk4", dt)[2]


def sweep(problem: Problem, quick: bool, repeats: int) -> list[Run]:
    """Every (model, integrator, dt, ks) of the work-accuracy plot that stays stable."""
    ref = reference(problem, 1e-4 if quick else REFERENCE_DT)
    dts = (4e-3, 1e-3) if quick else (4e-3, 2e-3, 1e-3, 5e-4, 2.5e-4)
    stiff = (1e3, 1e5) if quick else (1e3, 1e4, 1e5, 1e6)
    plans = [("rods", i, dt, 0.0) for i in ("rk4", "verlet", "symplectic_euler") for dt in dts]
    for ks in stiff:
        omega = 2.0 * np.sqrt(ks / problem.mass) * 2.0  # a link between two light ends, grid: x2
        for integrator, limit in (("implicit_euler", np.inf), ("verlet", 2.0), ("rk4", 2.8)):
            sdts = [dt for dt in dts + ((1e-4, 5e-5, 2.5e-5) if not quick else (1e-4,)) if omega * dt < limit]
            plans += [("springs", integrator, dt, ks) for dt in sdts[:4]]
    runs = []
    for model, integrator, dt, ks in plans:
        try:
            best, stretch, x = np.inf, 0.0, None
            for _ in range(repeats):
                sec, stretch, x = run_once(problem, model, integrator, dt, ks)
                best = min(best, sec)
        except pv.StabilityError:
            continue
        error = float(np.linalg.norm(x - ref, axis=1).max())
        if not np.isfinite(error) or error > 1.0:
            continue
        runs.append(Run(problem.name, model, integrator, dt, ks, best, stretch, error))
    return runs


@dataclass
class Scaling:
    """Per symplectic-Euler step (one force evaluation) of an n x n cloth of rods solved by CG
    (``method="cg"``): seconds with the rods (warm-started solve) and without them, seconds of one cold
    solve, and the CG iterations of each."""

    constraints: int
    particles: int
    step_seconds: float
    free_step_seconds: float
    cold_solve_seconds: float
    warm_iterations: float
    cold_iterations: int


def scaling(sizes: tuple[int, ...], steps: int = 5) -> list[Scaling]:
    """:class:`Scaling` for n x n cloths of rods (2 n (n - 1) constraints), ``steps`` steps each (min)."""
    out = []
    for n in sizes:
        problem = cloth(n, duration=1.0, spacing=1.0 / n)
        sim = build(problem, "rods", "symplectic_euler", 1e-3)
        s, solver = sim.system, sim.system.constraint_solver
        solver.method = "cg"  # the table is CG's cost and iterations (auto would switch to the factorisation)
        sim.run(steps=2)  # compile, warm start
        it0, solves0 = solver.total_iterations, solver.solves
        with_c = min(_timed(sim.step) for _ in range(steps))
        warm = (solver.total_iterations - it0) / max(1, solver.solves - solves0)
        solver.warm_start = False
        plan = s.plan()
        b = s.buffers()
        cold = min(_timed(solver.solve, s, b.y, b.force, plan.g, plan.drag_k) for _ in range(2))
        cold_iterations = solver.iterations
        saved, s.constraints = s.constraints, []
        s.version += 1
        sim.step()
        without = min(_timed(sim.step) for _ in range(steps))
        s.constraints = saved
        s.version += 1
        out.append(Scaling(len(problem.pairs), len(problem.x), with_c, without, cold, warm, cold_iterations))
    return out


def hanging_chain(links: int, length: float = 1.0, omega: float = 0.0) -> Problem:
    """A chain of ``links`` rods hanging straight down from a fixed pivot (1 kg in all), set turning about
    it as a rigid line at ``omega`` rad/s. At rest (the default) it is in equilibrium: the solve still
    finds every rod's tension (J W J^T is the chain's tridiagonal matrix) and the projection its velocity
    solve. In motion its finest links need short steps: their transverse waves take ~L sqrt(m_link / T)
    per link (1e-4 s for 10^4 links of 0.1 mm), and at 1 ms the projection of a swinging 10^4-rod chain
    stops converging after a few steps."""
    depth = np.linspace(0.0, length, links + 1)
    x = np.stack([np.zeros(links + 1), np.zeros(links + 1), -depth], axis=1)
    pairs = np.stack([np.arange(links), np.arange(1, links + 1)], axis=1)
    fixed = np.zeros(links + 1, bool)
    fixed[0] = True
    problem = Problem("chain", x, pairs, fixed, 1.0 / (links + 1), 1.0)
    problem.v = np.stack([omega * depth, np.zeros(links + 1), np.zeros(links + 1)], axis=1)  # type: ignore
    return problem


def hanging_tree(depth: int, length: float = 1.0) -> Problem:
    """A binary tree of rods hanging from a fixed root (1 kg in all): every particle above the leaves holds
    two children, spread sideways so that no rod is vertical, ``depth`` levels, ``2^(depth+1) - 2``
    rods. At rest under gravity: an acyclic structure (Baraff 1996) whose J W J^T factors without fill."""
    count = 2 ** (depth + 1) - 1
    x = np.zeros((count, 3))
    pairs = []
    for node in range(1, count):
        parent = (node - 1) // 2
        level = int(np.log2(node + 1))
        side = 1.0 if node % 2 else -1.0
        x[node] = x[parent] + [side * length / 2.0 ** level, 0.3 * length / 2.0 ** level, -length / depth]
        pairs.append((parent, node))
    fixed = np.zeros(count, bool)
    fixed[0] = True
    return Problem("tree", x, np.array(pairs), fixed, 1.0 / count, 1.0)


#: CG is not timed beyond this many rows: its iterations grow with the size (53 s a step on the
#: 10^5-rod cloth when it was measured), and the direct solve is what ``auto`` picks there
CG_ROWS_LIMIT = 20_000


@dataclass
class SolverCost:
    """One symplectic-Euler step (the multiplier solve and the projection) of ``problem`` with ``method``
    (``seconds``: min over the timed steps, None when the method failed: ``note`` says why), and in the
    same run scipy's SuperLU factorising and solving the same J W J^T (``superlu_seconds``);
    ``projection_iterations``: the projection's Newton iterations in the last timed step (each a solve:
    they are most of a step's cost, and they grow as a cloth gathers speed)."""

    problem: str
    constraints: int
    method: str
    seconds: float | None
    iterations: int
    superlu_seconds: float
    note: str = ""
    projection_iterations: int = 0


def _system_of(problem: Problem, method: str) -> pv.Simulation:
    s = pv.ParticleSystem(dim=3)
    s.add_particles(problem.x, getattr(problem, "v", None), masses=problem.mass, fixed=problem.fixed)
    s.add_force(pv.Gravity((0.0, 0.0, -G)))
    s.add_constraint(pv.Rods(problem.pairs))
    s.constraint_solver.method = method
    return pv.Simulation(s, "symplectic_euler", 1e-3, name=problem.name)


def superlu_reference(sim: pv.Simulation) -> float:
    """Seconds scipy's SuperLU (default options) takes to factor and solve J W J^T at the current state,
    the matrix assembled by numpy from the rods (outside the timing)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.linalg import splu

    s = sim.system
    rods = s.constraints[0]
    x = s.positions
    a, b = rods.a, rods.b
    u = x[a] - x[b]
    u /= np.linalg.norm(u, axis=1)[:, None]
    w = np.where(s.fixed, 0.0, 1.0 / s.masses)
    m, dim = len(a), s.dim
    cols = np.concatenate([a[:, None] * dim + np.arange(dim), b[:, None] * dim + np.arange(dim)], axis=1)
    vals = np.concatenate([u * np.sqrt(w[a])[:, None], -u * np.sqrt(w[b])[:, None]], axis=1)
    keep = vals != 0.0
    rows = np.broadcast_to(np.arange(m)[:, None], vals.shape)
    B = csr_matrix((vals[keep], (rows[keep], cols[keep])), shape=(m, dim * s.n))
    A = (B @ B.T).tocsc()
    rhs = np.ones(m)
    t0 = time.perf_counter()
    splu(A).solve(rhs)
    return time.perf_counter() - t0


def solver_costs(problems: list[Problem], methods=("cg", "direct", "auto"),
                 steps: int = 3, repeats: int = 1) -> list[SolverCost]:
    """:class:`SolverCost` of every problem and method (warm: ``problem.settle_steps`` first; CG does not
    run the :func:`moving_cloth`'s fall). With ``repeats`` the same
    steps from the same start are timed that many times (the min is kept: on a shared machine one
    sequence can run 1.5x slow)."""
    out = []
    for problem in problems:
        reference = None
        for method in methods:
            sim = _system_of(problem, method)
            solver = sim.system.constraint_solver
            if method == "cg" and (len(problem.pairs) > CG_ROWS_LIMIT or problem.settle_steps > 2):
                big = len(problem.pairs) > CG_ROWS_LIMIT
                why = f"> {CG_ROWS_LIMIT} rows" if big else "its fall under CG: minutes"
                out.append(SolverCost(problem.name, len(problem.pairs), method, None, 0, 0.0,
                                      f"not run ({why})"))
                continue
            try:
                best = math.inf
                for rep in range(repeats):
                    if rep:
                        sim = _system_of(problem, method)
                        solver = sim.system.constraint_solver
                    sim.run(steps=problem.settle_steps)
                    best = min(best, min(_timed(sim.step) for _ in range(steps)))
                note = ""
            except pv.StabilityError as exc:
                best, note = None, str(exc).split(": ", 2)[-1][:90]
            if reference is None:
                reference = min(superlu_reference(sim) for _ in range(2))
            out.append(SolverCost(problem.name, len(problem.pairs), method, best, solver.iterations,
                                  reference, note, solver.projection_iterations))
        for cost in out:
            if cost.problem == problem.name and cost.constraints == len(problem.pairs):
                cost.superlu_seconds = reference or 0.0
    return out


@dataclass
class Drift:
    """A double pendulum (two 1 m rods, defaults) run ``duration`` s at ``dt``: the largest rod error (m)
    and energy error over what it can spend, and the largest energy error in the first and the last
    quarter (a trend shows as last > first); ``note`` when the run stopped."""

    integrator: str
    projection: bool
    rod_error: float
    energy_error: float
    first_quarter: float
    last_quarter: float
    note: str = ""


def _pendulum_energy(s: pv.ParticleSystem) -> float:
    """Kinetic plus gravitational energy (J) of the 2-D double pendulum of unit masses."""
    return float(0.5 * (s.velocities**2).sum() + G * s.positions[:, 1].sum())


def drift(integrators: list[str], duration: float, dt: float = 5e-4) -> list[Drift]:
    """:class:`Drift` of each integrator with and without the projection."""
    out = []
    for integrator in integrators:
        for projection in (True, False):
            s = pv.ParticleSystem(dim=2)
            t1, t2 = np.radians(120.0), np.radians(160.0)
            p1 = np.array([np.sin(t1), -np.cos(t1)])
            s.add_particles(np.array([[0.0, 0.0], p1, p1 + [np.sin(t2), -np.cos(t2)]]),
                            fixed=np.array([True, False, False]))
            s.add_force(pv.Gravity((0.0, -G)))
            s.add_constraint(pv.Rods([[0, 1], [1, 2]]))
            s.constraint_solver.projection = projection
            sim = pv.Simulation(s, integrator, dt)

            e0 = _pendulum_energy(s)
            spend = e0 + 3.0 * G
            rod, errors, note = 0.0, [], ""
            try:
                for _ in range(int(round(duration / dt)) // 20):
                    sim.run(steps=20)
                    lengths = np.linalg.norm(np.diff(s.positions, axis=0), axis=1)
                    rod = max(rod, float(np.abs(lengths - 1.0).max()))
                    errors.append(abs(_pendulum_energy(s) - e0) / spend)
            except pv.StabilityError as exc:
                note = f"stopped at t = {s.time:.3g} s ({getattr(exc, 'kind', 'non-finite')})"
            e = np.array(errors) if errors else np.array([np.nan])
            q = max(1, len(e) // 4)
            out.append(Drift(integrator, projection, rod, float(e.max()), float(e[:q].max()),
                             float(e[-q:].max()), note))
    return out


def _timed(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


def _label(r: Run) -> str:
    return f"{r.model} {r.integrator}" + (f" ks={r.ks:.0e}" if r.model == "springs" else "")


#: colour per model (rods) or spring stiffness, marker and line per integrator
_COLORS = {0.0: "#1f4fd8", 1e3: "#f0a020", 1e4: "#e0602a", 1e5: "#c02050", 1e6: "#701070"}
_STYLE = {"rk4": ("o", "-"), "verlet": ("^", "--"), "symplectic_euler": ("v", ":"),
          "implicit_euler": ("s", "-.")}


def _plot(runs: list[Run], scale: list[Scaling], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    problems = list(dict.fromkeys(r.problem for r in runs))
    fig, axes = plt.subplots(2, len(problems), figsize=(5.0 * len(problems), 7.6), squeeze=False)
    for col, name in enumerate(problems):
        mine = [r for r in runs if r.problem == name]
        for label in dict.fromkeys(_label(r) for r in mine):
            group = sorted((r for r in mine if _label(r) == label), key=lambda r: -r.dt)
            marker, line = _STYLE.get(group[0].integrator, ("x", "-"))
            color = _COLORS.get(group[0].ks, "grey")
            width = 2.0 if group[0].model == "rods" else 1.0
            for row, key in enumerate(("error", "stretch")):
                values = [max(getattr(r, key), 1e-16) for r in group]
                axes[row, col].loglog([r.seconds for r in group], values, marker=marker, ls=line, color=color,
                                      ms=4, lw=width, label=label)
        axes[0, col].set_title(f"{name}: position error at the end")
        axes[1, col].set_title(f"{name}: largest stretch during the run")
        for row, ylabel in enumerate(("max |x - x_ref| (m)", "max |len/L - 1|")):
            ax = axes[row, col]
            ax.set_xlabel("wall time (s)")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3, which="both")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    paths = [out / "constraints_work_accuracy.png", out / "constraints_scaling.png"]
    fig.savefig(paths[0], dpi=72)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5.0, 3.4))
    m = [c.constraints for c in scale]
    ax.loglog(m, [c.step_seconds * 1e3 for c in scale], "o-", label="step with rods, warm start (ms)")
    ax.loglog(m, [c.free_step_seconds * 1e3 for c in scale], "^:", label="step without rods (ms)")
    ax.loglog(m, [c.cold_solve_seconds * 1e3 for c in scale], "d-", label="one cold solve (ms)")
    ax.loglog(m, [c.warm_iterations for c in scale], "s--", label="CG iterations, warm")
    ax.loglog(m, [c.cold_iterations for c in scale], "x--", label="CG iterations, cold")
    ax.set_xlabel("constraints (rods of an n x n cloth)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(paths[1], dpi=72)
    plt.close(fig)
    return paths


def _print_costs(costs: list[SolverCost]) -> None:
    print("\nsolve + projection per symplectic-Euler step, and SuperLU on the same J W J^T:")
    print(f"{'':<6}{'problem':<6} {'constraints':>11} {'method':<7} {'step ms':>10} {'CG its':>7} "
          f"{'proj its':>8} {'SuperLU ms':>10}")
    for c in costs:
        ms = f"{c.seconds * 1e3:.2f}" if c.seconds is not None else "failed"
        print(f"solve {c.problem:<6} {c.constraints:>11} {c.method:<7} {ms:>10} {c.iterations:>7} "
              f"{c.projection_iterations:>8} {c.superlu_seconds * 1e3:>10.2f} {c.note}")


def _print_drift(drifts: list[Drift], seconds: float) -> None:
    print(f"\ndouble pendulum, {seconds:g} s at 0.5 ms, defaults (no feedback):")
    print(f"{'':<6}{'integrator':<17} {'projection':<10} {'rod err m':>10} {'energy err':>10} "
          f"{'first 1/4':>10} {'last 1/4':>10}")
    for d in drifts:
        print(f"drift {d.integrator:<17} {'on' if d.projection else 'off':<10} {d.rod_error:>10.2e} "
              f"{d.energy_error:>10.2e} {d.first_quarter:>10.2e} {d.last_quarter:>10.2e} {d.note}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="particleviz bench constraints",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="bench-out", help="folder for the PNG plots (default bench-out/)")
    parser.add_argument("--quick", action="store_true", help="a few seconds: fewer runs, coarse reference")
    parser.add_argument("--repeats", type=int, default=None, help="timing repeats per run (min is kept)")
    parser.add_argument("--drift-seconds", type=float, default=None,
                        help="simulated seconds of the drift runs (default 20, --quick 1)")
    parser.add_argument("--only", choices=("all", "solvers", "drift"), default="all",
                        help="run only the solver-cost sweep or only the drift runs")
    parser.add_argument("--chains-only", action="store_true",
                        help="with --only solvers: the chains and trees alone")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    repeats = args.repeats or (1 if args.quick else 2)
    if args.only == "all":
        problems = [rope(10, 0.2), cloth(5, 0.15)] if args.quick else [rope(), cloth()]
        runs = [r for p in problems for r in sweep(p, args.quick, repeats)]
        print(f"{'problem':<6} {'model':<8} {'integrator':<17} {'ks N/m':>8} {'dt s':>8} {'wall s':>8} "
              f"{'stretch':>9} {'error m':>9}")
        for r in runs:
            ks = f"{r.ks:.0e}" if r.model == "springs" else "-"
            print(f"{r.problem:<6} {r.model:<8} {r.integrator:<17} {ks:>8} {r.dt:>8.1e} {r.seconds:>8.3f} "
                  f"{r.stretch:>9.2e} {r.error:>9.2e}")
        sizes = (8, 23) if args.quick else (8, 23, 71, 224)
        scale = scaling(sizes, steps=3 if args.quick else 5)
        print(f"\n{'constraints':>11} {'particles':>9} {'step ms':>9} {'no rods ms':>10} {'cold ms':>9} "
              f"{'CG warm':>8} {'CG cold':>8}")
        for c in scale:
            print(f"{c.constraints:>11} {c.particles:>9} {c.step_seconds * 1e3:>9.3f} "
                  f"{c.free_step_seconds * 1e3:>10.3f} {c.cold_solve_seconds * 1e3:>9.3f} "
                  f"{c.warm_iterations:>8.1f} {c.cold_iterations:>8d}")
    if args.only in ("all", "solvers"):
        if args.quick:
            problems = ([cloth(n, spacing=1.0 / n) for n in (8, 23)]
                        + [cloth(n, spacing=1.0 / n, wave=0.1) for n in (8, 23)] + [moving_cloth(23, 40)]
                        + [hanging_chain(k) for k in (100, 1000)] + [hanging_tree(6)])
        else:
            problems = ([cloth(n, spacing=1.0 / n) for n in (23, 71, 224)]
                        + [cloth(n, spacing=1.0 / n, wave=0.1) for n in (23, 71, 224)] + [moving_cloth(71)]
                        + [hanging_chain(k) for k in (1000, 10_000, 100_000)]
                        + [hanging_tree(d) for d in (9, 12, 16)])
        if args.only == "solvers" and args.chains_only:
            problems = [p for p in problems if p.name in ("chain", "tree")]
        _print_costs(solver_costs(problems, steps=2 if args.quick else 3, repeats=repeats))
    if args.only in ("all", "drift"):
        seconds = args.drift_seconds if args.drift_seconds is not None else (1.0 if args.quick else 20.0)
        names = ["verlet", "symplectic_euler", "rk4"] if args.quick else sorted(pv.INTEGRATORS)
        _print_drift(drift(names, seconds), seconds)
    if args.only == "all":
        paths = _plot(runs, scale, out)
        print(f"\nwrote {paths[0]} and {paths[1]}")
    return 0
