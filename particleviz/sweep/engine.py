"""The sweep itself: :func:`run_sweep` plans the runs, executes them, keeps the table and reports."""

from __future__ import annotations

import contextlib
import hashlib
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from .. import scenes
from ..cpus import usable_cpus
from ..params import ParameterError, check_grid, check_parameters
from . import best as best_run
from . import execute, report, results
from .folder import TABLE, Folder
from .plan import MAX_RUNS, SweepError, SweepIncomplete, SweepPlan, check_seed, count_runs
from .resume import finished_rows

RECORD_MODES = ("none", "every", "best")


@dataclass
class SweepResult:
    """What :func:`run_sweep` did.

    Attributes:
        rows: one dict per run, in grid order (the columns of :mod:`particleviz.sweep.results`).
        columns: the table's header.
        executed: runs executed by this call; reused: finished rows taken over from ``--resume``.
        best: the best ``ok`` row by the metric (None when no run has a numeric value).
        csv, parquet, plot: the files written (parquet/plot None when not written).
        notes: one-line remarks (why no Parquet or plot, determinism check of the best run, ...).
    """

    rows: list[dict[str, Any]]
    columns: list[str]
    executed: int
    reused: int
    best: dict[str, Any] | None
    csv: Path
    parquet: Path | None = None
    plot: Path | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def counts(self) -> dict[str, int]:
        """Rows per outcome: ``{"ok": …, "unstable": …, "error": …}``."""
        out = {"ok": 0, "unstable": 0, "error": 0}
        for r in self.rows:
            out[r["outcome"]] = out.get(r["outcome"], 0) + 1
        return out


def _prepare(folder: Folder, name: str, resume: bool, overwrite: bool) -> None:
    """Refuse a folder holding another sweep (see :mod:`~particleviz.sweep.folder`); ``--overwrite``
    deletes the sweep's own files there."""
    out, previous = folder.out, folder.previous
    has_table = (out / TABLE).exists()
    if previous is None and not has_table:
        return
    other = previous.get("scene") if previous is not None else None
    if other is not None and other != name and not overwrite:
        raise SweepError(f"--out {out}: holds a sweep of scene {other}, not {name}; choose another folder "
                         "(or --overwrite to replace it)")
    if has_table and not resume and not overwrite:
        raise SweepError(f"--out {out}: holds a sweep already (results.csv); pass --resume to continue "
                         "it or --overwrite to start again")
    if overwrite:
        folder.remove_all()


def _scene_module(scene: str) -> tuple[Any, str, str | None]:
    """(module, spec for the workers, source text or None) for a built-in name or a scene file."""
    try:
        module = scenes.load_scene(scene)
    except scenes.SceneError as exc:
        raise SweepError(str(exc)) from None
    except Exception as exc:  # a user's scene file that fails to import
        raise SweepError(f"cannot load scene file {scene}: {type(exc).__name__}: {exc}") from None
    if scene in scenes.SCENES:
        return module, scene, None
    path = Path(scene).resolve()
    return module, str(path), path.read_text()


def run_sweep(
    scene: str,
    grid: Mapping[str, Sequence[Any]] | None = None,
    *,
    out: str | os.PathLike[str],
    set_params: Mapping[str, Any] | None = None,
    seeds: Sequence[int] = (0,),
    integrators: Sequence[str | None] = (None,),
    dts: Sequence[float | None] = (None,),
    steps: int | None = None,
    duration: float | None = None,
    every: int = 1,
    jobs: int | None = None,
    scheduler: Any = None,
    record: str = "none",
    metric: str = "energy_final",
    maximize: bool = False,
    resume: bool = False,
    overwrite: bool = False,
    threads: int = 1,
    plot: bool = True,
    progress: bool = True,
    stream: TextIO | None = None,
) -> SweepResult:
    """Run ``scene`` over the product of ``grid`` × ``integrators`` × ``dts`` × ``seeds``; table in ``out``.

    Args:
        scene: a built-in scene name or the path of a ``.py`` scene file.
        grid: ``{parameter: [values]}`` for ``build()``, swept in order (first = outermost).
        out: output folder: ``results.csv``, ``results.parquet``, ``summary.png``, ``runs/*.rrd``,
            ``sweep.json`` (the sweep's settings and the files it wrote: the only ones it deletes or
            overwrites). New, empty or a sweep's; locked while the sweep runs (see
            :mod:`~particleviz.sweep.folder`).
        set_params: parameters passed unchanged to every run.
        seeds, integrators, dts: swept too; None in ``integrators``/``dts`` = the scene's own.
        steps, duration: run length (steps, or simulated seconds); both None = the scene's
            ``DEFAULT_STEPS``.
        every: total energy is sampled (and frames recorded) every ``every`` steps, frame 0 included.
        jobs: local worker processes (default: one per core); ignored with ``scheduler``.
        scheduler: a Dask scheduler address (``tcp://127.0.0.1:8786``), scheduler file or
            ``dask.distributed.Client``: run on that existing cluster instead.
        record: ``none``; ``every`` (an ``.rrd`` per run under ``out/runs/``); ``best`` (only the best run
            by ``metric``, re-run with a recording after the sweep: runs are deterministic).
        metric: the column that ranks runs (the best, the table, the plot): a scene metric or one of
            ``energy_final`` (the default), ``energy_peak``, ``energy_initial``, ``wall_time_s``.
        maximize: the best run has the largest ``metric`` (default: the smallest).
        resume: keep the finished rows of ``out/results.csv`` and run only the others.
        overwrite: start again in an ``out`` that holds a sweep (otherwise that is an error).
        threads: kernel threads per run (results do not depend on it).
        plot: write ``summary.png`` (needs matplotlib); progress: the bar on ``stream`` (stderr).

    Returns:
        A :class:`SweepResult`; ``rows`` are in grid order whatever the scheduler and job count, and equal
        between two sweeps apart from ``wall_time_s``.

    Raises:
        SweepError: a bad argument or output folder (before anything runs; also a folder another sweep
            is running in). A failing run never raises: it is a row with outcome ``unstable`` or
            ``error``, whatever it raised (``SystemExit`` and ``KeyboardInterrupt`` included).
        SweepIncomplete: runs the Dask cluster failed (lost scheduler or worker) have no row; the table
            holds the others and ``resume=True`` runs them.
        OSError: a file of the folder cannot be written (a full disk); it names the file.
        KeyboardInterrupt: after stopping the workers; the table holds every run finished until then.
    """
    stream = stream if stream is not None else sys.stderr
    if not os.fspath(out).strip():
        raise SweepError("--out '': an empty path (it would write into the current directory); name a folder")
    grid = {str(k): list(v) for k, v in (grid or {}).items()}
    fixed = dict(set_params or {})
    if record not in RECORD_MODES:
        raise SweepError(f"--record {record}: choose one of {', '.join(RECORD_MODES)}")
    if steps is not None and duration is not None:
        raise SweepError("--steps and --duration: give at most one")
    if jobs is not None and int(jobs) < 1:
        raise SweepError(f"--jobs {jobs}: expected a positive integer")
    if int(every) < 1:
        raise SweepError(f"--every {every}: expected a positive integer")
    for name, values in grid.items():
        if not values:
            raise SweepError(f"--grid {name}: no values")
    for name in fixed:
        if name in grid:
            raise SweepError(f"--set {name}: also swept by --grid {name}")
    runs = count_runs(grid, len(seeds), len(integrators), len(dts))
    if runs > MAX_RUNS:
        axes = [f"{len(v)} {k}" for k, v in grid.items()] + [f"{len(seeds)} seeds"]
        axes += [f"{len(integrators)} integrators"] * (len(integrators) > 1)
        axes += [f"{len(dts)} dts"] * (len(dts) > 1)
        raise SweepError(f"the sweep is {runs:,} runs ({' x '.join(axes)}); at most {MAX_RUNS:,}: split it")
    for seed in seeds:
        check_seed(seed)
    module, spec, source = _scene_module(scene)
    name = scenes.scene_name(scene)
    try:
        check_parameters(module, name, grid, flag="--grid")
        check_parameters(module, name, fixed, flag="--set")
        check_grid(module, name, grid, fixed)
    except ParameterError as exc:
        raise SweepError(str(exc)) from None
    except ValueError as exc:  # the scene's own LIMITS are malformed
        raise SweepError(f"scene {name}: {exc}") from None
    if metric not in results.BUILTIN_METRICS and not callable(getattr(module, "metrics", None)):
        raise SweepError(f"--metric {metric}: scene {name} defines no metrics(sim); choose one of "
                         f"{', '.join(results.BUILTIN_METRICS)}")
    plan = SweepPlan(scene=spec, scene_source=source, grid=grid, fixed=fixed, seeds=list(seeds),
                     integrators=list(integrators), dts=list(dts), steps=steps, duration=duration,
                     every=int(every), threads=int(threads), name=scenes.scene_name(scene))
    with contextlib.ExitStack() as stack:
        if scheduler is not None:  # connect first: an unreachable cluster leaves no output folder behind
            client, owned = execute.connect(scheduler)
            if owned:
                stack.callback(client.close)
            where = f"Dask cluster {scheduler}"
            scheduler = client
        else:
            where = ""
        folder = Folder(Path(out))
        folder.check()  # before anything is written: a user's folder is refused as it is
        folder.open()
        stack.callback(folder.close)
        _prepare(folder, name, resume, overwrite)
        sweep = _Sweep(plan, name, folder, record, metric, maximize, progress, stream)
        stack.callback(sweep.close)
        sweep.take_finished_rows(resume)
        sweep.run(jobs, scheduler, where)
        return sweep.conclude(plot)


class _Sweep:
    """The state of one sweep while it runs: its tasks, the finished rows, the table, the executor."""

    def __init__(self, plan: SweepPlan, name: str, folder: Folder, record: str, metric: str,
                 maximize: bool, progress: bool, stream: TextIO) -> None:
        self.plan, self.name, self.folder, self.out = plan, name, folder, folder.out
        out = folder.out
        self.record, self.metric, self.maximize = record, metric, maximize
        self.progress, self.stream = progress, stream
        self.params = plan.param_names
        self.tasks = plan.tasks()
        self.table = out / "results.csv"
        self.runs_dir = out / "runs"
        self.done: dict[int, dict[str, Any]] = {}
        self.as_read: dict[str, dict[str, str]] = {}  # cells of the rows taken over, by key
        self.types: dict[str, list[str]] = {}  # the metric columns' value types, kept in sweep.json
        self.unfinished: list[str] = []  # why each run the infrastructure failed is not done
        self.executed = 0
        self.notes: list[str] = []
        self.executor: execute.Executor | None = None
        self._executor_args: tuple[int, Any] = (1, None)

    def note(self, text: str) -> None:
        self.notes.append(text)
        if self.progress:
            self.say(f"particleviz: note: {text}\n")

    def say(self, text: str) -> None:
        """Write ``text`` on the stream; one that fails (the terminal closed) only loses the text."""
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):
            pass

    def settings(self) -> dict[str, Any]:
        """The sweep's settings, kept in ``sweep.json``."""
        plan, source = self.plan, self.plan.scene_source
        return {
            "scene": self.name,
            "scene_sha1": hashlib.sha1(source.encode()).hexdigest() if source is not None else None,
            "grid": {k: [repr(v) for v in vs] for k, vs in plan.grid.items()},
            "set": {k: repr(v) for k, v in plan.fixed.items()}, "seeds": plan.seeds,
            "integrators": plan.integrators, "dts": plan.dts, "steps": plan.steps,
            "duration": plan.duration, "every": plan.every, "record": self.record, "metric": self.metric,
            "maximize": self.maximize, "column_types": self.types,
        }

    def take_finished_rows(self, resume: bool) -> None:
        """With ``resume``: keep the rows of ``results.csv`` that are this sweep's runs (see
        :mod:`~particleviz.sweep.resume`); then write ``sweep.json`` and the table."""
        previous = self.folder.previous
        if resume:
            if previous is not None and previous.get("scene_sha1") != self.settings()["scene_sha1"]:
                self.note(f"the scene file changed since {self.out} was started: its finished rows are "
                          "kept as they are")
            found = finished_rows(self.folder, self.tasks, self.record, self.note)
            self.done, self.as_read, self.types = found.rows, found.as_read, found.types
        self.folder.save(self.settings())
        self.folder.claim(TABLE)
        self.write()

    def keep_types(self, row: dict[str, Any]) -> None:
        """Note the types of a new row's metric cells in ``sweep.json`` (to read them back as written)."""
        changed = False
        for column, kind in results.value_types(row, self.params).items():
            kinds = self.types.setdefault(column, [])
            if kind not in kinds:
                kinds.append(kind)
                changed = True
        if changed:
            self.folder.save(self.settings())

    def rows(self) -> list[dict[str, Any]]:
        """The finished rows, in grid order."""
        return [self.done[i] for i in sorted(self.done)]

    def write(self) -> None:
        results.write_csv(self.table, self.rows(), self.params, self.as_read)

    def runner(self) -> execute.Executor:
        """The executor, started (processes) on first use."""
        if self.executor is None:
            self.executor = execute.Executor(*self._executor_args, self.note)
        return self.executor

    def close(self) -> None:
        if self.executor is not None:
            self.executor.close()

    def finish(self, task: dict[str, Any], result: dict[str, Any]) -> dict[str, Any]:
        """The row of a finished run, its recording stored (shipped back by a Dask worker)."""
        recording = ""
        blob = result.pop("recording_bytes", None)
        path = self.runs_dir / task["recording_name"]
        if blob is not None:
            self.runs_dir.mkdir(exist_ok=True)
            results.write_atomic(path, blob)
        if task.get("record") and path.is_file():
            recording = f"runs/{path.name}"
        return results.make_row(task, result, recording)

    def run(self, jobs: int | None, scheduler: Any, where: str) -> None:
        """Run every task without a row, rewriting the table as each finishes."""
        todo = [t for t in self.tasks if t["index"] not in self.done]
        self._executor_args = (self._jobs(jobs, len(todo)) if scheduler is None else 1, scheduler)
        if self.record == "every" and todo:
            self.runs_dir.mkdir(exist_ok=True)
            paths = self.folder.claim(*(f"runs/{t['recording_name']}" for t in todo))
            for t, path in zip(todo, paths, strict=True):
                t["record"] = str(path)
        failed_before = sum(r["outcome"] != "ok" for r in self.done.values())
        bar = report.Progress(len(self.tasks), len(self.done), failed_before, self.stream,
                              enabled=self.progress)
        if self.progress:
            where = where or f"{self._executor_args[0]} local process(es)"
            self.say(f"sweep {self.name}: {_runs(len(self.tasks))} ({len(self.done)} finished already, "
                     f"{len(todo)} to run) on {where} -> {self.table}\n")
        if not todo:
            return
        try:
            with contextlib.closing(self.runner().run(todo)) as pairs:
                for task, result in pairs:
                    if result["outcome"] == execute.UNFINISHED:  # not the run's result: no row
                        self.unfinished.append(result["message"])
                        continue
                    row = self.finish(task, result)
                    self.done[task["index"]] = row
                    self.executed += 1
                    self.keep_types(row)
                    self.write()
                    bar.update(row["outcome"], _label(row, self.params))
        finally:
            bar.close()
        if self.unfinished:
            n = len(self.unfinished)
            raise SweepIncomplete(
                f"{n} of {len(self.tasks)} run{'s' * (len(self.tasks) != 1)} unfinished ("
                f"{self.unfinished[0]}); {self.table} holds the {len(self.done)} finished: continue with "
                "the same command and --resume", unfinished=n)

    def _jobs(self, jobs: int | None, todo: int) -> int:
        """Local processes: ``jobs`` (default one per CPU), capped at the CPUs and at the runs to do."""
        cpus = usable_cpus()
        if jobs is not None and int(jobs) > cpus:
            self.note(f"--jobs {jobs}: capped at {cpus}, the CPUs this process may use (more processes "
                      "than CPUs only share them, each with its own memory)")
        return max(1, min(int(jobs) if jobs is not None else cpus, cpus, max(todo, 1)))

    def conclude(self, plot: bool) -> SweepResult:
        """The best run (recorded with ``--record best``), Parquet, the plot, the result."""
        rows = self.rows()
        metric = self.metric
        header = results.columns(rows, self.params)
        if any(r["outcome"] == "ok" for r in rows) and metric not in header:
            raise SweepError(f"--metric {metric}: not a column of {self.table} (its columns: "
                             f"{', '.join(header)}); rerun with --resume --metric NAME: nothing runs again")
        best = best_run.choose(rows, metric, self.maximize)
        if self.record == "best" and best is not None:
            best = best_run.record(best, self.tasks, rows, self.folder, self.runner, self.note, self.finish)
            self.write()
        parquet = self.own("results.parquet")
        why = results.write_parquet(parquet, rows, self.params) if parquet else "not written by this sweep"
        if why:
            self.note(f"no results.parquet: {why}")
        png = self.own("summary.png") if plot else None
        plot_path = _plot(rows, self.plan, metric, png, self.name, self.note) if png else None
        return SweepResult(rows=rows, columns=header, executed=self.executed,
                           reused=len(self.tasks) - self.executed, best=best, csv=self.table,
                           parquet=None if why else parquet, plot=plot_path, notes=self.notes)

    def own(self, name: str) -> Path | None:
        """The path of ``name`` to (over)write, or None (and a note) when that file is not the sweep's."""
        if not self.folder.may_write(name):
            self.note(f"{self.out / name} was not written by this sweep: left as it is")
            return None
        return self.folder.claim(name)[0]


def _runs(n: int) -> str:
    return f"{n} run{'s' * (n != 1)}"


def _label(row: dict[str, Any], params: Sequence[str]) -> str:
    parts = [f"{p}={row.get(p)!r}" for p in params] + [f"seed={row['seed']}"]
    if row.get("integrator"):
        parts.append(str(row["integrator"]))
    return " ".join(parts)


def _plot(rows: list[dict[str, Any]], plan: SweepPlan, metric: str, path: Path, name: str,
          note: Callable[[str], None]) -> Path | None:
    """``summary.png``: metric against the first grid parameter, one line per value of the second."""
    grid = list(plan.grid)
    if grid:
        x_name = grid[0]
        lines = grid[1:2]
    elif len(plan.seeds) > 1:
        x_name, lines = "seed", []
    else:
        note("no summary.png: nothing is swept")
        return None
    if len(plan.integrators) > 1:
        lines = [*lines, "integrator"]
    if len(plan.dts) > 1:
        lines = [*lines, "dt"]
    spread = [n for n in grid[2:]] + (["seed"] if len(plan.seeds) > 1 and x_name != "seed" else [])
    title = f"{name}: {metric}" + (f" (mean over {', '.join(spread)}; range shaded)" if spread else "")
    why = report.plot_summary(rows, x_name, lines, metric, path, title)
    if why:
        note(f"no summary.png: {why}")
        return None
    return path


def show_columns(rows: Sequence[dict[str, Any]], grid: Mapping[str, Any]) -> list[str]:
    """The identifying columns of the summary table: the swept parameters, and seed/integrator/dt
    where they vary."""
    show = list(grid)
    for column in ("seed", "integrator", "dt"):
        if len({repr(r.get(column)) for r in rows}) > 1:
            show.append(column)
    return show
