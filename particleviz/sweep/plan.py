"""What a sweep runs: the product of the grids, integrators, steps sizes and seeds, in a fixed order.

The row order (the *grid order*) is ``itertools.product`` over, outermost first: each ``--grid``
parameter in the order given (its values in the order given), then the integrators, then the dts, then
the seeds. Each run has a *key*, a compact JSON text of everything that decides its result (the scene's
name, parameters, seed, integrator, dt, steps or duration, energy sampling interval); ``--resume`` matches
finished rows by that key.

A sweep is at most :data:`MAX_RUNS` runs: larger grids are refused before anything is built.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: the largest number of runs a sweep takes (its tasks are planned in memory before the first one runs)
MAX_RUNS = 1_000_000


class SweepError(ValueError):
    """A user error in a sweep's arguments or output folder (a one-line message naming the argument)."""


class SweepIncomplete(RuntimeError):
    """Runs the infrastructure failed (a lost Dask scheduler or worker) have no row: the table holds
    the finished ones and ``--resume`` runs the others. ``unfinished``: how many."""

    def __init__(self, message: str, unfinished: int) -> None:
        super().__init__(message)
        self.unfinished = unfinished


def check_seed(seed: int, flag: str = "--seeds") -> None:
    """The rule of ``particleviz run --seed``: an integer >= 0."""
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise SweepError(f"{flag}: a seed must be an integer >= 0, got {seed!r}")
    if seed < 0:
        raise SweepError(f"{flag}: a seed must be >= 0, got {seed}")


def parse_seeds(text: str) -> list[int]:
    """``"0-9"``, ``"0,3,5"`` or ``"0-4,10,20-22"`` -> the seeds, in that order, each once (each >= 0,
    at most :data:`MAX_RUNS` of them, counted before the list is built)."""
    ranges: list[tuple[int, int]] = []
    for part in text.split(","):
        part = part.strip()
        m = re.fullmatch(r"(-?\d+)(?:\s*-\s*(-?\d+))?", part)
        if not m:
            raise SweepError(f"--seeds {text!r}: expected integers and ranges like 0-9 or 0,3,5")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        for value in (lo, hi):
            check_seed(value, f"--seeds {text!r}")
        if hi < lo:
            raise SweepError(f"--seeds {text!r}: range {part} runs backwards")
        ranges.append((lo, hi))
    count = sum(hi - lo + 1 for lo, hi in ranges)
    if count > MAX_RUNS:
        raise SweepError(f"--seeds {text!r}: {count:,} seeds; a sweep is at most {MAX_RUNS:,} runs")
    seeds: list[int] = []
    for lo, hi in ranges:
        seeds.extend(range(lo, hi + 1))
    if len(set(seeds)) != len(seeds):
        raise SweepError(f"--seeds {text!r}: a seed is listed twice")
    return seeds


def parse_integrators(text: str) -> list[str]:
    """``"verlet,rk4"`` -> ``["verlet", "rk4"]``, each checked to be a known integrator name."""
    from ..integrators import make_integrator

    names = [t.strip() for t in text.split(",")]
    for name in names:
        if not name:
            raise SweepError(f"--integrator {text!r}: empty name")
        try:
            make_integrator(name)
        except (ValueError, TypeError) as exc:
            raise SweepError(f"--integrator {name}: {exc}") from None
    if len(set(names)) != len(names):
        raise SweepError(f"--integrator {text!r}: a name is listed twice")
    return names


def parse_dts(text: str) -> list[float]:
    """``"1e-3,2e-3"`` -> ``[0.001, 0.002]`` (seconds, each > 0 and finite)."""
    out = []
    for t in text.split(","):
        try:
            value = float(t)
        except ValueError:
            raise SweepError(f"--dt {text!r}: {t.strip()!r} is not a number") from None
        if not (value > 0 and value != float("inf")):
            raise SweepError(f"--dt {text!r}: each dt must be a positive number of seconds, got {t.strip()}")
        out.append(value)
    if len(set(out)) != len(out):
        raise SweepError(f"--dt {text!r}: a value is listed twice")
    return out


def run_key(scene: str, params: dict[str, Any], seed: int, integrator: str | None, dt: float | None,
            steps: int | None, duration: float | None, every: int) -> str:
    """The compact JSON text that identifies a run's result (``--resume`` matches rows by it)."""
    key = {"scene": scene, "params": params, "seed": seed, "integrator": integrator, "dt": dt,
           "every": every}
    if duration is not None:
        key["duration"] = duration
    else:
        key["steps"] = steps
    return json.dumps(key, sort_keys=True, separators=(",", ":"), default=repr)


def key_with_scene(key: str, scene: str) -> str:
    """A key written before keys named the scene, with ``scene`` put in (else ``key`` unchanged)."""
    try:
        data = json.loads(key)
    except ValueError:
        return key
    if not isinstance(data, dict) or "scene" in data:
        return key
    data["scene"] = scene
    return json.dumps(data, sort_keys=True, separators=(",", ":"), default=repr)


def count_runs(grid: dict[str, list[Any]], seeds: int, integrators: int, dts: int) -> int:
    """How many runs the product of the axes is."""
    return math.prod(len(v) for v in grid.values()) * seeds * integrators * dts


def recording_name(params: dict[str, Any], seed: int, integrator: str | None, dt: float | None,
                   key: str) -> str:
    """A file name for a run's ``.rrd``: readable parameters, then a hash of the key (unique, stable)."""
    parts = [f"{k}={v!r}" if isinstance(v, str) else f"{k}={v}" for k, v in params.items()]
    parts.append(f"seed={seed}")
    if integrator:
        parts.append(integrator)
    if dt is not None:
        parts.append(f"dt={dt:g}")
    slug = re.sub(r"[^A-Za-z0-9=.+-]+", "_", "_".join(parts)).strip("_")[:80]
    return f"{slug}-{hashlib.sha1(key.encode()).hexdigest()[:8]}.rrd"


@dataclass
class SweepPlan:
    """The runs of a sweep.

    Attributes:
        scene: a built-in scene name or the absolute path of a user's ``.py`` scene file.
        scene_source: that file's text (shipped to Dask workers), None for a built-in scene.
        grid: ``{name: [values]}``, swept; ``fixed``: ``{name: value}`` passed to every run (``--set``).
        seeds, integrators (None = the scene's), dts (seconds; None = the scene's).
        steps, duration (s): the run length; both None = the scene's ``DEFAULT_STEPS``.
        every: energy samples (and recorded frames) every ``every`` steps; threads: kernel threads per run.
        name: the scene's name (in every run's key); empty = derived from ``scene``.
    """

    scene: str
    scene_source: str | None
    grid: dict[str, list[Any]]
    fixed: dict[str, Any] = field(default_factory=dict)
    seeds: list[int] = field(default_factory=lambda: [0])
    integrators: list[str | None] = field(default_factory=lambda: [None])
    dts: list[float | None] = field(default_factory=lambda: [None])
    steps: int | None = None
    duration: float | None = None
    every: int = 1
    threads: int = 1
    name: str = ""

    @property
    def scene_name(self) -> str:
        """The name in the runs' keys: the built-in name, or the scene file's stem."""
        if self.name:
            return self.name
        return Path(self.scene).stem if self.scene_source is not None else self.scene

    @property
    def param_names(self) -> list[str]:
        """The parameter columns: the grid's names in order, then the fixed ones."""
        return list(self.grid) + [k for k in self.fixed if k not in self.grid]

    def tasks(self) -> list[dict[str, Any]]:
        """One task dict per run (see :func:`particleviz.sweep.worker.run_one`), in grid order."""
        names = list(self.grid)
        tasks = []
        # the grid's values as one tuple per combination, so integrator, dt and seed keep their types
        grid = itertools.product(*(self.grid[n] for n in names))
        combos = itertools.product(grid, self.integrators, self.dts, self.seeds)
        for index, (values, integrator, dt, seed) in enumerate(combos):
            params = {**self.fixed, **dict(zip(names, values, strict=True))}
            params = {k: params[k] for k in self.param_names}
            key = run_key(self.scene_name, params, seed, integrator, dt, self.steps, self.duration,
                          self.every)
            tasks.append({
                "index": index, "key": key, "scene": self.scene, "scene_source": self.scene_source,
                "params": params, "seed": seed, "integrator": integrator, "dt": dt, "steps": self.steps,
                "duration": self.duration, "every": self.every, "threads": self.threads,
                "recording_name": recording_name(params, seed, integrator, dt, key),
                "record": None, "ship": False,
            })
        return tasks
