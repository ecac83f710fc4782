"""``particleviz run``: run a scene into recordings (and a live view), stopping cleanly on a signal.

Everything the command line can get wrong is checked before the scene is built, and the scene is built
before any folder or file is made, so a run that fails early leaves nothing behind.
"""

from __future__ import annotations

import argparse
import signal
import sys
import warnings
from dataclasses import dataclass, field
from types import ModuleType
from typing import TYPE_CHECKING, Any

from .. import scenes
from ..record.base import Frame, SceneInfo, Sink
from . import background
from .errors import CliError, RunFailed, user_traceback
from .paths import Output, check_host, file_size, make_parents, run_outputs
from .scene import build_scene, load_scene, scene_params
from .stop import StopRequest, describe_stop, stop_exit_status, stop_viewer

if TYPE_CHECKING:  # pragma: no cover
    from ..errors import RecordingError, StabilityError
    from ..kernels.interpreted import Background
    from ..record.viser_sink import ViserSink
    from ..simulation import RunSummary, Simulation


class _Tally(Sink):
    """Counts the frames handed to the sinks (for the messages after a failure or an interrupt)."""

    #: it keeps only the step number: the simulation need not copy frames for it
    keeps_frames = False

    def __init__(self) -> None:
        self.frames = 0
        self.last: int | None = None

    def open(self, scene: SceneInfo) -> None:
        self.frames, self.last = 0, None

    def write(self, frame: Frame) -> None:
        self.frames += 1
        self.last = frame.step

    def close(self) -> None:
        pass

    def describe(self) -> str:
        if self.last is None:
            return "no frame"
        return f"{self.frames} frame{'s' * (self.frames != 1)} (steps 0..{self.last})"


@dataclass
class _Recorders:
    """Where the run's frames go: the recording files, the live view (``--serve``) and the tally."""

    files: list[str]
    sinks: list[Sink] = field(default_factory=list)
    viewer: ViserSink | None = None
    tally: _Tally = field(default_factory=_Tally)

    def written(self) -> str:
        """What reached the recordings, for the messages: frames, steps, files and their sizes."""
        if not self.files:  # --serve alone: nothing went to a file
            shown = self.tally.describe() + (" to the live view only" if self.viewer is not None else "")
            return f"no recording file ({shown})"
        where = ", ".join(f"{p} ({file_size(p)})" for p in self.files)
        return f"{self.tally.describe()} to {where}"


def cmd_run(args: argparse.Namespace) -> int:
    module = load_scene(args.scene)
    name = scenes.scene_name(args.scene)
    params = scene_params(module, args.scene, args.set)
    outputs = _check_options(args, name)
    compiling = background.arm_for(args)
    try:
        return _run(module, name, params, outputs, args, compiling)
    finally:
        if compiling is not None:
            from ..kernels import interpreted

            interpreted.disarm()


def _run(module: ModuleType, name: str, params: dict[str, Any], outputs: list[Output],
         args: argparse.Namespace, compiling: Background | None) -> int:
    sim = _build_simulation(module, name, args, params)
    _warn_if_unstable(sim)
    steps, every = _run_length(args, module)
    recorders = _open_recorders(args, outputs)
    _announce(sim, name, params, args, steps, every, recorders.files)
    stop = StopRequest(recorders.viewer)
    # the handlers stay until what the closed recordings hold is said: a signal while the run stops, the
    # recordings close or the message is printed only says "please wait" (see StopRequest)
    with stop:
        try:
            summary = _simulate(sim, args, steps, every, recorders, stop)
        except KeyboardInterrupt:  # a stop request: the recordings are closed, the live view stopped
            return _interrupted(sim, stop, recorders)
    _report_done(summary, background.describe(compiling))
    if recorders.viewer is not None and args.keep_serving:
        recorders.viewer.wait()  # prints the URL, serves until Ctrl-C, then stops the server
    return 0


def _check_options(args: argparse.Namespace, name: str) -> list[Output]:
    """The flags that need no scene built: ``--integrator``, the outputs, ``--keep-serving``, ``--host``
    and ``--threads`` (in that order, so the first wrong one is the one reported); returns the outputs."""
    from ..integrators import make_integrator
    from ..kernels import set_threads

    if args.integrator is not None:
        try:
            make_integrator(args.integrator)
        except (ValueError, TypeError) as exc:
            raise CliError(f"--integrator: {exc}") from None
    outputs = run_outputs(args, name)
    if not args.serve and args.keep_serving:
        raise CliError("--keep-serving needs --serve")
    if args.serve:
        check_host(args.host)
    try:
        set_threads(args.threads)
    except (ValueError, TypeError) as exc:
        raise CliError(f"--threads: {exc}") from None
    return outputs


def _build_simulation(module: ModuleType, name: str, args: argparse.Namespace,
                      params: dict[str, Any]) -> Simulation:
    from ..simulation import Simulation

    sim = build_scene(module, name, args, params)
    if not isinstance(sim, Simulation):
        got = type(sim).__name__
        raise CliError(f"scene {name}: build() must return a particleviz.Simulation, got {got}")
    return sim


def _warn_if_unstable(sim: Simulation) -> None:
    """Warn before running when the dt looks unstable, suggesting a dt or an integrator."""
    from ..advisor import advise

    advice = advise(sim)
    if not advice.ok:
        print(f"particleviz: warning: {' '.join(advice.message.split())}", file=sys.stderr, flush=True)


def _run_length(args: argparse.Namespace, module: ModuleType) -> tuple[int | None, int]:
    """``(steps, every)``: the flags', else the scene's defaults (``steps`` is ``None`` with
    ``--duration``)."""
    steps: int | None = args.steps
    if steps is None and args.duration is None:
        steps = scenes.default_steps(module)
    every = args.every or scenes.default_every(module)
    return steps, every


def _open_recorders(args: argparse.Namespace, outputs: list[Output]) -> _Recorders:
    """The sinks of the checked outputs (their folders made now), the live view, then the tally."""
    from ..record import McapSink, RerunSink

    recorders = _Recorders(files=[str(p) for _, p, _ in outputs])
    for kind, path, flag in outputs:
        make_parents(path, flag)
        cls = RerunSink if kind == "rrd" else McapSink
        recorders.sinks.append(cls(str(path), flush_seconds=args.flush_seconds, overwrite=args.force))
    if args.serve:
        from ..record import ViserSink

        recorders.viewer = ViserSink(host=args.host, port=args.port, keep_alive=args.keep_serving)
        recorders.sinks.append(recorders.viewer)
    recorders.sinks.append(recorders.tally)
    return recorders


def _announce(sim: Simulation, name: str, params: dict[str, Any], args: argparse.Namespace,
              steps: int | None, every: int, files: list[str]) -> None:
    length = f"{steps} steps" if steps is not None else f"{args.duration:g} s"
    given = "".join(f", {k}={v!r}" for k, v in params.items())
    print(f"{name}{given}: {sim.system.n} particles, integrator {sim.integrator.name}, dt {sim.dt:g} s, "
          f"{length}, "
          f"recording every {every}" + (f" to {', '.join(files)}" if files else ""), flush=True)


def _simulate(sim: Simulation, args: argparse.Namespace, steps: int | None, every: int,
              recorders: _Recorders, stop: StopRequest) -> RunSummary:
    """``sim.run`` into the recorders (between ``stop``'s markers: see :meth:`StopRequest.bracket`); a
    failure stops the live view and becomes :class:`RunFailed` naming what was recorded. A stop request
    stops the live view and reaches the caller as ``KeyboardInterrupt``. The caller has ``stop``'s
    handlers installed."""
    from ..errors import RecordingError, StabilityError

    progress = not args.no_progress and sys.stderr.isatty()
    try:
        with warnings.catch_warnings():
            # a blowing-up state overflows float32 in the recorders: those values are stored as inf
            warnings.filterwarnings("ignore", "overflow encountered in cast", RuntimeWarning)
            return sim.run(steps=steps, duration=args.duration, sinks=stop.bracket(recorders.sinks),
                           every=every, progress=progress, check=stop.check)
    except (StabilityError, RecordingError) as exc:
        stop_viewer(recorders.viewer)
        raise RunFailed(_failure_message(exc, sim, recorders)) from None
    except Exception as exc:  # an error in the user's code (a force field, a controller) or ours
        stop_viewer(recorders.viewer)
        print(user_traceback(exc), file=sys.stderr, flush=True)
        raise RunFailed(_error_message(exc, recorders)) from None
    except BaseException:  # a stop request (KeyboardInterrupt), SystemExit
        stop_viewer(recorders.viewer)
        raise


def _failure_message(exc: StabilityError | RecordingError, sim: Simulation, recorders: _Recorders) -> str:
    from ..errors import StabilityError

    if isinstance(exc, StabilityError):
        return f"{exc}; recorded {recorders.written()}"
    return (f"{exc}; the run stopped at step {sim.step_count} (t = {sim.system.time:.6g} s) "
            f"after handing {recorders.written()}; the files are closed and keep, readable, every frame "
            "that reached them before the failure")


def _error_message(exc: Exception, recorders: _Recorders) -> str:
    """An error in the scene's code while running: its type, the step it happened at and what was
    recorded (its traceback was printed before)."""
    where = getattr(exc, "particleviz_step", None)
    at = (f" at step {where[0]} (t = {where[1]:.6g} s)" if where else "")
    return f"{type(exc).__name__}{at}: {exc}; recordings closed: {recorders.written()}"


def _interrupted(sim: Simulation, stop: StopRequest, recorders: _Recorders) -> int:
    """Say where the run stopped and what the closed recordings hold; the exit status for the signal."""
    signum = stop.signum or signal.SIGINT
    print(f"particleviz: {describe_stop(signum)} after {sim.step_count} steps (t = {sim.system.time:.6g} s); "
          f"recordings closed: {recorders.written()}", file=sys.stderr, flush=True)
    return stop_exit_status(signum)


def _report_done(summary: RunSummary, background_said: str = "") -> None:
    # the one-off compile of a scene's first run on this machine is said apart, not counted in the rate
    compiling = summary.compile_time if summary.compile_time >= 0.05 else 0.0
    rate = summary.steps / max(summary.wall_time - compiling, 1e-9)
    once = (f"; {compiling:.1f} s of it compiling kernels, once: numba caches them" if compiling else "")
    print(f"done: {summary.steps} steps, {summary.sim_time:.4g} s simulated in {summary.wall_time:.2f} s "
          f"wall ({rate:,.0f} steps/s{once}{background_said}), {summary.frames} frames", flush=True)
    for path in summary.outputs:
        print(f"  wrote {path} ({file_size(path)})", flush=True)
