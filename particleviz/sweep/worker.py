"""One run of a sweep, as executed in a worker process or a Dask task: :func:`run_one`.

:func:`run_one` takes a plain task dict (picklable, built by :mod:`particleviz.sweep.plan`) and returns a
plain dict of results; it never raises for a failing run. The outcome is

- ``ok``: the run finished; ``energy_final`` and the scene's ``metrics(sim)`` are filled in;
- ``unstable``: it raised :class:`~particleviz.StabilityError`; ``fail_step`` (1 = first step) and
  ``fail_time`` (s, at the start of that step) come from the error;
- ``error``: ``build()``, the run or ``metrics()`` raised anything else, ``SystemExit`` and
  ``KeyboardInterrupt`` included; ``message`` says what.

Energies are total energies (kinetic + potential, joules). They are read from the frames the simulation
hands to its sinks, i.e. at step 0 and every ``every``-th step, and once more from the final state
(``kinetic_energy() + potential_energy()``), so ``energy_peak`` is the largest of those samples and
``energy_final`` is exact whatever ``every`` is.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
import time
import warnings
from pathlib import Path
from types import ModuleType
from typing import Any

from ..record.base import Frame, SceneInfo, Sink


class EnergyProbe(Sink):
    """A sink that keeps the first, last and largest total energy (J) of the frames it is handed."""

    keeps_frames = False

    def __init__(self) -> None:
        self.initial = math.nan
        self.last = math.nan
        self.peak = -math.inf
        self.samples = 0

    def open(self, scene: SceneInfo) -> None:
        pass

    def write(self, frame: Frame) -> None:
        e = float(frame.kinetic_energy + frame.potential_energy)
        if self.samples == 0:
            self.initial = e
        self.last = e
        if e > self.peak:
            self.peak = e
        self.samples += 1

    def close(self) -> None:
        pass


def load_task_scene(task: dict) -> ModuleType:
    """The scene module of a task: a built-in by name, else the user's file.

    A user's file is loaded from its path when that path exists here with the same text, else (a Dask
    worker on another machine) from the source shipped in the task.
    """
    from .. import scenes

    spec = task["scene"]
    source = task.get("scene_source")
    if source is None:
        return scenes.load_scene(spec)
    path = Path(spec)
    try:
        same = path.is_file() and path.read_text() == source
    except OSError:
        same = False
    if same:
        return scenes.load_scene(str(path))
    digest = hashlib.sha1(source.encode()).hexdigest()[:16]
    folder = Path(tempfile.gettempdir()) / f"particleviz-scene-{digest}"
    copy = folder / path.name
    if not copy.is_file():  # once per worker machine and scene text
        folder.mkdir(parents=True, exist_ok=True)
        partial = folder / f".{path.name}.{os.getpid()}"
        partial.write_text(source)
        os.replace(partial, copy)
    return scenes.load_scene(str(copy))


def _first_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    text = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return text if len(text) <= 400 else text[:397] + "..."


def _scalar(name: str, value: Any) -> float | int | bool | str:
    if type(value) in (bool, int, float, str):
        return value
    try:  # numpy scalars and 0-d arrays
        item = value.item()
    except (AttributeError, ValueError):
        kind = type(value).__name__
        raise TypeError(f"metrics()[{name!r}] must be a number or a string, got {kind}") from None
    if not isinstance(item, (bool, int, float, str)):
        raise TypeError(f"metrics()[{name!r}] must be a number or a string, got {type(item).__name__}")
    return item


def run_one(task: dict) -> dict[str, Any]:
    """Build the task's scene with its parameters, run it and measure it (see the module docstring).

    Task keys: ``scene``, ``scene_source`` (None for a built-in), ``params`` (dict passed to ``build()``),
    ``seed``, ``integrator`` and ``dt`` (None = the scene's), ``steps`` or ``duration`` (None = the
    scene's ``DEFAULT_STEPS``), ``every`` (energy samples and recorded frames, in steps), ``threads``
    (kernel threads), ``record`` (an ``.rrd`` path or None) and ``ship`` (True: write the recording to a
    temporary file and return its bytes as ``recording_bytes``, for workers that do not share the output
    folder).

    Returns a dict with ``outcome``, ``fail_step``, ``fail_time``, ``message``, ``integrator`` and ``dt``
    (the ones really used), ``steps``, ``wall_time_s``, ``energy_initial``, ``energy_final``,
    ``energy_peak``, ``metrics`` (a dict) and, when shipped, ``recording_bytes``.
    """
    from ..errors import StabilityError
    from ..kernels import set_threads
    from ..scenes import default_steps
    from ..simulation import Simulation

    out: dict[str, Any] = {
        "outcome": "error", "fail_step": None, "fail_time": None, "message": "",
        "integrator": task.get("integrator") or "", "dt": task.get("dt"), "steps": task.get("steps"),
        "wall_time_s": math.nan, "energy_initial": math.nan, "energy_final": math.nan,
        "energy_peak": math.nan, "metrics": {},
    }
    t0 = time.perf_counter()
    record_path = task.get("record")
    ship_dir = None
    try:
        set_threads(int(task.get("threads", 1)))
        module = load_task_scene(task)
        sim = module.build(seed=task["seed"], dt=task.get("dt"), integrator=task.get("integrator"),
                           **task["params"])
        if not isinstance(sim, Simulation):
            raise TypeError(f"build() must return a particleviz.Simulation, got {type(sim).__name__}")
        out["integrator"], out["dt"] = sim.integrator.name, sim.dt
        steps, duration = task.get("steps"), task.get("duration")
        if steps is None:
            if duration is None:
                steps = default_steps(module)
            else:
                steps = int(math.ceil(float(duration) / sim.dt - 1e-9))
        out["steps"] = int(steps)
        probe = EnergyProbe()
        sinks: list[Sink] = [probe]
        if record_path:
            from ..record import RerunSink

            if task.get("ship"):
                ship_dir = tempfile.mkdtemp(prefix="particleviz-run-")
                record_path = os.path.join(ship_dir, Path(record_path).name)
            else:
                Path(record_path).parent.mkdir(parents=True, exist_ok=True)
            sinks.append(RerunSink(record_path))
        try:
            with warnings.catch_warnings():
                # a blowing-up state overflows float32 in the recorder: those values are stored as inf
                warnings.filterwarnings("ignore", "overflow encountered in cast", RuntimeWarning)
                sim.run(steps=int(steps), sinks=sinks, every=int(task.get("every", 1)))
        except StabilityError as exc:
            out.update(outcome="unstable", fail_step=exc.step, fail_time=exc.time, message=_first_line(exc))
            out["energy_initial"] = probe.initial
            out["energy_peak"] = probe.peak if probe.samples else math.nan
        else:
            final = float(sim.system.kinetic_energy() + sim.system.potential_energy())
            out.update(energy_initial=probe.initial, energy_final=final, energy_peak=max(probe.peak, final))
            metrics_fn = getattr(module, "metrics", None)
            if callable(metrics_fn):
                try:
                    values = metrics_fn(sim)
                    if not isinstance(values, dict):
                        raise TypeError(f"metrics() must return a dict, got {type(values).__name__}")
                    out["metrics"] = {str(k): _scalar(str(k), v) for k, v in values.items()}
                except Exception as exc:
                    raise RuntimeError(f"metrics() failed: {_first_line(exc)}") from exc
            out["outcome"] = "ok"
    except BaseException as exc:  # noqa: BLE001 - one failing run is a row, never the end of the sweep:
        # also sys.exit() or a KeyboardInterrupt raised by the scene's code (the workers ignore SIGINT)
        out.update(outcome="error", message=_first_line(exc), metrics={})
    finally:
        out["wall_time_s"] = time.perf_counter() - t0
        if ship_dir is not None:
            try:
                if record_path is not None and os.path.exists(record_path):  # ship_dir: a recording
                    out["recording_bytes"] = Path(record_path).read_bytes()
            finally:
                for f in Path(ship_dir).iterdir():
                    f.unlink()
                os.rmdir(ship_dir)
    return out
