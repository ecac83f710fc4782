"""The command line's grammar: the argparse parser of every subcommand and its argument types.

A bad argument is a :class:`~particleviz.cli.errors.CliError` (one line, exit status 2), not argparse's
usage dump.
"""

from __future__ import annotations

import argparse
from typing import NoReturn

from . import background
from .errors import CliError


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return value


def seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"a seed must be >= 0, got {value}")
    return value


def port(text: str) -> int:
    value = positive_int(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"port must be 1..65535, got {value}")
    return value


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2, no usage dump
        raise CliError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="particleviz", description="Particle-system simulator and recorder.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")

    _add_list_arguments(sub.add_parser(
        "list", help="list the built-in scenes, one a line: name, then a description"))
    _add_run_arguments(sub.add_parser(
        "run",
        help="run a scene and record it",
        description="Run a scene and record it. With no --rrd/--mcap/--serve it records to "
        "recordings/SCENE.rrd; with --serve alone it only serves the live view.",
    ))
    _add_sweep_arguments(sub.add_parser(
        "sweep",
        help="run a scene over a grid of parameters, seeds and integrators; tabulate the results",
        description="Run SCENE for every combination of the --grid values, integrators, dts and seeds, each "
        "run in its own worker process (or Dask task), and write DIR/results.csv (one row per run, in grid "
        "order), results.parquet and summary.png. Exit status 0 once every run has a row, also when some "
        "are unstable or failed (see the outcome column); 130 when interrupted, 143 on SIGTERM (continue "
        "with --resume).",
    ))
    _add_view_arguments(sub.add_parser(
        "view",
        help="replay a recording (.rrd or .mcap) in the browser",
        description="Replay a recording written by particleviz (.rrd or .mcap, also one cut short by a "
        "crash) in the browser: serves a viser page (default http://127.0.0.1:8080) with the scene framed, "
        "a frame slider, Play and Replay from the start, speed, loop and the energy plot. Ctrl-C stops it.",
    ))

    _add_warm_arguments(sub.add_parser(
        "warm",
        help="compile once, up front, the kernels the scenes' first runs would wait for",
        description="Run each scene (default: every built-in one) to its end as `particleviz run` does, "
        "recording into a temporary folder, in one process per core: numba compiles and caches the "
        "kernels they use, so their later runs start without the compile. A line per scene says how long "
        "it took and how much of it was compiling.",
    ))

    # commands that parse their own arguments (see particleviz.cli.delegated); listed here for --help
    sub.add_parser("record-review", help="regenerate the small review recordings in recordings/review/",
                   add_help=False)
    sub.add_parser("screenshots", help="regenerate docs/screens/: each scene in Rerun's web viewer and viser",
                   add_help=False)
    sub.add_parser("check", help="check a scene's dt against the integrator's stability limit",
                   add_help=False)
    sub.add_parser("bench", help="benchmarks: particleviz bench speed|accuracy|stability ...",
                   add_help=False)
    return parser


def _add_warm_arguments(warm: argparse.ArgumentParser) -> None:
    warm.add_argument("scenes", nargs="*", metavar="SCENE", help="built-in scenes (default: all)")
    warm.add_argument("--jobs", type=positive_int, help="scenes at a time (default: one per core)")


def _add_list_arguments(lister: argparse.ArgumentParser) -> None:
    lister.add_argument("--params", metavar="SCENE",
                        help="instead, print SCENE's parameters (for --set and --grid), one a line with "
                        "its default")


def _add_run_arguments(run: argparse.ArgumentParser) -> None:
    run.add_argument("scene", help="a built-in scene name (see `particleviz list`) or a path to a .py scene")
    length = run.add_mutually_exclusive_group()
    length.add_argument("--steps", type=positive_int, help="number of steps (default: the scene's)")
    length.add_argument("--duration", type=positive_float, help="simulated seconds")
    run.add_argument("--dt", type=positive_float, help="step in seconds (default: the scene's)")
    run.add_argument("--integrator", help="integrator name (default: the scene's)")
    run.add_argument("--rrd", help="write a Rerun .rrd recording here")
    run.add_argument("--mcap", help="write an MCAP recording (Foxglove) here")
    run.add_argument("--serve", action="store_true", help="serve a live viser view while running")
    run.add_argument("--host", default="127.0.0.1", help="host for --serve (default 127.0.0.1)")
    run.add_argument("--port", type=port, default=8080, help="port for --serve (default 8080)")
    run.add_argument("--every", type=positive_int, help="record every K-th step (default: the scene's)")
    run.add_argument("--seed", type=seed, default=0, help="random seed, >= 0 (default 0)")
    run.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                     help="a scene parameter passed to build() (a Python literal, else a string); "
                     "repeatable; `particleviz list --params SCENE` lists them")
    run.add_argument("--threads", type=positive_int, default=1,
                     help="threads for the compiled kernels (default 1; results are identical for any count)")
    run.add_argument("--flush-seconds", type=positive_float, default=1.0,
                     help="flush recordings to disk at least this often, in wall seconds (default 1); "
                     "a killed process loses at most the frames since the last flush")
    run.add_argument("--force", action="store_true",
                     help="overwrite output files that exist and are not recordings of their format")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.add_argument("--compile", choices=background.CHOICES, default=background.default_mode(),
                     help="kernels missing from numba's cache: compiled by a background process while "
                     "this run steps their Python code (background, the default), or compiled here "
                     f"first (wait); default from ${background.ENV}")
    run.add_argument("--keep-serving", action="store_true",
                     help="with --serve: keep the page up after the run until Ctrl-C")


def _add_sweep_arguments(sweep: argparse.ArgumentParser) -> None:
    sweep.add_argument("scene", help="a built-in scene name or a path to a .py scene")
    sweep.add_argument("--grid", action="append", default=[], metavar="NAME=V1,V2,...",
                       help="a scene parameter and its values (Python literals); repeatable, the first is "
                       "the plot's x axis and the second its lines")
    sweep.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                       help="a scene parameter fixed for every run; repeatable")
    sweep.add_argument("--seeds", default="0", help="seeds: 0-9, 0,3,5 or 0-4,10 (default 0)")
    sweep.add_argument("--integrator", help="integrator name(s), comma-separated (default: the scene's)")
    sweep.add_argument("--dt", help="step(s) in seconds, comma-separated (default: the scene's)")
    length = sweep.add_mutually_exclusive_group()
    length.add_argument("--steps", type=positive_int, help="steps per run (default: the scene's)")
    length.add_argument("--duration", type=positive_float, help="simulated seconds per run")
    sweep.add_argument("--every", type=positive_int, default=1,
                       help="read the total energy (and record a frame) every K steps (default 1)")
    where = sweep.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=positive_int, help="local worker processes (default: one per core)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on this existing Dask cluster: tcp://HOST:PORT or a scheduler file")
    sweep.add_argument("--record", choices=("none", "every", "best"), default="none",
                       help="an .rrd per run under DIR/runs/ (every), only the best run's (best) or none "
                       "(default)")
    sweep.add_argument("--metric", default="energy_final",
                       help="the column that ranks the runs, for --record best, the table and the plot: a "
                       "metric of the scene's metrics(sim) or energy_final (default), energy_peak, "
                       "wall_time_s")
    goal = sweep.add_mutually_exclusive_group()
    goal.add_argument("--minimize", dest="maximize", action="store_false", help="best = smallest (default)")
    goal.add_argument("--maximize", dest="maximize", action="store_true", help="best = largest --metric")
    sweep.set_defaults(maximize=False)
    sweep.add_argument("--out", required=True, metavar="DIR", help="output folder")
    again = sweep.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="keep DIR's finished rows (matched by their parameters) and run only the others")
    again.add_argument("--overwrite", action="store_true", help="start again in a DIR that holds a sweep")
    sweep.add_argument("--threads", type=positive_int, default=1, help="kernel threads per run (default 1)")
    sweep.add_argument("--no-plot", action="store_true", help="no summary.png")
    sweep.add_argument("--no-progress", action="store_true", help="no progress bar")


def _add_view_arguments(view: argparse.ArgumentParser) -> None:
    view.add_argument("recording", help="a .rrd or .mcap file written by particleviz")
    view.add_argument("--host", default="127.0.0.1", help="host to serve on (default 127.0.0.1)")
    view.add_argument("--port", type=port, default=8080, help="port (default 8080; busy: the next free one)")
    view.add_argument("--max-memory", type=positive_float, metavar="MB",
                      help="hold at most MB megabytes of positions: a larger recording is thinned to every "
                      "k-th frame, and the console says so (default: PARTICLEVIZ_VIEW_MAX_MB, else 1024)")
