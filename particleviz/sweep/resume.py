"""``--resume``: the finished rows of a folder's ``results.csv`` that are runs of this sweep.

A row is taken over when its key is one of this sweep's runs (the key names the scene, its parameters,
seed, integrator, dt and length; a key written before keys named the scene gets the scene of the
folder's ``sweep.json``, and without one it matches nothing). It keeps its values and types as
written: its parameters are its run's, its metrics are read by the types in ``sweep.json``, and its
cells are written back as read. Not taken over, and so run again: rows of an infrastructure failure
(:func:`~particleviz.sweep.execute.is_infrastructure_error`) and, with ``--record every``, rows whose
recording is missing. Rows that are no run of this sweep are moved to a new ``results-unused-N.csv``
(never over an earlier one).
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from . import results
from .execute import is_infrastructure_error
from .folder import TABLE, Folder
from .plan import SweepError, key_with_scene


@dataclass
class Finished:
    """What ``--resume`` takes over: ``rows`` by run index, their cells as read (by key), and the
    metric columns' types."""

    rows: dict[int, dict[str, Any]] = field(default_factory=dict)
    as_read: dict[str, dict[str, str]] = field(default_factory=dict)
    types: dict[str, list[str]] = field(default_factory=dict)


def finished_rows(folder: Folder, tasks: Sequence[dict[str, Any]], record: str,
                  note: Callable[[str], None]) -> Finished:
    """The rows of ``folder``'s table that this sweep's ``tasks`` take over (see the module docstring);
    moves the others to a new ``results-unused-N.csv``."""
    previous = folder.previous or {}
    found = Finished(types={str(k): [str(t) for t in v] for k, v in
                            (previous.get("column_types") or {}).items() if isinstance(v, list)})
    table = folder.out / TABLE
    if not table.exists():
        return found
    try:
        cells = results.read_cells(table)
    except (OSError, ValueError, csv.Error, UnicodeDecodeError) as exc:
        raise SweepError(f"--resume: cannot read {table}: {exc}") from None
    scene = previous.get("scene")
    by_key: dict[str, tuple[dict[str, Any], dict[str, str]]] = {}
    twice: list[dict[str, str]] = []  # a second row of one key (an edited table): kept, not taken
    for c in cells:
        row = results.parse_row(c, found.types)
        key = key_with_scene(row["key"], scene) if isinstance(scene, str) else row["key"]
        if key in by_key:
            twice.append(c)
        else:
            by_key[key] = (row, c)
    used: set[str] = set()
    for t in tasks:
        match = by_key.get(t["key"])
        if match is None:
            continue
        used.add(t["key"])
        row, c = match
        if is_infrastructure_error(row):
            continue  # the cluster failed it, not the run: run it again
        if record == "every" and row["outcome"] != "error" and not (
                row.get("recording") and (folder.out / row["recording"]).is_file()):
            continue  # finished without its recording: run again to record it
        found.rows[t["index"]] = dict(row, **t["params"], run=t["index"], key=t["key"])
        found.as_read[t["key"]] = c
    unused = [c for key, (_, c) in by_key.items() if key not in used] + twice
    if unused:
        name = folder.unused_name()
        (path,) = folder.claim(name)
        results.write_cells(path, unused)
        note(f"{len(unused)} finished row(s) of {table} are not in this sweep: moved to {name}")
    return found
