"""Benchmarks: ``particleviz bench accuracy|stability|energy|constraints|contact|speed|peers|small|nbody|
recording|mcap-writers|first-run [options]``.

- ``accuracy``: work against error of every integrator and scipy's solve_ivp (:mod:`.accuracy`).
- ``stability``: stability limits, stiffness sweeps, long-run drift, collision stress (:mod:`.stability`).
- ``energy``: the energy audit: passive scenes never gain energy (:mod:`.energy`).
- ``constraints``: rigid rods against stiff springs, work against accuracy; solve cost (:mod:`.constraints`).
- ``contact``: work against error with colliders for every integrator, against analytic answers
  (:mod:`.contact`).
- ``speed``: throughput, against a same-bytes streaming pass and the step without collisions (:mod:`.speed`).
- ``peers``: particleviz against hand-written numba, Taichi and Warp on their own scenes (:mod:`.peers`).
- ``small``: small scenes: per-step cost of a rope, a chain's time to 1e-6 against scipy and diffrax
  (:mod:`.small`).
- ``nbody``: n-body gravity, previous gather against the blocked direct sum and Barnes-Hut (:mod:`.nbody`).
- ``recording``: cost of recording sinks against a physics step (:mod:`.recording`).
- ``mcap-writers``: MCAP writer comparison (:mod:`.mcap_writers`).
- ``first-run``: ``particleviz run`` on an empty numba cache, compiling in the background or first
  (:mod:`.first_run`).

Each takes ``--help``. Modules are imported only when their benchmark runs.
"""

from __future__ import annotations

import importlib
import sys

BENCHMARKS = {
    "accuracy": "accuracy",
    "stability": "stability",
    "energy": "energy",
    "constraints": "constraints",
    "contact": "contact",
    "speed": "speed",
    "peers": "peers",
    "small": "small",
    "nbody": "nbody",
    "recording": "recording",
    "mcap-writers": "mcap_writers",
    "first-run": "first_run",
}


def main(argv: list[str] | None = None) -> int:
    """Dispatch ``argv[0]`` to the benchmark module's ``main(argv[1:])``; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: particleviz bench {" + ",".join(BENCHMARKS) + "} [options]\n\n" + (__doc__ or ""))
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in BENCHMARKS:
        print(
            f"particleviz bench: unknown benchmark {name!r}; choose one of {', '.join(BENCHMARKS)}",
            file=sys.stderr,
        )
        return 2
    module = importlib.import_module(f"{__name__}.{BENCHMARKS[name]}")
    try:
        status = module.main(rest)
    except SystemExit as exc:  # argparse --help / errors inside a benchmark
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 2)
    return int(status or 0)
