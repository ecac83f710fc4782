"""Run benchmark sweeps (problem x integrator x dt x seed) in parallel: local processes or a Dask cluster.

:func:`run_tasks` maps a top-level (picklable) function over task dicts and returns the results in task
order:

- ``scheduler=None, jobs=1``: in this process, one task after another;
- ``scheduler=None, jobs>1``: a :class:`concurrent.futures.ProcessPoolExecutor` with ``jobs`` workers;
- ``scheduler="tcp://host:port"`` (or a ``dask.distributed.Client``): the tasks go to that existing Dask
  cluster (needs the optional extra ``particleviz[dask]``, i.e. ``dask[distributed]``).

Wall times measured in parallel share the cores: compare ratios measured in the same run (the accuracy
benchmark re-times its head-to-head pair serially at the end for that reason).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed

from ..cpus import usable_cpus


def default_jobs() -> int:
    """Worker processes by default: one per CPU this process may run on (its affinity, as a container's
    or ``taskset``'s limit sets it), as ``particleviz sweep`` and ``warm`` count them."""
    return usable_cpus()


def run_tasks(
    fn: Callable[[dict], object],
    tasks: Sequence[dict],
    jobs: int = 1,
    scheduler=None,
    progress: bool = True,
    label: str = "tasks",
) -> list:
    """``[fn(task) for task in tasks]``, computed serially, in local processes or on a Dask cluster."""
    tasks = list(tasks)
    if not tasks:
        return []
    t0 = time.perf_counter()
    results: list = [None] * len(tasks)
    done = 0
    last = [0.0]
    tty = sys.stderr.isatty()

    def report(final: bool = False) -> None:
        now = time.perf_counter()
        if not progress or (not final and now - last[0] < (0.5 if tty else 15.0)):
            return
        last[0] = now
        end = "\r" if tty and not final else "\n"
        sys.stderr.write(f"{label}: {done}/{len(tasks)} ({now - t0:.0f} s){end}")
        sys.stderr.flush()

    if scheduler is not None:
        results = _run_dask(fn, tasks, scheduler)
        done = len(tasks)
    elif jobs <= 1:
        for i, task in enumerate(tasks):
            results[i] = fn(task)
            done += 1
            report()
    else:
        with ProcessPoolExecutor(max_workers=int(jobs)) as pool:
            futures = {pool.submit(fn, task): i for i, task in enumerate(tasks)}
            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                done += 1
                report()
    report(final=True)
    return results


def _run_dask(fn, tasks, scheduler) -> list:
    try:
        from dask.distributed import Client
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise RuntimeError("--scheduler needs dask.distributed: pip install 'particleviz[dask]'") from exc
    if isinstance(scheduler, Client):
        client, own = scheduler, False
    else:
        client, own = Client(scheduler), True
    try:
        futures = client.map(fn, tasks, pure=False)
        return client.gather(futures)
    finally:
        if own:
            client.close()
