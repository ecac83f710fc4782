"""``particleviz run``: run a scene into recordings (and a live view), stopping cleanly on a signal."""

from __future__ import annotations

import argparse
import signal
import sys
import warnings

from .. import scenes
from ..record.base import Frame, SceneInfo, Sink
from .errors import CliError, RunFailed, user_traceback
from .paths import check_host, file_size, make_parents, run_outputs
from .scene import build_scene, load_scene, scene_params
from .stop import StopRequest, stop_viewer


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


def cmd_run(args: argparse.Namespace) -> int:
    from ..errors import RecordingError, StabilityError
    from ..integrators import make_integrator
    from ..record import McapSink, RerunSink
    from ..simulation import Simulation

    module = load_scene(args.scene)
    name = scenes.scene_name(args.scene)
    params = scene_params(module, args.scene, args.set)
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
    from ..kernels import set_threads

    try:
        set_threads(args.threads)
    except (ValueError, TypeError) as exc:
        raise CliError(f"--threads: {exc}") from None
    sim = build_scene(module, name, args, params)
    if not isinstance(sim, Simulation):
        got = type(sim).__name__
        raise CliError(f"scene {name}: build() must return a particleviz.Simulation, got {got}")
    from ..advisor import advise

    advice = advise(sim)
    if not advice.ok:  # warn before running, suggesting a dt or an integrator
        print(f"particleviz: warning: {' '.join(advice.message.split())}", file=sys.stderr, flush=True)
    steps = args.steps
    if steps is None and args.duration is None:
        steps = int(getattr(module, "DEFAULT_STEPS", 1000))
    every = args.every or int(getattr(module, "DEFAULT_EVERY", 1))

    sinks: list[Sink] = []
    for kind, path, flag in outputs:
        make_parents(path, flag)
        cls = RerunSink if kind == "rrd" else McapSink
        sinks.append(cls(str(path), flush_seconds=args.flush_seconds, overwrite=args.force))
    viewer = None
    if args.serve:
        from ..record import ViserSink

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
        where = ", ".join(f"{p} ({file_size(p)})" for p in files)
        return f"{tally.describe()} to {where}" if files else tally.describe()

    progress = not args.no_progress and sys.stderr.isatty()
    stop = StopRequest(viewer)
    sim.controllers.insert(0, stop.check)
    try:
        with stop, warnings.catch_warnings():
            # a blowing-up state overflows float32 in the recorders: those values are stored as inf
            warnings.filterwarnings("ignore", "overflow encountered in cast", RuntimeWarning)
            summary = sim.run(steps=steps, duration=args.duration, sinks=sinks, every=every,
                              progress=progress)
    except StabilityError as exc:
        stop_viewer(viewer)
        raise RunFailed(f"{exc}; recorded {written()}") from None
    except RecordingError as exc:
        stop_viewer(viewer)
        raise RunFailed(f"{exc}; the run stopped at step {sim.step_count} (t = {sim.system.time:.6g} s) "
                        f"after handing {written()}; the files are closed and keep, readable, every frame "
                        "that reached them before the failure") from None
    except KeyboardInterrupt:
        stop_viewer(viewer)
        signum = stop.signum or signal.SIGINT
        what = "interrupted" if signum == signal.SIGINT else f"stopped by {signal.Signals(signum).name}"
        print(f"particleviz: {what} after {sim.step_count} steps (t = {sim.system.time:.6g} s); recordings "
              f"closed: {written()}", file=sys.stderr, flush=True)
        return 128 + int(signum)
    except Exception as exc:  # an error in the user's code (a force field, a controller) or ours
        stop_viewer(viewer)
        print(user_traceback(exc), file=sys.stderr, flush=True)
        where = getattr(exc, "particleviz_step", None)
        at = (f" at step {where[0]} (t = {where[1]:.6g} s)" if where else "")
        raise RunFailed(f"{type(exc).__name__}{at}: {exc}; recordings closed: {written()}") from None
    except BaseException:
        stop_viewer(viewer)
        raise
    rate = summary.steps / max(summary.wall_time, 1e-9)
    print(f"done: {summary.steps} steps, {summary.sim_time:.4g} s simulated in {summary.wall_time:.2f} s "
          f"wall ({rate:,.0f} steps/s), {summary.frames} frames", flush=True)
    for path in summary.outputs:
        print(f"  wrote {path} ({file_size(path)})", flush=True)
    if viewer is not None and args.keep_serving:
        viewer.wait()  # prints the URL, serves until Ctrl-C, then stops the server
    return 0


