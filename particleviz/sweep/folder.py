"""A sweep's output folder: which files are the sweep's own, the lock, and the checks before writing.

- **Own files only.** ``sweep.json`` holds the sweep's settings and ``files``, the manifest: every file
  (relative to the folder) the sweep wrote. The sweep deletes or overwrites only files in it; a file of
  the same name that it did not write is left alone (see :meth:`Folder.claim`). ``sweep.json`` written by
  an older version has no manifest: then the sweep's fixed names that exist, the recordings named in
  ``results.csv`` and the ``runs/*.rrd`` named as the sweep names them (``NAME-1234abcd.rrd``) are taken
  as its own (without ``sweep.json``: ``results.csv`` and the recordings it names).
- **Which folders.** A new or empty folder, or a sweep's (``sweep.json`` with a ``scene``). Any other
  folder that holds files is refused before anything is written in it, also with ``--resume``, unless it
  holds a sweep table (``results.csv`` with a ``key`` column) whose ``sweep.json`` is gone.
- **One sweep at a time.** The sweep holds an exclusive ``flock`` on ``.particleviz-sweep.lock`` (which
  holds its pid) while it runs; a second sweep on the folder fails at once, naming the other's pid.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from .plan import SweepError
from .results import write_atomic

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: no lock
    fcntl = None  # type: ignore[assignment]

SETTINGS = "sweep.json"
TABLE = "results.csv"
LOCK = ".particleviz-sweep.lock"
#: the files an older sweep wrote under fixed names (its sweep.json had no manifest)
_LEGACY = ("results.csv", "results.parquet", "summary.png", "results-unused.csv", "sweep.json")
_IGNORED = {LOCK, ".particleviz-write-probe"}
#: how :func:`~particleviz.sweep.plan.recording_name` names a run's recording
_RECORDING = re.compile(r"[A-Za-z0-9=.+_-]*-[0-9a-f]{8}\.rrd")


def read_json(path: Path) -> dict[str, Any] | None:
    """The dict in a JSON file, or None (missing, unreadable, not a dict)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def is_sweep_table(path: Path) -> bool:
    """True when ``path`` is a CSV file whose header has the sweep's ``key`` column."""
    try:
        with open(path, newline="") as f:
            return "key" in next(csv.reader(f), [])
    except (OSError, UnicodeDecodeError, csv.Error):
        return False


class Folder:
    """The output folder of one sweep: its manifest (``owned``), its settings and its lock."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.previous: dict[str, Any] | None = None  # the sweep.json found there
        self.owned: set[str] = set()
        self.settings: dict[str, Any] = {}
        self._lock: int | None = None

    # ---------------------------------------------------------------- before anything is written
    def check(self) -> None:
        """Refuse a path that is not a folder, or a folder that holds files and no sweep."""
        out = self.out
        if out.exists() and not out.is_dir():
            raise SweepError(f"--out {out}: exists and is not a directory")
        if not out.is_dir():
            return
        # a running sweep first: it may hold the lock before it has written its sweep.json
        holder = self._lock_holder()
        if holder is not None:
            raise SweepError(self._busy(holder))
        self.previous = read_json(out / SETTINGS)
        if self.previous is not None and "scene" not in self.previous:
            self.previous = None
        if self.previous is not None or is_sweep_table(out / TABLE):
            return
        try:
            names = [p.name for p in out.iterdir() if p.name not in _IGNORED]
        except OSError as exc:
            raise SweepError(f"--out {out}: cannot list it ({exc.strerror or exc})") from None
        if names:
            raise SweepError(f"--out {out}: not empty and not a particleviz sweep (no {SETTINGS}); "
                             "choose a new or empty folder")

    def open(self) -> None:
        """Create the folder, check it is writable and take its lock (the sweep's pid in the file)."""
        out = self.out
        try:
            out.mkdir(parents=True, exist_ok=True)
            probe = out / ".particleviz-write-probe"
            probe.write_bytes(b"")
            probe.unlink()
            fd = os.open(out / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise SweepError(f"--out {out}: not writable ({exc.strerror or exc})") from None
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                pid = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise SweepError(self._busy(pid)) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._lock = fd
        self._load_manifest()

    def _lock_holder(self) -> str | None:
        """The pid written by the sweep that holds the folder's lock now ("unknown" if it wrote none
        yet), or None when no sweep holds it."""
        if fcntl is None:
            return None
        try:
            fd = os.open(self.out / LOCK, os.O_RDONLY)
        except OSError:
            return None
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            return os.read(fd, 32).decode(errors="replace").strip() or "unknown"
        finally:
            os.close(fd)  # also releases the shared lock taken just now
        return None

    def _busy(self, pid: str) -> str:
        return (f"--out {self.out}: another sweep (pid {pid}) is running in it; wait for it or choose "
                "another folder")

    def close(self) -> None:
        """Release the lock (the lock file stays: removing it would race with the next sweep)."""
        if self._lock is not None:
            with contextlib.suppress(OSError):
                os.close(self._lock)  # closing the last descriptor releases the flock
            self._lock = None

    def _load_manifest(self) -> None:
        self.previous = read_json(self.out / SETTINGS)
        if self.previous is not None and "scene" not in self.previous:
            self.previous = None
        files = (self.previous or {}).get("files")
        if isinstance(files, list):
            self.owned = {str(f) for f in files}
        elif self.previous is not None:  # an older sweep's folder: its fixed names and its recordings
            self.owned = {name for name in _LEGACY if (self.out / name).is_file()}
            self.owned |= set(_recordings_in(self.out / TABLE))
            runs = self.out / "runs"  # and the recordings named as the sweep names them (NAME-hash.rrd)
            self.owned |= {f"runs/{p.name}" for p in (runs.iterdir() if runs.is_dir() else [])
                           if _RECORDING.fullmatch(p.name)}
        elif is_sweep_table(self.out / TABLE):  # a sweep's table without its sweep.json: only that
            self.owned = {TABLE, *_recordings_in(self.out / TABLE)}

    # ---------------------------------------------------------------- the sweep's own files
    def claim(self, *names: str) -> list[Path]:
        """The paths of ``names`` (relative to the folder), now the sweep's: each is new or the sweep's
        already. Raises :class:`SweepError` for one that exists and is not the sweep's."""
        new = [n for n in names if n not in self.owned]
        for n in new:
            if (self.out / n).exists():
                raise SweepError(f"--out {self.out}: {n} exists and was not written by this sweep; "
                                 "move it away or choose another folder")
        if new:
            self.owned.update(new)
            self.save()
        return [self.out / n for n in names]

    def may_write(self, name: str) -> bool:
        """True when the sweep may (over)write ``name``: it is new or the sweep's."""
        return name in self.owned or not (self.out / name).exists()

    def remove(self, names: Iterable[str]) -> list[str]:
        """Delete those of ``names`` that are the sweep's; returns the ones deleted."""
        gone = []
        for n in sorted(set(names) & self.owned):
            with contextlib.suppress(FileNotFoundError):
                (self.out / n).unlink()
                gone.append(n)
            self.owned.discard(n)
        if gone:
            self.save()
        return gone

    def remove_all(self) -> list[str]:
        """``--overwrite``: delete every file of the sweep's (not the lock, not the user's files)."""
        return self.remove(n for n in self.owned if n != SETTINGS)

    def recordings(self) -> list[str]:
        """The sweep's own ``runs/*.rrd`` files that exist."""
        return sorted(n for n in self.owned if n.startswith("runs/") and n.endswith(".rrd")
                      and (self.out / n).is_file())

    def unused_name(self) -> str:
        """A new ``results-unused-N.csv`` name (never one that exists)."""
        n = 1
        while (self.out / f"results-unused-{n}.csv").exists() or f"results-unused-{n}.csv" in self.owned:
            n += 1
        return f"results-unused-{n}.csv"

    def save(self, settings: dict[str, Any] | None = None) -> None:
        """Write ``sweep.json``: the settings and the manifest."""
        if settings is not None:
            self.settings = settings
        self.owned.add(SETTINGS)
        data = dict(self.settings, files=sorted(self.owned))
        write_atomic(self.out / SETTINGS, (json.dumps(data, indent=1, default=repr) + "\n").encode())


def _recordings_in(table: Path) -> list[str]:
    try:
        with open(table, newline="") as f:
            return [r["recording"] for r in csv.DictReader(f)
                    if r.get("recording", "").startswith("runs/") and "/.." not in r["recording"]]
    except (OSError, UnicodeDecodeError, csv.Error):
        return []
