"""``particleviz sweep``: a scene over a grid of parameters, seeds and integrators (the engine is
:mod:`particleviz.sweep`); exits 0 once every run has its row in ``results.csv``."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path
from typing import Any

from .errors import CliError
from .paths import file_size


def cmd_sweep(args: argparse.Namespace) -> int:
    from ..params import ParameterError, parse_grid, parse_sets
    from ..sweep import SweepError, parse_dts, parse_integrators, parse_seeds, run_sweep
    from ..sweep.engine import show_columns
    from ..sweep.report import summary_table

    try:
        grid = parse_grid(args.grid)
        fixed = parse_sets(args.set)
        seeds = parse_seeds(args.seeds)
        integrators = parse_integrators(args.integrator) if args.integrator else [None]
        dts = parse_dts(args.dt) if args.dt else [None]
    except (ParameterError, SweepError) as exc:
        raise CliError(str(exc)) from None

    stopped_by: list[int] = []

    def terminate(signum: int, _frame: Any) -> None:
        stopped_by.append(signum)
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        result = run_sweep(args.scene, grid, out=args.out, set_params=fixed, seeds=seeds,
                           integrators=integrators, dts=dts, steps=args.steps, duration=args.duration,
                           every=args.every, jobs=args.jobs, scheduler=args.scheduler, record=args.record,
                           metric=args.metric, maximize=args.maximize, resume=args.resume,
                           overwrite=args.overwrite, threads=args.threads, plot=not args.no_plot,
                           progress=not args.no_progress)
    except SweepError as exc:
        raise CliError(str(exc)) from None
    except KeyboardInterrupt:
        signum = stopped_by[0] if stopped_by else signal.SIGINT
        what = "interrupted" if signum == signal.SIGINT else f"stopped by {signal.Signals(signum).name}"
        print(f"particleviz: sweep {what}; {Path(args.out) / 'results.csv'} holds every finished run: "
              "continue with the same command and --resume", file=sys.stderr, flush=True)
        return 128 + int(signum)
    finally:
        signal.signal(signal.SIGTERM, previous)
    counts = result.counts
    goal = "largest" if args.maximize else "smallest"
    print(summary_table(result.rows, show_columns(result.rows, grid), args.metric, result.best,
                        args.maximize))
    n = len(result.rows)
    print(f"{n} run{'s' * (n != 1)}: {counts['ok']} ok, {counts['unstable']} unstable, "
          f"{counts['error']} error ({result.executed} run now, {result.reused} finished before)")
    if result.best is not None:
        best = result.best
        print(f"best ({goal} {args.metric}): run {best['run']}, {args.metric} = {best[args.metric]:.6g}"
              + (f", recorded in {Path(args.out) / best['recording']}" if best.get("recording") else ""))
    for path in (result.csv, result.parquet, result.plot):
        if path is not None:
            print(f"  wrote {path} ({file_size(path)})")
    return 0

