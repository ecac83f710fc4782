"""``particleviz view``: replay a recording (``.rrd`` or ``.mcap``, also one cut short) in the browser."""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from ..record.base import Frame, SceneInfo
from .errors import CliError
from .paths import check_host


def cmd_view(args: argparse.Namespace) -> int:
    path = _recording_path(Path(args.recording))
    if path.suffix not in (".rrd", ".mcap"):
        raise CliError(f"{path}: expected a .rrd or .mcap file")
    from ..viewer import serve_recording

    check_host(args.host)
    scene, frames, problem, notes = _read_recording(path)
    if not frames:
        if problem:  # a damaged file is still a recording: say what is wrong with it
            raise CliError(f"recording {path} holds no intact frame ({problem})")
        raise CliError(f"recording {path} holds no frame (not a particleviz recording?)")
    for note in notes:
        print(f"particleviz: warning: {note}", file=sys.stderr, flush=True)
    try:
        viewer = serve_recording((scene, frames), host=args.host, port=args.port)
    except OSError as exc:
        raise CliError(f"cannot serve on {args.host}:{args.port}: {exc.strerror or exc}") from None
    print("press Ctrl-C to stop", flush=True)
    viewer.wait()  # returns on Ctrl-C
    return 0


def _recording_path(path: Path) -> Path:
    """The file to replay: ``path`` itself, or the one recording in the directory ``path``."""
    if path.is_dir():
        found = sorted(p for p in path.iterdir() if p.suffix in (".rrd", ".mcap") and p.is_file())
        if len(found) == 1:
            print(f"particleviz: {path} is a directory; replaying its one recording {found[0].name}",
                  file=sys.stderr, flush=True)
            return found[0]
        if not found:
            raise CliError(f"{path} is a directory with no recording (.rrd or .mcap) in it")
        names = ", ".join(p.name for p in found[:10]) + (", ..." if len(found) > 10 else "")
        raise CliError(f"{path} is a directory with {len(found)} recordings; name one: {names}")
    if not path.exists():
        raise CliError(f"recording not found: {path}")
    if not path.is_file():
        raise CliError(f"recording {path} is not a regular file")
    return path


def _read_recording(path: Path) -> tuple[SceneInfo, Sequence[Frame], str | None, list[str]]:
    """The recording's scene, frames, problem (None when whole) and warnings to show: a cut-short or
    damaged file is a warning (the intact frames are shown), a file that is no recording a one-line
    error."""
    from ..record import load_recording

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            rec = load_recording(path)
    except ValueError as exc:  # not a recording: the message names the file and why
        raise CliError(str(exc)) from None
    except Exception as exc:
        raise CliError(f"cannot read recording {path}: {type(exc).__name__}: {exc}") from None
    notes = [str(w.message) for w in caught
             if issubclass(w.category, UserWarning) and "incomplete" in str(w.message)]
    return rec.scene, rec.frames, rec.problem, notes
