"""``particleviz run``'s first run: the kernels compile in another process while the run interprets them.

:func:`arm_for` arms :mod:`particleviz.kernels.interpreted` for a run: at the first kernel missing from
numba's on-disk cache it starts ``python -m particleviz.cli.background`` with the run's scene and
options, which runs the same scene the same way (its recordings go to a temporary folder, deleted after)
and so compiles into the cache what the run needs. That process keeps going when the run ends, so the
next run starts compiled. ``--compile wait`` (or ``PARTICLEVIZ_COMPILE=wait``) compiles in the run's own
process instead, as numba does.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import TYPE_CHECKING

from .errors import CliError

if TYPE_CHECKING:  # pragma: no cover
    from ..kernels.interpreted import Background

#: the environment variable that sets ``--compile``'s default
ENV = "PARTICLEVIZ_COMPILE"
#: ``--compile``'s choices: compile in a background process (interpreting meanwhile), or here
CHOICES = ("background", "wait")


def default_mode() -> str:
    """``--compile``'s default: ``$PARTICLEVIZ_COMPILE`` if set (checked by :func:`arm_for`), else
    ``background``."""
    return os.environ.get(ENV) or "background"


def arm_for(args: argparse.Namespace) -> Background | None:
    """Arm the interpreted first run for ``particleviz run``'s ``args`` (None with ``--compile wait``)."""
    if args.compile not in CHOICES:  # only the environment's default can be other than a choice
        raise CliError(f"${ENV} must be one of {', '.join(CHOICES)}, got {args.compile!r}")
    if args.compile != "background":
        return None
    from ..kernels import interpreted

    argv = _run_options(args)

    def spawn() -> subprocess.Popen:
        # its own session: a Ctrl-C at the terminal stops the run, not the compile the next run wants
        # (it compiles in its own process: main() passes --compile wait)
        return subprocess.Popen([sys.executable, "-m", "particleviz.cli.background", *argv],
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True)

    return interpreted.arm(spawn)


def _run_options(args: argparse.Namespace) -> list[str]:
    """The options of ``args`` that decide which kernels a run calls (its scene, length, integrator,
    parameters, recording interval and threads), as ``particleviz run`` arguments."""
    argv = [os.path.abspath(args.scene) if args.scene.endswith(".py") else args.scene]
    for flag, value in (("--steps", args.steps), ("--duration", args.duration), ("--dt", args.dt),
                        ("--integrator", args.integrator), ("--every", args.every),
                        ("--seed", args.seed), ("--threads", args.threads)):
        if value is not None:
            argv += [flag, str(value)]
    for item in args.set:
        argv += ["--set", item]
    return argv


def describe(background: Background | None) -> str:
    """What the summary line says of the background compile ("" when nothing needed compiling)."""
    if background is None or background.started is None:
        return ""
    said = f"{background.calls:,} kernel calls ran as Python ({background.seconds:.1f} s)"
    if background.waited:
        said += f", {background.waited:.1f} s waiting for the compiler"
    if background.returncode:
        return (f"; {said}; the compiling process failed (exit {background.returncode}), so the rest "
                "compiled here")
    if background.compiling:
        pid = background.process.pid
        return f"; {said} while another process compiles them (pid {pid}, for the next run)"
    return f"; {said} while another process compiled them"


#: the compiling process stops once it has compiled nothing for this many seconds: by then its run, compiled,
#: is past what the first seconds of the scene call, and the rest of its run would only cost a core
QUIET = 3.0


def main(argv: list[str]) -> int:
    """The compiling process: ``particleviz run`` with ``argv`` into a temporary folder, compiling here,
    stopped (as by Ctrl-C, its recordings closed) after :data:`QUIET` seconds without a compile."""
    from ..kernels.compile_clock import idle_seconds
    from . import main as cli_main

    quiet = threading.Event()

    def watch() -> None:
        while idle_seconds() < QUIET:
            time.sleep(0.25)
        quiet.set()
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=watch, name="particleviz-compile-quiet", daemon=True).start()
    try:
        with tempfile.TemporaryDirectory(prefix="particleviz-compile-") as tmp:
            status = cli_main(["run", *argv, "--rrd", os.path.join(tmp, "run.rrd"), "--mcap",
                               os.path.join(tmp, "run.mcap"), "--no-progress", "--compile", "wait"])
    except KeyboardInterrupt:  # the quiet stop came before the run's own handlers were installed
        status = 130
    return 0 if quiet.is_set() else status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
