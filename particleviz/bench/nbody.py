"""``particleviz bench nbody``: n-body gravity, the previous scalar gather against the blocked direct sum
and the Barnes-Hut tree, measured in one run.

Workloads are the galaxy scene's two colliding discs (``particleviz.scenes.galaxy``, ``2 * stars + 2``
bodies, softening 0.1, G = 1), float64:

- **direct**: pairs per second (N (N - 1) pair terms per evaluation) of the previous kernel
  (``kernels.nbody_gravity``, a per-particle gather whose inner sum stays scalar) and of the blocked sum
  (``kernels.nbody_direct``), on 1 and 2 threads, and the largest difference between the two relative to
  the force (both sum each particle's sources in the same ascending order);
- **tree**: seconds per force evaluation of the direct sum and of Barnes-Hut at several opening angles,
  N = 10^3 ... 10^5, and the tree's force error against the direct sum: per particle
  |F_tree - F_direct| / |F_direct|, median and 99th percentile. Above ``--direct-max`` bodies the
  direct sum is timed once, and the error is taken on ``--sample`` particles against an exact sum over
  all sources;
- **galaxy run**: velocity-Verlet steps per second of the galaxy scene with the tree at the largest N;
- **vectorisation**: packed instructions in the machine code of both kernels (``inspect_asm``).

Each time is the best of ``--repeats`` calls after an untimed warm-up call (JIT compile); the two direct
kernels are timed in three interleaved rounds of at least ``--min-time``/3 s of calls each. Usage::

    particleviz bench nbody [--sizes 1000,10000,100000] [--thetas 0.3,0.5,0.7] [--threads 1,2]
        [--direct-sizes 802,4002] [--direct-max 20000] [--repeats 3] [--min-time 1] [--sample 2000]
        [--no-run] [--no-asm]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from functools import partial

import numpy as np
from numba import njit, prange

from .. import kernels
from ..forces import NBodyGravity

SOFTENING = 0.1
G = 1.0
#: interleaved rounds of the previous and the new direct kernel
ROUNDS = 3


def galaxy_bodies(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(X (3, N), masses (N,))`` of the galaxy scene with about ``n`` bodies (two discs, two cores)."""
    from ..scenes import galaxy

    sim = galaxy.build(seed=seed, stars=max(1, (n - 2) // 2))
    s = sim.system
    return np.ascontiguousarray(s.positions.T), s.masses.copy()


def best_time(fn: Callable[[], object], repeats: int, min_total: float = 0.0) -> float:
    """Best wall time (s) of ``repeats`` calls (more while their total is under ``min_total`` s), after
    one untimed call."""
    fn()
    best, total, k = np.inf, 0.0, 0
    while k < repeats or total < min_total:
        t = time.perf_counter()
        fn()
        dt = time.perf_counter() - t
        best, total, k = min(best, dt), total + dt, k + 1
    return best


@njit(parallel=True, cache=True, error_model="numpy")
def exact_forces_at(X, mass, eps2, targets):
    """Reference: sum_j m_j (x_j - x_i) / (r^2 + eps2)^(3/2) for the listed targets, plain scalar loops
    (independent of the kernels measured), ``(dim, len(targets))``."""
    dim, n = X.shape[0], X.shape[1]
    out = np.zeros((dim, targets.shape[0]))
    for k in prange(targets.shape[0]):
        i = targets[k]
        for j in range(n):
            if j == i:
                continue
            r2 = eps2
            for d in range(dim):
                r2 += (X[d, j] - X[d, i]) ** 2
            w = mass[j] / (r2 * np.sqrt(r2))
            for d in range(dim):
                out[d, k] += w * (X[d, j] - X[d, i])
    return out


def relative_errors(f: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per particle |f - ref| / |ref| for ``(dim, N)`` arrays."""
    return np.linalg.norm(f - ref, axis=0) / np.linalg.norm(ref, axis=0)


def direct_rows(sizes: list[int], threads: list[int], repeats: int, min_time: float = 1.0) -> list[dict]:
    """Pairs per second of the previous gather and the blocked direct sum (same bodies, same run)."""
    rows = []
    eps2 = SOFTENING**2
    for n_req in sizes:
        X, m = galaxy_bodies(n_req)
        n = X.shape[1]
        f_old, f_new = np.zeros_like(X), np.zeros_like(X)
        kernels.nbody_gravity(X, m, G, eps2, f_old, n)
        kernels.nbody_direct(X, m, G, eps2, f_new, n)
        diff = float(np.max(relative_errors(f_new, f_old)))
        for t in threads:
            kernels.set_threads(t)
            scratch = np.zeros_like(X)
            calls = {"previous gather": partial(kernels.nbody_gravity, X, m, G, eps2, scratch, n),
                     "blocked direct": partial(kernels.nbody_direct, X, m, G, eps2, scratch, n)}
            best = dict.fromkeys(calls, np.inf)
            for _ in range(ROUNDS):  # interleaved, so a load change on the shared machine hits both
                for method, call in calls.items():
                    best[method] = min(best[method], best_time(call, repeats, min_total=min_time / ROUNDS))
            for method, s in best.items():
                rows.append(dict(method=method, n=n, threads=t, seconds=s, pairs_per_s=n * (n - 1) / s,
                                 max_rel_diff=diff if method == "blocked direct" else 0.0))
    kernels.set_threads(1)
    return rows


def tree_rows(sizes: list[int], thetas: list[float], threads: list[int], repeats: int, direct_max: int,
              sample: int) -> list[dict]:
    """Seconds per evaluation of the direct sum and Barnes-Hut, and the tree's error against the direct
    sum (the full direct sum up to ``direct_max`` bodies, ``sample`` exact targets above)."""
    rows = []
    eps2 = SOFTENING**2
    for n_req in sizes:
        X, m = galaxy_bodies(n_req)
        n = X.shape[1]
        kernels.set_threads(max(threads))
        if n <= direct_max:
            f_ref = np.zeros_like(X)
            kernels.nbody_direct(X, m, G, eps2, f_ref, n)
            targets = np.arange(n)
            ref = f_ref / (G * m)
        else:
            targets = np.random.default_rng(1).choice(n, size=min(sample, n), replace=False)
            ref = exact_forces_at(X, m, eps2, targets)
        for t in threads:
            kernels.set_threads(t)
            scratch = np.zeros_like(X)
            reps = repeats if n <= direct_max else 1
            s = best_time(partial(kernels.nbody_direct, X, m, G, eps2, scratch, n), reps)
            rows.append(dict(method="direct", n=n, threads=t, theta=None, seconds=s, median=0.0, p99=0.0))
            for theta in thetas:
                f = np.zeros_like(X)
                kernels.nbody_tree(X, m, G, eps2, theta, f, n)
                err = relative_errors(f[:, targets] / (G * m[targets]), ref)
                s = best_time(partial(kernels.nbody_tree, X, m, G, eps2, theta, scratch, n), repeats)
                rows.append(dict(method="barnes_hut", n=n, threads=t, theta=theta, seconds=s,
                                 median=float(np.median(err)), p99=float(np.percentile(err, 99))))
    kernels.set_threads(1)
    return rows


def galaxy_run(n: int, theta: float, threads: int, steps: int = 5) -> dict:
    """Velocity-Verlet steps per second of the galaxy scene at about ``n`` bodies with the tree."""
    from ..scenes import galaxy

    kernels.set_threads(threads)
    sim = galaxy.build(stars=max(1, (n - 2) // 2), method="barnes_hut", theta=theta)
    sim.run(steps=1)
    t = time.perf_counter()
    sim.run(steps=steps)
    s = (time.perf_counter() - t) / steps
    kernels.set_threads(1)
    return dict(n=sim.system.n, theta=theta, threads=threads, seconds_per_step=s)


#: what is counted in the compiled kernels, on whichever vector registers LLVM chose for this CPU (xmm,
#: ymm, or zmm with AVX-512): the float32 seed's packed square roots and divides as the float32 lanes
#: they cover (an xmm holds 4, a ymm 8, a zmm 16), float64 packed arithmetic on ymm or zmm as
#: instructions, and the scalar float64 square roots and divides a scalar loop would use
PACKED = {"vsqrtps lanes": r"vsqrtps\s[^\n]*%([xyz])mm", "vdivps lanes": r"vdivps\s[^\n]*%([xyz])mm",
          "vfmadd/vfnmadd...pd ymm/zmm": r"vfn?m(?:add|sub)\d{3}pd\s[^\n]*%[yz]mm",
          "vmulpd ymm/zmm": r"vmulpd\s[^\n]*%[yz]mm", "vsubpd ymm/zmm": r"vsubpd\s[^\n]*%[yz]mm",
          "scalar vsqrtsd/vdivsd": r"v(?:sqrt|div)sd\s"}
#: float32 lanes of a register by its letter
_PS_LANES = {"x": 4, "y": 8, "z": 16}


def _count(pattern: str, asm: str) -> int:
    """Matches of ``pattern`` in ``asm``; a pattern with a group (the register letter) counts float32
    lanes instead."""
    import re

    found = re.findall(pattern, asm)
    if re.compile(pattern).groups:
        return sum(_PS_LANES[r] for r in found)
    return len(found)


def packed_instructions() -> dict[str, dict[str, int]]:
    """Counts of :data:`PACKED` in the machine code of the direct sum's kernel and the tree's list sum
    (fresh, uncached compiles of the same source; numba's inspect_asm)."""
    import types

    from numba import njit as _njit

    from ..kernels import nbody

    out = {}
    X, m = galaxy_bodies(64)
    xs, ys, zs, ms, _ = nbody.pack_soa(X, m, X.shape[1], nbody.LANES)
    lst = np.zeros((8, 5))
    lanes = [np.zeros(nbody.GROUP) for _ in range(7)]
    # private: the inner loops themselves are what this inspects (their vector instructions)
    direct, listed = nbody._direct_sums, nbody._list_forces  # private: (see above)
    cases = (("direct sum", direct, (xs, ys, zs, ms, 0.01, 64, xs.copy(), xs.copy(), xs.copy())),
             ("tree list sum", listed, (lst, 8, *lanes[:4], 0.01, *lanes[4:])))
    for name, fn, args in cases:
        g = dict(fn.__globals__, NEWTON=True)
        copy = types.FunctionType(fn.__code__, g, fn.__name__ + "_inspect")
        kernel = _njit(nogil=True, error_model="numpy", fastmath={"contract"})(copy)
        kernel(*args)
        asm = kernel.inspect_asm(kernel.signatures[0])
        out[name] = {op: _count(pattern, asm) for op, pattern in PACKED.items()}
    return out


def markdown(direct: list[dict], tree: list[dict], run: dict | None, packed: dict | None = None) -> str:
    out = ["### Direct sum: previous gather against the blocked sum (M pairs/s, best of repeats)", "",
           "| N | threads | previous gather | blocked direct | speed-up | max rel. difference |",
           "|---|---|---|---|---|---|"]
    for old in (r for r in direct if r["method"] == "previous gather"):
        new = next(r for r in direct if r["method"] == "blocked direct" and r["n"] == old["n"]
                   and r["threads"] == old["threads"])
        out.append(f"| {old['n']} | {old['threads']} | {old['pairs_per_s'] / 1e6:.0f} | "
                   f"{new['pairs_per_s'] / 1e6:.0f} | {new['pairs_per_s'] / old['pairs_per_s']:.2f}x | "
                   f"{new['max_rel_diff']:.1e} |")
    out += ["", "### Direct sum against Barnes-Hut (s per force evaluation; tree error against direct)",
            "", "| N | threads | method | theta | s/eval | speed-up over direct | median rel. error | "
            "99th pct |", "|---|---|---|---|---|---|---|---|"]
    for r in tree:
        key = (r["n"], r["threads"])
        d = next(x for x in tree if x["method"] == "direct" and (x["n"], x["threads"]) == key)
        if r["method"] == "direct":
            out.append(f"| {r['n']} | {r['threads']} | direct | | {r['seconds']:.4g} | | | |")
        else:
            out.append(f"| {r['n']} | {r['threads']} | barnes_hut | {r['theta']} | {r['seconds']:.4g} | "
                       f"{d['seconds'] / r['seconds']:.1f}x | {r['median']:.1e} | {r['p99']:.1e} |")
    if packed:
        out += ["", "Instructions in the compiled kernels (numba inspect_asm): "
                + "; ".join(name + ": " + ", ".join(f"{op} x{k}" for op, k in ops.items())
                            for name, ops in packed.items())]
    if run:
        out += ["", f"Galaxy scene, {run['n']} bodies, Barnes-Hut theta = {run['theta']}, {run['threads']} "
                f"threads: {run['seconds_per_step'] * 1e3:.0f} ms per velocity-Verlet step "
                f"({1 / run['seconds_per_step']:.1f} steps/s)."]
    return "\n".join(out)


def _ints(text: str) -> list[int]:
    return [int(float(v)) for v in text.split(",") if v]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="particleviz bench nbody", description=__doc__.splitlines()[0])
    p.add_argument("--direct-sizes", default="802,4002", help="bodies for the direct-sum rows")
    p.add_argument("--sizes", default="1000,10000,100000", help="bodies for the tree rows")
    p.add_argument("--thetas", default="0.3,0.5,0.7")
    p.add_argument("--threads", default=None, help="thread counts (default 1 and all numba may use)")
    p.add_argument("--direct-max", type=int, default=20_000, help="largest N with a fully timed direct sum")
    p.add_argument("--sample", type=int, default=2000, help="exact targets for the error above --direct-max")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--min-time", type=float, default=1.0, help="least total time of a direct row's calls (s)")
    p.add_argument("--no-run", action="store_true", help="skip the galaxy-scene run at the largest N")
    p.add_argument("--no-asm", action="store_true", help="skip counting the kernels' vector instructions")
    a = p.parse_args(argv)
    limit = kernels.thread_limit()
    threads = _ints(a.threads) if a.threads else sorted({1, min(2, limit)})
    thetas = [float(v) for v in a.thetas.split(",") if v]
    for t in thetas:
        NBodyGravity(theta=t)  # the same validation as the force
    sizes = _ints(a.sizes)
    direct = direct_rows(_ints(a.direct_sizes), threads, a.repeats, a.min_time)
    tree = tree_rows(sizes, thetas, threads, a.repeats, a.direct_max, a.sample)
    run = None if a.no_run or not sizes else galaxy_run(max(sizes), 0.5 if 0.5 in thetas else thetas[0],
                                                       max(threads))
    print(markdown(direct, tree, run, None if a.no_asm else packed_instructions()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
