"""``particleviz view``: replay a recording (``.rrd`` or ``.mcap``, also one cut short or damaged) in the
browser.

The replay holds at most :data:`DEFAULT_MAX_MB` MB of positions (``--max-memory MB`` or
``PARTICLEVIZ_VIEW_MAX_MB`` sets another bound; the flag wins): a larger recording is thinned to every
k-th frame as it is read, and the console says so. A 1.1 GB MCAP took 3.6 GB of memory when every frame
was kept.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from ..record.base import Frame, SceneInfo
from .errors import CliError
from .paths import check_host

#: the most positions (float64, MB) a replay holds by default
DEFAULT_MAX_MB = 1024.0


def max_view_bytes(args: argparse.Namespace | None = None) -> int:
    """The replay's bound on positions, in bytes: ``--max-memory`` where the parser has it, else
    ``PARTICLEVIZ_VIEW_MAX_MB``, else :data:`DEFAULT_MAX_MB`."""
    import os

    given = getattr(args, "max_memory", None)
    text = os.environ.get("PARTICLEVIZ_VIEW_MAX_MB", "").strip()
    try:
        mb = float(given) if given is not None else (float(text) if text else DEFAULT_MAX_MB)
    except ValueError:
        raise CliError(f"PARTICLEVIZ_VIEW_MAX_MB={text}: expected a number of megabytes") from None
    if not mb > 0:
        raise CliError(f"the replay's memory bound must be > 0 MB, got {mb:g}")
    return int(mb * 2**20)


def cmd_view(args: argparse.Namespace) -> int:
    path = _recording_path(Path(args.recording))
    if path.suffix not in (".rrd", ".mcap"):
        raise CliError(f"{path}: expected a .rrd or .mcap file")
    from ..viewer import serve_recording

    check_host(args.host)
    max_bytes = max_view_bytes(args)
    scene, frames, problem, notes = _read_recording(path, max_bytes)
    if not frames:
        if problem:  # a damaged file is still a recording: say what is wrong with it
            raise CliError(f"recording {path} holds no intact frame ({problem})")
        raise CliError(f"recording {path} holds no frame (not a particleviz recording?)")
    for note in notes:
        print(f"particleviz: {note}", file=sys.stderr, flush=True)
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


def _read_recording(path: Path, max_bytes: int | None = None
                    ) -> tuple[SceneInfo, Sequence[Frame], str | None, list[str]]:
    """The recording's scene, frames, problem (None when whole) and the lines to show: a cut-short or
    damaged file is a warning (the intact frames are shown), a thinned one a note; a file that is no
    recording is a one-line error."""
    from ..record import load_recording

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            rec = load_recording(path, max_bytes=max_bytes)
    except ValueError as exc:  # not a recording: the message names the file and why
        raise CliError(str(exc)) from None
    except Exception as exc:
        raise CliError(f"cannot read recording {path}: {type(exc).__name__}: {exc}") from None
    notes = [f"warning: {w.message}" for w in caught
             if issubclass(w.category, UserWarning) and "incomplete" in str(w.message)]
    if rec.stride > 1:
        notes.append(f"{path} holds {rec.frames_in_file} frames, more than {(max_bytes or 0) / 2**20:.4g} MB "
                     f"of positions: replaying one frame in {rec.stride} ({len(rec.frames)} frames; "
                     "--max-memory MB or PARTICLEVIZ_VIEW_MAX_MB raises the bound)")
    return rec.scene, rec.frames, rec.problem, notes
