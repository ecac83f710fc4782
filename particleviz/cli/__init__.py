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
Ctrl-C during a step (a slow force field) interrupts it at once, but never a recording being written or
closed (the CLI then says it is closing them). A process killed outright (SIGKILL) loses at most the
frames written since the last periodic flush (``--flush-seconds``, default 1 s); ``particleviz view``
opens such files.

The package, one job a module: :mod:`~particleviz.cli.parser` the grammar and argument types,
:mod:`~particleviz.cli.errors` the errors and traceback trimming, :mod:`~particleviz.cli.paths` output
paths and ``--host``, :mod:`~particleviz.cli.stop` signals, :mod:`~particleviz.cli.scene` loading and
building scenes (and ``list``), then one module a command: :mod:`~particleviz.cli.run`,
:mod:`~particleviz.cli.sweep`, :mod:`~particleviz.cli.view`, :mod:`~particleviz.cli.warm`, and
:mod:`~particleviz.cli.delegated` for those that parse their own arguments (``bench``,
``record-review``, ``screenshots``, ``check``).
"""

from __future__ import annotations

import argparse
import atexit
import os
import sys
import threading
from collections.abc import Callable
from typing import NoReturn

from ..scenes import USER_SCENE_PREFIX
from .delegated import cmd_bench, cmd_check, cmd_record_review, cmd_screenshots
from .errors import CliError, RunFailed, debug_enabled, print_error
from .parser import build_parser
from .run import cmd_run
from .scene import cmd_list
from .stop import StopRequest
from .sweep import cmd_sweep
from .view import cmd_view
from .warm import cmd_warm

__all__ = ["CliError", "RunFailed", "StopRequest", "build_parser", "cmd_bench", "cmd_check", "cmd_list",
           "cmd_record_review", "cmd_run", "cmd_screenshots", "cmd_sweep", "cmd_view", "cmd_warm", "entry",
           "main"]


#: The commands that parse their own arguments: everything after the command's name is theirs.
_DELEGATED: dict[str, Callable[[list[str]], int]] = {
    "bench": cmd_bench, "record-review": cmd_record_review, "screenshots": cmd_screenshots,
    "check": cmd_check,
}
#: The commands of :func:`~particleviz.cli.parser.build_parser`.
_COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "list": cmd_list, "run": cmd_run, "sweep": cmd_sweep, "view": cmd_view, "warm": cmd_warm,
}


def _dispatch(argv: list[str]) -> int:
    if argv and argv[0] in _DELEGATED:
        return _DELEGATED[argv[0]](argv[1:])
    args = build_parser().parse_args(argv)
    command = _COMMANDS.get(args.command)
    if command is None:
        raise CliError(f"unknown command {args.command}")
    return command(args)


def main(argv: list[str] | None = None) -> int:
    """The ``particleviz`` command on ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    if argv is None:  # the console script or python -m particleviz: the command is the process
        from . import stop

        stop.EXITS_AFTER_COMMAND = True
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = debug_enabled()
    try:
        return _dispatch(argv)
    except CliError as exc:
        print_error(str(exc))
        return 2
    except RunFailed as exc:
        print_error(str(exc))
        return 1
    except KeyboardInterrupt:
        print("particleviz: interrupted", file=sys.stderr, flush=True)
        return 130
    except OSError as exc:
        if debug:
            raise
        print_error(str(exc))
        return 2
    except Exception as exc:
        if debug:
            raise
        print_error(f"{type(exc).__name__}: {exc} (PARTICLEVIZ_DEBUG=1 shows the traceback)")
        return 1


def entry() -> NoReturn:
    """The console script and ``python -m particleviz``: :func:`main`, then the process ends at once.

    When the command has returned, every recording is closed and every thread it started has ended; what
    the interpreter's exit would still do is tear its modules down, which with rerun imported takes
    ~0.3 s (measured: ``python -c "import rerun"`` 0.89 s, 0.53 s ending with ``os._exit``). So the
    ``atexit`` handlers run, the standard streams are flushed, and ``os._exit`` ends the process with
    the command's status. The normal exit runs instead when a user's scene file was loaded (its code may
    hold files that only the interpreter's teardown flushes), while another non-daemon thread is alive
    (the normal exit joins it), or when a stream cannot be flushed (a closed pipe, which Python then
    reports as it does).
    """
    status = main()
    user_code = any(name.startswith(USER_SCENE_PREFIX) for name in list(sys.modules))
    others = [t for t in threading.enumerate() if t is not threading.main_thread() and t.is_alive()
              and not t.daemon]
    if user_code or others:
        sys.exit(status)
    atexit._run_exitfuncs()  # private: what the normal exit runs first (in CPython since 3.0)
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):
        sys.exit(status)
    os._exit(status)
