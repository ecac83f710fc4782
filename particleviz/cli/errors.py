"""The command's errors and how they are shown: one line on stderr, after the user's part of the
traceback when the error is in the user's own code (``PARTICLEVIZ_DEBUG=1``: the whole traceback)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

#: The particleviz package: frames in files under it are ours, not the user's.
PACKAGE_DIR = str(Path(__file__).resolve().parents[1])


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


class RunFailed(Exception):
    """The run itself failed (e.g. ``StabilityError``): printed as one line, exit status 1."""


def debug_enabled() -> bool:
    """True when ``PARTICLEVIZ_DEBUG`` is set (and not ``0``): show whole tracebacks."""
    return os.environ.get("PARTICLEVIZ_DEBUG", "") not in ("", "0")


def print_error(message: str) -> None:
    """``particleviz: error: MESSAGE`` on stderr, on one line."""
    print(f"particleviz: error: {' '.join(str(message).split())}", file=sys.stderr, flush=True)


def _ours(filename: str) -> bool:
    return str(Path(filename).resolve()).startswith(PACKAGE_DIR)


def user_traceback(exc: BaseException) -> str:
    """The traceback of ``exc`` cut to the frames outside particleviz (the user's code), or all of it
    with ``PARTICLEVIZ_DEBUG=1``; ends with the exception line and its notes."""
    import traceback

    frames = traceback.extract_tb(exc.__traceback__)
    if not debug_enabled():
        user = [f for f in frames if not _ours(f.filename)
                and "site-packages" not in f.filename and not f.filename.startswith("<frozen")]
        frames = traceback.StackSummary.from_list(user) if user else frames
    lines = ["Traceback (most recent call last):\n", *traceback.format_list(frames),
             *traceback.format_exception_only(type(exc), exc)]
    return "".join(lines).rstrip("\n")


def raised_in_user_code(exc: BaseException) -> bool:
    """True when the innermost frame of ``exc``'s traceback is outside the particleviz package."""
    import traceback

    frames = traceback.extract_tb(exc.__traceback__)
    if not frames:
        return False
    return not _ours(frames[-1].filename)
