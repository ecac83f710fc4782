"""The ``particleviz`` command: list scenes, run one into recordings, view a recording, benchmarks."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import scenes


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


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
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sub.add_parser("list", help="list the built-in scenes")

    run = sub.add_parser("run", help="run a scene and record it")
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
    run.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.add_argument("--keep-serving", action="store_true",
                     help="with --serve: keep the page up after the run until Ctrl-C")

    view = sub.add_parser("view", help="replay a recording (.rrd or .mcap) in the browser")
    view.add_argument("recording")
    view.add_argument("--host", default="127.0.0.1")
    view.add_argument("--port", type=_port, default=8080)

    sub.add_parser("bench", help="benchmarks: particleviz bench speed|accuracy|stability ...",
                   add_help=False)
    return parser


def _check_writable(path: str, flag: str) -> Path:
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise CliError(f"{flag} {path}: is a directory")
    if not parent.exists():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise CliError(f"{flag} {path}: cannot create folder {parent}: {exc.strerror}") from None
    existed = p.exists()
    try:  # a real probe: permission bits say little to root or on special filesystems
        with open(p, "ab"):
            pass
    except OSError as exc:
        raise CliError(f"{flag} {path}: not writable ({exc.strerror})") from None
    if not existed:
        p.unlink()
    return p


def _human_size(n: int) -> str:
    size = float(n)
    for unit in ("B", "KB", "MB", "GB"):
        if size < 1024 or unit == "GB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{n} B"


def cmd_list() -> int:
    for name, description in scenes.describe():
        print(f"{name:<10} {description}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from .integrators import make_integrator
    from .record import McapSink, RerunSink

    try:
        module = scenes.load_scene(args.scene)
    except scenes.SceneError as exc:
        raise CliError(str(exc)) from None
    name = scenes.scene_name(args.scene)
    if args.integrator is not None:
        try:
            make_integrator(args.integrator)
        except ValueError as exc:
            raise CliError(str(exc)) from None
    outputs = []
    if args.rrd:
        outputs.append(("rrd", _check_writable(args.rrd, "--rrd")))
    if args.mcap:
        outputs.append(("mcap", _check_writable(args.mcap, "--mcap")))
    if not outputs and not args.serve:
        outputs.append(("rrd", _check_writable(str(Path("recordings") / f"{name}.rrd"), "recording")))

    try:
        sim = module.build(seed=args.seed, dt=args.dt, integrator=args.integrator)
    except (ValueError, TypeError) as exc:
        raise CliError(f"scene {name}: {exc}") from None
    steps = args.steps
    if steps is None and args.duration is None:
        steps = int(getattr(module, "DEFAULT_STEPS", 1000))
    every = args.every or int(getattr(module, "DEFAULT_EVERY", 1))

    sinks = []
    for kind, path in outputs:
        sinks.append(RerunSink(str(path)) if kind == "rrd" else McapSink(str(path)))
    viewer = None
    if args.serve:
        from .record import ViserSink

        viewer = ViserSink(host=args.host, port=args.port, keep_alive=args.keep_serving)
        sinks.append(viewer)

    print(f"{name}: {sim.system.n} particles, integrator {sim.integrator.name}, dt {sim.dt:g} s, "
          f"{'%d steps' % steps if steps is not None else '%g s' % args.duration}, recording every {every}")
    from .errors import StabilityError

    progress = not args.no_progress and sys.stderr.isatty()
    try:
        summary = sim.run(steps=steps, duration=args.duration, sinks=sinks, every=every, progress=progress)
    except StabilityError as exc:
        written = ", ".join(str(p) for _, p in outputs)
        raise CliError(f"{exc} (recorded up to then: {written or 'nothing'})") from None
    except KeyboardInterrupt:
        print("interrupted; recordings closed", file=sys.stderr)
        return 130
    print(f"done: {summary.steps} steps, {summary.sim_time:.4g} s simulated in {summary.wall_time:.2f} s wall "
          f"({summary.steps / max(summary.wall_time, 1e-9):,.0f} steps/s), {summary.frames} frames")
    for path in summary.outputs:
        size = Path(path).stat().st_size if Path(path).exists() else 0
        print(f"  wrote {path} ({_human_size(size)})")
    if viewer is not None and args.keep_serving:
        print(f"serving {viewer.url} — Ctrl-C to stop")
        try:
            viewer.wait()
        except KeyboardInterrupt:
            pass
        finally:
            viewer.stop()
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    path = Path(args.recording)
    if not path.is_file():
        raise CliError(f"recording not found: {path}")
    if path.suffix not in (".rrd", ".mcap"):
        raise CliError(f"{path}: expected a .rrd or .mcap file")
    from .viewer import view_main

    try:
        return int(view_main(str(path), host=args.host, port=args.port) or 0)
    except KeyboardInterrupt:
        return 0


def cmd_bench(argv: list[str]) -> int:
    from .bench import main as bench_main

    return int(bench_main(argv) or 0)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] == "bench":
            return cmd_bench(argv[1:])
        args = build_parser().parse_args(argv)
        if args.command == "list":
            return cmd_list()
        if args.command == "run":
            return cmd_run(args)
        if args.command == "view":
            return cmd_view(args)
        raise CliError(f"unknown command {args.command}")
    except CliError as exc:
        print(f"particleviz: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"particleviz: error: {exc}", file=sys.stderr)
        return 2
