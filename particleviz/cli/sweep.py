"""``particleviz sweep``: a scene over a grid of parameters, seeds and integrators (the engine is
:mod:`particleviz.sweep`); exits 0 once every run has its row in ``results.csv``, also when runs were
unstable or failed (their ``outcome`` says so); 1 when runs are left unfinished (a lost Dask cluster) or
a file cannot be written (a full disk), 2 for a bad argument or output folder; stopped by Ctrl-C, SIGTERM or
SIGHUP (the terminal closed), 128 + the signal's number, with the finished runs' rows kept."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import CliError, RunFailed
from .paths import file_size
from .stop import TerminateAsInterrupt, describe_stop, stop_exit_status

if TYPE_CHECKING:  # pragma: no cover
    from ..sweep import SweepResult


@dataclass
class _Plan:
    """The sweep's axes, parsed from the flags."""

    grid: dict[str, list[Any]]
    fixed: dict[str, Any]
    seeds: list[int]
    integrators: Sequence[str | None]
    dts: Sequence[float | None]


def cmd_sweep(args: argparse.Namespace) -> int:
    from ..sweep import SweepError, SweepIncomplete, run_sweep

    plan = _plan(args)
    with TerminateAsInterrupt() as terminate:
        try:
            result = run_sweep(args.scene, plan.grid, out=args.out, set_params=plan.fixed, seeds=plan.seeds,
                               integrators=plan.integrators, dts=plan.dts, steps=args.steps,
                               duration=args.duration, every=args.every, jobs=args.jobs,
                               scheduler=args.scheduler, record=args.record, metric=args.metric,
                               maximize=args.maximize, resume=args.resume, overwrite=args.overwrite,
                               threads=args.threads, plot=not args.no_plot, progress=not args.no_progress)
        except SweepError as exc:
            raise CliError(str(exc)) from None
        except SweepIncomplete as exc:
            raise RunFailed(f"sweep incomplete: {exc}") from None
        except OSError as exc:  # a full disk, a folder removed under the sweep
            where = exc.filename or args.out
            raise RunFailed(f"sweep stopped: {where}: {exc.strerror or exc} "
                            f"[Errno {exc.errno}]; {Path(args.out) / 'results.csv'} holds the runs finished "
                            "before: make room and continue with the same command and --resume") from None
        except KeyboardInterrupt:
            signum = terminate.signum or signal.SIGINT
            table = Path(args.out) / "results.csv"
            if table.is_file():
                advice = f"{table} holds every finished run: continue with the same command and --resume"
            else:  # stopped before the folder was made (connecting to --scheduler, say)
                advice = f"before any run: nothing was written to {args.out}"
            with contextlib.suppress(OSError):  # a hangup: the terminal may be gone
                print(f"particleviz: sweep {describe_stop(signum)}; {advice}", file=sys.stderr, flush=True)
            return stop_exit_status(signum)
    _report(result, plan, args)
    return 0


def _plan(args: argparse.Namespace) -> _Plan:
    from ..params import ParameterError, parse_grid, parse_sets
    from ..sweep import SweepError, parse_dts, parse_integrators, parse_seeds

    try:
        grid = parse_grid(args.grid)
        fixed = parse_sets(args.set)
        seeds = parse_seeds(args.seeds)
        integrators: Sequence[str | None] = parse_integrators(args.integrator) if args.integrator else [None]
        dts: Sequence[float | None] = parse_dts(args.dt) if args.dt else [None]
    except (ParameterError, SweepError) as exc:
        raise CliError(str(exc)) from None
    return _Plan(grid, fixed, seeds, integrators, dts)


def _report(result: SweepResult, plan: _Plan, args: argparse.Namespace) -> None:
    """The table of the runs, their outcomes, the best run and the files written."""
    from ..sweep.engine import show_columns
    from ..sweep.report import summary_table

    counts = result.counts
    goal = "largest" if args.maximize else "smallest"
    print(summary_table(result.rows, show_columns(result.rows, plan.grid), args.metric, result.best,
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
