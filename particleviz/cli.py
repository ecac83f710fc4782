"""The ``particleviz`` command: list scenes, run one into recordings, sweep one, view a recording, benchmarks.

Exit status: 0 success; 1 the run failed (``StabilityError``, an error raised by a scene); 2 a user error
(bad arguments, unknown scene, unwritable path, unreadable recording); 128 + signal number when a run
was stopped by Ctrl-C (SIGINT, 130), SIGTERM (143) or SIGHUP (129). Errors are one line on stderr; an
error in the user's own code (a scene's ``build()``, a force field, a controller) is preceded by the
user's part of the traceback. Set ``PARTICLEVIZ_DEBUG=1`` to see whole tracebacks. ``particleviz sweep``
exits 0 once every run has its row in ``results.csv``, also when runs were unstable or failed (their
``outcome`` says so); the engine is :mod:`particleviz.sweep`.

Outputs are never the scene file nor each other, and an existing file that is not a recording of its
format is only replaced with ``--force``. A full disk stops the run at the first failed write (exit 1).

Crash safety of ``particleviz run``: the first Ctrl-C (or SIGTERM, SIGHUP) stops the run at the next step
boundary and closes every recording, so the files are complete and hold every frame written; a second
Ctrl-C interrupts at once. A process killed outright (SIGKILL) loses at most the frames written since
the last periodic flush (``--flush-seconds``, default 1 s); ``particleviz view`` opens such files.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import warnings
from pathlib import Path
from types import ModuleType
from typing import Any

from . import scenes
from .record.base import Frame, SceneInfo, Sink


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


class RunFailed(Exception):
    """The run itself failed (e.g. ``StabilityError``): printed as one line, exit status 1."""


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"a seed must be >= 0, got {value}")
    return value


def _port(text: str) -> int:
    value = _positive_int(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"port must be 1..65535, got {value}")
    return value


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, no usage dump
        raise CliError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="particleviz", description="Particle-system simulator and recorder.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")

    lister = sub.add_parser("list", help="list the built-in scenes, one a line: name, then a description")
    lister.add_argument("--params", metavar="SCENE",
                        help="instead, print SCENE's parameters (for --set and --grid), one a line with "
                        "its default")

    run = sub.add_parser(
        "run",
        help="run a scene and record it",
        description="Run a scene and record it. With no --rrd/--mcap/--serve it records to "
        "recordings/SCENE.rrd; with --serve alone it only serves the live view.",
    )
    run.add_argument("scene", help="a built-in scene name (see `particleviz list`) or a path to a .py scene")
    length = run.add_mutually_exclusive_group()
    length.add_argument("--steps", type=_positive_int, help="number of steps (default: the scene's)")
    length.add_argument("--duration", type=_positive_float, help="simulated seconds")
    run.add_argument("--dt", type=_positive_float, help="step in seconds (default: the scene's)")
    run.add_argument("--integrator", help="integrator name (default: the scene's)")
    run.add_argument("--rrd", help="write a Rerun .rrd recording here")
    run.add_argument("--mcap", help="write an MCAP recording (Foxglove) here")
    run.add_argument("--serve", action="store_true", help="serve a live viser view while running")
    run.add_argument("--host", default="127.0.0.1", help="host for --serve (default 127.0.0.1)")
    run.add_argument("--port", type=_port, default=8080, help="port for --serve (default 8080)")
    run.add_argument("--every", type=_positive_int, help="record every K-th step (default: the scene's)")
    run.add_argument("--seed", type=_seed, default=0, help="random seed, >= 0 (default 0)")
    run.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                     help="a scene parameter passed to build() (a Python literal, else a string); "
                     "repeatable; `particleviz list --params SCENE` lists them")
    run.add_argument("--threads", type=_positive_int, default=1,
                     help="threads for the compiled kernels (default 1; results are identical for any count)")
    run.add_argument("--flush-seconds", type=_positive_float, default=1.0,
                     help="flush recordings to disk at least this often, in wall seconds (default 1); "
                     "a killed process loses at most the frames since the last flush")
    run.add_argument("--force", action="store_true",
                     help="overwrite output files that exist and are not recordings of their format")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.add_argument("--keep-serving", action="store_true",
                     help="with --serve: keep the page up after the run until Ctrl-C")

    _add_sweep_parser(sub)

    view = sub.add_parser(
        "view",
        help="replay a recording (.rrd or .mcap) in the browser",
        description="Replay a recording written by particleviz (.rrd or .mcap, also one cut short by a "
        "crash) in the browser: serves a viser page (default http://127.0.0.1:8080) with the scene framed, "
        "a frame slider, Play and Replay from the start, speed, loop and the energy plot. Ctrl-C stops it.",
    )
    view.add_argument("recording", help="a .rrd or .mcap file written by particleviz")
    view.add_argument("--host", default="127.0.0.1", help="host to serve on (default 127.0.0.1)")
    view.add_argument("--port", type=_port, default=8080, help="port (default 8080; busy: the next free one)")

    sub.add_parser("record-review", help="regenerate the small review recordings in recordings/review/",
                   add_help=False)
    sub.add_parser("screenshots", help="regenerate docs/screens/: each scene in Rerun's web viewer and viser",
                   add_help=False)
    sub.add_parser("check", help="check a scene's dt against the integrator's stability limit",
                   add_help=False)
    sub.add_parser("bench", help="benchmarks: particleviz bench speed|accuracy|stability ...",
                   add_help=False)
    return parser


def _add_sweep_parser(sub: Any) -> None:
    sweep = sub.add_parser(
        "sweep",
        help="run a scene over a grid of parameters, seeds and integrators; tabulate the results",
        description="Run SCENE for every combination of the --grid values, integrators, dts and seeds, each "
        "run in its own worker process (or Dask task), and write DIR/results.csv (one row per run, in grid "
        "order), results.parquet and summary.png. Exit status 0 once every run has a row, also when some "
        "are unstable or failed (see the outcome column); 130 when interrupted, 143 on SIGTERM (continue "
        "with --resume).",
    )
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
    length.add_argument("--steps", type=_positive_int, help="steps per run (default: the scene's)")
    length.add_argument("--duration", type=_positive_float, help="simulated seconds per run")
    sweep.add_argument("--every", type=_positive_int, default=1,
                       help="read the total energy (and record a frame) every K steps (default 1)")
    where = sweep.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=_positive_int, help="local worker processes (default: one per core)")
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
    sweep.add_argument("--threads", type=_positive_int, default=1, help="kernel threads per run (default 1)")
    sweep.add_argument("--no-plot", action="store_true", help="no summary.png")
    sweep.add_argument("--no-progress", action="store_true", help="no progress bar")


def _check_writable(path: str, flag: str) -> Path:
    """Fail early, in one line, when a recording cannot be written at ``path``.

    Missing folders are not created here (only once the scene has been built, see :func:`_make_parents`),
    so a command that fails leaves nothing behind.
    """
    p = Path(path)
    if p.is_dir():
        raise CliError(f"{flag} {path}: is a directory")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.exists():
        ancestor = parent
        while not ancestor.exists() and ancestor != ancestor.parent:
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            raise CliError(f"{flag} {path}: cannot create folder {parent}: {ancestor} is not a directory")
        if not os.access(ancestor, os.W_OK | os.X_OK):
            raise CliError(f"{flag} {path}: cannot create folder {parent}: {ancestor} is not writable")
        return p
    if not parent.is_dir():
        raise CliError(f"{flag} {path}: {parent} is not a directory")
    existed = p.exists()
    try:  # a real probe: permission bits say little to root or on special filesystems
        with open(p, "ab"):
            pass
    except OSError as exc:
        raise CliError(f"{flag} {path}: not writable ({exc.strerror or exc})") from None
    if not existed:
        p.unlink()
    return p


def _make_parents(path: Path, flag: str) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f"{flag} {path}: cannot create folder {path.parent}: {exc.strerror or exc}") from None


def _human_size(n: int) -> str:
    size = float(n)
    for unit in ("B", "KB", "MB", "GB"):
        if size < 1024 or unit == "GB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{n} B"


def _file_size(path: str | Path) -> str:
    p = Path(path)
    return _human_size(p.stat().st_size) if p.exists() else "missing"


def cmd_list(args: argparse.Namespace) -> int:
    if args.params is not None:
        from .params import describe_parameters, scene_parameters

        module = _load_scene(args.params)
        lines = describe_parameters(module)
        for line in lines:
            print(line)
        if scene_parameters(module)[1]:
            print("**kwargs: build() also takes any other name")
        if not lines:
            print(f"particleviz: scene {scenes.scene_name(args.params)} has no parameters besides seed, dt "
                  "and integrator", file=sys.stderr)
        return 0
    for name, description in scenes.describe():
        print(f"{name:<10} {description}")
    return 0


def _scene_params(module: ModuleType, spec: str, items: list[str]) -> dict[str, Any]:
    """The ``--set NAME=VALUE`` items checked against the scene's ``build()``."""
    from .params import ParameterError, check_parameters, parse_sets

    try:
        params = parse_sets(items)
        check_parameters(module, scenes.scene_name(spec), params)
    except ParameterError as exc:
        raise CliError(str(exc)) from None
    return params


class _Tally(Sink):
    """Counts the frames handed to the sinks (for the messages after a failure or an interrupt)."""

    def __init__(self) -> None:
        self.frames = 0
        self.last: Frame | None = None

    def open(self, scene: SceneInfo) -> None:
        self.frames, self.last = 0, None

    def write(self, frame: Frame) -> None:
        self.frames += 1
        self.last = frame

    def close(self) -> None:
        pass

    def describe(self) -> str:
        if self.last is None:
            return "no frame"
        return f"{self.frames} frame{'s' * (self.frames != 1)} (steps 0..{self.last.step})"


class _StopRequest:
    """SIGINT/SIGTERM/SIGHUP (the terminal or ssh session closed) while a run is going: stop cleanly at
    the next step boundary.

    The handler only sets a flag (and unpauses a paused live view); a controller that runs before every
    step raises ``KeyboardInterrupt`` there, so no sink is ever interrupted half-way through a frame and
    ``Simulation.run`` closes every recording. A second signal raises at once.
    """

    SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))

    def __init__(self, viewer: Any = None) -> None:
        self.signum: int | None = None
        self.viewer = viewer
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> _StopRequest:
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous.clear()

    def _handle(self, signum: int, _frame: Any) -> None:
        if self.signum is not None:  # second signal: do not wait for the step boundary
            raise KeyboardInterrupt
        self.signum = signum
        interrupt = getattr(self.viewer, "interrupt", None)
        if callable(interrupt):
            interrupt()

    def check(self, _sim: Any) -> None:
        """A simulation controller: raises ``KeyboardInterrupt`` once a stop was requested."""
        if self.signum is not None:
            raise KeyboardInterrupt


def _load_scene(spec: str) -> ModuleType:
    try:
        return scenes.load_scene(spec)
    except scenes.SceneError as exc:
        raise CliError(str(exc)) from None
    except Exception as exc:  # a user's scene file that fails to import (SyntaxError, ImportError, ...)
        raise CliError(f"cannot load scene file {spec}: {type(exc).__name__}: {exc}") from None


def _outputs(args: argparse.Namespace, name: str) -> list[tuple[str, Path, str]]:
    """The run's output files ``(kind, path, flag)``, checked: non-empty, writable, distinct from each
    other and from the scene file, and not a file of another kind unless ``--force``."""
    from .paths import check_distinct, check_overwrite

    outputs: list[tuple[str, Path, str]] = []
    for kind, value, flag in (("rrd", args.rrd, "--rrd"), ("mcap", args.mcap, "--mcap")):
        if value is None:
            continue
        if not value.strip():
            raise CliError(f"{flag}: the output path is empty")
        outputs.append((kind, _check_writable(value, flag), flag))
    if not outputs and not args.serve:
        default = str(Path("recordings") / f"{name}.rrd")
        outputs.append(("rrd", _check_writable(default, "recording"), "recording"))
    inputs = [("scene file", args.scene)] if Path(args.scene).is_file() else []
    try:
        check_distinct([(flag, path) for _, path, flag in outputs], inputs)
        for kind, path, flag in outputs:
            check_overwrite(path, kind, flag, overwrite=args.force)
    except (ValueError, FileExistsError) as exc:
        hint = "(pass overwrite=True, or --force on the command line, to replace it)"
        raise CliError(str(exc).replace(hint, "(--force replaces it)")) from None
    return outputs


def _check_host(host: str) -> None:
    from .hosts import HostError, check_host

    try:
        check_host(host)
    except HostError as exc:
        raise CliError(f"--host: {exc}") from None


def _debug() -> bool:
    return os.environ.get("PARTICLEVIZ_DEBUG", "") not in ("", "0")


def _user_traceback(exc: BaseException) -> str:
    """The traceback of ``exc`` cut to the frames outside particleviz (the user's code), or all of it
    with ``PARTICLEVIZ_DEBUG=1``; ends with the exception line and its notes."""
    import traceback

    here = str(Path(__file__).resolve().parent)
    frames = traceback.extract_tb(exc.__traceback__)
    if not _debug():
        user = [f for f in frames if not str(Path(f.filename).resolve()).startswith(here)
                and "site-packages" not in f.filename and not f.filename.startswith("<frozen")]
        frames = traceback.StackSummary.from_list(user) if user else frames
    lines = ["Traceback (most recent call last):\n", *traceback.format_list(frames),
             *traceback.format_exception_only(type(exc), exc)]
    return "".join(lines).rstrip("\n")


def _raised_in_user_code(exc: BaseException) -> bool:
    """True when the innermost frame of ``exc``'s traceback is outside the particleviz package."""
    import traceback

    frames = traceback.extract_tb(exc.__traceback__)
    if not frames:
        return False
    here = str(Path(__file__).resolve().parent)
    return not str(Path(frames[-1].filename).resolve()).startswith(here)


def _build(module: ModuleType, name: str, args: argparse.Namespace, params: dict[str, Any]) -> Any:
    """``module.build(...)`` with the ``--set`` parameters; an error in the scene's own code shows its
    traceback (exit 1), a bad argument the scene passed to particleviz stays a one-line error (exit 2)."""
    try:
        return module.build(seed=args.seed, dt=args.dt, integrator=args.integrator, **params)
    except Exception as exc:
        if isinstance(exc, (ValueError, TypeError)) and not _raised_in_user_code(exc) and not _debug():
            raise CliError(f"scene {name}: {type(exc).__name__}: {exc}") from None
        print(_user_traceback(exc), file=sys.stderr, flush=True)
        raise RunFailed(f"scene {name}: build() raised {type(exc).__name__}: {exc} (the traceback above "
                        "shows where; nothing was recorded)") from None


def cmd_run(args: argparse.Namespace) -> int:
    from .errors import RecordingError, StabilityError
    from .integrators import make_integrator
    from .record import McapSink, RerunSink
    from .simulation import Simulation

    module = _load_scene(args.scene)
    name = scenes.scene_name(args.scene)
    params = _scene_params(module, args.scene, args.set)
    if args.integrator is not None:
        try:
            make_integrator(args.integrator)
        except (ValueError, TypeError) as exc:
            raise CliError(f"--integrator: {exc}") from None
    outputs = _outputs(args, name)
    if not args.serve and args.keep_serving:
        raise CliError("--keep-serving needs --serve")
    if args.serve:
        _check_host(args.host)
    from .kernels import set_threads

    try:
        set_threads(args.threads)
    except (ValueError, TypeError) as exc:
        raise CliError(f"--threads: {exc}") from None
    sim = _build(module, name, args, params)
    if not isinstance(sim, Simulation):
        got = type(sim).__name__
        raise CliError(f"scene {name}: build() must return a particleviz.Simulation, got {got}")
    from .advisor import advise

    advice = advise(sim)
    if not advice.ok:  # warn before running, suggesting a dt or an integrator
        print(f"particleviz: warning: {' '.join(advice.message.split())}", file=sys.stderr, flush=True)
    steps = args.steps
    if steps is None and args.duration is None:
        steps = int(getattr(module, "DEFAULT_STEPS", 1000))
    every = args.every or int(getattr(module, "DEFAULT_EVERY", 1))

    sinks: list[Sink] = []
    for kind, path, flag in outputs:
        _make_parents(path, flag)
        cls = RerunSink if kind == "rrd" else McapSink
        sinks.append(cls(str(path), flush_seconds=args.flush_seconds, overwrite=args.force))
    viewer = None
    if args.serve:
        from .record import ViserSink

        viewer = ViserSink(host=args.host, port=args.port, keep_alive=args.keep_serving)
        sinks.append(viewer)
    tally = _Tally()
    sinks.append(tally)
    files = [str(p) for _, p, _ in outputs]

    length = f"{steps} steps" if steps is not None else f"{args.duration:g} s"
    given = "".join(f", {k}={v!r}" for k, v in params.items())
    print(f"{name}{given}: {sim.system.n} particles, integrator {sim.integrator.name}, dt {sim.dt:g} s, "
          f"{length}, "
          f"recording every {every}" + (f" to {', '.join(files)}" if files else ""), flush=True)

    def written() -> str:
        where = ", ".join(f"{p} ({_file_size(p)})" for p in files)
        return f"{tally.describe()} to {where}" if files else tally.describe()

    progress = not args.no_progress and sys.stderr.isatty()
    stop = _StopRequest(viewer)
    sim.controllers.insert(0, stop.check)
    try:
        with stop, warnings.catch_warnings():
            # a blowing-up state overflows float32 in the recorders: those values are stored as inf
            warnings.filterwarnings("ignore", "overflow encountered in cast", RuntimeWarning)
            summary = sim.run(steps=steps, duration=args.duration, sinks=sinks, every=every,
                              progress=progress)
    except StabilityError as exc:
        _stop_viewer(viewer)
        raise RunFailed(f"{exc}; recorded {written()}") from None
    except RecordingError as exc:
        _stop_viewer(viewer)
        raise RunFailed(f"{exc}; the run stopped at step {sim.step_count} (t = {sim.system.time:.6g} s) "
                        f"after handing {written()}; the files are closed and keep, readable, every frame "
                        "that reached them before the failure") from None
    except KeyboardInterrupt:
        _stop_viewer(viewer)
        signum = stop.signum or signal.SIGINT
        what = "interrupted" if signum == signal.SIGINT else f"stopped by {signal.Signals(signum).name}"
        print(f"particleviz: {what} after {sim.step_count} steps (t = {sim.system.time:.6g} s); recordings "
              f"closed: {written()}", file=sys.stderr, flush=True)
        return 128 + int(signum)
    except Exception as exc:  # an error in the user's code (a force field, a controller) or ours
        _stop_viewer(viewer)
        print(_user_traceback(exc), file=sys.stderr, flush=True)
        where = getattr(exc, "particleviz_step", None)
        at = (f" at step {where[0]} (t = {where[1]:.6g} s)" if where else "")
        raise RunFailed(f"{type(exc).__name__}{at}: {exc}; recordings closed: {written()}") from None
    except BaseException:
        _stop_viewer(viewer)
        raise
    rate = summary.steps / max(summary.wall_time, 1e-9)
    print(f"done: {summary.steps} steps, {summary.sim_time:.4g} s simulated in {summary.wall_time:.2f} s "
          f"wall ({rate:,.0f} steps/s), {summary.frames} frames", flush=True)
    for path in summary.outputs:
        print(f"  wrote {path} ({_file_size(path)})", flush=True)
    if viewer is not None and args.keep_serving:
        viewer.wait()  # prints the URL, serves until Ctrl-C, then stops the server
    return 0


def _stop_viewer(viewer: Any) -> None:
    if viewer is not None:
        try:
            viewer.stop()
        except Exception:  # noqa: BLE001 - shutting down after a failure: report the failure, not this
            pass


def cmd_sweep(args: argparse.Namespace) -> int:
    from .params import ParameterError, parse_grid, parse_sets
    from .sweep import SweepError, parse_dts, parse_integrators, parse_seeds, run_sweep
    from .sweep.engine import show_columns
    from .sweep.report import summary_table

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
            print(f"  wrote {path} ({_file_size(path)})")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    path = Path(args.recording)
    if not path.is_file():
        raise CliError(f"recording not found: {path}")
    if path.suffix not in (".rrd", ".mcap"):
        raise CliError(f"{path}: expected a .rrd or .mcap file")
    from .record import load_recording
    from .viewer import serve_recording

    _check_host(args.host)

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            scene, frames = load_recording(path)
        for w in caught:  # a cut-short or damaged file: say so, then show what is intact
            if issubclass(w.category, UserWarning) and "incomplete" in str(w.message):
                print(f"particleviz: warning: {w.message}", file=sys.stderr, flush=True)
    except ValueError as exc:  # not a recording: the message names the file and why
        raise CliError(str(exc)) from None
    except Exception as exc:
        raise CliError(f"cannot read recording {path}: {type(exc).__name__}: {exc}") from None
    if not frames:
        raise CliError(f"recording {path} holds no frame (not a particleviz recording?)")
    try:
        viewer = serve_recording((scene, frames), host=args.host, port=args.port)
    except OSError as exc:
        raise CliError(f"cannot serve on {args.host}:{args.port}: {exc.strerror or exc}") from None
    print("press Ctrl-C to stop", flush=True)
    viewer.wait()  # returns on Ctrl-C
    return 0


def cmd_bench(argv: list[str]) -> int:
    from .bench import main as bench_main

    return int(bench_main(argv) or 0)


def cmd_record_review(argv: list[str]) -> int:
    from .review import main as review_main

    return int(review_main(argv) or 0)


def _error(message: str) -> None:
    print(f"particleviz: error: {' '.join(str(message).split())}", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = os.environ.get("PARTICLEVIZ_DEBUG", "") not in ("", "0")
    try:
        if argv and argv[0] == "bench":
            return cmd_bench(argv[1:])
        if argv and argv[0] == "record-review":
            return cmd_record_review(argv[1:])
        if argv and argv[0] == "screenshots":
            from .shots.__main__ import main as screenshots_main

            return int(screenshots_main(argv[1:]) or 0)
        if argv and argv[0] == "check":
            from .advisor import check_main

            return check_main(argv[1:])
        args = build_parser().parse_args(argv)
        if args.command == "list":
            return cmd_list(args)
        if args.command == "run":
            return cmd_run(args)
        if args.command == "sweep":
            return cmd_sweep(args)
        if args.command == "view":
            return cmd_view(args)
        raise CliError(f"unknown command {args.command}")
    except CliError as exc:
        _error(str(exc))
        return 2
    except RunFailed as exc:
        _error(str(exc))
        return 1
    except KeyboardInterrupt:
        print("particleviz: interrupted", file=sys.stderr, flush=True)
        return 130
    except OSError as exc:
        if debug:
            raise
        _error(str(exc))
        return 2
    except Exception as exc:
        if debug:
            raise
        _error(f"{type(exc).__name__}: {exc} (PARTICLEVIZ_DEBUG=1 shows the traceback)")
        return 1
