"""The best run of a sweep: which row it is (:func:`choose`) and its recording (``--record best``,
:func:`record`: the run again with a recording; runs are deterministic)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from . import execute
from .folder import Folder


def choose(rows: Sequence[dict[str, Any]], metric: str, maximize: bool) -> dict[str, Any] | None:
    """The best ``ok`` row by ``metric`` (the smallest, or the largest with ``maximize``), or None when no
    row has a number there; ties: the first in grid order."""
    best, best_value = None, None
    for r in rows:  # ties: the first in grid order
        v = r.get(metric)
        if r["outcome"] != "ok" or isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
            continue
        if best_value is None or (v > best_value if maximize else v < best_value):
            best, best_value = r, v
    return best


def record(best: dict[str, Any], tasks: list[dict[str, Any]], rows: list[dict[str, Any]],
           folder: Folder, runner: Callable[[], execute.Executor], note: Callable[[str], None],
           finish: Callable[[dict, dict], dict]) -> dict[str, Any]:
    """Record the best run (``--record best``): re-run it with a recording unless it has one already.
    The sweep's other recordings (an earlier best, an earlier ``--record every``) are deleted; no other
    file in ``runs/``."""
    task = dict(tasks[best["run"]])
    name = f"runs/{task['recording_name']}"
    runs_dir = folder.out / "runs"
    stale = folder.remove(n for n in folder.recordings() if n != name)
    if stale:
        note(f"--record best: removed {len(stale)} other recording(s) of this sweep from {runs_dir}")
    for r in rows:
        if r is not best and r.get("recording"):
            r["recording"] = ""
    if best.get("recording") and (folder.out / name).is_file():
        return best
    runs_dir.mkdir(exist_ok=True)
    task["record"] = str(folder.claim(name)[0])
    pairs = list(runner().run([task]))
    if pairs[0][1]["outcome"] == execute.UNFINISHED:
        note(f"the best run (run {best['run']}) is not recorded: {pairs[0][1]['message']}")
        return best
    again = finish(*pairs[0])
    same = all(same_value(best.get(c), again.get(c)) for c in best if c not in ("wall_time_s", "recording"))
    if not same:
        note(f"the recorded re-run of the best run (run {best['run']}) did not reproduce its row: the scene "
             "is not deterministic")
    best["recording"] = again["recording"]
    return best


def same_value(a: Any, b: Any) -> bool:
    """``a == b``, NaN equal to NaN."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b
