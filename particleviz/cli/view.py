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
    path = Path(args.recording)
    if not path.is_file():
        raise CliError(f"recording not found: {path}")
    if path.suffix not in (".rrd", ".mcap"):
        raise CliError(f"{path}: expected a .rrd or .mcap file")
    from ..viewer import serve_recording

    check_host(args.host)
    scene, frames = _read_recording(path)
    if not frames:
        raise CliError(f"recording {path} holds no frame (not a particleviz recording?)")
    try:
        viewer = serve_recording((scene, frames), host=args.host, port=args.port)
    except OSError as exc:
        raise CliError(f"cannot serve on {args.host}:{args.port}: {exc.strerror or exc}") from None
    print("press Ctrl-C to stop", flush=True)
    viewer.wait()  # returns on Ctrl-C
    return 0


def _read_recording(path: Path) -> tuple[SceneInfo, Sequence[Frame]]:
    """The recording's scene and frames; a cut-short or damaged file is a warning (the intact frames
    are shown), a file that is no recording a one-line error."""
    from ..record import load_recording

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            scene, frames = load_recording(path)
        for w in caught:
            if issubclass(w.category, UserWarning) and "incomplete" in str(w.message):
                print(f"particleviz: warning: {w.message}", file=sys.stderr, flush=True)
    except ValueError as exc:  # not a recording: the message names the file and why
        raise CliError(str(exc)) from None
    except Exception as exc:
        raise CliError(f"cannot read recording {path}: {type(exc).__name__}: {exc}") from None
    return scene, frames
