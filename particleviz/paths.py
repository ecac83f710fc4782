"""Output-path checks: a run never writes over its own input, over another of its outputs, or over a file
that is not a recording of the same format (unless told to: ``overwrite=True`` / ``--force``).

Paths are compared resolved (``dup.rrd`` and ``./dup.rrd``, symbolic links, hard links of one file).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

#: the first bytes of each format: rerun's ``RRF2`` stream header (older files ``RRF``), MCAP's magic
MAGIC = {"rrd": (b"RRF",), "mcap": (b"\x89MCAP0\r\n",)}


def _key(path: str | os.PathLike[str]) -> Path:
    return Path(os.path.abspath(os.path.expanduser(os.fspath(path)))).resolve(strict=False)


def same_file(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """True when ``a`` and ``b`` name the same file (resolved paths, or one inode for existing files)."""
    if _key(a) == _key(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_nonempty(path: str | os.PathLike[str] | None, what: str) -> None:
    """Refuse an empty path (``--rrd ""``), which would otherwise mean "no output" or the current folder."""
    if path is not None and os.fspath(path).strip() == "":
        raise ValueError(f"{what}: the output path is empty")


def check_distinct(outputs: Iterable[tuple[str, str | os.PathLike[str]]],
                   inputs: Iterable[tuple[str, str | os.PathLike[str]]] = ()) -> None:
    """Refuse an output that is one of ``inputs`` or another output; items are ``(label, path)``.

    Raises ``ValueError`` naming both labels and the path.
    """
    outs = list(outputs)
    ins = list(inputs)
    for i, (label, path) in enumerate(outs):
        for in_label, in_path in ins:
            if same_file(path, in_path):
                raise ValueError(f"{label} {os.fspath(path)!r} is the {in_label} {os.fspath(in_path)!r}: "
                                 "writing the recording would destroy it; choose another output path")
        for other_label, other in outs[:i]:
            if same_file(path, other):
                raise ValueError(f"{label} {os.fspath(path)!r} and {other_label} {os.fspath(other)!r} "
                                 "are the same file: one recording would overwrite the other; "
                                 "give each its own path")


def check_overwrite(path: str | os.PathLike[str], fmt: str, what: str, overwrite: bool = False) -> None:
    """Refuse to replace an existing, non-empty file that is not a ``fmt`` recording (``"rrd"`` or
    ``"mcap"``, by its first bytes) unless ``overwrite``. Raises ``FileExistsError`` naming the file."""
    if overwrite:
        return
    p = Path(path)
    try:
        if not p.is_file() or p.stat().st_size == 0:
            return
        with open(p, "rb") as f:
            head = f.read(8)
    except OSError:
        return  # unreadable: the writability check reports it
    if any(head.startswith(m) for m in MAGIC[fmt]):
        return
    kind = next((k for k, ms in MAGIC.items() if any(head.startswith(m) for m in ms)), None)
    found = f"an .{kind} recording" if kind else f"not a .{fmt} recording"
    raise FileExistsError(f"{what}: refusing to overwrite {str(p)!r}: it exists and is {found} "
                          f"(pass overwrite=True, or --force on the command line, to replace it)")
