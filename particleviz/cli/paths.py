"""Where a command writes and serves: output paths checked before anything runs (so a command that
fails leaves nothing behind), ``--host``, and file sizes for the messages."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from .errors import CliError

#: An output of ``particleviz run``: its format (``"rrd"`` or ``"mcap"``), its path, and the flag
#: that named it (``"--rrd"``, ``"--mcap"``, or ``"recording"`` for the default file).
Output = tuple[str, Path, str]


def check_writable(path: str, flag: str) -> Path:
    """Fail early, in one line, when a recording cannot be written at ``path``.

    Missing folders are not created here (only once the scene has been built, see :func:`make_parents`),
    so a command that fails leaves nothing behind.
    """
    p = Path(path)
    if p.is_dir():
        raise CliError(f"{flag} {path}: is a directory")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.exists():
        _check_creatable(parent, path, flag)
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


def _check_creatable(parent: Path, path: str, flag: str) -> None:
    """The missing folder ``parent`` of ``path`` can be made: its nearest existing ancestor is a
    writable directory."""
    ancestor = parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise CliError(f"{flag} {path}: cannot create folder {parent}: {ancestor} is not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise CliError(f"{flag} {path}: cannot create folder {parent}: {ancestor} is not writable")


def make_parents(path: Path, flag: str) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f"{flag} {path}: cannot create folder {path.parent}: {exc.strerror or exc}") from None


def run_outputs(args: argparse.Namespace, name: str) -> list[Output]:
    """The run's output files ``(kind, path, flag)``, checked: non-empty, writable, distinct from each
    other and from the scene file, and not a file of another kind unless ``--force``."""
    from ..paths import check_distinct, check_overwrite

    outputs: list[Output] = []
    for kind, value, flag in (("rrd", args.rrd, "--rrd"), ("mcap", args.mcap, "--mcap")):
        if value is None:
            continue
        if not value.strip():
            raise CliError(f"{flag}: the output path is empty")
        outputs.append((kind, check_writable(value, flag), flag))
    if not outputs and not args.serve:
        default = str(Path("recordings") / f"{name}.rrd")
        outputs.append(("rrd", check_writable(default, "recording"), "recording"))
    inputs = [("scene file", args.scene)] if Path(args.scene).is_file() else []
    try:
        check_distinct([(flag, path) for _, path, flag in outputs], inputs)
        for kind, path, flag in outputs:
            check_overwrite(path, kind, flag, overwrite=args.force)
    except (ValueError, FileExistsError) as exc:
        hint = "(pass overwrite=True, or --force on the command line, to replace it)"
        raise CliError(str(exc).replace(hint, "(--force replaces it)")) from None
    return outputs


def check_host(host: str) -> None:
    """``--host`` can be served on: it resolves and binds on this machine (else a one-line error)."""
    from ..hosts import HostError
    from ..hosts import check_host as resolve_host

    try:
        resolve_host(host)
    except HostError as exc:
        raise CliError(f"--host: {exc}") from None


def human_size(n: int) -> str:
    size = float(n)
    for unit in ("B", "KB", "MB", "GB"):
        if size < 1024 or unit == "GB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{n} B"


def file_size(path: str | Path) -> str:
    p = Path(path)
    return human_size(p.stat().st_size) if p.exists() else "missing"
